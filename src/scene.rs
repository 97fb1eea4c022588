//! Synthetic coarse scenes (lattices of particles) for tests and benchmarks. Particles sit
//! on a jittered cubic lattice at spacing `λc/2` (two particles per FLIP cell and axis),
//! jitter deterministic.

use crate::frame::CoarseFrame;
use crate::math::Vec3;

pub use crate::surface::init::fibonacci_sphere;

/// Deterministic hash → [0, 1).
fn hash01(x: u64) -> f32 {
    crate::hash::unit(crate::hash::fmix64(x))
}

/// Lattice points inside an implicit region, at `spacing`, with relative `jitter`.
pub fn fill<F: Fn(&Vec3) -> bool>(
    min: Vec3,
    max: Vec3,
    spacing: f32,
    jitter: f32,
    inside: F,
) -> CoarseFrame {
    let n = ((max - min) / spacing).map(|v| v.floor() as i64 + 1);
    // The lattice size bounds the count: reserving it touches no memory beyond what is filled.
    let bound = (n.x.max(0) * n.y.max(0) * n.z.max(0)) as usize;
    let mut pos = Vec::with_capacity(bound);
    let mut ids = Vec::with_capacity(bound);
    for k in 0..n.z {
        for j in 0..n.y {
            for i in 0..n.x {
                let key = (i as u64) | ((j as u64) << 21) | ((k as u64) << 42);
                let base = min + Vec3::new(i as f32, j as f32, k as f32) * spacing;
                let jit = Vec3::new(
                    hash01(key * 3 + 1),
                    hash01(key * 3 + 2),
                    hash01(key * 3 + 3),
                )
                .map(|v| (v - 0.5) * jitter * spacing);
                let p = base + jit;
                if inside(&p) {
                    ids.push(ids.len() as i64);
                    pos.push(p);
                }
            }
        }
    }
    CoarseFrame {
        positions: pos,
        ids: Some(ids),
        ..Default::default()
    }
}

/// A ball of liquid of radius `radius` (world units) at `center`.
pub fn ball(center: Vec3, radius: f32, lambda_c: f32) -> CoarseFrame {
    let s = lambda_c * 0.5;
    fill(
        center - Vec3::repeat(radius),
        center + Vec3::repeat(radius),
        s,
        0.2,
        |p| (p - center).norm() <= radius,
    )
}

/// A box of liquid resting on y = `floor` (particles start half a spacing above it).
pub fn slab(min: Vec3, max: Vec3, lambda_c: f32) -> CoarseFrame {
    let s = lambda_c * 0.5;
    let lo = min + Vec3::repeat(s * 0.5);
    fill(lo, max - Vec3::repeat(s * 0.25), s, 0.1, |p| {
        p.iter().zip(max.iter()).all(|(a, b)| a <= b)
    })
}

/// Concatenates frames (ids renumbered).
pub fn merge(frames: &[CoarseFrame]) -> CoarseFrame {
    let mut out = CoarseFrame::default();
    for f in frames {
        out.positions.extend_from_slice(&f.positions);
    }
    out.ids = Some((0..out.positions.len() as i64).collect());
    out
}

/// Moves every particle by `t` (keeping ids).
pub fn translated(f: &CoarseFrame, t: Vec3) -> CoarseFrame {
    let mut g = f.clone();
    for p in &mut g.positions {
        *p += t;
    }
    g
}

/// A pool with a ball of liquid falling into it, as `frames` coarse frames at `fps` (the
/// bench's `pool-and-drop`). Kinematic, not simulated: the ball falls ballistically and is
/// absorbed as it sinks below the pool's surface, and at the impact a crown of droplets is
/// thrown out that falls back into the pool, so the surface gets the small, strongly
/// curved features that seed waves. Particles carry ids and velocities. λc = 1 corresponds
/// to 2.5 cm cells for gravity.
pub fn pool_and_drop(lambda_c: f32, frames: usize, fps: f32) -> Vec<CoarseFrame> {
    let size = 24.0 * lambda_c;
    let top = 4.0 * lambda_c;
    let pool = slab(Vec3::zeros(), Vec3::new(size, top, size), lambda_c);
    let r = 3.0 * lambda_c;
    let c0 = Vec3::new(size * 0.5, 12.0 * lambda_c, size * 0.5);
    let drop = ball(Vec3::zeros(), r, lambda_c);
    let g = 9.81f32 * (lambda_c / 0.025);
    let npool = pool.len() as i64;
    let ndrop = drop.len() as i64;
    // Impact: the ball's bottom reaches the pool's surface.
    let t_impact = (2.0 * (c0.y - r - top) / g).sqrt();
    let v_impact = g * t_impact;
    let crown = 64usize;
    (0..frames)
        .map(|f| {
            let t = f as f32 / fps;
            let c = c0 - Vec3::new(0.0, 0.5 * g * t * t, 0.0);
            let mut out = CoarseFrame {
                positions: pool.positions.clone(),
                velocities: Some(vec![Vec3::zeros(); pool.len()]),
                ids: pool.ids.clone(),
                mask: None,
            };
            let (pos, vel) = (&mut out.positions, out.velocities.as_mut());
            let vel = vel.unwrap_or_else(|| unreachable!());
            let ids = out.ids.as_mut().unwrap_or_else(|| unreachable!());
            for (k, p) in drop.positions.iter().enumerate() {
                let q = p + c;
                if q.y > top - 0.25 * lambda_c {
                    pos.push(q);
                    vel.push(Vec3::new(0.0, -g * t, 0.0));
                    ids.push(npool + k as i64);
                }
            }
            if t > t_impact {
                let dt = t - t_impact;
                for k in 0..crown {
                    let th = k as f32 / crown as f32 * std::f32::consts::TAU;
                    let jitter = hash01(k as u64 * 7 + 3);
                    let dir = Vec3::new(th.cos(), 0.0, th.sin());
                    let v0 = dir * (0.35 + 0.2 * jitter) * v_impact
                        + Vec3::new(
                            0.0,
                            (0.45 + 0.25 * hash01(k as u64 * 11 + 5)) * v_impact,
                            0.0,
                        );
                    let p0 = Vec3::new(c0.x, top + 0.5 * lambda_c, c0.z) + dir * (1.1 * r);
                    let q = p0 + v0 * dt - Vec3::new(0.0, 0.5 * g * dt * dt, 0.0);
                    if q.y > top - 0.25 * lambda_c {
                        pos.push(q);
                        vel.push(v0 - Vec3::new(0.0, g * dt, 0.0));
                        ids.push(npool + ndrop + k as i64);
                    }
                }
            }
            out
        })
        .collect()
}
