//! Benchmark of the level-set build on engine surfaces of the `double-drop` bench scene.
//!
//! ```sh
//! cargo run --release --example levelset_bench -- medium   # ≈ 66k surface points
//! cargo run --release --example levelset_bench -- large    # ≈ 350k surface points
//! ```
//! The first run of a size runs the engine for two frames (slow: the first frame initializes
//! the surface) and caches the surface as PLY in `$TMPDIR/upres-levelset-bench/`; later runs
//! read the cache. Prints build times, voxel counts and the peak memory of the build (VmHWM,
//! reset just before it), also per output voxel. `LS_ONLY=with` (or `points`) runs one of the
//! two builds: the second build of a process reuses the first's freed memory, so its peak reads
//! low. `LS_MARKDOWN=1` prints each as a row of the table in docs/benchmarks.md.

use std::path::PathBuf;
use std::time::Instant;
use upres::io::ply::{read_surface_ply, write_surface_ply};
use upres::levelset::{build_level_set_with_stats, LevelSetSettings};
use upres::obstacles::ObstacleSpec;
use upres::scene;
use upres::{CoarseFrame, Engine, Params, Vec3};

/// User + system CPU seconds of this process so far.
fn cpu_seconds() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesized command name; utime and stime are fields 14 and 15.
    let rest = s.rsplit_once(')').map(|r| r.1).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

fn status_kb(key: &str) -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with(key))
        .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        .unwrap_or(0)
}

/// Frame 1 of the bench's double-drop scene (tank and two balls in the air), λc = 1.
fn scene_frame(size: &str) -> (CoarseFrame, Params) {
    let (l, h, r, k) = match size {
        "medium" => (46.0, 23.0, 5.0, 4.75),
        "large" => (70.0, 35.0, 7.0, 7.25),
        _ => (23.0, 12.0, 3.0, 4.0),
    };
    let tank = scene::slab(Vec3::zeros(), Vec3::new(l, h, l), 1.0);
    let ball = scene::ball(Vec3::zeros(), r, 1.0);
    let frame = scene::merge(&[
        tank,
        scene::translated(&ball, Vec3::new(l / 3.0, h + r + 3.0, l / 3.0)),
        scene::translated(&ball, Vec3::new(2.0 * l / 3.0, h + r + 9.0, 0.6 * l)),
    ]);
    let mut p = Params::with_lambda_c(1.0);
    p.upres_factor = Some(k);
    p.obstacles = vec![ObstacleSpec::Domain {
        min: [0.0, 0.0, 0.0],
        max: [l, 2.0 * l, l],
    }];
    (frame, p)
}

/// A synthetic sphere of about `n` points at spacing λf = 0.25 (λc = 1), for profiling.
fn synthetic(n: usize) {
    let p = Params::with_lambda_c(1.0);
    let settings = LevelSetSettings::from_params(&p).unwrap();
    let rho = (n as f32 * 0.866 * 0.0625 / (4.0 * std::f32::consts::PI)).sqrt();
    let dirs = upres::scene::fibonacci_sphere(n, 0.3);
    let pos: Vec<Vec3> = dirs.iter().map(|d| d * rho).collect();
    let s = upres::SurfaceFrame {
        rest: pos.clone(),
        positions: pos,
        normals: dirs,
        ..Default::default()
    };
    let t = Instant::now();
    let cpu0 = cpu_seconds();
    let (band, st) = build_level_set_with_stats(&s, None, &settings).unwrap();
    // CPU seconds per thread (are the worker threads sharing the work?).
    let mut per_thread = Vec::new();
    if let Ok(dir) = std::fs::read_dir("/proc/self/task") {
        for e in dir.flatten() {
            let s = std::fs::read_to_string(e.path().join("stat")).unwrap_or_default();
            let rest = s.rsplit_once(')').map(|r| r.1).unwrap_or("");
            let f: Vec<&str> = rest.split_whitespace().collect();
            let t = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
            per_thread.push((t(11) + t(12)) / 100.0);
        }
    }
    per_thread.sort_by(|a, b| b.total_cmp(a));
    println!("CPU seconds per thread: {per_thread:?}");
    println!(
        "sphere of {n} points (radius {rho:.2}): {} voxels, {} bricks, {:.3} s wall, {:.2} s CPU",
        band.len(),
        st.bricks,
        t.elapsed().as_secs_f64(),
        cpu_seconds() - cpu0
    );
}

fn main() {
    let size = std::env::args().nth(1).unwrap_or_else(|| "small".into());
    if size == "sphere" {
        let n = std::env::args()
            .nth(2)
            .and_then(|v| v.parse().ok())
            .unwrap_or(20_000);
        synthetic(n);
        return;
    }
    let (coarse, params) = scene_frame(&size);
    let dir = std::env::temp_dir().join("upres-levelset-bench");
    std::fs::create_dir_all(&dir).unwrap();
    let cache: PathBuf = dir.join(format!("{size}.ply"));
    let surface = if cache.exists() {
        read_surface_ply(&cache).unwrap()
    } else {
        eprintln!(
            "running the engine for 2 frames (cached in {})",
            cache.display()
        );
        let t = Instant::now();
        let mut e = Engine::new(params.clone()).unwrap();
        e.step(&coarse).unwrap();
        let s = e.step(&coarse).unwrap();
        eprintln!("engine: {:.1} s", t.elapsed().as_secs_f64());
        write_surface_ply(&cache, &s).unwrap();
        // Read back, so both paths build from identical data.
        read_surface_ply(&cache).unwrap()
    };
    let res = params.resolve().unwrap();
    let settings = LevelSetSettings::from_params(&params).unwrap();
    println!(
        "{size}: {} surface points, {} coarse particles, λf {:.4}, voxel {:.4}, threads {}",
        surface.len(),
        coarse.len(),
        res.lambda_f,
        settings.voxel_size,
        rayon::current_num_threads()
    );
    let which = std::env::var("LS_ONLY").unwrap_or_default();
    let markdown = std::env::var_os("LS_MARKDOWN").is_some();
    for (label, c) in [("with coarse", Some(&coarse)), ("points only", None)] {
        if !which.is_empty() && !label.starts_with(which.as_str()) {
            continue;
        }
        let base = status_kb("VmRSS:");
        // Reset the peak resident size so VmHWM measures this build.
        let _ = std::fs::write("/proc/self/clear_refs", "5");
        let t = Instant::now();
        let cpu0 = cpu_seconds();
        let (band, st) = build_level_set_with_stats(&surface, c, &settings).unwrap();
        let secs = t.elapsed().as_secs_f64();
        let cpu = cpu_seconds() - cpu0;
        let peak = status_kb("VmHWM:");
        let above = peak.saturating_sub(base) as f64 * 1024.0;
        if markdown {
            println!(
                "| {size} | {label} | {} | {} | {:.3} | {:.1} | {:.1} |",
                surface.len(),
                band.len(),
                secs,
                above / 1e6,
                above / band.len().max(1) as f64
            );
            continue;
        }
        println!(
            "  {label}: {:.3} s wall, {:.2} s CPU (coarse samples {:.3} s, voxels {:.3} s), {} voxels in {} bricks, \
             {} coarse samples, {:.2} voxels/point, peak {} MB ({} MB above the {} MB before, \
             {:.1} bytes per voxel), {:.2} s per million surface points, content {:016x}",
            secs,
            cpu,
            st.seconds_coarse,
            st.seconds_voxels,
            band.len(),
            st.bricks,
            st.coarse_samples,
            band.len() as f64 / surface.len() as f64,
            peak / 1024,
            peak.saturating_sub(base) / 1024,
            base / 1024,
            above / band.len().max(1) as f64,
            secs / (surface.len() as f64 * 1e-6),
            content_hash(&band)
        );
        drop(band);
    }
}

/// FNV-1a over the band's coordinates and value bits: equal for identical level sets (a
/// refactor or speed-up must keep it).
fn content_hash(band: &upres::levelset::NarrowBand) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |w: u32| {
        for b in w.to_le_bytes() {
            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    };
    for (c, v) in band.iter() {
        c.iter().for_each(|&x| eat(x as u32));
        eat(v.to_bits());
    }
    h
}
