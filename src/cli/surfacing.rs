//! The level-set and mesh settings of `upres run` and `upres surface`, what closes a frame's
//! level set besides its surface points, and the seconds its outputs took.

use super::error::CliError;
use upres::io::pattern::FramePattern;
use upres::obstacles::Solids;
use upres::{CoarseFrame, Resolved};

/// What a frame's level set is closed and cut with besides its surface points.
#[derive(Clone, Copy)]
pub(crate) struct Closure<'a> {
    /// The coarse particles (when known): they close the level set where the surface has
    /// no points, and give the `coarse` grid.
    pub(crate) coarse: Option<&'a CoarseFrame>,
    /// The frame's colliders: the level set is cut at them as at the obstacles.
    pub(crate) colliders: &'a Solids,
}

/// Level-set and mesh settings of `run` and `surface`.
#[derive(Clone, Debug, Default)]
pub(crate) struct SurfaceOpts {
    /// Voxel size (default λf/2).
    pub(crate) voxel_size: Option<f32>,
    /// Half-width in voxels (default 3).
    pub(crate) half_width: Option<f32>,
    /// Mesh adaptivity 0..1.
    pub(crate) adaptivity: f64,
    /// Add the coarse particles' level set as grid `coarse`.
    pub(crate) coarse_grid: bool,
    /// The run's analytic obstacles: the level set continues into them a little and is cut
    /// there (a clean contact line).
    pub(crate) obstacles: Vec<upres::obstacles::ObstacleSpec>,
    /// Keep the level set's specks (inside components under half a coarse particle).
    pub(crate) keep_specks: bool,
    /// Measure the level set's offset from the coarse particles' surface (for the report).
    pub(crate) measure_offset: bool,
}

impl SurfaceOpts {
    pub(crate) fn check(&self) -> Result<(), CliError> {
        if let Some(v) = self.voxel_size {
            if !(v.is_finite() && v > 0.0) {
                return Err(CliError::usage(format!(
                    "--voxel-size must be a finite number > 0, got {v}"
                )));
            }
        }
        if let Some(h) = self.half_width {
            if !(h.is_finite() && (1.0..=64.0).contains(&h)) {
                return Err(CliError::usage(format!(
                    "--half-width must be between 1 and 64 voxels, got {h}"
                )));
            }
        }
        if !(0.0..=1.0).contains(&self.adaptivity) {
            return Err(CliError::usage(format!(
                "--adaptivity must be between 0 and 1, got {}",
                self.adaptivity
            )));
        }
        Ok(())
    }

    /// Voxel size and half-width in use.
    pub(crate) fn band_size(&self, res: &Resolved) -> (f32, f32) {
        (
            self.voxel_size.unwrap_or(0.5 * res.lambda_f),
            self.half_width.unwrap_or(3.0),
        )
    }
}

/// Seconds spent on the outputs of a frame.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct OutputTimes {
    /// Writing the points.
    pub(crate) points: f64,
    /// Building the level set (band + OpenVDB grid).
    pub(crate) levelset: f64,
    /// Meshing.
    pub(crate) mesh: f64,
    /// Writing level set and mesh files.
    pub(crate) write: f64,
    /// The level set's offset from the coarse surface, when `measure_offset` asked for it.
    pub(crate) surface_offset: Option<upres::qa::Percentiles>,
}

/// A frame's level-set and mesh outputs and their settings.
#[derive(Clone, Copy)]
pub(crate) struct LevelSetTargets<'a> {
    /// `--levelset-out`.
    pub(crate) levelset: Option<&'a FramePattern>,
    /// `--mesh-out`.
    pub(crate) mesh: Option<&'a FramePattern>,
    /// Level set and mesh settings.
    pub(crate) opts: &'a SurfaceOpts,
}
