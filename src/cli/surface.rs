//! `upres surface` (feature `vdb`): level sets and meshes of surface point frames, written by
//! `upres run` or another tool.

use super::error::{set_doing, CliError, Exit};
use super::formats;
use super::outputs::Outputs;
use super::params::CliParams;
use super::surfacing::{Closure, SurfaceOpts};
use super::{init_threads, logging, ParamArgs};
use clap::Args;
use std::path::{Path, PathBuf};
use std::time::Instant;
use upres::io::pattern::FramePattern;
use upres::obstacles::Solids;
use upres::{CoarseFrame, Resolved, SurfaceFrame};

const IO: &str = "Input/output";
const SURF: &str = "Level set and mesh";

/// Arguments of `upres surface`.
#[derive(Args, Debug, Clone)]
#[command(group(clap::ArgGroup::new("surface_outputs").required(true).multiple(true)
    .args(["levelset_out", "mesh_out"])))]
pub(crate) struct SurfaceArgs {
    /// Surface point frames with normals: PLY written by `upres run` or VDB points with `N`
    /// (e.g. 'surf/surf.$F4.vdb').
    #[arg(value_name = "POINTS_PATTERN", help_heading = IO)]
    pub(crate) input: String,
    /// Output pattern for the level sets (.vdb, grid `surface`).
    #[arg(long, value_name = "PATTERN", help_heading = IO)]
    pub(crate) levelset_out: Option<String>,
    /// Output pattern for the meshes (.obj or .ply).
    #[arg(long, value_name = "PATTERN", help_heading = IO)]
    pub(crate) mesh_out: Option<String>,
    /// Frames to process (default: every frame found); each frame is independent, so a farm
    /// can run chunks in parallel.
    #[arg(long, short = 'f', value_name = "RANGE", help_heading = IO)]
    pub(crate) frames: Option<String>,
    /// Point grid of .vdb inputs (default: the first PointDataGrid).
    #[arg(long, value_name = "NAME", help_heading = IO)]
    pub(crate) points_grid: Option<String>,
    /// The coarse particles of the same frames (PLY or VDB points, e.g.
    /// 'flip/flip.$F4.vdb'): they close the surface where it has no points (at obstacles),
    /// as `upres run` does. Without them the surface points must enclose the liquid.
    #[arg(long, value_name = "PATTERN", help_heading = IO)]
    pub(crate) coarse: Option<String>,
    /// Voxel size of the level set (default λf/2).
    #[arg(long, value_name = "LEN", help_heading = SURF)]
    pub(crate) voxel_size: Option<f32>,
    /// Narrow-band half-width in voxels (default 3).
    #[arg(long, value_name = "N", help_heading = SURF)]
    pub(crate) half_width: Option<f32>,
    /// Mesh adaptivity, 0 (uniform) to 1.
    #[arg(long, value_name = "A", default_value_t = 0.0, help_heading = SURF)]
    pub(crate) adaptivity: f64,
    /// Keep the level set's specks: inside components smaller than half a coarse particle
    /// (a ball of radius λc/2), which are removed by default.
    #[arg(long, help_heading = SURF)]
    pub(crate) keep_specks: bool,
    /// Skip the frames whose outputs all exist and are complete (read back: the level set
    /// by OpenVDB, meshes against their counts), so that a farm chunk re-run after a
    /// preemption only does what is missing.
    #[arg(long, help_heading = IO)]
    pub(crate) skip_existing: bool,
    /// Worker threads (default: RAYON_NUM_THREADS, else one per core).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    pub(crate) threads: Option<u16>,
    #[command(flatten)]
    pub(crate) params: ParamArgs,
}

/// `upres surface`. SIGINT / SIGTERM stop it at the next safe point (before a frame, after
/// reading it, between its outputs); the frame in flight is abandoned.
pub(crate) fn surface(a: &SurfaceArgs, quiet: bool) -> Result<(), CliError> {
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
                    super::frames::compact(&done)
                ));
            }
            if let Some(f) = in_flight {
                parts.push(format!("frame {f} was abandoned"));
            }
            parts.push(format!(
                "to do the rest: {}",
                super::frames::command_line_with("--skip-existing")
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
    let (cp, res) = parameters(a)?;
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
    let in_pat = with_token(&a.input, "input")?;
    let frames = surface_frames(&in_pat, a.frames.as_deref())?;
    let coarse_pat = a
        .coarse
        .as_deref()
        .map(|c| with_token(c, "--coarse"))
        .transpose()?;
    for p in outputs.patterns() {
        super::frames::check_outputs(&frames, p)?;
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
    let (todo, skipped) = frames_to_do(&frames, &outputs, a.skip_existing);
    super::frames::clean_stale(
        todo.iter()
            .flat_map(|(f, _)| outputs.patterns().into_iter().map(move |p| p.format(*f)))
            .collect(),
    );
    let (voxel, hw) = outputs.opts.band_size(&res);
    log::info!("level set: voxel size {voxel}, half-width {hw} voxels");
    let bar = logging::progress(todo.len() as u64, quiet);
    for (f, path) in todo.iter().copied() {
        super::signals::check()?;
        *in_flight = Some(*f);
        set_doing(format!("frame {f} ({})", path.display()));
        let t = Instant::now();
        let (s, coarse) = read_frame(*f, path, coarse_pat.as_ref(), a.points_grid.as_deref())?;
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
        print_summary(todo.len(), skipped.len(), t_run, &outputs);
    }
    Ok(())
}

/// The parameters of `upres surface`, which needs λc, resolved.
fn parameters(a: &SurfaceArgs) -> Result<(CliParams, Resolved), CliError> {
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
    Ok((cp, res))
}

/// The frame pattern `arg` (`what`: "input" or "--coarse"), which must have a frame token.
fn with_token(arg: &str, what: &str) -> Result<FramePattern, CliError> {
    let p = FramePattern::parse(arg).map_err(CliError::read)?;
    if !p.has_token() {
        return Err(CliError::usage(format!(
            "the {what} pattern '{p}' has no frame token ($F, $F4, ####, %04d)"
        )));
    }
    Ok(p)
}

/// The frames to surface, and those skipped with `--skip-existing` because all their
/// outputs are complete.
fn frames_to_do<'f>(
    frames: &'f [(i64, PathBuf)],
    outputs: &Outputs,
    skip_existing: bool,
) -> (Vec<&'f (i64, PathBuf)>, Vec<i64>) {
    let mut skipped = Vec::new();
    let todo: Vec<&(i64, PathBuf)> = frames
        .iter()
        .filter(|(f, _)| {
            if !skip_existing {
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
            super::frames::compact(&skipped)
        );
    }
    (todo, skipped)
}

/// Frame `f`'s surface points (`path`) and, with `--coarse`, its coarse particles.
fn read_frame(
    f: i64,
    path: &Path,
    coarse_pat: Option<&FramePattern>,
    points_grid: Option<&str>,
) -> Result<(SurfaceFrame, Option<CoarseFrame>), CliError> {
    let s = formats::for_path(path)
        .and_then(|fmt| fmt.read_surface(path, points_grid))
        .map_err(|e| e.context(format!("frame {f}")))?;
    let coarse = coarse_pat
        .map(|p| {
            let cp = p.format(f);
            formats::for_path(&cp)
                .and_then(|fmt| fmt.read_coarse(&cp, None, None))
                .map_err(|e| e.context(format!("frame {f}: coarse particles {}", cp.display())))
        })
        .transpose()?;
    Ok((s, coarse))
}

/// The closing line: frames surfaced (and skipped), the time, the output patterns.
fn print_summary(done: usize, skipped: usize, t_run: Instant, outputs: &Outputs) {
    let skipped = if skipped == 0 {
        String::new()
    } else {
        format!(" ({skipped} skipped: their outputs were complete)")
    };
    eprintln!(
        "upres: {done} frames surfaced{skipped} in {:.2} s ({})",
        t_run.elapsed().as_secs_f64(),
        outputs
            .patterns()
            .iter()
            .map(|p| p.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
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
