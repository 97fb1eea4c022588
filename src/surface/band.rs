//! The smooth band constraint (§3.3, eqs 5–9).
//!
//! `f(y) = Σ_k exp(−a|y − X_k|²)/ψ_k` with the metaball densities `ψ_k = Σ_j D(|X_k − X_j|)`,
//! `φ = g(f)` rescaled so that it is 0 on the inner sphere union and 1 on the outer one (exact
//! for a single particle), with f scaled so that a flat surface at the frame's bulk density
//! gets the same band ([`density_scale`]). The coarse particles do not move during a frame's
//! maintenance iterations, so the grid and the densities ψ are built once per frame and reused.

use crate::grid::Grid;
use crate::lanes::{lane_fn, Lanes, Metaball, LANES};
use crate::math::Vec3;
use crate::params::Resolved;
use rayon::prelude::*;
use std::sync::atomic::{AtomicU32, Ordering};

lane_fn! {
    /// `1/ψ` of the particle in grid slot `slot` of the field (eq 5), summed in lanes.
    fn inverse_psi, inverse_psi_avx2 = psi_lanes(field: &CoarseField, slot: usize) -> f32
}

#[inline(always)]
fn psi_lanes<V: Lanes>(field: &CoarseField, slot: usize) -> f32 {
    let lc = field.lambda_c;
    let g = &field.grid;
    let p = Vec3::new(g.sorted_x()[slot], g.sorted_y()[slot], g.sorted_z()[slot]);
    1.0 / g.lanes_sum::<V, _>(&p, 2.0 * lc, &Metaball { lambda_c: lc })
}

lane_fn! {
    /// `[f, Σ dx w, Σ dy w, Σ dz w]` of the field at `y` (see [`CoarseField::eval`]), the
    /// inverse densities taken from the prepared copy (`prepared`: NaN sums when one is
    /// missing) or computed on demand. Both give the same bits: the arithmetic is the same;
    /// and so do the AVX2 and the portable build (the same operations in the same order).
    fn band_sums, band_sums_avx2 = band_lanes(field: &CoarseField, y: &Vec3, prepared: bool) -> [f32; 4]
}

#[inline(always)]
fn band_lanes<V: Lanes>(this: &CoarseField, y: &Vec3, prepared: bool) -> [f32; 4] {
    let r2 = this.cutoff * this.cutoff;
    let (gx, gy, gz) = (
        this.grid.sorted_x(),
        this.grid.sorted_y(),
        this.grid.sorted_z(),
    );
    let mut acc = [V::splat(0.0); 4];
    let mut buf: Vec<f32> = Vec::new();
    for &(s, e) in this.grid.rows(y, this.cutoff).as_slice() {
        let (s, e) = (s as usize, e as usize);
        // The densities of slots s..e: `ps[k − base]`.
        let (ps, base): (&[f32], usize) = if prepared {
            (&this.psi_plain, 0)
        } else {
            buf.clear();
            buf.extend((s..e).map(|k| {
                let (dx, dy, dz) = (y.x - gx[k], y.y - gy[k], y.z - gz[k]);
                if dx * dx + dy * dy + dz * dz < r2 {
                    this.inverse_density(k)
                } else {
                    0.0
                }
            }));
            (&buf, s)
        };
        band_row::<V>(y, [gx, gy, gz], (s, e), (ps, base), this.a, r2, &mut acc);
    }
    acc.map(|l| lane_total(&l.to_array()))
}

/// The coarse particles of one frame with everything the band constraint needs.
pub(crate) struct CoarseField {
    /// Grid slot of each particle (the positions live in the grid's sorted arrays only).
    slot_of: Vec<u32>,
    /// Grid over `pos` (cell = R).
    pub(crate) grid: Grid,
    /// `1/ψ_k` in grid slot order, NaN where not computed yet (filled on demand).
    inv_psi: Vec<AtomicU32>,
    /// A plain copy of `inv_psi` taken by [`CoarseField::prepare`] (empty before): the
    /// vectorized sums read it; a NaN met within the cutoff sends the evaluation to the
    /// on-demand path, which does the same arithmetic in the same order (same bits).
    psi_plain: Vec<f32>,
    a: f32,
    inner: f32,
    outer: f32,
    cutoff: f32,
    lambda_c: f32,
    /// Calibration of f for the particle density (see [`density_scale`]).
    scale: f32,
}

/// The band function at one point.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BandSample {
    /// φ (0 on the inner union, 1 on the outer union); `+∞` far from every particle.
    pub(crate) phi: f32,
    /// Unit outward direction `−∇f/|∇f|` (zero when undefined).
    pub(crate) grad: Vec3,
    /// The metaball sum f (read by the tests).
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) f: f32,
    /// `|∇φ|` (φ per unit length); `+∞` where φ is flat or undefined (f ≥ 1, far away).
    pub(crate) slope: f32,
}

impl CoarseField {
    /// Builds the field over the given particle positions, calibrated for their density.
    pub(crate) fn new(pos: &[Vec3], p: &Resolved) -> CoarseField {
        let mut field = CoarseField::with_scale(pos, p, 1.0);
        if p.band_calibration {
            field.scale = scale_for(bulk_density(&field));
        }
        field
    }

    /// The calibration factor on f (see [`density_scale`]).
    pub(crate) fn scale(&self) -> f32 {
        self.scale
    }

    /// Builds the field over `pos` with the calibration `scale` of another particle set (a
    /// subset of a frame's particles, or the frame with mirror images, takes the frame's).
    pub(crate) fn with_scale(pos: &[Vec3], p: &Resolved, scale: f32) -> CoarseField {
        let grid = Grid::build(pos, p.outer);
        let n = pos.len();
        let mut slot_of = vec![0u32; n];
        for (s, &i) in grid.order().iter().enumerate() {
            slot_of[i as usize] = s as u32;
        }
        CoarseField {
            slot_of,
            grid,
            inv_psi: (0..n).map(|_| AtomicU32::new(f32::NAN.to_bits())).collect(),
            psi_plain: Vec::new(),
            a: p.falloff,
            inner: p.inner,
            outer: p.outer,
            cutoff: p.band_cutoff,
            lambda_c: p.lambda_c,
            scale,
        }
    }

    /// Number of particles.
    pub(crate) fn len(&self) -> usize {
        self.grid.len()
    }

    /// Position of particle `k`.
    #[inline]
    pub(crate) fn position(&self, k: usize) -> Vec3 {
        let s = self.slot_of[k] as usize;
        Vec3::new(
            self.grid.sorted_x()[s],
            self.grid.sorted_y()[s],
            self.grid.sorted_z()[s],
        )
    }

    /// Computes ψ in parallel for the particles near `points` (the others are computed on
    /// demand during `eval`, with the same result).
    pub(crate) fn prepare(&mut self, points: &[Vec3]) {
        // Flags are per grid slot (a superset: whole rows of cells). The points move during
        // the frame (regularization, projection, births λf away): a margin keeps their
        // evaluations on the fast path (most of them: the rest compute what they miss).
        let cutoff = self.cutoff + PREPARE_MARGIN_LC * self.lambda_c;
        let flags = self.grid.slots_near(points, cutoff);
        let todo: Vec<usize> = (0..self.grid.len())
            .filter(|&k| flags[k].load(Ordering::Relaxed) && self.inv_psi(k).is_nan())
            .collect();
        let vals: Vec<f32> = todo
            .par_iter()
            .with_max_len(crate::par::GRAIN)
            .map(|&k| inverse_psi(self, k))
            .collect();
        for (k, v) in todo.into_iter().zip(vals) {
            self.inv_psi[k].store(v.to_bits(), Ordering::Relaxed);
        }
        self.psi_plain = (0..self.grid.len()).map(|k| self.inv_psi(k)).collect();
    }

    /// The cached `1/ψ` of slot `k` (NaN when not computed yet).
    #[inline]
    fn inv_psi(&self, k: usize) -> f32 {
        f32::from_bits(self.inv_psi[k].load(Ordering::Relaxed))
    }

    /// `1/ψ` of the particle in grid slot `slot`, computed and cached on first use. The value
    /// depends only on the particles, so which thread computes it first does not matter.
    #[inline]
    pub(crate) fn inverse_density(&self, slot: usize) -> f32 {
        let v = self.inv_psi(slot);
        if !v.is_nan() {
            return v;
        }
        let v = inverse_psi(self, slot);
        self.inv_psi[slot].store(v.to_bits(), Ordering::Relaxed);
        v
    }

    /// Evaluates φ and its outward direction at `y`.
    pub(crate) fn eval(&self, y: &Vec3) -> BandSample {
        let sums = if self.psi_plain.is_empty() {
            None
        } else {
            Some(band_sums(self, y, true))
        };
        let sums = match sums {
            Some(v) if !v[0].is_nan() => v,
            // A particle within reach without a prepared density: the same sums with the
            // densities computed (and cached) on demand.
            _ => band_sums(self, y, false),
        };
        let [f, sx, sy, sz] = sums.map(|v| v * self.scale);
        let g = Vec3::new(sx, sy, sz);
        let gn = g.norm();
        let grad = if gn > 0.0 && gn.is_finite() {
            g / gn
        } else {
            Vec3::zeros()
        };
        let a = self.a;
        let w = self.outer - self.inner;
        let (phi, slope) = if f > 0.0 && f.is_finite() {
            let fc = f.min(1.0);
            let dist = (-fc.ln() / a).max(0.0).sqrt();
            // φ = (√(−ln f / a) − r)/(R − r) and ∇f = −2a Σ w_k (y − X_k), so
            // |∇φ| = |Σ w_k (y − X_k)| / ((R − r) √(−ln f / a) f).
            let slope = if f < 1.0 && dist > 0.0 {
                gn / (w * dist * f)
            } else {
                f32::INFINITY
            };
            ((dist - self.inner) / w, slope)
        } else {
            (f32::INFINITY, f32::INFINITY)
        };
        let slope = if slope.is_finite() {
            slope
        } else {
            f32::INFINITY
        };
        BandSample {
            phi,
            grad,
            f,
            slope,
        }
    }

    /// `y` moved along the band direction to where φ is `level` (clamped into the band),
    /// by Newton steps on φ; `y` itself where the band is undefined.
    pub(crate) fn to_level(&self, y: &Vec3, level: f32) -> Vec3 {
        self.to_level_err(y, level).0
    }

    /// [`CoarseField::to_level`], with φ − level before the last step (0 where the band is
    /// undefined): far below zero when no point along the band direction has the level, i.e.
    /// the coarse liquid covers the level there.
    pub(crate) fn to_level_err(&self, y: &Vec3, level: f32) -> (Vec3, f32) {
        let target = level.clamp(0.0, 1.0);
        let w = self.outer - self.inner;
        let mut y = *y;
        let mut last = 0.0;
        for _ in 0..LEVEL_STEPS {
            let s = self.eval(&y);
            if !s.phi.is_finite() || s.grad == Vec3::zeros() {
                break;
            }
            let err = s.phi - target;
            last = err;
            // |∇φ| where defined (the band's true rate), eq 9's (R − r) where φ is flat.
            let step = if s.slope.is_finite() && s.slope > 0.0 {
                err / s.slope
            } else {
                w * err
            };
            y -= s.grad * step;
        }
        (y, last)
    }

    /// Projects `y` into the band (eq 9) given its sample.
    #[inline]
    pub(crate) fn project(&self, y: &Vec3, s: &BandSample) -> Vec3 {
        let w = self.outer - self.inner;
        if s.phi < 0.0 {
            y - s.grad * (w * s.phi)
        } else if s.phi > 1.0 && s.phi.is_finite() {
            y - s.grad * (w * (s.phi - 1.0))
        } else {
            *y
        }
    }
}

/// Particles whose densities ψ estimate the bulk density: every `len / BULK_SAMPLES`-th one.
const BULK_SAMPLES: usize = 4096;

/// The bulk density of the field's particles in particles per λc³, from the 90th percentile
/// of the densities ψ of an index-strided subset (a particle deep in liquid of n particles per
/// λc³ has ψ = 1 + n (π/2)^{3/2}); `None` for fewer than 64 particles. Invariant under rigid
/// motion and the same whatever the thread count.
fn bulk_density(field: &CoarseField) -> Option<f32> {
    let n = field.len();
    if n < 64 {
        return None;
    }
    let step = (n / BULK_SAMPLES).max(1);
    let picks: Vec<usize> = (0..n).step_by(step).collect();
    let mut psi: Vec<f32> = picks
        .par_iter()
        .map(|&k| 1.0 / field.inverse_density(field.slot_of[k] as usize))
        .collect();
    psi.sort_unstable_by(f32::total_cmp);
    let bulk = psi[psi.len() * 9 / 10];
    Some((bulk - 1.0).max(0.0) / std::f32::consts::FRAC_PI_2.powf(1.5))
}

/// The factor on f for a bulk density (1 without a bulk). See [`density_scale`].
fn scale_for(bulk: Option<f32>) -> f32 {
    match bulk {
        Some(n) => (n / 1.7).powf(0.26).clamp(1.0, 2.4),
        None => 1.0,
    }
}

/// The factor on f that puts φ = 0 at the inner radius from a flat surface of particles at
/// the bulk density of `pos` (1 when calibration is off or the particles have no bulk), for a
/// field over other particles (a subset of the frame, or the frame with mirror images).
///
/// ψ divides each particle's term by its neighbours' weight, so a dense half-space sums to
/// less than one particle does at the same distance: at 8 particles per λc³ the band's
/// inner bound lies 0.33 λc from the particles instead of 0.5. The power law is fitted to
/// jittered flat layers of 8 to 64 particles per λc³ (test
/// `calibrated_band_lies_between_r_and_big_r`); the factor the layers need stops growing at
/// about 2.4 (2.41 at 125 per λc³).
pub(crate) fn density_scale(pos: &[Vec3], p: &Resolved) -> f32 {
    if p.band_calibration {
        CoarseField::new(pos, p).scale
    } else {
        1.0
    }
}

/// The band levels of `x` (φ, `+∞` out of reach), evaluated in parallel.
pub(crate) fn levels(x: &[Vec3], field: &CoarseField) -> Vec<f32> {
    x.par_iter()
        .with_max_len(crate::par::GRAIN)
        .map(|y| field.eval(y).phi)
        .collect()
}

/// Newton steps of [`hold_levels`]: the second leaves about 1e-3 of the first's error.
const LEVEL_STEPS: usize = 2;

/// A point still this far below its level (in φ) after [`hold_levels`] cannot reach it: the
/// coarse liquid has closed over its level (two bodies merged, a splash landed on a sheet).
/// Held there, both faces of the merge collapse onto the ridge of φ between them, 0.27–0.61
/// below their levels (median) on the dam break's splash frames (res 32), and face each other
/// across a gap the coarse liquid does not have.
pub(crate) const SUBMERGED: f32 = 0.25;

/// Moves each point along the band direction until its φ is back at `level` (see
/// [`CoarseField::to_level`]): an advected point keeps its depth in the band instead of
/// taking the error that the particles' rearrangement gives its offset (the coarse surface is
/// not material), which otherwise accumulates over a shot until the points sit on the band's
/// inner bound. Points without a level (out of reach in the last frame) are left as they are.
/// Returns the flags of the points that stay: false for the submerged ones (see
/// [`SUBMERGED`]).
pub(crate) fn hold_levels(x: &mut [Vec3], level: &[f32], field: &CoarseField) -> Vec<bool> {
    debug_assert_eq!(x.len(), level.len());
    x.par_iter_mut()
        .zip(level)
        .with_max_len(crate::par::GRAIN)
        .map(|(y, &l)| {
            if !l.is_finite() {
                return true;
            }
            let (held, err) = field.to_level_err(y, l);
            *y = held;
            err >= -SUBMERGED
        })
        .collect()
}

/// Densities are prepared for the particles within the cutoff plus this many λc of the points
/// (evaluations farther out compute the missing ones on demand, with the same result).
const PREPARE_MARGIN_LC: f32 = 0.25;

/// Points within this many λf of their band sample are projected with φ taken to first order
/// from it (see [`project_all`]).
pub(crate) const LIN_MOVE: f32 = 0.02;

/// Adds the terms `w = exp(−a d²)/ψ` (d² < r2) of the grid row of slots `s..e` to the lane
/// accumulators `[f, Σ dx w, Σ dy w, Σ dz w]`: the slots are taken `LANES` at a time, slot `i`
/// into lane `i mod LANES`, so the result depends only on the positions. `c`: the grid's
/// sorted coordinates; `ps.0[k − ps.1]` the inverse density of slot `k`. A chunk with no slot
/// within the cutoff (the rows run past the sphere: about 40% of the chunks) is skipped: it
/// would add exact zeros.
#[inline(always)]
fn band_row<V: Lanes>(
    y: &Vec3,
    c: [&[f32]; 3],
    (s, e): (usize, usize),
    ps: (&[f32], usize),
    a: f32,
    r2: f32,
    acc: &mut [V; 4],
) {
    let (ps, base) = ps;
    let yv = [V::splat(y.x), V::splat(y.y), V::splat(y.z)];
    let (r2, na) = (V::splat(r2), V::splat(-a));
    let mut i = s;
    while i < e {
        // The offsets are X_k − y: the sums of (y − X_k) w are taken by subtracting (the same
        // bits: negation is exact).
        let (d, d2, inside) = V::row_chunk(c, i, e, yv, r2);
        if inside.any() {
            let p = V::load_at(ps, i - base, e - base);
            let w = na.mul(d2).exp_neg().mul(p).and(inside);
            acc[0] = acc[0].add(w);
            for a in 0..3 {
                acc[a + 1] = acc[a + 1].sub(d[a].mul(w));
            }
        }
        i += LANES;
    }
}

/// The lanes added pairwise, in a fixed order.
#[inline(always)]
fn lane_total(l: &[f32; LANES]) -> f32 {
    ((l[0] + l[4]) + (l[2] + l[6])) + ((l[1] + l[5]) + (l[3] + l[7]))
}

/// What the last band evaluation of each point found, kept through a frame's maintenance
/// iterations (the coarse particles do not move during them): where it was taken, φ, `|∇φ|`
/// and the outward direction. Aligned with the points.
#[derive(Clone, Debug, Default)]
pub(crate) struct BandCache {
    pub(crate) at: Vec<Vec3>,
    pub(crate) phi: Vec<f32>,
    pub(crate) slope: Vec<f32>,
    /// The outward band directions (Algorithm 1's initial normals).
    pub(crate) grad: Vec<Vec3>,
}

impl BandCache {
    /// Number of points.
    pub(crate) fn len(&self) -> usize {
        self.at.len()
    }

    /// Room for `more` samples, exactly.
    pub(crate) fn reserve_exact(&mut self, more: usize) {
        self.at.reserve_exact(more);
        self.phi.reserve_exact(more);
        self.slope.reserve_exact(more);
        self.grad.reserve_exact(more);
    }

    /// Appends the sample `s` taken at `y`.
    pub(crate) fn push(&mut self, y: Vec3, s: &BandSample) {
        self.at.push(y);
        self.phi.push(s.phi);
        self.slope.push(s.slope);
        self.grad.push(s.grad);
    }

    /// Keeps the entries whose flag is true.
    pub(crate) fn retain(&mut self, keep: &[bool]) {
        let BandCache {
            at,
            phi,
            slope,
            grad,
        } = self;
        rayon::scope(|s| {
            s.spawn(|_| super::flags::retain_flagged(at, keep));
            s.spawn(|_| super::flags::retain_flagged(phi, keep));
            s.spawn(|_| super::flags::retain_flagged(slope, keep));
            s.spawn(|_| super::flags::retain_flagged(grad, keep));
        });
    }
}

/// How [`project_all`] reuses the points' last samples: the distances in world units.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Reuse {
    /// Points that moved at most this far from their sample, and whose φ cannot have reached
    /// a bound, keep it.
    pub(crate) max_move: f32,
    /// Points within this distance of their sample take φ to first order from it (0: off).
    pub(crate) lin_move: f32,
}

/// Whether the point now at `y`, sampled at `at` with `phi` and `slope`, is still certainly
/// inside `[lo, hi]` without a new evaluation: it moved at most `max_move` since its sample,
/// and even at twice the sampled slope (and at least the slope of a lone particle's band,
/// `1/(R − r)`) φ cannot have reached either bound.
#[inline]
#[allow(clippy::too_many_arguments)]
fn still_inside(
    at: &Vec3,
    phi: f32,
    slope: f32,
    y: &Vec3,
    lo: f32,
    hi: f32,
    min_slope: f32,
    max_move: f32,
) -> bool {
    let d = (y - at).norm();
    d <= max_move && 2.0 * slope.max(min_slope) * d < (phi - lo).min(hi - phi)
}

/// Projects every point into the band (in place) and flags those that stay outside
/// `[low, high]` (re-evaluated after projection); `cache` gets the new samples.
///
/// With `reuse` (the same field as when `cache` was filled, and `cache` aligned with `x`),
/// points that moved so little since their sample that φ certainly stayed within `[0, 1]`
/// (and `[low, high]`) are not evaluated again: projection would leave them where they are,
/// and their outward direction, taken at most `max_move` away, is kept. Within a frame the
/// points of a converged surface move by thousandths of λf per iteration, so most
/// evaluations after the frame's first are saved.
///
/// The points held at the band's edges (a fifth of them: regularization pushes them out a
/// little every iteration, the projection puts them back) would be evaluated every time;
/// with `lin_move > 0`, a point within `lin_move` of its sample takes φ to first order from
/// it (`φ + |∇φ| grad·(y − at)`) and is projected with the sample's direction. Eq 9's step is
/// first order itself: at `lin_move` = 0.02 λf the two projections differ by about 1e-4 λf,
/// where a fresh one still leaves points up to 0.006 λf outside the band (see the test).
/// A point whose first-order φ leaves `[low, high]` is evaluated as before.
pub(crate) fn project_all(
    x: &mut [Vec3],
    field: &CoarseField,
    low: f32,
    high: f32,
    cache: &mut BandCache,
    reuse: Option<Reuse>,
) -> Vec<bool> {
    let Reuse { max_move, lin_move } = reuse.unwrap_or(Reuse {
        max_move: 0.0,
        lin_move: 0.0,
    });
    let reuse = reuse.is_some() && cache.len() == x.len();
    let (lo, hi) = (low.max(0.0), high.min(1.0));
    let min_slope = 1.0 / (field.outer - field.inner);
    if !reuse {
        // Every point is evaluated: each entry is written below.
        let n = x.len();
        cache.at.resize(n, Vec3::zeros());
        cache.phi.resize(n, 0.0);
        cache.slope.resize(n, 0.0);
        cache.grad.resize(n, Vec3::zeros());
    }
    let mut keep = vec![true; x.len()];
    let BandCache {
        at,
        phi,
        slope,
        grad,
    } = cache;
    // In place, point by point: each reads and writes only its own entries.
    (x, &mut keep[..])
        .into_par_iter()
        .zip((&mut at[..], &mut phi[..], &mut slope[..], &mut grad[..]))
        .with_max_len(crate::par::GRAIN)
        .for_each(|((y, ki), (at, phi, slope, grad))| {
            if reuse && still_inside(at, *phi, *slope, y, lo, hi, min_slope, max_move) {
                return;
            }
            if reuse && lin_move > 0.0 && phi.is_finite() && slope.is_finite() {
                let off = *y - *at;
                if off.norm_squared() <= lin_move * lin_move {
                    // φ to first order from the sample (∇φ = slope · grad).
                    let lin = *phi + *slope * grad.dot(&off);
                    if (low..=high).contains(&lin) {
                        let s = BandSample {
                            phi: lin,
                            grad: *grad,
                            f: 0.0,
                            slope: *slope,
                        };
                        *y = field.project(y, &s);
                        return;
                    }
                }
            }
            let s = field.eval(y);
            // The sample is where it was taken (before the projection moves the point).
            *at = *y;
            *phi = s.phi;
            *slope = s.slope;
            *grad = s.grad;
            if !s.phi.is_finite() || s.grad == Vec3::zeros() {
                *ki = false;
                return;
            }
            let mut p = field.project(y, &s);
            if s.phi < low || s.phi > high {
                // Far outside: a few more projections before giving the point up.
                *ki = false;
                for _ in 0..3 {
                    let s2 = field.eval(&p);
                    if s2.phi >= low && s2.phi <= high {
                        *ki = true;
                        break;
                    }
                    if !s2.phi.is_finite() || s2.grad == Vec3::zeros() {
                        break;
                    }
                    p = field.project(&p, &s2);
                }
            }
            *y = p;
        });
    keep
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

    fn res() -> Resolved {
        Params::with_lambda_c(1.0).resolve().unwrap()
    }

    /// Particles on a jittered lattice of spacing 0.5 with `dims` nodes, jitter up to 9 × `jit`.
    fn lattice(dims: [i32; 3], jit: f32) -> Vec<Vec3> {
        let mut pts = Vec::new();
        for i in 0..dims[0] {
            for j in 0..dims[1] {
                for k in 0..dims[2] {
                    let off = ((i * 7 + j * 13 + k * 29) % 10) as f32 * jit;
                    pts.push(Vec3::new(i as f32, j as f32, k as f32) * 0.5 + Vec3::repeat(off));
                }
            }
        }
        pts
    }

    /// A blob of particles (8³ lattice, faces near 0 and 3.5).
    fn blob() -> Vec<Vec3> {
        lattice([8, 8, 8], 0.01)
    }

    /// `n` points in varied directions from the blob's centre, `offset(i)` beyond its faces.
    fn around_blob(n: usize, offset: impl Fn(usize) -> f32) -> Vec<Vec3> {
        (0..n)
            .map(|i| {
                let t = i as f32 * 0.7;
                let dir = Vec3::new(t.sin(), (t * 1.3).cos(), (t * 0.4).sin()).normalize();
                let to_face = 1.75 / dir.abs().max();
                Vec3::new(1.75, 1.75, 1.75) + dir * (to_face + offset(i))
            })
            .collect()
    }

    /// A flat layer of `k`³ jittered particles per λc³ (a FLIP seeding), 12×12 cells wide and 6
    /// deep with its top at z = 6, and the mean distance from the particles of the points where
    /// φ = 0 and φ = 1 above its centre (found by bisection along 64 vertical lines).
    fn layer_band_distances(k: usize, p: &Resolved) -> (f32, f32) {
        use crate::hash::{hash3, unit};
        let sub = 1.0 / k as f32;
        let mut pts = Vec::new();
        for c in 0..12 * 12 * 6 {
            let cell = Vec3::new((c % 12) as f32, ((c / 12) % 12) as f32, (c / 144) as f32);
            for s in 0..k * k * k {
                let at = Vec3::new((s % k) as f32, ((s / k) % k) as f32, (s / (k * k)) as f32);
                let j = |axis: u64| unit(hash3(c as u64, s as u64, axis)) - 0.5;
                pts.push(cell + (at + Vec3::repeat(0.5) + Vec3::new(j(0), j(1), j(2))) * sub);
            }
        }
        let field = CoarseField::new(&pts, p);
        let mut mean = [0.0f32; 2];
        for line in 0..64 {
            let (x, y) = (
                2.5 + (line % 8) as f32 * 0.37,
                2.5 + (line / 8) as f32 * 0.41,
            );
            for (level, m) in [0.0f32, 1.0].iter().zip(&mut mean) {
                let (mut lo, mut hi) = (5.6f32, 7.6f32);
                assert!(field.eval(&Vec3::new(x, y, lo)).phi < *level);
                assert!(field.eval(&Vec3::new(x, y, hi)).phi > *level);
                for _ in 0..24 {
                    let mid = 0.5 * (lo + hi);
                    if field.eval(&Vec3::new(x, y, mid)).phi < *level {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                let at = Vec3::new(x, y, lo);
                *m += pts.iter().map(|q| (q - at).norm()).fold(f32::MAX, f32::min) / 64.0;
            }
        }
        (mean[0], mean[1])
    }

    /// Calibrated, the band of a flat layer lies where a single particle's does (φ = 0 at r,
    /// φ = 1 near R) at 8, 27 and 64 particles per λc³; without calibration, eq 5's band of the
    /// common 8 per λc³ has its inner bound 0.33 λc from the particles.
    #[test]
    fn calibrated_band_lies_between_r_and_big_r() {
        let p = res();
        for k in [2, 3, 4] {
            let (at0, at1) = layer_band_distances(k, &p);
            assert!(
                (at0 - p.inner).abs() < 0.05,
                "{k}³ per λc³: φ = 0 at {at0} λc"
            );
            assert!(
                (0.88..1.05).contains(&at1),
                "{k}³ per λc³: φ = 1 at {at1} λc"
            );
        }
        let mut plain = Params::with_lambda_c(1.0);
        plain.band_calibration = false;
        let (at0, _) = layer_band_distances(2, &plain.resolve().unwrap());
        assert!(at0 < 0.4, "uncalibrated: φ = 0 at {at0} λc");
    }

    #[test]
    fn single_particle_is_exact() {
        let p = res();
        let f = CoarseField::new(&[Vec3::new(0.3, -0.2, 0.1)], &p);
        let c = Vec3::new(0.3, -0.2, 0.1);
        let dir = Vec3::new(1.0, 2.0, -0.5).normalize();
        let at_r = f.eval(&(c + dir * p.inner));
        let at_big = f.eval(&(c + dir * p.outer));
        assert!(at_r.phi.abs() < 1e-5, "φ(r) = {}", at_r.phi);
        assert!((at_big.phi - 1.0).abs() < 1e-5, "φ(R) = {}", at_big.phi);
        assert!((at_big.grad - dir).norm() < 1e-5);
        // Linear in between.
        let mid = f.eval(&(c + dir * 0.75));
        assert!((mid.phi - 0.5).abs() < 1e-5);
    }

    /// ψ and f as eq 5 defines them, summed in f64 without the grid: ψ over every particle
    /// (the field truncates at 2λc, where D = e⁻⁸), f over the particles within 2R (the
    /// band's own cutoff, as the spec says).
    #[test]
    fn densities_and_metaball_sum_follow_equation_5() {
        let p = res();
        let pts = lattice([6, 5, 7], 0.013);
        let field = CoarseField::new(&pts, &p);
        let lc = f64::from(p.lambda_c);
        let d = |a: &Vec3, b: &Vec3| f64::from((a - b).norm_squared());
        let psi: Vec<f64> = pts
            .iter()
            .map(|xk| {
                pts.iter()
                    .map(|xj| (-2.0 * d(xk, xj) / (lc * lc)).exp())
                    .sum()
            })
            .collect();
        for (k, (x, want)) in pts.iter().zip(&psi).enumerate() {
            // Dense interior particles have ψ well above 1; the isolated sum would be 1.
            assert!(*want > 1.5, "ψ_{k} = {want}");
            let got = 1.0 / f64::from(field.inverse_density(field.slot_of[k] as usize));
            assert!(
                (got - want).abs() < 2e-3 * want,
                "ψ at {x:?}: {got} against {want}"
            );
        }
        let a = f64::from(p.falloff);
        // Eq 5 exactly: the field without the density calibration.
        let field = CoarseField::with_scale(&pts, &p, 1.0);
        let probes = around_blob(300, |i| -0.6 + (i % 11) as f32 * 0.12);
        let mut checked = 0;
        for y in &probes {
            let cut2 = f64::from(p.band_cutoff).powi(2);
            let want: f64 = pts
                .iter()
                .zip(&psi)
                .filter(|(xk, _)| d(y, xk) < cut2)
                .map(|(xk, ps)| (-a * d(y, xk)).exp() / ps)
                .sum();
            let got = f64::from(field.eval(y).f);
            assert!(
                (got - want).abs() < 2e-3 * want + 1e-6,
                "f at {y:?}: {got} against {want}"
            );
            checked += usize::from(want > 0.05);
        }
        assert!(checked > 100, "only {checked} probes inside the band");
    }

    #[test]
    fn fast_on_demand_and_portable_sums_agree_bit_for_bit() {
        let p = res();
        let pts = lattice([10, 6, 10], 0.03);
        let ys: Vec<Vec3> = (0..300)
            .map(|i| {
                let t = i as f32 * 0.37;
                Vec3::new(
                    2.4 + 2.0 * t.sin(),
                    2.9 + 0.4 * (t * 1.7).cos(),
                    2.4 + 2.0 * t.cos(),
                )
            })
            .collect();
        let mut prepared = CoarseField::new(&pts, &p);
        prepared.prepare(&ys);
        let on_demand = CoarseField::new(&pts, &p);
        let bits = |s: BandSample| [s.phi.to_bits(), s.f.to_bits(), s.grad.x.to_bits()];
        let mut fast = 0;
        for y in &ys {
            let a = prepared.eval(y);
            assert_eq!(bits(a), bits(on_demand.eval(y)), "at {y:?}");
            assert!(a.f > 0.0);
            fast += !band_sums(&prepared, y, true)[0].is_nan() as usize;
            // The instruction set chosen at run time gives what the portable code gives.
            let portable = band_lanes::<crate::lanes::Portable>(&prepared, y, true);
            assert_eq!(
                band_sums(&prepared, y, true).map(f32::to_bits),
                portable.map(f32::to_bits)
            );
            for slot in (0..prepared.len()).step_by(7) {
                assert_eq!(
                    inverse_psi(&prepared, slot).to_bits(),
                    psi_lanes::<crate::lanes::Portable>(&prepared, slot).to_bits()
                );
            }
        }
        assert_eq!(fast, ys.len(), "prepared points must take the fast path");
    }

    #[test]
    fn two_particles_mu_apart_merge_at_midpoint() {
        let p = res();
        let mu = 1.5 * p.outer;
        let f = CoarseField::new(&[Vec3::zeros(), Vec3::new(mu, 0.0, 0.0)], &p);
        let mid = f.eval(&Vec3::new(mu * 0.5, 0.0, 0.0));
        // eq 8: the two inner unions touch exactly at the midpoint.
        assert!(mid.phi.abs() < 1e-5, "φ(mid) = {}", mid.phi);
        // A bit further apart they no longer merge.
        let f2 = CoarseField::new(&[Vec3::zeros(), Vec3::new(mu * 1.1, 0.0, 0.0)], &p);
        assert!(f2.eval(&Vec3::new(mu * 0.55, 0.0, 0.0)).phi > 0.02);
    }

    /// Points at every depth of the blob's band and a little beyond it, projected, then
    /// sampled where they landed: the field, the points and their samples.
    fn settled_points() -> (Resolved, CoarseField, Vec<Vec3>, BandCache) {
        let p = res();
        let mut field = CoarseField::new(&blob(), &p);
        let mut ys = around_blob(2000, |i| 0.25 + (i % 13) as f32 * 0.07);
        field.prepare(&ys);
        let mut cache = BandCache::default();
        project_all(&mut ys, &field, -10.0, 10.0, &mut cache, None);
        project_all(&mut ys, &field, -10.0, 10.0, &mut cache, None);
        (p, field, ys, cache)
    }

    /// A unit direction varying from point to point (as regularization moves them).
    fn direction(i: usize) -> Vec3 {
        let t = i as f32 * 1.9;
        Vec3::new(t.cos(), (t * 0.7).sin(), (t * 2.3).cos()).normalize()
    }

    /// `moved` projected twice into [-0.2, 1.2]: reusing the samples `cache` with `reuse`, and
    /// evaluated afresh; both must keep the same points. Returns the reused projection and its
    /// samples, then the fresh ones.
    fn project_reused_and_fresh(
        field: &CoarseField,
        moved: &[Vec3],
        cache: &BandCache,
        reuse: Reuse,
    ) -> (Vec<Vec3>, BandCache, Vec<Vec3>, BandCache) {
        let (mut reused, mut fresh) = (moved.to_vec(), moved.to_vec());
        let mut c1 = cache.clone();
        let k1 = project_all(&mut reused, field, -0.2, 1.2, &mut c1, Some(reuse));
        let mut c2 = BandCache::default();
        let k2 = project_all(&mut fresh, field, -0.2, 1.2, &mut c2, None);
        assert_eq!(k1, k2);
        (reused, c1, fresh, c2)
    }

    #[test]
    fn reused_samples_leave_every_point_where_a_fresh_evaluation_would() {
        let (p, field, ys, cache) = settled_points();
        // Moved by 0 to 0.4 λf in varied directions, as regularization would.
        let moved: Vec<Vec3> = ys
            .iter()
            .enumerate()
            .map(|(i, y)| {
                y + direction(i) * (p.lambda_f * 0.4 * ((i * 37 % 101) as f32 / 100.0).powi(2))
            })
            .collect();
        let max_move = 0.25 * p.lambda_f;
        let reuse = Reuse {
            max_move,
            lin_move: 0.0,
        };
        let (reused, c1, fresh, c2) = project_reused_and_fresh(&field, &moved, &cache, reuse);
        let bits = |v: &[Vec3]| v.iter().map(|y| y.map(f32::to_bits)).collect::<Vec<_>>();
        assert_eq!(
            bits(&reused),
            bits(&fresh),
            "a reused point would have been projected"
        );
        // Most points were not evaluated again (their samples are the old ones), some were;
        // the kept directions are those of nearby samples.
        let kept = (0..ys.len()).filter(|&i| c1.at[i] == ys[i]).count();
        assert!(
            kept * 2 > ys.len() && kept < ys.len(),
            "{kept} of {} reused",
            ys.len()
        );
        for i in 0..ys.len() {
            assert!(c1.grad[i].dot(&c2.grad[i]) > 0.99, "direction at {i}");
        }
    }

    #[test]
    fn linearized_samples_project_where_a_fresh_evaluation_would() {
        let (p, field, ys, cache) = settled_points();
        let lin_move = LIN_MOVE * p.lambda_f;
        // Moved by up to the linearization distance, half of them straight out of the band
        // (across φ = 0 or 1, as regularization pushes points at its edges).
        let moved: Vec<Vec3> = ys
            .iter()
            .enumerate()
            .map(|(i, y)| {
                let dir = if i % 2 == 0 {
                    direction(i)
                } else {
                    let sgn = if cache.phi[i] < 0.5 { -1.0 } else { 1.0 };
                    cache.grad[i] * sgn
                };
                y + dir * (lin_move * 0.999 * ((i * 37 % 101) as f32 / 100.0))
            })
            .collect();
        let max_move = 0.25 * p.lambda_f;
        let reuse = Reuse { max_move, lin_move };
        let (lin, c1, fresh, _) = project_reused_and_fresh(&field, &moved, &cache, reuse);
        let mut worst = 0.0f32;
        let mut projected = 0;
        for i in 0..ys.len() {
            worst = worst.max((lin[i] - fresh[i]).norm());
            if fresh[i] != moved[i] {
                projected += 1;
            }
        }
        // How far each result lies outside the band, in λf (|φ beyond [0, 1]| / |∇φ|).
        let outside = |v: &[Vec3]| {
            v.iter()
                .map(|y| {
                    let s = field.eval(y);
                    let o = (-s.phi).max(s.phi - 1.0).max(0.0);
                    o / (s.slope * p.lambda_f)
                })
                .fold(0.0f32, f32::max)
        };
        eprintln!(
            "worst {} λf, {projected} projected; outside: lin {} fresh {} λf",
            worst / p.lambda_f,
            outside(&lin),
            outside(&fresh)
        );
        assert!(projected > 150, "{projected} points projected");
        // Eq 9's step is first order itself: a fresh projection leaves points up to 0.006 λf
        // outside the band here; the linearized one lands within a small part of that.
        assert!(worst < 5e-4 * p.lambda_f, "{} λf off", worst / p.lambda_f);
        assert!(outside(&lin) <= outside(&fresh) * 1.01 + 1e-6);
        // Nearly all were not evaluated again (the rest had moved farther from their samples,
        // which were taken before the last projection).
        let kept = (0..ys.len()).filter(|&i| c1.at[i] == cache.at[i]).count();
        assert!(kept * 10 > ys.len() * 9, "{kept} of {} reused", ys.len());
    }

    #[test]
    fn projection_lands_in_band() {
        let p = res();
        let mut field = CoarseField::new(&blob(), &p);
        // Start between 0.3 inside and 0.9 outside the blob's surface.
        let mut ys = around_blob(500, |i| -0.3 + (i % 5) as f32 * 0.3);
        field.prepare(&ys);
        let n0 = ys.len();
        for _ in 0..3 {
            let mut cache = BandCache::default();
            let keep = project_all(&mut ys, &field, -0.2, 1.2, &mut cache, None);
            ys = ys
                .into_iter()
                .zip(keep)
                .filter(|(_, k)| *k)
                .map(|(y, _)| y)
                .collect();
        }
        // Deep interior starts may be dropped; most points must survive.
        assert!(ys.len() * 100 >= n0 * 95, "{} of {n0} kept", ys.len());
        let phis: Vec<f32> = ys.iter().map(|y| field.eval(y).phi).collect();
        let bad = phis
            .iter()
            .filter(|&&f| !(-0.02..=1.02).contains(&f))
            .count();
        assert!(
            bad == 0,
            "{bad} points outside the band, e.g. {:?}",
            phis.iter().find(|&&f| !(-0.02..=1.02).contains(&f))
        );
    }

    #[test]
    fn held_points_return_to_their_levels_after_the_particles_rearrange() {
        let p = res();
        let before = CoarseField::new(&blob(), &p);
        // Points inside the band (its inner bound is about 0.3 beyond the faces).
        let (mut ys, levels): (Vec<Vec3>, Vec<f32>) =
            around_blob(600, |i| 0.3 + (i % 6) as f32 * 0.1)
                .into_iter()
                .map(|y| (y, before.eval(&y).phi))
                .filter(|(_, l)| (0.05..=0.95).contains(l))
                .unzip();
        assert!(ys.len() >= 300, "only {} points in the band", ys.len());
        // The same blob with its particles rearranged (another jitter pattern) and moved by
        // 0.3: the points, moved rigidly with it, are off their levels until held.
        let moved: Vec<Vec3> = lattice([8, 8, 8], 0.03)
            .into_iter()
            .map(|x| x + Vec3::new(0.3, 0.0, 0.0))
            .collect();
        let mut after = CoarseField::new(&moved, &p);
        for y in &mut ys {
            *y += Vec3::new(0.3, 0.0, 0.0);
        }
        after.prepare(&ys);
        let off = |ys: &[Vec3]| {
            ys.iter()
                .zip(&levels)
                .map(|(y, l)| (after.eval(y).phi - l).abs())
                .fold(0.0f32, f32::max)
        };
        let drift = off(&ys);
        assert!(drift > 0.02, "the rearrangement moved no level ({drift})");
        let kept = hold_levels(&mut ys, &levels, &after);
        assert!(
            kept.iter().all(|&k| k),
            "a rearranged blob submerged a point"
        );
        let held = off(&ys);
        assert!(
            held < 1e-3,
            "levels off by up to {held} after holding (from {drift})"
        );
        // A level outside the band is held at its bound.
        let y = after.to_level(&ys[0], 1.7);
        assert!((after.eval(&y).phi - 1.0).abs() < 1e-3);
    }

    /// A second blob arriving against the first covers the level its facing points held:
    /// those are flagged submerged, the points on the other faces stay and reach their levels.
    #[test]
    fn points_whose_level_the_coarse_liquid_covers_are_submerged() {
        let p = res();
        let one = CoarseField::new(&blob(), &p);
        // Points at level 0.9 off the blob's faces x = 3.5 (where the second blob arrives)
        // and x = 0 (free).
        let mut ys = Vec::new();
        for (x0, dir) in [(3.5f32, 1.0f32), (0.0, -1.0)] {
            for j in 0..4 {
                for k in 0..4 {
                    let y = Vec3::new(x0 + dir * 0.5, 1.0 + 0.5 * j as f32, 1.0 + 0.5 * k as f32);
                    ys.push(one.to_level(&y, 0.9));
                }
            }
        }
        let levels: Vec<f32> = ys.iter().map(|y| one.eval(y).phi).collect();
        assert!(levels.iter().all(|l| (l - 0.9).abs() < 1e-3), "{levels:?}");
        // The second blob one lattice spacing beyond the first: the two are one liquid.
        let mut both = blob();
        both.extend(blob().into_iter().map(|x| x + Vec3::new(4.0, 0.0, 0.0)));
        let mut merged = CoarseField::new(&both, &p);
        merged.prepare(&ys);
        let keep = hold_levels(&mut ys, &levels, &merged);
        let (covered, free) = keep.split_at(16);
        assert!(
            covered.iter().all(|k| !k),
            "kept between the blobs: {covered:?}"
        );
        assert!(free.iter().all(|&k| k), "deleted on a free face: {free:?}");
        for (y, l) in ys[16..].iter().zip(&levels[16..]) {
            assert!((merged.eval(y).phi - l).abs() < 1e-3);
        }
    }
}
