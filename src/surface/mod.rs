//! Surface construction and maintenance (Section 3): the oriented point set and its passes.

pub mod advect;
pub mod band;
pub mod coverage;
pub mod init;
pub mod normals;
pub mod obstacles;
pub mod regularize;
pub mod resample;
pub mod verlet;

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
    /// Grid over `pos` (over the ghosts only, entry `n_real + k` at slot index `k`, when
    /// `ghost_grid` is set: the real entries are then found through the frame's candidates).
    pub grid: Grid,
    /// Whether `grid` holds the ghosts only (see [`Cloud::build_verlet`]).
    pub ghost_grid: bool,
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
        Lists::concat(blocks)
    }

    /// Compressed rows from per-block (row lengths, entries), blocks in row order.
    fn concat(blocks: Vec<(Vec<u32>, Vec<u32>)>) -> Lists {
        let total: usize = blocks.iter().map(|b| b.1.len()).sum();
        let rows: usize = blocks.iter().map(|b| b.0.len()).sum();
        let mut start = Vec::with_capacity(rows + 1);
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
        c.rho = c.densities_from(&lists, None);
        c.lists = Some(lists);
        c
    }

    /// [`Cloud::build_listed`] with the lists of the real entries filtered from the frame's
    /// candidates `v` (whose members must be `subset`, or every point when `None`) instead of
    /// queried from the grid; `all` (every point a member) finds the points next to each
    /// ghost. Both must fit `x`. The neighbour sets are the grid's; their order is the
    /// candidates' (real entries first, then ghosts). Densities are all 1 unless `densities`.
    /// A cloud of every point (`subset` `None`) gets a grid over its ghosts only; queries away
    /// from the points then go through [`Cloud::for_each_within`] with `all`.
    #[allow(clippy::too_many_arguments)]
    pub fn build_verlet(
        x: &[Vec3],
        n: &[Vec3],
        subset: Option<&[u32]>,
        obstacles: &Obstacles,
        radius: f32,
        v: &verlet::Verlet,
        all: &verlet::Verlet,
        densities: bool,
    ) -> Cloud {
        let mut c = Cloud::assemble_with(x, n, subset, obstacles, radius, false, subset.is_none());
        let entry_of: Option<Vec<u32>> = subset.map(|s| {
            let mut m = vec![u32::MAX; x.len()];
            for (e, &i) in s.iter().enumerate() {
                m[i as usize] = e as u32;
            }
            m
        });
        // The ghosts next to each point: (point, ghost entry), by point then entry.
        let n_real = c.n_real;
        let pos = &c.pos;
        let mut near_ghost: Vec<(u32, u32)> = (n_real..pos.len())
            .into_par_iter()
            .flat_map_iter(|g| {
                let mut out = Vec::new();
                all.for_each_within(x, &pos[g], radius, |i, _| out.push((i, g as u32)));
                out
            })
            .collect();
        near_ghost.par_sort_unstable();
        let mut gstart = vec![
            0u32;
            if near_ghost.is_empty() {
                0
            } else {
                x.len() + 1
            }
        ];
        if !gstart.is_empty() {
            for &(i, _) in &near_ghost {
                gstart[i as usize + 1] += 1;
            }
            for i in 0..x.len() {
                gstart[i + 1] += gstart[i];
            }
        }
        let r2 = radius * radius;
        let last = (pos.len().max(1) - 1) as u32;
        let blocks: Vec<(Vec<u32>, Vec<u32>)> = (0..x.len())
            .collect::<Vec<usize>>()
            .par_chunks(2048)
            .map(|rows| {
                let mut counts = Vec::with_capacity(rows.len());
                let mut idx = Vec::new();
                for &i in rows {
                    let before = idx.len();
                    let p = &x[i];
                    let cands = v.candidates(i);
                    // Branch-free filtering: every candidate is written, the kept ones advance.
                    idx.resize(before + cands.len(), 0);
                    let out = &mut idx[before..];
                    let mut k = 0;
                    match &entry_of {
                        Some(m) => {
                            for &j in cands {
                                let e = m[j as usize];
                                let q = pos[e.min(last) as usize];
                                out[k] = e;
                                k += (e != u32::MAX && dist2(&q, p) < r2) as usize;
                            }
                        }
                        None => {
                            for &j in cands {
                                out[k] = j;
                                k += (dist2(&pos[j as usize], p) < r2) as usize;
                            }
                        }
                    }
                    idx.truncate(before + k);
                    if !gstart.is_empty() {
                        let gs = &near_ghost[gstart[i] as usize..gstart[i + 1] as usize];
                        idx.extend(gs.iter().map(|&(_, g)| g));
                    }
                    counts.push((idx.len() - before) as u32);
                }
                (counts, idx)
            })
            .collect();
        let lists = Lists::concat(blocks);
        if densities {
            c.rho = c.densities_from(&lists, Some(all));
        }
        c.lists = Some(lists);
        c
    }

    /// ρ of every entry: real entries from the lists of their points, ghosts through
    /// [`Cloud::for_each_within`].
    fn densities_from(&self, lists: &Lists, all: Option<&verlet::Verlet>) -> Vec<f32> {
        let (pos, src, radius) = (&self.pos, &self.src, self.radius);
        (0..pos.len())
            .into_par_iter()
            .map(|e| {
                let p = &pos[e];
                let mut rho = 0.0f32;
                if e < self.n_real {
                    for &j in lists.of(src[e] as usize) {
                        rho += tri(dist2(&pos[j as usize], p).sqrt(), radius);
                    }
                } else {
                    self.for_each_within(all, p, radius, |_, d2| rho += tri(d2.sqrt(), radius));
                }
                rho
            })
            .collect()
    }

    fn assemble(
        x: &[Vec3],
        n: &[Vec3],
        subset: Option<&[u32]>,
        obstacles: &Obstacles,
        radius: f32,
        with_densities: bool,
    ) -> Cloud {
        Cloud::assemble_with(x, n, subset, obstacles, radius, with_densities, false)
    }

    fn assemble_with(
        x: &[Vec3],
        n: &[Vec3],
        subset: Option<&[u32]>,
        obstacles: &Obstacles,
        radius: f32,
        with_densities: bool,
        ghost_grid: bool,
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
        let grid = if ghost_grid {
            Grid::build(&pos[n_real..], radius.max(1e-12))
        } else {
            Grid::build(&pos, radius.max(1e-12))
        };
        debug_assert!(!(ghost_grid && with_densities));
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
            ghost_grid,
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

    /// Calls `f(entry, d²)` for the entries within `radius` of any `p`: through the grid, or
    /// (a cloud with a ghost grid) real entries through `all` (the frame's candidates over
    /// every point, fitting the positions), then the ghosts.
    #[inline]
    pub fn for_each_within<F: FnMut(u32, f32)>(
        &self,
        all: Option<&verlet::Verlet>,
        p: &Vec3,
        radius: f32,
        mut f: F,
    ) {
        self.scan(all, p, radius, |e, d2| {
            f(e, d2);
            false
        });
    }

    /// True when some entry lies strictly within `radius` of `p` (see
    /// [`Cloud::for_each_within`]).
    pub fn any_within(&self, all: Option<&verlet::Verlet>, p: &Vec3, radius: f32) -> bool {
        self.scan(all, p, radius, |_, _| true)
    }

    /// [`Cloud::for_each_within`] until `f` returns true; returns whether it did.
    #[inline]
    pub fn scan<F: FnMut(u32, f32) -> bool>(
        &self,
        all: Option<&verlet::Verlet>,
        p: &Vec3,
        radius: f32,
        mut f: F,
    ) -> bool {
        if !self.ghost_grid {
            return self.grid.scan(p, radius, f);
        }
        let all = all.expect("a cloud with a ghost grid is queried with the frame's candidates");
        let off = self.n_real as u32;
        all.scan(&self.pos[..self.n_real], p, radius, &mut f)
            || self.grid.scan(p, radius, |g, d2| f(off + g, d2))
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
            _ => {
                debug_assert!(
                    !self.ghost_grid,
                    "a ghost-grid cloud is queried at its points"
                );
                self.grid.for_each_within(p, self.radius, f)
            }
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

    /// Clouds listed from the frame's candidates (after moves within half the skin) hold the
    /// grid's neighbour sets, densities equal up to summation order, and the ghost-grid cloud
    /// answers queries anywhere like a full grid.
    #[test]
    fn verlet_clouds_hold_the_grid_neighbours() {
        let (x0, n) = sheet();
        let obst = Obstacles::from_specs(&[ObstacleSpec::Domain {
            min: [0.0, 0.0, -1.0],
            max: [10.0, 10.0, 10.0],
        }]);
        let skin = 0.02f32;
        let subset: Vec<u32> = (0..x0.len() as u32).filter(|i| i % 3 != 1).collect();
        let vall = verlet::Verlet::new(&x0, None, 0.06, skin);
        let vsub = verlet::Verlet::new(&x0, Some(&subset), 0.16, skin);
        // Moves below half the skin.
        let x: Vec<Vec3> = x0
            .iter()
            .enumerate()
            .map(|(k, p)| p + Vec3::new((k as f32).sin(), (k as f32 * 1.3).cos(), 0.3) * 0.004)
            .collect();
        assert!(vall.fits(&x) && vsub.fits(&x));
        let sorted = |v: &[u32]| {
            let mut v = v.to_vec();
            v.sort_unstable();
            v
        };
        for (sub, radius, v) in [(None, 0.06f32, &vall), (Some(&subset[..]), 0.16, &vsub)] {
            let grid = Cloud::build_listed(&x, &n, sub, &obst, radius);
            let listed = Cloud::build_verlet(&x, &n, sub, &obst, radius, v, &vall, true);
            assert!(grid.pos.len() > grid.n_real, "the wall must make ghosts");
            assert_eq!(grid.pos, listed.pos);
            assert_eq!(listed.ghost_grid, sub.is_none());
            let (gl, vl) = (grid.lists.as_ref().unwrap(), listed.lists.as_ref().unwrap());
            for i in 0..x.len() {
                assert_eq!(sorted(gl.of(i)), sorted(vl.of(i)), "point {i}");
            }
            for (a, b) in grid.rho.iter().zip(&listed.rho) {
                assert!((a - b).abs() <= 1e-5 * a.abs().max(1.0), "{a} vs {b}");
            }
            for q in x.iter().step_by(37) {
                let q = q + Vec3::new(0.01, -0.02, 0.015);
                let (mut a, mut b) = (Vec::new(), Vec::new());
                grid.for_each_within(None, &q, 2.5 * radius, |e, _| a.push(e));
                listed.for_each_within(Some(&vall), &q, 2.5 * radius, |e, _| b.push(e));
                assert_eq!(sorted(&a), sorted(&b));
                assert_eq!(
                    grid.any_within(None, &q, 0.3 * radius),
                    listed.any_within(Some(&vall), &q, 0.3 * radius)
                );
            }
        }
    }
}
