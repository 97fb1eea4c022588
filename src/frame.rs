//! Plain data exchanged with the engine: one coarse input frame, one surface output frame.

use crate::math::Vec3;

/// One frame of coarse particles (FLIP / SPH / ...), structure of arrays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CoarseFrame {
    /// World-space particle positions.
    pub positions: Vec<Vec3>,
    /// Optional per-particle velocities (world units per second).
    pub velocities: Option<Vec<Vec3>>,
    /// Optional stable per-particle ids (used for frame-to-frame correspondence).
    pub ids: Option<Vec<i64>>,
    /// Optional per-particle art-direction mask scaling the seeding amplitude (0 = no waves).
    pub mask: Option<Vec<f32>>,
}

impl CoarseFrame {
    /// A frame with positions only.
    pub fn from_positions(positions: Vec<Vec3>) -> Self {
        CoarseFrame {
            positions,
            ..Default::default()
        }
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True when the frame has no particles.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// The up-resed surface of one frame, structure of arrays; all arrays have the same length.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SurfaceFrame {
    /// Displaced positions `x + d n`.
    pub positions: Vec<Vec3>,
    /// Rest positions `x` (the regularized surface without waves).
    pub rest: Vec<Vec3>,
    /// Unit normals (outward).
    pub normals: Vec<Vec3>,
    /// Displayed wave height `d`.
    pub wave: Vec<f32>,
    /// Curvature measure of eq 13 (world length units).
    pub curvature: Vec<f32>,
    /// Seeding (oscillator) amplitude, after the art-direction mask.
    pub amp: Vec<f32>,
    /// Stable point ids: a point keeps its id across frames; new points get fresh ids.
    pub ids: Vec<u64>,
}

impl SurfaceFrame {
    /// Number of surface points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True when there are no surface points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}
