//! The statistics of a frame: per-stage seconds and counts.

use crate::surface::advect::Correspondence;

/// Per-stage wall-clock seconds of the last frame (Table 1 layout) and counts.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameStats {
    /// Seconds advecting the surface with the coarse motion (eq 4).
    pub advection: f64,
    /// Seconds of the maintenance iterations (band, normals, regularization, resampling).
    pub regularization: f64,
    /// Seconds computing curvatures and seeding.
    pub curvature: f64,
    /// Seconds building the Laplacian.
    pub laplacian: f64,
    /// Seconds evolving the waves.
    pub waves: f64,
    /// Seconds of the whole frame.
    pub total: f64,
    /// Maintenance iterations run.
    pub iterations: u32,
    /// Wave substeps taken.
    pub substeps: u32,
    /// Surface points at the end of the frame.
    pub surface_points: usize,
    /// Coarse particles of the frame.
    pub coarse_particles: usize,
    /// Stored Laplacian coefficients.
    pub laplacian_nnz: usize,
    /// How the coarse particles were matched with the previous frame (`None` on the first frame).
    pub correspondence: Option<Correspondence>,
    /// True when the surface was initialized from the coarse particles this frame.
    pub initialized: bool,
    /// Surface points seeded on new liquid this frame (`surface::coverage`).
    pub seeded: usize,
    /// Surface points born during the frame (seeding and insertion).
    pub births: usize,
    /// Surface points deleted during the frame.
    pub deletions: usize,
}
