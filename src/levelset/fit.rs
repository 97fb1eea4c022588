//! Per-brick evaluation of the point set surface's signed distance (see the module docs).

use super::{LevelSetSettings, BRICK};
use crate::grid::Grid;
use crate::kernel::exp_neg;
use crate::Vec3;

/// Neighbours count up to this many σ beyond the nearest point (weight ≥ e^−6.25 ≈ 0.002).
const KERNEL_CUTOFF: f32 = 2.5;
const SQRT_3: f32 = 1.732_050_8;
const VOXELS: usize = (BRICK * BRICK * BRICK) as usize;
/// Edge in voxels of the blocks sharing one fit (at the block centre): the algebraic sphere
/// is exact on planes and spheres and second-order elsewhere, so a fit serves its neighbours
/// (measured with 4³ blocks: twice the error on a wave crest, and on two droplets one voxel
/// apart).
const FIT: i32 = 2;
/// The same where only coarse samples are near: the coarse surface is smooth at the scale λc.
const FIT_COARSE: i32 = 4;
/// Fits whose gradient misses the normals by more than this (mean squared; 0.25 ≈ a 30°
/// RMS angle) are not trusted.
const MAX_RESIDUAL: f32 = 0.25;

/// The radii of one build.
#[derive(Clone, Debug)]
pub(crate) struct Geometry {
    /// A voxel is evaluated when a point lies within this distance of it, per kind of point
    /// (surface points, coarse samples): a voxel `bg` off the surface above a gap of
    /// half-width `g` between points is that far from the nearest.
    pub r_eval: [f32; 2],
    /// The larger of the two.
    pub r_eval_max: f32,
    /// Points are gathered within this distance of a voxel: `r_eval` plus the kernel.
    pub r_gather: f32,
    /// `(KERNEL_CUTOFF σ)²`.
    pub cut2: f32,
    /// `1/σ²`.
    pub inv_s2: f32,
    /// A fit of the other side counts only if its foot point is this close (squared) to one
    /// of that side's points.
    pub cover2: f32,
    /// Bound on the sphere coefficient: sharper fits (radius below half a voxel) fall back to
    /// the plane.
    pub u4_max: f32,
}

impl Geometry {
    pub fn new(s: &LevelSetSettings, guard: f32) -> Geometry {
        let bg = s.background();
        // Gaps between points: 1.5 spacings, or half the guard gap left between the surface
        // points and the coarse samples at a hole's edge.
        let reach = |sp: f32| {
            let g = (1.5 * sp).max(if guard > 0.0 { 0.5 * (guard + sp) } else { 0.0 });
            (bg * bg + g * g).sqrt()
        };
        let r_eval = [reach(s.point_spacing), reach(s.coarse_spacing)];
        let r_eval_max = if guard > 0.0 {
            r_eval[0].max(r_eval[1])
        } else {
            r_eval[0]
        };
        let cut = KERNEL_CUTOFF * s.kernel_radius;
        Geometry {
            r_eval,
            r_eval_max,
            r_gather: (r_eval_max * r_eval_max + cut * cut).sqrt(),
            cut2: cut * cut,
            inv_s2: 1.0 / (s.kernel_radius * s.kernel_radius),
            u4_max: 1.0 / s.voxel_size,
            cover2: (0.75 * s.point_spacing) * (0.75 * s.point_spacing),
        }
    }
}

/// Everything a brick evaluation reads.
pub(crate) struct Context<'a> {
    pub pos: &'a [Vec3],
    pub nrm: &'a [Vec3],
    /// Points from this index on are coarse samples.
    pub coarse_from: usize,
    pub grid: &'a Grid,
    pub geo: &'a Geometry,
    pub h: f32,
    pub bg: f32,
}

/// The active voxels of one brick.
#[derive(Clone, Debug)]
pub(crate) struct Brick {
    /// Brick coordinates (voxel = key · BRICK + local).
    pub key: [i32; 3],
    /// Bit `lj·8 + lk` of `mask[li]`: local voxel `(li, lj, lk)` is active.
    pub mask: [u64; 8],
    /// Index in `vals` of the first active voxel with local `li`.
    pub row_start: [u32; 8],
    /// Values of the active voxels in local `(li, lj, lk)` order.
    pub vals: Vec<f32>,
}

/// Lanes of the per-voxel loops: lists are padded to whole lanes, so the loops run over
/// fixed-size chunks without bounds checks and vectorize.
const LANES: usize = 8;
/// Coordinate of the padding entries: infinitely far for every purpose, yet finite squares.
const FAR: f32 = 1.0e15;

/// Points near a region, in region-local coordinates (structure of arrays).
#[derive(Default)]
pub(crate) struct Local {
    px: Vec<f32>,
    py: Vec<f32>,
    pz: Vec<f32>,
    nx: Vec<f32>,
    ny: Vec<f32>,
    nz: Vec<f32>,
    /// Squared evaluation reach of each point.
    reach2: Vec<f32>,
    /// Whether each point is a coarse sample.
    coarse: Vec<bool>,
    /// Both kinds of points (different reaches) are in the list.
    mixed: bool,
    /// Some surface point (not only coarse samples) is in the list.
    any_real: bool,
}

impl Local {
    fn clear(&mut self) {
        self.reach2.clear();
        self.coarse.clear();
        self.mixed = false;
        self.any_real = false;
        self.px.clear();
        self.py.clear();
        self.pz.clear();
        self.nx.clear();
        self.ny.clear();
        self.nz.clear();
    }

    fn push(&mut self, p: [f32; 3], n: [f32; 3], reach2: f32, coarse: bool) {
        if self.reach2.first().is_some_and(|&r| r != reach2) {
            self.mixed = true;
        }
        self.any_real |= !coarse;
        self.coarse.push(coarse);
        self.reach2.push(reach2);
        self.px.push(p[0]);
        self.py.push(p[1]);
        self.pz.push(p[2]);
        self.nx.push(n[0]);
        self.ny.push(n[1]);
        self.nz.push(n[2]);
    }

    fn len(&self) -> usize {
        self.px.len()
    }

    /// Pads to a whole number of lanes with far-away points without normal.
    fn pad(&mut self) {
        let (mixed, real) = (self.mixed, self.any_real);
        let r = self.reach2.first().copied().unwrap_or(0.0);
        while self.len() % LANES != 0 {
            self.push([FAR; 3], [0.0; 3], r, true);
        }
        self.mixed = mixed;
        self.any_real = real;
    }
}

/// Per-block buffers (one entry per point of the sub-brick list, padded).
#[derive(Default)]
pub(crate) struct Buffers {
    /// The points that can be nearest to a voxel of the block, or reach it.
    near: Local,
    d2: Vec<f32>,
    /// Weight on the nearest point's side (normals agreeing with its normal).
    wa: Vec<f32>,
    /// Weight on the other side.
    wb: Vec<f32>,
}

/// Per-thread scratch.
#[derive(Default)]
pub(crate) struct Scratch {
    idx: Vec<u32>,
    brick: Local,
    sub: Local,
    buf: Buffers,
}

#[inline(always)]
fn lane(v: &[f32], c: usize) -> &[f32; LANES] {
    v[c * LANES..c * LANES + LANES].try_into().unwrap()
}

#[inline(always)]
fn lane_mut(v: &mut [f32], c: usize) -> &mut [f32; LANES] {
    (&mut v[c * LANES..c * LANES + LANES]).try_into().unwrap()
}

#[inline(always)]
fn min_of(v: &[f32; LANES]) -> f32 {
    v.iter()
        .fold(f32::INFINITY, |a, &b| if b < a { b } else { a })
}

impl Context<'_> {
    /// Evaluates every voxel of brick `key`; `None` when none is active.
    pub fn eval_brick(&self, key: [i32; 3], s: &mut Scratch) -> Option<Brick> {
        let h = self.h;
        let geo = self.geo;
        let origin = Vec3::new(
            (key[0] * BRICK) as f32 * h,
            (key[1] * BRICK) as f32 * h,
            (key[2] * BRICK) as f32 * h,
        );
        let span = (BRICK - 1) as f32 * 0.5 * h;
        let centre = origin + Vec3::repeat(span);
        s.idx.clear();
        let idx = &mut s.idx;
        self.grid
            .for_each_within(&centre, span * SQRT_3 + geo.r_gather, |j, _| idx.push(j));
        if s.idx.is_empty() {
            return None;
        }
        s.brick.clear();
        let reach2 = self.geo.r_eval.map(|r| r * r);
        for &j in &s.idx {
            let p = self.pos[j as usize] - origin;
            let n = self.nrm[j as usize];
            let coarse = j as usize >= self.coarse_from;
            s.brick.push(
                [p.x, p.y, p.z],
                [n.x, n.y, n.z],
                reach2[coarse as usize],
                coarse,
            );
        }
        let mut vals = [f32::NAN; VOXELS];
        let half = BRICK / 2;
        let sub_span = (half - 1) as f32 * 0.5 * h;
        let reach = sub_span * SQRT_3 + geo.r_gather;
        for sb in 0..8 {
            let o = [(sb >> 2 & 1) * half, (sb >> 1 & 1) * half, (sb & 1) * half];
            let c = [
                o[0] as f32 * h + sub_span,
                o[1] as f32 * h + sub_span,
                o[2] as f32 * h + sub_span,
            ];
            s.sub.clear();
            let b = &s.brick;
            let mut nearest = f32::INFINITY;
            for i in 0..b.len() {
                let (dx, dy, dz) = (b.px[i] - c[0], b.py[i] - c[1], b.pz[i] - c[2]);
                let d = dx * dx + dy * dy + dz * dz;
                nearest = nearest.min(d);
                if d < reach * reach {
                    s.sub.push(
                        [b.px[i], b.py[i], b.pz[i]],
                        [b.nx[i], b.ny[i], b.nz[i]],
                        b.reach2[i],
                        b.coarse[i],
                    );
                }
            }
            // No voxel of the sub-brick is within r_eval of a point.
            if s.sub.len() == 0 || nearest.sqrt() >= sub_span * SQRT_3 + geo.r_eval_max {
                continue;
            }
            s.sub.pad();
            let n = s.sub.len();
            s.buf.d2.resize(n, 0.0);
            s.buf.wa.resize(n, 0.0);
            s.buf.wb.resize(n, 0.0);
            // Blocks of fit³ voxels: one fit at the block centre serves the block's voxels;
            // larger blocks where only the (smooth) coarse surface is near.
            let fit = if s.sub.any_real { FIT } else { FIT_COARSE };
            let per = half / fit;
            for bl in 0..per * per * per {
                let b = [
                    o[0] + bl / (per * per) * fit,
                    o[1] + bl / per % per * fit,
                    o[2] + bl % per * fit,
                ];
                let mid = (fit - 1) as f32 * 0.5;
                let c = [
                    (b[0] as f32 + mid) * h,
                    (b[1] as f32 + mid) * h,
                    (b[2] as f32 + mid) * h,
                ];
                let Some(block) = self.block_fit(&s.sub, &mut s.buf, c, fit) else {
                    continue;
                };
                for v in 0..fit * fit * fit {
                    let (li, lj, lk) =
                        (b[0] + v / (fit * fit), b[1] + v / fit % fit, b[2] + v % fit);
                    let x = [li as f32 * h, lj as f32 * h, lk as f32 * h];
                    if let Some(val) = self.voxel::<false>(&s.sub, &s.buf, &block, c, x) {
                        vals[((li * BRICK + lj) * BRICK + lk) as usize] = val;
                    }
                }
            }
        }
        let mut mask = [0u64; 8];
        let mut row_start = [0u32; 8];
        let mut out = Vec::new();
        for li in 0..BRICK as usize {
            row_start[li] = out.len() as u32;
            for r in 0..64 {
                let v = vals[li * 64 + r];
                if !v.is_nan() {
                    mask[li] |= 1u64 << r;
                    out.push(v);
                }
            }
        }
        if out.is_empty() {
            return None;
        }
        Some(Brick {
            key,
            mask,
            row_start,
            vals: out,
        })
    }

    /// Verbose evaluation of one voxel (tests): its own block's fit, printed.
    #[cfg(test)]
    pub fn debug_voxel(&self, ijk: [i32; 3]) -> Option<f32> {
        let h = self.h;
        let x = Vec3::new(ijk[0] as f32, ijk[1] as f32, ijk[2] as f32) * h;
        let real = self.grid.scan(&x, self.geo.r_gather + 4.0 * h, |j, _| {
            (j as usize) < self.coarse_from
        });
        let edge = if real { FIT } else { FIT_COARSE };
        let base = ijk.map(|v| v.div_euclid(edge) * edge);
        let mid = (edge - 1) as f32 * 0.5;
        let c = Vec3::new(
            (base[0] as f32 + mid) * h,
            (base[1] as f32 + mid) * h,
            (base[2] as f32 + mid) * h,
        );
        let mut l = Local::default();
        self.grid
            .for_each_within(&c, self.geo.r_gather + 3.0 * h, |j, _| {
                let p = self.pos[j as usize] - c;
                let n = self.nrm[j as usize];
                let coarse = j as usize >= self.coarse_from;
                let r = self.geo.r_eval[coarse as usize];
                l.push([p.x, p.y, p.z], [n.x, n.y, n.z], r * r, coarse);
            });
        l.pad();
        let mut buf = Buffers::default();
        buf.d2.resize(l.len(), 0.0);
        buf.wa.resize(l.len(), 0.0);
        buf.wb.resize(l.len(), 0.0);
        let fit = self.block_fit(&l, &mut buf, [0.0; 3], edge)?;
        let o = x - c;
        self.voxel::<true>(&l, &buf, &fit, [0.0; 3], [o.x, o.y, o.z])
    }

    /// The fits at a block centre `c` (local coordinates) from the points of `l` (padded to
    /// whole lanes); leaves the side weights in `buf`. `None` when no voxel of the block can
    /// be in the band.
    fn block_fit(&self, l: &Local, buf: &mut Buffers, c: [f32; 3], edge: i32) -> Option<BlockFit> {
        let half_diagonal = (edge - 1) as f32 * 0.5 * SQRT_3 * self.h;
        let geo = self.geo;
        let chunks = l.len() / LANES;
        let n = chunks * LANES;
        let (px, py, pz) = (&l.px[..n], &l.py[..n], &l.pz[..n]);
        let (nx, ny, nz) = (&l.nx[..n], &l.ny[..n], &l.nz[..n]);
        let (d2, wa, wb) = (&mut buf.d2[..n], &mut buf.wa[..n], &mut buf.wb[..n]);
        // Squared distances from the centre and their minimum.
        let mut lanes = [f32::INFINITY; LANES];
        for ch in 0..chunks {
            let (ax, ay, az) = (lane(px, ch), lane(py, ch), lane(pz, ch));
            let out = lane_mut(d2, ch);
            for k in 0..LANES {
                let (dx, dy, dz) = (ax[k] - c[0], ay[k] - c[1], az[k] - c[2]);
                let d = dx * dx + dy * dy + dz * dz;
                out[k] = d;
                lanes[k] = if d < lanes[k] { d } else { lanes[k] };
            }
        }
        let dmin = min_of(&lanes);
        // The voxels are within half a block diagonal (√3/2 voxel) of the centre.
        let reach = geo.r_eval_max + half_diagonal;
        if dmin >= reach * reach {
            return None;
        }
        // First index at the minimum: a deterministic tie-break.
        let imin = d2.iter().position(|&d| d == dmin).unwrap_or(0);
        let r = [nx[imin], ny[imin], nz[imin]];
        // A voxel of the block (within the half-diagonal of the centre) has its nearest point
        // within √dmin plus twice that of the centre; a point reaching it from farther has a
        // larger reach, by at most the difference of the reaches.
        let bound = dmin.sqrt()
            + 2.0 * half_diagonal
            + if l.mixed {
                geo.r_eval_max - geo.r_eval[0].min(geo.r_eval[1])
            } else {
                0.0
            };
        let near = &mut buf.near;
        near.clear();
        for i in 0..n {
            if d2[i] <= bound * bound {
                near.push(
                    [px[i], py[i], pz[i]],
                    [nx[i], ny[i], nz[i]],
                    l.reach2[i],
                    l.coarse[i],
                );
            }
        }
        near.pad();
        let lim = dmin + geo.cut2;
        // Gaussian weights relative to the nearest point, truncated at the kernel cutoff
        // beyond it, split by side: the nearest point's side (normals agreeing with its
        // normal) and the other one.
        let mut any_b = [0.0f32; LANES];
        for ch in 0..chunks {
            let (dd, ax, ay, az) = (lane(d2, ch), lane(nx, ch), lane(ny, ch), lane(nz, ch));
            let (oa, ob) = (lane_mut(wa, ch), lane_mut(wb, ch));
            for k in 0..LANES {
                let w = exp_neg(-(dd[k] - dmin) * geo.inv_s2);
                let w = if dd[k] < lim { w } else { 0.0 };
                let other = ax[k] * r[0] + ay[k] * r[1] + az[k] * r[2] <= 0.0;
                oa[k] = if other { 0.0 } else { w };
                ob[k] = if other { w } else { 0.0 };
                any_b[k] += ob[k];
            }
        }
        let sums = |w: &[f32]| {
            // Rows: w, wq (3), wn (3), w q·n, w |q|².
            let mut s = [[0.0f32; LANES]; 9];
            for ch in 0..chunks {
                let (ww, dd) = (lane(w, ch), lane(d2, ch));
                let (ax, ay, az) = (lane(px, ch), lane(py, ch), lane(pz, ch));
                let (bx, by, bz) = (lane(nx, ch), lane(ny, ch), lane(nz, ch));
                for k in 0..LANES {
                    let wi = ww[k];
                    let (qx, qy, qz) = (ax[k] - c[0], ay[k] - c[1], az[k] - c[2]);
                    s[0][k] += wi;
                    s[1][k] += wi * qx;
                    s[2][k] += wi * qy;
                    s[3][k] += wi * qz;
                    s[4][k] += wi * bx[k];
                    s[5][k] += wi * by[k];
                    s[6][k] += wi * bz[k];
                    s[7][k] += wi * (qx * bx[k] + qy * by[k] + qz * bz[k]);
                    s[8][k] += wi * dd[k];
                }
            }
            let t = |row: usize| s[row].iter().sum::<f32>();
            Acc {
                w: t(0),
                q: [t(1), t(2), t(3)],
                m: [t(4), t(5), t(6)],
                qn: t(7),
                qq: t(8),
            }
        };
        let a = sums(wa);
        let sa = a.solve(geo);
        let b = any_b
            .iter()
            .any(|&v| v > 0.0)
            .then(|| sums(wb))
            .and_then(|b| {
                let f = b.solve(geo)?;
                // Back to back (the other side behind the nearest side, a sheet thinner than
                // the kernel) or face to face (two droplets, a gap).
                let ahead = (0..3)
                    .map(|k| (b.q[k] / b.w - a.q[k] / a.w) * r[k])
                    .sum::<f32>();
                (f.residual < MAX_RESIDUAL).then_some((f, ahead >= 0.0))
            });
        // Implicit moving least squares with a kernel of half the radius (weights w⁴), over
        // all neighbours: Σ w⁴ (c − p)·n, Σ w⁴ n, Σ w⁴ (linear in the voxel position).
        let (mut num, mut nsum, mut den) = ([0.0f32; LANES], [[0.0f32; LANES]; 3], [0.0f32; LANES]);
        for ch in 0..chunks {
            let (w1, w2) = (lane(wa, ch), lane(wb, ch));
            let (ax, ay, az) = (lane(px, ch), lane(py, ch), lane(pz, ch));
            let (bx, by, bz) = (lane(nx, ch), lane(ny, ch), lane(nz, ch));
            for k in 0..LANES {
                let w = w1[k] + w2[k];
                let w4 = (w * w) * (w * w);
                let (qx, qy, qz) = (ax[k] - c[0], ay[k] - c[1], az[k] - c[2]);
                num[k] -= w4 * (qx * bx[k] + qy * by[k] + qz * bz[k]);
                nsum[0][k] += w4 * bx[k];
                nsum[1][k] += w4 * by[k];
                nsum[2][k] += w4 * bz[k];
                den[k] += w4;
            }
        }
        let den = den.iter().sum::<f32>();
        let sharp = (
            num.iter().sum::<f32>() / den,
            Vec3::new(
                nsum[0].iter().sum::<f32>(),
                nsum[1].iter().sum::<f32>(),
                nsum[2].iter().sum::<f32>(),
            ) / den,
        );
        Some(BlockFit {
            a: sa.filter(|f| f.residual < MAX_RESIDUAL),
            b,
            sharp,
        })
    }

    /// The signed distance at voxel `x` (local coordinates) from its block's fit at `c`,
    /// `None` when the voxel is not in the band.
    #[inline]
    // Index loops over the structure-of-arrays scratch (several arrays per index).
    #[allow(clippy::needless_range_loop)]
    fn voxel<const V: bool>(
        &self,
        l: &Local,
        buf: &Buffers,
        fit: &BlockFit,
        c: [f32; 3],
        x: [f32; 3],
    ) -> Option<f32> {
        let geo = self.geo;
        let chunks = l.len() / LANES;
        let n = chunks * LANES;
        let (px, py, pz) = (&l.px[..n], &l.py[..n], &l.pz[..n]);
        let wb = &buf.wb[..n];
        let near = &buf.near;
        let chunks1 = near.len() / LANES;
        let n1 = chunks1 * LANES;
        let (qx, qy, qz) = (&near.px[..n1], &near.py[..n1], &near.pz[..n1]);
        let reach2 = &near.reach2[..n1];
        // Nearest point of this voxel; with both kinds of points in the list, whether one
        // reaches the voxel.
        let mut all = [f32::INFINITY; LANES];
        if near.mixed {
            let mut inside = [f32::INFINITY; LANES];
            for ch in 0..chunks1 {
                let (ax, ay, az, rr) = (lane(qx, ch), lane(qy, ch), lane(qz, ch), lane(reach2, ch));
                for k in 0..LANES {
                    let (dx, dy, dz) = (ax[k] - x[0], ay[k] - x[1], az[k] - x[2]);
                    let d = dx * dx + dy * dy + dz * dz;
                    all[k] = if d < all[k] { d } else { all[k] };
                    let e = d - rr[k];
                    inside[k] = if e < inside[k] { e } else { inside[k] };
                }
            }
            if min_of(&inside) >= 0.0 {
                return None;
            }
        } else {
            for ch in 0..chunks1 {
                let (ax, ay, az) = (lane(qx, ch), lane(qy, ch), lane(qz, ch));
                for k in 0..LANES {
                    let (dx, dy, dz) = (ax[k] - x[0], ay[k] - x[1], az[k] - x[2]);
                    let d = dx * dx + dy * dy + dz * dz;
                    all[k] = if d < all[k] { d } else { all[k] };
                }
            }
            if min_of(&all) >= reach2[0] {
                return None;
            }
        }
        let dmin = min_of(&all);
        let dn = dmin.sqrt();
        let o = Vec3::new(x[0] - c[0], x[1] - c[1], x[2] - c[2]);
        // No sphere explains the normals (a rim sharper than a voxel, features closer than
        // the point spacing): the sharp-kernel implicit moving least squares value.
        let mut d = fit
            .a
            .map(|f| f.at(&o).0)
            .filter(|v| v.is_finite())
            .unwrap_or(fit.sharp.0 + o.dot(&fit.sharp.1))
            .clamp(-dn, dn);
        // The other side counts where its foot point lies among its points (not on the
        // extension of a face beyond its rim). Back to back with the nearest side (a sheet
        // thinner than the kernel) the two surfaces bound the liquid from both sides: the
        // inside is the intersection, `max`; face to face (two droplets, a gap) the union,
        // `min`.
        if let Some((f, ahead)) = &fit.b {
            let mut other = [f32::INFINITY; LANES];
            for ch in 0..chunks {
                let (ax, ay, az, bb) = (lane(px, ch), lane(py, ch), lane(pz, ch), lane(wb, ch));
                for k in 0..LANES {
                    let (dx, dy, dz) = (ax[k] - x[0], ay[k] - x[1], az[k] - x[2]);
                    let d = dx * dx + dy * dy + dz * dz;
                    let e = if bb[k] > 0.0 { d } else { f32::INFINITY };
                    other[k] = if e < other[k] { e } else { other[k] };
                }
            }
            let dn1 = min_of(&other).sqrt();
            let (e, dir) = f.at(&o);
            let e = e.clamp(-dn1, dn1);
            let foot = o - dir * e;
            let covered = (0..n).any(|i| {
                let (qx, qy, qz) = (
                    px[i] - c[0] - foot.x,
                    py[i] - c[1] - foot.y,
                    pz[i] - c[2] - foot.z,
                );
                wb[i] > 0.0 && qx * qx + qy * qy + qz * qz < geo.cover2
            });
            if covered && e.is_finite() {
                d = if *ahead { d.min(e) } else { d.max(e) };
            }
        }
        if V {
            eprintln!(
                "nearest {dn}; side A {:?}; side B {:?} -> {d}",
                fit.a, fit.b
            );
        }
        if d.is_finite() && d.abs() < self.bg {
            Some(d)
        } else {
            None
        }
    }
}

/// The fits of one block.
struct BlockFit {
    /// The nearest point's side, when a sphere explains its normals.
    a: Option<Fit>,
    /// The other side, when a sphere explains its normals, and whether it lies ahead of the
    /// nearest side (face to face) rather than behind it (back to back).
    b: Option<(Fit, bool)>,
    /// Sharp-kernel implicit moving least squares: value at the centre and its gradient.
    sharp: (f32, Vec3),
}

/// Weighted sums of one side's neighbours (coordinates centred on the block centre).
struct Acc {
    w: f32,
    q: [f32; 3],
    m: [f32; 3],
    qn: f32,
    qq: f32,
}

impl Default for Acc {
    fn default() -> Acc {
        Acc {
            w: 0.0,
            q: [0.0; 3],
            m: [0.0; 3],
            qn: 0.0,
            qq: 0.0,
        }
    }
}

impl Acc {
    /// Fits the algebraic sphere `s(y) = u0 + u·y + u4|y|²` to the side's points (gradient
    /// fit to the normals, value fit to zero at the points; closed form of Guennebaud & Gross
    /// 2007), in coordinates centred where the sums were taken; `None` when the normals
    /// cancel.
    #[inline]
    fn solve(&self, geo: &Geometry) -> Option<Fit> {
        if self.w <= 0.0 || self.w.is_nan() {
            return None;
        }
        let inv = 1.0 / self.w;
        let q = Vec3::new(self.q[0], self.q[1], self.q[2]) * inv;
        let m = Vec3::new(self.m[0], self.m[1], self.m[2]) * inv;
        let (qn, qq) = (self.qn * inv, self.qq * inv);
        let var = qq - q.norm_squared();
        let mut u4 = if var > 1e-4 / geo.inv_s2 {
            0.5 * (qn - q.dot(&m)) / var
        } else {
            0.0
        };
        if u4.abs() > geo.u4_max {
            // Curvature beyond the voxel resolution: the plane (implicit moving least
            // squares), whose residual then says whether it explains the normals.
            u4 = 0.0;
        }
        let u = m - q * (2.0 * u4);
        let u0 = -u.dot(&q) - u4 * qq;
        let un = u.norm();
        if un <= 1e-3 || un.is_nan() {
            return None;
        }
        // Mean of |∇s(p_i) − n_i|² over the weights, from the same sums.
        let residual =
            un * un + 4.0 * u4 * u.dot(&q) + 4.0 * u4 * u4 * qq - 2.0 * u.dot(&m) - 4.0 * u4 * qn
                + 1.0;
        (u0.is_finite() && residual.is_finite()).then_some(Fit {
            u0,
            u,
            u4,
            residual,
        })
    }
}

/// An algebraic sphere `s(y) = u0 + u·y + u4|y|²` fitted around a block centre.
#[derive(Clone, Copy, Debug)]
struct Fit {
    u0: f32,
    u: Vec3,
    u4: f32,
    /// Mean squared misfit of the gradient to the normals (0 perfect, 1 no fit).
    residual: f32,
}

impl Fit {
    /// Signed distance from the point at offset `o` from the centre to the sphere, and the
    /// unit gradient there (the foot point is at `o − d · dir`).
    #[inline]
    fn at(&self, o: &Vec3) -> (f32, Vec3) {
        let u0 = self.u0 + self.u.dot(o) + self.u4 * o.norm_squared();
        let u = self.u + o * (2.0 * self.u4);
        let un = u.norm();
        if un <= 1e-3 || un.is_nan() {
            return (f32::NAN, Vec3::zeros());
        }
        let disc = un * un - 4.0 * u0 * self.u4;
        let d = if disc >= 0.0 {
            2.0 * u0 / (un + disc.sqrt())
        } else {
            u0 / un
        };
        (d, u / un)
    }
}
