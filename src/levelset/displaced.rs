//! Normals of the displaced surface `x + d n`.
//!
//! The engine exports the normals of the rest surface; on a wave the displaced surface is
//! tilted by the tangential gradient of `d`. That gradient is fitted per point by weighted
//! least squares of a quadratic height over its same-side neighbours (tangent-plane
//! coordinates, triangular kernel; a plane fit with few neighbours), and the normal becomes
//! `normalize(n − ∇d)`, the normal of a height field `d` over the rest surface.

use crate::frame::SurfaceFrame;
use crate::grid::Grid;
use crate::kernel::tri;
use crate::math::tangent_frame;
use crate::math::Vec3;
use rayon::prelude::*;

/// Unit normals of the displaced surface from the rest positions, the rest normals `n` and
/// the displacements `positions − rest` (their normal component). Returns `n` unchanged when
/// there are no rest positions or no displacement.
pub(crate) fn displaced_normals(s: &SurfaceFrame, n: Vec<Vec3>, radius: f32) -> Vec<Vec3> {
    if s.rest.is_empty() || s.rest.len() != n.len() {
        return n;
    }
    let d: Vec<f32> = s
        .positions
        .par_iter()
        .zip(s.rest.par_iter())
        .zip(n.par_iter())
        .map(|((p, r), m)| (p - r).dot(m))
        .collect();
    if d.iter().all(|&v| v == 0.0) {
        return n;
    }
    let grid = Grid::build(&s.rest, radius);
    let inv_r = 1.0 / radius;
    (0..n.len())
        .into_par_iter()
        .map(|i| {
            let ni = n[i];
            let (t1, t2) = tangent_frame(&ni);
            // Weighted least squares of d_j − d_i ≈ g·t + ½ tᵀ H t over the tangent-plane
            // offsets t (scaled by 1/radius for conditioning): the quadratic term keeps the
            // slope unbiased near a crest, where a plane fit flattens it.
            let mut ata = nalgebra::SMatrix::<f32, 5, 5>::zeros();
            let mut atb = nalgebra::SVector::<f32, 5>::zeros();
            let mut count = 0usize;
            grid.for_each_within(&s.rest[i], radius, |j, d2| {
                let j = j as usize;
                if j == i || n[j].dot(&ni) < 0.5 {
                    return;
                }
                let w = tri(d2.sqrt(), radius);
                let e = (s.rest[j] - s.rest[i]) * inv_r;
                let (a, b) = (e.dot(&t1), e.dot(&t2));
                let row = nalgebra::SVector::<f32, 5>::new(a, b, 0.5 * a * a, a * b, 0.5 * b * b);
                ata += row * row.transpose() * w;
                atb += row * (w * (d[j] - d[i]));
                count += 1;
            });
            let linear = || {
                let m = ata.fixed_view::<2, 2>(0, 0).into_owned();
                let v = atb.fixed_rows::<2>(0).into_owned();
                m.try_inverse().map(|inv| inv * v)
            };
            let g = if count >= 8 {
                ata.cholesky()
                    .map(|c| c.solve(&atb).fixed_rows::<2>(0).into_owned())
                    .or_else(linear)
            } else {
                linear()
            };
            let Some(g) = g.filter(|g| g.iter().all(|v| v.is_finite())) else {
                return ni;
            };
            let (g1, g2) = (g[0] * inv_r, g[1] * inv_r);
            let m = ni - t1 * g1 - t2 * g2;
            let len = m.norm();
            if len.is_finite() && len > 0.0 {
                m / len
            } else {
                ni
            }
        })
        .collect()
}
