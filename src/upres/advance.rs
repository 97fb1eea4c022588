//! The frame's first stage (§3.2): the surface points follow the coarse particles (eq 4), or
//! are sampled from them on a first frame; the band field over the particles near the points;
//! and what the end of the frame keeps of the coarse frame.

use super::stats::FrameStats;
use super::validate::check_count;
use crate::error::{Result, UpresError};
use crate::frame::CoarseFrame;
use crate::math::Vec3;
use crate::obstacles::Obstacles;
use crate::params::Resolved;
use crate::state::State;
use crate::surface::advect::{self, Carried, Correspondence};
use crate::surface::band::{self, CoarseField};
use crate::surface::points::SurfacePoints;
use crate::surface::{coverage, init};
use std::borrow::Cow;
use std::time::Instant;

/// How far (in λc) a surface point may move from its advected position during a frame's
/// maintenance while still seeing the exact coarse field (see `Engine::process`). Points move
/// by fractions of λf per iteration; one that strays further finds no particles and is
/// deleted like any point outside the band.
pub(super) const FIELD_MARGIN_LC: f32 = 2.0;

/// A first frame, or re-seeding after the surface vanished: the surface points sampled from
/// the whole coarse frame replace the state's (fresh ids); returns the band field over the
/// particles near them.
pub(super) fn start_surface(
    state: &mut State,
    frame: &CoarseFrame,
    p: &Resolved,
    obst: &Obstacles,
) -> Result<CoarseField> {
    let whole = CoarseField::new(&frame.positions, p);
    let samples = init::sample_surface(&whole, p, obst);
    let scale = whole.scale();
    drop(whole);
    check_count(samples.len(), p)?;
    state.points = SurfacePoints::default();
    push_samples(&mut state.points, samples, &mut state.next_id);
    // The maintenance sees only the particles near the samples (as in later frames:
    // the samples cover the whole surface, so every value the points see is the same).
    Ok(near_field(&frame.positions, &state.points.x, &[], scale, p).0)
}

/// The surface points advected with the coarse particles from the previous frame to `frame`
/// (`dt` seconds later), the points that lost their particles deleted, and new liquid far
/// from every point seeded; returns the band field over the particles near the points.
pub(super) fn advect_surface(
    state: &mut State,
    frame: &CoarseFrame,
    dt: f32,
    p: &Resolved,
    obst: &Obstacles,
    stats: &mut FrameStats,
) -> Result<CoarseField> {
    let prev = state.prev.as_ref().ok_or_else(|| {
        UpresError::State("surface points without a previous coarse frame".into())
    })?;
    let ta = Instant::now();
    let motion = advect::correspond(prev, frame, dt);
    let t_match = ta.elapsed().as_secs_f64();
    if motion.method == Correspondence::None {
        log::warn!(
            "coarse particles cannot be matched to the previous frame (no ids, no velocities, {} vs {} particles): the surface follows the band constraint only",
            prev.len(),
            frame.len()
        );
    }
    stats.correspondence = Some(motion.method);
    let pts = &mut state.points;
    let ta = Instant::now();
    let keep = advect::advect(&mut pts.x, &motion, p.advection_radius, p.advection_affine);
    pts.retain(&keep);
    let t_advect = ta.elapsed().as_secs_f64();
    // The previous frame is not needed any more (and is replaced on success).
    state.prev = None;
    // Only the particles near the surface shape the band the points can reach this
    // frame: within the band cutoff of a point that moved up to FIELD_MARGIN_LC·λc,
    // plus the 2λc their densities ψ sum over. A deep pool's interior stays out of
    // the field (memory and time), and every value the points see is unchanged.
    // New liquid far from every point (an emitter, liquid entering the domain) joins
    // the field too, and gets sampled like a first frame.
    let tc = Instant::now();
    let fresh = coverage::uncovered(&frame.positions, &pts.x, p.lambda_c, obst);
    log::debug!(
        "coverage check: {} particles of new liquid ({:.3} s)",
        fresh.len(),
        tc.elapsed().as_secs_f64()
    );
    let (mut f, field_index) = near_field(
        &frame.positions,
        &pts.x,
        &fresh,
        band::density_scale(&frame.positions, p),
        p,
    );
    if p.hold_levels {
        f.prepare(&pts.x);
        let keep = band::hold_levels(&mut pts.x, &pts.level, &f);
        let before = pts.len();
        pts.retain(&keep);
        log::debug!(
            "{} points submerged by the coarse liquid deleted",
            before - pts.len()
        );
    }
    let field = f;
    log::debug!(
        "advection seconds: matching {t_match:.3} advection {t_advect:.3} field of {} particles {:.3}",
        field.len(),
        tc.elapsed().as_secs_f64()
    );
    if !field_index.is_empty() {
        let samples = init::sample_around(&field, &field_index, p, obst);
        check_count(pts.len() + samples.len(), p)?;
        stats.seeded = samples.len();
        if !samples.is_empty() {
            log::info!(
                "{} coarse particles of new liquid: {} surface points seeded",
                field_index.len(),
                samples.len()
            );
        }
        push_samples(pts, samples, &mut state.next_id);
    }
    Ok(field)
}

/// The coarse particles the end of a frame needs (see `Engine::process`).
pub(super) enum Tail<'a> {
    /// The whole frame (it has a mask, interpolated at the final points).
    Whole(Cow<'a, CoarseFrame>),
    /// The particles near the surface the next frame's advection can need.
    Near(Carried),
}

impl<'a> Tail<'a> {
    /// What the end of the frame needs of the coarse particles (the next frame's advection
    /// and the mask): without a mask only the particles near the surface `points`, so that
    /// the frame (when it was handed over) is dropped before the maintenance's memory peak.
    pub(super) fn of(frame: Cow<'a, CoarseFrame>, points: &[Vec3], p: &Resolved) -> Tail<'a> {
        if frame.mask.is_some() {
            Tail::Whole(frame)
        } else {
            let kept = Carried::around(
                &frame,
                points,
                2.0 * p.advection_radius,
                FIELD_MARGIN_LC * p.lambda_c,
            );
            drop(frame);
            Tail::Near(kept)
        }
    }
}

/// The band field over the particles near the surface: within the band cutoff of an anchor
/// (a surface point, or a particle of new liquid listed in `fresh`, ascending) that moved up
/// to FIELD_MARGIN_LC·λc, plus the 2λc their densities ψ sum over, calibrated with the whole
/// frame's `scale`. Returns it with the field index of each `fresh` particle.
fn near_field(
    positions: &[Vec3],
    points: &[Vec3],
    fresh: &[u32],
    scale: f32,
    p: &Resolved,
) -> (CoarseField, Vec<u32>) {
    let radius = p.band_cutoff + (FIELD_MARGIN_LC + 2.0) * p.lambda_c;
    let near = if fresh.is_empty() {
        advect::near_mask(positions, points, radius)
    } else {
        let anchors: Vec<Vec3> = points
            .iter()
            .copied()
            .chain(fresh.iter().map(|&k| positions[k as usize]))
            .collect();
        advect::near_mask(positions, &anchors, radius)
    };
    // Index of each kept particle in the field (prefix count of the mask).
    let mut field_index = Vec::new();
    let mut sub: Vec<Vec3> = Vec::new();
    for (k, (x, &keep)) in positions.iter().zip(&near).enumerate() {
        if keep {
            if fresh.binary_search(&(k as u32)).is_ok() {
                field_index.push(sub.len() as u32);
            }
            sub.push(*x);
        }
    }
    drop(near);
    (CoarseField::with_scale(&sub, p, scale), field_index)
}

/// Adds initialization samples as new points (fresh ids, no wave state, mask 1).
fn push_samples(pts: &mut SurfacePoints, samples: Vec<(Vec3, Vec3)>, next_id: &mut u64) {
    pts.reserve_exact(samples.len());
    for (x, n) in samples {
        pts.push(x, n, (0.0, 0.0, 0.0), 1.0, *next_id, f32::NAN);
        *next_id += 1;
    }
}
