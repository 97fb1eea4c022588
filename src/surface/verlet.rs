//! Neighbour candidates kept across a frame's maintenance iterations (Verlet lists).
//!
//! Within a frame the points move by a fraction of λf per iteration, so the neighbours within
//! a radius `R` change little. A [`Verlet`] set records, at reference positions `x0`, every
//! member within `R + skin` of each point. While no point has moved more than `skin / 2` from
//! its reference, any two points within `R` of each other now were within `R + skin` at the
//! references, so filtering a point's candidates by their current distance gives exactly its
//! neighbours within `R` — without a grid query. When some point moved farther, the set is
//! built again ([`Verlet::refresh`] checks and repairs it).
//!
//! Deleted points are dropped ([`Verlet::retain`]) and points born during the frame are added
//! with their own candidates ([`Verlet::add`]), so the lists follow the surface through the
//! whole frame. Every list is in a deterministic order (grid order at the references, points
//! added later after), whatever the thread count.
//!
//! Candidates are member *ranks* (the member's place among the members in the order they were
//! given, members added later after them): with every point a member the rank is the point
//! index, and with a subset it is the index of the member in a cloud over that subset (given in
//! rank order), so a cloud walks the lists without a translation.

use super::lists::Lists;
use crate::grid::Grid;
use crate::math::Vec3;
use rayon::prelude::*;
use std::sync::atomic::{AtomicU32, Ordering};

/// Marks a grid slot whose point was deleted, or a point that is not a member.
const DEAD: u32 = u32::MAX;

/// More than one moved point in this many builds the lists again instead of moving them one
/// by one.
const MOVERS_PER_REBUILD: usize = 20;

/// Candidate neighbour lists of every point over a set of members.
pub(crate) struct Verlet {
    /// Radius plus skin: the candidate radius at the references.
    reach: f32,
    /// Largest displacement from the references the lists stay exact for.
    half_skin: f32,
    /// Reference position of every point.
    x0: Vec<Vec3>,
    /// The point of each member rank, and the rank of each point (`DEAD`: not a member);
    /// `None`: every point is a member (also the ones added later) and ranks are points.
    rank_point: Option<Vec<u32>>,
    rank_of: Option<Vec<u32>>,
    /// Grid over the members' references: `slot_rank[k]` is the rank in slot `k` (`DEAD` once
    /// moved out or deleted), `rank_slot[r]` the slot of rank `r` (`DEAD`: not in the grid).
    grid: Grid,
    slot_rank: Vec<u32>,
    rank_slot: Vec<u32>,
    /// Members outside the grid (moved or born during the frame), by rank, and a grid over
    /// their references (entry `k` is `extra[k]`): thousands of them join during a first
    /// frame, too many to walk for every query.
    extra: Vec<u32>,
    extra_grid: Grid,
    /// The candidates (ranks) of every point.
    lists: Rows,
    /// How many times the set was built, and the seconds it took (for the logs).
    pub(crate) builds: u32,
    pub(crate) build_secs: f64,
}

impl Verlet {
    /// The candidates within `radius + skin` of every point of `x` among `members` (distinct;
    /// every point when `None`, and then points added later are members too).
    pub(crate) fn new(x: &[Vec3], members: Option<&[u32]>, radius: f32, skin: f32) -> Verlet {
        let mut v = Verlet {
            reach: radius + skin,
            half_skin: 0.5 * skin,
            x0: Vec::new(),
            rank_point: None,
            rank_of: None,
            grid: Grid::build(&[], 1.0),
            slot_rank: Vec::new(),
            rank_slot: Vec::new(),
            extra: Vec::new(),
            extra_grid: Grid::build(&[], 1.0),
            lists: Rows::default(),
            builds: 0,
            build_secs: 0.0,
        };
        v.rebuild(x, members);
        v
    }

    /// Builds the lists again at the current positions (the members given again).
    pub(crate) fn rebuild(&mut self, x: &[Vec3], members: Option<&[u32]>) {
        debug_assert!(members.is_none_or(|m| {
            let mut seen = vec![false; x.len()];
            m.iter()
                .all(|&i| !std::mem::replace(&mut seen[i as usize], true))
        }));
        let t = std::time::Instant::now();
        // The old lists go first (not alongside the new ones).
        self.lists = Rows::default();
        self.x0 = x.to_vec();
        let mpos: Vec<Vec3> = match members {
            Some(m) => m.iter().map(|&i| x[i as usize]).collect(),
            None => x.to_vec(),
        };
        self.rank_point = members.map(|m| m.to_vec());
        self.rank_of = members.map(|m| {
            let mut r = vec![DEAD; x.len()];
            for (k, &i) in m.iter().enumerate() {
                r[i as usize] = k as u32;
            }
            r
        });
        self.grid = Grid::build(&mpos, self.reach.max(1e-12));
        self.slot_rank = self.grid.order().to_vec();
        self.rank_slot = vec![DEAD; mpos.len()];
        for (k, &r) in self.slot_rank.iter().enumerate() {
            self.rank_slot[r as usize] = k as u32;
        }
        self.extra.clear();
        self.index_extra();
        let (grid, reach) = (&self.grid, self.reach);
        let slack = if members.is_none() { ROW_SLACK } else { 0 };
        self.lists = Rows::from_rows(x.len(), slack, |i, out| {
            grid.collect_within(&x[i], reach, out)
        });
        self.builds += 1;
        self.build_secs += t.elapsed().as_secs_f64();
    }

    /// The point of member rank `r`.
    #[inline(always)]
    fn point(&self, r: u32) -> usize {
        match &self.rank_point {
            Some(p) => p[r as usize] as usize,
            None => r as usize,
        }
    }

    /// The rank of point `i` (`DEAD` when it is not a member).
    #[inline(always)]
    fn rank(&self, i: usize) -> u32 {
        match &self.rank_of {
            Some(r) => r[i],
            None => i as u32,
        }
    }

    /// Number of members.
    pub(crate) fn members(&self) -> usize {
        self.rank_point.as_ref().map_or(self.x0.len(), |r| r.len())
    }

    /// The members' points by rank (`None`: every point is a member).
    pub(crate) fn member_points(&self) -> Option<&[u32]> {
        self.rank_point.as_deref()
    }

    /// True when some member lies within `radius` (at most the set's radius) of point `i` at
    /// the positions `x` (which must fit): found among the point's candidates.
    #[inline]
    pub(crate) fn covered(&self, x: &[Vec3], i: usize, radius: f32) -> bool {
        debug_assert!(radius <= self.reach - 2.0 * self.half_skin + 1e-6);
        let (p, r2) = (&x[i], radius * radius);
        self.candidates(i)
            .iter()
            .any(|&r| dist2(&x[self.point(r)], p) < r2)
    }

    /// Makes the points `new` (distinct, not members yet) members of a set over a subset, with
    /// the ranks after the existing ones in the order given: each joins the lists of the
    /// points whose references lie within the reach of its own reference (found through
    /// `all`, a set over every point fitting `x`), as a moved member would.
    pub(crate) fn add_members(&mut self, x: &[Vec3], new: &[u32], all: &Verlet) {
        let (Some(rank_point), Some(rank_of)) = (&mut self.rank_point, &mut self.rank_of) else {
            panic!("members are added to a set over a subset only");
        };
        if new.is_empty() {
            return;
        }
        let first = rank_point.len() as u32;
        self.rank_slot.reserve_exact(new.len());
        self.extra.reserve_exact(new.len());
        for (k, &m) in new.iter().enumerate() {
            debug_assert_eq!(rank_of[m as usize], DEAD, "point {m} is a member already");
            let r = first + k as u32;
            rank_of[m as usize] = r;
            rank_point.push(m);
            self.rank_slot.push(DEAD);
            self.extra.push(r);
        }
        self.index_extra();
        // |x0_i − x0_m| < reach implies |x_i − x0_m| < reach + half the skin.
        let (x0, reach) = (&self.x0, self.reach);
        let r2 = reach * reach;
        let mut pairs: Vec<(u32, u32)> = crate::par::par_append(new.len(), |k, _: &mut (), out| {
            let p = x0[new[k] as usize];
            all.for_each_within(x, &p, reach + self.half_skin, |i, _| {
                if dist2(&x0[i as usize], &p) < r2 {
                    out.push((i, first + k as u32));
                }
            });
        });
        pairs.par_sort_unstable();
        self.insert(&pairs, Vec::new());
    }

    /// True when every point of `x` is within half the skin of its reference (the lists are
    /// exact for `x`; [`Verlet::refresh`] makes it so).
    #[cfg(test)]
    pub(crate) fn fits(&self, x: &[Vec3]) -> bool {
        if x.len() != self.x0.len() {
            return false;
        }
        let lim = self.half_skin * self.half_skin;
        x.par_iter()
            .zip(self.x0.par_iter())
            .all(|(a, b)| (a - b).norm_squared() <= lim)
    }

    /// Makes the lists exact for `x` again: the points that moved more than half the skin
    /// from their references (few, usually) get new references at their positions, new
    /// candidates, and (members) a place in the lists of the points now near them; when many
    /// moved, everything is built again. `all`: a set over every point fitting `x` (finds the
    /// points near a moved member when this set's members are a subset; unused otherwise).
    pub(crate) fn refresh(&mut self, x: &[Vec3], all: Option<&Verlet>) {
        debug_assert_eq!(x.len(), self.x0.len());
        let lim = self.half_skin * self.half_skin;
        let movers: Vec<u32> = (0..x.len() as u32)
            .into_par_iter()
            .filter(|&i| (x[i as usize] - self.x0[i as usize]).norm_squared() > lim)
            .collect();
        if movers.is_empty() {
            return;
        }
        let subset = self.rank_point.is_some();
        if movers.len() * MOVERS_PER_REBUILD > x.len() || (subset && all.is_none()) {
            let members = self.rank_point.take();
            self.rebuild(x, members.as_deref());
            return;
        }
        // New references: members out of their grid slots, into the added ones.
        for &m in &movers {
            self.x0[m as usize] = x[m as usize];
            let r = self.rank(m as usize);
            if r != DEAD && self.rank_slot[r as usize] != DEAD {
                self.slot_rank[self.rank_slot[r as usize] as usize] = DEAD;
                self.rank_slot[r as usize] = DEAD;
                self.extra.push(r);
            }
        }
        self.index_extra();
        let r2 = self.reach * self.reach;
        let moved = super::flags::flags_at(&movers, x.len());
        // (point, rank) additions: a moved point's row keeps its old entries (farther ones
        // are filtered out by distance anyway) and gains the new ones; the rows of the points
        // near a moved member gain the member. Each pair comes from one mover only (a row
        // gains a moved member only when its own point did not move), so the sorted pairs
        // are the same however the movers are split between threads.
        let this = &*self;
        let mut pairs: Vec<(u32, u32)> = crate::par::par_append(movers.len(), |k, row, out| {
            let m = movers[k];
            let old = this.candidates(m as usize);
            this.gather_into(&x[m as usize], row);
            out.extend(row.iter().filter(|r| !old.contains(r)).map(|&r| (m, r)));
            let r = this.rank(m as usize);
            if r != DEAD {
                let p = this.x0[m as usize];
                let mut consider = |i: u32| {
                    if !moved[i as usize]
                        && dist2(&this.x0[i as usize], &p) < r2
                        && !this.candidates(i as usize).contains(&r)
                    {
                        out.push((i, r));
                    }
                };
                match all {
                    // Every point a member: ranks are points and the relation is symmetric.
                    _ if !subset => row.iter().for_each(|&i| consider(i)),
                    Some(a) => {
                        a.for_each_within(x, &p, this.reach + this.half_skin, |i, _| consider(i))
                    }
                    None => unreachable!("a subset refreshes with the set over every point"),
                }
            }
        });
        pairs.par_sort_unstable();
        self.insert(&pairs, Vec::new());
    }

    /// Inserts `pairs` (row, entry; sorted) at the ends of their rows and appends `tail` as new
    /// rows.
    fn insert(&mut self, pairs: &[(u32, u32)], tail: Vec<Vec<u32>>) {
        self.lists.insert(pairs);
        // Exactly (a doubling would keep up to twice the lists for the rest of the frame).
        let more: usize = tail.iter().map(|r| r.len() + self.lists.slack).sum();
        self.lists.idx.reserve_exact(more);
        for row in tail {
            self.lists.push_row(&row);
        }
    }

    /// The members within the reach of `p` at their references (slots, then added ones).
    fn gather_into(&self, p: &Vec3, row: &mut Vec<u32>) {
        let r2 = self.reach * self.reach;
        row.clear();
        self.walk(p, self.reach, |r| {
            if dist2(&self.x0[self.point(r)], p) < r2 {
                row.push(r);
            }
            false
        });
    }

    /// Calls `f(rank)` for the members whose references lie in the grid rows near `p` for a
    /// query of `radius` (slots, then added members; deleted ones skipped) until it returns
    /// true; returns whether it did.
    #[inline]
    fn walk<F: FnMut(u32) -> bool>(&self, p: &Vec3, radius: f32, mut f: F) -> bool {
        let eo = self.extra_grid.order();
        self.grid.ranges(p, radius, |s, e| {
            self.slot_rank[s..e].iter().any(|&r| r != DEAD && f(r))
        }) || self.extra_grid.ranges(p, radius, |s, e| {
            eo[s..e].iter().any(|&k| f(self.extra[k as usize]))
        })
    }

    /// Builds the grid over the references of the members in `extra` again.
    fn index_extra(&mut self) {
        let pos: Vec<Vec3> = self.extra.iter().map(|&r| self.x0[self.point(r)]).collect();
        self.extra_grid = Grid::build(&pos, self.reach.max(1e-12));
    }

    /// The candidates of point `i`: the ranks of the members within the reach of its
    /// reference (its own when it is a member).
    #[inline]
    pub(crate) fn candidates(&self, i: usize) -> &[u32] {
        self.lists.of(i)
    }

    /// Calls `f(rank, |p − x|²)` for every member with `|p − x| < radius` at the current
    /// positions `x` (which must fit), for any `p`: slots first, then added members.
    #[inline]
    pub(crate) fn for_each_within<F: FnMut(u32, f32)>(
        &self,
        x: &[Vec3],
        p: &Vec3,
        radius: f32,
        mut f: F,
    ) {
        self.scan(x, p, radius, |r, d2| {
            f(r, d2);
            false
        });
    }

    /// True when some member lies strictly within `radius` of `p` at the positions `x`.
    #[cfg(test)]
    pub(crate) fn any_within(&self, x: &[Vec3], p: &Vec3, radius: f32) -> bool {
        self.scan(x, p, radius, |_, _| true)
    }

    /// Like [`Verlet::for_each_within`], stopping as soon as `f` returns true; returns whether
    /// it did.
    #[inline]
    pub(crate) fn scan<F: FnMut(u32, f32) -> bool>(
        &self,
        x: &[Vec3],
        p: &Vec3,
        radius: f32,
        mut f: F,
    ) -> bool {
        let r2 = radius * radius;
        self.walk(p, radius + self.half_skin, |r| {
            let d2 = dist2(&x[self.point(r)], p);
            d2 < r2 && f(r, d2)
        })
    }

    /// Drops the points whose flag is false (the surface's `retain` with the same flags).
    pub(crate) fn retain(&mut self, keep: &[bool]) {
        debug_assert_eq!(keep.len(), self.x0.len());
        let mut pmap = vec![DEAD; keep.len()];
        let mut next = 0u32;
        for (m, &k) in pmap.iter_mut().zip(keep) {
            if k {
                *m = next;
                next += 1;
            }
        }
        if next as usize == keep.len() {
            return;
        }
        super::flags::retain_flagged(&mut self.x0, keep);
        // Old rank → new rank (DEAD: the member went).
        let rmap: Vec<u32> = match &mut self.rank_point {
            None => pmap.clone(),
            Some(rp) => {
                let mut rmap = vec![DEAD; rp.len()];
                let mut kept = Vec::with_capacity(rp.len());
                for (r, &i) in rp.iter().enumerate() {
                    if keep[i as usize] {
                        rmap[r] = kept.len() as u32;
                        kept.push(pmap[i as usize]);
                    }
                }
                let mut rank_of = vec![DEAD; next as usize];
                for (r, &i) in kept.iter().enumerate() {
                    rank_of[i as usize] = r as u32;
                }
                *rp = kept;
                self.rank_of = Some(rank_of);
                rmap
            }
        };
        // No member went (a subset's usual case: thinning deletes the newer point of a pair,
        // mostly one born during the frame): the ranks, the grid's slots and every entry stay;
        // only the deleted points' rows go.
        if rmap.iter().enumerate().all(|(r, &m)| m == r as u32) {
            self.lists.retain_rows(keep);
            return;
        }
        let remap = |r: u32| if r == DEAD { DEAD } else { rmap[r as usize] };
        let kept_ranks: Vec<bool> = rmap.iter().map(|&r| r != DEAD).collect();
        super::flags::retain_flagged(&mut self.rank_slot, &kept_ranks);
        for s in self.slot_rank.iter_mut() {
            *s = remap(*s);
        }
        self.extra = self
            .extra
            .iter()
            .map(|&r| remap(r))
            .filter(|&r| r != DEAD)
            .collect();
        self.index_extra();
        // Rows only shrink: each compacted in place, in parallel.
        self.lists.retain(keep, &rmap);
    }

    /// Adds the points `x[from..]` (born since the last call), with references at their
    /// positions: their own candidates, and (when every point is a member) themselves in the
    /// lists of their candidates. Points added to a set of chosen members are not members.
    pub(crate) fn add(&mut self, x: &[Vec3], from: usize) {
        let n_old = self.x0.len();
        debug_assert_eq!(from, n_old);
        if x.len() == n_old {
            return;
        }
        let all = self.rank_point.is_none();
        let new = &x[n_old..];
        self.x0.reserve_exact(new.len());
        if let Some(r) = &mut self.rank_of {
            r.reserve_exact(new.len());
        }
        for &p in new {
            self.x0.push(p);
            if let Some(r) = &mut self.rank_of {
                r.push(DEAD);
            }
        }
        // The members before the batch near each new point.
        let mut rows: Vec<Vec<u32>> = new
            .par_iter()
            .with_max_len(crate::par::GRAIN)
            .map(|p| {
                let mut row = Vec::new();
                self.gather_into(p, &mut row);
                row
            })
            .collect();
        // Symmetric additions to the old rows: (row, new point).
        let mut pairs: Vec<(u32, u32)> = Vec::new();
        if all {
            for (k, row) in rows.iter().enumerate() {
                pairs.extend(row.iter().map(|&j| (j, (n_old + k) as u32)));
            }
            // The batch among itself (each point with itself too).
            let batch = Grid::build(new, self.reach.max(1e-12));
            for (k, p) in new.iter().enumerate() {
                batch.for_each_within(p, self.reach, |j, _| rows[k].push(n_old as u32 + j));
            }
            self.rank_slot.reserve_exact(new.len());
            self.extra.reserve_exact(new.len());
            for b in n_old..x.len() {
                self.rank_slot.push(DEAD);
                self.extra.push(b as u32);
            }
            self.index_extra();
        }
        // The old rows with their additions, then the new rows.
        pairs.sort_unstable();
        self.insert(&pairs, rows);
    }
}

/// Spare entries given to every row of a set over every point when the lists are built: the
/// few entries such a row gains during a frame (births next to it, moved points) are written
/// in place instead of moving every row behind it. Sets over a subset gain entries only for
/// moved members (a handful per frame) and get none.
const ROW_SLACK: usize = 2;

/// Candidate lists with room to grow: row `i` holds `len[i]` entries from `start[i]`, followed
/// by `spare[i]` unused ones (regions are disjoint; a row that outgrows its region moves to
/// the end of `idx`; the space of deleted rows is reclaimed when it grows large).
#[derive(Default)]
struct Rows {
    start: Vec<u32>,
    len: Vec<u32>,
    /// Unused entries after each row (saturating: a row may own more than it records).
    spare: Vec<u8>,
    idx: Vec<u32>,
    /// Spare entries given to new and moved rows.
    slack: usize,
}

impl Rows {
    /// Rows `0..n`, row `i` appended to `out` by `row(i, out)` (in parallel, see
    /// [`Lists::from_rows`]), each followed by `slack` spare entries.
    fn from_rows<F: Fn(usize, &mut Vec<u32>) + Sync>(n: usize, slack: usize, row: F) -> Rows {
        let Lists { mut start, idx } = Lists::from_rows(n, |i, out| {
            row(i, out);
            out.extend(std::iter::repeat_n(DEAD, slack));
        });
        let len = start
            .windows(2)
            .map(|w| w[1] - w[0] - slack as u32)
            .collect();
        start.truncate(n);
        Rows {
            start,
            len,
            spare: vec![slack as u8; n],
            idx,
            slack,
        }
    }

    /// The entries of row `i`.
    #[inline]
    fn of(&self, i: usize) -> &[u32] {
        let s = self.start[i] as usize;
        &self.idx[s..s + self.len[i] as usize]
    }

    /// Appends a row (with spare entries).
    fn push_row(&mut self, row: &[u32]) {
        self.start.push(self.idx.len() as u32);
        self.len.push(row.len() as u32);
        self.spare.push(self.slack as u8);
        self.idx.extend_from_slice(row);
        self.idx.extend(std::iter::repeat_n(DEAD, self.slack));
    }

    /// Appends each pair's entry to its row (pairs sorted by row: a row's entries keep their
    /// order and gain the new ones at the end, in pair order).
    fn insert(&mut self, pairs: &[(u32, u32)]) {
        // The rows that outgrow their regions move to the end: room for all of them at once,
        // exactly (growing by doubling would keep up to twice the lists until the next
        // compaction, the first frame's memory peak).
        let mut grow = 0usize;
        let mut k = 0;
        while k < pairs.len() {
            let r = pairs[k].0 as usize;
            let e = k + pairs[k..].partition_point(|p| p.0 as usize == r);
            if e - k > self.spare[r] as usize {
                grow += self.len[r] as usize + (e - k) + self.slack;
            }
            k = e;
        }
        self.idx.reserve_exact(grow);
        let mut k = 0;
        while k < pairs.len() {
            let r = pairs[k].0 as usize;
            let mut e = k;
            while e < pairs.len() && pairs[e].0 as usize == r {
                e += 1;
            }
            let (n, add) = (self.len[r] as usize, e - k);
            let spare_after = if add > self.spare[r] as usize {
                // Outgrown: the row moves to the end, with room again.
                let s = self.start[r] as usize;
                let new_start = self.idx.len();
                self.idx.extend_from_within(s..s + n);
                self.idx.resize(new_start + n + add + self.slack, DEAD);
                self.start[r] = new_start as u32;
                self.slack
            } else {
                self.spare[r] as usize - add
            };
            let s = self.start[r] as usize + n;
            for (slot, p) in self.idx[s..s + add].iter_mut().zip(&pairs[k..e]) {
                *slot = p.1;
            }
            self.len[r] += add as u32;
            self.spare[r] = spare_after as u8;
            k = e;
        }
        if !pairs.is_empty() {
            self.reclaim();
        }
    }

    /// Keeps the rows whose flag is true, their entries renumbered through `rmap` (entries
    /// mapped to `DEAD` dropped, the others in their order), each row compacted in place.
    fn retain(&mut self, keep: &[bool], rmap: &[u32]) {
        debug_assert_eq!(keep.len(), self.start.len());
        // Each row is rewritten within its own region (regions are disjoint), in parallel;
        // the entries are accessed through atomics so that the threads share the array
        // without aliasing a `&mut`.
        let idx: &[AtomicU32] = {
            let v = &mut self.idx[..];
            // SAFETY: `AtomicU32` has the size, alignment and bit validity of `u32`, and the
            // exclusive borrow of `self.idx` is held for as long as this view lives.
            unsafe { std::slice::from_raw_parts(v.as_mut_ptr() as *const AtomicU32, v.len()) }
        };
        let start = &self.start;
        self.len
            .par_iter_mut()
            .zip(self.spare.par_iter_mut())
            .enumerate()
            .for_each(|(i, (l, sp))| {
                if !keep[i] {
                    return;
                }
                let s = start[i] as usize;
                let mut w = s;
                for k in s..s + *l as usize {
                    let r = idx[k].load(Ordering::Relaxed);
                    let m = if r == DEAD { DEAD } else { rmap[r as usize] };
                    idx[w].store(m, Ordering::Relaxed);
                    w += (m != DEAD) as usize;
                }
                let gone = *l as usize - (w - s);
                *sp = (*sp as usize + gone).min(255) as u8;
                *l = (w - s) as u32;
            });
        super::flags::retain_flagged(&mut self.start, keep);
        super::flags::retain_flagged(&mut self.len, keep);
        super::flags::retain_flagged(&mut self.spare, keep);
        self.reclaim();
    }

    /// Keeps the rows whose flag is true, their entries as they are (no member went).
    fn retain_rows(&mut self, keep: &[bool]) {
        debug_assert_eq!(keep.len(), self.start.len());
        super::flags::retain_flagged(&mut self.start, keep);
        super::flags::retain_flagged(&mut self.len, keep);
        super::flags::retain_flagged(&mut self.spare, keep);
        self.reclaim();
    }

    /// Deleted rows, emptied entries and moved rows leave their space behind: when it grows
    /// past an eighth of what the rows need, the rows are packed again (the memory returned).
    fn reclaim(&mut self) {
        let need: usize = (0..self.len.len()).map(|i| self.packed(i)).sum();
        if self.idx.len() > need + need / 8 {
            self.compact();
        }
    }

    /// The region row `i` keeps when packed: its entries and at most `slack` spare ones.
    #[inline]
    fn packed(&self, i: usize) -> usize {
        self.len[i] as usize + (self.spare[i] as usize).min(self.slack)
    }

    /// Packs the rows to the front of `idx` in the order of their regions, in place (each
    /// region moves down and does not grow, so it never reaches a region not moved yet).
    fn compact(&mut self) {
        let mut order: Vec<u32> = (0..self.start.len() as u32).collect();
        if !self.start.windows(2).all(|w| w[0] < w[1]) {
            order.sort_unstable_by_key(|&i| self.start[i as usize]);
        }
        let mut w = 0usize;
        for &i in &order {
            let i = i as usize;
            let (s, n, c) = (self.start[i] as usize, self.len[i] as usize, self.packed(i));
            self.idx.copy_within(s..s + n, w);
            self.start[i] = w as u32;
            self.spare[i] = (c - n) as u8;
            w += c;
        }
        self.idx.truncate(w);
        self.idx.shrink_to_fit();
    }
}

#[inline(always)]
fn dist2(a: &Vec3, b: &Vec3) -> f32 {
    let (dx, dy, dz) = (a.x - b.x, a.y - b.y, a.z - b.z);
    dx * dx + dy * dy + dz * dz
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rows against plain vectors through inserts (some far past the spare room, some
    /// rows gaining hundreds at once), appended rows, deletions and re-packing.
    #[test]
    fn rows_with_spare_room_match_plain_lists() {
        let mut rng = crate::hash::TestRng::new(17);
        let mut rnd = move |m: u32| rng.below(m.into()) as u32;
        let n0 = 50usize;
        let mut plain: Vec<Vec<u32>> = (0..n0)
            .map(|i| (0..(i % 7) as u32).map(|k| k * 3 + i as u32).collect())
            .collect();
        for slack in [0, ROW_SLACK] {
            let mut rows = Rows::from_rows(n0, slack, |i, out| out.extend(&plain[i]));
            let mut model = plain.clone();
            for round in 0..40 {
                // Inserts (sorted by row); every tenth round one row gains 300 entries.
                let mut pairs: Vec<(u32, u32)> = (0..rnd(12))
                    .map(|_| (rnd(model.len() as u32), rnd(1000)))
                    .collect();
                if round % 10 == 3 {
                    let r = rnd(model.len() as u32);
                    pairs.extend((0..300).map(|k| (r, 5000 + k)));
                }
                pairs.sort_unstable();
                let cap = rows.idx.capacity();
                rows.insert(&pairs);
                // Outgrown rows get exactly the room they need (no doubling).
                assert!(
                    rows.idx.capacity() <= cap.max(rows.idx.len()),
                    "round {round}"
                );
                for &(r, e) in &pairs {
                    model[r as usize].push(e);
                }
                if round % 3 == 0 {
                    let row: Vec<u32> = (0..rnd(9)).map(|_| rnd(1000)).collect();
                    rows.push_row(&row);
                    model.push(row);
                }
                if round % 4 == 1 {
                    // Delete rows, drop the entries the map sends to DEAD.
                    let keep: Vec<bool> = (0..model.len()).map(|_| rnd(5) != 0).collect();
                    let rmap: Vec<u32> = (0..6000)
                        .map(|v| if v % 11 == 0 { DEAD } else { v + 1 })
                        .collect();
                    rows.retain(&keep, &rmap);
                    model = model
                        .into_iter()
                        .zip(&keep)
                        .filter(|(_, &k)| k)
                        .map(|(r, _)| {
                            r.into_iter()
                                .map(|v| rmap[v as usize])
                                .filter(|&v| v != DEAD)
                                .collect()
                        })
                        .collect();
                }
                assert_eq!(rows.start.len(), model.len());
                for (i, want) in model.iter().enumerate() {
                    assert_eq!(rows.of(i), &want[..], "slack {slack} round {round} row {i}");
                }
                // Regions stay disjoint and inside the array.
                let mut regions: Vec<(usize, usize)> = (0..model.len())
                    .map(|i| {
                        let s = rows.start[i] as usize;
                        (s, s + rows.len[i] as usize + rows.spare[i] as usize)
                    })
                    .collect();
                regions.sort_unstable();
                assert!(regions.windows(2).all(|w| w[0].1 <= w[1].0));
                assert!(regions.last().is_none_or(|r| r.1 <= rows.idx.len()));
            }
            plain.truncate(n0);
        }
    }

    /// Points on a wavy sheet, jittered.
    fn sheet(n: usize, h: f32) -> Vec<Vec3> {
        let mut x = Vec::new();
        for i in 0..n {
            for k in 0..n {
                let j = ((i * 31 + k * 17) % 13) as f32 * 0.03 * h;
                let (px, pz) = (i as f32 * h + j, k as f32 * h - j);
                x.push(Vec3::new(px, 0.2 * (px * 3.0).sin() * (pz * 2.0).cos(), pz));
            }
        }
        x
    }

    fn brute(x: &[Vec3], member: &[bool], p: &Vec3, r: f32) -> Vec<u32> {
        (0..x.len() as u32)
            .filter(|&j| member[j as usize] && dist2(&x[j as usize], p) < r * r)
            .collect()
    }

    fn sorted(mut v: Vec<u32>) -> Vec<u32> {
        v.sort_unstable();
        v
    }

    /// Moves, deletions and births against brute force, for all members and for a subset.
    #[test]
    fn lists_follow_moves_deletions_and_births() {
        let h = 0.05f32;
        let (r, skin) = (1.2 * h, 0.5 * h);
        for subset in [false, true] {
            let mut x = sheet(30, h);
            let members: Vec<u32> = (0..x.len() as u32).filter(|i| i % 3 == 0).collect();
            let mut member: Vec<bool> = (0..x.len()).map(|i| !subset || i % 3 == 0).collect();
            let mut v = Verlet::new(&x, subset.then_some(&members[..]), r, skin);
            let mut all = Verlet::new(&x, None, r, skin);
            for step in 0..4 {
                // Move everything by less than half the skin, and a few points farther (the
                // lists are refreshed for those; at step 2 so many that they are built again).
                let every = if step == 2 { 11 } else { 311 };
                for (k, p) in x.iter_mut().enumerate() {
                    let a = (k as f32 * 0.7 + step as f32).sin();
                    *p += Vec3::new(a, -a, 0.5 * a) * (0.08 * skin);
                    if (k + 5 * step) % every == 0 {
                        *p += Vec3::new(1.5, 0.3, -0.6) * skin;
                    }
                }
                assert!(!v.fits(&x));
                let builds = (all.builds, v.builds);
                all.refresh(&x, None);
                v.refresh(&x, Some(&all));
                assert!(v.fits(&x) && all.fits(&x));
                let rebuilt = step == 2;
                assert_eq!((all.builds, v.builds) != builds, rebuilt, "step {step}");
                // Delete every 7th point (of a subset's, at odd steps, the non-members only:
                // no rank changes), then add a few points in the gaps.
                let keep: Vec<bool> = (0..x.len())
                    .map(|k| (k + step) % 7 != 0 || (subset && step % 2 == 1 && member[k]))
                    .collect();
                v.retain(&keep);
                all.retain(&keep);
                super::super::flags::retain_flagged(&mut x, &keep);
                super::super::flags::retain_flagged(&mut member, &keep);
                let from = x.len();
                // Closer to each other than the radius (their rows hold each other), and to
                // the ones born at the step before.
                for b in 0..5 {
                    x.push(Vec3::new(
                        0.3 + 0.03 * b as f32,
                        0.01,
                        0.4 + step as f32 * 0.02,
                    ));
                    member.push(!subset);
                }
                v.add(&x, from);
                all.add(&x, from);
                if subset {
                    // The births and a few older points join the members, ranked after the
                    // others (the next steps move, delete and rebuild them too).
                    let joined: Vec<u32> = (0..from as u32)
                        .filter(|&i| !member[i as usize])
                        .step_by(37)
                        .chain(from as u32..x.len() as u32)
                        .collect();
                    let before = v.members();
                    v.add_members(&x, &joined, &all);
                    assert_eq!(&v.member_points().unwrap()[before..], &joined[..]);
                    for &i in &joined {
                        member[i as usize] = true;
                    }
                }
                for (i, p) in x.iter().enumerate() {
                    assert_eq!(
                        v.covered(&x, i, 0.7 * r),
                        !brute(&x, &member, p, 0.7 * r).is_empty(),
                        "point {i} step {step}"
                    );
                    let got: Vec<u32> = v
                        .candidates(i)
                        .iter()
                        .map(|&r| v.point(r) as u32)
                        .filter(|&j| dist2(&x[j as usize], p) < r * r)
                        .collect();
                    assert_eq!(
                        sorted(got),
                        brute(&x, &member, p, r),
                        "point {i} step {step}"
                    );
                    let q = p + Vec3::new(0.3 * h, 0.1 * h, -0.2 * h);
                    let mut any = Vec::new();
                    v.for_each_within(&x, &q, 2.0 * r, |k, _| any.push(v.point(k) as u32));
                    assert_eq!(sorted(any), brute(&x, &member, &q, 2.0 * r));
                    assert_eq!(
                        v.any_within(&x, &q, 0.5 * h),
                        !brute(&x, &member, &q, 0.5 * h).is_empty()
                    );
                }
            }
            // A move beyond half the skin is noticed.
            x[3].x += 0.6 * skin;
            assert!(!v.fits(&x));
        }
    }
}
