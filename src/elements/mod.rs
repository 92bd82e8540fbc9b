//! Element recognition in the engine: the incremental clustering of a room's selected points
//! in the dataflow, and the `elements` / `element_points` tables (docs/tables.md).
//!
//! ```text
//! selected points of a scan ─► cube records (one per scan and cube), a differential
//!   collection ─► exchanged by (room, kind) ─► "Cluster: incremental components"
//!   ─► (cube, cluster label) changes, a differential collection
//! ```
//! Adding, replacing or retracting a scan changes only the records of its cubes. The operator
//! ([`thermoflow_operators::incremental`]) tests only the new points against their neighbours,
//! re-tests only the links of cubes that lost points, splits only components that lost a
//! link, and relabels only the components it touched. The predicate is the batch kernel's
//! ([`Grid::within`]), so the result equals [`thermoflow_operators::clustering::components`]
//! on the same points after every change.
use crate::error::{Error, Result};
use crate::incremental::weightcache::Weights;
use crate::output::records::{ScanPoints, ScanThermal, Unmeasured};
use crate::output::schema;
use arrow_array::{ArrayRef, Float32Array, Float64Array, RecordBatch, StringArray, UInt32Array};
use differential_dataflow::input::{Input, InputSession};
use differential_dataflow::{AsCollection, VecCollection};
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::rc::Rc;
use std::sync::Arc;
use thermoflow_operators::clustering::{merge_fragments, nearest_group, Cell, ClusterParams, Fragment, Grid, MergeParams};
use thermoflow_operators::elements::{summarise_weighted, ElementStats, Sample};
use thermoflow_operators::incremental::{CubeUpdate, IncrementalComponents};
use thermoflow_operators::selection::{median, Kind, SelectionParams};
use timely::dataflow::channels::pact::Exchange as ExchangePact;
use timely::dataflow::operators::generic::operator::Operator;
use timely::dataflow::operators::probe::Handle as ProbeHandle;
use timely::dataflow::operators::Capability;

/// A selected point of a scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectedPoint {
    /// Row in the scan's points table.
    pub point: u32,
    /// Room frame, metres.
    pub position: [f64; 3],
    /// °C.
    pub temperature_c: f32,
    /// Hot or cold.
    pub kind: Kind,
}

/// The selected points of a scan, and its points the TIR camera sees without a temperature
/// (for the elements they lie on: [`MergeParams::unmeasured`]).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Selection {
    /// The hot and cold points.
    pub selected: Vec<SelectedPoint>,
    /// Row and room-frame position of each point with a TIR sample but no temperature.
    pub unmeasured: Vec<Unmeasured>,
}

/// The selection of one scan.
pub type ScanSelection = ScanPoints<Selection>;

/// The hot/cold selection of a room (docs/radiometry.md) over all its scans: the neighbourhood of a
/// point holds the room's points, not only its own scan's (a frame filled by one cooling
/// panel would otherwise make the ceiling beside it look hot). Returns one selection per scan,
/// in the order given.
pub fn select_room(scans: &[&ScanThermal], params: &SelectionParams) -> Vec<ScanSelection> {
    // Read where the scans hold them: a copy of a room's points was the largest allocation
    // of a run (32 bytes per point at the room's end, while the next room's scans are in flight).
    let points = scans.iter().flat_map(|s| s.points.iter().map(|p| (p.position, Some(p.temperature_c))));
    let kinds = thermoflow_operators::selection::select_points(points, params);
    let mut at = 0;
    scans
        .iter()
        .map(|s| {
            let k = &kinds[at..at + s.points.len()];
            at += s.points.len();
            let selected = s
                .points
                .iter()
                .zip(k)
                .filter_map(|(p, k)| {
                    Some(SelectedPoint { point: p.point, position: p.position, temperature_c: p.temperature_c, kind: (*k)? })
                })
                .collect();
            s.with_points(Selection { selected, unmeasured: s.points.unmeasured().to_vec() })
        })
        .collect()
}

/// (room, kind, cube): the keys of the clustering dataflow.
pub type GridKey = (u32, Kind, Cell);

/// The points of one scan in one cube. Positions are f64 bit patterns (records must be Ord).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct CubeRecord {
    /// The cube.
    pub cube: Cell,
    /// Scan index within the room.
    pub scan: u32,
    /// Positions.
    pub points: Vec<[u64; 3]>,
}

/// The input records of a scan's selection: its points grouped by cube.
pub fn records(sel: &ScanSelection, params: &ClusterParams) -> Vec<(GridKey, CubeRecord)> {
    let grid = Grid::new(params.radius_m);
    let mut cubes: BTreeMap<(Kind, Cell), Vec<[u64; 3]>> = BTreeMap::new();
    for p in &sel.points.selected {
        cubes.entry((p.kind, grid.cell(&p.position))).or_default().push(p.position.map(f64::to_bits));
    }
    cubes.into_iter().map(|((kind, cube), points)| ((sel.room, kind, cube), CubeRecord { cube, scan: sel.scan, points })).collect()
}

/// A cube record's update in the dataflow's input stream.
type RecordUpdate = ((GridKey, CubeRecord), u64, isize);
/// The record changes of one time, held until the input frontier passes it.
type Pending = BTreeMap<u64, (Capability<u64>, Vec<((GridKey, CubeRecord), isize)>)>;
/// A record decoded for [`IncrementalComponents::update`]: cube, scan, points, diff.
type Decoded = (Cell, u32, Vec<[f64; 3]>, isize);

/// The clustering dataflow: from cube records to (cube, cluster label) of every cube in a
/// cluster of ≥ min_points points. The label is the cluster cube of least rank ([`Grid::rank`]).
///
/// The records of a room and kind meet on one worker, where an [`IncrementalComponents`]
/// applies each time's consolidated changes once the input frontier has passed it and emits
/// the label changes at that time.
pub fn cluster_dataflow<'s>(
    input: VecCollection<'s, u64, (GridKey, CubeRecord)>,
    params: ClusterParams,
) -> VecCollection<'s, u64, (GridKey, GridKey)> {
    let route = |u: &RecordUpdate| {
        let (room, kind, _) = (u.0).0;
        u64::from(room) * 2 + u64::from(kind == Kind::Cold)
    };
    input
        .inner
        .unary_frontier(ExchangePact::new(route), "Cluster: incremental components", move |_cap, _info| {
            let mut pending: Pending = BTreeMap::new();
            let mut state: HashMap<(u32, Kind), IncrementalComponents> = HashMap::new();
            move |(input, frontier), output| {
                input.for_each_stamp(|cap, data| {
                    for (rec, t, d) in data.flat_map(|d| d.drain(..)) {
                        pending.entry(t).or_insert_with(|| (cap.delayed(&t, output.output_index()), Vec::new())).1.push((rec, d));
                    }
                });
                while let Some((&t, _)) = pending.first_key_value() {
                    if frontier.frontier().less_equal(&t) {
                        break;
                    }
                    let (cap, mut ups) = pending.remove(&t).expect("first key");
                    differential_dataflow::consolidation::consolidate(&mut ups);
                    let mut groups: BTreeMap<(u32, Kind), Vec<Decoded>> = BTreeMap::new();
                    for (((room, kind, _), rec), d) in ups {
                        let points = rec.points.iter().map(|p| p.map(f64::from_bits)).collect();
                        groups.entry((room, kind)).or_default().push((rec.cube, rec.scan, points, d));
                    }
                    let mut session = output.session(&cap);
                    for ((room, kind), recs) in groups {
                        let inc = state.entry((room, kind)).or_insert_with(|| IncrementalComponents::new(&params));
                        let updates: Vec<CubeUpdate> = recs
                            .iter()
                            .map(|(cube, scan, points, diff)| CubeUpdate { cube: *cube, scan: *scan, points, diff: *diff })
                            .collect();
                        let changes = inc.update(&updates);
                        if inc.is_empty() {
                            state.remove(&(room, kind));
                        }
                        session.give_iterator(changes.into_iter().map(|(c, l, d)| (((room, kind, c), (room, kind, l)), t, d)));
                    }
                }
            }
        })
        .as_collection()
}

/// The accumulated output of the clustering: (cube, label) → multiplicity.
pub type Labels = Rc<RefCell<HashMap<(GridKey, GridKey), isize>>>;

/// Folds output updates into `labels`.
pub fn accumulate(labels: &Labels, update: &((GridKey, GridKey), u64, isize)) {
    let mut m = labels.borrow_mut();
    let e = m.entry(update.0).or_insert(0);
    *e += update.2;
    if *e == 0 {
        m.remove(&update.0);
    }
}

/// An incremental clustering on one timely worker: insert, replace and retract scans,
/// then [`IncrementalClusters::settle`] to bring the clusters up to date.
pub struct IncrementalClusters {
    input: InputSession<u64, (GridKey, CubeRecord), isize>,
    probe: ProbeHandle<u64>,
    labels: Labels,
    params: ClusterParams,
    scans: HashMap<(u32, u32), Vec<(GridKey, CubeRecord)>>,
}

impl IncrementalClusters {
    /// Builds the dataflow on `worker`.
    pub fn new(worker: &mut timely::worker::Worker, params: ClusterParams) -> Self {
        let labels: Labels = Rc::default();
        let sink = labels.clone();
        let (input, probe) = worker.dataflow::<u64, _, _>(|scope| {
            let (input, records) = scope.new_collection();
            let (probe, _) = cluster_dataflow(records, params).inspect(move |u| accumulate(&sink, u)).probe();
            (input, probe)
        });
        IncrementalClusters { input, probe, labels, params, scans: HashMap::new() }
    }

    /// Adds a scan's selection, replacing the scan's previous one.
    pub fn upsert(&mut self, sel: &ScanSelection) {
        self.retract(sel.room, sel.scan);
        let recs = records(sel, &self.params);
        for r in &recs {
            self.input.insert(r.clone());
        }
        self.scans.insert((sel.room, sel.scan), recs);
    }

    /// Retracts a scan.
    pub fn retract(&mut self, room: u32, scan: u32) {
        if let Some(old) = self.scans.remove(&(room, scan)) {
            for r in old {
                self.input.remove(r);
            }
        }
    }

    /// Runs the worker until the clusters reflect every change so far.
    pub fn settle(&mut self, worker: &mut timely::worker::Worker) {
        let next = self.input.time() + 1;
        self.input.advance_to(next);
        self.input.flush();
        worker.step_while(|| self.probe.less_than(self.input.time()));
    }

    /// The current cube → cluster label map.
    pub fn labels(&self) -> HashMap<GridKey, GridKey> {
        label_map(&self.labels.borrow())
    }
}

/// The cube → label map of accumulated output (entries with a positive count).
pub fn label_map(acc: &HashMap<(GridKey, GridKey), isize>) -> HashMap<GridKey, GridKey> {
    acc.iter().filter(|(_, n)| **n > 0).map(|((c, l), _)| (*c, *l)).collect()
}

/// A detected element.
#[derive(Debug, Clone, PartialEq)]
pub struct Element {
    /// Number within the room.
    pub element: u32,
    /// Hot or cold.
    pub kind: Kind,
    /// Statistics.
    pub stats: ElementStats,
    /// Members: (scan name, point).
    pub members: Vec<(String, u32)>,
}

/// The parameters of the clustering dataflow: with merging on, every component reaches
/// [`room_elements`] (fragments below min_points may complete an element) and min_points
/// applies to the merged elements there.
pub fn component_params(clustering: &ClusterParams, merge: &MergeParams) -> ClusterParams {
    if merge.gap_m.is_some() {
        ClusterParams { min_points: 1, ..*clustering }
    } else {
        *clustering
    }
}

/// A group's samples and their (scan, point) rows.
type Members = (Vec<Sample>, Vec<(String, u32)>);

/// The elements of one room from its scans' selections and the cube → component labels:
/// components merged by [`merge_fragments`], the points sampled without a temperature
/// attached where [`MergeParams::unmeasured`] says so, elements below `min_points` (of both)
/// dropped, numbered by (kind, smallest cube): hot first.
/// The surface weights come from `weights` (a room's cache, or [`Weights::none`]).
pub fn room_elements(
    selections: &[&ScanSelection],
    labels: &HashMap<GridKey, GridKey>,
    params: &ClusterParams,
    merge: &MergeParams,
    weights: &mut Weights,
) -> Vec<Element> {
    let grid = Grid::new(params.radius_m);
    let mut groups: BTreeMap<GridKey, Members> = BTreeMap::new();
    let mut sorted: Vec<&&ScanSelection> = selections.iter().collect();
    sorted.sort_by(|a, b| a.name.cmp(&b.name));
    for sel in &sorted {
        let name = &sel.name;
        for p in &sel.points.selected {
            let Some(label) = labels.get(&(sel.room, p.kind, grid.cell(&p.position))) else { continue };
            let g = groups.entry(*label).or_default();
            g.0.push(Sample {
                position: p.position,
                temperature_c: Some(p.temperature_c),
                scan: sel.scan,
                origin: sel.origin,
                spacing_rad: sel.spacing_rad,
            });
            g.1.push((name.to_string(), p.point));
        }
    }
    let groups: Vec<(GridKey, Members)> = groups.into_iter().collect();
    let positions: Vec<Vec<[f64; 3]>> = groups.iter().map(|(_, (s, _))| s.iter().map(|x| x.position).collect()).collect();
    let fragments: Vec<Fragment<'_, Kind>> = groups
        .iter()
        .zip(&positions)
        .map(|((key, (samples, _)), pts)| {
            let mut t: Vec<f32> = samples.iter().filter_map(|s| s.temperature_c).collect();
            Fragment { kind: key.1, points: pts, median_c: median(&mut t).expect("groups are non-empty") }
        })
        .collect();
    let group_of = merge_fragments(&fragments, merge);
    let keys: Vec<GridKey> = groups.iter().map(|(k, _)| *k).collect();
    // Groups sort by their first fragment's key: (room, kind, cube), hot before cold.
    let mut merged: BTreeMap<GridKey, Members> = BTreeMap::new();
    for (i, (_, (samples, members))) in groups.into_iter().enumerate() {
        let e = merged.entry(keys[group_of[i]]).or_default();
        e.0.extend(samples);
        e.1.extend(members);
    }
    if merge.unmeasured {
        attach_unmeasured(&mut merged, &sorted, params.radius_m);
    }
    merged
        .into_iter()
        .filter(|(_, (samples, _))| samples.len() >= params.min_points)
        .enumerate()
        .map(|(i, ((_, kind, _), (samples, mut members)))| {
            members.sort_unstable();
            Element { element: i as u32, kind, stats: summarise_weighted(&samples, &weights.of(&samples)), members }
        })
        .collect()
}

/// The points of `sorted` (the selections in scan-name order, so that the groups' order of
/// members is the same however the scans arrived) sampled by the TIR camera without a
/// temperature join the group with a point within `radius_m` of them (the nearest:
/// [`nearest_group`]), as samples without a temperature.
fn attach_unmeasured(groups: &mut BTreeMap<GridKey, Members>, sorted: &[&&ScanSelection], radius_m: f64) {
    if groups.is_empty() || sorted.iter().all(|s| s.points.unmeasured.is_empty()) {
        return;
    }
    let positions: Vec<Vec<[f64; 3]>> = groups.values().map(|(s, _)| s.iter().map(|x| x.position).collect()).collect();
    let refs: Vec<&[[f64; 3]]> = positions.iter().map(Vec::as_slice).collect();
    let points: Vec<[f64; 3]> = sorted.iter().flat_map(|s| s.points.unmeasured.iter().map(|(_, p)| *p)).collect();
    let found = nearest_group(&refs, &points, radius_m);
    let mut slots: Vec<&mut Members> = groups.values_mut().collect();
    let rows = sorted.iter().flat_map(|s| s.points.unmeasured.iter().map(move |u| (*s, u)));
    for ((sel, (point, position)), g) in rows.zip(found) {
        let Some(g) = g else { continue };
        let (samples, members) = &mut *slots[g];
        samples.push(Sample { position: *position, temperature_c: None, scan: sel.scan, origin: sel.origin, spacing_rad: sel.spacing_rad });
        members.push((sel.name.clone(), *point));
    }
}

/// The `elements` partition of a room.
pub fn elements_batch(elements: &[Element]) -> Result<RecordBatch> {
    let f64col =
        |f: &dyn Fn(&ElementStats) -> f64| Arc::new(Float64Array::from_iter_values(elements.iter().map(|e| f(&e.stats)))) as ArrayRef;
    let f32col =
        |f: &dyn Fn(&ElementStats) -> f32| Arc::new(Float32Array::from_iter_values(elements.iter().map(|e| f(&e.stats)))) as ArrayRef;
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from_iter_values(elements.iter().map(|e| e.element))),
        Arc::new(StringArray::from_iter_values(elements.iter().map(|e| e.kind.as_str()))),
        Arc::new(UInt32Array::from_iter_values(elements.iter().map(|e| e.stats.n_points))),
        f64col(&|s| s.centroid[0]),
        f64col(&|s| s.centroid[1]),
        f64col(&|s| s.centroid[2]),
        f64col(&|s| s.min[0]),
        f64col(&|s| s.min[1]),
        f64col(&|s| s.min[2]),
        f64col(&|s| s.max[0]),
        f64col(&|s| s.max[1]),
        f64col(&|s| s.max[2]),
        f32col(&|s| s.t_mean_c),
        f32col(&|s| s.t_min_c),
        f32col(&|s| s.t_max_c),
        Arc::new(UInt32Array::from_iter_values(elements.iter().map(|e| e.stats.n_scans))),
    ];
    RecordBatch::try_new(schema::elements(), cols).map_err(|e| Error::Internal(format!("elements batch: {e}")))
}

/// The `element_points` partition of a room, ordered by (scan, point).
pub fn element_points_batch(elements: &[Element]) -> Result<RecordBatch> {
    let mut rows: Vec<(&str, u32, u32)> =
        elements.iter().flat_map(|e| e.members.iter().map(move |(s, p)| (s.as_str(), *p, e.element))).collect();
    rows.sort_unstable();
    let cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.0))),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.1))),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.2))),
    ];
    RecordBatch::try_new(schema::element_points(), cols).map_err(|e| Error::Internal(format!("element_points batch: {e}")))
}

/// Writes both partitions of a room.
pub fn write_room(out: &Path, room: &str, elements: &[Element], lineage: Option<&crate::incremental::lineage::RoomLineage>) -> Result<()> {
    let dir = |t: &str| crate::output::layout::elements_path(out, t, room);
    let meta = || lineage.map(|l| (crate::incremental::lineage::METADATA_KEY, serde_json::to_string(l).expect("lineage serialises")));
    // element_points first: a room's tables are current only when both hold the same lineage,
    // so a crash between the two renames leaves them visibly out of date.
    crate::output::sink::write_parquet_with(
        &dir("element_points"),
        &schema::element_points(),
        &[element_points_batch(elements)?],
        meta(),
        None,
    )?;
    crate::output::sink::write_parquet_with(&dir("elements"), &schema::elements(), &[elements_batch(elements)?], meta(), None)
}

/// Reads x, y, z columns of a CSV file with a header (other columns ignored).
pub fn read_xyz_csv(path: &Path) -> Result<Vec<[f64; 3]>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::input(path, e))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').map(str::trim).collect();
    let col = |n: &str| header.iter().position(|h| *h == n).ok_or_else(|| Error::input(path, format!("no column '{n}' in the header")));
    let (ix, iy, iz) = (col("x")?, col("y")?, col("z")?);
    let mut out = Vec::new();
    for (i, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |k: usize| -> Result<f64> {
            let v: f64 = f
                .get(k)
                .and_then(|s| s.parse().ok())
                .ok_or_else(|| Error::input(path, format!("line {}: expected a number in column {}", i + 2, k + 1)))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(Error::input(path, format!("line {}: non-finite coordinate", i + 2)))
            }
        };
        out.push([get(ix)?, get(iy)?, get(iz)?]);
    }
    Ok(out)
}

/// Clusters a point set with the engine's incremental dataflow, fed `chunk` points at a time
/// (each chunk a "scan", settled before the next): the cluster of every point, numbered from
/// 0 in order of first appearance, None below min_points.
pub fn cluster_points(points: &[[f64; 3]], params: ClusterParams, chunk: usize) -> Vec<Option<u32>> {
    let points = points.to_vec();
    let labels = timely::execute_directly(move |worker| {
        let mut inc = IncrementalClusters::new(worker, params);
        for (k, part) in points.chunks(chunk.max(1)).enumerate() {
            let sel = ScanSelection {
                room: 0,
                scan: k as u32,
                name: format!("chunk{k}"),
                origin: [0.0; 3],
                spacing_rad: 0.0,
                points: Selection {
                    selected: part
                        .iter()
                        .enumerate()
                        .map(|(i, p)| SelectedPoint { point: i as u32, position: *p, temperature_c: 0.0, kind: Kind::Hot })
                        .collect(),
                    unmeasured: Vec::new(),
                },
            };
            inc.upsert(&sel);
            inc.settle(worker);
        }
        let grid = Grid::new(params.radius_m);
        let map = inc.labels();
        let mut ids: HashMap<GridKey, u32> = HashMap::new();
        points
            .iter()
            .map(|p| {
                map.get(&(0, Kind::Hot, grid.cell(p))).map(|l| {
                    let next = ids.len() as u32;
                    *ids.entry(*l).or_insert(next)
                })
            })
            .collect::<Vec<_>>()
    });
    labels
}
