//! `upres demo`: simulates a coarse liquid with the built-in FLIP solver, up-reses it and
//! shows the result — the README's first command.
//!
//! Per frame it writes the coarse cache as VDB points (`coarse/coarse.NNNN.vdb`: `P`, `v`,
//! `id`, the kind of cache a studio brings), the up-resed surface points
//! (`surface/surface.NNNN.vdb`), a level-set file with the up-resed surface (grid `surface`)
//! and the coarse surface (grid `coarse`: a smoothed particle surface, see
//! [`super::formats::vdb::coarse_surface`]) in `levelset/levelset.NNNN.vdb`, and a PNG
//! (`preview/preview.NNNN.png`) with the coarse surface on the left and the up-resed one on
//! the right, seen from the same camera (`--eye`, `--look-at`, `--fov`).

use super::error::{set_doing, CliError, Exit};
use super::formats::vdb::{band_settings, build_band, coarse_surface, write_err};
use super::logging;
use super::preview::{parse_size, write_png, CameraArgs};
use crate::vdb::shim::LevelSet;
use crate::vdb::{self as bridge};
use clap::{Args, ValueEnum};
use std::path::{Path, PathBuf};
use std::time::Instant;
use upres::sim::{Preset, SceneSpec, Solver};
use upres::{CoarseFrame, Engine, Params};

/// The demo scenes (the solver's presets).
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum DemoScene {
    /// Two balls of liquid falling into a shallow pool.
    DoubleDrop,
    /// A column of liquid collapsing from a corner against a block.
    DamBreak,
    /// A ball dropping into a deep pool.
    PoolDrop,
}

impl DemoScene {
    fn preset(self) -> Preset {
        match self {
            DemoScene::DoubleDrop => Preset::DoubleDrop,
            DemoScene::DamBreak => Preset::DamBreak,
            DemoScene::PoolDrop => Preset::PoolDrop,
        }
    }
}

/// Arguments of `upres demo`.
#[derive(Args, Debug, Clone)]
pub(crate) struct DemoArgs {
    /// Scene to simulate.
    #[arg(long, value_enum, default_value = "double-drop")]
    pub(crate) scene: DemoScene,
    /// Number of frames (24 fps).
    #[arg(long, value_name = "N", default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..=10000))]
    pub(crate) frames: u32,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "demo")]
    pub(crate) out: PathBuf,
    /// Coarse grid cells along the longest side of the domain (the solver's resolution).
    #[arg(long, value_name = "CELLS", default_value_t = 48, value_parser = clap::value_parser!(u32).range(8..=256))]
    pub(crate) resolution: u32,
    /// Up-res factor λc/λf (λc is the solver's cell size).
    #[arg(long, value_name = "K", default_value_t = DEMO_UPRES_FACTOR)]
    pub(crate) upres_factor: f32,
    /// Size of each half of the preview images.
    #[arg(long, value_name = "WxH", default_value = "480x360")]
    pub(crate) size: String,
    #[command(flatten)]
    pub(crate) camera: CameraArgs,
    /// Also write the surface points as PLY (`surface/surface.NNNN.ply`, the layout of
    /// `upres run`), for tools without VDB support.
    #[arg(long)]
    pub(crate) ply: bool,
    /// Worker threads (default: RAYON_NUM_THREADS, else one per core).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    pub(crate) threads: Option<u16>,
}

/// The demo's up-res factor: about 60k surface points on the default double-drop, so the
/// whole demo stays within minutes on 2 cores.
pub(crate) const DEMO_UPRES_FACTOR: f32 = 2.5;

/// What the demo did (for tests and the summary line).
#[derive(Clone, Debug, Default)]
pub(crate) struct DemoSummary {
    pub(crate) frames: usize,
    pub(crate) coarse_particles: usize,
    pub(crate) surface_points: usize,
    pub(crate) seconds: f64,
    pub(crate) sim_seconds: f64,
    pub(crate) upres_seconds: f64,
    pub(crate) output_seconds: f64,
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> CliError {
    CliError::new(Exit::CantCreat, format!("{}: {e}", path.display()))
}

fn vdb_err(what: &str, e: impl std::fmt::Display) -> CliError {
    CliError::new(Exit::Software, format!("{what}: {e}"))
}

/// `upres demo`.
pub(crate) fn demo(a: &DemoArgs, quiet: bool) -> Result<DemoSummary, CliError> {
    let t_all = Instant::now();
    super::init_threads(a.threads)?;
    let (w, h) = parse_size(&a.size)?;
    let camera = a.camera.camera()?;
    if !(a.upres_factor.is_finite() && a.upres_factor > 1.0) {
        return Err(CliError::usage(format!(
            "--upres-factor {}: must be a number above 1",
            a.upres_factor
        )));
    }
    let spec = SceneSpec::preset(a.scene.preset(), a.resolution as usize);
    let mut solver = Solver::new(spec).map_err(CliError::engine)?;
    let lc = solver.cell_size();
    let fps = upres::sim::DEFAULT_FPS;
    let mut params = Params::with_lambda_c(lc);
    params.upres_factor = Some(a.upres_factor);
    params.fps = fps;
    params.obstacles = solver.obstacles().to_vec();
    let mut engine = Engine::new(params.clone()).map_err(CliError::engine)?;
    let res = engine.resolved().clone();

    let dirs = ["coarse", "surface", "levelset", "preview"].map(|d| a.out.join(d));
    for d in &dirs {
        std::fs::create_dir_all(d).map_err(|e| io_err(d, format!("cannot create: {e}")))?;
    }
    let params_file = a.out.join("params.json");
    super::report::write_json_file(&params_file, &params)?;
    if !quiet {
        let [gx, gy, gz] = solver.grid_size();
        eprintln!(
            "upres demo: {:?} on a {gx}×{gy}×{gz} FLIP grid (cell λc = {lc}), {} particles, {} \
             frames at {fps} fps, up-res factor {} (λf = {}), into {}",
            a.scene,
            solver.len(),
            a.frames,
            a.upres_factor,
            res.lambda_f,
            a.out.display()
        );
    }

    let voxel = 0.5 * res.lambda_f;
    let half_width = 3.0f32;
    let mut summary = DemoSummary::default();
    let bar = logging::progress(a.frames as u64, quiet);
    let mut view: Option<crate::vdb::shim::WorldBox> = None;
    for k in 1..=a.frames as i64 {
        let t0 = Instant::now();
        set_doing(format!("simulating frame {k}"));
        let coarse: CoarseFrame = if k == 1 {
            solver.frame()
        } else {
            solver.step_frame(1.0 / fps).map_err(CliError::engine)?
        };
        let t1 = Instant::now();
        summary.sim_seconds += (t1 - t0).as_secs_f64();
        set_doing(format!("up-resing frame {k}"));
        let surface = engine
            .step_dt(&coarse, 1.0 / fps)
            .map_err(|e| CliError::engine(e).context(format!("frame {k}")))?;
        let t2 = Instant::now();
        summary.upres_seconds += (t2 - t1).as_secs_f64();

        set_doing(format!("writing frame {k}"));
        let meta = bridge::standard_meta(Some(k));
        let name = |d: usize, stem: &str, ext: &str| dirs[d].join(format!("{stem}.{k:04}.{ext}"));
        bridge::write_coarse_points(&name(0, "coarse", "vdb"), &coarse, meta.clone())
            .map_err(write_err)?;
        bridge::write_surface_points(&name(1, "surface", "vdb"), &surface, meta.clone())
            .map_err(write_err)?;
        if a.ply {
            upres::io::ply::write_surface_ply(&name(1, "surface", "ply"), &surface)
                .map_err(CliError::write)?;
        }
        let t_ls = Instant::now();
        let settings = band_settings(
            &res,
            &params.obstacles,
            &Default::default(),
            voxel,
            half_width,
        );
        let band = build_band(&surface, Some(&coarse), &settings)?;
        let up = LevelSet::from_band(voxel as f64, &band).map_err(|e| vdb_err("level set", e))?;
        drop(band);
        // Named `coarse` by the bridge.
        let t_co = Instant::now();
        let co = coarse_surface(&coarse.positions, &res, voxel, half_width)
            .map_err(|e| vdb_err("coarse level set", e))?;
        let t_render = Instant::now();
        bridge::write_levelsets(&name(2, "levelset", "vdb"), &[&up, &co], &meta)
            .map_err(write_err)?;
        // One camera for the whole sequence, framed on the first frame's coarse surface
        // (grown a little so splashes stay in view).
        if view.is_none() {
            view = co
                .world_bbox()
                .map_err(|e| vdb_err("coarse level set", e))?
                .map(|(lo, hi)| {
                    let pad = 0.05 * (0..3).map(|i| hi[i] - lo[i]).fold(0.0, f64::max);
                    (lo.map(|v| v - pad), hi.map(|v| v + pad))
                });
        }
        if let Some((lo, hi)) = view {
            let left = co
                .render(w, h, Some((lo, hi)), &camera)
                .map_err(|e| vdb_err("preview", e))?;
            let right = up
                .render(w, h, Some((lo, hi)), &camera)
                .map_err(|e| vdb_err("preview", e))?;
            let png = name(3, "preview", "png");
            write_png(&png, 2 * w, h, &side_by_side(&left, &right, w, h))?;
        }
        let t3 = Instant::now();
        log::debug!(
            "frame {k}: up-resed level set {:.2} s, coarse surface {:.2} s, files and previews \
             {:.2} s",
            (t_co - t_ls).as_secs_f64(),
            (t_render - t_co).as_secs_f64(),
            (t3 - t_render).as_secs_f64()
        );
        summary.output_seconds += (t3 - t2).as_secs_f64();
        summary.frames += 1;
        summary.coarse_particles = coarse.len();
        summary.surface_points = surface.len();
        log::info!(
            "frame {k}: {} coarse particles -> {} surface points (sim {:.2} s, up-res {:.2} s, \
             outputs {:.2} s)",
            coarse.len(),
            surface.len(),
            (t1 - t0).as_secs_f64(),
            (t2 - t1).as_secs_f64(),
            (t3 - t2).as_secs_f64()
        );
        bar.set_message(format!(
            "frame {k}: {} points, {:.2} s",
            surface.len(),
            (t3 - t0).as_secs_f64()
        ));
        bar.inc(1);
    }
    set_doing("");
    logging::clear_progress();
    summary.seconds = t_all.elapsed().as_secs_f64();
    if !quiet {
        let n = summary.frames.max(1) as f64;
        eprintln!(
            "upres demo: wrote {}/coarse (FLIP cache, VDB points), {}/surface (up-resed points), \
             {}/levelset (grids 'surface' and 'coarse'), {}/preview (coarse left, up-resed \
             right) and {}",
            a.out.display(),
            a.out.display(),
            a.out.display(),
            a.out.display(),
            params_file.display()
        );
        eprintln!(
            "upres demo: {} frames, {} coarse particles, {} surface points, {:.2} s per frame \
             (simulation {:.2}, up-res {:.2}, level sets and previews {:.2}), {:.1} s in all",
            summary.frames,
            summary.coarse_particles,
            summary.surface_points,
            summary.seconds / n,
            summary.sim_seconds / n,
            summary.upres_seconds / n,
            summary.output_seconds / n,
            summary.seconds
        );
    }
    Ok(summary)
}

/// Two RGB8 images of `w`×`h` side by side, with a thin divider.
fn side_by_side(left: &[u8], right: &[u8], w: u32, h: u32) -> Vec<u8> {
    let (w, h) = (w as usize, h as usize);
    let mut out = vec![0u8; 2 * w * h * 3];
    for y in 0..h {
        let row = &mut out[y * 2 * w * 3..(y + 1) * 2 * w * 3];
        row[..w * 3].copy_from_slice(&left[y * w * 3..(y + 1) * w * 3]);
        row[w * 3..].copy_from_slice(&right[y * w * 3..(y + 1) * w * 3]);
        for x in [w - 1, w] {
            row[x * 3..x * 3 + 3].copy_from_slice(&[230, 230, 230]);
        }
    }
    out
}
