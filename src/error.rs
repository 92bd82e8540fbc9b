//! The crate's error type: bad input (naming the file and the cause) kept apart from our own bugs.
use std::path::{Path, PathBuf};

/// Errors of the thermoflow engine.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An input file is missing, unreadable or invalid.
    #[error("{}: {cause}", path.display())]
    Input {
        /// The offending file or directory.
        path: PathBuf,
        /// What is wrong with it, one line.
        cause: String,
    },
    /// Writing an output failed.
    #[error("{}: cannot write: {cause}", path.display())]
    Output {
        /// The file being written.
        path: PathBuf,
        /// The cause.
        cause: String,
    },
    /// Another run holds the output directory's lock.
    #[error("{}: in use by another thermoflow run ({holder}); wait for it, or pass --wait", path.display())]
    Busy {
        /// The lock file.
        path: PathBuf,
        /// Who holds it, as the holder wrote it ("pid 123 on host, since …"), or "holder unknown".
        holder: String,
    },
    /// A process of the cluster did not join, or was lost during the run.
    #[error("process {process} ({address}) {cause}; the scans already written stay, rerun the same command to finish")]
    Peer {
        /// The other process's index.
        process: usize,
        /// Its `host:port`.
        address: String,
        /// What happened ("did not join within 60 s", "lost: connection reset").
        cause: String,
    },
    /// A bug in thermoflow, not a problem with the input.
    #[error("internal error (likely a bug): {0}")]
    Internal(String),
}

/// Result alias.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// Bad input at `path`.
    pub fn input(path: impl AsRef<Path>, cause: impl std::fmt::Display) -> Self {
        Error::Input { path: path.as_ref().to_path_buf(), cause: one_line(&cause.to_string()) }
    }
    /// Failed output at `path`.
    pub fn output(path: impl AsRef<Path>, cause: impl std::fmt::Display) -> Self {
        Error::Output { path: path.as_ref().to_path_buf(), cause: one_line(&cause.to_string()) }
    }
}

/// Collapses a multi-line message (TOML parser errors carry a source excerpt) into one line.
pub fn one_line(s: &str) -> String {
    let mut out = String::new();
    for part in s.lines().map(str::trim).filter(|l| !l.is_empty() && !l.chars().all(|c| c == '|' || c == '^' || c == ' ')) {
        if part.starts_with('|') || part.chars().next().is_some_and(|c| c.is_ascii_digit()) && part.contains(" | ") {
            continue;
        }
        if !out.is_empty() {
            out.push_str("; ");
        }
        out.push_str(part);
    }
    out
}
