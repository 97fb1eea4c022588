//! upres: surface turbulence for particle-based liquid simulations
//! (Mercier et al., "Surface Turbulence for Particle-Based Liquid Simulations", SIGGRAPH Asia 2015).

//!
//! The public API:
//! - [`Engine`] (with [`State`], [`FrameStats`]), configured by [`Params`] (resolved into
//!   [`Resolved`]), steps [`CoarseFrame`]s into [`SurfaceFrame`]s;
//! - [`obstacles`]: static solids ([`obstacles::ObstacleSpec`]) and signed distances
//!   ([`obstacles::Sdf`]);
//! - [`levelset`]: the up-resed surface as a narrow-band level set;
//! - [`state`]: the engine's state saved and loaded (checkpoints);
//! - [`qa`]: a frame's quality measures ([`qa::FrameQa`]);
//! - [`io`]: frame files (PLY), frame-sequence patterns and atomic writes;
//! - [`sim`] and [`scene`]: coarse inputs for demos, tests and benchmarks (a small FLIP
//!   solver, synthetic particle blobs);
//! - [`capi`]: the C ABI of `libupres.so` (header `include/upres.h`).
//!
//! ```no_run
//! use upres::{CoarseFrame, Engine, Params, Vec3};
//! let mut engine = Engine::new(Params::with_lambda_c(0.1))?;
//! let frame = CoarseFrame::from_positions(vec![Vec3::zeros(); 8]);
//! let surface = engine.step(&frame)?;
//! # Ok::<(), upres::UpresError>(())
//! ```

pub mod capi;
pub mod io;
pub mod levelset;
pub mod obstacles;
pub mod qa;
pub mod scene;
pub mod sim;
pub mod state;

pub(crate) mod cells;
pub(crate) mod error;
pub(crate) mod frame;
pub(crate) mod grid;
pub(crate) mod hash;
pub(crate) mod kernel;
pub(crate) mod lanes;
pub(crate) mod math;
pub(crate) mod params;
pub(crate) mod surface;
pub(crate) mod upres;
pub(crate) mod waves;

#[cfg(test)]
mod tests;

/// Storage vector type of the engine.
pub type Vec3 = nalgebra::Vector3<f32>;

// `crate::`: the tests' dev-dependency on this crate (feature `test-hooks`) also names an
// extern crate `upres`, whose `#[no_mangle]` symbols would clash with the unit tests' own.
pub use crate::upres::{Engine, FrameStats, State};
pub use error::{Result, UpresError};
pub use frame::{CoarseFrame, SurfaceFrame};
pub use params::{ParamError, Params, Resolved, DEFAULT_UPRES_FACTOR};
pub use surface::advect::Correspondence;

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
