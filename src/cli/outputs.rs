//! The per-frame outputs of `upres run` and `upres surface`: surface points (PLY, or VDB
//! points), level set (VDB) and mesh (OBJ / PLY). VDB outputs need the `vdb` feature.

// Without the `vdb` feature only the PLY points output is used.
#![cfg_attr(not(feature = "vdb"), allow(dead_code))]

use super::error::CliError;
use std::path::Path;
use std::time::Instant;
use upres::io::atomic::ensure_not_input;
use upres::io::pattern::FramePattern;
use upres::io::ply::write_surface_ply;
use upres::obstacles::Solids;
use upres::Resolved;
use upres::{CoarseFrame, SurfaceFrame};

/// True when `path` names a `.vdb` file (case-insensitive extension).
pub(crate) fn is_vdb(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("vdb"))
}

/// The error for VDB options in a build without the `vdb` feature.
#[cfg(not(feature = "vdb"))]
pub(crate) fn without_vdb() -> CliError {
    CliError::new(
        super::error::Exit::Usage,
        "this upres was built without OpenVDB support (cargo feature `vdb`): .vdb inputs and \
         outputs, --levelset-out, --mesh-out and --colliders are not available",
    )
}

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
    fn check(&self) -> Result<(), CliError> {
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
}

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
        #[cfg(not(feature = "vdb"))]
        {
            let vdb_points = points_out.is_some_and(|p| is_vdb(Path::new(p)));
            if vdb_points || levelset_out.is_some() || mesh_out.is_some() {
                return Err(without_vdb());
            }
        }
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
            if is_vdb(&out) {
                #[cfg(feature = "vdb")]
                crate::vdb::write_surface_points(
                    &out,
                    surface,
                    crate::vdb::standard_meta(Some(frame)),
                )
                .map_err(|e| ctx(super::vdb::write_err(e)))?;
            } else {
                write_surface_ply(&out, surface).map_err(|e| ctx(CliError::write(e)))?;
            }
            t.points = t0.elapsed().as_secs_f64();
        }
        if self.needs_levelset() {
            // A safe point for SIGINT / SIGTERM (the frame is abandoned).
            super::signals::check()?;
            #[cfg(feature = "vdb")]
            write_surface_outputs(self, frame, surface, closure, res, inputs, &mut t)?;
            #[cfg(not(feature = "vdb"))]
            let _ = (closure, res);
        }
        Ok(t)
    }

    /// Voxel size and half-width in use.
    pub(crate) fn band_size(&self, res: &Resolved) -> (f32, f32) {
        (
            self.opts.voxel_size.unwrap_or(0.5 * res.lambda_f),
            self.opts.half_width.unwrap_or(3.0),
        )
    }
}

#[cfg(feature = "vdb")]
/// The level-set and mesh outputs of a frame (see [`Outputs::write`]).
pub(crate) fn write_surface_outputs(
    o: &Outputs,
    frame: i64,
    surface: &SurfaceFrame,
    closure: &Closure,
    res: &Resolved,
    inputs: &[&Path],
    t: &mut OutputTimes,
) -> Result<(), CliError> {
    use super::error::Exit;
    use super::vdb::{band_settings, build_band, coarse_surface, mesh_of, write_err};
    use crate::vdb::{self as bridge, mesh, shim::LevelSet};
    use upres::levelset::LevelSetSettings;
    let ctx = |e: CliError| e.context(format!("frame {frame}"));
    let t0 = Instant::now();
    let (voxel, half_width) = o.band_size(res);
    let settings = LevelSetSettings {
        keep_specks: o.opts.keep_specks,
        ..band_settings(res, &o.opts.obstacles, closure.colliders, voxel, half_width)
    };
    let band = build_band(surface, closure.coarse, &settings).map_err(ctx)?;
    if o.opts.measure_offset {
        t.surface_offset = closure.coarse.filter(|c| !c.is_empty()).map(|c| {
            upres::qa::surface_offset(&band, c, res.lambda_c, &o.opts.obstacles, closure.colliders)
        });
    }
    let t_grid = Instant::now();
    let mut ls = LevelSet::from_band(voxel as f64, band.background, &band.coords, &band.values)
        .map_err(|e| ctx(CliError::new(Exit::Software, format!("level set: {e}"))))?;
    log::debug!(
        "frame {frame}: band {:.2} s, OpenVDB grid (set voxels, flood fill, prune) {:.2} s",
        t_grid.duration_since(t0).as_secs_f64(),
        t_grid.elapsed().as_secs_f64()
    );
    ls.set_meta("upres_half_width", &half_width.to_string())
        .map_err(|e| ctx(CliError::new(Exit::Software, e)))?;
    t.levelset = t0.elapsed().as_secs_f64();
    // Safe points for SIGINT / SIGTERM (the frame is abandoned).
    super::signals::check()?;
    if let Some(p) = &o.levelset {
        let out = p.format(frame);
        let t1 = Instant::now();
        ensure_not_input(&out, inputs.iter().copied()).map_err(|e| ctx(CliError::write(e)))?;
        let coarse_ls = match closure.coarse.filter(|_| o.opts.coarse_grid) {
            Some(c) if !c.is_empty() => Some(
                coarse_surface(&c.positions, res, voxel, half_width).map_err(|e| {
                    ctx(CliError::new(
                        Exit::Software,
                        format!("coarse level set: {e}"),
                    ))
                })?,
            ),
            _ => None,
        };
        let mut grids = vec![&ls];
        if let Some(c) = &coarse_ls {
            grids.push(c);
        }
        bridge::write_levelsets(&out, &grids, &bridge::standard_meta(Some(frame)))
            .map_err(|e| ctx(write_err(e)))?;
        t.write += t1.elapsed().as_secs_f64();
        log::debug!(
            "frame {frame}: level set file {:.2} s",
            t1.elapsed().as_secs_f64()
        );
    }
    if let Some(p) = &o.mesh {
        super::signals::check()?;
        let out = p.format(frame);
        let t1 = Instant::now();
        ensure_not_input(&out, inputs.iter().copied()).map_err(|e| ctx(CliError::write(e)))?;
        let m = mesh_of(&ls, o.opts.adaptivity).map_err(ctx)?;
        t.mesh = t1.elapsed().as_secs_f64();
        let t2 = Instant::now();
        mesh::write_mesh(&out, &m).map_err(|e| ctx(CliError::write(e)))?;
        t.write += t2.elapsed().as_secs_f64();
        log::debug!(
            "frame {frame}: mesh {} vertices, {} quads, {} triangles: volumeToMesh {:.2} s, \
             file {:.2} s",
            m.positions.len(),
            m.quads.len(),
            m.tris.len(),
            t.mesh,
            t2.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
