//! Regularization (§3.4): along the normal (eqs 10–11) and along the tangents (eq 12).
//!
//! Normal step: for each neighbour j (λc), `n*_j` is `n_j` projected onto the plane spanned by
//! `n_i` and `x_j − x_i`; the circle through both points orthogonal to both normals gives the
//! offset `−n_i ((n_i + n*_j)·(x_i − x_j)) / (n_i·(n_i + n*_j))` (the sign the extracted
//! paper lost; the full offset, scaled by `normal_strength` = 0.75 as the reference does).
//! Back-facing pairs are skipped. On a sphere every offset vanishes; noise is smoothed out.
//!
//! Tangent step: `x_i += tangent_strength·λf Σ_j W_i^{λf}(x_j) T_i(x_i − x_j)`, pushing
//! points away from their neighbours within the tangent plane.
//!
//! Both displacements are computed from the same positions and applied together.

use super::cloud::Cloud;
use super::near;
use super::near::Near;
use crate::math::Vec3;
use crate::params::Resolved;
use rayon::prelude::*;

/// Unit tangential part of `v` w.r.t. unit `n` (zero when `v` is (nearly) normal or zero).
#[inline]
#[cfg(test)]
pub(crate) fn tangential_unit(v: &Vec3, n: &Vec3) -> Vec3 {
    let t = v - n * v.dot(n);
    let len = t.norm();
    if len > 1e-12 {
        t / len
    } else {
        Vec3::zeros()
    }
}

/// `Σ_j W_i(x_j) T_i(x_i − x_j)` over the tangent cloud (front-facing neighbours).
///
/// `at`: the index of the surface point at `p`, whose list is walked when the cloud has lists.
#[cfg(test)]
pub(crate) fn tangent_push(cloud: &Cloud, at: Option<usize>, p: &Vec3, n: &Vec3) -> Vec3 {
    let mut nb = Near::default();
    cloud.gather(at, p, &mut nb);
    tangent_push_near(cloud, &nb, n).0
}

/// [`tangent_push`] over the gathered neighbourhood `nb` of the point, with the number of
/// neighbours weighed.
pub(crate) fn tangent_push_near(cloud: &Cloud, nb: &Near, n: &Vec3) -> (Vec3, u32) {
    let (acc, sw, count) = near::tangent_sums(&cloud.src(), nb, n);
    if sw > 0.0 {
        (acc / sw, count)
    } else {
        (Vec3::zeros(), 0)
    }
}

/// Normal-regularization offset of point `p` (normal `n`) over the λc cloud.
///
/// `at`: the index of the surface point at `p`, whose list is walked when the cloud has lists.
#[cfg(test)]
pub(crate) fn normal_offset(cloud: &Cloud, at: Option<usize>, p: &Vec3, n: &Vec3) -> Vec3 {
    let mut nb = Near::default();
    cloud.gather(at, p, &mut nb);
    normal_offset_near(cloud, &nb, n)
}

/// [`normal_offset`] over the gathered neighbourhood `nb` of the point.
pub(crate) fn normal_offset_near(cloud: &Cloud, nb: &Near, n: &Vec3) -> Vec3 {
    // Σ w·offset and Σ w with w = K/ρ (eq 3's weights, normalized at the end).
    let (swo, sw) = near::normal_offset_sums(&cloud.src(), nb, n);
    if sw > 0.0 {
        n * (swo / sw)
    } else {
        Vec3::zeros()
    }
}

/// One regularization pass: returns the new positions and each point's tangent repulsion
/// (eq 12's weighted sum before the step length, and the number of neighbours it weighed;
/// zero for the points without a normal). Insertion probes along that direction
/// (`resample::births`).
pub(crate) fn regularize(
    x: &[Vec3],
    n: &[Vec3],
    normal_cloud: &Cloud,
    tangent_cloud: &Cloud,
    p: &Resolved,
) -> (Vec<Vec3>, Vec<Push>) {
    let ns = p.normal_strength;
    let ts = p.tangent_strength * p.lambda_f;
    x.par_iter()
        .zip(n.par_iter())
        .with_max_len(crate::par::GRAIN)
        .enumerate()
        .map_init(Near::default, |nb, (i, (xi, ni))| {
            if ni.norm_squared() < 0.5 {
                return (*xi, Push::default());
            }
            normal_cloud.gather(Some(i), xi, nb);
            let dn = normal_offset_near(normal_cloud, nb, ni) * ns;
            tangent_cloud.gather(Some(i), xi, nb);
            let (push, count) = tangent_push_near(tangent_cloud, nb, ni);
            (xi + dn + push * ts, Push { push, count })
        })
        .unzip()
}

/// A point's tangent repulsion (eq 12 without the step length) and how many neighbours it
/// weighed.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Push {
    pub(crate) push: Vec3,
    pub(crate) count: u32,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::tangent_frame;
    use crate::obstacles::Obstacles;

    #[test]
    fn sphere_is_a_fixed_point_of_the_normal_step() {
        let pts = crate::surface::init::fibonacci_sphere(3000, 0.0);
        let nrm = pts.clone();
        let cloud = Cloud::build(&pts, &nrm, None, &Obstacles::default(), 0.3);
        for i in (0..pts.len()).step_by(97) {
            let o = normal_offset(&cloud, None, &pts[i], &nrm[i]);
            assert!(o.norm() < 1e-4, "offset {o:?}");
        }
    }

    /// The one-square-root form equals eqs 10–11 written out (n*_j normalized first).
    #[test]
    fn normal_offset_matches_the_written_out_equations() {
        let mut x = Vec::new();
        let mut nrm = Vec::new();
        for i in 0..15 {
            for j in 0..15 {
                let (u, v) = (i as f32 * 0.07, j as f32 * 0.07);
                let h =
                    0.05 * (u * 5.0).sin() * (v * 3.0).cos() + ((i * 7 + j * 3) % 5) as f32 * 0.004;
                x.push(Vec3::new(u, h, v));
                let tilt = ((i * 13 + j * 5) % 9) as f32 * 0.03 - 0.12;
                nrm.push(Vec3::new(tilt, 1.0, -0.5 * tilt).normalize());
            }
        }
        let cloud = Cloud::build(&x, &nrm, None, &Obstacles::default(), 0.25);
        let mut ws = crate::kernel::WeightSet::default();
        for i in 0..x.len() {
            let (p, n) = (x[i], nrm[i]);
            ws.clear();
            let mut offs = Vec::new();
            cloud.grid.for_each_within(&p, cloud.radius, |j, d2| {
                let dir = cloud.pos[j as usize] - p;
                let m = n.cross(&dir);
                let nj = cloud.nrm[j as usize];
                let nstar = if m.norm() > 1e-12 {
                    let mh = m.normalize();
                    (nj - mh * nj.dot(&mh)).normalize()
                } else {
                    nj
                };
                let denom = 1.0 + n.dot(&nstar);
                if n.dot(&nstar) < 0.0 || denom < 1e-6 {
                    return;
                }
                ws.push(
                    j,
                    crate::kernel::tri(d2.sqrt(), cloud.radius),
                    cloud.rho[j as usize],
                );
                offs.push((n + nstar).dot(&dir) / denom);
            });
            let want: f32 = ws.normalized().zip(&offs).map(|((_, w), o)| w * o).sum();
            let got = normal_offset(&cloud, None, &p, &n);
            assert!(
                (got - n * want).norm() < 1e-5,
                "point {i}: {got:?} vs {:?}",
                n * want
            );
        }
    }

    /// On a noisy plane with exact normals the circle of eqs 10–11 is the neighbour's plane, so
    /// the full offset is the weighted mean height difference; the step takes
    /// `normal_strength` (0.75) of it, 1.5× eq 10's ½ (listed among the method's deviations).
    /// Every mode shrinks, the point-to-point (checkerboard) one included.
    #[test]
    fn normal_step_on_a_noisy_plane_takes_three_quarters_of_the_offset() {
        let mut p = crate::params::Params::with_lambda_c(1.0).resolve().unwrap();
        p.tangent_strength = 0.0;
        assert_eq!(p.normal_strength, 0.75);
        let h = |i: i32, j: i32, checker: bool| {
            if checker {
                0.01 * if (i + j) % 2 == 0 { 1.0 } else { -1.0 }
            } else {
                0.01 * (((i * 37 + j * 101) % 17) as f32 / 8.0 - 1.0)
            }
        };
        for checker in [false, true] {
            let mut x = Vec::new();
            for i in -15..=15 {
                for j in -15..=15 {
                    x.push(Vec3::new(i as f32 * 0.1, h(i, j, checker), j as f32 * 0.1));
                }
            }
            let n = vec![Vec3::y(); x.len()];
            let obst = Obstacles::default();
            let nc = Cloud::build(&x, &n, None, &obst, p.normal_radius);
            let tc = Cloud::build(&x, &n, None, &obst, p.tangent_radius);
            let (moved, _) = regularize(&x, &n, &nc, &tc, &p);
            // The interior (a full neighbourhood).
            let inner: Vec<usize> = (0..x.len())
                .filter(|&k| x[k].x.abs() < 0.45 && x[k].z.abs() < 0.45)
                .collect();
            for &k in &inner {
                let full = normal_offset(&nc, None, &x[k], &n[k]).y;
                let step = moved[k].y - x[k].y;
                assert!((step - 0.75 * full).abs() < 1e-6, "{step} vs 0.75 × {full}");
            }
            let rms = |v: &[Vec3]| {
                (inner.iter().map(|&k| v[k].y * v[k].y).sum::<f32>() / inner.len() as f32).sqrt()
            };
            let (before, after) = (rms(&x), rms(&moved));
            assert!(
                after < 0.8 * before,
                "checker {checker}: RMS {before} -> {after}"
            );
        }
    }

    #[test]
    fn bump_is_smoothed_toward_the_plane() {
        let mut x = Vec::new();
        for i in -10..=10 {
            for j in -10..=10 {
                x.push(Vec3::new(i as f32 * 0.1, 0.0, j as f32 * 0.1));
            }
        }
        let c = x.len() / 2;
        x[c].y = 0.05;
        let n = vec![Vec3::y(); x.len()];
        let cloud = Cloud::build(&x, &n, None, &Obstacles::default(), 0.35);
        let o = normal_offset(&cloud, None, &x[c], &n[c]);
        assert!(o.y < 0.0 && o.y > -0.05, "{o:?}");
        let (t1, _) = tangent_frame(&Vec3::y());
        assert!(t1.dot(&Vec3::y()).abs() < 1e-6);
    }

    #[test]
    fn tangent_push_points_away_from_a_close_neighbour() {
        let x = vec![Vec3::zeros(), Vec3::new(0.05, 0.0, 0.0)];
        let n = vec![Vec3::y(); 2];
        let cloud = Cloud::build(&x, &n, None, &Obstacles::default(), 0.1);
        let t = tangent_push(&cloud, None, &x[0], &n[0]);
        assert!(t.x < 0.0 && t.y.abs() < 1e-7);
    }
}
