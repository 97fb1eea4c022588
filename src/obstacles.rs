//! Obstacles (§3.5): signed distance fields and the ghost points they induce.
//!
//! Convention: `s(x) > 0` in the free space where the liquid may be, `s(x) < 0` inside the
//! solid, `∇s` unit and pointing out of the solid. The ghost of a point `y` is its mirror
//! image `y − 2 s(y) ∇s(y)`; its normal is mirrored the same way and it carries the wave value
//! of its source (a Neumann condition: waves reflect).

use crate::math::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// A solid described by a signed distance field. Implement this to plug in any collider.
pub trait Sdf: Send + Sync {
    /// Signed distance at `p` (positive in free space) and the unit gradient there.
    fn eval(&self, p: &Vec3) -> (f32, Vec3);

    /// The signed distances at many points, `out[i] = eval(&p[i]).0` bit for bit (one call
    /// per batch instead of one per point: implement it where a loop of its own is cheaper).
    fn distances(&self, p: &[Vec3], out: &mut [f32]) {
        for (o, q) in out.iter_mut().zip(p) {
            *o = self.eval(q).0;
        }
    }

    /// Distances at or below this are a clamp, not a distance (the inside of a narrow-band
    /// grid, where the true distance is only known to be deeper); exact fields have none.
    fn floor(&self) -> f32 {
        f32::NEG_INFINITY
    }
}

/// Points per batch of [`Sdf::distances`] in the passes over every point.
const BATCH: usize = 1024;

/// Analytic obstacles as written in parameter files (`type = "plane"` …).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ObstacleSpec {
    /// Half-space solid; `normal` points from the solid into the liquid.
    Plane {
        /// A point of the boundary plane.
        point: [f32; 3],
        /// The plane's normal, from the solid into the liquid.
        normal: [f32; 3],
    },
    /// Solid sphere.
    Sphere {
        /// Its centre.
        center: [f32; 3],
        /// Its radius.
        radius: f32,
    },
    /// Solid axis-aligned box.
    Box {
        /// The lowest corner.
        min: [f32; 3],
        /// The highest corner.
        max: [f32; 3],
    },
    /// The liquid is inside this axis-aligned box: its six faces are walls.
    Domain {
        /// The lowest corner.
        min: [f32; 3],
        /// The highest corner.
        max: [f32; 3],
    },
}

/// Solids given as signed distance objects (VDB colliders, host SDFs) rather than specs:
/// shared, compared by identity.
#[derive(Clone, Default)]
pub struct Solids(pub Vec<Arc<dyn Sdf>>);

impl std::fmt::Debug for Solids {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Solids({} SDFs)", self.0.len())
    }
}

impl PartialEq for Solids {
    fn eq(&self, other: &Solids) -> bool {
        self.0.len() == other.0.len() && self.0.iter().zip(&other.0).all(|(a, b)| Arc::ptr_eq(a, b))
    }
}

fn v3(a: [f32; 3]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

fn finite3(a: &[f32; 3]) -> bool {
    a.iter().all(|x| x.is_finite())
}

impl ObstacleSpec {
    /// Checks the numbers (finite, positive sizes, non-zero normal).
    pub fn validate(&self) -> Result<(), String> {
        match self {
            ObstacleSpec::Plane { point, normal } => {
                if !finite3(point) || !finite3(normal) {
                    return Err("plane point and normal must be finite".into());
                }
                if v3(*normal).norm() < 1e-12 {
                    return Err("plane normal must not be zero".into());
                }
            }
            ObstacleSpec::Sphere { center, radius } => {
                if !finite3(center) || !radius.is_finite() || *radius <= 0.0 {
                    return Err("sphere needs a finite center and a radius > 0".into());
                }
            }
            ObstacleSpec::Box { min, max } | ObstacleSpec::Domain { min, max } => {
                if !finite3(min) || !finite3(max) {
                    return Err("box corners must be finite".into());
                }
                if (0..3).any(|k| min[k] >= max[k]) {
                    return Err("box min must be smaller than max on every axis".into());
                }
            }
        }
        Ok(())
    }

    /// The SDFs of this obstacle (a domain box gives its six walls, each mirrored separately).
    pub fn build(&self) -> Vec<Arc<dyn Sdf>> {
        match self {
            ObstacleSpec::Plane { point, normal } => {
                vec![Arc::new(Plane::new(v3(*point), v3(*normal)))]
            }
            ObstacleSpec::Sphere { center, radius } => vec![Arc::new(SphereSolid {
                center: v3(*center),
                radius: *radius,
            })],
            ObstacleSpec::Box { min, max } => vec![Arc::new(BoxSolid {
                min: v3(*min),
                max: v3(*max),
            })],
            ObstacleSpec::Domain { min, max } => {
                let mut v: Vec<Arc<dyn Sdf>> = Vec::new();
                for k in 0..3 {
                    let mut n = Vec3::zeros();
                    n[k] = 1.0;
                    v.push(Arc::new(Plane::new(v3(*min), n)));
                    v.push(Arc::new(Plane::new(v3(*max), -n)));
                }
                v
            }
        }
    }
}

/// Half-space solid behind a plane.
#[derive(Clone, Debug)]
pub struct Plane {
    point: Vec3,
    normal: Vec3,
}

impl Plane {
    /// `normal` points into the free space (it is normalized here).
    pub fn new(point: Vec3, normal: Vec3) -> Plane {
        Plane {
            point,
            normal: normal.normalize(),
        }
    }

    #[inline(always)]
    fn distance(&self, p: &Vec3) -> f32 {
        (p - self.point).dot(&self.normal)
    }
}

impl Sdf for Plane {
    fn eval(&self, p: &Vec3) -> (f32, Vec3) {
        (self.distance(p), self.normal)
    }

    fn distances(&self, p: &[Vec3], out: &mut [f32]) {
        for (o, q) in out.iter_mut().zip(p) {
            *o = self.distance(q);
        }
    }
}

/// Solid sphere.
#[derive(Clone, Debug)]
pub struct SphereSolid {
    /// Its centre.
    pub center: Vec3,
    /// Its radius.
    pub radius: f32,
}

impl Sdf for SphereSolid {
    fn eval(&self, p: &Vec3) -> (f32, Vec3) {
        let d = p - self.center;
        let n = d.norm();
        let g = if n > 1e-20 { d / n } else { Vec3::y() };
        (n - self.radius, g)
    }
}

/// Solid axis-aligned box.
#[derive(Clone, Debug)]
pub struct BoxSolid {
    /// The lowest corner.
    pub min: Vec3,
    /// The highest corner.
    pub max: Vec3,
}

impl Sdf for BoxSolid {
    fn eval(&self, p: &Vec3) -> (f32, Vec3) {
        let c = (self.min + self.max) * 0.5;
        let h = (self.max - self.min) * 0.5;
        let q = (p - c).abs() - h;
        let sign = Vec3::new(
            (p.x - c.x).signum(),
            (p.y - c.y).signum(),
            (p.z - c.z).signum(),
        );
        let outside = q.map(|v| v.max(0.0));
        let on = outside.norm();
        if on > 0.0 {
            let g = outside.component_mul(&sign) / on;
            (on, g)
        } else {
            // Inside: distance to the nearest face.
            let (mut k, mut best) = (0, q.x);
            for (i, &v) in q.iter().enumerate() {
                if v > best {
                    best = v;
                    k = i;
                }
            }
            let mut g = Vec3::zeros();
            g[k] = sign[k];
            (best, g)
        }
    }
}

/// A dense signed distance grid (trilinear samples, central-difference gradient). Outside the
/// grid the solid is considered absent (large positive distance). A narrow band's clamped
/// values are "far" (outside) or "deep" (inside), not distances: the band must hold the
/// distance as far as the engine and the level set ask ([`crate::Resolved::solid_reach`],
/// [`crate::levelset::LevelSetSettings::solid_reach`]), or the solid gets no mirror images
/// there.
#[derive(Clone, Debug)]
pub struct GridSdf {
    origin: Vec3,
    voxel: f32,
    dims: [usize; 3],
    values: Vec<f32>,
    /// The lowest sample: a narrow band's inside value when its inside is wider than the band.
    lowest: f32,
    /// The highest sample: a narrow band's outside value (its background).
    highest: f32,
}

impl GridSdf {
    /// `values[x + dims[0]*(y + dims[1]*z)]` sampled at `origin + voxel*(x,y,z)`.
    pub fn new(
        origin: Vec3,
        voxel: f32,
        dims: [usize; 3],
        values: Vec<f32>,
    ) -> Result<GridSdf, String> {
        if !(voxel.is_finite() && voxel > 0.0) {
            return Err(format!("SDF voxel size must be > 0, got {voxel}"));
        }
        if origin.iter().any(|v| !v.is_finite()) {
            return Err("SDF origin must be finite".into());
        }
        if dims.iter().any(|&d| d < 2) {
            return Err("SDF grid needs at least 2 samples per axis".into());
        }
        let n = dims[0]
            .checked_mul(dims[1])
            .and_then(|v| v.checked_mul(dims[2]))
            .ok_or("SDF grid dimensions overflow")?;
        if values.len() != n {
            return Err(format!(
                "SDF grid has {} values, dims need {n}",
                values.len()
            ));
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(format!("SDF value {i} is not finite"));
        }
        let lowest = values.iter().copied().fold(f32::INFINITY, f32::min);
        let highest = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        Ok(GridSdf {
            origin,
            voxel,
            dims,
            values,
            lowest,
            highest,
        })
    }

    fn at(&self, x: usize, y: usize, z: usize) -> f32 {
        self.values[x + self.dims[0] * (y + self.dims[1] * z)]
    }

    /// With a narrow band's outside (its samples at the background, `highest`, closer than
    /// `reach`): that outside continued as distances across the grid by fast sweeping (Zhao
    /// 2005, first-order upwind updates in the eight sweep orders). A volume converted from a
    /// narrow-band VDB (3 voxels) holds its distance only that far, while the engine asks it
    /// out to `reach`. A grid that already holds it, or whose largest value is at under 1% of
    /// its samples (a distance field's far corner), is returned unchanged.
    pub fn widened(mut self, reach: f32) -> GridSdf {
        if !(self.highest > 0.0 && self.highest < reach) {
            return self;
        }
        let far = self.highest - 1e-5 * self.highest;
        let unknown: Vec<bool> = self.values.iter().map(|&v| v >= far).collect();
        // A distance field reaches its largest value at a few far samples; a clamped band at
        // every sample beyond it (most of a converted volume).
        if unknown.iter().filter(|&&k| k).count() * 100 < unknown.len() {
            return self;
        }
        let [nx, ny, nz] = self.dims;
        let h = self.voxel;
        let mut u: Vec<f32> = self
            .values
            .iter()
            .zip(&unknown)
            .map(|(&v, &k)| if k { f32::INFINITY } else { v.max(0.0) })
            .collect();
        let idx = |x: usize, y: usize, z: usize| x + nx * (y + ny * z);
        // One round of the eight orders settles a distance field (a second one changes the
        // test sphere's largest error, 0.31 voxel, by nothing).
        for order in 0..8 {
            let axis = |n: usize, rev: bool| -> Vec<usize> {
                if rev {
                    (0..n).rev().collect()
                } else {
                    (0..n).collect()
                }
            };
            let (xs, ys, zs) = (
                axis(nx, order & 1 == 1),
                axis(ny, order & 2 == 2),
                axis(nz, order & 4 == 4),
            );
            for &z in &zs {
                for &y in &ys {
                    for &x in &xs {
                        let i = idx(x, y, z);
                        if !unknown[i] {
                            continue;
                        }
                        // The smaller neighbour along each axis (none beyond the grid).
                        let (at, strides) = ([x, y, z], [1, nx, nx * ny]);
                        let mut d: [f32; 3] = std::array::from_fn(|a| {
                            let lo = if at[a] > 0 {
                                u[i - strides[a]]
                            } else {
                                f32::INFINITY
                            };
                            let hi = if at[a] + 1 < self.dims[a] {
                                u[i + strides[a]]
                            } else {
                                f32::INFINITY
                            };
                            lo.min(hi)
                        });
                        d.sort_by(f32::total_cmp);
                        let v = eikonal(d, h);
                        if v < u[i] {
                            u[i] = v;
                        }
                    }
                }
            }
        }
        for (i, k) in unknown.iter().enumerate() {
            if *k && u[i].is_finite() {
                self.values[i] = u[i].max(self.values[i]);
            }
        }
        self.highest = self
            .values
            .iter()
            .copied()
            .fold(f32::NEG_INFINITY, f32::max);
        self
    }

    fn sample(&self, p: &Vec3) -> Option<f32> {
        let g = (p - self.origin) / self.voxel;
        let mut i = [0usize; 3];
        let mut f = [0f32; 3];
        for k in 0..3 {
            let max = (self.dims[k] - 1) as f32;
            if !(g[k] >= 0.0 && g[k] <= max) {
                return None;
            }
            let fl = g[k].floor().min(max - 1.0);
            i[k] = fl as usize;
            f[k] = g[k] - fl;
        }
        let mut v = 0.0;
        for dz in 0..2 {
            for dy in 0..2 {
                for dx in 0..2 {
                    let w = (if dx == 1 { f[0] } else { 1.0 - f[0] })
                        * (if dy == 1 { f[1] } else { 1.0 - f[1] })
                        * (if dz == 1 { f[2] } else { 1.0 - f[2] });
                    v += w * self.at(i[0] + dx, i[1] + dy, i[2] + dz);
                }
            }
        }
        Some(v)
    }
}

/// The upwind solution of |∇u| = 1 at a voxel from its neighbours' smallest values per axis
/// (sorted ascending), voxel `h`: the largest number of axes that give a consistent value.
fn eikonal(d: [f32; 3], h: f32) -> f32 {
    let [a, b, c] = d;
    let one = a + h;
    if one <= b {
        return one;
    }
    let two = 0.5 * (a + b + (2.0 * h * h - (a - b) * (a - b)).sqrt());
    if two <= c {
        return two;
    }
    let s = a + b + c;
    let q = s * s - 3.0 * (a * a + b * b + c * c - h * h);
    (s + q.max(0.0).sqrt()) / 3.0
}

impl Sdf for GridSdf {
    fn eval(&self, p: &Vec3) -> (f32, Vec3) {
        let Some(s) = self.sample(p) else {
            return (f32::MAX, Vec3::y());
        };
        // At the highest sample (a narrow band's background outside it) the distance is only
        // known to be at least that, and the field is flat: as outside the grid, the solid is
        // far. (Taken as a distance, its flat field would be a solid surface there, with a
        // made-up normal, for every point in the grid's box.)
        if s > 0.0 && s >= self.highest - 1e-5 * self.highest {
            return (f32::MAX, Vec3::y());
        }
        let h = self.voxel * 0.5;
        let mut g = Vec3::zeros();
        for k in 0..3 {
            let mut a = *p;
            let mut b = *p;
            a[k] += h;
            b[k] -= h;
            let sa = self.sample(&a).unwrap_or(s);
            let sb = self.sample(&b).unwrap_or(s);
            g[k] = sa - sb;
        }
        let n = g.norm();
        let g = if n > 1e-20 { g / n } else { Vec3::y() };
        (s, g)
    }

    fn floor(&self) -> f32 {
        // (Interpolating equal samples may round by an ulp.)
        self.lowest + 1e-5 * self.lowest.abs()
    }
}

/// The set of obstacles active for a frame.
#[derive(Default, Clone)]
pub(crate) struct Obstacles {
    pub(crate) sdfs: Vec<Arc<dyn Sdf>>,
}

impl Obstacles {
    /// From parameter-file specs.
    pub(crate) fn from_specs(specs: &[ObstacleSpec]) -> Obstacles {
        Obstacles {
            sdfs: specs.iter().flat_map(|s| s.build()).collect(),
        }
    }

    /// From parameter-file specs and SDF solids (a frame's colliders).
    pub(crate) fn with_solids(specs: &[ObstacleSpec], solids: &Solids) -> Obstacles {
        let mut o = Obstacles::from_specs(specs);
        o.sdfs.extend(solids.0.iter().cloned());
        o
    }

    /// True when there is no obstacle.
    pub(crate) fn is_empty(&self) -> bool {
        self.sdfs.is_empty()
    }

    /// Smallest signed distance over all obstacles (`f32::MAX` with none).
    pub(crate) fn min_distance(&self, p: &Vec3) -> f32 {
        self.sdfs
            .iter()
            .map(|s| s.eval(p).0)
            .fold(f32::MAX, f32::min)
    }

    /// Into `out`, the indices of the obstacles whose distance can fall below `below` within
    /// `r` of `p`, and returns [`Obstacles::min_distance`] at `p`. The fields change by at
    /// most √3 per unit moved (a trilinear grid of distances; 1 for the analytic solids),
    /// so within `r` the others stay at `below` or more. A grid that says "far" (beyond its
    /// band, by an unknown distance) is always among them.
    pub(crate) fn near_into(&self, p: &Vec3, r: f32, below: f32, out: &mut Vec<u32>) -> f32 {
        out.clear();
        let mut m = f32::MAX;
        for (i, s) in self.sdfs.iter().enumerate() {
            let d = s.eval(p).0;
            m = m.min(d);
            if d == f32::MAX || d - 1.75 * r < below {
                out.push(i as u32);
            }
        }
        m
    }

    /// The smallest signed distance over the obstacles `among` (indices; `f32::MAX` with
    /// none), but −∞ inside a solid whose field is at its floor ([`Sdf::floor`]: deep inside
    /// a narrow-band grid, by an unknown distance).
    pub(crate) fn min_distance_or_deep_among(&self, among: &[u32], p: &Vec3) -> f32 {
        let mut m = f32::MAX;
        for &i in among {
            let s = &self.sdfs[i as usize];
            let d = s.eval(p).0;
            if d < 0.0 && d <= s.floor() {
                return f32::NEG_INFINITY;
            }
            m = m.min(d);
        }
        m
    }

    /// [`Obstacles::min_distance`] at every point (in batches, in parallel).
    pub(crate) fn min_distances(&self, pos: &[Vec3]) -> Vec<f32> {
        let mut out = vec![f32::MAX; pos.len()];
        if self.sdfs.is_empty() {
            return out;
        }
        out.par_chunks_mut(BATCH)
            .zip(pos.par_chunks(BATCH))
            .for_each_init(
                || vec![0.0f32; BATCH],
                |buf, (o, p)| {
                    let buf = &mut buf[..p.len()];
                    for sdf in &self.sdfs {
                        sdf.distances(p, buf);
                        for (m, &d) in o.iter_mut().zip(buf.iter()) {
                            *m = m.min(d);
                        }
                    }
                },
            );
        out
    }

    /// Ghosts of the given points within `radius` of each obstacle: (source index,
    /// mirrored position, mirrored normal). Order: obstacle by obstacle, source order.
    #[cfg(test)]
    pub(crate) fn ghosts(&self, pos: &[Vec3], nrm: &[Vec3], radius: f32) -> Vec<(u32, Vec3, Vec3)> {
        self.mirrors(pos, radius)
            .into_iter()
            .map(|(i, s, g)| {
                let (p, n) = (pos[i as usize], nrm[i as usize]);
                (i, mirror_point(&p, s, &g), mirror_normal(&n, &g))
            })
            .collect()
    }

    /// The mirrors behind [`Obstacles::ghosts`]: (source index, signed distance, unit
    /// gradient of the obstacle there), in the same order.
    ///
    /// One parallel pass flags, per point, the obstacles (the first 64) it is near; the
    /// mirrors are then made from the flagged points only (a few percent of a surface: most
    /// are far from every wall), evaluating those obstacles again (the same values).
    pub(crate) fn mirrors(&self, pos: &[Vec3], radius: f32) -> Vec<(u32, f32, Vec3)> {
        let near = |s: f32| s >= 0.0 && s < radius;
        let masked = self.sdfs.len().min(64);
        let flagged: Vec<(u32, u64)> = if masked == 0 {
            Vec::new()
        } else {
            let chunks: Vec<Vec<(u32, u64)>> = pos
                .par_chunks(BATCH)
                .enumerate()
                .map_init(
                    || (vec![0.0f32; BATCH], vec![0u64; BATCH]),
                    |(buf, bits), (c, p)| {
                        let (buf, bits) = (&mut buf[..p.len()], &mut bits[..p.len()]);
                        bits.fill(0);
                        for (k, sdf) in self.sdfs[..masked].iter().enumerate() {
                            sdf.distances(p, buf);
                            for (b, &s) in bits.iter_mut().zip(buf.iter()) {
                                *b |= (near(s) as u64) << k;
                            }
                        }
                        let base = (c * BATCH) as u32;
                        bits.iter()
                            .enumerate()
                            .filter(|&(_, &m)| m != 0)
                            .map(|(i, &m)| (base + i as u32, m))
                            .collect()
                    },
                )
                .collect();
            chunks.concat()
        };
        let mut out = Vec::new();
        for (k, sdf) in self.sdfs.iter().enumerate() {
            if k < masked {
                let mirrored: Vec<(u32, f32, Vec3)> = flagged
                    .par_iter()
                    .with_min_len(1024)
                    .filter(|&&(_, m)| m >> k & 1 == 1)
                    .map(|&(i, _)| {
                        let (s, g) = sdf.eval(&pos[i as usize]);
                        (i, s, g)
                    })
                    .collect();
                out.extend(mirrored);
            } else {
                let mirrored: Vec<(u32, f32, Vec3)> = pos
                    .par_iter()
                    .enumerate()
                    .filter_map(|(i, p)| {
                        let (s, g) = sdf.eval(p);
                        near(s).then_some((i as u32, s, g))
                    })
                    .collect();
                out.extend(mirrored);
            }
        }
        out
    }
}

/// The point `p`, at signed distance `s` of a wall of unit gradient `g`, mirrored behind it.
#[inline]
pub(crate) fn mirror_point(p: &Vec3, s: f32, g: &Vec3) -> Vec3 {
    p - g * (2.0 * s)
}

/// A normal `n` mirrored at a wall of unit gradient `g`.
#[inline]
pub(crate) fn mirror_normal(n: &Vec3, g: &Vec3) -> Vec3 {
    n - g * (2.0 * n.dot(g))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_sphere_box_signs() {
        let p = Plane::new(Vec3::zeros(), Vec3::new(0.0, 2.0, 0.0));
        assert_eq!(p.eval(&Vec3::new(1.0, 0.5, 3.0)).0, 0.5);
        let s = SphereSolid {
            center: Vec3::zeros(),
            radius: 1.0,
        };
        assert!((s.eval(&Vec3::new(2.0, 0.0, 0.0)).0 - 1.0).abs() < 1e-6);
        assert!(s.eval(&Vec3::new(0.5, 0.0, 0.0)).0 < 0.0);
        let b = BoxSolid {
            min: Vec3::repeat(-1.0),
            max: Vec3::repeat(1.0),
        };
        let (d, g) = b.eval(&Vec3::new(3.0, 0.0, 0.0));
        assert!((d - 2.0).abs() < 1e-6 && (g - Vec3::x()).norm() < 1e-6);
        let (d, g) = b.eval(&Vec3::new(0.0, 0.8, 0.0));
        assert!((d + 0.2).abs() < 1e-6 && (g - Vec3::y()).norm() < 1e-6);
    }

    #[test]
    fn domain_walls_and_ghosts() {
        let o = Obstacles::from_specs(&[ObstacleSpec::Domain {
            min: [0.0; 3],
            max: [1.0; 3],
        }]);
        assert_eq!(o.sdfs.len(), 6);
        assert!((o.min_distance(&Vec3::new(0.1, 0.5, 0.5)) - 0.1).abs() < 1e-6);
        let g = o.ghosts(
            &[Vec3::new(0.1, 0.5, 0.5)],
            &[Vec3::new(-1.0, 0.0, 0.0)],
            0.2,
        );
        assert_eq!(g.len(), 1);
        assert!((g[0].1 - Vec3::new(-0.1, 0.5, 0.5)).norm() < 1e-6);
        assert!((g[0].2 - Vec3::new(1.0, 0.0, 0.0)).norm() < 1e-6);
    }

    #[test]
    fn ghosts_match_one_pass_per_obstacle() {
        // 70 planes (past the 64 of the near mask) and points on both sides of them.
        let planes: Vec<Arc<dyn Sdf>> = (0..70)
            .map(|k| {
                let t = k as f32 * 0.9;
                let n = Vec3::new(t.sin(), (t * 1.7).cos(), 0.3 + (t * 0.3).sin());
                Arc::new(Plane::new(Vec3::repeat(0.02 * k as f32), n)) as Arc<dyn Sdf>
            })
            .collect();
        let o = Obstacles { sdfs: planes };
        let pos: Vec<Vec3> = (0..3000)
            .map(|i| {
                let t = i as f32 * 0.37;
                Vec3::new(t.sin(), (t * 0.61).cos(), (t * 1.3).sin()) * 1.5
            })
            .collect();
        let nrm: Vec<Vec3> = pos.iter().map(|p| p.normalize()).collect();
        let radius = 0.3;
        let mut expected = Vec::new();
        for sdf in &o.sdfs {
            for (i, (p, n)) in pos.iter().zip(&nrm).enumerate() {
                let (s, g) = sdf.eval(p);
                if s >= 0.0 && s < radius {
                    expected.push((i as u32, p - g * (2.0 * s), n - g * (2.0 * n.dot(&g))));
                }
            }
        }
        let got = o.ghosts(&pos, &nrm, radius);
        assert!(expected.len() > 10_000, "{}", expected.len());
        assert_eq!(got, expected);
    }

    /// The batched distances are the per-point ones bit for bit, over every kind of solid
    /// and across batches.
    #[test]
    fn batched_distances_are_the_pointwise_ones() {
        let o = Obstacles::from_specs(&[
            ObstacleSpec::Domain {
                min: [-1.0; 3],
                max: [1.0; 3],
            },
            ObstacleSpec::Sphere {
                center: [0.2, 0.1, 0.0],
                radius: 0.3,
            },
            ObstacleSpec::Box {
                min: [-0.5, -0.9, -0.2],
                max: [0.1, -0.4, 0.3],
            },
        ]);
        let pos: Vec<Vec3> = (0..2 * BATCH + 77)
            .map(|i| {
                let t = i as f32 * 0.37;
                Vec3::new(t.sin(), (t * 0.61).cos(), (t * 1.3).sin()) * 1.2
            })
            .collect();
        let min = o.min_distances(&pos);
        for (p, m) in pos.iter().zip(&min) {
            assert_eq!(m.to_bits(), o.min_distance(p).to_bits(), "{p:?}");
        }
        let mut out = vec![0.0; pos.len()];
        for sdf in &o.sdfs {
            sdf.distances(&pos, &mut out);
            for (p, d) in pos.iter().zip(&out) {
                assert_eq!(d.to_bits(), sdf.eval(p).0.to_bits());
            }
        }
        assert!(min.iter().any(|&m| m < 0.0) && min.iter().any(|&m| m > 0.0));
        assert!(Obstacles::default()
            .min_distances(&pos)
            .iter()
            .all(|&m| m == f32::MAX));
    }

    #[test]
    fn grid_sdf_matches_plane() {
        let dims = [8, 8, 8];
        let mut vals = Vec::new();
        for _z in 0..8 {
            for y in 0..8 {
                for _x in 0..8 {
                    vals.push(y as f32 * 0.1 - 0.3);
                }
            }
        }
        let g = GridSdf::new(Vec3::zeros(), 0.1, dims, vals).unwrap();
        let (d, n) = g.eval(&Vec3::new(0.35, 0.42, 0.31));
        assert!((d - 0.12).abs() < 1e-5, "{d}");
        assert!((n - Vec3::y()).norm() < 1e-4);
        assert_eq!(g.eval(&Vec3::new(5.0, 0.0, 0.0)).0, f32::MAX);
        assert!(GridSdf::new(Vec3::zeros(), 0.1, dims, vec![0.0; 3]).is_err());
    }

    /// A narrow band (a floor at y = 0.3, values clamped to ±0.2 as a VDB's background):
    /// in the band the distance, beyond its outside the solid is far (no surface with a
    /// made-up normal there), beyond its inside the field is at its floor.
    #[test]
    fn a_narrow_band_grid_is_far_beyond_its_band() {
        let dims = [8, 12, 8];
        let mut vals = Vec::new();
        for _z in 0..8 {
            for y in 0..12 {
                for _x in 0..8 {
                    vals.push((y as f32 * 0.1 - 0.3).clamp(-0.2, 0.2));
                }
            }
        }
        let g = GridSdf::new(Vec3::zeros(), 0.1, dims, vals).unwrap();
        assert!((g.eval(&Vec3::new(0.3, 0.42, 0.3)).0 - 0.12).abs() < 1e-5);
        assert_eq!(g.eval(&Vec3::new(0.3, 0.8, 0.3)).0, f32::MAX);
        let deep = g.eval(&Vec3::new(0.3, 0.05, 0.3)).0;
        assert!(
            deep <= g.floor() && deep < 0.0,
            "{deep} vs floor {}",
            g.floor()
        );
        let obst = Obstacles {
            sdfs: vec![Arc::new(g)],
        };
        assert_eq!(
            obst.min_distance_or_deep_among(&[0], &Vec3::new(0.3, 0.05, 0.3)),
            f32::NEG_INFINITY
        );
        let shallow = obst.min_distance_or_deep_among(&[0], &Vec3::new(0.3, 0.25, 0.3));
        assert!((shallow + 0.05).abs() < 1e-5);
        // Left out, the grid gives nothing; within reach of the point it is among the near.
        assert_eq!(
            obst.min_distance_or_deep_among(&[], &Vec3::new(0.3, 0.25, 0.3)),
            f32::MAX
        );
        let mut near = Vec::new();
        let at = Vec3::new(0.3, 0.42, 0.3);
        assert!((obst.near_into(&at, 0.01, 0.05, &mut near) - 0.12).abs() < 1e-5);
        assert!(near.is_empty(), "{near:?}");
        obst.near_into(&at, 0.1, 0.05, &mut near);
        assert_eq!(near, vec![0]);
        obst.near_into(&Vec3::new(0.3, 0.8, 0.3), 0.01, 0.05, &mut near);
        assert_eq!(near, vec![0]);
    }
}

#[cfg(test)]
mod widening_tests {
    use super::*;

    /// A sphere of radius 10 voxels in a 48³ grid (voxel 0.5), its distances clamped at
    /// `band` (a narrow band converted to a volume) or not (`band` infinite).
    fn sphere_grid(band: f32) -> (GridSdf, impl Fn(&Vec3) -> f32) {
        let (n, h) = (48usize, 0.5f32);
        let c = Vec3::repeat(24.0 * h);
        let dist = move |p: &Vec3| (p - c).norm() - 10.0 * h;
        let mut values = Vec::with_capacity(n * n * n);
        for z in 0..n {
            for y in 0..n {
                for x in 0..n {
                    let p = Vec3::new(x as f32, y as f32, z as f32) * h;
                    values.push(dist(&p).clamp(-band, band));
                }
            }
        }
        let g = GridSdf::new(Vec3::zeros(), h, [n, n, n], values).unwrap();
        (g, dist)
    }

    #[test]
    fn a_clamped_band_is_continued_as_distances_out_to_the_reach() {
        let h = 0.5;
        let (g, dist) = sphere_grid(3.0 * h);
        // Clamped, a point 6 voxels out reads "far".
        let p = Vec3::new(12.0 + 16.0 * h, 12.0, 12.0);
        assert_eq!(g.eval(&p).0, f32::MAX);
        let w = g.widened(12.0 * h);
        let mut worst = 0.0f32;
        for k in 0..400 {
            // Points between the band and the reach, all round the sphere.
            let t = k as f32 * 0.37;
            let dir = Vec3::new(
                t.cos() * (0.3 * t).sin(),
                (0.3 * t).cos(),
                t.sin() * (0.3 * t).sin(),
            )
            .normalize();
            let r = 10.0 * h + (3.5 + (k % 9) as f32) * h;
            let q = Vec3::repeat(12.0) + dir * r;
            let (s, grad) = w.eval(&q);
            worst = worst.max((s - dist(&q)).abs());
            assert!(grad.dot(&dir) > 0.99, "{q:?}: gradient {grad:?}");
        }
        assert!(worst < 0.4 * h, "largest error {worst} (voxel {h})");
    }

    #[test]
    fn a_distance_field_is_unchanged() {
        // Its largest value (the far corners, 22 voxels out) is beyond the reach, and below it.
        for reach in [6.0, 100.0] {
            let (g, _) = sphere_grid(f32::INFINITY);
            let before = g.values.clone();
            let w = g.widened(reach);
            assert_eq!(w.values, before, "reach {reach}");
        }
    }
}
