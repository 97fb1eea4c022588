//! Curvature (eq 13): `c_i = Σ_j W_i^{λc}(x_j) n_i·(x_i − x_j)`, the weighted signed distance
//! of the neighbours to the tangent plane (back-facing neighbours and the point itself left
//! out). It is a length; Appendix A gives 0.15 λc on a drop and 0.0771 λc on a sheet rim.

use crate::kernel::WeightSet;
use crate::math::Vec3;
use crate::surface::cloud::Cloud;
use rayon::prelude::*;

/// Eq 13 at every point `x[i]` over the λc cloud (whose normals must be the final normals; its
/// lists, if any, those of `x`).
pub(crate) fn curvature(x: &[Vec3], n: &[Vec3], cloud: &Cloud) -> Vec<f32> {
    let self_r2 = (cloud.radius * 0.01) * (cloud.radius * 0.01);
    x.par_iter()
        .zip(n.par_iter())
        .with_max_len(crate::par::GRAIN)
        .enumerate()
        .map_init(WeightSet::default, |ws, (i, (xi, ni))| {
            cloud.weights_at(Some(i), xi, ws, |j| {
                let j = j as usize;
                cloud.nrm[j].dot(ni) >= 0.0 && (cloud.pos[j] - xi).norm_squared() > self_r2
            });
            let mut c = 0.0f32;
            for (j, w) in ws.normalized() {
                c += w * ni.dot(&(xi - cloud.pos[j as usize]));
            }
            c
        })
        .collect()
}

/// One smoothing pass of |c| over the λc cloud (as the reference does before seeding).
pub(crate) fn smooth_abs(x: &[Vec3], n: &[Vec3], c: &[f32], cloud: &Cloud) -> Vec<f32> {
    x.par_iter()
        .zip(n.par_iter())
        .with_max_len(crate::par::GRAIN)
        .enumerate()
        .map_init(WeightSet::default, |ws, (i, (xi, ni))| {
            cloud.weights_at(Some(i), xi, ws, |j| cloud.nrm[j as usize].dot(ni) >= 0.0);
            if ws.is_empty() {
                return c[i].abs();
            }
            let mut s = 0.0f32;
            for (j, w) in ws.normalized() {
                s += w * c[cloud.src[j as usize] as usize].abs();
            }
            s
        })
        .collect()
}
