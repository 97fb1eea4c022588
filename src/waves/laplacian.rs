//! The flat Laplacian of eq 15 as a sparse linear operator.
//!
//! Neighbours within 2λf are projected onto the tangent plane of `i`; an affine function
//! `P(u) = h_i + p·u` is fitted to `h` by weighted least squares, and
//! `Δh_i = Σ_j W_j 4((h_j − P(u_j)) − (h_i − P(0)))/|u_j|²`.
//! Because the fitted slope `p` is linear in the differences `h_j − h_i`, the whole operator
//! is `Δh_i = Σ_j L_ij (h_j − h_i)`: the coefficients are computed once per frame (points do
//! not move during the wave substeps) and each substep is one sparse product.
//! Ghost neighbours map to their source point (they carry its wave value).
//!
//! Bias correction (on by default, `laplacian_correction`): on a wave of number k the
//! operator returns `−k²(1 − γ k²)` with `γ = Σ_j L_ij |u_j|⁴ / 64` (its fourth moment; about
//! 4.6% low at a wavelength of 8λf with the paper's 2λf radius, which slows short waves).
//! Since `L² ≈ k⁴`, `L − γ L²` cancels that term while keeping every eigenvalue real and
//! negative where `L`'s are, so the scheme stays stable up to the Nyquist limit (a quadratic
//! moment correction would not: it brings back the instability of quadratic fits that the
//! paper shows in Figure 7).

use crate::kernel::WeightSet;
use crate::math::tangent_frame;
use crate::math::Vec3;
use crate::surface::cloud::Cloud;
use nalgebra::{Matrix2, Vector2};
use rayon::prelude::*;

/// Sparse coefficients of the Laplacian.
#[derive(Clone, Debug, Default)]
pub(crate) struct Laplacian {
    offsets: Vec<u32>,
    idx: Vec<u32>,
    coef: Vec<f32>,
    /// Per-row bias coefficient γ_i (world units²), zero without the correction.
    gamma: Vec<f32>,
}

/// Per-thread scratch of [`row`].
#[derive(Default)]
struct Scratch {
    ws: WeightSet,
    us: Vec<Vector2<f64>>,
    betas: Vec<f64>,
    wts: Vec<f64>,
}

/// Appends the coefficients of row `i` to `idx`/`coef`; returns its γ.
fn row(
    cloud: &Cloud,
    i: usize,
    xi: &Vec3,
    ni: &Vec3,
    sc: &mut Scratch,
    idx: &mut Vec<u32>,
    coef: &mut Vec<f32>,
) -> f32 {
    let Scratch { ws, us, betas, wts } = sc;
    let r = cloud.radius;
    let min2 = (1e-4 * r) * (1e-4 * r);
    let (t1, t2) = tangent_frame(ni);
    cloud.weights_at(Some(i), xi, ws, |j| {
        let j = j as usize;
        cloud.nrm[j].dot(ni) > 0.0 && !(j < cloud.n_real && cloud.src[j] as usize == i) && {
            let d = cloud.pos[j] - xi;
            let u = Vector2::new(d.dot(&t1), d.dot(&t2));
            u.norm_squared() > min2
        }
    });
    if ws.len() < 3 {
        return 0.0;
    }
    let inv_r = 1.0 / r;
    us.clear();
    betas.clear();
    wts.clear();
    let mut m = Matrix2::<f64>::zeros();
    let mut q = Vector2::<f64>::zeros();
    for (j, w) in ws.normalized() {
        let d = (cloud.pos[j as usize] - xi) * inv_r;
        let u = Vector2::new(d.dot(&t1) as f64, d.dot(&t2) as f64);
        let w = w as f64;
        let beta = 4.0 * w / u.norm_squared();
        m += u * u.transpose() * w;
        q += u * beta;
        us.push(u);
        betas.push(beta);
        wts.push(w);
    }
    // p = M⁻¹ Σ w u (h_j − h_i); L_ij = β_j − w_j uᵀ M⁻¹ Σ β u.
    let corr = if m.determinant().abs() > 1e-10 {
        m.try_inverse().map(|inv| inv * q)
    } else {
        None
    };
    let scale = inv_r as f64 * inv_r as f64;
    // Fourth-moment of the stencil, Σ c |u|⁴ / 64 (in world units²): the leading bias of the
    // operator on a wave of number k is +k⁴ times this (see `Laplacian`).
    let mut m4 = 0.0f64;
    for (k, &j) in ws.idx.iter().enumerate() {
        // The affine fit turns some couplings negative where the neighbourhood is lopsided
        // (a far neighbour on the crowded side); a negative coupling lets a wave mode grow
        // without bound, so it is dropped.
        let l = match &corr {
            Some(c) => (betas[k] - wts[k] * us[k].dot(c)).max(0.0),
            None => betas[k],
        };
        m4 += l * us[k].norm_squared().powi(2);
        idx.push(cloud.src[j as usize]);
        coef.push((l * scale) as f32);
    }
    ((m4 / 64.0) * (r as f64) * (r as f64)) as f32
}

/// A block of consecutive rows as flat arrays (see [`csr_rows`]).
struct Block<R> {
    /// Row lengths.
    counts: Vec<u32>,
    idx: Vec<u32>,
    coef: Vec<f32>,
    /// The value returned for each row.
    per_row: Vec<R>,
}

/// The rows that `f(i, scratch, idx, coef)` appends for every `i` in `0..n`, built in
/// parallel blocks of rows and copied once into CSR arrays of the exact size (offsets, idx,
/// coef), in row order, with the value `f` returns for each row: flat per block instead of
/// vectors per row, whose headers and allocations cost more than the rows' entries. Blocks
/// are large enough for the allocator to map them separately, so each one's memory goes
/// back as soon as it is copied.
fn csr_rows<S, R, F>(n: usize, f: F) -> (Vec<u32>, Vec<u32>, Vec<f32>, Vec<R>)
where
    S: Default + Send,
    R: Send + Copy,
    F: Fn(usize, &mut S, &mut Vec<u32>, &mut Vec<f32>) -> R + Sync,
{
    const BLOCK: usize = 4096;
    let blocks: Vec<Block<R>> = (0..n.div_ceil(BLOCK))
        .into_par_iter()
        .with_max_len(1)
        .map_init(S::default, |sc, b| {
            let rows = b * BLOCK..((b + 1) * BLOCK).min(n);
            let mut blk = Block {
                counts: Vec::with_capacity(rows.len()),
                idx: Vec::new(),
                coef: Vec::new(),
                per_row: Vec::with_capacity(rows.len()),
            };
            for i in rows {
                let before = blk.idx.len();
                let r = f(i, sc, &mut blk.idx, &mut blk.coef);
                blk.counts.push((blk.idx.len() - before) as u32);
                blk.per_row.push(r);
            }
            blk
        })
        .collect();
    let nnz: usize = blocks.iter().map(|b| b.idx.len()).sum();
    let mut offsets = Vec::with_capacity(n + 1);
    let mut idx = Vec::with_capacity(nnz);
    let mut coef = Vec::with_capacity(nnz);
    let mut per_row = Vec::with_capacity(n);
    offsets.push(0u32);
    for blk in blocks {
        let mut at = idx.len() as u32;
        for c in blk.counts {
            at += c;
            offsets.push(at);
        }
        idx.extend_from_slice(&blk.idx);
        coef.extend_from_slice(&blk.coef);
        per_row.extend_from_slice(&blk.per_row);
    }
    (offsets, idx, coef, per_row)
}

impl Laplacian {
    /// Builds the operator for points `x` with normals `n` over the 2λf cloud. With
    /// `correct`, the fourth-order bias correction is on.
    pub(crate) fn build(x: &[Vec3], n: &[Vec3], cloud: &Cloud, correct: bool) -> Laplacian {
        let (offsets, idx, coef, gamma) = csr_rows(x.len(), |i, sc: &mut Scratch, idx, coef| {
            let g = row(cloud, i, &x[i], &n[i], sc, idx, coef);
            if correct {
                g.max(0.0)
            } else {
                0.0
            }
        });
        let mut lap = Laplacian {
            offsets,
            idx,
            coef,
            gamma,
        };
        let area: Vec<f32> = (0..x.len())
            .map(|i| {
                let r = cloud.rho[i];
                if r > 0.0 {
                    1.0 / r
                } else {
                    0.0
                }
            })
            .collect();
        lap.symmetrize(&area);
        lap.limit_outliers();
        lap
    }

    /// Makes the operator self-adjoint for the point areas `area` (1/ρ): `A_i L_ij` becomes
    /// `(A_i L_ij + A_j L_ji)/2` on both sides, and a coupling only one side lists (a ghost
    /// whose mirror the other side does not see) is dropped. The fitted rows are not
    /// symmetric, and a non-symmetric operator has complex eigenvalues, some of whose wave
    /// modes grow (measured: RMS ×12 in 100 frames on a frozen dam-break surface without
    /// seeding or damping); self-adjoint with non-negative couplings, every mode oscillates.
    fn symmetrize(&mut self, area: &[f32]) {
        let n = self.len();
        // Each row sorted by column, duplicates (a point and its ghost) merged.
        let (mo, mi, mc, _) = csr_rows(n, |i, r: &mut Vec<(u32, f32)>, idx, coef| {
            let (s, e) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
            r.clear();
            r.extend(
                self.idx[s..e]
                    .iter()
                    .zip(&self.coef[s..e])
                    .filter(|(&j, _)| j as usize != i)
                    .map(|(&j, &c)| (j, c)),
            );
            r.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
            let start = idx.len();
            for &(j, c) in r.iter() {
                if idx.len() > start && idx.last() == Some(&j) {
                    *coef.last_mut().unwrap() += c;
                } else {
                    idx.push(j);
                    coef.push(c);
                }
            }
        });
        self.idx = Vec::new();
        self.coef = Vec::new();
        let lookup = |j: usize, i: u32| -> Option<f32> {
            let (s, e) = (mo[j] as usize, mo[j + 1] as usize);
            mi[s..e].binary_search(&i).ok().map(|k| mc[s + k])
        };
        let (offsets, idx, coef, _) = csr_rows(n, |i, _: &mut (), idx, coef| {
            if area[i] <= 0.0 {
                return;
            }
            for k in mo[i] as usize..mo[i + 1] as usize {
                let (j, c) = (mi[k], mc[k]);
                if let Some(back) = lookup(j as usize, i as u32) {
                    let k = 0.5 * (area[i] * c + area[j as usize] * back);
                    idx.push(j);
                    coef.push(k / area[i]);
                }
            }
        });
        self.offsets = offsets;
        self.idx = idx;
        self.coef = coef;
    }

    /// Rows whose total weight exceeds `OUTLIER_FACTOR` × the median are scaled down to it.
    /// Such rows come from momentarily crowded points (an impact, before thinning); left
    /// alone, their few huge coefficients set the stability bound of the whole surface and
    /// multiply the substep count (an impact frame can need ten times the usual substeps).
    /// Scaling a row down only slows waves at that point for that frame and keeps the scheme
    /// stable.
    fn limit_outliers(&mut self) {
        const OUTLIER_FACTOR: f32 = 4.0;
        let sums: Vec<f32> = (0..self.len())
            .into_par_iter()
            .map(|i| {
                let (s, e) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
                self.coef[s..e].iter().map(|c| c.abs()).sum::<f32>()
            })
            .collect();
        let mut sorted: Vec<f32> = sums.iter().copied().filter(|&v| v > 0.0).collect();
        if sorted.is_empty() {
            return;
        }
        // The median (the same element a full sort would put there).
        let mid = sorted.len() / 2;
        let cap = OUTLIER_FACTOR * *sorted.select_nth_unstable_by(mid, f32::total_cmp).1;
        for (i, &sum) in sums.iter().enumerate() {
            if sum > cap {
                let k = cap / sum;
                let (s, e) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
                for c in &mut self.coef[s..e] {
                    *c *= k;
                }
                self.gamma[i] *= k;
            }
        }
    }

    /// Number of rows.
    pub(crate) fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// Stored coefficients (memory accounting).
    pub(crate) fn nnz(&self) -> usize {
        self.idx.len()
    }

    /// The raw operator of eq 15: `out_i = Σ_j L_ij (h_j − h_i)`.
    pub(crate) fn apply_raw(&self, h: &[f32], out: &mut [f32]) {
        out.par_iter_mut().enumerate().for_each(|(i, o)| {
            let (s, e) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
            let hi = h[i];
            let mut acc = 0.0f32;
            for k in s..e {
                acc += self.coef[k] * (h[self.idx[k] as usize] - hi);
            }
            *o = acc;
        });
    }

    /// The Laplacian with the bias correction: `L(h − γ ⊙ L h)` (= `L h − L Γ L h`, which
    /// keeps the operator self-adjoint and its eigenvalues non-positive); `tmp` is scratch.
    pub(crate) fn apply_with(&self, h: &[f32], out: &mut [f32], tmp: &mut [f32]) {
        if self.gamma.iter().all(|&g| g == 0.0) {
            self.apply_raw(h, out);
            return;
        }
        self.apply_raw(h, tmp);
        tmp.par_iter_mut()
            .zip(h.par_iter())
            .zip(self.gamma.par_iter())
            .for_each(|((t, h), g)| *t = h - g * *t);
        self.apply_raw(tmp, out);
    }

    /// [`Laplacian::apply_with`] with its own scratch buffer.
    #[cfg(test)]
    pub(crate) fn apply(&self, h: &[f32], out: &mut [f32]) {
        let mut tmp = vec![0.0f32; h.len()];
        self.apply_with(h, out, &mut tmp);
    }

    /// An upper bound of the spectral radius of the corrected operator (Gershgorin on the raw
    /// operator: ρ ≤ 2 max_i Σ_j |L_ij|, then ρ + γ_max ρ²).
    pub(crate) fn spectral_bound(&self) -> f32 {
        let rho = (0..self.len())
            .into_par_iter()
            .map(|i| {
                let (s, e) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
                2.0 * self.coef[s..e].iter().map(|c| c.abs()).sum::<f32>()
            })
            .reduce(|| 0.0, f32::max);
        let g = self.gamma.iter().copied().fold(0.0, f32::max);
        rho + g * rho * rho
    }
}
