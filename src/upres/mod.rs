//! The per-frame pipeline and the state it keeps between frames.
//!
//! coarse particles in → surface points advected, constrained, regularized → waves seeded and
//! evolved → displaced points out. Everything that persists between frames lives in
//! [`State`] (its module also serializes it to a versioned binary file).

mod advance;
mod maintain;
mod stats;
mod validate;

use crate::error::{Result, UpresError};
use crate::frame::{CoarseFrame, SurfaceFrame};
use crate::obstacles::{Obstacles, Sdf};
use crate::params::{Params, Resolved};
use crate::state::State;
use crate::surface::advect::{self, PrevFrame};
use crate::surface::cloud::Cloud;
use crate::surface::components::small_pieces;
use crate::surface::points::SurfacePoints;
use crate::waves::curvature::{curvature, smooth_abs};
use crate::waves::evolve;
use crate::waves::laplacian::Laplacian;
use advance::{advect_surface, start_surface, Tail, FIELD_MARGIN_LC};
use maintain::maintain_frame;
use rayon::prelude::*;
pub use stats::FrameStats;
use std::borrow::Cow;
use std::sync::Arc;
use std::time::Instant;
use validate::validate_frame;

/// The up-res engine: parameters, obstacles and the state between frames.
pub struct Engine {
    params: Params,
    res: Resolved,
    static_obstacles: Vec<Arc<dyn Sdf>>,
    frame_obstacles: Vec<Arc<dyn Sdf>>,
    state: State,
    stats: FrameStats,
}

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

    /// One frame, stage by stage (each stage's seconds in the frame's stats).
    fn process(&mut self, frame: Cow<'_, CoarseFrame>, dt: f32) -> Result<SurfaceFrame> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(UpresError::InvalidInput(format!(
                "frame time must be a positive number of seconds, got {dt}"
            )));
        }
        validate_frame(&frame, &self.res)?;
        let t_start = Instant::now();
        let obst = self.obstacles();
        let p = self.res.clone();
        let state = &mut self.state;
        let mut stats = FrameStats {
            coarse_particles: frame.len(),
            ..Default::default()
        };
        let first_new_id = state.next_id;
        let start_count = state.points.len();

        let t0 = Instant::now();
        let (field, iterations) = if state.points.is_empty() {
            let field = start_surface(state, &frame, &p, &obst)?;
            // A first frame, or re-seeding after the surface vanished: converge fully.
            stats.initialized = true;
            (field, p.iterations_first)
        } else {
            let field = advect_surface(state, &frame, dt, &p, &obst, &mut stats)?;
            (field, p.iterations)
        };
        let tail = Tail::of(frame, &state.points.x, &p);
        stats.advection = t0.elapsed().as_secs_f64();

        let t1 = Instant::now();
        let (reps, normal_cloud) = maintain_frame(state, field, &obst, &p, iterations)?;
        stats.iterations = iterations;
        stats.regularization = t1.elapsed().as_secs_f64();

        let t2 = Instant::now();
        let pts = &mut state.points;
        let mut seeding_curv = curvatures(pts, reps.as_deref(), normal_cloud, &obst, &p);
        set_mask(pts, &tail, &p);
        stats.curvature = t2.elapsed().as_secs_f64();

        let t3 = Instant::now();
        let lap_cloud = Cloud::build_listed(&pts.x, &pts.n, None, &obst, p.laplacian_radius);
        let lap = Laplacian::build(&pts.x, &pts.n, &lap_cloud, p.laplacian_correction);
        seed_droplets_as_one(pts, &mut seeding_curv, &lap_cloud, &p);
        drop(lap_cloud);
        stats.laplacian = t3.elapsed().as_secs_f64();
        stats.laplacian_nnz = lap.nnz();

        let t4 = Instant::now();
        stats.substeps = evolve(pts, &lap, &seeding_curv, &p, state.time, dt);
        stats.waves = t4.elapsed().as_secs_f64();

        stats.surface_points = pts.len();
        stats.births = pts.id.iter().filter(|&&id| id >= first_new_id).count();
        stats.deletions = (start_count + stats.births).saturating_sub(pts.len());
        keep_prev(state, &tail, &p);
        state.time += dt as f64;
        state.frames_done += 1;
        stats.total = t_start.elapsed().as_secs_f64();
        self.stats = stats;
        Ok(output(&self.state.points))
    }

    /// The static obstacles and this frame's colliders.
    fn obstacles(&self) -> Obstacles {
        Obstacles {
            sdfs: self
                .static_obstacles
                .iter()
                .chain(self.frame_obstacles.iter())
                .cloned()
                .collect(),
        }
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

/// The points' curvatures (eq 13) over the λc cloud of the final normals when the radii agree
/// (the default), else over one of their own; returns the curvatures that seed the waves
/// (smoothed magnitudes unless `curvature_smoothing` is off; 0 within `seed_solid_margin` of
/// a solid, so the seeds there die down at the seeding rate).
fn curvatures(
    pts: &mut SurfacePoints,
    reps: Option<&[u32]>,
    normal_cloud: Option<Cloud<'static>>,
    obst: &Obstacles,
    p: &Resolved,
) -> Vec<f32> {
    let curv_cloud = match normal_cloud {
        Some(c) if p.curvature_radius == p.normal_radius => c,
        _ => Cloud::build(&pts.x, &pts.n, reps, obst, p.curvature_radius),
    };
    pts.c = curvature(&pts.x, &pts.n, &curv_cloud);
    let mut seeding_curv = if p.curvature_smoothing {
        smooth_abs(&pts.x, &pts.n, &pts.c, &curv_cloud)
    } else {
        pts.c.iter().map(|c| c.abs()).collect()
    };
    if p.seed_solid_margin > 0.0 && !obst.sdfs.is_empty() {
        seeding_curv
            .par_iter_mut()
            .zip(pts.x.par_iter())
            .for_each(|(c, x)| {
                if obst.min_distance(x) < p.seed_solid_margin {
                    *c = 0.0;
                }
            });
    }
    drop(curv_cloud);
    seeding_curv
}

/// A droplet seeds as one: the points of a piece of surface that the wave operator does not
/// couple to the rest (pieces of the Laplacian's neighbourhoods) take its largest seeding
/// curvature and amplitude when it is at most a sphere of radius 2 λc (16π (λc/λf)² points),
/// so its seed is uniform and makes no wave (the paper's isolated droplets). Otherwise the
/// solid margin splits a droplet resting on a solid into a seeded top and an unseeded foot,
/// and the boundary between them raises waves on it.
fn seed_droplets_as_one(
    pts: &mut SurfacePoints,
    seeding_curv: &mut [f32],
    lap: &Cloud,
    p: &Resolved,
) {
    let max = (DROPLET_POINTS * (p.lambda_c / p.lambda_f).powi(2)) as usize;
    let x = &pts.x;
    let pieces = small_pieces(pts.len(), max, |i, f| {
        lap.near(Some(i), &x[i], |e, _| {
            if (e as usize) < lap.n_real {
                f(lap.src[e as usize]);
            }
        })
    });
    for piece in pieces {
        let top = |v: &[f32]| piece.iter().map(|&i| v[i as usize]).fold(0.0f32, f32::max);
        let (c, a) = (top(seeding_curv), top(&pts.a));
        for &i in &piece {
            seeding_curv[i as usize] = c;
            pts.a[i as usize] = a;
        }
    }
}

/// A piece of surface of at most this many points per (λc/λf)² is a droplet: the points of a
/// sphere of radius 2 λc at spacing λf (4π·2²).
const DROPLET_POINTS: f32 = 16.0 * std::f32::consts::PI;

/// The points' mask: the coarse frame's interpolated when it has one, else 1.
fn set_mask(pts: &mut SurfacePoints, tail: &Tail, p: &Resolved) {
    let mask = match tail {
        Tail::Whole(f) => f.mask.as_deref().map(|m| (&f.positions[..], m)),
        Tail::Near(_) => None,
    };
    pts.mask = match mask {
        Some((from, m)) => advect::interpolate(&pts.x, from, m, p.advection_radius),
        None => vec![1.0; pts.len()],
    };
}

/// What the next frame's advection needs of this coarse frame: the particles within twice
/// the advection radius of the points (their weights and densities).
fn keep_prev(state: &mut State, tail: &Tail, p: &Resolved) {
    let x = &state.points.x;
    let prev_radius = 2.0 * p.advection_radius;
    state.prev = Some(match tail {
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
