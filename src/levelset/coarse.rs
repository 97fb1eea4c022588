//! Points on the coarse surface where the up-resed surface has none (see the module docs).

use super::LevelSetSettings;
use crate::frame::SurfaceFrame;
use crate::grid::Grid;
use crate::math::Vec3;
use crate::obstacles::Obstacles;
use crate::surface::band::CoarseField;
use crate::surface::init::{buried, caps_into, covered, fibonacci_sphere, samples_for};
use crate::surface::resample::thin;
use rayon::prelude::*;

/// Surface points of φ sampled for the level `φ0`.
const LEVEL_SAMPLES: usize = 4096;

/// Oriented samples of the coarse surface that lie away from every surface point.
pub(crate) struct CoarseSamples {
    pub pos: Vec<Vec3>,
    pub nrm: Vec<Vec3>,
    /// The level φ0 of φ the samples lie on.
    pub level: f32,
    /// Samples closer than this to a surface point were dropped.
    pub guard: f32,
}

fn quantile(v: &mut [f32], q: f32) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_unstable_by(f32::total_cmp);
    v[((v.len() - 1) as f32 * q).round() as usize]
}

/// Samples the coarse surface `φ = φ0` where `surface` has no points. The caller keeps no
/// sample deeper in `solids` than `kept_depth`: samples far deeper than that are not made.
pub(crate) fn samples(
    surface: &SurfaceFrame,
    field: &CoarseField,
    s: &LevelSetSettings,
    solids: &Obstacles,
    kept_depth: f32,
) -> CoarseSamples {
    let band = &s.band;
    let width = band.outer - band.inner;
    let sp = s.point_spacing;
    let has_rest = !surface.rest.is_empty();
    let rest = if has_rest {
        &surface.rest
    } else {
        &surface.positions
    };
    // φ0: where the surface's rest points sit in the band (median of a fixed subsample), and
    // how far they spread around it.
    let stride = (rest.len() / LEVEL_SAMPLES).max(1);
    let picks: Vec<usize> = (0..rest.len()).step_by(stride).collect();
    let mut phis: Vec<f32> = picks
        .par_iter()
        .map(|&i| field.eval(&rest[i]).phi)
        .filter(|p| p.is_finite())
        .collect();
    let level = if phis.is_empty() {
        0.5
    } else {
        quantile(&mut phis, 0.5).clamp(0.05, 1.2)
    };
    let mut dev: Vec<f32> = phis.iter().map(|p| (p - level).abs()).collect();
    let spread = quantile(&mut dev, 0.99) * width;
    let displacement = if has_rest {
        surface
            .positions
            .par_iter()
            .zip(surface.rest.par_iter())
            .map(|(p, r)| (p - r).norm())
            .reduce(|| 0.0, f32::max)
    } else {
        surface.wave.iter().fold(0.0f32, |m, w| m.max(w.abs()))
    };
    // Beyond the largest offset between the two surfaces plus a point gap: a coarse sample
    // kept next to real points would be a second sheet.
    let guard = (spread + displacement + 1.5 * sp)
        .max(2.0 * sp)
        .min(2.0 * band.outer);

    let real = (!surface.is_empty()).then(|| Grid::build(&surface.positions, guard));
    let near_real = |y: &Vec3, r: f32| real.as_ref().is_some_and(|g| g.any_within(y, r));
    // Samples on the outer sphere union lie near φ = 1; projecting them onto φ0 moves them by
    // about |1 − φ0| band widths. Samples closer than the guard minus that to a surface point
    // are dropped before the projection.
    let pre = guard - ((1.0 - level).abs() + 0.1) * width;
    // The projection onto φ0 moves a sample on the outer sphere union by about |1 − φ0| band
    // widths: one deeper in a solid than the kept ones by more than R never comes back. (The
    // mirror images behind a wall would otherwise sample their far side, all of it dropped.)
    let too_deep = -(kept_depth + band.outer);
    let raw = sphere_union_samples(
        field,
        band.outer,
        s.coarse_spacing,
        |y| (pre > 0.0 && near_real(y, pre)) || solids.min_distance(y) < too_deep,
        |c, r| (pre > 0.0 && near_real(c, r + pre)) || solids.min_distance(c) - r < too_deep,
    );
    let projected: Vec<(Vec3, Vec3)> = raw
        .par_iter()
        .filter_map(|y0| {
            let mut y = *y0;
            for _ in 0..4 {
                let b = field.eval(&y);
                if !b.phi.is_finite() || b.grad == Vec3::zeros() {
                    return None;
                }
                let e = b.phi - level;
                if e.abs() < 0.01 {
                    return Some((y, b.grad));
                }
                y -= b.grad * (e * width);
            }
            let b = field.eval(&y);
            (b.phi.is_finite() && (b.phi - level).abs() < 0.05 && b.grad != Vec3::zeros())
                .then_some((y, b.grad))
        })
        .filter(|(y, _)| !near_real(y, guard))
        .collect();
    let ys: Vec<Vec3> = projected.iter().map(|s| s.0).collect();
    let ids: Vec<u64> = (0..ys.len() as u64).collect();
    let keep = thin(&ys, &ids, 0.75 * s.coarse_spacing);
    let (pos, nrm) = projected
        .into_iter()
        .zip(keep)
        .filter(|(_, k)| *k)
        .map(|(s, _)| s)
        .unzip();
    CoarseSamples {
        pos,
        nrm,
        level,
        guard,
    }
}

/// Samples of the union of the coarse particles' spheres of radius `radius` at spacing about
/// `spacing` (the engine's initialization, §3.2: Fibonacci directions per particle, kept when
/// no other sphere contains them), skipping the samples for which `drop` holds, in a
/// deterministic order. Particles are skipped early when [`buried`], or when a probe of 64
/// directions finds their sphere covered by their neighbours (deep inside) or every uncovered
/// probe dropped (next to the up-resed surface, the usual case: only its holes need coarse
/// samples).
fn sphere_union_samples<D: Fn(&Vec3) -> bool + Sync, F: Fn(&Vec3, f32) -> bool + Sync>(
    field: &CoarseField,
    radius: f32,
    spacing: f32,
    drop: D,
    droppable: F,
) -> Vec<Vec3> {
    let n = samples_for(radius, spacing);
    let probe = fibonacci_sphere(64, 0.0);
    // A few rotated lattices, used in turn, keep neighbouring particles' samples from
    // aligning (cheaper than one rotation per particle).
    let lattices: Vec<Vec<Vec3>> = (0..TWISTS)
        .map(|t| fibonacci_sphere(n, t as f32 / TWISTS as f32 * std::f32::consts::TAU))
        .collect();
    let deep = buried(field, radius);
    // Per thread: the two cap lists, reused from particle to particle.
    let per_particle: Vec<Vec<Vec3>> = (0..field.len())
        .into_par_iter()
        .map_init(
            || (Vec::new(), Vec::new()),
            |(near, all), k| {
                if deep[k] {
                    return Vec::new();
                }
                let c = field.position(k);
                caps_into(field, k, radius, radius, near);
                // Far from every surface point, no sample of this sphere is dropped.
                let may_drop = droppable(&c, radius);
                let open = probe
                    .iter()
                    .any(|u| !(covered(u, near) || (may_drop && drop(&(c + u * radius)))));
                if !open {
                    return Vec::new();
                }
                caps_into(field, k, radius, 2.0 * radius, all);
                lattices[k % TWISTS]
                    .iter()
                    .filter(|u| !covered(u, all))
                    .map(|u| c + u * radius)
                    .filter(|y| !(may_drop && drop(y)))
                    .collect()
            },
        )
        .collect();
    per_particle.into_iter().flatten().collect()
}

/// Rotated copies of the sample lattice.
const TWISTS: usize = 16;
