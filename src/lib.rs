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
pub mod scene;
pub mod sim;
pub mod state;
pub mod surface;
pub mod upres;
pub mod waves;

pub use error::{Result, UpresError};
pub use params::Params;
pub use upres::{Engine, FrameStats, State};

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
