//! What to simulate: the domain, the liquid's initial shapes, static solids, solver settings,
//! and the three built-in presets of `upres demo`.

use crate::obstacles::ObstacleSpec;
use crate::params::ParamError;
use crate::{Result, UpresError};
use std::fmt;
use std::str::FromStr;

/// Default resolution: cells along the longest axis of the domain.
pub const DEFAULT_RESOLUTION: usize = 48;
/// Default frame rate of the demo sequences.
pub const DEFAULT_FPS: f32 = 24.0;
/// Default number of frames of the demo sequences.
pub const DEFAULT_FRAMES: usize = 100;
/// Largest accepted resolution (cells along the longest axis).
pub const MAX_RESOLUTION: usize = 1024;
/// Largest accepted total cell count.
pub const MAX_CELLS: usize = 1 << 27;
/// Largest accepted particle count (estimated from the liquid's cells before seeding).
pub const MAX_PARTICLES: usize = 1 << 26;

/// An initial body of liquid (world units; velocities in world units per second).
#[derive(Clone, Debug, PartialEq)]
pub enum Liquid {
    /// Axis-aligned box of liquid.
    Box {
        /// The lowest corner.
        min: [f32; 3],
        /// The highest corner.
        max: [f32; 3],
        /// The initial velocity.
        velocity: [f32; 3],
    },
    /// Ball of liquid.
    Sphere {
        /// Its centre.
        center: [f32; 3],
        /// Its radius.
        radius: f32,
        /// The initial velocity.
        velocity: [f32; 3],
    },
}

impl Liquid {
    /// True when `p` lies inside the shape.
    pub fn contains(&self, p: [f32; 3]) -> bool {
        match self {
            Liquid::Box { min, max, .. } => (0..3).all(|a| p[a] >= min[a] && p[a] <= max[a]),
            Liquid::Sphere { center, radius, .. } => {
                (0..3).map(|a| (p[a] - center[a]).powi(2)).sum::<f32>() <= radius * radius
            }
        }
    }

    /// Initial velocity of the shape.
    pub fn velocity(&self) -> [f32; 3] {
        match self {
            Liquid::Box { velocity, .. } | Liquid::Sphere { velocity, .. } => *velocity,
        }
    }

    fn validate(&self) -> std::result::Result<(), String> {
        let finite = |a: &[f32; 3]| a.iter().all(|v| v.is_finite());
        match self {
            Liquid::Box { min, max, velocity } => {
                if !finite(min) || !finite(max) || !finite(velocity) {
                    return Err("liquid box corners and velocity must be finite".into());
                }
                if (0..3).any(|a| min[a] >= max[a]) {
                    return Err("liquid box min must be smaller than max on every axis".into());
                }
            }
            Liquid::Sphere {
                center,
                radius,
                velocity,
            } => {
                if !finite(center) || !finite(velocity) || !radius.is_finite() || *radius <= 0.0 {
                    return Err(
                        "liquid sphere needs a finite center and velocity and a radius > 0".into(),
                    );
                }
            }
        }
        Ok(())
    }
}

/// Numerical settings of the solver.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// FLIP share of the grid-to-particle update (1 = pure FLIP, 0 = pure PIC).
    pub flip_ratio: f32,
    /// CFL number: a step moves the fastest particle at most this many cells.
    pub cfl: f32,
    /// Gravity (world units per second²).
    pub gravity: [f32; 3],
    /// Particles seeded per cell and axis (2 → 8 per cell, the nominal density).
    pub seeds_per_axis: usize,
    /// Reseeding adds particles to interior fluid cells holding fewer than this many.
    pub min_per_cell: usize,
    /// Reseeding removes particles from cells holding more than this many.
    pub max_per_cell: usize,
    /// Keep the per-cell particle count within `[min_per_cell, max_per_cell]`.
    pub reseed: bool,
    /// Ghost-fluid free-surface condition (sub-cell surface position from a particle level
    /// set) instead of the plain marker-cell condition. Off by default: the particle level
    /// set is noisy at the cell scale (θ varies by ~0.1 along a flat surface), which drives
    /// spurious currents of ~0.1–0.3 √(gΔx) in a pool that should be at rest, while the
    /// marker-cell condition keeps it at rest to solver precision.
    pub ghost_fluid: bool,
    /// Volume-loss compensation strength κ ∈ [0, 1]: each step, cells whose particle density
    /// exceeds the nominal one are expanded by κ × the excess (positions only; 0 = off).
    pub density_correction: f32,
    /// PCG stopping criterion: `max|residual| ≤ tolerance · max|rhs|`.
    pub pcg_tolerance: f64,
    /// PCG iteration cap (a non-converged solve is logged and reported in the stats).
    pub pcg_max_iterations: usize,
    /// A frame taking more steps than this is an error (the simulation is blowing up).
    pub max_steps_per_frame: usize,
    /// Seed of the hash that jitters seeded particles and picks reseeding victims.
    pub seed: u64,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            flip_ratio: 0.95,
            cfl: 2.0,
            gravity: [0.0, -9.81, 0.0],
            seeds_per_axis: 2,
            min_per_cell: 4,
            max_per_cell: 16,
            reseed: true,
            ghost_fluid: false,
            density_correction: 1.0,
            pcg_tolerance: 1e-6,
            pcg_max_iterations: 1000,
            max_steps_per_frame: 400,
            seed: 0x5eed,
        }
    }
}

impl Settings {
    /// Nominal particles per cell (`seeds_per_axis³`).
    pub fn nominal_per_cell(&self) -> usize {
        self.seeds_per_axis.pow(3)
    }

    fn validate(&self) -> Result<()> {
        let bad = |name: &str, reason: String| -> Result<()> {
            Err(UpresError::Param(ParamError {
                name: format!("sim.{name}"),
                reason,
            }))
        };
        let f = self.flip_ratio;
        if !(f.is_finite() && (0.0..=1.0).contains(&f)) {
            return bad("flip_ratio", format!("must be within [0, 1], got {f}"));
        }
        let c = self.cfl;
        if !(c.is_finite() && c > 0.0 && c <= 8.0) {
            return bad("cfl", format!("must be within (0, 8], got {c}"));
        }
        if self.gravity.iter().any(|g| !g.is_finite() || g.abs() > 1e6) {
            return bad(
                "gravity",
                format!("must be finite and below 1e6, got {:?}", self.gravity),
            );
        }
        if !(1..=4).contains(&self.seeds_per_axis) {
            return bad(
                "seeds_per_axis",
                format!("must be within 1..=4, got {}", self.seeds_per_axis),
            );
        }
        let nom = self.nominal_per_cell();
        if self.min_per_cell > nom {
            return bad(
                "min_per_cell",
                format!(
                    "must not exceed the nominal {nom} particles per cell, got {}",
                    self.min_per_cell
                ),
            );
        }
        if self.max_per_cell < nom {
            return bad(
                "max_per_cell",
                format!(
                    "must be at least the nominal {nom} particles per cell, got {}",
                    self.max_per_cell
                ),
            );
        }
        let k = self.density_correction;
        if !(k.is_finite() && (0.0..=1.0).contains(&k)) {
            return bad(
                "density_correction",
                format!("must be within [0, 1], got {k}"),
            );
        }
        let t = self.pcg_tolerance;
        if !(t.is_finite() && t > 0.0 && t < 1.0) {
            return bad("pcg_tolerance", format!("must be within (0, 1), got {t}"));
        }
        if self.pcg_max_iterations == 0 {
            return bad("pcg_max_iterations", "must be at least 1".into());
        }
        if self.max_steps_per_frame == 0 {
            return bad("max_steps_per_frame", "must be at least 1".into());
        }
        Ok(())
    }
}

/// A complete scene: domain box (its six faces are free-slip walls), resolution, liquid,
/// static solids and settings.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneSpec {
    /// Domain minimum corner (world units).
    pub domain_min: [f32; 3],
    /// Domain maximum corner; the grid rounds each extent to whole cells.
    pub domain_max: [f32; 3],
    /// Cells along the longest axis of the domain (cell size = longest extent / resolution).
    pub resolution: usize,
    /// Initial liquid (the union of the shapes).
    pub liquid: Vec<Liquid>,
    /// Static solids inside the domain: only `Box` and `Sphere` obstacles.
    pub solids: Vec<ObstacleSpec>,
    /// Numerical settings.
    pub settings: Settings,
}

/// The built-in scenes of `upres demo --scene`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Preset {
    /// Two balls of liquid falling, one after the other, into a shallow pool.
    DoubleDrop,
    /// A column of liquid in a corner of the box collapses, hits a block and sloshes.
    DamBreak,
    /// A ball of liquid dropping into a deep pool.
    PoolDrop,
}

impl Preset {
    /// Every preset, in the order the demo lists them.
    pub const ALL: [Preset; 3] = [Preset::DoubleDrop, Preset::DamBreak, Preset::PoolDrop];

    /// The command-line name (`double-drop`, `dam-break`, `pool-drop`).
    pub fn name(self) -> &'static str {
        match self {
            Preset::DoubleDrop => "double-drop",
            Preset::DamBreak => "dam-break",
            Preset::PoolDrop => "pool-drop",
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = UpresError;
    fn from_str(s: &str) -> Result<Preset> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                UpresError::Param(ParamError {
                    name: "scene".into(),
                    reason: format!(
                        "unknown scene `{s}`, expected one of: {}",
                        Preset::ALL.map(|p| p.name()).join(", ")
                    ),
                })
            })
    }
}

const ZERO: [f32; 3] = [0.0; 3];

impl SceneSpec {
    /// A preset at `resolution` cells along the longest axis (1 world unit = 1 m, gravity
    /// 9.81 m/s²; [`DEFAULT_RESOLUTION`] gives the demo's size). Particle counts at 48:
    /// double-drop ≈ 85k, dam-break ≈ 85k, pool-drop ≈ 130k; they scale with resolution³.
    pub fn preset(preset: Preset, resolution: usize) -> SceneSpec {
        let (domain_max, liquid, solids) = match preset {
            Preset::DoubleDrop => (
                [1.0, 0.75, 1.0],
                vec![
                    Liquid::Box {
                        min: ZERO,
                        max: [1.0, 0.1, 1.0],
                        velocity: ZERO,
                    },
                    Liquid::Sphere {
                        center: [0.32, 0.4, 0.38],
                        radius: 0.11,
                        velocity: ZERO,
                    },
                    Liquid::Sphere {
                        center: [0.66, 0.6, 0.62],
                        radius: 0.11,
                        velocity: ZERO,
                    },
                ],
                vec![],
            ),
            Preset::DamBreak => (
                [1.0, 0.75, 1.0],
                vec![Liquid::Box {
                    min: ZERO,
                    max: [0.4, 0.6, 0.4],
                    velocity: ZERO,
                }],
                vec![ObstacleSpec::Box {
                    min: [0.6, 0.0, 0.6],
                    max: [0.75, 0.125, 0.75],
                }],
            ),
            Preset::PoolDrop => (
                [1.0, 0.75, 0.625],
                vec![
                    Liquid::Box {
                        min: ZERO,
                        max: [1.0, 0.25, 0.625],
                        velocity: ZERO,
                    },
                    Liquid::Sphere {
                        center: [0.5, 0.55, 0.3125],
                        radius: 0.1,
                        velocity: [0.0, -1.0, 0.0],
                    },
                ],
                vec![],
            ),
        };
        SceneSpec {
            domain_min: ZERO,
            domain_max,
            resolution,
            liquid,
            solids,
            settings: Settings::default(),
        }
    }

    /// Checks everything and returns the grid: cell size and cells per axis.
    pub(crate) fn validate(&self) -> Result<(f32, [usize; 3])> {
        let bad = |name: &str, reason: String| {
            UpresError::Param(ParamError {
                name: format!("sim.{name}"),
                reason,
            })
        };
        self.settings.validate()?;
        let (lo, hi) = (self.domain_min, self.domain_max);
        if lo.iter().chain(hi.iter()).any(|v| !v.is_finite()) {
            return Err(bad("domain", "corners must be finite".into()));
        }
        if (0..3).any(|a| lo[a] >= hi[a]) {
            return Err(bad(
                "domain",
                format!("min {lo:?} must be smaller than max {hi:?} on every axis"),
            ));
        }
        let r = self.resolution;
        if !(4..=MAX_RESOLUTION).contains(&r) {
            return Err(bad(
                "resolution",
                format!("must be within 4..={MAX_RESOLUTION} cells, got {r}"),
            ));
        }
        let ext: Vec<f32> = (0..3).map(|a| hi[a] - lo[a]).collect();
        let longest = ext.iter().cloned().fold(0.0, f32::max);
        let dx = longest / r as f32;
        let mut n = [0usize; 3];
        for a in 0..3 {
            n[a] = (ext[a] / dx).round() as usize;
            if n[a] < 4 {
                return Err(bad(
                    "resolution",
                    format!(
                        "axis {} of the domain gets {} cells at resolution {r}; need at least 4 \
                         (raise the resolution or thicken the domain)",
                        ["x", "y", "z"][a],
                        n[a]
                    ),
                ));
            }
        }
        let cells = n[0] as u128 * n[1] as u128 * n[2] as u128;
        if cells > MAX_CELLS as u128 {
            return Err(bad(
                "resolution",
                format!("{n:?} = {cells} cells exceeds the limit of {MAX_CELLS}"),
            ));
        }
        if self.liquid.is_empty() {
            return Err(bad("liquid", "the scene has no liquid".into()));
        }
        for (i, l) in self.liquid.iter().enumerate() {
            l.validate().map_err(|e| bad(&format!("liquid[{i}]"), e))?;
        }
        for (i, s) in self.solids.iter().enumerate() {
            let name = format!("solids[{i}]");
            match s {
                ObstacleSpec::Box { .. } | ObstacleSpec::Sphere { .. } => {}
                _ => {
                    return Err(bad(
                        &name,
                        "only box and sphere solids are supported inside the domain".into(),
                    ))
                }
            }
            s.validate().map_err(|e| bad(&name, e))?;
        }
        Ok((dx, n))
    }
}
