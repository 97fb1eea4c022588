//! The engine against the paper's own claims (issue 2, tests 3–10).

use crate::kernel::WeightSet;
use crate::obstacles::{ObstacleSpec, Obstacles};
use crate::scene;
use crate::surface::band::CoarseField;
use crate::surface::cloud::Cloud;
use crate::surface::points::SurfacePoints;
use crate::surface::resample::representatives;
use crate::waves::curvature::curvature;
use crate::waves::laplacian::Laplacian;
use crate::{CoarseFrame, Engine, Params, SurfaceFrame, Vec3};

fn params(lc: f32, k: f32) -> Params {
    let mut p = Params::with_lambda_c(lc);
    p.upres_factor = Some(k);
    p
}

fn nn_distances(x: &[Vec3], max: f32) -> Vec<f32> {
    let g = crate::grid::Grid::build(x, max);
    x.iter()
        .enumerate()
        .map(|(i, p)| {
            let mut best = f32::MAX;
            g.for_each_within(p, max, |j, d2| {
                if j as usize != i {
                    best = best.min(d2.sqrt());
                }
            });
            best
        })
        .collect()
}

/// The largest magnitude in `v` (0 for none).
fn max_abs(v: &[f32]) -> f32 {
    v.iter().map(|d| d.abs()).fold(0.0f32, f32::max)
}

/// A second engine continuing from `e`'s state (the same parameters).
fn fork(e: &Engine) -> Engine {
    Engine::with_state(e.params().clone(), e.state().clone()).unwrap()
}

fn mean_sd(v: &[f32]) -> (f32, f32) {
    let m = v.iter().sum::<f32>() / v.len() as f32;
    let s = (v.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / v.len() as f32).sqrt();
    (m, s)
}

// ---------------------------------------------------------------- 3. curvature thresholds

/// Eq 13 at the point of interest through the production path (representatives included).
fn curvature_at(x: &[Vec3], n: &[Vec3], probe: usize, lc: f32, lf: f32) -> f32 {
    let p = params(lc, lc / lf).resolve().unwrap();
    let ids: Vec<u64> = (0..x.len() as u64).collect();
    let reps = representatives(x, &ids, p.representative_spacing, p.lambda_f);
    let cloud = Cloud::build(
        x,
        n,
        reps.as_deref(),
        &Obstacles::default(),
        p.curvature_radius,
    );
    curvature(&x[probe..probe + 1], &n[probe..probe + 1], &cloud)[0]
}

#[test]
fn curvature_of_a_drop_is_c_max() {
    let lc = 1.0;
    let lf = lc / 24.0;
    let n = crate::surface::init::samples_for(lc, lf);
    let dirs = crate::surface::init::fibonacci_sphere(n, 0.0);
    let x: Vec<Vec3> = dirs.iter().map(|d| d * lc).collect();
    // Average over several probe points (the lattice is not rotation invariant).
    let probes: Vec<usize> = (0..8).map(|i| i * n / 8 + n / 16).collect();
    let c: f32 = probes
        .iter()
        .map(|&i| curvature_at(&x, &dirs, i, lc, lf))
        .sum::<f32>()
        / 8.0;
    let want = 0.150 * lc;
    eprintln!("sphere curvature {c} (want {want})");
    assert!(
        (c - want).abs() < 0.03 * want,
        "sphere curvature {c}, want {want}"
    );
}

#[test]
fn curvature_of_a_sheet_rim_is_c_min() {
    let lc = 1.0;
    let lf = lc / 24.0;
    // Half cylinder of radius λc along x (y ≥ 0), continued by two flat sheets z = ±λc below.
    let mut x = Vec::new();
    let mut n = Vec::new();
    let na = (std::f32::consts::PI * lc / lf).round() as i32;
    let nx = (6.0 * lc / lf) as i32;
    for ix in -nx / 2..=nx / 2 {
        let px = ix as f32 * lf;
        let shift = if ix % 2 == 0 { 0.0 } else { 0.5 };
        for ia in 0..na {
            let th = -std::f32::consts::FRAC_PI_2
                + (ia as f32 + shift) * std::f32::consts::PI / na as f32;
            let d = Vec3::new(0.0, th.cos(), th.sin());
            x.push(Vec3::new(px, 0.0, 0.0) + d * lc);
            n.push(d);
        }
        for iy in 1..(2.0 * lc / lf) as i32 {
            for s in [-1.0f32, 1.0] {
                x.push(Vec3::new(px, -(iy as f32 - shift) * lf, s * lc));
                n.push(Vec3::new(0.0, 0.0, s));
            }
        }
    }
    let top: Vec<usize> = (0..x.len())
        .filter(|&i| x[i].x.abs() < 1.0 && (x[i].y - lc).abs() < 1e-3)
        .collect();
    assert!(!top.is_empty());
    let c: f32 = top
        .iter()
        .map(|&i| curvature_at(&x, &n, i, lc, lf))
        .sum::<f32>()
        / top.len() as f32;
    let want = 0.0771 * lc;
    eprintln!("rim curvature {c} (want {want})");
    assert!(
        (c - want).abs() < 0.03 * want,
        "rim curvature {c}, want {want}"
    );
}

// ---------------------------------------------------------------- a flat sheet from the engine

/// The top face of a resting slab after the first frame: (all points, indices of flat
/// interior points of the top face).
fn flat_sheet(lc: f32, k: f32, size: f32) -> (SurfacePoints, Vec<usize>, Engine) {
    let f = scene::slab(Vec3::zeros(), Vec3::new(size, 2.0 * lc, size), lc);
    let mut e = Engine::new(params(lc, k)).unwrap();
    e.step(&f).unwrap();
    let pts = e.state().points.clone();
    let top_y = pts.x.iter().map(|p| p.y).fold(f32::MIN, f32::max);
    let idx: Vec<usize> = (0..pts.len())
        .filter(|&i| {
            let p = pts.x[i];
            pts.n[i].y > 0.99
                && p.y > top_y - 0.2 * lc
                && p.x > 3.0 * lc
                && p.x < size - 3.0 * lc
                && p.z > 3.0 * lc
                && p.z < size - 3.0 * lc
        })
        .collect();
    (pts, idx, e)
}

fn laplacian_of(pts: &SurfacePoints, p: &crate::params::Resolved) -> Laplacian {
    let cloud = Cloud::build(
        &pts.x,
        &pts.n,
        None,
        &Obstacles::default(),
        p.laplacian_radius,
    );
    Laplacian::build(&pts.x, &pts.n, &cloud, p.laplacian_correction)
}

// ---------------------------------------------------------------- 4. Laplacian

#[test]
fn laplacian_of_sines_on_a_regularized_sheet() {
    let (lc, k) = (1.0, 4.0);
    let (pts, idx, e) = flat_sheet(lc, k, 12.0);
    assert!(idx.len() > 200, "{} flat points", idx.len());
    let p = e.resolved().clone();
    let lap = laplacian_of(&pts, &p);
    for wl in [8.0f32, 12.0, 16.0] {
        let kk = std::f32::consts::TAU / (wl * p.lambda_f);
        let dir = Vec3::new(0.8, 0.0, 0.6);
        let h: Vec<f32> = pts.x.iter().map(|x| (kk * x.dot(&dir)).sin()).collect();
        let mut lh = vec![0.0; h.len()];
        lap.apply(&h, &mut lh);
        // Amplitude: the least-squares ratio of Δh to −k²h over the flat interior.
        let ratio: f64 = idx.iter().map(|&i| (lh[i] * h[i]) as f64).sum::<f64>()
            / idx
                .iter()
                .map(|&i| (-kk * kk * h[i] * h[i]) as f64)
                .sum::<f64>();
        // Per-point scatter around −k²h (the meshless operator on an irregular point set).
        let (mut num, mut den) = (0.0f64, 0.0f64);
        for &i in &idx {
            let want = -kk * kk * h[i];
            num += ((lh[i] - want) as f64).powi(2);
            den += (want as f64).powi(2);
        }
        let scatter = (num / den).sqrt();
        eprintln!("wavelength {wl} λf: ratio {ratio}, scatter {scatter}");
        assert!(
            (ratio - 1.0).abs() < 0.05,
            "wavelength {wl} λf: Δh / (−k²h) = {ratio}"
        );
        // The self-adjoint form (each coupling the mean of i's and j's, which keeps every
        // wave mode bounded) is not exact on linear functions: a pointwise error of about
        // k^1.5, relative 0.13, 0.15, 0.19 at 8, 12, 16 λf (the amplitude stays within 1%).
        assert!(
            scatter < 0.22,
            "wavelength {wl} λf: per-point RMS deviation {scatter}"
        );
    }
    // Without the bias correction the operator is eq 15 exactly: low by ~5% at 8λf.
    let mut raw = p.clone();
    raw.laplacian_correction = false;
    let lap = laplacian_of(&pts, &raw);
    let kk = std::f32::consts::TAU / (8.0 * p.lambda_f);
    let h: Vec<f32> = pts.x.iter().map(|x| (kk * x.x).sin()).collect();
    let mut lh = vec![0.0; h.len()];
    lap.apply(&h, &mut lh);
    let ratio: f64 = idx.iter().map(|&i| (lh[i] * h[i]) as f64).sum::<f64>()
        / idx
            .iter()
            .map(|&i| (-kk * kk * h[i] * h[i]) as f64)
            .sum::<f64>();
    assert!(ratio > 0.92 && ratio < 0.97, "eq 15 alone: {ratio}");
}

#[test]
fn nyquist_waves_stay_bounded_for_1000_steps() {
    let (lc, k) = (1.0, 4.0);
    let (mut pts, idx, e) = flat_sheet(lc, k, 10.0);
    let mut p = e.resolved().clone();
    p.seed_amplitude = 0.0;
    p.wave_damping = 0.0;
    p.max_wave = 1e9;
    p.max_frequency = 1e9;
    let lap = laplacian_of(&pts, &p);
    let nn = nn_distances(&pts.x, p.lambda_f * 2.0);
    let (spacing, _) = mean_sd(&idx.iter().map(|&i| nn[i]).collect::<Vec<_>>());
    // Highest frequency the point spacing can carry: wavelength 2 × spacing, along an axis
    // and along a diagonal of the sheet.
    let kk = std::f32::consts::PI / spacing;
    for dir in [Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.6, 0.0, 0.8)] {
        for i in 0..pts.len() {
            pts.d[i] = 0.01 * (kk * pts.x[i].dot(&dir)).cos();
            pts.v[i] = 0.0;
        }
        let curv = vec![0.0; pts.len()];
        let rms =
            |d: &[f32]| (d.iter().map(|v| (v * v) as f64).sum::<f64>() / d.len() as f64).sqrt();
        let start = rms(&pts.d);
        let mut steps = 0;
        let mut t = 0.0;
        let mut worst = 0.0f64;
        while steps < 1000 {
            steps += crate::waves::evolve(&mut pts, &lap, &curv, &p, t, p.frame_time);
            t += p.frame_time as f64;
            assert!(pts.d.iter().all(|d| d.is_finite()));
            worst = worst.max(rms(&pts.d));
        }
        // An unstable operator grows exponentially (orders of magnitude in 1000 steps); a
        // stable one only exchanges energy between height and velocity.
        assert!(
            worst <= 1.5 * start,
            "Nyquist mode along {dir:?}: RMS grew from {start} to {worst} in {steps} steps"
        );
    }
}

/// A non-finite wave value (or curvature) restarts that point at rest instead of spreading
/// over the surface.
#[test]
fn a_non_finite_wave_value_does_not_spread() {
    let (lc, k) = (1.0, 4.0);
    let (mut pts, idx, e) = flat_sheet(lc, k, 10.0);
    let p = e.resolved().clone();
    let lap = laplacian_of(&pts, &p);
    let mut curv = vec![0.5 * (p.curvature_min + p.curvature_max); pts.len()];
    pts.d[idx[0]] = f32::NAN;
    pts.v[idx[1]] = f32::INFINITY;
    curv[idx[2]] = f32::NAN;
    crate::waves::evolve(&mut pts, &lap, &curv, &p, 0.0, p.frame_time);
    let bad = (0..pts.len())
        .filter(|&i| !(pts.d[i].is_finite() && pts.v[i].is_finite() && pts.a[i].is_finite()))
        .count();
    assert_eq!(bad, 0, "{bad} points with non-finite wave state");
}

/// The substeps of a frame keep `c·Δt ≤ cfl·λf` and the explicit scheme's stability bound
/// `Δt ≤ 2/(c √λmax)` with a 10% margin, and are the fewest that do (one fewer breaks one).
#[test]
fn substeps_keep_c_dt_within_lambda_f() {
    let (pts, _, e) = flat_sheet(1.0, 4.0, 10.0);
    let base = e.resolved().clone();
    let lap = laplacian_of(&pts, &base);
    let lmax = f64::from(lap.spectral_bound());
    let mut binding = [0usize; 2];
    for speed in [0.5f32, 8.0, 40.0, 200.0] {
        for fps in [12.0f32, 24.0, 60.0] {
            for cfl in [0.25f32, 0.5, 1.0] {
                let mut p = base.clone();
                p.wave_speed = speed * p.lambda_c;
                p.cfl = cfl;
                let ft = 1.0 / fps;
                let n = crate::waves::substeps(&p, ft, &lap);
                let ok = |n: u32| {
                    let dt = f64::from(ft) / f64::from(n);
                    let c = f64::from(p.wave_speed);
                    let by_cfl = c * dt <= f64::from(cfl * p.lambda_f) * (1.0 + 1e-6);
                    let stable = dt <= 0.9 * 2.0 / (c * lmax.sqrt()) * (1.0 + 1e-6);
                    (by_cfl, stable)
                };
                let (by_cfl, stable) = ok(n);
                assert!(
                    by_cfl && stable,
                    "c = {speed} λc/s, {fps} fps, cfl {cfl}: {n} substeps"
                );
                if n > 1 {
                    let (c1, s1) = ok(n - 1);
                    assert!(!(c1 && s1), "{n} substeps where {} would do", n - 1);
                    binding[usize::from(c1)] += 1;
                }
            }
        }
    }
    // Both limits decide some of the cases.
    assert!(binding[0] > 0 && binding[1] > 0, "{binding:?}");
}

// ---------------------------------------------------------------- 5. wave speed

/// Radius of the leading crest of a ring centred at `c` on the flat points.
fn crest_radius(pts: &SurfacePoints, idx: &[usize], c: Vec3, bin: f32, rmin: f32) -> f32 {
    let nb = 200;
    let mut sum = vec![0.0f64; nb];
    let mut cnt = vec![0usize; nb];
    for &i in idx {
        let r = ((pts.x[i] - c).component_mul(&Vec3::new(1.0, 0.0, 1.0))).norm();
        let b = (r / bin) as usize;
        if b < nb {
            sum[b] += pts.d[i] as f64;
            cnt[b] += 1;
        }
    }
    let mean: Vec<f64> = (0..nb)
        .map(|b| {
            if cnt[b] > 3 {
                sum[b] / cnt[b] as f64
            } else {
                0.0
            }
        })
        .collect();
    let (mut best, mut bv) = (0usize, f64::MIN);
    for (b, &m) in mean.iter().enumerate() {
        if (b as f32 + 0.5) * bin > rmin && m > bv {
            bv = m;
            best = b;
        }
    }
    // Parabolic refinement of the peak.
    let (l, r) = (mean[best.saturating_sub(1)], mean[(best + 1).min(nb - 1)]);
    let den = l - 2.0 * bv + r;
    let off = if den.abs() > 1e-30 {
        0.5 * (l - r) / den
    } else {
        0.0
    };
    ((best as f64 + 0.5 + off.clamp(-0.5, 0.5)) * bin as f64) as f32
}

#[test]
fn a_pulse_travels_at_the_wave_speed() {
    let (lc, k) = (1.0, 4.0);
    let size = 22.0;
    let (mut pts, _, e) = flat_sheet(lc, k, size);
    let mut p = e.resolved().clone();
    p.seed_amplitude = 0.0;
    p.wave_damping = 0.0;
    p.max_wave = 1e9;
    p.max_frequency = 1e9;
    let c = p.wave_speed;
    let lap = laplacian_of(&pts, &p);
    let top_y = pts.x.iter().map(|p| p.y).fold(f32::MIN, f32::max);
    let centre = Vec3::new(size * 0.5, top_y, size * 0.5);
    let sigma = 0.6 * lc;
    for i in 0..pts.len() {
        let r2 = (pts.x[i] - centre)
            .component_mul(&Vec3::new(1.0, 0.0, 1.0))
            .norm_squared();
        pts.d[i] = if pts.n[i].y > 0.9 {
            0.01 * (-r2 / (2.0 * sigma * sigma)).exp()
        } else {
            0.0
        };
        pts.v[i] = 0.0;
    }
    let idx: Vec<usize> = (0..pts.len())
        .filter(|&i| pts.n[i].y > 0.99 && pts.x[i].y > top_y - 0.2)
        .collect();
    let curv = vec![0.0; pts.len()];
    let mut t = 0.0f64;
    let mut samples = Vec::new();
    let dt = p.frame_time;
    let frames = (7.0 * lc / (c * dt)).ceil() as usize;
    for f in 1..=frames {
        crate::waves::evolve(&mut pts, &lap, &curv, &p, t, dt);
        t += dt as f64;
        let travelled = c * t as f32;
        if f % 4 == 0 && travelled > 2.5 * lc {
            samples.push((
                t as f32,
                crest_radius(&pts, &idx, centre, p.lambda_f * 0.5, travelled * 0.6),
            ));
        }
    }
    // Least-squares slope of crest radius against time.
    let n = samples.len() as f32;
    let (st, sr) = samples
        .iter()
        .fold((0.0, 0.0), |a, s| (a.0 + s.0, a.1 + s.1));
    let (mt, mr) = (st / n, sr / n);
    let num: f32 = samples.iter().map(|s| (s.0 - mt) * (s.1 - mr)).sum();
    let den: f32 = samples.iter().map(|s| (s.0 - mt) * (s.0 - mt)).sum();
    let speed = num / den;
    eprintln!("pulse speed {speed}, c {c}");
    assert!(
        (speed - c).abs() < 0.05 * c,
        "pulse speed {speed}, wave speed {c}; samples {samples:?}"
    );
}

// ---------------------------------------------------------------- 6. regularization

#[test]
fn first_frame_regularizes_a_blob() {
    let (lc, k) = (1.0, 4.0);
    let f = scene::ball(Vec3::zeros(), 3.0 * lc, lc);
    let mut e = Engine::new(params(lc, k)).unwrap();
    let s = e.step(&f).unwrap();
    let p = e.resolved().clone();
    let nn = nn_distances(&s.rest, 2.0 * p.lambda_f);
    let (m, sd) = mean_sd(&nn);
    assert!(sd / m < 0.15, "nearest-neighbour CV {}", sd / m);
    let mut field = CoarseField::new(&f.positions, &p);
    field.prepare(&s.rest);
    let inside = s
        .rest
        .iter()
        .filter(|x| (-0.05..=1.05).contains(&field.eval(x).phi))
        .count();
    assert!(
        inside as f32 >= 0.99 * s.len() as f32,
        "{inside} of {} in the band",
        s.len()
    );
    // Density: a hexagonal packing at spacing λf has 2/(√3 λf²) points per unit area.
    let r_mean = s.rest.iter().map(|x| x.norm()).sum::<f32>() / s.len() as f32;
    let area = 4.0 * std::f32::consts::PI * r_mean * r_mean;
    let expect = area * 2.0 / (3f32.sqrt() * p.lambda_f * p.lambda_f);
    let ratio = s.len() as f32 / expect;
    eprintln!(
        "blob: nn CV {}, {inside}/{} in band, density ratio {ratio}",
        sd / m,
        s.len()
    );
    assert!(
        (ratio - 1.0).abs() < 0.15,
        "{} points, expected {expect} (ratio {ratio})",
        s.len()
    );
}

// ---------------------------------------------------------------- 7. isolated droplet

#[test]
fn a_lone_falling_drop_gets_no_waves() {
    let lc = 1.0;
    let mut e = Engine::new(params(lc, 4.0)).unwrap();
    let mut worst = 0.0f32;
    for f in 0..100 {
        let t = f as f32 / 24.0;
        let frame = CoarseFrame {
            positions: vec![Vec3::new(0.0, 10.0 - 4.0 * t * t, 0.0)],
            ids: Some(vec![7]),
            ..Default::default()
        };
        let s = e.step(&frame).unwrap();
        assert!(!s.is_empty());
        worst = worst.max(max_abs(&s.wave));
    }
    assert!(worst < 1e-6, "max |d| = {worst}");
    // The oscillators did run (the drop is curved): the absence of waves is the scheme's doing.
    assert!(e.state().points.a.iter().all(|&a| a > 0.0));
}

/// A drop resting on a floor straddles the seeding margin (`seed_solid_margin`): its top is
/// seeded and its foot is not. It still gets no waves, because a droplet seeds as one.
#[test]
fn a_drop_resting_on_a_floor_gets_no_waves() {
    let lc = 1.0;
    let mut p = params(lc, 4.0);
    p.obstacles = vec![ObstacleSpec::Plane {
        point: [0.0; 3],
        normal: [0.0, 1.0, 0.0],
    }];
    let mut e = Engine::new(p).unwrap();
    let frame = CoarseFrame {
        positions: vec![Vec3::new(0.0, 0.5 * lc, 0.0)],
        ids: Some(vec![7]),
        ..Default::default()
    };
    let mut worst = 0.0f32;
    for _ in 0..48 {
        let s = e.step(&frame).unwrap();
        assert!(!s.is_empty());
        worst = worst.max(max_abs(&s.wave));
    }
    assert!(worst < 1e-6, "max |d| = {worst}");
    // The drop is seeded (its top is curved), and it straddles the margin.
    let pts = &e.state().points;
    assert!(pts.a.iter().all(|&a| a > 0.0));
    let (lo, hi) = pts
        .x
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, h), x| (l.min(x.y), h.max(x.y)));
    eprintln!("drop from y = {lo} to {hi}");
    let margin = Params::default().seed_solid_margin * lc;
    assert!(
        lo < 0.5 * margin && hi > margin,
        "drop from y = {lo} to {hi}"
    );
}

// ---------------------------------------------------------------- 8. advection

fn rotate(x: &Vec3, angle: f32, centre: &Vec3) -> Vec3 {
    let r = nalgebra::Rotation3::from_axis_angle(
        &nalgebra::Unit::new_normalize(Vec3::new(0.3, 1.0, 0.2)),
        angle,
    );
    r * (x - centre) + centre
}

/// A translation, a rotation about `centre` and both, each with `f` moved by it.
fn rigid_motions(f: &CoarseFrame, centre: &Vec3) -> Vec<(f32, Vec3, CoarseFrame)> {
    [
        (0.0f32, Vec3::new(0.3, -0.2, 0.45)),
        (0.2, Vec3::zeros()),
        (0.1, Vec3::new(-0.1, 0.2, 0.0)),
    ]
    .into_iter()
    .map(|(angle, shift)| {
        let mut g = f.clone();
        for p in &mut g.positions {
            *p = rotate(p, angle, centre) + shift;
        }
        (angle, shift, g)
    })
    .collect()
}

#[test]
fn rigid_coarse_motion_moves_the_surface_rigidly() {
    let lc = 1.0;
    let f0 = scene::ball(Vec3::new(1.0, 2.0, 3.0), 3.0 * lc, lc);
    let mut e = Engine::new(params(lc, 4.0)).unwrap();
    let s0 = e.step(&f0).unwrap();
    let centre = Vec3::new(0.5, 1.5, 2.0);
    for (angle, shift, f1) in rigid_motions(&f0, &centre) {
        let m = crate::surface::advect::correspond(
            &crate::surface::advect::PrevFrame::whole(&f0),
            &f1,
            1.0 / 24.0,
        );
        let mut x = s0.rest.clone();
        let keep = crate::surface::advect::advect(&mut x, &m, 2.0 * lc, true);
        assert!(keep.iter().all(|&k| k));
        let worst = x
            .iter()
            .zip(&s0.rest)
            .map(|(a, b)| (a - (rotate(b, angle, &centre) + shift)).norm())
            .fold(0.0, f32::max);
        assert!(worst < 1e-4 * lc, "angle {angle}: error {worst}");
    }
}

/// The same through the whole engine: after a converged surface, one frame moved rigidly
/// gives the surface (advected, projected, regularized, resampled) that the same frame at
/// rest gives, moved rigidly: the maintenance steps are invariant too.
#[test]
fn a_rigidly_moved_frame_gives_the_rigidly_moved_surface() {
    let lc = 1.0;
    let f0 = scene::ball(Vec3::new(1.0, 2.0, 3.0), 3.0 * lc, lc);
    let mut e = Engine::new(params(lc, 4.0)).unwrap();
    for _ in 0..8 {
        e.step(&f0).unwrap();
    }
    let centre = Vec3::new(0.5, 1.5, 2.0);
    let mut still = fork(&e);
    let rest = by_id(&still.step(&f0).unwrap());
    for (angle, shift, f1) in rigid_motions(&f0, &centre) {
        let mut moved = fork(&e);
        let s = moved.step(&f1).unwrap();
        let mut errors: Vec<f32> = s
            .ids
            .iter()
            .zip(&s.rest)
            .filter_map(|(id, x)| {
                rest.get(id)
                    .map(|y| (x - (rotate(y, angle, &centre) + shift)).norm())
            })
            .collect();
        assert!(
            errors.len() as f32 > 0.99 * rest.len() as f32,
            "{} of {} points",
            errors.len(),
            rest.len()
        );
        errors.sort_by(f32::total_cmp);
        let (median, max) = (errors[errors.len() / 2], errors[errors.len() - 1]);
        eprintln!("rigid through the engine: angle {angle}: median {median}, largest {max} (× λc)");
        assert!(max < 1e-4 * lc, "angle {angle}: error {max}");
    }
}

/// Coarse particles born in a frame (new ids) take part in the next frame's advection: the
/// surface made for them moves with them (the reference gives them a zero previous position
/// and drops them).
#[test]
fn particles_born_in_a_frame_carry_the_surface_the_next_frame() {
    let lc = 1.0;
    let a = scene::ball(Vec3::zeros(), 2.5, lc);
    let born = scene::ball(Vec3::new(10.0, 0.0, 0.0), 2.0, lc);
    let with = |b: &CoarseFrame| {
        let mut f = a.clone();
        let base = a.len() as i64;
        f.positions.extend_from_slice(&b.positions);
        f.ids
            .as_mut()
            .unwrap()
            .extend((0..b.len() as i64).map(|k| base + k));
        f
    };
    let mut e = Engine::new(params(lc, 4.0)).unwrap();
    e.step(&a).unwrap();
    // The second ball's particles are born here (ids the previous frame did not have).
    e.step(&with(&born)).unwrap();
    let near_born = |x: &Vec3| (x - Vec3::new(10.0, 0.0, 0.0)).norm() < 4.0;
    let on_born = e.state().points.x.iter().filter(|x| near_born(x)).count();
    assert!(on_born > 100, "{on_born} points on the new ball");
    // The next frame: the new ball moves, the old one stays.
    let shift = Vec3::new(0.35, -0.2, 0.1);
    let mut still = fork(&e);
    let rest = by_id(&still.step(&with(&born)).unwrap());
    let s = e.step(&with(&scene::translated(&born, shift))).unwrap();
    let mut moved = 0;
    for (id, x) in s.ids.iter().zip(&s.rest) {
        let y = rest[id];
        let expect = if near_born(&y) {
            moved += 1;
            y + shift
        } else {
            y
        };
        assert!(
            (x - expect).norm() < 1e-4 * lc,
            "point {id} at {x:?}, expected at {expect:?}"
        );
    }
    assert_eq!(s.len(), rest.len());
    assert!(
        moved as f32 > 0.95 * on_born as f32,
        "{moved} of {on_born} moved"
    );
}

/// Point ids: unique in every frame, kept by a point from frame to frame, and never reused:
/// a ball that grows (births), shrinks (deletions) and grows again.
#[test]
fn ids_are_stable_and_new_points_get_fresh_ones() {
    let lc = 1.0;
    let radii = [2.0f32, 2.3, 2.6, 2.9, 2.4, 1.9, 1.7, 2.2, 2.6];
    let mut e = Engine::new(params(lc, 4.0)).unwrap();
    let mut used = std::collections::HashSet::new();
    let mut prev: Option<SurfaceFrame> = None;
    let (mut born, mut gone) = (0, 0);
    let base = scene::ball(Vec3::zeros(), 2.0, lc);
    for (f, r) in radii.iter().enumerate() {
        // The same particles (the same ids) spread or gathered about the centre.
        let mut frame = base.clone();
        for x in &mut frame.positions {
            *x *= r / 2.0;
        }
        let s = e.step(&frame).unwrap();
        let ids: std::collections::HashSet<u64> = s.ids.iter().copied().collect();
        assert_eq!(ids.len(), s.len(), "frame {f}: repeated ids");
        if let Some(p) = &prev {
            let before = by_id(p);
            for (id, x) in s.ids.iter().zip(&s.rest) {
                match before.get(id) {
                    // The ball's radius changes by 0.3–0.4 λc a frame: a point keeps its id
                    // and moves about as far.
                    Some(y) => assert!((x - y).norm() < 0.6 * lc, "id {id} jumped"),
                    None => {
                        assert!(!used.contains(id), "frame {f}: id {id} reused");
                        born += 1;
                    }
                }
            }
            gone += p.ids.iter().filter(|id| !ids.contains(id)).count();
        }
        used.extend(s.ids.iter().copied());
        prev = Some(s);
    }
    // Stretching the surface by half its area brings tens of births, gathering it back a
    // few deletions (the spacing between the thresholds absorbs the rest).
    assert!(born > 20 && gone > 0, "{born} born, {gone} deleted");
}

fn by_id(s: &SurfaceFrame) -> std::collections::HashMap<u64, Vec3> {
    s.ids.iter().copied().zip(s.rest.iter().copied()).collect()
}

#[test]
fn a_static_input_keeps_the_surface_still() {
    let lc = 1.0;
    let f = scene::ball(Vec3::zeros(), 3.0 * lc, lc);
    let mut e = Engine::new(params(lc, 4.0)).unwrap();
    let p = e.resolved().clone();
    let mut prev = e.step(&f).unwrap();
    for _ in 0..6 {
        prev = e.step(&f).unwrap();
    }
    for frame in 0..4 {
        let s = e.step(&f).unwrap();
        let a = by_id(&prev);
        let moved: Vec<f32> = s
            .ids
            .iter()
            .zip(&s.rest)
            .filter_map(|(id, x)| a.get(id).map(|y| (x - y).norm()))
            .collect();
        let (m, _) = mean_sd(&moved);
        let mut sorted = moved.clone();
        sorted.sort_by(f32::total_cmp);
        let (p99, max) = (sorted[sorted.len() * 99 / 100], sorted[sorted.len() - 1]);
        eprintln!(
            "static drift: mean {} λf, 99th percentile {} λf, largest {} λf",
            m / p.lambda_f,
            p99 / p.lambda_f,
            max / p.lambda_f
        );
        assert!(
            m < 0.02 * p.lambda_f,
            "frame {frame}: mean drift {} λf",
            m / p.lambda_f
        );
        // The few points still relaxing: a twentieth and a tenth of λf at most.
        assert!(
            p99 < 0.05 * p.lambda_f,
            "frame {frame}: 99th percentile {p99}"
        );
        assert!(max < 0.1 * p.lambda_f, "frame {frame}: largest drift {max}");
        assert!(moved.len() as f32 > 0.98 * s.len() as f32);
        prev = s;
    }
}

// ---------------------------------------------------------------- 9. obstacles

fn pool_in_box(lc: f32, size: f32) -> (CoarseFrame, Params) {
    let f = scene::slab(Vec3::zeros(), Vec3::new(size, 3.0 * lc, size), lc);
    let mut p = params(lc, 4.0);
    p.obstacles = vec![ObstacleSpec::Domain {
        min: [0.0, 0.0, 0.0],
        max: [size, 10.0 * size, size],
    }];
    (f, p)
}

#[test]
fn a_pool_against_walls_keeps_uniform_density_up_to_the_wall() {
    let (lc, size) = (1.0, 10.0);
    let (f, p) = pool_in_box(lc, size);
    let mut e = Engine::new(p).unwrap();
    let mut s = e.step(&f).unwrap();
    for _ in 0..3 {
        s = e.step(&f).unwrap();
    }
    let lf = e.resolved().lambda_f;
    // No surface point inside the walls or below the liquid (the floor is not a free surface).
    assert!(s
        .rest
        .iter()
        .all(|x| x.x > 0.0 && x.z > 0.0 && x.x < size && x.z < size && x.y > 0.0));
    let top_y = s.rest.iter().map(|x| x.y).fold(f32::MIN, f32::max);
    let top: Vec<&Vec3> = s.rest.iter().filter(|x| x.y > top_y - 0.3 * lc).collect();
    assert!(
        top.len() as f32 > 0.9 * s.len() as f32,
        "{} of {} on top",
        top.len(),
        s.len()
    );
    // Density in strips parallel to the wall x = 0, away from the other walls.
    let strip = lf;
    let nstrips = (4.0 * lc / strip) as usize;
    let mut counts = vec![0usize; nstrips + 1];
    for x in &top {
        if x.z > 2.0 * lc && x.z < size - 2.0 * lc {
            let k = (x.x / strip) as usize;
            if k < nstrips {
                counts[k] += 1;
            } else if x.x > 4.0 * lc && x.x < size - 4.0 * lc {
                counts[nstrips] += 1;
            }
        }
    }
    let far = counts[nstrips] as f32 / ((size - 8.0 * lc) / strip);
    for (k, &c) in counts[..nstrips].iter().enumerate() {
        let ratio = c as f32 / far;
        assert!(
            (0.8..=1.2).contains(&ratio),
            "strip {k} (x < {}): density ratio {ratio} ({counts:?})",
            (k + 1) as f32 * strip
        );
    }
}

/// A box pillar and a sphere standing in a pool (the analytic solids, not the domain's
/// planes): no surface point inside either, and the top's density stays uniform up to them.
/// The box stands at four offsets from the particles' lattice, and the strips are 2λf wide:
/// in strips of λf the density next to the box ranges from 0.7 to 1.5 times the far one
/// with the offset, so one position at that width proves little.
#[test]
fn a_pool_around_a_box_and_a_sphere_keeps_uniform_density_up_to_them() {
    for shift in [0.0, 0.13, 0.25, 0.37] {
        pool_around_a_box_and_a_sphere(shift);
    }
}

/// [`a_pool_around_a_box_and_a_sphere_keeps_uniform_density_up_to_them`] with the box moved
/// by `shift` λc along x and z.
fn pool_around_a_box_and_a_sphere(shift: f32) {
    let (lc, size) = (1.0, 12.0);
    let (bmin, bmax) = (
        Vec3::new(2.5 + shift, -1.0, 4.5 + shift),
        Vec3::new(5.0 + shift, 8.0, 7.5 + shift),
    );
    let (centre, radius) = (Vec3::new(9.0, 3.0, 6.0), 1.6);
    let mut p = params(lc, 4.0);
    p.obstacles = vec![
        ObstacleSpec::Domain {
            min: [0.0, 0.0, 0.0],
            max: [size, 10.0 * size, size],
        },
        ObstacleSpec::Box {
            min: bmin.into(),
            max: bmax.into(),
        },
        ObstacleSpec::Sphere {
            center: centre.into(),
            radius,
        },
    ];
    let obstacles = Obstacles::from_specs(&p.obstacles);
    let s0 = 0.25 * lc;
    let f = scene::fill(
        Vec3::repeat(s0),
        Vec3::new(size - s0, 3.0 * lc, size - s0),
        0.5 * lc,
        0.1,
        |x| obstacles.min_distance(x) > s0,
    );
    let mut e = Engine::new(p).unwrap();
    let mut s = e.step(&f).unwrap();
    for _ in 0..3 {
        s = e.step(&f).unwrap();
    }
    let lf = e.resolved().lambda_f;
    let box_gap = |x: &Vec3| {
        let q = Vec3::new(
            (bmin.x - x.x).max(x.x - bmax.x),
            0.0,
            (bmin.z - x.z).max(x.z - bmax.z),
        );
        q.x.max(q.z)
    };
    let sphere_gap = |x: &Vec3| (x - centre).norm() - radius;
    let inside = s
        .rest
        .iter()
        .filter(|x| box_gap(x) < -0.05 * lf || sphere_gap(x) < -0.05 * lf)
        .count();
    assert_eq!(inside, 0, "surface points inside the solids");
    // The top face: strips of width 2λf around each solid (by the distance to it, in the
    // horizontal plane for the box, in 3-D for the sphere, which the top cuts at its
    // equator) against the density far from every solid and wall, per unit area.
    let top_y = s.rest.iter().map(|x| x.y).fold(f32::MIN, f32::max);
    let top: Vec<Vec3> = s
        .rest
        .iter()
        .copied()
        .filter(|x| x.y > top_y - 0.3 * lc)
        .collect();
    let inner = |x: &Vec3| {
        x.x > 1.5 * lc && x.x < size - 1.5 * lc && x.z > 1.5 * lc && x.z < size - 1.5 * lc
    };
    let near_box = |x: &Vec3| box_gap(x) < 2.0 * lc;
    let near_sphere = |x: &Vec3| sphere_gap(x) < 2.0 * lc;
    // Areas by counting the cells of a fine lattice over the top face.
    let n = 600;
    let cell = size / n as f32;
    let area_where = |keep: &dyn Fn(&Vec3) -> bool| {
        let mut a = 0.0f64;
        for i in 0..n {
            for k in 0..n {
                let x = Vec3::new((i as f32 + 0.5) * cell, top_y, (k as f32 + 0.5) * cell);
                if keep(&x) {
                    a += f64::from(cell * cell);
                }
            }
        }
        a as f32
    };
    // Points per area far from both solids and from the walls.
    let far = |x: &Vec3| inner(x) && !near_box(x) && !near_sphere(x);
    let far_count = top.iter().filter(|x| far(x)).count();
    let far_density = far_count as f32 / area_where(&far);
    assert!(far_count > 200, "{far_count} points far from the solids");
    let strip_of = |gap: f32| (gap / (2.0 * lf)).floor() as i32;
    for (name, gap) in [
        ("box", &box_gap as &dyn Fn(&Vec3) -> f32),
        ("sphere", &sphere_gap),
    ] {
        let strips = 2;
        let mut area = vec![0.0f32; strips];
        for i in 0..n {
            for k in 0..n {
                let x = Vec3::new((i as f32 + 0.5) * cell, top_y, (k as f32 + 0.5) * cell);
                let g = gap(&x);
                let other = if name == "box" {
                    sphere_gap(&x)
                } else {
                    box_gap(&x)
                };
                let st = strip_of(g);
                if inner(&x) && st >= 0 && (st as usize) < strips && other > 2.0 * lc {
                    area[st as usize] += cell * cell;
                }
            }
        }
        let mut count = vec![0usize; strips];
        for x in &top {
            let g = gap(x);
            let other = if name == "box" {
                sphere_gap(x)
            } else {
                box_gap(x)
            };
            let st = strip_of(g);
            if inner(x) && st >= 0 && (st as usize) < strips && other > 2.0 * lc {
                count[st as usize] += 1;
            }
        }
        for k in 0..strips {
            let ratio = count[k] as f32 / area[k] / far_density;
            eprintln!(
                "box shifted by {shift}: {name} strip {k}: {} points, density ratio {ratio}",
                count[k]
            );
            assert!(
                (0.8..=1.2).contains(&ratio),
                "box shifted by {shift}: {name}: strip {k} (gap {}–{} λf): density ratio {ratio}",
                2 * k,
                2 * k + 2
            );
        }
    }
}

#[test]
fn a_wave_reflects_off_a_wall() {
    let (lc, size) = (1.0, 12.0);
    let (f, p) = pool_in_box(lc, size);
    let mut e = Engine::new(p).unwrap();
    e.step(&f).unwrap();
    let mut p = e.resolved().clone();
    p.seed_amplitude = 0.0;
    p.wave_damping = 0.0;
    let mut pts = e.state().points.clone();
    let obst = Obstacles::from_specs(&e.params().obstacles);
    let cloud = Cloud::build(&pts.x, &pts.n, None, &obst, p.laplacian_radius);
    let lap = Laplacian::build(&pts.x, &pts.n, &cloud, p.laplacian_correction);
    let top_y = pts.x.iter().map(|x| x.y).fold(f32::MIN, f32::max);
    let src = Vec3::new(3.0 * lc, top_y, size * 0.5);
    let det = Vec3::new(1.5 * lc, top_y, size * 0.5);
    let sigma = 0.5 * lc;
    for i in 0..pts.len() {
        let r2 = (pts.x[i] - src)
            .component_mul(&Vec3::new(1.0, 0.0, 1.0))
            .norm_squared();
        pts.d[i] = 0.01 * (-r2 / (2.0 * sigma * sigma)).exp();
        pts.v[i] = 0.0;
    }
    let near: Vec<usize> = (0..pts.len())
        .filter(|&i| {
            (pts.x[i] - det)
                .component_mul(&Vec3::new(1.0, 0.0, 1.0))
                .norm()
                < 0.3 * lc
        })
        .collect();
    assert!(!near.is_empty());
    let curv = vec![0.0; pts.len()];
    let c = p.wave_speed;
    let dt = 0.25 * lc / c;
    let mut t = 0.0f64;
    let mut trace = Vec::new();
    for _ in 0..((7.0 * lc / c) / dt) as usize {
        crate::waves::evolve(&mut pts, &lap, &curv, &p, t, dt);
        t += dt as f64;
        let m = near.iter().map(|&i| pts.d[i]).sum::<f32>() / near.len() as f32;
        trace.push((t as f32, m));
    }
    // Direct arrival after 1.5 λc / c, reflection after 4.5 λc / c with the same sign.
    let peak_in = |a: f32, b: f32| {
        trace
            .iter()
            .filter(|s| s.0 * c >= a && s.0 * c <= b)
            .map(|s| s.1)
            .fold(f32::MIN, f32::max)
    };
    let direct = peak_in(0.8, 2.6);
    let reflected = peak_in(3.6, 5.4);
    let between = peak_in(2.8, 3.4);
    assert!(
        direct > 0.0 && reflected > 0.3 * direct,
        "direct {direct}, reflected {reflected}: {trace:?}"
    );
    assert!(
        reflected > between,
        "no distinct reflected arrival: {trace:?}"
    );
}

// ---------------------------------------------------------------- 10. determinism and resume

fn run(frames: &[CoarseFrame], threads: usize) -> Vec<SurfaceFrame> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut e = Engine::new(params(1.0, 4.0)).unwrap();
        frames.iter().map(|f| e.step(f).unwrap()).collect()
    })
}

#[test]
fn output_is_identical_with_one_and_two_threads() {
    let frames = scene::pool_and_drop(1.0, 3, 24.0);
    let frames: Vec<CoarseFrame> = frames.into_iter().map(|f| shrink(&f)).collect();
    let a = run(&frames, 1);
    let b = run(&frames, 2);
    for (x, y) in a.iter().zip(&b) {
        assert!(bitwise_eq(x, y));
    }
    // And with waves.
    let lc = 1.0;
    let frames = gliding_bump(8, lc);
    let a = run(&frames, 1);
    let b = run(&frames, 2);
    for (f, (x, y)) in a.iter().zip(&b).enumerate() {
        assert!(bitwise_eq(x, y), "frame {f} differs");
    }
    let seeded = a.iter().map(|s| max_abs(&s.amp)).fold(0.0f32, f32::max);
    let waves = max_abs(&a.last().unwrap().wave);
    assert!(
        seeded > 0.0 && waves > 1e-3 * lc,
        "no waves to compare: |d| ≤ {waves}, amp ≤ {seeded}"
    );
}

/// A pool with a bump of liquid gliding over it (the bump seeds, the pool's top carries the
/// waves away): visible waves within a few frames.
fn gliding_bump(frames: usize, lc: f32) -> Vec<CoarseFrame> {
    (0..frames)
        .map(|f| {
            scene::merge(&[
                scene::slab(Vec3::new(0.0, 0.0, 0.0), Vec3::new(6.0, 2.0, 6.0), lc),
                scene::ball(Vec3::new(2.5 + 0.02 * f as f32, 2.7, 3.0), 0.7, lc),
            ])
        })
        .collect()
}

/// The default scene cut down to a corner (keeps the test fast).
fn shrink(f: &CoarseFrame) -> CoarseFrame {
    let keep: Vec<usize> = (0..f.len())
        .filter(|&i| f.positions[i].x < 9.0 && f.positions[i].z < 9.0 || f.positions[i].y > 4.5)
        .collect();
    CoarseFrame {
        positions: keep.iter().map(|&i| f.positions[i]).collect(),
        velocities: f
            .velocities
            .as_ref()
            .map(|v| keep.iter().map(|&i| v[i]).collect()),
        ids: f.ids.as_ref().map(|v| keep.iter().map(|&i| v[i]).collect()),
        mask: None,
    }
}

fn bitwise_eq(a: &SurfaceFrame, b: &SurfaceFrame) -> bool {
    let f = |x: &[f32], y: &[f32]| {
        x.len() == y.len() && x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits())
    };
    let v = |x: &[Vec3], y: &[Vec3]| {
        x.len() == y.len()
            && x.iter().zip(y).all(|(p, q)| {
                p.iter()
                    .zip(q.iter())
                    .all(|(s, t)| s.to_bits() == t.to_bits())
            })
    };
    v(&a.positions, &b.positions)
        && v(&a.rest, &b.rest)
        && v(&a.normals, &b.normals)
        && f(&a.wave, &b.wave)
        && f(&a.curvature, &b.curvature)
        && f(&a.amp, &b.amp)
        && a.ids == b.ids
}

#[test]
fn save_load_continue_equals_an_uninterrupted_run() {
    let frames: Vec<CoarseFrame> = scene::pool_and_drop(1.0, 4, 24.0)
        .iter()
        .map(shrink)
        .collect();
    let straight = run(&frames, 2);
    let mut e = Engine::new(params(1.0, 4.0)).unwrap();
    e.step(&frames[0]).unwrap();
    e.step(&frames[1]).unwrap();
    let bytes = crate::state::to_bytes(e.state(), e.params());
    drop(e);
    let (state, p) = crate::state::from_bytes(&bytes).unwrap();
    let mut e = Engine::with_state(p, state).unwrap();
    let s2 = e.step(&frames[2]).unwrap();
    let s3 = e.step(&frames[3]).unwrap();
    assert!(bitwise_eq(&s2, &straight[2]) && bitwise_eq(&s3, &straight[3]));
    // Saved while waves run (heights, velocities and amplitudes all in the checkpoint).
    let frames = gliding_bump(8, 1.0);
    let straight = run(&frames, 2);
    let mut e = Engine::new(params(1.0, 4.0)).unwrap();
    for f in &frames[..5] {
        e.step(f).unwrap();
    }
    let pts = &e.state().points;
    assert!(max_abs(&pts.d) > 0.0 && max_abs(&pts.v) > 0.0 && max_abs(&pts.a) > 0.0);
    let (state, p) =
        crate::state::from_bytes(&crate::state::to_bytes(e.state(), e.params())).unwrap();
    drop(e);
    let mut e = Engine::with_state(p, state).unwrap();
    for (f, frame) in frames.iter().enumerate().skip(5) {
        assert!(
            bitwise_eq(&e.step(frame).unwrap(), &straight[f]),
            "frame {f}"
        );
    }
    // A damaged checkpoint is refused.
    let mut bad = bytes.clone();
    let mid = bad.len() / 2;
    bad[mid] ^= 0x40;
    assert!(crate::state::from_bytes(&bad).is_err());
    assert!(crate::state::from_bytes(&bytes[..bytes.len() - 9]).is_err());
}

// ---------------------------------------------------------------- 11. bad input (engine level)

#[test]
fn bad_frames_are_clear_errors() {
    let mut e = Engine::new(params(1.0, 4.0)).unwrap();
    let good = scene::ball(Vec3::zeros(), 2.0, 1.0);
    let mut nan = good.clone();
    nan.positions[5].y = f32::NAN;
    let mut inf = good.clone();
    inf.positions[9].z = f32::INFINITY;
    let mut dup = good.clone();
    dup.ids.as_mut().unwrap()[3] = 0;
    let cases = [
        (CoarseFrame::default(), "no particles"),
        (nan, "particle 5 has a non-finite position"),
        (inf, "particle 9 has a non-finite position"),
        (dup, "duplicate particle id 0"),
    ];
    for (f, msg) in cases {
        let err = e.step(&f).unwrap_err().to_string();
        assert!(err.contains(msg), "{err}");
    }
    // A λf far too small for the scene is refused before memory runs out.
    let mut tiny = params(1.0, 4.0);
    tiny.max_surface_points = 500;
    let err = Engine::new(tiny)
        .unwrap()
        .step(&good)
        .unwrap_err()
        .to_string();
    assert!(err.contains("max_surface_points"), "{err}");
    // The engine is still usable after refusing bad frames.
    assert!(!e.step(&good).unwrap().is_empty());
    let mut ws = WeightSet::default();
    ws.push(0, 0.0, 1.0);
    assert!(ws.is_empty());
}

// ---------------------------------------------------------------- art direction mask

#[test]
fn a_zero_mask_switches_seeding_off_in_its_region() {
    let lc = 1.0;
    let mut e = Engine::new(params(lc, 4.0)).unwrap();
    // Two lone drops (curvature above c_max, so their oscillators ramp up): the left one
    // masked out, the right one at half strength.
    let frame = CoarseFrame {
        positions: vec![Vec3::new(-5.0, 0.0, 0.0), Vec3::new(5.0, 0.0, 0.0)],
        ids: Some(vec![1, 2]),
        mask: Some(vec![0.0, 0.5]),
        ..Default::default()
    };
    let mut s = e.step(&frame).unwrap();
    for _ in 0..12 {
        s = e.step(&frame).unwrap();
    }
    let left: Vec<f32> = s
        .rest
        .iter()
        .zip(&s.amp)
        .filter(|(x, _)| x.x < 0.0)
        .map(|(_, a)| *a)
        .collect();
    let right: Vec<f32> = s
        .rest
        .iter()
        .zip(&s.amp)
        .filter(|(x, _)| x.x > 0.0)
        .map(|(_, a)| *a)
        .collect();
    assert!(!left.is_empty() && !right.is_empty());
    assert!(
        left.iter().all(|&a| a == 0.0),
        "masked drop has amplitude {:?}",
        left.iter().cloned().fold(0.0, f32::max)
    );
    let a_max = e.resolved().seed_amplitude;
    assert!(
        right.iter().all(|&a| a > 0.0 && a <= 0.5 * a_max + 1e-6),
        "half-masked amplitudes {:?}",
        &right[..3]
    );

    // The mask acts on the seeding itself, not only on the `amp` output: two pools apart,
    // each with a small bump of liquid on its top (the bump seeds, the flat top carries the
    // waves away), the left one masked out: no wave at all there, visible waves on the
    // right one.
    let mut e = Engine::new(params(lc, 4.0)).unwrap();
    let left = scene::merge(&[
        scene::slab(Vec3::new(-8.0, 0.0, -1.0), Vec3::new(-2.0, 2.0, 5.0), lc),
        scene::ball(Vec3::new(-5.0, 2.6, 2.0), 0.9, lc),
    ]);
    let right = scene::translated(&left, Vec3::new(10.0, 0.0, 0.0));
    let mut frame = scene::merge(&[left.clone(), right]);
    let nl = left.positions.len();
    frame.mask = Some(
        (0..frame.positions.len())
            .map(|i| if i < nl { 0.0 } else { 1.0 })
            .collect(),
    );
    let mut s = e.step(&frame).unwrap();
    for _ in 0..12 {
        s = e.step(&frame).unwrap();
    }
    let max_wave = |keep: fn(f32) -> bool| {
        s.rest
            .iter()
            .zip(&s.wave)
            .filter(|(x, _)| keep(x.x))
            .map(|(_, d)| d.abs())
            .fold(0.0f32, f32::max)
    };
    let (masked, free) = (max_wave(|x| x < 0.0), max_wave(|x| x > 0.0));
    assert_eq!(masked, 0.0, "waves on the masked box");
    assert!(
        free > 1e-3 * lc,
        "no visible waves on the unmasked box: {free}"
    );
}

// ------------------------------------------------- beyond the paper: new liquid gets a surface

#[test]
fn liquid_appearing_away_from_the_surface_gets_covered() {
    // Frame 1: one ball. Frame 2 on: a second ball appears far away (an emitter, liquid
    // entering the domain). Points are otherwise only born next to existing points, so the
    // second ball would never get a surface.
    let a = scene::ball(Vec3::zeros(), 2.5, 1.0);
    let mut b = scene::ball(Vec3::new(10.0, 0.0, 0.0), 2.0, 1.0);
    let base = a.len() as i64;
    b.ids = Some((0..b.len() as i64).map(|k| base + k).collect());
    let mut both = a.clone();
    both.positions.extend_from_slice(&b.positions);
    both.ids
        .as_mut()
        .unwrap()
        .extend_from_slice(b.ids.as_ref().unwrap());
    let mut e = Engine::new(params(1.0, 4.0)).unwrap();
    let s1 = e.step(&a).unwrap();
    assert!(s1.positions.iter().all(|x| x.x < 5.0));
    let s2 = e.step(&both).unwrap();
    let seeded = e.stats().seeded;
    let on_b = |s: &crate::SurfaceFrame| {
        s.rest
            .iter()
            .filter(|x| (*x - Vec3::new(10.0, 0.0, 0.0)).norm() < 4.0)
            .count()
    };
    println!("seeded {seeded}, points on the new ball {}", on_b(&s2));
    assert!(seeded > 0 && on_b(&s2) > 0);
    // A few frames later the new ball is covered about as densely as the old one per area
    // (radius of its band surface ≈ 2 + 0.75 vs 2.5 + 0.75).
    let mut s = s2;
    for _ in 0..6 {
        s = e.step(&both).unwrap();
        assert_eq!(e.stats().seeded, 0, "covered liquid is not seeded again");
    }
    let on_a = s.rest.iter().filter(|x| x.norm() < 4.5).count() as f32;
    let expect = on_a * (2.75f32 / 3.25).powi(2);
    let got = on_b(&s) as f32;
    println!("points on the new ball {got}, expected about {expect:.0}");
    assert!((got / expect - 1.0).abs() < 0.25, "{got} vs {expect}");
    // The steady default scene never seeds (walls, floor and a covered surface).
    let frames: Vec<CoarseFrame> = scene::pool_and_drop(1.0, 3, 24.0)
        .iter()
        .map(shrink)
        .collect();
    let mut e = Engine::new(params(1.0, 4.0)).unwrap();
    for f in &frames {
        e.step(f).unwrap();
        assert_eq!(e.stats().seeded, 0);
    }
}

/// A pool at rest in a box gets no waves: its surface is flat up to the walls, so nothing
/// seeds there, with or without `seed_solid_margin`.
#[test]
fn a_still_pool_in_a_box_stays_still() {
    let (lc, size) = (1.0, 10.0);
    for margin in [Params::default().seed_solid_margin, 0.0] {
        let (f, mut p) = pool_in_box(lc, size);
        p.seed_solid_margin = margin;
        let mut e = Engine::new(p).unwrap();
        let mut s = e.step(&f).unwrap();
        for _ in 0..24 {
            s = e.step(&f).unwrap();
        }
        let seeded = e.state().points.a.iter().filter(|&&a| a > 0.0).count();
        assert_eq!(
            seeded, 0,
            "margin {margin}: {seeded} points seeded on a still pool"
        );
        assert_eq!(max_abs(&s.wave), 0.0, "margin {margin}");
    }
}
