//! Surface construction and maintenance (Section 3): the oriented point set and its passes.

pub mod advect;
pub mod band;
pub mod coverage;
pub mod init;
pub mod normals;
pub mod obstacles;
pub mod regularize;
pub mod resample;

use crate::grid::Grid;
use crate::kernel::{densities, tri, WeightSet};
use crate::Vec3;
use obstacles::Obstacles;
use rayon::prelude::*;

/// The surface points and their per-point state, structure of arrays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SurfacePoints {
    /// Rest positions x.
    pub x: Vec<Vec3>,
    /// Normals n.
    pub n: Vec<Vec3>,
    /// Displayed wave height d.
    pub d: Vec<f32>,
    /// Wave velocity v.
    pub v: Vec<f32>,
    /// Oscillator amplitude a.
    pub a: Vec<f32>,
    /// Curvature of eq 13 (signed, world units).
    pub c: Vec<f32>,
    /// Art-direction mask sampled from the coarse particles (1 without a mask).
    pub mask: Vec<f32>,
    /// Stable ids.
    pub id: Vec<u64>,
}

impl SurfacePoints {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// True when there is no point.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Appends a point.
    #[allow(clippy::too_many_arguments)]
    pub fn push(&mut self, x: Vec3, n: Vec3, d: f32, v: f32, a: f32, mask: f32, id: u64) {
        self.x.push(x);
        self.n.push(n);
        self.d.push(d);
        self.v.push(v);
        self.a.push(a);
        self.c.push(0.0);
        self.mask.push(mask);
        self.id.push(id);
    }

    /// Reorders the points along a Morton (Z-order) curve of cells of size `cell`, ties by
    /// id, so that neighbours in space are neighbours in memory. Deterministic; ids and all
    /// results are unaffected (every pass that depends on an order uses the ids).
    pub fn sort_spatially(&mut self, cell: f32) {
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
    }

    /// Keeps the points whose flag is true (order preserved).
    pub fn retain(&mut self, keep: &[bool]) {
        debug_assert_eq!(keep.len(), self.len());
        retain_flagged(&mut self.x, keep);
        retain_flagged(&mut self.n, keep);
        retain_flagged(&mut self.d, keep);
        retain_flagged(&mut self.v, keep);
        retain_flagged(&mut self.a, keep);
        retain_flagged(&mut self.c, keep);
        retain_flagged(&mut self.mask, keep);
        retain_flagged(&mut self.id, keep);
    }
}

/// A neighbour set for one pass: a subset of the surface points plus the ghosts obstacles
/// reflect from them, with a grid and the local densities of eq 2 at one radius.
pub struct Cloud {
    /// Positions (real first, then ghosts).
    pub pos: Vec<Vec3>,
    /// Normals (mirrored for ghosts).
    pub nrm: Vec<Vec3>,
    /// Index of the source surface point of each entry.
    pub src: Vec<u32>,
    /// Number of real (non-ghost) entries.
    pub n_real: usize,
    /// Grid over `pos`.
    pub grid: Grid,
    /// ρ^δ of every entry over the cloud.
    pub rho: Vec<f32>,
    /// The radius δ of the densities and of the queries.
    pub radius: f32,
    /// Per surface point, the entries within `radius` of it (see [`Cloud::build_listed`]).
    pub lists: Option<Lists>,
}

/// Neighbour lists in compressed rows: for each query point, the indices of the points of a
/// grid within a radius, in the grid's (deterministic) query order.
pub struct Lists {
    start: Vec<u32>,
    idx: Vec<u32>,
}

impl Lists {
    /// The lists of every point of `queries` over `grid` at `radius`.
    pub fn build(grid: &Grid, queries: &[Vec3], radius: f32) -> Lists {
        // Blocks in parallel, concatenated in order: the same lists whatever the threads.
        let blocks: Vec<(Vec<u32>, Vec<u32>)> = queries
            .par_chunks(4096)
            .map(|qs| {
                let mut counts = Vec::with_capacity(qs.len());
                let mut idx = Vec::new();
                for q in qs {
                    let before = idx.len();
                    grid.for_each_within(q, radius, |j, _| idx.push(j));
                    counts.push((idx.len() - before) as u32);
                }
                (counts, idx)
            })
            .collect();
        let total: usize = blocks.iter().map(|b| b.1.len()).sum();
        let mut start = Vec::with_capacity(queries.len() + 1);
        let mut idx = Vec::with_capacity(total);
        start.push(0u32);
        for (counts, list) in blocks {
            let mut s = *start.last().unwrap_or(&0);
            for c in counts {
                s += c;
                start.push(s);
            }
            idx.extend_from_slice(&list);
        }
        Lists { start, idx }
    }

    /// The list of query point `i`.
    #[inline]
    pub fn of(&self, i: usize) -> &[u32] {
        &self.idx[self.start[i] as usize..self.start[i + 1] as usize]
    }
}

impl Cloud {
    /// Builds a cloud from the surface points listed in `subset` (all when `None`).
    pub fn build(
        x: &[Vec3],
        n: &[Vec3],
        subset: Option<&[u32]>,
        obstacles: &Obstacles,
        radius: f32,
    ) -> Cloud {
        Cloud::assemble(x, n, subset, obstacles, radius, true)
    }

    /// A cloud of all points (with ghosts) for plain-kernel queries: no densities (all 1).
    pub fn grid_only(x: &[Vec3], n: &[Vec3], obstacles: &Obstacles, radius: f32) -> Cloud {
        Cloud::assemble(x, n, None, obstacles, radius, false)
    }

    /// [`Cloud::build`] plus the neighbour lists of every surface point `x[i]` over the cloud:
    /// the passes that query the cloud at the points themselves (while `x` is unchanged) walk
    /// a list instead of the grid, and the densities come from the same lists. Every result is
    /// the same as through the grid, bit for bit.
    pub fn build_listed(
        x: &[Vec3],
        n: &[Vec3],
        subset: Option<&[u32]>,
        obstacles: &Obstacles,
        radius: f32,
    ) -> Cloud {
        let mut c = Cloud::assemble(x, n, subset, obstacles, radius, false);
        let lists = Lists::build(&c.grid, x, radius);
        // Entry e sits at x[src[e]] (real) or is a ghost (queried through the grid).
        let (pos, grid, src) = (&c.pos, &c.grid, &c.src);
        c.rho = (0..pos.len())
            .into_par_iter()
            .map(|e| {
                let p = &pos[e];
                let mut rho = 0.0f32;
                if e < c.n_real {
                    for &j in lists.of(src[e] as usize) {
                        rho += tri(dist2(&pos[j as usize], p).sqrt(), radius);
                    }
                } else {
                    grid.for_each_within(p, radius, |_, d2| rho += tri(d2.sqrt(), radius));
                }
                rho
            })
            .collect();
        c.lists = Some(lists);
        c
    }

    fn assemble(
        x: &[Vec3],
        n: &[Vec3],
        subset: Option<&[u32]>,
        obstacles: &Obstacles,
        radius: f32,
        with_densities: bool,
    ) -> Cloud {
        let (mut pos, mut nrm, mut src): (Vec<Vec3>, Vec<Vec3>, Vec<u32>) = match subset {
            Some(s) => (
                s.iter().map(|&i| x[i as usize]).collect(),
                s.iter().map(|&i| n[i as usize]).collect(),
                s.to_vec(),
            ),
            None => (x.to_vec(), n.to_vec(), (0..x.len() as u32).collect()),
        };
        let n_real = pos.len();
        if !obstacles.is_empty() {
            let ghosts = obstacles.ghosts(&pos, &nrm, radius);
            for (k, gp, gn) in ghosts {
                let s = src[k as usize];
                pos.push(gp);
                nrm.push(gn);
                src.push(s);
            }
        }
        let grid = Grid::build(&pos, radius.max(1e-12));
        let rho = if with_densities {
            densities(&pos, &grid, radius)
        } else {
            vec![1.0; pos.len()]
        };
        Cloud {
            pos,
            nrm,
            src,
            n_real,
            grid,
            rho,
            radius,
            lists: None,
        }
    }

    /// Replaces the normals from per-surface-point normals (mirroring ghosts).
    pub fn set_normals(&mut self, n: &[Vec3], obstacles: &Obstacles) {
        for k in 0..self.n_real {
            self.nrm[k] = n[self.src[k] as usize];
        }
        if self.pos.len() > self.n_real {
            // Recompute the mirrored normals in the same order the ghosts were built.
            let real_pos = &self.pos[..self.n_real];
            let real_nrm = self.nrm[..self.n_real].to_vec();
            let ghosts = obstacles.ghosts(real_pos, &real_nrm, self.radius);
            for (g, (_, _, gn)) in ghosts.into_iter().enumerate() {
                self.nrm[self.n_real + g] = gn;
            }
        }
    }

    /// Fills `ws` with the neighbours of `p` within the cloud radius and their weights
    /// (eq 3), keeping only those for which `keep(entry)` holds.
    #[inline]
    pub fn weights<F: Fn(u32) -> bool>(&self, p: &Vec3, ws: &mut WeightSet, keep: F) {
        self.weights_at(None, p, ws, keep)
    }

    /// [`Cloud::weights`] at surface point `at` (its position `p`), through its list when the
    /// cloud has lists.
    #[inline]
    pub fn weights_at<F: Fn(u32) -> bool>(
        &self,
        at: Option<usize>,
        p: &Vec3,
        ws: &mut WeightSet,
        keep: F,
    ) {
        ws.clear();
        let delta = self.radius;
        self.near(at, p, |j, d2| {
            if keep(j) {
                ws.push(j, tri(d2.sqrt(), delta), self.rho[j as usize]);
            }
        });
    }

    /// Calls `f(entry, d²)` for the entries within the radius of `p`, in grid order: from the
    /// list of surface point `at` (whose position must be `p`) when there are lists, else
    /// through the grid.
    #[inline]
    pub fn near<F: FnMut(u32, f32)>(&self, at: Option<usize>, p: &Vec3, mut f: F) {
        match (at, &self.lists) {
            (Some(i), Some(l)) => {
                for &j in l.of(i) {
                    f(j, dist2(&self.pos[j as usize], p));
                }
            }
            _ => self.grid.for_each_within(p, self.radius, f),
        }
    }
}

/// `|a − b|²` with the arithmetic of the grid queries (so listed and queried neighbours get
/// the same bits).
#[inline(always)]
fn dist2(a: &Vec3, b: &Vec3) -> f32 {
    let (dx, dy, dz) = (a.x - b.x, a.y - b.y, a.z - b.z);
    dx * dx + dy * dy + dz * dz
}

/// Keeps the elements whose flag is true (order preserved).
pub fn retain_flagged<T: Copy>(v: &mut Vec<T>, keep: &[bool]) {
    let mut k = 0;
    for i in 0..v.len() {
        if keep[i] {
            v[k] = v[i];
            k += 1;
        }
    }
    v.truncate(k);
}

/// An orthonormal tangent basis (t1, t2) of a unit normal.
#[inline]
pub fn tangent_frame(n: &Vec3) -> (Vec3, Vec3) {
    let a = if n.x.abs() < 0.6 {
        Vec3::x()
    } else if n.y.abs() < 0.6 {
        Vec3::y()
    } else {
        Vec3::z()
    };
    let t1 = (a - n * n.dot(&a)).normalize();
    let t2 = n.cross(&t1);
    (t1, t2)
}

/// The representative subset for λc-scale neighbourhoods (the paper's Section 5 proposal):
/// a Poisson-disk subset with spacing `spacing`, chosen greedily in id order (older points
/// first, so the choice is stable over time and independent of the storage order), or every point (`None`) when `spacing` is not
/// larger than `lambda_f`. A blue-noise subset keeps the quadrature of the λc sums unbiased;
/// picking one point per grid cell biases them along the cell planes.
pub fn representatives(x: &[Vec3], id: &[u64], spacing: f32, lambda_f: f32) -> Option<Vec<u32>> {
    if spacing <= lambda_f || x.is_empty() {
        return None;
    }
    let keep = resample::thin(x, id, spacing);
    Some((0..x.len() as u32).filter(|&i| keep[i as usize]).collect())
}

#[cfg(test)]
mod tests {
    use super::obstacles::ObstacleSpec;
    use super::*;

    /// A wavy sheet next to a wall (so some entries have ghosts), with jittered spacing.
    fn sheet() -> (Vec<Vec3>, Vec<Vec3>) {
        let mut x = Vec::new();
        let mut n = Vec::new();
        for i in 0..60 {
            for k in 0..60 {
                let j = ((i * 31 + k * 17) % 13) as f32 * 0.003;
                let (px, pz) = (0.02 + i as f32 * 0.05 + j, k as f32 * 0.05 - j);
                x.push(Vec3::new(
                    px,
                    0.3 + 0.1 * (px * 3.0).sin() * (pz * 2.0).cos(),
                    pz,
                ));
                n.push(Vec3::new(-0.3 * (px * 3.0).cos(), 1.0, 0.1).normalize());
            }
        }
        (x, n)
    }

    #[test]
    fn listed_clouds_give_the_grid_results_bit_for_bit() {
        let (x, n) = sheet();
        let obst = Obstacles::from_specs(&[ObstacleSpec::Domain {
            min: [0.0, 0.0, -1.0],
            max: [10.0, 10.0, 10.0],
        }]);
        let subset: Vec<u32> = (0..x.len() as u32).filter(|i| i % 3 != 1).collect();
        for (sub, radius) in [(None, 0.06f32), (Some(&subset[..]), 0.16)] {
            let plain = Cloud::build(&x, &n, sub, &obst, radius);
            let listed = Cloud::build_listed(&x, &n, sub, &obst, radius);
            assert!(plain.pos.len() > plain.n_real, "the wall must make ghosts");
            assert_eq!(plain.pos, listed.pos);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&plain.rho), bits(&listed.rho));
            let (mut a, mut b) = (WeightSet::default(), WeightSet::default());
            for (i, p) in x.iter().enumerate() {
                let keep = |j: u32| plain.nrm[j as usize].dot(&n[i]) > 0.0;
                plain.weights(p, &mut a, keep);
                listed.weights_at(Some(i), p, &mut b, keep);
                assert!(!a.is_empty() || sub.is_some());
                assert_eq!(a.idx, b.idx, "point {i}");
                assert_eq!(bits(&a.w), bits(&b.w), "point {i}");
            }
        }
    }
}
