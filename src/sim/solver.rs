//! The FLIP solver: state and one time step.

use super::mac::{Bins, Faces, Mac};
use super::pressure::{Poisson, SolveStats, NONE};
use super::spec::{Liquid, SceneSpec, Settings, MAX_PARTICLES};
use crate::frame::CoarseFrame;
use crate::hash::{hash3, splitmix64 as mix, unit};
use crate::math::Vec3;
use crate::obstacles::{ObstacleSpec, Sdf};
use crate::params::ParamError;
use crate::{Result, UpresError};
use rayon::prelude::*;
use std::sync::Arc;

/// Most advection substeps of one particle in one step.
const MAX_SUBSTEPS: usize = 16;
/// Particles are kept this fraction of a cell away from walls and solids.
const MARGIN: f32 = 0.01;
/// Smallest ghost-fluid surface fraction (bounds the diagonal at 1/θ ≤ 10).
const THETA_MIN: f32 = 0.1;

/// Ghost-fluid fraction θ of the face between fluid cell `f` and air cell `a`: where the
/// surface crosses the segment between their centres (1 for marker cells).
fn theta(phi: Option<&[f32]>, f: usize, a: usize) -> f32 {
    match phi {
        None => 1.0,
        Some(phi) => {
            let (pf, pa) = (phi[f], phi[a]);
            if pa <= 0.0 {
                1.0
            } else if pf >= 0.0 {
                THETA_MIN
            } else {
                (pf / (pf - pa)).clamp(THETA_MIN, 1.0)
            }
        }
    }
}

/// What happened during the last frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SimStats {
    /// Time steps taken.
    pub steps: usize,
    /// PCG iterations, summed over the steps.
    pub pcg_iterations: usize,
    /// Largest PCG iteration count of one step.
    pub pcg_max_iterations: usize,
    /// Largest relative PCG residual of the steps.
    pub pcg_residual: f64,
    /// True when every solve reached the tolerance.
    pub pcg_converged: bool,
    /// Largest |net outflow| of a fluid cell before projection (velocity units: |∇·u| Δx).
    pub divergence_before: f32,
    /// The same after projection, computed from the updated face velocities.
    pub divergence_after: f32,
    /// Fluid cells at the last step.
    pub fluid_cells: usize,
    /// Particles added by reseeding during the frame.
    pub added: usize,
    /// Particles removed by reseeding during the frame.
    pub removed: usize,
    /// Particles at the end of the frame.
    pub particles: usize,
}

/// The coarse liquid solver (FLIP/PIC blend on a MAC grid). See the module documentation.
pub struct Solver {
    settings: Settings,
    mac: Mac,
    domain_min: Vec3,
    domain_max: Vec3,
    obstacles: Vec<ObstacleSpec>,
    sdfs: Vec<Arc<dyn Sdf>>,
    solid_cell: Vec<bool>,
    solid_face: [Vec<bool>; 3],
    pos: Vec<Vec3>,
    vel: Vec<Vec3>,
    ids: Vec<i64>,
    next_id: i64,
    /// The projected velocity of the previous step (start-of-step field for advection).
    u_prev: Option<Faces>,
    step_count: u64,
    time: f64,
    stats: SimStats,
    fluid_cells: usize,
}

impl Solver {
    /// Validates the scene, builds the grid and seeds the liquid (`seeds_per_axis³`
    /// jittered particles per cell inside the liquid shapes and outside the solids).
    pub fn new(spec: SceneSpec) -> Result<Solver> {
        let (dx, n) = spec.validate()?;
        // Bound the particle count before allocating anything (shape volumes clipped to the
        // domain; overlaps count twice, which only makes the bound safer).
        let volume: f64 = spec
            .liquid
            .iter()
            .map(|l| {
                let (lo, hi) = match l {
                    Liquid::Box { min, max, .. } => (*min, *max),
                    Liquid::Sphere { center, radius, .. } => {
                        (center.map(|c| c - radius), center.map(|c| c + radius))
                    }
                };
                let ext: f64 = (0..3)
                    .map(|a| {
                        let top = hi[a].min(spec.domain_max[a]);
                        let bottom = lo[a].max(spec.domain_min[a]);
                        (top - bottom).max(0.0) as f64
                    })
                    .product();
                match l {
                    Liquid::Box { .. } => ext,
                    Liquid::Sphere { radius, .. } => {
                        ext.min(4.0 / 3.0 * std::f64::consts::PI * (*radius as f64).powi(3))
                    }
                }
            })
            .sum();
        let estimate = volume / (dx as f64).powi(3) * spec.settings.nominal_per_cell() as f64;
        if estimate > MAX_PARTICLES as f64 {
            return Err(UpresError::Param(ParamError {
                name: "sim.resolution".into(),
                reason: format!(
                    "the liquid would need about {estimate:.3e} particles, more than the limit \
                     of {MAX_PARTICLES}; lower the resolution"
                ),
            }));
        }
        let origin = Vec3::from(spec.domain_min);
        let mac = Mac { origin, dx, n };
        let domain_max = origin + Vec3::new(n[0] as f32, n[1] as f32, n[2] as f32) * dx;
        let sdfs: Vec<Arc<dyn Sdf>> = spec.solids.iter().flat_map(|s| s.build()).collect();
        let solid_cell: Vec<bool> = (0..mac.cells())
            .into_par_iter()
            .map(|c| {
                let p = mac.cell_center(c);
                sdfs.iter().any(|s| s.eval(&p).0 < 0.0)
            })
            .collect();
        let solid_face = std::array::from_fn(|a| {
            (0..mac.face_count(a))
                .map(|f| {
                    let ijk = mac.face_ijk(a, f);
                    if ijk[a] == 0 || ijk[a] == n[a] {
                        return true;
                    }
                    let r = mac.cell(ijk[0], ijk[1], ijk[2]);
                    let mut l = ijk;
                    l[a] -= 1;
                    solid_cell[r] || solid_cell[mac.cell(l[0], l[1], l[2])]
                })
                .collect()
        });
        let mut obstacles = vec![ObstacleSpec::Domain {
            min: origin.into(),
            max: domain_max.into(),
        }];
        obstacles.extend(spec.solids.iter().cloned());
        let mut solver = Solver {
            settings: spec.settings.clone(),
            mac,
            domain_min: origin,
            domain_max,
            obstacles,
            sdfs,
            solid_cell,
            solid_face,
            pos: Vec::new(),
            vel: Vec::new(),
            ids: Vec::new(),
            next_id: 0,
            u_prev: None,
            step_count: 0,
            time: 0.0,
            stats: SimStats::default(),
            fluid_cells: 0,
        };
        solver.seed(&spec);
        if solver.pos.is_empty() {
            return Err(UpresError::Param(ParamError {
                name: "sim.liquid".into(),
                reason: "no particle was seeded: the liquid lies outside the domain or inside \
                         the solids"
                    .into(),
            }));
        }
        solver.stats.particles = solver.pos.len();
        solver.fluid_cells = solver.count_fluid_cells();
        Ok(solver)
    }

    fn seed(&mut self, spec: &SceneSpec) {
        let m = self.settings.seeds_per_axis;
        let mac = &self.mac;
        let seed = self.settings.seed;
        let per_cell: Vec<Vec<(Vec3, Vec3)>> = (0..mac.cells())
            .into_par_iter()
            .map(|c| {
                let mut out = Vec::new();
                if self.solid_cell[c] {
                    return out;
                }
                let lo = mac.cell_center(c) - Vec3::repeat(0.5 * mac.dx);
                for s in 0..m * m * m {
                    let st = [s % m, (s / m) % m, s / (m * m)];
                    let h = hash3(seed, c as u64, s as u64);
                    let j = [unit(h), unit(mix(h)), unit(mix(mix(h)))];
                    let p = lo + Vec3::from_fn(|a, _| (st[a] as f32 + j[a]) / m as f32 * mac.dx);
                    let Some(l) = spec.liquid.iter().find(|l| l.contains(p.into())) else {
                        continue;
                    };
                    if self.clear_of_solids(&p) {
                        out.push((p, Vec3::from(l.velocity())));
                    }
                }
                out
            })
            .collect();
        for (p, v) in per_cell.into_iter().flatten() {
            self.pos.push(p);
            self.vel.push(v);
            self.ids.push(self.next_id);
            self.next_id += 1;
        }
    }

    fn clear_of_solids(&self, p: &Vec3) -> bool {
        self.sdfs.iter().all(|s| s.eval(p).0 > MARGIN * self.mac.dx)
    }

    /// Advances by one frame of `dt_frame` seconds in CFL-limited steps and returns the new
    /// particle state (positions, velocities, ids; no mask). A `dt_frame` outside (0, 10] s
    /// is a parameter error; a simulation that blows up (non-finite particles, or more than
    /// `max_steps_per_frame` steps) is an [`UpresError::InvalidInput`] naming the cause.
    pub fn step_frame(&mut self, dt_frame: f32) -> Result<CoarseFrame> {
        if !(dt_frame.is_finite() && dt_frame > 0.0 && dt_frame <= 10.0) {
            return Err(UpresError::Param(ParamError {
                name: "sim.dt_frame".into(),
                reason: format!("must be within (0, 10] seconds, got {dt_frame}"),
            }));
        }
        let mut stats = SimStats {
            pcg_converged: true,
            ..Default::default()
        };
        let total = dt_frame as f64;
        let mut t = 0f64;
        while total - t > 1e-9 * total {
            if stats.steps >= self.settings.max_steps_per_frame {
                return Err(UpresError::InvalidInput(format!(
                    "simulation unstable: frame needed more than {} steps (max particle speed \
                     {:.3e})",
                    self.settings.max_steps_per_frame,
                    self.max_speed()
                )));
            }
            let remaining = (total - t) as f32;
            let mut dt = self.cfl_dt();
            if dt >= remaining {
                dt = remaining;
            } else if 2.0 * dt > remaining {
                dt = 0.5 * remaining;
            }
            self.step(dt, &mut stats)?;
            t += dt as f64;
        }
        self.time += total;
        stats.particles = self.pos.len();
        self.stats = stats;
        Ok(self.frame())
    }

    /// The current particles as a coarse frame.
    pub fn frame(&self) -> CoarseFrame {
        CoarseFrame {
            positions: self.pos.clone(),
            velocities: Some(self.vel.clone()),
            ids: Some(self.ids.clone()),
            mask: None,
        }
    }

    /// Statistics of the last frame.
    pub fn stats(&self) -> &SimStats {
        &self.stats
    }

    /// Simulated time (seconds).
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.pos.len()
    }

    /// True when there are no particles (never after a successful [`Solver::new`]).
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// Grid cell size Δx (the paper's λc: "the grid cell size in a FLIP solver").
    pub fn cell_size(&self) -> f32 {
        self.mac.dx
    }

    /// Mean particle spacing at the nominal density, `Δx / seeds_per_axis` (Δx/2 by default).
    pub fn particle_spacing(&self) -> f32 {
        self.mac.dx / self.settings.seeds_per_axis as f32
    }

    /// Cells per axis.
    pub fn grid_size(&self) -> [usize; 3] {
        self.mac.n
    }

    /// The domain box `(min, max)` (its faces are the walls), rounded to whole cells.
    pub fn domain(&self) -> (Vec3, Vec3) {
        (self.domain_min, self.domain_max)
    }

    /// The colliders for the up-res: the domain box first, then the static solids.
    pub fn obstacles(&self) -> &[ObstacleSpec] {
        &self.obstacles
    }

    /// Volume one particle stands for at the nominal density (`Δx³ / seeds_per_axis³`).
    pub fn particle_volume(&self) -> f32 {
        self.mac.dx.powi(3) / self.settings.nominal_per_cell() as f32
    }

    /// Cells holding at least one particle (outside solids), for the current positions.
    pub fn fluid_cell_count(&self) -> usize {
        self.fluid_cells
    }

    fn count_fluid_cells(&self) -> usize {
        let mut seen = vec![false; self.mac.cells()];
        for p in &self.pos {
            seen[self.mac.cell_of(p)] = true;
        }
        seen.iter()
            .zip(&self.solid_cell)
            .filter(|(f, s)| **f && !**s)
            .count()
    }

    fn max_speed(&self) -> f32 {
        self.vel
            .par_iter()
            .map(|v| v.norm())
            .reduce(|| 0.0, |a, b| if b > a || b.is_nan() { b } else { a })
    }

    fn cfl_dt(&self) -> f32 {
        let g = Vec3::from(self.settings.gravity).norm();
        let dx = self.mac.dx;
        let u = self.max_speed() + (g * dx).sqrt();
        if u > 0.0 && u.is_finite() {
            self.settings.cfl * dx / u
        } else {
            // No gravity, at rest: nothing limits the step.
            f32::MAX
        }
    }

    /// Rings of faces the projected velocity is extended into the air: particles sample it
    /// up to `cfl` cells beyond the fluid in this step and again in the next one.
    fn extrapolation_layers(&self) -> usize {
        2 * self.settings.cfl.ceil() as usize + 2
    }

    /// Calls `f` for every in-domain cell of the 3×3×3 block around `c` (`c` included) until
    /// it returns false; returns whether it never did.
    fn block_all(&self, c: usize, mut f: impl FnMut(usize) -> bool) -> bool {
        let mac = &self.mac;
        let n = mac.n;
        let ijk = mac.cell_ijk(c);
        let range = |a: usize| ijk[a].saturating_sub(1)..(ijk[a] + 2).min(n[a]);
        for k in range(2) {
            for j in range(1) {
                for i in range(0) {
                    if !f(mac.cell(i, j, k)) {
                        return false;
                    }
                }
            }
        }
        true
    }

    /// Calls `f` for every in-domain cell of the 3×3×3 block around `c` except `c`.
    fn for_neighbours(&self, c: usize, mut f: impl FnMut(usize)) {
        self.block_all(c, |o| {
            if o != c {
                f(o);
            }
            true
        });
    }

    /// True when every in-domain cell of the 3×3×3 block around `c` is solid or `occupied`.
    fn interior(&self, c: usize, occupied: impl Fn(usize) -> bool) -> bool {
        self.block_all(c, |o| self.solid_cell[o] || occupied(o))
    }

    /// Keeps `p` inside the domain and outside the solids; removes the velocity component
    /// into whatever pushed it.
    fn push_out(&self, p: &mut Vec3, v: &mut Vec3) {
        let m = MARGIN * self.mac.dx;
        let (dlo, dhi) = (
            self.domain_min.add_scalar(m),
            self.domain_max.add_scalar(-m),
        );
        let clamp = |p: &mut Vec3, v: &mut Vec3| {
            for a in 0..3 {
                if p[a] < dlo[a] {
                    p[a] = dlo[a];
                    v[a] = v[a].max(0.0);
                } else if p[a] > dhi[a] {
                    p[a] = dhi[a];
                    v[a] = v[a].min(0.0);
                }
            }
        };
        clamp(p, v);
        for solid in &self.obstacles[1..] {
            let exit = match solid {
                ObstacleSpec::Box { min, max } => {
                    // Leave through the nearest face whose far side is inside the domain
                    // (a block standing on the floor must not push particles into it).
                    let (lo, hi) = (
                        Vec3::from(*min).add_scalar(-m),
                        Vec3::from(*max).add_scalar(m),
                    );
                    if !(0..3).all(|a| p[a] > lo[a] && p[a] < hi[a]) {
                        continue;
                    }
                    let mut best: Option<(f32, usize, f32)> = None;
                    for a in 0..3 {
                        for (target, sign) in [(lo[a], -1.0f32), (hi[a], 1.0)] {
                            if target < dlo[a] || target > dhi[a] {
                                continue;
                            }
                            let dist = (p[a] - target).abs();
                            if best.is_none_or(|b| dist < b.0) {
                                best = Some((dist, a, sign));
                            }
                        }
                    }
                    let Some((_, a, sign)) = best else { continue };
                    let target = if sign < 0.0 { lo[a] } else { hi[a] };
                    let mut n = Vec3::zeros();
                    n[a] = sign;
                    p[a] = target;
                    n
                }
                ObstacleSpec::Sphere { center, radius } => {
                    let c = Vec3::from(*center);
                    let d = *p - c;
                    let len = d.norm();
                    if len >= radius + m {
                        continue;
                    }
                    let n = if len > 1e-12 { d / len } else { Vec3::y() };
                    *p = c + n * (radius + m);
                    n
                }
                _ => continue,
            };
            let vn = v.dot(&exit);
            if vn < 0.0 {
                *v -= exit * vn;
            }
            clamp(p, v);
        }
    }

    fn zero_solid_faces(&self, u: &mut Faces) {
        for (a, ua) in u.iter_mut().enumerate() {
            ua.par_iter_mut()
                .zip(self.solid_face[a].par_iter())
                .for_each(|(x, s)| {
                    if *s {
                        *x = 0.0;
                    }
                });
        }
    }

    /// One time step: markers, particle-to-grid, gravity, projection, grid-to-particle,
    /// advection, push-out, reseeding.
    fn step(&mut self, dt: f32, stats: &mut SimStats) -> Result<()> {
        let mac = self.mac.clone();
        let nc = mac.cells();
        let layers = self.extrapolation_layers();

        // Marker cells.
        let keys: Vec<u32> = self.pos.par_iter().map(|p| mac.cell_of(p) as u32).collect();
        let bins = Bins::sort(&keys, nc);
        let fluid: Vec<bool> = (0..nc)
            .into_par_iter()
            .map(|c| bins.count(c) > 0 && !self.solid_cell[c])
            .collect();
        let fluid_cells = fluid.iter().filter(|f| **f).count();

        // Particle to grid, extended into the air: two rings are enough for the FLIP
        // reference and the projection, except on the first step, where this field also
        // stands in for the previous step's one in the advection.
        let first_layers = if self.u_prev.is_some() { 2 } else { layers };
        let mut u = mac.zero_faces();
        let mut valid: [Vec<u8>; 3] = std::array::from_fn(|a| vec![0u8; mac.face_count(a)]);
        for a in 0..3 {
            mac.p2g(a, &self.pos, &self.vel, &mut u[a], &mut valid[a]);
            mac.extrapolate(a, &mut u[a], &mut valid[a], first_layers);
        }
        let u_old = u.clone();

        // Body forces and walls.
        let g = self.settings.gravity;
        for (a, ua) in u.iter_mut().enumerate() {
            if g[a] != 0.0 {
                let dv = g[a] * dt;
                ua.par_iter_mut().for_each(|x| *x += dv);
            }
        }
        self.zero_solid_faces(&mut u);

        // Pressure projection.
        let phi = if self.settings.ghost_fluid {
            Some(self.levelset(&bins, &fluid))
        } else {
            None
        };
        let (solve, div_before, div_after) = self.project(&mut u, &fluid, phi.as_deref());
        if !solve.converged {
            log::warn!(
                "pressure solve stopped after {} iterations at relative residual {:.2e}",
                solve.iterations,
                solve.residual
            );
        }
        for a in 0..3 {
            let va = &mut valid[a];
            va.par_iter_mut().enumerate().for_each(|(f, v)| {
                let ijk = mac.face_ijk(a, f);
                *v = 0;
                if self.solid_face[a][f] {
                    return;
                }
                let r = mac.cell(ijk[0], ijk[1], ijk[2]);
                let mut lj = ijk;
                lj[a] -= 1;
                let l = mac.cell(lj[0], lj[1], lj[2]);
                if fluid[r] || fluid[l] {
                    *v = 1;
                }
            });
            mac.extrapolate(a, &mut u[a], va, layers);
        }
        self.zero_solid_faces(&mut u);

        // Grid to particle: FLIP/PIC blend.
        let alpha = self.settings.flip_ratio;
        let grid_speed: Vec<f32> = self
            .vel
            .par_iter_mut()
            .zip(self.pos.par_iter())
            .map(|(v, p)| {
                let (un, uo) = mac.sample_vec2(&u, &u_old, p);
                *v = (*v + un - uo) * alpha + un * (1.0 - alpha);
                un.norm()
            })
            .collect();

        // Advection: RK2 (Heun) in the grid velocity, linear in time between the previous
        // step's projected field and this one, in substeps of at most one cell.
        let u0 = match self.u_prev.take() {
            Some(p) => p,
            None => {
                let mut p = u_old.clone();
                self.zero_solid_faces(&mut p);
                p
            }
        };
        {
            let mut pos = std::mem::take(&mut self.pos);
            let mut vel = std::mem::take(&mut self.vel);
            let this = &*self;
            let (u0, u1) = (&u0, &u);
            let vel_at = |x: &Vec3, s: f32| -> Vec3 {
                let (a, b) = mac.sample_vec2(u0, u1, x);
                a + (b - a) * s
            };
            let dx = mac.dx;
            pos.par_iter_mut()
                .zip(vel.par_iter_mut())
                .zip(grid_speed.par_iter())
                .for_each(|((x, v), &speed)| {
                    // Substeps of at most one cell at the end-of-step grid speed here.
                    let n = ((speed * dt / dx).ceil() as usize).clamp(1, MAX_SUBSTEPS);
                    let h = dt / n as f32;
                    for s in 0..n {
                        let (s0, s1) = (s as f32 / n as f32, (s + 1) as f32 / n as f32);
                        let k1 = vel_at(x, s0);
                        let xp = *x + k1 * h;
                        let k2 = vel_at(&xp, s1);
                        *x += (k1 + k2) * (0.5 * h);
                    }
                    this.push_out(x, v);
                });
            self.pos = pos;
            self.vel = vel;
        }
        if let Some(i) = self.pos.iter().zip(&self.vel).position(|(p, v)| {
            !(p.iter().all(|x| x.is_finite()) && v.iter().all(|x| x.is_finite()))
        }) {
            return Err(UpresError::InvalidInput(format!(
                "simulation unstable: particle {} (id {}) is no longer finite at step {}",
                i, self.ids[i], self.step_count
            )));
        }
        self.u_prev = Some(u);

        let density_solve = self.correct_density();
        if !density_solve.converged {
            log::warn!(
                "density correction solve stopped after {} iterations at relative residual {:.2e}",
                density_solve.iterations,
                density_solve.residual
            );
        }

        // Reseeding (and re-sorting by cell).
        let (added, removed) = self.reseed();
        self.step_count += 1;
        self.fluid_cells = self.count_fluid_cells();

        stats.steps += 1;
        stats.pcg_iterations += solve.iterations;
        stats.pcg_max_iterations = stats.pcg_max_iterations.max(solve.iterations);
        stats.pcg_residual = stats.pcg_residual.max(solve.residual);
        stats.pcg_converged &= solve.converged;
        stats.divergence_before = stats.divergence_before.max(div_before);
        stats.divergence_after = stats.divergence_after.max(div_after);
        stats.fluid_cells = fluid_cells;
        stats.added += added;
        stats.removed += removed;
        Ok(())
    }

    /// Liquid level set at cell centres, computed where the ghost-fluid condition needs it
    /// (fluid cells with an air neighbour and air cells with a fluid neighbour): the distance
    /// to the kernel-weighted mean position of the particles within `Δx`, minus half a cell
    /// (Zhu & Bridson 2005), with particles mirrored in the domain walls. Other cells get `+Δx`.
    fn levelset(&self, bins: &Bins, fluid: &[bool]) -> Vec<f32> {
        let mac = &self.mac;
        let n = mac.n;
        let dx = mac.dx;
        // Kernel support: two particle spacings at the default density.
        let radius = dx;
        let r_particle = 0.5 * dx;
        (0..mac.cells())
            .into_par_iter()
            .map(|c| {
                // Only fluid–air pairs use φ: skip cells without a neighbour of the other kind.
                let ijk = mac.cell_ijk(c);
                let air = |o: usize| !fluid[o] && !self.solid_cell[o];
                let mut near = false;
                for a in 0..3 {
                    for s in [-1isize, 1] {
                        let q = ijk[a] as isize + s;
                        if q >= 0 && (q as usize) < n[a] {
                            let mut o = ijk;
                            o[a] = q as usize;
                            let o = mac.cell(o[0], o[1], o[2]);
                            near |= if fluid[c] { air(o) } else { fluid[o] };
                        }
                    }
                }
                if !near {
                    return dx;
                }
                let x = mac.cell_center(c);
                let mut sw = 0f32;
                let mut sp = Vec3::zeros();
                let reach = 1;
                let lo = |v: usize| v.saturating_sub(reach);
                let (dmin, dmax) = (self.domain_min, self.domain_max);
                for k in lo(ijk[2])..(ijk[2] + reach + 1).min(n[2]) {
                    for j in lo(ijk[1])..(ijk[1] + reach + 1).min(n[1]) {
                        for i in lo(ijk[0])..(ijk[0] + reach + 1).min(n[0]) {
                            for &q in bins.items(mac.cell(i, j, k)) {
                                let p = self.pos[q as usize];
                                // The particle and its mirror images in the domain walls
                                // it is close to (walls must not look like free surface).
                                let mut wall = [f32::NAN; 3];
                                for a in 0..3 {
                                    if p[a] - dmin[a] < radius {
                                        wall[a] = dmin[a];
                                    } else if dmax[a] - p[a] < radius {
                                        wall[a] = dmax[a];
                                    }
                                }
                                for m in 0..8usize {
                                    if (0..3).any(|a| m & (1 << a) != 0 && wall[a].is_nan()) {
                                        continue;
                                    }
                                    let mut pm = p;
                                    for a in 0..3 {
                                        if m & (1 << a) != 0 {
                                            pm[a] = 2.0 * wall[a] - p[a];
                                        }
                                    }
                                    let d2 = (pm - x).norm_squared() / (radius * radius);
                                    if d2 < 1.0 {
                                        let w = (1.0 - d2).powi(3);
                                        sw += w;
                                        sp += pm * w;
                                    }
                                }
                            }
                        }
                    }
                }
                if sw <= 0.0 {
                    return dx;
                }
                (x - sp / sw).norm() - r_particle
            })
            .collect()
    }

    /// The Poisson matrix over the fluid cells (rows in cell order) with the free-surface
    /// condition given by `phi` (ghost fluid) or marker cells (`None`). Returns the system,
    /// the row of every cell ([`NONE`] outside the fluid) and the cell of every row.
    fn assemble(&self, fluid: &[bool], phi: Option<&[f32]>) -> (Poisson, Vec<u32>, Vec<usize>) {
        let mac = &self.mac;
        let n = mac.n;
        let mut row = vec![NONE; mac.cells()];
        let mut cells = Vec::new();
        for (c, f) in fluid.iter().enumerate() {
            if *f {
                row[c] = cells.len() as u32;
                cells.push(c);
            }
        }
        let rows: Vec<(f64, [u32; 6])> = cells
            .par_iter()
            .map(|&c| {
                let ijk = mac.cell_ijk(c);
                let mut diag = 0f64;
                let mut nb = [NONE; 6];
                for a in 0..3 {
                    for (side, s) in [(0usize, -1isize), (1, 1)] {
                        let q = ijk[a] as isize + s;
                        if q < 0 || q as usize >= n[a] {
                            continue; // domain wall
                        }
                        let mut o = ijk;
                        o[a] = q as usize;
                        let oc = mac.cell(o[0], o[1], o[2]);
                        if self.solid_cell[oc] {
                            continue;
                        }
                        if fluid[oc] {
                            nb[2 * a + side] = row[oc];
                            diag += 1.0;
                        } else {
                            diag += 1.0 / theta(phi, c, oc) as f64;
                        }
                    }
                }
                (diag, nb)
            })
            .collect();
        let system = Poisson {
            diag: rows.iter().map(|r| r.0).collect(),
            nbr: rows.iter().map(|r| r.1).collect(),
        };
        (system, row, cells)
    }

    /// Net outflow `Σ (u_out − u_in)` of cell `c` (velocity units: `Δx ∇·u`).
    fn net_outflow(&self, u: &Faces, c: usize) -> f32 {
        let mac = &self.mac;
        let ijk = mac.cell_ijk(c);
        let mut s = 0f32;
        for a in 0..3 {
            let lo = mac.face(a, ijk[0], ijk[1], ijk[2]);
            let mut h = ijk;
            h[a] += 1;
            let hi = mac.face(a, h[0], h[1], h[2]);
            s += u[a][hi] - u[a][lo];
        }
        s
    }

    /// `u −= ∇x` on every non-solid face next to a fluid cell (air cells take their ghost
    /// value, 0 for marker cells).
    fn subtract_gradient(
        &self,
        u: &mut Faces,
        fluid: &[bool],
        row: &[u32],
        x: &[f64],
        phi: Option<&[f32]>,
    ) {
        let mac = &self.mac;
        // Value of cell `c` seen from its neighbour `from`.
        let value = |c: usize, from: usize| -> f32 {
            if fluid[c] {
                x[row[c] as usize] as f32
            } else {
                let xf = x[row[from] as usize] as f32;
                xf * (1.0 - 1.0 / theta(phi, from, c))
            }
        };
        for (a, ua) in u.iter_mut().enumerate() {
            ua.par_iter_mut().enumerate().for_each(|(f, uf)| {
                if self.solid_face[a][f] {
                    return;
                }
                let ijk = mac.face_ijk(a, f);
                let r = mac.cell(ijk[0], ijk[1], ijk[2]);
                let mut lj = ijk;
                lj[a] -= 1;
                let l = mac.cell(lj[0], lj[1], lj[2]);
                if !(fluid[l] || fluid[r]) {
                    return;
                }
                *uf -= value(r, l) - value(l, r);
            });
        }
    }

    /// Builds and solves the Poisson system, applies the pressure gradient. Returns the solve
    /// statistics and the largest |net outflow| of a fluid cell before and after.
    fn project(
        &self,
        u: &mut Faces,
        fluid: &[bool],
        phi: Option<&[f32]>,
    ) -> (SolveStats, f32, f32) {
        let (system, row, cells) = self.assemble(fluid, phi);
        let b: Vec<f64> = cells
            .par_iter()
            .map(|&c| -(self.net_outflow(u, c) as f64))
            .collect();
        let div_before = b.iter().map(|v| v.abs() as f32).fold(0.0, f32::max);
        let (x, stats) = system.solve(
            &b,
            self.settings.pcg_tolerance,
            self.settings.pcg_max_iterations,
        );
        self.subtract_gradient(u, fluid, &row, &x, phi);
        let div_after = cells
            .par_iter()
            .map(|&c| self.net_outflow(u, c).abs())
            .reduce(|| 0.0, f32::max);
        (stats, div_before, div_after)
    }

    /// Volume-loss compensation: FLIP particles drift into clusters, which the grid cannot
    /// see (a fluid cell is fluid with one particle or twenty). Where the trilinear particle
    /// density exceeds the nominal one, a displacement `d = −∇y` with
    /// `Σ (d_out − d_in) = κ (ρ/ρ₀ − 1) Δx` (same Poisson matrix, marker-cell surface) spreads
    /// the particles out again. It moves positions only; velocities are untouched, so it does
    /// not feed back into the FLIP velocities. Returns the solve statistics.
    fn correct_density(&mut self) -> SolveStats {
        let kappa = self.settings.density_correction;
        if kappa == 0.0 {
            return SolveStats {
                converged: true,
                ..Default::default()
            };
        }
        let mac = self.mac.clone();
        let nc = mac.cells();
        let mut fluid = vec![false; nc];
        for p in &self.pos {
            fluid[mac.cell_of(p)] = true;
        }
        for (f, s) in fluid.iter_mut().zip(&self.solid_cell) {
            *f &= !*s;
        }
        let rho = mac.density(&self.pos);
        let nominal = self.settings.nominal_per_cell() as f32;
        let (system, row, cells) = self.assemble(&fluid, None);
        let b: Vec<f64> = cells
            .par_iter()
            .map(|&c| {
                let excess = rho[c] / nominal - 1.0;
                // The density is only trustworthy (not diluted by air) when all 26
                // neighbours are liquid or solid; elsewhere only over-density is corrected.
                let interior = self.interior(c, |o| fluid[o]);
                let e = if interior { excess } else { excess.max(0.0) };
                (kappa * e * mac.dx) as f64
            })
            .collect();
        let (y, stats) = system.solve(
            &b,
            self.settings.pcg_tolerance.max(1e-4),
            self.settings.pcg_max_iterations,
        );
        let mut d = mac.zero_faces();
        self.subtract_gradient(&mut d, &fluid, &row, &y, None);
        let limit = 0.5 * mac.dx;
        let mut pos = std::mem::take(&mut self.pos);
        let mut vel = std::mem::take(&mut self.vel);
        let this = &*self;
        pos.par_iter_mut()
            .zip(vel.par_iter_mut())
            .for_each(|(x, v)| {
                let mut dp = mac.sample_vec(&d, x);
                let len = dp.norm();
                if len > limit {
                    dp *= limit / len;
                }
                let mut moved = *x + dp;
                let mut v2 = *v;
                this.push_out(&mut moved, &mut v2);
                // Never into the air: a particle entering an empty cell would change the marker
                // cells (and the free surface) without any flow having brought it there.
                if fluid[mac.cell_of(&moved)] {
                    *x = moved;
                    *v = v2;
                }
            });
        self.pos = pos;
        self.vel = vel;
        stats
    }

    /// Reseeding, then stores the particles sorted by cell.
    ///
    /// Removes particles from cells above `max_per_cell`, and adds particles to holes in the
    /// bulk (cells below `min_per_cell` whose 26 neighbours all hold particles, ¾ of the
    /// nominal count on average). Holes are FLIP sampling noise — their particles went to
    /// other cells — so when more particles are added than removed, the difference is taken
    /// from the most crowded cells (one each, above the nominal count) and the particle count
    /// does not drift. Victims are the particles with the largest hash of (id, step); new
    /// particles get fresh ids at hashed positions with the grid velocity there; ids are
    /// never reused. Returns (added, removed).
    fn reseed(&mut self) -> (usize, usize) {
        let mac = &self.mac;
        let nc = mac.cells();
        let keys: Vec<u32> = self.pos.par_iter().map(|p| mac.cell_of(p) as u32).collect();
        let bins = Bins::sort(&keys, nc);
        let s = &self.settings;
        let (lo, hi) = (s.min_per_cell, s.max_per_cell);
        let nominal = s.nominal_per_cell();
        let (seed, step) = (s.seed, self.step_count);

        // Decide per cell.
        let plan: Vec<(u32, u32)> = (0..nc)
            .into_par_iter()
            .map(|c| {
                let count = bins.count(c);
                if !s.reseed || count == 0 || self.solid_cell[c] {
                    return (0, 0);
                }
                if count > hi {
                    return (0, (count - hi) as u32);
                }
                if count >= lo || !self.interior(c, |o| bins.count(o) > 0) {
                    return (0, 0);
                }
                let (mut sum, mut cnt) = (0usize, 0usize);
                self.for_neighbours(c, |o| {
                    if !self.solid_cell[o] {
                        sum += bins.count(o);
                        cnt += 1;
                    }
                });
                if 4 * sum < 3 * nominal * cnt {
                    return (0, 0);
                }
                ((lo - count) as u32, 0)
            })
            .collect();
        let mut remove: Vec<u32> = plan.iter().map(|p| p.1).collect();
        let want_add: usize = plan.iter().map(|p| p.0 as usize).sum();
        let want_remove: usize = remove.iter().map(|&r| r as usize).sum();
        if want_add > want_remove {
            let mut crowded: Vec<(usize, usize)> = (0..nc)
                .filter(|&c| bins.count(c) - remove[c] as usize > nominal && !self.solid_cell[c])
                .map(|c| (bins.count(c) - remove[c] as usize, c))
                .collect();
            crowded.sort_unstable_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
            for &(_, c) in crowded.iter().take(want_add - want_remove) {
                remove[c] += 1;
            }
        }

        let mut pos = Vec::with_capacity(self.pos.len() + want_add);
        let mut vel = Vec::with_capacity(self.pos.len() + want_add);
        let mut ids = Vec::with_capacity(self.pos.len() + want_add);
        let (mut added, mut removed) = (0usize, 0usize);
        let u = self.u_prev.as_ref();
        let mut rank: Vec<(u64, u32)> = Vec::new();
        for c in 0..nc {
            let items = bins.items(c);
            let drop = remove[c] as usize;
            let mut push = |q: u32| {
                pos.push(self.pos[q as usize]);
                vel.push(self.vel[q as usize]);
                ids.push(self.ids[q as usize]);
            };
            if drop > 0 {
                // Keep the particles with the smallest hashes, in their original order.
                rank.clear();
                rank.extend(
                    items
                        .iter()
                        .map(|&q| (hash3(seed ^ 0xdead, self.ids[q as usize] as u64, step), q)),
                );
                rank.sort_unstable();
                let mut keep: Vec<u32> = rank[..items.len() - drop].iter().map(|r| r.1).collect();
                keep.sort_unstable(); // bins list particles in increasing index order
                for q in keep {
                    push(q);
                }
                removed += drop;
            } else {
                for &q in items {
                    push(q);
                }
            }
            let base = mac.cell_center(c) - Vec3::repeat(0.5 * mac.dx);
            for _ in 0..plan[c].0 {
                let id = self.next_id;
                self.next_id += 1;
                let h = hash3(seed ^ 0xbeef, id as u64, step);
                let p = base + Vec3::new(unit(h), unit(mix(h)), unit(mix(mix(h)))) * mac.dx;
                if !self.clear_of_solids(&p) {
                    continue;
                }
                let v = match u {
                    Some(u) => mac.sample_vec(u, &p),
                    None => Vec3::zeros(),
                };
                pos.push(p);
                vel.push(v);
                ids.push(id);
                added += 1;
            }
        }
        self.pos = pos;
        self.vel = vel;
        self.ids = ids;
        (added, removed)
    }
}
