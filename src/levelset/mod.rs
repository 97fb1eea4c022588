//! The up-resed surface as a closed, signed narrow-band level set (pure Rust, no OpenVDB).
//!
//! The zero crossing is the *displaced* surface (`SurfaceFrame::positions`, oriented by
//! `normals`). Every voxel within `half_width` voxels of it carries a signed distance
//! (inside negative), farther voxels are absent, and the band is closed, so a signed flood
//! fill (OpenVDB's `signedFloodFill`, or [`NarrowBand::value_at`]) gives the inside and the
//! outside their background values without leaks.
//!
//! ## Construction
//! - **Signed distance to the oriented points** (point set surface by moving least squares).
//!   Around a voxel, the neighbours `p_i` are weighted by a Gaussian `exp(−|x − p_i|²/σ²)`
//!   (relative to the nearest point, truncated at `2.5σ` beyond it) and split in two sides:
//!   normals agreeing with the nearest point's normal (`n_i · n_nearest > 0`) or not. Per
//!   side an algebraic sphere `s(y) = u0 + u·y + u4|y|²` is fitted in closed form: gradient
//!   `∇s(p_i) ≈ n_i` and `s(p_i) ≈ 0` in the weighted least-squares sense (algebraic point set
//!   surfaces, Guennebaud & Gross 2007; with `u4 = 0` the implicit moving least squares plane
//!   of Kolluri 2005). The value is the Euclidean distance to the sphere, bounded by the
//!   distance of the nearest point plus a voxel (a wild fit cannot go far; a bound at the
//!   nearest point's distance itself kinks the field wherever the points scatter about the
//!   fit). The fit is exact on planes and spheres: no curvature bias shrinks droplets
//!   (measured error on a sampled sphere: 2·10⁻⁶ voxel). Every voxel gets its own fit, so the
//!   field is as smooth as the weights (a fit shared by a block of voxels steps at the block
//!   faces: terraces).
//! - **Thin features.** The other side counts where its fit is trusted and its foot point
//!   lies among its points: back to back with the nearest side (a sheet thinner than the
//!   kernel) the liquid is the intersection (`max`), face to face (two droplets, a gap) the
//!   union (`min`). Where no sphere explains a side's normals (mean squared misfit above 0.25:
//!   a rim sharper than a voxel) a sharp-kernel implicit moving least squares value is used.
//! - **Waves.** The engine's normals are those of the rest surface; they are tilted by the
//!   fitted gradient of the displacement (`displaced_normals`), so the slopes of waves shape
//!   the fit and the zero crossing follows the displaced points.
//! - **Coarse particles close the surface where it has no points** (at obstacles the engine
//!   deletes its points, so a pool's walls and floor are open): the union of the coarse
//!   particles' spheres is sampled like the engine's initialization (§3.2) at 1.5 λf, the
//!   samples are projected onto the level `φ0` of the band function φ (`CoarseField`, sums
//!   truncated at 1.5 R) with the outward band direction as normal. `φ0` is the median φ of
//!   the surface's rest points (the engine keeps them near the band's outer edge: 0.96 on a
//!   blob, 1.0 on a pool), so both surfaces agree where both exist. Only samples farther than
//!   a guard distance from every surface point are kept: the guard exceeds the measured
//!   offset between the two surfaces plus a point gap, so no second sheet appears next to
//!   real points. Particles whose sphere is covered by their neighbours (first on a grid of
//!   cells, then by their caps), lies next to the surface or deep in a solid are skipped
//!   early. The point set surface then runs over both sets, bridging
//!   hole edges. Without coarse particles the surface points must be closed (what
//!   `upres surface` gets: points and normals only).
//! - **Contact with solids** (`obstacles`): the coarse particles next to a solid get their
//!   mirror images behind it, so the coarse liquid continues into the solid instead of
//!   wrapping round along it; the surface then goes on into the solid and is cut by the
//!   solid's surface moved `contact_depth` voxels into it: `φ = max(φ_points, −s(x) − depth)`.
//!   Under the liquid that cut is the wall itself, exact and flat; the contact line is a
//!   crease inside the solid, so a boolean with the container (or the container rendered
//!   over it) shows the liquid meeting the wall with no seam. Points on the cut below the
//!   coarse particles near a solid put its voxels in the band where no surface point is near.
//! - **Seams**: where two faces have run into each other (a point with an opposite normal
//!   within 1.5 spacings at rest) the field is the smooth union of the points' field and the
//!   coarse liquid (the band function's level φ0 − 0.25), fading out away from the seam: the
//!   engine samples both faces as one surface there, so each has holes the fit cannot bridge.
//! - **Specks**: inside components smaller than half a coarse particle (a ball of radius
//!   λc/2) are removed, and enclosed bubbles of outside under that size are filled
//!   (`keep_specks` keeps both): the coarse simulation holds nothing smaller. A bubble wider than
//!   the band has voxels beyond it and is kept.
//! - **Band.** A voxel is evaluated when a point lies within `√(bg² + g²)` of it (`bg` the
//!   background, `g` the largest gap between points expected: 1.5 spacings, or half the guard
//!   gap at a hole's edge), kept when its value is within `±bg`.
//! - **Sparse and deterministic**: voxels are evaluated in 8³ bricks (the bricks touched by
//!   the points' evaluation balls, sorted), each brick independently in parallel with fixed
//!   summation orders, and the bricks become the band's leaves in key order; nothing depends
//!   on the thread count. Memory: the band takes 4 bytes per voxel and 84 per leaf; the build
//!   peaks at about 13 bytes per output voxel (`examples/levelset_bench medium`), plus the
//!   points. Bands estimated or found beyond `max_voxels` are refused with an error.
//!
//! Voxel `(i, j, k)` has its centre at `(i, j, k) · voxel_size` (OpenVDB's cell-centred
//! linear transform with voxel size `voxel_size`).

mod band;
mod coarse;
mod displaced;
mod fit;
mod specks;
#[cfg(test)]
mod tests;

use crate::error::{Result, UpresError};
use crate::frame::{CoarseFrame, SurfaceFrame};
use crate::grid::Grid;
use crate::math::floor_i32;
use crate::math::Vec3;
use crate::obstacles::{mirror_point, ObstacleSpec, Obstacles, Solids};
use crate::params::{ParamError, Params, Resolved};
use crate::surface::band::{density_scale, CoarseField};
use band::Bits;
use rayon::prelude::*;
use std::time::Instant;

pub use band::{FloodFill, NarrowBand};

/// Brick edge in voxels (bricks are the unit of parallel work and of sparse storage).
pub(crate) const BRICK: i32 = 8;
/// At a seam the coarse liquid counts up to this far below the rest level φ0 (in φ, a band
/// per unit): on the dam break's splash frame 24 (res 32) it closes the seams' pockets, the
/// normal turn over all zero crossings falling from 2.6° to 1.6° on average.
const SEAM_LEVEL_DROP: f32 = 0.25;
/// Coordinates are kept below this magnitude (in voxels), far from `i32` overflow.
const MAX_COORD: f32 = (1u32 << 30) as f32;

/// Settings of [`build_level_set`]. All lengths in world units.
#[derive(Clone, Debug, PartialEq)]
pub struct LevelSetSettings {
    /// Voxel edge length (default λf/2).
    pub voxel_size: f32,
    /// Half-width of the band in voxels (default 3, at least 1).
    pub half_width: f32,
    /// Gaussian radius σ of the point set surface, `exp(−d²/σ²)` (default λf). Smaller
    /// follows shorter waves but gets bumpy below the point spacing.
    pub kernel_radius: f32,
    /// Typical spacing of the surface points (default λf): sets how far the band must reach
    /// beyond the points.
    pub point_spacing: f32,
    /// Spacing of the samples of the coarse surface (default 1.5 λf: it is smooth at the
    /// scale λc and its samples have exact normals).
    pub coarse_spacing: f32,
    /// Tilt the (rest-surface) normals by the gradient of the displacement before fitting,
    /// so slopes of waves shape the fit (default true; needs `rest` positions).
    pub displaced_normals: bool,
    /// A band with more voxels than this is refused with an error (default 100 million,
    /// about 0.4 GB of band and 1.3 GB while building).
    pub max_voxels: usize,
    /// Band-constraint parameters of the coarse particles (R, r, falloff, λc), for the coarse
    /// field that closes the surface where it has no points.
    pub band: Resolved,
    /// Solids the liquid meets (the run's obstacles): the surface continues into them by
    /// `contact_depth` and is cut there by their offset surface, so a boolean with the
    /// container gives a clean contact line (default none).
    pub obstacles: Vec<ObstacleSpec>,
    /// More solids as signed distance objects (the frame's VDB colliders), treated like
    /// `obstacles` (default none).
    pub colliders: Solids,
    /// How far the surface continues into solids, in voxels (default 1.5).
    pub contact_depth: f32,
    /// Keep inside components smaller than half a coarse particle (a ball of radius λc/2),
    /// which the coarse simulation cannot hold (default false: they are removed).
    pub keep_specks: bool,
}

impl LevelSetSettings {
    /// Defaults from the engine's resolved parameters: voxel size λf/2, half-width 3,
    /// kernel radius λf, point spacing λf.
    pub fn from_resolved(res: &Resolved) -> LevelSetSettings {
        LevelSetSettings {
            voxel_size: 0.5 * res.lambda_f,
            half_width: 3.0,
            kernel_radius: res.lambda_f,
            point_spacing: res.lambda_f,
            coarse_spacing: 1.5 * res.lambda_f,
            displaced_normals: true,
            max_voxels: 100_000_000,
            band: res.clone(),
            obstacles: Vec::new(),
            colliders: Solids::default(),
            contact_depth: 1.5,
            keep_specks: false,
        }
    }

    /// [`LevelSetSettings::from_resolved`] of the given (validated) parameters, with their
    /// obstacles.
    pub fn from_params(params: &Params) -> Result<LevelSetSettings> {
        Ok(LevelSetSettings {
            obstacles: params.obstacles.clone(),
            ..LevelSetSettings::from_resolved(&params.resolve()?)
        })
    }

    /// Background value `half_width · voxel_size`.
    pub fn background(&self) -> f32 {
        self.half_width * self.voxel_size
    }

    /// How far from a solid (world units) the build asks its signed distance: the coarse
    /// particles within 2R of a solid get mirror images, and coarse samples deeper in it than
    /// the cut's band (contact depth and half-width) are skipped up to R deeper. A solid known
    /// only in a narrow band (a VDB collider) must hold its distance this far on both sides;
    /// a narrower band leaves the coarse liquid wrapped round along the solid, a sheet of
    /// outside between the liquid and the cut.
    pub fn solid_reach(&self) -> f32 {
        let r = self.band.outer;
        (2.0 * r).max(r + (self.contact_depth + self.half_width) * self.voxel_size)
    }

    /// Checks every setting; the error names the offending one.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &str, reason: String| {
            Err(UpresError::Param(ParamError {
                name: name.to_string(),
                reason,
            }))
        };
        for (name, v) in [
            ("voxel_size", self.voxel_size),
            ("kernel_radius", self.kernel_radius),
            ("point_spacing", self.point_spacing),
            ("coarse_spacing", self.coarse_spacing),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, format!("must be a finite number > 0, got {v}"));
            }
        }
        let hw = self.half_width;
        if !(hw.is_finite() && (1.0..=64.0).contains(&hw)) {
            return bad(
                "half_width",
                format!("must be between 1 and 64 voxels, got {hw}"),
            );
        }
        if self.max_voxels == 0 {
            return bad("max_voxels", "must be ≥ 1".into());
        }
        let cd = self.contact_depth;
        if !(cd.is_finite() && (0.0..=hw).contains(&cd)) {
            return bad(
                "contact_depth",
                format!("must be between 0 and half_width ({hw}) voxels, got {cd}"),
            );
        }
        for (k, o) in self.obstacles.iter().enumerate() {
            if let Err(e) = o.validate() {
                return bad("obstacles", format!("obstacle {k}: {e}"));
            }
        }
        // Relative scales: far outside these the band is either empty-handed or gigantic.
        let h = self.voxel_size;
        for (name, v) in [
            ("kernel_radius", self.kernel_radius),
            ("point_spacing", self.point_spacing),
            ("coarse_spacing", self.coarse_spacing),
        ] {
            if v > 1000.0 * h || v < 1e-3 * h {
                return bad(
                    name,
                    format!("{v} is out of proportion with voxel_size {h} (ratio beyond 1000)"),
                );
            }
        }
        let b = &self.band;
        for (name, v) in [
            ("lambda_c", b.lambda_c),
            ("outer_radius", b.outer),
            ("inner_radius", b.inner),
            ("band falloff", b.falloff),
            ("band_cutoff", b.band_cutoff),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, format!("must be a finite number > 0, got {v}"));
            }
        }
        if b.inner >= b.outer {
            return bad(
                "inner_radius",
                "must be smaller than the outer radius".into(),
            );
        }
        Ok(())
    }
}

/// What a build did (for logs and benchmarks).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LevelSetStats {
    /// Surface points used.
    pub surface_points: usize,
    /// Coarse particles given.
    pub coarse_particles: usize,
    /// Points sampled on the coarse surface where the surface has none (after the guard).
    pub coarse_samples: usize,
    /// The coarse level φ0 the samples were projected to (NaN without coarse particles).
    pub coarse_level: f32,
    /// Guard distance: coarse samples closer than this to a surface point were dropped.
    pub guard_distance: f32,
    /// Bricks evaluated.
    pub bricks: usize,
    /// Active voxels.
    pub voxels: usize,
    /// Inside components removed as specks (smaller than half a coarse particle).
    pub specks_removed: usize,
    /// Enclosed outside components (bubbles smaller than half a coarse particle) filled.
    pub bubbles_filled: usize,
    /// Surface points on a seam (a point of the opposite face within 1.5 spacings at rest),
    /// where the coarse liquid closes the gap between the faces.
    pub seam_points: usize,
    /// Seconds spent on the coarse samples.
    pub seconds_coarse: f64,
    /// Seconds spent evaluating the voxels.
    pub seconds_voxels: f64,
    /// Seconds in total.
    pub seconds_total: f64,
}

/// Builds the narrow-band level set of the displaced surface; see the module documentation.
/// `coarse` (optional) closes the surface where it has no points.
pub fn build_level_set(
    surface: &SurfaceFrame,
    coarse: Option<&CoarseFrame>,
    settings: &LevelSetSettings,
) -> Result<NarrowBand> {
    build_level_set_with_stats(surface, coarse, settings).map(|(b, _)| b)
}

/// [`build_level_set`], also returning what the build did.
pub fn build_level_set_with_stats(
    surface: &SurfaceFrame,
    coarse: Option<&CoarseFrame>,
    settings: &LevelSetSettings,
) -> Result<(NarrowBand, LevelSetStats)> {
    let t0 = Instant::now();
    settings.validate()?;
    let normals = validate_surface(surface, settings)?;
    let coarse = coarse.filter(|c| !c.is_empty());
    if let Some(c) = coarse {
        validate_coarse(c, settings)?;
    }
    let h = settings.voxel_size;
    let bg = settings.background();
    let mut stats = LevelSetStats {
        surface_points: surface.len(),
        coarse_particles: coarse.map_or(0, |c| c.len()),
        coarse_level: f32::NAN,
        ..Default::default()
    };
    let mut pos = surface.positions.clone();
    let mut nrm = if settings.displaced_normals {
        displaced::displaced_normals(surface, normals, 1.5 * settings.point_spacing)
    } else {
        normals
    };
    let obstacles = Obstacles::with_solids(&settings.obstacles, &settings.colliders);
    let depth = settings.contact_depth * h;
    // Points next to a solid whose normal faces into it describe the liquid's face against
    // the solid, which the cut replaces (kept, they would open a sheet of outside between
    // the liquid and the cut): false for those.
    let not_facing = |pos: &[Vec3], nrm: &[Vec3]| -> Vec<bool> {
        let mut keep = vec![true; pos.len()];
        for (i, _, g) in obstacles.mirrors(pos, depth + 2.0 * h) {
            if nrm[i as usize].dot(&g) < -0.5 {
                keep[i as usize] = false;
            }
        }
        keep
    };
    if !obstacles.is_empty() {
        let keep = not_facing(&pos, &nrm);
        retain_flagged(&mut pos, &keep);
        retain_flagged(&mut nrm, &keep);
    }
    let coarse_from = pos.len();
    let mut guard = 0.0f32;
    let mut marks = Vec::new();
    let seam_pts = if coarse.is_some() {
        seam_points(surface, settings.point_spacing)
    } else {
        Vec::new()
    };
    stats.seam_points = seam_pts.len();
    let mut seam_field = None;
    if let Some(c) = coarse {
        let t = Instant::now();
        // The band sums truncated at 1.5 R instead of the engine's 2 R (the terms beyond
        // weigh below exp(−2.25 a R²) ≈ 0.7%): 2.4 times fewer terms per evaluation, and φ0
        // is calibrated on this same field.
        let mut band = settings.band.clone();
        band.band_cutoff = band.band_cutoff.min(1.5 * band.outer);
        // Near solids the particles' mirror images continue the coarse liquid into them (no
        // sheet along the wall; the cut at `depth` closes it), and marks on the cut surface
        // below the particles next to a solid put the cut's voxels in the band.
        let mut particles = c.positions.clone();
        if !obstacles.is_empty() {
            let mirrors = obstacles.mirrors(&c.positions, 2.0 * band.outer);
            for &(i, s, g) in &mirrors {
                particles.push(mirror_point(&c.positions[i as usize], s, &g));
                if s < band.outer {
                    marks.push(c.positions[i as usize] - g * (s + depth));
                }
            }
            let ids: Vec<u64> = (0..marks.len() as u64).collect();
            let keep = crate::surface::resample::thin(&marks, &ids, 0.75 * settings.coarse_spacing);
            retain_flagged(&mut marks, &keep);
        }
        // Calibrated for the frame's particles (the mirrors would count the walls' too).
        let scale = density_scale(&c.positions, &band);
        let field = CoarseField::with_scale(&particles, &band, scale);
        let mut cs = coarse::samples(surface, &field, settings, &obstacles, depth + bg);
        if !obstacles.is_empty() {
            // Deeper in a solid than the cut's band (cut away anyway), or facing a solid.
            let mut keep = not_facing(&cs.pos, &cs.nrm);
            for (k, p) in keep.iter_mut().zip(&cs.pos) {
                *k &= obstacles.min_distance(p) > -(depth + bg);
            }
            retain_flagged(&mut cs.pos, &keep);
            retain_flagged(&mut cs.nrm, &keep);
        }
        if !seam_pts.is_empty() {
            seam_field = Some((field, cs.level));
        }
        stats.coarse_samples = cs.pos.len();
        stats.coarse_level = cs.level;
        stats.guard_distance = cs.guard;
        guard = cs.guard;
        pos.extend(cs.pos);
        nrm.extend(cs.nrm);
        stats.seconds_coarse = t.elapsed().as_secs_f64();
    }
    let mut out = NarrowBand::empty(h, settings.half_width);
    if pos.is_empty() && marks.is_empty() {
        stats.seconds_total = t0.elapsed().as_secs_f64();
        return Ok((out, stats));
    }
    // The band holds about (area per point) × (band thickness) / voxel volume voxels per
    // point (24 at the defaults; 23.8 measured on an engine surface): refuse early what would
    // far exceed the cap, before enumerating bricks.
    let thickness = 2.0 * bg as f64;
    let estimate = (coarse_from as f64 * (settings.point_spacing as f64).powi(2)
        + (pos.len() - coarse_from + marks.len()) as f64
            * (settings.coarse_spacing as f64).powi(2))
        * thickness
        / (h as f64).powi(3);
    if estimate > 2.0 * settings.max_voxels as f64 {
        return Err(too_many(settings, Some(estimate)));
    }
    let t = Instant::now();
    let geo = fit::Geometry::new(settings, guard);
    let grid = Grid::build(&pos, geo.r_gather);
    let mut ranges = brick_ranges(&pos, h, |i| geo.r_eval[(i >= coarse_from) as usize]);
    // Voxels within bg of the cut, up to a coarse cell beyond a mark (the gap between marks).
    let contact = (!obstacles.is_empty()).then(|| {
        let reach = (bg * bg + settings.band.lambda_c * settings.band.lambda_c).sqrt();
        fit::Contact {
            obstacles: &obstacles,
            depth,
            marks: &marks,
            grid: Grid::build(&marks, reach),
            reach,
        }
    });
    if let Some(c) = &contact {
        ranges.extend(brick_ranges(&marks, h, |_| c.reach));
    }
    let keys = bricks_in(&ranges);
    drop(ranges);
    let seams = seam_field.as_ref().map(|(field, level)| {
        let outer = bg + 2.0 * settings.point_spacing;
        fit::Seams {
            field,
            level: level - SEAM_LEVEL_DROP,
            grid: Grid::build(&seam_pts, outer),
            inner: bg,
            outer,
            k: 2.0 * h,
            bricks: touched_bricks(&seam_pts, h, |_| outer),
        }
    });
    stats.bricks = keys.len();
    let ctx = fit::Context {
        pos: &pos,
        nrm: &nrm,
        coarse_from,
        grid: &grid,
        geo: &geo,
        h,
        bg,
        contact: contact.as_ref(),
        seams: seams.as_ref(),
    };
    // Chunks bound the memory of a band that turns out too large: the build stops with an
    // error as soon as the count passes the cap (the outcome does not depend on where).
    for chunk in keys.chunks(4096) {
        let done: Vec<Option<fit::Brick>> = chunk
            .par_iter()
            .map_init(fit::Scratch::default, |s, &k| ctx.eval_brick(k, s))
            .collect();
        for b in done.into_iter().flatten() {
            out.push_leaf(b.key.map(|c| c * BRICK), b.mask, &b.vals);
        }
        if out.len() > settings.max_voxels {
            return Err(too_many(settings, None));
        }
    }
    drop((grid, seams));
    drop(seam_field);
    if !settings.keep_specks {
        // Half the volume of a ball of radius λc/2, in voxels (a component's inside voxels
        // are all in the band when it is that small).
        let lc = settings.band.lambda_c;
        let min = 0.5 * std::f32::consts::PI / 6.0 * lc * lc * lc / (h * h * h);
        (stats.specks_removed, stats.bubbles_filled) =
            specks::remove_specks(&mut out, min.ceil() as usize);
    }
    stats.voxels = out.len();
    stats.seconds_voxels = t.elapsed().as_secs_f64();
    stats.seconds_total = t0.elapsed().as_secs_f64();
    Ok((out, stats))
}

/// The (displaced) positions of the surface points on a seam: a point whose normal opposes
/// theirs (dot below −0.5) lies within 1.5 `spacing` at rest. The band keeps the two faces of
/// a sheet at least 2r (a coarse length) apart at rest, so those are two faces run into each
/// other; the engine thins and fills them as one surface, so each has holes.
fn seam_points(s: &SurfaceFrame, spacing: f32) -> Vec<Vec3> {
    let rest = if s.rest.len() == s.len() {
        &s.rest
    } else {
        &s.positions
    };
    let r = 1.5 * spacing;
    let grid = Grid::build(rest, r);
    let n = &s.normals;
    (0..rest.len())
        .into_par_iter()
        .filter(|&i| {
            let mut found = false;
            grid.for_each_within(&rest[i], r, |j, _| {
                let m = &n[j as usize];
                found |= n[i].dot(m) < -0.5 * n[i].norm() * m.norm();
            });
            found
        })
        .map(|i| s.positions[i])
        .collect()
}

/// Keeps the entries of `v` whose flag in `keep` is set, in order.
fn retain_flagged<T>(v: &mut Vec<T>, keep: &[bool]) {
    let mut k = keep.iter();
    v.retain(|_| *k.next().expect("one flag per entry"));
}

/// The error for a band beyond `max_voxels` (with the estimate when refused early).
fn too_many(settings: &LevelSetSettings, estimate: Option<f64>) -> UpresError {
    let about = estimate.map_or(String::new(), |e| format!(" (about {e:.3e})"));
    UpresError::InvalidInput(format!(
        "the level set would have more than max_voxels = {} voxels{about}: voxel size {} is \
         very small for this surface; raise the voxel size, or raise max_voxels if the memory \
         is there (a build takes 13 bytes per voxel)",
        settings.max_voxels, settings.voxel_size
    ))
}

/// Checks the surface arrays; returns the unit normals.
fn validate_surface(s: &SurfaceFrame, settings: &LevelSetSettings) -> Result<Vec<Vec3>> {
    let n = s.len();
    let err = |m: String| Err(UpresError::InvalidInput(m));
    if s.normals.len() != n {
        return err(format!(
            "the surface has {n} positions but {} normals",
            s.normals.len()
        ));
    }
    for (name, len) in [
        ("rest positions", s.rest.len()),
        ("wave heights", s.wave.len()),
        ("curvatures", s.curvature.len()),
        ("amplitudes", s.amp.len()),
        ("ids", s.ids.len()),
    ] {
        if len != 0 && len != n {
            return err(format!("the surface has {n} positions but {len} {name}"));
        }
    }
    let limit = MAX_COORD * settings.voxel_size;
    for (k, p) in s.positions.iter().enumerate() {
        if !p.iter().all(|v| v.is_finite()) {
            return err(format!(
                "surface point {k} has a non-finite position ({}, {}, {})",
                p.x, p.y, p.z
            ));
        }
        if p.iter().any(|v| v.abs() > 0.5 * limit) {
            return err(format!(
                "surface point {k} at ({}, {}, {}) is too far from the origin for voxel size {}",
                p.x, p.y, p.z, settings.voxel_size
            ));
        }
    }
    if let Some(k) = s.rest.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return err(format!("surface point {k} has a non-finite rest position"));
    }
    if let Some(k) = s.wave.iter().position(|v| !v.is_finite()) {
        return err(format!("surface point {k} has a non-finite wave height"));
    }
    s.normals
        .iter()
        .enumerate()
        .map(|(k, m)| {
            let len = m.norm();
            if !(len.is_finite() && len > 1e-12) {
                return Err(UpresError::InvalidInput(format!(
                    "surface point {k} has an unusable normal ({}, {}, {})",
                    m.x, m.y, m.z
                )));
            }
            Ok(m / len)
        })
        .collect()
}

fn validate_coarse(c: &CoarseFrame, settings: &LevelSetSettings) -> Result<()> {
    let limit = 0.5 * MAX_COORD * settings.voxel_size;
    for (k, p) in c.positions.iter().enumerate() {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(UpresError::InvalidInput(format!(
                "coarse particle {k} has a non-finite position ({}, {}, {})",
                p.x, p.y, p.z
            )));
        }
        if p.iter().any(|v| v.abs() > limit) {
            return Err(UpresError::InvalidInput(format!(
                "coarse particle {k} at ({}, {}, {}) is too far from the origin for voxel size {}",
                p.x, p.y, p.z, settings.voxel_size
            )));
        }
    }
    Ok(())
}

/// `floor(a / BRICK)` for any sign.
#[inline]
fn brick_of(i: i32) -> i32 {
    i.div_euclid(BRICK)
}

/// The bricks holding a voxel within `r(i)` of some point `i`, sorted and unique.
fn touched_bricks<R: Fn(usize) -> f32 + Sync>(pos: &[Vec3], h: f32, r: R) -> Vec<[i32; 3]> {
    bricks_in(&brick_ranges(pos, h, r))
}

/// Per point `i`, the bricks holding a voxel within `r(i)` of it: `[lo, hi]` inclusive.
fn brick_ranges<R: Fn(usize) -> f32 + Sync>(pos: &[Vec3], h: f32, r: R) -> Vec<[[i32; 3]; 2]> {
    let inv = 1.0 / h;
    pos.par_iter()
        .enumerate()
        .map(|(i, p)| {
            let r = r(i);
            // Voxels i with |i h − p| ≤ r: ceil((p − r)/h) ..= floor((p + r)/h).
            let lo = [0, 1, 2].map(|a| brick_of(-floor_i32(-(p[a] - r) * inv)));
            let hi = [0, 1, 2].map(|a| brick_of(floor_i32((p[a] + r) * inv)));
            [lo, hi]
        })
        .collect()
}

/// The bricks of the boxes `ranges`, sorted and unique. A bit per brick of the boxes' bounds
/// marks them (linear; each point touches 8–64 bricks, which a sort of the keys spent most of
/// the enumeration on); bounds far larger than the boxes fall back to the sort.
fn bricks_in(ranges: &[[[i32; 3]; 2]]) -> Vec<[i32; 3]> {
    let keys_in = |&[lo, hi]: &[[i32; 3]; 2]| {
        (lo[0]..=hi[0]).flat_map(move |i| {
            (lo[1]..=hi[1]).flat_map(move |j| (lo[2]..=hi[2]).map(move |k| [i, j, k]))
        })
    };
    let Some([lo, hi]) = ranges.iter().copied().reduce(|[a, b], [c, d]| {
        [
            [0, 1, 2].map(|x| a[x].min(c[x])),
            [0, 1, 2].map(|x| b[x].max(d[x])),
        ]
    }) else {
        return Vec::new();
    };
    let dims = [0, 1, 2].map(|a| (hi[a] as i64 - lo[a] as i64 + 1) as u64);
    let cells = dims.iter().try_fold(1u64, |n, &d| n.checked_mul(d));
    let volume: u64 = ranges
        .iter()
        .map(|[l, h]| (0..3).map(|a| (h[a] - l[a] + 1) as u64).product::<u64>())
        .sum();
    match cells {
        Some(cells) if cells <= 64 * volume.max(1 << 16) => {
            let at = |c: [i32; 3]| {
                ((((c[0] - lo[0]) as u64 * dims[1]) + (c[1] - lo[1]) as u64) * dims[2]
                    + (c[2] - lo[2]) as u64) as usize
            };
            let mut bits = vec![0u64; cells.div_ceil(64) as usize];
            for r in ranges {
                for k in keys_in(r) {
                    let n = at(k);
                    bits[n / 64] |= 1 << (n % 64);
                }
            }
            let (dj, dk) = (dims[1] as usize, dims[2] as usize);
            let mut keys = Vec::new();
            for (w, &word) in bits.iter().enumerate() {
                for b in Bits(word) {
                    let n = w * 64 + b;
                    let (i, j, k) = (n / (dj * dk), n / dk % dj, n % dk);
                    keys.push([lo[0] + i as i32, lo[1] + j as i32, lo[2] + k as i32]);
                }
            }
            keys
        }
        _ => {
            let mut keys: Vec<[i32; 3]> = ranges.par_iter().flat_map_iter(keys_in).collect();
            keys.par_sort_unstable();
            keys.dedup();
            keys
        }
    }
}
