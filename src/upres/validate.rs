//! The checks of a frame's input and of the surface's size.

use crate::error::{Result, UpresError};
use crate::frame::CoarseFrame;
use crate::params::Resolved;
use rayon::prelude::*;

/// Largest coordinate magnitude accepted, in units of λf: there an f32 position resolves
/// 0.12 λf, the coarsest step the regularization's fractions of λf survive.
const MAX_EXTENT_IN_LAMBDA_F: f32 = 1.0e6;

/// Refuses surfaces beyond `max_surface_points` with an explanation.
pub(super) fn check_count(n: usize, p: &Resolved) -> Result<()> {
    if n > p.max_surface_points {
        return Err(UpresError::InvalidInput(format!(
            "the surface would have {n} points, more than max_surface_points = {} (λf = {} is \
             very small for this scene: raise lambda_f / lower upres_factor, or raise \
             max_surface_points if the memory is there, about 300–400 bytes per point)",
            p.max_surface_points, p.lambda_f
        )));
    }
    Ok(())
}

/// Checks a coarse frame: non-empty, finite, consistent lengths, unique ids.
pub(crate) fn validate_frame(frame: &CoarseFrame, p: &Resolved) -> Result<()> {
    let n = frame.len();
    if n == 0 {
        return Err(UpresError::InvalidInput(
            "the frame has no particles".into(),
        ));
    }
    let limit = MAX_EXTENT_IN_LAMBDA_F * p.lambda_f;
    // The first bad particle (if any) is reported, found in parallel.
    let bad = frame
        .positions
        .par_iter()
        .position_first(|x| !x.iter().all(|v| v.is_finite() && v.abs() <= limit));
    if let Some(k) = bad {
        let x = &frame.positions[k];
        if !x.iter().all(|v| v.is_finite()) {
            return Err(UpresError::InvalidInput(format!(
                "particle {k} has a non-finite position ({}, {}, {})",
                x.x, x.y, x.z
            )));
        }
        if x.iter().any(|v| v.abs() > limit) {
            return Err(UpresError::InvalidInput(format!(
                "particle {k} lies too far from the origin ({}, {}, {}) for λf = {}: positions \
                 beyond 10^6 λf cannot resolve λf in single precision; move the scene nearer \
                 the origin",
                x.x, x.y, x.z, p.lambda_f
            )));
        }
    }
    if let Some(v) = &frame.velocities {
        if v.len() != n {
            return Err(UpresError::InvalidInput(format!(
                "{} velocities for {n} particles",
                v.len()
            )));
        }
        if let Some(k) = v
            .par_iter()
            .position_first(|v| !v.iter().all(|c| c.is_finite()))
        {
            return Err(UpresError::InvalidInput(format!(
                "particle {k} has a non-finite velocity"
            )));
        }
    }
    if let Some(ids) = &frame.ids {
        if ids.len() != n {
            return Err(UpresError::InvalidInput(format!(
                "{} ids for {n} particles",
                ids.len()
            )));
        }
        // Caches usually list their ids in increasing order: then there is nothing to sort.
        let increasing = ids.par_windows(2).all(|w| w[0] < w[1]);
        let mut sorted = if increasing { Vec::new() } else { ids.clone() };
        sorted.par_sort_unstable();
        if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
            let dup = w[0];
            let mut at = ids
                .iter()
                .enumerate()
                .filter(|(_, &v)| v == dup)
                .map(|(k, _)| k);
            let (a, b) = (at.next().unwrap_or(0), at.next().unwrap_or(0));
            return Err(UpresError::InvalidInput(format!(
                "duplicate particle id {dup} (particles {a} and {b})"
            )));
        }
    }
    if let Some(m) = &frame.mask {
        if m.len() != n {
            return Err(UpresError::InvalidInput(format!(
                "{} mask values for {n} particles",
                m.len()
            )));
        }
        if let Some(k) = m.iter().position(|v| !v.is_finite()) {
            return Err(UpresError::InvalidInput(format!(
                "particle {k} has a non-finite mask value"
            )));
        }
    }
    Ok(())
}
