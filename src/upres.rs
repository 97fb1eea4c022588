//! The per-frame pipeline and the state it keeps between frames.
//!
//! coarse particles in → surface points advected, constrained, regularized → waves seeded and
//! evolved → displaced points out. Everything that persists between frames lives in
//! [`State`] (its module also serializes it to a versioned binary file).

use crate::error::{Result, UpresError};
use crate::frame::{CoarseFrame, SurfaceFrame};
use crate::obstacles::{Obstacles, Sdf};
use crate::params::{Params, Resolved};
use crate::state::State;
use crate::surface::advect::{self, Carried, Correspondence, PrevFrame};
use crate::surface::band::{self, project_all, BandCache, CoarseField, Reuse, LIN_MOVE};
use crate::surface::normals::normals_and_cloud;
use crate::surface::regularize::regularize;
use crate::surface::resample::{births, thin, thin_listed};
use crate::surface::verlet::Verlet;
use crate::surface::{
    coverage, flags_at, gather_at, init, representatives, retain_flagged, Cloud, SurfacePoints,
};
use crate::waves::curvature::{curvature, smooth_abs};
use crate::waves::evolve;
use crate::waves::laplacian::Laplacian;
use crate::Vec3;
use rayon::prelude::*;
use std::borrow::Cow;
use std::sync::Arc;
use std::time::Instant;

/// Per-stage wall-clock seconds of the last frame (Table 1 layout) and counts.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameStats {
    /// Seconds advecting the surface with the coarse motion (eq 4).
    pub advection: f64,
    /// Seconds of the maintenance iterations (band, normals, regularization, resampling).
    pub regularization: f64,
    /// Seconds computing curvatures and seeding.
    pub curvature: f64,
    /// Seconds building the Laplacian.
    pub laplacian: f64,
    /// Seconds evolving the waves.
    pub waves: f64,
    /// Seconds of the whole frame.
    pub total: f64,
    /// Maintenance iterations run.
    pub iterations: u32,
    /// Wave substeps taken.
    pub substeps: u32,
    /// Surface points at the end of the frame.
    pub surface_points: usize,
    /// Coarse particles of the frame.
    pub coarse_particles: usize,
    /// Stored Laplacian coefficients.
    pub laplacian_nnz: usize,
    /// How the coarse particles were matched with the previous frame (`None` on the first frame).
    pub correspondence: Option<Correspondence>,
    /// True when the surface was initialized from the coarse particles this frame.
    pub initialized: bool,
    /// Surface points seeded on new liquid this frame (`surface::coverage`).
    pub seeded: usize,
    /// Surface points born during the frame (seeding and insertion).
    pub births: usize,
    /// Surface points deleted during the frame.
    pub deletions: usize,
}

/// The up-res engine: parameters, obstacles and the state between frames.
pub struct Engine {
    params: Params,
    res: Resolved,
    static_obstacles: Vec<Arc<dyn Sdf>>,
    frame_obstacles: Vec<Arc<dyn Sdf>>,
    state: State,
    stats: FrameStats,
}

/// How far (in λc) a surface point may move from its advected position during a frame's
/// maintenance while still seeing the exact coarse field (see `Engine::process`). Points move
/// by fractions of λf per iteration; one that strays further finds no particles and is
/// deleted like any point outside the band.
const FIELD_MARGIN_LC: f32 = 2.0;

/// Largest coordinate magnitude accepted, in units of λf: there an f32 position resolves
/// 0.12 λf, the coarsest step the regularization's fractions of λf survive.
const MAX_EXTENT_IN_LAMBDA_F: f32 = 1.0e6;

/// Skin of the maintenance loop's candidate lists, in λf: they stay exact while no point moved
/// more than half of it from where they were built.
const VERLET_SKIN: f32 = 0.5;

/// A point that moved less than this many λf since its last band sample (in the same frame)
/// and was well inside the band is not evaluated again (see [`project_all`]).
const BAND_REUSE_MOVE: f32 = 0.25;

impl Engine {
    /// A fresh engine (validates the parameters).
    pub fn new(params: Params) -> Result<Engine> {
        let res = params.resolve()?;
        let static_obstacles = Obstacles::from_specs(&params.obstacles).sdfs;
        Ok(Engine {
            params,
            res,
            static_obstacles,
            frame_obstacles: Vec::new(),
            state: State::default(),
            stats: FrameStats::default(),
        })
    }

    /// An engine continuing from a saved state.
    pub fn with_state(params: Params, state: State) -> Result<Engine> {
        let mut e = Engine::new(params)?;
        e.state = state;
        Ok(e)
    }

    /// The parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The resolved (absolute) parameters.
    pub fn resolved(&self) -> &Resolved {
        &self.res
    }

    /// The state between frames.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// Statistics of the last frame.
    pub fn stats(&self) -> &FrameStats {
        &self.stats
    }

    /// Replaces the colliders used for the next frames (in addition to the parameter file's
    /// static obstacles): e.g. a per-frame VDB collider.
    pub fn set_colliders(&mut self, colliders: Vec<Arc<dyn Sdf>>) {
        self.frame_obstacles = colliders;
    }

    /// Processes one coarse frame with the parameters' frame time.
    pub fn step(&mut self, frame: &CoarseFrame) -> Result<SurfaceFrame> {
        let dt = self.res.frame_time;
        self.step_dt(frame, dt)
    }

    /// Processes one coarse frame that lies `dt` seconds after the previous one.
    pub fn step_dt(&mut self, frame: &CoarseFrame, dt: f32) -> Result<SurfaceFrame> {
        self.in_pool(Cow::Borrowed(frame), dt)
    }

    /// [`Engine::step_dt`] taking the frame by value (it is dropped as soon as it is not
    /// needed any more).
    pub fn step_owned(&mut self, frame: CoarseFrame, dt: f32) -> Result<SurfaceFrame> {
        self.in_pool(Cow::Owned(frame), dt)
    }

    /// Runs the frame on a thread of the current rayon pool (the global one unless the
    /// caller installed another): its parallel loops are then joined by the thread that
    /// starts them instead of being handed over from outside while the caller sleeps (a
    /// wake-up per loop, thousands per frame), and its serial stretches run there too.
    fn in_pool(&mut self, frame: Cow<'_, CoarseFrame>, dt: f32) -> Result<SurfaceFrame> {
        rayon::scope(|_| self.process(frame, dt))
    }

    fn process(&mut self, frame: Cow<'_, CoarseFrame>, dt: f32) -> Result<SurfaceFrame> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(UpresError::InvalidInput(format!(
                "frame time must be a positive number of seconds, got {dt}"
            )));
        }
        validate_frame(&frame, &self.res)?;
        let t_start = Instant::now();
        let obst = Obstacles {
            sdfs: self
                .static_obstacles
                .iter()
                .chain(self.frame_obstacles.iter())
                .cloned()
                .collect(),
        };
        let p = self.res.clone();
        let mut stats = FrameStats {
            coarse_particles: frame.len(),
            ..Default::default()
        };

        let t0 = Instant::now();
        let first_new_id = self.state.next_id;
        let pts = &mut self.state.points;
        let start_count = pts.len();
        let iterations;
        let reinit = pts.is_empty();
        let field;
        if reinit {
            let whole = CoarseField::new(&frame.positions, &p);
            let samples = init::sample_surface(&whole, &p, &obst);
            drop(whole);
            check_count(samples.len(), &p)?;
            *pts = SurfacePoints::default();
            push_samples(pts, samples, &mut self.state.next_id);
            // The maintenance sees only the particles near the samples (as in later frames:
            // the samples cover the whole surface, so every value the points see is the same).
            field = near_field(&frame.positions, &pts.x, &[], &p).0;
            // A first frame, or re-seeding after the surface vanished: converge fully.
            iterations = p.iterations_first;
            stats.initialized = true;
        } else {
            let prev = self.state.prev.as_ref().ok_or_else(|| {
                UpresError::State("surface points without a previous coarse frame".into())
            })?;
            let ta = Instant::now();
            let motion = advect::correspond(prev, &frame, dt);
            let t_match = ta.elapsed().as_secs_f64();
            if motion.method == Correspondence::None {
                log::warn!(
                    "coarse particles cannot be matched to the previous frame (no ids, no velocities, {} vs {} particles): the surface follows the band constraint only",
                    prev.len(),
                    frame.len()
                );
            }
            stats.correspondence = Some(motion.method);
            let ta = Instant::now();
            let keep = advect::advect(&mut pts.x, &motion, p.advection_radius, p.advection_affine);
            pts.retain(&keep);
            let t_advect = ta.elapsed().as_secs_f64();
            iterations = p.iterations;
            // The previous frame is not needed any more (and is replaced on success).
            self.state.prev = None;
            // Only the particles near the surface shape the band the points can reach this
            // frame: within the band cutoff of a point that moved up to FIELD_MARGIN_LC·λc,
            // plus the 2λc their densities ψ sum over. A deep pool's interior stays out of
            // the field (memory and time), and every value the points see is unchanged.
            // New liquid far from every point (an emitter, liquid entering the domain) joins
            // the field too, and gets sampled like a first frame.
            let tc = Instant::now();
            let fresh = coverage::uncovered(&frame.positions, &pts.x, p.lambda_c, &obst);
            log::debug!(
                "coverage check: {} particles of new liquid ({:.3} s)",
                fresh.len(),
                tc.elapsed().as_secs_f64()
            );
            let (mut f, field_index) = near_field(&frame.positions, &pts.x, &fresh, &p);
            if p.hold_levels {
                f.prepare(&pts.x);
                band::hold_levels(&mut pts.x, &pts.level, &f);
            }
            field = f;
            log::debug!(
                "advection seconds: matching {t_match:.3} advection {t_advect:.3} field of {} particles {:.3}",
                field.len(),
                tc.elapsed().as_secs_f64()
            );
            if !field_index.is_empty() {
                let samples = init::sample_around(&field, &field_index, &p, &obst);
                check_count(pts.len() + samples.len(), &p)?;
                stats.seeded = samples.len();
                if !samples.is_empty() {
                    log::info!(
                        "{} coarse particles of new liquid: {} surface points seeded",
                        field_index.len(),
                        samples.len()
                    );
                }
                push_samples(pts, samples, &mut self.state.next_id);
            }
        }
        let mut field = field;
        // What the end of the frame needs of the coarse particles (the next frame's advection
        // and the mask): without a mask only the particles near the surface, so that the
        // frame (when it was handed over) is dropped before the maintenance's memory peak.
        let tail = if frame.mask.is_some() {
            Tail::Whole(frame)
        } else {
            let kept = Carried::around(
                &frame,
                &pts.x,
                2.0 * p.advection_radius,
                FIELD_MARGIN_LC * p.lambda_c,
            );
            drop(frame);
            Tail::Near(kept)
        };
        stats.advection = t0.elapsed().as_secs_f64();

        let t1 = Instant::now();
        // Neighbours in space become neighbours in memory (cache locality of every pass).
        pts.sort_spatially(p.lambda_c);
        let tp = Instant::now();
        field.prepare(&pts.x);
        log::debug!(
            "band densities prepared ({:.3} s)",
            tp.elapsed().as_secs_f64()
        );
        let next_id = &mut self.state.next_id;
        let (reps, normal_cloud) = maintain(pts, &field, &obst, &p, iterations, next_id);
        // New points keep the level they reached in their first frame.
        set_missing_levels(pts, &field);
        // The band is not needed after maintenance (the wave passes' memory peak).
        drop(field);
        if let Err(e) = check_count(pts.len(), &p) {
            // Leave a consistent engine behind: the next frame starts a new surface.
            *pts = SurfacePoints::default();
            return Err(e);
        }
        stats.iterations = iterations;
        stats.regularization = t1.elapsed().as_secs_f64();

        let t2 = Instant::now();
        // The final normals' cloud is the curvature's when the radii agree (the default).
        let curv_cloud = match normal_cloud {
            Some(c) if p.curvature_radius == p.normal_radius => c,
            _ => Cloud::build(&pts.x, &pts.n, reps.as_deref(), &obst, p.curvature_radius),
        };
        pts.c = curvature(&pts.x, &pts.n, &curv_cloud);
        let seeding_curv = if p.curvature_smoothing {
            smooth_abs(&pts.x, &pts.n, &pts.c, &curv_cloud)
        } else {
            pts.c.iter().map(|c| c.abs()).collect()
        };
        drop(curv_cloud);
        let mask = match &tail {
            Tail::Whole(f) => f.mask.as_deref().map(|m| (&f.positions[..], m)),
            Tail::Near(_) => None,
        };
        pts.mask = match mask {
            Some((from, m)) => advect::interpolate(&pts.x, from, m, p.advection_radius),
            None => vec![1.0; pts.len()],
        };
        stats.curvature = t2.elapsed().as_secs_f64();

        let t3 = Instant::now();
        let lap_cloud = Cloud::build_listed(&pts.x, &pts.n, None, &obst, p.laplacian_radius);
        let lap = Laplacian::build(&pts.x, &pts.n, &lap_cloud, p.laplacian_correction);
        drop(lap_cloud);
        stats.laplacian = t3.elapsed().as_secs_f64();
        stats.laplacian_nnz = lap.nnz();

        let t4 = Instant::now();
        stats.substeps = evolve(pts, &lap, &seeding_curv, &p, self.state.time, dt);
        stats.waves = t4.elapsed().as_secs_f64();

        // The next frame's advection needs the particles within twice the advection radius
        // of the points (their weights and densities); keep only those.
        stats.surface_points = pts.len();
        stats.births = pts.id.iter().filter(|&&id| id >= first_new_id).count();
        stats.deletions = (start_count + stats.births).saturating_sub(pts.len());
        let x = &self.state.points.x;
        let prev_radius = 2.0 * p.advection_radius;
        self.state.prev = Some(match &tail {
            Tail::Whole(f) => PrevFrame::near(f, x, prev_radius),
            Tail::Near(kept) => {
                let strays = kept.uncovered(x);
                if strays > 0 {
                    log::warn!(
                        "{strays} surface points moved more than {FIELD_MARGIN_LC} λc during the \
                         frame's maintenance: the next frame advects them with the coarse \
                         particles kept near the surface only"
                    );
                }
                kept.prev_near(x, prev_radius)
            }
        });
        self.state.time += dt as f64;
        self.state.frames_done += 1;
        stats.total = t_start.elapsed().as_secs_f64();
        self.stats = stats;
        Ok(output(&self.state.points))
    }

    /// Quality measures of the current surface against `frame`, the coarse frame of the last
    /// `step` (see [`crate::qa`]).
    pub fn qa(&self, frame: &CoarseFrame) -> crate::qa::FrameQa {
        crate::qa::measure(
            &self.state.points,
            frame,
            &self.res,
            self.stats.births,
            self.stats.deletions,
        )
    }

    /// The current surface as an output frame (what the last `step` returned).
    pub fn surface(&self) -> SurfaceFrame {
        output(&self.state.points)
    }
}

/// The coarse particles the end of a frame needs (see `Engine::process`).
enum Tail<'a> {
    /// The whole frame (it has a mask, interpolated at the final points).
    Whole(Cow<'a, CoarseFrame>),
    /// The particles near the surface the next frame's advection can need.
    Near(Carried),
}

/// The band field over the particles near the surface: within the band cutoff of an anchor
/// (a surface point, or a particle of new liquid listed in `fresh`, ascending) that moved up
/// to FIELD_MARGIN_LC·λc, plus the 2λc their densities ψ sum over. Returns it with the field
/// index of each `fresh` particle.
fn near_field(
    positions: &[Vec3],
    points: &[Vec3],
    fresh: &[u32],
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
    (CoarseField::new(&sub, p), field_index)
}

/// Sets the band level of the points that have none (born this frame) to their φ, clamped
/// into the band (1 out of its reach, where the band keeps no point anyway).
fn set_missing_levels(pts: &mut SurfacePoints, field: &CoarseField) {
    let SurfacePoints { x, level, .. } = pts;
    level
        .par_iter_mut()
        .zip(x.par_iter())
        .with_max_len(crate::par::GRAIN)
        .for_each(|(l, y)| {
            if !l.is_finite() {
                let phi = field.eval(y).phi;
                *l = if phi.is_finite() {
                    phi.clamp(0.0, 1.0)
                } else {
                    1.0
                };
            }
        });
}

/// Adds initialization samples as new points (fresh ids, no wave state, mask 1).
fn push_samples(pts: &mut SurfacePoints, samples: Vec<(Vec3, Vec3)>, next_id: &mut u64) {
    pts.reserve_exact(samples.len());
    for (x, n) in samples {
        pts.push(x, n, (0.0, 0.0, 0.0), 1.0, *next_id, f32::NAN);
        *next_id += 1;
    }
}

fn output(pts: &SurfacePoints) -> SurfaceFrame {
    SurfaceFrame {
        positions: pts
            .x
            .iter()
            .zip(&pts.n)
            .zip(&pts.d)
            .map(|((x, n), d)| x + n * *d)
            .collect(),
        rest: pts.x.clone(),
        normals: pts.n.clone(),
        wave: pts.d.clone(),
        curvature: pts.c.clone(),
        amp: pts.a.iter().zip(&pts.mask).map(|(a, m)| a * m).collect(),
        ids: pts.id.clone(),
    }
}

/// Refuses surfaces beyond `max_surface_points` with an explanation.
fn check_count(n: usize, p: &Resolved) -> Result<()> {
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
pub fn validate_frame(frame: &CoarseFrame, p: &Resolved) -> Result<()> {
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

/// Per-point scratch of the maintenance loop, kept aligned with the surface points.
struct Aux {
    /// The points' last band samples (their outward directions are Algorithm 1's initial
    /// normals).
    band: BandCache,
    /// Membership of the representative subset.
    rep: Vec<bool>,
    /// The representatives in the order of their ranks in the λc candidate lists (ascending
    /// when chosen, points joining later after them); empty when `all_reps`.
    list: Vec<u32>,
    /// Every point is a representative (the spacing is not above λf): points born during
    /// the frame are too.
    all_reps: bool,
}

impl Aux {
    fn retain(&mut self, pts: &mut SurfacePoints, keep: &[bool]) -> usize {
        let gone = keep.iter().filter(|&&k| !k).count();
        if gone == 0 {
            return 0;
        }
        let (band, rep, list) = (&mut self.band, &mut self.rep, &mut self.list);
        rayon::join(
            || pts.retain(keep),
            || {
                rayon::join(
                    || band.retain(keep),
                    || {
                        // The list in the new numbering (before the flags lose the old one).
                        if !list.is_empty() {
                            let mut new_index = vec![u32::MAX; keep.len()];
                            let mut next = 0u32;
                            for (m, &k) in new_index.iter_mut().zip(keep) {
                                if k {
                                    *m = next;
                                    next += 1;
                                }
                            }
                            list.retain_mut(|i| {
                                *i = new_index[*i as usize];
                                *i != u32::MAX
                            });
                        }
                        retain_flagged(rep, keep)
                    },
                )
            },
        );
        gone
    }

    fn reps(&self) -> Option<Vec<u32>> {
        (!self.all_reps).then(|| self.list.clone())
    }
}

/// The maintenance loop (§3.3–3.4), `iterations` times. Returns the final representatives and
/// the λc cloud of the final normals (over them, with its neighbour lists).
///
/// The representative subset for the λc neighbourhoods is chosen at the start of the frame;
/// when more than 2% of the points were born or deleted since, the points it no longer covers
/// join it ([`repair_reps`]): the points move by a fraction of λf per iteration, so the subset
/// stays a good Poisson-disk sample, and choosing it anew (and building its candidate lists
/// again) costs two full passes.
fn maintain(
    pts: &mut SurfacePoints,
    field: &CoarseField,
    obst: &Obstacles,
    p: &Resolved,
    iterations: u32,
    next_id: &mut u64,
) -> (Option<Vec<u32>>, Option<Cloud<'static>>) {
    let (low, high) = (p.band_delete_low, p.band_delete_high);
    let mut tm = [0.0f64; 7];
    let mut lap = Instant::now();
    let mut tick = |slot: usize, tm: &mut [f64; 7]| {
        tm[slot] += lap.elapsed().as_secs_f64();
        lap = Instant::now();
    };
    let mut aux = Aux {
        band: BandCache::default(),
        rep: vec![true; pts.len()],
        list: Vec::new(),
        all_reps: true,
    };
    let alive = constrain(pts, &mut aux, field, obst, p, false);
    aux.retain(pts, &alive);
    let mut churn = usize::MAX;
    let choose_reps = |pts: &SurfacePoints, aux: &mut Aux| {
        let chosen = representatives(&pts.x, &pts.id, p.representative_spacing, p.lambda_f);
        aux.all_reps = chosen.is_none();
        aux.list = chosen.unwrap_or_default();
        aux.rep = if aux.all_reps {
            vec![true; pts.len()]
        } else {
            flags_at(&aux.list, pts.len())
        };
    };
    // The frame's candidate lists: over every point at the λf radii, over the
    // representatives at λc (built again when many points moved more than half the skin;
    // representatives joining in a repair are edited in).
    let skin = VERLET_SKIN * p.lambda_f;
    let reach_f = p
        .tangent_radius
        .max(p.insert_distance)
        .max(p.delete_distance);
    let mut vf = Verlet::new(&pts.x, None, reach_f, skin);
    let mut vc: Option<Verlet> = None;
    // λc list builds and seconds of the sets dropped so far, seconds choosing representatives;
    // repairs of the subset and the points they added.
    let mut vc_builds = (0, 0.0, 0.0);
    let mut repairs = (0u32, 0usize);
    // Chosen at the start of the frame, repaired when stale (see `reps_stale`).
    let mut update_reps = |pts: &SurfacePoints,
                           aux: &mut Aux,
                           vf: &mut Verlet,
                           vc: &mut Option<Verlet>,
                           churn: &mut usize| {
        if !reps_stale(*churn, pts.len()) {
            return;
        }
        *churn = 0;
        let t = Instant::now();
        match vc {
            Some(v) if !aux.all_reps => {
                repairs.0 += 1;
                repairs.1 += repair_reps(pts, aux, vf, v, p.representative_spacing);
            }
            _ => {
                choose_reps(pts, aux);
                if let Some(v) = vc.take() {
                    vc_builds.0 += v.builds;
                    vc_builds.1 += v.build_secs;
                }
            }
        }
        vc_builds.2 += t.elapsed().as_secs_f64();
    };
    tick(0, &mut tm);
    for _ in 0..iterations {
        if pts.is_empty() {
            break;
        }
        update_reps(pts, &mut aux, &mut vf, &mut vc, &mut churn);
        let reps = aux.reps();
        let normal_cloud = normals_pass(
            pts,
            &aux.band.grad,
            reps.as_deref(),
            &mut vf,
            &mut vc,
            obst,
            p,
        );
        tick(1, &mut tm);
        let tangent_cloud =
            Cloud::build_verlet(&pts.x, &pts.n, None, obst, p.tangent_radius, &vf, &vf, true);
        tick(2, &mut tm);
        let (x, mut pushes) = regularize(&pts.x, &pts.n, &normal_cloud, &tangent_cloud, p);
        pts.x = x;
        drop((normal_cloud, tangent_cloud));
        tick(3, &mut tm);
        let alive = constrain(pts, &mut aux, field, obst, p, true);
        tick(0, &mut tm);

        // Deletion where too dense (among the points the band kept), insertion where too
        // sparse.
        vf.refresh(&pts.x, None);
        let keep = thin_listed(&pts.x, &pts.id, p.delete_distance, &alive, &vf);
        let gone = aux.retain(pts, &keep);
        if gone > 0 {
            retain_flagged(&mut pushes, &keep);
            vf.retain(&keep);
            if let Some(v) = &mut vc {
                v.retain(&keep);
            }
        }
        churn = churn.saturating_add(gone);
        tick(5, &mut tm);
        let cloud = Cloud::build_verlet(
            &pts.x,
            &pts.n,
            None,
            obst,
            p.insert_distance,
            &vf,
            &vf,
            false,
        );
        let born = births(
            pts,
            &cloud,
            p.insert_distance,
            p.laplacian_radius,
            obst,
            Some(&vf),
            // Insertion probes along the tangent repulsion the regularization weighed (the
            // same neighbourhood when the radii agree, as by default; the points moved by a
            // fraction of it since).
            (p.tangent_radius == p.insert_distance).then_some(&pushes[..]),
        );
        drop((cloud, pushes));
        let before = pts.len();
        pts.reserve_exact(born.len());
        aux.band.reserve_exact(born.len());
        aux.rep.reserve_exact(born.len());
        for b in born {
            if pts.len() > p.max_surface_points {
                break;
            }
            let s = field.eval(&b.x);
            if !s.phi.is_finite() || s.grad == Vec3::zeros() {
                continue;
            }
            // A point born beside its parent starts at the parent's depth in the band (the
            // probe's step along the parent's tangent plane leaves it wherever the plane
            // crosses the band); else eq 9's projection into the band.
            let x = if p.hold_levels {
                field.to_level(&b.x, aux.band.phi[b.parent as usize])
            } else {
                field.project(&b.x, &s)
            };
            let s2 = field.eval(&x);
            if !(s2.phi >= low && s2.phi <= high) || obst.min_distance(&x) <= 0.0 {
                continue;
            }
            let id = *next_id;
            *next_id += 1;
            pts.push(x, b.n, (b.d, b.v, b.a), b.mask, id, b.level);
            let mut sample = s2;
            if s2.grad == Vec3::zeros() {
                sample.grad = s.grad;
            }
            aux.band.push(x, &sample);
            aux.rep.push(aux.all_reps);
            churn = churn.saturating_add(1);
        }
        vf.add(&pts.x, before);
        if let Some(v) = &mut vc {
            v.add(&pts.x, before);
        }
        tick(4, &mut tm);
    }
    // Final normals for the output and the wave passes.
    update_reps(pts, &mut aux, &mut vf, &mut vc, &mut churn);
    let reps = aux.reps();
    let mut cloud = None;
    let vf_stats = (vf.builds, vf.build_secs);
    if !pts.is_empty() {
        let c = normals_pass(
            pts,
            &aux.band.grad,
            reps.as_deref(),
            &mut vf,
            &mut vc,
            obst,
            p,
        );
        // The λf lists are done with: gone before the cloud's own lists are made (the
        // frame's memory peak).
        drop(vf);
        cloud = Some(c.into_owned(&pts.x));
    }
    tick(1, &mut tm);
    log::debug!(
        "maintenance seconds: band {:.3} normals {:.3} clouds {:.3} regularize {:.3} thin {:.3} births {:.3}; candidate lists built {} (λf) and {} (λc) times ({:.3} s); representatives chosen and repaired ({} repairs adding {} points) in {:.3} s",
        tm[0],
        tm[1],
        tm[2],
        tm[3],
        tm[5],
        tm[4],
        vf_stats.0,
        vc_builds.0 + vc.as_ref().map_or(0, |v| v.builds),
        vf_stats.1 + vc_builds.1 + vc.as_ref().map_or(0.0, |v| v.build_secs),
        repairs.0,
        repairs.1,
        vc_builds.2,
    );
    (reps, cloud)
}

/// The normals of every point (Algorithm 1) through the frame's candidate lists, refreshed
/// first (the representatives' lists built when missing); returns the λc cloud.
fn normals_pass<'v>(
    pts: &mut SurfacePoints,
    g: &[Vec3],
    reps: Option<&[u32]>,
    vf: &mut Verlet,
    vc: &'v mut Option<Verlet>,
    obst: &Obstacles,
    p: &Resolved,
) -> Cloud<'v> {
    vf.refresh(&pts.x, None);
    let vc = vc.get_or_insert_with(|| {
        Verlet::new(&pts.x, reps, p.normal_radius, VERLET_SKIN * p.lambda_f)
    });
    vc.refresh(&pts.x, Some(vf));
    debug_assert_eq!(
        vc.member_points(),
        reps,
        "the λc lists' members are the subset"
    );
    let vc: &'v Verlet = vc;
    let (n, cloud) = normals_and_cloud(&pts.x, g, reps, obst, p.normal_radius, Some((vc, vf)));
    pts.n = n;
    cloud
}

/// Whether the representative subset must be chosen (never chosen: `usize::MAX`) or
/// repaired (more than 2% of the points born or deleted since).
fn reps_stale(churn: usize, points: usize) -> bool {
    churn == usize::MAX || churn.saturating_mul(50) > points
}

/// Adds to the representatives the points none of them covers any more (no representative
/// within the spacing: points born since the choice, or whose representatives were deleted),
/// thinned among themselves in id order as a choice is, so that the subset is again a
/// Poisson-disk sample covering every point (its members that drifted closer than the
/// spacing stay); the λc candidate lists `vc` gain the new members. Returns how many joined.
fn repair_reps(
    pts: &SurfacePoints,
    aux: &mut Aux,
    vf: &mut Verlet,
    vc: &mut Verlet,
    spacing: f32,
) -> usize {
    let x = &pts.x;
    vf.refresh(x, None);
    vc.refresh(x, Some(vf));
    let uncovered: Vec<u32> = (0..x.len() as u32)
        .into_par_iter()
        .with_max_len(crate::par::GRAIN)
        .filter(|&i| !aux.rep[i as usize] && !vc.covered(x, i as usize, spacing))
        .collect();
    if uncovered.is_empty() {
        return 0;
    }
    let keep = thin(
        &gather_at(x, &uncovered),
        &gather_at(&pts.id, &uncovered),
        spacing,
    );
    let new: Vec<u32> = uncovered
        .iter()
        .zip(&keep)
        .filter(|&(_, &k)| k)
        .map(|(&i, _)| i)
        .collect();
    vc.add_members(x, &new, vf);
    for &i in &new {
        aux.rep[i as usize] = true;
    }
    aux.list.extend_from_slice(&new);
    new.len()
}

/// Band projection of all points (in place), refreshing the band samples; returns the
/// flags of the points that stay (those left outside the band or inside an obstacle go).
/// `reuse`: the samples were taken in this frame's field (points that certainly stayed in
/// the band since are not evaluated again, see [`project_all`]).
fn constrain(
    pts: &mut SurfacePoints,
    aux: &mut Aux,
    field: &CoarseField,
    obst: &Obstacles,
    p: &Resolved,
    reuse: bool,
) -> Vec<bool> {
    let mut keep = project_all(
        &mut pts.x,
        field,
        p.band_delete_low,
        p.band_delete_high,
        &mut aux.band,
        reuse.then_some(Reuse {
            max_move: BAND_REUSE_MOVE * p.lambda_f,
            lin_move: LIN_MOVE * p.lambda_f,
        }),
    );
    if !obst.is_empty() {
        let s = obst.min_distances(&pts.x);
        keep.par_iter_mut().zip(&s).for_each(|(k, &s)| {
            if s <= 0.0 {
                *k = false;
            }
        });
    }
    keep
}
