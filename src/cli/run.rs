//! `thermoflow run`.
use super::parse::cores;
use super::{exit, Usage};
use std::path::PathBuf;
use std::process::ExitCode;
use thermoflow::engine::run::{run, RunOptions, RunReport};
use thermoflow::output::lock::{OutputLock, Wait};

#[derive(clap::Args)]
pub struct Args {
    /// Campaign directory (docs/campaign-format.md).
    campaign: Option<PathBuf>,
    /// Output directory.
    #[arg(long, default_value = "thermoflow-out")]
    out: PathBuf,
    /// Pipeline spec (default: the built-in trimodal-360, pipelines/trimodal-360.toml).
    #[arg(long)]
    pipeline: Option<PathBuf>,
    /// Timely worker threads (per process), each one core's worth of compute (default: the
    /// cores this process may use). Tables are identical for any number.
    #[arg(long, default_value_t = cores())]
    workers: usize,
    /// Processes of a timely cluster (each started with its own --process).
    #[arg(long, default_value_t = 1)]
    processes: usize,
    /// This process's index in the cluster, 0..processes; process 0 writes the run-level
    /// tables and run.json, every process writes the points partitions of its scans.
    #[arg(long, default_value_t = 0)]
    process: usize,
    /// The cluster's addresses: one host:port per line, process 0 first.
    #[arg(long)]
    hostfile: Option<PathBuf>,
    /// Seconds the processes of a cluster wait for each other to join; a process that has
    /// not joined by then ends the run on every process (exit code 6), as a lost one does.
    #[arg(long, default_value_t = thermoflow::engine::layout::JOIN_TIMEOUT.as_secs_f64())]
    join_timeout: f64,
    /// Process scans as they appear while the rig is still capturing (a scan is taken
    /// when its pose.toml exists and its files stay unchanged for one poll interval);
    /// Ctrl-C or --idle-exit ends the watch and writes the final tables.
    #[arg(long)]
    watch: bool,
    /// With --watch: seconds between looks at the campaign.
    #[arg(long, default_value_t = 0.5)]
    poll: f64,
    /// With --watch: finish when no new scan completed for this many seconds.
    #[arg(long)]
    idle_exit: Option<f64>,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
    /// Print run.json to stdout instead of the summary.
    #[arg(long)]
    json: bool,
    /// List what a run on OUT would recompute and why (from the lineage stored with
    /// every partition), without running; with --json as JSON.
    #[arg(long)]
    explain: bool,
    /// When another run holds OUT, wait for it to end instead of refusing (exit code 5).
    #[arg(long)]
    wait: bool,
}

pub fn exec(args: Args) -> anyhow::Result<ExitCode> {
    let Args {
        campaign,
        out,
        pipeline,
        workers,
        processes,
        process,
        hostfile,
        join_timeout,
        watch,
        poll,
        idle_exit,
        quiet,
        json,
        explain,
        wait,
    } = args;
    let usage = |m: String| anyhow::Error::new(Usage(m));

    let pipeline = match pipeline {
        Some(p) => thermoflow::config::pipeline::read_pipeline(&p)?,
        None => thermoflow::config::pipeline::Pipeline::default(),
    };
    let campaign = match campaign {
        Some(c) => c,
        None => thermoflow::tools::demo::ensure_demo()?,
    };
    if workers == 0 || processes == 0 {
        return Err(usage("--workers and --processes must be at least 1".into()));
    }
    if process >= processes {
        return Err(usage(format!("--process {process} is not below --processes {processes}")));
    }
    let addresses = match (processes, hostfile) {
        (1, _) => Vec::new(),
        (_, Some(h)) => thermoflow::engine::layout::read_hostfile(&h, processes)?,
        (_, None) => return Err(usage(format!("--processes {processes} needs --hostfile"))),
    };
    if watch && processes > 1 {
        return Err(usage("--watch runs in one process (use --workers)".into()));
    }
    if !(poll.is_finite() && poll > 0.0) || idle_exit.is_some_and(|t| !(t.is_finite() && t >= 0.0)) {
        return Err(usage("--poll must be > 0 and --idle-exit ≥ 0 seconds".into()));
    }
    if !(join_timeout.is_finite() && join_timeout > 0.0 && join_timeout < 1e9) {
        return Err(usage("--join-timeout must be > 0 seconds".into()));
    }
    let join_timeout = std::time::Duration::from_secs_f64(join_timeout);
    let layout = thermoflow::engine::layout::Layout { workers, process, addresses, join_timeout };
    let opts = RunOptions { campaign, out: out.clone(), layout, pipeline: pipeline.name, params: pipeline.params, progress: !quiet };
    if explain {
        let c = thermoflow::config::campaign::Campaign::open(&opts.campaign)?;
        let plan = thermoflow::engine::run::plan(&opts, &c);
        if json {
            println!("{}", serde_json::to_string_pretty(&plan.to_json())?);
        } else {
            println!("{}", plan.explain());
        }
        return Ok(ExitCode::SUCCESS);
    }
    // One run per output directory: process 0 holds OUT's lock for the whole run (the other
    // processes of a cluster write into it as part of the same run).
    let out_existed = out.exists();
    let lock = if process == 0 {
        let w = if wait { Wait::Yes } else { Wait::No };
        Some(OutputLock::acquire(&out, w)?)
    } else {
        None
    };
    let report = run_or_watch(&opts, watch, poll, idle_exit);
    if report.is_err() && !out_existed && lock.is_some() {
        // A run refused before it wrote anything leaves no directory behind for its lock.
        drop(lock);
        let _ = std::fs::remove_file(out.join(thermoflow::output::lock::LOCK_FILE));
        let _ = std::fs::remove_dir(&out);
    }
    let report = report?;
    if process > 0 {
        println!("process {process}: done; process 0 writes the run-level tables and run.json");
        return Ok(ExitCode::SUCCESS);
    } else if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{}", report.summary(&out));
    }
    let c = &report.counts;
    Ok(ExitCode::from(match (c.scans_processed, c.scans_skipped) {
        (0, _) => exit::NOTHING_PROCESSED,
        (_, 0) => exit::SUCCESS,
        _ => exit::SOME_SKIPPED,
    }))
}

/// The batch run, or the watch of a campaign still being captured.
fn run_or_watch(opts: &RunOptions, watch: bool, poll: f64, idle_exit: Option<f64>) -> anyhow::Result<RunReport> {
    if !watch {
        return Ok(run(opts)?);
    }
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed))?;
    let w = thermoflow::engine::watch::WatchOptions {
        poll: std::time::Duration::from_secs_f64(poll),
        idle_exit: idle_exit.map(std::time::Duration::from_secs_f64),
        stop,
    };
    Ok(thermoflow::engine::watch::watch(opts, &w)?)
}
