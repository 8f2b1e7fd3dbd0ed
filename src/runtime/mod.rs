//! The team runtime: a world and N robots that run Algorithm 1 as separate parties
//! over a [`Transport`], the in-process [`InProc`] transport (threads) or iceoryx2
//! shared memory between processes ([`iox2`]).
//!
//! The world owns the truth (it announces rounds and commitment orders, answers actions
//! with observations, and keeps the data log); each robot owns its belief, model and
//! planner, the [`crate::team::rocksample::Rover`] that the in-process experiment also
//! drives. With the f64 encoding a team run reproduces the in-process experiment of the
//! same seed exactly: the same actions, rewards and final natural parameters, because
//! every robot fuses each round's increments by sender id through its ledger.

pub mod faults;
#[allow(unsafe_code)]
pub mod iox2;
pub mod launcher;
pub mod protocol;
pub mod robot;
pub mod transport;
pub mod world;

use std::time::Duration;

use thiserror::Error;

pub use robot::{RobotCounters, run_robot};
pub use transport::{Addressee, InProc, Topic, Transport, TransportError};
pub use world::{WorldReport, run_world};

use crate::experiment::Arm;
use crate::testbed::rocksample::RsConfig;
use crate::wire::Encoding;

/// Everything the world and the robots of one team must agree on.
#[derive(Debug, Clone, PartialEq)]
pub struct TeamSpec {
    /// Grid side.
    pub size: i32,
    /// Rocks.
    pub rocks: usize,
    /// Team size n.
    pub robots: usize,
    /// Master seed.
    pub seed: u64,
    /// Trial index of the first episode under the seed.
    pub trial: u64,
    /// Episodes to run, trials `trial .. trial + episodes`, one after the other.
    pub episodes: u64,
    /// Fusion and planning (Local and Oracle are not team arms).
    pub arm: Arm,
    /// Value encoding of the increment blocks.
    pub encoding: Encoding,
    /// Common prior log-odds.
    pub prior_logodds: f64,
    /// How long to wait for every party at start-up.
    pub startup_timeout: Duration,
    /// How long to wait for any one phase before a silent party is reported (strict
    /// mode: the run fails) or presumed dead (tolerant mode: the world goes on without it).
    pub phase_timeout: Duration,
    /// Tolerate lost, late and duplicated blocks and crashed robots (exact fusion only):
    /// robots wait for a teammate's block at most [`TeamSpec::wait`], then go on with
    /// what they have and repair later.
    pub tolerant: bool,
    /// Tolerant mode: how long a robot waits for a predecessor's anticipated message, or
    /// for the realized messages a manifest announced, before planning without them.
    pub wait: Duration,
}

impl TeamSpec {
    /// The team protocol's global round number of local round `round` of episode `e`
    /// (unique within a run, so blocks of different episodes never mix).
    pub fn global_round(&self, e: u64, round: u32) -> u32 {
        (e as u32) * self.config().rounds() + round
    }

    /// A fingerprint of everything the parties must agree on (FNV-1a over the settings):
    /// a robot sends it with its Hello, and the world refuses a robot whose differs.
    pub fn fingerprint(&self) -> u64 {
        let text = format!(
            "{}x{}/{}/{}/{}/{}/{}/{:?}/{}/{}/{}/v2",
            self.size,
            self.rocks,
            self.robots,
            self.seed,
            self.trial,
            self.episodes,
            self.arm.name,
            self.encoding,
            self.prior_logodds,
            self.tolerant,
            self.wait.as_nanos()
        );
        text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        })
    }

    /// The RockSample configuration.
    pub fn config(&self) -> RsConfig {
        let mut cfg = RsConfig::new(self.size, self.rocks, self.robots);
        cfg.prior_logodds = self.prior_logodds;
        cfg
    }
}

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
    /// The team cannot run this configuration.
    #[error("unsupported team configuration: {0}")]
    Unsupported(String),
}
