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
use crate::campaign::{Campaign, ScanRef};
use crate::engine::{self, Unit};
use crate::error::Result;
use crate::process::{RunContext, ScanOutcome, ScanSummary};
use crate::run::{RunOptions, RunReport};
use std::collections::{BTreeMap, HashMap, HashSet};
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
fn stable_scans(campaign: &Campaign, seen: &mut HashMap<PathBuf, Fingerprint>) -> Vec<(ScanRef, Fingerprint)> {
    let mut out = Vec::new();
    for s in campaign.scans() {
        let Some(fp) = fingerprint(&s.dir) else { continue };
        if seen.get(&s.dir) == Some(&fp) {
            out.push((s.clone(), fp));
        } else {
            seen.insert(s.dir.clone(), fp);
        }
    }
    out
}

/// Watches `opts.campaign` and processes it as it is captured; returns the final report.
pub fn watch(opts: &RunOptions, w: &WatchOptions) -> Result<RunReport> {
    let start = SystemTime::now();
    let t0 = Instant::now();
    std::fs::create_dir_all(&opts.out).map_err(|e| crate::error::Error::output(&opts.out, e))?;
    let live = !opts.params.needs_room() && !opts.params.register_head;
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
    let printer = crate::run::progress_printer(rx, None, opts.progress);
    let mut seen: HashMap<PathBuf, Fingerprint> = HashMap::new();
    // Scans written live, with the fingerprint they had then.
    let mut written: BTreeMap<Key, (ScanSummary, Fingerprint)> = BTreeMap::new();
    let mut taken: HashSet<Key> = HashSet::new();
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
                // A campaign being set up (campaign.toml not yet written): look again.
                let e = e.to_string();
                if last_error.as_ref() != Some(&e) {
                    say(format!("waiting: {e}"));
                    last_error = Some(e);
                }
            }
            Ok(campaign) => {
                last_error = None;
                let fresh: Vec<(ScanRef, Fingerprint)> =
                    stable_scans(&campaign, &mut seen).into_iter().filter(|(s, _)| !taken.contains(&key(s))).collect();
                if !fresh.is_empty() {
                    last_new = Some(Instant::now());
                    for (s, _) in &fresh {
                        taken.insert(key(s));
                    }
                    if live {
                        let fps: HashMap<Key, Fingerprint> = fresh.iter().map(|(s, f)| (key(s), f.clone())).collect();
                        let ctx = Arc::new(RunContext {
                            campaign: campaign.clone(),
                            params: opts.params,
                            out: opts.out.clone(),
                            heads: HashMap::new(),
                        });
                        let units = fresh.into_iter().map(|(scan, _)| Unit { scan, reuse: None }).collect();
                        let output = engine::run_scans(ctx, units, &opts.layout, false, tx.clone())?;
                        for o in output.outcomes {
                            // A skipped scan is tried again (and reported) at the end.
                            if let ScanOutcome::Done(s) = o {
                                let k = (s.room.clone(), s.scan.clone());
                                let fp = fps.get(&k).cloned().unwrap_or_default();
                                written.insert(k, (s, fp));
                            }
                        }
                    } else {
                        for (s, _) in &fresh {
                            say(format!("{}/{}: complete", s.room, s.scan));
                        }
                    }
                }
            }
        }
        std::thread::sleep(w.poll);
    }
    // The end: every complete scan (a scan still being written is left out and named).
    let mut campaign = Campaign::open(&opts.campaign)?;
    let before: HashMap<PathBuf, Option<Fingerprint>> = campaign.scans().map(|s| (s.dir.clone(), fingerprint(&s.dir))).collect();
    std::thread::sleep(w.poll);
    let mut units = Vec::new();
    for room in &mut campaign.rooms {
        let mut kept = Vec::new();
        for s in std::mem::take(&mut room.scans) {
            match (before.get(&s.dir).cloned().flatten(), fingerprint(&s.dir)) {
                (Some(a), Some(b)) if a == b => {
                    let reuse = written.get(&key(&s)).filter(|(_, fp)| *fp == a).map(|(summary, _)| summary.clone());
                    units.push(Unit { scan: s.clone(), reuse });
                    kept.push(s);
                }
                _ => say(format!("{}/{}: still being written, left out", s.room, s.scan)),
            }
        }
        room.scans = kept;
    }
    crate::run::check_inputs(opts, &campaign)?;
    let heads = crate::run::calibrate_heads(opts, &campaign);
    let ctx = Arc::new(RunContext { campaign: campaign.clone(), params: opts.params, out: opts.out.clone(), heads });
    let output = engine::run_scans(ctx, units, &opts.layout, true, tx);
    let _ = printer.join();
    crate::run::finish(opts, &campaign, output?, start, t0)
}
