//! What the world reports: per-episode checks against the centralized posterior,
//! block counts and sizes, latency histograms, and the repair figures.

use std::collections::BTreeMap;
use std::time::Duration;

use hdrhistogram::Histogram;

use super::super::protocol::RobotCounters;

/// Counts and sizes of the blocks of one kind the world saw.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct KindStats {
    /// Number of blocks.
    pub blocks: u64,
    /// Payload bytes (entries only, as the paper counts them).
    pub payload: u64,
    /// On-wire bytes.
    pub wire: u64,
}

/// Latency and size histograms of a run (nanoseconds and bytes).
#[derive(Debug, Clone)]
pub struct Histograms {
    /// Whole commitment phase of a round: round start to the last robot's anticipated message.
    pub commitment: Histogram<u64>,
    /// Each commitment hop: a predecessor's publish to its successor's receive.
    pub hop: Histogram<u64>,
    /// Act phase per step: the world's answers to all robots' actions.
    pub act_step: Histogram<u64>,
    /// Fusion phase at each robot.
    pub fusion: Histogram<u64>,
    /// On-wire size of each block, by kind name.
    pub block_size: BTreeMap<&'static str, Histogram<u64>>,
}

impl Histograms {
    pub(super) fn new() -> Self {
        let h = || Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds");
        Self {
            commitment: h(),
            hop: h(),
            act_step: h(),
            fusion: h(),
            block_size: BTreeMap::new(),
        }
    }
}

/// Whose clock the commitment phase and hop are read on. They subtract a robot's
/// reading from the world's or another robot's: on one host every process reads the same
/// CLOCK_MONOTONIC; across hosts each robot's readings are put on the world's clock by
/// the offset its handshake estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Clocks {
    /// Every process reads one clock (one host): readings compare as they are.
    #[default]
    Shared,
    /// Each robot's readings shifted by its handshake's estimate of the world's clock
    /// minus its own (off by at most half that handshake's round trip).
    Estimated,
}

/// One episode as the world saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeReport {
    /// Trial index.
    pub trial: u64,
    /// Discounted team reward.
    pub reward: f64,
    /// Rounds played.
    pub rounds: u32,
    /// Every robot's (step, action) sequence, each action in the testbed's `Debug` form.
    pub actions: Vec<Vec<(u32, String)>>,
    /// The robots that reported a belief at the end (every robot, unless one was dead).
    pub reported: Vec<u16>,
    /// Their final natural parameters (from their snapshot blocks), in `reported` order.
    pub final_eta: Vec<Vec<f64>>,
    /// The centralized posterior from the world's data log.
    pub central: Vec<f64>,
    /// The centralized posterior over the readings of the realized messages that were
    /// published (equal to `central` unless a robot died mid-round).
    pub published_central: Vec<f64>,
    /// Mean over robots of `KL(q_robot ‖ q_central)` at the end.
    pub kl: f64,
    /// Largest |η_robot − η_published_central| over the reporting robots and coordinates.
    pub max_deviation: f64,
    /// Realized messages the world saw published this episode.
    pub published: usize,
    /// Reporting robots whose ledger does not hold exactly the published messages
    /// (count and digest compared; exact fusion only).
    pub ledger_mismatch: Vec<u16>,
    /// Reporting robots whose final belief is not proper.
    pub improper: Vec<u16>,
}

/// What the world reports at the end of a run.
#[derive(Debug, Clone)]
pub struct WorldReport {
    /// The episodes, in order.
    pub episodes: Vec<EpisodeReport>,
    /// Rounds played over all episodes.
    pub rounds: u64,
    /// Blocks seen, by kind name.
    pub kinds: BTreeMap<&'static str, KindStats>,
    /// Blocks that failed validation (dropped unread).
    pub rejected_blocks: u64,
    /// The same, by cause: the wire error's name, or `UnknownSender`.
    pub rejected_by_cause: BTreeMap<String, u64>,
    /// Control messages that failed validation.
    pub rejected_control: u64,
    /// Hellos refused for not proving the run's secret (nobody was admitted by them).
    pub unauthenticated_hellos: u64,
    /// Latency and size histograms.
    pub hist: Histograms,
    /// Wall-clock duration of the run after the handshake.
    pub elapsed: Duration,
    /// Repair and fault-tolerance figures.
    pub resilience: Resilience,
    /// The run was stopped by SIGINT or SIGTERM: `episodes` holds those that completed.
    pub interrupted: bool,
    /// The run's course, one sample after each episode (faults and repairs over time).
    pub timeline: Vec<Sample>,
    /// Whose clock the commitment phase and hop were read on.
    pub clocks: Clocks,
    /// Each robot's clock offset from its latest handshake (`None`: it never finished one).
    pub offsets: Vec<Option<super::super::protocol::ClockEstimate>>,
}

/// Where a run stood after an episode: cumulative counts since the handshake.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Sample {
    /// Seconds since the handshake.
    pub elapsed_s: f64,
    /// Episodes completed.
    pub episodes: u64,
    /// Rounds completed.
    pub rounds: u64,
    /// Robots presumed dead.
    pub crashes: u64,
    /// Robots admitted again.
    pub recoveries: u64,
    /// Repair request blocks the world saw.
    pub requests: u64,
    /// Retransmitted blocks the world saw.
    pub retransmitted: u64,
    /// Blocks the world republished from its archive.
    pub archive_answers: u64,
    /// Blocks the robots' fault injectors lost, delayed and duplicated (as last
    /// reported by each robot process).
    pub dropped: u64,
    /// See `dropped`.
    pub delayed: u64,
    /// See `dropped`.
    pub duplicated: u64,
    /// Anticipated slots the robots skipped (a predecessor's message did not come in time).
    pub skipped: u64,
}

/// What the world saw of faults and repair over a run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Resilience {
    /// Robots presumed dead (silent for the phase timeout, or restarted unannounced).
    pub crashes: u64,
    /// Restarted robots admitted back into the team.
    pub recoveries: u64,
    /// Robots the world skipped in some round because they were dead.
    pub skipped_slots: u64,
    /// Blocks the world saw again (retransmitted by a robot).
    pub retransmitted_seen: u64,
    /// Teammates' copies of realized pieces the world had not seen from their sender:
    /// left aside (the archive and the manifests hold only what senders published).
    pub relays_unseen: u64,
    /// Blocks the world republished from its archive.
    pub archive_answers: u64,
    /// Request blocks seen.
    pub requests_seen: u64,
    /// Sum over robot processes of their last reported counters.
    pub robots: RobotCounters,
    /// The same, robot by robot (every process of robot i summed).
    pub per_robot: Vec<RobotCounters>,
}

/// A one-line summary of a run's repair figures (for logs and reports).
pub fn resilience_summary(r: &WorldReport) -> String {
    let x = &r.resilience;
    format!(
        "crashes {}, recoveries {}, retransmitted {} (archive {}), requests {}",
        x.crashes, x.recoveries, x.retransmitted_seen, x.archive_answers, x.requests_seen
    )
}
