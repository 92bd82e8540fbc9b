//! How a run is laid out over worker threads and processes (a timely cluster).
use crate::error::{Error, Result};

/// How the dataflow is laid out over threads and processes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    /// Timely worker threads per process.
    pub workers: usize,
    /// This process's index.
    pub process: usize,
    /// `host:port` of every process (empty: a single process).
    pub addresses: Vec<String>,
    /// How long the processes of a cluster wait for each other to join.
    pub join_timeout: std::time::Duration,
}

/// The default of [`Layout::join_timeout`].
pub const JOIN_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(60);

impl Layout {
    /// One process with `workers` threads.
    pub fn local(workers: usize) -> Self {
        Self { workers: workers.max(1), process: 0, addresses: Vec::new(), join_timeout: JOIN_TIMEOUT }
    }

    /// Number of processes.
    pub fn processes(&self) -> usize {
        self.addresses.len().max(1)
    }

    /// True on the process that collects the run-level outputs.
    pub fn is_leader(&self) -> bool {
        self.process == 0
    }

    /// Timely's allocators for this process: threads, or a cluster's sockets made within
    /// [`Layout::join_timeout`] (see [`super::cluster`]).
    pub(crate) fn allocators(&self) -> Result<(Vec<timely::communication::AllocatorBuilder>, Box<dyn std::any::Any + Send>)> {
        if self.addresses.len() > 1 {
            return super::cluster::allocators(&self.addresses, self.process, self.workers, self.join_timeout);
        }
        let communication =
            if self.workers > 1 { timely::CommunicationConfig::Process(self.workers) } else { timely::CommunicationConfig::Thread };
        communication.try_build().map_err(|e| Error::Internal(format!("timely: {e}")))
    }

    /// The workers' configuration.
    pub(crate) fn worker_config(&self) -> timely::WorkerConfig {
        // Arrangements keep merging while idle, so the retracted records of finished rooms
        // are compacted away instead of lingering in the clustering's traces.
        let mut worker = timely::WorkerConfig::default();
        differential_dataflow::configure(&mut worker, &differential_dataflow::Config::default().idle_merge_effort(Some(10_000)));
        worker
    }
}

/// Reads a hostfile: one `host:port` per line (blank lines and `#` comments ignored).
pub fn read_hostfile(path: &std::path::Path, processes: usize) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::input(path, e))?;
    let hosts: Vec<String> =
        text.lines().map(|l| l.split('#').next().unwrap_or("").trim()).filter(|l| !l.is_empty()).map(str::to_string).collect();
    for h in &hosts {
        if h.rsplit_once(':').is_none_or(|(host, port)| host.is_empty() || port.parse::<u16>().is_err()) {
            return Err(Error::input(path, format!("'{h}' is not host:port")));
        }
    }
    if hosts.len() < processes {
        return Err(Error::input(path, format!("{} addresses for --processes {processes}", hosts.len())));
    }
    Ok(hosts.into_iter().take(processes).collect())
}
