//! Insertion and deletion (§3.4, Figure 4), deterministic.
//!
//! Deletion: of any pair closer than `delete_distance` (¾λf) the newer point (larger id) goes.
//! A parallel pass finds the points that have an older point that close; one sequential pass
//! over those, in id order, resolves chains deterministically (whatever the storage order).
//!
//! Insertion: each point probes `insert_distance` (λf) along its tangential repulsion
//! direction (then, if that is blocked, five more tangent directions 60° apart); if nothing
//! lies within λf of a probe, a point is born there. Candidates are
//! accepted sequentially in parent order (so two parents never insert on top of each other).
//! New points inherit `d`, `v`, `a` and the mask by triangular-weighted interpolation over
//! 2λf — the reference implementation interpolates over λf, where by construction no old
//! point exists, so its new points always start with zero wave state.

use super::cloud::Cloud;
use super::flags::flagged;
use super::near::Near;
use super::points::SurfacePoints;
use super::regularize::{tangent_push_near, Push};
use crate::cells::cell_of;
use crate::grid::Grid;
use crate::kernel::tri;
use crate::math::tangent_frame;
use crate::math::Vec3;
use crate::obstacles::Obstacles;
use rayon::prelude::*;
use rustc_hash::FxHashMap;

/// Flags which points survive the thinning (`keep[i]`).
pub(crate) fn thin(x: &[Vec3], id: &[u64], delete_distance: f32) -> Vec<bool> {
    let grid = Grid::build(x, delete_distance);
    // Parallel: the older points that close to each point (most points have none when
    // thinning at the deletion distance; a handful when choosing representatives).
    let older = super::lists::Lists::from_rows(x.len(), |i, out| {
        let base = out.len();
        grid.collect_within(&x[i], delete_distance, out);
        // Branch-free filter (about half the neighbours are older).
        let mut w = base;
        for k in base..out.len() {
            let j = out[k];
            out[w] = j;
            w += (id[j as usize] < id[i]) as usize;
        }
        out.truncate(w);
    });
    let crowded: Vec<u32> = (0..x.len() as u32)
        .into_par_iter()
        .filter(|&i| !older.of(i as usize).is_empty())
        .collect();
    id_order_pass(crowded, id, vec![true; x.len()], |i, keep| {
        older.of(i).iter().any(|&j| keep[j as usize])
    })
}

/// The sequential part of thinning, in id order over the `crowded` points (those with an
/// older point too close; the others always stay): a point goes when `blocked(i, keep)`, i.e.
/// an older point that stays is too close. Deterministic whatever the storage order.
fn id_order_pass(
    mut crowded: Vec<u32>,
    id: &[u64],
    mut keep: Vec<bool>,
    blocked: impl Fn(usize, &[bool]) -> bool,
) -> Vec<bool> {
    crowded.par_sort_unstable_by_key(|&i| id[i as usize]);
    for &i in &crowded {
        let i = i as usize;
        keep[i] = !blocked(i, &keep);
    }
    keep
}

/// [`thin`] over the frame's candidate lists (`v`, every point a member, fitting `x`), among
/// the points flagged `alive` (the others are gone already and block nothing). The same
/// decisions as `thin` over the alive points.
pub(crate) fn thin_listed(
    x: &[Vec3],
    id: &[u64],
    delete_distance: f32,
    alive: &[bool],
    v: &super::verlet::Verlet,
) -> Vec<bool> {
    let r2 = delete_distance * delete_distance;
    let close = |i: usize, j: u32| {
        let j = j as usize;
        let (a, b) = (&x[i], &x[j]);
        let (dx, dy, dz) = (a.x - b.x, a.y - b.y, a.z - b.z);
        id[j] < id[i] && dx * dx + dy * dy + dz * dz < r2
    };
    let crowded: Vec<u32> = (0..x.len() as u32)
        .into_par_iter()
        .filter(|&i| {
            let i = i as usize;
            alive[i]
                && v.candidates(i)
                    .iter()
                    .any(|&j| alive[j as usize] && close(i, j))
        })
        .collect();
    id_order_pass(crowded, id, alive.to_vec(), |i, keep| {
        v.candidates(i)
            .iter()
            .any(|&j| keep[j as usize] && close(i, j))
    })
}

/// A point to be born.
#[derive(Clone, Debug)]
pub(crate) struct Birth {
    pub(crate) x: Vec3,
    pub(crate) n: Vec3,
    pub(crate) d: f32,
    pub(crate) v: f32,
    pub(crate) a: f32,
    pub(crate) mask: f32,
    /// The point whose probe found the hole.
    pub(crate) parent: u32,
    /// The band level interpolated like the wave state (NaN where no neighbour has one).
    pub(crate) level: f32,
}

/// cos/sin of 60°, 120°, …, 300°.
const SIXTHS: [(f32, f32); 5] = [
    (0.5, 0.866_025_4),
    (-0.5, 0.866_025_4),
    (-1.0, 0.0),
    (-0.5, -0.866_025_4),
    (0.5, -0.866_025_4),
];

/// Insertion candidates, accepted deterministically. `cloud` is the λf cloud (with ghosts)
/// of the current points; `all`, when given, the frame's candidate lists over every point,
/// fitting the current positions (the cloud answers queries through them). `pushes`, when
/// given, are the points' tangent repulsions as the regularization weighed them
/// ([`super::regularize::regularize`], before the points moved by a fraction of λf): the
/// probes go along them instead of sums over the cloud (the maintenance loop's case; the
/// cloud's neighbour sums were a tenth of a pass's time, for a few dozen births in 66k points).
pub(crate) fn births(
    pts: &SurfacePoints,
    cloud: &Cloud,
    insert_distance: f32,
    interp_radius: f32,
    obstacles: &Obstacles,
    all: Option<&super::verlet::Verlet>,
    pushes: Option<&[Push]>,
) -> Vec<Birth> {
    let probe_r = insert_distance * (1.0 - 1e-3);
    let probe_r2 = probe_r * probe_r;
    // The neighbours within λf (the tangent push's query) block most probes; only a probe
    // they leave free is checked against the whole cloud.
    let cands: Vec<Option<(Vec3, u32)>> = pts
        .x
        .par_iter()
        .zip(pts.n.par_iter())
        .with_max_len(crate::par::GRAIN)
        .enumerate()
        .map_init(
            || (Near::default(), Vec::<u32>::new()),
            |(nb, listed), (i, (xi, ni))| {
                if ni.norm_squared() < 0.5 {
                    return None;
                }
                // The regularization's repulsion when given, else the same sums as
                // `tangent_push` over the cloud.
                let given = pushes.map(|p| p[i]);
                let (push, count) = match given {
                    Some(p) => (p.push, p.count),
                    None => {
                        cloud.gather(Some(i), xi, nb);
                        tangent_push_near(cloud, nb, ni)
                    }
                };
                let len = push.norm();
                // A full, balanced neighbourhood (six neighbours within λf, little net push)
                // has no hole next to it: skip the probes.
                if count >= 7 && len < 0.25 {
                    return None;
                }
                // The frame's candidates of the point reach farther than its neighbours (up to
                // λf + skin; the real neighbours are among them, so only the ghosts of the
                // neighbourhood are tested beside them): one of them within the probe radius
                // blocks the probe as surely as the full query would, which then runs only for
                // the probes they leave free.
                let cands = all.map_or(&[][..], |v| v.candidates(i));
                let n_real = cloud.n_real;
                let d2 = |j: u32, c: &Vec3| {
                    let q = cloud.pos[j as usize];
                    let (dx, dy, dz) = (q.x - c.x, q.y - c.y, q.z - c.z);
                    dx * dx + dy * dy + dz * dz
                };
                let blocks = |j: u32, c: &Vec3| d2(j, c) < probe_r2;
                // The entries of the neighbourhood (within the radius) that the candidates do
                // not hold: all without candidates, else the ghosts.
                listed.clear();
                let r2 = cloud.radius * cloud.radius;
                match (all, cloud.frame_ghosts(i)) {
                    (Some(_), Some(g)) => {
                        listed.extend(g.iter().copied().filter(|&j| d2(j, xi) < r2))
                    }
                    _ => {
                        if given.is_some() {
                            cloud.gather(Some(i), xi, nb);
                        }
                        listed.extend(nb.e[..nb.len()].iter().copied().filter(|&j| {
                            (all.is_none() || j as usize >= n_real) && d2(j, xi) < nb.r2
                        }))
                    }
                }
                let free = |c: &Vec3| {
                    !listed.iter().any(|&j| blocks(j, c))
                        && !cands.iter().any(|&j| blocks(j, c))
                        && !cloud.any_within(all, c, probe_r)
                        && obstacles.min_distance(c) > 0.0
                };
                // The paper probes along the repulsion direction only; a point inside a
                // regular chain has no net repulsion and never sees the hole beside it, so
                // when that probe is blocked and the point has few neighbours (a full
                // hexagonal neighbourhood has six), five more tangent directions 60° apart
                // are tried.
                let first = if len > 1e-4 {
                    push / len
                } else {
                    tangent_frame(ni).0
                };
                let c = xi + first * insert_distance;
                if free(&c) {
                    return Some((c, i as u32));
                }
                if count > 4 {
                    return None;
                }
                let side = ni.cross(&first);
                for (cos, sin) in SIXTHS {
                    let c = xi + (first * cos + side * sin) * insert_distance;
                    if free(&c) {
                        return Some((c, i as u32));
                    }
                }
                None
            },
        )
        .collect();
    // Sequential acceptance against the already accepted births.
    let inv = 1.0 / insert_distance;
    let mut accepted: FxHashMap<[i32; 3], Vec<Vec3>> = FxHashMap::default();
    let mut chosen: Vec<(Vec3, u32)> = Vec::new();
    for (c, parent) in cands.into_iter().flatten() {
        let k = cell_of(&c, inv);
        let mut clash = false;
        'outer: for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some(v) = accepted.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                        if v.iter().any(|q| (q - c).norm_squared() < probe_r * probe_r) {
                            clash = true;
                            break 'outer;
                        }
                    }
                }
            }
        }
        if !clash {
            accepted.entry(k).or_default().push(c);
            chosen.push((c, parent));
        }
    }
    if chosen.is_empty() {
        return Vec::new();
    }
    // Wave state by interpolation over the old points within `interp_radius` (through the
    // cloud's grid: its real entries are the points; ghosts are left out).
    let real = cloud.n_real;
    debug_assert_eq!(real, pts.len());
    chosen
        .par_iter()
        .with_max_len(crate::par::GRAIN)
        .map(|(c, parent)| {
            let mut sw = 0.0f32;
            let (mut d, mut v, mut a, mut m) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
            let (mut lw, mut l) = (0.0f32, 0.0f32);
            let np = pts.n[*parent as usize];
            cloud.for_each_within(all, c, interp_radius, |j, d2| {
                let j = j as usize;
                if j >= real || pts.n[j].dot(&np) <= 0.0 {
                    return;
                }
                let w = tri(d2.sqrt(), interp_radius);
                sw += w;
                d += w * pts.d[j];
                v += w * pts.v[j];
                a += w * pts.a[j];
                m += w * pts.mask[j];
                if pts.level[j].is_finite() {
                    lw += w;
                    l += w * pts.level[j];
                }
            });
            let p = *parent as usize;
            let (d, v, a, m) = if sw > 0.0 {
                (d / sw, v / sw, a / sw, m / sw)
            } else {
                (pts.d[p], pts.v[p], pts.a[p], pts.mask[p])
            };
            Birth {
                x: *c,
                n: np,
                d,
                v,
                a,
                mask: m,
                parent: *parent,
                level: if lw > 0.0 { l / lw } else { pts.level[p] },
            }
        })
        .collect()
}

/// The representative subset for λc-scale neighbourhoods (the paper's Section 5 proposal):
/// a Poisson-disk subset with spacing `spacing`, chosen greedily in id order (older points
/// first, so the choice is stable over time and independent of the storage order), or every point (`None`) when `spacing` is not
/// larger than `lambda_f`. A blue-noise subset keeps the quadrature of the λc sums unbiased;
/// picking one point per grid cell biases them along the cell planes.
pub(crate) fn representatives(
    x: &[Vec3],
    id: &[u64],
    spacing: f32,
    lambda_f: f32,
) -> Option<Vec<u32>> {
    if spacing <= lambda_f || x.is_empty() {
        return None;
    }
    let keep = thin(x, id, spacing);
    Some(flagged(&keep))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_the_older_point_of_each_close_pair() {
        let x = vec![
            Vec3::zeros(),
            Vec3::new(0.1, 0.0, 0.0),
            Vec3::new(0.2, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
        ];
        let keep = thin(&x, &[1, 2, 3, 4], 0.15);
        // 1 is too close to 0 (older) and goes; 2 is then only close to 1, which is gone.
        assert_eq!(keep, vec![true, false, true, true]);
    }

    /// A 13 × 13 patch at spacing 0.1 with a hole in the middle (one point of its rim kept).
    fn holed_patch() -> SurfacePoints {
        let mut pts = SurfacePoints::default();
        let mut id = 0;
        for i in -6..=6 {
            for j in -6..=6 {
                if i32::abs(i) <= 1 && i32::abs(j) <= 1 && !(i == -1 && j == 0) {
                    continue; // a hole, one point of its rim kept
                }
                pts.push(
                    Vec3::new(i as f32 * 0.1, 0.0, j as f32 * 0.1),
                    Vec3::y(),
                    (0.01, 0.0, 0.02),
                    1.0,
                    id,
                    0.5,
                );
                id += 1;
            }
        }
        pts
    }

    /// Births given the repulsion the regularization weighed are those the cloud's own sums
    /// give (the same cloud here), and follow what they are given.
    #[test]
    fn insertion_probes_along_the_given_repulsion() {
        let pts = holed_patch();
        let obst = Obstacles::default();
        let cloud = Cloud::build(&pts.x, &pts.n, None, &obst, 0.1);
        let mut nb = Near::default();
        let pushes: Vec<Push> = (0..pts.len())
            .map(|i| {
                cloud.gather(Some(i), &pts.x[i], &mut nb);
                let (push, count) = tangent_push_near(&cloud, &nb, &pts.n[i]);
                Push { push, count }
            })
            .collect();
        let own = births(&pts, &cloud, 0.1, 0.2, &obst, None, None);
        let given = births(&pts, &cloud, 0.1, 0.2, &obst, None, Some(&pushes));
        assert!(!own.is_empty());
        let at = |b: &[Birth]| b.iter().map(|b| b.x).collect::<Vec<_>>();
        assert_eq!(at(&own), at(&given));
        // A full, balanced neighbourhood everywhere: no probe at all.
        let balanced = vec![
            Push {
                push: Vec3::zeros(),
                count: 8
            };
            pts.len()
        ];
        assert!(births(&pts, &cloud, 0.1, 0.2, &obst, None, Some(&balanced)).is_empty());
    }

    #[test]
    fn insertion_fills_a_hole_and_inherits_waves() {
        let pts = holed_patch();
        let cloud = Cloud::build(&pts.x, &pts.n, None, &Obstacles::default(), 0.1);
        let b = births(&pts, &cloud, 0.1, 0.2, &Obstacles::default(), None, None);
        // Births happen in the hole and outside the patch's open rim, nowhere else.
        let in_hole: Vec<&Birth> = b
            .iter()
            .filter(|nb| nb.x.x.abs() <= 0.2 && nb.x.z.abs() <= 0.2)
            .collect();
        assert!(!in_hole.is_empty());
        for nb in &b {
            let inside_patch = nb.x.x.abs() < 0.55 && nb.x.z.abs() < 0.55;
            assert!(
                !inside_patch || in_hole.iter().any(|h| h.x == nb.x),
                "{:?}",
                nb.x
            );
        }
        for nb in &in_hole {
            assert!((nb.d - 0.01).abs() < 1e-6 && (nb.a - 0.02).abs() < 1e-6);
        }
        // Accepted births never overlap.
        for i in 0..b.len() {
            for j in 0..i {
                assert!((b[i].x - b[j].x).norm() >= 0.0999);
            }
        }
    }
}
