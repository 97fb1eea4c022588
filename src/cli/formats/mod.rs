//! The frame formats of the command line: PLY, and VDB points with the `vdb` feature.
//!
//! Point frames are read and written through [`FrameFormat`], picked by the file's extension
//! with [`for_path`]. The VDB side (its point frames, colliders, level sets and meshes) is
//! [`vdb`]; a build without the feature gets a stand-in with the same interface that refuses
//! every VDB option, so this is the one place that asks for the feature.

mod frame;
mod ply;
#[cfg(feature = "vdb")]
pub(crate) mod vdb;
#[cfg(not(feature = "vdb"))]
#[path = "no_vdb.rs"]
pub(crate) mod vdb;

use crate::cli::error::CliError;
pub(crate) use frame::{is_vdb, FrameFormat};
use std::path::Path;

/// The format of `path`: VDB points for `.vdb`, PLY otherwise.
pub(crate) fn for_path(path: &Path) -> Result<&'static dyn FrameFormat, CliError> {
    if is_vdb(path) {
        vdb::format()
    } else {
        Ok(&ply::Ply)
    }
}
