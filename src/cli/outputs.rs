//! The per-frame outputs of `upres run` and `upres surface`: surface points (PLY, or VDB
//! points), level set (VDB) and mesh (OBJ / PLY). VDB outputs need the `vdb` feature.

use super::error::CliError;
use super::formats::{self, is_vdb, vdb};
use super::surfacing::{Closure, LevelSetTargets, OutputTimes, SurfaceOpts};
use std::path::Path;
use std::time::Instant;
use upres::io::atomic::ensure_not_input;
use upres::io::pattern::FramePattern;
use upres::Resolved;
use upres::SurfaceFrame;

/// The per-frame outputs: surface points (PLY or VDB), level set (VDB), mesh (OBJ / PLY).
pub(crate) struct Outputs {
    /// `--points-out`.
    pub(crate) points: Option<FramePattern>,
    /// `--levelset-out`.
    pub(crate) levelset: Option<FramePattern>,
    /// `--mesh-out`.
    pub(crate) mesh: Option<FramePattern>,
    /// Level set and mesh settings.
    pub(crate) opts: SurfaceOpts,
}

fn pattern(flag: &str, s: Option<&str>, exts: &[&str]) -> Result<Option<FramePattern>, CliError> {
    let Some(s) = s else { return Ok(None) };
    let p = FramePattern::parse(s).map_err(CliError::read)?;
    if !p.has_token() {
        return Err(CliError::usage(format!(
            "the output pattern '{p}' of {flag} has no frame token ($F, $F4, ####, %04d): every \
             frame would overwrite the same file"
        )));
    }
    let ext = Path::new(p.as_str())
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    if !exts.contains(&ext.as_str()) {
        return Err(CliError::usage(format!(
            "{flag} '{p}': the file name must end in {}",
            exts.iter()
                .map(|e| format!(".{e}"))
                .collect::<Vec<_>>()
                .join(" or ")
        )));
    }
    Ok(Some(p))
}

impl Outputs {
    /// From the options of `run` (or `surface`, without points).
    pub(crate) fn new(
        points_out: Option<&str>,
        levelset_out: Option<&str>,
        mesh_out: Option<&str>,
        opts: SurfaceOpts,
    ) -> Result<Outputs, CliError> {
        opts.check()?;
        let vdb_points = points_out.is_some_and(|p| is_vdb(Path::new(p)));
        vdb::ensure_supported(vdb_points || levelset_out.is_some() || mesh_out.is_some())?;
        let o = Outputs {
            points: pattern("--points-out", points_out, &["ply", "vdb"])?,
            levelset: pattern("--levelset-out", levelset_out, &["vdb"])?,
            mesh: pattern("--mesh-out", mesh_out, &["obj", "ply"])?,
            opts,
        };
        let all = o.patterns();
        for (i, a) in all.iter().enumerate() {
            for b in &all[i + 1..] {
                if a.as_str() == b.as_str() {
                    return Err(CliError::usage(format!(
                        "two outputs use the same pattern '{a}'"
                    )));
                }
            }
        }
        if all.is_empty() {
            return Err(CliError::usage(
                "no output: give --points-out, --levelset-out or --mesh-out",
            ));
        }
        if o.opts.coarse_grid && o.levelset.is_none() {
            return Err(CliError::usage(
                "--coarse-grid adds a grid to the --levelset-out files: give --levelset-out",
            ));
        }
        if o.needs_levelset() && o.opts.half_width.is_some_and(|h| h < 3.0) {
            log::warn!(
                "--half-width below 3 voxels: OpenVDB's level set tools (and its \
                 checkLevelSet diagnostics) expect at least 3"
            );
        }
        Ok(o)
    }

    /// The output patterns in use.
    pub(crate) fn patterns(&self) -> Vec<&FramePattern> {
        [&self.points, &self.levelset, &self.mesh]
            .into_iter()
            .flatten()
            .collect()
    }

    /// True when a level set is needed (level set or mesh output).
    pub(crate) fn needs_levelset(&self) -> bool {
        self.levelset.is_some() || self.mesh.is_some()
    }

    /// Writes the outputs of `frame`; the level set is closed and cut by `closure`; `inputs`
    /// are never overwritten.
    pub(crate) fn write(
        &self,
        frame: i64,
        surface: &SurfaceFrame,
        closure: &Closure,
        res: &Resolved,
        inputs: &[&Path],
    ) -> Result<OutputTimes, CliError> {
        let mut t = OutputTimes::default();
        let ctx = |e: CliError| e.context(format!("frame {frame}"));
        if let Some(p) = &self.points {
            let out = p.format(frame);
            let t0 = Instant::now();
            ensure_not_input(&out, inputs.iter().copied()).map_err(|e| ctx(CliError::write(e)))?;
            formats::for_path(&out)?
                .write_surface(&out, surface, frame)
                .map_err(ctx)?;
            t.points = t0.elapsed().as_secs_f64();
        }
        if self.needs_levelset() {
            // A safe point for SIGINT / SIGTERM (the frame is abandoned).
            super::signals::check()?;
            let targets = LevelSetTargets {
                levelset: self.levelset.as_ref(),
                mesh: self.mesh.as_ref(),
                opts: &self.opts,
            };
            vdb::write_levelset_outputs(targets, frame, surface, closure, res, inputs, &mut t)?;
        }
        Ok(t)
    }
}
