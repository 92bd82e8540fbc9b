//! The loader: one thread per process that reads and decodes scans ahead of the workers
//! (bounded channels), and the units of work it hands them.
use crate::config::campaign::ScanRef;
use crate::error::{Error, Result};
use crate::incremental::lineage::Recompute;
use crate::output::records::ScanSummary;
use crate::stages::process::{self, RunContext};
use crossbeam::channel::Sender;
use std::sync::Arc;

/// A scan the run covers and what to do with it.
#[derive(Debug, Clone)]
pub struct Unit {
    /// Which scan.
    pub scan: ScanRef,
    /// Compute it, or read it back.
    pub task: Task,
    /// Its room's elements are recomputed in this run (false: they are current and the
    /// scan's points do not enter the clustering).
    pub elements: bool,
}

/// What the dataflow does with a scan.
#[derive(Debug, Clone)]
pub enum Task {
    /// Process it from its files: all column groups, or (a rerun) those listed, the others
    /// read from its partition (with its stored summary).
    Compute(Option<(Recompute, Box<ScanSummary>)>),
    /// Its partition is current (stored summary): only read back its points with a
    /// temperature for the room-level stages.
    ReadBack(Box<ScanSummary>),
}

impl Unit {
    /// A scan processed from its files, clustered with its room.
    pub fn fresh(scan: ScanRef) -> Self {
        Self { scan, task: Task::Compute(None), elements: true }
    }
}

/// What a worker finds in its local stash under a token.
pub(crate) enum Slot {
    /// Loaded from its files (or why it cannot be).
    Fresh(Box<Work>),
    /// Its stored summary, to be read back from its partition.
    Reused(Box<(ScanRef, ScanSummary)>),
}

pub(crate) type Work = std::result::Result<process::ScanWork, crate::output::records::Skipped>;

/// A token (the unit's place in the run) and its decoded scan, loader → worker.
pub(crate) type Handoff = (u64, Loaded);

/// A decoded scan handed from the loader to a worker.
pub(crate) struct Loaded {
    /// The scan.
    pub(crate) slot: Slot,
    /// Its room.
    pub(crate) room: String,
    /// The room's index: the timely time of its records (rooms are epochs, so a room's
    /// element recognition completes, and its state is freed, while later rooms run).
    pub(crate) epoch: u64,
}

/// Starts the loader thread: it decodes this process's units in order, each ahead of the
/// workers by at most the channels' bound, and hands unit `k` to `senders[routes[k]]`.
pub(crate) fn spawn(
    ctx: Arc<RunContext>,
    mine: Vec<(usize, Unit)>,
    routes: Vec<usize>,
    senders: Vec<Sender<Handoff>>,
) -> Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("thermoflow-loader".into())
        .spawn(move || {
            for ((seq, unit), route) in mine.into_iter().zip(routes) {
                let room = unit.scan.room.clone();
                let epoch = u64::from(ctx.room_index(&room));
                let slot = match unit.task {
                    Task::ReadBack(summary) => Slot::Reused(Box::new((unit.scan, *summary))),
                    Task::Compute(None) => Slot::Fresh(Box::new(process::load(&ctx, unit.scan, None))),
                    // A partition that cannot be read back is recomputed from the scan's files.
                    Task::Compute(redo) => match process::load(&ctx, unit.scan.clone(), redo) {
                        Err(_) => Slot::Fresh(Box::new(process::load(&ctx, unit.scan, None))),
                        partial => Slot::Fresh(Box::new(partial)),
                    },
                };
                if senders[route].send((seq as u64, Loaded { slot, room, epoch })).is_err() {
                    return; // the workers stopped (a failure is reported by timely)
                }
            }
        })
        .map_err(|e| Error::Internal(format!("loader thread: {e}")))
}
