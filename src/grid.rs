//! Spatial hash grid for fixed-radius neighbour queries (no brute force anywhere).
//!
//! Points are sorted by cell in row-major order (x fastest), ties by index, so every query
//! visits neighbours in an order that depends only on the positions: results are identical
//! whatever the thread count. Compact point sets (the usual case) index their cells with a
//! dense table over the bounding box, which makes each row of cells along x one contiguous
//! slice of the sorted points; sparse sets (a few particles spread over a huge box) fall back
//! to a hash map of cells.

use crate::cells::{cell_of, CellBox, CellSet};
use crate::lanes::{LaneKernel, Lanes, LANES};
use crate::math::floor_i32;
use crate::math::Vec3;
use rayon::prelude::*;
use rustc_hash::FxHashMap;
use std::borrow::Cow;
use std::sync::atomic::{AtomicBool, Ordering};

/// Dense cell tables are used while they have at most this many cells per point (plus a
/// constant), bounding their memory to a few bytes per point.
const DENSE_CELLS_PER_POINT: usize = 4;
const DENSE_CELLS_MIN: usize = 1 << 16;

/// Side of the anchor cells of [`Grid::slots_near`], in units of the query radius.
const ANCHOR_CELL: f32 = 0.25;

/// Points whose anchor cell indices stay below this magnitude are anchored: f32 keeps 24
/// bits, so such a cell and its centre are off by at most 2¹⁷·2⁻²³ = 1/64 of the side, within
/// the anchors' margin (0.034 of the side). Points farther out (beyond 655 m from the origin
/// at λc = 1 cm) are queried themselves.
const ANCHOR_EXACT: f32 = (1 << 17) as f32;

#[derive(Clone, Debug)]
enum Index {
    /// `start[c]..start[c+1]` are the points of linear cell `c`.
    Dense { start: Vec<u32> },
    /// Occupied cells in (z, y, x) order: `cell_x[c]`, first slot `cell_start[c]` (with a
    /// sentinel), and per row (y, z) the range of its cells; a row's cells are contiguous, and
    /// so are their slots.
    Sparse {
        rows: Rows,
        cell_x: Vec<i32>,
        cell_start: Vec<u32>,
    },
}

/// The cell ranges of the rows of a sparse index.
#[derive(Clone, Debug)]
enum Rows {
    /// Every row (y, z) of the bounding box: its cells are `first[r]..first[r + 1]`. Surface
    /// point sets (a sheet through a box of cells) have few rows but many empty cells.
    Dense { first: Vec<u32> },
    /// Occupied rows only (point sets spread over a huge box).
    Hashed(FxHashMap<[i32; 2], (u32, u32)>),
}

/// A uniform grid over a point set. Queries may use any radius.
#[derive(Clone, Debug)]
pub(crate) struct Grid {
    cell: f32,
    inv_cell: f32,
    /// Lowest cell of the bounding box.
    lo: [i32; 3],
    /// Number of cells along each axis of the bounding box.
    dims: [i32; 3],
    /// Point indices sorted by cell.
    order: Vec<u32>,
    /// Coordinates in `order` (structure of arrays, for locality and vectorization).
    sx: Vec<f32>,
    sy: Vec<f32>,
    sz: Vec<f32>,
    index: Index,
}

impl Grid {
    /// Builds a grid with the given cell size (> 0) over `points` (all finite).
    pub(crate) fn build(points: &[Vec3], cell: f32) -> Grid {
        assert!(
            cell > 0.0 && cell.is_finite(),
            "grid cell size must be positive"
        );
        let inv = 1.0 / cell;
        let cells: Vec<[i32; 3]> = points.par_iter().map(|p| cell_of(p, inv)).collect();
        let (mut lo, mut hi) = cells
            .par_iter()
            .fold(
                || ([i32::MAX; 3], [i32::MIN; 3]),
                |(mut lo, mut hi), c| {
                    for k in 0..3 {
                        lo[k] = lo[k].min(c[k]);
                        hi[k] = hi[k].max(c[k]);
                    }
                    (lo, hi)
                },
            )
            .reduce(
                || ([i32::MAX; 3], [i32::MIN; 3]),
                |a, b| {
                    (
                        [a.0[0].min(b.0[0]), a.0[1].min(b.0[1]), a.0[2].min(b.0[2])],
                        [a.1[0].max(b.1[0]), a.1[1].max(b.1[1]), a.1[2].max(b.1[2])],
                    )
                },
            );
        if cells.is_empty() {
            lo = [0; 3];
            hi = [0; 3];
        }
        let dims = [
            (hi[0] as i64 - lo[0] as i64 + 1),
            (hi[1] as i64 - lo[1] as i64 + 1),
            (hi[2] as i64 - lo[2] as i64 + 1),
        ];
        let total = dims[0].saturating_mul(dims[1]).saturating_mul(dims[2]);
        let dense_ok =
            total as u128 <= (DENSE_CELLS_PER_POINT * points.len() + DENSE_CELLS_MIN) as u128;
        let dims32 = [dims[0] as i32, dims[1] as i32, dims[2] as i32];
        let (order, index) = if dense_ok {
            let n_cells = total as usize;
            let lin: Vec<u32> = cells
                .par_iter()
                .map(|c| {
                    (((c[2] - lo[2]) as usize * dims[1] as usize + (c[1] - lo[1]) as usize)
                        * dims[0] as usize
                        + (c[0] - lo[0]) as usize) as u32
                })
                .collect();
            let (start, order) = counting_sort(&lin, n_cells);
            (order, Index::Dense { start })
        } else {
            let mut keyed: Vec<([i32; 3], u32)> = cells
                .iter()
                .enumerate()
                .map(|(i, c)| ([c[2], c[1], c[0]], i as u32))
                .collect();
            keyed.par_sort_unstable();
            let n_rows = dims[1].saturating_mul(dims[2]);
            let dense_rows =
                n_rows as u128 <= (DENSE_CELLS_PER_POINT * points.len() + DENSE_CELLS_MIN) as u128;
            let mut hashed: FxHashMap<[i32; 2], (u32, u32)> = FxHashMap::default();
            // Per dense row: the number of its cells, then (prefix sums) its first cell.
            let mut first: Vec<u32> = if dense_rows {
                vec![0; n_rows as usize + 1]
            } else {
                Vec::new()
            };
            let mut cell_x = Vec::new();
            let mut cell_start = Vec::new();
            let mut s = 0usize;
            while s < keyed.len() {
                let key = keyed[s].0;
                let mut e = s + 1;
                while e < keyed.len() && keyed[e].0 == key {
                    e += 1;
                }
                let c = cell_x.len() as u32;
                cell_x.push(key[2]);
                cell_start.push(s as u32);
                if dense_rows {
                    let r =
                        (key[0] - lo[2]) as usize * dims[1] as usize + (key[1] - lo[1]) as usize;
                    first[r + 1] += 1;
                } else {
                    hashed
                        .entry([key[1], key[0]])
                        .and_modify(|r| r.1 = c + 1)
                        .or_insert((c, c + 1));
                }
                s = e;
            }
            cell_start.push(keyed.len() as u32);
            let rows = if dense_rows {
                for r in 0..n_rows as usize {
                    first[r + 1] += first[r];
                }
                Rows::Dense { first }
            } else {
                Rows::Hashed(hashed)
            };
            let order: Vec<u32> = keyed.iter().map(|k| k.1).collect();
            let index = Index::Sparse {
                rows,
                cell_x,
                cell_start,
            };
            (order, index)
        };
        let (sx, sy, sz) = soa(points, &order);
        Grid {
            cell,
            inv_cell: inv,
            lo,
            dims: dims32,
            order,
            sx,
            sy,
            sz,
            index,
        }
    }

    /// Number of points in the grid.
    pub(crate) fn len(&self) -> usize {
        self.order.len()
    }

    /// Calls `f(j, |p − x_j|²)` for every point `j` with `|p − x_j| < radius`, in a
    /// deterministic order.
    #[inline]
    pub(crate) fn for_each_within<F: FnMut(u32, f32)>(&self, p: &Vec3, radius: f32, mut f: F) {
        self.scan(p, radius, |j, d2| {
            f(j, d2);
            false
        });
    }

    /// Like [`Grid::for_each_within`], stopping as soon as `f` returns true; returns whether
    /// it did.
    #[inline]
    pub(crate) fn scan<F: FnMut(u32, f32) -> bool>(&self, p: &Vec3, radius: f32, mut f: F) -> bool {
        let r2 = radius * radius;
        self.ranges(p, radius, |s, e| {
            for k in s..e {
                let dx = self.sx[k] - p.x;
                let dy = self.sy[k] - p.y;
                let dz = self.sz[k] - p.z;
                let d2 = dx * dx + dy * dy + dz * dz;
                if d2 < r2 && f(self.order[k], d2) {
                    return true;
                }
            }
            false
        })
    }

    /// Flags (in slot order) a superset of the slots that a [`Grid::ranges`] query of
    /// `radius` from any of `points` visits. Instead of one query per point (neighbouring
    /// points mark the same rows again and again: ~65M flag stores per medium frame for the
    /// advection's densities), one query per occupied anchor cell (side
    /// `ANCHOR_CELL`·radius, ~5 surface points each on a medium frame) from the cell's centre,
    /// reaching farther by 0.9 of the side: every point lies within √3/2 of the side from its
    /// anchor, so its ball lies inside the anchor's with a margin of 0.034 of the side, far
    /// above rounding, and every cell its query visits (a cell meeting its ball) meets the
    /// anchor's.
    pub(crate) fn slots_near(&self, points: &[Vec3], radius: f32) -> Vec<AtomicBool> {
        let flags: Vec<AtomicBool> = (0..self.len()).map(|_| AtomicBool::new(false)).collect();
        let side = radius * ANCHOR_CELL;
        let inv = 1.0 / side;
        let mark = |p: &Vec3, r: f32| {
            self.ranges(p, r, |s, e| {
                for f in &flags[s..e] {
                    f.store(true, Ordering::Relaxed);
                }
                false
            });
        };
        // Points so far out that f32 rounding could eat the margin are queried themselves.
        let near = |p: &Vec3| p.iter().all(|v| (v * inv).abs() < ANCHOR_EXACT);
        let far: Vec<Vec3> = points.par_iter().filter(|p| !near(p)).copied().collect();
        far.par_iter().for_each(|p| mark(p, radius));
        let anchored: Cow<[Vec3]> = if far.is_empty() {
            Cow::Borrowed(points)
        } else {
            Cow::Owned(points.par_iter().filter(|p| near(p)).copied().collect())
        };
        let anchors = CellSet::of_points(&anchored, inv, CellBox::around(&anchored, inv)).cells();
        let reach = radius + 0.9 * side;
        anchors
            .par_iter()
            .with_max_len(crate::par::GRAIN)
            .for_each(|c| {
                let centre = Vec3::new(
                    (c[0] as f32 + 0.5) * side,
                    (c[1] as f32 + 0.5) * side,
                    (c[2] as f32 + 0.5) * side,
                );
                mark(&centre, reach);
            });
        flags
    }

    /// Calls `f(s, e)` for contiguous ranges of sorted slots that together contain every point
    /// within `radius` of `p` (and some farther ones), in a deterministic order; stops when `f`
    /// returns true. Slots index [`Grid::sorted_x`] etc. and [`Grid::order`].
    #[inline(always)]
    pub(crate) fn ranges<F: FnMut(usize, usize) -> bool>(
        &self,
        p: &Vec3,
        radius: f32,
        mut f: F,
    ) -> bool {
        if self.order.is_empty() {
            return false;
        }
        let r2 = radius * radius;
        let a = cell_of(&(p - Vec3::repeat(radius)), self.inv_cell);
        let b = cell_of(&(p + Vec3::repeat(radius)), self.inv_cell);
        let clo = [
            a[0].max(self.lo[0]),
            a[1].max(self.lo[1]),
            a[2].max(self.lo[2]),
        ];
        let chi = [
            b[0].min(self.lo[0].saturating_add(self.dims[0] - 1)),
            b[1].min(self.lo[1].saturating_add(self.dims[1] - 1)),
            b[2].min(self.lo[2].saturating_add(self.dims[2] - 1)),
        ];
        if clo[0] > chi[0] || clo[1] > chi[1] || clo[2] > chi[2] {
            return false;
        }
        for cz in clo[2]..=chi[2] {
            let bz = box_gap(p.z, cz, self.cell);
            if bz >= r2 {
                continue;
            }
            for cy in clo[1]..=chi[1] {
                let by = bz + box_gap(p.y, cy, self.cell);
                if by >= r2 {
                    continue;
                }
                // The x extent of this row that can hold points within the radius.
                let half = (r2 - by).sqrt();
                let x0 = floor_i32((p.x - half) * self.inv_cell).max(clo[0]);
                let x1 = floor_i32((p.x + half) * self.inv_cell).min(chi[0]);
                if x0 > x1 {
                    continue;
                }
                match &self.index {
                    Index::Dense { start } => {
                        let row = ((cz - self.lo[2]) as usize * self.dims[1] as usize
                            + (cy - self.lo[1]) as usize)
                            * self.dims[0] as usize;
                        let s = start[row + (x0 - self.lo[0]) as usize] as usize;
                        let e = start[row + (x1 - self.lo[0]) as usize + 1] as usize;
                        if s < e && f(s, e) {
                            return true;
                        }
                    }
                    Index::Sparse {
                        rows,
                        cell_x,
                        cell_start,
                    } => {
                        let span = match rows {
                            Rows::Dense { first } => {
                                let r = (cz - self.lo[2]) as usize * self.dims[1] as usize
                                    + (cy - self.lo[1]) as usize;
                                Some((first[r], first[r + 1]))
                            }
                            Rows::Hashed(h) => h.get(&[cy, cz]).copied(),
                        };
                        if let Some((cb, ce)) = span {
                            let cells = &cell_x[cb as usize..ce as usize];
                            let first = cells.partition_point(|&x| x < x0);
                            let last = cells.partition_point(|&x| x <= x1);
                            if first < last {
                                let s = cell_start[cb as usize + first] as usize;
                                let e = cell_start[cb as usize + last] as usize;
                                if f(s, e) {
                                    return true;
                                }
                            }
                        }
                    }
                }
            }
        }
        false
    }

    /// `Σ kern(|x_k − p|²)` over the points within `radius` of `p`, in lanes (slot `i` of each
    /// row into lane `i mod 8`, lanes added in a fixed order), so the result depends only on
    /// the positions; chunks of eight with none within the radius are skipped (they would add
    /// exact zeros). Generic over the lane type: callers build it for AVX2 and portably.
    #[inline(always)]
    pub(crate) fn lanes_sum<V: Lanes, K: LaneKernel>(
        &self,
        p: &Vec3,
        radius: f32,
        kern: &K,
    ) -> f32 {
        let r2 = V::splat(radius * radius);
        let p3 = [V::splat(p.x), V::splat(p.y), V::splat(p.z)];
        let pos = [&self.sx[..], &self.sy[..], &self.sz[..]];
        let mut acc = V::splat(0.0);
        let rows = self.rows(p, radius);
        for &(s, e) in rows.as_slice() {
            let (mut i, e) = (s as usize, e as usize);
            while i < e {
                let (_, d2, inside) = V::row_chunk(pos, i, e, p3, r2);
                if inside.any() {
                    acc = acc.add(kern.eval(d2).and(inside));
                }
                i += LANES;
            }
        }
        let a = acc.to_array();
        ((a[0] + a[4]) + (a[2] + a[6])) + ((a[1] + a[5]) + (a[3] + a[7]))
    }

    /// The slot ranges of [`Grid::ranges`], collected (on the stack while they are few).
    #[inline(always)]
    pub(crate) fn rows(&self, p: &Vec3, radius: f32) -> Rows32 {
        let mut rows = Rows32 {
            head: [(0, 0); ROWS_ON_STACK],
            len: 0,
            more: Vec::new(),
        };
        self.ranges(p, radius, |s, e| {
            rows.push(s as u32, e as u32);
            false
        });
        rows
    }

    /// Sorted x coordinates (slot order).
    pub(crate) fn sorted_x(&self) -> &[f32] {
        &self.sx
    }

    /// Sorted y coordinates (slot order).
    pub(crate) fn sorted_y(&self) -> &[f32] {
        &self.sy
    }

    /// Sorted z coordinates (slot order).
    pub(crate) fn sorted_z(&self) -> &[f32] {
        &self.sz
    }

    /// Point index of each slot.
    pub(crate) fn order(&self) -> &[u32] {
        &self.order
    }

    /// Appends to `out` the points within `radius` of `p`, in the order of
    /// [`Grid::for_each_within`]. Without a branch per point (a sphere fills about a third
    /// of the rows it visits, so a branch would be mispredicted often); with AVX2, eight
    /// points at a time, the ones within packed to the front of a vector store (the same
    /// distances, computed in the same order: the same lists).
    #[inline]
    pub(crate) fn collect_within(&self, p: &Vec3, radius: f32, out: &mut Vec<u32>) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { self.collect_within_avx2(p, radius, out) };
            }
        }
        self.collect_within_portable(p, radius, out)
    }

    fn collect_within_portable(&self, p: &Vec3, radius: f32, out: &mut Vec<u32>) {
        let r2 = radius * radius;
        let rows = self.rows(p, radius);
        for &(s, e) in rows.as_slice() {
            let (s, e) = (s as usize, e as usize);
            let base = out.len();
            out.resize(base + (e - s), 0);
            let dst = &mut out[base..];
            let mut n = 0;
            for k in s..e {
                let dx = self.sx[k] - p.x;
                let dy = self.sy[k] - p.y;
                let dz = self.sz[k] - p.z;
                let d2 = dx * dx + dy * dy + dz * dz;
                dst[n] = self.order[k];
                n += (d2 < r2) as usize;
            }
            out.truncate(base + n);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn collect_within_avx2(&self, p: &Vec3, radius: f32, out: &mut Vec<u32>) {
        use std::arch::x86_64::*;
        let r2 = radius * radius;
        let rows = self.rows(p, radius);
        let (px, py, pz) = (
            _mm256_set1_ps(p.x),
            _mm256_set1_ps(p.y),
            _mm256_set1_ps(p.z),
        );
        let vr2 = _mm256_set1_ps(r2);
        for &(s, e) in rows.as_slice() {
            let (s, e) = (s as usize, e as usize);
            // Room for the whole row and one vector store past its end.
            out.reserve(e - s + 8);
            let base = out.len();
            let mut n = 0usize;
            let mut k = s;
            // SAFETY: `k + 8 <= e <= len` for every load (all four arrays have the grid's
            // length); the stores write at `base + n .. base + n + 8` with `n <= k − s`, within
            // the capacity reserved above; `set_len` covers only the entries written.
            unsafe {
                let dst = out.as_mut_ptr().add(base);
                while k + 8 <= e {
                    let dx = _mm256_sub_ps(_mm256_loadu_ps(self.sx.as_ptr().add(k)), px);
                    let dy = _mm256_sub_ps(_mm256_loadu_ps(self.sy.as_ptr().add(k)), py);
                    let dz = _mm256_sub_ps(_mm256_loadu_ps(self.sz.as_ptr().add(k)), pz);
                    let d2 = _mm256_add_ps(
                        _mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)),
                        _mm256_mul_ps(dz, dz),
                    );
                    let m = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(d2, vr2)) as usize;
                    let idx = _mm256_loadu_si256(self.order.as_ptr().add(k) as *const __m256i);
                    let perm = _mm256_loadu_si256(PACK[m].as_ptr() as *const __m256i);
                    _mm256_storeu_si256(
                        dst.add(n) as *mut __m256i,
                        _mm256_permutevar8x32_epi32(idx, perm),
                    );
                    n += m.count_ones() as usize;
                    k += 8;
                }
                while k < e {
                    let dx = self.sx[k] - p.x;
                    let dy = self.sy[k] - p.y;
                    let dz = self.sz[k] - p.z;
                    let d2 = dx * dx + dy * dy + dz * dz;
                    *dst.add(n) = self.order[k];
                    n += (d2 < r2) as usize;
                    k += 1;
                }
                out.set_len(base + n);
            }
        }
    }

    /// True when some point lies strictly within `radius` of `p`.
    pub(crate) fn any_within(&self, p: &Vec3, radius: f32) -> bool {
        self.scan(p, radius, |_, _| true)
    }

    /// Indices of the points within `radius` of `p`, in query order.
    #[cfg(test)]
    pub(crate) fn within(&self, p: &Vec3, radius: f32) -> Vec<u32> {
        let mut v = Vec::new();
        self.for_each_within(p, radius, |j, _| v.push(j));
        v
    }
}

/// For each 8-bit mask, the positions of its set bits in increasing order (then zeros): the
/// lane permutation that packs the selected entries of a vector to its front.
#[cfg(target_arch = "x86_64")]
static PACK: [[u32; 8]; 256] = {
    let mut t = [[0u32; 8]; 256];
    let mut m = 0;
    while m < 256 {
        let (mut n, mut b) = (0, 0);
        while b < 8 {
            if (m >> b) & 1 == 1 {
                t[m][n] = b as u32;
                n += 1;
            }
            b += 1;
        }
        m += 1;
    }
    t
};

/// Slot ranges held on the stack by [`Rows32`] before it spills to a vector.
const ROWS_ON_STACK: usize = 32;

/// Slot ranges of a query (see [`Grid::rows`]).
pub(crate) struct Rows32 {
    head: [(u32, u32); ROWS_ON_STACK],
    len: usize,
    /// All of them once there are more than fit on the stack.
    more: Vec<(u32, u32)>,
}

impl Rows32 {
    #[inline(always)]
    fn push(&mut self, s: u32, e: u32) {
        if self.len < ROWS_ON_STACK {
            self.head[self.len] = (s, e);
        } else {
            if self.more.is_empty() {
                self.more.extend_from_slice(&self.head);
            }
            self.more.push((s, e));
        }
        self.len += 1;
    }

    /// The ranges in query order.
    #[inline(always)]
    pub(crate) fn as_slice(&self) -> &[(u32, u32)] {
        if self.len <= ROWS_ON_STACK {
            &self.head[..self.len]
        } else {
            &self.more
        }
    }
}

fn soa(points: &[Vec3], order: &[u32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let sx = order.par_iter().map(|&i| points[i as usize].x).collect();
    let sy = order.par_iter().map(|&i| points[i as usize].y).collect();
    let sz = order.par_iter().map(|&i| points[i as usize].z).collect();
    (sx, sy, sz)
}

/// Squared distance along one axis from coordinate `x` to cell `c` of size `h`.
#[inline]
fn box_gap(x: f32, c: i32, h: f32) -> f32 {
    let lo = c as f32 * h;
    let hi = lo + h;
    let d = if x < lo {
        lo - x
    } else if x > hi {
        x - hi
    } else {
        0.0
    };
    d * d
}

/// Counting sort of the points by linear cell `lin[i] < n_cells`: the first slot of each
/// cell (`n_cells + 1` entries) and the points in slot order (stable: a cell's points in
/// index order). Large inputs are split by cell range over the threads: each scans every
/// point and counts and places those of its own cells (disjoint writes), so the result is
/// the serial one whatever the threads.
pub(crate) fn counting_sort(lin: &[u32], n_cells: usize) -> (Vec<u32>, Vec<u32>) {
    let n = lin.len();
    let parts = if n < PARALLEL_SORT_MIN {
        1
    } else {
        rayon::current_num_threads().clamp(1, 8).min(n_cells.max(1))
    };
    let mut start = vec![0u32; n_cells + 1];
    // Cell ranges of equal size for counting and prefix sums.
    let bounds = |k: usize| k * n_cells / parts;
    let range_lens = || (0..parts).map(|k| bounds(k + 1) - bounds(k));
    {
        let chunks = crate::par::split_lens(&mut start[1..], range_lens());
        chunks.into_par_iter().enumerate().for_each(|(k, counts)| {
            let (c0, c1) = (bounds(k), bounds(k + 1));
            for &l in lin {
                let l = l as usize;
                if l >= c0 && l < c1 {
                    counts[l - c0] += 1;
                }
            }
            // Local prefix sums (made global below).
            for c in 1..counts.len() {
                counts[c] += counts[c - 1];
            }
        });
        // Offsets of the ranges, then added to each range in parallel.
        let mut offsets = vec![0u32; parts];
        for k in 1..parts {
            // Range k − 1's total is its last local sum (none when it is empty).
            let total = if bounds(k) > bounds(k - 1) {
                start[bounds(k)]
            } else {
                0
            };
            offsets[k] = offsets[k - 1] + total;
        }
        let chunks = crate::par::split_lens(&mut start[1..], range_lens());
        chunks.into_par_iter().zip(offsets).for_each(|(s, off)| {
            if off > 0 {
                s.iter_mut().for_each(|v| *v += off);
            }
        });
    }
    // Placement: each range writes the slots of its own cells, scanning the points in order.
    let mut order = vec![0u32; n];
    {
        let start = &start;
        let lens = (0..parts).map(|k| (start[bounds(k + 1)] - start[bounds(k)]) as usize);
        let chunks = crate::par::split_lens(&mut order[..], lens);
        chunks.into_par_iter().enumerate().for_each(|(k, out)| {
            let (c0, c1) = (bounds(k), bounds(k + 1));
            let base = start[c0];
            let mut fill: Vec<u32> = start[c0..c1].iter().map(|&s| s - base).collect();
            for (i, &l) in lin.iter().enumerate() {
                let l = l as usize;
                if l >= c0 && l < c1 {
                    let f = &mut fill[l - c0];
                    out[*f as usize] = i as u32;
                    *f += 1;
                }
            }
        });
    }
    (start, order)
}

/// Points below which a grid is sorted on one thread.
const PARALLEL_SORT_MIN: usize = 32 * 1024;

#[cfg(test)]
mod tests {
    use super::*;

    /// The anchors' flags hold every slot a query from any point visits (the per-point
    /// queries they replace), on points scattered at random scales and offsets, and not many
    /// more.
    #[test]
    fn slots_near_cover_every_point_query() {
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        // The last two: anchor cells near the anchoring limit, and beyond it (points queried
        // themselves).
        for (radius, offset) in [
            (0.4f32, 0.0f32),
            (2.0, -37.3),
            (0.05, 1234.5),
            (0.01, 5000.0),
        ] {
            let particles: Vec<Vec3> = (0..20_000)
                .map(|_| Vec3::new(rnd(), rnd(), rnd()) * (12.0 * radius) + Vec3::repeat(offset))
                .collect();
            let grid = Grid::build(&particles, radius * 0.5);
            // Points on a sheet through the cloud, and a few lone ones.
            let points: Vec<Vec3> = (0..3_000)
                .map(|k| {
                    let (u, v) = (rnd(), rnd());
                    let z = if k % 100 == 0 {
                        rnd()
                    } else {
                        0.5 + 0.1 * (6.0 * u).sin()
                    };
                    Vec3::new(u, v, z) * (12.0 * radius) + Vec3::repeat(offset)
                })
                .collect();
            let need = grid.slots_near(&points, radius);
            let mut exact = vec![false; grid.len()];
            for y in &points {
                grid.ranges(y, radius, |s, e| {
                    exact[s..e].iter_mut().for_each(|f| *f = true);
                    false
                });
            }
            let (mut n_exact, mut n_need) = (0, 0);
            for (s, &e) in exact.iter().enumerate() {
                let n = need[s].load(Ordering::Relaxed);
                assert!(
                    !e || n,
                    "slot {s} is visited but not flagged (radius {radius})"
                );
                n_exact += e as usize;
                n_need += n as usize;
            }
            assert!(n_exact > 1000, "{n_exact}");
            assert!(
                n_need <= n_exact * 3 / 2,
                "{n_need} flagged for {n_exact} visited"
            );
        }
    }

    #[test]
    fn parallel_counting_sort_is_the_serial_one() {
        let serial = |lin: &[u32], n_cells: usize| {
            let mut start = vec![0u32; n_cells + 1];
            for &l in lin {
                start[l as usize + 1] += 1;
            }
            for c in 0..n_cells {
                start[c + 1] += start[c];
            }
            let mut fill = start.clone();
            let mut order = vec![0u32; lin.len()];
            for (i, &l) in lin.iter().enumerate() {
                order[fill[l as usize] as usize] = i as u32;
                fill[l as usize] += 1;
            }
            (start, order)
        };
        let h = |i: u32| {
            i.wrapping_mul(2654435761)
                .rotate_left(13)
                .wrapping_mul(40503)
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(5)
            .build()
            .unwrap();
        for (n, n_cells) in [
            (40_000, 1),
            (40_000, 3),
            (50_000, 7),
            (70_000, 200_000),
            (1000, 50),
        ] {
            // Skewed: half the points in the first few cells.
            let lin: Vec<u32> = (0..n as u32)
                .map(|i| {
                    if i % 2 == 0 {
                        h(i) % n_cells.min(4) as u32
                    } else {
                        h(i) % n_cells as u32
                    }
                })
                .collect();
            let expected = serial(&lin, n_cells);
            assert_eq!(
                counting_sort(&lin, n_cells),
                expected,
                "{n} points, {n_cells} cells"
            );
            assert_eq!(pool.install(|| counting_sort(&lin, n_cells)), expected);
        }
    }

    fn cloud(n: usize, seed: u64) -> Vec<Vec3> {
        let mut r = crate::hash::TestRng::new(seed);
        let mut rnd = move || r.range(-1.0, 1.0);
        (0..n).map(|_| Vec3::new(rnd(), rnd(), rnd())).collect()
    }

    #[test]
    fn collected_lists_are_the_same_with_and_without_avx2() {
        let pts = cloud(40_000, 11);
        for &(cell, radius) in &[(0.1f32, 0.1f32), (0.1, 0.27), (0.3, 0.05), (0.05, 0.2)] {
            let g = Grid::build(&pts, cell);
            let longest = pts
                .iter()
                .step_by(97)
                .flat_map(|q| g.rows(q, radius).as_slice().to_vec())
                .map(|(s, e)| e - s)
                .max();
            assert!(longest >= Some(9), "rows long enough for the vector loop");
            let (mut a, mut b) = (vec![7u32], vec![7u32]);
            for q in pts.iter().step_by(97) {
                g.collect_within(q, radius, &mut a);
                g.collect_within_portable(q, radius, &mut b);
            }
            assert_eq!(a, b, "cell {cell} radius {radius}");
            // And they are the points within the radius, in query order.
            let q = pts[5];
            let mut c = Vec::new();
            g.collect_within(&q, radius, &mut c);
            assert_eq!(c, g.within(&q, radius));
        }
    }

    #[test]
    fn matches_brute_force_for_several_radii() {
        let pts = cloud(3000, 7);
        for &(cell, radius) in &[(0.1f32, 0.1f32), (0.1, 0.25), (0.3, 0.1), (0.05, 0.2)] {
            let g = Grid::build(&pts, cell);
            for (qi, q) in pts.iter().enumerate().step_by(53) {
                let mut got = g.within(q, radius);
                got.sort_unstable();
                let want: Vec<u32> = (0..pts.len() as u32)
                    .filter(|&j| (pts[j as usize] - q).norm_squared() < radius * radius)
                    .collect();
                assert_eq!(got, want, "query {qi} cell {cell} radius {radius}");
            }
        }
    }

    #[test]
    fn sparse_fallback_matches_dense() {
        // Two far-apart clusters force the hash-map index.
        let mut pts = cloud(500, 5);
        pts.extend(
            cloud(500, 6)
                .into_iter()
                .map(|p| p + Vec3::new(1.0e4, -3.0e3, 7.0e3)),
        );
        let g = Grid::build(&pts, 0.1);
        assert!(matches!(
            g.index,
            Index::Sparse {
                rows: Rows::Hashed(_),
                ..
            }
        ));
        for q in pts.iter().step_by(29) {
            let mut got = g.within(q, 0.17);
            got.sort_unstable();
            let want: Vec<u32> = (0..pts.len() as u32)
                .filter(|&j| (pts[j as usize] - q).norm_squared() < 0.17 * 0.17)
                .collect();
            assert_eq!(got, want);
        }
        assert!(g.any_within(&pts[3], 0.05) && !g.any_within(&Vec3::new(50.0, 50.0, 50.0), 1.0));
    }

    #[test]
    fn sheet_uses_dense_rows_and_matches_brute_force() {
        // A wavy sheet: too many empty cells for the dense table, few rows.
        let mut pts = Vec::new();
        for i in 0..300 {
            for k in 0..300 {
                let (x, z) = (i as f32 * 0.1, k as f32 * 0.1);
                pts.push(Vec3::new(x, 2.0 * (x * 0.3).sin() * (z * 0.2).cos(), z));
            }
        }
        let g = Grid::build(&pts, 0.1);
        assert!(matches!(
            g.index,
            Index::Sparse {
                rows: Rows::Dense { .. },
                ..
            }
        ));
        for q in pts.iter().step_by(997) {
            for r in [0.1f32, 0.25] {
                let mut got = g.within(q, r);
                got.sort_unstable();
                let want: Vec<u32> = (0..pts.len() as u32)
                    .filter(|&j| (pts[j as usize] - q).norm_squared() < r * r)
                    .collect();
                assert_eq!(got, want);
            }
        }
    }

    #[test]
    fn order_is_deterministic() {
        let pts = cloud(5000, 3);
        let a = Grid::build(&pts, 0.1);
        let b = Grid::build(&pts, 0.1);
        for q in pts.iter().step_by(101) {
            assert_eq!(a.within(q, 0.2), b.within(q, 0.2));
        }
    }
}
