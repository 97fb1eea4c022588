//! Advection of the surface points with the coarse particles (eq 4).
//!
//! `x_i ← x_i + Σ_k W_i^{2λc}(X_k^{n−1}) (X_k^n − X_k^{n−1})`, the weights taken at the
//! previous coarse positions. Coarse particles are matched between frames by `id` when both
//! frames have ids; otherwise the displacement is `v·Δt` from the previous frame's velocities;
//! otherwise particles are matched by index when the counts agree. Particles born or deleted
//! between the two frames simply do not contribute (they have no displacement).

use crate::cells::{CellBox, CellSet};
use crate::frame::CoarseFrame;
use crate::grid::Grid;
use crate::kernel::tri;
use crate::lanes::{lane_fn, Lanes, Tri, LANES};
use crate::math::Vec3;
use crate::surface::flags::flagged;
use crate::surface::flags::gather_at;
use rayon::prelude::*;
use rustc_hash::FxHashMap;
use std::sync::atomic::Ordering;

/// How coarse particles were matched between two frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Correspondence {
    /// By the `id` attribute.
    Ids,
    /// By the previous frame's velocities (`v·Δt`).
    Velocity,
    /// By index (equal counts, no ids, no velocities).
    Index,
    /// No way to match: no advection this frame (the band constraint alone tracks the liquid).
    None,
}

/// The coarse motion between two frames: previous positions and displacements of the
/// particles that exist in both.
pub(crate) struct Motion {
    pub(crate) from: Vec<Vec3>,
    pub(crate) disp: Vec<Vec3>,
    pub(crate) method: Correspondence,
}

/// What advection needs of the previous coarse frame: only the particles near the surface.
///
/// Advection (eq 4) weighs the coarse particles within the advection radius of each surface
/// point, normalized by their densities over the same radius; so the particles within twice
/// the radius of the surface points determine the result exactly. Keeping only those (a thin
/// shell of a deep FLIP pool) saves most of a frame's memory and makes checkpoints small.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct PrevFrame {
    /// Particle count of the whole previous frame (for matching by index).
    pub(crate) count: usize,
    /// Indices of the kept particles in the previous frame, ascending.
    pub(crate) index: Vec<u32>,
    /// Their positions.
    pub(crate) positions: Vec<Vec3>,
    /// Their velocities, when the frame had them.
    pub(crate) velocities: Option<Vec<Vec3>>,
    /// Their ids, when the frame had them.
    pub(crate) ids: Option<Vec<i64>>,
}

impl PrevFrame {
    /// The particles of `frame` within `radius` of any of `points` (cells of `radius`, so a
    /// few more are kept; never fewer).
    pub(crate) fn near(frame: &CoarseFrame, points: &[Vec3], radius: f32) -> PrevFrame {
        let near = near_mask(&frame.positions, points, radius);
        let index = flagged(&near);
        PrevFrame::subset(frame, index)
    }

    /// All particles of `frame`.
    #[cfg(test)]
    pub(crate) fn whole(frame: &CoarseFrame) -> PrevFrame {
        PrevFrame::subset(frame, (0..frame.len() as u32).collect())
    }

    fn subset(frame: &CoarseFrame, index: Vec<u32>) -> PrevFrame {
        PrevFrame {
            count: frame.len(),
            positions: gather_at(&frame.positions, &index),
            velocities: frame.velocities.as_deref().map(|v| gather_at(v, &index)),
            ids: frame.ids.as_deref().map(|v| gather_at(v, &index)),
            index,
        }
    }

    /// Number of kept particles.
    pub(crate) fn len(&self) -> usize {
        self.positions.len()
    }
}

/// The particles of a frame kept through its maintenance for the end of the frame (so the
/// frame itself can be dropped before the memory peak): those [`PrevFrame::near`] can select
/// for surface points that end the frame within `margin` of an anchor (the points the frame
/// started its maintenance with).
///
/// [`PrevFrame::near`] flags particles cell by cell (cells of `radius / 2`, two cells around
/// each point's); a point within `margin` of an anchor lies at most `⌈margin / cell⌉` cells
/// from the anchor's along each axis, so flagging that many more cells around the anchors
/// keeps every particle the final selection can take, and [`Carried::prev_near`] selects the
/// same particles as [`PrevFrame::near`] over the whole frame would.
#[derive(Clone, Debug, Default)]
pub(crate) struct Carried {
    /// The kept particles (positions, velocities, ids; no mask).
    pub(crate) sub: PrevFrame,
    /// Inverse cell size of the selection (that of [`PrevFrame::near`]'s cells).
    inv: f32,
    /// The anchors' cells dilated by the margin's cells: the cells of the points whose
    /// selection is exact (see [`Carried::uncovered`]).
    reach: Option<CellSet>,
}

impl Carried {
    /// The particles of `frame` that a [`PrevFrame::near`] with `radius` can flag for points
    /// within `margin` of one of `anchors`.
    pub(crate) fn around(
        frame: &CoarseFrame,
        anchors: &[Vec3],
        radius: f32,
        margin: f32,
    ) -> Carried {
        let inv = 2.0 / radius;
        let extra = (margin * inv).ceil().clamp(0.0, 64.0) as i32;
        let (flags, reach) = if anchors.is_empty() {
            (vec![false; frame.len()], None)
        } else {
            let dil = 2 + extra;
            let bounds = CellBox::around(anchors, inv).grown(dil);
            let cells = CellSet::of_points(anchors, inv, bounds);
            let flags = in_cells(&frame.positions, &cells.dilated(dil), inv);
            (flags, Some(cells.dilated(extra)))
        };
        let index = flagged(&flags);
        Carried {
            sub: PrevFrame::subset(frame, index),
            inv,
            reach,
        }
    }

    /// How many of `points` lie outside the cells where the selection is exact (farther
    /// than the margin from every anchor, along some axis): 0 when [`Carried::prev_near`] is
    /// exact for them.
    pub(crate) fn uncovered(&self, points: &[Vec3]) -> usize {
        match &self.reach {
            None => points.len(),
            Some(r) => points
                .par_iter()
                .filter(|p| !r.contains(&crate::cells::cell_of(p, self.inv)))
                .count(),
        }
    }

    /// What [`PrevFrame::near`] over the whole frame gives for `points` within the margin
    /// (see [`Carried::uncovered`]); the radius must be the one the subset was made with.
    pub(crate) fn prev_near(&self, points: &[Vec3], radius: f32) -> PrevFrame {
        debug_assert_eq!(2.0 / radius, self.inv);
        let near = near_mask(&self.sub.positions, points, radius);
        let keep = flagged(&near);
        let sub = &self.sub;
        PrevFrame {
            count: sub.count,
            index: gather_at(&sub.index, &keep),
            positions: gather_at(&sub.positions, &keep),
            velocities: sub.velocities.as_deref().map(|v| gather_at(v, &keep)),
            ids: sub.ids.as_deref().map(|v| gather_at(v, &keep)),
        }
    }
}

/// Flags the `positions` within `radius` of any of `points` (a superset: whole cells of
/// `radius / 2` are kept, so a few up to 1.5 × `radius` away are flagged too).
pub(crate) fn near_mask(positions: &[Vec3], points: &[Vec3], radius: f32) -> Vec<bool> {
    let inv = 2.0 / radius;
    let bounds = CellBox::around(points, inv).grown(2);
    in_cells(
        positions,
        &CellSet::of_points(points, inv, bounds).dilated(2),
        inv,
    )
}

/// Flags the `positions` whose cell (cells of `1 / inv`) is in `cells`.
fn in_cells(positions: &[Vec3], cells: &CellSet, inv: f32) -> Vec<bool> {
    positions
        .par_iter()
        .map(|p| cells.contains(&crate::cells::cell_of(p, inv)))
        .collect()
}

/// Matches the particles of `prev` and `cur` (frame time `dt`).
pub(crate) fn correspond(prev: &PrevFrame, cur: &CoarseFrame, dt: f32) -> Motion {
    if let (Some(pi), Some(ci)) = (&prev.ids, &cur.ids) {
        // Caches usually keep their particle order between frames: try the same index first,
        // then look the rest up by id (a map over the few unmatched ids, not the whole frame).
        const NONE: u32 = u32::MAX;
        let mut matched: Vec<u32> = prev
            .index
            .iter()
            .zip(pi)
            .map(|(&k, id)| match ci.get(k as usize) {
                Some(c) if c == id => k,
                _ => NONE,
            })
            .collect();
        let rest: FxHashMap<i64, u32> = matched
            .iter()
            .enumerate()
            .filter(|(_, &m)| m == NONE)
            .map(|(k, _)| (pi[k], k as u32))
            .collect();
        if !rest.is_empty() {
            for (j, id) in ci.iter().enumerate() {
                if let Some(&k) = rest.get(id) {
                    matched[k as usize] = j as u32;
                }
            }
        }
        let mut from = Vec::with_capacity(pi.len());
        let mut disp = Vec::with_capacity(pi.len());
        for (k, &j) in matched.iter().enumerate() {
            if j != NONE {
                from.push(prev.positions[k]);
                disp.push(cur.positions[j as usize] - prev.positions[k]);
            }
        }
        return Motion {
            from,
            disp,
            method: Correspondence::Ids,
        };
    }
    if let Some(v) = &prev.velocities {
        return Motion {
            from: prev.positions.clone(),
            disp: v.iter().map(|v| v * dt).collect(),
            method: Correspondence::Velocity,
        };
    }
    if prev.count == cur.len() {
        return Motion {
            from: prev.positions.clone(),
            disp: prev
                .index
                .iter()
                .zip(&prev.positions)
                .map(|(&k, a)| cur.positions[k as usize] - a)
                .collect(),
            method: Correspondence::Index,
        };
    }
    Motion {
        from: Vec::new(),
        disp: Vec::new(),
        method: Correspondence::None,
    }
}

/// Density-normalized weighted averages (eq 3 with coarse particles, radius `radius`) of
/// per-particle `values` at the points `x`; `None` where no particle lies within the radius.
pub(crate) fn weighted_average<T>(
    x: &[Vec3],
    from: &[Vec3],
    values: &[T],
    radius: f32,
) -> Vec<Option<T>>
where
    T: Copy + Send + Sync + Default + std::ops::Add<Output = T> + std::ops::Mul<f32, Output = T>,
{
    let grid = Grid::build(from, radius * 0.5);
    // Densities ρ^δ of the particles near the points only (eq 2 over coarse particles).
    let mut inv_rho = vec![0.0f32; from.len()];
    for (&k, v) in grid.order().iter().zip(inverse_densities(x, &grid, radius)) {
        inv_rho[k as usize] = v;
    }
    x.par_iter()
        .with_max_len(crate::par::GRAIN)
        .map(|y| {
            let mut sw = 0.0f32;
            let mut acc = T::default();
            grid.for_each_within(y, radius, |k, d2| {
                let w = tri(d2.sqrt(), radius) * inv_rho[k as usize];
                sw += w;
                acc = acc + values[k as usize] * w;
            });
            if sw > 0.0 {
                Some(acc * (1.0 / sw))
            } else {
                None
            }
        })
        .collect()
}

/// Advects `x` in place with radius `radius` (2λc); returns which points to keep (false: no
/// matched coarse particle within the radius). With [`Correspondence::None`] nothing moves.
///
/// With `affine`, the weighted mean displacement of eq 4 gets a first-order correction: the
/// displacement field is fitted as `d̄ + G (x − X̄)` by weighted least squares over the same
/// neighbours and evaluated at the point itself. Eq 4 alone moves a surface point with the
/// mean of its neighbours' displacements, which is taken at their centroid `X̄` — about λc
/// inside the surface — so rotations and stretches leave the surface behind by `|G|·λc`.
/// The corrected scheme reproduces every affine motion (rigid ones included) exactly. The
/// correction is limited to the spread of the neighbours' displacements, and degenerate
/// directions (a single particle, a one-layer sheet) get none.
pub(crate) fn advect(x: &mut [Vec3], motion: &Motion, radius: f32, affine: bool) -> Vec<bool> {
    if motion.method == Correspondence::None {
        return vec![true; x.len()];
    }
    if motion.from.is_empty() {
        return vec![false; x.len()];
    }
    let grid = Grid::build(&motion.from, radius * 0.5);
    let slots = Slots::new(&grid, motion, inverse_densities(x, &grid, radius));
    let out: Vec<Option<Vec3>> = x
        .par_iter()
        .with_max_len(crate::par::GRAIN)
        .map(|y| advect_one(y, &grid, &slots, radius, affine))
        .collect();
    out.into_iter()
        .zip(x.iter_mut())
        .map(|(o, y)| match o {
            Some(p) => {
                *y = p;
                true
            }
            None => false,
        })
        .collect()
}

/// `1/ρ` (eq 2 over the coarse particles of `grid`, radius `radius`) in grid slot order, for
/// the particles [`Grid::slots_near`] flags (every particle the queries of the points `x`
/// visit, and some more); 0 for the others, which no point weighs.
fn inverse_densities(x: &[Vec3], grid: &Grid, radius: f32) -> Vec<f32> {
    let need = grid.slots_near(x, radius);
    let (sx, sy, sz) = (grid.sorted_x(), grid.sorted_y(), grid.sorted_z());
    (0..grid.len())
        .into_par_iter()
        .with_max_len(4 * crate::par::GRAIN)
        .map(|s| {
            if !need[s].load(Ordering::Relaxed) {
                return 0.0;
            }
            1.0 / coarse_density(grid, &Vec3::new(sx[s], sy[s], sz[s]), radius)
        })
        .collect()
}

lane_fn! {
    /// ρ of a coarse particle at `p` over `radius` (eq 2), summed in lanes (AVX2 when the CPU
    /// has it: the same operations, the same bits).
    fn coarse_density, coarse_density_avx2 = coarse_density_lanes(grid: &Grid, p: &Vec3, radius: f32) -> f32
}

#[inline(always)]
fn coarse_density_lanes<V: Lanes>(grid: &Grid, p: &Vec3, radius: f32) -> f32 {
    let kern = Tri {
        inv_delta: 1.0 / radius,
    };
    grid.lanes_sum::<V, _>(p, radius, &kern)
}

/// The displacements and inverse densities of the coarse particles in grid slot order (so
/// the moment sums read them contiguously, beside the grid's sorted positions).
struct Slots {
    disp: [Vec<f32>; 3],
    /// `1/ρ`, 0 for the particles no point reaches (their ρ was not computed).
    inv_rho: Vec<f32>,
}

impl Slots {
    fn new(grid: &Grid, m: &Motion, inv_rho: Vec<f32>) -> Slots {
        let order = grid.order();
        let pick = |f: &(dyn Fn(usize) -> f32 + Sync)| -> Vec<f32> {
            order.par_iter().map(|&k| f(k as usize)).collect()
        };
        Slots {
            disp: [
                pick(&|k| m.disp[k].x),
                pick(&|k| m.disp[k].y),
                pick(&|k| m.disp[k].z),
            ],
            inv_rho,
        }
    }
}

/// Accumulator lanes of the advection moments.
const L: usize = LANES;

/// One point's weighted moments over its coarse neighbours, in lanes (slot `i` of a grid row
/// into lane `i mod L`): `Σ w`, `Σ w r`, `Σ w d`, and with the affine correction `Σ w r rᵀ`
/// (upper triangle), `Σ w d rᵀ` and the per-axis extremes of `d`; `r = X_k − y`.
struct Moments {
    s0: [f32; L],
    s1: [[f32; L]; 3],
    d1: [[f32; L]; 3],
    s2: [[f32; L]; 6],
    c2: [[f32; L]; 9],
    lo: [[f32; L]; 3],
    hi: [[f32; L]; 3],
    count: [u32; L],
}

/// [`Moments`] while they are summed, in the lane type `V`.
struct MomentLanes<V> {
    s0: V,
    s1: [V; 3],
    d1: [V; 3],
    s2: [V; 6],
    c2: [V; 9],
    lo: [V; 3],
    hi: [V; 3],
    count: V,
}

impl<V: Lanes> MomentLanes<V> {
    #[inline(always)]
    fn new() -> Self {
        let z = V::splat(0.0);
        MomentLanes {
            s0: z,
            s1: [z; 3],
            d1: [z; 3],
            s2: [z; 6],
            c2: [z; 9],
            lo: [V::splat(f32::MAX); 3],
            hi: [V::splat(f32::MIN); 3],
            count: z,
        }
    }

    /// Adds a chunk of grid slots given their offsets `r = X_k − y`, squared distances and
    /// the mask of those within the radius (see [`Lanes::row_chunk`]). A chunk with no
    /// particle weighed is skipped (it would add zeros and leave the extremes as they are).
    #[inline(always)]
    fn add<const AFFINE: bool>(
        &mut self,
        (r, d2, inside): ([V; 3], V, V),
        disp: [V; 3],
        inv_rho: V,
        inv_radius: V,
    ) {
        let w0 = V::splat(1.0).sub(d2.sqrt().mul(inv_radius)).mul(inv_rho);
        let ok = inside.and(V::splat(0.0).lt(w0));
        if !ok.any() {
            return;
        }
        let w = w0.and(ok);
        self.s0 = self.s0.add(w);
        for a in 0..3 {
            self.s1[a] = self.s1[a].add(r[a].mul(w));
            self.d1[a] = self.d1[a].add(disp[a].mul(w));
        }
        self.count = self.count.add(V::splat(1.0).and(ok));
        if AFFINE {
            let wr = [r[0].mul(w), r[1].mul(w), r[2].mul(w)];
            let terms = [
                wr[0].mul(r[0]),
                wr[0].mul(r[1]),
                wr[0].mul(r[2]),
                wr[1].mul(r[1]),
                wr[1].mul(r[2]),
                wr[2].mul(r[2]),
            ];
            for (s, t) in self.s2.iter_mut().zip(terms) {
                *s = s.add(t);
            }
            let (big, small) = (V::splat(f32::MAX), V::splat(f32::MIN));
            for (a, &da) in disp.iter().enumerate() {
                for (b, &wb) in wr.iter().enumerate() {
                    self.c2[3 * a + b] = self.c2[3 * a + b].add(da.mul(wb));
                }
                // Masked lanes compare with the identity of min / max.
                self.lo[a] = self.lo[a].min(ok.and(da).or(ok.andnot(big)));
                self.hi[a] = self.hi[a].max(ok.and(da).or(ok.andnot(small)));
            }
        }
    }

    #[inline(always)]
    fn finish(self) -> Moments {
        Moments {
            s0: self.s0.to_array(),
            s1: self.s1.map(V::to_array),
            d1: self.d1.map(V::to_array),
            s2: self.s2.map(V::to_array),
            c2: self.c2.map(V::to_array),
            lo: self.lo.map(V::to_array),
            hi: self.hi.map(V::to_array),
            count: self.count.to_array().map(|c| c as u32),
        }
    }
}

/// Sum of the lanes in a fixed order, in f64.
fn total(l: &[f32; L]) -> f64 {
    l.iter().map(|&v| v as f64).sum()
}

lane_fn! {
    /// The moments of `y` over the coarse particles within `radius` (AVX2 when the CPU has
    /// it: the same operations, the same bits).
    fn moments, moments_avx2 = moments_lanes(y: &Vec3, grid: &Grid, slots: &Slots, radius: f32, affine: bool) -> Moments
}

#[inline(always)]
fn moments_lanes<V: Lanes>(
    y: &Vec3,
    grid: &Grid,
    slots: &Slots,
    radius: f32,
    affine: bool,
) -> Moments {
    if affine {
        moments_of::<V, true>(y, grid, slots, radius)
    } else {
        moments_of::<V, false>(y, grid, slots, radius)
    }
}

/// The grid rows are collected first and summed outside any closure, so that the sums are
/// compiled inside the caller (with its instruction set).
#[inline(always)]
fn moments_of<V: Lanes, const AFFINE: bool>(
    y: &Vec3,
    grid: &Grid,
    slots: &Slots,
    radius: f32,
) -> Moments {
    let mut m = MomentLanes::<V>::new();
    let (r2, inv_radius) = (V::splat(radius * radius), V::splat(1.0 / radius));
    let yv = [V::splat(y.x), V::splat(y.y), V::splat(y.z)];
    let pos = [grid.sorted_x(), grid.sorted_y(), grid.sorted_z()];
    let [dx, dy, dz] = &slots.disp;
    let ir = &slots.inv_rho;
    for &(s, e) in grid.rows(y, radius).as_slice() {
        let (mut i, e) = (s as usize, e as usize);
        while i < e {
            // (No closure here: the loads must inline into the caller's instruction set.)
            let chunk = V::row_chunk(pos, i, e, yv, r2);
            if chunk.2.any() {
                let disp = [
                    V::load_at(dx, i, e),
                    V::load_at(dy, i, e),
                    V::load_at(dz, i, e),
                ];
                let w = V::load_at(ir, i, e);
                m.add::<AFFINE>(chunk, disp, w, inv_radius);
            }
            i += L;
        }
    }
    m.finish()
}

fn advect_one(y: &Vec3, grid: &Grid, slots: &Slots, radius: f32, affine: bool) -> Option<Vec3> {
    use nalgebra::{Matrix3, Vector3};
    // Weighted moments with positions relative to the point, summed in f32 lanes (AVX2 when
    // the CPU has it: the same operations, the same bits) and finished in f64.
    let m = moments(y, grid, slots, radius, affine);
    let s0 = total(&m.s0);
    if s0 <= 0.0 {
        return None;
    }
    let v3 = |a: &[[f32; L]; 3]| Vector3::new(total(&a[0]), total(&a[1]), total(&a[2]));
    let rbar = v3(&m.s1) / s0;
    let dbar = v3(&m.d1) / s0;
    let count: u32 = m.count.iter().sum();
    let mut disp = dbar;
    if affine && count >= 4 {
        let s2: [f64; 6] = std::array::from_fn(|i| total(&m.s2[i]));
        let s2 = Matrix3::new(
            s2[0], s2[1], s2[2], s2[1], s2[3], s2[4], s2[2], s2[4], s2[5],
        );
        let c2: [f64; 9] = std::array::from_fn(|i| total(&m.c2[i]));
        let c2 = Matrix3::from_row_slice(&c2);
        let lane_min = |a: &[f32; L]| a.iter().fold(f32::MAX, |x, &v| x.min(v)) as f64;
        let lane_max = |a: &[f32; L]| a.iter().fold(f32::MIN, |x, &v| x.max(v)) as f64;
        let dlo = Vector3::new(lane_min(&m.lo[0]), lane_min(&m.lo[1]), lane_min(&m.lo[2]));
        let dhi = Vector3::new(lane_max(&m.hi[0]), lane_max(&m.hi[1]), lane_max(&m.hi[2]));
        let cov = s2 / s0 - rbar * rbar.transpose();
        let cross = c2 / s0 - dbar * rbar.transpose();
        let spread = (dhi - dlo).norm();
        // Regularized inverse of the (symmetric) covariance: directions with almost no spread
        // (a single particle, a one-layer sheet) get almost no correction.
        let tr = cov.trace().max(1e-300);
        let reg = cov + Matrix3::identity() * (1e-6 * tr);
        if let Some(inv) = reg.cholesky().map(|c| c.inverse()) {
            // Evaluated at the point itself: x − X̄ = −r̄.
            let mut corr = cross * inv * (-rbar);
            let cn = corr.norm();
            if cn > spread && cn > 0.0 {
                corr *= spread / cn;
            }
            disp += corr;
        }
    }
    Some(y + Vec3::new(disp.x as f32, disp.y as f32, disp.z as f32))
}

/// A per-particle scalar carried to the points with the advection weights (1 where no
/// particle is near).
pub(crate) fn interpolate(x: &[Vec3], from: &[Vec3], values: &[f32], radius: f32) -> Vec<f32> {
    weighted_average(x, from, values, radius)
        .into_iter()
        .map(|v| v.unwrap_or(1.0))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob() -> CoarseFrame {
        let mut pos = Vec::new();
        let mut ids = Vec::new();
        for i in 0..6 {
            for j in 0..6 {
                for k in 0..6 {
                    pos.push(Vec3::new(i as f32, j as f32, k as f32) * 0.5);
                    ids.push((i * 100 + j * 10 + k) as i64);
                }
            }
        }
        CoarseFrame {
            positions: pos,
            ids: Some(ids),
            ..Default::default()
        }
    }

    #[test]
    fn translation_is_exact_and_ids_survive_reordering() {
        let prev = blob();
        let mut cur = prev.clone();
        let t = Vec3::new(0.3, -0.1, 0.05);
        for p in &mut cur.positions {
            *p += t;
        }
        cur.positions.reverse();
        cur.ids.as_mut().unwrap().reverse();
        // One particle born, one deleted.
        cur.positions.push(Vec3::new(9.0, 9.0, 9.0));
        cur.ids.as_mut().unwrap().push(99999);
        cur.positions.remove(3);
        cur.ids.as_mut().unwrap().remove(3);
        let m = correspond(&PrevFrame::whole(&prev), &cur, 1.0 / 24.0);
        assert_eq!(m.method, Correspondence::Ids);
        assert_eq!(m.from.len(), prev.len() - 1);
        let mut x = vec![
            Vec3::new(1.2, 1.3, 3.0),
            Vec3::new(-0.5, 1.0, 1.0),
            Vec3::new(50.0, 0.0, 0.0),
        ];
        let orig = x.clone();
        let keep = advect(&mut x, &m, 2.0, true);
        assert_eq!(keep, vec![true, true, false]);
        for i in 0..2 {
            assert!((x[i] - orig[i] - t).norm() < 1e-5);
        }
    }

    #[test]
    fn velocity_and_index_fallbacks() {
        let mut prev = blob();
        prev.ids = None;
        let mut cur = prev.clone();
        for p in &mut cur.positions {
            p.x += 0.1;
        }
        assert_eq!(
            correspond(&PrevFrame::whole(&prev), &cur, 0.1).method,
            Correspondence::Index
        );
        prev.velocities = Some(vec![Vec3::new(2.0, 0.0, 0.0); prev.len()]);
        let m = correspond(&PrevFrame::whole(&prev), &cur, 0.05);
        assert_eq!(m.method, Correspondence::Velocity);
        assert!((m.disp[0].x - 0.1).abs() < 1e-7);
        prev.velocities = None;
        cur.positions.pop();
        assert_eq!(
            correspond(&PrevFrame::whole(&prev), &cur, 0.1).method,
            Correspondence::None
        );
    }

    #[test]
    fn the_kept_shell_advects_exactly_like_the_whole_frame() {
        // A deep block: only the particles near the points matter, and keeping only those
        // gives the same motion, bit for bit.
        let mut prev = CoarseFrame::default();
        let mut ids = Vec::new();
        for i in 0..12 {
            for j in 0..12 {
                for k in 0..12 {
                    prev.positions
                        .push(Vec3::new(i as f32, j as f32, k as f32) * 0.5);
                    ids.push((i * 144 + j * 12 + k) as i64);
                }
            }
        }
        prev.ids = Some(ids);
        let mut cur = prev.clone();
        for (n, p) in cur.positions.iter_mut().enumerate() {
            *p += Vec3::new(0.01 * p.y, 0.02, -0.01 * p.x) + Vec3::repeat((n % 7) as f32 * 1e-3);
        }
        // Shuffle the current frame so the lookup by id is exercised.
        cur.positions.swap(5, 900);
        cur.ids.as_mut().unwrap().swap(5, 900);
        let pts: Vec<Vec3> = (0..40)
            .map(|i| Vec3::new(0.15 * i as f32, 5.8, 2.0 + 0.05 * i as f32))
            .collect();
        let radius = 1.0;
        let shell = PrevFrame::near(&prev, &pts, 2.0 * radius);
        assert!(
            shell.len() * 2 < prev.len(),
            "{} of {}",
            shell.len(),
            prev.len()
        );
        let mut a = pts.clone();
        let mut b = pts.clone();
        let ka = advect(
            &mut a,
            &correspond(&PrevFrame::whole(&prev), &cur, 0.1),
            radius,
            true,
        );
        let kb = advect(&mut b, &correspond(&shell, &cur, 0.1), radius, true);
        assert_eq!(ka, kb);
        assert_eq!(a, b);
    }

    #[test]
    fn carried_particles_give_the_selection_of_the_whole_frame() {
        // A hash-scattered cloud of particles with velocities and ids.
        let h = |i: u32, k: u32| {
            let v = (i.wrapping_mul(2654435761) ^ k.wrapping_mul(40503)).wrapping_mul(2246822519);
            (v >> 8) as f32 / (1u32 << 24) as f32
        };
        let n = 30_000;
        let pos: Vec<Vec3> = (0..n)
            .map(|i| Vec3::new(h(i, 1), h(i, 2), h(i, 3)) * 50.0)
            .collect();
        let frame = CoarseFrame {
            velocities: Some(pos.iter().map(|p| p * 0.1).collect()),
            ids: Some((0..n as i64).map(|i| 7 * i + 3).collect()),
            positions: pos,
            mask: None,
        };
        // Anchors on a sphere; the final points moved up to the margin from them.
        let anchors: Vec<Vec3> = (0..800)
            .map(|i| {
                let d = Vec3::new(h(i, 4) - 0.5, h(i, 5) - 0.5, h(i, 6) - 0.5);
                Vec3::repeat(25.0) + d.normalize() * 8.0
            })
            .collect();
        let (radius, margin) = (4.0, 2.0);
        let kept = Carried::around(&frame, &anchors, radius, margin);
        assert!(kept.sub.len() < frame.len() * 3 / 4, "{}", kept.sub.len());
        let moved: Vec<Vec3> = anchors
            .iter()
            .enumerate()
            .map(|(i, a)| {
                let d = Vec3::new(h(i as u32, 7) - 0.5, h(i as u32, 8) - 0.5, h(i as u32, 9));
                a + d.normalize() * margin * 0.999
            })
            .collect();
        assert_eq!(kept.uncovered(&moved), 0);
        let whole = PrevFrame::near(&frame, &moved, radius);
        assert!(whole.len() > 1000);
        let got = kept.prev_near(&moved, radius);
        // (Not assert_eq: the frames are too long to print.)
        assert!(got == whole, "{} vs {} particles", got.len(), whole.len());
        // Points far beyond the margin are reported (their selection may lack particles).
        let far: Vec<Vec3> = anchors.iter().map(|a| a * 1.6).collect();
        assert!(kept.uncovered(&far) > 700);
        assert!(kept.prev_near(&far, radius) != PrevFrame::near(&frame, &far, radius));
        // No anchors: nothing kept, every point uncovered.
        let none = Carried::around(&frame, &[], radius, margin);
        assert_eq!(none.sub.len(), 0);
        assert_eq!(none.uncovered(&moved), moved.len());
    }
}
