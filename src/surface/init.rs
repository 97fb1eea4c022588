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
    // Per thread: the two cap lists, reused from particle to particle (most particles are
    // interior ones that keep no sample and allocate nothing).
    let per_particle: Vec<Vec<(Vec3, Vec3)>> = particles
        .par_iter()
        .map_init(
            || (Vec::new(), Vec::new()),
            |(near, all), &k| {
                let k = k as usize;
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
}
