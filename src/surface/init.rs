//! Surface initialization (§3.2): sample every coarse particle's sphere of radius R at
//! spacing ≈ λf and keep the samples that no other sphere contains.
//!
//! Coverage is decided per particle from the spherical caps its neighbours cut out of its
//! sphere (a neighbour at distance d covers the directions within `acos(d/2R)` of it), which
//! is exact and costs a few dot products per sample. Particles whose sphere a coarse probe of
//! 64 directions finds fully covered by their close neighbours are skipped (an allowed
//! speed-up: deep interior particles produce no surviving sample; any tiny gap left is filled
//! by insertion during the first frame's maintenance). Directions come from a Fibonacci
//! lattice, which covers the whole sphere, poles included.

use crate::math::Vec3;
use crate::obstacles::Obstacles;
use crate::params::Resolved;
use crate::surface::band::CoarseField;
use rayon::prelude::*;

/// `n` Fibonacci-lattice unit directions, rotated by `twist` radians about the pole.
pub fn fibonacci_sphere(n: usize, twist: f32) -> Vec<Vec3> {
    (0..n).map(|i| fibonacci_direction(i, n, twist)).collect()
}

/// Direction `i` of [`fibonacci_sphere`]`(n, twist)`.
#[inline]
pub(crate) fn fibonacci_direction(i: usize, n: usize, twist: f32) -> Vec3 {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let y = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
    let r = (1.0 - y * y).max(0.0).sqrt();
    let th = golden * i as f64 + twist as f64;
    Vec3::new((r * th.cos()) as f32, y as f32, (r * th.sin()) as f32)
}

/// Number of samples on a sphere of radius `radius` for a hexagonal spacing `spacing`.
pub(crate) fn samples_for(radius: f32, spacing: f32) -> usize {
    let area_per_point = 0.5 * 3f32.sqrt() * spacing * spacing;
    ((4.0 * std::f32::consts::PI * radius * radius / area_per_point).ceil() as usize).max(8)
}

/// The directions of a sphere that another sphere of the same radius contains: those within
/// `acos(cos)` of `dir` (strictly).
pub(crate) struct Cap {
    pub(crate) dir: Vec3,
    pub(crate) cos: f32,
}

/// The caps the neighbours of particle `k` within `search` cut out of its sphere of `radius`,
/// largest first, into `v` (emptied first: one buffer serves every particle a thread
/// samples); of duplicate positions the lower index keeps its samples.
pub(crate) fn caps_into(field: &CoarseField, k: usize, radius: f32, search: f32, v: &mut Vec<Cap>) {
    v.clear();
    let c = field.position(k);
    field.grid.for_each_within(&c, search, |j, d2| {
        if j as usize == k {
            return;
        }
        let d = d2.sqrt();
        if d <= 1e-7 * radius {
            // A duplicate position covers everything; keep only one of the two.
            if (j as usize) < k {
                v.push(Cap {
                    dir: Vec3::x(),
                    cos: -2.0,
                });
            }
            return;
        }
        v.push(Cap {
            dir: (field.position(j as usize) - c) / d,
            cos: d / (2.0 * radius),
        });
    });
    // Largest caps first: most samples are rejected by the first few.
    v.sort_unstable_by(|a, b| a.cos.total_cmp(&b.cos));
}

/// For each particle of `field`: true when its sphere of `radius` is certainly covered by
/// the other particles' spheres, so it keeps no sample (the caps test would reject all of
/// them). Decided on a grid of cells of about `radius`/2: a cell lies strictly inside some
/// sphere when a particle is within `radius − ` half its diagonal of its centre, and a
/// particle is buried when every cell within two cells of its own on each axis (all that its
/// sphere can reach) is such a cell. Linear in the particles, where the caps test costs a
/// neighbour search and a sort per particle; deep inside a pool that skips most of them.
pub(crate) fn buried(field: &CoarseField, radius: f32) -> Vec<bool> {
    let n = field.len();
    if n == 0 || radius.is_nan() || radius <= 0.0 {
        return vec![false; n];
    }
    // (The positions are read from the field each time: a copy would add 12 bytes per
    // particle to the first frame's peak memory.)
    let (lo, hi) = (0..n).map(|k| field.position(k)).fold(
        (Vec3::repeat(f32::INFINITY), Vec3::repeat(f32::NEG_INFINITY)),
        |(lo, hi), p| (lo.inf(&p), hi.sup(&p)),
    );
    // Slightly over radius/2, so that the sphere spans at most two cells on each side of its
    // centre's cell even with rounding.
    let h = 0.5 * radius * 1.001;
    let dims: Vec<usize> = (0..3).map(|a| ((hi[a] - lo[a]) / h) as usize + 1).collect();
    let cells = dims[0]
        .checked_mul(dims[1])
        .and_then(|c| c.checked_mul(dims[2]));
    // A domain too large for the grid (sparse particles far apart) gets no shortcut.
    let Some(cells) = cells.filter(|&c| c <= 64 * n.max(1 << 16)) else {
        return vec![false; n];
    };
    let index = |p: &Vec3| -> [usize; 3] {
        std::array::from_fn(|a| (((p[a] - lo[a]) / h) as usize).min(dims[a] - 1))
    };
    let flat = |i: [usize; 3]| (i[0] * dims[1] + i[1]) * dims[2] + i[2];
    // Cells strictly inside a sphere, with a margin far above the caps test's rounding.
    let inner = radius * 0.9999 - h * 0.5 * 3f32.sqrt();
    // One thread: neighbouring particles mark the same cells, which threads would have to
    // share atomically; the pass is a small part of the sampling it saves.
    let mut full = vec![false; cells];
    let r2 = inner * inner;
    for p in (0..n).map(|k| field.position(k)) {
        // Per axis: the cells whose centre is within `inner`, and the squared offsets.
        let mut axes = [[(0usize, 0f32); 4]; 3];
        let mut counts = [0usize; 3];
        for a in 0..3 {
            let t = (p[a] - lo[a]) / h;
            let s = (t - inner / h).floor().max(0.0) as usize;
            let e = ((t + inner / h).floor().max(0.0) as usize).min(dims[a] - 1);
            for i in s..=e.min(s + 3) {
                let d = (i as f32 + 0.5 - t) * h;
                axes[a][counts[a]] = (i, d * d);
                counts[a] += 1;
            }
        }
        for &(i, dx) in &axes[0][..counts[0]] {
            for &(j, dy) in &axes[1][..counts[1]] {
                if dx + dy >= r2 {
                    continue;
                }
                for &(k, dz) in &axes[2][..counts[2]] {
                    if dx + dy + dz < r2 {
                        full[flat([i, j, k])] = true;
                    }
                }
            }
        }
    }
    // Erosion by a box of ±2 cells, one axis at a time (cells beyond the grid hold nothing).
    for axis in 0..3 {
        let len = dims[axis];
        let stride = match axis {
            0 => dims[1] * dims[2],
            1 => dims[2],
            _ => 1,
        };
        // The lines along the axis start at the cells whose coordinate on it is 0.
        let starts = (0..cells / (len * stride))
            .flat_map(|outer| (0..stride).map(move |inner| outer * len * stride + inner));
        for start in starts {
            // Runs of full cells along the axis: a cell stays full when the run around it
            // reaches 2 cells either way. In place: a run's two end cells on each side are
            // cleared once the scan has passed it.
            let mut run_start = 0;
            for t in 0..=len {
                if t < len && full[start + t * stride] {
                    continue;
                }
                let run = run_start..t;
                for u in run.clone().take(2).chain(run.rev().take(2)) {
                    full[start + u * stride] = false;
                }
                run_start = t + 1;
            }
        }
    }
    (0..n)
        .map(|k| full[flat(index(&field.position(k)))])
        .collect()
}

/// Whether direction `dir` of the sphere lies inside one of `caps`.
#[inline]
pub(crate) fn covered(dir: &Vec3, caps: &[Cap]) -> bool {
    // Strictly inside another sphere: |y − X_j| < R  ⇔  dir·u_j > d/(2R).
    caps.iter().any(|c| dir.dot(&c.dir) > c.cos)
}

/// Initial samples (positions, outward normals), deterministic order.
pub(crate) fn sample_surface(
    field: &CoarseField,
    p: &Resolved,
    obstacles: &Obstacles,
) -> Vec<(Vec3, Vec3)> {
    let all: Vec<u32> = (0..field.len() as u32).collect();
    sample_around(field, &all, p, obstacles)
}

/// [`sample_surface`] around the field particles `particles` only (new liquid, see
/// [`crate::surface::coverage`]); the other particles still cover samples.
pub(crate) fn sample_around(
    field: &CoarseField,
    particles: &[u32],
    p: &Resolved,
    obstacles: &Obstacles,
) -> Vec<(Vec3, Vec3)> {
    let radius = p.outer;
    let n = samples_for(radius, p.lambda_f);
    let probe = fibonacci_sphere(64, 0.0);
    // (Its grid costs about as much as the caps test of a fraction of the particles.)
    let deep = (particles.len() * 4 > field.len()).then(|| buried(field, radius));
    // Per thread: the two cap lists, reused from particle to particle (most particles are
    // interior ones that keep no sample and allocate nothing).
    let per_particle: Vec<Vec<(Vec3, Vec3)>> = particles
        .par_iter()
        .map_init(
            || (Vec::new(), Vec::new()),
            |(near, all), &k| {
                let k = k as usize;
                if deep.as_ref().is_some_and(|d| d[k]) {
                    return Vec::new();
                }
                caps_into(field, k, radius, radius, near);
                if probe.iter().all(|d| covered(d, near)) {
                    return Vec::new();
                }
                caps_into(field, k, radius, 2.0 * radius, all);
                // A per-particle twist keeps neighbouring lattices from aligning.
                let twist = (k as f32 * 0.618_034).fract() * std::f32::consts::TAU;
                let c = field.position(k);
                (0..n)
                    .map(|i| fibonacci_direction(i, n, twist))
                    .filter(|d| !covered(d, all))
                    .map(|d| (c + d * radius, d))
                    .filter(|(y, _)| obstacles.min_distance(y) > 0.0)
                    .collect()
            },
        )
        .collect();
    let mut out = Vec::with_capacity(per_particle.iter().map(Vec::len).sum());
    for v in per_particle {
        out.extend(v);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

    #[test]
    fn fibonacci_covers_both_poles() {
        let d = fibonacci_sphere(500, 0.3);
        assert!(d.iter().any(|v| v.y > 0.995));
        assert!(d.iter().any(|v| v.y < -0.995));
        let mean: Vec3 = d.iter().sum::<Vec3>() / d.len() as f32;
        assert!(mean.norm() < 1e-3);
    }

    #[test]
    fn single_particle_keeps_all_samples_two_particles_share() {
        let p = Params::with_lambda_c(1.0).resolve().unwrap();
        let f = CoarseField::new(&[Vec3::zeros()], &p);
        let s = sample_surface(&f, &p, &Obstacles::default());
        assert_eq!(s.len(), samples_for(1.0, p.lambda_f));
        let f2 = CoarseField::new(&[Vec3::zeros(), Vec3::new(1.0, 0.0, 0.0)], &p);
        let s2 = sample_surface(&f2, &p, &Obstacles::default());
        // No kept sample lies inside the other sphere.
        for (y, _) in &s2 {
            assert!((y - Vec3::zeros()).norm() >= 0.999 && (y - Vec3::x()).norm() >= 0.999);
        }
        assert!(s2.len() < 2 * s.len() && s2.len() > s.len());
    }

    #[test]
    fn buried_particles_have_fully_covered_spheres() {
        let p = Params::with_lambda_c(1.0).resolve().unwrap();
        // A jittered block of 8 particles per λc³ (a FLIP cache's density), 6 λc on a side.
        let mut rng = crate::hash::TestRng::new(12345);
        let mut next = || rng.unit();
        let mut pos = Vec::new();
        for i in 0..12 {
            for j in 0..12 {
                for k in 0..12 {
                    let c = Vec3::new(i as f32, j as f32, k as f32) * 0.5;
                    pos.push(c + Vec3::new(next(), next(), next()) * 0.5);
                }
            }
        }
        let f = CoarseField::new(&pos, &p);
        let deep = buried(&f, p.outer);
        let dirs = fibonacci_sphere(2000, 0.1);
        let mut caps = Vec::new();
        let (mut n_deep, mut n_open) = (0, 0);
        for (k, &is_deep) in deep.iter().enumerate() {
            caps_into(&f, k, p.outer, 2.0 * p.outer, &mut caps);
            let open = dirs.iter().any(|d| !covered(d, &caps));
            if is_deep {
                n_deep += 1;
                assert!(!open, "buried particle {k} has an uncovered direction");
            }
            n_open += open as usize;
        }
        // The interior (about 2 λc inside the faces: a 2 λc cube of the 6 λc block) is
        // buried; the particles near the faces are not, and those are the open ones.
        assert!(n_deep > 100, "{n_deep} buried");
        assert!(n_open > 0 && n_deep + n_open <= f.len());
        // A lone particle, and a pair, are never buried.
        let f1 = CoarseField::new(&[Vec3::zeros(), Vec3::x()], &p);
        assert_eq!(buried(&f1, p.outer), vec![false, false]);
    }
}
