//! Sets of grid cells within a box, for the per-frame "which cells hold something, and what
//! lies near them" tests (coverage of new liquid, the coarse particles kept near the surface).
//!
//! A [`CellSet`] holds cells of one box only: inserting a cell outside it does nothing and
//! asking for one outside it answers false. When the box is small next to the number of
//! things placed in it (a liquid's bounding box in λc cells: a few per particle at most) the
//! set is a flag per cell of the box, filled and dilated without hashing; a box that would
//! take too many cells (a few stray particles far away make it huge) is backed by a hash set
//! instead. Both answer every query the same way, so callers never see which one they got.

use crate::math::floor_i32;
use crate::math::Vec3;
use rayon::prelude::*;
use rustc_hash::FxHashSet;
use std::sync::atomic::{AtomicBool, Ordering};

/// The cell of `p` for cells of size `1 / inv` (cells are absolute: `floor(p · inv)`).
#[inline]
pub(crate) fn cell_of(p: &Vec3, inv: f32) -> [i32; 3] {
    // Saturating float→int casts keep far-away (but finite) points from overflowing.
    [
        floor_i32(p.x * inv),
        floor_i32(p.y * inv),
        floor_i32(p.z * inv),
    ]
}

/// A box of cells, `lo..=hi` in each axis (empty when some `lo > hi`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct CellBox {
    pub(crate) lo: [i32; 3],
    pub(crate) hi: [i32; 3],
}

impl CellBox {
    /// The smallest box holding the cells (of size `1/inv`) of `points` (empty without).
    pub(crate) fn around(points: &[Vec3], inv: f32) -> CellBox {
        let empty = CellBox {
            lo: [i32::MAX; 3],
            hi: [i32::MIN; 3],
        };
        points
            .par_chunks(1 << 14)
            .map(|ps| {
                let mut b = empty;
                for p in ps {
                    let c = cell_of(p, inv);
                    b.lo = [0, 1, 2].map(|a| b.lo[a].min(c[a]));
                    b.hi = [0, 1, 2].map(|a| b.hi[a].max(c[a]));
                }
                b
            })
            .reduce(
                || empty,
                |a, b| CellBox {
                    lo: [0, 1, 2].map(|k| a.lo[k].min(b.lo[k])),
                    hi: [0, 1, 2].map(|k| a.hi[k].max(b.hi[k])),
                },
            )
    }

    /// The box grown by `r` cells on every side (saturating).
    pub(crate) fn grown(&self, r: i32) -> CellBox {
        if self.is_empty() {
            return *self;
        }
        CellBox {
            lo: self.lo.map(|v| v.saturating_sub(r)),
            hi: self.hi.map(|v| v.saturating_add(r)),
        }
    }

    /// True when the box holds no cell.
    pub(crate) fn is_empty(&self) -> bool {
        (0..3).any(|a| self.lo[a] > self.hi[a])
    }

    /// Number of cells in the box.
    pub(crate) fn volume(&self) -> u64 {
        if self.is_empty() {
            return 0;
        }
        (0..3)
            .map(|a| (self.hi[a] as i64 - self.lo[a] as i64 + 1) as u64)
            .fold(1u64, |v, d| v.saturating_mul(d))
    }

    /// Whether cell `c` lies in the box.
    #[inline]
    pub(crate) fn contains(&self, c: &[i32; 3]) -> bool {
        (0..3).all(|a| c[a] >= self.lo[a] && c[a] <= self.hi[a])
    }
}

/// Boxes of up to this many cells per expected member (and at least `DENSE_MIN` cells) are
/// stored as one flag per cell.
const DENSE_PER_MEMBER: u64 = 8;
const DENSE_MIN: u64 = 1 << 16;

/// The largest box (in cells) stored as flags for about `members` members.
fn dense_limit(members: usize) -> u64 {
    (members as u64)
        .saturating_mul(DENSE_PER_MEMBER)
        .max(DENSE_MIN)
}

/// A set of cells of one box (see the module documentation).
#[derive(Clone, Debug)]
pub(crate) struct CellSet {
    bounds: CellBox,
    repr: Repr,
}

#[derive(Clone, Debug)]
enum Repr {
    /// One flag per cell of the box, x fastest.
    Dense {
        dims: [usize; 3],
        flags: Vec<bool>,
    },
    Hashed(FxHashSet<[i32; 3]>),
}

impl CellSet {
    /// An empty set over `bounds`, sized for about `members` cells.
    pub(crate) fn new(bounds: CellBox, members: usize) -> CellSet {
        CellSet::with_limit(bounds, members, dense_limit(members))
    }

    /// As [`CellSet::new`], flags per cell only when the box has at most `limit` cells.
    fn with_limit(bounds: CellBox, members: usize, limit: u64) -> CellSet {
        let volume = bounds.volume();
        let repr = if volume <= limit {
            let dims = [0, 1, 2].map(|a| {
                if bounds.is_empty() {
                    0
                } else {
                    (bounds.hi[a] as i64 - bounds.lo[a] as i64 + 1) as usize
                }
            });
            Repr::Dense {
                dims,
                flags: vec![false; volume as usize],
            }
        } else {
            let mut h = FxHashSet::default();
            h.reserve(members);
            Repr::Hashed(h)
        };
        CellSet { bounds, repr }
    }

    /// The cells (of size `1/inv`) of `points` that lie in `bounds`.
    pub(crate) fn of_points(points: &[Vec3], inv: f32, bounds: CellBox) -> CellSet {
        CellSet::of_points_limited(points, inv, bounds, None)
    }

    fn of_points_limited(
        points: &[Vec3],
        inv: f32,
        bounds: CellBox,
        limit: Option<u64>,
    ) -> CellSet {
        let limit = limit.unwrap_or_else(|| dense_limit(points.len()));
        let mut set = CellSet::with_limit(bounds, points.len(), limit);
        match &mut set.repr {
            Repr::Dense { dims, flags } => {
                let shared: Vec<AtomicBool> =
                    (0..flags.len()).map(|_| AtomicBool::new(false)).collect();
                let (b, d) = (bounds, *dims);
                points.par_iter().for_each(|p| {
                    let c = cell_of(p, inv);
                    if b.contains(&c) {
                        shared[dense_index(&b, &d, &c)].store(true, Ordering::Relaxed);
                    }
                });
                *flags = shared.into_iter().map(AtomicBool::into_inner).collect();
            }
            Repr::Hashed(h) => {
                *h = points
                    .par_chunks(1 << 16)
                    .map(|ps| {
                        ps.iter()
                            .map(|p| cell_of(p, inv))
                            .filter(|c| bounds.contains(c))
                            .collect::<FxHashSet<_>>()
                    })
                    .reduce(FxHashSet::default, |a, b| {
                        let (mut big, small) = if a.len() >= b.len() { (a, b) } else { (b, a) };
                        big.extend(small);
                        big
                    });
            }
        }
        set
    }

    /// Adds cell `c` (nothing when it lies outside the box).
    #[inline]
    pub(crate) fn insert(&mut self, c: [i32; 3]) {
        if !self.bounds.contains(&c) {
            return;
        }
        match &mut self.repr {
            Repr::Dense { dims, flags } => flags[dense_index(&self.bounds, dims, &c)] = true,
            Repr::Hashed(h) => {
                h.insert(c);
            }
        }
    }

    /// Whether cell `c` is in the set (false outside the box).
    #[inline]
    pub(crate) fn contains(&self, c: &[i32; 3]) -> bool {
        if !self.bounds.contains(c) {
            return false;
        }
        match &self.repr {
            Repr::Dense { dims, flags } => flags[dense_index(&self.bounds, dims, c)],
            Repr::Hashed(h) => h.contains(c),
        }
    }

    /// The cells in the set (in no particular order).
    pub(crate) fn cells(&self) -> Vec<[i32; 3]> {
        match &self.repr {
            Repr::Dense { dims, flags } => {
                let lo = self.bounds.lo;
                flags
                    .iter()
                    .enumerate()
                    .filter(|(_, &f)| f)
                    .map(|(k, _)| {
                        let x = k % dims[0];
                        let y = (k / dims[0]) % dims[1];
                        let z = k / (dims[0] * dims[1]);
                        [lo[0] + x as i32, lo[1] + y as i32, lo[2] + z as i32]
                    })
                    .collect()
            }
            Repr::Hashed(h) => h.iter().copied().collect(),
        }
    }

    /// Every cell within `r` cells of a member in each axis (a cube of side `2r + 1` around
    /// each), clipped to the box. Done one axis at a time.
    pub(crate) fn dilated(&self, r: i32) -> CellSet {
        let r = r.max(0);
        match &self.repr {
            Repr::Dense { dims, flags } => {
                let mut cur = flags.clone();
                let strides = [1, dims[0], dims[0] * dims[1]];
                for axis in 0..3 {
                    let (n, stride) = (dims[axis], strides[axis]);
                    let src = cur;
                    let mut out = vec![false; src.len()];
                    // Lines along `axis`: a running count of members within ±r.
                    let lines: Vec<usize> =
                        (0..src.len()).filter(|&k| (k / stride) % n == 0).collect();
                    let rr = r as usize;
                    for &base in &lines {
                        let at = |i: usize| src[base + i * stride] as usize;
                        let mut count = (0..=rr.min(n - 1)).map(at).sum::<usize>();
                        for i in 0..n {
                            out[base + i * stride] = count > 0;
                            if i + rr + 1 < n {
                                count += at(i + rr + 1);
                            }
                            if i >= rr {
                                count -= at(i - rr);
                            }
                        }
                    }
                    cur = out;
                }
                CellSet {
                    bounds: self.bounds,
                    repr: Repr::Dense {
                        dims: *dims,
                        flags: cur,
                    },
                }
            }
            Repr::Hashed(h) => {
                let mut cur = h.clone();
                for axis in 0..3 {
                    let mut grown = FxHashSet::default();
                    grown.reserve(cur.len() * 2);
                    for c in &cur {
                        for d in -r..=r {
                            let mut n = *c;
                            n[axis] = n[axis].saturating_add(d);
                            if self.bounds.contains(&n) {
                                grown.insert(n);
                            }
                        }
                    }
                    cur = grown;
                }
                CellSet {
                    bounds: self.bounds,
                    repr: Repr::Hashed(cur),
                }
            }
        }
    }

    /// Whether the set is backed by one flag per cell (for tests).
    #[cfg(test)]
    fn is_dense(&self) -> bool {
        matches!(self.repr, Repr::Dense { .. })
    }
}

#[inline]
fn dense_index(b: &CellBox, dims: &[usize; 3], c: &[i32; 3]) -> usize {
    let x = (c[0] as i64 - b.lo[0] as i64) as usize;
    let y = (c[1] as i64 - b.lo[1] as i64) as usize;
    let z = (c[2] as i64 - b.lo[2] as i64) as usize;
    (z * dims[1] + y) * dims[0] + x
}

#[cfg(test)]
mod tests {
    use super::*;

    fn points(n: usize, seed: u32) -> Vec<Vec3> {
        let mut r = crate::hash::TestRng::new(seed.into());
        let mut next = move || r.unit();
        (0..n)
            .map(|_| Vec3::new(next() * 9.0 - 3.0, next() * 5.0, next() * 7.0 - 6.0))
            .collect()
    }

    /// The dilation written out cell by cell, for comparison.
    fn dilated_by_hand(set: &FxHashSet<[i32; 3]>, r: i32, b: &CellBox) -> FxHashSet<[i32; 3]> {
        let mut out = FxHashSet::default();
        for c in set {
            for dz in -r..=r {
                for dy in -r..=r {
                    for dx in -r..=r {
                        let n = [c[0] + dx, c[1] + dy, c[2] + dz];
                        if b.contains(&n) {
                            out.insert(n);
                        }
                    }
                }
            }
        }
        out
    }

    #[test]
    fn flags_and_hash_give_the_same_sets() {
        let pts = points(300, 7);
        let inv = 1.0 / 0.7;
        let b = CellBox::around(&pts, inv).grown(1);
        let dense = CellSet::of_points(&pts, inv, b);
        let hashed = CellSet::of_points_limited(&pts, inv, b, Some(0));
        assert!(dense.is_dense() && !hashed.is_dense());
        let truth: FxHashSet<[i32; 3]> = pts.iter().map(|p| cell_of(p, inv)).collect();
        for set in [&dense, &hashed] {
            let got: FxHashSet<[i32; 3]> = set.cells().into_iter().collect();
            assert_eq!(got, truth);
            for r in [1, 2] {
                let d: FxHashSet<[i32; 3]> = set.dilated(r).cells().into_iter().collect();
                assert_eq!(d, dilated_by_hand(&truth, r, &b), "r = {r}");
            }
        }
        // Queries inside and outside the box.
        for z in b.lo[2] - 2..=b.hi[2] + 2 {
            for y in b.lo[1] - 2..=b.hi[1] + 2 {
                for x in b.lo[0] - 2..=b.hi[0] + 2 {
                    let c = [x, y, z];
                    assert_eq!(dense.contains(&c), truth.contains(&c));
                    assert_eq!(hashed.contains(&c), truth.contains(&c));
                }
            }
        }
    }

    #[test]
    fn cells_outside_the_box_are_dropped() {
        let b = CellBox {
            lo: [0, 0, 0],
            hi: [3, 3, 3],
        };
        for mut s in [CellSet::new(b, 4), CellSet::with_limit(b, 4, 0)] {
            s.insert([4, 0, 0]);
            s.insert([-1, 2, 2]);
            s.insert([3, 3, 3]);
            assert_eq!(s.cells(), vec![[3, 3, 3]]);
            assert!(!s.contains(&[4, 0, 0]));
            let d: FxHashSet<[i32; 3]> = s.dilated(1).cells().into_iter().collect();
            assert_eq!(d.len(), 8, "clipped to the box");
        }
    }

    #[test]
    fn a_huge_box_is_hashed_and_far_cells_are_safe() {
        let pts = vec![Vec3::new(-1e30, 0.0, 0.0), Vec3::new(1e30, 1e30, -1e30)];
        let b = CellBox::around(&pts, 1.0).grown(3);
        assert_eq!(b.lo[0], i32::MIN);
        let s = CellSet::of_points(&pts, 1.0, b);
        assert!(!s.is_dense());
        assert_eq!(s.cells().len(), 2);
        // x = MIN saturates (2 × 3 × 3 cells), the other point sits in a corner (2 × 2 × 2).
        assert_eq!(s.dilated(1).cells().len(), 18 + 8);
        let empty = CellBox::around(&[], 1.0);
        assert!(empty.is_empty() && empty.grown(2).is_empty());
        assert!(CellSet::of_points(&[], 1.0, empty).cells().is_empty());
    }
}
