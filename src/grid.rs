//! Spatial hash grid for fixed-radius neighbour queries (no brute force anywhere).
//!
//! Points are sorted by cell (ties by index), so every query visits neighbours in an order
//! that depends only on the positions: results are identical whatever the thread count.

use crate::Vec3;
use rayon::prelude::*;
use rustc_hash::FxHashMap;

/// A uniform hash grid over a point set. Queries may use any radius.
#[derive(Clone, Debug)]
pub struct Grid {
    cell: f32,
    inv_cell: f32,
    /// Point indices sorted by cell.
    order: Vec<u32>,
    /// Positions in `order` (for locality).
    sorted: Vec<Vec3>,
    /// Cell → range in `order`.
    cells: FxHashMap<[i32; 3], (u32, u32)>,
}

#[inline]
fn cell_of(p: &Vec3, inv: f32) -> [i32; 3] {
    // Saturating casts keep far-away (but finite) points from overflowing.
    [
        (p.x * inv).floor() as i32,
        (p.y * inv).floor() as i32,
        (p.z * inv).floor() as i32,
    ]
}

impl Grid {
    /// Builds a grid with the given cell size (> 0) over `points` (all finite).
    pub fn build(points: &[Vec3], cell: f32) -> Grid {
        assert!(
            cell > 0.0 && cell.is_finite(),
            "grid cell size must be positive"
        );
        let inv = 1.0 / cell;
        let mut keyed: Vec<([i32; 3], u32)> = points
            .par_iter()
            .enumerate()
            .map(|(i, p)| (cell_of(p, inv), i as u32))
            .collect();
        keyed.par_sort_unstable();
        let mut cells = FxHashMap::default();
        cells.reserve(keyed.len() / 4 + 1);
        let mut start = 0usize;
        while start < keyed.len() {
            let key = keyed[start].0;
            let mut end = start + 1;
            while end < keyed.len() && keyed[end].0 == key {
                end += 1;
            }
            cells.insert(key, (start as u32, end as u32));
            start = end;
        }
        let order: Vec<u32> = keyed.iter().map(|k| k.1).collect();
        let sorted = order.iter().map(|&i| points[i as usize]).collect();
        Grid {
            cell,
            inv_cell: inv,
            order,
            sorted,
            cells,
        }
    }

    /// Cell size.
    pub fn cell_size(&self) -> f32 {
        self.cell
    }

    /// Number of points in the grid.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// True when the grid holds no point.
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// Calls `f(j, |p − x_j|²)` for every point `j` with `|p − x_j| < radius`, in a
    /// deterministic order.
    #[inline]
    pub fn for_each_within<F: FnMut(u32, f32)>(&self, p: &Vec3, radius: f32, mut f: F) {
        let r2 = radius * radius;
        let lo = cell_of(&(p - Vec3::repeat(radius)), self.inv_cell);
        let hi = cell_of(&(p + Vec3::repeat(radius)), self.inv_cell);
        for cz in lo[2]..=hi[2] {
            let bz = box_gap(p.z, cz, self.cell);
            for cy in lo[1]..=hi[1] {
                let by = bz + box_gap(p.y, cy, self.cell);
                if by >= r2 {
                    continue;
                }
                for cx in lo[0]..=hi[0] {
                    let bx = by + box_gap(p.x, cx, self.cell);
                    if bx >= r2 {
                        continue;
                    }
                    if let Some(&(s, e)) = self.cells.get(&[cx, cy, cz]) {
                        for k in s as usize..e as usize {
                            let d2 = (self.sorted[k] - p).norm_squared();
                            if d2 < r2 {
                                f(self.order[k], d2);
                            }
                        }
                    }
                }
            }
        }
    }

    /// True when some point lies strictly within `radius` of `p`.
    pub fn any_within(&self, p: &Vec3, radius: f32) -> bool {
        let mut found = false;
        // A plain scan; early exit is not worth a second code path at these sizes.
        self.for_each_within(p, radius, |_, _| found = true);
        found
    }

    /// Indices of the points within `radius` of `p`, in query order.
    pub fn within(&self, p: &Vec3, radius: f32) -> Vec<u32> {
        let mut v = Vec::new();
        self.for_each_within(p, radius, |j, _| v.push(j));
        v
    }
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

/// Flat neighbour lists (offsets + indices) built once per pass and reused.
#[derive(Clone, Debug, Default)]
pub struct NeighbourLists {
    /// `offsets[i]..offsets[i+1]` indexes `indices` for point `i`.
    pub offsets: Vec<u32>,
    /// Neighbour indices.
    pub indices: Vec<u32>,
}

impl NeighbourLists {
    /// Lists of the points of `grid` within `radius` of each query point.
    pub fn build(queries: &[Vec3], grid: &Grid, radius: f32) -> NeighbourLists {
        let lists: Vec<Vec<u32>> = queries.par_iter().map(|p| grid.within(p, radius)).collect();
        let mut offsets = Vec::with_capacity(lists.len() + 1);
        offsets.push(0u32);
        let total: usize = lists.iter().map(|l| l.len()).sum();
        let mut indices = Vec::with_capacity(total);
        for l in &lists {
            indices.extend_from_slice(l);
            offsets.push(indices.len() as u32);
        }
        NeighbourLists { offsets, indices }
    }

    /// Neighbours of query `i`.
    #[inline]
    pub fn of(&self, i: usize) -> &[u32] {
        &self.indices[self.offsets[i] as usize..self.offsets[i + 1] as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(n: usize, seed: u64) -> Vec<Vec3> {
        let mut s = seed;
        let mut rnd = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32) / ((1u64 << 24) as f32) * 2.0 - 1.0
        };
        (0..n).map(|_| Vec3::new(rnd(), rnd(), rnd())).collect()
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
    fn order_is_deterministic() {
        let pts = cloud(5000, 3);
        let a = Grid::build(&pts, 0.1);
        let b = Grid::build(&pts, 0.1);
        for q in pts.iter().step_by(101) {
            assert_eq!(a.within(q, 0.2), b.within(q, 0.2));
        }
    }

    #[test]
    fn neighbour_lists_match_queries() {
        let pts = cloud(1000, 11);
        let g = Grid::build(&pts, 0.2);
        let nl = NeighbourLists::build(&pts, &g, 0.2);
        for i in (0..pts.len()).step_by(17) {
            assert_eq!(nl.of(i), g.within(&pts[i], 0.2).as_slice());
        }
    }
}
