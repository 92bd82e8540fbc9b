//! The timely dataflow: scan records flow through named stages; outcomes are exchanged to
//! worker 0, which collects them for the run-level sinks (scans table, run.json).
//!
//! ```text
//! loader ─► tokens ─► Load scan ─► Register ─► Surface ─► [Gather room] ─► Project RGB ─► Project TIR ─► Planck ─► Select ─► Write points ─┬► Exchange → worker 0
//!        └► reused scans (written earlier) ─► Read back ──────────────────────────────────────────────────────────────────────────────────┤
//!                                                                                                                                         └► Select room (exchange by room) ─► Cluster (differential, crate::elements) ─► Exchange → worker 0
//! ```
//!
//! Streaming with bounded memory: a loader thread per process reads and decodes scans ahead
//! of the workers through bounded channels (one decoded scan waiting per worker), and a worker
//! admits the next scan into its dataflow only when the previous one has been written (for
//! room-level pipelines: the next room when the previous room has been written). Peak memory
//! thus follows the largest scan (room) and the number of workers, not the campaign's size.
//!
//! Scans are spread over the workers of all processes: process `i % processes` owns scan `i`
//! and its workers take scans from a shared queue as they become free; a room-level pipeline
//! pins each room to worker `room index % workers`. Per-room state (the hot/cold selection,
//! the clustering) is exchanged by room.
use crate::elements::{self, GridKey, ScanSelection};
use crate::engine::admission;
use crate::engine::layout::Layout;
use crate::engine::loader::{self, Handoff, Slot, Unit};
use crate::error::{Error, Result};
use crate::incremental::weightcache::Weights;
use crate::output::records::ScanOutcome;
use crate::output::records::ScanThermal;
use crate::stages::process::{self, RunContext};
use crossbeam::channel::{bounded, Receiver, Sender};
use differential_dataflow::AsCollection;
use serde::{Deserialize, Serialize};
use std::cell::{Cell, RefCell};
use std::collections::BTreeMap;
use std::collections::HashMap;
use std::rc::Rc;
use std::sync::Arc;
use std::time::Duration;
use thermoflow_operators::selection::{Kind, SelectionParams};
use timely::dataflow::channels::pact::Exchange as ExchangePact;
use timely::dataflow::channels::pact::Pipeline;
use timely::dataflow::operators::generic::operator::Operator;
use timely::dataflow::operators::vec::{Map, Partition};
use timely::dataflow::operators::{Capability, Concat, Exchange, Input, Inspect};
use timely::dataflow::{InputHandle, StreamVec};

/// A progress event: one scan finished (or was skipped).
#[derive(Debug, Clone)]
pub struct Progress {
    /// Room of the scan.
    pub room: String,
    /// The outcome's one-line description.
    pub line: String,
}

/// What the dataflow returns (on process 0; other processes return empty outputs).
#[derive(Debug, Default)]
pub struct RunOutput {
    /// Every scan's outcome in (room, scan) order.
    pub outcomes: Vec<ScanOutcome>,
    /// Per room with selected points, what the element recognition found and wrote.
    pub elements: Vec<RoomElements>,
}

/// A room's element recognition: counts, or the error writing its tables.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RoomElements {
    /// Room index.
    pub room: u32,
    /// Hot elements.
    pub hot: u64,
    /// Cold elements.
    pub cold: u64,
    /// Points selected as hot.
    pub hot_points: u64,
    /// Points selected as cold.
    pub cold_points: u64,
    /// Seconds spent building and writing the tables.
    pub seconds: f64,
    /// The error writing the tables, if any.
    pub error: Option<String>,
}

impl RoomElements {
    /// The lineage its tables are written with (None without a key).
    pub fn lineage(&self, key: Option<&crate::incremental::lineage::Group>) -> Option<crate::incremental::lineage::RoomLineage> {
        key.map(|k| crate::incremental::lineage::RoomLineage {
            version: crate::incremental::lineage::LINEAGE_VERSION,
            key: k.clone(),
            hot: self.hot,
            cold: self.cold,
            hot_points: self.hot_points,
            cold_points: self.cold_points,
        })
    }
}

/// A room being recognised: the capability of its epoch, its selections, its labels.
type ElementStash = (Option<Capability<u64>>, Vec<Arc<ScanSelection>>, HashMap<(GridKey, GridKey), isize>);

/// Operator "Elements": per room (exchanged by room), once its epoch is complete on both
/// inputs, the elements from its selections and cluster labels, written as the room's
/// elements and element_points partitions; then the room's state is dropped.
fn room_elements<'scope>(
    selections: StreamVec<'scope, u64, Arc<ScanSelection>>,
    labels: StreamVec<'scope, u64, ((GridKey, GridKey), u64, isize)>,
    ctx: Arc<RunContext>,
) -> StreamVec<'scope, u64, RoomElements> {
    selections
        .binary_frontier(
            labels,
            ExchangePact::new(|s: &Arc<ScanSelection>| u64::from(s.room)),
            ExchangePact::new(|u: &((GridKey, GridKey), u64, isize)| u64::from((u.0).0 .0)),
            "Elements",
            move |_cap, _info| {
                let mut stash: BTreeMap<u32, ElementStash> = BTreeMap::new();
                move |(sels, f1), (labs, f2), output| {
                    sels.for_each_stamp(|cap, data| {
                        for s in data.flat_map(|d| d.drain(..)) {
                            let e = stash.entry(s.room).or_default();
                            if e.0.is_none() {
                                e.0 = cap.retain_least(output.output_index());
                            }
                            e.1.push(s);
                        }
                    });
                    labs.for_each_stamp(|_cap, data| {
                        for (key, time, diff) in data.flat_map(|d| d.drain(..)) {
                            // The room's own epoch holds its labels; the next retracts them.
                            let room = (key.0).0;
                            if time == u64::from(room) {
                                let e = stash.entry(room).or_default();
                                let n = e.2.entry(key).or_insert(0);
                                *n += diff;
                            }
                        }
                    });
                    let done = |t: u64| !f1.frontier().less_equal(&t) && !f2.frontier().less_equal(&t);
                    let ready: Vec<u32> = stash.iter().filter(|(r, e)| e.0.is_some() && done(u64::from(**r))).map(|(r, _)| *r).collect();
                    for room in ready {
                        let (cap, sels, labels) = stash.remove(&room).expect("listed above");
                        let t = std::time::Instant::now();
                        let mut r = RoomElements { room, ..Default::default() };
                        let mut sels: Vec<&ScanSelection> = sels.iter().map(|s| s.as_ref()).collect();
                        sels.sort_by_key(|s| s.scan);
                        for p in sels.iter().flat_map(|s| &s.points.selected) {
                            match p.kind {
                                Kind::Hot => r.hot_points += 1,
                                Kind::Cold => r.cold_points += 1,
                            }
                        }
                        let labels = elements::label_map(&labels);
                        let name = &ctx.campaign.rooms[room as usize].name;
                        let mut weights = Weights::load(&ctx.out, name);
                        // Image-based rooms: cells of the largest gap within an element (the
                        // fragments' merge gap, else the clustering radius).
                        let cell = ctx.params.merge.gap_m.unwrap_or(0.0).max(ctx.params.clustering.radius_m);
                        weights.density_cell_m = ctx.campaign.rooms[room as usize].sfm.as_ref().map(|_| cell);
                        let found = elements::room_elements(&sels, &labels, &ctx.params.clustering, &ctx.params.merge, &mut weights);
                        for e in &found {
                            match e.kind {
                                Kind::Hot => r.hot += 1,
                                Kind::Cold => r.cold += 1,
                            }
                        }
                        let lineage = r.lineage(ctx.keys.rooms.get(name));
                        r.error = elements::write_room(&ctx.out, name, &found, lineage.as_ref()).err().map(|e| e.to_string());
                        // The cache only saves time: a rerun without it computes the weights.
                        if r.error.is_none() {
                            let _ = weights.store(&ctx.out, name);
                        }
                        r.seconds = t.elapsed().as_secs_f64();
                        output.session(&cap.expect("listed with a capability")).give(r);
                    }
                    // Labels of rooms without selections (none arrive) are dropped at the end.
                    if f1.frontier().is_empty() && f2.frontier().is_empty() {
                        stash.clear();
                    }
                }
            },
        )
        .container::<Vec<_>>()
}

/// Runs the per-scan dataflow on `layout`; with `elements` also the room-level element
/// recognition.
pub fn run_scans(
    ctx: Arc<RunContext>,
    units: Vec<Unit>,
    layout: &Layout,
    elements_on: bool,
    progress: Sender<Progress>,
) -> Result<RunOutput> {
    let threads = layout.workers;
    let peers = threads * layout.processes();
    let room_level = ctx.params.needs_room();
    let elements_on = elements_on && ctx.params.elements;
    // Units of each room (Gather room releases a room when all of them arrived) and the
    // number of scans each room expects in Select room.
    let mut room_units: HashMap<String, usize> = HashMap::new();
    let mut clustered: HashMap<String, usize> = HashMap::new();
    for u in &units {
        *room_units.entry(u.scan.room.clone()).or_default() += 1;
        if u.elements {
            *clustered.entry(u.scan.room.clone()).or_default() += 1;
        }
    }
    let clustered = Arc::new(clustered);
    let room_index = |room: &str| ctx.room_index(room) as usize;
    let target = |i: usize, u: &Unit| -> usize {
        if room_level {
            room_index(&u.scan.room) % peers
        } else {
            (i % layout.processes()) * threads
        }
    };
    let first = layout.process * threads;
    let mine: Vec<(usize, Unit)> =
        units.iter().enumerate().filter(|(i, u)| (first..first + threads).contains(&target(*i, u))).map(|(i, u)| (i, u.clone())).collect();
    // Channels loader → workers: one shared queue, or one per worker for pinned rooms.
    let (senders, receivers): (Vec<Sender<Handoff>>, Vec<Receiver<Handoff>>) = if room_level {
        (0..threads).map(|_| bounded(1)).unzip()
    } else {
        let (s, r) = bounded(threads);
        (vec![s], vec![r; threads])
    };
    let routes: Vec<usize> = mine.iter().map(|(i, u)| if room_level { target(*i, u) - first } else { 0 }).collect();
    // With rooms pinned to workers, a worker that holds a room while others of this process
    // hold none lends it their cores: a one-room image-based campaign tests its views on all
    // of them (each kernel's result is the same for any number of threads).
    let holding: Vec<bool> = (0..threads).map(|w| routes.contains(&w)).collect();
    let busy = holding.iter().filter(|h| **h).count().max(1);
    let pool_threads = |w: usize| if room_level && holding[w] { (threads / busy).max(1) } else { 1 };
    let loader = loader::spawn(ctx.clone(), mine, routes, senders)?;
    let receivers = Arc::new(receivers);
    // The kernels' data parallelism (rayon) runs in a pool of one thread per worker (more only
    // as above), each worker its own: a worker is one core's worth of compute, so runs scale
    // with --workers.
    // With one pool shared by the workers, a pool thread waiting on a join took up the other
    // worker's job and the join's owner then waited for that whole job: 2 s of 19 s idle on
    // one of two cores (perf sched, big4, 2 workers).
    let pools = (0..threads)
        .map(|w| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(pool_threads(w))
                .thread_name(move |_| format!("thermoflow-kernel-{w}"))
                .build()
                .map(Arc::new)
                .map_err(|e| Error::Internal(format!("thread pool: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    let room_units = Arc::new(room_units);
    // Partitions reach the disk on a thread of their own. Only in one process: in a cluster a
    // scan's outcome travels to process 0 (which writes run.json) only once its partition is
    // in place.
    let committer = if layout.processes() == 1 { Some(Arc::new(crate::output::sink::Committer::new()?)) } else { None };
    let commits = committer.clone();
    let out = ctx.out.clone();
    let (allocators, others) = layout.allocators()?;
    let guards = timely::execute::execute_from(allocators, others, layout.worker_config(), move |worker| {
        let index = worker.index();
        let rx = receivers[index % threads].clone();
        let collected: Rc<RefCell<Vec<ScanOutcome>>> = Rc::new(RefCell::new(Vec::new()));
        let found: Rc<RefCell<Vec<RoomElements>>> = Rc::default();
        let found_sink = found.clone();
        let cluster_params = elements::component_params(&ctx.params.clustering, &ctx.params.merge);
        let selection_params = ctx.params.selection;
        let expected: Vec<usize> = ctx.campaign.rooms.iter().map(|r| clustered.get(&r.name).copied().unwrap_or(0)).collect();
        let clustered = clustered.clone();
        let stash: Rc<RefCell<HashMap<u64, Slot>>> = Rc::default();
        let finished = Rc::new(Cell::new(0usize));
        let progress = progress.clone();
        let sink = collected.clone();
        let mut input: admission::Tokens = InputHandle::new();
        // Each operator's closure owns what it uses: the run context and the worker's kernel pool.
        let ctx = ctx.clone();
        let (stash_fresh, stash_reused, stash_take) = (stash.clone(), stash.clone(), stash.clone());
        let done = finished.clone();
        let room_units = room_units.clone();
        let pool = pools[worker.index() % threads].clone();
        let commits = commits.clone();
        let input_ref = &mut input;
        worker.dataflow::<u64, _, _>(move |scope| {
            let tokens = scope.input_from(input_ref).container::<Vec<u64>>();
            let mut parts = tokens.partition(2, move |seq| {
                let fresh = matches!(stash_fresh.borrow().get(&seq), Some(Slot::Fresh(_)));
                (u64::from(!fresh), seq)
            });
            let reused_tokens = parts.pop().expect("two parts");
            let fresh_tokens = parts.pop().expect("two parts");
            let surfaced = fresh_tokens
                .map(move |seq| match stash_take.borrow_mut().remove(&seq) {
                    Some(Slot::Fresh(w)) => *w,
                    _ => unreachable!("partitioned on the slot kind"),
                })
                .map({
                    let (ctx, pool) = (ctx.clone(), pool.clone());
                    move |r| pool.install(|| r.map(|w| process::surface(&ctx, process::register(&ctx, w))))
                });
            let keep_rgb = ctx.params.rgb.fusion != thermoflow_operators::fusion::Fusion::Off;
            let in_cloud = ctx.params.room_in_splats();
            let rgb = {
                let (ctx, pool) = (ctx.clone(), pool.clone());
                move |r: Surfaced| pool.install(|| r.map(|w| process::project_rgb(&ctx, w)))
            };
            // A room's scans wait in "Gather room" for each other: an RGB camera that needs no
            // room projects each scan before (its photo freed as it goes), else after.
            let projected_rgb = if !room_level {
                surfaced.map(rgb)
            } else if ctx.params.rgb.needs_room() {
                gather_rooms(surfaced, room_units.clone(), keep_rgb, in_cloud).map(rgb)
            } else {
                gather_rooms(surfaced.map(rgb), room_units.clone(), keep_rgb, in_cloud)
            };
            let fresh = projected_rgb
                .map({
                    let (ctx, pool) = (ctx.clone(), pool.clone());
                    move |r| pool.install(|| r.map(|w| process::project_tir(&ctx, w)))
                })
                // Every scan of a room is projected before any is fused: a view's projection
                // makes its test of the room, its own points handed over at once.
                .map({
                    let (ctx, pool) = (ctx.clone(), pool.clone());
                    move |r| pool.install(|| r.map(|w| process::fuse(&ctx, w)))
                })
                .map({
                    let (ctx, pool) = (ctx.clone(), pool.clone());
                    move |r| {
                        pool.install(|| match r.map(|w| process::thermal_points(&ctx, process::planck(&ctx, w))) {
                            Ok(w) => process::write_points(&ctx, w, commits.as_deref()),
                            Err(s) => ScanOutcome::Skipped(s),
                        })
                    }
                });
            let reused = reused_tokens.map({
                let ctx = ctx.clone();
                move |seq| match stash_reused.borrow_mut().remove(&seq) {
                    Some(Slot::Reused(r)) => process::read_back(&ctx, &r.0, r.1),
                    _ => unreachable!("partitioned on the slot kind"),
                }
            });
            let outcomes = fresh.concat(reused).inspect(move |o: &ScanOutcome| {
                done.set(done.get() + 1);
                if matches!(o, ScanOutcome::Done(_)) {
                    super::cluster::scan_written();
                }
                let _ = progress.send(progress_of(o));
            });
            if elements_on {
                // Rooms whose elements are current take no part.
                let parts = outcomes.clone().flat_map({
                    let ctx = ctx.clone();
                    move |o| {
                        clustered.contains_key(outcome_key(&o).0).then(|| match o {
                            ScanOutcome::Done(s) => (ctx.room_index(&s.room), s.thermal),
                            ScanOutcome::Skipped(s) => (ctx.room_index(&s.room), None),
                        })
                    }
                });
                let selections = select_rooms(parts, expected, selection_params);
                // A room's records enter at its epoch and leave at the next: once its labels
                // are final the clustering forgets the room, so its state does not pile up.
                let records = selections
                    .clone()
                    .flat_map(move |sel| {
                        let epoch = u64::from(sel.room);
                        elements::records(&sel, &cluster_params)
                            .into_iter()
                            .flat_map(move |r| [(r.clone(), epoch, 1isize), (r, epoch + 1, -1isize)])
                    })
                    .as_collection();
                let labels = elements::cluster_dataflow(records, cluster_params).inner;
                room_elements(selections, labels, ctx.clone())
                    .exchange(|_| 0)
                    .inspect(move |r: &RoomElements| found_sink.borrow_mut().push(r.clone()));
            }
            // The run-level sinks keep the summaries only; a scan's thermal points are dropped
            // here (the selection above holds them until its room is complete).
            outcomes
                .map(|mut o| {
                    if let ScanOutcome::Done(s) = &mut o {
                        s.thermal = None;
                    }
                    o
                })
                .exchange(|_| 0)
                .inspect(move |o: &ScanOutcome| sink.borrow_mut().push(o.clone()));
        });
        admission::admit(worker, &mut input, &rx, &stash, &finished, room_level);
        drop(input);
        while worker.step_or_park(Some(Duration::from_millis(2))) {}
        (collected.take(), found.take())
    })
    .map_err(|e| Error::Internal(format!("timely: {e}")))?;
    let mut all = RunOutput::default();
    for r in guards.join() {
        let (outcomes, found) = r.map_err(|e| Error::Internal(format!("worker failed: {e}")))?;
        all.outcomes.extend(outcomes);
        all.elements.extend(found);
    }
    let _ = loader.join();
    // A partition that could not be put in place is a skipped scan, as a failed write is.
    for (path, error) in committer.map(|c| c.finish()).unwrap_or_default() {
        for o in all.outcomes.iter_mut() {
            if let ScanOutcome::Done(s) = o {
                if crate::output::layout::points_path(&out, &s.room, &s.scan) == path {
                    *o = ScanOutcome::Skipped(crate::output::records::Skipped::new(&s.room, &s.scan, &error));
                }
            }
        }
    }
    all.outcomes.sort_by(|a, b| outcome_key(a).cmp(&outcome_key(b)));
    all.elements.sort_by_key(|r| r.room);
    Ok(all)
}

/// A registered scan with its surface (or why it was skipped).
type Surfaced = Outcome<process::RegisteredScan>;

/// A scan at some stage, or why it was skipped.
type Outcome<S> = std::result::Result<S, crate::output::records::Skipped>;

/// Operator "Gather room": holds a room's scans until all of its units arrived (or the input
/// ends), then attaches the room's surfaces to each of them (see [`process::attach_room`]).
/// The records are registered scans, or scans already projected into the RGB camera.
fn gather_rooms<'scope, S>(
    stream: StreamVec<'scope, u64, Outcome<S>>,
    room_units: Arc<HashMap<String, usize>>,
    keep_rgb: bool,
    in_cloud: bool,
) -> StreamVec<'scope, u64, Outcome<S>>
where
    S: std::borrow::BorrowMut<process::RegisteredScan> + 'static,
{
    stream
        .unary_frontier(Pipeline, "Gather room", move |_cap, _info| {
            let mut stash: BTreeMap<String, (Capability<u64>, Vec<Outcome<S>>)> = BTreeMap::new();
            move |(input, frontier), output| {
                input.for_each_stamp(|cap, data| {
                    if let Some(cap) = cap.retain_least(output.output_index()) {
                        for w in data.flat_map(|d| d.drain(..)) {
                            let room = match &w {
                                Ok(w) => w.borrow().scan.room.clone(),
                                Err(s) => s.room.clone(),
                            };
                            stash.entry(room).or_insert_with(|| (cap.clone(), Vec::new())).1.push(w);
                        }
                    }
                });
                let ready: Vec<String> = stash
                    .iter()
                    .filter(|(room, (cap, works))| {
                        works.len() >= room_units.get(*room).copied().unwrap_or(0) || !frontier.frontier().less_equal(cap.time())
                    })
                    .map(|(room, _)| room.clone())
                    .collect();
                for room in ready {
                    let (cap, works) = stash.remove(&room).expect("listed above");
                    output.session(&cap).give_iterator(process::attach_room(works, keep_rgb, in_cloud).into_iter());
                }
            }
        })
        .container::<Vec<_>>()
}

/// A scan's contribution to its room's selection: room index and its thermal points
/// (None when the scan was skipped).
type RoomPart = (u32, Option<Arc<ScanThermal>>);

/// A room being gathered: capability, thermal points so far, scans arrived.
type RoomStash = (Capability<u64>, Vec<Arc<ScanThermal>>, usize);

/// Operator "Select room": gathers the thermal points of each room's scans on one worker
/// (exchanged by room), and once a room is complete (every scan arrived, processed or
/// skipped) selects its hot and cold points and releases the room's points.
fn select_rooms<'scope>(
    parts: StreamVec<'scope, u64, RoomPart>,
    expected: Vec<usize>,
    params: SelectionParams,
) -> StreamVec<'scope, u64, Arc<ScanSelection>> {
    parts
        .unary_frontier(ExchangePact::new(|p: &RoomPart| p.0 as u64), "Select room", move |_cap, _info| {
            let mut stash: BTreeMap<u32, RoomStash> = BTreeMap::new();
            move |(input, frontier), output| {
                input.for_each_stamp(|cap, data| {
                    if let Some(cap) = cap.retain_least(output.output_index()) {
                        for (room, thermal) in data.flat_map(|d| d.drain(..)) {
                            let e = stash.entry(room).or_insert_with(|| (cap.clone(), Vec::new(), 0));
                            e.1.extend(thermal);
                            e.2 += 1;
                        }
                    }
                });
                let ready: Vec<u32> = stash
                    .iter()
                    .filter(|(room, (cap, _, n))| {
                        *n >= expected.get(**room as usize).copied().unwrap_or(0) || !frontier.frontier().less_equal(cap.time())
                    })
                    .map(|(room, _)| *room)
                    .collect();
                for room in ready {
                    let (cap, mut scans, _) = stash.remove(&room).expect("listed above");
                    scans.sort_by_key(|s| s.scan);
                    let refs: Vec<&ScanThermal> = scans.iter().map(|s| s.as_ref()).collect();
                    output.session(&cap).give_iterator(elements::select_room(&refs, &params).into_iter().map(Arc::new));
                }
            }
        })
        .container::<Vec<_>>()
}

/// (room, scan) of an outcome.
pub fn outcome_key(o: &ScanOutcome) -> (&str, &str) {
    match o {
        ScanOutcome::Done(s) => (&s.room, &s.scan),
        ScanOutcome::Skipped(s) => (&s.room, &s.scan),
    }
}

fn progress_of(o: &ScanOutcome) -> Progress {
    match o {
        ScanOutcome::Done(s) => {
            let pct = |k: u64| 100.0 * k as f64 / s.n_points.max(1) as f64;
            Progress {
                room: s.room.clone(),
                line: format!(
                    "{}/{}: {} points, rgb visible {:.1}%, tir visible {:.1}%",
                    s.room,
                    s.scan,
                    s.n_points,
                    pct(s.n_rgb_visible),
                    pct(s.n_tir_visible)
                ),
            }
        }
        ScanOutcome::Skipped(s) => Progress { room: s.room.clone(), line: format!("{}/{}: skipped: {}", s.room, s.scan, s.error) },
    }
}
