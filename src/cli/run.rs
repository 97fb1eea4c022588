//! `upres run`: the frame loop with discovery, validation, λc
//! estimation, checkpoints, resume, progress and per-frame summary lines.

use super::error::{set_doing, CliError, Exit};
use super::estimate::estimate_lambda_c;
use super::formats::{self, vdb};
use super::frames::{check_outputs, clean_stale, command_line_with, compact};
use super::outputs::Outputs;
use super::params::{build, diff, prevalidate, CliParams};
use super::surfacing::{Closure, SurfaceOpts};
use super::{init_threads, logging, signals, RunArgs};
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::Instant;
use upres::io::pattern::{FramePattern, FrameRange};
use upres::{state, CoarseFrame, Engine, Params, State};

/// What a run did.
#[derive(Clone, Debug, Default)]
pub(crate) struct RunSummary {
    /// Frames processed by this invocation.
    pub(crate) frames_done: usize,
    /// Frames skipped because a checkpoint covered them.
    pub(crate) frames_skipped: usize,
    /// Surface points of the last frame.
    pub(crate) last_surface_points: usize,
    /// Wall-clock seconds.
    pub(crate) seconds: f64,
}

/// The checkpoint file of `frame` in `dir`: `state.<frame, 6 digits>.upst`.
pub(crate) fn checkpoint_path(dir: &Path, frame: i64) -> PathBuf {
    let sign = if frame < 0 { "-" } else { "" };
    dir.join(format!("state.{sign}{:06}.upst", frame.unsigned_abs()))
}

/// The checkpoints in `dir`, sorted by frame.
pub(crate) fn list_checkpoints(dir: &Path) -> Vec<(i64, PathBuf)> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<(i64, PathBuf)> = rd
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name();
            let name = name.to_str()?;
            let mid = name.strip_prefix("state.")?.strip_suffix(".upst")?;
            let f: i64 = mid.parse().ok()?;
            (checkpoint_path(dir, f).file_name()? == name).then(|| (f, e.path()))
        })
        .collect();
    v.sort();
    v
}

/// After the checkpoint of `frame` was written: removes checkpoints of later frames (left by an
/// earlier run with another history) and, with `keep`, all but the newest `keep` up to `frame`
/// (without, every frame's checkpoint stays).
fn prune_checkpoints(dir: &Path, frame: i64, keep: Option<usize>) {
    let all = list_checkpoints(dir);
    let upto = all.iter().filter(|(f, _)| *f <= frame).count();
    for (k, (f, p)) in all.iter().enumerate() {
        if *f > frame || keep.is_some_and(|n| k + n < upto) {
            match std::fs::remove_file(p) {
                Ok(()) => log::debug!("removed old checkpoint {}", p.display()),
                Err(e) => log::warn!("cannot remove old checkpoint {}: {e}", p.display()),
            }
        }
    }
}

fn frame_ctx(frame: i64, path: &Path) -> String {
    format!("frame {frame} ({})", path.display())
}

/// Reads one coarse frame (PLY, or VDB points from grid `points_grid`); errors name the frame
/// and the file.
fn read_frame(frame: i64, path: &Path, a: &RunArgs) -> Result<CoarseFrame, CliError> {
    set_doing(frame_ctx(frame, path));
    let (mask, points_grid) = (a.mask_attr.as_deref(), a.vdb.points_grid.as_deref());
    let mut c = formats::for_path(path)?
        .read_coarse(path, points_grid, mask)
        .map_err(|e| e.context(format!("frame {frame}")))?;
    if let (Some(k), Some(v)) = (a.velocity_scale, c.velocities.as_mut()) {
        v.iter_mut().for_each(|x| *x *= k);
    }
    Ok(c)
}

/// The frames to process with their input paths.
fn select_frames(
    pattern: &FramePattern,
    range: Option<&str>,
) -> Result<Vec<(i64, PathBuf)>, CliError> {
    let range = range
        .map(FrameRange::parse)
        .transpose()
        .map_err(CliError::read)?;
    let found = pattern.discover().map_err(|e| {
        let c = CliError::read(e);
        if c.exit == Exit::IoErr || c.exit == Exit::NoInput {
            CliError {
                exit: Exit::NoInput,
                error: c.error,
            }
        } else {
            c
        }
    })?;
    if found.is_empty() {
        return Err(CliError::new(
            Exit::NoInput,
            format!(
                "no input file matches '{pattern}' (e.g. {} for frame 1)",
                pattern.format(1).display()
            ),
        ));
    }
    let found: BTreeMap<i64, PathBuf> = found.into_iter().collect();
    let wanted: Vec<i64> = match &range {
        Some(r) => r.frames(),
        None => {
            let (a, b) = (
                *found.keys().next().unwrap_or(&0),
                *found.keys().next_back().unwrap_or(&0),
            );
            (a..=b).collect()
        }
    };
    let missing: Vec<i64> = wanted
        .iter()
        .copied()
        .filter(|f| !found.contains_key(f))
        .collect();
    if !missing.is_empty() {
        let first = missing[0];
        let what = match &range {
            Some(_) => "in the requested range",
            None => "between the first and the last frame found",
        };
        let found_list: Vec<i64> = found.keys().copied().collect();
        return Err(CliError::new(
            Exit::NoInput,
            format!(
                "frame {first} is missing: {} does not exist ({} of {} frames {what} are \
                 missing: {}; found: {}). The surface is simulated frame after frame, so a \
                 missing frame would break its temporal coherence: provide the frame or choose \
                 a --frames range without gaps",
                pattern.format(first).display(),
                missing.len(),
                wanted.len(),
                compact(&missing),
                compact(&found_list),
            ),
        ));
    }
    Ok(wanted.into_iter().map(|f| (f, found[&f].clone())).collect())
}

/// A usable checkpoint: the frame it ends at, its state and parameters.
struct Resume {
    frame: i64,
    path: PathBuf,
    state: State,
    params: Params,
}

fn find_resume(
    dir: &Path,
    frames: &[(i64, PathBuf)],
    out: &FramePattern,
) -> Result<Option<Resume>, CliError> {
    let in_run: HashSet<i64> = frames.iter().map(|(f, _)| *f).collect();
    let mut cands: Vec<(i64, PathBuf)> = list_checkpoints(dir)
        .into_iter()
        .filter(|(f, _)| in_run.contains(f) && out.format(*f).is_file())
        .collect();
    cands.reverse();
    let mut damaged = Vec::new();
    for (f, p) in cands {
        match state::load(&p) {
            Ok((state, params)) => {
                return Ok(Some(Resume {
                    frame: f,
                    path: p,
                    state,
                    params,
                }))
            }
            Err(e) => {
                log::warn!("checkpoint {} cannot be used: {e}", p.display());
                damaged.push(e.to_string());
            }
        }
    }
    if !damaged.is_empty() {
        return Err(CliError::new(
            Exit::DataErr,
            format!(
                "no checkpoint in {} can be loaded ({}); remove them to start over",
                dir.display(),
                damaged.join("; ")
            ),
        ));
    }
    Ok(None)
}

/// Peak resident memory of the process in bytes (VmHWM), when the OS tells.
pub(crate) fn peak_memory_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// How far a run got, for the report of a stop by SIGINT / SIGTERM.
#[derive(Default)]
struct Progress {
    /// The last frame whose outputs and checkpoint are complete (by this run or before).
    last_done: Option<i64>,
    /// Its checkpoint.
    checkpoint: Option<PathBuf>,
    /// Frames completed by this invocation.
    done_now: Vec<i64>,
    /// The frame being processed.
    in_flight: Option<i64>,
}

/// The error that ends a run stopped by `sig`: what is done, what was abandoned, how to go on.
fn stopped(a: &RunArgs, sig: i32, p: &Progress) -> CliError {
    let removed = upres::io::atomic::remove_all_temporaries();
    if removed > 0 {
        log::debug!("{removed} temporary file(s) removed");
    }
    let what = match p.last_done {
        Some(f) => format!("stopped by {} after frame {f}", signals::name(sig)),
        None => format!(
            "stopped by {} before the first frame was done",
            signals::name(sig)
        ),
    };
    let mut parts = vec![what];
    if !p.done_now.is_empty() {
        parts.push(format!("this run did frames {}", compact(&p.done_now)));
    }
    if let Some(f) = p.in_flight {
        parts.push(format!("frame {f} was abandoned (it is redone on resume)"));
    }
    let next = match (&a.state, &p.checkpoint) {
        (Some(_), Some(ck)) => format!(
            "the last checkpoint is {}; to continue: {}",
            ck.display(),
            command_line_with("--resume")
        ),
        (Some(_), None) => format!(
            "no checkpoint yet; to start again: {}",
            command_line_with("--resume")
        ),
        (None, _) => "without --state there is no checkpoint: run the command again (with                       --state DIR to make a run resumable)"
            .to_string(),
    };
    parts.push(next);
    CliError::new(signals::exit_code(sig), parts.join("; "))
}

/// `upres run`.
///
/// SIGINT and SIGTERM stop it at the next safe point: before each frame, after reading it,
/// after the engine step and between its outputs. A frame that is stopped there is
/// abandoned; a frame whose outputs are all written is finished (its checkpoint takes
/// milliseconds). See `signals` for the second signal.
pub(crate) fn run(a: &RunArgs, quiet: bool) -> Result<RunSummary, CliError> {
    signals::install();
    let mut progress = Progress::default();
    let r = run_frames(a, quiet, &mut progress);
    match (r, signals::stop_requested()) {
        (Err(_), Some(sig)) => {
            logging::clear_progress();
            Err(stopped(a, sig, &progress))
        }
        (r, _) => r,
    }
}

fn run_frames(a: &RunArgs, quiet: bool, progress: &mut Progress) -> Result<RunSummary, CliError> {
    let t_run = Instant::now();
    init_threads(a.threads)?;
    let mut cp: CliParams = build(&a.params)?;
    prevalidate(&cp)?;
    let mut plan = Plan::new(a)?;
    let resume = resume_point(a, &plan, &mut cp, progress)?;
    let frames = &plan.frames;
    let todo = &frames[resume.start..];
    if todo.is_empty() {
        if !quiet {
            eprintln!(
                "upres: nothing to do: all {} frames ({}) are done according to the checkpoints",
                frames.len(),
                compact(&frames.iter().map(|f| f.0).collect::<Vec<_>>())
            );
        }
        return Ok(RunSummary {
            frames_skipped: frames.len(),
            ..Default::default()
        });
    }
    clean_stale(stale_targets(a, todo, &plan.outputs));

    // λc: given, from the checkpoint, or estimated from the first frame to process.
    let mut first = if cp.lambda_c_given {
        None
    } else {
        Some(estimate_from_first(a, &todo[0], &mut cp)?)
    };
    let params = cp.params.clone();
    plan.outputs.opts.obstacles = params.obstacles.clone();
    let all_inputs = plan.inputs();
    let mut engine = make_engine(&params, resume.state)?;

    let mut report = a.report.as_deref().map(|path| {
        super::report::Report::new(path, engine.resolved().lambda_c, engine.resolved().lambda_f)
    });
    let bar = logging::progress(todo.len() as u64, quiet);
    let mut summary = RunSummary {
        frames_skipped: resume.start,
        ..Default::default()
    };
    let mut slowest = (0.0f64, 0i64);
    let default_gap = if frames.len() > 1 {
        frames[1].0 - frames[0].0
    } else {
        1
    };
    let mut prev_frame = resume.prev_frame;
    let mut run = FrameRun {
        a,
        plan: &plan,
        all_inputs: &all_inputs,
        engine: &mut engine,
        report: report.as_mut(),
    };
    for (k, (f, path)) in todo.iter().enumerate() {
        let f = *f;
        signals::check()?;
        progress.in_flight = Some(f);
        let gap = prev_frame.map_or(default_gap, |p| f - p);
        let dt = gap as f32 / params.fps;
        // The first frame may have been read already (for the λc estimate).
        let pre_read = first.take().filter(|_| k == 0);
        let secs = run.frame(k, f, path, dt, pre_read, progress)?;
        let points = run.engine.stats().surface_points;
        if secs > slowest.0 {
            slowest = (secs, f);
        }
        summary.frames_done += 1;
        summary.last_surface_points = points;
        prev_frame = Some(f);
        bar.set_message(format!("frame {f}: {secs:.2} s, {points} points"));
        bar.inc(1);
    }
    set_doing("");
    logging::clear_progress();
    summary.seconds = t_run.elapsed().as_secs_f64();
    if !quiet {
        let done: Vec<i64> = todo.iter().map(|f| f.0).collect();
        print_summary(&summary, &done, slowest, &plan.out_pat, report.as_ref());
    }
    Ok(summary)
}

/// What a run reads and writes: its frames, their outputs and colliders.
struct Plan {
    outputs: Outputs,
    /// The pattern whose files mark a frame as done (for --resume) and that the summary shows.
    out_pat: FramePattern,
    frames: Vec<(i64, PathBuf)>,
    colliders: vdb::Colliders,
    collider_files: Vec<PathBuf>,
}

impl Plan {
    /// The run's input frames and outputs, checked: the input pattern has a frame token, the
    /// frames exist, no output overwrites an input.
    fn new(a: &RunArgs) -> Result<Plan, CliError> {
        let in_pat = FramePattern::parse(&a.input).map_err(CliError::read)?;
        if !in_pat.has_token() {
            return Err(CliError::usage(format!(
                "the input pattern '{in_pat}' has no frame token ($F, $F4, ####, %04d)"
            )));
        }
        let outputs = Outputs::new(
            a.points_out.as_deref(),
            a.vdb.levelset_out.as_deref(),
            a.vdb.mesh_out.as_deref(),
            SurfaceOpts {
                voxel_size: a.vdb.voxel_size,
                half_width: a.vdb.half_width,
                adaptivity: a.vdb.adaptivity.unwrap_or(0.0),
                coarse_grid: a.vdb.coarse_grid,
                obstacles: Vec::new(),
                keep_specks: a.vdb.keep_specks,
                measure_offset: a.report.is_some(),
            },
        )?;
        vdb::ensure_supported(a.vdb.any())?;
        let out_pat = outputs.patterns()[0].clone();
        let frames = select_frames(&in_pat, a.frames.as_deref())?;
        for p in outputs.patterns() {
            check_outputs(&frames, p)?;
        }
        let colliders = vdb::Colliders::from_arg(a.vdb.colliders.as_deref())?;
        let collider_files = colliders.paths(&frames.iter().map(|f| f.0).collect::<Vec<_>>());
        Ok(Plan {
            outputs,
            out_pat,
            frames,
            colliders,
            collider_files,
        })
    }

    /// Every file the run reads (its outputs must not be one of them).
    fn inputs(&self) -> Vec<&Path> {
        self.frames
            .iter()
            .map(|(_, p)| p.as_path())
            .chain(self.collider_files.iter().map(|p| p.as_path()))
            .collect()
    }
}

/// Where a run starts: the index of its first frame to do, and the state and frame of the
/// checkpoint it resumes from.
#[derive(Default)]
struct ResumePoint {
    start: usize,
    state: Option<State>,
    prev_frame: Option<i64>,
}

/// With --resume, the newest usable checkpoint (its λc taken when none was given; other
/// parameters must be the same); else the first frame.
fn resume_point(
    a: &RunArgs,
    plan: &Plan,
    cp: &mut CliParams,
    progress: &mut Progress,
) -> Result<ResumePoint, CliError> {
    let frames = &plan.frames;
    let mut point = ResumePoint::default();
    if !a.resume {
        return Ok(point);
    }
    let dir = a.state.as_deref().unwrap_or(Path::new("."));
    match find_resume(dir, frames, &plan.out_pat)? {
        Some(r) => {
            if !cp.lambda_c_given {
                cp.params.lambda_c = r.params.lambda_c;
                cp.lambda_c_given = true;
                log::info!(
                    "using lambda_c = {} from the checkpoint {}",
                    r.params.lambda_c,
                    r.path.display()
                );
            }
            let d = diff(&r.params, &cp.params);
            if !d.is_empty() {
                let list: Vec<String> = d
                    .iter()
                    .map(|(k, was, now)| format!("{k}: {was} in the checkpoint, {now} now"))
                    .collect();
                return Err(CliError::usage(format!(
                    "cannot resume from {}: it was made with other parameters ({}). Use \
                     the same parameters, or run without --resume to start over",
                    r.path.display(),
                    list.join("; ")
                )));
            }
            point.start = frames.iter().position(|(f, _)| *f == r.frame).unwrap_or(0) + 1;
            point.prev_frame = Some(r.frame);
            progress.last_done = Some(r.frame);
            progress.checkpoint = Some(r.path.clone());
            log::info!(
                "resuming after frame {} from {} ({} frames done, {} surface points)",
                r.frame,
                r.path.display(),
                r.state.frames_done,
                r.state.surface_points()
            );
            point.state = Some(r.state);
        }
        None => log::info!(
            "no usable checkpoint in {}: starting at frame {}",
            dir.display(),
            frames[0].0
        ),
    }
    Ok(point)
}

/// The files the run writes for the frames `todo`, whose temporaries killed runs may have
/// left.
fn stale_targets(a: &RunArgs, todo: &[(i64, PathBuf)], outputs: &Outputs) -> Vec<PathBuf> {
    let mut targets = Vec::new();
    for (f, _) in todo {
        targets.extend(outputs.patterns().iter().map(|p| p.format(*f)));
        if let Some(dir) = &a.state {
            targets.push(checkpoint_path(dir, *f));
        }
    }
    targets
}

/// λc estimated from the first frame to process (set in `cp`); returns that frame and the
/// seconds reading it took.
fn estimate_from_first(
    a: &RunArgs,
    (f, path): &(i64, PathBuf),
    cp: &mut CliParams,
) -> Result<(CoarseFrame, f64), CliError> {
    let t = Instant::now();
    let c = read_frame(*f, path, a)?;
    let secs = t.elapsed().as_secs_f64();
    let e = estimate_lambda_c(&c.positions).map_err(|m| {
        let m = if c.is_empty() {
            "invalid input: the frame has no particles".to_string()
        } else {
            format!("{m}; pass --lambda-c")
        };
        CliError::new(Exit::DataErr, format!("{}: {m}", frame_ctx(*f, path)))
    })?;
    log::warn!(
        "estimated lambda_c = {} from the median particle spacing {} of frame {f} ({} \
         particles sampled; 2 particles per cell and axis assumed): pass --lambda-c to set it",
        e.lambda_c,
        e.median_spacing,
        e.samples
    );
    cp.params.lambda_c = e.lambda_c;
    Ok((c, secs))
}

/// The engine of the run (from the checkpoint's state when resuming), after the parameters
/// resolve.
fn make_engine(params: &Params, state: Option<State>) -> Result<Engine, CliError> {
    let resolved = params.resolve().map_err(|e| {
        CliError::usage(format!(
            "{e} (set it with --set {}=VALUE or in the --params file)",
            e.name
        ))
    })?;
    log::info!(
        "lambda_c = {}, lambda_f = {} (up-res factor {:.3}), {} fps",
        resolved.lambda_c,
        resolved.lambda_f,
        resolved.lambda_c / resolved.lambda_f,
        params.fps
    );
    if let Ok(j) = serde_json::to_string(&params) {
        log::debug!("parameters: {j}");
    }
    match state {
        Some(s) => Engine::with_state(params.clone(), s),
        None => Engine::new(params.clone()),
    }
    .map_err(CliError::engine)
}

/// How far from a collider the engine and the level set ask its distance (world units): a
/// VDB collider's narrow band is widened to it when read.
fn collider_reach(res: &upres::Resolved, opts: &SurfaceOpts) -> f32 {
    let (voxel_size, half_width) = opts.band_size(res);
    let ls = upres::levelset::LevelSetSettings {
        voxel_size,
        half_width,
        ..upres::levelset::LevelSetSettings::from_resolved(res)
    };
    res.solid_reach().max(ls.solid_reach())
}

/// What every frame of a run uses.
struct FrameRun<'a> {
    a: &'a RunArgs,
    plan: &'a Plan,
    all_inputs: &'a [&'a Path],
    engine: &'a mut Engine,
    report: Option<&'a mut super::report::Report>,
}

impl FrameRun<'_> {
    /// Frame `f` (the `k`th of the run, `dt` seconds after the previous one): read (unless
    /// `pre_read` has it, with its reading seconds), the colliders, the engine's step, the
    /// outputs, the report's line and the checkpoint. Returns the frame's seconds.
    fn frame(
        &mut self,
        k: usize,
        f: i64,
        path: &Path,
        dt: f32,
        pre_read: Option<(CoarseFrame, f64)>,
        progress: &mut Progress,
    ) -> Result<f64, CliError> {
        let a = self.a;
        let engine = &mut *self.engine;
        let t_frame = Instant::now();
        let (coarse, read_secs, pre_read) = match pre_read {
            Some((c, secs)) => (c, secs, secs),
            None => {
                let t = Instant::now();
                let c = read_frame(f, path, a)?;
                (c, t.elapsed().as_secs_f64(), 0.0)
            }
        };
        // The frame's colliders: the engine's solids, and the level set's cut.
        let frame_colliders = {
            let colliders = &self.plan.colliders;
            let t = Instant::now();
            let reach = collider_reach(engine.resolved(), &self.plan.outputs.opts);
            let c = colliders.for_frame(f, reach)?;
            engine.set_colliders(c.clone());
            if !matches!(colliders, vdb::Colliders::None) {
                log::debug!("frame {f}: colliders in {:.2} s", t.elapsed().as_secs_f64());
            }
            upres::obstacles::Solids(c)
        };
        if k == 0 {
            super::tune_allocator_for(coarse.len());
        }
        signals::check()?;
        set_doing(frame_ctx(f, path));
        let surface = engine
            .step_dt(&coarse, dt)
            .map_err(|e| CliError::engine(e).context(frame_ctx(f, path)))?;
        signals::check()?;
        let t_io = Instant::now();
        // The coarse particles close the level set where the surface points leave gaps.
        let closure = Closure {
            coarse: Some(&coarse),
            colliders: &frame_colliders,
        };
        let times =
            self.plan
                .outputs
                .write(f, &surface, &closure, engine.resolved(), self.all_inputs)?;
        if let Some(r) = &mut self.report {
            let mut qa = engine.qa(&coarse);
            qa.surface_offset = times.surface_offset;
            r.add(f, qa)?;
        }
        drop(coarse);
        let surfacing = times.levelset + times.mesh;
        if let Some(dir) = &a.state {
            let ck = checkpoint_path(dir, f);
            state::save(&ck, engine.state(), engine.params()).map_err(|e| {
                CliError::new(Exit::CantCreat, format!("frame {f}: checkpoint: {e}"))
            })?;
            prune_checkpoints(dir, f, a.keep_checkpoints);
            progress.checkpoint = Some(ck);
        }
        progress.last_done = Some(f);
        progress.in_flight = None;
        progress.done_now.push(f);
        let io = read_secs + t_io.elapsed().as_secs_f64() - surfacing;
        let st = engine.stats();
        let secs = pre_read + t_frame.elapsed().as_secs_f64();
        log::info!(
            "frame {f}: {} coarse -> {} surface points in {secs:.2} s (adv {:.2} reg {:.2} curv \
             {:.2} lap {:.2} waves {:.2} surfacing {surfacing:.2} io {io:.2})",
            st.coarse_particles,
            st.surface_points,
            st.advection,
            st.regularization,
            st.curvature,
            st.laplacian,
            st.waves
        );
        log::debug!(
            "frame {f}: {} iterations, {} wave substeps, correspondence {:?}, initialized {}",
            st.iterations,
            st.substeps,
            st.correspondence,
            st.initialized
        );
        Ok(secs)
    }
}

/// The run's summary on stderr: frames, seconds, the slowest frame (seconds, frame), the
/// last frame's points, peak memory, the output pattern, and the report's summary.
fn print_summary(
    summary: &RunSummary,
    done: &[i64],
    slowest: (f64, i64),
    out_pat: &FramePattern,
    report: Option<&super::report::Report>,
) {
    let mem = peak_memory_bytes()
        .map(|b| format!(", peak memory {:.0} MB", b as f64 / 1e6))
        .unwrap_or_default();
    let skipped = if summary.frames_skipped > 0 {
        format!(" ({} done before, resumed)", summary.frames_skipped)
    } else {
        String::new()
    };
    eprintln!(
        "upres: {} frames ({}){skipped} in {:.2} s ({:.2} s/frame, slowest frame {} {:.2} s), \
         {} surface points in the last frame{mem}, output {}",
        summary.frames_done,
        compact(done),
        summary.seconds,
        summary.seconds / summary.frames_done as f64,
        slowest.1,
        slowest.0,
        summary.last_surface_points,
        out_pat
    );
    if let Some(r) = report {
        for line in r.summary() {
            eprintln!("upres: QA: {line}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkpoint_names_and_pruning() {
        let d = tempfile::tempdir().unwrap();
        assert_eq!(
            checkpoint_path(d.path(), 12).file_name().unwrap(),
            "state.000012.upst"
        );
        assert_eq!(
            checkpoint_path(d.path(), -3).file_name().unwrap(),
            "state.-000003.upst"
        );
        for f in [1, 2, 3, 9, 10] {
            std::fs::write(checkpoint_path(d.path(), f), b"x").unwrap();
        }
        std::fs::write(d.path().join("state.7.upst"), b"x").unwrap(); // not ours

        // Every frame's checkpoint is kept; a later history's go.
        prune_checkpoints(d.path(), 9, None);
        let left: Vec<i64> = list_checkpoints(d.path()).iter().map(|c| c.0).collect();
        assert_eq!(left, vec![1, 2, 3, 9]);
        // With a limit only the newest ones up to the frame.
        prune_checkpoints(d.path(), 3, Some(2));
        let left: Vec<i64> = list_checkpoints(d.path()).iter().map(|c| c.0).collect();
        assert_eq!(left, vec![2, 3]);
        assert!(d.path().join("state.7.upst").exists());
    }
}
