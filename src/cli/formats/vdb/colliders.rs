//! The `--colliders` of a run: FloatGrid level sets read as obstacles.

use super::errors::{read_err, require_vdb};
use crate::cli::error::CliError;
use crate::vdb as bridge;
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};
use std::time::Instant;
use upres::io::pattern::FramePattern;
use upres::obstacles::Sdf;

/// Colliders of a run: none, one static level set, or one per frame.
pub(crate) enum Colliders {
    /// No VDB collider.
    None,
    /// One file for every frame (read on the first frame, once the reach is known).
    Static(PathBuf, OnceLock<Arc<dyn Sdf>>),
    /// A file per frame.
    PerFrame(FramePattern),
}

impl Colliders {
    /// From `--colliders`: a pattern with a frame token, or one file.
    pub(crate) fn from_arg(arg: Option<&str>) -> Result<Colliders, CliError> {
        let Some(a) = arg else {
            return Ok(Colliders::None);
        };
        let pat = FramePattern::parse(a).map_err(CliError::read)?;
        if pat.has_token() {
            return Ok(Colliders::PerFrame(pat));
        }
        let p = PathBuf::from(a);
        require_vdb(&p, "--colliders")?;
        Ok(Colliders::Static(p, OnceLock::new()))
    }

    /// The colliders of `frame` (empty with none), their distances known up to `reach` (world
    /// units) from their surface (see [`bridge::read_collider`]).
    pub(crate) fn for_frame(&self, frame: i64, reach: f32) -> Result<Vec<Arc<dyn Sdf>>, CliError> {
        match self {
            Colliders::None => Ok(Vec::new()),
            Colliders::Static(p, read) => {
                if let Some(s) = read.get() {
                    return Ok(vec![s.clone()]);
                }
                let t = Instant::now();
                let sdf = bridge::read_collider(p, None, reach)
                    .map_err(|e| read_err(e).context("--colliders"))?;
                log::info!(
                    "static collider {} read in {:.2} s",
                    p.display(),
                    t.elapsed().as_secs_f64()
                );
                Ok(vec![read.get_or_init(|| sdf).clone()])
            }
            Colliders::PerFrame(p) => {
                let path = p.format(frame);
                require_vdb(&path, "--colliders")?;
                let sdf = bridge::read_collider(&path, None, reach)
                    .map_err(|e| read_err(e).context(format!("frame {frame}: collider")))?;
                Ok(vec![sdf])
            }
        }
    }

    /// The collider files (to keep outputs off them).
    pub(crate) fn paths(&self, frames: &[i64]) -> Vec<PathBuf> {
        match self {
            Colliders::PerFrame(p) => frames.iter().map(|&f| p.format(f)).collect(),
            Colliders::Static(p, _) => vec![p.clone()],
            Colliders::None => Vec::new(),
        }
    }
}
