//! The surface's small connected pieces (droplets), from the points' neighbour lists: joined
//! in parallel by a lock-free union-find whose roots are the pieces' lowest indices, so the
//! pieces depend neither on the order of the unions nor on the thread count.

use rayon::prelude::*;
use std::sync::atomic::{AtomicU32, Ordering};

/// The connected pieces of at most `max_points` of the points `0..n`, where
/// `neighbours(i, f)` calls `f(j)` for the neighbours of point `i` (symmetric); each piece's
/// indices ascending, the pieces in the order of their lowest index.
pub(crate) fn small_pieces<F>(n: usize, max_points: usize, neighbours: F) -> Vec<Vec<u32>>
where
    F: Fn(usize, &mut dyn FnMut(u32)) + Sync,
{
    let parent: Vec<AtomicU32> = (0..n as u32).map(AtomicU32::new).collect();
    (0..n)
        .into_par_iter()
        .with_max_len(crate::par::GRAIN)
        .for_each(|i| {
            neighbours(i, &mut |j| {
                if (j as usize) < i {
                    union(&parent, i as u32, j);
                }
            });
        });
    let root: Vec<u32> = (0..n as u32)
        .into_par_iter()
        .with_max_len(crate::par::GRAIN)
        .map(|i| find(&parent, i))
        .collect();
    drop(parent);
    let mut size = vec![0u32; n];
    for &r in &root {
        size[r as usize] += 1;
    }
    let mut pieces: Vec<Vec<u32>> = Vec::new();
    // The slot of each small piece in `pieces`, kept in `size` (a root is its piece's first
    // point, so its slot is set before any other point of the piece is reached).
    for (i, &r) in root.iter().enumerate() {
        let r = r as usize;
        if r == i {
            if size[r] as usize > max_points {
                size[r] = u32::MAX;
                continue;
            }
            let len = size[r];
            size[r] = pieces.len() as u32;
            pieces.push(Vec::with_capacity(len as usize));
        }
        if size[r] != u32::MAX {
            pieces[size[r] as usize].push(i as u32);
        }
    }
    pieces
}

/// The root of `i` (parents are never above their children), halving the path on the way.
fn find(parent: &[AtomicU32], mut i: u32) -> u32 {
    loop {
        let p = parent[i as usize].load(Ordering::Acquire);
        if p == i {
            return i;
        }
        let g = parent[p as usize].load(Ordering::Acquire);
        // Pointing at the grandparent keeps every root's set the same.
        let _ = parent[i as usize].compare_exchange_weak(p, g, Ordering::AcqRel, Ordering::Relaxed);
        i = g;
    }
}

/// Joins the sets of `a` and `b`: the higher root goes under the lower one.
fn union(parent: &[AtomicU32], a: u32, b: u32) {
    let (mut a, mut b) = (a, b);
    loop {
        a = find(parent, a);
        b = find(parent, b);
        if a == b {
            return;
        }
        let (hi, lo) = if a > b { (a, b) } else { (b, a) };
        if parent[hi as usize]
            .compare_exchange(hi, lo, Ordering::AcqRel, Ordering::Acquire)
            .is_ok()
        {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Vec3;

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
        let within = |link: f32| {
            let x = &x;
            move |i: usize, f: &mut dyn FnMut(u32)| {
                for (j, y) in x.iter().enumerate() {
                    if j != i && (y - x[i]).norm() < link {
                        f(j as u32);
                    }
                }
            }
        };
        let p = small_pieces(x.len(), 50, within(0.5));
        assert_eq!(p.len(), 2);
        assert_eq!(p[0], (0..20).collect::<Vec<u32>>());
        assert_eq!(p[1], (220..240).collect::<Vec<u32>>());
        // A link shorter than every spacing separates every point.
        assert_eq!(small_pieces(x.len(), 1, within(0.1)).len(), 240);
        assert!(small_pieces(0, 10, within(0.5)).is_empty());
    }
}
