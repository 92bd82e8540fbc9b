//! The timely dataflow: scan records flow through named stages; outcomes are exchanged to
//! worker 0, which collects them for the run-level sinks (scans table, run.json).
//!
//! ```text
//! scans ─► Load scan ─► Register ─► Surface ─► Project RGB ─► Project TIR ─► Planck ─► Write points ─► Exchange → worker 0
//! ```
use crate::campaign::ScanRef;
use crate::process::{self, RunContext, ScanOutcome};
use std::cell::RefCell;
use std::rc::Rc;
use std::sync::Arc;
use timely::dataflow::operators::vec::{Map, ToStream};
use timely::dataflow::operators::{Exchange, Inspect};

/// A progress event: one scan finished (or was skipped).
#[derive(Debug, Clone)]
pub struct Progress {
    /// Room of the scan.
    pub room: String,
    /// The outcome's one-line description.
    pub line: String,
}

/// Runs the per-scan dataflow on `workers` timely workers; returns every outcome in
/// (room, scan) order.
pub fn run_scans(
    ctx: Arc<RunContext>,
    scans: Vec<ScanRef>,
    workers: usize,
    progress: crossbeam::channel::Sender<Progress>,
) -> crate::error::Result<Vec<ScanOutcome>> {
    let scans = Arc::new(scans);
    let guards = timely::execute(timely::Config::process(workers.max(1)), move |worker| {
        let index = worker.index();
        let peers = worker.peers();
        let collected: Rc<RefCell<Vec<ScanOutcome>>> = Rc::new(RefCell::new(Vec::new()));
        let mine: Vec<ScanRef> = scans.iter().enumerate().filter(|(i, _)| i % peers == index).map(|(_, s)| s.clone()).collect();
        let progress = progress.clone();
        let sink = collected.clone();
        let (c1, c2, c3, c4, c5, c6, c7) = (ctx.clone(), ctx.clone(), ctx.clone(), ctx.clone(), ctx.clone(), ctx.clone(), ctx.clone());
        worker.dataflow::<u64, _, _>(move |scope| {
            mine.to_stream(scope)
                .map(move |s| process::load(&c1, s))
                .map(move |r| r.map(|w| process::register(&c2, w)))
                .map(move |r| r.map(|w| process::surface(&c3, w)))
                .map(move |r| r.map(|w| process::project_rgb(&c4, w)))
                .map(move |r| r.map(|w| process::project_tir(&c5, w)))
                .map(move |r| r.map(|w| process::planck(&c6, w)))
                .map(move |r| match r {
                    Ok(w) => process::write_points(&c7, w),
                    Err(s) => ScanOutcome::Skipped(s),
                })
                .inspect(move |o: &ScanOutcome| {
                    let _ = progress.send(progress_of(o));
                })
                .exchange(|_| 0)
                .inspect(move |o: &ScanOutcome| sink.borrow_mut().push(o.clone()));
        });
        while worker.step() {}
        collected.take()
    })
    .map_err(|e| crate::error::Error::Internal(format!("timely: {e}")))?;
    let mut all = Vec::new();
    for r in guards.join() {
        all.extend(r.map_err(|e| crate::error::Error::Internal(format!("worker failed: {e}")))?);
    }
    all.sort_by(|a, b| key(a).cmp(&key(b)));
    Ok(all)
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
