//! PLY point frames (`upres::io::ply`).

use super::frame::FrameFormat;
use crate::cli::error::CliError;
use std::path::Path;
use upres::io::ply::{read_coarse_ply, read_surface_ply, write_coarse_ply, write_surface_ply};
use upres::{CoarseFrame, SurfaceFrame};

/// The PLY format: binary or ASCII vertex lists.
pub(crate) struct Ply;

impl FrameFormat for Ply {
    fn read_coarse(
        &self,
        path: &Path,
        _points_grid: Option<&str>,
        mask: Option<&str>,
    ) -> Result<CoarseFrame, CliError> {
        read_coarse_ply(path, mask).map_err(CliError::read)
    }

    fn read_surface(
        &self,
        path: &Path,
        _points_grid: Option<&str>,
    ) -> Result<SurfaceFrame, CliError> {
        read_surface_ply(path).map_err(CliError::read)
    }

    fn write_coarse(&self, path: &Path, frame: &CoarseFrame) -> Result<(), CliError> {
        write_coarse_ply(path, frame).map_err(CliError::write)
    }

    fn write_surface(
        &self,
        path: &Path,
        surface: &SurfaceFrame,
        _frame: i64,
    ) -> Result<(), CliError> {
        write_surface_ply(path, surface).map_err(CliError::write)
    }
}
