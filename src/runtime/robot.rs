//! The robot's side of a team (Algorithm 1 for one robot, over a [`Transport`]): wait
//! for the anticipated blocks of the robots ordered before it, plan, publish its own
//! anticipated blocks, act for T steps with the world, publish its realized blocks, and
//! fuse what it receives. The phases are those of [`Rover`], the same code the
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

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use super::protocol::{ALL_ROBOTS, CONTROL_LEN, Control, ControlKind, WORDS, id_digest, monotonic_ns};
use super::transport::{Addressee, Topic, Transport, TransportError};
use super::{RuntimeError, TeamSpec};
use crate::experiment::Planning;
use crate::family::{ConjugateFamily, FamilyKind, Finite, FinitePlan, Reading, SparseVec};
use crate::fusion::{Admission, FusionRule, IncrementId};
use crate::plan::{AnticipatedMessage, Epistemic, EpistemicMode};
use crate::team::rocksample::{Realized, Rover};
use crate::testbed::rocksample::{Layout, RsConfig};
use crate::wire::{self, BlockKind, BlockMeta, Encoding, Schema, WireError};

/// Blocks naming a round more than this far beyond the robot's current round are refused.
pub const FUTURE_ROUNDS: u32 = 2;
/// How long after a manifest a missing realized message is first asked for (the
/// original may still be in flight).
const REQUEST_GRACE: Duration = Duration::from_millis(5);
/// How often a robot repeats its request while something is still missing.
const REQUEST_RETRY: Duration = Duration::from_millis(40);
/// Realized messages named in one request block (bounds the burst of answers).
const REQUEST_MAX: usize = 24;

/// Counters a robot keeps (over its process's life); it reports them to the world in
/// every `RoundDone` and `Bye`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RobotCounters {
    /// Blocks published (own messages, requests and retransmissions).
    pub sent: u64,
    /// Blocks from teammates accepted for processing.
    pub received: u64,
    /// Blocks that failed validation, named no teammate, or whose increment the ledger
    /// refused; none changed the belief.
    pub rejected: u64,
    /// Control messages that failed validation and were dropped.
    pub rejected_control: u64,
    /// Blocks no longer wanted (anticipated messages of past rounds, realized messages
    /// of an earlier episode): ignored.
    pub stale: u64,
    /// Blocks refused for naming a round too far in the future.
    pub future: u64,
    /// Realized increments that arrived again (retransmitted or duplicated): ignored.
    pub duplicates: u64,
    /// Request blocks published.
    pub requests: u64,
    /// Blocks published again in answer to a teammate's request.
    pub retransmitted: u64,
    /// Anticipated messages planned without (not there within the bounded wait).
    pub skipped: u64,
    /// Times the robot's belief was found improper (Proposition 2 says never).
    pub improper: u64,
    /// Fault injector: blocks lost.
    pub dropped: u64,
    /// Fault injector: blocks delayed.
    pub delayed: u64,
    /// Fault injector: extra copies delivered.
    pub duplicated: u64,
}

impl RobotCounters {
    /// The counters as the 16 words of a `RoundDone` or `Bye` message, with the number
    /// of realized increments held in the episode and their digest last.
    pub fn to_words(&self, held: u64, digest: u64) -> [u64; WORDS] {
        [
            self.sent,
            self.received,
            self.rejected,
            self.rejected_control,
            self.stale,
            self.future,
            self.duplicates,
            self.requests,
            self.retransmitted,
            self.skipped,
            self.improper,
            self.dropped,
            self.delayed,
            self.duplicated,
            held,
            digest,
        ]
    }

    /// Add `other` counter by counter.
    pub fn add(&mut self, other: &Self) {
        let a = self.to_words(0, 0);
        let b = other.to_words(0, 0);
        let sum: [u64; WORDS] = std::array::from_fn(|k| a[k] + b[k]);
        *self = Self::from_words(&sum).0;
    }

    /// Read back [`RobotCounters::to_words`]: the counters, the number held, the digest.
    pub fn from_words(w: &[u64; WORDS]) -> (Self, u64, u64) {
        (
            Self {
                sent: w[0],
                received: w[1],
                rejected: w[2],
                rejected_control: w[3],
                stale: w[4],
                future: w[5],
                duplicates: w[6],
                requests: w[7],
                retransmitted: w[8],
                skipped: w[9],
                improper: w[10],
                dropped: w[11],
                delayed: w[12],
                duplicated: w[13],
            },
            w[14],
            w[15],
        )
    }
}

/// Pieces of a teammate's anticipated or realized message as they arrive.
#[derive(Debug, Clone, Default)]
struct Pending {
    epistemic: Option<(BlockKind, Vec<(u32, f64)>)>,
    resource: Option<SparseVec>,
}

struct Inbox {
    id: u16,
    team: u16,
    /// The round of the latest round start (global): anticipated blocks of earlier
    /// rounds are no longer wanted, blocks far beyond it are refused.
    current_round: u32,
    /// First global round of the current episode: realized blocks of earlier rounds
    /// belong to an earlier episode.
    first_round: u32,
    schema: Schema,
    /// The world has admitted this robot (blocks before that are not for it yet).
    joined: bool,
    control: VecDeque<Control>,
    anticipated: BTreeMap<(u32, u16), Pending>,
    /// Realized pieces not yet folded, by (round, sender).
    realized: BTreeMap<(u32, u16), Pending>,
    /// Requests received: (requester, the (sender, round) pairs it lacks).
    requests: Vec<(u16, Vec<(u16, u32)>)>,
    counters: RobotCounters,
}

impl Inbox {
    fn take(&mut self, topic: Topic, bytes: &[u8]) {
        match topic {
            Topic::Control => match Control::decode(bytes) {
                Ok(c) if c.robot == self.id || c.robot == ALL_ROBOTS => self.control.push_back(c),
                Ok(_) => {}
                Err(_) => self.counters.rejected_control += 1,
            },
            Topic::Blocks => match wire::decode_for(bytes, &self.schema) {
                Ok(view) => {
                    let meta = view.meta();
                    // A block from no teammate is dropped.
                    if meta.sender >= self.team {
                        self.counters.rejected += 1;
                        return;
                    }
                    // Belief reports are for the world; a robot not yet admitted cannot
                    // place a block (a restarted robot learns its round from Start).
                    if meta.kind == BlockKind::Snapshot || !self.joined {
                        return;
                    }
                    if meta.round > self.current_round.saturating_add(FUTURE_ROUNDS) {
                        self.counters.future += 1;
                        return;
                    }
                    let key = (meta.round, meta.sender);
                    match meta.kind {
                        BlockKind::Request => {
                            let wanted = view.iter().map(|(s, r)| (s as u16, r as u32)).collect();
                            self.requests.push((meta.sender, wanted));
                        }
                        BlockKind::Anticipated | BlockKind::PlannedReadings | BlockKind::ResourceChange => {
                            if meta.sender == self.id {
                                return;
                            }
                            if meta.round < self.current_round {
                                self.counters.stale += 1;
                                return;
                            }
                            let p = self.anticipated.entry(key).or_default();
                            if !first_copy_wins(p, meta.kind, &view, &mut self.counters) {
                                return;
                            }
                        }
                        // Realized pieces of every sender are kept, this robot's own
                        // included: a robot that restarted gets its own back this way.
                        BlockKind::Realized | BlockKind::ResourceRealized => {
                            if meta.round < self.first_round {
                                self.counters.stale += 1;
                                return;
                            }
                            let p = self.realized.entry(key).or_default();
                            if !first_copy_wins(p, meta.kind, &view, &mut self.counters) {
                                return;
                            }
                        }
                        BlockKind::Snapshot | BlockKind::PlannedVisits => return,
                    }
                    self.counters.received += 1;
                }
                Err(_) => self.counters.rejected += 1,
            },
            Topic::Actions => {}
        }
    }
}

/// Put a block's entries into the piece of `p` it fills, unless that piece is already
/// there: a repeat of the same content is a duplicate, different content under the same
/// (sender, round, kind) a conflicting replay that is refused. The first copy wins, as
/// in the ledger. Returns whether the block was taken.
fn first_copy_wins(p: &mut Pending, kind: BlockKind, view: &wire::BlockView<'_>, c: &mut RobotCounters) -> bool {
    let entries: Vec<(u32, f64)> = view.iter().collect();
    let resource = matches!(kind, BlockKind::ResourceChange | BlockKind::ResourceRealized);
    let same = if resource {
        p.resource
            .as_ref()
            .map(|r| r.iter().map(|(k, v)| (k as u32, v)).eq(entries.iter().copied()))
    } else {
        p.epistemic.as_ref().map(|(k, e)| *k == kind && *e == entries)
    };
    match same {
        Some(true) => c.duplicates += 1,
        Some(false) => c.rejected += 1,
        None if resource => p.resource = Some(SparseVec::from_pairs(entries)),
        None => p.epistemic = Some((kind, entries)),
    }
    same.is_none()
}

/// The entries of a block to publish.
enum Entries<'a> {
    /// A sparse vector in natural-parameter or resource coordinates.
    Sparse(&'a SparseVec),
    /// Planned readings: one (unknown, accuracy) entry per reading.
    Readings(&'a [Reading]),
    /// A request: (robot, round) pairs, sorted by robot.
    Wanted(&'a [(u16, u32)]),
}

/// Encode a block straight into the transport's loaned buffer (no intermediate copy of
/// the entries) and publish it.
fn publish_block(
    t: &mut dyn Transport,
    meta: &BlockMeta,
    entries: Entries<'_>,
    counters: &mut RobotCounters,
) -> Result<(), RuntimeError> {
    publish_block_to(t, None, meta, entries, counters)
}

/// [`publish_block`], waking only `to` when given (see [`Transport::publish_to`]).
fn publish_block_to(
    t: &mut dyn Transport,
    to: Option<&[Addressee]>,
    meta: &BlockMeta,
    entries: Entries<'_>,
    counters: &mut RobotCounters,
) -> Result<(), RuntimeError> {
    let count = match &entries {
        Entries::Sparse(s) => s.nnz(),
        Entries::Readings(r) => r.len(),
        Entries::Wanted(w) => w.len(),
    };
    let len = wire::block_len(count, meta.encoding);
    let mut result: Result<usize, WireError> = Ok(0);
    let mut fill = |buf: &mut [u8]| {
        result = match &entries {
            Entries::Sparse(s) => wire::encode_into(buf, meta, s),
            Entries::Readings(r) => {
                let idx: Vec<u16> = r.iter().map(|x| x.unknown as u16).collect();
                let val: Vec<f64> = r.iter().map(|x| x.accuracy).collect();
                wire::encode_entries_into(buf, meta, &idx, &val)
            }
            Entries::Wanted(w) => {
                let idx: Vec<u16> = w.iter().map(|x| x.0).collect();
                let val: Vec<f64> = w.iter().map(|x| f64::from(x.1)).collect();
                wire::encode_entries_into(buf, meta, &idx, &val)
            }
        };
        // The encoder writes nothing when it refuses; never let a loan go out holding
        // an earlier sample's bytes: zeros are rejected by every receiver.
        if result.is_err() {
            buf.fill(0);
        }
    };
    match to {
        Some(to) => t.publish_to(Topic::Blocks, to, len, &mut fill)?,
        None => t.publish(Topic::Blocks, len, &mut fill)?,
    }
    result.map_err(|e| RuntimeError::Protocol(format!("encoding a {} block: {e}", meta.kind.name())))?;
    counters.sent += 1;
    Ok(())
}

/// A realized message with its values as they travel in `encoding`.
fn as_sent(r: Realized, encoding: Encoding) -> Realized {
    match encoding {
        Encoding::F64 => r,
        Encoding::F32 => Realized {
            increment: SparseVec::from_pairs(
                r.increment
                    .iter()
                    .map(|(k, v)| (k as u32, encoding.round_trip(v)))
                    .collect(),
            ),
            consumed: r.consumed,
        },
    }
}

fn send_ctl(t: &mut dyn Transport, c: Control) -> Result<(), TransportError> {
    t.publish(Topic::Actions, CONTROL_LEN, &mut |buf| {
        buf.copy_from_slice(c.as_bytes())
    })
}

/// One robot process's state across episodes.
struct Robot<'s> {
    spec: &'s TeamSpec,
    cfg: RsConfig,
    id: usize,
    inbox: Inbox,
    rover: Rover,
    family: Finite,
    /// Exact fusion: increments go through the ledger one by one (and can be repaired).
    exact: bool,
    /// Realized messages the world's manifests announced: round → (robots, when heard).
    expected: BTreeMap<u32, (u64, Instant)>,
    /// Realized resource changes held, by (global round, sender), for rho and for answers.
    resources: BTreeMap<(u32, u16), SparseVec>,
    last_request: Option<Instant>,
}

impl Robot<'_> {
    fn meta(&self, kind: BlockKind, sender: u16, round: u32) -> BlockMeta {
        BlockMeta {
            family: FamilyKind::Finite,
            kind,
            encoding: self.spec.encoding,
            sender,
            round,
            dim: self.inbox.schema.dim_for(kind),
        }
    }

    /// Start episode `e`, whose first global round is `first`, at global round `round`.
    fn begin_episode(&mut self, e: u64, round: u32) {
        let layout = Layout::draw(&self.cfg, self.spec.seed, self.spec.trial + e);
        self.rover = Rover::new(
            self.id,
            &self.cfg,
            &layout.rocks,
            layout.starts[self.id],
            &self.spec.arm,
            None,
        );
        self.inbox.first_round = self.spec.global_round(e, 0);
        self.inbox.current_round = round;
        self.inbox.anticipated.clear();
        self.inbox.realized.clear();
        self.expected.clear();
        self.resources.clear();
        self.last_request = None;
    }

    /// The local round (within the episode) of global round `round`, if it is in it.
    fn local(&self, round: u32) -> Option<u32> {
        let local = round.checked_sub(self.inbox.first_round)?;
        (local < self.cfg.rounds()).then_some(local)
    }

    /// Whether the ledger holds (sender, round)'s realized increment.
    fn has_increment(&self, sender: u16, round: u32) -> bool {
        self.local(round)
            .is_some_and(|l| self.rover.ledger().contains(&IncrementId::realized(sender, l)))
    }

    /// Whether both pieces of (sender, round)'s realized message are folded in.
    fn holds(&self, sender: u16, round: u32) -> bool {
        self.has_increment(sender, round) && self.resources.contains_key(&(round, sender))
    }

    /// Whether both pieces of (sender, round)'s realized message are held or waiting to be folded.
    fn has_or_pending(&self, sender: u16, round: u32) -> bool {
        let pending = self.inbox.realized.get(&(round, sender));
        let inc = self.has_increment(sender, round) || pending.is_some_and(|p| p.epistemic.is_some());
        let res = self.resources.contains_key(&(round, sender)) || pending.is_some_and(|p| p.resource.is_some());
        inc && res
    }

    /// The realized messages the manifests announced that this robot lacks, at most
    /// `max`, sorted by sender (exact fusion only; other rules cannot repair).
    fn missing(&self, max: usize, settled: bool) -> Vec<(u16, u32)> {
        if !self.exact {
            return Vec::new();
        }
        let now = Instant::now();
        let mut out = Vec::new();
        for (&round, &(mask, heard)) in &self.expected {
            if settled && now.duration_since(heard) < REQUEST_GRACE {
                continue;
            }
            for s in 0..self.spec.robots as u16 {
                if mask >> s & 1 == 1 && !self.has_or_pending(s, round) {
                    out.push((s, round));
                    if out.len() == max {
                        out.sort_unstable();
                        return out;
                    }
                }
            }
        }
        out.sort_unstable();
        out
    }

    /// Fold every realized piece that has arrived (a fusion point of Algorithm 1).
    fn absorb(&mut self) {
        if !self.exact {
            return;
        }
        let arrived = std::mem::take(&mut self.inbox.realized);
        for ((round, sender), p) in arrived {
            let Some(local) = self.local(round) else {
                self.inbox.counters.stale += 1;
                continue;
            };
            if let Some((_, entries)) = p.epistemic {
                match self
                    .rover
                    .fold(usize::from(sender), local, SparseVec::from_pairs(entries))
                {
                    Ok(Admission::Added) => {}
                    Ok(Admission::Duplicate) => self.inbox.counters.duplicates += 1,
                    Err(_) => self.inbox.counters.rejected += 1,
                }
            }
            if let Some(res) = p.resource {
                match self.resources.get(&(round, sender)) {
                    Some(held) if *held == res => self.inbox.counters.duplicates += 1,
                    Some(_) => self.inbox.counters.rejected += 1,
                    None => {
                        let consumed = Realized::from_blocks(SparseVec::new(), &res).consumed;
                        if consumed.iter().all(|&r| r < self.cfg.rocks) {
                            self.rover.consume(&consumed);
                            self.resources.insert((round, sender), res);
                        } else {
                            self.inbox.counters.rejected += 1;
                        }
                    }
                }
            }
        }
        if !self.family.is_proper(self.rover.eta()) {
            self.inbox.counters.improper += 1;
        }
    }

    /// Take in manifests, answer requests, and ask for what is missing.
    fn after_poll(&mut self, t: &mut dyn Transport) -> Result<(), RuntimeError> {
        while let Some(k) = self
            .inbox
            .control
            .iter()
            .position(|c| c.kind() == ControlKind::Manifest)
        {
            let m = self.inbox.control.remove(k).expect("found");
            if self.local(m.round).is_some() {
                self.expected.entry(m.round).or_insert((m.t_recv_ns, Instant::now()));
            }
        }
        let requests = std::mem::take(&mut self.inbox.requests);
        for (_, wanted) in requests {
            for (sender, round) in wanted {
                self.answer(t, sender, round)?;
            }
        }
        if self.last_request.is_none_or(|at| at.elapsed() >= REQUEST_RETRY) {
            let missing = self.missing(REQUEST_MAX, true);
            if !missing.is_empty() {
                let mut meta = self.meta(BlockKind::Request, self.id as u16, self.inbox.current_round);
                // Round numbers need every bit: requests always travel in f64.
                meta.encoding = Encoding::F64;
                publish_block(t, &meta, Entries::Wanted(&missing), &mut self.inbox.counters)?;
                self.inbox.counters.requests += 1;
                self.last_request = Some(Instant::now());
            }
        }
        Ok(())
    }

    /// Publish again the pieces of (sender, round)'s realized message this robot holds.
    fn answer(&mut self, t: &mut dyn Transport, sender: u16, round: u32) -> Result<(), RuntimeError> {
        let Some(local) = self.local(round) else {
            return Ok(());
        };
        if let Some(inc) = self.rover.ledger().get(&IncrementId::realized(sender, local)).cloned() {
            let meta = self.meta(BlockKind::Realized, sender, round);
            publish_block(t, &meta, Entries::Sparse(&inc), &mut self.inbox.counters)?;
            self.inbox.counters.retransmitted += 1;
        }
        if let Some(res) = self.resources.get(&(round, sender)).cloned() {
            let meta = self.meta(BlockKind::ResourceRealized, sender, round);
            publish_block(t, &meta, Entries::Sparse(&res), &mut self.inbox.counters)?;
            self.inbox.counters.retransmitted += 1;
        }
        Ok(())
    }

    fn pump(&mut self, t: &mut dyn Transport, timeout: Duration) -> Result<(), RuntimeError> {
        let inbox = &mut self.inbox;
        t.poll(timeout, &mut |tp, b| inbox.take(tp, b))?;
        self.after_poll(t)
    }

    /// Pump until `done` holds (true) or `patience` has passed: then fail in strict mode
    /// (naming `what`), or return false in tolerant mode. Folds arrivals when `fold`.
    fn wait(
        &mut self,
        t: &mut dyn Transport,
        patience: Duration,
        fold: bool,
        what: &dyn Fn() -> String,
        done: &dyn Fn(&Self) -> bool,
    ) -> Result<bool, RuntimeError> {
        let deadline = Instant::now() + patience;
        loop {
            if fold {
                self.absorb();
            }
            if done(self) {
                return Ok(true);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                if self.spec.tolerant {
                    return Ok(false);
                }
                return Err(RuntimeError::Timeout(format!("robot {}: {}", self.id, what())));
            }
            self.pump(t, left.min(REQUEST_RETRY))?;
        }
    }

    /// Wait for the world's next message of one of `kinds`, and take it.
    fn next_control(
        &mut self,
        t: &mut dyn Transport,
        kinds: &[ControlKind],
        what: &str,
    ) -> Result<Control, RuntimeError> {
        let deadline = Instant::now() + self.control_patience();
        loop {
            if let Some(k) = self.inbox.control.iter().position(|c| kinds.contains(&c.kind())) {
                return Ok(self.inbox.control.remove(k).expect("found"));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(RuntimeError::Timeout(format!("robot {}: {what}", self.id)));
            }
            self.pump(t, left.min(REQUEST_RETRY))?;
        }
    }

    /// Handshake: say Hello until the world answers Start, then Ready. A Start with
    /// `arg` 1 admits a robot mid-run (restarted, or `rejoin`ing after losing touch) at
    /// round `round`; it starts that episode with the prior and repairs.
    fn join(&mut self, t: &mut dyn Transport, rejoin: bool) -> Result<(), RuntimeError> {
        let (id, team) = (self.id, self.spec.robots as u16);
        self.inbox.joined = false;
        let started = Instant::now();
        // Tells this admission from an earlier one of the same robot (a restart).
        let nonce = monotonic_ns() ^ u64::from(std::process::id()) << 48;
        let start = loop {
            let mut hello = Control::new(ControlKind::Hello, id as u16, team, 0, 0);
            hello.t_send_ns = self.spec.fingerprint();
            hello.t_recv_ns = nonce;
            // The world sums the counters of every process, once each.
            hello.arg = std::process::id() as i32;
            send_ctl(t, hello)?;
            let inbox = &mut self.inbox;
            t.poll(Duration::from_millis(20), &mut |tp, b| inbox.take(tp, b))?;
            if let Some(k) = self.inbox.control.iter().position(|c| c.kind() == ControlKind::Start) {
                let s = self.inbox.control.remove(k).expect("found");
                // Keep the manifests a rejoining robot is sent right after its Start.
                self.inbox.control.retain(|c| c.kind() == ControlKind::Manifest);
                break s;
            }
            if started.elapsed() > self.spec.startup_timeout {
                return Err(RuntimeError::Timeout(format!("robot {id}: no Start from the world")));
            }
        };
        let episode = u64::from(start.round / self.cfg.rounds());
        if (start.arg == 1 || rejoin) && (!self.spec.tolerant || episode >= self.spec.episodes) {
            return Err(RuntimeError::Protocol(format!(
                "robot {id}: admitted mid-run at round {} outside a tolerant run of {} episodes",
                start.round, self.spec.episodes
            )));
        }
        self.begin_episode(episode, start.round);
        self.inbox.joined = true;
        send_ctl(t, Control::new(ControlKind::Ready, id as u16, team, start.round, 0))?;
        Ok(())
    }

    /// How long to wait for the world's next message. A tolerant world may itself wait
    /// a phase timeout for a dead robot (and another for its realized message) before it
    /// goes on, so its robots wait longer before they conclude they lost touch.
    fn control_patience(&self) -> Duration {
        if self.spec.tolerant {
            self.spec.phase_timeout * 3
        } else {
            self.spec.phase_timeout
        }
    }

    /// A `RoundDone` or `Bye` carrying the counters, with the transport's fault
    /// injector's taken in now.
    fn report(&mut self, t: &dyn Transport, kind: ControlKind, round: u32) -> Control {
        let f = t.fault_stats();
        let c = &mut self.inbox.counters;
        (c.dropped, c.delayed, c.duplicated) = (f.dropped, f.delayed, f.duplicated);
        let ids = self
            .rover
            .ledger()
            .ids()
            .map(|i| (i.round + self.inbox.first_round, i.sender));
        let digest = id_digest(ids);
        let words = self.inbox.counters.to_words(self.rover.ledger().len() as u64, digest);
        Control::new(kind, self.id as u16, self.spec.robots as u16, round, 0).with_words(&words)
    }
}

/// Run robot `id` of the team described by `spec` until the world shuts the team down.
pub fn run_robot(t: &mut dyn Transport, spec: &TeamSpec, id: usize) -> Result<RobotCounters, RuntimeError> {
    let cfg = spec.config();
    if spec.arm.oracle || spec.arm.fusion.is_none() {
        return Err(RuntimeError::Unsupported(format!(
            "arm {} (a team shares beliefs and never sees the truth)",
            spec.arm.name
        )));
    }
    let exact = spec.arm.fusion == Some(FusionRule::Exact);
    if spec.tolerant && !exact {
        return Err(RuntimeError::Unsupported(format!(
            "arm {} in tolerant mode: only exact fusion (CF) can fold late increments and repair",
            spec.arm.name
        )));
    }
    let layout = Layout::draw(&cfg, spec.seed, spec.trial);
    let team = spec.robots as u16;
    let mut me = Robot {
        spec,
        cfg,
        id,
        inbox: Inbox {
            id: id as u16,
            team,
            current_round: 0,
            first_round: 0,
            schema: crate::team::rocksample::schema(cfg.rocks, spec.robots),
            joined: false,
            control: VecDeque::new(),
            anticipated: BTreeMap::new(),
            realized: BTreeMap::new(),
            requests: Vec::new(),
            counters: RobotCounters::default(),
        },
        rover: Rover::new(id, &cfg, &layout.rocks, layout.starts[id], &spec.arm, None),
        family: Finite::binary(cfg.rocks).expect("at least one rock"),
        exact,
        expected: BTreeMap::new(),
        resources: BTreeMap::new(),
        last_request: None,
    };

    // A tolerant robot that loses touch with the world (a phase times out, e.g. because
    // the world presumed it dead) says Hello again and is admitted like a restarted one.
    let mut rejoin = false;
    loop {
        me.join(t, rejoin)?;
        match play(&mut me, t) {
            Ok(()) => return Ok(me.inbox.counters),
            Err(RuntimeError::Timeout(what)) if spec.tolerant => {
                eprintln!("{what}; saying Hello to the world again");
                rejoin = true;
            }
            Err(e) => return Err(e),
        }
    }
}

/// The rounds and episodes, from the robot's admission until the world's last Shutdown.
fn play(me: &mut Robot<'_>, t: &mut dyn Transport) -> Result<(), RuntimeError> {
    let spec = me.spec;
    let cfg = me.cfg;
    let id = me.id;
    let team = spec.robots as u16;
    let exact = me.exact;
    let mut episode = u64::from(me.inbox.first_round / cfg.rounds());
    let phase = spec.phase_timeout;
    let coordinated = matches!(spec.arm.planning, Planning::Coordinated(_));
    let pcfg = match spec.arm.planning {
        Planning::Coordinated(c) => Some(c),
        Planning::Naive => None,
    };

    loop {
        let msg = me.next_control(
            t,
            &[ControlKind::RoundStart, ControlKind::Shutdown],
            "no round start or shutdown from the world",
        )?;
        if msg.kind() == ControlKind::Shutdown {
            // End of an episode: finish the repair, report the belief; exit after the last.
            // (Within half a phase, so that the report reaches a world that waits a phase.)
            me.wait(
                t,
                phase / 2,
                true,
                &|| "repair at the end of the episode".into(),
                &|r| r.missing(usize::MAX, false).is_empty(),
            )?;
            let snap = SparseVec::from_dense(me.rover.eta());
            let meta = me.meta(BlockKind::Snapshot, id as u16, msg.round);
            publish_block(t, &meta, Entries::Sparse(&snap), &mut me.inbox.counters)?;
            let bye = me.report(t, ControlKind::Bye, msg.round);
            send_ctl(t, bye)?;
            if msg.arg != 0 {
                return Ok(());
            }
            episode += 1;
            me.begin_episode(episode, msg.round);
            continue;
        }
        // Blocks carry the run's global round; the rover counts rounds within its episode.
        let round = msg.round;
        let local = msg.t / cfg.period;
        let order = msg.order();
        let mut seen = vec![false; spec.robots];
        let unique = order
            .iter()
            .all(|&r| r < spec.robots && !std::mem::replace(&mut seen[r], true));
        if msg.team != team
            || !unique
            || msg.t % cfg.period != 0
            || round < me.inbox.current_round
            || me.local(round) != Some(local)
        {
            return Err(RuntimeError::Protocol(format!(
                "robot {id}: a round start that does not fit this team (team {}, order {order:?}, step {}, round {round})",
                msg.team, msg.t
            )));
        }
        me.inbox.current_round = round;
        me.inbox.anticipated.retain(|k, _| k.0 >= round);
        let me_active = order.contains(&id);
        let mut done = Control::new(ControlKind::RoundDone, id as u16, team, round, 0);
        if me_active {
            // Plan on every realized message announced so far (tolerant: wait a little
            // for the ones still missing, asking for them, then go on without).
            me.wait(
                t,
                if spec.tolerant { spec.wait } else { phase },
                true,
                &|| "realized messages".into(),
                &|r| r.missing(1, false).is_empty(),
            )?;
            me.rover.begin_round(local, (msg.x, msg.y));
            let before: Vec<u16> = if coordinated {
                order.iter().take_while(|&&r| r != id).map(|&r| r as u16).collect()
            } else {
                Vec::new()
            };
            // Predecessors one at a time, each with its own bounded wait (tolerant), so
            // a skipped slot does not eat into the wait for the next one.
            for &s in &before {
                let arrived = me.wait(
                    t,
                    if spec.tolerant { spec.wait } else { phase },
                    false,
                    &|| format!("the anticipated message of robot {s} in round {round}"),
                    &|r: &Robot| {
                        r.inbox
                            .anticipated
                            .get(&(round, s))
                            .is_some_and(|p| p.epistemic.is_some() && p.resource.is_some())
                    },
                )?;
                if !arrived {
                    me.inbox.counters.skipped += 1;
                }
            }
            done.t_recv_ns = monotonic_ns();
            let received: Vec<AnticipatedMessage<FinitePlan>> = before
                .iter()
                .filter_map(|s| {
                    let p = me.inbox.anticipated.remove(&(round, *s))?;
                    let pc = pcfg.expect("coordinated");
                    // Tolerant mode plans with whatever part arrived.
                    let epistemic = p.epistemic.map(|(kind, entries)| match kind {
                        BlockKind::PlannedReadings => Epistemic::Plan(FinitePlan {
                            readings: entries
                                .iter()
                                .map(|&(u, a)| Reading {
                                    unknown: u,
                                    accuracy: a,
                                })
                                .collect(),
                        }),
                        _ => Epistemic::Mean(SparseVec::from_pairs(entries)),
                    });
                    Some(AnticipatedMessage {
                        sender: *s,
                        round,
                        epistemic: epistemic.filter(|_| pc.epistemic != EpistemicMode::Off),
                        resource: p.resource.filter(|_| pc.pragmatic),
                    })
                })
                .collect();
            if !me.family.is_proper(me.rover.eta()) {
                me.inbox.counters.improper += 1;
            }
            let c = me.rover.plan(&received);
            if coordinated {
                let empty = SparseVec::new();
                let (kind, entries) = match &c.message.epistemic {
                    Some(Epistemic::Plan(p)) => (BlockKind::PlannedReadings, Entries::Readings(&p.readings)),
                    Some(Epistemic::Mean(s)) => (BlockKind::Anticipated, Entries::Sparse(s)),
                    None => (BlockKind::Anticipated, Entries::Sparse(&empty)),
                };
                // Only the next robot in the order acts on the anticipated message now
                // (the later ones find it when their own predecessor wakes them): the
                // first piece wakes no one, the second wakes the successor.
                let next: Vec<Addressee> = order
                    .iter()
                    .skip_while(|&&r| r != id)
                    .nth(1)
                    .map(|&r| Addressee::Robot(r))
                    .into_iter()
                    .collect();
                let meta = me.meta(kind, id as u16, round);
                publish_block_to(t, Some(&[]), &meta, entries, &mut me.inbox.counters)?;
                let res = c.message.resource.as_ref().unwrap_or(&empty);
                done.t_send_ns = monotonic_ns();
                let meta = me.meta(BlockKind::ResourceChange, id as u16, round);
                publish_block_to(t, Some(&next), &meta, Entries::Sparse(res), &mut me.inbox.counters)?;
            }
            // Act.
            for step in 0..cfg.period {
                let tt = msg.t + step;
                if tt >= cfg.horizon || me.rover.has_exited() {
                    break;
                }
                let a = me.rover.next_action(tt);
                send_ctl(
                    t,
                    Control::new(ControlKind::Act, id as u16, team, round, tt).with_action(a),
                )?;
                let is_answer = |c: &Control| c.kind() == ControlKind::Step && c.t == tt && c.round == round;
                let deadline = Instant::now() + me.control_patience();
                let step_msg = loop {
                    if let Some(k) = me.inbox.control.iter().position(is_answer) {
                        break me.inbox.control.remove(k).expect("found");
                    }
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        return Err(RuntimeError::Timeout(format!(
                            "robot {id}: the world's answer to step {tt}"
                        )));
                    }
                    me.pump(t, left.min(REQUEST_RETRY))?;
                };
                let (res, cell) = step_msg.step_value();
                let rock_ok = |r: Option<usize>| r.is_none_or(|r| r < cfg.rocks);
                let inside = (0..cfg.size).contains(&cell.0) && (0..cfg.size).contains(&cell.1);
                if !rock_ok(res.reading.map(|r| r.0)) || !rock_ok(res.sampled) || !inside {
                    return Err(RuntimeError::Protocol(format!(
                        "robot {id}: the world's answer to step {tt} names a rock or cell outside the map"
                    )));
                }
                me.rover.observe(&res, cell);
            }
            // Publish the realized increment and consumption.
            // The robot's own message as its teammates decode it (f32 rounds), so that
            // every robot holds the same bits.
            let r = as_sent(me.rover.realized(), spec.encoding);
            let meta = me.meta(BlockKind::Realized, id as u16, round);
            publish_block(t, &meta, Entries::Sparse(&r.increment), &mut me.inbox.counters)?;
            let meta = me.meta(BlockKind::ResourceRealized, id as u16, round);
            publish_block(t, &meta, Entries::Sparse(&r.resource()), &mut me.inbox.counters)?;
            if exact {
                // The robot's own message goes through the inbox like a teammate's.
                let own = me.inbox.realized.entry((round, id as u16)).or_default();
                own.epistemic = Some((
                    BlockKind::Realized,
                    r.increment.iter().map(|(k, v)| (k as u32, v)).collect(),
                ));
                own.resource = Some(r.resource());
            }
        }
        // Fuse the realized messages of every active robot.
        let fuse_start = monotonic_ns();
        let others: Vec<u16> = order.iter().filter(|&&r| r != id).map(|&r| r as u16).collect();
        if exact {
            me.absorb();
            if !spec.tolerant {
                me.wait(
                    t,
                    phase,
                    true,
                    &|| format!("realized increments of {others:?} in round {round}"),
                    &|r| others.iter().all(|s| r.holds(*s, round)),
                )?;
            }
        } else {
            // Naive and covariance-intersection fusion take a round's messages together.
            me.wait(
                t,
                phase,
                false,
                &|| format!("realized increments of {others:?} in round {round}"),
                &|r| {
                    others.iter().all(|s| {
                        r.inbox
                            .realized
                            .get(&(round, *s))
                            .is_some_and(|p| p.epistemic.is_some() && p.resource.is_some())
                    })
                },
            )?;
            let mut msgs: Vec<(usize, Realized)> = others
                .iter()
                .map(|s| {
                    let p = me.inbox.realized.remove(&(round, *s)).expect("waited for");
                    let (_, entries) = p.epistemic.expect("waited for");
                    (
                        usize::from(*s),
                        Realized::from_blocks(SparseVec::from_pairs(entries), &p.resource.expect("waited for")),
                    )
                })
                .collect();
            if me_active {
                msgs.push((id, as_sent(me.rover.realized(), spec.encoding)));
            }
            let refs: Vec<(usize, &Realized)> = msgs.iter().map(|(s, m)| (*s, m)).collect();
            me.inbox.counters.rejected += me.rover.fuse(local, &refs) as u64;
            me.inbox.realized.retain(|k, _| k.0 > round);
        }
        done.fuse_ns = monotonic_ns() - fuse_start;
        let words = me.report(t, ControlKind::RoundDone, round).words();
        send_ctl(t, done.with_words(&words))?;
    }
}
