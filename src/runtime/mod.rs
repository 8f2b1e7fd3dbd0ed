//! The team runtime: a world and N robots that run Algorithm 1 as separate parties
//! over a [`Transport`], the in-process [`InProc`] transport (threads) or iceoryx2
//! shared memory between processes ([`iox2`]).
//!
//! The world owns the truth (it announces rounds and commitment orders, answers actions
//! with observations, and keeps the data log); each robot owns its belief, model and
//! planner, the [`crate::round::Agent`] that the in-process experiment also drives. With the f64 encoding a team run reproduces the in-process experiment of the
//! same seed exactly: the same actions, rewards and final natural parameters, because
//! every robot fuses each round's increments by sender id through its ledger.

pub mod faults;
#[allow(unsafe_code)]
pub mod iox2;
pub mod launcher;
pub mod protocol;
pub mod robot;
pub mod spec;
pub mod transport;
pub mod world;

use std::time::Duration;

use thiserror::Error;

pub use protocol::RobotCounters;
pub use robot::run_robot;
pub use spec::{MAX_TEAM, SpecError, TeamSettings, TeamSpec};
pub use transport::{Addressee, InProc, Topic, Transport, TransportError};
pub use world::{WorldReport, run_world};

/// Why a team run failed.
#[derive(Debug, Error)]
pub enum RuntimeError {
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// A party did not answer in time.
    #[error("timed out: {0}")]
    Timeout(String),
    /// Robots stopped answering during a phase.
    #[error("robot(s) {robots:?} sent no {what} within {after:?}; presumed dead")]
    RobotSilent {
        /// The silent robots.
        robots: Vec<u16>,
        /// What was expected of them.
        what: String,
        /// The deadline.
        after: Duration,
    },
    /// A message broke the protocol.
    #[error("protocol error: {0}")]
    Protocol(String),
    /// A robot's own anticipated message could not be encoded.
    #[error("robot {0}: its plan cannot be sent: {1}")]
    Plan(usize, #[source] crate::plan::PlanError),
    /// The team cannot run this configuration.
    #[error("unsupported team configuration: {0}")]
    Unsupported(String),
}
