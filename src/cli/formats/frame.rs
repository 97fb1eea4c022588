//! What a frame format does: read and write coarse and surface point frames.

use crate::cli::error::CliError;
use std::path::Path;
use upres::{CoarseFrame, SurfaceFrame};

/// True when `path` names a `.vdb` file (case-insensitive extension).
pub(crate) fn is_vdb(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("vdb"))
}

/// A point frame file format. Errors come as CLI errors with the format's exit codes; the
/// callers add the frame. Without the `vdb` feature, `upres run` reads only coarse frames and
/// writes only surface frames.
#[cfg_attr(not(feature = "vdb"), allow(dead_code))]
pub(crate) trait FrameFormat: Sync {
    /// Reads coarse particles; `points_grid` picks a VDB file's point grid, `mask` names a
    /// per-particle attribute scaling the wave seeding.
    fn read_coarse(
        &self,
        path: &Path,
        points_grid: Option<&str>,
        mask: Option<&str>,
    ) -> Result<CoarseFrame, CliError>;

    /// Reads surface points (positions and normals required).
    fn read_surface(
        &self,
        path: &Path,
        points_grid: Option<&str>,
    ) -> Result<SurfaceFrame, CliError>;

    /// Writes coarse particles (positions, velocities, ids).
    fn write_coarse(&self, path: &Path, frame: &CoarseFrame) -> Result<(), CliError>;

    /// Writes the surface points of frame number `frame`.
    fn write_surface(
        &self,
        path: &Path,
        surface: &SurfaceFrame,
        frame: i64,
    ) -> Result<(), CliError>;
}
