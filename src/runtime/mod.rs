//! The team runtime: a world and N robots that run Algorithm 1 as separate parties
//! over a [`Transport`], the in-process [`InProc`] transport (threads) or iceoryx2
//! shared memory between processes ([`iox2`]), or Zenoh between hosts (`zenoh`, with
//! the cargo feature `zenoh`).
//!
//! The world owns the truth (it announces rounds and commitment orders, answers actions
//! with observations, and keeps the data log); each robot owns its belief, model and
//! planner, the [`crate::round::Agent`] that the in-process experiment also drives. With the f64 encoding a team run reproduces the in-process experiment of the
//! same seed exactly: the same actions, rewards and final natural parameters, because
//! every robot fuses each round's increments by sender id through its ledger.

#[allow(unsafe_code)]
pub mod cleanup;
pub mod faults;
#[allow(unsafe_code)]
pub mod iox2;
pub mod launcher;
pub mod protocol;
pub mod robot;
pub mod secret;
pub mod spec;
pub mod trace;
pub mod transport;
pub mod world;

/// Blocks for the runtime's unit tests.
#[cfg(test)]
pub(crate) mod testing {
    use crate::testbed::Testbed;
    use crate::testbed::rocksample::{RockSample, RsConfig};
    use crate::wire::{self, BlockKind};

    /// A block of `kind` of robot `sender` for global round 0 of RockSample RS(7,8) with
    /// three robots, with one entry (index 1, `value`).
    pub fn realized(sender: u16, kind: BlockKind, value: f64) -> Vec<u8> {
        let meta = wire::BlockMeta {
            family: crate::family::FamilyKind::Finite,
            kind,
            encoding: wire::Encoding::F64,
            sender,
            round: 0,
            dim: RockSample::schema(&RsConfig::new(7, 8, 3)).dim_for(kind),
        };
        let v = crate::family::SparseVec::from_parts(vec![1], vec![value]).expect("a sparse vector");
        wire::encode(&meta, &v).expect("a block")
    }
}
#[cfg(feature = "zenoh")]
pub mod zenoh;
#[cfg(feature = "zenoh")]
pub mod zenoh_tls;

use std::time::Duration;

use thiserror::Error;

pub use protocol::{ClockEstimate, RobotCounters};
pub use robot::run_robot;
pub use spec::{MAX_TEAM, Phase, PhaseTimeouts, SpecError, TeamSettings, TeamSpec};
pub use transport::{Addressee, Fill, InProc, Origin, Topic, Transport, TransportError};
pub use world::{WorldReport, run_world};

/// Why a team run failed.
#[derive(Debug, Error)]
pub enum RuntimeError {
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// A party did not hear what it waited for in time.
    #[error("timed out: {who}: {waiting_for}")]
    Timeout {
        /// The party that waited ("the world", "robot 2").
        who: String,
        /// What it waited for.
        waiting_for: String,
    },
    /// Robots stopped answering during a phase.
    #[error("robot(s) {robots:?} sent no {what} within {after:?} (the {phase} timeout); presumed dead")]
    RobotSilent {
        /// The silent robots.
        robots: Vec<u16>,
        /// What was expected of them.
        what: String,
        /// The deadline.
        after: Duration,
        /// The phase whose timeout it was (see [`spec::Phase`]).
        phase: &'static str,
    },
    /// Every robot of a tolerant team was presumed dead and none said Hello again.
    #[error(
        "every robot was presumed dead and none said Hello again within {after:?} (the start-up timeout); the run cannot go on"
    )]
    TeamLost {
        /// How long the world waited for a Hello.
        after: Duration,
    },
    /// A robot's Hello carries another team specification's fingerprint.
    #[error(
        "robot {0} runs a different team configuration (its team specification, a hash of testbed, map, team size, seed, trial, episodes, arm, encoding, prior, timeouts and fault tolerance, differs); start every process with the same settings"
    )]
    OtherSpecification(u16),
    /// A robot restarted in a strict team.
    #[error("robot {0} restarted mid-run; only a tolerant team (--tolerate-faults) admits it again")]
    RestartedStrict(u16),
    /// A robot was admitted mid-run outside a tolerant run, or past the last episode.
    #[error("robot {robot}: admitted at round {round}, outside a tolerant run of {episodes} episodes")]
    AdmittedOutsideRun {
        /// The robot.
        robot: u16,
        /// The round it was admitted at.
        round: u32,
        /// The run's episodes.
        episodes: u64,
    },
    /// The world went on past the run's episodes.
    #[error("robot {robot}: the world went on past the run's {episodes} episodes")]
    PastLastEpisode {
        /// The robot.
        robot: u16,
        /// The run's episodes.
        episodes: u64,
    },
    /// A round start that does not fit the robot's episode.
    #[error("robot {robot}: a round start that does not fit this team (step {t}, round {round})")]
    RoundStartMisfit {
        /// The robot.
        robot: u16,
        /// The step it named.
        t: u32,
        /// The round it named.
        round: u32,
    },
    /// A strict team's robot reported no belief at the end of an episode.
    #[error("robot {0} sent no belief snapshot")]
    NoSnapshot(u16),
    /// A robot's own anticipated message could not be encoded.
    #[error("robot {0}: its plan cannot be sent: {1}")]
    Plan(usize, #[source] crate::plan::PlanError),
    /// A robot id outside the team.
    #[error("robot {robot} on a team of {team}")]
    NotOnTeam {
        /// The id.
        robot: usize,
        /// The team size.
        team: usize,
    },
}

impl RuntimeError {
    /// The run was stopped by a termination request (SIGINT or SIGTERM), not a failure.
    pub fn is_interrupted(&self) -> bool {
        matches!(self, Self::Transport(TransportError::Interrupted))
    }
}
