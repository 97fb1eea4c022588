//! The surface's small connected pieces (droplets): points linked by neighbours closer than a
//! link distance, found by a breadth-first flood over a grid of the points (the grid's range
//! queries are the graph's edges, so no edge list is built).

use crate::grid::Grid;
use crate::math::Vec3;

/// The connected pieces of at most `max_points` points, points joined when closer than
/// `link`; each piece's indices ascending, the pieces in the order of their lowest index (so
/// the result depends only on the positions).
pub(crate) fn small_pieces(x: &[Vec3], link: f32, max_points: usize) -> Vec<Vec<u32>> {
    if x.is_empty() {
        return Vec::new();
    }
    let grid = Grid::build(x, link);
    let mut seen = vec![false; x.len()];
    let mut pieces = Vec::new();
    let mut piece = Vec::new();
    for start in 0..x.len() {
        if seen[start] {
            continue;
        }
        seen[start] = true;
        piece.clear();
        piece.push(start as u32);
        let mut next = 0;
        while next < piece.len() {
            let i = piece[next] as usize;
            next += 1;
            grid.for_each_within(&x[i], link, |j, _| {
                if !seen[j as usize] {
                    seen[j as usize] = true;
                    piece.push(j);
                }
            });
        }
        if piece.len() <= max_points {
            let mut p = piece.clone();
            p.sort_unstable();
            pieces.push(p);
        }
    }
    pieces
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ring(c: Vec3, n: usize, r: f32) -> Vec<Vec3> {
        (0..n)
            .map(|k| {
                let a = k as f32 / n as f32 * std::f32::consts::TAU;
                c + Vec3::new(r * a.cos(), r * a.sin(), 0.0)
            })
            .collect()
    }

    #[test]
    fn separate_rings_are_separate_pieces_and_large_ones_are_left_out() {
        // Spacing 2π·1/20 ≈ 0.31 on the small rings, 2π·4/200 ≈ 0.13 on the large one.
        let mut x = ring(Vec3::zeros(), 20, 1.0);
        x.extend(ring(Vec3::new(10.0, 0.0, 0.0), 200, 4.0));
        x.extend(ring(Vec3::new(0.0, 10.0, 0.0), 20, 1.0));
        let p = small_pieces(&x, 0.5, 50);
        assert_eq!(p.len(), 2);
        assert_eq!(p[0], (0..20).collect::<Vec<u32>>());
        assert_eq!(p[1], (220..240).collect::<Vec<u32>>());
        // A link shorter than every spacing separates every point.
        assert_eq!(small_pieces(&x, 0.1, 1).len(), 240);
        assert!(small_pieces(&[], 0.5, 10).is_empty());
    }
}
