//! Gathered neighbourhoods and the λc passes' sums over them in f32 lanes.
//!
//! [`Cloud::gather`](super::Cloud::gather) copies the entries within the radius of a point
//! (offsets, squared distances, normals, densities) into structure-of-arrays buffers padded to
//! a whole number of lanes; the sums below then run over fixed-size chunks that the compiler
//! turns into vector instructions (AVX2 when the CPU has it, chosen at run time; the portable
//! build of the same code gives the same bits). Each lane accumulates its own partial sums,
//! added in lane order at the end, so results do not depend on threads.

use crate::grid::chunk;
use crate::Vec3;

/// Lanes of the sums (one AVX2 register of f32).
pub const LANES: usize = 8;

/// A gathered neighbourhood: per candidate entry, its index, its offset from the query point,
/// its squared distance, normal and inverse density `1/ρ` (0 without density), in [`Cloud::near`](super::Cloud::near) order.
/// Candidates farther than the radius are kept (they weigh nothing: every sum tests
/// `d² < r²`), so filling it needs no branch and no compaction. Padded past [`Near::len`] to
/// a multiple of [`LANES`] with entries far away.
#[derive(Default)]
pub struct Near {
    n: usize,
    /// The squared radius.
    pub r2: f32,
    pub e: Vec<u32>,
    pub dx: Vec<f32>,
    pub dy: Vec<f32>,
    pub dz: Vec<f32>,
    pub d2: Vec<f32>,
    pub nx: Vec<f32>,
    pub ny: Vec<f32>,
    pub nz: Vec<f32>,
    pub irho: Vec<f32>,
}

impl Near {
    /// Number of entries (candidates, some possibly beyond the radius).
    #[inline]
    pub fn len(&self) -> usize {
        self.n
    }

    /// True when there are none.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Empties it for a query of squared radius `r2`, with room for `m` entries.
    pub(super) fn start(&mut self, r2: f32, m: usize) {
        self.n = 0;
        self.r2 = r2;
        let m = m + LANES;
        if self.e.len() < m {
            let m = m.next_power_of_two();
            self.e.resize(m, 0);
            for v in [
                &mut self.dx,
                &mut self.dy,
                &mut self.dz,
                &mut self.d2,
                &mut self.nx,
                &mut self.ny,
                &mut self.nz,
                &mut self.irho,
            ] {
                v.resize(m, 0.0);
            }
        }
    }

    /// Appends `entries` seen from `p` (positions `pos`, normals `nrm`, inverse densities
    /// `irho`);
    /// [`Near::start`] must have made room.
    #[inline]
    pub(super) fn extend(
        &mut self,
        entries: &[u32],
        p: &Vec3,
        pos: &[Vec3],
        nrm: &[Vec3],
        irho: &[f32],
    ) {
        let (s, m) = (self.n, entries.len());
        let e = &mut self.e[s..s + m];
        let dx = &mut self.dx[s..s + m];
        let dy = &mut self.dy[s..s + m];
        let dz = &mut self.dz[s..s + m];
        let d2 = &mut self.d2[s..s + m];
        let nx = &mut self.nx[s..s + m];
        let ny = &mut self.ny[s..s + m];
        let nz = &mut self.nz[s..s + m];
        let r = &mut self.irho[s..s + m];
        for k in 0..m {
            let j = entries[k];
            let (q, nq) = (&pos[j as usize], &nrm[j as usize]);
            let (x, y, z) = (q.x - p.x, q.y - p.y, q.z - p.z);
            e[k] = j;
            dx[k] = x;
            dy[k] = y;
            dz[k] = z;
            d2[k] = x * x + y * y + z * z;
            nx[k] = nq.x;
            ny[k] = nq.y;
            nz[k] = nq.z;
            r[k] = irho[j as usize];
        }
        self.n += m;
    }

    /// Appends one entry (see [`Near::extend`]).
    pub(super) fn push(&mut self, j: u32, p: &Vec3, pos: &[Vec3], nrm: &[Vec3], irho: &[f32]) {
        let n = self.n;
        if self.e.len() < n + 1 + LANES {
            let r2 = self.r2;
            self.start(r2, 2 * n + 1);
            self.n = n;
        }
        self.extend(&[j], p, pos, nrm, irho);
    }

    /// Pads the last lane chunk.
    pub(super) fn finish(&mut self) {
        let n = self.n;
        for k in n..self.padded() {
            self.e[k] = 0;
            // Far, but finite (masked lanes are multiplied by zero).
            self.d2[k] = f32::MAX;
            self.irho[k] = 0.0;
            for v in [
                &mut self.dx,
                &mut self.dy,
                &mut self.dz,
                &mut self.nx,
                &mut self.ny,
                &mut self.nz,
            ] {
                v[k] = 0.0;
            }
        }
    }

    /// Length rounded up to whole chunks.
    #[inline]
    fn padded(&self) -> usize {
        self.n.div_ceil(LANES) * LANES
    }
}

/// Eight f32 lanes: the vector operations the sums need, implemented with AVX
/// instructions ([`Avx`]) and lane by lane ([`Portable`]). Each operation is IEEE
/// element-wise (no fused multiply-add), so both give the same bits. Masks are lanes of all
/// ones or all zeros, applied by a bitwise and.
trait Lanes: Copy {
    fn splat(x: f32) -> Self;
    fn load(v: &[f32], i: usize) -> Self;
    fn add(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
    fn mul(self, o: Self) -> Self;
    fn sqrt(self) -> Self;
    /// All ones where `self < o`.
    fn lt(self, o: Self) -> Self;
    fn div(self, o: Self) -> Self;
    /// Bitwise and (masking).
    fn and(self, o: Self) -> Self;
    /// `o` where `self` (a mask) is clear: `!self & o`.
    fn andnot(self, o: Self) -> Self;
    fn or(self, o: Self) -> Self;
    fn to_array(self) -> [f32; LANES];

    /// The lanes' sum, in lane order.
    #[inline(always)]
    fn sum(self) -> f32 {
        self.to_array().iter().sum()
    }
}

/// [`Lanes`] lane by lane.
#[derive(Clone, Copy)]
struct Portable([f32; LANES]);

impl Portable {
    #[inline(always)]
    fn zip(self, o: Portable, f: impl Fn(f32, f32) -> f32) -> Portable {
        Portable(std::array::from_fn(|l| f(self.0[l], o.0[l])))
    }
}

impl Lanes for Portable {
    #[inline(always)]
    fn splat(x: f32) -> Self {
        Portable([x; LANES])
    }
    #[inline(always)]
    fn load(v: &[f32], i: usize) -> Self {
        Portable(*chunk::<LANES>(v, i))
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        self.zip(o, |a, b| a + b)
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        self.zip(o, |a, b| a - b)
    }
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        self.zip(o, |a, b| a * b)
    }
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        self.zip(o, |a, b| a / b)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        self.zip(self, |a, _| a.sqrt())
    }
    #[inline(always)]
    fn lt(self, o: Self) -> Self {
        self.zip(o, |a, b| f32::from_bits(if a < b { u32::MAX } else { 0 }))
    }
    #[inline(always)]
    fn and(self, o: Self) -> Self {
        self.zip(o, |a, b| f32::from_bits(a.to_bits() & b.to_bits()))
    }
    #[inline(always)]
    fn andnot(self, o: Self) -> Self {
        self.zip(o, |a, b| f32::from_bits(!a.to_bits() & b.to_bits()))
    }
    #[inline(always)]
    fn or(self, o: Self) -> Self {
        self.zip(o, |a, b| f32::from_bits(a.to_bits() | b.to_bits()))
    }
    #[inline(always)]
    fn to_array(self) -> [f32; LANES] {
        self.0
    }
}

/// [`Lanes`] in one AVX register; only used inside functions compiled with AVX2.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Avx(std::arch::x86_64::__m256);

#[cfg(target_arch = "x86_64")]
mod avx {
    // SAFETY (every block below): these run only inside the `#[target_feature(enable =
    // "avx2")]` functions of this module, which are called after checking the CPU has AVX2;
    // loads are unaligned loads of eight in-bounds values (checked by `chunk`).
    use super::{chunk, Avx, Lanes, LANES};
    use std::arch::x86_64::*;

    impl Lanes for Avx {
        #[inline(always)]
        fn splat(x: f32) -> Self {
            Avx(unsafe { _mm256_set1_ps(x) })
        }
        #[inline(always)]
        fn load(v: &[f32], i: usize) -> Self {
            Avx(unsafe { _mm256_loadu_ps(chunk::<LANES>(v, i).as_ptr()) })
        }
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            Avx(unsafe { _mm256_add_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            Avx(unsafe { _mm256_sub_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            Avx(unsafe { _mm256_mul_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn div(self, o: Self) -> Self {
            Avx(unsafe { _mm256_div_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn sqrt(self) -> Self {
            Avx(unsafe { _mm256_sqrt_ps(self.0) })
        }
        #[inline(always)]
        fn lt(self, o: Self) -> Self {
            Avx(unsafe { _mm256_cmp_ps::<_CMP_LT_OQ>(self.0, o.0) })
        }
        #[inline(always)]
        fn and(self, o: Self) -> Self {
            Avx(unsafe { _mm256_and_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn andnot(self, o: Self) -> Self {
            Avx(unsafe { _mm256_andnot_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn or(self, o: Self) -> Self {
            Avx(unsafe { _mm256_or_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn to_array(self) -> [f32; LANES] {
            let mut a = [0.0f32; LANES];
            unsafe { _mm256_storeu_ps(a.as_mut_ptr(), self.0) };
            a
        }
    }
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
    #[inline(always)]
    fn at(nb: &Near, c: usize) -> Chunk<V> {
        Chunk {
            dx: V::load(&nb.dx, c),
            dy: V::load(&nb.dy, c),
            dz: V::load(&nb.dz, c),
            d2: V::load(&nb.d2, c),
            nx: V::load(&nb.nx, c),
            ny: V::load(&nb.ny, c),
            nz: V::load(&nb.nz, c),
            irho: V::load(&nb.irho, c),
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

/// Runs through the AVX2 build when the CPU has it, else the portable one.
macro_rules! dispatch {
    ($avx2:ident, $portable:expr, $($arg:expr),*) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { $avx2($($arg),*) };
            }
        }
        $portable($($arg),*)
    }};
}

/// The sums of the weighted plane fit (Algorithm 1) over the front-facing neighbours
/// (`n_j·n0 > 0`) with eq 3's unnormalized weights `w = K/ρ`, in the tangent frame
/// `(t1, t2, n0)` with offsets scaled by `inv_r`: `[Σw uu, Σw uv, Σw u, Σw vv, Σw v, Σw,
/// Σw hu, Σw hv, Σw h]` and the number of neighbours weighed.
pub fn fit_sums(
    nb: &Near,
    n0: &Vec3,
    t: (&Vec3, &Vec3),
    inv_r: f32,
    delta: f32,
) -> ([f32; 9], u32) {
    dispatch!(
        fit_sums_avx2,
        fit_lanes::<Portable>,
        nb,
        n0,
        t,
        inv_r,
        delta
    )
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn fit_sums_avx2(
    nb: &Near,
    n0: &Vec3,
    t: (&Vec3, &Vec3),
    inv_r: f32,
    delta: f32,
) -> ([f32; 9], u32) {
    fit_lanes::<Avx>(nb, n0, t, inv_r, delta)
}

#[inline(always)]
fn fit_lanes<V: Lanes>(
    nb: &Near,
    n0: &Vec3,
    t: (&Vec3, &Vec3),
    inv_r: f32,
    delta: f32,
) -> ([f32; 9], u32) {
    let (t1, t2) = (t.0 * inv_r, t.1 * inv_r);
    let n0r = n0 * inv_r;
    let (r2, inv_delta) = (nb.r2, 1.0 / delta);
    let mut acc = [V::splat(0.0); 9];
    let mut cnt = V::splat(0.0);
    for c in (0..nb.padded()).step_by(LANES) {
        let ch = Chunk::<V>::at(nb, c);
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

/// `Σ w n_j` and `Σ w` over the neighbours facing `nf` (`n_j·nf > 0`), `w = K/ρ` (eq 3,
/// unnormalized): the normal average of Algorithm 1.
pub fn normal_average(nb: &Near, nf: &Vec3, delta: f32) -> (Vec3, f32) {
    dispatch!(average_avx2, average_lanes::<Portable>, nb, nf, delta)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn average_avx2(nb: &Near, nf: &Vec3, delta: f32) -> (Vec3, f32) {
    average_lanes::<Avx>(nb, nf, delta)
}

#[inline(always)]
fn average_lanes<V: Lanes>(nb: &Near, nf: &Vec3, delta: f32) -> (Vec3, f32) {
    let (r2, inv_delta) = (nb.r2, 1.0 / delta);
    let [mut ax, mut ay, mut az, mut aw] = [V::splat(0.0); 4];
    for c in (0..nb.padded()).step_by(LANES) {
        let ch = Chunk::<V>::at(nb, c);
        let w = ch.weights(nf, r2, inv_delta);
        ax = ax.add(w.mul(ch.nx));
        ay = ay.add(w.mul(ch.ny));
        az = az.add(w.mul(ch.nz));
        aw = aw.add(w);
    }
    (Vec3::new(ax.sum(), ay.sum(), az.sum()), aw.sum())
}

/// `Σ K(|x_j − p|)` over the neighbourhood (eq 2's density at the query point).
pub fn density(nb: &Near, delta: f32) -> f32 {
    dispatch!(density_avx2, density_lanes::<Portable>, nb, delta)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn density_avx2(nb: &Near, delta: f32) -> f32 {
    density_lanes::<Avx>(nb, delta)
}

#[inline(always)]
fn density_lanes<V: Lanes>(nb: &Near, delta: f32) -> f32 {
    let (r2, inv_delta) = (nb.r2, 1.0 / delta);
    let mut acc = V::splat(0.0);
    for c in (0..nb.padded()).step_by(LANES) {
        let ch = Chunk::<V>::at(nb, c);
        let (k, inside) = ch.kernel(r2, inv_delta);
        acc = acc.add(k.and(inside));
    }
    acc.sum()
}

/// The normal regularization's sums (eqs 10–11) over the neighbourhood of a point with normal
/// `n`: `Σ w·offset_j` and `Σ w` with eq 3's weights `w = K/ρ`, where `offset_j` is the
/// distance along `n` to the circle through both points orthogonal to `n` and to `n*_j` (`n_j`
/// projected onto the plane of `n` and `x_j − x_i`); pairs whose `n*_j` faces away are left
/// out. See [`crate::surface::regularize`].
pub fn normal_offset_sums(nb: &Near, n: &Vec3, delta: f32) -> (f32, f32) {
    dispatch!(offset_avx2, offset_lanes::<Portable>, nb, n, delta)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn offset_avx2(nb: &Near, n: &Vec3, delta: f32) -> (f32, f32) {
    offset_lanes::<Avx>(nb, n, delta)
}

#[inline(always)]
fn offset_lanes<V: Lanes>(nb: &Near, n: &Vec3, delta: f32) -> (f32, f32) {
    let (r2, inv_delta) = (nb.r2, 1.0 / delta);
    let (nx, ny, nz) = (V::splat(n.x), V::splat(n.y), V::splat(n.z));
    let (tiny, zero) = (V::splat(1e-24), V::splat(0.0));
    let (mut swo, mut sw) = (zero, zero);
    for c in (0..nb.padded()).step_by(LANES) {
        let ch = Chunk::<V>::at(nb, c);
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

/// The tangent regularization's sums (eq 12) over the neighbourhood of a point with normal
/// `n`: `Σ w T(x_i − x_j)` (T: the unit tangential part, zero when it vanishes), `Σ w` and the
/// number of neighbours weighed, over the neighbours facing `n` with eq 3's weights `w = K/ρ`.
pub fn tangent_sums(nb: &Near, n: &Vec3, delta: f32) -> (Vec3, f32, u32) {
    dispatch!(tangent_avx2, tangent_lanes::<Portable>, nb, n, delta)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn tangent_avx2(nb: &Near, n: &Vec3, delta: f32) -> (Vec3, f32, u32) {
    tangent_lanes::<Avx>(nb, n, delta)
}

#[inline(always)]
fn tangent_lanes<V: Lanes>(nb: &Near, n: &Vec3, delta: f32) -> (Vec3, f32, u32) {
    let (r2, inv_delta) = (nb.r2, 1.0 / delta);
    let (nx, ny, nz) = (V::splat(n.x), V::splat(n.y), V::splat(n.z));
    let zero = V::splat(0.0);
    let [mut ax, mut ay, mut az, mut aw, mut cnt] = [zero; 5];
    for c in (0..nb.padded()).step_by(LANES) {
        let ch = Chunk::<V>::at(nb, c);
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

    /// A neighbourhood of `m` entries around the origin (some beyond the radius `r`, some
    /// facing away, some without density), normals near +y.
    fn hood(m: usize, r: f32, seed: u32) -> Near {
        let mut s = seed;
        let mut rnd = || {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
        };
        let mut nb = Near::default();
        nb.start(r * r, m);
        let (mut pos, mut nrm, mut irho) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..m {
            pos.push(Vec3::new(rnd(), 0.3 * rnd(), rnd()) * (1.2 * r));
            nrm.push(
                Vec3::new(
                    0.4 * rnd(),
                    1.0 - 0.2 * (k % 7 == 0) as u8 as f32 * 8.0,
                    0.4 * rnd(),
                )
                .normalize(),
            );
            irho.push(if k % 11 == 3 { 0.0 } else { 0.2 + 0.1 * rnd() });
        }
        let entries: Vec<u32> = (0..m as u32).collect();
        nb.extend(&entries, &Vec3::zeros(), &pos, &nrm, &irho);
        nb.finish();
        nb
    }

    #[test]
    fn avx2_and_portable_lanes_give_the_same_bits() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            let n = Vec3::new(0.1, 1.0, -0.05).normalize();
            let (t1, t2) = crate::surface::tangent_frame(&n);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            for (m, seed) in [(0, 1), (5, 2), (8, 3), (29, 4), (64, 5)] {
                let nb = hood(m, 0.5, seed);
                // SAFETY (each call): the CPU supports AVX2, checked above.
                let (a, ca) = unsafe { fit_sums_avx2(&nb, &n, (&t1, &t2), 2.0, 0.5) };
                let (b, cb) = fit_lanes::<Portable>(&nb, &n, (&t1, &t2), 2.0, 0.5);
                assert_eq!((bits(&a), ca), (bits(&b), cb));
                let (a, wa) = unsafe { average_avx2(&nb, &n, 0.5) };
                let (b, wb) = average_lanes::<Portable>(&nb, &n, 0.5);
                assert_eq!(bits(&[a.x, a.y, a.z, wa]), bits(&[b.x, b.y, b.z, wb]));
                let a = unsafe { density_avx2(&nb, 0.5) };
                assert_eq!(a.to_bits(), density_lanes::<Portable>(&nb, 0.5).to_bits());
                let (a, wa) = unsafe { offset_avx2(&nb, &n, 0.5) };
                let (b, wb) = offset_lanes::<Portable>(&nb, &n, 0.5);
                assert_eq!(bits(&[a, wa]), bits(&[b, wb]));
                let (a, wa, ca) = unsafe { tangent_avx2(&nb, &n, 0.5) };
                let (b, wb, cb) = tangent_lanes::<Portable>(&nb, &n, 0.5);
                assert_eq!(
                    (bits(&[a.x, a.y, a.z, wa]), ca),
                    (bits(&[b.x, b.y, b.z, wb]), cb)
                );
            }
        }
    }

    /// The lane sums against a plain loop over the same entries (to f32 rounding).
    #[test]
    fn lane_sums_match_a_plain_loop() {
        let (r, n) = (0.5f32, Vec3::new(0.1, 1.0, -0.05).normalize());
        let nb = hood(37, r, 9);
        let (mut w_sum, mut rho, mut avg, mut cnt, mut tan) =
            (0.0f32, 0.0f32, Vec3::zeros(), 0, Vec3::zeros());
        for k in 0..nb.len() {
            let d = Vec3::new(nb.dx[k], nb.dy[k], nb.dz[k]);
            let nj = Vec3::new(nb.nx[k], nb.ny[k], nb.nz[k]);
            if nb.d2[k] >= nb.r2 {
                continue;
            }
            let kw = crate::kernel::tri(d.norm(), r);
            rho += kw;
            if nj.dot(&n) > 0.0 && kw > 0.0 && nb.irho[k] > 0.0 {
                let w = kw * nb.irho[k];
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
        assert!((density(&nb, r) - rho).abs() < 1e-5);
        let (a, w) = normal_average(&nb, &n, r);
        assert!((w - w_sum).abs() < 1e-5 && (a - avg).norm() < 1e-5);
        let (t, w, c) = tangent_sums(&nb, &n, r);
        assert!((w - w_sum).abs() < 1e-5 && (t - tan).norm() < 1e-5 && c == cnt as u32);
    }
}
