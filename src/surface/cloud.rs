//! Neighbour sets of the surface passes: a subset of the surface points plus the ghosts
//! obstacles reflect from them, with a grid, the local densities (eq 2) and, per point, the
//! entries near it.

use super::flags::gather_at;
use super::lists::Lists;
use super::near::{self, Near};
use super::verlet;
use crate::grid::Grid;
use crate::kernel::{tri, WeightSet};
use crate::math::Vec3;
use crate::obstacles::{mirror_normal, mirror_point, Obstacles};
use rayon::prelude::*;

/// A neighbour set for one pass: a subset of the surface points plus the ghosts obstacles
/// reflect from them, with a grid and the local densities of eq 2 at one radius.
pub(crate) struct Cloud<'a> {
    /// Positions (real first, then ghosts).
    pub(crate) pos: Vec<Vec3>,
    /// Normals (mirrored for ghosts).
    pub(crate) nrm: Vec<Vec3>,
    /// Index of the source surface point of each entry.
    pub(crate) src: Vec<u32>,
    /// Per ghost (entry `n_real + k`): the real entry it mirrors and the obstacle's unit
    /// gradient there (its normal is mirrored again from these when the normals change).
    pub(crate) mirror: Vec<(u32, Vec3)>,
    /// Number of real (non-ghost) entries.
    pub(crate) n_real: usize,
    /// Grid over `pos` (over the ghosts only, entry `n_real + k` at slot index `k`, when
    /// `ghost_grid` is set: the real entries are then found through the frame's candidates).
    pub(crate) grid: Grid,
    /// Whether `grid` holds the ghosts only (see [`Cloud::build_verlet`]).
    pub(crate) ghost_grid: bool,
    /// ρ^δ of every entry over the cloud.
    pub(crate) rho: Vec<f32>,
    /// `1/ρ` of every entry (0 where ρ is not positive), for the lane sums.
    pub(crate) irho: Vec<f32>,
    /// The radius δ of the densities and of the queries.
    pub(crate) radius: f32,
    /// Per surface point, the entries within `radius` of it (see [`Cloud::build_listed`] and
    /// [`Cloud::build_verlet`]).
    pub(crate) lists: Option<Listing<'a>>,
}

/// How a cloud lists the entries near each surface point.
pub(crate) enum Listing<'a> {
    /// Lists of their own.
    Own(Lists),
    /// The frame's candidates (entry = member rank), filtered by distance while walked, then
    /// the ghosts near the point (`ghosts[ghost_start[i]..ghost_start[i + 1]]`; no ghosts
    /// when `ghost_start` is empty).
    Frame {
        v: &'a verlet::Verlet,
        ghost_start: Vec<u32>,
        ghosts: Vec<u32>,
    },
}

impl Cloud<'static> {
    /// Builds a cloud from the surface points listed in `subset` (all when `None`).
    pub(crate) fn build(
        x: &[Vec3],
        n: &[Vec3],
        subset: Option<&[u32]>,
        obstacles: &Obstacles,
        radius: f32,
    ) -> Cloud<'static> {
        Cloud::assemble_with(x, n, subset, obstacles, radius, true, false)
    }

    /// [`Cloud::build`] plus the neighbour lists of every surface point `x[i]` over the cloud:
    /// the passes that query the cloud at the points themselves (while `x` is unchanged) walk
    /// a list instead of the grid, and the densities come from the same lists. Every result is
    /// the same as through the grid, bit for bit.
    pub(crate) fn build_listed(
        x: &[Vec3],
        n: &[Vec3],
        subset: Option<&[u32]>,
        obstacles: &Obstacles,
        radius: f32,
    ) -> Cloud<'static> {
        let mut c = Cloud::assemble_with(x, n, subset, obstacles, radius, false, false);
        let lists = Lists::build(&c.grid, x, radius);
        // Entry e sits at x[src[e]] (real) or is a ghost (queried through the grid).
        c.lists = Some(Listing::Own(lists));
        c.set_rho(c.densities(None));
        c
    }

    fn assemble_with(
        x: &[Vec3],
        n: &[Vec3],
        subset: Option<&[u32]>,
        obstacles: &Obstacles,
        radius: f32,
        with_densities: bool,
        ghost_grid: bool,
    ) -> Cloud<'static> {
        // Copied in parallel: the arrays are fresh pages (the first touch is a page fault).
        let (mut pos, mut nrm, mut src): (Vec<Vec3>, Vec<Vec3>, Vec<u32>) = match subset {
            Some(s) => (gather_at(x, s), gather_at(n, s), par_copy(s)),
            None => (
                par_copy(x),
                par_copy(n),
                (0..x.len() as u32).into_par_iter().collect(),
            ),
        };
        let n_real = pos.len();
        let mut mirror = Vec::new();
        if !obstacles.is_empty() {
            let mirrors = obstacles.mirrors(&pos, radius);
            pos.reserve_exact(mirrors.len());
            nrm.reserve_exact(mirrors.len());
            src.reserve_exact(mirrors.len());
            mirror.reserve_exact(mirrors.len());
            for (k, s, g) in mirrors {
                let (p, n, i) = (pos[k as usize], nrm[k as usize], src[k as usize]);
                pos.push(mirror_point(&p, s, &g));
                nrm.push(mirror_normal(&n, &g));
                src.push(i);
                mirror.push((k, g));
            }
        }
        let grid = if ghost_grid {
            Grid::build(&pos[n_real..], radius.max(1e-12))
        } else {
            Grid::build(&pos, radius.max(1e-12))
        };
        debug_assert!(!(ghost_grid && with_densities));
        let (rho, irho) = (par_filled(pos.len(), 1.0), par_filled(pos.len(), 1.0));
        let mut c = Cloud {
            pos,
            nrm,
            src,
            mirror,
            n_real,
            grid,
            rho,
            irho,
            radius,
            lists: None,
            ghost_grid,
        };
        if with_densities {
            // Through the grid, summed like the listed clouds' (the same bits).
            c.set_rho(c.densities(None));
        }
        c
    }
}

impl<'a> Cloud<'a> {
    /// A cloud like [`Cloud::build_listed`] whose real entries near each point come from the
    /// frame's candidates `v` (members: `subset`, or every point when `None`), filtered by
    /// distance while walked instead of listed from a grid; `all` (every point a member) finds
    /// the points next to each ghost. Both must fit `x`. The neighbour sets are the grid's;
    /// their order is the candidates' (real entries first, then ghosts). Densities are all 1
    /// unless `densities`. A cloud of every point (`subset` `None`) gets a grid over its
    /// ghosts only; queries away from the points then go through [`Cloud::for_each_within`]
    /// with `all`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn build_verlet(
        x: &[Vec3],
        n: &[Vec3],
        subset: Option<&[u32]>,
        obstacles: &Obstacles,
        radius: f32,
        v: &'a verlet::Verlet,
        all: &verlet::Verlet,
        densities: bool,
    ) -> Cloud<'a> {
        // Entries are member ranks: the cloud's subset must be the candidates' members.
        assert_eq!(
            subset.map_or(x.len(), |s| s.len()),
            v.members(),
            "the cloud's subset is not the candidate lists' members"
        );
        let mut c = Cloud::assemble_with(x, n, subset, obstacles, radius, false, subset.is_none());
        // The ghosts next to each point, by point then entry.
        let (ghost_start, ghosts) = ghost_lists(x, &c.pos, c.n_real, radius, all);
        c.lists = Some(Listing::Frame {
            v,
            ghost_start,
            ghosts,
        });
        if densities {
            c.set_rho(c.densities(Some(all)));
        }
        c
    }

    /// The same cloud with lists of its own (no borrowed candidates).
    pub(crate) fn into_owned(self, x: &[Vec3]) -> Cloud<'static> {
        let listed = matches!(self.lists, Some(Listing::Frame { .. })).then(|| {
            Lists::from_rows(x.len(), |i, out| {
                self.near(Some(i), &x[i], |e, _| out.push(e))
            })
        });
        let own = match (listed, self.lists) {
            (Some(l), _) | (None, Some(Listing::Own(l))) => Some(Listing::Own(l)),
            _ => None,
        };
        Cloud {
            pos: self.pos,
            nrm: self.nrm,
            src: self.src,
            mirror: self.mirror,
            n_real: self.n_real,
            grid: self.grid,
            ghost_grid: self.ghost_grid,
            rho: self.rho,
            irho: self.irho,
            radius: self.radius,
            lists: own,
        }
    }

    /// ρ of every entry: real entries through the lists of their points, ghosts through
    /// [`Cloud::for_each_within`].
    fn densities(&self, all: Option<&verlet::Verlet>) -> Vec<f32> {
        let (pos, src, radius) = (&self.pos, &self.src, self.radius);
        (0..pos.len())
            .into_par_iter()
            .with_max_len(crate::par::GRAIN)
            .map_init(Near::default, |nb, e| {
                let p = &pos[e];
                let mut rho = 0.0f32;
                if e < self.n_real {
                    self.gather(Some(src[e] as usize), p, nb);
                    rho = near::density(&self.src(), nb);
                } else {
                    self.for_each_within(all, p, radius, |_, d2| rho += tri(d2.sqrt(), radius));
                }
                rho
            })
            .collect()
    }

    /// Sets the densities (and their inverses).
    fn set_rho(&mut self, rho: Vec<f32>) {
        self.irho = rho
            .par_iter()
            .map(|&r| if r > 0.0 { 1.0 / r } else { 0.0 })
            .collect();
        self.rho = rho;
    }

    /// Replaces the normals from per-surface-point normals (mirroring ghosts).
    pub(crate) fn set_normals(&mut self, n: &[Vec3]) {
        let src = &self.src[..self.n_real];
        self.nrm[..self.n_real]
            .par_iter_mut()
            .zip(src.par_iter())
            .for_each(|(m, &i)| *m = n[i as usize]);
        let (real, ghosts) = self.nrm.split_at_mut(self.n_real);
        for (gn, (k, g)) in ghosts.iter_mut().zip(&self.mirror) {
            *gn = mirror_normal(&real[*k as usize], g);
        }
    }

    /// Fills `ws` with the neighbours of `p` within the cloud radius and their weights
    /// (eq 3), keeping only those for which `keep(entry)` holds.
    #[inline]
    #[cfg(test)]
    pub(crate) fn weights<F: Fn(u32) -> bool>(&self, p: &Vec3, ws: &mut WeightSet, keep: F) {
        self.weights_at(None, p, ws, keep)
    }

    /// [`Cloud::weights`] at surface point `at` (its position `p`), through its list when the
    /// cloud has lists.
    #[inline]
    pub(crate) fn weights_at<F: Fn(u32) -> bool>(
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
    pub(crate) fn for_each_within<F: FnMut(u32, f32)>(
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
    pub(crate) fn any_within(&self, all: Option<&verlet::Verlet>, p: &Vec3, radius: f32) -> bool {
        self.scan(all, p, radius, |_, _| true)
    }

    /// [`Cloud::for_each_within`] until `f` returns true; returns whether it did.
    #[inline]
    pub(crate) fn scan<F: FnMut(u32, f32) -> bool>(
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

    /// Fills `out` with the indices of the entries near `p` for the lane sums of
    /// [`near`]: [`Cloud::near`]'s entries in its order, plus (listed from the frame's
    /// candidates) candidates beyond the radius, which the sums weigh zero (`at`: the surface
    /// point at `p`, whose list is walked when the cloud has lists).
    pub(crate) fn gather(&self, at: Option<usize>, p: &Vec3, out: &mut Near) {
        out.start(p, self.radius);
        match (at, &self.lists) {
            (Some(at), Some(Listing::Own(l))) => out.extend(l.of(at)),
            (
                Some(at),
                Some(Listing::Frame {
                    v,
                    ghost_start,
                    ghosts,
                }),
            ) => {
                out.extend(v.candidates(at));
                if !ghost_start.is_empty() {
                    out.extend(&ghosts[ghost_start[at] as usize..ghost_start[at + 1] as usize]);
                }
            }
            _ => {
                debug_assert!(
                    !self.ghost_grid,
                    "a ghost-grid cloud is gathered at its points"
                );
                self.grid
                    .for_each_within(p, self.radius, |j, _| out.push(j));
            }
        }
        out.finish();
    }

    /// The ghost entries listed next to surface point `at` (a superset of those within the
    /// radius) when the cloud walks the frame's candidates, else `None`.
    #[inline]
    pub(crate) fn frame_ghosts(&self, at: usize) -> Option<&[u32]> {
        match &self.lists {
            Some(Listing::Frame {
                ghost_start,
                ghosts,
                ..
            }) => Some(if ghost_start.is_empty() {
                &[]
            } else {
                &ghosts[ghost_start[at] as usize..ghost_start[at + 1] as usize]
            }),
            _ => None,
        }
    }

    /// The arrays the lane sums read.
    #[inline]
    pub(crate) fn src(&self) -> near::Src<'_> {
        near::Src {
            pos: &self.pos,
            nrm: &self.nrm,
            irho: &self.irho,
        }
    }

    /// Calls `f(entry, d²)` for the entries within the radius of `p`, in grid order: from the
    /// list of surface point `at` (whose position must be `p`) when there are lists, else
    /// through the grid.
    #[inline]
    pub(crate) fn near<F: FnMut(u32, f32)>(&self, at: Option<usize>, p: &Vec3, mut f: F) {
        match (at, &self.lists) {
            (Some(i), Some(Listing::Own(l))) => {
                for &j in l.of(i) {
                    f(j, dist2(&self.pos[j as usize], p));
                }
            }
            (
                Some(i),
                Some(Listing::Frame {
                    v,
                    ghost_start,
                    ghosts,
                }),
            ) => {
                let r2 = self.radius * self.radius;
                for &e in v.candidates(i) {
                    let d2 = dist2(&self.pos[e as usize], p);
                    if d2 < r2 {
                        f(e, d2);
                    }
                }
                if !ghost_start.is_empty() {
                    let gs = &ghosts[ghost_start[i] as usize..ghost_start[i + 1] as usize];
                    for &g in gs {
                        f(g, dist2(&self.pos[g as usize], p));
                    }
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

/// The ghosts (entries `n_real..` of `pos`) within `radius` of each point of `x`, found by
/// querying `all` (every point a member, fitting `x`) around each ghost: `(start, entries)`
/// with the entries of point `i`, ascending, at `entries[start[i]..start[i + 1]]`; both
/// empty when no point has a ghost that close.
fn ghost_lists(
    x: &[Vec3],
    pos: &[Vec3],
    n_real: usize,
    radius: f32,
    all: &verlet::Verlet,
) -> (Vec<u32>, Vec<u32>) {
    let mut pairs: Vec<(u32, u32)> =
        crate::par::par_append(pos.len() - n_real, |k, _: &mut (), out| {
            let g = n_real + k;
            all.for_each_within(x, &pos[g], radius, |i, _| out.push((i, g as u32)));
        });
    if pairs.is_empty() {
        return (Vec::new(), Vec::new());
    }
    pairs.par_sort_unstable();
    // start[i]: the number of pairs of the points before i (in parallel chunks, each finding
    // its first pair by bisection).
    const CHUNK: usize = 8192;
    let mut start = vec![0u32; x.len() + 1];
    start
        .par_chunks_mut(CHUNK)
        .enumerate()
        .for_each(|(c, chunk)| {
            let base = c * CHUNK;
            let mut k = pairs.partition_point(|&(i, _)| (i as usize) < base);
            for (o, s) in chunk.iter_mut().enumerate() {
                while k < pairs.len() && (pairs[k].0 as usize) < base + o {
                    k += 1;
                }
                *s = k as u32;
            }
        });
    (start, pairs.into_par_iter().map(|(_, g)| g).collect())
}

/// `|a − b|²` with the arithmetic of the grid queries (so listed and queried neighbours get
/// the same bits).
#[inline(always)]
fn dist2(a: &Vec3, b: &Vec3) -> f32 {
    let (dx, dy, dz) = (a.x - b.x, a.y - b.y, a.z - b.z);
    dx * dx + dy * dy + dz * dz
}

/// A copy of `v` made in parallel (fresh pages are faulted in on both threads).
fn par_copy<T: Copy + Send + Sync>(v: &[T]) -> Vec<T> {
    let mut out = Vec::with_capacity(v.len());
    out.par_extend(v.par_iter().copied());
    out
}

/// `n` copies of `value`, written in parallel.
fn par_filled<T: Copy + Send + Sync>(n: usize, value: T) -> Vec<T> {
    let mut out = Vec::with_capacity(n);
    out.par_extend(rayon::iter::repeat_n(value, n));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::obstacles::ObstacleSpec;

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

    /// A domain box around the sheet: the sheet's first column lies next to its x = 0 wall;
    /// a `z_max` within the sheet's depth (0–3) puts a second wall across it.
    fn walls(z_max: f32) -> Obstacles {
        Obstacles::from_specs(&[ObstacleSpec::Domain {
            min: [0.0, 0.0, -1.0],
            max: [10.0, 10.0, z_max],
        }])
    }

    /// A subset of `n` points: two in every three.
    fn two_in_three(n: usize) -> Vec<u32> {
        (0..n as u32).filter(|i| i % 3 != 1).collect()
    }

    #[test]
    fn listed_clouds_give_the_grid_results_bit_for_bit() {
        let (x, n) = sheet();
        let obst = walls(10.0);
        let subset = two_in_three(x.len());
        for (sub, radius) in [(None, 0.06f32), (Some(&subset[..]), 0.16)] {
            let plain = Cloud::build(&x, &n, sub, &obst, radius);
            let listed = Cloud::build_listed(&x, &n, sub, &obst, radius);
            assert!(plain.pos.len() > plain.n_real, "the wall must make ghosts");
            assert_eq!(plain.pos, listed.pos);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&plain.rho), bits(&listed.rho));
            // Both against eq 2 summed plainly (to rounding: the clouds sum in lanes).
            let plainly = crate::kernel::densities(&plain.pos, &plain.grid, radius);
            for (a, b) in plain.rho.iter().zip(&plainly) {
                assert!((a - b).abs() <= 1e-5 * b.max(1.0), "{a} vs {b}");
            }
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

    /// New normals reach the ghosts mirrored exactly as building the cloud with them would
    /// mirror them (every ghost, bit for bit), from clouds over every point and over a subset.
    #[test]
    fn set_normals_mirrors_the_ghosts_as_a_fresh_build() {
        let (x, n) = sheet();
        // Two walls meeting at a corner, so some entries have two ghosts.
        let obst = walls(2.0);
        let n2: Vec<Vec3> = n
            .iter()
            .enumerate()
            .map(|(k, v)| v + Vec3::new((k as f32).sin(), 0.2, (k as f32 * 0.7).cos()) * 0.5)
            .map(|v| v.normalize())
            .collect();
        let subset = two_in_three(x.len());
        for (sub, radius) in [(None, 0.06f32), (Some(&subset[..]), 0.16)] {
            let mut c = Cloud::build(&x, &n, sub, &obst, radius);
            assert!(c.pos.len() > c.n_real, "the walls must make ghosts");
            let fresh = Cloud::build(&x, &n2, sub, &obst, radius);
            assert_ne!(c.nrm, fresh.nrm);
            c.set_normals(&n2);
            assert_eq!(c.pos, fresh.pos);
            let bits = |v: &[Vec3]| v.iter().map(|p| p.map(f32::to_bits)).collect::<Vec<_>>();
            assert_eq!(bits(&c.nrm), bits(&fresh.nrm));
            assert_eq!(c.mirror.len(), c.pos.len() - c.n_real);
        }
    }

    /// Clouds listed from the frame's candidates (after moves within half the skin) hold the
    /// grid's neighbour sets, densities equal up to summation order, and the ghost-grid cloud
    /// answers queries anywhere like a full grid.
    #[test]
    fn verlet_clouds_hold_the_grid_neighbours() {
        let (x0, n) = sheet();
        let obst = walls(10.0);
        let skin = 0.02f32;
        let subset = two_in_three(x0.len());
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
            let owned =
                Cloud::build_verlet(&x, &n, sub, &obst, radius, v, &vall, true).into_owned(&x);
            let at = |c: &Cloud, i: usize| {
                let mut l = Vec::new();
                c.near(Some(i), &x[i], |e, _| l.push(e));
                l
            };
            for i in 0..x.len() {
                let want = sorted(&at(&grid, i));
                assert_eq!(want, sorted(&at(&listed, i)), "point {i}");
                assert_eq!(at(&listed, i), at(&owned, i), "point {i}");
            }
            assert_eq!(listed.rho, owned.rho);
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
