//! The staggered MAC grid: geometry, face-velocity arrays, trilinear sampling, the
//! particle-to-grid transfer (per-face gathering over sorted bins, no atomics) and velocity
//! extrapolation.
//!
//! Cell `(i, j, k)` spans `origin + dx·[i, i+1] × [j, j+1] × [k, k+1]`. Component `a` of the
//! velocity lives on the faces normal to axis `a`: face `(i, j, k)` of component 0 sits at
//! `origin + dx·(i, j + ½, k + ½)`, so the face grid of component `a` has `n[a] + 1` samples
//! along `a` and `n[b]` along the other axes.

use crate::math::Vec3;
use rayon::prelude::*;

/// Three face arrays, one per velocity component.
pub(crate) type Faces = [Vec<f32>; 3];

/// Geometry of the grid.
#[derive(Clone, Debug)]
pub(crate) struct Mac {
    pub origin: Vec3,
    pub dx: f32,
    pub n: [usize; 3],
}

/// Bins of a counting sort: the items of bin `b` are `order[start[b]..start[b + 1]]`.
pub(crate) struct Bins {
    pub start: Vec<u32>,
    pub order: Vec<u32>,
}

impl Bins {
    /// Stable counting sort of `keys` into `nbins` bins (deterministic whatever the threads:
    /// the grid's counting sort).
    pub fn sort(keys: &[u32], nbins: usize) -> Bins {
        let (start, order) = crate::grid::counting_sort(keys, nbins);
        Bins { start, order }
    }

    /// The items of bin `b`.
    #[inline]
    pub fn items(&self, b: usize) -> &[u32] {
        &self.order[self.start[b] as usize..self.start[b + 1] as usize]
    }

    /// Number of items in bin `b`.
    #[inline]
    pub fn count(&self, b: usize) -> usize {
        (self.start[b + 1] - self.start[b]) as usize
    }
}

impl Mac {
    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.n[0] * self.n[1] * self.n[2]
    }

    /// Linear index of cell `(i, j, k)`.
    #[inline]
    pub fn cell(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.n[0] * (j + self.n[1] * k)
    }

    /// `(i, j, k)` of a linear cell index.
    #[inline]
    pub fn cell_ijk(&self, c: usize) -> [usize; 3] {
        [
            c % self.n[0],
            (c / self.n[0]) % self.n[1],
            c / (self.n[0] * self.n[1]),
        ]
    }

    /// Centre of cell `c`.
    #[inline]
    pub fn cell_center(&self, c: usize) -> Vec3 {
        let [i, j, k] = self.cell_ijk(c);
        self.origin + Vec3::new(i as f32 + 0.5, j as f32 + 0.5, k as f32 + 0.5) * self.dx
    }

    /// The cell containing `p` (clamped into the grid).
    #[inline]
    pub fn cell_of(&self, p: &Vec3) -> usize {
        let mut ijk = [0usize; 3];
        for a in 0..3 {
            // Truncation is the floor for s ≥ 0 (and cheaper than libm's floorf).
            let s = ((p[a] - self.origin[a]) / self.dx).max(0.0);
            ijk[a] = (s as usize).min(self.n[a] - 1);
        }
        self.cell(ijk[0], ijk[1], ijk[2])
    }

    /// Dimensions of the face grid of component `a`.
    #[inline]
    pub fn face_dims(&self, a: usize) -> [usize; 3] {
        let mut d = self.n;
        d[a] += 1;
        d
    }

    /// Number of faces of component `a`.
    pub fn face_count(&self, a: usize) -> usize {
        let d = self.face_dims(a);
        d[0] * d[1] * d[2]
    }

    /// Linear index of face `(i, j, k)` of component `a`.
    #[inline]
    pub fn face(&self, a: usize, i: usize, j: usize, k: usize) -> usize {
        let d = self.face_dims(a);
        i + d[0] * (j + d[1] * k)
    }

    /// `(i, j, k)` of a linear face index of component `a`.
    #[inline]
    pub fn face_ijk(&self, a: usize, f: usize) -> [usize; 3] {
        let d = self.face_dims(a);
        [f % d[0], (f / d[0]) % d[1], f / (d[0] * d[1])]
    }

    /// Zeroed face arrays.
    pub fn zero_faces(&self) -> Faces {
        [
            vec![0.0; self.face_count(0)],
            vec![0.0; self.face_count(1)],
            vec![0.0; self.face_count(2)],
        ]
    }

    /// Base sample and fractions of `p` in the face grid of component `a`: the 8 samples
    /// `base + {0,1}³` carry the trilinear weights `Π (1 − f)` / `Π f`. Outside the grid the
    /// base is clamped and the fractions are clamped to [0, 1] (constant extension).
    #[inline]
    pub fn stagger(&self, a: usize, p: &Vec3) -> ([usize; 3], [f32; 3]) {
        let mut off = [0.5f32; 3];
        off[a] = 0.0;
        self.lattice(self.face_dims(a), off, p)
    }

    /// Base sample and fractions of `p` in the lattice `origin + dx·(idx + off)` of
    /// dimensions `d` (every `d ≥ 2`).
    #[inline]
    fn lattice(&self, d: [usize; 3], off: [f32; 3], p: &Vec3) -> ([usize; 3], [f32; 3]) {
        let mut b = [0usize; 3];
        let mut f = [0f32; 3];
        for ax in 0..3 {
            let s = (p[ax] - self.origin[ax]) / self.dx - off[ax];
            // Truncation is the floor for s ≥ 0; below 0 the base is clamped to 0 anyway.
            let bi = (s.max(0.0) as usize).min(d[ax] - 2);
            b[ax] = bi;
            f[ax] = (s - bi as f32).clamp(0.0, 1.0);
        }
        (b, f)
    }

    /// Trilinear sample of component `a` at `p`.
    #[inline]
    pub fn sample(&self, a: usize, field: &[f32], p: &Vec3) -> f32 {
        let (base, f) = self.stencil(a, p);
        self.interp(a, field, base, &f)
    }

    #[inline]
    fn stencil(&self, a: usize, p: &Vec3) -> (usize, [f32; 3]) {
        let d = self.face_dims(a);
        let (b, f) = self.stagger(a, p);
        (b[0] + d[0] * (b[1] + d[1] * b[2]), f)
    }

    #[inline]
    fn interp(&self, a: usize, field: &[f32], base: usize, f: &[f32; 3]) -> f32 {
        let d = self.face_dims(a);
        let (sx, sy) = (1, d[0]);
        let sz = d[0] * d[1];
        let lerp = |u: f32, v: f32, t: f32| u + (v - u) * t;
        let at = |o: usize| field[base + o];
        let c00 = lerp(at(0), at(sx), f[0]);
        let c10 = lerp(at(sy), at(sy + sx), f[0]);
        let c01 = lerp(at(sz), at(sz + sx), f[0]);
        let c11 = lerp(at(sz + sy), at(sz + sy + sx), f[0]);
        lerp(lerp(c00, c10, f[1]), lerp(c01, c11, f[1]), f[2])
    }

    /// Velocity vector at `p`.
    #[inline]
    pub fn sample_vec(&self, u: &Faces, p: &Vec3) -> Vec3 {
        Vec3::new(
            self.sample(0, &u[0], p),
            self.sample(1, &u[1], p),
            self.sample(2, &u[2], p),
        )
    }

    /// Two fields sampled at `p` with one stencil computation: `(u(p), w(p))`.
    #[inline]
    pub fn sample_vec2(&self, u: &Faces, w: &Faces, p: &Vec3) -> (Vec3, Vec3) {
        let mut a_out = Vec3::zeros();
        let mut b_out = Vec3::zeros();
        for a in 0..3 {
            let (base, f) = self.stencil(a, p);
            a_out[a] = self.interp(a, &u[a], base, &f);
            b_out[a] = self.interp(a, &w[a], base, &f);
        }
        (a_out, b_out)
    }

    /// Particle-to-grid transfer of component `a`: every face gets the trilinear-weighted
    /// average of the particle velocities around it, `valid` marks faces with a non-zero
    /// weight sum.
    pub fn p2g(&self, a: usize, pos: &[Vec3], vel: &[Vec3], out: &mut [f32], valid: &mut [u8]) {
        let mut off = [0.5f32; 3];
        off[a] = 0.0;
        let (sum, w) = self.gather(self.face_dims(a), off, pos, Some((vel, a)));
        out.par_iter_mut()
            .zip(valid.par_iter_mut())
            .zip(sum.par_iter().zip(w.par_iter()))
            .for_each(|((o, v), (s, w))| {
                if *w > 1e-9 {
                    *o = s / w;
                    *v = 1;
                } else {
                    *o = 0.0;
                    *v = 0;
                }
            });
    }

    /// Trilinear particle density at the cell centres, in particles per cell (a particle
    /// between a wall and the first cell centre gives all its weight to that centre, so the
    /// density of a uniformly filled region is the same next to walls).
    pub fn density(&self, pos: &[Vec3]) -> Vec<f32> {
        self.gather(self.n, [0.5; 3], pos, None).1
    }

    /// Scatters the trilinear weights of the particles (and weight × `value` component) onto
    /// the sample lattice `origin + dx·(idx + off)` of dimensions `d`, as a gather: particles
    /// are binned by lattice cell (counting sort), then every sample sums over the 8 lattice
    /// cells touching it in a fixed order, so the sums do not depend on the thread count.
    /// Returns (Σ w·value, Σ w).
    fn gather(
        &self,
        d: [usize; 3],
        off: [f32; 3],
        pos: &[Vec3],
        value: Option<(&[Vec3], usize)>,
    ) -> (Vec<f32>, Vec<f32>) {
        let sc = [d[0] - 1, d[1] - 1, d[2] - 1];
        let nbins = sc[0] * sc[1] * sc[2];
        let st: Vec<([usize; 3], [f32; 3])> =
            pos.par_iter().map(|p| self.lattice(d, off, p)).collect();
        let keys: Vec<u32> = st
            .par_iter()
            .map(|(b, _)| (b[0] + sc[0] * (b[1] + sc[1] * b[2])) as u32)
            .collect();
        let bins = Bins::sort(&keys, nbins);
        let row = d[0];
        let total = d[0] * d[1] * d[2];
        let mut sums = vec![0f32; total];
        let mut weights = vec![0f32; total];
        sums.par_chunks_mut(row)
            .zip(weights.par_chunks_mut(row))
            .enumerate()
            .for_each(|(r, (srow, wrow))| {
                let (j, k) = (r % d[1], r / d[1]);
                let occupied = |cj: usize, ck: usize| {
                    cj <= j && j - cj < sc[1] && ck <= k && k - ck < sc[2] && {
                        let b0 = sc[0] * ((j - cj) + sc[1] * (k - ck));
                        bins.start[b0] != bins.start[b0 + sc[0]]
                    }
                };
                if !(occupied(0, 0) || occupied(1, 0) || occupied(0, 1) || occupied(1, 1)) {
                    return;
                }
                for (i, (so, wo)) in srow.iter_mut().zip(wrow.iter_mut()).enumerate() {
                    let mut sw = 0f32;
                    let mut su = 0f32;
                    for ck in 0..2usize {
                        if ck > k || k - ck >= sc[2] {
                            continue;
                        }
                        for cj in 0..2usize {
                            if cj > j || j - cj >= sc[1] {
                                continue;
                            }
                            for ci in 0..2usize {
                                if ci > i || i - ci >= sc[0] {
                                    continue;
                                }
                                let bin = (i - ci) + sc[0] * ((j - cj) + sc[1] * (k - ck));
                                for &q in bins.items(bin) {
                                    let f = &st[q as usize].1;
                                    let wx = if ci == 0 { 1.0 - f[0] } else { f[0] };
                                    let wy = if cj == 0 { 1.0 - f[1] } else { f[1] };
                                    let wz = if ck == 0 { 1.0 - f[2] } else { f[2] };
                                    let w = wx * wy * wz;
                                    sw += w;
                                    if let Some((vals, a)) = value {
                                        su += w * vals[q as usize][a];
                                    }
                                }
                            }
                        }
                    }
                    *so = su;
                    *wo = sw;
                }
            });
        (sums, weights)
    }

    /// Extends component `a` from the `valid` faces into the others, `layers` rings deep
    /// (each new face takes the mean of its valid 6-neighbours of the previous ring; a Jacobi
    /// sweep, so the result does not depend on traversal order). Faces still invalid
    /// afterwards are set to zero.
    pub fn extrapolate(&self, a: usize, field: &mut Vec<f32>, valid: &mut Vec<u8>, layers: usize) {
        let d = self.face_dims(a);
        let row = d[0];
        let stride = [1usize, d[0], d[0] * d[1]];
        let mut next_f = field.clone();
        let mut next_v = valid.clone();
        for _ in 0..layers {
            let (old_f, old_v) = (&*field, &*valid);
            let changed = next_f
                .par_chunks_mut(row)
                .zip(next_v.par_chunks_mut(row))
                .enumerate()
                .map(|(r, (nf, nv))| {
                    let (j, k) = (r % d[1], r / d[1]);
                    let ijk_of = |i: usize| [i, j, k];
                    let mut changed = false;
                    for i in 0..row {
                        let fi = r * row + i;
                        if old_v[fi] != 0 {
                            nf[i] = old_f[fi];
                            nv[i] = 1;
                            continue;
                        }
                        let ijk = ijk_of(i);
                        let mut s = 0f32;
                        let mut c = 0u32;
                        for ax in 0..3 {
                            if ijk[ax] > 0 && old_v[fi - stride[ax]] != 0 {
                                s += old_f[fi - stride[ax]];
                                c += 1;
                            }
                            if ijk[ax] + 1 < d[ax] && old_v[fi + stride[ax]] != 0 {
                                s += old_f[fi + stride[ax]];
                                c += 1;
                            }
                        }
                        if c > 0 {
                            nf[i] = s / c as f32;
                            nv[i] = 1;
                            changed = true;
                        } else {
                            nf[i] = 0.0;
                            nv[i] = 0;
                        }
                    }
                    changed
                })
                .reduce(|| false, |x, y| x || y);
            std::mem::swap(field, &mut next_f);
            std::mem::swap(valid, &mut next_v);
            if !changed {
                break;
            }
        }
        for (f, v) in field.iter_mut().zip(valid.iter()) {
            if *v == 0 {
                *f = 0.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mac() -> Mac {
        Mac {
            origin: Vec3::new(-1.0, 0.0, 2.0),
            dx: 0.5,
            n: [4, 5, 6],
        }
    }

    #[test]
    fn counting_sort_is_stable() {
        let keys = [3u32, 1, 3, 0, 1, 3];
        let b = Bins::sort(&keys, 4);
        assert_eq!(b.order, vec![3, 1, 4, 0, 2, 5]);
        assert_eq!(b.count(2), 0);
        assert_eq!(b.items(3), &[0, 2, 5]);
    }

    #[test]
    fn sampling_reproduces_linear_fields() {
        let m = mac();
        let lin = |p: Vec3| 0.3 * p.x - 1.2 * p.y + 0.7 * p.z + 0.1;
        for a in 0..3 {
            let mut f = vec![0.0; m.face_count(a)];
            for (fi, v) in f.iter_mut().enumerate() {
                let ijk = m.face_ijk(a, fi);
                let mut p = Vec3::zeros();
                for ax in 0..3 {
                    let off = if ax == a { 0.0 } else { 0.5 };
                    p[ax] = m.origin[ax] + (ijk[ax] as f32 + off) * m.dx;
                }
                *v = lin(p);
            }
            // Strictly inside the sample lattice of every component.
            for p in [Vec3::new(-0.3, 0.9, 3.1), Vec3::new(0.6, 1.8, 4.4)] {
                assert!((m.sample(a, &f, &p) - lin(p)).abs() < 1e-5, "component {a}");
            }
        }
    }

    #[test]
    fn p2g_of_a_uniform_velocity_is_uniform_where_particles_are() {
        let m = mac();
        let pos: Vec<Vec3> = (0..200)
            .map(|i| {
                let t = i as f32 * 0.618;
                m.origin
                    + Vec3::new(
                        t.fract() * 2.0,
                        (t * 1.7).fract() * 2.5,
                        (t * 2.3).fract() * 3.0,
                    )
            })
            .collect();
        let vel = vec![Vec3::new(1.0, -2.0, 0.5); pos.len()];
        for a in 0..3 {
            let mut out = vec![0.0; m.face_count(a)];
            let mut valid = vec![0u8; m.face_count(a)];
            m.p2g(a, &pos, &vel, &mut out, &mut valid);
            assert!(valid.iter().any(|&v| v != 0));
            for (o, v) in out.iter().zip(&valid) {
                if *v != 0 {
                    assert!((o - vel[0][a]).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn extrapolation_fills_rings_and_zeroes_the_rest() {
        let m = mac();
        let mut f = vec![0.0; m.face_count(1)];
        let mut v = vec![0u8; m.face_count(1)];
        let c = m.face(1, 2, 2, 3);
        f[c] = 4.0;
        v[c] = 1;
        m.extrapolate(1, &mut f, &mut v, 1);
        assert_eq!(f[m.face(1, 2, 3, 3)], 4.0);
        assert_eq!(v[m.face(1, 2, 3, 3)], 1);
        assert_eq!(v[m.face(1, 2, 4, 3)], 0);
        assert_eq!(f[m.face(1, 3, 3, 3)], 0.0);
    }
}
