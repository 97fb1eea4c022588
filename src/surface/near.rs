//! The λc and λf passes' sums over a point's neighbourhood, eight entries at a time.
//!
//! [`Cloud::gather`](super::Cloud::gather) lists the entries near a point (indices only,
//! padded to a whole number of lanes); the sums below read the entries' positions, normals and
//! inverse densities from the cloud eight at a time and accumulate in vector lanes: AVX2
//! instructions when the CPU has them (chosen at run time), else the same operations lane by
//! lane, which give the same bits (IEEE element-wise operations, no fused multiply-add). Each
//! lane keeps its own partial sums, added in lane order at the end, so results do not depend
//! on threads or on the build.

#[cfg(test)]
use crate::lanes::Portable;
use crate::lanes::{lane_fn, Lanes, LANES};
use crate::math::Vec3;

/// A gathered neighbourhood: the indices of the cloud entries near a query point (the
/// candidates of [`Cloud::gather`](super::Cloud::gather), some possibly beyond the radius:
/// every sum tests `d² < r²`), padded to a multiple of [`LANES`] by repeating the first.
/// The sums read the entries' positions, normals and inverse densities from the cloud, eight
/// at a time.
#[derive(Default)]
pub(crate) struct Near {
    n: usize,
    /// The query point.
    pub(crate) p: Vec3,
    /// The squared radius, and the inverse radius (the kernel's `1/δ`).
    pub(crate) r2: f32,
    pub(crate) inv_r: f32,
    /// Entry indices (`len()` of them, then padding).
    pub(crate) e: Vec<u32>,
}

impl Near {
    /// Number of entries (candidates, some possibly beyond the radius).
    #[inline]
    pub(crate) fn len(&self) -> usize {
        self.n
    }

    /// Empties it for a query at `p` of radius `radius`.
    #[inline]
    pub(super) fn start(&mut self, p: &Vec3, radius: f32) {
        self.n = 0;
        self.p = *p;
        self.r2 = radius * radius;
        self.inv_r = 1.0 / radius;
        self.e.clear();
    }

    /// Appends entries.
    #[inline]
    pub(super) fn extend(&mut self, entries: &[u32]) {
        self.e.extend_from_slice(entries);
        self.n += entries.len();
    }

    /// Appends one entry.
    #[inline]
    pub(super) fn push(&mut self, j: u32) {
        self.e.push(j);
        self.n += 1;
    }

    /// Pads the last lane chunk (with the first entry; the sums mask the padding out).
    #[inline]
    pub(super) fn finish(&mut self) {
        let pad = self.e.first().copied().unwrap_or(0);
        self.e.resize(self.padded(), pad);
    }

    /// Length rounded up to whole chunks.
    #[inline]
    fn padded(&self) -> usize {
        self.n.div_ceil(LANES) * LANES
    }
}

/// The arrays of a cloud the sums read.
pub(crate) struct Src<'a> {
    pub(crate) pos: &'a [Vec3],
    pub(crate) nrm: &'a [Vec3],
    pub(crate) irho: &'a [f32],
}

/// One chunk of a gathered neighbourhood.
struct Chunk<V> {
    dx: V,
    dy: V,
    dz: V,
    d2: V,
    nx: V,
    ny: V,
    nz: V,
    irho: V,
}

impl<V: Lanes> Chunk<V> {
    /// Entries `c..c + LANES` of `nb` from the cloud's arrays (the padding at a large,
    /// finite distance).
    #[inline(always)]
    fn at(src: &Src<'_>, nb: &Near, c: usize) -> Chunk<V> {
        let idx: &[u32; LANES] = nb.e[c..c + LANES].try_into().unwrap();
        let [x, y, z] = V::gather3(src.pos, idx);
        let [nx, ny, nz] = V::gather3(src.nrm, idx);
        let irho = V::gather1(src.irho, idx);
        let (dx, dy, dz) = (
            x.sub(V::splat(nb.p.x)),
            y.sub(V::splat(nb.p.y)),
            z.sub(V::splat(nb.p.z)),
        );
        let mut d2 = dx.mul(dx).add(dy.mul(dy)).add(dz.mul(dz));
        if c + LANES > nb.n {
            let real = V::iota().lt(V::splat((nb.n - c) as f32));
            d2 = real.and(d2).or(real.andnot(V::splat(f32::MAX)));
        }
        Chunk {
            dx,
            dy,
            dz,
            d2,
            nx,
            ny,
            nz,
            irho,
        }
    }

    /// `a·(x, y, z)` of the offsets.
    #[inline(always)]
    fn offset_dot(&self, a: &Vec3) -> V {
        let (x, y) = (self.dx.mul(V::splat(a.x)), self.dy.mul(V::splat(a.y)));
        x.add(y).add(self.dz.mul(V::splat(a.z)))
    }

    /// `a·n_j` of the normals.
    #[inline(always)]
    fn normal_dot(&self, a: &Vec3) -> V {
        let (x, y) = (self.nx.mul(V::splat(a.x)), self.ny.mul(V::splat(a.y)));
        x.add(y).add(self.nz.mul(V::splat(a.z)))
    }

    /// The triangular kernel `1 − d/δ` (eq 1) and the mask of the entries within the radius.
    #[inline(always)]
    fn kernel(&self, r2: f32, inv_delta: f32) -> (V, V) {
        let k = V::splat(1.0).sub(self.d2.sqrt().mul(V::splat(inv_delta)));
        let inside = self.d2.lt(V::splat(r2)).and(V::splat(0.0).lt(k));
        (k, inside)
    }

    /// eq 3's unnormalized weights `K/ρ`, zero for entries beyond the radius or facing away
    /// from `n` (`n_j·n ≤ 0`).
    #[inline(always)]
    fn weights(&self, n: &Vec3, r2: f32, inv_delta: f32) -> V {
        let (k, inside) = self.kernel(r2, inv_delta);
        let front = V::splat(0.0).lt(self.normal_dot(n));
        k.mul(self.irho).and(inside).and(front)
    }
}

lane_fn! {
    /// The sums of the weighted plane fit (Algorithm 1) over the front-facing neighbours
    /// (`n_j·n0 > 0`) with eq 3's unnormalized weights `w = K/ρ`, in the tangent frame
    /// `(t1, t2, n0)` with offsets in units of the radius: `[Σw uu, Σw uv, Σw u, Σw vv, Σw v, Σw,
    /// Σw hu, Σw hv, Σw h]` and the number of neighbours weighed.
    pub(crate) fn fit_sums, fit_sums_avx2 = fit_lanes(src: &Src<'_>, nb: &Near, n0: &Vec3, t: (&Vec3, &Vec3)) -> ([f32; 9], u32)
}

#[inline(always)]
fn fit_lanes<V: Lanes>(src: &Src<'_>, nb: &Near, n0: &Vec3, t: (&Vec3, &Vec3)) -> ([f32; 9], u32) {
    let (r2, inv_delta) = (nb.r2, nb.inv_r);
    let (t1, t2) = (t.0 * inv_delta, t.1 * inv_delta);
    let n0r = n0 * inv_delta;
    let mut acc = [V::splat(0.0); 9];
    let mut cnt = V::splat(0.0);
    for c in (0..nb.padded()).step_by(LANES) {
        let ch = Chunk::<V>::at(src, nb, c);
        let w = ch.weights(n0, r2, inv_delta);
        let (u, v, h) = (ch.offset_dot(&t1), ch.offset_dot(&t2), ch.offset_dot(&n0r));
        let (wu, wv, wh) = (w.mul(u), w.mul(v), w.mul(h));
        let terms = [
            wu.mul(u),
            wu.mul(v),
            wu,
            wv.mul(v),
            wv,
            w,
            wh.mul(u),
            wh.mul(v),
            wh,
        ];
        for (a, t) in acc.iter_mut().zip(terms) {
            *a = a.add(t);
        }
        cnt = cnt.add(V::splat(1.0).and(V::splat(0.0).lt(w)));
    }
    (acc.map(V::sum), cnt.sum() as u32)
}

lane_fn! {
    /// `Σ w n_j` and `Σ w` over the neighbours facing `nf` (`n_j·nf > 0`), `w = K/ρ` (eq 3,
    /// unnormalized): the normal average of Algorithm 1.
    pub(crate) fn normal_average, average_avx2 = average_lanes(src: &Src<'_>, nb: &Near, nf: &Vec3) -> (Vec3, f32)
}

#[inline(always)]
fn average_lanes<V: Lanes>(src: &Src<'_>, nb: &Near, nf: &Vec3) -> (Vec3, f32) {
    let (r2, inv_delta) = (nb.r2, nb.inv_r);
    let [mut ax, mut ay, mut az, mut aw] = [V::splat(0.0); 4];
    for c in (0..nb.padded()).step_by(LANES) {
        let ch = Chunk::<V>::at(src, nb, c);
        let w = ch.weights(nf, r2, inv_delta);
        ax = ax.add(w.mul(ch.nx));
        ay = ay.add(w.mul(ch.ny));
        az = az.add(w.mul(ch.nz));
        aw = aw.add(w);
    }
    (Vec3::new(ax.sum(), ay.sum(), az.sum()), aw.sum())
}

lane_fn! {
    /// `Σ K(|x_j − p|)` over the neighbourhood (eq 2's density at the query point).
    pub(crate) fn density, density_avx2 = density_lanes(src: &Src<'_>, nb: &Near) -> f32
}

#[inline(always)]
fn density_lanes<V: Lanes>(src: &Src<'_>, nb: &Near) -> f32 {
    let (r2, inv_delta) = (nb.r2, nb.inv_r);
    let mut acc = V::splat(0.0);
    for c in (0..nb.padded()).step_by(LANES) {
        let ch = Chunk::<V>::at(src, nb, c);
        let (k, inside) = ch.kernel(r2, inv_delta);
        acc = acc.add(k.and(inside));
    }
    acc.sum()
}

lane_fn! {
    /// The normal regularization's sums (eqs 10–11) over the neighbourhood of a point with normal
    /// `n`: `Σ w·offset_j` and `Σ w` with eq 3's weights `w = K/ρ`, where `offset_j` is the
    /// distance along `n` to the circle through both points orthogonal to `n` and to `n*_j` (`n_j`
    /// projected onto the plane of `n` and `x_j − x_i`); pairs whose `n*_j` faces away are left
    /// out. See the `regularize` module.
    pub(crate) fn normal_offset_sums, offset_avx2 = offset_lanes(src: &Src<'_>, nb: &Near, n: &Vec3) -> (f32, f32)
}

#[inline(always)]
fn offset_lanes<V: Lanes>(src: &Src<'_>, nb: &Near, n: &Vec3) -> (f32, f32) {
    let (r2, inv_delta) = (nb.r2, nb.inv_r);
    let (nx, ny, nz) = (V::splat(n.x), V::splat(n.y), V::splat(n.z));
    let (tiny, zero) = (V::splat(1e-24), V::splat(0.0));
    let (mut swo, mut sw) = (zero, zero);
    for c in (0..nb.padded()).step_by(LANES) {
        let ch = Chunk::<V>::at(src, nb, c);
        let (k, inside) = ch.kernel(r2, inv_delta);
        // m = n × (x_j − x_i); n*_j = n_j − m (n_j·m)/|m|² (unnormalized: v, |v| = l).
        let mx = ny.mul(ch.dz).sub(nz.mul(ch.dy));
        let my = nz.mul(ch.dx).sub(nx.mul(ch.dz));
        let mz = nx.mul(ch.dy).sub(ny.mul(ch.dx));
        let mm = mx.mul(mx).add(my.mul(my)).add(mz.mul(mz));
        let njm = ch.nx.mul(mx).add(ch.ny.mul(my)).add(ch.nz.mul(mz));
        let f = tiny.lt(mm).and(njm.div(mm));
        let (vx, vy, vz) = (
            ch.nx.sub(mx.mul(f)),
            ch.ny.sub(my.mul(f)),
            ch.nz.sub(mz.mul(f)),
        );
        let l2 = vx.mul(vx).add(vy.mul(vy)).add(vz.mul(vz));
        let l = l2.sqrt();
        let nv = nx.mul(vx).add(ny.mul(vy)).add(nz.mul(vz));
        let den = l.add(nv);
        // Left out: |v| ≈ 0, n*_j facing away (n·v < 0), or a degenerate circle.
        let bad = l2
            .lt(tiny)
            .or(nv.lt(zero))
            .or(den.lt(V::splat(1e-6).mul(l)));
        let nd = nx.mul(ch.dx).add(ny.mul(ch.dy)).add(nz.mul(ch.dz));
        let vd = vx.mul(ch.dx).add(vy.mul(ch.dy)).add(vz.mul(ch.dz));
        let off = l.mul(nd).add(vd).div(den);
        let keep = bad.andnot(inside);
        let w = k.mul(ch.irho).and(keep);
        sw = sw.add(w);
        swo = swo.add(w.mul(off).and(keep));
    }
    (swo.sum(), sw.sum())
}

lane_fn! {
    /// The tangent regularization's sums (eq 12) over the neighbourhood of a point with normal
    /// `n`: `Σ w T(x_i − x_j)` (T: the unit tangential part, zero when it vanishes), `Σ w` and the
    /// number of neighbours weighed, over the neighbours facing `n` with eq 3's weights `w = K/ρ`.
    pub(crate) fn tangent_sums, tangent_avx2 = tangent_lanes(src: &Src<'_>, nb: &Near, n: &Vec3) -> (Vec3, f32, u32)
}

#[inline(always)]
fn tangent_lanes<V: Lanes>(src: &Src<'_>, nb: &Near, n: &Vec3) -> (Vec3, f32, u32) {
    let (r2, inv_delta) = (nb.r2, nb.inv_r);
    let (nx, ny, nz) = (V::splat(n.x), V::splat(n.y), V::splat(n.z));
    let zero = V::splat(0.0);
    let [mut ax, mut ay, mut az, mut aw, mut cnt] = [zero; 5];
    for c in (0..nb.padded()).step_by(LANES) {
        let ch = Chunk::<V>::at(src, nb, c);
        let w = ch.weights(n, r2, inv_delta);
        // t = (x_i − x_j) − n ((x_i − x_j)·n), with x_i − x_j = −d.
        let dn = ch.dx.mul(nx).add(ch.dy.mul(ny)).add(ch.dz.mul(nz));
        let (tx, ty, tz) = (
            nx.mul(dn).sub(ch.dx),
            ny.mul(dn).sub(ch.dy),
            nz.mul(dn).sub(ch.dz),
        );
        let len = tx.mul(tx).add(ty.mul(ty)).add(tz.mul(tz)).sqrt();
        let s = V::splat(1e-12).lt(len).and(w.div(len));
        ax = ax.add(tx.mul(s));
        ay = ay.add(ty.mul(s));
        az = az.add(tz.mul(s));
        aw = aw.add(w);
        cnt = cnt.add(V::splat(1.0).and(zero.lt(w)));
    }
    (
        Vec3::new(ax.sum(), ay.sum(), az.sum()),
        aw.sum(),
        cnt.sum() as u32,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The arrays of a cloud of `m` entries around the origin (some beyond the radius `r`,
    /// some facing away, some without density), normals near +y.
    struct Arrays {
        pos: Vec<Vec3>,
        nrm: Vec<Vec3>,
        irho: Vec<f32>,
    }

    impl Arrays {
        fn src(&self) -> Src<'_> {
            Src {
                pos: &self.pos,
                nrm: &self.nrm,
                irho: &self.irho,
            }
        }
    }

    /// The cloud and a neighbourhood listing its entries in a shuffled order, from `p`.
    fn hood(m: usize, r: f32, seed: u32, p: Vec3) -> (Arrays, Near) {
        let mut rng = crate::hash::TestRng::new(seed.into());
        let mut rnd = || rng.range(-1.0, 1.0);
        let mut a = Arrays {
            pos: Vec::new(),
            nrm: Vec::new(),
            irho: Vec::new(),
        };
        for k in 0..m {
            a.pos
                .push(p + Vec3::new(rnd(), 0.3 * rnd(), rnd()) * (1.2 * r));
            let down = if k % 7 == 0 { -0.6 } else { 1.0 };
            a.nrm
                .push(Vec3::new(0.4 * rnd(), down, 0.4 * rnd()).normalize());
            a.irho
                .push(if k % 11 == 3 { 0.0 } else { 0.2 + 0.1 * rnd() });
        }
        let mut nb = Near::default();
        nb.start(&p, r);
        let order: Vec<u32> = (0..m as u32)
            .map(|k| (k * 7 + 3) % m.max(1) as u32)
            .collect();
        if m % 7 != 0 || m == 0 {
            nb.extend(&order);
        } else {
            nb.extend(&(0..m as u32).collect::<Vec<_>>());
        }
        nb.finish();
        (a, nb)
    }

    #[test]
    fn avx2_and_portable_lanes_give_the_same_bits() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            let n = Vec3::new(0.1, 1.0, -0.05).normalize();
            let (t1, t2) = crate::math::tangent_frame(&n);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            for (m, seed) in [(0, 1), (1, 6), (5, 2), (8, 3), (29, 4), (64, 5)] {
                let (a, nb) = hood(m, 0.5, seed, Vec3::new(0.3, -1.0, 2.0));
                let src = a.src();
                let (x, cx) = fit_sums_avx2(&src, &nb, &n, (&t1, &t2)).unwrap();
                let (y, cy) = fit_lanes::<Portable>(&src, &nb, &n, (&t1, &t2));
                assert_eq!((bits(&x), cx), (bits(&y), cy));
                let (x, wx) = average_avx2(&src, &nb, &n).unwrap();
                let (y, wy) = average_lanes::<Portable>(&src, &nb, &n);
                assert_eq!(bits(&[x.x, x.y, x.z, wx]), bits(&[y.x, y.y, y.z, wy]));
                let x = density_avx2(&src, &nb).unwrap();
                let y = density_lanes::<Portable>(&src, &nb);
                assert_eq!(x.to_bits(), y.to_bits());
                let (x, wx) = offset_avx2(&src, &nb, &n).unwrap();
                let (y, wy) = offset_lanes::<Portable>(&src, &nb, &n);
                assert_eq!(bits(&[x, wx]), bits(&[y, wy]));
                let (x, wx, cx) = tangent_avx2(&src, &nb, &n).unwrap();
                let (y, wy, cy) = tangent_lanes::<Portable>(&src, &nb, &n);
                assert_eq!(
                    (bits(&[x.x, x.y, x.z, wx]), cx),
                    (bits(&[y.x, y.y, y.z, wy]), cy)
                );
            }
        }
    }

    /// The lane sums against a plain loop over the same entries (to f32 rounding).
    #[test]
    fn lane_sums_match_a_plain_loop() {
        let (r, n, p) = (
            0.5f32,
            Vec3::new(0.1, 1.0, -0.05).normalize(),
            Vec3::new(1.0, 2.0, 3.0),
        );
        let (a, nb) = hood(37, r, 9, p);
        let src = a.src();
        let (mut w_sum, mut rho, mut avg, mut cnt, mut tan) =
            (0.0f32, 0.0f32, Vec3::zeros(), 0, Vec3::zeros());
        for &j in &nb.e[..nb.len()] {
            let j = j as usize;
            let (d, nj) = (a.pos[j] - p, a.nrm[j]);
            if d.norm_squared() >= nb.r2 {
                continue;
            }
            let kw = crate::kernel::tri(d.norm(), r);
            rho += kw;
            if nj.dot(&n) > 0.0 && kw > 0.0 && a.irho[j] > 0.0 {
                let w = kw * a.irho[j];
                w_sum += w;
                avg += nj * w;
                cnt += 1;
                tan += crate::surface::regularize::tangential_unit(&-d, &n) * w;
            }
        }
        assert!(
            cnt > 5 && cnt < nb.len(),
            "the test neighbourhood must mix kept and dropped"
        );
        assert!((density(&src, &nb) - rho).abs() < 1e-4);
        let (x, w) = normal_average(&src, &nb, &n);
        assert!((w - w_sum).abs() < 1e-4 && (x - avg).norm() < 1e-4);
        let (t, w, c) = tangent_sums(&src, &nb, &n);
        assert!((w - w_sum).abs() < 1e-4 && (t - tan).norm() < 1e-4 && c == cnt as u32);
    }
}
