//! The OpenVDB side of the command line (feature `vdb`): reading `.vdb` caches and colliders,
//! writing VDB points, level sets and meshes per frame, and the subcommands `surface`, `info`,
//! `preview`, `convert` plus the hidden `__vdb-worker`.

use super::error::{set_doing, CliError, Exit};
use super::outputs::{Closure, OutputTimes, Outputs, SurfaceOpts};
use super::{init_threads, logging, ParamArgs};
use crate::vdb::mesh;
use crate::vdb::shim::{self, LevelSet, Mesh};
use crate::vdb::worker::ReadError;
use crate::vdb::{self as bridge, WriteError};
use clap::Args;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use upres::io::atomic::{ensure_not_input, write_atomic};
use upres::io::pattern::FramePattern;
use upres::io::ply::{read_coarse_ply, read_surface_ply, write_coarse_ply};
use upres::levelset::{LevelSetSettings, NarrowBand};
use upres::obstacles::{Sdf, Solids};
use upres::Resolved;
use upres::{CoarseFrame, SurfaceFrame};

const IO: &str = "Input/output";
const SURF: &str = "Level set and mesh";

/// A read failure as a CLI error (66 missing, 65 unusable or damaged, 70 internal).
pub fn read_err(e: ReadError) -> CliError {
    let exit = match &e {
        ReadError::Missing(_) | ReadError::Os(_) => Exit::NoInput,
        ReadError::Unusable(_) | ReadError::Corrupt(_) => Exit::DataErr,
        ReadError::Internal(_) => Exit::Software,
    };
    CliError::new(exit, e)
}

/// A write failure as a CLI error (73 cannot create, 74 I/O, 70 for data OpenVDB refused).
pub fn write_err(e: WriteError) -> CliError {
    match e {
        WriteError::Io(e) => CliError::write(e),
        WriteError::Vdb(v) => {
            let exit = match v.status {
                shim::Status::Io => Exit::CantCreat,
                _ => Exit::Software,
            };
            CliError::new(exit, v)
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Inputs

/// Reads one coarse frame from a PLY or a VDB points file (by extension).
pub fn read_coarse_frame(
    path: &Path,
    points_grid: Option<&str>,
    mask: Option<&str>,
) -> Result<CoarseFrame, CliError> {
    if bridge::is_vdb(path) {
        bridge::read_coarse_points(path, points_grid, mask).map_err(read_err)
    } else {
        read_coarse_ply(path, mask).map_err(CliError::read)
    }
}

/// Reads surface points (positions and normals required) from a PLY written by `upres run`
/// or a VDB point grid with `N` (and optionally `rest`, `wave`, `curvature`, `amp`, `id`).
pub fn read_surface_frame(
    path: &Path,
    points_grid: Option<&str>,
) -> Result<SurfaceFrame, CliError> {
    if !bridge::is_vdb(path) {
        return read_surface_ply(path).map_err(CliError::read);
    }
    bridge::read_surface_points(path, points_grid).map_err(read_err)
}

/// Colliders of a run: none, one static level set, or one per frame.
pub enum Colliders {
    /// No VDB collider.
    None,
    /// One file for every frame.
    Static(Arc<dyn Sdf>, PathBuf),
    /// A file per frame.
    PerFrame(FramePattern),
}

impl Colliders {
    /// From `--colliders`: a pattern with a frame token, or one file.
    pub fn from_arg(arg: Option<&str>) -> Result<Colliders, CliError> {
        let Some(a) = arg else {
            return Ok(Colliders::None);
        };
        let pat = FramePattern::parse(a).map_err(CliError::read)?;
        if pat.has_token() {
            return Ok(Colliders::PerFrame(pat));
        }
        let p = PathBuf::from(a);
        require_vdb(&p, "--colliders")?;
        let t = Instant::now();
        let sdf =
            bridge::read_collider(&p, None).map_err(|e| read_err(e).context("--colliders"))?;
        log::info!(
            "static collider {} read in {:.2} s",
            p.display(),
            t.elapsed().as_secs_f64()
        );
        Ok(Colliders::Static(sdf, p))
    }

    /// The colliders of `frame` (empty with none).
    pub fn for_frame(&self, frame: i64) -> Result<Vec<Arc<dyn Sdf>>, CliError> {
        match self {
            Colliders::None => Ok(Vec::new()),
            Colliders::Static(s, _) => Ok(vec![s.clone()]),
            Colliders::PerFrame(p) => {
                let path = p.format(frame);
                require_vdb(&path, "--colliders")?;
                let sdf = bridge::read_collider(&path, None)
                    .map_err(|e| read_err(e).context(format!("frame {frame}: collider")))?;
                Ok(vec![sdf])
            }
        }
    }

    /// The collider files (to keep outputs off them).
    pub fn paths(&self, frames: &[i64]) -> Vec<PathBuf> {
        match self {
            Colliders::PerFrame(p) => frames.iter().map(|&f| p.format(f)).collect(),
            Colliders::Static(_, p) => vec![p.clone()],
            Colliders::None => Vec::new(),
        }
    }
}

fn require_vdb(p: &Path, flag: &str) -> Result<(), CliError> {
    if bridge::is_vdb(p) {
        Ok(())
    } else {
        Err(CliError::usage(format!(
            "{flag} {}: expected a .vdb file",
            p.display()
        )))
    }
}

// ---------------------------------------------------------------------------------------------
// Outputs

/// The level-set and mesh outputs of a frame (see [`Outputs::write`]).
pub fn write_surface_outputs(
    o: &Outputs,
    frame: i64,
    surface: &SurfaceFrame,
    closure: &Closure,
    res: &Resolved,
    inputs: &[&Path],
    t: &mut OutputTimes,
) -> Result<(), CliError> {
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

/// Spheres of the coarse surface: the middle of the band the up-resed surface lives in
/// (between the inner and outer radii r and R), so before and after differ by detail, not
/// by size.
pub fn coarse_radius(res: &Resolved) -> f32 {
    0.5 * (res.inner + res.outer)
}

/// Gaussian passes of [`coarse_surface`].
pub const COARSE_SMOOTH_PASSES: u32 = 1;

/// The coarse particles' surface (grid `coarse`, the demo's "before"), made as an artist makes
/// one from a FLIP cache (VDB from Particles, dilate, erode, smooth): OpenVDB's particle
/// rasterization with spheres of [`coarse_radius`] + λc/4 (λc at the default radii),
/// redistanced and eroded by λc/4 back to the radius (a closing: the dents between particles
/// fill), then one Gaussian pass of its LevelSetFilter.
pub fn coarse_surface(
    positions: &[upres::Vec3],
    res: &Resolved,
    voxel: f32,
    half_width: f32,
) -> Result<LevelSet, shim::VdbError> {
    let dilation = 0.25 * res.lambda_c;
    let radius = coarse_radius(res).max(1.5 * voxel - dilation);
    LevelSet::from_particles_smooth(
        positions,
        radius,
        dilation,
        COARSE_SMOOTH_PASSES,
        voxel as f64,
        half_width,
    )
}

/// Meshes a level set with outward-facing (counter-clockwise seen from outside) faces and
/// outward unit vertex normals.
pub fn mesh_of(ls: &LevelSet, adaptivity: f64) -> Result<Mesh, CliError> {
    let mut m = ls
        .mesh(adaptivity)
        .map_err(|e| CliError::new(Exit::Software, format!("mesh: {e}")))?;
    // OpenVDB's faces wind clockwise seen from outside the level set (inside negative).
    mesh::orient_outward(&mut m);
    Ok(m)
}

/// The level-set settings of a run: `res`'s defaults with the run's obstacles and the
/// frame's colliders, the voxel size and the half-width.
pub fn band_settings(
    res: &Resolved,
    obstacles: &[upres::obstacles::ObstacleSpec],
    colliders: &Solids,
    voxel: f32,
    half_width: f32,
) -> LevelSetSettings {
    LevelSetSettings {
        obstacles: obstacles.to_vec(),
        colliders: colliders.clone(),
        voxel_size: voxel,
        half_width,
        ..LevelSetSettings::from_resolved(res)
    }
}

/// The one call into the level-set construction of the library (`upres::levelset`): the
/// narrow band of the displaced surface, closed with the coarse particles where given.
pub fn build_band(
    surface: &SurfaceFrame,
    coarse: Option<&CoarseFrame>,
    settings: &LevelSetSettings,
) -> Result<NarrowBand, CliError> {
    let mut settings = settings.clone();
    if surface.rest.len() != surface.len() {
        settings.displaced_normals = false;
    }
    let (band, stats) = upres::levelset::build_level_set_with_stats(surface, coarse, &settings)
        .map_err(|e| CliError::engine(e).context("level set"))?;
    log::debug!(
        "level set: {} voxels from {} surface points and {} coarse samples in {:.2} s",
        stats.voxels,
        stats.surface_points,
        stats.coarse_samples,
        stats.seconds_total
    );
    if stats.specks_removed > 0 {
        log::info!(
            "level set: removed {} specks (inside components under half a coarse particle; \
             --keep-specks keeps them)",
            stats.specks_removed
        );
    }
    Ok(band)
}

// ---------------------------------------------------------------------------------------------
// upres surface

/// Arguments of `upres surface`.
#[derive(Args, Debug, Clone)]
#[command(group(clap::ArgGroup::new("surface_outputs").required(true).multiple(true)
    .args(["levelset_out", "mesh_out"])))]
pub struct SurfaceArgs {
    /// Surface point frames with normals: PLY written by `upres run` or VDB points with `N`
    /// (e.g. 'surf/surf.$F4.vdb').
    #[arg(value_name = "POINTS_PATTERN", help_heading = IO)]
    pub input: String,
    /// Output pattern for the level sets (.vdb, grid `surface`).
    #[arg(long, value_name = "PATTERN", help_heading = IO)]
    pub levelset_out: Option<String>,
    /// Output pattern for the meshes (.obj or .ply).
    #[arg(long, value_name = "PATTERN", help_heading = IO)]
    pub mesh_out: Option<String>,
    /// Frames to process (default: every frame found); each frame is independent, so a farm
    /// can run chunks in parallel.
    #[arg(long, short = 'f', value_name = "RANGE", help_heading = IO)]
    pub frames: Option<String>,
    /// Point grid of .vdb inputs (default: the first PointDataGrid).
    #[arg(long, value_name = "NAME", help_heading = IO)]
    pub points_grid: Option<String>,
    /// The coarse particles of the same frames (PLY or VDB points, e.g.
    /// 'flip/flip.$F4.vdb'): they close the surface where it has no points (at obstacles),
    /// as `upres run` does. Without them the surface points must enclose the liquid.
    #[arg(long, value_name = "PATTERN", help_heading = IO)]
    pub coarse: Option<String>,
    /// Voxel size of the level set (default λf/2).
    #[arg(long, value_name = "LEN", help_heading = SURF)]
    pub voxel_size: Option<f32>,
    /// Narrow-band half-width in voxels (default 3).
    #[arg(long, value_name = "N", help_heading = SURF)]
    pub half_width: Option<f32>,
    /// Mesh adaptivity, 0 (uniform) to 1.
    #[arg(long, value_name = "A", default_value_t = 0.0, help_heading = SURF)]
    pub adaptivity: f64,
    /// Keep the level set's specks: inside components smaller than half a coarse particle
    /// (a ball of radius λc/2), which are removed by default.
    #[arg(long, help_heading = SURF)]
    pub keep_specks: bool,
    /// Skip the frames whose outputs all exist and are complete (read back: the level set
    /// by OpenVDB, meshes against their counts), so that a farm chunk re-run after a
    /// preemption only does what is missing.
    #[arg(long, help_heading = IO)]
    pub skip_existing: bool,
    /// Worker threads (default: RAYON_NUM_THREADS, else one per core).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    pub threads: Option<u16>,
    #[command(flatten)]
    pub params: ParamArgs,
}

/// `upres surface`. SIGINT / SIGTERM stop it at the next safe point (before a frame, after
/// reading it, between its outputs); the frame in flight is abandoned.
pub fn surface(a: &SurfaceArgs, quiet: bool) -> Result<(), CliError> {
    super::signals::install();
    let mut done = Vec::new();
    let mut in_flight = None;
    let r = surface_frames_loop(a, quiet, &mut done, &mut in_flight);
    match (r, super::signals::stop_requested()) {
        (Err(_), Some(sig)) => {
            logging::clear_progress();
            upres::io::atomic::remove_all_temporaries();
            let mut parts = vec![match done.last() {
                Some(f) => format!("stopped by {} after frame {f}", super::signals::name(sig)),
                None => format!(
                    "stopped by {} before the first frame was done",
                    super::signals::name(sig)
                ),
            }];
            if !done.is_empty() {
                parts.push(format!(
                    "this run did frames {}",
                    super::run::compact(&done)
                ));
            }
            if let Some(f) = in_flight {
                parts.push(format!("frame {f} was abandoned"));
            }
            parts.push(format!(
                "to do the rest: {}",
                super::run::command_line_with("--skip-existing")
            ));
            Err(CliError::new(
                super::signals::exit_code(sig),
                parts.join("; "),
            ))
        }
        (r, _) => r,
    }
}

fn surface_frames_loop(
    a: &SurfaceArgs,
    quiet: bool,
    done: &mut Vec<i64>,
    in_flight: &mut Option<i64>,
) -> Result<(), CliError> {
    let t_run = Instant::now();
    init_threads(a.threads)?;
    let cp = super::params::build(&a.params)?;
    if !cp.lambda_c_given {
        return Err(CliError::usage(
            "upres surface needs --lambda-c (or lambda_c in the --params file): it sets λf and \
             the default voxel size λf/2",
        ));
    }
    super::params::prevalidate(&cp)?;
    let res = cp
        .params
        .resolve()
        .map_err(|e| CliError::usage(e.to_string()))?;
    let outputs = Outputs::new(
        None,
        a.levelset_out.as_deref(),
        a.mesh_out.as_deref(),
        SurfaceOpts {
            voxel_size: a.voxel_size,
            half_width: a.half_width,
            adaptivity: a.adaptivity,
            coarse_grid: false,
            obstacles: cp.params.obstacles.clone(),
            keep_specks: a.keep_specks,
            measure_offset: false,
        },
    )?;
    let in_pat = FramePattern::parse(&a.input).map_err(CliError::read)?;
    if !in_pat.has_token() {
        return Err(CliError::usage(format!(
            "the input pattern '{in_pat}' has no frame token ($F, $F4, ####, %04d)"
        )));
    }
    let frames = surface_frames(&in_pat, a.frames.as_deref())?;
    let coarse_pat = a
        .coarse
        .as_deref()
        .map(|c| {
            let p = FramePattern::parse(c).map_err(CliError::read)?;
            if !p.has_token() {
                return Err(CliError::usage(format!(
                    "the --coarse pattern '{p}' has no frame token ($F, $F4, ####, %04d)"
                )));
            }
            Ok(p)
        })
        .transpose()?;
    for p in outputs.patterns() {
        super::run::check_outputs(&frames, p)?;
    }
    let coarse_paths: Vec<PathBuf> = coarse_pat
        .iter()
        .flat_map(|p| frames.iter().map(|(f, _)| p.format(*f)))
        .collect();
    let inputs: Vec<&Path> = frames
        .iter()
        .map(|(_, p)| p.as_path())
        .chain(coarse_paths.iter().map(|p| p.as_path()))
        .collect();
    let mut skipped = Vec::new();
    let todo: Vec<&(i64, PathBuf)> = frames
        .iter()
        .filter(|(f, _)| {
            if !a.skip_existing {
                return true;
            }
            for p in outputs.patterns() {
                let out = p.format(*f);
                if let Err(why) = super::complete::check(&out) {
                    if out.exists() {
                        log::warn!(
                            "frame {f}: {} is not complete ({why}): the frame is redone",
                            out.display()
                        );
                    }
                    return true;
                }
            }
            skipped.push(*f);
            false
        })
        .collect();
    if !skipped.is_empty() {
        log::info!(
            "skipping {} frames whose outputs are complete: {}",
            skipped.len(),
            super::run::compact(&skipped)
        );
    }
    super::run::clean_stale(
        todo.iter()
            .flat_map(|(f, _)| outputs.patterns().into_iter().map(move |p| p.format(*f)))
            .collect(),
    );
    let (voxel, hw) = outputs.band_size(&res);
    log::info!("level set: voxel size {voxel}, half-width {hw} voxels");
    let bar = logging::progress(todo.len() as u64, quiet);
    for (f, path) in todo.iter().copied() {
        super::signals::check()?;
        *in_flight = Some(*f);
        set_doing(format!("frame {f} ({})", path.display()));
        let t = Instant::now();
        let s = read_surface_frame(path, a.points_grid.as_deref())
            .map_err(|e| e.context(format!("frame {f}")))?;
        let coarse = coarse_pat
            .as_ref()
            .map(|p| {
                let cp = p.format(*f);
                read_coarse_frame(&cp, None, None)
                    .map_err(|e| e.context(format!("frame {f}: coarse particles {}", cp.display())))
            })
            .transpose()?;
        let read = t.elapsed().as_secs_f64();
        super::signals::check()?;
        let closure = Closure {
            coarse: coarse.as_ref(),
            colliders: &Solids::default(),
        };
        let times = outputs.write(*f, &s, &closure, &res, &inputs)?;
        done.push(*f);
        *in_flight = None;
        log::info!(
            "frame {f}: {} points, read {read:.2} s, level set {:.2} s, mesh {:.2} s, write {:.2} s",
            s.len(),
            times.levelset,
            times.mesh,
            times.write
        );
        bar.inc(1);
    }
    set_doing("");
    logging::clear_progress();
    if !quiet {
        let skipped = if skipped.is_empty() {
            String::new()
        } else {
            format!(" ({} skipped: their outputs were complete)", skipped.len())
        };
        eprintln!(
            "upres: {} frames surfaced{skipped} in {:.2} s ({})",
            todo.len(),
            t_run.elapsed().as_secs_f64(),
            outputs
                .patterns()
                .iter()
                .map(|p| p.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(())
}

/// The frames of `upres surface`: every frame found (gaps allowed: frames are independent),
/// or those of `range`, which must all exist.
fn surface_frames(
    pat: &FramePattern,
    range: Option<&str>,
) -> Result<Vec<(i64, PathBuf)>, CliError> {
    let found = pat
        .discover()
        .map_err(|e| CliError::read(e).context("input"))?;
    let found: std::collections::BTreeMap<i64, PathBuf> = found.into_iter().collect();
    if found.is_empty() {
        return Err(CliError::new(
            Exit::NoInput,
            format!(
                "no input file matches '{pat}' (e.g. {} for frame 1)",
                pat.format(1).display()
            ),
        ));
    }
    let Some(r) = range else {
        return Ok(found.into_iter().collect());
    };
    let r = upres::io::pattern::FrameRange::parse(r).map_err(CliError::read)?;
    r.frames()
        .into_iter()
        .map(|f| {
            found.get(&f).map(|p| (f, p.clone())).ok_or_else(|| {
                CliError::new(
                    Exit::NoInput,
                    format!("frame {f}: {} does not exist", pat.format(f).display()),
                )
            })
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// upres info

/// Arguments of `upres info`.
#[derive(Args, Debug, Clone)]
pub struct InfoArgs {
    /// A .vdb file.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Run OpenVDB's level set diagnostics (tools::checkLevelSet) on level-set grids.
    #[arg(long)]
    pub check: bool,
}

/// A length for display: the shortest decimal of its f32 (voxel sizes are f32 quantities).
fn num(x: f64) -> String {
    format!("{}", x as f32)
}

fn fmt_v3(v: [f64; 3]) -> String {
    if v[0] == v[1] && v[1] == v[2] {
        num(v[0])
    } else {
        format!("({}, {}, {})", num(v[0]), num(v[1]), num(v[2]))
    }
}

/// Text report of a file's grids.
pub fn info_text(path: &Path, grids: &[shim::GridInfo]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{}: {} grid{} (read with OpenVDB {})",
        path.display(),
        grids.len(),
        if grids.len() == 1 { "" } else { "s" },
        shim::openvdb_version()
    );
    for g in grids {
        let kind = if g.points.is_some() {
            "PointDataGrid"
        } else if g.background.is_some() {
            "FloatGrid"
        } else {
            "grid"
        };
        let _ = writeln!(s, "grid '{}': {kind} ({})", g.name, g.grid_type);
        let _ = writeln!(s, "  class: {}", g.grid_class);
        let _ = writeln!(
            s,
            "  voxel size: {}{}, index origin at {}",
            fmt_v3(g.voxel_size),
            if g.linear {
                ""
            } else {
                " (non-linear transform)"
            },
            format_args!(
                "({}, {}, {})",
                num(g.origin[0]),
                num(g.origin[1]),
                num(g.origin[2])
            )
        );
        match g.bbox {
            Some((lo, hi)) => {
                let _ = writeln!(
                    s,
                    "  active voxels: {} in index box [{}, {}, {}] .. [{}, {}, {}]",
                    g.active_voxels, lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
                );
            }
            None => {
                let _ = writeln!(s, "  active voxels: 0 (empty)");
            }
        }
        if let Some(b) = g.background {
            let _ = writeln!(s, "  background: {b}");
        }
        if let Some(n) = g.points {
            let _ = writeln!(s, "  points: {n}");
            for a in &g.attributes {
                let _ = writeln!(
                    s,
                    "  attribute {:<12} {:<8} codec {}{}",
                    a.name,
                    a.value_type,
                    a.codec,
                    match a.kind {
                        shim::AttrKind::Other => " (not readable by upres)",
                        shim::AttrKind::Skipped => {
                            " (skipped: a codec OpenVDB does not know, not read)"
                        }
                        _ => "",
                    }
                );
            }
            let has = |n: &str| g.attributes.iter().any(|a| a.name == n);
            if !has("v") && has(crate::vdb::worker::BLENDER_VELOCITY) {
                let _ = writeln!(
                    s,
                    "  Blender liquid cache: velocities '{}' in mantaflow units, read as \
                     world units per second (x voxel size x 2.5); λc = the voxel size {}",
                    crate::vdb::worker::BLENDER_VELOCITY,
                    num(g.voxel_size[0])
                );
            }
        }
        if let Some(c) = &g.levelset_check {
            let _ = writeln!(
                s,
                "  level set check: {}",
                if c.is_empty() { "valid" } else { c.as_str() }
            );
        }
        let _ = writeln!(s, "  memory: {:.1} MB", g.memory_bytes as f64 / 1e6);
    }
    s
}

/// `upres info`.
pub fn info(a: &InfoArgs) -> Result<(), CliError> {
    require_vdb(&a.file, "upres info")?;
    let grids = crate::vdb::worker::read_info(&a.file, a.check).map_err(read_err)?;
    if a.json {
        let j = serde_json::json!({ "file": a.file, "grids": grids });
        println!(
            "{}",
            serde_json::to_string_pretty(&j).map_err(|e| CliError::new(Exit::Software, e))?
        );
    } else {
        print!("{}", info_text(&a.file, &grids));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// upres preview

const CAMERA: &str = "Camera";

/// The camera options of `upres preview` and `upres demo`.
#[derive(Args, Debug, Clone, Default)]
pub struct CameraArgs {
    /// Camera position, world units (default: in front, to the right and above, far enough
    /// to show the whole surface).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_point, allow_hyphen_values = true,
          help_heading = CAMERA)]
    pub eye: Option<[f64; 3]>,
    /// The point the camera looks at (default: the centre of the surface's bounding box).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_point, allow_hyphen_values = true,
          help_heading = CAMERA)]
    pub look_at: Option<[f64; 3]>,
    /// Horizontal field of view in degrees, between 1 and 170 (default 44.8, a 50 mm lens on
    /// a 35 mm back).
    #[arg(long, value_name = "DEG", value_parser = parse_fov, help_heading = CAMERA)]
    pub fov: Option<f64>,
}

impl CameraArgs {
    /// The camera, checked: the eye and the look-at point must differ.
    pub fn camera(&self) -> Result<shim::Camera, CliError> {
        if let (Some(e), Some(l)) = (self.eye, self.look_at) {
            if e == l {
                return Err(CliError::usage(format!(
                    "--eye and --look-at are the same point ({},{},{}): the camera needs a \
                     direction to look in",
                    e[0], e[1], e[2]
                )));
            }
        }
        Ok(shim::Camera {
            eye: self.eye,
            look_at: self.look_at,
            fov: self.fov,
        })
    }
}

/// Parses "X,Y,Z" (three finite numbers).
fn parse_point(s: &str) -> Result<[f64; 3], String> {
    let bad = || format!("expected three finite numbers X,Y,Z (e.g. 0.5,0.2,-1), got '{s}'");
    let v: Vec<f64> = s
        .split(',')
        .map(|c| c.trim().parse::<f64>().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([x, y, z]),
        _ => Err(bad()),
    }
}

/// Parses a field of view in degrees, within (1, 170).
fn parse_fov(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(f) if f.is_finite() && f > 1.0 && f < 170.0 => Ok(f),
        _ => Err(format!(
            "expected a field of view in degrees between 1 and 170 (exclusive), got '{s}'"
        )),
    }
}

/// Arguments of `upres preview`.
#[derive(Args, Debug, Clone)]
pub struct PreviewArgs {
    /// A .vdb file with a level set.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// Output PNG.
    #[arg(long, short = 'o', value_name = "PNG")]
    pub out: PathBuf,
    /// Level set grid to render (default: `surface`, else the first level set).
    #[arg(long, value_name = "NAME")]
    pub grid: Option<String>,
    /// Image size.
    #[arg(long, value_name = "WxH", default_value = "640x480")]
    pub size: String,
    #[command(flatten)]
    pub camera: CameraArgs,
}

/// Parses "WxH".
pub fn parse_size(s: &str) -> Result<(u32, u32), CliError> {
    let bad = || {
        CliError::usage(format!(
            "--size '{s}': expected WIDTHxHEIGHT, e.g. 640x480, each between 1 and 16384"
        ))
    };
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    if !(1..=16384).contains(&w) || !(1..=16384).contains(&h) {
        return Err(bad());
    }
    Ok((w, h))
}

/// Encodes RGB8 rows as a PNG file, atomically.
pub fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), CliError> {
    write_atomic(path, |w| {
        let mut enc = png::Encoder::new(w, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc
            .write_header()
            .map_err(|e| CliError::new(Exit::IoErr, format!("{}: {e}", path.display())))?;
        wr.write_image_data(rgb)
            .map_err(|e| CliError::new(Exit::IoErr, format!("{}: {e}", path.display())))?;
        wr.finish()
            .map_err(|e| CliError::new(Exit::IoErr, format!("{}: {e}", path.display())))
    })
}

impl From<upres::io::IoError> for CliError {
    fn from(e: upres::io::IoError) -> Self {
        CliError::write(e)
    }
}

/// `upres preview`.
pub fn preview(a: &PreviewArgs, quiet: bool) -> Result<(), CliError> {
    let (w, h) = parse_size(&a.size)?;
    let camera = a.camera.camera()?;
    require_vdb(&a.file, "upres preview")?;
    let ext = a.out.extension().and_then(|e| e.to_str()).unwrap_or("");
    if !ext.eq_ignore_ascii_case("png") {
        return Err(CliError::usage(format!(
            "-o {}: the preview is a PNG file (.png)",
            a.out.display()
        )));
    }
    ensure_not_input(&a.out, [&a.file]).map_err(CliError::write)?;
    let t = Instant::now();
    let (grid, rgb) =
        crate::vdb::worker::render(&a.file, a.grid.as_deref(), w, h, &camera).map_err(read_err)?;
    write_png(&a.out, w, h, &rgb)?;
    if !quiet {
        eprintln!(
            "upres: rendered grid '{grid}' of {} to {} ({w}x{h}) in {:.2} s",
            a.file.display(),
            a.out.display(),
            t.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// upres convert

/// Arguments of `upres convert`.
#[derive(Args, Debug, Clone)]
pub struct ConvertArgs {
    /// Particle file (.ply with x y z [vx vy vz] [id], or .vdb points with P [v] [id]).
    #[arg(value_name = "IN")]
    pub input: PathBuf,
    /// Output (.ply or .vdb): the same particles, P/v/id (VDB: grid `points`, P fxpt16).
    #[arg(value_name = "OUT")]
    pub output: PathBuf,
    /// Point grid of a .vdb input (default: the first PointDataGrid).
    #[arg(long, value_name = "NAME")]
    pub points_grid: Option<String>,
}

/// `upres convert`.
pub fn convert(a: &ConvertArgs, quiet: bool) -> Result<(), CliError> {
    let out_ext = a
        .output
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase());
    if !matches!(out_ext.as_deref(), Some("ply" | "vdb")) {
        return Err(CliError::usage(format!(
            "{}: the output must end in .ply or .vdb",
            a.output.display()
        )));
    }
    ensure_not_input(&a.output, [&a.input]).map_err(CliError::write)?;
    let t = Instant::now();
    let c = read_coarse_frame(&a.input, a.points_grid.as_deref(), None)?;
    let read = t.elapsed().as_secs_f64();
    if bridge::is_vdb(&a.output) {
        bridge::write_coarse_points(&a.output, &c, bridge::standard_meta(None))
            .map_err(write_err)?;
    } else {
        write_coarse_ply(&a.output, &c).map_err(CliError::write)?;
    }
    if !quiet {
        let total = t.elapsed().as_secs_f64();
        eprintln!(
            "upres: {} particles from {} to {} in {total:.3} s (read {read:.3} s, write {:.3} s)",
            c.len(),
            a.input.display(),
            a.output.display(),
            total - read
        );
    }
    Ok(())
}
