//! Why a launcher entry point failed: one typed error, with the source of every failure
//! it wraps.

use std::path::PathBuf;

use super::super::{RuntimeError, SpecError, TransportError};
use crate::testbed::ConfigError;

/// Why `fedaif team`, `soak`, `world` or `robot` failed.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// A command-line value is out of range.
    #[error("{flag} {value}: {need}")]
    Arg {
        /// The option.
        flag: &'static str,
        /// The value given.
        value: String,
        /// What it must be.
        need: &'static str,
    },
    /// A team too large for this machine's memory (iceoryx2 transport, one machine).
    #[error(
        "--robots {robots}: a team of {robots} robot processes and its world needs about {need_mb} MB of memory here (about {per_peer_kb} kB per teammate in every process, measured, plus the shared memory), and {available_mb} MB are available; start fewer robots, or spread the team over machines with --transport zenoh"
    )]
    Memory {
        /// The team size asked for.
        robots: usize,
        /// The estimate, in MB.
        need_mb: u64,
        /// The per-teammate cost the estimate uses, in kB.
        per_peer_kb: u64,
        /// MemAvailable of /proc/meminfo, in MB.
        available_mb: u64,
    },
    /// A robot id outside the team.
    #[error("--id {id}: the team has robots 0 to {last}")]
    RobotId {
        /// The id given.
        id: usize,
        /// The largest id.
        last: usize,
    },
    /// Faults were asked of a strict team.
    #[error(
        "fault injection (--drop, --delay, --dup, --reorder, --link-drop, --corrupt-relays) needs --tolerate-faults"
    )]
    FaultsNeedTolerance,
    /// The testbed's configuration was refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The team specification was refused.
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// The team's transport could not be opened.
    #[error("opening {who}'s transport: {source}")]
    Transport {
        /// The world or the robot.
        who: String,
        /// Why.
        #[source]
        source: TransportError,
    },
    /// The run failed.
    #[error(transparent)]
    Run(#[from] RuntimeError),
    /// The run's secret file could not be made or read.
    #[error(transparent)]
    Secret(#[from] crate::runtime::secret::SecretError),
    /// A file could not be read or written.
    #[error("{what} {}: {source}", path.display())]
    File {
        /// What the file is for.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A specification file is not one.
    #[error("{}: not a fedaif team specification: {source}", path.display())]
    SpecFile {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: serde_json::Error,
    },
    /// Starting or watching a process failed.
    #[error("{what}: {source}")]
    Process {
        /// What was being done.
        what: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A process of the team died.
    #[error("{name} (pid {pid}) died: {status}")]
    Died {
        /// Which process.
        name: String,
        /// Its pid.
        pid: u32,
        /// How it ended.
        status: std::process::ExitStatus,
    },
    /// Results could not be written where asked, and were written to a fallback file.
    #[error("writing {what} to {} failed ({source}); they are saved in {} instead", path.display(), fallback.display())]
    SavedElsewhere {
        /// What was written.
        what: &'static str,
        /// Where it was asked for.
        path: PathBuf,
        /// Where it is.
        fallback: PathBuf,
        /// Why the first write failed.
        #[source]
        source: std::io::Error,
    },
    /// Stopped by SIGINT or SIGTERM.
    #[error("interrupted by a signal")]
    Interrupted,
    /// At the end of the run (after repair, in a tolerant run) a check of the beliefs
    /// failed: a robot's belief is not the centralized posterior (exact fusion), a
    /// ledger is not the data log, or a belief is improper.
    #[error("the team's beliefs failed the checks: {}", .0.join("; "))]
    Checks(Vec<String>),
}

impl LaunchError {
    /// An out-of-range command-line value.
    pub(super) fn arg(flag: &'static str, value: impl ToString, need: &'static str) -> Self {
        Self::Arg {
            flag,
            value: value.to_string(),
            need,
        }
    }

    /// A file that could not be read or written.
    pub(super) fn file(what: &'static str, path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.to_path_buf();
        move |source| Self::File { what, path, source }
    }
}

/// The launcher's results.
pub type Result<T> = std::result::Result<T, LaunchError>;
