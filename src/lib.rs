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
pub(crate) mod par;
pub(crate) mod params;
pub(crate) mod surface;
pub(crate) mod upres;
pub(crate) mod waves;

#[cfg(test)]
mod tests;

/// Support for the tests of the program and the integration tests (feature `test-hooks`, on
/// only when testing): the generator of their pseudo-random data. Not part of the API; hidden
/// from the documentation.
#[cfg(feature = "test-hooks")]
#[doc(hidden)]
pub mod test_support {
    pub use crate::hash::TestRng;
}

// `crate::`: the tests' dev-dependency on this crate (feature `test-hooks`) also names an
// extern crate `upres`, whose `#[no_mangle]` symbols would clash with the unit tests' own.
pub use crate::state::State;
pub use crate::upres::{Engine, FrameStats};
pub use error::{Result, UpresError};
pub use frame::{CoarseFrame, SurfaceFrame};
pub use math::Vec3;
pub use params::{ParamError, Params, Resolved, DEFAULT_UPRES_FACTOR};
pub use surface::advect::Correspondence;
