//! `upres bench`: the engine on synthetic scenes, timed per stage in the layout of the paper's
//! Table 1 (advection, regularization (iterations), curvature, Laplacian, waves, I/O).

use super::error::{set_doing, CliError, Exit};
use super::params::apply_sets;
use super::run::peak_memory_bytes;
use super::{init_threads, BenchArgs, Scene, Size};
use serde_json::{json, Value};
use std::path::PathBuf;
use std::time::Instant;
use upres::io::ply::write_surface_ply;
use upres::levelset::{build_level_set, LevelSetSettings};
use upres::obstacles::ObstacleSpec;
use upres::scene;
use upres::{CoarseFrame, Engine, Params, Vec3};

/// Frames per second of the synthetic scenes.
const FPS: f32 = 24.0;
/// Gravity in λc/s² for λc = 1 (λc ↔ 2.5 cm, as `scene::pool_and_drop`).
const GRAVITY: f32 = 9.81 / 0.025;

/// A synthetic scene: frames generated on demand, plus its obstacles. λc = 1.
pub(crate) struct BenchScene {
    /// Name for the report.
    pub(crate) name: &'static str,
    kind: Kind,
    /// Obstacles (walls) of the scene.
    pub(crate) obstacles: Vec<ObstacleSpec>,
}

enum Kind {
    /// A tank plus balls falling from `(center, radius)` (ballistic, stopping half-immersed).
    Drops {
        /// The tank's box (regenerated every frame rather than kept: a cache reader does not
        /// hold a second copy of the particles either).
        tank: (Vec3, Vec3),
        level: f32,
        balls: Vec<(CoarseFrame, Vec3)>,
    },
    Static(CoarseFrame),
    Frames(Vec<CoarseFrame>),
}

impl BenchScene {
    /// Builds `scene` at `size` for `frames` frames.
    pub(crate) fn new(scene: Scene, size: Size, frames: usize) -> BenchScene {
        match scene {
            Scene::DoubleDrop => {
                // Tank L × H × L and two balls of radius r (8 particles per λc³).
                let (l, h, r) = match size {
                    Size::Small => (23.0, 12.0, 3.0),
                    Size::Medium => (46.0, 23.0, 5.0),
                    Size::Large => (70.0, 35.0, 7.0),
                };
                let tank = (Vec3::zeros(), Vec3::new(l, h, l));
                let ball = scene::ball(Vec3::zeros(), r, 1.0);
                let balls = vec![
                    (ball.clone(), Vec3::new(l / 3.0, h + r + 3.0, l / 3.0)),
                    (ball, Vec3::new(2.0 * l / 3.0, h + r + 9.0, 0.6 * l)),
                ];
                BenchScene {
                    name: "double-drop",
                    kind: Kind::Drops {
                        tank,
                        level: h,
                        balls,
                    },
                    obstacles: vec![ObstacleSpec::Domain {
                        min: [0.0, 0.0, 0.0],
                        max: [l, 2.0 * l, l],
                    }],
                }
            }
            Scene::Ball => {
                let r = match size {
                    Size::Small => 11.4,
                    Size::Medium => 22.9,
                    Size::Large => 34.7,
                };
                BenchScene {
                    name: "ball",
                    kind: Kind::Static(scene::ball(Vec3::zeros(), r, 1.0)),
                    obstacles: Vec::new(),
                }
            }
            Scene::PoolAndDrop => {
                let size = 24.0;
                BenchScene {
                    name: "pool-and-drop",
                    kind: Kind::Frames(scene::pool_and_drop(1.0, frames.max(2), FPS)),
                    obstacles: vec![ObstacleSpec::Domain {
                        min: [0.0, 0.0, 0.0],
                        max: [size, size, size],
                    }],
                }
            }
        }
    }

    /// Coarse frame `k` (0-based).
    pub(crate) fn frame(&self, k: usize) -> CoarseFrame {
        match &self.kind {
            Kind::Static(f) => f.clone(),
            Kind::Frames(v) => v[k.min(v.len() - 1)].clone(),
            Kind::Drops { tank, level, balls } => {
                let t = k as f32 / FPS;
                let mut out = scene::slab(tank.0, tank.1, 1.0);
                let extra: usize = balls.iter().map(|(b, _)| b.len()).sum();
                out.positions.reserve_exact(extra);
                let mut vel = Vec::with_capacity(out.len() + extra);
                vel.resize(out.len(), Vec3::zeros());
                let mut ids: Vec<i64> = out.ids.take().unwrap_or_default();
                ids.reserve_exact(extra);
                for (ball, c0) in balls {
                    let fall = 0.5 * GRAVITY * t * t;
                    let stop = c0.y - level; // the center stops at the surface level
                    let (dy, vy) = if fall < stop {
                        (fall, -GRAVITY * t)
                    } else {
                        (stop, 0.0)
                    };
                    let c = c0 - Vec3::new(0.0, dy, 0.0);
                    for p in &ball.positions {
                        out.positions.push(p + c);
                        vel.push(Vec3::new(0.0, vy, 0.0));
                        ids.push(ids.len() as i64);
                    }
                }
                out.ids = Some(ids);
                out.velocities = Some(vel);
                out
            }
        }
    }
}

/// Timings of one frame.
#[derive(Clone, Debug, Default)]
struct Row {
    frame: usize,
    coarse: usize,
    surface: usize,
    iterations: u32,
    substeps: u32,
    advection: f64,
    regularization: f64,
    curvature: f64,
    laplacian: f64,
    waves: f64,
    io: f64,
    total: f64,
    peak_mb: f64,
    /// Level set with the coarse closure and the walls, and from the points alone
    /// (`--surfacing`; seconds, 0 when not measured).
    surf_walls: f64,
    surf_points: f64,
}

impl Row {
    fn json(&self) -> Value {
        json!({
            "frame": self.frame, "coarse_particles": self.coarse, "surface_points": self.surface,
            "iterations": self.iterations, "substeps": self.substeps,
            "advection": self.advection,
            "regularization": self.regularization, "curvature": self.curvature,
            "laplacian": self.laplacian, "waves": self.waves, "io": self.io,
            "total": self.total, "peak_memory_mb": self.peak_mb,
            "levelset_with_walls": self.surf_walls, "levelset_points_only": self.surf_points,
        })
    }

    fn mean(rows: &[Row]) -> Row {
        let n = rows.len().max(1) as f64;
        let s = |f: fn(&Row) -> f64| rows.iter().map(f).sum::<f64>() / n;
        Row {
            frame: 0,
            coarse: (s(|r| r.coarse as f64)).round() as usize,
            surface: (s(|r| r.surface as f64)).round() as usize,
            iterations: (s(|r| r.iterations as f64)).round() as u32,
            substeps: (s(|r| r.substeps as f64)).round() as u32,
            advection: s(|r| r.advection),
            regularization: s(|r| r.regularization),
            curvature: s(|r| r.curvature),
            laplacian: s(|r| r.laplacian),
            waves: s(|r| r.waves),
            io: s(|r| r.io),
            total: s(|r| r.total),
            peak_mb: rows.iter().map(|r| r.peak_mb).fold(0.0, f64::max),
            surf_walls: s(|r| r.surf_walls),
            surf_points: s(|r| r.surf_points),
        }
    }

    fn line(&self, label: &str) -> String {
        format!(
            "{label:<10} {:>9} {:>9} {:>9.3} {:>9.3} ({:>2}) {:>9.3} {:>9.3} {:>9.3} {:>7.3} {:>8.3} {:>8.0}",
            self.coarse,
            self.surface,
            self.advection,
            self.regularization,
            self.iterations,
            self.curvature,
            self.laplacian,
            self.waves,
            self.io,
            self.total,
            self.peak_mb
        ) + &if self.surf_walls > 0.0 || self.surf_points > 0.0 {
            format!(" {:>9.3} {:>9.3}", self.surf_walls, self.surf_points)
        } else {
            String::new()
        }
    }
}

const HEADER: &str = "frame         coarse   surface advection regularization curvature laplacian     waves     I/O    total  peak MB";

/// Bytes per MB in the report.
const MB: f64 = 1e6;

fn peak_mb() -> f64 {
    peak_memory_bytes().map_or(0.0, |b| b as f64 / MB)
}

/// Maps every page of the read-only file mappings of the process (the code and constants of
/// the executable and its shared libraries) into memory; returns their bytes. Linux 5.14+
/// (`MADV_POPULATE_READ`); elsewhere, or for a mapping the kernel refuses, nothing happens.
fn make_code_resident() -> usize {
    let Ok(maps) = std::fs::read_to_string("/proc/self/maps") else {
        return 0;
    };
    let mut bytes = 0;
    for line in maps.lines() {
        // "start-end perms offset dev inode path"
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() < 6 || !f[5].starts_with('/') || !f[1].starts_with('r') || f[1].contains('w') {
            continue;
        }
        let Some((a, b)) = f[0].split_once('-') else {
            continue;
        };
        let (Ok(a), Ok(b)) = (usize::from_str_radix(a, 16), usize::from_str_radix(b, 16)) else {
            continue;
        };
        #[cfg(target_os = "linux")]
        // SAFETY: the range is one of this process's own read-only file mappings, as listed
        // by the kernel; MADV_POPULATE_READ only faults its pages in (it fails instead of
        // signalling for pages it cannot read) and changes no contents.
        let ok =
            unsafe { libc::madvise(a as *mut libc::c_void, b - a, libc::MADV_POPULATE_READ) == 0 };
        #[cfg(not(target_os = "linux"))]
        let ok = false;
        if ok {
            bytes += b - a;
        }
    }
    bytes
}

/// Whether the peak resident memory (VmHWM) can be reset.
fn can_reset_peak() -> bool {
    std::fs::OpenOptions::new()
        .write(true)
        .open("/proc/self/clear_refs")
        .is_ok()
}

/// Resets the peak resident memory (VmHWM) to the current resident memory.
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// Current resident memory (VmRSS) in MB.
fn rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb * 1024.0 / MB)
}

/// A temporary directory removed on drop (the bench's I/O timing writes there).
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> Result<TempDir, CliError> {
        let p = std::env::temp_dir().join(format!(
            "upres-bench-{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos())
        ));
        std::fs::create_dir_all(&p).map_err(|e| {
            CliError::new(
                Exit::CantCreat,
                format!("{}: cannot create: {e}", p.display()),
            )
        })?;
        Ok(TempDir(p))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs one engine step on `frame` and collects its row (I/O: writing the output PLY); with
/// `surfacing`, also times the frame's level sets (see `--surfacing`).
fn step(
    engine: &mut Engine,
    frame: CoarseFrame,
    k: usize,
    tmp: &TempDir,
    surfacing: Option<&LevelSetSettings>,
) -> Result<Row, CliError> {
    set_doing(format!("bench frame {}", k + 1));
    let coarse = surfacing.map(|_| frame.clone());
    let t = Instant::now();
    let dt = 1.0 / engine.params().fps;
    let s = engine
        .step_owned(frame, dt)
        .map_err(|e| CliError::engine(e).context(format!("bench frame {}", k + 1)))?;
    let t_io = Instant::now();
    let path = tmp.0.join(format!("surface.{:04}.ply", k + 1));
    write_surface_ply(&path, &s).map_err(CliError::write)?;
    let io = t_io.elapsed().as_secs_f64();
    let _ = std::fs::remove_file(&path);
    let total = t.elapsed().as_secs_f64();
    let st = engine.stats();
    log::debug!(
        "bench frame {}: {} wave substeps, {} Laplacian entries, correspondence {:?}",
        k + 1,
        st.substeps,
        st.laplacian_nnz,
        st.correspondence
    );
    let peak = peak_mb();
    let (mut surf_walls, mut surf_points) = (0.0, 0.0);
    if let (Some(ls), Some(c)) = (surfacing, &coarse) {
        let err = |e| CliError::engine(e).context(format!("bench frame {} level set", k + 1));
        let t = Instant::now();
        drop(build_level_set(&s, Some(c), ls).map_err(err)?);
        surf_walls = t.elapsed().as_secs_f64();
        let points_only = LevelSetSettings {
            obstacles: Vec::new(),
            ..ls.clone()
        };
        let t = Instant::now();
        drop(build_level_set(&s, None, &points_only).map_err(err)?);
        surf_points = t.elapsed().as_secs_f64();
    }
    Ok(Row {
        frame: k + 1,
        coarse: st.coarse_particles,
        surface: st.surface_points,
        iterations: st.iterations,
        substeps: st.substeps,
        advection: st.advection,
        regularization: st.regularization,
        curvature: st.curvature,
        laplacian: st.laplacian,
        waves: st.waves,
        io,
        total,
        peak_mb: peak,
        surf_walls,
        surf_points,
    })
}

/// Default up-res factor per size: on the double-drop scene medium gives ~66k and large
/// ~350k surface points (the count grows with the square of the factor).
pub(crate) fn default_factor(size: Size) -> f32 {
    match size {
        Size::Small => 4.0,
        Size::Medium => 4.75,
        Size::Large => 7.25,
    }
}

/// Seconds of `work` run on every thread of the pool at once (each with its own seed), the
/// median of three such runs: the harness of the machine and compute references.
fn median_on_every_thread<T: Send + std::iter::Sum>(work: fn(u32) -> T) -> f64 {
    use rayon::prelude::*;
    let threads = rayon::current_num_threads();
    let mut t: Vec<f64> = (0..3)
        .map(|r| {
            let t0 = Instant::now();
            let s: T = (0..threads)
                .into_par_iter()
                .with_max_len(1)
                .map(|k| work((r * threads + k) as u32 + 1))
                .sum();
            std::hint::black_box(s);
            t0.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[1]
}

/// Seconds of a fixed workload run on every thread of the pool at once (the median of
/// three): dependent pseudo-random reads and writes over 4 MiB per thread, the engine's kind
/// of memory traffic. A larger figure than usual means a busy machine.
fn machine_reference() -> f64 {
    fn work(seed: u32) -> f32 {
        const N: usize = 1 << 20;
        let mut v: Vec<f32> = (0..N as u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) ^ seed) as f32 * 2.3e-10)
            .collect();
        let (mut acc, mut k) = (0.0f32, seed as usize);
        for _ in 0..6 {
            for i in 0..N {
                k = k.wrapping_mul(1_103_515_245).wrapping_add(12_345) & (N - 1);
                let a = v[k];
                v[i] = a.mul_add(0.999, v[i] * 0.001);
                acc += a;
            }
        }
        std::hint::black_box(acc)
    }
    median_on_every_thread(work)
}

/// Seconds of a fixed compute-bound workload run on every thread of the pool at once (the
/// median of three): four chains of dependent multiplications and additions per thread, no
/// memory traffic: beside the memory-bound machine reference, it tells whether the cores'
/// own throughput was taken (the engine is compute-bound).
fn compute_reference() -> f64 {
    fn work(seed: u32) -> f64 {
        let mut c = [1.0f64 + seed as f64 * 1e-9, 0.5, 0.25, 0.125];
        for _ in 0..16_000_000 {
            c[0] = c[0] * 1.000_000_1 + 1e-9;
            c[1] = c[1] * 0.999_999_9 + 1e-9;
            c[2] = c[2] * 1.000_000_2 - 1e-9;
            c[3] = c[3] * 0.999_999_8 + 2e-9;
        }
        std::hint::black_box(c.iter().sum())
    }
    median_on_every_thread(work)
}

/// `upres bench`.
pub(crate) fn bench(a: &BenchArgs) -> Result<(), CliError> {
    // Resident memory before any engine work: the executable and its shared libraries (in the
    // `upres` binary mostly libopenvdb's symbol tables, read at load time: clean file pages).
    // Their code is made resident first: otherwise the pages of code the run executes for the
    // first time (~2 MB of the engine's) would count as the engine's memory.
    let code = make_code_resident();
    let startup_mb = rss_mb();
    log::debug!(
        "{:.1} MB of code and read-only data of the executable and its libraries made resident",
        code as f64 / MB
    );
    init_threads(a.threads)?;
    let factor = a.upres_factor.unwrap_or(default_factor(a.size));
    let scene = BenchScene::new(a.scene, a.size, a.frames as usize);
    let mut params = Params::with_lambda_c(1.0);
    params.upres_factor = Some(factor);
    params.fps = FPS;
    params.obstacles = scene.obstacles.clone();
    apply_sets(&mut params, &a.set)?;
    let res = params
        .resolve()
        .map_err(|e| CliError::usage(format!("{e} (set it with --set {}=VALUE)", e.name)))?;
    let tmp = TempDir::new()?;
    let size = format!("{:?}", a.size).to_lowercase();
    let mut first = Some(scene.frame(0));
    super::tune_allocator_for(first.as_ref().map_or(0, |f| f.len()));
    println!(
        "upres bench: scene {}, size {size}: {} coarse particles, λc {}, up-res factor {} (λf {}), \
         {} threads, {} frames",
        scene.name,
        first.as_ref().map_or(0, |f| f.len()),
        res.lambda_c,
        res.lambda_c / res.lambda_f,
        res.lambda_f,
        rayon::current_num_threads(),
        a.frames
    );
    // The reference's arrays must not count as the engine's memory: the peak is reset after
    // it (Linux: "5" to /proc/self/clear_refs); where that is not possible it runs after the
    // frames only.
    let reference_before = can_reset_peak().then(|| {
        let t = machine_reference();
        reset_peak();
        t
    });
    let compute_before = compute_reference();
    let surfacing = if a.surfacing {
        Some(LevelSetSettings::from_params(&params).map_err(CliError::engine)?)
    } else {
        None
    };
    if surfacing.is_some() {
        println!("{HEADER} LS walls LS points");
    } else {
        println!("{HEADER}");
    }
    // Each repeat runs the same frames with a new engine; the first one's rows are the report's
    // frames (the others' means are listed beside them).
    // Each run's rows and its mean over the frames after the first (none with one frame).
    let mut runs: Vec<(Vec<Row>, Option<Row>)> = Vec::new();
    let mut first_peak = 0.0;
    for r in 0..a.repeat {
        if a.repeat > 1 {
            println!("run {} of {}", r + 1, a.repeat);
        }
        let mut engine = Engine::new(params.clone()).map_err(CliError::engine)?;
        let mut rows = Vec::new();
        for k in 0..a.frames as usize {
            let f = match first.take() {
                Some(f) => f,
                None => scene.frame(k),
            };
            let row = step(&mut engine, f, k, &tmp, surfacing.as_ref())?;
            let label = if k == 0 {
                "1 (init)".to_string()
            } else {
                (k + 1).to_string()
            };
            println!("{}", row.line(&label));
            rows.push(row);
        }
        let mean = (rows.len() > 1).then(|| Row::mean(&rows[1..]));
        if let Some(m) = &mean {
            println!("{}", m.line(&format!("mean 2-{}", rows.len())));
        }
        runs.push((rows, mean));
        if r == 0 {
            // The first run's peak is the engine's: later runs start from a heap the earlier
            // ones fragmented.
            first_peak = peak_mb();
        }
    }
    let (rows, mean) = &runs[0];
    let init = rows[0].clone();
    if mean.is_some() {
        println!(
            "(seconds per frame; regularization with its iteration count; I/O = writing the \
             surface PLY; the first frame initializes the surface and is not in the mean)"
        );
    }
    // Every run's mean, the lowest and the median (with more than one run).
    let means: Vec<&Row> = runs.iter().filter_map(|(_, m)| m.as_ref()).collect();
    let repeats = (means.len() > 1).then(|| {
        let mut order = means.clone();
        order.sort_by(|x, y| x.total.total_cmp(&y.total));
        let (best, median) = (order[0], order[order.len() / 2].total);
        let listed: Vec<String> = means.iter().map(|m| format!("{:.3}", m.total)).collect();
        println!("{}", best.line("lowest"));
        println!(
            "{} runs, mean seconds per frame after the first: {}; lowest {:.3}, median {median:.3}",
            means.len(),
            listed.join(", "),
            best.total
        );
        json!({
            "means": means.iter().map(|m| m.json()).collect::<Vec<_>>(),
            "lowest": best.json(),
            "median_total": median,
        })
    });
    let all_peak = peak_mb();
    let peak = first_peak;
    let engine_mb = peak - startup_mb;
    let reference_after = machine_reference();
    let compute_after = compute_reference();
    let before = reference_before.map_or("n/a".to_string(), |t| format!("{:.1} ms", t * 1e3));
    println!(
        "machine reference: {before} before the frames, {:.1} ms after (a fixed memory-bound \
         workload on each thread, see `upres bench --help`; larger on a busy machine)",
        reference_after * 1e3
    );
    println!(
        "compute reference: {:.1} ms before the frames, {:.1} ms after (multiply and add chains on each \
         thread, no memory traffic; larger on a busy machine)",
        compute_before * 1e3,
        compute_after * 1e3
    );
    // The budget: 400 bytes per surface point plus 64 bytes per coarse particle.
    let (pts, coarse) = runs
        .iter()
        .flat_map(|(rows, _)| rows)
        .map(|r| (r.surface, r.coarse))
        .max()
        .unwrap_or((0, 0));
    let budget_mb = (400.0 * pts as f64 + 64.0 * coarse as f64) / MB;
    println!(
        "peak memory (VmHWM): {peak:.0} MB; {startup_mb:.0} MB resident at startup (executable \
         and shared libraries); {engine_mb:.1} MB above it (budget 400 B/point + 64 B/particle \
         = {budget_mb:.1} MB)"
    );
    if runs.len() > 1 {
        println!(
            "(the first run's peak; after all {} runs {all_peak:.0} MB, {:.1} MB above startup: \
             the later runs start from a heap the earlier ones fragmented)",
            runs.len(),
            all_peak - startup_mb
        );
    }
    if a.markdown {
        // The lowest run's mean (the only one without --repeat); the first frame with one.
        let m = means
            .iter()
            .copied()
            .min_by(|x, y| x.total.total_cmp(&y.total))
            .unwrap_or(&init);
        let reference_ms = reference_after * 1e3;
        println!(
            "{}",
            markdown_table(scene.name, &size, m, engine_mb, budget_mb, reference_ms)
        );
    }
    // After the memory report: the comparison runs have more points.
    let mut compare = Value::Null;
    if a.compare_lambda {
        compare = compare_lambda(&params, &scene, factor, &tmp)?;
    }
    if let Some(path) = &a.json {
        let doc = json!({
            "scene": scene.name,
            "size": size,
            "lambda_c": res.lambda_c,
            "lambda_f": res.lambda_f,
            "upres_factor": res.lambda_c / res.lambda_f,
            "threads": rayon::current_num_threads(),
            "frames": rows.iter().map(Row::json).collect::<Vec<_>>(),
            "init": init.json(),
            "mean": mean.as_ref().map(Row::json),
            "peak_memory_mb": peak,
            "peak_memory_all_runs_mb": all_peak,
            "startup_memory_mb": startup_mb,
            "engine_memory_mb": engine_mb,
            "memory_budget_mb": budget_mb,
            "machine_reference_ms": [reference_before.map(|t| t * 1e3), reference_after * 1e3],
            "compute_reference_ms": [compute_before * 1e3, compute_after * 1e3],
            "repeats": repeats.unwrap_or(Value::Null),
            "compare_lambda": compare,
            "parameters": serde_json::to_value(&params).unwrap_or(Value::Null),
        });
        let text =
            serde_json::to_string_pretty(&doc).map_err(|e| CliError::new(Exit::Software, e))?;
        upres::io::atomic::write_atomic(path, |w| {
            use std::io::Write;
            w.write_all(text.as_bytes())
                .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", path.display()))
        })
        .map_err(|e: anyhow::Error| CliError::new(Exit::CantCreat, format!("{e:#}")))?;
        println!("results written to {}", path.display());
    }
    set_doing("");
    Ok(())
}

/// `--markdown`: a header and the row of `r`, the columns of docs/benchmarks.md (the machine
/// reference is the one taken after the frames).
fn markdown_table(
    scene: &str,
    size: &str,
    r: &Row,
    engine_mb: f64,
    budget_mb: f64,
    reference_ms: f64,
) -> String {
    let t = format!(
        "| scene | size | threads | coarse particles | surface points | advection | \
         regularization (it.) | curvature | Laplacian | waves | I/O | s/frame | MB above startup \
         | budget MB | machine reference ms |\n\
         | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: \
         | ---: | ---: |\n\
         | {scene} | {size} | {} | {} | {} | {:.3} | {:.3} ({}) | {:.3} | {:.3} | {:.3} | {:.3} \
         | {:.3} | {engine_mb:.1} | {budget_mb:.1} | {reference_ms:.0} |",
        rayon::current_num_threads(),
        r.coarse,
        r.surface,
        r.advection,
        r.regularization,
        r.iterations,
        r.curvature,
        r.laplacian,
        r.waves,
        r.io,
        r.total,
    );
    if r.surf_walls > 0.0 || r.surf_points > 0.0 {
        // The level-set columns of --surfacing, after the table's own.
        let mut lines: Vec<String> = t.lines().map(str::to_string).collect();
        lines[0].push_str(" level set with walls | level set of the points |");
        lines[1].push_str(" ---: | ---: |");
        lines[2].push_str(&format!(" {:.3} | {:.3} |", r.surf_walls, r.surf_points));
        return lines.join("\n");
    }
    t
}

/// The first two frames at λf and at λf/√2: the second (maintenance) frame's cost ratio.
fn compare_lambda(
    params: &Params,
    scene: &BenchScene,
    factor: f32,
    tmp: &TempDir,
) -> Result<Value, CliError> {
    let f0 = scene.frame(0);
    let f1 = scene.frame(1);
    let mut out = Vec::new();
    for k in [factor, factor * std::f32::consts::SQRT_2] {
        let mut p = params.clone();
        p.upres_factor = Some(k);
        p.lambda_f = None;
        let mut e = Engine::new(p).map_err(CliError::engine)?;
        let init = step(&mut e, f0.clone(), 0, tmp, None)?;
        let row = step(&mut e, f1.clone(), 1, tmp, None)?;
        out.push((k, init, row));
    }
    let (k0, i0, r0) = &out[0];
    let (k1, i1, r1) = &out[1];
    println!(
        "compare λf = λc/{k0} and λf/√2 = λc/{k1:.3} (frame 2, after initialization on frame 1):"
    );
    println!("{HEADER}");
    println!("{}", r0.line(&format!("λc/{k0}")));
    println!("{}", r1.line(&format!("λc/{k1:.2}")));
    let ratio = r1.total / r0.total.max(1e-12);
    let pts = r1.surface as f64 / r0.surface.max(1) as f64;
    println!(
        "cost ratio λf/√2 : λf = {ratio:.2} for {pts:.2}× the surface points ({:.2}× per point; \
         initialization frame {:.2}×)",
        ratio / pts,
        i1.total / i0.total.max(1e-12)
    );
    Ok(json!({
        "factors": [k0, k1],
        "rows": [r0.json(), r1.json()],
        "init_rows": [i0.json(), i1.json()],
        "cost_ratio": ratio,
        "surface_ratio": pts,
    }))
}
