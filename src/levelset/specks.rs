//! Specks and bubbles: the connected components of one sign smaller than half a coarse
//! particle, found breadth-first over the leaves with bit masks as scratch (about 130 bytes
//! per leaf, a quarter of a byte per voxel).

use super::band::{neighbours, Bits, NarrowBand, WORDS};
use std::collections::VecDeque;

/// A voxel: its leaf (high bits) and its local bit `w·64 + b` (low 9 bits).
type Voxel = u64;

const LOCAL: u64 = 9;

/// Removes the inside components (6-connected active voxels with negative values) of fewer
/// than `min` voxels, and fills the enclosed outside components of fewer than `min` voxels
/// (bubbles: positive voxels none of which lacks a neighbour, so the liquid's band surrounds
/// them); returns how many of each. A speck's voxels go inactive, so the flood fill sees the
/// outside there; a bubble's values are negated (its neighbours are all inside, so no zero
/// crossing is left). The coarse simulation holds neither. The components do not depend on
/// the order of the search, so neither does the result.
pub(super) fn remove_specks(band: &mut NarrowBand, min: usize) -> (usize, usize) {
    let nb = band.neighbour_leaves();
    let masks = band.leaf_masks();
    // Inside voxels per leaf, in the masks' layout.
    let mut inside = vec![[0u64; WORDS]; masks.len()];
    {
        let mut values = band.values().iter();
        for (l, m) in masks.iter().enumerate() {
            for w in 0..WORDS {
                for b in Bits(m[w]) {
                    if *values.next().expect("a value per active voxel") < 0.0 {
                        inside[l][w] |= 1 << b;
                    }
                }
            }
        }
    }
    let bit =
        |set: &[[u64; WORDS]], (l, w, b): (u32, usize, usize)| set[l as usize][w] >> b & 1 == 1;
    let mut seen = vec![[0u64; WORDS]; masks.len()];
    let mut gone = vec![[0u64; WORDS]; masks.len()];
    let mut flip: Vec<Voxel> = Vec::new();
    let mut queue: VecDeque<Voxel> = VecDeque::new();
    // The current component's voxels while it has fewer than `min`.
    let mut small: Vec<Voxel> = Vec::new();
    let (mut removed, mut filled) = (0, 0);
    for l in 0..masks.len() {
        for w in 0..WORDS {
            while let Some(b) = Bits(masks[l][w] & !seen[l][w]).next() {
                let sign = bit(&inside, (l as u32, w, b));
                seen[l][w] |= 1 << b;
                queue.push_back(((l as u64) << LOCAL) | (w * 64 + b) as u64);
                let (mut size, mut open) = (0usize, false);
                small.clear();
                while let Some(v) = queue.pop_front() {
                    size += 1;
                    if size < min {
                        small.push(v);
                    }
                    let (vl, loc) = ((v >> LOCAL) as u32, (v & 511) as usize);
                    for n in neighbours(vl, &nb[vl as usize], loc / 64, loc % 64) {
                        if n.0 == u32::MAX || !bit(masks, n) {
                            open = true;
                        } else if bit(&inside, n) == sign && !bit(&seen, n) {
                            seen[n.0 as usize][n.1] |= 1 << n.2;
                            queue.push_back(((n.0 as u64) << LOCAL) | (n.1 * 64 + n.2) as u64);
                        }
                    }
                }
                if size >= min {
                    continue;
                }
                if sign {
                    removed += 1;
                    for &v in &small {
                        let loc = (v & 511) as usize;
                        gone[(v >> LOCAL) as usize][loc / 64] |= 1 << (loc % 64);
                    }
                } else if !open {
                    filled += 1;
                    flip.extend_from_slice(&small);
                }
            }
        }
    }
    drop((seen, inside, queue));
    for v in flip {
        let loc = (v & 511) as usize;
        let i = band.index_of((v >> LOCAL) as usize, loc / 64, loc % 64);
        let x = &mut band.values_mut()[i];
        *x = -x.max(f32::MIN_POSITIVE);
    }
    if removed > 0 {
        band.deactivate(&gone);
    }
    (removed, filled)
}
