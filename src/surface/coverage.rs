//! New liquid gets a surface.
//!
//! Surface points are created on the first frame (§3.2) and afterwards only by insertion next
//! to existing points, one λf at a time. Liquid that appears away from the surface — from an
//! emitter, a source, liquid entering the domain, or a region whose points were lost — would
//! never be covered. Each frame, coarse particles on the coarse surface far from every surface
//! point are found (cells of λc: an occupied cell with an empty neighbour cell that is not
//! inside an obstacle, and no surface point within two cells), and the initialization
//! sampling runs around those particles only. In steady state the set is empty and the check
//! costs one pass over the particles' cells.

use crate::cells::cell_of as cell;
use crate::cells::{CellBox, CellSet};
use crate::math::Vec3;
use crate::obstacles::Obstacles;
use rayon::prelude::*;

/// Cells (of `h`) around surface points within which particles count as covered.
const COVERED_CELLS: i32 = 2;

/// Indices (ascending) of the `positions` on the coarse surface with no surface point
/// (`points`) nearby; `h` is the cell size (λc).
pub(crate) fn uncovered(
    positions: &[Vec3],
    points: &[Vec3],
    h: f32,
    obstacles: &Obstacles,
) -> Vec<u32> {
    if positions.is_empty() {
        return Vec::new();
    }
    let inv = 1.0 / h;
    // Everything below is asked about the particles' cells and their face neighbours only.
    let bounds = CellBox::around(positions, inv).grown(1);
    let occupied = CellSet::of_points(positions, inv, bounds);
    // The cells within COVERED_CELLS of a surface point's cell (in every axis). Points up to
    // COVERED_CELLS outside the box still cover cells in it: their cells are kept for the
    // dilation, in a box grown by as much.
    let r = COVERED_CELLS;
    let covered = CellSet::of_points(points, inv, bounds.grown(r)).dilated(r);
    let open = |c: &[i32; 3]| {
        // Empty space next to the liquid, unless an obstacle fills it (a tank wall).
        let centre = Vec3::new(
            (c[0] as f32 + 0.5) * h,
            (c[1] as f32 + 0.5) * h,
            (c[2] as f32 + 0.5) * h,
        );
        !occupied.contains(c) && (obstacles.is_empty() || obstacles.min_distance(&centre) > 0.5 * h)
    };
    // Face neighbours suffice to find the surface cells (an empty cell touching the liquid
    // only along an edge is face-adjacent to another liquid cell); the dilation below then
    // brings in every particle whose sphere can reach the open side. The order of the cells
    // does not matter: they only decide which cells join `grown`, and the result is listed
    // in particle order.
    const FACES: [[i32; 3]; 6] = [
        [1, 0, 0],
        [-1, 0, 0],
        [0, 1, 0],
        [0, -1, 0],
        [0, 0, 1],
        [0, 0, -1],
    ];
    let fresh: Vec<[i32; 3]> = occupied
        .cells()
        .into_iter()
        .filter(|c| !covered.contains(c))
        .filter(|c| {
            FACES
                .iter()
                .any(|f| open(&[0, 1, 2].map(|a| c[a].saturating_add(f[a]))))
        })
        .collect();
    if fresh.is_empty() {
        return Vec::new();
    }
    let mut grown = CellSet::new(bounds, fresh.len() * 27);
    for c in &fresh {
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let n = [
                        c[0].saturating_add(dx),
                        c[1].saturating_add(dy),
                        c[2].saturating_add(dz),
                    ];
                    if !covered.contains(&n) {
                        grown.insert(n);
                    }
                }
            }
        }
    }
    (0..positions.len() as u32)
        .into_par_iter()
        .filter(|&k| grown.contains(&cell(&positions[k as usize], inv)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::obstacles::ObstacleSpec;
    use crate::scene;

    #[test]
    fn a_covered_blob_has_nothing_uncovered_and_a_new_one_is_found() {
        let a = scene::ball(Vec3::zeros(), 3.0, 1.0);
        // Points on the sphere of radius 3.5 around a.
        let pts = crate::surface::init::fibonacci_sphere(2000, 0.0)
            .into_iter()
            .map(|d| d * 3.5)
            .collect::<Vec<_>>();
        assert!(uncovered(&a.positions, &pts, 1.0, &Obstacles::default()).is_empty());
        let b = scene::ball(Vec3::new(12.0, 0.0, 0.0), 2.0, 1.0);
        let both = scene::merge(&[a.clone(), b.clone()]);
        let u = uncovered(&both.positions, &pts, 1.0, &Obstacles::default());
        assert!(!u.is_empty());
        // Only particles of the new ball, most of them (its outer layers).
        assert!(u.iter().all(|&k| k as usize >= a.len()));
        assert!(u.len() * 2 > b.len(), "{} of {}", u.len(), b.len());
    }

    #[test]
    fn liquid_against_walls_is_not_uncovered_there() {
        // A tank filling its domain: the only open side is the top, which is covered.
        let tank = scene::slab(Vec3::zeros(), Vec3::new(8.0, 4.0, 8.0), 1.0);
        let walls = Obstacles::from_specs(&[ObstacleSpec::Domain {
            min: [0.0, 0.0, 0.0],
            max: [8.0, 16.0, 8.0],
        }]);
        let top: Vec<Vec3> = (0..40)
            .flat_map(|i| (0..40).map(move |j| Vec3::new(i as f32 * 0.2, 4.3, j as f32 * 0.2)))
            .collect();
        assert!(uncovered(&tank.positions, &top, 1.0, &walls).is_empty());
        // Without the walls the sides and bottom are open and uncovered.
        assert!(!uncovered(&tank.positions, &top, 1.0, &Obstacles::default()).is_empty());
    }
}
