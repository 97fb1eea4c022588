//! Flags and index lists over the surface points: filtering by flags, the flagged indices,
//! flags from indices, and gathering at indices.

use rayon::prelude::*;

/// Keeps the elements whose flag is true (order preserved).
pub(crate) fn retain_flagged<T: Copy>(v: &mut Vec<T>, keep: &[bool]) {
    // Everything before the first deletion stays where it is.
    let Some(first) = keep[..v.len()].iter().position(|&k| !k) else {
        return;
    };
    let mut k = first;
    for i in first..v.len() {
        if keep[i] {
            v[k] = v[i];
            k += 1;
        }
    }
    v.truncate(k);
}

/// The indices of the true flags, ascending (found in parallel).
pub(crate) fn flagged(flags: &[bool]) -> Vec<u32> {
    (0..flags.len() as u32)
        .into_par_iter()
        .filter(|&i| flags[i as usize])
        .collect()
}

/// `n` flags, true at the given indices (the inverse of [`flagged`]).
pub(crate) fn flags_at(index: &[u32], n: usize) -> Vec<bool> {
    let mut flags = vec![false; n];
    for &i in index {
        flags[i as usize] = true;
    }
    flags
}

/// `v[k]` for each `k` of `index`, gathered in parallel.
pub(crate) fn gather_at<T: Copy + Send + Sync>(v: &[T], index: &[u32]) -> Vec<T> {
    index.par_iter().map(|&k| v[k as usize]).collect()
}
