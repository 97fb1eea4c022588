//! Helpers of the parallel loops: disjoint output slices, the piece size of heavy loops, and
//! ordered parallel appends.

/// `v` cut into consecutive pieces of the given lengths, from its start (their sum must not
/// exceed `v.len()`): disjoint parts for parallel writers.
pub(crate) fn split_lens<T>(
    mut v: &mut [T],
    lens: impl IntoIterator<Item = usize>,
) -> Vec<&mut [T]> {
    let mut parts = Vec::new();
    for n in lens {
        let (head, tail) = std::mem::take(&mut v).split_at_mut(n);
        parts.push(head);
        v = tail;
    }
    parts
}

/// The most items of a heavy per-point parallel loop (microseconds an item) run as one
/// piece (`with_max_len`). Rayon's adaptive splitting otherwise stops at pieces of about an
/// eighth of a loop: the thread that finishes first idles while the other works through its
/// last piece alone (seen: 15–20 ms tails in 50 ms loops on two threads). Only where items
/// are heavy: a piece is a job (a fraction of a microsecond).
pub(crate) const GRAIN: usize = 256;

/// The items `f(k, scratch, out)` appends for every `k` in `0..n`, made in parallel and
/// returned in the order of `k` (each thread's run of consecutive `k` fills one buffer; the
/// runs are concatenated in order, so the result does not depend on the threads). One
/// buffer and one scratch value per run, not per item: vectors made per item cost an
/// allocation each, and the threads then queue on the allocator's lock.
pub(crate) fn par_append<T, S, F>(n: usize, f: F) -> Vec<T>
where
    T: Send + Copy,
    S: Default + Send,
    F: Fn(usize, &mut S, &mut Vec<T>) + Sync,
{
    use rayon::prelude::*;
    let runs: Vec<Vec<T>> = (0..n)
        .into_par_iter()
        .fold(
            || (S::default(), Vec::new()),
            |(mut scratch, mut out), k| {
                f(k, &mut scratch, &mut out);
                (scratch, out)
            },
        )
        .map(|(_, out)| out)
        .collect();
    let total = runs.iter().map(Vec::len).sum();
    let mut all = Vec::with_capacity(total);
    for r in &runs {
        all.extend_from_slice(r);
    }
    all
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The items come in the order of `k`, however the work is split between threads.
    #[test]
    fn par_append_keeps_the_order_of_the_items() {
        let items = |k: usize, out: &mut Vec<u64>| {
            for j in 0..(k * 7919 % 5) {
                out.push((k as u64) << 8 | j as u64);
            }
        };
        let mut expected = Vec::new();
        for k in 0..20_000 {
            items(k, &mut expected);
        }
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let got = pool.install(|| {
                par_append(20_000, |k, calls: &mut usize, out| {
                    *calls += 1;
                    items(k, out)
                })
            });
            assert_eq!(got, expected, "{threads} threads");
        }
    }
}
