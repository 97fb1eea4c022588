//! Weights of the method (eqs 1–3) and the metaball kernels of the band constraint (eqs 5–6).

use crate::math::exp_neg;

/// Triangular kernel `K^δ(d) = 1 − d/δ` for `d < δ`, else 0 (eq 1), from a distance.
#[inline]
pub(crate) fn tri(dist: f32, delta: f32) -> f32 {
    if dist < delta {
        1.0 - dist / delta
    } else {
        0.0
    }
}

/// Local densities `ρ_j^δ = Σ_k K_j^δ(x_k)` (eq 2) of every point of `points`, summed over the
/// same set (the point itself included, contributing 1).
#[cfg(test)]
pub(crate) fn densities(
    points: &[crate::math::Vec3],
    grid: &crate::grid::Grid,
    delta: f32,
) -> Vec<f32> {
    use rayon::prelude::*;
    points
        .par_iter()
        .map(|p| {
            let mut rho = 0.0f32;
            grid.for_each_within(p, delta, |_, d2| rho += tri(d2.sqrt(), delta));
            rho
        })
        .collect()
}

/// Accumulates the normalized weights `W_i^δ(x_j)` (eq 3) of a neighbourhood.
///
/// Push every neighbour with its kernel value and its density; `weights()` returns them divided
/// by their sum, so they sum to one whenever at least one neighbour has a positive kernel value.
#[derive(Default, Clone, Debug)]
pub(crate) struct WeightSet {
    /// Neighbour indices (into whatever set the caller queried).
    pub(crate) idx: Vec<u32>,
    /// Unnormalized density-normalized weights `w = K/ρ`.
    pub(crate) w: Vec<f32>,
    sum: f32,
}

impl WeightSet {
    /// Empties the set, keeping its allocation.
    pub(crate) fn clear(&mut self) {
        self.idx.clear();
        self.w.clear();
        self.sum = 0.0;
    }

    /// Adds neighbour `j` with kernel value `k` and local density `rho`.
    #[inline]
    pub(crate) fn push(&mut self, j: u32, k: f32, rho: f32) {
        if k > 0.0 && rho > 0.0 {
            let w = k / rho;
            self.idx.push(j);
            self.w.push(w);
            self.sum += w;
        }
    }

    /// Number of neighbours with a positive weight.
    pub(crate) fn len(&self) -> usize {
        self.idx.len()
    }

    /// True when no neighbour has a positive weight.
    pub(crate) fn is_empty(&self) -> bool {
        self.idx.is_empty()
    }

    /// Iterates `(j, W_ij)` with the weights normalized to sum to one.
    pub(crate) fn normalized(&self) -> impl Iterator<Item = (u32, f32)> + '_ {
        let inv = if self.sum > 0.0 { 1.0 / self.sum } else { 0.0 };
        self.idx
            .iter()
            .zip(self.w.iter())
            .map(move |(&j, &w)| (j, w * inv))
    }
}

/// Metaball falloff between coarse particles, `D(z) = exp(−2 (z/λc)²)` (eq 6).
#[inline(always)]
pub(crate) fn metaball_density_kernel(dist2: f32, lambda_c: f32) -> f32 {
    exp_neg(-2.0 * dist2 / (lambda_c * lambda_c))
}

/// The falloff `a` of the band metaballs (eq 8): two particles `µ` apart merge their inner
/// unions at the midpoint.
pub(crate) fn band_falloff(inner: f32, mu: f32, lambda_c: f32) -> f32 {
    let d_mu = metaball_density_kernel(mu * mu, lambda_c);
    (2.0 / (1.0 + d_mu)).ln() / ((mu * 0.5) * (mu * 0.5) - inner * inner)
}

/// Smoothstep from `e0` to `e1` (cubic Hermite), clamped.
#[inline]
pub(crate) fn smoothstep(x: f32, e0: f32, e1: f32) -> f32 {
    if e1 <= e0 {
        return if x < e0 { 0.0 } else { 1.0 };
    }
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;
    use crate::math::Vec3;

    #[test]
    fn triangular_kernel_values() {
        assert_eq!(tri(0.0, 2.0), 1.0);
        assert!((tri(1.0, 2.0) - 0.5).abs() < 1e-7);
        assert_eq!(tri(2.0, 2.0), 0.0);
        assert_eq!(tri(3.0, 2.0), 0.0);
    }

    #[test]
    fn weights_sum_to_one_over_random_neighbourhoods() {
        // Deterministic pseudo-random cloud.
        let mut r = crate::hash::TestRng::new(12345);
        let mut rnd = || r.unit();
        let pts: Vec<Vec3> = (0..2000).map(|_| Vec3::new(rnd(), rnd(), rnd())).collect();
        let delta = 0.15;
        let grid = Grid::build(&pts, delta);
        let rho = densities(&pts, &grid, delta);
        for (i, p) in pts.iter().enumerate().step_by(37) {
            let mut ws = WeightSet::default();
            grid.for_each_within(p, delta, |j, d2| {
                ws.push(j, tri(d2.sqrt(), delta), rho[j as usize])
            });
            assert!(!ws.is_empty(), "point {i} has itself as neighbour");
            let sum: f32 = ws.normalized().map(|(_, w)| w).sum();
            assert!((sum - 1.0).abs() < 1e-5, "sum {sum}");
            // Density normalization: each weight is K/ρ before normalization.
            for (&j, &w) in ws.idx.iter().zip(&ws.w) {
                let k = tri((pts[j as usize] - p).norm(), delta);
                assert!((w - k / rho[j as usize]).abs() < 1e-6);
            }
        }
        // ρ of an isolated point is exactly 1 (itself).
        let lone = vec![Vec3::zeros(), Vec3::new(10.0, 0.0, 0.0)];
        let g = Grid::build(&lone, 1.0);
        assert_eq!(densities(&lone, &g, 1.0), vec![1.0, 1.0]);
    }

    #[test]
    fn band_falloff_matches_equation_8() {
        let (lc, r, mu) = (1.0f32, 0.5f32, 1.5f32);
        let a = band_falloff(r, mu, lc);
        let expect = (2.0f32 / (1.0 + (-4.5f32).exp())).ln() / (0.75 * 0.75 - 0.25);
        assert!((a - expect).abs() < 1e-6);
    }

    #[test]
    fn smoothstep_edges() {
        assert_eq!(smoothstep(0.0, 1.0, 2.0), 0.0);
        assert_eq!(smoothstep(3.0, 1.0, 2.0), 1.0);
        assert!((smoothstep(1.5, 1.0, 2.0) - 0.5).abs() < 1e-6);
    }
}
