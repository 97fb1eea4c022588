//! Neighbour lists in compressed rows (the clouds' own lists and the frame's candidate lists).

use crate::grid::Grid;
use crate::math::Vec3;
use rayon::prelude::*;

/// Neighbour lists in compressed rows: for each query point, the indices of the points of a
/// grid within a radius, in the grid's (deterministic) query order.
pub(crate) struct Lists {
    pub(super) start: Vec<u32>,
    pub(super) idx: Vec<u32>,
}

impl Lists {
    /// The lists of every point of `queries` over `grid` at `radius`.
    pub(crate) fn build(grid: &Grid, queries: &[Vec3], radius: f32) -> Lists {
        Lists::from_rows(queries.len(), |i, out| {
            grid.collect_within(&queries[i], radius, out)
        })
    }

    /// Lists of rows `0..n`, row `i` appended to `out` by `row(i, out)`. Rows are made in
    /// parallel blocks, a few blocks at a time appended in order (the same lists whatever the
    /// threads; the blocks in flight are the only copy besides the result).
    pub(crate) fn from_rows<F: Fn(usize, &mut Vec<u32>) + Sync>(n: usize, row: F) -> Lists {
        const BLOCK: usize = 1024;
        const WAVE: usize = 8 * BLOCK;
        let mut start = Vec::with_capacity(n + 1);
        start.push(0u32);
        let mut idx: Vec<u32> = Vec::new();
        for w0 in (0..n).step_by(WAVE) {
            let w1 = (w0 + WAVE).min(n);
            // Room for a block's lists at the mean row length so far (a block growing by
            // doubling holds up to twice its lists).
            let per_row = idx.len().div_ceil(w0.max(1));
            let blocks: Vec<(Vec<u32>, Vec<u32>)> = (w0..w1)
                .step_by(BLOCK)
                .collect::<Vec<usize>>()
                .into_par_iter()
                .with_max_len(1)
                .map(|b0| {
                    let b1 = (b0 + BLOCK).min(w1);
                    let mut counts = Vec::with_capacity(b1 - b0);
                    let mut out = Vec::with_capacity((b1 - b0) * (per_row + 1));
                    for i in b0..b1 {
                        let before = out.len();
                        row(i, &mut out);
                        counts.push((out.len() - before) as u32);
                    }
                    (counts, out)
                })
                .collect();
            for (counts, _) in &blocks {
                let mut s = *start.last().unwrap_or(&0);
                for &c in counts {
                    s += c;
                    start.push(s);
                }
            }
            // The wave's lists copied into place side by side (the copies and the page faults
            // of the new memory spread over the threads), into room reserved exactly (a
            // doubling would leave up to half the lists' memory unused while they live).
            let total: usize = blocks.iter().map(|b| b.1.len()).sum();
            idx.reserve_exact(total);
            let parts = crate::par::split_lens(
                &mut idx.spare_capacity_mut()[..total],
                blocks.iter().map(|b| b.1.len()),
            );
            parts
                .into_par_iter()
                .zip(&blocks)
                .for_each(|(dst, (_, src))| {
                    for (d, &s) in dst.iter_mut().zip(src.iter()) {
                        d.write(s);
                    }
                });
            // SAFETY: the `total` entries after the old length were all written just above.
            unsafe { idx.set_len(idx.len() + total) };
        }
        idx.shrink_to_fit();
        Lists { start, idx }
    }

    /// The list of query point `i`.
    #[inline]
    pub(crate) fn of(&self, i: usize) -> &[u32] {
        &self.idx[self.start[i] as usize..self.start[i + 1] as usize]
    }
}
