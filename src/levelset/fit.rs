//! Per-brick evaluation of the point set surface's signed distance (see the module docs).

use super::{LevelSetSettings, BRICK};
use crate::grid::Grid;
use crate::lanes::{self, Lanes};
use crate::math::Vec3;
use crate::obstacles::Obstacles;
use crate::surface::band::CoarseField;

/// Neighbours count up to this many σ beyond the nearest point (weight ≥ e^−6.25 ≈ 0.002).
const KERNEL_CUTOFF: f32 = 2.5;
const SQRT_3: f32 = 1.732_050_8;
const VOXELS: usize = (BRICK * BRICK * BRICK) as usize;
/// Edge in voxels of the sub-bricks sharing a neighbour list (divides BRICK).
const SUB: i32 = 4;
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

/// Where two faces of the surface have run into each other (a seam), the coarse liquid's
/// inside closes the gap the points leave between the faces: a smooth union with the band
/// function's level `level`, fully within `inner` of a seam point, fading out by `outer`.
pub(crate) struct Seams<'a> {
    /// The coarse particles' band function (with the solids' mirror images).
    pub field: &'a CoarseField,
    /// Band level below which the coarse liquid counts.
    pub level: f32,
    /// A grid over the seam points (cell `outer`).
    pub grid: Grid,
    /// Within this distance of a seam point the union is whole.
    pub inner: f32,
    /// Beyond this distance the union is gone.
    pub outer: f32,
    /// Radius of the smooth union.
    pub k: f32,
    /// The bricks within `outer` of a seam point (sorted keys).
    pub bricks: Vec<[i32; 3]>,
}

impl Seams<'_> {
    /// The signed distance to the level `level` of the band function, first order; where
    /// φ is flat (deep inside, or far outside) a distance far beyond the band.
    fn coarse(&self, x: &Vec3) -> f32 {
        let b = self.field.eval(x);
        let d = b.phi - self.level;
        if b.slope.is_finite() && b.slope > 0.0 {
            d / b.slope
        } else {
            4.0 * self.outer * d.signum()
        }
    }

    /// `f` at `x` with the seam closed.
    fn close(&self, x: &Vec3, f: f32) -> f32 {
        let mut d2 = self.outer * self.outer;
        self.grid
            .for_each_within(x, self.outer, |_, d| d2 = d2.min(d));
        let dn = d2.sqrt();
        if dn >= self.outer {
            return f;
        }
        let t = ((dn - self.inner) / (self.outer - self.inner)).clamp(0.0, 1.0);
        let w = 1.0 - t * t * (3.0 - 2.0 * t);
        // Polynomial smooth minimum of radius k: no crease where the two surfaces meet.
        let c = self.coarse(x);
        let e = (self.k - (f - c).abs()).max(0.0);
        let u = f.min(c) - e * e / (4.0 * self.k);
        f + w * (u - f)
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
    /// Where the liquid meets solids (see [`Contact`]); `None` without obstacles.
    pub contact: Option<&'a Contact<'a>>,
    /// Seams to close (with coarse particles only).
    pub seams: Option<&'a Seams<'a>>,
}

/// The liquid's contact with solids: the surface continues `depth` into them and is cut
/// there by the solid's offset surface, `φ = max(φ_points, −s(x) − depth)` (`s` the solid's
/// signed distance, positive in free space). `marks` are points on that offset surface below
/// the coarse liquid: voxels within `reach` of one are in the band even with no surface point
/// near (under the liquid, far from its free surface, the points' value counts as inside).
pub(crate) struct Contact<'a> {
    pub obstacles: &'a Obstacles,
    pub depth: f32,
    pub marks: &'a [Vec3],
    pub grid: Grid,
    pub reach: f32,
}

/// The active voxels of one brick.
#[derive(Clone, Debug)]
pub(crate) struct Brick {
    /// Brick coordinates (voxel = key · BRICK + local).
    pub key: [i32; 3],
    /// Bit `lj·8 + lk` of `mask[li]`: local voxel `(li, lj, lk)` is active.
    pub mask: [u64; 8],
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
    /// Squared evaluation reach of each point (surface points and coarse samples differ).
    reach2: Vec<f32>,
}

impl Local {
    fn clear(&mut self) {
        self.reach2.clear();
        self.px.clear();
        self.py.clear();
        self.pz.clear();
        self.nx.clear();
        self.ny.clear();
        self.nz.clear();
    }

    fn push(&mut self, p: [f32; 3], n: [f32; 3], reach2: f32) {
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
        let r = self.reach2.first().copied().unwrap_or(0.0);
        while self.len() % LANES != 0 {
            self.push([FAR; 3], [0.0; 3], r);
        }
    }
}

/// Per-voxel buffers (one entry per point of the sub-brick list, padded).
#[derive(Default)]
pub(crate) struct Buffers {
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
    /// Contact marks near the brick, and near the sub-brick (brick-local coordinates).
    marks: Vec<Vec3>,
    sub_marks: Vec<Vec3>,
    /// The obstacles that can give the cut a value in the band within the sub-brick.
    near_solids: Vec<u32>,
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

/// [`Context::eval_brick`] with the lanes of the CPU.
struct EvalBrick;

impl lanes::LaneFn<(&Context<'_>, [i32; 3], &mut Scratch)> for EvalBrick {
    type Out = Option<Brick>;
    #[inline(always)]
    fn run<L: Lanes>(self, (c, key, s): (&Context<'_>, [i32; 3], &mut Scratch)) -> Option<Brick> {
        c.eval_brick_impl::<L>(key, s)
    }
}

impl Context<'_> {
    /// Evaluates every voxel of brick `key`; `None` when none is active. With AVX2 the
    /// per-voxel loops run eight lanes per instruction; each lane keeps its own partial sums
    /// and no multiply-add is fused, so both builds give the same bits.
    pub fn eval_brick(&self, key: [i32; 3], s: &mut Scratch) -> Option<Brick> {
        lanes::dispatch(EvalBrick, (self, key, s))
    }

    #[inline(always)]
    fn eval_brick_impl<L: Lanes>(&self, key: [i32; 3], s: &mut Scratch) -> Option<Brick> {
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
        // With a solid within reach of the brick: its cut, and the contact marks near.
        s.marks.clear();
        let contact = self
            .contact
            .filter(|c| c.obstacles.min_distance(&centre) < span * SQRT_3 + c.depth + self.bg);
        if let Some(c) = contact {
            let marks = &mut s.marks;
            c.grid
                .for_each_within(&centre, span * SQRT_3 + c.reach, |j, _| {
                    marks.push(c.marks[j as usize] - origin)
                });
        }
        if s.idx.is_empty() && s.marks.is_empty() {
            return None;
        }
        s.brick.clear();
        let reach2 = self.geo.r_eval.map(|r| r * r);
        for &j in &s.idx {
            let p = self.pos[j as usize] - origin;
            let n = self.nrm[j as usize];
            let coarse = j as usize >= self.coarse_from;
            s.brick
                .push([p.x, p.y, p.z], [n.x, n.y, n.z], reach2[coarse as usize]);
        }
        let seams = self.seams.filter(|s| s.bricks.binary_search(&key).is_ok());
        let mut vals = [f32::NAN; VOXELS];
        // Sub-bricks of SUB³ voxels share a list of the points near them (the shorter the
        // list, the fewer zero-weight entries each voxel's sums run over).
        let per = BRICK / SUB;
        let sub_span = (SUB - 1) as f32 * 0.5 * h;
        let reach = sub_span * SQRT_3 + geo.r_gather;
        for sb in 0..per * per * per {
            let o = [sb / (per * per) * SUB, sb / per % per * SUB, sb % per * SUB];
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
                    );
                }
            }
            s.sub_marks.clear();
            // Whether the cut can be inside the band in this sub-brick (the solid's distance
            // changes by at most the distance moved): beyond the band's outer side it never
            // wins the `max`, beyond its inner side it leaves no voxel in the band.
            let mut cut_here = false;
            if let Some(ct) = contact {
                let cv = Vec3::new(c[0], c[1], c[2]);
                let r = sub_span * SQRT_3;
                // (A narrow-band grid's clamped inside is an upper bound on its depth.) The cut
                // matters only where the solids' distance is below bg − depth (elsewhere it is
                // deeper than the band's inside): the other solids are left out per voxel.
                let below = (self.bg - ct.depth).max(0.0) * 1.001;
                let sc = ct
                    .obstacles
                    .near_into(&(origin + cv), r, below, &mut s.near_solids);
                if sc + r <= -(self.bg + ct.depth) {
                    continue;
                }
                cut_here = sc - r < self.bg - ct.depth;
                let rm = r + ct.reach;
                s.sub_marks.extend(
                    s.marks
                        .iter()
                        .filter(|m| (*m - cv).norm_squared() < rm * rm),
                );
            }
            // No voxel of the sub-brick is within r_eval of a point, nor near a mark (with no
            // point near either, the marks give the cut, which must be able to be in the band).
            let reached = s.sub.len() > 0 && nearest.sqrt() < sub_span * SQRT_3 + geo.r_eval_max;
            if !reached && (s.sub_marks.is_empty() || (s.sub.len() == 0 && !cut_here)) {
                continue;
            }
            s.sub.pad();
            // Every voxel gets its own fit: the field is as smooth as the weights (one fit
            // shared by a block of voxels steps at the block faces, which renders as terraces).
            for v in 0..SUB * SUB * SUB {
                let (li, lj, lk) = (o[0] + v / (SUB * SUB), o[1] + v / SUB % SUB, o[2] + v % SUB);
                let x = [li as f32 * h, lj as f32 * h, lk as f32 * h];
                let xv = Vec3::new(x[0], x[1], x[2]);
                // The cut's value, where it can be in the band (beyond it deep in a solid).
                let cut = contact.filter(|_| cut_here).map(|c| {
                    -c.obstacles
                        .min_distance_or_deep_among(&s.near_solids, &(origin + xv))
                        - c.depth
                });
                let points = s.sub.len() > 0;
                // With no point near, only a marked voxel whose cut is in the band has a value.
                if !points && !cut.is_some_and(|c| c.abs() < self.bg) {
                    continue;
                }
                let marked = contact.is_some_and(|c| {
                    s.sub_marks
                        .iter()
                        .any(|m| (m - xv).norm_squared() < c.reach * c.reach)
                });
                let mut fit = if points {
                    self.voxel::<L, false>(&s.sub, &mut s.buf, x, marked)
                } else {
                    None
                };
                if let (Some(f), Some(sm)) = (fit.as_mut(), seams) {
                    if f.is_finite() {
                        *f = sm.close(&(origin + xv), *f);
                    }
                }
                let val = match (fit, cut) {
                    // A NaN value (no neighbour weighs: only when marked) counts as inside:
                    // `max` gives the cut.
                    (Some(f), Some(c)) => f.max(c),
                    (Some(f), None) => f,
                    // Marked with no surface point near: under the liquid.
                    (None, Some(c)) if marked => c,
                    _ => continue,
                };
                if val.is_finite() && val.abs() < self.bg {
                    vals[((li * BRICK + lj) * BRICK + lk) as usize] = val;
                }
            }
        }
        let mut mask = [0u64; 8];
        let mut out = Vec::with_capacity(vals.iter().filter(|v| !v.is_nan()).count());
        for li in 0..BRICK as usize {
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
            vals: out,
        })
    }

    /// Verbose evaluation of one voxel (tests): its fit, printed.
    #[cfg(test)]
    pub fn debug_voxel(&self, ijk: [i32; 3]) -> Option<f32> {
        let x = Vec3::new(ijk[0] as f32, ijk[1] as f32, ijk[2] as f32) * self.h;
        let mut l = Local::default();
        self.grid.for_each_within(&x, self.geo.r_gather, |j, _| {
            let p = self.pos[j as usize] - x;
            let n = self.nrm[j as usize];
            let coarse = j as usize >= self.coarse_from;
            let r = self.geo.r_eval[coarse as usize];
            l.push([p.x, p.y, p.z], [n.x, n.y, n.z], r * r);
        });
        l.pad();
        let mut buf = Buffers::default();
        self.voxel::<lanes::Portable, true>(&l, &mut buf, [0.0; 3], false)
    }

    /// The signed distance at voxel `x` (local coordinates) from the points of `l` (padded to
    /// whole lanes), `None` when no point reaches the voxel (unless `force`).
    // Index loops over the structure-of-arrays scratch (several arrays per index).
    #[allow(clippy::needless_range_loop)]
    #[inline(always)]
    fn voxel<L: Lanes, const V: bool>(
        &self,
        l: &Local,
        buf: &mut Buffers,
        x: [f32; 3],
        force: bool,
    ) -> Option<f32> {
        let geo = self.geo;
        let chunks = l.len() / LANES;
        let n = chunks * LANES;
        buf.d2.resize(n, 0.0);
        buf.wa.resize(n, 0.0);
        buf.wb.resize(n, 0.0);
        let (px, py, pz) = (&l.px[..n], &l.py[..n], &l.pz[..n]);
        let (nx, ny, nz) = (&l.nx[..n], &l.ny[..n], &l.nz[..n]);
        let xs = [L::splat(x[0]), L::splat(x[1]), L::splat(x[2])];
        // Squared distances, their minimum and, with both kinds of points in the list,
        // whether one reaches the voxel.
        let mut lanes = L::splat(f32::INFINITY);
        let mut inside = L::splat(f32::INFINITY);
        for ch in 0..chunks {
            let i = ch * LANES;
            let dx = L::load(px, i).sub(xs[0]);
            let dy = L::load(py, i).sub(xs[1]);
            let dz = L::load(pz, i).sub(xs[2]);
            let d = dx.mul(dx).add(dy.mul(dy)).add(dz.mul(dz));
            lane_mut(&mut buf.d2, ch).copy_from_slice(&d.to_array());
            lanes = d.min(lanes);
            inside = d.sub(L::load(&l.reach2, i)).min(inside);
        }
        let dmin = min_of(&lanes.to_array());
        if !force && min_of(&inside.to_array()) >= 0.0 {
            return None;
        }
        let d2 = &buf.d2[..n];
        // First index at the minimum: a deterministic tie-break.
        let imin = d2.iter().position(|&d| d == dmin).unwrap_or(0);
        let rn = [nx[imin], ny[imin], nz[imin]];
        let r = rn.map(L::splat);
        let (lim, dminv, inv_s2) = (
            L::splat(dmin + geo.cut2),
            L::splat(dmin),
            L::splat(geo.inv_s2),
        );
        // Gaussian weights relative to the nearest point, truncated at the kernel cutoff
        // beyond it, split by side: the nearest point's side (normals agreeing with its
        // normal) and the other one.
        let mut any_b = L::splat(0.0);
        for ch in 0..chunks {
            let i = ch * LANES;
            let dd = L::load(d2, i);
            let w = dd.lt(lim).and(dminv.sub(dd).mul(inv_s2).exp_neg());
            let dot = L::load(nx, i)
                .mul(r[0])
                .add(L::load(ny, i).mul(r[1]))
                .add(L::load(nz, i).mul(r[2]));
            let same = L::splat(0.0).lt(dot);
            let wb = same.andnot(w);
            lane_mut(&mut buf.wa, ch).copy_from_slice(&same.and(w).to_array());
            lane_mut(&mut buf.wb, ch).copy_from_slice(&wb.to_array());
            any_b = any_b.add(wb);
        }
        let (wa, wb) = (&buf.wa[..n], &buf.wb[..n]);
        // (Not a closure: the sums must inline into the caller's instruction set.)
        let a = side_sums::<L>(l, wa, d2, xs, chunks);
        let fa = a.solve(geo).filter(|f| f.residual < MAX_RESIDUAL);
        let dn = dmin.sqrt();
        // Bounded by the nearest point's distance plus a voxel, which only stops a wild fit.
        // A bound at that distance itself kinks the field where the points scatter about the
        // fit (p90 normal turn away from thin features, dam break res 32, splash frame 32:
        // 0.87° bounded at dn, 0.79° at dn + h).
        let bound = dn + self.h;
        // No sphere explains the normals (a rim sharper than a voxel, features closer than
        // the point spacing): the sharp-kernel implicit moving least squares value.
        let mut d = fa
            .map(|f| f.at(&Vec3::zeros()).0)
            .filter(|v| v.is_finite())
            .unwrap_or_else(|| sharp_imls(l, wa, wb, x, chunks))
            .clamp(-bound, bound);
        // The other side counts where its fit is trusted and its foot point lies among its
        // points (not on the extension of a face beyond its rim). Back to back with the
        // nearest side (a sheet thinner than the kernel) the two surfaces bound the liquid
        // from both sides: the inside is the intersection, `max`; face to face (two
        // droplets, a gap) the union, `min`.
        let fb = if L::splat(0.0).lt(any_b).any() {
            Some(side_sums::<L>(l, wb, d2, xs, chunks))
        } else {
            None
        };
        if let Some((b, f)) = fb.and_then(|b| b.solve(geo).map(|f| (b, f))) {
            let ahead = (0..3)
                .map(|k| (b.q[k] / b.w - a.q[k] / a.w) * rn[k])
                .sum::<f32>()
                >= 0.0;
            let (zero, far) = (L::splat(0.0), L::splat(f32::INFINITY));
            let mut other = far;
            for ch in 0..chunks {
                let i = ch * LANES;
                let on_b = zero.lt(L::load(wb, i));
                other = on_b.and(L::load(d2, i)).or(on_b.andnot(far)).min(other);
            }
            let dn1 = min_of(&other.to_array()).sqrt();
            let (e, dir) = f.at(&Vec3::zeros());
            let e = e.clamp(-dn1, dn1);
            let foot = -dir * e;
            let covered = (0..n).any(|i| {
                let (qx, qy, qz) = (
                    px[i] - x[0] - foot.x,
                    py[i] - x[1] - foot.y,
                    pz[i] - x[2] - foot.z,
                );
                wb[i] > 0.0 && qx * qx + qy * qy + qz * qz < geo.cover2
            });
            if f.residual < MAX_RESIDUAL && covered && e.is_finite() {
                d = if ahead { d.min(e) } else { d.max(e) };
            }
        }
        if V {
            eprintln!("nearest {dn}; side A {fa:?} -> {d}");
        }
        // The raw value (NaN where no neighbour weighs): the caller cuts it at solids and
        // keeps it within the band.
        Some(d)
    }
}

/// The weighted sums of one side's neighbours around `x` (`xs` in every lane): rows w, wq
/// (3), wn (3), w q·n, w |q|² with q = p − x.
#[inline(always)]
fn side_sums<L: Lanes>(l: &Local, w: &[f32], d2: &[f32], xs: [L; 3], chunks: usize) -> Acc {
    let mut s = [L::splat(0.0); 9];
    for ch in 0..chunks {
        let i = ch * LANES;
        let wi = L::load(w, i);
        let q = [
            L::load(&l.px, i).sub(xs[0]),
            L::load(&l.py, i).sub(xs[1]),
            L::load(&l.pz, i).sub(xs[2]),
        ];
        let m = [L::load(&l.nx, i), L::load(&l.ny, i), L::load(&l.nz, i)];
        s[0] = s[0].add(wi);
        s[1] = s[1].add(wi.mul(q[0]));
        s[2] = s[2].add(wi.mul(q[1]));
        s[3] = s[3].add(wi.mul(q[2]));
        s[4] = s[4].add(wi.mul(m[0]));
        s[5] = s[5].add(wi.mul(m[1]));
        s[6] = s[6].add(wi.mul(m[2]));
        let qn = q[0].mul(m[0]).add(q[1].mul(m[1])).add(q[2].mul(m[2]));
        s[7] = s[7].add(wi.mul(qn));
        s[8] = s[8].add(wi.mul(L::load(d2, i)));
    }
    Acc {
        w: s[0].sum(),
        q: [s[1].sum(), s[2].sum(), s[3].sum()],
        m: [s[4].sum(), s[5].sum(), s[6].sum()],
        qn: s[7].sum(),
        qq: s[8].sum(),
    }
}

/// Implicit moving least squares with a kernel of half the radius (weights w⁴) over both
/// sides' neighbours, at `x`: `Σ w⁴ (x − p)·n / Σ w⁴`.
#[inline(always)]
fn sharp_imls(l: &Local, wa: &[f32], wb: &[f32], x: [f32; 3], chunks: usize) -> f32 {
    let n = chunks * LANES;
    let (px, py, pz) = (&l.px[..n], &l.py[..n], &l.pz[..n]);
    let (nx, ny, nz) = (&l.nx[..n], &l.ny[..n], &l.nz[..n]);
    let (mut num, mut den) = ([0.0f32; LANES], [0.0f32; LANES]);
    for ch in 0..chunks {
        let (w1, w2) = (lane(wa, ch), lane(wb, ch));
        let (ax, ay, az) = (lane(px, ch), lane(py, ch), lane(pz, ch));
        let (bx, by, bz) = (lane(nx, ch), lane(ny, ch), lane(nz, ch));
        for k in 0..LANES {
            let w = w1[k] + w2[k];
            let w4 = (w * w) * (w * w);
            let (qx, qy, qz) = (ax[k] - x[0], ay[k] - x[1], az[k] - x[2]);
            num[k] -= w4 * (qx * bx[k] + qy * by[k] + qz * bz[k]);
            den[k] += w4;
        }
    }
    num.iter().sum::<f32>() / den.iter().sum::<f32>()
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
