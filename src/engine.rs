//! The timely dataflow: scan records flow through named stages; outcomes are exchanged to
//! worker 0, which collects them for the run-level sinks (scans table, run.json).
//!
//! ```text
//! scans ─► Load scan ─► Register ─► Surface ─► [Gather room] ─► Project RGB ─► Project TIR ─► Planck ─► Select ─► Write points ─┬► Exchange → worker 0
//!                                                                                                                              └► cube records ─► Cluster (differential, crate::elements) ─► Exchange → worker 0
//! ```
use crate::campaign::ScanRef;
use crate::elements::{self, GridKey, ScanSelection, ScanThermal};
use crate::process::{self, RunContext, ScanOutcome};
use differential_dataflow::AsCollection;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::collections::HashMap;
use std::rc::Rc;
use std::sync::Arc;
use thermoflow_operators::selection::SelectionParams;
use timely::dataflow::channels::pact::Exchange as ExchangePact;
use timely::dataflow::channels::pact::Pipeline;
use timely::dataflow::operators::generic::operator::Operator;
use timely::dataflow::operators::vec::{Map, ToStream};
use timely::dataflow::operators::{Capability, Exchange, Inspect};
use timely::dataflow::StreamVec;

/// A progress event: one scan finished (or was skipped).
#[derive(Debug, Clone)]
pub struct Progress {
    /// Room of the scan.
    pub room: String,
    /// The outcome's one-line description.
    pub line: String,
}

/// What the dataflow returns.
#[derive(Debug, Default)]
pub struct RunOutput {
    /// Every scan's outcome in (room, scan) order.
    pub outcomes: Vec<ScanOutcome>,
    /// Every processed scan's hot/cold selection.
    pub selections: Vec<Arc<ScanSelection>>,
    /// Cube → cluster label of the element recognition.
    pub labels: HashMap<GridKey, GridKey>,
}

/// Runs the per-scan dataflow on `workers` timely workers.
pub fn run_scans(
    ctx: Arc<RunContext>,
    scans: Vec<ScanRef>,
    workers: usize,
    progress: crossbeam::channel::Sender<Progress>,
) -> crate::error::Result<RunOutput> {
    let scans = Arc::new(scans);
    let guards = timely::execute(timely::Config::process(workers.max(1)), move |worker| {
        let index = worker.index();
        let peers = worker.peers();
        let collected: Rc<RefCell<Vec<ScanOutcome>>> = Rc::new(RefCell::new(Vec::new()));
        let labels: elements::Labels = Rc::default();
        let label_sink = labels.clone();
        let cluster_params = elements::component_params(&ctx.params.clustering, &ctx.params.merge);
        let selection_params = ctx.params.selection;
        let expected: Vec<usize> = ctx.campaign.rooms.iter().map(|r| r.scans.len()).collect();
        let selected: Rc<RefCell<Vec<Arc<ScanSelection>>>> = Rc::default();
        let selection_sink = selected.clone();
        // With room-level occluders a room's scans stay on one worker; otherwise scans spread.
        let room_level = ctx.params.needs_room();
        let rooms: Vec<&str> = {
            let mut r: Vec<&str> = scans.iter().map(|s| s.room.as_str()).collect();
            r.dedup();
            r
        };
        let owner =
            |i: usize, s: &ScanRef| if room_level { rooms.iter().position(|r| *r == s.room).unwrap_or(0) % peers } else { i % peers };
        let mine: Vec<ScanRef> = scans.iter().enumerate().filter(|(i, s)| owner(*i, s) == index).map(|(_, s)| s.clone()).collect();
        let progress = progress.clone();
        let sink = collected.clone();
        let (c1, c2, c3, c4, c5, c6, c7, c8, c9) =
            (ctx.clone(), ctx.clone(), ctx.clone(), ctx.clone(), ctx.clone(), ctx.clone(), ctx.clone(), ctx.clone(), ctx.clone());
        let c5b = ctx.clone();
        worker.dataflow::<u64, _, _>(move |scope| {
            let surfaced = mine
                .to_stream(scope)
                .map(move |s| process::load(&c1, s))
                .map(move |r| r.map(|w| process::register(&c2, w)))
                .map(move |r| r.map(|w| process::surface(&c3, w)));
            let ready = if room_level { gather_rooms(surfaced) } else { surfaced };
            let outcomes = ready
                .map(move |r| r.map(|w| process::project_rgb(&c4, w)))
                .map(move |r| r.map(|w| process::project_tir(&c5, w)))
                .map(move |r| r.map(|w| process::fuse(&c5b, w)))
                .map(move |r| r.map(|w| process::planck(&c6, w)))
                .map(move |r| r.map(|w| process::thermal_points(&c7, w)))
                .map(move |r| match r {
                    Ok(w) => process::write_points(&c8, w),
                    Err(s) => ScanOutcome::Skipped(s),
                })
                .inspect(move |o: &ScanOutcome| {
                    let _ = progress.send(progress_of(o));
                });
            let parts = outcomes.clone().map(move |o| match o {
                ScanOutcome::Done(s) => (c9.room_index(&s.room), s.thermal),
                ScanOutcome::Skipped(s) => (c9.room_index(&s.room), None),
            });
            let selections = select_rooms(parts, expected, selection_params);
            // The run is one epoch (time 0): every record is an insertion at 0.
            let records =
                selections.clone().flat_map(move |sel| elements::records(&sel, &cluster_params)).map(|r| (r, 0u64, 1isize)).as_collection();
            selections.exchange(|_| 0).inspect(move |s| selection_sink.borrow_mut().push(s.clone()));
            elements::cluster_dataflow(records, cluster_params)
                .inner
                .exchange(|_| 0)
                .inspect(move |u| elements::accumulate(&label_sink, u));
            outcomes.exchange(|_| 0).inspect(move |o: &ScanOutcome| sink.borrow_mut().push(o.clone()));
        });
        while worker.step() {}
        let labels = elements::label_map(&labels.borrow());
        (collected.take(), selected.take(), labels)
    })
    .map_err(|e| crate::error::Error::Internal(format!("timely: {e}")))?;
    let mut all = RunOutput::default();
    for r in guards.join() {
        let (outcomes, selections, labels) = r.map_err(|e| crate::error::Error::Internal(format!("worker failed: {e}")))?;
        all.outcomes.extend(outcomes);
        all.selections.extend(selections);
        all.labels.extend(labels);
    }
    all.outcomes.sort_by(|a, b| key(a).cmp(&key(b)));
    all.selections.sort_by_key(|s| (s.room, s.scan));
    Ok(all)
}

/// Operator "Gather room": holds this worker's scans until its input is complete, then
/// attaches each room's surfaces to the room's scans (see [`process::attach_room`]).
fn gather_rooms<'scope>(stream: StreamVec<'scope, u64, Work>) -> StreamVec<'scope, u64, Work> {
    stream
        .unary_frontier(Pipeline, "Gather room", |_cap, _info| {
            // One entry per capability time (a run uses a single time).
            let mut stash: Vec<(Capability<u64>, Vec<Work>)> = Vec::new();
            move |(input, frontier), output| {
                input.for_each_stamp(|cap, data| {
                    if let Some(cap) = cap.retain_least(output.output_index()) {
                        let items = data.flat_map(|d| d.drain(..));
                        match stash.iter_mut().find(|(c, _)| c.time() == cap.time()) {
                            Some((_, works)) => works.extend(items),
                            None => stash.push((cap, items.collect())),
                        }
                    }
                });
                stash.retain_mut(|(cap, works)| {
                    if frontier.frontier().less_equal(cap.time()) {
                        true
                    } else {
                        output.session(cap).give_iterator(process::attach_room(std::mem::take(works)).into_iter());
                        false
                    }
                });
            }
        })
        .container::<Vec<_>>()
}

type Work = Result<process::ScanWork, process::Skipped>;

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

fn key(o: &ScanOutcome) -> (&str, &str) {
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
