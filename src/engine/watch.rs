//! `thermoflow run --watch`: processes scans while the rig is still capturing.
//!
//! The campaign directory is polled. A scan is complete when its `pose.toml` exists and none
//! of its files changed in size or modification time over one poll interval; until then it
//! is never opened. Complete scans go through the per-scan stages at once (points partitions
//! appear as the rig captures). When the watch ends (no new scan for `--idle-exit` seconds,
//! or Ctrl-C) the room-level stages run over every complete scan: scans written live are
//! read back from their partitions, so the final tables are those of a batch run over the
//! same scans. A pipeline whose stages need a room's other scans (room-scope occlusion,
//! fusion, head self-calibration) runs entirely at the end.
use crate::config::campaign::{Campaign, ScanRef};
use crate::engine::dataflow as engine;
use crate::engine::loader::{Task, Unit};
use crate::engine::run::{RunOptions, RunReport};
use crate::error::Result;
use crate::incremental::lineage::ScanSet;
use crate::stages::process::RunContext;
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

/// How long to watch and how often to look.
#[derive(Debug, Clone)]
pub struct WatchOptions {
    /// Time between two looks at the campaign directory.
    pub poll: Duration,
    /// End the watch when no new scan completed for this long (after the first); None:
    /// until `stop`.
    pub idle_exit: Option<Duration>,
    /// Set (by Ctrl-C) to end the watch.
    pub stop: Arc<AtomicBool>,
}

/// Name, size and modification time of every file of a scan directory; None while its
/// pose.toml is missing.
type Fingerprint = Vec<(String, u64, Option<SystemTime>)>;

fn fingerprint(dir: &Path) -> Option<Fingerprint> {
    if !dir.join("pose.toml").is_file() {
        return None;
    }
    let mut files: Fingerprint = std::fs::read_dir(dir)
        .ok()?
        .flatten()
        .filter_map(|e| {
            let m = e.metadata().ok()?;
            m.is_file().then(|| (e.file_name().to_string_lossy().into_owned(), m.len(), m.modified().ok()))
        })
        .collect();
    files.sort();
    Some(files)
}

type Key = (String, String);

fn key(s: &ScanRef) -> Key {
    (s.room.clone(), s.scan.clone())
}

/// Scans of `campaign` whose fingerprint did not change since the previous look (`seen` is
/// updated with the current ones).
fn stable_scans(campaign: &Campaign, seen: &mut HashMap<PathBuf, Fingerprint>) -> Vec<Key> {
    let mut out = Vec::new();
    for s in campaign.scans() {
        let Some(fp) = fingerprint(&s.dir) else { continue };
        if seen.get(&s.dir) == Some(&fp) {
            out.push(key(s));
        } else {
            seen.insert(s.dir.clone(), fp);
        }
    }
    out
}

/// Size and modification time of the campaign's settings: campaign.toml, calibration.toml
/// and every room.toml.
fn settings_fingerprint(campaign: &Campaign) -> Fingerprint {
    let mut files = vec![campaign.root.join("campaign.toml"), campaign.root.join("calibration.toml")];
    files.extend(campaign.rooms.iter().map(|r| campaign.root.join("rooms").join(&r.name).join("room.toml")));
    files
        .into_iter()
        .map(|p| {
            let m = std::fs::metadata(&p).ok();
            (p.display().to_string(), m.as_ref().map_or(0, |m| m.len()), m.and_then(|m| m.modified().ok()))
        })
        .collect()
}

/// Watches `opts.campaign` and processes it as it is captured; returns the final report.
///
/// An edit of calibration.toml, campaign.toml or a room.toml while watching re-plans the
/// scans already taken against their partitions' lineage: only the column groups that depend
/// on what changed are recomputed, live; the rest stays.
pub fn watch(opts: &RunOptions, w: &WatchOptions) -> Result<RunReport> {
    let start = SystemTime::now();
    let t0 = Instant::now();
    std::fs::create_dir_all(&opts.out).map_err(|e| crate::error::Error::output(&opts.out, e))?;
    crate::engine::run::remove_stale_temps(&opts.out);
    let live = !opts.params.ties_room();
    let say = |line: String| {
        if opts.progress {
            eprintln!("{line}");
        }
    };
    say(format!(
        "watching {} (a scan is taken when its pose.toml exists and its files stay unchanged for {:.1} s){}",
        opts.campaign.display(),
        w.poll.as_secs_f64(),
        if live { "" } else { "; this pipeline needs whole rooms: scans are processed when the watch ends" }
    ));
    let (tx, rx) = crossbeam::channel::bounded(1024);
    let printer = crate::engine::run::progress_printer(rx, None, opts.progress);
    let mut seen: HashMap<PathBuf, Fingerprint> = HashMap::new();
    let mut taken: HashSet<Key> = HashSet::new();
    let mut settings: Option<Fingerprint> = None;
    let mut last_error: Option<String> = None;
    let mut last_new: Option<Instant> = None;
    loop {
        if w.stop.load(Ordering::Relaxed) {
            say("watch stopped: finishing".into());
            break;
        }
        if let (Some(idle), Some(t)) = (w.idle_exit, last_new) {
            if t.elapsed() >= idle {
                say(format!("no new scan for {:.0} s: finishing", idle.as_secs_f64()));
                break;
            }
        }
        match Campaign::open(&opts.campaign) {
            Err(e) => {
                // A campaign being set up (campaign.toml not yet written) or a settings file
                // being edited: look again.
                let e = e.to_string();
                if last_error.as_ref() != Some(&e) {
                    say(format!("waiting: {e}"));
                    last_error = Some(e);
                }
            }
            Ok(campaign) => {
                last_error = None;
                let now = settings_fingerprint(&campaign);
                let edited = settings.as_ref().is_some_and(|s| *s != now);
                settings = Some(now);
                let fresh: Vec<Key> = stable_scans(&campaign, &mut seen).into_iter().filter(|k| !taken.contains(k)).collect();
                let mut batch: ScanSet = fresh.iter().cloned().collect();
                if edited {
                    // An edit counts as activity for --idle-exit.
                    last_new = Some(Instant::now());
                    if live {
                        say(format!("campaign settings changed: checking the {} scans taken so far", taken.len()));
                        batch.extend(taken.iter().cloned());
                    }
                }
                if !fresh.is_empty() {
                    last_new = Some(Instant::now());
                    taken.extend(fresh.iter().cloned());
                }
                if !batch.is_empty() && live {
                    let plan = crate::incremental::lineage::plan(&campaign, &opts.params, &opts.out, Some(&batch));
                    if edited {
                        for line in plan.explain().lines() {
                            say(format!("  {line}"));
                        }
                    }
                    let (units, _, keys) = crate::engine::run::units_of(plan);
                    // Scans already current need nothing live (the end reads them back).
                    let units: Vec<Unit> = units.into_iter().filter(|u| matches!(u.task, Task::Compute(_))).collect();
                    if !units.is_empty() {
                        let ctx = Arc::new(RunContext {
                            campaign: campaign.clone(),
                            params: opts.params,
                            out: opts.out.clone(),
                            heads: HashMap::new(),
                            poses: HashMap::new(),
                            registration: Vec::new(),
                            keys: Arc::new(keys),
                        });
                        // A skipped scan is tried again (and reported) at the end.
                        engine::run_scans(ctx, units, &opts.layout, false, tx.clone())?;
                    }
                } else if !live {
                    for (room, scan) in &fresh {
                        say(format!("{room}/{scan}: complete"));
                    }
                }
            }
        }
        std::thread::sleep(w.poll);
    }
    // The end: every complete scan (a scan still being written is left out and named); scans
    // whose partitions are current (written live) are read back for the room-level stages.
    let mut campaign = Campaign::open(&opts.campaign)?;
    let before: HashMap<PathBuf, Option<Fingerprint>> = campaign.scans().map(|s| (s.dir.clone(), fingerprint(&s.dir))).collect();
    std::thread::sleep(w.poll);
    for room in &mut campaign.rooms {
        let mut kept = Vec::new();
        for s in std::mem::take(&mut room.scans) {
            match (before.get(&s.dir).cloned().flatten(), fingerprint(&s.dir)) {
                (Some(a), Some(b)) if a == b => kept.push(s),
                _ => say(format!("{}/{}: still being written, left out", s.room, s.scan)),
            }
        }
        room.scans = kept;
    }
    crate::engine::run::check_inputs(opts, &campaign)?;
    let plan = crate::incremental::lineage::plan(&campaign, &opts.params, &opts.out, None);
    let (units, kept, keys) = crate::engine::run::units_of(plan);
    let ctx = crate::engine::run::context(opts, &campaign, crate::engine::run::register_rooms(opts, &campaign, &units), keys);
    let output = engine::run_scans(ctx.clone(), units, &opts.layout, true, tx);
    let _ = printer.join();
    crate::engine::run::finish(opts, &ctx, output?, kept, start, t0)
}
