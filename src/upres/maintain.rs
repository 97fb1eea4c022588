//! The maintenance of the frame (§3.3–3.4): the band constraint, the normals, the
//! regularization, deletion and insertion, iterated; then the band levels of new points.

use super::validate::check_count;
use crate::error::Result;
use crate::math::Vec3;
use crate::obstacles::Obstacles;
use crate::params::Resolved;
use crate::state::State;
use crate::surface::band::{
    project_all, BandCache, BandSample, CoarseField, Reuse, LIN_MOVE, SUBMERGED,
};
use crate::surface::cloud::Cloud;
use crate::surface::flags::flags_at;
use crate::surface::flags::gather_at;
use crate::surface::flags::retain_flagged;
use crate::surface::normals::normals_and_cloud;
use crate::surface::points::SurfacePoints;
use crate::surface::regularize::{regularize, Push};
use crate::surface::resample::representatives;
use crate::surface::resample::{births, thin, thin_listed, Birth};
use crate::surface::verlet::Verlet;
use rayon::prelude::*;
use std::time::Instant;

/// Skin of the maintenance loop's candidate lists, in λf: they stay exact while no point moved
/// more than half of it from where they were built.
const VERLET_SKIN: f32 = 0.5;

/// A point that moved less than this many λf since its last band sample (in the same frame)
/// and was well inside the band is not evaluated again (see [`project_all`]).
const BAND_REUSE_MOVE: f32 = 0.25;

/// The frame's maintenance of the state's points in the band `field`: the points sorted in
/// space, `iterations` passes of [`maintain`], the band levels of new points. Returns the
/// final representatives and the λc cloud of the final normals; a surface grown beyond
/// `max_surface_points` is an error that leaves no points behind (the next frame starts a
/// new surface).
pub(super) fn maintain_frame(
    state: &mut State,
    mut field: CoarseField,
    obst: &Obstacles,
    p: &Resolved,
    iterations: u32,
) -> Result<(Option<Vec<u32>>, Option<Cloud<'static>>)> {
    let pts = &mut state.points;
    // Neighbours in space become neighbours in memory (cache locality of every pass).
    pts.sort_spatially(p.lambda_c);
    let tp = Instant::now();
    field.prepare(&pts.x);
    log::debug!(
        "band densities prepared ({:.3} s)",
        tp.elapsed().as_secs_f64()
    );
    let (reps, normal_cloud) = maintain(pts, &field, obst, p, iterations, &mut state.next_id);
    // New points keep the level they reached in their first frame.
    set_missing_levels(pts, &field);
    // The band is not needed after maintenance (the wave passes' memory peak).
    drop(field);
    if let Err(e) = check_count(pts.len(), p) {
        // Leave a consistent engine behind: the next frame starts a new surface.
        *pts = SurfacePoints::default();
        return Err(e);
    }
    Ok((reps, normal_cloud))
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
    let mut m = Maintenance::start(pts, field, obst, p);
    for _ in 0..iterations {
        if pts.is_empty() {
            break;
        }
        m.update_reps(pts);
        let mut pushes = m.regularize(pts);
        let alive = constrain(pts, &mut m.aux, field, obst, p, true);
        m.timer.tick(0);
        m.thin(pts, &alive, &mut pushes);
        m.insert(pts, pushes, next_id);
    }
    m.finish(pts)
}

/// Seconds per step of the maintenance loop: band, normals, clouds, regularize, births,
/// thin.
struct Timer {
    tm: [f64; 7],
    lap: Instant,
}

impl Timer {
    /// Adds the seconds since the last tick to `slot`.
    fn tick(&mut self, slot: usize) {
        self.tm[slot] += self.lap.elapsed().as_secs_f64();
        self.lap = Instant::now();
    }
}

/// What the maintenance loop carries between its iterations.
struct Maintenance<'a> {
    field: &'a CoarseField,
    obst: &'a Obstacles,
    p: &'a Resolved,
    aux: Aux,
    /// The frame's candidate lists: over every point at the λf radii, over the
    /// representatives at λc (built again when many points moved more than half the skin;
    /// representatives joining in a repair are edited in).
    vf: Verlet,
    vc: Option<Verlet>,
    /// Points born or deleted since the representatives were chosen or repaired
    /// (`usize::MAX`: never chosen).
    churn: usize,
    timer: Timer,
    /// λc list builds and seconds of the sets dropped so far, seconds choosing
    /// representatives.
    vc_builds: (u32, f64, f64),
    /// Repairs of the subset and the points they added.
    repairs: (u32, usize),
}

impl<'a> Maintenance<'a> {
    /// The points constrained to the band once, and the frame's λf candidate lists.
    fn start(
        pts: &mut SurfacePoints,
        field: &'a CoarseField,
        obst: &'a Obstacles,
        p: &'a Resolved,
    ) -> Maintenance<'a> {
        let timer = Timer {
            tm: [0.0f64; 7],
            lap: Instant::now(),
        };
        let mut aux = Aux {
            band: BandCache::default(),
            rep: vec![true; pts.len()],
            list: Vec::new(),
            all_reps: true,
        };
        let alive = constrain(pts, &mut aux, field, obst, p, false);
        aux.retain(pts, &alive);
        let skin = VERLET_SKIN * p.lambda_f;
        let reach_f = p
            .tangent_radius
            .max(p.insert_distance)
            .max(p.delete_distance);
        let vf = Verlet::new(&pts.x, None, reach_f, skin);
        let mut m = Maintenance {
            field,
            obst,
            p,
            aux,
            vf,
            vc: None,
            churn: usize::MAX,
            timer,
            vc_builds: (0, 0.0, 0.0),
            repairs: (0, 0),
        };
        m.timer.tick(0);
        m
    }

    /// The representatives: chosen at the start of the frame, repaired when stale (see
    /// `reps_stale`).
    fn update_reps(&mut self, pts: &SurfacePoints) {
        if !reps_stale(self.churn, pts.len()) {
            return;
        }
        self.churn = 0;
        let t = Instant::now();
        match &mut self.vc {
            Some(v) if !self.aux.all_reps => {
                self.repairs.0 += 1;
                self.repairs.1 += repair_reps(
                    pts,
                    &mut self.aux,
                    &mut self.vf,
                    v,
                    self.p.representative_spacing,
                );
            }
            _ => {
                choose_reps(pts, &mut self.aux, self.p);
                if let Some(v) = self.vc.take() {
                    self.vc_builds.0 += v.builds;
                    self.vc_builds.1 += v.build_secs;
                }
            }
        }
        self.vc_builds.2 += t.elapsed().as_secs_f64();
    }

    /// The normals (Algorithm 1) and one regularization step (§3.4) that moves the points;
    /// returns each point's tangent repulsion.
    fn regularize(&mut self, pts: &mut SurfacePoints) -> Vec<Push> {
        let (obst, p) = (self.obst, self.p);
        let reps = self.aux.reps();
        let normal_cloud = normals_pass(
            pts,
            &self.aux.band.grad,
            reps.as_deref(),
            &mut self.vf,
            &mut self.vc,
            obst,
            p,
        );
        self.timer.tick(1);
        let vf = &self.vf;
        let tangent_cloud =
            Cloud::build_verlet(&pts.x, &pts.n, None, obst, p.tangent_radius, vf, vf, true);
        self.timer.tick(2);
        let (x, pushes) = regularize(&pts.x, &pts.n, &normal_cloud, &tangent_cloud, p);
        pts.x = x;
        drop((normal_cloud, tangent_cloud));
        self.timer.tick(3);
        pushes
    }

    /// Deletion where too dense, among the points the band kept (`alive`).
    fn thin(&mut self, pts: &mut SurfacePoints, alive: &[bool], pushes: &mut Vec<Push>) {
        let p = self.p;
        self.vf.refresh(&pts.x, None);
        let keep = thin_listed(&pts.x, &pts.id, p.delete_distance, alive, &self.vf);
        let gone = self.aux.retain(pts, &keep);
        if gone > 0 {
            retain_flagged(pushes, &keep);
            self.vf.retain(&keep);
            if let Some(v) = &mut self.vc {
                v.retain(&keep);
            }
        }
        self.churn = self.churn.saturating_add(gone);
        self.timer.tick(5);
    }

    /// Insertion where too sparse: the births (§3.4), each placed into the band (eq 9) and
    /// kept when it lands inside it and outside the obstacles, until the surface reaches its
    /// size limit.
    fn insert(&mut self, pts: &mut SurfacePoints, pushes: Vec<Push>, next_id: &mut u64) {
        let born = self.sparse_births(pts, pushes);
        let before = pts.len();
        pts.reserve_exact(born.len());
        self.aux.band.reserve_exact(born.len());
        self.aux.rep.reserve_exact(born.len());
        for b in born {
            if pts.len() > self.p.max_surface_points {
                break;
            }
            if let Some((x, sample)) = self.place(&b) {
                self.adopt(pts, b, x, &sample, next_id);
            }
        }
        self.vf.add(&pts.x, before);
        if let Some(v) = &mut self.vc {
            v.add(&pts.x, before);
        }
        self.timer.tick(4);
    }

    /// The points born where the surface is too sparse (§3.4), before any band check.
    fn sparse_births(&self, pts: &SurfacePoints, pushes: Vec<Push>) -> Vec<Birth> {
        let (obst, p) = (self.obst, self.p);
        let vf = &self.vf;
        let cloud =
            Cloud::build_verlet(&pts.x, &pts.n, None, obst, p.insert_distance, vf, vf, false);
        births(
            pts,
            &cloud,
            p.insert_distance,
            p.laplacian_radius,
            obst,
            Some(vf),
            // Insertion probes along the tangent repulsion the regularization weighed (the
            // same neighbourhood when the radii agree, as by default; the points moved by a
            // fraction of it since).
            (p.tangent_radius == p.insert_distance).then_some(&pushes[..]),
        )
    }

    /// Where birth `b` goes in the band, with the band's sample there; `None` when it lands
    /// outside the band's kept range or inside an obstacle.
    fn place(&self, b: &Birth) -> Option<(Vec3, BandSample)> {
        let (field, obst, p) = (self.field, self.obst, self.p);
        let s = field.eval(&b.x);
        if !s.phi.is_finite() || s.grad == Vec3::zeros() {
            return None;
        }
        // A point born beside its parent starts at the parent's depth in the band (the
        // probe's step along the parent's tangent plane leaves it wherever the plane
        // crosses the band); else eq 9's projection into the band.
        let x = if p.hold_levels {
            field.to_level(&b.x, self.aux.band.phi[b.parent as usize])
        } else {
            field.project(&b.x, &s)
        };
        let mut sample = field.eval(&x);
        if !(sample.phi >= p.band_delete_low && sample.phi <= p.band_delete_high)
            || obst.min_distance(&x) <= 0.0
        {
            return None;
        }
        // Not where the coarse liquid covers the level the point would hold (it would be
        // deleted as submerged in the next frame).
        if p.hold_levels && sample.phi < b.level - SUBMERGED {
            return None;
        }
        if sample.grad == Vec3::zeros() {
            sample.grad = s.grad;
        }
        Some((x, sample))
    }

    /// Adds birth `b`, placed at `x` with band sample `sample`, as a new point with the next
    /// id.
    fn adopt(
        &mut self,
        pts: &mut SurfacePoints,
        b: Birth,
        x: Vec3,
        sample: &BandSample,
        next_id: &mut u64,
    ) {
        let id = *next_id;
        *next_id += 1;
        pts.push(x, b.n, (b.d, b.v, b.a), b.mask, id, b.level);
        self.aux.band.push(x, sample);
        self.aux.rep.push(self.aux.all_reps);
        self.churn = self.churn.saturating_add(1);
    }

    /// The final normals for the output and the wave passes; returns the representatives and
    /// the λc cloud of the normals.
    fn finish(mut self, pts: &mut SurfacePoints) -> (Option<Vec<u32>>, Option<Cloud<'static>>) {
        self.update_reps(pts);
        let reps = self.aux.reps();
        let mut cloud = None;
        let Maintenance {
            obst,
            p,
            aux,
            mut vf,
            mut vc,
            mut timer,
            vc_builds,
            repairs,
            ..
        } = self;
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
        timer.tick(1);
        let tm = timer.tm;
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
}

/// A new representative subset (Poisson-disk over the points, in id order), or every point
/// when the spacing is not above λf.
fn choose_reps(pts: &SurfacePoints, aux: &mut Aux, p: &Resolved) {
    let chosen = representatives(&pts.x, &pts.id, p.representative_spacing, p.lambda_f);
    aux.all_reps = chosen.is_none();
    aux.list = chosen.unwrap_or_default();
    aux.rep = if aux.all_reps {
        vec![true; pts.len()]
    } else {
        flags_at(&aux.list, pts.len())
    };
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
