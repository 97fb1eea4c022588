//! Normals (Algorithm 1): start from the band gradient, fit a weighted least-squares plane
//! over the λc neighbourhood in the tangent frame, then average over λc and renormalize.
//!
//! Neighbours whose normal faces away (dot < 0) are left out of both the fit and the average,
//! so the two sides of a sheet thinner than λc do not mix.

use super::cloud::Cloud;
use super::near;
use super::near::Near;
use super::verlet::Verlet;
use crate::math::tangent_frame;
use crate::math::Vec3;
use crate::obstacles::Obstacles;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// The plane-fit normal at a point with initial normal `n0` over its gathered neighbourhood
/// `nb` in the cloud (whose normals are the initial normals of its entries).
pub(crate) fn fit_plane_near(cloud: &Cloud, nb: &Near, n0: &Vec3) -> Vec3 {
    if n0.norm_squared() < 0.5 {
        return *n0;
    }
    let (t1, t2) = tangent_frame(n0);
    // Σ w q qᵀ (symmetric: six sums) and Σ w h q for q = (u, v, 1) in the tangent frame with
    // offsets in units of the radius, with eq 3's weights (w = K/ρ) normalized at the end;
    // summed in f32 lanes, solved in f64.
    let (sums, count) = near::fit_sums(&cloud.src(), nb, n0, (&t1, &t2));
    let [suu, suv, su, svv, sv, s1, bu, bv, b1] = sums.map(|v| v as f64);
    if count < 3 || s1 <= 0.0 {
        return *n0;
    }
    let inv = 1.0 / s1;
    let (suu, suv, su, svv, sv, s1) = (suu * inv, suv * inv, su * inv, svv * inv, sv * inv, 1.0);
    let (bu, bv, b1) = (bu * inv, bv * inv, b1 * inv);
    let m = Matrix3::new(suu, suv, su, suv, svv, sv, su, sv, s1);
    let b = Vector3::new(bu, bv, b1);
    // Ill-conditioned fits (collinear neighbours) keep the initial normal.
    if m.determinant().abs() < 1e-12 {
        return *n0;
    }
    match m.try_inverse() {
        Some(inv) => {
            let s = inv * b;
            let n = n0 - t1 * s[0] as f32 - t2 * s[1] as f32;
            let len = n.norm();
            if len.is_finite() && len > 1e-12 {
                n / len
            } else {
                *n0
            }
        }
        None => *n0,
    }
}

/// Algorithm 1 for every point. `g` are the band directions; `subset` the representatives of
/// the λc neighbourhoods (all points when `None`). Returns the normals and the λc cloud with
/// them set, and with its neighbour lists (the normal regularization and the curvature reuse
/// its grid, densities and lists). `verlet`: the frame's candidates over `subset` and over
/// every point, fitting `x` (see [`Cloud::build_verlet`]); else the lists come from the grid.
pub(crate) fn normals_and_cloud<'a>(
    x: &[Vec3],
    g: &[Vec3],
    subset: Option<&[u32]>,
    obstacles: &Obstacles,
    radius: f32,
    verlet: Option<(&'a Verlet, &Verlet)>,
) -> (Vec<Vec3>, Cloud<'a>) {
    let mut cloud = match verlet {
        Some((v, all)) => Cloud::build_verlet(x, g, subset, obstacles, radius, v, all, true),
        None => Cloud::build_listed(x, g, subset, obstacles, radius),
    };

    // With a subset, the average (lines 6–8) reads the fitted normals of its members only; a
    // point outside it would use its own fit just to tell front-facing neighbours from the
    // others, which its initial normal g (line 2, within 90° of any fit) tells as well: only
    // the members are fitted (22% of the points on the medium bench scene, 10% on the large).
    let member = subset.map(|s| crate::surface::flags::flags_at(s, x.len()));
    let fitted: Vec<Vec3> = x
        .par_iter()
        .zip(g.par_iter())
        .with_max_len(crate::par::GRAIN)
        .enumerate()
        .map_init(Near::default, |nb, (i, (p, n0))| {
            if n0.norm_squared() < 0.5 || member.as_ref().is_some_and(|m| !m[i]) {
                return *n0;
            }
            cloud.gather(Some(i), p, nb);
            fit_plane_near(&cloud, nb, n0)
        })
        .collect();
    cloud.set_normals(&fitted);
    let normals: Vec<Vec3> = x
        .par_iter()
        .zip(fitted.par_iter())
        .with_max_len(crate::par::GRAIN)
        .enumerate()
        .map_init(Near::default, |nb, (i, (p, nf))| {
            if nf.norm_squared() < 0.5 {
                return *nf;
            }
            // Σ W n_j over the front-facing neighbours (eq 3's weights; the direction is all
            // that is kept, so they are normalized at the end).
            cloud.gather(Some(i), p, nb);
            let (acc, sw) = near::normal_average(&cloud.src(), nb, nf);
            if sw <= 0.0 {
                return *nf;
            }
            let acc = acc / sw;
            let len = acc.norm();
            if len > 1e-12 && len.is_finite() {
                acc / len
            } else {
                *nf
            }
        })
        .collect();
    cloud.set_normals(&normals);
    (normals, cloud)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tilted_plane_normal_is_recovered_from_a_rough_guess() {
        let n_true = Vec3::new(0.2, 1.0, -0.1).normalize();
        let (t1, t2) = tangent_frame(&n_true);
        let mut x = Vec::new();
        for i in -15..=15 {
            for j in -15..=15 {
                x.push(t1 * (i as f32 * 0.1) + t2 * (j as f32 * 0.1 + 0.05 * (i % 2) as f32));
            }
        }
        let guess = vec![Vec3::y(); x.len()];
        let n = normals_and_cloud(&x, &guess, None, &Obstacles::default(), 0.5, None).0;
        let centre = x.len() / 2;
        assert!((n[centre] - n_true).norm() < 1e-4, "{:?}", n[centre]);
    }

    /// With a representative subset the points outside it are not fitted, and their normals
    /// (averages of the members' fits) are as good as the members' from guesses 10° off.
    #[test]
    fn points_outside_the_subset_get_averaged_normals_from_rough_guesses() {
        let x = crate::surface::init::fibonacci_sphere(6000, 0.0);
        let ids: Vec<u64> = (0..x.len() as u64).collect();
        let subset =
            crate::surface::resample::representatives(&x, &ids, 0.06, 0.03).expect("a subset");
        assert!(
            subset.len() * 2 < x.len(),
            "{} of {}",
            subset.len(),
            x.len()
        );
        // Tilted by ~10° about a varying tangent direction.
        let guess: Vec<Vec3> = x
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let (t1, t2) = tangent_frame(p);
                let a = i as f32 * 2.4;
                (p + (t1 * a.cos() + t2 * a.sin()) * 0.18).normalize()
            })
            .collect();
        let worst = |n: &[Vec3], pick: &dyn Fn(usize) -> bool| {
            (0..x.len())
                .filter(|&i| pick(i))
                .map(|i| n[i].dot(&x[i]).clamp(-1.0, 1.0).acos().to_degrees())
                .fold(0.0f32, f32::max)
        };
        let member = crate::surface::flags::flags_at(&subset, x.len());
        let obst = Obstacles::default();
        let n = normals_and_cloud(&x, &guess, Some(&subset), &obst, 0.2, None).0;
        let (inside, outside) = (worst(&n, &|i| member[i]), worst(&n, &|i| !member[i]));
        assert!(worst(&guess, &|_| true) > 9.0);
        assert!(
            inside < 1.5 && outside < 1.5,
            "members {inside}°, others {outside}°"
        );
    }
}
