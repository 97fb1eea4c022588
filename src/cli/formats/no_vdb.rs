//! The stand-in for the VDB side in a build without the `vdb` feature: the same interface as
//! `vdb/mod.rs`, refusing every VDB input, output and option.

use super::frame::FrameFormat;
use crate::cli::error::{CliError, Exit};
use crate::cli::surfacing::{Closure, LevelSetTargets, OutputTimes};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use upres::obstacles::Sdf;
use upres::{Resolved, SurfaceFrame};

/// The error for VDB files and options in this build.
fn without_vdb() -> CliError {
    CliError::new(
        Exit::Usage,
        "this upres was built without OpenVDB support (cargo feature `vdb`): .vdb inputs and \
         outputs, --levelset-out, --mesh-out and --colliders are not available",
    )
}

/// No VDB format: the error.
pub(crate) fn format() -> Result<&'static dyn FrameFormat, CliError> {
    Err(without_vdb())
}

/// The error when some option `needed` OpenVDB.
pub(crate) fn ensure_supported(needed: bool) -> Result<(), CliError> {
    if needed {
        Err(without_vdb())
    } else {
        Ok(())
    }
}

/// Colliders of a run: none without OpenVDB.
pub(crate) enum Colliders {
    /// No VDB collider.
    None,
}

impl Colliders {
    /// From `--colliders`: the error when given.
    pub(crate) fn from_arg(arg: Option<&str>) -> Result<Colliders, CliError> {
        match arg {
            Some(_) => Err(without_vdb()),
            None => Ok(Colliders::None),
        }
    }

    /// No colliders.
    pub(crate) fn for_frame(
        &self,
        _frame: i64,
        _reach: f32,
    ) -> Result<Vec<Arc<dyn Sdf>>, CliError> {
        Ok(Vec::new())
    }

    /// No collider files.
    pub(crate) fn paths(&self, _frames: &[i64]) -> Vec<PathBuf> {
        Vec::new()
    }
}

/// No level sets or meshes: the error.
pub(crate) fn write_levelset_outputs(
    _targets: LevelSetTargets<'_>,
    _frame: i64,
    _surface: &SurfaceFrame,
    _closure: &Closure,
    _res: &Resolved,
    _inputs: &[&Path],
    _t: &mut OutputTimes,
) -> Result<(), CliError> {
    Err(without_vdb())
}

/// No VDB reader processes in this build: a stop has none to kill.
pub(crate) mod readers {
    /// Kills nothing.
    pub(crate) fn kill_all() -> usize {
        0
    }

    /// Reaps nothing.
    pub(crate) fn kill_and_reap_for_exit() {}
}
