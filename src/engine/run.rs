//! `thermoflow run`: opens a campaign, runs the dataflow, writes the run-level tables
//! (scans, run.json) and returns the closing summary.
use crate::config::campaign::Campaign;
use crate::config::params::StageParams;
use crate::elements;
use crate::engine::dataflow::{self as engine, Progress};
use crate::engine::layout::Layout;
use crate::engine::loader::{Task, Unit};
use crate::error::{Error, Result};
use crate::output::records::{ScanOutcome, ScanSummary, Skipped, StageTimes};
use crate::output::schema;
use crate::stages::process::RunContext;
use arrow_array::builder::{Float64Builder, ListBuilder};
use arrow_array::{ArrayRef, Float64Array, RecordBatch, StringArray, UInt64Array};
use serde::Serialize;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Instant, SystemTime};
use thermoflow_operators::frames::{Lidar, Transform, World};

/// What to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Campaign directory.
    pub campaign: PathBuf,
    /// Output directory.
    pub out: PathBuf,
    /// Worker threads and processes.
    pub layout: Layout,
    /// Pipeline name recorded in run.json.
    pub pipeline: String,
    /// Stage parameters.
    pub params: StageParams,
    /// Show progress on stderr.
    pub progress: bool,
}

/// Counts and timings of a finished run (also the body of run.json).
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// Output format version (docs/tables.md).
    pub format_version: u32,
    /// thermoflow version.
    pub thermoflow_version: String,
    /// Campaign directory.
    pub campaign: String,
    /// Campaign name.
    pub campaign_name: String,
    /// Pipeline.
    pub pipeline: String,
    /// Timely workers per process.
    pub workers: usize,
    /// Processes of the timely cluster.
    pub processes: usize,
    /// UTC start time, RFC 3339.
    pub start_time: String,
    /// UTC end time, RFC 3339.
    pub end_time: String,
    /// Wall-clock seconds.
    pub wall_seconds: f64,
    /// Seconds per stage summed over scans (CPU-side, overlapping across workers).
    pub stage_seconds: StageTimes,
    /// Counts.
    pub counts: Counts,
    /// Scans not processed, each with its error.
    pub skipped: Vec<Skipped>,
    /// Per room registered from its scans by encoder errors: what the registration found
    /// (docs/registration.md).
    pub registration: Vec<crate::stages::head::RegistrationReport>,
    /// Rooms imported from an image-based reconstruction (room.toml's `[sfm]`): where from,
    /// and whether their coordinates are metres ("metric") or COLMAP's arbitrary scale.
    pub image_based: Vec<ImageBasedRoom>,
}

/// An image-based room of the run.
#[derive(Debug, Clone, Serialize)]
pub struct ImageBasedRoom {
    /// Room.
    pub room: String,
    /// What room.toml's `[sfm]` says.
    #[serde(flatten)]
    pub sfm: crate::config::campaign::SfmInfo,
}

/// Run-level counts.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Counts {
    /// Rooms in the campaign.
    pub rooms: u64,
    /// Scans found.
    pub scans: u64,
    /// Scans written.
    pub scans_processed: u64,
    /// Scans skipped.
    pub scans_skipped: u64,
    /// Of the scans processed, those whose partitions were current (not recomputed).
    pub scans_current: u64,
    /// Points written.
    pub points: u64,
    /// RGB-visible points.
    pub rgb_visible: u64,
    /// TIR-visible points.
    pub tir_visible: u64,
    /// Inside the RGB image but occluded.
    pub rgb_occluded: u64,
    /// Inside the TIR image but occluded.
    pub tir_occluded: u64,
    /// Null temperatures by reason.
    pub null_temperature: NullTemperature,
    /// Lowest temperature, °C.
    pub temperature_min_c: Option<f32>,
    /// Highest temperature, °C.
    pub temperature_max_c: Option<f32>,
    /// Element recognition.
    pub elements: ElementCounts,
}

/// Selected points and detected elements.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ElementCounts {
    /// Hot elements.
    pub hot: u64,
    /// Cold elements.
    pub cold: u64,
    /// Points selected as hot.
    pub hot_points: u64,
    /// Points selected as cold.
    pub cold_points: u64,
}

/// Why temperatures are null.
#[derive(Debug, Clone, Default, Serialize)]
pub struct NullTemperature {
    /// Not TIR-visible (outside, behind or occluded).
    pub not_tir_visible: u64,
    /// Visible, but the raw count has no finite positive temperature.
    pub formula_undefined: u64,
    /// Visible, but the four nearest TIR pixels span more than the pipeline's `edge_k`: the
    /// point's pixel may see the surface across a temperature or occlusion edge.
    pub thermal_edge: u64,
    /// Visible, but its temperature matches the nearer surface beside it in the thermal image
    /// rather than its own surface's (the pipeline's `occluder_k`): it likely sees the occluder.
    pub occluder_edge: u64,
}

fn add_times(a: &mut StageTimes, b: &StageTimes) {
    a.load += b.load;
    a.register += b.register;
    a.surface += b.surface;
    a.project_rgb += b.project_rgb;
    a.project_tir += b.project_tir;
    a.fuse += b.fuse;
    a.planck += b.planck;
    a.select += b.select;
    a.write += b.write;
}

/// Formats a system time as RFC 3339 UTC (seconds precision).
pub fn rfc3339(t: SystemTime) -> String {
    let secs = t.duration_since(SystemTime::UNIX_EPOCH).map(|d| d.as_secs() as i64).unwrap_or(0);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

fn scans_batch(done: &[&ScanSummary]) -> Result<RecordBatch> {
    let mut m = ListBuilder::new(Float64Builder::new())
        .with_field(Arc::new(arrow_schema::Field::new_list_field(arrow_schema::DataType::Float64, false)));
    for s in done {
        m.values().append_slice(&s.lidar_to_world);
        m.append(true);
    }
    let cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(done.iter().map(|s| s.room.as_str()))),
        Arc::new(StringArray::from_iter_values(done.iter().map(|s| s.scan.as_str()))),
        Arc::new(Float64Array::from_iter_values(done.iter().map(|s| s.yaw_deg))),
        Arc::new(Float64Array::from_iter_values(done.iter().map(|s| s.pitch_deg))),
        Arc::new(UInt64Array::from_iter_values(done.iter().map(|s| s.n_points))),
        Arc::new(UInt64Array::from_iter_values(done.iter().map(|s| s.n_rgb_visible))),
        Arc::new(UInt64Array::from_iter_values(done.iter().map(|s| s.n_tir_visible))),
        Arc::new(m.finish()),
    ];
    RecordBatch::try_new(schema::scans(), cols).map_err(|e| Error::Internal(format!("scans batch: {e}")))
}

/// The registration table's rows: the scans registered by their encoder errors.
fn registration_batch(done: &[&ScanSummary]) -> Result<RecordBatch> {
    let rows: Vec<(&ScanSummary, &crate::output::records::ScanRegistration)> =
        done.iter().filter_map(|s| Some((*s, s.registration.as_deref()?))).collect();
    let cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(rows.iter().map(|(s, _)| s.room.as_str()))),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|(s, _)| s.scan.as_str()))),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|(_, r)| r.yaw_correction_deg))),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|(_, r)| r.pitch_correction_deg))),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|(_, r)| r.rms_m))),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|(_, r)| r.pairs as u64))),
        Arc::new(arrow_array::UInt32Array::from_iter_values(rows.iter().map(|(_, r)| r.iterations as u32))),
        Arc::new(arrow_array::BooleanArray::from(rows.iter().map(|(_, r)| r.converged).collect::<Vec<_>>())),
        Arc::new(arrow_array::BooleanArray::from(rows.iter().map(|(_, r)| r.held).collect::<Vec<_>>())),
        Arc::new(arrow_array::BooleanArray::from(rows.iter().map(|(_, r)| r.reference).collect::<Vec<_>>())),
    ];
    RecordBatch::try_new(schema::registration(), cols).map_err(|e| Error::Internal(format!("registration batch: {e}")))
}

/// Removes `room=` partitions under `table` of rooms no longer in the campaign.
fn remove_stale_rooms(table: &Path, rooms: &[&str]) -> Result<()> {
    let Ok(dirs) = std::fs::read_dir(table) else { return Ok(()) };
    for d in dirs.flatten() {
        let name = d.file_name().to_string_lossy().into_owned();
        if name.strip_prefix("room=").is_some_and(|r| !rooms.contains(&r)) {
            std::fs::remove_dir_all(d.path()).map_err(|e| Error::output(d.path(), e))?;
        }
    }
    Ok(())
}

/// Removes points partitions of `out` that this run did not write (removed or skipped scans).
fn remove_stale_partitions(out: &Path, done: &[&ScanSummary]) -> Result<()> {
    let points = out.join("points");
    let Ok(rooms) = std::fs::read_dir(&points) else { return Ok(()) };
    for room in rooms.flatten() {
        let rname = room.file_name().to_string_lossy().into_owned();
        let Some(r) = rname.strip_prefix("room=") else { continue };
        let Ok(scans) = std::fs::read_dir(room.path()) else { continue };
        for scan in scans.flatten() {
            let sname = scan.file_name().to_string_lossy().into_owned();
            let Some(s) = sname.strip_prefix("scan=") else { continue };
            if !done.iter().any(|d| d.room == r && d.scan == s) {
                std::fs::remove_dir_all(scan.path()).map_err(|e| Error::output(scan.path(), e))?;
            }
        }
        let _ = std::fs::remove_dir(room.path()); // only succeeds when empty
    }
    Ok(())
}

/// Removes the surface-weight caches of rooms no longer in the campaign.
fn remove_stale_weights(out: &Path, campaign: &Campaign) {
    let Ok(entries) = std::fs::read_dir(out.join(".thermoflow").join("weights")) else { return };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let known = name.strip_suffix(".bin").is_some_and(|r| campaign.rooms.iter().any(|x| x.name == r));
        if !known && !name.starts_with('.') {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Removes mesh cache entries of scans no longer in the campaign.
fn remove_stale_meshes(out: &Path, campaign: &Campaign) {
    let Ok(rooms) = std::fs::read_dir(out.join(".thermoflow").join("mesh")) else { return };
    for room in rooms.flatten() {
        let rname = room.file_name().to_string_lossy().into_owned();
        let Ok(entries) = std::fs::read_dir(room.path()) else { continue };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let known = name.strip_suffix(".tri").is_some_and(|s| campaign.scans().any(|x| x.room == rname && x.scan == s));
            if !known && !name.starts_with('.') {
                let _ = std::fs::remove_file(e.path());
            }
        }
        let _ = std::fs::remove_dir(room.path()); // only when empty
    }
}

/// Prints progress events: a bar per room on a terminal when the campaign's scans are
/// known (`campaign`), numbered lines otherwise.
pub(crate) fn progress_printer(
    rx: crossbeam::channel::Receiver<Progress>,
    campaign: Option<&Campaign>,
    enabled: bool,
) -> std::thread::JoinHandle<()> {
    let totals: Vec<(String, u64)> =
        campaign.map(|c| c.rooms.iter().map(|r| (r.name.clone(), r.scans.len() as u64)).collect()).unwrap_or_default();
    let known = campaign.is_some();
    let all: u64 = totals.iter().map(|t| t.1).sum();
    std::thread::spawn(move || {
        if !enabled {
            for _ in rx {}
            return;
        }
        if known && std::io::stderr().is_terminal() {
            let multi = indicatif::MultiProgress::new();
            let style = indicatif::ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} scans {msg}")
                .expect("static template")
                .progress_chars("=> ");
            let bars: Vec<(String, indicatif::ProgressBar)> = totals
                .iter()
                .map(|(name, n)| {
                    let b = multi.add(indicatif::ProgressBar::new(*n).with_style(style.clone()).with_prefix(name.clone()));
                    (name.clone(), b)
                })
                .collect();
            for p in rx {
                if let Some((_, b)) = bars.iter().find(|(n, _)| *n == p.room) {
                    b.inc(1);
                    b.set_message(p.line.split_once(": ").map(|x| x.1.to_string()).unwrap_or_default());
                }
            }
            for (_, b) in bars {
                b.finish();
            }
        } else {
            for (i, p) in rx.into_iter().enumerate() {
                if known {
                    eprintln!("[{}/{all}] {}", i + 1, p.line);
                } else {
                    eprintln!("[{}] {}", i + 1, p.line);
                }
            }
        }
    })
}

/// Per room, the head's axes and the refined scan poses.
pub(crate) type Registered = (
    std::collections::HashMap<String, thermoflow_operators::rig::RigAxes>,
    std::collections::HashMap<String, std::collections::HashMap<String, Transform<World, Lidar>>>,
    Vec<crate::stages::head::RegistrationReport>,
);

/// Per room, when the pipeline asks for them: the head's axes self-calibrated from its scans
/// (stage "Head"), and each scan's pose refined from the head's by multi-view ICP (stage
/// "ICP"). A room where either finds too few overlaps keeps what it had (the calibration's
/// head, the head's poses).
pub(crate) fn register_rooms(opts: &RunOptions, campaign: &Campaign, units: &[Unit]) -> Registered {
    let (mut heads, mut poses, mut reports) = (std::collections::HashMap::new(), std::collections::HashMap::new(), Vec::new());
    if !opts.params.registers_from_room() {
        return (heads, poses, reports);
    }
    // Only rooms with scans to compute (a room whose scans are all current keeps its own).
    let computes = |room: &str| units.iter().any(|u| u.scan.room == room && matches!(u.task, Task::Compute(_)));
    let design_axes = crate::stages::head::read_head(&campaign.root.join("calibration.toml")).ok();
    for room in campaign.rooms.iter().filter(|r| computes(&r.name) && r.scans.len() >= 2) {
        let r = crate::stages::head::register_room(room, &campaign.calibration.rig, design_axes, &opts.params);
        if opts.layout.is_leader() {
            // A warning, so printed with --quiet too.
            for e in &r.left_out {
                eprintln!("{}: left out of the head and ICP estimates: {e}", room.name);
            }
            for line in r.notes.iter().filter(|_| opts.progress) {
                eprintln!("{line}");
            }
            for line in &r.warnings {
                eprintln!("warning: {line}");
            }
        }
        reports.extend(r.report);
        if let Some(h) = r.head {
            heads.insert(room.name.clone(), h);
        }
        if let Some(p) = r.poses {
            poses.insert(room.name.clone(), p);
        }
    }
    (heads, poses, reports)
}

/// The run's context: the campaign, the options' parameters and output, what the room
/// registration found, the lineage keys.
pub(crate) fn context(
    opts: &RunOptions,
    campaign: &Campaign,
    (heads, poses, registration): Registered,
    keys: crate::incremental::lineage::CampaignKeys,
) -> Arc<RunContext> {
    Arc::new(RunContext {
        campaign: campaign.clone(),
        params: opts.params,
        out: opts.out.clone(),
        heads,
        poses,
        registration,
        keys: Arc::new(keys),
    })
}

/// Before anything runs: a pipeline that computes a camera's columns needs that camera's
/// images. When no scan of the campaign has them, the pipeline does not fit the campaign (a
/// single scan without them is skipped with its error, as any bad scan).
pub fn check_inputs(opts: &RunOptions, campaign: &Campaign) -> Result<()> {
    use crate::input::images::{RGB_EXTENSIONS, TIR_EXTENSIONS};
    let scans: Vec<_> = campaign.scans().collect();
    if scans.is_empty() {
        return Ok(());
    }
    for (on, stem, exts, camera, instead) in [
        (opts.params.rgb.on, "rgb", &RGB_EXTENSIONS[..], "RGB", "pipelines/lidar-thermal.toml computes no RGB columns"),
        (opts.params.tir.on, "tir", &TIR_EXTENSIONS[..], "TIR", "pipelines/rgb-only.toml computes no TIR columns"),
    ] {
        if on && !scans.iter().any(|s| crate::config::campaign::find_file(&s.dir, stem, exts).is_ok()) {
            return Err(Error::input(
                &scans[0].dir,
                format!(
                    "pipeline '{}' computes {camera} columns, but none of the campaign's {} scans has a {stem} image ({stem}.{{{}}}); {instead}",
                    opts.pipeline,
                    scans.len(),
                    exts.join(",")
                ),
            ));
        }
    }
    Ok(())
}

/// What a run on an existing output keeps: the outcomes of its current scans and the
/// lineage of its rooms' current elements tables.
#[derive(Debug, Default)]
pub struct Kept {
    /// Scans whose partitions are current (their stored summaries).
    pub outcomes: Vec<ScanOutcome>,
    /// Rooms whose elements tables are current.
    pub rooms: std::collections::HashMap<String, crate::incremental::lineage::RoomLineage>,
    /// Scans whose partitions are current (kept, or only read back for their room).
    pub current: u64,
}

/// The plan of a run on `opts.out`: what is current, what is recomputed and why.
pub fn plan(opts: &RunOptions, campaign: &Campaign) -> crate::incremental::lineage::Plan {
    crate::incremental::lineage::plan(campaign, &opts.params, &opts.out, None)
}

/// Splits a plan into the dataflow's units and what is kept as it is.
pub fn units_of(plan: crate::incremental::lineage::Plan) -> (Vec<Unit>, Kept, crate::incremental::lineage::CampaignKeys) {
    use crate::incremental::lineage::ScanAction;
    let mut kept = Kept::default();
    for r in &plan.rooms {
        if let Some(l) = &r.current {
            kept.rooms.insert(r.room.clone(), l.clone());
        }
    }
    let mut units = Vec::new();
    for p in plan.scans {
        let elements = !kept.rooms.contains_key(&p.scan.room);
        kept.current += u64::from(matches!(p.action, ScanAction::Keep(_)));
        match p.action {
            ScanAction::Fresh => units.push(Unit { scan: p.scan, task: Task::Compute(None), elements }),
            ScanAction::Partial(what, old) => units.push(Unit { scan: p.scan, task: Task::Compute(Some((what, old))), elements }),
            // A current scan of a room whose elements are recomputed is read back for them.
            ScanAction::Keep(old) if elements => units.push(Unit { scan: p.scan, task: Task::ReadBack(old), elements }),
            ScanAction::Keep(old) => kept.outcomes.push(ScanOutcome::Done(*old)),
        }
    }
    (units, kept, plan.keys)
}

/// Removes temporary files that a killed run left (`.NAME.PID.tmp` of processes that no
/// longer run); readers never see them, as they do not end in `.parquet`.
pub fn remove_stale_temps(out: &Path) {
    let alive = |pid: &str| pid.parse::<u32>().is_ok_and(|p| p == std::process::id() || Path::new(&format!("/proc/{p}")).exists());
    let mut dirs = vec![out.to_path_buf()];
    while let Some(d) = dirs.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else { continue };
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let path = e.path();
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                dirs.push(path);
            } else if let Some(stem) = name.strip_prefix('.').and_then(|n| n.strip_suffix(".tmp")) {
                if stem.rsplit_once('.').is_some_and(|(_, pid)| !alive(pid)) {
                    let _ = std::fs::remove_file(&path);
                }
            }
        }
    }
}

/// Runs a campaign end to end. On an output that already holds a run, only what the lineage
/// shows out of date is recomputed.
pub fn run(opts: &RunOptions) -> Result<RunReport> {
    let start = SystemTime::now();
    let t0 = Instant::now();
    let campaign = Campaign::open(&opts.campaign)?;
    check_inputs(opts, &campaign)?;
    std::fs::create_dir_all(&opts.out).map_err(|e| Error::output(&opts.out, e))?;
    if opts.layout.is_leader() {
        remove_stale_temps(&opts.out);
    }
    let plan = plan(opts, &campaign);
    let (units, kept, keys) = units_of(plan);
    let n_scans = campaign.scans().count() as u64;
    if opts.progress && opts.layout.is_leader() && kept.current > 0 {
        if kept.current == n_scans {
            eprintln!("all {n_scans} scans are current in {}", opts.out.display());
        } else {
            eprintln!("{} of {n_scans} scans are current in {} (--explain says why the others are not)", kept.current, opts.out.display());
        }
    }
    let (tx, rx) = crossbeam::channel::bounded(1024);
    let printer = progress_printer(rx, Some(&campaign), opts.progress);
    let ctx = context(opts, &campaign, register_rooms(opts, &campaign, &units), keys);
    let output = engine::run_scans(ctx.clone(), units, &opts.layout, true, tx);
    let _ = printer.join();
    finish(opts, &ctx, output?, kept, start, t0)
}

/// The run-level stages after the dataflow (on process 0; the others only report): the
/// scans table, the elements tables, stale partitions removed, run.json.
pub(crate) fn finish(
    opts: &RunOptions,
    ctx: &RunContext,
    output: engine::RunOutput,
    kept: Kept,
    start: SystemTime,
    t0: Instant,
) -> Result<RunReport> {
    let campaign = &ctx.campaign;
    let n_scans = campaign.scans().count() as u64;
    let engine::RunOutput { mut outcomes, elements: mut found } = output;
    let current = kept.current;
    outcomes.extend(kept.outcomes);
    outcomes.sort_by(|a, b| engine::outcome_key(a).cmp(&engine::outcome_key(b)));
    // Rooms whose elements are current: what their tables hold, from their lineage.
    for (ri, room) in campaign.rooms.iter().enumerate() {
        if let Some(l) = kept.rooms.get(&room.name) {
            found.push(engine::RoomElements {
                room: ri as u32,
                hot: l.hot,
                cold: l.cold,
                hot_points: l.hot_points,
                cold_points: l.cold_points,
                seconds: 0.0,
                error: None,
            });
        }
    }
    let mut report = RunReport {
        format_version: crate::config::campaign::FORMAT_VERSION,
        thermoflow_version: env!("CARGO_PKG_VERSION").to_string(),
        campaign: opts.campaign.display().to_string(),
        campaign_name: campaign.name.clone(),
        pipeline: opts.pipeline.clone(),
        workers: opts.layout.workers,
        processes: opts.layout.processes(),
        start_time: rfc3339(start),
        end_time: String::new(),
        wall_seconds: 0.0,
        stage_seconds: StageTimes::default(),
        counts: Counts { rooms: campaign.rooms.len() as u64, scans: n_scans, ..Default::default() },
        skipped: Vec::new(),
        registration: ctx.registration.clone(),
        image_based: campaign.rooms.iter().filter_map(|r| r.sfm.clone().map(|sfm| ImageBasedRoom { room: r.name.clone(), sfm })).collect(),
    };
    if !opts.layout.is_leader() {
        report.end_time = rfc3339(SystemTime::now());
        report.wall_seconds = t0.elapsed().as_secs_f64();
        return Ok(report);
    }
    let done: Vec<&ScanSummary> = outcomes.iter().filter_map(|o| if let ScanOutcome::Done(s) = o { Some(s) } else { None }).collect();
    let skipped: Vec<Skipped> =
        outcomes.iter().filter_map(|o| if let ScanOutcome::Skipped(s) = o { Some(s.clone()) } else { None }).collect();
    // A write that failed (a full disk, a read-only or lost directory, a file-size limit) ends
    // the run here, before the run-level tables are written or any earlier partition removed:
    // every earlier file stays as it was, and what this run put in place is current by its
    // lineage, so the next run finishes the work.
    let failed: Vec<&(std::path::PathBuf, String)> = skipped.iter().filter_map(|s| s.failed_write.as_ref()).collect();
    if let Some((path, cause)) = failed.first() {
        let cause = format!(
            "{cause} ({} of {n_scans} scans not written; the earlier files are as they were, rerun the same command to finish)",
            failed.len()
        );
        return Err(Error::Output { path: path.clone(), cause });
    }
    if let Some(e) = found.iter().find_map(|r| r.error.as_ref()) {
        return Err(Error::Output { path: opts.out.join("elements"), cause: e.clone() });
    }
    crate::output::sink::write_parquet(&opts.out.join("scans").join("part-0.parquet"), &schema::scans(), &[scans_batch(&done)?])?;
    // The registration table with the pipelines that register by encoder errors; none of an
    // earlier run stays with the others.
    let registration = opts.out.join("registration").join("part-0.parquet");
    if opts.params.register_encoders {
        crate::output::sink::write_parquet(&registration, &schema::registration(), &[registration_batch(&done)?])?;
    } else if registration.exists() {
        std::fs::remove_file(&registration).map_err(|e| Error::output(&registration, e))?;
        let _ = std::fs::remove_dir(opts.out.join("registration"));
    }
    remove_stale_partitions(&opts.out, &done)?;
    remove_stale_meshes(&opts.out, campaign);
    remove_stale_weights(&opts.out, campaign);
    // The dataflow wrote each room's elements as the room completed; a room without any
    // selected point (or whose scans were all skipped) gets empty tables here.
    let t_elements = Instant::now();
    let mut elements_found = ElementCounts::default();
    let mut element_seconds = 0.0;
    for r in &found {
        elements_found.hot += r.hot;
        elements_found.cold += r.cold;
        elements_found.hot_points += r.hot_points;
        elements_found.cold_points += r.cold_points;
        element_seconds += r.seconds;
    }
    if opts.params.elements {
        for (ri, room) in campaign.rooms.iter().enumerate() {
            if !found.iter().any(|r| r.room as usize == ri) {
                let none = engine::RoomElements { room: ri as u32, ..Default::default() };
                elements::write_room(&opts.out, &room.name, &[], none.lineage(ctx.keys.rooms.get(&room.name)).as_ref())?;
            }
        }
    }
    // Without an elements operator no elements tables are written (and none of an earlier run stay).
    let rooms: Vec<&str> = if opts.params.elements { campaign.rooms.iter().map(|r| r.name.as_str()).collect() } else { Vec::new() };
    remove_stale_rooms(&opts.out.join("elements"), &rooms)?;
    remove_stale_rooms(&opts.out.join("element_points"), &rooms)?;
    if !opts.params.elements {
        for table in ["elements", "element_points"] {
            let _ = std::fs::remove_dir(opts.out.join(table)); // only when empty
        }
    }
    let counts = &mut report.counts;
    let mut stage = StageTimes::default();
    for s in &done {
        counts.scans_processed += 1;
        counts.points += s.n_points;
        counts.rgb_visible += s.n_rgb_visible;
        counts.tir_visible += s.n_tir_visible;
        counts.rgb_occluded += s.n_rgb_occluded;
        counts.tir_occluded += s.n_tir_occluded;
        counts.null_temperature.not_tir_visible += s.n_points - s.n_tir_visible;
        counts.null_temperature.formula_undefined += s.n_temperature_undefined;
        counts.null_temperature.thermal_edge += s.n_temperature_edge;
        counts.null_temperature.occluder_edge += s.n_temperature_occluder;
        counts.temperature_min_c = [counts.temperature_min_c, s.t_min_c].into_iter().flatten().reduce(f32::min);
        counts.temperature_max_c = [counts.temperature_max_c, s.t_max_c].into_iter().flatten().reduce(f32::max);
        add_times(&mut stage, &s.times);
    }
    counts.scans_skipped = skipped.len() as u64;
    counts.scans_current = current;
    counts.elements = elements_found;
    stage.elements = element_seconds + t_elements.elapsed().as_secs_f64();
    report.stage_seconds = stage;
    report.skipped = skipped;
    report.end_time = rfc3339(SystemTime::now());
    report.wall_seconds = t0.elapsed().as_secs_f64();
    let json = serde_json::to_vec_pretty(&report).map_err(|e| Error::Internal(e.to_string()))?;
    let path = opts.out.join("run.json");
    crate::output::sink::write_atomic(&path, |f| std::io::Write::write_all(f, &json).map_err(|e| Error::output(&path, e)))?;
    Ok(report)
}

impl RunReport {
    /// The closing summary printed after a run.
    pub fn summary(&self, out: &Path) -> String {
        let c = &self.counts;
        let pct = |k: u64| 100.0 * k as f64 / c.points.max(1) as f64;
        let temp = match (c.temperature_min_c, c.temperature_max_c) {
            (Some(a), Some(b)) => format!("{a:.1} … {b:.1} °C"),
            _ => "none".into(),
        };
        let mut s = format!(
            "thermoflow {}: campaign '{}' ({} rooms, {} scans) → {}\n",
            self.thermoflow_version,
            self.campaign_name,
            c.rooms,
            c.scans,
            out.display()
        );
        s += &format!("  points       {} (rgb visible {:.1}%, tir visible {:.1}%)\n", c.points, pct(c.rgb_visible), pct(c.tir_visible));
        s += &format!(
            "  temperature  {temp} (null: {} not tir-visible, {} undefined, {} on thermal edges, {} beside occluders)\n",
            c.null_temperature.not_tir_visible,
            c.null_temperature.formula_undefined,
            c.null_temperature.thermal_edge,
            c.null_temperature.occluder_edge
        );
        s += &format!(
            "  elements     {} hot, {} cold (selected points: {} hot, {} cold)\n",
            c.elements.hot, c.elements.cold, c.elements.hot_points, c.elements.cold_points
        );
        let current = if c.scans_current > 0 {
            format!(" ({} current, {} recomputed)", c.scans_current, c.scans_processed.saturating_sub(c.scans_current))
        } else {
            String::new()
        };
        s += &format!("  scans        {} processed{current}, {} skipped\n", c.scans_processed, c.scans_skipped);
        for k in &self.skipped {
            s += &format!("    skipped {}/{}: {}\n", k.room, k.scan, k.error);
        }
        for r in &self.image_based {
            s += &match r.sfm.scale.as_str() {
                "metric" => format!(
                    "  room {}     image-based ({} views), in metres from control points (RMS {:.4} m)\n",
                    r.room,
                    r.sfm.views,
                    r.sfm.control_rms_m.unwrap_or(f64::NAN)
                ),
                _ => format!(
                    "  warning: room {} is an image-based reconstruction without control points: its coordinates are in COLMAP's arbitrary scale, not metres, and the depth tolerances (metres) do not mean what they say\n",
                    r.room
                ),
            };
        }
        // An image-based room's scans are its views: their rate too, where the run has any.
        let views: u64 = self.image_based.iter().map(|r| r.sfm.views).sum();
        let views = if views > 0 { format!(", {:.0} views/s", views as f64 / self.wall_seconds.max(1e-9)) } else { String::new() };
        s += &format!(
            "  time         {:.2} s, {:.0} points/s{views}, {} worker{}{}",
            self.wall_seconds,
            c.points as f64 / self.wall_seconds.max(1e-9),
            self.workers,
            if self.workers == 1 { "" } else { "s" },
            if self.processes > 1 { format!(" × {} processes", self.processes) } else { String::new() }
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_known_dates() {
        assert_eq!(rfc3339(SystemTime::UNIX_EPOCH), "1970-01-01T00:00:00Z");
        let t = SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(1_797_208_496);
        assert_eq!(rfc3339(t), "2026-12-14T00:34:56Z");
    }
}
