//! Long runs of the built-in solver's dynamic scenes through the engine, checked at every
//! frame with the quality measures of `upres run --report` (`crate::qa`).

use crate::levelset::{build_level_set, LevelSetSettings};
use crate::obstacles::Obstacles;
use crate::qa::FrameQa;
use crate::sim::{Preset, SceneSpec, Solver, DEFAULT_FPS};
use crate::surface::cloud::Cloud;
use crate::waves::laplacian::Laplacian;
use crate::{CoarseFrame, Engine, Params, SurfaceFrame};

/// The parameters for `solver`'s scene at the demo's up-res factor, with its walls.
fn params_for(solver: &Solver) -> Params {
    let mut p = Params::with_lambda_c(solver.cell_size());
    p.upres_factor = Some(2.5);
    p.fps = DEFAULT_FPS;
    p.obstacles = solver.obstacles().to_vec();
    p
}

/// The engine for `solver`'s scene (see [`params_for`]).
fn engine_for(solver: &Solver) -> Engine {
    Engine::new(params_for(solver)).unwrap()
}

/// Runs `frames` frames of `scene` at resolution `res`; calls `each` with every frame's
/// coarse particles, the engine, its surface and its quality measures.
fn run(
    scene: Preset,
    res: usize,
    frames: usize,
    mut each: impl FnMut(usize, &CoarseFrame, &Engine, &SurfaceFrame, &FrameQa),
) {
    let mut solver = Solver::new(SceneSpec::preset(scene, res)).unwrap();
    let mut engine = engine_for(&solver);
    for k in 1..=frames {
        let coarse = if k == 1 {
            solver.frame()
        } else {
            solver.step_frame(1.0 / DEFAULT_FPS).unwrap()
        };
        let surface = engine.step(&coarse).unwrap();
        let q = engine.qa(&coarse);
        each(k, &coarse, &engine, &surface, &q);
    }
}

/// The sign-off criteria at every frame: the rest points stay off the particles' centres and
/// within the band's reach, do not sink (median distance within 0.1 λc of frame 1's, and the
/// level set's mean offset from the coarse surface too), the waves stay off their clamps, and
/// there are waves.
fn stays_on_the_liquid(scene: Preset) {
    let mut first_median = None;
    let mut first_offset = None;
    let mut peak_rms = 0.0f32;
    let mut failures = Vec::new();
    run(scene, 20, 100, |k, coarse, engine, surface, q| {
        let m0 = *first_median.get_or_insert(q.coarse_distance.p50);
        let settings = LevelSetSettings::from_params(engine.params()).unwrap();
        let band = build_level_set(surface, Some(coarse), &settings).unwrap();
        let lc = engine.resolved().lambda_c;
        let offset =
            crate::qa::surface_offset(&band, coarse, lc, &settings.obstacles, &Default::default())
                .mean;
        let o0 = *first_offset.get_or_insert(offset);
        let mut fail = |what: String| failures.push(format!("frame {k}: {what}"));
        if q.closer_than_0_4 > 0.01 {
            fail(format!(
                "{:.2}% closer than 0.4 λc",
                100.0 * q.closer_than_0_4
            ));
        }
        if q.farther_than_1_5 > 0.0 {
            fail(format!(
                "{:.2}% farther than 1.5 λc",
                100.0 * q.farther_than_1_5
            ));
        }
        if q.coarse_distance.p50 < m0 - 0.1 {
            fail(format!(
                "median distance {:.3} λc (frame 1: {m0:.3})",
                q.coarse_distance.p50
            ));
        }
        if offset < o0 - 0.1 {
            fail(format!(
                "level set's mean offset {offset:+.3} λc (frame 1: {o0:+.3})"
            ));
        }
        if q.at_wave_clamp > 0.001 || q.at_velocity_clamp > 0.001 {
            fail(format!(
                "{:.2}% at the height clamp, {:.2}% at the velocity clamp",
                100.0 * q.at_wave_clamp,
                100.0 * q.at_velocity_clamp
            ));
        }
        peak_rms = peak_rms.max(q.wave_rms);
    });
    assert!(failures.is_empty(), "{scene:?}: {failures:#?}");
    assert!(
        peak_rms >= 0.005,
        "{scene:?}: no visible waves (peak RMS |d| {peak_rms} λc)"
    );
}

#[test]
fn dam_break_surface_stays_on_the_liquid_for_100_frames() {
    stays_on_the_liquid(Preset::DamBreak);
}

#[test]
fn double_drop_surface_stays_on_the_liquid_for_100_frames() {
    stays_on_the_liquid(Preset::DoubleDrop);
}

/// Every coarse particle of a thin feature (a sheet or jet: fewer than 8 other particles
/// within λc, where the bulk has about 33; at least λc from the walls) has a surface point
/// within 1.5 λc.
#[test]
fn thin_splash_features_are_covered() {
    let mut checked = 0usize;
    let mut misses = Vec::new();
    run(Preset::DamBreak, 20, 40, |k, coarse, engine, _, _| {
        let lc = engine.resolved().lambda_c;
        let walls = Obstacles::from_specs(&engine.params().obstacles);
        let x = &engine.state().points.x;
        let pos = &coarse.positions;
        let pgrid = crate::grid::Grid::build(pos, lc);
        let sgrid = crate::grid::Grid::build(x, 1.5 * lc);
        for p in pos {
            let mut nb = 0;
            pgrid.for_each_within(p, lc, |_, _| nb += 1);
            // Itself, and at least one other (a lone spray particle is not a feature); away
            // from the walls (a corner leaves bulk particles few neighbours too).
            if !(2..=8).contains(&nb) || walls.min_distance(p) < lc {
                continue;
            }
            checked += 1;
            let mut near = false;
            sgrid.for_each_within(p, 1.5 * lc, |_, _| near = true);
            if !near {
                misses.push((k, *p));
            }
        }
    });
    assert!(
        checked > 100,
        "only {checked} thin-feature particles: the splash is missing"
    );
    assert!(
        misses.is_empty(),
        "{} of {checked} thin-feature particles have no surface point within 1.5 λc, e.g. {:?}",
        misses.len(),
        &misses[..misses.len().min(5)]
    );
}

/// On a frozen dam-break surface (frame 45, where the liquid climbs the far wall and thins
/// at the corners), waves without seeding or damping keep their energy: the operator is
/// self-adjoint with non-negative couplings (its fitted rows alone let a mode grow tenfold in
/// 100 frames there).
#[test]
fn waves_on_a_frozen_surface_keep_their_energy() {
    let mut solver = Solver::new(SceneSpec::preset(Preset::DamBreak, 32)).unwrap();
    let mut engine = engine_for(&solver);
    for k in 1..=45 {
        let c = if k == 1 {
            solver.frame()
        } else {
            solver.step_frame(1.0 / DEFAULT_FPS).unwrap()
        };
        engine.step(&c).unwrap();
    }
    let res = engine.resolved().clone();
    let pts = &engine.state().points;
    let obst = Obstacles::from_specs(&engine.params().obstacles);
    let cloud = Cloud::build_listed(&pts.x, &pts.n, None, &obst, res.laplacian_radius);
    let lap = Laplacian::build(&pts.x, &pts.n, &cloud, res.laplacian_correction);
    let n = pts.len();
    let (mut h, mut v) = (pts.d.clone(), pts.v.clone());
    let (mut lh, mut tmp) = (vec![0.0f32; n], vec![0.0f32; n]);
    let frame = 1.0 / DEFAULT_FPS;
    let steps = crate::waves::substeps(&res, frame, &lap) as usize;
    let dt = frame / steps as f32;
    let c2 = res.wave_speed * res.wave_speed;
    let rms = |v: &[f32]| (v.iter().map(|x| (x * x) as f64).sum::<f64>() / n as f64).sqrt();
    let v0 = rms(&v);
    assert!(v0 > 0.0, "no waves to evolve");
    let mut top = v0;
    for _ in 0..100 * steps {
        lap.apply_with(&h, &mut lh, &mut tmp);
        for i in 0..n {
            v[i] += c2 * dt * lh[i];
            h[i] += dt * v[i];
        }
        top = top.max(rms(&v));
    }
    assert!(
        top < 1.5 * v0,
        "RMS wave velocity grew from {v0} to {top} in 100 frames"
    );
}

/// The dam break seeded for 40 frames (up to the walls too, for waves enough at this
/// resolution), then run to frame 100 without seeding or damping: the largest 4 λc patch
/// offset (`FrameQa::patch_offset`) over frames 71–100 (the seeded packets have spread) and
/// the largest |mean d| over the surface after the seeding stops, in λc.
fn drift_after_seeding(anchor_wavelength: f32) -> (f32, f32) {
    let mut solver = Solver::new(SceneSpec::preset(Preset::DamBreak, 20)).unwrap();
    let mut p = params_for(&solver);
    p.seed_solid_margin = 0.0;
    let mut engine = Engine::new(p).unwrap();
    let (mut patch, mut mean) = (0.0f32, 0.0f32);
    for k in 1..=100 {
        if k == 41 {
            let mut p = engine.params().clone();
            p.seed_amplitude = 0.0;
            p.wave_damping = 0.0;
            p.anchor_wavelength = anchor_wavelength;
            engine = Engine::with_state(p, engine.state().clone()).unwrap();
        }
        let c = if k == 1 {
            solver.frame()
        } else {
            solver.step_frame(1.0 / DEFAULT_FPS).unwrap()
        };
        engine.step(&c).unwrap();
        if k > 40 {
            let q = engine.qa(&c);
            let d = &engine.state().points.d;
            let m = d.iter().map(|&x| x as f64).sum::<f64>() / d.len().max(1) as f64;
            if k > 70 {
                patch = patch.max(q.patch_offset);
            }
            mean = mean.max((m as f32).abs() / engine.resolved().lambda_c);
        }
    }
    (patch, mean)
}

/// With seeding and damping off after frame 40, the surface's motion feeds little into the
/// mean height (the points the coarse liquid submerges are deleted; kept, they fed a steady
/// drift): the anchor-free mean |d| stays below 0.018 λc (measured: 0.009). The anchor holds
/// what is left: the mean (0.0055 λc) and the late 4 λc patches (0.020 λc against 0.033).
#[test]
fn the_anchor_holds_the_drift_of_a_moving_surface() {
    let (patch0, mean0) = drift_after_seeding(0.0);
    let (patch, mean) = drift_after_seeding(Params::default().anchor_wavelength);
    assert!(
        mean0 < 0.018,
        "without the anchor the mean wave height drifted to {mean0} λc: the moving surface feeds \
         the mean again"
    );
    assert!(
        mean < 0.01 && mean < mean0,
        "mean wave height {mean} λc with the anchor, {mean0} λc without"
    );
    assert!(
        patch < 0.025 && patch < patch0,
        "4 λc patches offset by {patch} λc with the anchor ({patch0} λc without)"
    );
}
