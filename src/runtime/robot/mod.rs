//! The robot's side of a team (Algorithm 1 for one robot, over a [`Transport`]): wait
//! for the anticipated blocks of the robots ordered before it, plan, publish its own
//! anticipated blocks, act for T steps with the world, publish its realized blocks, and
//! fuse what it receives. The phases are those of [`Agent`], the same code the
//! in-process experiment runs.
//!
//! Two modes ([`TeamSpec::tolerant`]):
//! - **strict** (the default): every wait is for everything, and a wait that outlasts
//!   the phase timeout fails the run, naming what was missing. With the f64 encoding a
//!   team reproduces the in-process experiment bit for bit.
//! - **tolerant** (exact fusion only): a robot waits for a predecessor's anticipated
//!   message at most [`TeamSpec::wait`] and otherwise plans without it (its slot is
//!   skipped); it folds realized increments into its ledger whenever they arrive, late
//!   or repeated; and it repairs: the world's manifest after each round says which
//!   realized messages exist, and the robot asks for the ones it lacks with a request
//!   block, which any holder answers from its ledger. Proposition 2 keeps every belief
//!   it plans on proper. A robot restarted after a crash is admitted by the world at a
//!   round boundary and rebuilds the shared belief the same way.
//!
//! Realized increments are folded only at the fusion points of Algorithm 1 (after the
//! robot's own act phase, while it waits to plan, and at the end of an episode), never
//! in the middle of an act phase, so that the actions of a round depend only on the
//! belief the round began with.

mod inbox;
mod phases;
mod repair;

pub use inbox::FUTURE_ROUNDS;
pub use repair::REQUEST_MAX;

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use super::protocol::{Body, Hello, Kind, Message, Report, RobotCounters, id_digest, monotonic_ns};
use super::transport::{Addressee, Topic, Transport, TransportError};
use super::{RuntimeError, TeamSpec};
use crate::family::{ConjugateFamily, SparseVec};
use crate::round::Agent;
use crate::testbed::Testbed;
use crate::wire::{self, BlockKind, BlockMeta};
use inbox::Inbox;

/// The entries of a block to publish.
pub(super) enum Entries<'a> {
    /// A sparse vector in natural-parameter or resource coordinates.
    Sparse(&'a SparseVec),
    /// (index, value) pairs as two slices (a plan's entries, a request's).
    Pairs(&'a [u16], &'a [f64]),
}

/// Encode a block straight into the transport's loaned buffer (no intermediate copy of
/// the entries) and publish it, waking only `to` when given (see
/// [`Transport::publish_to`]). A block the encoder refuses is never sent.
pub(super) fn publish_block(
    t: &mut dyn Transport,
    to: Option<&[Addressee]>,
    meta: &BlockMeta,
    entries: Entries<'_>,
    counters: &mut RobotCounters,
) -> Result<(), RuntimeError> {
    let count = match &entries {
        Entries::Sparse(s) => s.nnz(),
        Entries::Pairs(i, _) => i.len(),
    };
    let len = wire::block_len(count, meta.encoding);
    let mut fill = |buf: &mut [u8]| {
        match &entries {
            Entries::Sparse(s) => wire::encode_into(buf, meta, s),
            Entries::Pairs(i, v) => wire::encode_entries_into(buf, meta, i, v),
        }
        .map(|_| ())
        .map_err(|e| TransportError::Encode(Box::new(e)))
    };
    t.publish_for(Topic::Blocks, to, len, &mut fill)?;
    counters.sent += 1;
    Ok(())
}

/// Send a control message to the world.
pub(super) fn send_ctl<T: Testbed>(t: &mut dyn Transport, c: &Message<T>) -> Result<(), TransportError> {
    let bytes = c.to_bytes();
    t.publish(Topic::Actions, bytes.len(), &mut |buf| {
        buf.copy_from_slice(&bytes);
        Ok(())
    })
}

/// One robot process's state across episodes.
pub(super) struct Robot<'s, T: Testbed> {
    spec: &'s TeamSpec<T>,
    id: usize,
    inbox: Inbox<T>,
    agent: Agent<T>,
    /// Exact fusion: increments go through the ledger one by one (and can be repaired).
    exact: bool,
    /// Realized messages the world's manifests announced: round → (robots, when heard).
    expected: BTreeMap<u32, (Vec<bool>, Instant)>,
    /// Realized resource changes held, by (global round, sender), for rho and for answers.
    resources: BTreeMap<(u32, u16), SparseVec>,
    last_request: Option<Instant>,
    /// How long predecessors' anticipated messages took to come (tolerant waits adapt).
    gaps: Gaps,
    /// Blocks this robot changed when it republished them (fault injection), as last said.
    lies_told: u64,
    /// This robot's latest anticipated message as published, for teammates that ask.
    own_anticipated: Option<OwnAnticipated>,
}

/// The pieces of a robot's anticipated message of one round, as it published them.
pub(super) struct OwnAnticipated {
    pub round: u32,
    /// The epistemic piece: its block kind and entries.
    pub kind: crate::wire::BlockKind,
    pub idx: Vec<u16>,
    pub val: Vec<f64>,
    /// The resource piece.
    pub resource: SparseVec,
}

/// Copies of each anticipated piece a tolerant robot publishes.
pub(super) const ANTICIPATED_COPIES: usize = 2;

/// The recent arrival gaps of predecessors' anticipated messages: from the moment a
/// robot started waiting for one (round start, or the previous predecessor settled) to
/// its complete arrival. A tolerant robot waits [`GAP_FACTOR`] times the median of the
/// last [`GAP_WINDOW`] (the median, because a gap that includes a teammate's own
/// timeout is long, and such outliers must not set the wait), at least [`GAP_FLOOR`]
/// and at most the team's `--wait-ms`,
/// so that a message lost on both copies costs a few of the team's usual gaps rather than
/// the whole fixed wait. Until [`GAP_WINDOW`] / 4 gaps are known it waits the whole
/// `--wait-ms`.
#[derive(Debug, Default)]
pub(super) struct Gaps {
    recent: std::collections::VecDeque<Duration>,
}

/// The wait after a robot's first Hello before it says Hello again (it doubles each time).
pub const HELLO_FIRST: Duration = Duration::from_millis(20);

/// The longest wait between two Hellos: a world that has not answered for this long is
/// slow to open, and a Hello this often fills none of its buffers (64 messages) in under
/// 16 s.
pub const HELLO_LAST: Duration = Duration::from_millis(250);

/// Gaps remembered.
pub(super) const GAP_WINDOW: usize = 32;
/// Patience, in multiples of the median recent gap.
pub(super) const GAP_FACTOR: u32 = 8;
/// The shortest patience (scheduling delays on a loaded host are of this order).
pub(super) const GAP_FLOOR: Duration = Duration::from_millis(5);
/// The shortest wait before a tolerant robot asks the world for a missing predecessor's
/// message (and then again after twice as long each time).
pub(super) const ASK_FLOOR: Duration = Duration::from_micros(200);

impl Gaps {
    pub(super) fn record(&mut self, gap: Duration) {
        if self.recent.len() == GAP_WINDOW {
            self.recent.pop_front();
        }
        self.recent.push_back(gap);
    }

    /// How long to wait for a predecessor's message before asking the world for it:
    /// twice the median recent gap, at least [`ASK_FLOOR`] (1 ms while no gap is known).
    pub(super) fn ask_after(&self) -> Duration {
        self.median()
            .map_or(Duration::from_millis(1), |m| m.saturating_mul(2).max(ASK_FLOOR))
    }

    /// The patience for the next wait, at most `cap`.
    pub(super) fn patience(&self, cap: Duration) -> Duration {
        self.median()
            .map_or(cap, |m| m.saturating_mul(GAP_FACTOR).max(GAP_FLOOR).min(cap))
    }

    /// The median recent gap, once [`GAP_WINDOW`] / 4 gaps are known.
    fn median(&self) -> Option<Duration> {
        if self.recent.len() < GAP_WINDOW / 4 {
            return None;
        }
        let mut sorted: Vec<Duration> = self.recent.iter().copied().collect();
        sorted.sort_unstable();
        Some(sorted[sorted.len() / 2])
    }
}

impl<T: Testbed> Robot<'_, T> {
    /// How long to wait for a predecessor's anticipated message: in tolerant mode adapted
    /// to the team's recent gaps ([`Gaps`]), in strict mode the whole `cap` (the phase
    /// timeout).
    fn predecessor_patience(&self, cap: Duration) -> Duration {
        if self.spec.tolerant() {
            self.gaps.patience(cap)
        } else {
            cap
        }
    }

    fn meta(&self, kind: BlockKind, sender: u16, round: u32) -> BlockMeta {
        BlockMeta {
            family: self.agent.member.family().kind(),
            kind,
            encoding: self.spec.encoding(),
            sender,
            round,
            dim: self.inbox.schema.dim_for(kind),
        }
    }

    /// Start episode `e` at global round `round`.
    fn begin_episode(&mut self, e: u64, round: u32) {
        let s = self.spec;
        self.agent = Agent::new(s.config(), s.seed(), s.trial() + e, self.id, s.arm(), None);
        self.inbox.first_round = s.global_round(e, 0);
        self.inbox.current_round = round;
        self.inbox.anticipated.clear();
        self.inbox.realized.clear();
        self.expected.clear();
        self.resources.clear();
        self.last_request = None;
    }

    /// Handshake: say Hello until the world answers Start ([`HELLO_FIRST`] after the first
    /// Hello, then twice as long each time up to [`HELLO_LAST`]), then Ready. A Start with
    /// `rejoin` admits a robot mid-run (restarted, or back after losing touch) at its
    /// round; it starts that episode with the prior and repairs.
    fn join(&mut self, t: &mut dyn Transport, rejoin: bool) -> Result<(), RuntimeError> {
        let (id, team) = (self.id as u16, self.spec.team());
        self.inbox.joined = false;
        let started = Instant::now();
        // Tells this admission from an earlier one of the same robot (a restart).
        let nonce = monotonic_ns() ^ u64::from(std::process::id()) << 48;
        let mut hello = Hello {
            nonce,
            fingerprint: self.spec.fingerprint(),
            pid: std::process::id(),
            reserved: 0,
            sent_ns: 0,
            publisher: t.block_publisher().unwrap_or(0).to_le_bytes(),
            mac: [0; 32],
        };
        // Hellos at growing intervals: a world still opening its services (a large team
        // on a busy machine takes seconds) reads none of them, and a Hello every 20 ms
        // would fill its buffer (and make it answer each one) before it reads.
        let mut every = HELLO_FIRST;
        let mut next_hello = Instant::now();
        let (round, start_rejoin, clock) = loop {
            if Instant::now() >= next_hello {
                // Each Hello carries its own send time, which the world's Start echoes.
                hello.sent_ns = monotonic_ns();
                self.spec.secret().sign_hello(id, &mut hello);
                match send_ctl(t, &Message::<T>::new(id, team, 0, Body::Hello(hello))) {
                    // A world that reads nothing yet: go on saying Hello until the
                    // start-up timeout.
                    Err(TransportError::Stalled { .. }) => {}
                    r => r?,
                }
                next_hello = Instant::now() + every;
                every = (every * 2).min(HELLO_LAST);
            }
            let wait = next_hello
                .saturating_duration_since(Instant::now())
                .max(Duration::from_millis(1));
            let inbox = &mut self.inbox;
            t.poll_from(wait, &mut |tp, o, b| inbox.take(tp, o, b))?;
            let received_ns = monotonic_ns();
            // Only the answer to this Hello: a Start of an earlier one (the world answers
            // every Hello it hears) would admit the robot at a round the world has left.
            let mine = |c: &Message<T>| matches!(&c.body, Body::Start(s) if s.nonce == nonce);
            self.inbox.control.retain(|c| c.kind() != Kind::Start || mine(c));
            if let Some(k) = self.inbox.control.iter().position(mine) {
                let s = self.inbox.control.remove(k).expect("found");
                // Keep the manifests a rejoining robot is sent right after its Start.
                self.inbox.control.retain(|c| c.kind() == Kind::Manifest);
                let Body::Start(start) = s.body else {
                    unreachable!("kind checked")
                };
                break (s.round, start.rejoin, start.clock.estimate(received_ns));
            }
            if started.elapsed() > self.spec.startup_timeout() {
                return Err(RuntimeError::Timeout {
                    who: format!("robot {id}"),
                    waiting_for: "a Start from the world".into(),
                });
            }
        };
        let episode = self.spec.episode_of(round);
        if (start_rejoin || rejoin) && (!self.spec.tolerant() || episode >= self.spec.episodes()) {
            return Err(RuntimeError::AdmittedOutsideRun {
                robot: id,
                round,
                episodes: self.spec.episodes(),
            });
        }
        if episode >= self.spec.episodes() {
            return Err(RuntimeError::AdmittedOutsideRun {
                robot: id,
                round,
                episodes: self.spec.episodes(),
            });
        }
        self.begin_episode(episode, round);
        self.inbox.joined = true;
        send_ctl(t, &Message::<T>::new(id, team, round, Body::Ready(clock)))?;
        Ok(())
    }

    /// The robot's report (counters, with the transport's fault injector's taken in now).
    fn report(&mut self, t: &dyn Transport) -> Report {
        let f = t.fault_stats();
        let c = &mut self.inbox.counters;
        (c.dropped, c.delayed, c.duplicated) = (f.dropped, f.delayed, f.duplicated);
        if f.corrupted > self.lies_told {
            self.lies_told = f.corrupted;
            tracing::warn!(
                "robot {}: republished {} blocks with a changed value so far (fault injection)",
                self.id,
                f.corrupted
            );
        }
        let first = self.inbox.first_round;
        let ledger = self.agent.member.ledger();
        let digest = id_digest(ledger.ids().map(|i| (i.round + first, i.sender)));
        Report {
            counters: self.inbox.counters,
            held: ledger.len() as u64,
            digest,
        }
    }
}

/// Run robot `id` of the team described by `spec` until the world shuts the team down.
pub fn run_robot<T: Testbed>(
    t: &mut dyn Transport,
    spec: &TeamSpec<T>,
    id: usize,
) -> Result<RobotCounters, RuntimeError> {
    if id >= spec.robots() {
        return Err(RuntimeError::NotOnTeam {
            robot: id,
            team: spec.robots(),
        });
    }
    let mut me = Robot {
        spec,
        id,
        inbox: Inbox::new(spec.config(), id as u16, spec.team()),
        agent: Agent::new(spec.config(), spec.seed(), spec.trial(), id, spec.arm(), None),
        exact: spec.arm().fusion == Some(crate::fusion::FusionRule::Exact),
        expected: BTreeMap::new(),
        resources: BTreeMap::new(),
        last_request: None,
        gaps: Gaps::default(),
        lies_told: 0,
        own_anticipated: None,
    };
    // A tolerant robot that loses touch with the world (a phase times out, e.g. because
    // the world presumed it dead) says Hello again and is admitted like a restarted one.
    let mut rejoin = false;
    loop {
        me.join(t, rejoin)?;
        match me.play(t) {
            Ok(()) => return Ok(me.inbox.counters),
            Err(e @ RuntimeError::Timeout { .. }) if spec.tolerant() => {
                tracing::warn!("{e}; saying Hello to the world again");
                t.reconnect()?;
                rejoin = true;
            }
            Err(e) => return Err(e),
        }
    }
}
