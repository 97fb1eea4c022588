//! Every parameter of the method, with the paper's defaults derived from `λc`.
//!
//! Lengths are given relative to the two scales of the method: "× λc" fields are multiples of
//! the coarse length `lambda_c`, "× λf" fields multiples of the fine spacing `λf`. `λf` itself
//! is given either absolutely (`lambda_f`) or as an up-res factor `λc/λf` (`upres_factor`).
//! [`Params::resolve`] validates everything and turns it into absolute world units.

use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

use crate::obstacles::ObstacleSpec;

/// A parameter is out of range or inconsistent; the message names it.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("invalid parameter `{name}`: {reason}")]
pub struct ParamError {
    /// The parameter's name (as in the parameter file and, with dashes, on the command line).
    pub name: String,
    /// What is wrong with it.
    pub reason: String,
}

fn perr(name: &str, reason: impl Into<String>) -> ParamError {
    ParamError {
        name: name.to_string(),
        reason: reason.into(),
    }
}

/// User-facing parameters (file / command line). See docs/parameters.md for a table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// Coarse length λc (world units): FLIP cell size / particle spacing scale. Required.
    pub lambda_c: f32,
    /// Fine spacing λf (world units). Exclusive with `upres_factor`.
    pub lambda_f: Option<f32>,
    /// Up-res factor λc/λf (used when `lambda_f` is not given; default 4).
    pub upres_factor: Option<f32>,

    /// Outer band radius R (× λc). Paper: 1.
    pub outer_radius: f32,
    /// Inner band radius r (× R). Paper: 0.5.
    pub inner_radius: f32,
    /// Merge distance µ of the band metaballs (× R). Paper: 1.5.
    pub merge_distance: f32,
    /// Band sums are truncated at this distance (× R). Paper: 2.
    pub band_cutoff: f32,
    /// Points whose band value stays below this after projection are deleted.
    pub band_delete_low: f32,
    /// Points whose band value stays above this after projection are deleted.
    pub band_delete_high: f32,
    /// Scales the band sum f for the particles' bulk density, so that a flat surface of them
    /// has φ = 0 at the inner radius and φ = 1 near the outer one, as a single particle has;
    /// false gives eq 5 exactly.
    pub band_calibration: bool,

    /// Advection neighbourhood (× λc). Paper: 2.
    pub advection_radius: f32,
    /// First-order (affine) correction of the advection (exact for rigid and affine coarse
    /// motion); false gives eq 4 exactly.
    pub advection_affine: bool,
    /// Each point keeps the band level φ it reached in its first frame: after advection it is
    /// moved back to it along the band direction, so the surface does not sink over a shot.
    pub hold_levels: bool,
    /// Normal fitting / averaging / normal regularization neighbourhood (× λc). Paper: 1.
    pub normal_radius: f32,
    /// Curvature neighbourhood (× λc). Paper: 1.
    pub curvature_radius: f32,
    /// Tangent regularization neighbourhood (× λf). Paper: 1.
    pub tangent_radius: f32,
    /// Laplacian neighbourhood (× λf). Paper: 2.
    pub laplacian_radius: f32,
    /// Fourth-order bias correction of the flat Laplacian (see `waves::laplacian`); false
    /// gives eq 15 exactly.
    pub laplacian_correction: bool,
    /// Pairs closer than this are thinned (× λf). Paper: 0.75.
    pub delete_distance: f32,
    /// Insertion probe distance and emptiness radius (× λf). Paper: 1.
    pub insert_distance: f32,
    /// Strength of the normal regularization step (reference: 0.75).
    pub normal_strength: f32,
    /// Strength of the tangent regularization step (× λf). The paper writes 0.5, the
    /// reference implementation uses 0.25; at 0.5 the points of a converged static surface
    /// keep oscillating (measured: 0.034 λf mean motion per frame vs 0.008 λf at 0.25).
    pub tangent_strength: f32,
    /// Maintenance iterations on the first frame. Paper: 30.
    pub iterations_first: u32,
    /// Maintenance iterations on every later frame. Paper: 3–10 (Table 1 mostly 5). More give
    /// a smoother surface where the liquid moves fast (each frame's advection roughens it, each
    /// iteration smooths it): on the dam break's splash (res 32, frame 32) 10 take the level
    /// set's normal turn p90 from 0.79° to 0.64° and 15 to 0.55°, for 1.5× and 2.4× the
    /// regularization time (medium benchmark).
    pub iterations: u32,
    /// Spacing of the representative subset used for λc-scale neighbourhoods (× λc), the
    /// paper's Section 5 proposal: a Poisson-disk subset of the surface points with this
    /// spacing stands for all of them in the normal, normal-regularization and curvature
    /// sums, so their cost stays constant as λf shrinks. Not larger than λf: every point.
    pub representative_spacing: f32,

    /// Lower curvature threshold c_min (× λc). Appendix A: 0.0771.
    pub curvature_min: f32,
    /// Upper curvature threshold c_max (× λc). Appendix A: 0.15.
    pub curvature_max: f32,
    /// Smooth |c| once over the curvature neighbourhood before seeding (as the reference).
    pub curvature_smoothing: bool,
    /// No seeding within this distance of a solid (× λc): there the coarse surface curls
    /// round the last particles before the wall, a curvature of the particle spheres, not of
    /// the liquid, which would seed waves along every contact line. 0 seeds up to the solid.
    pub seed_solid_margin: f32,

    /// Wave speed c (× λc per second). 8 λc/s is the phase speed of gravity–capillary
    /// waves of a few cells' wavelength at λc ≈ 2.5 cm (about 0.2–0.3 m/s).
    pub wave_speed: f32,
    /// Wave damping (1/s): h and v are divided by (1 + Δt·damping) per step.
    pub wave_damping: f32,
    /// Anchor wavelength L (× λc): waves longer than L are held to the coarse surface by a
    /// restoring term `−(2π c / L)² d` on the displayed height, which the coarse simulation's
    /// own scales need (see `waves::evolve`); shorter waves travel almost freely (their phase 2%
    /// faster at L/5). 0 turns it off (the paper's equation).
    pub anchor_wavelength: f32,
    /// Maximum displayed wave height W (× λc); d is clamped to [−W, W].
    pub max_wave: f32,
    /// Maximum wave frequency F (1/s); v is clamped to [−W·F, W·F].
    pub max_frequency: f32,
    /// Maximum oscillator amplitude A (× λc); the reference uses half the display clamp.
    pub seed_amplitude: f32,
    /// Oscillator amplitude growth rate (fractions of A per second); Δa = rate·A·Δt. The
    /// reference grows by 5% of A per solver step; splash features live only a few frames,
    /// so the default reaches A in a quarter of a second.
    pub seed_rate: f32,
    /// Wavelength of the base seeding octave (× λf); f_b = 2π / wavelength.
    pub seed_wavelength: f32,
    /// Number of seeding octaves f_o (amplitude halves, frequency doubles per octave).
    pub octaves: u32,
    /// Wave substeps are chosen so that c·Δt ≤ cfl·λf (0 < cfl ≤ 1, so never more than λf).
    pub cfl: f32,

    /// Frames per second of the input sequence (frame time 1/fps).
    pub fps: f32,
    /// Upper bound on the number of surface points: a frame that would exceed it (a λf far
    /// too small for the scene, a runaway insertion) stops with a clear error instead of
    /// exhausting memory. About 300–400 bytes per point are needed (measured on the
    /// benchmark scenes), plus about 64 per coarse particle.
    pub max_surface_points: u64,
    /// Static obstacles (domain box, planes, spheres, boxes).
    pub obstacles: Vec<ObstacleSpec>,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            lambda_c: 0.0,
            lambda_f: None,
            upres_factor: None,
            outer_radius: 1.0,
            inner_radius: 0.5,
            merge_distance: 1.5,
            band_cutoff: 2.0,
            band_delete_low: -0.2,
            band_delete_high: 1.2,
            band_calibration: true,
            advection_radius: 2.0,
            advection_affine: true,
            hold_levels: true,
            normal_radius: 1.0,
            curvature_radius: 1.0,
            tangent_radius: 1.0,
            laplacian_radius: 2.0,
            laplacian_correction: true,
            delete_distance: 0.75,
            insert_distance: 1.0,
            normal_strength: 0.75,
            tangent_strength: 0.25,
            iterations_first: 30,
            iterations: 5,
            representative_spacing: 0.34,
            curvature_min: 0.0771,
            curvature_max: 0.15,
            curvature_smoothing: true,
            seed_solid_margin: 1.0,
            wave_speed: 8.0,
            wave_damping: 1.0,
            anchor_wavelength: 16.0,
            max_wave: 0.25,
            max_frequency: 64.0,
            seed_amplitude: 0.125,
            seed_rate: 4.0,
            seed_wavelength: 8.0,
            octaves: 2,
            cfl: 0.5,
            fps: 24.0,
            max_surface_points: 50_000_000,
            obstacles: Vec::new(),
        }
    }
}

/// Default up-res factor when neither `lambda_f` nor `upres_factor` is given.
pub const DEFAULT_UPRES_FACTOR: f32 = 4.0;

/// The most wave substeps per frame that `c·Δt ≤ cfl·λf` may ask for: parameters that need
/// more (a wave speed far beyond any physical one) are refused when they are resolved.
pub(crate) const MAX_CFL_SUBSTEPS: u32 = 1024;

/// Validated parameters in absolute world units (what the engine uses).
#[derive(Clone, Debug, PartialEq)]
pub struct Resolved {
    /// Coarse length λc (world units).
    pub lambda_c: f32,
    /// Fine spacing λf (world units).
    pub lambda_f: f32,
    /// R
    pub outer: f32,
    /// r
    pub inner: f32,
    /// a of eq 8
    pub falloff: f32,
    /// Distance at which the band sums are truncated.
    pub band_cutoff: f32,
    /// [`Params::band_delete_low`].
    pub band_delete_low: f32,
    /// [`Params::band_delete_high`].
    pub band_delete_high: f32,
    /// [`Params::band_calibration`].
    pub band_calibration: bool,
    /// Advection neighbourhood radius.
    pub advection_radius: f32,
    /// [`Params::advection_affine`].
    pub advection_affine: bool,
    /// [`Params::hold_levels`].
    pub hold_levels: bool,
    /// Normal neighbourhood radius.
    pub normal_radius: f32,
    /// Curvature neighbourhood radius.
    pub curvature_radius: f32,
    /// Tangent regularization neighbourhood radius.
    pub tangent_radius: f32,
    /// Laplacian neighbourhood radius.
    pub laplacian_radius: f32,
    /// [`Params::laplacian_correction`].
    pub laplacian_correction: bool,
    /// Pairs closer than this are thinned.
    pub delete_distance: f32,
    /// Insertion probe distance and emptiness radius.
    pub insert_distance: f32,
    /// [`Params::normal_strength`].
    pub normal_strength: f32,
    /// [`Params::tangent_strength`].
    pub tangent_strength: f32,
    /// Maintenance iterations on the first frame.
    pub iterations_first: u32,
    /// Maintenance iterations on every later frame.
    pub iterations: u32,
    /// 0 = every point
    pub representative_spacing: f32,
    /// Lower curvature threshold c_min (1/world units).
    pub curvature_min: f32,
    /// Upper curvature threshold c_max (1/world units).
    pub curvature_max: f32,
    /// [`Params::curvature_smoothing`].
    pub curvature_smoothing: bool,
    /// [`Params::seed_solid_margin`] (world units).
    pub seed_solid_margin: f32,
    /// Wave speed c (world units per second).
    pub wave_speed: f32,
    /// [`Params::wave_damping`] (1/s).
    pub wave_damping: f32,
    /// Restoring frequency ω0 = 2π c / L of [`Params::anchor_wavelength`] (1/s; 0 = off).
    pub anchor_omega: f32,
    /// Wave height clamp W (world units).
    pub max_wave: f32,
    /// [`Params::max_frequency`] (1/s).
    pub max_frequency: f32,
    /// Maximum oscillator amplitude A (world units).
    pub seed_amplitude: f32,
    /// [`Params::seed_rate`].
    pub seed_rate: f32,
    /// f_b (radians per world unit)
    pub seed_frequency: f32,
    /// Number of seeding octaves.
    pub octaves: u32,
    /// [`Params::cfl`].
    pub cfl: f32,
    /// Frame time 1/fps (seconds).
    pub frame_time: f32,
    /// [`Params::max_surface_points`].
    pub max_surface_points: usize,
}

impl Resolved {
    /// How far from a solid (world units) the engine asks its signed distance: the ghosts of
    /// the tangent, insertion, Laplacian and curvature neighbourhoods, and the seeding margin.
    /// A solid known only in a narrow band (a VDB collider) must hold its distance this far
    /// out; beyond, "far" is enough.
    pub fn solid_reach(&self) -> f32 {
        [
            self.tangent_radius,
            self.insert_distance,
            self.laplacian_radius,
            self.curvature_radius,
            self.seed_solid_margin,
        ]
        .into_iter()
        .fold(0.0, f32::max)
    }
}

fn positive(name: &str, v: f32) -> Result<f32, ParamError> {
    if !v.is_finite() {
        return Err(perr(name, format!("must be a finite number, got {v}")));
    }
    if v <= 0.0 {
        return Err(perr(name, format!("must be > 0, got {v}")));
    }
    Ok(v)
}

fn non_negative(name: &str, v: f32) -> Result<f32, ParamError> {
    if !v.is_finite() || v < 0.0 {
        return Err(perr(name, format!("must be a finite number ≥ 0, got {v}")));
    }
    Ok(v)
}

impl Params {
    /// Default parameters for a given coarse length.
    pub fn with_lambda_c(lambda_c: f32) -> Params {
        Params {
            lambda_c,
            ..Default::default()
        }
    }

    /// Loads parameters from a `.json` or `.toml` file (by extension; other extensions are
    /// tried as TOML then JSON). Unknown keys are errors.
    pub fn from_file(path: &Path) -> Result<Params, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read parameter file {}: {e}", path.display()))?;
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        let parsed = match ext.as_str() {
            "json" => serde_json::from_str(&text).map_err(|e| e.to_string()),
            "toml" => toml::from_str(&text).map_err(|e| e.to_string()),
            _ => toml::from_str(&text)
                .map_err(|e| e.to_string())
                .or_else(|_| serde_json::from_str(&text).map_err(|e| e.to_string())),
        };
        parsed.map_err(|e| format!("invalid parameter file {}: {e}", path.display()))
    }

    /// The fine spacing λf these parameters give (absolute units), when λc is valid.
    pub fn fine_spacing(&self) -> Result<f32, ParamError> {
        let lc = positive("lambda_c", self.lambda_c)?;
        match (self.lambda_f, self.upres_factor) {
            (Some(_), Some(_)) => Err(perr(
                "lambda_f",
                "give either lambda_f or upres_factor, not both",
            )),
            (Some(lf), None) => {
                let lf = positive("lambda_f", lf)?;
                if lf >= lc {
                    return Err(perr(
                        "lambda_f",
                        format!("must be smaller than lambda_c ({lc}), got {lf}"),
                    ));
                }
                Ok(lf)
            }
            (None, k) => {
                let k = k.unwrap_or(DEFAULT_UPRES_FACTOR);
                let k = positive("upres_factor", k)?;
                if k <= 1.0 {
                    return Err(perr(
                        "upres_factor",
                        format!("must be > 1 (λf < λc), got {k}"),
                    ));
                }
                Ok(lc / k)
            }
        }
    }

    /// Validates every parameter and converts to absolute units.
    pub fn resolve(&self) -> Result<Resolved, ParamError> {
        let lc = positive("lambda_c", self.lambda_c)?;
        let lf = self.fine_spacing()?;
        if lc / lf > 64.0 {
            return Err(perr(
                "upres_factor",
                format!("λc/λf = {} is beyond the supported 64", lc / lf),
            ));
        }
        let outer = positive("outer_radius", self.outer_radius)? * lc;
        let inner_f = positive("inner_radius", self.inner_radius)?;
        if inner_f >= 1.0 {
            return Err(perr(
                "inner_radius",
                format!("must be < 1 (a fraction of outer_radius), got {inner_f}"),
            ));
        }
        let inner = inner_f * outer;
        let mu = positive("merge_distance", self.merge_distance)? * outer;
        if mu * 0.5 <= inner {
            return Err(perr(
                "merge_distance",
                "half the merge distance must exceed the inner radius (eq 8)",
            ));
        }
        let falloff = crate::kernel::band_falloff(inner, mu, lc);
        if !(falloff.is_finite() && falloff > 0.0) {
            return Err(perr("merge_distance", "gives no valid band falloff (eq 8)"));
        }
        let band_cutoff = positive("band_cutoff", self.band_cutoff)? * outer;
        if band_cutoff < outer {
            return Err(perr("band_cutoff", "must be ≥ 1 (× outer_radius)"));
        }
        let low = self.band_delete_low;
        let high = self.band_delete_high;
        if !low.is_finite() || low > 0.0 {
            return Err(perr("band_delete_low", format!("must be ≤ 0, got {low}")));
        }
        if !high.is_finite() || high < 1.0 {
            return Err(perr("band_delete_high", format!("must be ≥ 1, got {high}")));
        }
        let iterations_first = self.iterations_first;
        if iterations_first == 0 {
            return Err(perr("iterations_first", "must be ≥ 1"));
        }
        if self.iterations == 0 {
            return Err(perr("iterations", "must be ≥ 1"));
        }
        if iterations_first > 1000 || self.iterations > 1000 {
            return Err(perr("iterations", "more than 1000 iterations per frame"));
        }
        let delete_distance = positive("delete_distance", self.delete_distance)? * lf;
        let insert_distance = positive("insert_distance", self.insert_distance)? * lf;
        if delete_distance >= insert_distance {
            return Err(perr(
                "delete_distance",
                "must be smaller than insert_distance, or points are inserted and deleted forever",
            ));
        }
        let tangent_strength = non_negative("tangent_strength", self.tangent_strength)?;
        if tangent_strength > 1.0 {
            return Err(perr("tangent_strength", "must be ≤ 1"));
        }
        let normal_strength = non_negative("normal_strength", self.normal_strength)?;
        if normal_strength > 1.0 {
            return Err(perr("normal_strength", "must be ≤ 1"));
        }
        let cmin = non_negative("curvature_min", self.curvature_min)? * lc;
        let cmax = positive("curvature_max", self.curvature_max)? * lc;
        if cmin >= cmax {
            return Err(perr("curvature_min", "must be smaller than curvature_max"));
        }
        let octaves = self.octaves;
        if octaves == 0 || octaves > 8 {
            return Err(perr("octaves", format!("must be 1..=8, got {octaves}")));
        }
        let seed_wavelength = positive("seed_wavelength", self.seed_wavelength)? * lf;
        // The finest octave must be resolved by the points (two per wavelength) and stay
        // below the velocity clamp's frequency.
        let finest = self.seed_wavelength / 2f32.powi(octaves as i32 - 1);
        if finest < 2.0 {
            return Err(perr(
                "octaves",
                format!(
                    "{octaves} octaves of a {} λf base wavelength end at {finest} λf, shorter than \
                     the 2 λf the points resolve: use fewer octaves or a longer seed_wavelength",
                    self.seed_wavelength
                ),
            ));
        }
        let rep = non_negative("representative_spacing", self.representative_spacing)? * lc;
        let fps = positive("fps", self.fps)?;
        let cfl = positive("cfl", self.cfl)?;
        if cfl > 1.0 {
            return Err(perr(
                "cfl",
                format!("must be ≤ 1 (substeps with c·Δt ≤ λf), got {cfl}"),
            ));
        }
        let wave_speed = non_negative("wave_speed", self.wave_speed)? * lc;
        let omega_finest = std::f32::consts::TAU * wave_speed / (finest * lf);
        if self.max_frequency > 0.0 && omega_finest > self.max_frequency {
            log::warn!(
                "the finest seeding octave oscillates at {omega_finest:.0}/s, above \
                 max_frequency = {}/s: its waves will sit at the velocity clamp",
                self.max_frequency
            );
        }
        let anchor = non_negative("anchor_wavelength", self.anchor_wavelength)? * lc;
        if anchor > 0.0 && anchor <= seed_wavelength {
            return Err(perr(
                "anchor_wavelength",
                format!(
                    "{} λc is not longer than the seed wavelength ({} λf = {:.3} λc): the \
                     anchor would hold the seeded waves themselves (0 turns it off)",
                    self.anchor_wavelength,
                    self.seed_wavelength,
                    seed_wavelength / lc
                ),
            ));
        }
        let anchor_omega = if anchor > 0.0 {
            std::f32::consts::TAU * wave_speed / anchor
        } else {
            0.0
        };
        let cfl_steps = wave_speed / fps / (cfl * lf);
        if cfl_steps > MAX_CFL_SUBSTEPS as f32 {
            return Err(perr(
                "wave_speed",
                format!(
                    "{} λc/s at {fps} frames/s needs {cfl_steps:.0} wave substeps per frame \
                     (c·Δt ≤ cfl·λf), more than the {} allowed: lower wave_speed or raise fps or cfl",
                    self.wave_speed,
                    MAX_CFL_SUBSTEPS
                ),
            ));
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            o.validate()
                .map_err(|e| perr(&format!("obstacles[{i}]"), e))?;
        }
        Ok(Resolved {
            lambda_c: lc,
            lambda_f: lf,
            outer,
            inner,
            falloff,
            band_cutoff,
            band_delete_low: low,
            band_delete_high: high,
            band_calibration: self.band_calibration,
            advection_radius: positive("advection_radius", self.advection_radius)? * lc,
            advection_affine: self.advection_affine,
            hold_levels: self.hold_levels,
            normal_radius: positive("normal_radius", self.normal_radius)? * lc,
            curvature_radius: positive("curvature_radius", self.curvature_radius)? * lc,
            tangent_radius: positive("tangent_radius", self.tangent_radius)? * lf,
            laplacian_radius: positive("laplacian_radius", self.laplacian_radius)? * lf,
            laplacian_correction: self.laplacian_correction,
            delete_distance,
            insert_distance,
            normal_strength,
            tangent_strength,
            iterations_first,
            iterations: self.iterations,
            representative_spacing: rep,
            curvature_min: cmin,
            curvature_max: cmax,
            curvature_smoothing: self.curvature_smoothing,
            seed_solid_margin: non_negative("seed_solid_margin", self.seed_solid_margin)? * lc,
            wave_speed,
            wave_damping: non_negative("wave_damping", self.wave_damping)?,
            anchor_omega,
            max_wave: non_negative("max_wave", self.max_wave)? * lc,
            max_frequency: non_negative("max_frequency", self.max_frequency)?,
            seed_amplitude: non_negative("seed_amplitude", self.seed_amplitude)? * lc,
            seed_rate: non_negative("seed_rate", self.seed_rate)?,
            seed_frequency: std::f32::consts::TAU / seed_wavelength,
            octaves,
            cfl,
            frame_time: 1.0 / fps,
            max_surface_points: if self.max_surface_points == 0 {
                return Err(perr("max_surface_points", "must be ≥ 1"));
            } else {
                usize::try_from(self.max_surface_points).unwrap_or(usize::MAX)
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_follow_the_paper() {
        let r = Params::with_lambda_c(2.0).resolve().unwrap();
        assert_eq!(r.lambda_c, 2.0);
        assert_eq!(r.lambda_f, 0.5);
        assert_eq!(r.outer, 2.0);
        assert_eq!(r.inner, 1.0);
        assert_eq!(r.normal_radius, 2.0);
        assert_eq!(r.tangent_radius, 0.5);
        assert_eq!(r.laplacian_radius, 1.0);
        assert_eq!(r.advection_radius, 4.0);
        assert_eq!(r.delete_distance, 0.375);
        assert!((r.curvature_min - 0.1542).abs() < 1e-6);
        assert!((r.curvature_max - 0.3).abs() < 1e-6);
        assert_eq!((r.iterations_first, r.iterations), (30, 5));
        // µ = 1.5 R and a from eq 8: two particles µ = 3 apart (λc = 2) merge their inner
        // unions (r = 1) at the midpoint, 1.5 from each, where
        // exp(−a(1.5² − r²)) (1 + exp(−2 (µ/λc)²)) = 1.
        let d_mu = (-2.0f64 * (3.0f64 / 2.0).powi(2)).exp();
        let a = (2.0 / (1.0 + d_mu)).ln() / (1.5f64 * 1.5 - 1.0);
        assert!(
            (f64::from(r.falloff) - a).abs() < 1e-5 * a,
            "a = {} against eq 8's {a}",
            r.falloff
        );
        assert!(r.cfl <= 1.0);
    }

    #[test]
    fn the_anchor_and_the_solid_margin() {
        // λc = 2, factor 4: λf = 0.5, c = 16/s; the seed wavelength is 8 λf = 2 λc.
        let mut p = Params::with_lambda_c(2.0);
        let r = p.resolve().unwrap();
        let w0 = std::f32::consts::TAU * 16.0 / 32.0;
        assert!(
            (r.anchor_omega - w0).abs() < 1e-5 * w0,
            "ω0 {}",
            r.anchor_omega
        );
        assert_eq!(r.seed_solid_margin, 2.0);
        p.anchor_wavelength = 0.0;
        p.seed_solid_margin = 0.0;
        let r = p.resolve().unwrap();
        assert_eq!((r.anchor_omega, r.seed_solid_margin), (0.0, 0.0));
        // Not longer than the seeded waves, negative or not a number: refused, by name.
        for (anchor, margin, bad) in [
            (2.0, 1.0, "anchor_wavelength"),
            (1.5, 1.0, "anchor_wavelength"),
            (-1.0, 1.0, "anchor_wavelength"),
            (f32::NAN, 1.0, "anchor_wavelength"),
            (16.0, -0.5, "seed_solid_margin"),
            (16.0, f32::INFINITY, "seed_solid_margin"),
        ] {
            p.anchor_wavelength = anchor;
            p.seed_solid_margin = margin;
            let e = p.resolve().unwrap_err();
            assert_eq!(e.name, bad, "{anchor} {margin}: {}", e.reason);
        }
        p.anchor_wavelength = 2.01;
        p.seed_solid_margin = 1.0;
        assert!(p.resolve().is_ok());
    }

    #[test]
    fn lambda_f_or_factor() {
        let mut p = Params::with_lambda_c(1.0);
        p.lambda_f = Some(0.1);
        assert!((p.resolve().unwrap().lambda_f - 0.1).abs() < 1e-7);
        p.upres_factor = Some(5.0);
        assert_eq!(p.resolve().unwrap_err().name, "lambda_f");
        p.lambda_f = None;
        assert!((p.resolve().unwrap().lambda_f - 0.2).abs() < 1e-7);
    }

    #[test]
    fn bad_values_name_the_parameter() {
        type Case = (&'static str, Box<dyn Fn(&mut Params)>);
        let cases: Vec<Case> = vec![
            ("lambda_c", Box::new(|p| p.lambda_c = 0.0)),
            ("lambda_c", Box::new(|p| p.lambda_c = f32::NAN)),
            ("lambda_f", Box::new(|p| p.lambda_f = Some(1.0))),
            ("lambda_f", Box::new(|p| p.lambda_f = Some(-0.1))),
            ("upres_factor", Box::new(|p| p.upres_factor = Some(0.5))),
            ("outer_radius", Box::new(|p| p.outer_radius = -1.0)),
            ("inner_radius", Box::new(|p| p.inner_radius = 1.5)),
            ("iterations", Box::new(|p| p.iterations = 0)),
            ("iterations_first", Box::new(|p| p.iterations_first = 0)),
            ("fps", Box::new(|p| p.fps = f32::INFINITY)),
            ("octaves", Box::new(|p| p.octaves = 0)),
            ("wave_speed", Box::new(|p| p.wave_speed = f32::NAN)),
            ("delete_distance", Box::new(|p| p.delete_distance = 1.5)),
            ("curvature_min", Box::new(|p| p.curvature_min = 0.2)),
            ("cfl", Box::new(|p| p.cfl = 1.5)),
            ("cfl", Box::new(|p| p.cfl = 0.0)),
            ("wave_speed", Box::new(|p| p.wave_speed = 1e5)),
        ];
        for (name, f) in cases {
            let mut p = Params::with_lambda_c(1.0);
            f(&mut p);
            let e = p.resolve().unwrap_err();
            assert_eq!(e.name, name, "{e}");
            assert!(e.to_string().contains(name));
        }
    }

    #[test]
    fn loads_json_and_toml() {
        let dir = tempfile::tempdir().unwrap();
        let j = dir.path().join("p.json");
        std::fs::write(
            &j,
            r#"{"lambda_c": 0.1, "upres_factor": 8, "wave_speed": 3.0}"#,
        )
        .unwrap();
        let p = Params::from_file(&j).unwrap();
        assert_eq!(p.lambda_c, 0.1);
        assert_eq!(p.upres_factor, Some(8.0));
        assert_eq!(p.wave_speed, 3.0);
        let t = dir.path().join("p.toml");
        std::fs::write(
            &t,
            "lambda_c = 0.2\niterations = 7\n[[obstacles]]\ntype = \"plane\"\npoint = [0,0,0]\nnormal = [0,1,0]\n",
        )
        .unwrap();
        let p = Params::from_file(&t).unwrap();
        assert_eq!(p.iterations, 7);
        assert_eq!(p.obstacles.len(), 1);
        let bad = dir.path().join("b.toml");
        std::fs::write(&bad, "lambda_c = 0.2\nno_such_knob = 1\n").unwrap();
        let e = Params::from_file(&bad).unwrap_err();
        assert!(e.contains("no_such_knob"), "{e}");
    }
}
