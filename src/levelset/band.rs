//! The narrow band's storage and queries: 8³ leaves, each with a mask of its active voxels,
//! and the active values leaf by leaf (4 bytes per voxel and 84 per leaf).
//!
//! Leaf `n` covers voxels `origin + (li, lj, lk)`, `0 ≤ li, lj, lk < 8`, with `origin` a
//! multiple of 8 on each axis; bit `lj·8 + lk` of word `li` of its mask says that voxel is
//! active. That is OpenVDB's `LeafNode<float, 3>` extent and value-mask bit order, so a writer
//! hands the leaves over as they are.

use super::BRICK;
use crate::math::{floor_i32, Vec3};
use rayon::prelude::*;

/// Words of a leaf's mask (one per local `i`, 64 bits for the `(j, k)` plane).
pub(super) const WORDS: usize = BRICK as usize;

/// A narrow-band level set: sparse voxels with signed distances, stored by 8³ leaf.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NarrowBand {
    /// Voxel edge length (world units).
    pub voxel_size: f32,
    /// Half-width of the band in voxels.
    pub half_width: f32,
    /// Value of the voxels outside the band: `half_width · voxel_size` (`−background` inside).
    pub background: f32,
    /// Leaf origins, sorted lexicographically, unique; the centre of voxel `(i, j, k)` is
    /// `(i, j, k) · voxel_size`.
    origins: Vec<[i32; 3]>,
    /// Active voxels of each leaf (never all zero).
    masks: Vec<[u64; WORDS]>,
    /// Index in `values` of each leaf's first active voxel.
    starts: Vec<usize>,
    /// Signed distance of each active voxel (inside negative), finite, `|v| < background`,
    /// leaf by leaf in mask bit order.
    values: Vec<f32>,
}

/// The set bits of a word, lowest first.
pub(super) struct Bits(pub(super) u64);

impl Iterator for Bits {
    type Item = usize;
    fn next(&mut self) -> Option<usize> {
        (self.0 != 0).then(|| {
            let b = self.0.trailing_zeros() as usize;
            self.0 &= self.0 - 1;
            b
        })
    }
}

/// The leaf origin of a voxel, its mask word and its bit in that word.
#[inline]
fn split(ijk: [i32; 3]) -> ([i32; 3], usize, usize) {
    let o = ijk.map(|c| c.div_euclid(BRICK) * BRICK);
    let l = [0, 1, 2].map(|a| (ijk[a] - o[a]) as usize);
    (o, l[0], l[1] * WORDS + l[2])
}

/// The voxel at bit `b` of word `w` of the leaf at `o` (the inverse of [`split`]).
#[inline]
fn voxel(o: [i32; 3], w: usize, b: usize) -> [i32; 3] {
    [
        o[0] + w as i32,
        o[1] + (b / WORDS) as i32,
        o[2] + (b % WORDS) as i32,
    ]
}

/// Active voxels of a mask before each word.
#[inline]
fn prefix(mask: &[u64; WORDS]) -> [usize; WORDS] {
    let mut out = [0; WORDS];
    for w in 1..WORDS {
        out[w] = out[w - 1] + mask[w - 1].count_ones() as usize;
    }
    out
}

impl NarrowBand {
    /// A band without active voxels.
    pub fn empty(voxel_size: f32, half_width: f32) -> NarrowBand {
        NarrowBand {
            voxel_size,
            half_width,
            background: half_width * voxel_size,
            ..Default::default()
        }
    }

    /// A band of the given voxels (any order), e.g. a field computed elsewhere; the
    /// message says what is wrong with a duplicate voxel or a value that is not finite or
    /// not within the background.
    pub fn from_voxels(
        voxel_size: f32,
        half_width: f32,
        voxels: impl IntoIterator<Item = ([i32; 3], f32)>,
    ) -> std::result::Result<NarrowBand, String> {
        let mut band = NarrowBand::empty(voxel_size, half_width);
        let mut v: Vec<([i32; 3], usize, usize, f32)> = voxels
            .into_iter()
            .map(|(ijk, x)| {
                let (o, w, b) = split(ijk);
                (o, w, b, x)
            })
            .collect();
        v.sort_unstable_by_key(|x| (x.0, x.1, x.2));
        for (k, &(o, w, b, x)) in v.iter().enumerate() {
            if band.origins.last() != Some(&o) {
                band.push_leaf(o, [0; WORDS], &[]);
            }
            let mask = band.masks.last_mut().expect("a leaf was pushed");
            if mask[w] >> b & 1 == 1 {
                let ijk = voxel(o, w, b);
                return Err(format!("voxel {ijk:?} is given twice (entry {k})"));
            }
            mask[w] |= 1 << b;
            band.values.push(x);
        }
        band.check()?;
        Ok(band)
    }

    /// Appends a leaf after the last one (its origin must be greater) with the values of its
    /// active voxels in mask bit order.
    pub(crate) fn push_leaf(&mut self, origin: [i32; 3], mask: [u64; WORDS], values: &[f32]) {
        debug_assert!(self.origins.last().is_none_or(|l| *l < origin));
        debug_assert_eq!(
            mask.iter().map(|w| w.count_ones() as usize).sum::<usize>(),
            values.len()
        );
        self.origins.push(origin);
        self.masks.push(mask);
        self.starts.push(self.values.len());
        self.values.extend_from_slice(values);
    }

    /// Number of active voxels.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// True without active voxels.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The leaves' origins (multiples of 8, sorted lexicographically, unique).
    pub fn leaf_origins(&self) -> &[[i32; 3]] {
        &self.origins
    }

    /// The leaves' masks: bit `lj·8 + lk` of word `li` for voxel `origin + (li, lj, lk)`.
    pub fn leaf_masks(&self) -> &[[u64; 8]] {
        &self.masks
    }

    /// The active voxels' values, leaf by leaf in mask bit order (as [`NarrowBand::iter`]).
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// The active values, to change in place (their signs stay those of a closed band).
    pub(crate) fn values_mut(&mut self) -> &mut [f32] {
        &mut self.values
    }

    /// The active voxels and their values, leaf by leaf (leaves in origin order, each leaf's
    /// voxels in `(i, j, k)` order).
    pub fn iter(&self) -> impl Iterator<Item = ([i32; 3], f32)> + '_ {
        self.origins
            .iter()
            .zip(&self.masks)
            .flat_map(|(o, m)| {
                (0..WORDS).flat_map(move |w| Bits(m[w]).map(move |b| voxel(*o, w, b)))
            })
            .zip(self.values.iter().copied())
    }

    /// The leaf with this origin.
    fn leaf(&self, origin: [i32; 3]) -> Option<usize> {
        self.origins.binary_search(&origin).ok()
    }

    /// Index in `values` of bit `b` of word `w` of leaf `n`, `None` when inactive.
    #[inline]
    fn index(&self, n: usize, pre: &[usize; WORDS], w: usize, b: usize) -> Option<usize> {
        let word = self.masks[n][w];
        (word >> b & 1 == 1)
            .then(|| self.starts[n] + pre[w] + (word & ((1u64 << b) - 1)).count_ones() as usize)
    }

    /// The value of an active voxel, `None` when inactive.
    pub fn get(&self, ijk: [i32; 3]) -> Option<f32> {
        let (o, w, b) = split(ijk);
        let n = self.leaf(o)?;
        self.index(n, &prefix(&self.masks[n]), w, b)
            .map(|i| self.values[i])
    }

    /// The nearest active voxel of the `k` column through `ijk`, above it (`up`) or below:
    /// its distance in voxels and its value.
    fn column_nearest(&self, ijk: [i32; 3], up: bool) -> Option<(i32, f32)> {
        let (o, w, b) = split(ijk);
        let (lj, lk) = (b / WORDS, b % WORDS);
        let at = self.origins.binary_search(&o);
        let same = |n: usize| self.origins[n][0] == o[0] && self.origins[n][1] == o[1];
        let row_of = |n: usize| {
            let mut row = (self.masks[n][w] >> (lj * WORDS)) & 0xff;
            if self.origins[n][2] == o[2] {
                // Only the voxels beyond `ijk` in its own leaf.
                row &= if up {
                    !((2u64 << lk) - 1)
                } else {
                    (1u64 << lk) - 1
                };
            }
            row
        };
        let hit = |n: usize, row: u64| {
            let lk = if up {
                row.trailing_zeros()
            } else {
                63 - row.leading_zeros()
            } as usize;
            let k = self.origins[n][2] + lk as i32;
            let i = self
                .index(n, &prefix(&self.masks[n]), w, lj * WORDS + lk)
                .expect("a set bit");
            ((k - ijk[2]).abs(), self.values[i])
        };
        if up {
            let start = match at {
                Ok(n) | Err(n) => n,
            };
            (start..self.origins.len())
                .take_while(|&n| same(n))
                .find_map(|n| Some(row_of(n)).filter(|&r| r != 0).map(|r| hit(n, r)))
        } else {
            let end = match at {
                Ok(n) => n + 1,
                Err(n) => n,
            };
            (0..end)
                .rev()
                .take_while(|&n| same(n))
                .find_map(|n| Some(row_of(n)).filter(|&r| r != 0).map(|r| hit(n, r)))
        }
    }

    /// The value of any voxel: active voxels their value, inactive ones `±background` with
    /// the sign a signed flood fill gives them: that of the nearest active voxel along their
    /// `k` column (the first one met from an inactive region borders it, and a closed band
    /// gives all the borders of a region one sign; the one above on a tie), `+background` on
    /// an empty column.
    pub fn value_at(&self, ijk: [i32; 3]) -> f32 {
        if let Some(v) = self.get(ijk) {
            return v;
        }
        let pick = match (
            self.column_nearest(ijk, true),
            self.column_nearest(ijk, false),
        ) {
            (Some(a), Some(b)) => Some(if b.0 < a.0 { b.1 } else { a.1 }),
            (a, b) => a.or(b).map(|x| x.1),
        };
        match pick {
            Some(v) if v < 0.0 => -self.background,
            _ => self.background,
        }
    }

    /// Trilinear interpolation of [`NarrowBand::value_at`] at a world point.
    pub fn sample(&self, p: &Vec3) -> f32 {
        let inv = 1.0 / self.voxel_size;
        let g = p * inv;
        let base = [floor_i32(g.x), floor_i32(g.y), floor_i32(g.z)];
        let t = [
            g.x - base[0] as f32,
            g.y - base[1] as f32,
            g.z - base[2] as f32,
        ];
        let mut acc = 0.0f32;
        for c in 0..8 {
            let o = [c >> 2 & 1, c >> 1 & 1, c & 1];
            let w = (0..3)
                .map(|a| if o[a] == 1 { t[a] } else { 1.0 - t[a] })
                .product::<f32>();
            if w == 0.0 {
                continue;
            }
            let ijk = [
                base[0].saturating_add(o[0]),
                base[1].saturating_add(o[1]),
                base[2].saturating_add(o[2]),
            ];
            acc += w * self.value_at(ijk);
        }
        acc
    }

    /// Calls `f(index, ijk, [k, j, i])` for every active voxel in [`NarrowBand::iter`]'s
    /// order, with the indices (in `values`) of its active +k, +j and +i neighbours.
    pub(crate) fn for_each_with_neighbours(
        &self,
        mut f: impl FnMut(usize, [i32; 3], [Option<usize>; 3]),
    ) {
        let table = self.neighbour_leaves();
        for (n, nb) in table.iter().enumerate() {
            let o = self.origins[n];
            // Mask prefixes of this leaf and of its +i, +j, +k neighbours (slots 1, 3, 5).
            let pre = |m: u32| (m != u32::MAX).then(|| prefix(&self.masks[m as usize]));
            let own = prefix(&self.masks[n]);
            let ahead = [pre(nb[1]), pre(nb[3]), pre(nb[5])];
            let mut idx = self.starts[n];
            for w in 0..WORDS {
                for b in Bits(self.masks[n][w]) {
                    let ijk = voxel(o, w, b);
                    let all = neighbours(n as u32, nb, w, b);
                    // +k, +j, +i: slots 5, 3, 1 and their prefixes.
                    let at = |slot: usize| {
                        let (m, w2, b2) = all[slot];
                        if m as usize == n {
                            self.index(n, &own, w2, b2)
                        } else {
                            let p = ahead[slot / 2].as_ref()?;
                            self.index(m as usize, p, w2, b2)
                        }
                    };
                    f(idx, ijk, [at(5), at(3), at(1)]);
                    idx += 1;
                }
            }
        }
    }

    /// The six neighbour leaves of every leaf (−i, +i, −j, +j, −k, +k; `u32::MAX` when
    /// absent).
    pub(super) fn neighbour_leaves(&self) -> Vec<[u32; 6]> {
        self.origins
            .par_iter()
            .map(|o| {
                let mut out = [u32::MAX; 6];
                for a in 0..3 {
                    for (s, d) in [(0, -BRICK), (1, BRICK)] {
                        let mut c = *o;
                        if let Some(x) = c[a].checked_add(d) {
                            c[a] = x;
                            if let Some(n) = self.leaf(c) {
                                out[2 * a + s] = n as u32;
                            }
                        }
                    }
                }
                out
            })
            .collect()
    }

    /// Per leaf, the active voxels with negative values, in the masks' layout.
    pub(super) fn inside_masks(&self) -> Vec<[u64; WORDS]> {
        (0..self.masks.len())
            .into_par_iter()
            .map(|n| {
                let mut out = [0u64; WORDS];
                let mut values = self.values[self.starts[n]..].iter();
                for (w, o) in out.iter_mut().enumerate() {
                    for b in Bits(self.masks[n][w]) {
                        if *values.next().expect("a value per active voxel") < 0.0 {
                            *o |= 1 << b;
                        }
                    }
                }
                out
            })
            .collect()
    }

    /// Index in [`NarrowBand::values`] of the active voxel at bit `b` of word `w` of leaf `n`.
    pub(super) fn index_of(&self, n: usize, w: usize, b: usize) -> usize {
        self.index(n, &prefix(&self.masks[n]), w, b)
            .expect("an active voxel")
    }

    /// Deactivates the voxels set in `gone` (a mask per leaf, in the leaves' layout); leaves
    /// left empty go.
    pub(crate) fn deactivate(&mut self, gone: &[[u64; WORDS]]) {
        debug_assert_eq!(gone.len(), self.origins.len());
        let (mut kept, mut leaves, mut idx) = (0usize, 0usize, 0usize);
        for (n, g) in gone.iter().enumerate() {
            let mask = self.masks[n];
            let start = kept;
            for w in 0..WORDS {
                for b in Bits(mask[w]) {
                    if g[w] >> b & 1 == 0 {
                        self.values[kept] = self.values[idx];
                        kept += 1;
                    }
                    idx += 1;
                }
            }
            if kept > start {
                self.origins[leaves] = self.origins[n];
                self.masks[leaves] = [0, 1, 2, 3, 4, 5, 6, 7].map(|w| mask[w] & !g[w]);
                self.starts[leaves] = start;
                leaves += 1;
            }
        }
        self.values.truncate(kept);
        self.origins.truncate(leaves);
        self.masks.truncate(leaves);
        self.starts.truncate(leaves);
    }

    /// The points where the surface crosses an edge between two active voxels of opposite
    /// sign (linear interpolation of the values along the edge), in world units and
    /// [`NarrowBand::iter`]'s order.
    pub fn zero_crossings(&self) -> Vec<Vec3> {
        let mut out = Vec::new();
        let v = &self.values;
        self.for_each_with_neighbours(|i, c, nbs| {
            for (axis, j) in nbs.into_iter().enumerate() {
                let Some(j) = j else { continue };
                if (v[i] < 0.0) != (v[j] < 0.0) {
                    let t = v[i] / (v[i] - v[j]);
                    let mut x = Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32);
                    // nbs are +k, +j, +i.
                    x[2 - axis] += t;
                    out.push(x * self.voxel_size);
                }
            }
        });
        out
    }

    /// Smallest and largest active coordinates per axis, `None` when empty.
    pub fn bounds(&self) -> Option<([i32; 3], [i32; 3])> {
        let mut lo = [i32::MAX; 3];
        let mut hi = [i32::MIN; 3];
        for (c, _) in self.iter() {
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
        }
        (!self.is_empty()).then_some((lo, hi))
    }

    /// Checks the invariants of the storage (sorted unique leaves with active voxels,
    /// consistent counts, finite values within the background, consistent scalars); the
    /// message says what is wrong.
    pub fn check(&self) -> std::result::Result<(), String> {
        if !(self.voxel_size.is_finite() && self.voxel_size > 0.0) {
            return Err(format!("voxel size {}", self.voxel_size));
        }
        if (self.background - self.half_width * self.voxel_size).abs() > 1e-6 * self.background {
            return Err("background is not half_width · voxel_size".into());
        }
        let n = self.origins.len();
        if self.masks.len() != n || self.starts.len() != n {
            return Err(format!(
                "{n} leaf origins, {} masks and {} starts",
                self.masks.len(),
                self.starts.len()
            ));
        }
        if let Some(w) = self.origins.windows(2).position(|w| w[0] >= w[1]) {
            return Err(format!(
                "leaves not sorted and unique at {w}: {:?} then {:?}",
                self.origins[w],
                self.origins[w + 1]
            ));
        }
        let mut count = 0usize;
        for (k, (o, m)) in self.origins.iter().zip(&self.masks).enumerate() {
            if o.iter().any(|c| c.rem_euclid(BRICK) != 0) {
                return Err(format!("leaf origin {o:?} is not a multiple of {BRICK}"));
            }
            if m.iter().all(|&w| w == 0) {
                return Err(format!("leaf {o:?} has no active voxel"));
            }
            if self.starts[k] != count {
                return Err(format!(
                    "leaf {o:?} starts at {}, not {count}",
                    self.starts[k]
                ));
            }
            count += m.iter().map(|w| w.count_ones() as usize).sum::<usize>();
        }
        if count != self.values.len() {
            return Err(format!(
                "{count} active voxels but {} values",
                self.values.len()
            ));
        }
        if let Some((c, v)) = self
            .iter()
            .find(|(_, v)| !(v.is_finite() && v.abs() < self.background))
        {
            return Err(format!(
                "value {v} at {c:?} is not finite or not within ±{}",
                self.background
            ));
        }
        Ok(())
    }

    /// Signs of every voxel of the box `lo..=hi` reconstructed by flood fill over the
    /// inactive voxels (6-connected), with a report of the regions whose borders disagree
    /// (a leak: the band is open there). A diagnostic for tests and demos; refuses boxes of
    /// more than `max_voxels` voxels.
    pub fn flood_fill(
        &self,
        lo: [i32; 3],
        hi: [i32; 3],
        max_voxels: usize,
    ) -> std::result::Result<FloodFill, String> {
        let dims: Vec<i64> = (0..3).map(|a| hi[a] as i64 - lo[a] as i64 + 1).collect();
        if dims.iter().any(|&d| d <= 0) {
            return Err("empty box".into());
        }
        let total = dims[0] * dims[1] * dims[2];
        if total as u128 > max_voxels as u128 {
            return Err(format!("box of {total} voxels exceeds {max_voxels}"));
        }
        let (nx, ny, nz) = (dims[0] as usize, dims[1] as usize, dims[2] as usize);
        let idx = |i: usize, j: usize, k: usize| (i * ny + j) * nz + k;
        // value per voxel: NaN = inactive.
        let mut val = vec![f32::NAN; total as usize];
        for (c, v) in self.iter() {
            if (0..3).all(|a| c[a] >= lo[a] && c[a] <= hi[a]) {
                val[idx(
                    (c[0] - lo[0]) as usize,
                    (c[1] - lo[1]) as usize,
                    (c[2] - lo[2]) as usize,
                )] = v;
            }
        }
        let mut label = vec![u32::MAX; total as usize];
        // Per region: touches negative, touches positive, touches the box boundary.
        let mut regions: Vec<[bool; 3]> = Vec::new();
        let mut first: Vec<usize> = Vec::new();
        let mut stack = Vec::new();
        for start in 0..total as usize {
            if !val[start].is_nan() || label[start] != u32::MAX {
                continue;
            }
            let r = regions.len() as u32;
            first.push(start);
            let mut info = [false; 3];
            label[start] = r;
            stack.push(start);
            while let Some(v) = stack.pop() {
                let k = v % nz;
                let j = (v / nz) % ny;
                let i = v / (nz * ny);
                if i == 0 || j == 0 || k == 0 || i == nx - 1 || j == ny - 1 || k == nz - 1 {
                    info[2] = true;
                }
                let mut visit = |w: usize| {
                    let x = val[w];
                    if x.is_nan() {
                        if label[w] == u32::MAX {
                            label[w] = r;
                            stack.push(w);
                        }
                    } else if x < 0.0 {
                        info[0] = true;
                    } else {
                        info[1] = true;
                    }
                };
                if i > 0 {
                    visit(v - nz * ny);
                }
                if i + 1 < nx {
                    visit(v + nz * ny);
                }
                if j > 0 {
                    visit(v - nz);
                }
                if j + 1 < ny {
                    visit(v + nz);
                }
                if k > 0 {
                    visit(v - 1);
                }
                if k + 1 < nz {
                    visit(v + 1);
                }
            }
            regions.push(info);
        }
        let region_sign: Vec<i8> = regions
            .iter()
            .map(|r| match (r[0], r[1], r[2]) {
                (true, false, false) => -1,
                _ => 1,
            })
            .collect();
        let sign = val
            .iter()
            .zip(&label)
            .map(|(&v, &l)| {
                if !v.is_nan() {
                    if v < 0.0 {
                        -1
                    } else {
                        1
                    }
                } else {
                    region_sign[l as usize]
                }
            })
            .collect();
        let voxel = |v: usize| {
            [
                lo[0] + (v / (nz * ny)) as i32,
                lo[1] + ((v / nz) % ny) as i32,
                lo[2] + (v % nz) as i32,
            ]
        };
        let example = regions
            .iter()
            .position(|r| r[0] && (r[1] || r[2]))
            .map(|r| voxel(first[r]));
        Ok(FloodFill {
            example,
            lo,
            dims: [nx, ny, nz],
            sign,
            regions: regions.len(),
            leaks: regions.iter().filter(|r| r[0] && r[1]).count(),
            open_to_outside: regions.iter().filter(|r| r[0] && r[2]).count(),
            inside_regions: regions.iter().filter(|r| r[0] && !r[1] && !r[2]).count(),
        })
    }
}

/// Result of [`NarrowBand::flood_fill`].
#[derive(Clone, Debug)]
pub struct FloodFill {
    /// Lowest voxel of the box.
    pub lo: [i32; 3],
    /// Box size in voxels.
    pub dims: [usize; 3],
    /// Sign per voxel (−1 inside, +1 outside), `(i, j, k)` row-major with `k` fastest.
    pub sign: Vec<i8>,
    /// Connected regions of inactive voxels.
    pub regions: usize,
    /// Regions bordered by both negative and positive voxels (the band is open there).
    pub leaks: usize,
    /// Regions touching the box boundary and bordered by negative voxels (the inside is
    /// connected to the outside).
    pub open_to_outside: usize,
    /// Enclosed regions bordered by negative voxels only (deep insides).
    pub inside_regions: usize,
    /// A voxel of the first region that leaks or is open to the outside, if any.
    pub example: Option<[i32; 3]>,
}

impl FloodFill {
    /// The sign of voxel `ijk` (inside the box).
    pub fn sign_at(&self, ijk: [i32; 3]) -> i8 {
        let [nx, ny, nz] = self.dims;
        let o: Vec<usize> = (0..3).map(|a| (ijk[a] - self.lo[a]) as usize).collect();
        debug_assert!(o[0] < nx && o[1] < ny && o[2] < nz);
        self.sign[(o[0] * ny + o[1]) * nz + o[2]]
    }
}

/// The six neighbours of local voxel `(w, b)` of leaf `leaf` (word `w` = local i, bit `b` =
/// local j·8 + k), `nb` its neighbour leaves, in the order of
/// [`NarrowBand::neighbour_leaves`]: `(leaf, w, b)`, the leaf `u32::MAX` when the neighbour's
/// leaf is absent.
#[inline]
pub(super) fn neighbours(leaf: u32, nb: &[u32; 6], w: usize, b: usize) -> [(u32, usize, usize); 6] {
    let (lj, lk) = (b / WORDS, b % WORDS);
    let last = WORDS - 1;
    [
        if w > 0 {
            (leaf, w - 1, b)
        } else {
            (nb[0], last, b)
        },
        if w < last {
            (leaf, w + 1, b)
        } else {
            (nb[1], 0, b)
        },
        if lj > 0 {
            (leaf, w, b - WORDS)
        } else {
            (nb[2], w, last * WORDS + lk)
        },
        if lj < last {
            (leaf, w, b + WORDS)
        } else {
            (nb[3], w, lk)
        },
        if lk > 0 {
            (leaf, w, b - 1)
        } else {
            (nb[4], w, lj * WORDS + last)
        },
        if lk < last {
            (leaf, w, b + 1)
        } else {
            (nb[5], w, lj * WORDS)
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hash::{hash3, unit};
    use std::collections::BTreeMap;

    /// Voxels in a box straddling leaf borders and the origin, about a third active, values
    /// of both signs.
    fn scattered(seed: u64) -> BTreeMap<[i32; 3], f32> {
        let mut m = BTreeMap::new();
        for i in -11..13 {
            for j in -9..10 {
                for k in -17..18 {
                    let at = |s: u64| {
                        unit(hash3(
                            s,
                            (i + 100) as u64,
                            ((j + 100) * 1000 + k + 100) as u64,
                        ))
                    };
                    if at(seed) < 0.35 {
                        m.insert([i, j, k], 0.29 * (2.0 * at(seed + 1) - 1.0));
                    }
                }
            }
        }
        m
    }

    fn band_of(m: &BTreeMap<[i32; 3], f32>) -> NarrowBand {
        // Given in reverse order: the order of the input does not matter.
        NarrowBand::from_voxels(0.1, 3.0, m.iter().rev().map(|(c, v)| (*c, *v))).unwrap()
    }

    #[test]
    fn leaves_hold_the_voxels_and_answer_as_a_sorted_list_does() {
        let m = scattered(7);
        let b = band_of(&m);
        b.check().unwrap();
        assert_eq!(b.len(), m.len());
        let mut got: Vec<([i32; 3], f32)> = b.iter().collect();
        got.sort_by_key(|x| x.0);
        assert_eq!(got, m.iter().map(|(c, v)| (*c, *v)).collect::<Vec<_>>());
        // value_at: the voxel's value, else the sign of the nearest active voxel of its k
        // column (the one above on a tie), +background on an empty column.
        let column = |c: [i32; 3]| {
            let above = m.range(c..[c[0], c[1], i32::MAX]).next();
            let below = m.range([c[0], c[1], i32::MIN]..c).next_back();
            let pick = match (above, below) {
                (Some(a), Some(b)) => Some(if c[2] - b.0[2] < a.0[2] - c[2] { b } else { a }),
                (a, b) => a.or(b),
            };
            match pick {
                Some((_, v)) if *v < 0.0 => -b.background,
                _ => b.background,
            }
        };
        for i in -13..15 {
            for j in -10..12 {
                for k in -19..20 {
                    let c = [i, j, k];
                    let want = m.get(&c).copied().unwrap_or_else(|| column(c));
                    assert_eq!(b.value_at(c), want, "{c:?}");
                    assert_eq!(b.get(c), m.get(&c).copied(), "{c:?}");
                }
            }
        }
        let (lo, hi) = b.bounds().unwrap();
        assert_eq!((lo, hi), ([-11, -9, -17], [12, 9, 17]));
    }

    #[test]
    fn neighbours_and_zero_crossings_match_a_search() {
        let m = scattered(11);
        let b = band_of(&m);
        let index: BTreeMap<[i32; 3], usize> =
            b.iter().enumerate().map(|(i, (c, _))| (c, i)).collect();
        let mut seen = 0;
        b.for_each_with_neighbours(|i, c, nbs| {
            assert_eq!(index[&c], i);
            for (a, got) in nbs.into_iter().enumerate() {
                let mut n = c;
                n[2 - a] += 1;
                assert_eq!(got, index.get(&n).copied(), "{c:?} axis {a}");
            }
            seen += 1;
        });
        assert_eq!(seen, m.len());
        let mut want = Vec::new();
        for (c, &v) in &m {
            for a in 0..3 {
                let mut n = *c;
                n[a] += 1;
                if let Some(&w) = m.get(&n) {
                    if (v < 0.0) != (w < 0.0) {
                        let mut x = Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32);
                        x[a] += v / (v - w);
                        want.push(x * 0.1);
                    }
                }
            }
        }
        let key = |p: &Vec3| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
        let mut got = b.zero_crossings();
        got.sort_by_key(key);
        want.sort_by_key(key);
        assert!(!want.is_empty());
        assert_eq!(got, want);
    }

    #[test]
    fn deactivating_drops_voxels_and_empty_leaves() {
        let m = scattered(3);
        let mut b = band_of(&m);
        // Everything in the leaf at the origin goes, and every third voxel elsewhere.
        let flags: Vec<bool> = b
            .iter()
            .enumerate()
            .map(|(i, (c, _))| c.iter().all(|&x| (0..8).contains(&x)) || i % 3 == 0)
            .collect();
        let kept: Vec<([i32; 3], f32)> =
            b.iter().zip(&flags).filter(|x| !x.1).map(|x| x.0).collect();
        let mut gone = vec![[0u64; WORDS]; b.leaf_origins().len()];
        let mut f = flags.iter();
        for (l, m) in b.leaf_masks().iter().enumerate() {
            for w in 0..WORDS {
                for bit in Bits(m[w]) {
                    if *f.next().unwrap() {
                        gone[l][w] |= 1 << bit;
                    }
                }
            }
        }
        b.deactivate(&gone);
        b.check().unwrap();
        assert_eq!(b.iter().collect::<Vec<_>>(), kept);
        assert!(!b.leaf_origins().contains(&[0, 0, 0]));
    }

    #[test]
    fn bad_voxels_are_refused() {
        let dup = NarrowBand::from_voxels(0.1, 3.0, [([1, 2, 3], 0.1), ([1, 2, 3], 0.2)]);
        assert!(dup.unwrap_err().contains("[1, 2, 3] is given twice"));
        for v in [0.3, -0.5, f32::NAN] {
            let e = NarrowBand::from_voxels(0.1, 3.0, [([0, 0, 0], v)]).unwrap_err();
            assert!(e.contains("not finite or not within"), "{e}");
        }
        assert!(NarrowBand::from_voxels(0.0, 3.0, []).is_err());
        let e = NarrowBand::from_voxels(0.1, 3.0, []).unwrap();
        assert!(e.is_empty() && e.bounds().is_none());
        assert_eq!(e.value_at([0, 0, 0]), e.background);
    }
}
