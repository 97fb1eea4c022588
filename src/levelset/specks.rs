//! Specks and bubbles: the connected components of one sign smaller than half a coarse
//! particle, flood-filled a leaf at a time with bit operations on the leaves' masks (a word
//! shift steps all 64 voxels of a row at once; scratch of about 130 bytes per leaf).

use super::band::{Bits, NarrowBand, WORDS};

/// A leaf's voxels as bits, in the masks' layout: bit `j·8 + k` of word `i`.
type Mask = [u64; WORDS];

/// The bits with local k = 0 and with local k = 7.
const K_FIRST: u64 = 0x0101_0101_0101_0101;
const K_LAST: u64 = 0x8080_8080_8080_8080;
/// The bits with local j = 0 and with local j = 7.
const J_FIRST: u64 = 0xFF;
const J_LAST: u64 = 0xFF << 56;

/// `g` and its 6-neighbours inside the leaf.
#[inline]
fn dilate(g: &Mask) -> Mask {
    let mut d = [0u64; WORDS];
    for w in 0..WORDS {
        let x = g[w];
        d[w] = x | x << 8 | x >> 8 | (x << 1 & !K_FIRST) | (x >> 1 & !K_LAST);
        if w > 0 {
            d[w] |= g[w - 1];
        }
        if w + 1 < WORDS {
            d[w] |= g[w + 1];
        }
    }
    d
}

fn and(a: &Mask, b: &Mask) -> Mask {
    std::array::from_fn(|w| a[w] & b[w])
}

fn any(a: &Mask) -> bool {
    a.iter().any(|&x| x != 0)
}

/// The voxels of `region` connected to `seed ∩ region` inside the leaf.
fn fill(seed: &Mask, region: &Mask) -> Mask {
    let mut g = and(seed, region);
    loop {
        let n = and(&dilate(&g), region);
        if n == g {
            return g;
        }
        g = n;
    }
}

/// The voxels of the six neighbour leaves (in [`NarrowBand::neighbour_leaves`]' order: −i,
/// +i, −j, +j, −k, +k) next to `g`'s voxels on each face.
fn across_faces(g: &Mask) -> [Mask; 6] {
    let mut out = [[0u64; WORDS]; 6];
    out[0][WORDS - 1] = g[0];
    out[1][0] = g[WORDS - 1];
    for w in 0..WORDS {
        out[2][w] = (g[w] & J_FIRST) << 56;
        out[3][w] = (g[w] & J_LAST) >> 56;
        out[4][w] = (g[w] & K_FIRST) << 7;
        out[5][w] = (g[w] & K_LAST) >> 7;
    }
    out
}

/// Removes the inside components (6-connected active voxels with negative values) of fewer
/// than `min` voxels, and fills the enclosed outside components of fewer than `min` voxels
/// (bubbles: positive voxels none of which lacks a neighbour, so the liquid's band surrounds
/// them); returns how many of each. A speck's voxels go inactive, so the flood fill sees the
/// outside there; a bubble's values are negated (its neighbours are all inside, so no zero
/// crossing is left). The coarse simulation holds neither. The components do not depend on
/// the order of the search, so neither does the result.
pub(super) fn remove_specks(band: &mut NarrowBand, min: usize) -> (usize, usize) {
    let nb = band.neighbour_leaves();
    let active = band.leaf_masks();
    let inside = band.inside_masks();
    let mut seen = vec![[0u64; WORDS]; active.len()];
    let mut gone = vec![[0u64; WORDS]; active.len()];
    let mut flip: Vec<(usize, Mask)> = Vec::new();
    // Parts of the current component still to fill: a leaf and voxels to start from.
    let mut todo: Vec<(usize, Mask)> = Vec::new();
    // The current component's parts while it has fewer than `min` voxels.
    let mut small: Vec<(usize, Mask)> = Vec::new();
    let (mut removed, mut filled) = (0, 0);
    for l in 0..active.len() {
        for w in 0..WORDS {
            while let Some(b) = Bits(active[l][w] & !seen[l][w]).next() {
                let sign = inside[l][w] >> b & 1 == 1;
                // The unseen voxels of the component's sign in leaf `x`.
                let region = |x: usize, seen: &[Mask]| -> Mask {
                    std::array::from_fn(|v| {
                        let s = if sign { inside[x][v] } else { !inside[x][v] };
                        active[x][v] & s & !seen[x][v]
                    })
                };
                let mut seed = [0u64; WORDS];
                seed[w] = 1 << b;
                todo.push((l, seed));
                let (mut size, mut open) = (0usize, false);
                small.clear();
                while let Some((x, seed)) = todo.pop() {
                    let g = fill(&seed, &region(x, &seen));
                    if !any(&g) {
                        continue;
                    }
                    for v in 0..WORDS {
                        seen[x][v] |= g[v];
                    }
                    size += g.iter().map(|m| m.count_ones() as usize).sum::<usize>();
                    if size < min {
                        small.push((x, g));
                    }
                    // A neighbour outside the band (inactive, or its leaf absent) opens it.
                    open |= dilate(&g).iter().zip(&active[x]).any(|(d, a)| d & !a != 0);
                    for (f, face) in across_faces(&g).iter().enumerate() {
                        if !any(face) {
                            continue;
                        }
                        let n = nb[x][f];
                        if n == u32::MAX {
                            open = true;
                            continue;
                        }
                        let n = n as usize;
                        open |= face.iter().zip(&active[n]).any(|(d, a)| d & !a != 0);
                        let next = and(face, &region(n, &seen));
                        if any(&next) {
                            todo.push((n, next));
                        }
                    }
                }
                if size >= min {
                    continue;
                }
                if sign {
                    removed += 1;
                    for (x, g) in &small {
                        for v in 0..WORDS {
                            gone[*x][v] |= g[v];
                        }
                    }
                } else if !open {
                    filled += 1;
                    flip.extend_from_slice(&small);
                }
            }
        }
    }
    drop((seen, inside));
    for (x, g) in flip {
        for (v, &m) in g.iter().enumerate() {
            for b in Bits(m) {
                let i = band.index_of(x, v, b);
                let y = &mut band.values_mut()[i];
                *y = -y.max(f32::MIN_POSITIVE);
            }
        }
    }
    if removed > 0 {
        band.deactivate(&gone);
    }
    (removed, filled)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bit of local voxel (i, j, k).
    fn voxel(i: usize, j: usize, k: usize) -> Mask {
        let mut m = [0u64; WORDS];
        m[i] = 1 << (j * WORDS + k);
        m
    }

    fn or(a: &Mask, b: &Mask) -> Mask {
        std::array::from_fn(|w| a[w] | b[w])
    }

    #[test]
    fn dilation_steps_to_the_six_neighbours_and_not_across_rows() {
        let d = dilate(&voxel(3, 4, 5));
        let mut want = voxel(3, 4, 5);
        for n in [
            voxel(2, 4, 5),
            voxel(4, 4, 5),
            voxel(3, 3, 5),
            voxel(3, 5, 5),
            voxel(3, 4, 4),
            voxel(3, 4, 6),
        ] {
            want = or(&want, &n);
        }
        assert_eq!(d, want);
        // At the leaf's faces nothing wraps to the other side of a row or a word.
        assert_eq!(
            dilate(&voxel(0, 0, 7)),
            or(
                &or(&voxel(0, 0, 7), &voxel(1, 0, 7)),
                &or(&voxel(0, 1, 7), &voxel(0, 0, 6))
            )
        );
        assert_eq!(
            dilate(&voxel(7, 7, 0)),
            or(
                &or(&voxel(7, 7, 0), &voxel(6, 7, 0)),
                &or(&voxel(7, 6, 0), &voxel(7, 7, 1))
            )
        );
    }

    #[test]
    fn faces_map_to_the_opposite_face_of_the_neighbour() {
        let g = or(&or(&voxel(0, 0, 0), &voxel(7, 7, 7)), &voxel(3, 0, 7));
        let f = across_faces(&g);
        assert_eq!(f[0], voxel(7, 0, 0));
        assert_eq!(f[1], voxel(0, 7, 7));
        assert_eq!(f[2], or(&voxel(0, 7, 0), &voxel(3, 7, 7)));
        assert_eq!(f[3], voxel(7, 0, 7));
        assert_eq!(f[4], voxel(0, 0, 7));
        assert_eq!(f[5], or(&voxel(7, 7, 0), &voxel(3, 0, 0)));
    }

    #[test]
    fn fill_follows_a_winding_path_only() {
        // An S-shaped path through the leaf, and a voxel beside it that is not connected.
        let mut region = [0u64; WORDS];
        for k in 0..8 {
            region = or(&region, &voxel(0, 0, k));
            region = or(&region, &voxel(0, 2, k));
        }
        region = or(&region, &voxel(0, 1, 7));
        region = or(&region, &voxel(5, 5, 5));
        let g = fill(&voxel(0, 0, 0), &region);
        assert_eq!(g.iter().map(|m| m.count_ones()).sum::<u32>(), 17);
        assert_eq!(g[5], 0);
    }
}
