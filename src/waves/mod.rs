//! Turbulence creation and evolution (Section 4): curvature, seeding, Laplacian, waves.

pub(crate) mod curvature;
pub(crate) mod laplacian;

use crate::kernel::smoothstep;
use crate::params::Resolved;
use crate::surface::points::SurfacePoints;
use laplacian::Laplacian;
use rayon::prelude::*;

/// Upper bound on the substeps of one frame (the stability bound may ask for a few times
/// the CFL count; it is never reached with parameters that resolve).
const MAX_SUBSTEPS: f32 = 16384.0;

/// Number of wave substeps for one frame: `c·Δt ≤ cfl·λf`, and never above the explicit
/// scheme's stability bound for this Laplacian (Gershgorin estimate of its spectrum).
pub(crate) fn substeps(p: &Resolved, frame_time: f32, lap: &Laplacian) -> u32 {
    let c = p.wave_speed;
    if c <= 0.0 || frame_time <= 0.0 {
        return 1;
    }
    let by_cfl = (c * frame_time / (p.cfl * p.lambda_f)).ceil();
    // Symplectic Euler on h'' = c² L h − ω0² d is stable for Δt ≤ 2 / √(c² λmax + ω0²).
    let lmax = lap.spectral_bound().max(1e-30);
    let omega_max = (c * c * lmax + p.anchor_omega * p.anchor_omega).sqrt();
    let by_spectrum = (frame_time * omega_max / (2.0 * 0.9)).ceil();
    by_cfl.max(by_spectrum).clamp(1.0, MAX_SUBSTEPS) as u32
}

/// The oscillator of Algorithm 2 line 6 with `octaves` octaves for a unit amplitude:
/// `Σ_o cos(t ω 2^o) / 2^o` (amplitude halves and frequency doubles per octave). It depends
/// only on the time, so one value per step serves every point (`s_i = a_i · oscillator`).
pub(crate) fn oscillator(t: f64, omega: f64, octaves: u32) -> f64 {
    let mut s = 0.0f64;
    let mut amp = 1.0f64;
    let mut w = omega;
    for _ in 0..octaves {
        s += amp * (t * w).cos();
        amp *= 0.5;
        w *= 2.0;
    }
    s
}

/// Advances the waves by `frame_time` starting at time `t0` (Algorithm 2 with eq 14/15).
/// `curv` is the (smoothed) |curvature| driving the seeding. Returns the substep count.
///
/// The wave equation carries the anchor term, `h'' = c² Δh − ω0² d`: the flat Laplacian
/// gives a uniform height no restoring force, so every long wave is almost a free drift.
/// The points carry `d` and `v` with the surface while it stretches and folds (a dam break's
/// surface gains or loses 20% of its area around a point in a frame), which adds
/// `∫ v ∇·u dA` to the mean every frame; without the anchor that builds up into patches
/// several λc wide sitting up to the height clamp above the coarse surface. ω0 holds
/// waves longer than the anchor wavelength to the coarse surface, whose own scales those
/// are. It acts on `d`, the displayed height, not on the seed: a uniformly seeded drop must
/// stay still.
///
/// Damping acts on the displayed height `d` and on `v` (not on `h = d + s`): damping `h`
/// would leak a fraction of the seed into `d` and make isolated droplets pulse, the very
/// artefact the seeding scheme exists to avoid.
pub(crate) fn evolve(
    pts: &mut SurfacePoints,
    lap: &Laplacian,
    curv: &[f32],
    p: &Resolved,
    t0: f64,
    frame_time: f32,
) -> u32 {
    let n = pts.len();
    if n == 0 {
        return 0;
    }
    let steps = substeps(p, frame_time, lap);
    let dt = frame_time / steps as f32;
    let c2dt = p.wave_speed * p.wave_speed * dt;
    let w2dt = p.anchor_omega * p.anchor_omega * dt;
    let da = p.seed_rate * p.seed_amplitude * dt;
    let omega = (p.wave_speed * p.seed_frequency) as f64;
    let damp = 1.0 / (1.0 + dt * p.wave_damping);
    let wmax = p.max_wave;
    let vmax = p.max_wave * p.max_frequency;
    let mut s = vec![0.0f32; n];
    let mut h = vec![0.0f32; n];
    let mut lh = vec![0.0f32; n];
    let mut tmp = vec![0.0f32; n];
    for step in 0..steps {
        let t = t0 + (step as f64 + 1.0) * dt as f64;
        let osc = oscillator(t, omega, p.octaves);
        // Lines 1–7: amplitudes, seeds, internal heights.
        pts.a
            .par_iter_mut()
            .zip(s.par_iter_mut())
            .zip(h.par_iter_mut())
            .zip(curv.par_iter())
            .zip(pts.d.par_iter().zip(pts.mask.par_iter()))
            .for_each(|((((a, s), h), c), (d, m))| {
                let ramp = 2.0 * smoothstep(c.abs(), p.curvature_min, p.curvature_max) - 1.0;
                // (A non-finite curvature seeds nothing.)
                let na = (*a + ramp * da).clamp(0.0, p.seed_amplitude);
                *a = if na.is_finite() { na } else { 0.0 };
                *s = ((*a * m) as f64 * osc) as f32;
                *h = d + *s;
            });
        // Lines 8–10 with the flat Laplacian.
        lap.apply_with(&h, &mut lh, &mut tmp);
        pts.v
            .par_iter_mut()
            .zip(pts.d.par_iter_mut())
            .zip(h.par_iter().zip(s.par_iter()))
            .zip(lh.par_iter())
            .for_each(|(((v, d), (h, s)), l)| {
                let vn = (*v + c2dt * l - w2dt * *d) * damp;
                let hn = h + dt * vn;
                let dn = (hn - s) * damp;
                // A non-finite value (degenerate geometry upstream) would spread through
                // the Laplacian to the whole surface and into the checkpoints: the point
                // starts over at rest instead.
                if dn.is_finite() && vn.is_finite() {
                    *d = dn.clamp(-wmax, wmax);
                    *v = vn.clamp(-vmax, vmax);
                } else {
                    *d = 0.0;
                    *v = 0.0;
                }
            });
    }
    steps
}
