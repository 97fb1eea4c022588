//! The built-in coarse liquid solver (issue 5, test 1 and the solver's own guarantees).

use std::collections::HashSet;
use upres::obstacles::ObstacleSpec;
use upres::sim::{Liquid, Preset, SceneSpec, Settings, Solver};
use upres::{CoarseFrame, UpresError};

const FPS: f32 = 24.0;
const G: f32 = 9.81;

fn scene(domain_max: [f32; 3], resolution: usize, liquid: Vec<Liquid>) -> SceneSpec {
    SceneSpec {
        domain_min: [0.0; 3],
        domain_max,
        resolution,
        liquid,
        solids: vec![],
        settings: Settings::default(),
    }
}

fn liquid_box(min: [f32; 3], max: [f32; 3]) -> Liquid {
    Liquid::Box {
        min,
        max,
        velocity: [0.0; 3],
    }
}

fn max_speed(f: &CoarseFrame) -> f32 {
    f.velocities
        .as_ref()
        .unwrap()
        .iter()
        .map(|v| v.norm())
        .fold(0.0, f32::max)
}

#[test]
fn a_resting_pool_stays_at_rest() {
    // 16³ cells of 1/16 m, pool 6 cells deep. Unbalanced gravity would reach g·t ≈ 20 m/s
    // after the 50 frames (2.08 s); a hydrostatic pressure that is off by the solver
    // tolerance (1e-6 relative) leaves ~1e-6 · g·Δt per step. The bound is 1 % of
    // sqrt(g·Δx) (≈ 0.78 m/s, the speed scale of a one-cell surface disturbance): any
    // spurious current from the free-surface or wall treatment would be far above it.
    let mut s = Solver::new(scene(
        [1.0, 1.0, 1.0],
        16,
        vec![liquid_box([0.0; 3], [1.0, 0.375, 1.0])],
    ))
    .unwrap();
    let n0 = s.len();
    let bound = 0.01 * (G * s.cell_size()).sqrt();
    let mut worst = 0f32;
    for _ in 0..50 {
        let f = s.step_frame(1.0 / FPS).unwrap();
        worst = worst.max(max_speed(&f));
    }
    let f = s.frame();
    let top = f.positions.iter().map(|p| p.y).fold(0.0, f32::max);
    eprintln!("resting pool: max speed over 50 frames {worst:.3e} (bound {bound:.3e}), top {top}");
    assert!(worst < bound, "max speed {worst} ≥ {bound}");
    assert_eq!(s.len(), n0, "a pool at rest needs no reseeding");
    assert!(top <= 0.375 + 1e-4, "surface rose to {top}");
}

#[test]
fn a_dropped_blob_falls_at_g() {
    // A ball 0.75 m up in an empty box: its bottom (0.6 m) hits the floor after
    // sqrt(2·0.6/g) = 0.35 s = 8.4 frames; check frames 1..=7 against y0 − ½ g t².
    let mut s = Solver::new(scene(
        [1.0, 1.0, 1.0],
        16,
        vec![Liquid::Sphere {
            center: [0.5, 0.75, 0.5],
            radius: 0.15,
            velocity: [0.0; 3],
        }],
    ))
    .unwrap();
    let mean_y =
        |f: &CoarseFrame| f.positions.iter().map(|p| p.y as f64).sum::<f64>() / f.len() as f64;
    let mean_vy = |f: &CoarseFrame| {
        f.velocities
            .as_ref()
            .unwrap()
            .iter()
            .map(|v| v.y as f64)
            .sum::<f64>()
            / f.len() as f64
    };
    let y0 = mean_y(&s.frame());
    for k in 1..=7 {
        let f = s.step_frame(1.0 / FPS).unwrap();
        let t = k as f64 / FPS as f64;
        let drop = y0 - mean_y(&f);
        let expect = 0.5 * G as f64 * t * t;
        let v = -mean_vy(&f);
        eprintln!(
            "t {t:.3}: drop {drop:.5} expected {expect:.5}, speed {v:.4} expected {:.4}",
            G as f64 * t
        );
        assert!(
            (drop - expect).abs() <= 0.02 * expect,
            "t {t}: fell {drop}, expected {expect}"
        );
        assert!(
            (v - G as f64 * t).abs() <= 0.02 * G as f64 * t,
            "t {t}: speed {v}"
        );
    }
}

/// A small sloshing tank (24 × 12 × 12 cells): a 4-cell deep layer with a 10-cell high,
/// 8-cell wide step of liquid against one wall that collapses and sloshes back and forth.
/// Dimensions are whole cells so the initial marker-cell volume is exact.
fn sloshing() -> SceneSpec {
    let c = 1.0 / 24.0;
    scene(
        [1.0, 0.5, 0.5],
        24,
        vec![
            liquid_box([0.0; 3], [1.0, 4.0 * c, 0.5]),
            liquid_box([0.0; 3], [8.0 * c, 10.0 * c, 0.5]),
        ],
    )
}

#[test]
fn volume_is_conserved_while_sloshing() {
    // Particle volume (count × Δx³/8) must stay within ±5 % over 100 frames; with the
    // density correction off (κ = 0) this scene lost 7 % of its particles and 10 % of its
    // fluid cells (FLIP clustering, then reseeding thinning the crowded cells). The
    // marker-cell volume may grow with splashes (a droplet marks a whole cell) but must not
    // shrink by more than 5 %, which is what particles clustering into fewer cells does.
    let mut s = Solver::new(sloshing()).unwrap();
    let v0 = s.len() as f32 * s.particle_volume();
    let c0 = s.fluid_cell_count() as f32;
    let cell = s.cell_size().powi(3);
    assert!(
        (v0 - c0 * cell).abs() < 1e-3 * v0,
        "initial cells are exactly full"
    );
    let (mut vmin, mut vmax, mut cmin, mut cmax) = (v0, v0, c0, c0);
    let (mut added, mut removed) = (0, 0);
    for _ in 0..100 {
        s.step_frame(1.0 / FPS).unwrap();
        let v = s.len() as f32 * s.particle_volume();
        let c = s.fluid_cell_count() as f32;
        (vmin, vmax, cmin, cmax) = (vmin.min(v), vmax.max(v), cmin.min(c), cmax.max(c));
        added += s.stats().added;
        removed += s.stats().removed;
    }
    eprintln!(
        "particle volume {:.4}..{:.4} of {v0:.4}; fluid cells {cmin}..{cmax} of {c0}; reseeding +{added} -{removed}",
        vmin, vmax
    );
    assert!(
        vmin >= 0.95 * v0 && vmax <= 1.05 * v0,
        "particle volume left ±5 %"
    );
    assert!(
        cmin >= 0.95 * c0,
        "marker-cell volume shrank by more than 5 %"
    );
}

#[test]
fn the_pressure_solve_converges_and_leaves_no_divergence() {
    for ghost in [false, true] {
        let mut spec = SceneSpec::preset(Preset::DamBreak, 16);
        spec.settings.ghost_fluid = ghost;
        let mut s = Solver::new(spec).unwrap();
        let tol = s_settings_tol();
        for f in 0..12 {
            s.step_frame(1.0 / FPS).unwrap();
            let st = s.stats().clone();
            assert!(st.pcg_converged, "ghost {ghost} frame {f}: {st:?}");
            assert!(st.pcg_residual <= tol, "ghost {ghost} frame {f}: {st:?}");
            assert!(st.pcg_max_iterations > 0);
            // The net outflow of every fluid cell, recomputed from the updated faces, is the
            // residual of the solve: tiny against what gravity and the flow put in.
            assert!(st.divergence_before > 1e-2, "{st:?}");
            assert!(
                st.divergence_after <= 1e-4 * st.divergence_before,
                "ghost {ghost} frame {f}: divergence {} -> {}",
                st.divergence_before,
                st.divergence_after
            );
        }
    }
}

fn s_settings_tol() -> f64 {
    Settings::default().pcg_tolerance
}

fn run(spec: &SceneSpec, frames: usize) -> Vec<CoarseFrame> {
    let mut s = Solver::new(spec.clone()).unwrap();
    (0..frames)
        .map(|_| s.step_frame(1.0 / FPS).unwrap())
        .collect()
}

#[test]
fn the_result_does_not_depend_on_the_thread_count() {
    let spec = SceneSpec::preset(Preset::DoubleDrop, 16);
    let pool = |n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
    };
    let one = pool(1).install(|| run(&spec, 14));
    let two = pool(2).install(|| run(&spec, 14));
    assert_eq!(one.len(), two.len());
    for (f, (a, b)) in one.iter().zip(&two).enumerate() {
        assert_eq!(a.ids, b.ids, "frame {f}: ids");
        let bits = |v: &[upres::Vec3]| {
            v.iter()
                .flat_map(|p| p.iter().map(|x| x.to_bits()))
                .collect::<Vec<_>>()
        };
        assert!(
            bits(&a.positions) == bits(&b.positions),
            "frame {f}: positions differ"
        );
        assert!(
            bits(a.velocities.as_ref().unwrap()) == bits(b.velocities.as_ref().unwrap()),
            "frame {f}: velocities differ"
        );
    }
    // The scene must have moved (the balls fall and splash) for this to mean anything.
    assert!(max_speed(one.last().unwrap()) > 1.0);
}

#[test]
fn ids_stay_unique_and_are_never_reused_across_reseeding() {
    let spec = SceneSpec::preset(Preset::DamBreak, 16);
    let max = spec.settings.max_per_cell;
    let mut s = Solver::new(spec).unwrap();
    let (dmin, dmax) = s.domain();
    let dx = s.cell_size();
    let n = s.grid_size();
    let mut alive: HashSet<i64> = s.frame().ids.unwrap().into_iter().collect();
    let mut dead: HashSet<i64> = HashSet::new();
    let mut max_id = alive.iter().copied().max().unwrap();
    let (mut added, mut removed) = (0, 0);
    for f in 0..40 {
        let fr = s.step_frame(1.0 / FPS).unwrap();
        let ids = fr.ids.as_ref().unwrap();
        let now: HashSet<i64> = ids.iter().copied().collect();
        assert_eq!(now.len(), ids.len(), "frame {f}: duplicate ids");
        for id in &now {
            assert!(!dead.contains(id), "frame {f}: removed id {id} came back");
            if !alive.contains(id) {
                assert!(
                    *id > max_id,
                    "frame {f}: new id {id} not fresh (max was {max_id})"
                );
            }
        }
        let gone: Vec<i64> = alive.difference(&now).copied().collect();
        dead.extend(gone);
        max_id = max_id.max(now.iter().copied().max().unwrap());
        alive = now;
        added += s.stats().added;
        removed += s.stats().removed;
        // No cell holds more than max_per_cell particles after reseeding.
        let mut count = vec![0usize; n[0] * n[1] * n[2]];
        for p in &fr.positions {
            let c: Vec<usize> = (0..3)
                .map(|a| (((p[a] - dmin[a]) / dx) as usize).min(n[a] - 1))
                .collect();
            count[c[0] + n[0] * (c[1] + n[1] * c[2])] += 1;
        }
        assert!(
            count.iter().all(|&c| c <= max),
            "frame {f}: a cell exceeds {max}"
        );
        assert!(fr
            .positions
            .iter()
            .all(|p| (0..3).all(|a| p[a] >= dmin[a] && p[a] <= dmax[a])));
    }
    eprintln!("reseeding over 40 frames: +{added} -{removed}");
    assert!(
        added > 0 && removed > 0,
        "reseeding never ran: +{added} -{removed}"
    );
}

#[test]
fn particles_stay_out_of_the_solid_block() {
    let spec = SceneSpec::preset(Preset::DamBreak, 16);
    let ObstacleSpec::Box { min, max } = spec.solids[0].clone() else {
        panic!("dam-break has a box obstacle")
    };
    let mut s = Solver::new(spec).unwrap();
    assert!(matches!(s.obstacles()[0], ObstacleSpec::Domain { .. }));
    assert_eq!(s.obstacles()[1], ObstacleSpec::Box { min, max });
    let mut hit = false;
    for f in 0..30 {
        let fr = s.step_frame(1.0 / FPS).unwrap();
        for p in &fr.positions {
            let inside = (0..3).all(|a| p[a] > min[a] + 1e-4 && p[a] < max[a] - 1e-4);
            assert!(!inside, "frame {f}: particle at {p:?} inside the block");
            // Something reaches the block's faces (x = 0.625 or z = 0.625 sides, or its top).
            let near = (0..3).all(|a| p[a] > min[a] - 0.05 && p[a] < max[a] + 0.05);
            hit |= near;
        }
    }
    assert!(hit, "the wave never reached the block");
}

#[test]
fn presets_have_the_documented_size() {
    for p in Preset::ALL {
        assert_eq!(p.name().parse::<Preset>().unwrap(), p);
        let s = Solver::new(SceneSpec::preset(p, upres::sim::DEFAULT_RESOLUTION)).unwrap();
        eprintln!("{p}: {:?} cells, {} particles", s.grid_size(), s.len());
        assert!(
            (50_000..200_000).contains(&s.len()),
            "{p}: {} particles",
            s.len()
        );
        assert_eq!(s.grid_size()[0], 48);
        assert!((s.particle_spacing() - s.cell_size() / 2.0).abs() < 1e-7);
        let f = s.frame();
        assert!(f.mask.is_none() && f.velocities.is_some());
    }
    let err = "splash".parse::<Preset>().unwrap_err().to_string();
    assert!(
        err.contains("double-drop") && err.contains("splash"),
        "{err}"
    );
}

#[test]
fn bad_settings_are_clear_errors() {
    type Edit = Box<dyn Fn(&mut SceneSpec)>;
    let cases: Vec<(&str, Edit)> = vec![
        ("resolution", Box::new(|s| s.resolution = 2)),
        ("resolution", Box::new(|s| s.resolution = 100_000)),
        ("resolution", Box::new(|s| s.domain_max[1] = 0.01)),
        (
            "resolution",
            Box::new(|s| {
                // 512³ cells is within the cell limit, but a full box of liquid is ~1e9 particles.
                s.domain_max = [1.0; 3];
                s.resolution = 512;
                s.liquid = vec![liquid_box([0.0; 3], [1.0; 3])];
            }),
        ),
        ("domain", Box::new(|s| s.domain_max[0] = f32::NAN)),
        ("domain", Box::new(|s| s.domain_max[2] = -1.0)),
        ("liquid", Box::new(|s| s.liquid.clear())),
        (
            "liquid[0]",
            Box::new(|s| s.liquid[0] = liquid_box([0.5; 3], [0.1; 3])),
        ),
        (
            "liquid",
            Box::new(|s| s.liquid = vec![liquid_box([5.0; 3], [6.0; 3])]),
        ),
        (
            "solids[0]",
            Box::new(|s| {
                s.solids = vec![ObstacleSpec::Plane {
                    point: [0.0; 3],
                    normal: [0.0, 1.0, 0.0],
                }]
            }),
        ),
        (
            "solids[0]",
            Box::new(|s| {
                s.solids = vec![ObstacleSpec::Sphere {
                    center: [0.5; 3],
                    radius: -1.0,
                }]
            }),
        ),
        ("flip_ratio", Box::new(|s| s.settings.flip_ratio = 1.5)),
        ("cfl", Box::new(|s| s.settings.cfl = 0.0)),
        (
            "gravity",
            Box::new(|s| s.settings.gravity[1] = f32::INFINITY),
        ),
        (
            "seeds_per_axis",
            Box::new(|s| s.settings.seeds_per_axis = 0),
        ),
        ("min_per_cell", Box::new(|s| s.settings.min_per_cell = 9)),
        ("max_per_cell", Box::new(|s| s.settings.max_per_cell = 7)),
        (
            "density_correction",
            Box::new(|s| s.settings.density_correction = -0.1),
        ),
        (
            "pcg_tolerance",
            Box::new(|s| s.settings.pcg_tolerance = 0.0),
        ),
        (
            "pcg_max_iterations",
            Box::new(|s| s.settings.pcg_max_iterations = 0),
        ),
    ];
    for (name, edit) in cases {
        let mut spec = SceneSpec::preset(Preset::PoolDrop, 8);
        edit(&mut spec);
        match Solver::new(spec) {
            Err(UpresError::Param(e)) => {
                assert_eq!(e.name, format!("sim.{name}"), "{e}");
                assert!(!e.reason.is_empty());
            }
            Err(e) => panic!("{name}: wrong error kind {e}"),
            Ok(_) => panic!("{name}: accepted"),
        }
    }
    let mut s = Solver::new(SceneSpec::preset(Preset::PoolDrop, 8)).unwrap();
    for dt in [0.0, -1.0, f32::NAN, 1e3] {
        assert!(
            matches!(s.step_frame(dt), Err(UpresError::Param(_))),
            "dt {dt}"
        );
    }
}
