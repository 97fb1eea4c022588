//! upres: surface turbulence for particle-based liquid simulations
//! (Mercier et al., "Surface Turbulence for Particle-Based Liquid Simulations", SIGGRAPH Asia 2015).

pub mod capi;
pub mod frame;
pub mod io;

/// Storage vector type of the engine.
pub type Vec3 = nalgebra::Vector3<f32>;

pub use frame::{CoarseFrame, SurfaceFrame};
pub mod cells;
pub mod error;
pub mod grid;
pub mod kernel;
pub mod lanes;
pub mod levelset;
pub mod params;
pub mod qa;
pub mod scene;
pub mod sim;
pub mod state;
pub mod surface;
pub mod upres;
pub mod waves;

// `crate::`: the tests' dev-dependency on this crate (feature `test-hooks`) also names an
// extern crate `upres`, whose `#[no_mangle]` symbols would clash with the unit tests' own.
pub use crate::upres::{Engine, FrameStats, State};
pub use error::{Result, UpresError};
pub use params::Params;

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
                super::par_append(20_000, |k, calls: &mut usize, out| {
                    *calls += 1;
                    items(k, out)
                })
            });
            assert_eq!(got, expected, "{threads} threads");
        }
    }
}
