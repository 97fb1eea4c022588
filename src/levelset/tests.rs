//! Unit tests of the level set on analytic shapes (sampled with exact normals).

use super::*;
use crate::surface::init::{fibonacci_sphere, samples_for};

/// λc = 1, λf = 0.25: voxel 0.125, background 0.375.
fn settings() -> LevelSetSettings {
    LevelSetSettings::from_resolved(&Params::with_lambda_c(1.0).resolve().unwrap())
}

fn frame(pos: Vec<Vec3>, nrm: Vec<Vec3>) -> SurfaceFrame {
    SurfaceFrame {
        rest: pos.clone(),
        positions: pos,
        normals: nrm,
        ..Default::default()
    }
}

fn sphere(c: Vec3, rho: f32, spacing: f32, twist: f32) -> SurfaceFrame {
    let dirs = fibonacci_sphere(samples_for(rho, spacing), twist);
    frame(dirs.iter().map(|d| c + d * rho).collect(), dirs)
}

fn merge(a: &SurfaceFrame, b: &SurfaceFrame) -> SurfaceFrame {
    let mut s = a.clone();
    s.positions.extend_from_slice(&b.positions);
    s.rest.extend_from_slice(&b.rest);
    s.normals.extend_from_slice(&b.normals);
    s
}

fn centre(b: &NarrowBand, ijk: [i32; 3]) -> Vec3 {
    Vec3::new(ijk[0] as f32, ijk[1] as f32, ijk[2] as f32) * b.voxel_size
}

/// Every voxel of the band's box (padded): presence where `|d| < bg − margin`, absence where
/// `|d| > bg + margin`, and the worst value error over present voxels with `|d| < bg`.
fn compare<F: Fn(&Vec3) -> f32>(b: &NarrowBand, dist: F, margin: f32) -> f32 {
    let (lo, hi) = b.bounds().expect("empty band");
    let mut worst = 0.0f32;
    for i in lo[0] - 3..=hi[0] + 3 {
        for j in lo[1] - 3..=hi[1] + 3 {
            for k in lo[2] - 3..=hi[2] + 3 {
                let x = centre(b, [i, j, k]);
                let d = dist(&x);
                match b.get([i, j, k]) {
                    Some(v) => {
                        assert!(
                            d.abs() <= b.background + margin,
                            "voxel {:?} present with value {v} but analytic distance {d}",
                            [i, j, k]
                        );
                        if d.abs() < b.background && (v - d).abs() > worst {
                            worst = (v - d).abs();
                            if std::env::var_os("LS_DEBUG").is_some() {
                                eprintln!("worst so far at {:?}: {v} vs {d}", [i, j, k]);
                            }
                        }
                    }
                    None => assert!(
                        d.abs() >= b.background - margin,
                        "voxel {:?} missing, analytic distance {d}",
                        [i, j, k]
                    ),
                }
            }
        }
    }
    worst
}

/// Flood fill over the band's box padded by 2 voxels: no leak and the inside not connected to
/// the outside. Returns the box and the fill.
fn closed(b: &NarrowBand) -> ([i32; 3], [i32; 3], FloodFill) {
    let (lo, hi) = b.bounds().expect("empty band");
    let lo = [lo[0] - 2, lo[1] - 2, lo[2] - 2];
    let hi = [hi[0] + 2, hi[1] + 2, hi[2] + 2];
    let ff = b.flood_fill(lo, hi, 20_000_000).unwrap();
    assert_eq!(
        ff.leaks, 0,
        "regions bordered by both signs, e.g. at {:?}",
        ff.example
    );
    assert_eq!(ff.open_to_outside, 0, "inside connected to the outside");
    (lo, hi, ff)
}

/// Flood fill over the padded box: no leak, the inside is not connected to the outside, and
/// the reconstructed sign (flood fill and `value_at`) matches `dist` wherever `|dist|` exceeds
/// `margin`. Returns the number of enclosed inside regions.
fn closed_and_signed<F: Fn(&Vec3) -> f32>(b: &NarrowBand, dist: F, margin: f32) -> usize {
    let (lo, hi, ff) = closed(b);
    if std::env::var_os("LS_DEBUG").is_some() {
        for (c, v) in b.iter() {
            let d = dist(&centre(b, c));
            if (d < -margin && v > 0.0) || (d > margin && v < 0.0) {
                eprintln!("wrong sign at {c:?}: {v} vs {d}");
            }
        }
    }
    let mut wrong = 0;
    for i in lo[0]..=hi[0] {
        for j in lo[1]..=hi[1] {
            for k in lo[2]..=hi[2] {
                let d = dist(&centre(b, [i, j, k]));
                let s = ff.sign_at([i, j, k]);
                let v = b.value_at([i, j, k]);
                assert_eq!(
                    v < 0.0,
                    s < 0,
                    "value_at and flood fill differ at {:?}",
                    [i, j, k]
                );
                if (d < -margin && s > 0) || (d > margin && s < 0) {
                    wrong += 1;
                }
            }
        }
    }
    assert_eq!(wrong, 0, "voxels with the wrong sign");
    ff.inside_regions
}

#[test]
fn sphere_band_is_complete_accurate_and_closed() {
    let s = settings();
    let h = s.voxel_size;
    let c = Vec3::new(0.03, -0.07, 0.11);
    let rho = 1.3;
    let surf = sphere(c, rho, s.point_spacing, 0.37);
    let b = build_level_set(&surf, None, &s).unwrap();
    b.check().unwrap();
    assert_eq!(b.background, 3.0 * h);
    let dist = |x: &Vec3| (x - c).norm() - rho;
    let worst = compare(&b, dist, 0.05 * h);
    eprintln!(
        "sphere: {} voxels, worst error {} voxels",
        b.len(),
        worst / h
    );
    assert!(worst < 0.1 * h, "worst error {} voxels", worst / h);
    let inside = closed_and_signed(&b, dist, 0.01 * h);
    assert_eq!(inside, 1, "one deep inside region");
    // Sampling: deep inside is −background, far outside +background, the surface ≈ 0.
    assert!((b.sample(&c) + b.background).abs() < 1e-6);
    assert!((b.sample(&(c + Vec3::new(5.0, 0.0, 0.0))) - b.background).abs() < 1e-6);
    for p in surf.positions.iter().step_by(7) {
        assert!(b.sample(p).abs() < 0.1 * h, "{}", b.sample(p));
    }
}

#[test]
fn trilinear_sampling_interpolates_voxel_values() {
    let s = settings();
    let surf = sphere(Vec3::zeros(), 1.0, s.point_spacing, 0.1);
    let b = build_level_set(&surf, None, &s).unwrap();
    let h = b.voxel_size;
    let ijk = [8, 1, -2];
    let v0 = b.value_at(ijk);
    let v1 = b.value_at([9, 1, -2]);
    assert_eq!(b.sample(&centre(&b, ijk)), v0);
    let mid = centre(&b, ijk) + Vec3::new(0.5 * h, 0.0, 0.0);
    assert!((b.sample(&mid) - 0.5 * (v0 + v1)).abs() < 1e-6);
    assert!(b.get(ijk).is_some() && b.get([0, 0, 0]).is_none());
}

/// A flat square patch of points at z = 0 (spacing `sp`), normals +z, displaced by `d(x, y)`.
fn bumped_patch(sp: f32, half: f32, d: impl Fn(f32, f32) -> f32) -> SurfaceFrame {
    let n = (half / sp) as i32;
    let mut s = SurfaceFrame::default();
    for a in -n..=n {
        for b in -n..=n {
            // Hexagonal rows.
            // Off the voxel lattice (no point on a voxel centre).
            let x = (a as f32 + if b % 2 == 0 { 0.37 } else { 0.87 }) * sp;
            let y = (b as f32 + 0.21) * sp * 0.866;
            let r = Vec3::new(x, y, 0.0);
            let w = d(x, y);
            s.rest.push(r);
            s.positions.push(r + Vec3::z() * w);
            s.normals.push(Vec3::z());
            s.wave.push(w);
        }
    }
    s
}

/// Zero crossing of the band along z at (x, y), by bisection of the trilinear samples.
fn crossing(b: &NarrowBand, x: f32, y: f32, z0: f32, z1: f32) -> f32 {
    let f = |z: f32| b.sample(&Vec3::new(x, y, z));
    let (mut lo, mut hi) = (z0, z1);
    assert!(
        f(lo) < 0.0 && f(hi) > 0.0,
        "no crossing at ({x}, {y}): {} {}",
        f(lo),
        f(hi)
    );
    for _ in 0..40 {
        let m = 0.5 * (lo + hi);
        if f(m) < 0.0 {
            lo = m;
        } else {
            hi = m;
        }
    }
    0.5 * (lo + hi)
}

#[test]
fn the_zero_crossing_follows_the_displacement() {
    let s = settings();
    let h = s.voxel_size;
    let (amp, w) = (2.0 * h, 0.6);
    let bump = |x: f32, y: f32| amp * (-(x * x + y * y) / (w * w)).exp();
    let surf = bumped_patch(0.9 * s.point_spacing, 2.5, bump);
    let b = build_level_set(&surf, None, &s).unwrap();
    b.check().unwrap();
    let mut worst = 0.0f32;
    for &(x, y) in &[
        (0.0, 0.0),
        (0.2, 0.1),
        (0.4, -0.3),
        (0.0, 0.7),
        (1.4, 0.0),
        (-1.2, 0.9),
    ] {
        let z = crossing(&b, x, y, -0.3, 0.6);
        let want = bump(x, y);
        eprintln!("bump at ({x}, {y}): crossing {z}, displaced surface {want}");
        worst = worst.max((z - want).abs());
    }
    eprintln!("bump: worst {} voxels", worst / h);
    assert!(worst < 0.15 * h, "worst {} voxels", worst / h);
    // The top moved by the displacement (the rest surface would cross at 0).
    assert!(crossing(&b, 0.0, 0.0, -0.3, 0.6) > 0.9 * amp);
}

/// Points scattered ±0.3 voxel about a plane (the regularization leaves such noise): the
/// field grows by one voxel per voxel along the normal through the zero crossing, also above
/// the points that stand out of the fitted plane (a bound at the nearest point's distance
/// kinked it there).
#[test]
fn scattered_points_give_a_distance_without_kinks() {
    let s = settings();
    let h = s.voxel_size;
    let mut surf = bumped_patch(0.9 * s.point_spacing, 2.5, |_, _| 0.0);
    for (k, p) in surf.positions.iter_mut().enumerate() {
        // A fixed scatter (golden-ratio sequence) in [−0.3, 0.3] voxels.
        p.z = (((k as f32 * 0.618_034).fract()) - 0.5) * 0.6 * h;
    }
    surf.rest = surf.positions.clone();
    let b = build_level_set(&surf, None, &s).unwrap();
    let (mut worst, mut columns) = (0.0f32, 0);
    let n = (1.5 / h) as i32;
    for i in -n..=n {
        for j in -n..=n {
            let v: Vec<f32> = (-2..=2).map(|k| b.value_at([i, j, k])).collect();
            // The steps between the voxels next to the crossing (values within 1.5 voxels).
            for k in 0..4 {
                if v[k].abs() < 1.5 * h && v[k + 1].abs() < 1.5 * h {
                    worst = worst.max(((v[k + 1] - v[k]) / h - 1.0).abs());
                }
            }
            columns += 1;
        }
    }
    eprintln!("scattered plane: {columns} columns, worst step error {worst} (× voxel)");
    assert!(worst < 0.05, "worst step error {worst}");
}

#[test]
fn tilted_normals_sharpen_the_bump() {
    // Without the normal correction the fit sees flat normals and smooths the bump.
    let mut s = settings();
    let h = s.voxel_size;
    let (amp, w) = (2.0 * h, 0.45);
    let bump = |x: f32, y: f32| amp * (-(x * x + y * y) / (w * w)).exp();
    let surf = bumped_patch(0.9 * s.point_spacing, 2.0, bump);
    let with = build_level_set(&surf, None, &s).unwrap();
    s.displaced_normals = false;
    let without = build_level_set(&surf, None, &s).unwrap();
    let e_with = (crossing(&with, 0.0, 0.0, -0.3, 0.6) - amp).abs();
    let e_without = (crossing(&without, 0.0, 0.0, -0.3, 0.6) - amp).abs();
    eprintln!(
        "bump top error: {} voxels with, {} without tilt",
        e_with / h,
        e_without / h
    );
    assert!(e_with < 0.5 * e_without && e_with < 0.2 * h);
}

#[test]
fn droplets_smaller_than_the_band_have_closed_negative_cores() {
    // (Droplets of 0.3 λc: kept here, specks by default.)
    let s = LevelSetSettings {
        keep_specks: true,
        ..settings()
    };
    let h = s.voxel_size;
    let rho = 2.4 * h; // smaller than the 3-voxel band
    let c1 = Vec3::new(0.01, 0.02, -0.03);
    let c2 = c1 + Vec3::new(2.0 * rho + h, 0.0, 0.0); // one voxel between them
    let surf = merge(
        &sphere(c1, rho, s.point_spacing, 0.2),
        &sphere(c2, rho, s.point_spacing, 1.1),
    );
    let b = build_level_set(&surf, None, &s).unwrap();
    b.check().unwrap();
    let dist = |x: &Vec3| ((x - c1).norm() - rho).min((x - c2).norm() - rho);
    // Features one voxel apart are closer than the kernel: the fit blends them a little
    // near the gap, and is accurate on the far sides.
    let worst = compare(&b, dist, 0.75 * h);
    let mut worst_far = 0.0f32;
    for (c, v) in b.iter() {
        let x = centre(&b, c);
        let d = dist(&x);
        if (x.x < c1.x - 0.1 || x.x > c2.x + 0.1) && d.abs() < b.background {
            worst_far = worst_far.max((v - d).abs());
        }
    }
    eprintln!(
        "droplets: {} voxels, worst error {} voxels, {} on the far sides",
        b.len(),
        worst / h,
        worst_far / h
    );
    assert!(worst < 0.75 * h && worst_far < 0.2 * h);
    closed_and_signed(&b, dist, 0.5 * h);
    eprintln!("core values {} {}", b.sample(&c1), b.sample(&c2));
    assert!(b.sample(&c1) < -0.7 * rho && b.sample(&c2) < -0.7 * rho);
    let gap = 0.5 * (c1 + c2);
    assert!(b.sample(&gap) > 0.25 * h, "gap value {}", b.sample(&gap));
}

#[test]
fn a_one_voxel_sheet_is_closed_and_signed() {
    let s = settings();
    let h = s.voxel_size;
    // Oblate ellipsoid: 24 voxels wide, 1.44 voxels thick.
    let (a, c) = (1.5f32, 0.09f32);
    let n =
        (4.0 * std::f32::consts::PI * a * a / (0.866 * (0.8 * s.point_spacing).powi(2))) as usize;
    let dirs = fibonacci_sphere(n, 0.4);
    let pos: Vec<Vec3> = dirs
        .iter()
        .map(|d| Vec3::new(d.x * a, d.y * c, d.z * a))
        .collect();
    let nrm: Vec<Vec3> = pos
        .iter()
        .map(|p| Vec3::new(p.x / (a * a), p.y / (c * c), p.z / (a * a)).normalize())
        .collect();
    let surf = frame(pos, nrm);
    let b = build_level_set(&surf, None, &s).unwrap();
    b.check().unwrap();
    // First-order distance to the ellipsoid.
    let dist = |x: &Vec3| {
        let f = x.x * x.x / (a * a) + x.y * x.y / (c * c) + x.z * x.z / (a * a) - 1.0;
        let g = Vec3::new(
            2.0 * x.x / (a * a),
            2.0 * x.y / (c * c),
            2.0 * x.z / (a * a),
        );
        f / g.norm().max(1e-6)
    };
    closed_and_signed(&b, dist, 0.5 * h);
    // The core of the sheet is negative, one voxel above and below positive.
    for r in [0.0f32, 0.5, 1.0, 1.25] {
        let v = b.value_at([(r / h).round() as i32, 0, 0]);
        assert!(v < 0.0, "midplane at r = {r}: {v}");
        assert!(b.value_at([(r / h).round() as i32, 1, 0]) > 0.0);
        assert!(b.value_at([(r / h).round() as i32, -1, 0]) > 0.0);
    }
}

/// Prints the fit at a voxel (debugging aid: call it from a failing test).
#[allow(dead_code)]
fn debug(surf: &SurfaceFrame, s: &LevelSetSettings, ijk: [i32; 3]) {
    let n: Vec<Vec3> = surf.normals.iter().map(|m| m.normalize()).collect();
    let geo = fit::Geometry::new(s, 0.0);
    let grid = Grid::build(&surf.positions, geo.r_gather);
    let ctx = fit::Context {
        pos: &surf.positions,
        nrm: &n,
        coarse_from: n.len(),
        grid: &grid,
        geo: &geo,
        h: s.voxel_size,
        bg: s.background(),
        contact: None,
        seams: None,
    };
    eprintln!("voxel {ijk:?}: {:?}", ctx.debug_voxel(ijk));
}

#[test]
fn deterministic_across_thread_counts() {
    let s = settings();
    let h = s.voxel_size;
    let mut surf = merge(
        &sphere(Vec3::new(0.1, 0.0, 0.0), 0.9, s.point_spacing, 0.3),
        &sphere(Vec3::new(1.2, 0.4, 0.1), 0.5, s.point_spacing, 0.9),
    );
    // Waves on top, with rest positions, so the normal correction runs too.
    for (p, r) in surf.positions.iter_mut().zip(&surf.rest) {
        *p = r + r.normalize() * (0.6 * h * (7.0 * r.x).sin() * (5.0 * r.z).cos());
    }
    let coarse =
        CoarseFrame::from_positions(vec![Vec3::new(0.1, 0.0, 0.0), Vec3::new(1.2, 0.4, 0.1)]);
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| build_level_set_with_stats(&surf, Some(&coarse), &s).unwrap())
    };
    let (a, sa) = run(1);
    let (b, sb) = run(2);
    assert!(!a.is_empty());
    assert_eq!(a.leaf_origins(), b.leaf_origins());
    assert_eq!(a.leaf_masks(), b.leaf_masks());
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(a.values()), bits(b.values()));
    assert_eq!(sa.coarse_samples, sb.coarse_samples);
}

#[test]
fn bad_inputs_are_errors() {
    let s = settings();
    let good = sphere(Vec3::zeros(), 0.6, s.point_spacing, 0.0);
    let msg = |surf: &SurfaceFrame, coarse: Option<&CoarseFrame>, st: &LevelSetSettings| {
        build_level_set(surf, coarse, st).unwrap_err().to_string()
    };
    let mut f = good.clone();
    f.positions[3].y = f32::NAN;
    assert!(
        msg(&f, None, &s).contains("point 3"),
        "{}",
        msg(&f, None, &s)
    );
    let mut f = good.clone();
    f.normals[5] = Vec3::new(f32::INFINITY, 0.0, 0.0);
    assert!(msg(&f, None, &s).contains("normal"));
    let mut f = good.clone();
    f.normals[5] = Vec3::zeros();
    assert!(msg(&f, None, &s).contains("point 5"));
    let mut f = good.clone();
    f.normals.pop();
    assert!(msg(&f, None, &s).contains("normals"));
    let mut f = good.clone();
    f.rest.pop();
    assert!(msg(&f, None, &s).contains("rest"));
    let mut f = good.clone();
    f.positions[0].x = 1e12;
    assert!(msg(&f, None, &s).contains("too far"));
    let coarse = CoarseFrame::from_positions(vec![Vec3::zeros(), Vec3::new(f32::NAN, 0.0, 0.0)]);
    assert!(msg(&good, Some(&coarse), &s).contains("coarse particle 1"));
    type Change = Box<dyn Fn(&mut LevelSetSettings)>;
    let cases: Vec<(&str, Change)> = vec![
        ("voxel_size", Box::new(|s| s.voxel_size = 0.0)),
        ("voxel_size", Box::new(|s| s.voxel_size = -0.1)),
        ("voxel_size", Box::new(|s| s.voxel_size = f32::NAN)),
        ("half_width", Box::new(|s| s.half_width = 0.5)),
        ("half_width", Box::new(|s| s.half_width = f32::NAN)),
        ("kernel_radius", Box::new(|s| s.kernel_radius = 0.0)),
        (
            "point_spacing",
            Box::new(|s| s.point_spacing = f32::INFINITY),
        ),
        ("kernel_radius", Box::new(|s| s.kernel_radius = 1e6)),
        ("max_voxels", Box::new(|s| s.max_voxels = 0)),
    ];
    for (name, change) in cases {
        let mut st = s.clone();
        change(&mut st);
        let m = msg(&good, None, &st);
        assert!(m.contains(name), "{name}: {m}");
    }
    // Over the cap: refused during the build (a few voxels too many) or early (far too many,
    // before any allocation proportional to the band).
    let mut st = s.clone();
    st.max_voxels = 1000;
    assert!(msg(&good, None, &st).contains("max_voxels"));
    let n_band = build_level_set(&good, None, &s).unwrap().len();
    st.max_voxels = n_band - 1;
    let m = msg(&good, None, &st);
    assert!(m.contains("max_voxels") && !m.contains("about"), "{m}");
    st.max_voxels = n_band;
    assert!(build_level_set(&good, None, &st).is_ok());
    // A voxel 20 times smaller: about 8·10⁵ voxels, refused by the estimate under a cap
    // of 10⁵.
    let mut tiny = s.clone();
    tiny.voxel_size = s.voxel_size / 20.0;
    tiny.max_voxels = 100_000;
    let m = msg(&good, None, &tiny);
    assert!(m.contains("about"), "refused by the estimate: {m}");
    // Fine: the same with a big enough cap.
    st.max_voxels = 1_000_000;
    assert!(build_level_set(&good, None, &st).is_ok());
}

#[test]
fn empty_surface_gives_an_empty_band() {
    let s = settings();
    let b = build_level_set(&SurfaceFrame::default(), None, &s).unwrap();
    assert!(b.is_empty());
    assert_eq!(b.value_at([0, 0, 0]), b.background);
    b.check().unwrap();
}

/// A pool at rest in a box (λc = 1): coarse particles fill the box up to half a cell below
/// the free surface, surface points cover the free surface up to `gap` from the walls.
fn pool(gap: f32) -> (SurfaceFrame, CoarseFrame, LevelSetSettings) {
    let (l, h) = (6.0f32, 3.0f32);
    let mut coarse = CoarseFrame::default();
    let n = (l / 0.5) as i32;
    for i in 0..n {
        for j in 0..n {
            for k in 0..((h - 0.25) / 0.5) as i32 {
                let p = Vec3::new(
                    0.25 + 0.5 * i as f32,
                    0.25 + 0.5 * j as f32,
                    0.25 + 0.5 * k as f32,
                );
                coarse.positions.push(p);
            }
        }
    }
    let sp = 0.25;
    let mut pos = Vec::new();
    let m = ((l - 2.0 * gap) / sp) as i32;
    for a in 0..=m {
        for b in 0..=m {
            pos.push(Vec3::new(
                gap + a as f32 * sp + 0.013,
                gap + b as f32 * sp + 0.031,
                h,
            ));
        }
    }
    let nrm = vec![Vec3::z(); pos.len()];
    let mut s = settings();
    s.obstacles = vec![ObstacleSpec::Domain {
        min: [0.0, 0.0, 0.0],
        max: [l, l, 2.0 * l],
    }];
    (frame(pos, nrm), coarse, s)
}

#[test]
fn a_pool_meets_its_walls_without_a_seam_and_is_cut_inside_them() {
    let (surf, coarse, s) = pool(0.1);
    let b = build_level_set(&surf, Some(&coarse), &s).unwrap();
    b.check().unwrap();
    closed(&b);
    // The free surface stays flat up to the wall and into it (no step, no roll-off), on a
    // side and in a corner.
    for (x, y) in [
        (0.05, 3.0),
        (0.15, 3.0),
        (0.3, 3.0),
        (0.6, 3.0),
        (1.5, 3.0),
        (0.1, 0.1),
        (-0.1, 3.0),
    ] {
        let z = crossing(&b, x, y, 2.5, 3.5);
        assert!(
            (z - 3.0).abs() < 0.1,
            "free surface at ({x}, {y}) is at {z}, not 3"
        );
    }
    // Under the liquid the surface is the wall moved into the solid by the contact depth.
    let depth = s.contact_depth * s.voxel_size;
    for p in [
        Vec3::new(-depth, 3.0, 1.5),
        Vec3::new(3.0, 3.0, -depth),
        Vec3::new(3.0, 6.0 + depth, 1.0),
    ] {
        let v = b.sample(&p);
        assert!(v.abs() < 0.2 * s.voxel_size, "cut at {p:?}: value {v}");
    }
    assert!(b.sample(&Vec3::new(0.2, 3.0, 1.5)) < 0.0);
    assert!(b.sample(&Vec3::new(-depth - 2.0 * s.voxel_size, 3.0, 1.5)) > 0.0);
    // Without the obstacle the coarse closure wraps the particles wherever their band ends.
    let mut open = s.clone();
    open.obstacles.clear();
    let c = build_level_set(&surf, Some(&coarse), &open).unwrap();
    let v = c.sample(&Vec3::new(-depth, 3.0, 1.5));
    assert!(v.abs() > 0.2 * s.voxel_size, "{v}");
}

#[test]
fn specks_and_bubbles_below_half_a_coarse_particle_go_and_droplets_stay() {
    let s = settings();
    let (c0, c1, c2) = (
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(3.0, 0.0, 0.0),
        Vec3::new(0.0, 3.0, 0.0),
    );
    // A body, a speck of 0.3 λc (0.11 λc³, under half the 0.52 λc³ of a ball of radius
    // λc/2) and a droplet of 0.55 λc (0.70 λc³, more than a particle's worth).
    // Inside the body, a bubble of 0.3 λc (its points' normals face its centre) and one of
    // 0.55 λc.
    let (c3, c4) = (Vec3::new(0.9, 0.0, 0.0), Vec3::new(-0.9, 0.0, 0.0));
    let bubble = |c: Vec3, rho: f32| {
        let mut b = sphere(c, rho, s.point_spacing, 0.2);
        b.normals.iter_mut().for_each(|n| *n = -*n);
        b
    };
    let surf = merge(
        &merge(
            &merge(
                &sphere(c0, 2.0, s.point_spacing, 0.0),
                &sphere(c1, 0.3, s.point_spacing, 0.4),
            ),
            &sphere(c2, 0.55, s.point_spacing, 0.9),
        ),
        &merge(&bubble(c3, 0.3), &bubble(c4, 0.55)),
    );
    let (b, st) = build_level_set_with_stats(&surf, None, &s).unwrap();
    assert_eq!(st.specks_removed, 1);
    assert_eq!(st.bubbles_filled, 1);
    assert!(b.sample(&c0) < 0.0 && b.sample(&c2) < 0.0);
    assert!(b.sample(&c1) > 0.0, "speck kept: {}", b.sample(&c1));
    assert!(b.sample(&c3) < 0.0, "small bubble kept: {}", b.sample(&c3));
    assert!(b.sample(&c4) > 0.0, "bubble filled: {}", b.sample(&c4));
    b.check().unwrap();
    // The small bubble leaves no zero crossing.
    assert!(b
        .zero_crossings()
        .iter()
        .all(|x| ((x - c3).norm() - 0.3).abs() > 0.1));
    let dist = |x: &Vec3| {
        ((x - c0).norm() - 2.0)
            .max(0.55 - (x - c4).norm())
            .min((x - c2).norm() - 0.55)
    };
    closed_and_signed(&b, dist, 0.5 * s.voxel_size);
    let keep = LevelSetSettings {
        keep_specks: true,
        ..s
    };
    let (k, st) = build_level_set_with_stats(&surf, None, &keep).unwrap();
    assert_eq!((st.specks_removed, st.bubbles_filled), (0, 0));
    assert!(k.sample(&c1) < 0.0);
    assert!(k.sample(&c3) > 0.0);
}

/// A seam: inside a block of coarse liquid, two faces that have run into each other (the
/// lower liquid's top, normals up, and the upper one's underside, normals down, 0.1 apart),
/// each sampled on alternate sites of one lattice as the engine leaves them. The coarse
/// liquid closes the gap between them; without the coarse particles it stays open.
#[test]
fn a_seam_between_two_faces_run_into_each_other_is_closed() {
    let (l, h) = (6.0f32, 6.0f32);
    let mut coarse = CoarseFrame::default();
    let n = (l / 0.5) as i32;
    for i in 0..n {
        for j in 0..n {
            for k in 0..(h / 0.5) as i32 {
                let c = |a: i32| 0.25 + 0.5 * a as f32;
                coarse.positions.push(Vec3::new(c(i), c(j), c(k)));
            }
        }
    }
    let sp = 0.25;
    let (mut pos, mut nrm) = (Vec::new(), Vec::new());
    let m = (l / sp) as i32;
    for a in 0..=m {
        for b in 0..=m {
            let (x, y) = (a as f32 * sp + 0.013, b as f32 * sp + 0.031);
            pos.push(Vec3::new(x, y, h));
            nrm.push(Vec3::z());
            if (1.5..=4.5).contains(&x) && (1.5..=4.5).contains(&y) {
                let up = (a + b) % 2 == 0;
                pos.push(Vec3::new(x, y, if up { 2.95 } else { 3.05 }));
                nrm.push(if up { Vec3::z() } else { -Vec3::z() });
            }
        }
    }
    let surf = frame(pos, nrm);
    let s = settings();
    let (b, st) = build_level_set_with_stats(&surf, Some(&coarse), &s).unwrap();
    b.check().unwrap();
    assert!(st.seam_points > 100, "{} seam points", st.seam_points);
    let outside_in = |b: &NarrowBand| {
        let mut n = 0;
        for i in 16..=32 {
            for j in 16..=32 {
                for k in 20..=28 {
                    n += (b.value_at([i, j, k]) > 0.0) as usize;
                }
            }
        }
        n
    };
    assert_eq!(outside_in(&b), 0, "outside voxels at the seam");
    // The top face is where it was.
    let z = crossing(&b, 3.0, 3.0, 5.5, 6.5);
    assert!((z - h).abs() < 0.05, "top at {z}");
    // The points alone keep the gap between the faces open.
    let open = build_level_set(&surf, None, &s).unwrap();
    assert!(outside_in(&open) > 100, "{}", outside_in(&open));
}

/// The bricks of a set of boxes, sorted and unique, by enumerating every key (the reference).
fn bricks_sorted(ranges: &[[[i32; 3]; 2]]) -> Vec<[i32; 3]> {
    let mut keys = Vec::new();
    for [lo, hi] in ranges {
        for i in lo[0]..=hi[0] {
            for j in lo[1]..=hi[1] {
                for k in lo[2]..=hi[2] {
                    keys.push([i, j, k]);
                }
            }
        }
    }
    keys.sort_unstable();
    keys.dedup();
    keys
}

#[test]
fn bricks_of_boxes_are_sorted_and_unique_with_the_bitmap_and_the_sort() {
    let mut rng = crate::hash::TestRng::new(7);
    let mut boxes = |n: usize, spread: i32| -> Vec<[[i32; 3]; 2]> {
        (0..n)
            .map(|_| {
                let lo = [0; 3].map(|_| (rng.unit() * spread as f32) as i32 - spread / 2);
                let hi = [0, 1, 2].map(|a| lo[a] + (rng.unit() * 3.0) as i32);
                [lo, hi]
            })
            .collect()
    };
    // Dense boxes (the bitmap), and two clusters a million bricks apart (the sort).
    let dense = boxes(500, 40);
    let mut sparse = boxes(50, 10);
    let far = |c: i32| c + 1_000_000;
    sparse.extend(boxes(50, 10).iter().map(|[l, h]| [l.map(far), h.map(far)]));
    for r in [dense, sparse, Vec::new()] {
        assert_eq!(bricks_in(&r), bricks_sorted(&r));
    }
}
