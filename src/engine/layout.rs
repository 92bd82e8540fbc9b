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
}

impl Layout {
    /// One process with `workers` threads.
    pub fn local(workers: usize) -> Self {
        Self { workers: workers.max(1), process: 0, addresses: Vec::new() }
    }

    /// Number of processes.
    pub fn processes(&self) -> usize {
        self.addresses.len().max(1)
    }

    /// True on the process that collects the run-level outputs.
    pub fn is_leader(&self) -> bool {
        self.process == 0
    }

    /// The timely configuration of this process.
    pub(crate) fn config(&self) -> timely::Config {
        let communication = if self.addresses.len() > 1 {
            timely::CommunicationConfig::Cluster {
                threads: self.workers,
                process: self.process,
                addresses: self.addresses.clone(),
                report: false,
                zerocopy: false,
            }
        } else if self.workers > 1 {
            timely::CommunicationConfig::Process(self.workers)
        } else {
            timely::CommunicationConfig::Thread
        };
        // Arrangements keep merging while idle, so the retracted records of finished rooms
        // are compacted away instead of lingering in the clustering's traces.
        let mut worker = timely::WorkerConfig::default();
        differential_dataflow::configure(&mut worker, &differential_dataflow::Config::default().idle_merge_effort(Some(10_000)));
        timely::Config { communication, worker }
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
