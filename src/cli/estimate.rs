//! Estimating the coarse length λc from a frame when the user did not give it.
//!
//! Estimator: the median, over a deterministic sample of (at most [`SAMPLE`]) particles, of the
//! distance to the nearest other particle, times 2. FLIP solvers seed 2 particles per cell and
//! axis, so on a (jittered) seeding lattice the particle spacing is λc/2 and the median
//! nearest-neighbour distance is slightly below it (≈ 0.9 λc/2 for the 20 % jitter of the
//! built-in scenes). For strongly irregular distributions (particles that clump, SPH with a
//! different seeding) it underestimates λc; pass `--lambda-c` (the solver's cell size) for
//! production work.

use rustc_hash::FxHashMap;
use upres::Vec3;

/// Particles sampled for the estimate.
pub(crate) const SAMPLE: usize = 4096;

/// The estimate: λc and the median spacing it came from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Estimate {
    /// Estimated λc (2 × median spacing).
    pub(crate) lambda_c: f32,
    /// The median nearest-neighbour distance.
    pub(crate) median_spacing: f32,
    /// Particles that entered the median.
    pub(crate) samples: usize,
}

type Cell = (i32, i32, i32);

fn cell_of(p: &Vec3, min: &Vec3, h: f32) -> Cell {
    let c = (p - min) / h;
    (c.x as i32, c.y as i32, c.z as i32)
}

/// Estimates λc from particle positions; `Err` says why it cannot (too few or coincident
/// particles).
pub(crate) fn estimate_lambda_c(positions: &[Vec3]) -> Result<Estimate, String> {
    let pts: Vec<Vec3> = positions
        .iter()
        .copied()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .collect();
    if pts.len() < 2 {
        return Err(format!(
            "cannot estimate lambda_c from {} particle(s)",
            pts.len()
        ));
    }
    let mut min = pts[0];
    let mut max = pts[0];
    for p in &pts {
        min = min.inf(p);
        max = max.sup(p);
    }
    let ext = max - min;
    let big = ext.max();
    if big.is_nan() || big <= 0.0 {
        return Err("cannot estimate lambda_c: all particles are at the same position".into());
    }
    // Start with the spacing of a uniform filling of the bounding box (≥ the real spacing),
    // refine while cells are crowded.
    let floor = big * 1e-6;
    let vol = ext.map(|e| e.max(big * 1e-3)).iter().product::<f32>();
    let mut h = (vol / pts.len() as f32).cbrt().max(floor);
    // Cell extents must fit in i32.
    h = h.max(big / 1.0e6);
    let stride = pts.len().div_ceil(SAMPLE).max(1);
    let sample: Vec<usize> = (0..pts.len()).step_by(stride).collect();
    let mut grid: FxHashMap<Cell, Vec<u32>>;
    let mut rounds = 0;
    loop {
        grid = FxHashMap::default();
        for (i, p) in pts.iter().enumerate() {
            grid.entry(cell_of(p, &min, h)).or_default().push(i as u32);
        }
        let occ: usize = sample
            .iter()
            .map(|&i| grid[&cell_of(&pts[i], &min, h)].len())
            .sum::<usize>()
            / sample.len();
        rounds += 1;
        if occ <= 16 || rounds >= 12 || h * 0.5 < big / 1.0e6 {
            break;
        }
        h *= 0.5;
    }
    let mut nn: Vec<f32> = Vec::with_capacity(sample.len());
    for &i in &sample {
        let p = pts[i];
        let c = cell_of(&p, &min, h);
        let mut best = f32::INFINITY;
        for r in 1..=4i32 {
            best = f32::INFINITY;
            for dz in -r..=r {
                for dy in -r..=r {
                    for dx in -r..=r {
                        if let Some(v) = grid.get(&(c.0 + dx, c.1 + dy, c.2 + dz)) {
                            for &j in v {
                                if j as usize != i {
                                    best = best.min((pts[j as usize] - p).norm());
                                }
                            }
                        }
                    }
                }
            }
            // Points outside the searched cube are farther than r·h.
            if best <= r as f32 * h {
                break;
            }
        }
        if best.is_finite() {
            nn.push(best);
        }
    }
    nn.retain(|d| *d > 0.0);
    if nn.is_empty() {
        return Err("cannot estimate lambda_c: the particles coincide or are isolated".into());
    }
    nn.sort_by(f32::total_cmp);
    let median = nn[nn.len() / 2];
    Ok(Estimate {
        lambda_c: 2.0 * median,
        median_spacing: median,
        samples: nn.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use upres::scene;

    #[test]
    fn recovers_lambda_c_of_lattice_scenes() {
        for lc in [0.05f32, 1.0, 20.0] {
            let f = scene::ball(Vec3::new(3.0, -1.0, 2.0) * lc, 4.0 * lc, lc);
            let e = estimate_lambda_c(&f.positions).unwrap();
            let r = e.lambda_c / lc;
            assert!(
                (0.8..1.1).contains(&r),
                "λc {lc}: estimate {} ({r})",
                e.lambda_c
            );
            let pool = scene::pool_and_drop(lc, 1, 24.0).remove(0);
            let e = estimate_lambda_c(&pool.positions).unwrap();
            let r = e.lambda_c / lc;
            assert!((0.8..1.1).contains(&r), "pool λc {lc}: {r}");
        }
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        assert!(estimate_lambda_c(&[]).is_err());
        assert!(estimate_lambda_c(&[Vec3::zeros()]).is_err());
        assert!(estimate_lambda_c(&[Vec3::zeros(); 10]).is_err());
        // Two far clusters plus an outlier still work.
        let mut p = scene::ball(Vec3::zeros(), 3.0, 1.0).positions;
        p.extend(scene::ball(Vec3::new(1000.0, 0.0, 0.0), 3.0, 1.0).positions);
        p.push(Vec3::new(-5000.0, 3000.0, 100.0));
        let e = estimate_lambda_c(&p).unwrap();
        assert!((0.8..1.1).contains(&e.lambda_c), "{e:?}");
    }
}
