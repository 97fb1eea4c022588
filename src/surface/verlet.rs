//! Neighbour candidates kept across a frame's maintenance iterations (Verlet lists).
//!
//! Within a frame the points move by a fraction of λf per iteration, so the neighbours within
//! a radius `R` change little. A [`Verlet`] set records, at reference positions `x0`, every
//! member within `R + skin` of each point. While no point has moved more than `skin / 2` from
//! its reference, any two points within `R` of each other now were within `R + skin` at the
//! references, so filtering a point's candidates by their current distance gives exactly its
//! neighbours within `R` — without a grid query. When some point moved farther, the set is
//! built again (the caller checks [`Verlet::fits`]).
//!
//! Deleted points are dropped ([`Verlet::retain`]) and points born during the frame are added
//! with their own candidates ([`Verlet::add`]), so the lists follow the surface through the
//! whole frame. Every list is in a deterministic order (grid order at the references, points
//! added later after), whatever the thread count.

use super::Lists;
use crate::grid::Grid;
use crate::Vec3;
use rayon::prelude::*;

/// Marks a grid slot whose point was deleted.
const DEAD: u32 = u32::MAX;

/// Rows per parallel block when lists are built or rewritten.
const BLOCK: usize = 2048;

/// More than one moved point in this many builds the lists again instead of moving them one
/// by one.
const MOVERS_PER_REBUILD: usize = 200;

/// Candidate neighbour lists of every point over a set of members.
pub struct Verlet {
    /// Radius plus skin: the candidate radius at the references.
    reach: f32,
    /// Largest displacement from the references the lists stay exact for.
    half_skin: f32,
    /// Reference position of every point.
    x0: Vec<Vec3>,
    /// Membership (`None`: every point is a member, also the ones added later).
    member: Option<Vec<bool>>,
    /// Grid over the members' references; `slot_point[k]` is the point of slot `k`, and
    /// `slot_of[i]` the slot of point `i` (`DEAD` when it has none).
    grid: Grid,
    slot_point: Vec<u32>,
    slot_of: Vec<u32>,
    /// Members added after the grid was built (points born during the frame).
    extra: Vec<u32>,
    /// The candidates of every point.
    lists: Lists,
    /// How many times the set was built (for the logs).
    pub builds: u32,
}

impl Verlet {
    /// The candidates within `radius + skin` of every point of `x` among `members` (every
    /// point when `None`; then points added later are members too).
    pub fn new(x: &[Vec3], members: Option<&[u32]>, radius: f32, skin: f32) -> Verlet {
        let mut v = Verlet {
            reach: radius + skin,
            half_skin: 0.5 * skin,
            x0: Vec::new(),
            member: None,
            grid: Grid::build(&[], 1.0),
            slot_point: Vec::new(),
            slot_of: Vec::new(),
            extra: Vec::new(),
            lists: Lists {
                start: vec![0],
                idx: Vec::new(),
            },
            builds: 0,
        };
        v.rebuild(x, members);
        v
    }

    /// Builds the lists again at the current positions (the members given again).
    pub fn rebuild(&mut self, x: &[Vec3], members: Option<&[u32]>) {
        self.x0 = x.to_vec();
        let (mpos, mpts): (Vec<Vec3>, Vec<u32>) = match members {
            Some(m) => (m.iter().map(|&i| x[i as usize]).collect(), m.to_vec()),
            None => (x.to_vec(), (0..x.len() as u32).collect()),
        };
        self.member = members.map(|m| {
            let mut f = vec![false; x.len()];
            for &i in m {
                f[i as usize] = true;
            }
            f
        });
        self.grid = Grid::build(&mpos, self.reach.max(1e-12));
        self.slot_point = self
            .grid
            .order()
            .iter()
            .map(|&k| mpts[k as usize])
            .collect();
        self.slot_of = vec![DEAD; x.len()];
        for (k, &i) in self.slot_point.iter().enumerate() {
            self.slot_of[i as usize] = k as u32;
        }
        self.extra.clear();
        let (grid, reach, mpts) = (&self.grid, self.reach, &mpts);
        let blocks: Vec<(Vec<u32>, Vec<u32>)> = x
            .par_chunks(BLOCK)
            .map(|qs| {
                let mut counts = Vec::with_capacity(qs.len());
                let mut idx = Vec::new();
                for q in qs {
                    let before = idx.len();
                    grid.for_each_within(q, reach, |k, _| idx.push(mpts[k as usize]));
                    counts.push((idx.len() - before) as u32);
                }
                (counts, idx)
            })
            .collect();
        self.lists = Lists::concat(blocks);
        self.builds += 1;
    }

    /// True when every point of `x` is within half the skin of its reference (the lists are
    /// exact for `x`).
    pub fn fits(&self, x: &[Vec3]) -> bool {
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
    pub fn refresh(&mut self, x: &[Vec3], all: Option<&Verlet>) {
        debug_assert_eq!(x.len(), self.x0.len());
        let lim = self.half_skin * self.half_skin;
        let movers: Vec<u32> = (0..x.len() as u32)
            .into_par_iter()
            .filter(|&i| (x[i as usize] - self.x0[i as usize]).norm_squared() > lim)
            .collect();
        if movers.is_empty() {
            return;
        }
        let subset_all = self.member.is_some() && all.is_none();
        if movers.len() * MOVERS_PER_REBUILD > x.len() || subset_all {
            let members: Option<Vec<u32>> = self
                .member
                .as_ref()
                .map(|m| (0..m.len() as u32).filter(|&i| m[i as usize]).collect());
            self.rebuild(x, members.as_deref());
            return;
        }
        let is_member = |m: &Option<Vec<bool>>, i: u32| m.as_ref().is_none_or(|f| f[i as usize]);
        // New references: out of their grid slots, members into the added ones.
        for &m in &movers {
            self.x0[m as usize] = x[m as usize];
            let slot = self.slot_of[m as usize];
            if slot != DEAD {
                self.slot_point[slot as usize] = DEAD;
                self.slot_of[m as usize] = DEAD;
                self.extra.push(m);
            }
        }
        let r2 = self.reach * self.reach;
        let rows: Vec<Vec<u32>> = movers
            .iter()
            .map(|&m| self.gather(&x[m as usize]))
            .collect();
        // (row, moved member) for the points whose row must now hold the member.
        let mut pairs: Vec<(u32, u32)> = Vec::new();
        let mut moved = vec![false; x.len()];
        for &m in &movers {
            moved[m as usize] = true;
        }
        for (&m, row) in movers.iter().zip(&rows) {
            if !is_member(&self.member, m) {
                continue;
            }
            let p = self.x0[m as usize];
            let mut consider = |i: u32| {
                if !moved[i as usize]
                    && dist2(&self.x0[i as usize], &p) < r2
                    && !self.candidates(i as usize).contains(&m)
                {
                    pairs.push((i, m));
                }
            };
            match (&self.member, all) {
                // Every point a member: the relation is symmetric.
                (None, _) => row.iter().for_each(|&i| consider(i)),
                (Some(_), Some(a)) => {
                    a.for_each_within(x, &x[m as usize], self.reach + self.half_skin, |i, _| {
                        consider(i)
                    })
                }
                (Some(_), None) => unreachable!(),
            }
        }
        pairs.sort_unstable();
        let mut new_row: Vec<u32> = vec![DEAD; x.len()];
        for (k, &m) in movers.iter().enumerate() {
            new_row[m as usize] = k as u32;
        }
        let mut start = Vec::with_capacity(x.len() + 1);
        let mut idx = Vec::with_capacity(self.lists.idx.len() + pairs.len() + rows.len() * 8);
        start.push(0u32);
        let mut q = 0;
        for i in 0..x.len() {
            if new_row[i] != DEAD {
                idx.extend_from_slice(&rows[new_row[i] as usize]);
            } else {
                idx.extend_from_slice(self.candidates(i));
            }
            while q < pairs.len() && pairs[q].0 as usize == i {
                idx.push(pairs[q].1);
                q += 1;
            }
            start.push(idx.len() as u32);
        }
        self.lists = Lists { start, idx };
    }

    /// The members within the reach of `p` at their references (slots, then added ones).
    fn gather(&self, p: &Vec3) -> Vec<u32> {
        let r2 = self.reach * self.reach;
        let (sp, x0) = (&self.slot_point, &self.x0);
        let mut row = Vec::new();
        self.grid.ranges(p, self.reach, |s, e| {
            for &j in &sp[s..e] {
                if j != DEAD && dist2(&x0[j as usize], p) < r2 {
                    row.push(j);
                }
            }
            false
        });
        for &j in &self.extra {
            if dist2(&x0[j as usize], p) < r2 {
                row.push(j);
            }
        }
        row
    }

    /// The candidates of point `i` (members within the reach of its reference; `i` itself
    /// when it is a member).
    #[inline]
    pub fn candidates(&self, i: usize) -> &[u32] {
        self.lists.of(i)
    }

    /// Calls `f(j, |p − x_j|²)` for every member `j` with `|p − x_j| < radius` at the current
    /// positions `x` (which must fit), for any `p`: slots first, then added members.
    #[inline]
    pub fn for_each_within<F: FnMut(u32, f32)>(&self, x: &[Vec3], p: &Vec3, radius: f32, mut f: F) {
        self.scan(x, p, radius, |j, d2| {
            f(j, d2);
            false
        });
    }

    /// True when some member lies strictly within `radius` of `p` at the positions `x`.
    pub fn any_within(&self, x: &[Vec3], p: &Vec3, radius: f32) -> bool {
        self.scan(x, p, radius, |_, _| true)
    }

    /// Like [`Verlet::for_each_within`], stopping as soon as `f` returns true; returns whether
    /// it did.
    #[inline]
    pub fn scan<F: FnMut(u32, f32) -> bool>(
        &self,
        x: &[Vec3],
        p: &Vec3,
        radius: f32,
        mut f: F,
    ) -> bool {
        let r2 = radius * radius;
        let sp = &self.slot_point;
        let mut visit = |j: u32| {
            if j == DEAD {
                return false;
            }
            let d2 = dist2(&x[j as usize], p);
            d2 < r2 && f(j, d2)
        };
        self.grid.ranges(p, radius + self.half_skin, |s, e| {
            sp[s..e].iter().any(|&j| visit(j))
        }) || self.extra.iter().any(|&j| visit(j))
    }

    /// Drops the points whose flag is false (the surface's `retain` with the same flags).
    pub fn retain(&mut self, keep: &[bool]) {
        debug_assert_eq!(keep.len(), self.x0.len());
        let mut map = vec![DEAD; keep.len()];
        let mut next = 0u32;
        for (m, &k) in map.iter_mut().zip(keep) {
            if k {
                *m = next;
                next += 1;
            }
        }
        if next as usize == keep.len() {
            return;
        }
        super::retain_flagged(&mut self.x0, keep);
        super::retain_flagged(&mut self.slot_of, keep);
        if let Some(m) = &mut self.member {
            super::retain_flagged(m, keep);
        }
        for s in self.slot_point.iter_mut() {
            if *s != DEAD {
                *s = map[*s as usize];
            }
        }
        self.extra = self
            .extra
            .iter()
            .filter_map(|&j| Some(map[j as usize]).filter(|&m| m != DEAD))
            .collect();
        let kept: Vec<u32> = (0..keep.len() as u32)
            .filter(|&i| keep[i as usize])
            .collect();
        let (lists, map) = (&self.lists, &map);
        let blocks: Vec<(Vec<u32>, Vec<u32>)> = kept
            .par_chunks(BLOCK)
            .map(|rows| {
                let mut counts = Vec::with_capacity(rows.len());
                let mut out = Vec::new();
                for &i in rows {
                    let before = out.len();
                    let row = lists.of(i as usize);
                    out.extend(row.iter().map(|&j| map[j as usize]).filter(|&j| j != DEAD));
                    counts.push((out.len() - before) as u32);
                }
                (counts, out)
            })
            .collect();
        self.lists = Lists::concat(blocks);
    }

    /// Adds the points `x[from..]` (born since the last call), with references at their
    /// positions: their own candidates, and (when every point is a member) themselves in the
    /// lists of their candidates. Points added to a set of chosen members are not members.
    pub fn add(&mut self, x: &[Vec3], from: usize) {
        let n_old = self.x0.len();
        debug_assert_eq!(from, n_old);
        if x.len() == n_old {
            return;
        }
        let all = self.member.is_none();
        let mut rows: Vec<Vec<u32>> = Vec::with_capacity(x.len() - n_old);
        // Symmetric additions to the old rows: (row, new point).
        let mut pairs: Vec<(u32, u32)> = Vec::new();
        for (b, &p) in x.iter().enumerate().skip(n_old) {
            self.x0.push(p);
            self.slot_of.push(DEAD);
            if let Some(m) = &mut self.member {
                m.push(false);
            }
            let mut row = self.gather(&p);
            if all {
                row.push(b as u32);
                for &j in &row {
                    if (j as usize) < n_old {
                        pairs.push((j, b as u32));
                    } else if j as usize != b {
                        // An earlier point of this batch: both rows get the other.
                        rows[j as usize - n_old].push(b as u32);
                    }
                }
                self.extra.push(b as u32);
            }
            rows.push(row);
        }
        // Rewrite the compressed rows: old rows with their additions, then the new rows.
        pairs.sort_unstable();
        let mut start = Vec::with_capacity(x.len() + 1);
        let mut idx = Vec::with_capacity(self.lists.idx.len() + 2 * pairs.len() + rows.len() * 8);
        start.push(0u32);
        let mut q = 0;
        for i in 0..n_old {
            idx.extend_from_slice(self.candidates(i));
            while q < pairs.len() && pairs[q].0 as usize == i {
                idx.push(pairs[q].1);
                q += 1;
            }
            start.push(idx.len() as u32);
        }
        for row in rows {
            idx.extend_from_slice(&row);
            start.push(idx.len() as u32);
        }
        self.lists = Lists { start, idx };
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
            for step in 0..4 {
                // Move everything by less than half the skin.
                for (k, p) in x.iter_mut().enumerate() {
                    let a = (k as f32 * 0.7 + step as f32).sin();
                    *p += Vec3::new(a, -a, 0.5 * a) * (0.08 * skin);
                }
                assert!(v.fits(&x));
                // Delete every 7th point, then add a few points in the gaps.
                let keep: Vec<bool> = (0..x.len()).map(|k| (k + step) % 7 != 0).collect();
                v.retain(&keep);
                super::super::retain_flagged(&mut x, &keep);
                super::super::retain_flagged(&mut member, &keep);
                let from = x.len();
                for b in 0..5 {
                    x.push(Vec3::new(
                        0.3 + 0.11 * b as f32,
                        0.01,
                        0.4 + step as f32 * 0.1,
                    ));
                    member.push(!subset);
                }
                v.add(&x, from);
                for (i, p) in x.iter().enumerate() {
                    let got: Vec<u32> = v
                        .candidates(i)
                        .iter()
                        .copied()
                        .filter(|&j| dist2(&x[j as usize], p) < r * r)
                        .collect();
                    assert_eq!(
                        sorted(got),
                        brute(&x, &member, p, r),
                        "point {i} step {step}"
                    );
                    let q = p + Vec3::new(0.3 * h, 0.1 * h, -0.2 * h);
                    let mut any = Vec::new();
                    v.for_each_within(&x, &q, 2.0 * r, |j, _| any.push(j));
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
