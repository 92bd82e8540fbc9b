//! Incremental Euclidean connected components: the cube graph of [`crate::clustering`]
//! maintained under insertion and retraction of per-scan point records, with the work of an
//! update proportional to what it touches, not to the room.
//!
//! State: every occupied cube holds its records (scan, multiplicity, points), a mask of the
//! neighbour offsets that hold a cube and a mask of those it is linked to. An update
//! - retracts records first: a cube left empty drops its links; a cube that lost points
//!   re-tests only the links it had (a link stands while some pair of the remaining points
//!   is within the radius);
//! - splits every component that lost a link or a cube (a search over its remaining links);
//! - inserts records: a new record is tested only against the neighbours its cube is not yet
//!   linked to, and each new link merges two components (the smaller into the larger);
//! - publishes, for the components it touched, each cube's label: the component's cube of
//!   least [`Grid::rank`] (ties by coordinates), or none below `min_points`.
//!
//! A link between cubes A and B holds iff some point of A is within the radius of some point
//! of B ([`Grid::linked`], the batch kernel's predicate): a pair that appears involves a new
//! point and is found when that point's record is inserted (tested against all points then
//! present, including records inserted earlier in the same update); a pair that disappears
//! involves a retracted point, and the cube that lost it re-tests. So after every update the
//! components equal [`crate::clustering::components`] of the records present.
//!
//! ```
//! use thermoflow_operators::clustering::{ClusterParams, Grid};
//! use thermoflow_operators::incremental::{CubeUpdate, IncrementalComponents};
//! let params = ClusterParams { radius_m: 0.05, min_points: 3 };
//! let grid = Grid::new(params.radius_m);
//! let mut inc = IncrementalComponents::new(&params);
//! // Scan 0: three points in a row, 3 cm apart.
//! let pts: Vec<[f64; 3]> = (0..3).map(|i| [i as f64 * 0.03, 0.0, 0.0]).collect();
//! let ups: Vec<CubeUpdate> = pts.iter().map(|p| CubeUpdate { cube: grid.cell(p), scan: 0, points: std::slice::from_ref(p), diff: 1 }).collect();
//! inc.update(&ups);
//! assert_eq!(inc.labels().len(), 3); // one component of 3 points: every cube labelled
//! let gone: Vec<CubeUpdate> = ups.iter().map(|u| CubeUpdate { diff: -1, ..*u }).collect();
//! inc.update(&gone[..1]);
//! assert!(inc.labels().is_empty()); // 2 points left: below min_points
//! ```
use crate::clustering::{Cell, ClusterParams, Grid};
use foldhash::{HashMap, HashSet};

/// A change of one scan's points in one cube: `diff` > 0 inserts, < 0 retracts (the record
/// counts while its multiplicity is positive, as in a differential collection).
#[derive(Debug, Clone, Copy)]
pub struct CubeUpdate<'a> {
    /// The cube all `points` fall in ([`Grid::cell`]).
    pub cube: Cell,
    /// The scan the points come from.
    pub scan: u32,
    /// The points.
    pub points: &'a [[f64; 3]],
    /// Multiplicity change.
    pub diff: isize,
}

/// A label change: (cube, label, +1 or −1).
pub type LabelChange = (Cell, Cell, isize);

#[derive(Debug)]
struct Record {
    scan: u32,
    /// Positive while the record is present.
    mult: isize,
    /// Inserted in the current update and not yet tested against the neighbours.
    fresh: bool,
    points: Vec<[f64; 3]>,
}

#[derive(Debug)]
struct CubeState {
    records: Vec<Record>,
    /// Points of the records with positive multiplicity.
    points: u64,
    /// Bit i: the cube at offset i holds points.
    present: u128,
    /// Bit i: linked to the cube at offset i.
    linked: u128,
    component: u32,
}

impl CubeState {
    fn active(&self) -> impl Iterator<Item = &[f64; 3]> {
        self.records.iter().filter(|r| r.mult > 0).flat_map(|r| r.points.iter())
    }
}

const NO_COMPONENT: u32 = u32::MAX;

/// A component: its cubes, their points, its cube of least rank, the label its settled cubes
/// show (None: below min_points), and the cubes that joined since it was last published.
#[derive(Debug)]
struct Component {
    members: Vec<Cell>,
    points: u64,
    best: Cell,
    shown: Option<Cell>,
    /// Set by a split: every member must be republished.
    stale: bool,
    pending: Vec<Cell>,
}

/// The order that picks a component's label.
fn order(c: &Cell) -> (u64, Cell) {
    (Grid::rank(c), *c)
}

/// Connected components of a changing point set (see the module documentation).
#[derive(Debug)]
pub struct IncrementalComponents {
    grid: Grid,
    offsets: Vec<Cell>,
    /// Index of the opposite of each offset.
    opposite: Vec<u8>,
    min_points: u64,
    cubes: HashMap<Cell, CubeState>,
    components: HashMap<u32, Component>,
    next_component: u32,
    published: HashMap<Cell, Cell>,
}

fn bits(mut m: u128) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (m != 0).then(|| {
            let i = m.trailing_zeros() as usize;
            m &= m - 1;
            i
        })
    })
}

fn add(c: &Cell, o: &Cell) -> Cell {
    [c[0] + o[0], c[1] + o[1], c[2] + o[2]]
}

impl IncrementalComponents {
    /// An empty point set.
    pub fn new(params: &ClusterParams) -> Self {
        let grid = Grid::new(params.radius_m);
        let offsets = grid.neighbour_offsets().to_vec();
        assert!(offsets.len() <= 128, "neighbour offsets fit a 128-bit mask");
        let opposite = offsets
            .iter()
            .map(|o| offsets.iter().position(|p| *p == [-o[0], -o[1], -o[2]]).expect("offsets are symmetric") as u8)
            .collect();
        IncrementalComponents {
            grid,
            offsets,
            opposite,
            min_points: params.min_points as u64,
            cubes: HashMap::default(),
            components: HashMap::default(),
            next_component: 0,
            published: HashMap::default(),
        }
    }

    /// The current label of every cube in a component of ≥ min_points points.
    pub fn labels(&self) -> &HashMap<Cell, Cell> {
        &self.published
    }

    /// Whether no point is present.
    pub fn is_empty(&self) -> bool {
        self.cubes.is_empty()
    }

    /// Applies a batch of record changes and returns the label changes it causes. A record is
    /// one scan's points in one cube; retracting a record that is not present changes nothing.
    pub fn update(&mut self, updates: &[CubeUpdate<'_>]) -> Vec<LabelChange> {
        let mut shrunk: Vec<Cell> = Vec::new();
        let mut fresh: Vec<Cell> = Vec::new();
        for u in updates.iter().filter(|u| u.diff != 0) {
            let same = |r: &Record| {
                r.scan == u.scan
                    && r.points.len() == u.points.len()
                    && r.points.iter().zip(u.points).all(|(a, b)| a.map(f64::to_bits) == b.map(f64::to_bits))
            };
            let found = self.cubes.get_mut(&u.cube).and_then(|c| c.records.iter().position(same).map(|i| (c, i)));
            match found {
                Some((cube, i)) => {
                    let r = &mut cube.records[i];
                    if r.mult > 0 && r.mult + u.diff <= 0 {
                        let n = r.points.len() as u64;
                        cube.points -= n;
                        if let Some(comp) = self.components.get_mut(&cube.component) {
                            comp.points -= n;
                        }
                        shrunk.push(u.cube);
                    }
                    r.mult = (r.mult + u.diff).max(0);
                }
                None if u.diff > 0 => {
                    let cube = self.cubes.entry(u.cube).or_insert_with(|| CubeState {
                        records: Vec::new(),
                        points: 0,
                        present: 0,
                        linked: 0,
                        component: NO_COMPONENT,
                    });
                    cube.records.push(Record { scan: u.scan, mult: u.diff, fresh: true, points: u.points.to_vec() });
                    cube.points += u.points.len() as u64;
                    if let Some(comp) = self.components.get_mut(&cube.component) {
                        comp.points += u.points.len() as u64;
                    }
                    fresh.push(u.cube);
                }
                None => {}
            }
        }
        let mut touched: HashSet<u32> = HashSet::default();
        let mut split: HashSet<u32> = HashSet::default();
        let mut removed: Vec<Cell> = Vec::new();
        shrunk.sort_unstable();
        shrunk.dedup();
        for c in shrunk {
            let cube = self.cubes.get_mut(&c).expect("shrunk cubes exist");
            cube.records.retain(|r| r.mult > 0);
            let (comp, present, linked, empty) = (cube.component, cube.present, cube.linked, cube.points == 0);
            if comp != NO_COMPONENT {
                touched.insert(comp);
            }
            if empty {
                // Whatever its links, the component loses a cube: its members, best cube and
                // connectivity are recomputed.
                if comp != NO_COMPONENT {
                    split.insert(comp);
                }
                for i in bits(present) {
                    if let Some(n) = self.cubes.get_mut(&add(&c, &self.offsets[i])) {
                        let j = self.opposite[i];
                        n.present &= !(1u128 << j);
                        n.linked &= !(1u128 << j);
                    }
                }
                self.cubes.remove(&c);
                removed.push(c);
                continue;
            }
            for i in bits(linked) {
                let n = add(&c, &self.offsets[i]);
                let (a, b) = (&self.cubes[&c], &self.cubes[&n]);
                if !a.active().any(|p| b.active().any(|q| self.grid.within(p, q))) {
                    self.cubes.get_mut(&c).expect("present").linked &= !(1u128 << i);
                    self.cubes.get_mut(&n).expect("linked cubes exist").linked &= !(1u128 << self.opposite[i]);
                    split.insert(comp);
                }
            }
        }
        for comp in split {
            touched.extend(self.split(comp));
        }
        fresh.sort_unstable();
        fresh.dedup();
        // New cubes first, so that every cube's neighbour mask is complete before the tests.
        fresh.retain(|c| self.cubes.get(c).is_some_and(|s| s.records.iter().any(|r| r.fresh)));
        for c in &fresh {
            if self.cubes[c].component == NO_COMPONENT {
                self.place(*c);
            }
        }
        for c in fresh {
            let cube = &self.cubes[&c];
            let mut joined = Vec::new();
            for i in bits(cube.present & !cube.linked) {
                let n = add(&c, &self.offsets[i]);
                let other = &self.cubes[&n];
                let new = cube.records.iter().filter(|r| r.fresh).flat_map(|r| r.points.iter());
                if new.clone().any(|p| other.active().any(|q| self.grid.within(p, q))) {
                    joined.push((i, n));
                }
            }
            let cube = self.cubes.get_mut(&c).expect("present");
            cube.records.iter_mut().for_each(|r| r.fresh = false);
            let mut comp = cube.component;
            for (i, n) in joined {
                self.cubes.get_mut(&c).expect("present").linked |= 1u128 << i;
                let other = self.cubes.get_mut(&n).expect("present");
                other.linked |= 1u128 << self.opposite[i];
                let theirs = other.component;
                comp = self.union(comp, theirs);
            }
            touched.insert(comp);
        }
        let mut changes: Vec<LabelChange> = Vec::new();
        for c in removed {
            if let Some(l) = self.published.remove(&c) {
                changes.push((c, l, -1));
            }
        }
        for comp in touched {
            self.publish(comp, &mut changes);
        }
        changes
    }

    /// Gives a new cube its neighbour mask (and its neighbours theirs) and a component of its own.
    fn place(&mut self, c: Cell) {
        let mut present = 0u128;
        for (i, o) in self.offsets.iter().enumerate() {
            if let Some(n) = self.cubes.get_mut(&add(&c, o)) {
                present |= 1u128 << i;
                n.present |= 1u128 << self.opposite[i];
            }
        }
        let id = self.new_id();
        let cube = self.cubes.get_mut(&c).expect("inserted before placing");
        cube.present = present;
        cube.component = id;
        let comp = Component { members: vec![c], points: cube.points, best: c, shown: None, stale: false, pending: vec![c] };
        self.components.insert(id, comp);
    }

    fn new_id(&mut self) -> u32 {
        let id = self.next_component;
        self.next_component = self.next_component.wrapping_add(1) % NO_COMPONENT;
        id
    }

    /// Merges two components (the smaller into the larger); returns the survivor. The cubes
    /// that move are republished with the survivor.
    fn union(&mut self, a: u32, b: u32) -> u32 {
        if a == b {
            return a;
        }
        let (keep, gone) = if self.components[&a].members.len() >= self.components[&b].members.len() { (a, b) } else { (b, a) };
        let moved = self.components.remove(&gone).expect("components of cubes exist");
        for c in &moved.members {
            self.cubes.get_mut(c).expect("members exist").component = keep;
        }
        let k = self.components.get_mut(&keep).expect("exists");
        k.points += moved.points;
        if order(&moved.best) < order(&k.best) {
            k.best = moved.best;
        }
        k.stale |= moved.stale;
        k.pending.extend_from_slice(&moved.members);
        k.members.extend(moved.members);
        keep
    }

    /// Recomputes the components of what was component `comp` after links or cubes left it.
    fn split(&mut self, comp: u32) -> Vec<u32> {
        let Some(old) = self.components.remove(&comp) else { return Vec::new() };
        let mut parts = Vec::new();
        let mut unvisited: HashSet<Cell> =
            old.members.into_iter().filter(|c| self.cubes.get(c).is_some_and(|s| s.component == comp)).collect();
        let mut starts: Vec<Cell> = unvisited.iter().copied().collect();
        starts.sort_unstable();
        for start in starts {
            if !unvisited.remove(&start) {
                continue;
            }
            let id = if parts.is_empty() { comp } else { self.new_id() };
            let mut members = vec![start];
            let (mut points, mut best) = (0, start);
            let mut at = 0;
            while at < members.len() {
                let c = members[at];
                at += 1;
                let cube = self.cubes.get_mut(&c).expect("members exist");
                cube.component = id;
                points += cube.points;
                if order(&c) < order(&best) {
                    best = c;
                }
                for i in bits(cube.linked) {
                    let n = add(&c, &self.offsets[i]);
                    if unvisited.remove(&n) {
                        members.push(n);
                    }
                }
            }
            self.components.insert(id, Component { members, points, best, shown: None, stale: true, pending: Vec::new() });
            parts.push(id);
        }
        parts
    }

    /// Brings the published labels of component `comp`'s cubes up to date: all of them when
    /// its label changed or it was split, else the cubes that joined it.
    fn publish(&mut self, comp: u32, changes: &mut Vec<LabelChange>) {
        let Some(c) = self.components.get_mut(&comp) else { return };
        let label = (c.points >= self.min_points).then_some(c.best);
        let all = c.stale || label != c.shown;
        let cubes = if all { &c.members } else { &c.pending };
        for cube in cubes {
            let old = self.published.get(cube).copied();
            if old == label {
                continue;
            }
            if let Some(l) = old {
                changes.push((*cube, l, -1));
            }
            match label {
                Some(l) => {
                    changes.push((*cube, l, 1));
                    self.published.insert(*cube, l);
                }
                None => {
                    self.published.remove(cube);
                }
            }
        }
        c.shown = label;
        c.stale = false;
        c.pending.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clustering::components;
    use crate::rng::XorShift;
    use std::collections::BTreeMap;

    /// A scan's points as cube records.
    fn records(grid: &Grid, points: &[[f64; 3]]) -> BTreeMap<Cell, Vec<[f64; 3]>> {
        let mut m: BTreeMap<Cell, Vec<[f64; 3]>> = BTreeMap::new();
        for p in points {
            m.entry(grid.cell(p)).or_default().push(*p);
        }
        m
    }

    fn updates<'a>(scan: u32, recs: &'a BTreeMap<Cell, Vec<[f64; 3]>>, diff: isize) -> Vec<CubeUpdate<'a>> {
        recs.iter().map(|(c, p)| CubeUpdate { cube: *c, scan, points: p, diff }).collect()
    }

    /// The partition the labels give the points present, against the batch kernel's.
    fn check(inc: &IncrementalComponents, present: &BTreeMap<u32, Vec<[f64; 3]>>, params: &ClusterParams, what: &str) {
        let grid = Grid::new(params.radius_m);
        let all: Vec<[f64; 3]> = present.values().flatten().copied().collect();
        let batch = components(&all, params);
        let mut ids: HashMap<Cell, u32> = HashMap::default();
        let ours: Vec<Option<u32>> = all
            .iter()
            .map(|p| {
                inc.labels().get(&grid.cell(p)).map(|l| {
                    let next = ids.len() as u32;
                    *ids.entry(*l).or_insert(next)
                })
            })
            .collect();
        assert!(crate::clustering::same_partition(&ours, &batch), "{what}: {} points", all.len());
        // Every published label is a cube of its own component, the one of least rank.
        let mut members: HashMap<Cell, Vec<Cell>> = HashMap::default();
        for (c, l) in inc.labels() {
            members.entry(*l).or_default().push(*c);
        }
        for (l, cs) in members {
            assert_eq!(cs.iter().min_by_key(|c| (Grid::rank(c), **c)), Some(&l), "{what}");
        }
    }

    /// Scans of clumps and strands that overlap each other, added, replaced and retracted in a
    /// seeded random order; after every step the labels equal batch clustering of what is present.
    #[test]
    fn random_inserts_replacements_and_retractions_equal_batch() {
        for seed in 1..=12u64 {
            let mut rng = XorShift::new(seed);
            let params = ClusterParams { radius_m: 0.03 + rng.unit() * 0.05, min_points: 1 + (rng.unit() * 30.0) as usize };
            let grid = Grid::new(params.radius_m);
            let centres: Vec<[f64; 3]> = (0..8).map(|_| [rng.unit() * 1.2, rng.unit() * 1.2, rng.unit() * 0.2]).collect();
            let scan_points = |rng: &mut XorShift| -> Vec<[f64; 3]> {
                let n = 20 + (rng.unit() * 300.0) as usize;
                (0..n)
                    .map(|_| {
                        let c = centres[(rng.unit() * centres.len() as f64) as usize % centres.len()];
                        let s = 0.05 + rng.unit() * 0.2;
                        [c[0] + (rng.unit() - 0.5) * s, c[1] + (rng.unit() - 0.5) * s * 0.3, c[2] + (rng.unit() - 0.5) * 0.05]
                    })
                    .collect()
            };
            let mut inc = IncrementalComponents::new(&params);
            let mut present: BTreeMap<u32, Vec<[f64; 3]>> = BTreeMap::new();
            for step in 0..40 {
                let scan = (rng.unit() * 10.0) as u32;
                let what = format!("seed {seed} step {step} scan {scan}");
                let old = present.remove(&scan).map(|p| records(&grid, &p));
                let mut ups: Vec<CubeUpdate> = old.as_ref().map(|o| updates(scan, o, -1)).unwrap_or_default();
                let new = if rng.unit() < 0.75 { Some(scan_points(&mut rng)) } else { None };
                let new_recs = new.as_ref().map(|p| records(&grid, p));
                if let Some(r) = &new_recs {
                    ups.extend(updates(scan, r, 1));
                }
                // Any order within an update: shuffle.
                for i in (1..ups.len()).rev() {
                    ups.swap(i, (rng.unit() * (i + 1) as f64) as usize % (i + 1));
                }
                inc.update(&ups);
                if let Some(p) = new {
                    present.insert(scan, p);
                }
                check(&inc, &present, &params, &what);
            }
            // Retract everything: nothing remains.
            for (scan, pts) in std::mem::take(&mut present) {
                let r = records(&grid, &pts);
                inc.update(&updates(scan, &r, -1));
            }
            assert!(inc.is_empty() && inc.labels().is_empty(), "seed {seed}");
        }
    }

    /// The label changes, accumulated, are the published labels; a repeated insertion counts
    /// once until retracted as often; a retraction of an absent record changes nothing.
    #[test]
    fn changes_accumulate_to_the_labels_and_multiplicities_count() {
        let params = ClusterParams { radius_m: 0.05, min_points: 4 };
        let grid = Grid::new(params.radius_m);
        let line: Vec<[f64; 3]> = (0..6).map(|i| [i as f64 * 0.04, 0.0, 0.0]).collect();
        let recs = records(&grid, &line);
        let mut inc = IncrementalComponents::new(&params);
        let mut acc: HashMap<(Cell, Cell), isize> = HashMap::default();
        let mut apply = |inc: &mut IncrementalComponents, ups: &[CubeUpdate]| {
            for (c, l, d) in inc.update(ups) {
                *acc.entry((c, l)).or_default() += d;
            }
            acc.retain(|_, d| *d != 0);
            let from_changes: HashMap<Cell, Cell> = acc.keys().map(|(c, l)| (*c, *l)).collect();
            assert_eq!(&from_changes, inc.labels());
            assert!(acc.values().all(|d| *d == 1));
        };
        apply(&mut inc, &updates(0, &recs, 1));
        assert_eq!(inc.labels().len(), recs.len());
        apply(&mut inc, &updates(0, &recs, 1));
        apply(&mut inc, &updates(0, &recs, -1));
        assert_eq!(inc.labels().len(), recs.len(), "inserted twice, retracted once: still present");
        apply(&mut inc, &updates(7, &recs, -1));
        assert_eq!(inc.labels().len(), recs.len(), "another scan's records were never there");
        // Cutting the line in the middle: two pieces of 3 points, both below 4.
        let mid = grid.cell(&line[2]);
        let cut: Vec<CubeUpdate> = updates(0, &recs, -2).into_iter().filter(|u| u.cube == mid).collect();
        apply(&mut inc, &cut);
        let left: usize = recs.iter().filter(|(c, _)| **c != mid).map(|(_, p)| p.len()).sum();
        assert_eq!(left, 5);
        assert!(inc.labels().is_empty(), "{:?}", inc.labels());
    }
}
