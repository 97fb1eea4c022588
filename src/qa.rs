//! Per-frame quality measures of the up-resed surface: where its points sit relative to the
//! coarse particles, how evenly they are spaced, and what the waves do. A TD reads them to sign
//! off a shot (`upres run --report`), and the long-run tests assert on them.

use crate::cells::cell_of;
use crate::grid::Grid;
use crate::levelset::NarrowBand;
use crate::math::Vec3;
use crate::obstacles::{ObstacleSpec, Obstacles, Solids};
use crate::params::Resolved;
use crate::surface::band::{levels, CoarseField};
use crate::surface::points::SurfacePoints;
use crate::CoarseFrame;
use rayon::prelude::*;
use rustc_hash::FxHashMap;
use serde::Serialize;

/// Percentiles of a per-point measure.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Percentiles {
    /// 1st percentile.
    pub p1: f32,
    /// 10th percentile.
    pub p10: f32,
    /// Median.
    pub p50: f32,
    /// 90th percentile.
    pub p90: f32,
    /// 99th percentile.
    pub p99: f32,
    /// Largest value.
    pub max: f32,
    /// Mean.
    pub mean: f32,
}

impl Percentiles {
    /// The percentiles of `v` (NaN entries are ignored; all zero when empty).
    pub(crate) fn of(mut v: Vec<f32>) -> Percentiles {
        v.retain(|x| !x.is_nan());
        if v.is_empty() {
            return Percentiles::default();
        }
        v.par_sort_unstable_by(f32::total_cmp);
        let at = |q: f64| v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
        let finite: Vec<f64> = v
            .iter()
            .filter(|x| x.is_finite())
            .map(|&x| x as f64)
            .collect();
        let mean = if finite.is_empty() {
            f32::INFINITY
        } else {
            (finite.iter().sum::<f64>() / finite.len() as f64) as f32
        };
        Percentiles {
            p1: at(0.01),
            p10: at(0.10),
            p50: at(0.50),
            p90: at(0.90),
            p99: at(0.99),
            max: v[v.len() - 1],
            mean,
        }
    }
}

/// The quality measures of one frame. Lengths are in units of λc unless named `_lf` (λf).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct FrameQa {
    /// Surface points at the end of the frame.
    pub points: usize,
    /// Points born during the frame (insertion and seeding of new liquid).
    pub births: usize,
    /// Points deleted during the frame.
    pub deletions: usize,
    /// Distance from each rest point to its nearest coarse particle (λc); points without a
    /// particle within 2λc count as +∞.
    pub coarse_distance: Percentiles,
    /// Fraction of the points closer than 0.4 λc to a coarse particle (inside the liquid).
    pub closer_than_0_4: f64,
    /// Fraction of the points farther than 1.5 λc from every coarse particle.
    pub farther_than_1_5: f64,
    /// The band value φ at the rest points (0 inner, 1 outer boundary).
    pub phi: Percentiles,
    /// Nearest-neighbour spacing of the rest points: mean (λf).
    pub spacing_mean_lf: f32,
    /// Nearest-neighbour spacing of the rest points: coefficient of variation.
    pub spacing_cv: f32,
    /// |d| (λc): root mean square.
    pub wave_rms: f32,
    /// |d| (λc): 99th percentile.
    pub wave_p99: f32,
    /// Largest |mean d| over the points of a cube of 4 λc (cubes with at least 32 points),
    /// in λc: waves average out over a few wavelengths, so a large value is a patch of
    /// surface displaced off the coarse surface as a whole.
    pub patch_offset: f32,
    /// Fraction of the points at the wave-height clamp (|d| = max_wave).
    pub at_wave_clamp: f64,
    /// Fraction of the points above half the clamp.
    pub above_half_clamp: f64,
    /// Fraction of the points at the wave-velocity clamp (|v| = max_wave·max_frequency).
    pub at_velocity_clamp: f64,
    /// Fraction of the points with a non-zero seeding amplitude.
    pub seeded: f64,
    /// The level set's signed offset from the coarse particles' surface (λc, positive
    /// outside; see [`surface_offset`]), when a level set was built for the frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub surface_offset: Option<Percentiles>,
}

/// The signed offset of `band`'s surface from the coarse particles' surface, the union of
/// spheres of radius λc/2 around them, in λc (positive outside), sampled at the band's zero
/// crossings. Crossings within λc of a solid (`obstacles` and `colliders`) are left out:
/// there the surface is the solid's cut, and the spheres reach into the solid. A crossing
/// with no particle within 2λc counts as 1.5 λc.
pub fn surface_offset(
    band: &NarrowBand,
    coarse: &CoarseFrame,
    lambda_c: f32,
    obstacles: &[ObstacleSpec],
    colliders: &Solids,
) -> Percentiles {
    let solids = Obstacles::with_solids(obstacles, colliders);
    let mut x = band.zero_crossings();
    x.retain(|p| solids.min_distance(p) >= lambda_c);
    let grid = Grid::build(&coarse.positions, lambda_c);
    // The nearest particle within λc (nearly every crossing has one), else within 2λc.
    let nearest = |p: &Vec3, r: f32| {
        let mut d2 = r * r;
        grid.for_each_within(p, r, |_, d| d2 = d2.min(d));
        d2.sqrt()
    };
    let off: Vec<f32> = x
        .par_iter()
        .map(|p| {
            let mut d = nearest(p, lambda_c);
            if d >= lambda_c {
                d = nearest(p, 2.0 * lambda_c);
            }
            (d - 0.5 * lambda_c) / lambda_c
        })
        .collect();
    Percentiles::of(off)
}

/// Measures the surface `pts` against the coarse `frame` it was made from.
pub(crate) fn measure(
    pts: &SurfacePoints,
    frame: &CoarseFrame,
    p: &Resolved,
    births: usize,
    deletions: usize,
) -> FrameQa {
    let n = pts.len();
    let lc = p.lambda_c;
    let frac = |k: usize| if n == 0 { 0.0 } else { k as f64 / n as f64 };
    let reach = 2.0 * lc;
    let grid = Grid::build(&frame.positions, reach);
    let dist: Vec<f32> = pts
        .x
        .par_iter()
        .map(|x| {
            let mut best = f32::INFINITY;
            grid.for_each_within(x, reach, |_, d2| best = best.min(d2));
            best.sqrt() / lc
        })
        .collect();
    let closer = dist.iter().filter(|&&d| d < 0.4).count();
    let farther = dist.iter().filter(|&&d| d > 1.5).count();
    let phi = levels(&pts.x, &CoarseField::new(&frame.positions, p));
    let (spacing_mean_lf, spacing_cv) = spacing(&pts.x, p.lambda_f);
    let wave_rms = if n == 0 {
        0.0
    } else {
        ((pts.d.iter().map(|d| (d * d) as f64).sum::<f64>() / n as f64).sqrt() as f32) / lc
    };
    let abs_d: Vec<f32> = pts.d.iter().map(|d| d.abs() / lc).collect();
    let patch_offset = patch_offset(&pts.x, &pts.d, 4.0 * lc) / lc;
    let wmax = p.max_wave;
    let vmax = p.max_wave * p.max_frequency;
    let clamp_tol = 1.0 - 1e-5;
    let at_d = pts
        .d
        .iter()
        .filter(|d| wmax > 0.0 && d.abs() >= wmax * clamp_tol)
        .count();
    let half = pts.d.iter().filter(|d| d.abs() > 0.5 * wmax).count();
    let at_v = pts
        .v
        .iter()
        .filter(|v| vmax > 0.0 && v.abs() >= vmax * clamp_tol)
        .count();
    let seeded = pts
        .a
        .iter()
        .zip(&pts.mask)
        .filter(|(a, m)| **a * **m > 0.0)
        .count();
    FrameQa {
        points: n,
        births,
        deletions,
        coarse_distance: Percentiles::of(dist),
        closer_than_0_4: frac(closer),
        farther_than_1_5: frac(farther),
        phi: Percentiles::of(phi),
        spacing_mean_lf,
        spacing_cv,
        wave_rms,
        wave_p99: Percentiles::of(abs_d).p99,
        patch_offset,
        at_wave_clamp: frac(at_d),
        above_half_clamp: frac(half),
        at_velocity_clamp: frac(at_v),
        seeded: frac(seeded),
        surface_offset: None,
    }
}

/// The largest |mean of `d`| over the points in a world-aligned cube of side `side`, among
/// the cubes holding at least 32 points.
fn patch_offset(x: &[Vec3], d: &[f32], side: f32) -> f32 {
    let mut cubes: FxHashMap<[i32; 3], (f64, u32)> = Default::default();
    for (p, d) in x.iter().zip(d) {
        let e = cubes.entry(cell_of(p, 1.0 / side)).or_default();
        e.0 += *d as f64;
        e.1 += 1;
    }
    cubes
        .values()
        .filter(|(_, n)| *n >= 32)
        .map(|(s, n)| (s / *n as f64).abs() as f32)
        .fold(0.0, f32::max)
}

/// Mean nearest-neighbour distance of `x` in units of `lf`, and its coefficient of variation
/// (points without a neighbour within 3λf are left out).
fn spacing(x: &[Vec3], lf: f32) -> (f32, f32) {
    if x.len() < 2 {
        return (0.0, 0.0);
    }
    let reach = 3.0 * lf;
    let grid = Grid::build(x, reach);
    let nn: Vec<f64> = (0..x.len())
        .into_par_iter()
        .filter_map(|i| {
            let mut best = f32::INFINITY;
            grid.for_each_within(&x[i], reach, |j, d2| {
                if j as usize != i {
                    best = best.min(d2);
                }
            });
            best.is_finite().then(|| (best.sqrt() / lf) as f64)
        })
        .collect();
    if nn.is_empty() {
        return (0.0, 0.0);
    }
    let m = nn.iter().sum::<f64>() / nn.len() as f64;
    let var = nn.iter().map(|d| (d - m) * (d - m)).sum::<f64>() / nn.len() as f64;
    (
        m as f32,
        if m > 0.0 {
            (var.sqrt() / m) as f32
        } else {
            0.0
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_ramp() {
        let p = Percentiles::of((0..=100).map(|k| k as f32).collect());
        assert_eq!(
            (p.p1, p.p10, p.p50, p.p90, p.p99, p.max),
            (1.0, 10.0, 50.0, 90.0, 99.0, 100.0)
        );
        assert!((p.mean - 50.0).abs() < 1e-6);
        assert_eq!(Percentiles::of(vec![]), Percentiles::default());
    }

    #[test]
    fn spacing_of_a_square_lattice() {
        let x: Vec<Vec3> = (0..20)
            .flat_map(|i| (0..20).map(move |j| Vec3::new(i as f32 * 0.1, j as f32 * 0.1, 0.0)))
            .collect();
        let (m, cv) = spacing(&x, 0.1);
        assert!((m - 1.0).abs() < 1e-4, "{m}");
        assert!(cv < 1e-4, "{cv}");
    }

    /// A sphere's exact distance field around one particle: its offset is the radius minus
    /// λc/2 at every crossing, and the crossings next to a wall cutting it are left out.
    #[test]
    fn surface_offset_of_a_sphere_around_one_particle() {
        let (lc, h, r) = (1.0f32, 0.05f32, 1.2f32);
        let bg = 3.0 * h;
        let mut voxels = Vec::new();
        let n = ((r + bg) / h).ceil() as i32 + 1;
        for i in -n..=n {
            for j in -n..=n {
                for k in -n..=n {
                    let d = Vec3::new(i as f32, j as f32, k as f32).norm() * h - r;
                    if d.abs() < bg {
                        voxels.push(([i, j, k], d));
                    }
                }
            }
        }
        let band = NarrowBand::from_voxels(h, 3.0, voxels).unwrap();
        let one = CoarseFrame {
            positions: vec![Vec3::zeros()],
            ..Default::default()
        };
        let none = Solids::default();
        let o = surface_offset(&band, &one, lc, &[], &none);
        let want = r - 0.5 * lc;
        assert!((o.mean - want).abs() < 0.002, "{o:?}");
        assert!(o.p1 > want - 0.01 && o.max < want + 0.01, "{o:?}");
        // A particle under a floor at y = −0.6 pulls the coarse surface out at the bottom;
        // the crossings within λc of the floor (below y = 0.4) are left out, and with them
        // the particle's effect.
        let floor = ObstacleSpec::Plane {
            point: [0.0, -0.6, 0.0],
            normal: [0.0, 1.0, 0.0],
        };
        let under = CoarseFrame {
            positions: vec![Vec3::zeros(), Vec3::new(0.0, -0.9, 0.0)],
            ..Default::default()
        };
        assert!(surface_offset(&band, &under, lc, &[], &none).mean < want - 0.02);
        let cut = surface_offset(&band, &under, lc, &[floor], &none);
        assert!((cut.mean - want).abs() < 0.002, "{cut:?}");
        // Another particle 0.3 λc away moves the coarse surface out on one side.
        let two = CoarseFrame {
            positions: vec![Vec3::zeros(), Vec3::new(0.3, 0.0, 0.0)],
            ..Default::default()
        };
        assert!(surface_offset(&band, &two, lc, &[], &none).mean < o.mean - 0.05);
    }
}
