//! VDB points frames, colliders, level sets and meshes (feature `vdb`), through the OpenVDB
//! bridge (`crate::vdb`).

mod colliders;
mod errors;
mod levelset;

use super::frame::FrameFormat;
use crate::cli::error::CliError;
use crate::vdb as bridge;
/// The reader processes, which a stop kills.
pub(crate) use crate::vdb::readers;
pub(crate) use colliders::Colliders;
pub(crate) use errors::{read_err, require_vdb, write_err};
pub(crate) use levelset::{band_settings, build_band, coarse_surface, write_levelset_outputs};
use std::path::Path;
use upres::{CoarseFrame, SurfaceFrame};

/// OpenVDB point grids: `P`, `v`, `id` for coarse particles; `P`, `rest`, `N`, `wave`,
/// `curvature`, `amp`, `id` for surface points.
pub(crate) struct Vdb;

/// The VDB format.
pub(crate) fn format() -> Result<&'static dyn FrameFormat, CliError> {
    Ok(&Vdb)
}

/// Ok: this build has OpenVDB, whatever the options `needed` it for.
pub(crate) fn ensure_supported(needed: bool) -> Result<(), CliError> {
    let _ = needed;
    Ok(())
}

impl FrameFormat for Vdb {
    fn read_coarse(
        &self,
        path: &Path,
        points_grid: Option<&str>,
        mask: Option<&str>,
    ) -> Result<CoarseFrame, CliError> {
        bridge::read_coarse_points(path, points_grid, mask).map_err(read_err)
    }

    /// Surface points from a VDB point grid with `N` (and optionally `rest`, `wave`,
    /// `curvature`, `amp`, `id`).
    fn read_surface(
        &self,
        path: &Path,
        points_grid: Option<&str>,
    ) -> Result<SurfaceFrame, CliError> {
        bridge::read_surface_points(path, points_grid).map_err(read_err)
    }

    fn write_coarse(&self, path: &Path, frame: &CoarseFrame) -> Result<(), CliError> {
        bridge::write_coarse_points(path, frame, bridge::standard_meta(None))
            .map(|_| ())
            .map_err(write_err)
    }

    fn write_surface(
        &self,
        path: &Path,
        surface: &SurfaceFrame,
        frame: i64,
    ) -> Result<(), CliError> {
        bridge::write_surface_points(path, surface, bridge::standard_meta(Some(frame)))
            .map(|_| ())
            .map_err(write_err)
    }
}
