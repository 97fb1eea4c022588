//! The surface points: positions, normals and wave state per point, structure of arrays.

use super::flags::retain_flagged;
use crate::math::Vec3;
use rayon::prelude::*;

/// The surface points and their per-point state, structure of arrays.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct SurfacePoints {
    /// Rest positions x.
    pub(crate) x: Vec<Vec3>,
    /// Normals n.
    pub(crate) n: Vec<Vec3>,
    /// Displayed wave height d.
    pub(crate) d: Vec<f32>,
    /// Wave velocity v.
    pub(crate) v: Vec<f32>,
    /// Oscillator amplitude a.
    pub(crate) a: Vec<f32>,
    /// Curvature of eq 13 (signed, world units).
    pub(crate) c: Vec<f32>,
    /// Art-direction mask sampled from the coarse particles (1 without a mask).
    pub(crate) mask: Vec<f32>,
    /// Stable ids.
    pub(crate) id: Vec<u64>,
    /// The band level φ the point keeps from frame to frame (see
    /// [`band::hold_levels`]): set at the end of its first frame, inherited at birth; NaN
    /// until then.
    pub(crate) level: Vec<f32>,
}

impl SurfacePoints {
    /// Number of points.
    pub(crate) fn len(&self) -> usize {
        self.x.len()
    }

    /// True when there is no point.
    pub(crate) fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Room for `more` points in every array, exactly (points born one by one would grow the
    /// arrays by doubling: up to twice their memory for the rest of the run).
    pub(crate) fn reserve_exact(&mut self, more: usize) {
        self.x.reserve_exact(more);
        self.n.reserve_exact(more);
        self.d.reserve_exact(more);
        self.v.reserve_exact(more);
        self.a.reserve_exact(more);
        self.c.reserve_exact(more);
        self.mask.reserve_exact(more);
        self.id.reserve_exact(more);
        self.level.reserve_exact(more);
    }

    /// Appends a point.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn push(
        &mut self,
        x: Vec3,
        n: Vec3,
        (d, v, a): (f32, f32, f32),
        mask: f32,
        id: u64,
        level: f32,
    ) {
        self.x.push(x);
        self.n.push(n);
        self.d.push(d);
        self.v.push(v);
        self.a.push(a);
        self.c.push(0.0);
        self.mask.push(mask);
        self.id.push(id);
        self.level.push(level);
    }

    /// Reorders the points along a Morton (Z-order) curve of cells of size `cell`, ties by
    /// id, so that neighbours in space are neighbours in memory. Deterministic; ids and all
    /// results are unaffected (every pass that depends on an order uses the ids).
    pub(crate) fn sort_spatially(&mut self, cell: f32) {
        if self.len() < 2 || cell.is_nan() || cell <= 0.0 {
            return;
        }
        let lo = self.x.iter().fold(Vec3::repeat(f32::MAX), |a, p| a.inf(p));
        let inv = 1.0 / cell;
        let spread = |v: u32| -> u64 {
            // 21 bits → every third bit of a u64.
            let mut x = (v as u64) & 0x1f_ffff;
            x = (x | x << 32) & 0x1f00000000ffff;
            x = (x | x << 16) & 0x1f0000ff0000ff;
            x = (x | x << 8) & 0x100f00f00f00f00f;
            x = (x | x << 4) & 0x10c30c30c30c30c3;
            (x | x << 2) & 0x1249249249249249
        };
        let mut keyed: Vec<(u64, u64, u32)> = self
            .x
            .par_iter()
            .zip(self.id.par_iter())
            .enumerate()
            .map(|(i, (p, &id))| {
                let c = (p - lo) * inv;
                let q = |v: f32| (v.max(0.0) as u64).min(0x1f_ffff) as u32;
                let k = spread(q(c.x)) | spread(q(c.y)) << 1 | spread(q(c.z)) << 2;
                (k, id, i as u32)
            })
            .collect();
        keyed.par_sort_unstable();
        if keyed.iter().enumerate().all(|(k, e)| e.2 as usize == k) {
            return;
        }
        fn permute<T: Copy>(v: &mut Vec<T>, keyed: &[(u64, u64, u32)]) {
            *v = keyed.iter().map(|e| v[e.2 as usize]).collect();
        }
        permute(&mut self.x, &keyed);
        permute(&mut self.n, &keyed);
        permute(&mut self.d, &keyed);
        permute(&mut self.v, &keyed);
        permute(&mut self.a, &keyed);
        permute(&mut self.c, &keyed);
        permute(&mut self.mask, &keyed);
        permute(&mut self.id, &keyed);
        permute(&mut self.level, &keyed);
    }

    /// Keeps the points whose flag is true (order preserved).
    pub(crate) fn retain(&mut self, keep: &[bool]) {
        debug_assert_eq!(keep.len(), self.len());
        // One array per task (each is compacted in place, serially).
        let SurfacePoints {
            x,
            n,
            d,
            v,
            a,
            c,
            mask,
            id,
            level,
        } = self;
        rayon::scope(|s| {
            s.spawn(|_| retain_flagged(x, keep));
            s.spawn(|_| retain_flagged(n, keep));
            s.spawn(|_| retain_flagged(d, keep));
            s.spawn(|_| retain_flagged(v, keep));
            s.spawn(|_| retain_flagged(a, keep));
            s.spawn(|_| retain_flagged(c, keep));
            s.spawn(|_| retain_flagged(mask, keep));
            s.spawn(|_| retain_flagged(id, keep));
            s.spawn(|_| retain_flagged(level, keep));
        });
    }
}
