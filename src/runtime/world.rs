//! The world's side of a team: it owns the truth, announces each round and its
//! commitment order (drawn from the seeded stream), takes each robot's action and
//! returns its observation, and keeps the data log from which the centralized posterior
//! is computed. It never sends a robot the truth. It also watches the increment blocks
//! on the team's topic, so that it can count them, their sizes, and the ones that fail
//! validation, and keeps every realized block of the episode, the archive from which
//! it tells the robots what exists (the manifest after each round) and answers repair
//! requests that the robots could not satisfy among themselves.
//!
//! In tolerant mode ([`TeamSpec::tolerant`]) a robot that stays silent for the phase
//! timeout is presumed dead and the team goes on without it (its commitment slot and its
//! actions are skipped); a robot that says Hello again (restarted) is admitted at the
//! next round start, and rebuilds the shared belief by repair. The centralized posterior
//! it is checked against counts the readings of every realized message that was
//! published (a robot killed mid-round never published the readings of that round).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;

use super::protocol::{ALL_ROBOTS, CONTROL_LEN, Control, ControlKind, id_digest, monotonic_ns};
use super::robot::{FUTURE_ROUNDS, RobotCounters};
use super::transport::{Addressee, Topic, Transport};
use super::{RuntimeError, TeamSpec};
use crate::experiment::rocksample::{central_logodds, central_logodds_where, commit_order, logodds_kl};
use crate::family::{ConjugateFamily, Finite};
use crate::testbed::rocksample::{Action, Layout, World};
use crate::wire::{self, BlockKind, Schema};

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
    fn new() -> Self {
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

/// One episode as the world saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeReport {
    /// Trial index.
    pub trial: u64,
    /// Discounted team reward.
    pub reward: f64,
    /// Rounds played.
    pub rounds: u32,
    /// Every robot's (step, action) sequence.
    pub actions: Vec<Vec<(u32, Action)>>,
    /// The robots that reported a belief at the end (every robot, unless one was dead).
    pub reported: Vec<u16>,
    /// Their final natural parameters (from their snapshot blocks), in `reported` order.
    pub final_eta: Vec<Vec<f64>>,
    /// The centralized posterior from the world's data log.
    pub central: Vec<f64>,
    /// The centralized posterior over the readings of the realized messages that were
    /// published (equal to `central` unless a robot died mid-round).
    pub published_central: Vec<f64>,
    /// Mean over robots of `KL(q_central ‖ q_robot)` at the end.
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
    /// Blocks that failed validation (dropped, no belief changed).
    pub rejected_blocks: u64,
    /// The same, by cause: the wire error's name, or `UnknownSender`.
    pub rejected_by_cause: BTreeMap<String, u64>,
    /// Control messages that failed validation.
    pub rejected_control: u64,
    /// Latency and size histograms.
    pub hist: Histograms,
    /// Wall-clock duration of the run after the handshake.
    pub elapsed: Duration,
    /// Repair and fault-tolerance figures.
    pub resilience: Resilience,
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
    /// Blocks the world republished from its archive.
    pub archive_answers: u64,
    /// Request blocks seen.
    pub requests_seen: u64,
    /// Sum over robot processes of their last reported counters.
    pub robots: RobotCounters,
}

struct Watch {
    schema: Schema,
    team: u16,
    /// The current round: blocks far beyond it are refused.
    current_round: u32,
    /// First round of the current episode (the archive holds only this episode).
    first_round: u32,
    control: Vec<Control>,
    kinds: BTreeMap<&'static str, KindStats>,
    snapshots: BTreeMap<(u32, u16), Vec<(u32, f64)>>,
    /// Realized pieces of the episode as first seen: (round, sender, kind code) → bytes.
    archive: BTreeMap<(u32, u16, u8), Vec<u8>>,
    requests: Vec<(u16, Vec<(u16, u32)>)>,
    rejected_blocks: u64,
    rejected_by_cause: BTreeMap<String, u64>,
    rejected_control: u64,
    retransmitted_seen: u64,
    requests_seen: u64,
    hist: Histograms,
}

impl Watch {
    fn reject(&mut self, cause: &str) {
        self.rejected_blocks += 1;
        *self.rejected_by_cause.entry(cause.to_string()).or_default() += 1;
    }

    fn take(&mut self, topic: Topic, bytes: &[u8]) {
        match topic {
            Topic::Actions => match Control::decode(bytes) {
                Ok(c) if c.robot < self.team => self.control.push(c),
                _ => self.rejected_control += 1,
            },
            Topic::Blocks => match wire::decode_for(bytes, &self.schema) {
                Ok(view) if view.meta().sender < self.team => {
                    let m = view.meta();
                    if m.round > self.current_round.saturating_add(FUTURE_ROUNDS) {
                        self.reject("FarFuture");
                        return;
                    }
                    let kind = m.kind;
                    let k = self.kinds.entry(kind.name()).or_default();
                    k.blocks += 1;
                    k.payload += view.payload_bytes() as u64;
                    k.wire += view.wire_bytes() as u64;
                    self.hist
                        .block_size
                        .entry(kind.name())
                        .or_insert_with(|| Histogram::new_with_bounds(1, 1 << 30, 3).expect("valid bounds"))
                        .saturating_record(view.wire_bytes() as u64);
                    match kind {
                        BlockKind::Snapshot => {
                            self.snapshots.insert((m.round, m.sender), view.iter().collect());
                        }
                        BlockKind::Realized | BlockKind::ResourceRealized if m.round >= self.first_round => {
                            match self.archive.get(&(m.round, m.sender, kind.code())) {
                                Some(held) if held == bytes => self.retransmitted_seen += 1,
                                // The first copy is the one kept; a different one under
                                // the same id is a conflicting replay.
                                Some(_) => self.reject("ConflictingReplay"),
                                None => {
                                    self.archive.insert((m.round, m.sender, kind.code()), bytes.to_vec());
                                }
                            }
                        }
                        BlockKind::Request => {
                            self.requests_seen += 1;
                            let wanted = view.iter().map(|(s, r)| (s as u16, r as u32)).collect();
                            self.requests.push((m.sender, wanted));
                        }
                        _ => {}
                    }
                }
                Ok(_) => self.reject("UnknownSender"),
                Err(e) => {
                    // The error variant's name, e.g. "NonFinite" or "BadMagic".
                    let cause: String = format!("{e:?}").chars().take_while(|c| c.is_alphanumeric()).collect();
                    self.reject(&cause);
                }
            },
            Topic::Control => {}
        }
    }

    /// Remove and return the first message of `kind` from `robot` for `round` (any round if `None`).
    fn pop(&mut self, kind: ControlKind, robot: u16, round: Option<u32>, t: Option<u32>) -> Option<Control> {
        let k = self.control.iter().position(|c| {
            c.kind == kind as u8 && c.robot == robot && round.is_none_or(|r| c.round == r) && t.is_none_or(|x| c.t == x)
        })?;
        Some(self.control.remove(k))
    }

    /// Whether the realized message (both pieces) of (sender, round) has been seen.
    fn has_realized(&self, sender: u16, round: u32) -> bool {
        [BlockKind::Realized, BlockKind::ResourceRealized]
            .iter()
            .all(|k| self.archive.contains_key(&(round, sender, k.code())))
    }
}

/// One robot as the world knows it.
#[derive(Debug, Clone, Default)]
struct Member {
    alive: bool,
    /// The nonce of the process the world admitted (from its Hello).
    nonce: u64,
    /// Restarted and waiting to be admitted at the next round start.
    pending: Option<u64>,
    /// The process id of the admitted process and of the one waiting.
    pid: i32,
    pending_pid: i32,
    /// Counters last reported by the current process, and the sum over earlier ones.
    current: RobotCounters,
    earlier: RobotCounters,
}

struct Server<'s> {
    spec: &'s TeamSpec,
    w: Watch,
    members: Vec<Member>,
    /// Per requester and (sender, round): how often it has asked; the world answers
    /// from its archive from the second time on (the peers had their chance).
    asked: BTreeMap<(u16, u16, u32), u32>,
    /// Manifests of the episode so far: round → mask.
    manifests: BTreeMap<u32, u64>,
    res: Resilience,
    running: bool,
}

impl Server<'_> {
    /// Send a control message; one addressed to a robot wakes only that robot.
    fn send(&self, t: &mut dyn Transport, c: Control) -> Result<(), RuntimeError> {
        let mut fill = |b: &mut [u8]| b.copy_from_slice(c.as_bytes());
        if c.robot == ALL_ROBOTS {
            t.publish(Topic::Control, CONTROL_LEN, &mut fill)?;
        } else {
            t.publish_to(
                Topic::Control,
                &[Addressee::Robot(usize::from(c.robot))],
                CONTROL_LEN,
                &mut fill,
            )?;
        }
        Ok(())
    }

    fn team(&self) -> u16 {
        self.spec.robots as u16
    }

    fn alive(&self) -> Vec<u16> {
        (0..self.team())
            .filter(|&r| self.members[usize::from(r)].alive)
            .collect()
    }

    fn presume_dead(&mut self, r: u16) {
        let m = &mut self.members[usize::from(r)];
        if m.alive {
            m.alive = false;
            self.res.crashes += 1;
        }
    }

    /// Poll, then handle Hellos of restarted robots and answer repeated requests.
    fn pump(&mut self, t: &mut dyn Transport, timeout: Duration) -> Result<(), RuntimeError> {
        let w = &mut self.w;
        t.poll(timeout, &mut |tp, b| w.take(tp, b))?;
        if !self.running {
            return Ok(());
        }
        for r in 0..self.team() {
            while let Some(hello) = self.w.pop(ControlKind::Hello, r, None, None) {
                if hello.t_send_ns != self.spec.fingerprint() || hello.team != self.team() {
                    return Err(other_settings(r));
                }
                let m = &self.members[usize::from(r)];
                if hello.t_recv_ns == m.nonce || m.pending == Some(hello.t_recv_ns) {
                    continue; // the admitted (or already queued) process saying Hello again
                }
                if !self.spec.tolerant {
                    return Err(RuntimeError::Protocol(format!(
                        "robot {r} restarted mid-run; only a tolerant team (--tolerate-faults) admits it again"
                    )));
                }
                self.presume_dead(r);
                let m = &mut self.members[usize::from(r)];
                (m.pending, m.pending_pid) = (Some(hello.t_recv_ns), hello.arg);
            }
        }
        let requests = std::mem::take(&mut self.w.requests);
        for (q, wanted) in requests {
            for (s, round) in wanted {
                let n = self.asked.entry((q, s, round)).or_default();
                *n += 1;
                if *n < 2 {
                    continue;
                }
                for kind in [BlockKind::Realized, BlockKind::ResourceRealized] {
                    if let Some(bytes) = self.w.archive.get(&(round, s, kind.code())) {
                        t.publish(Topic::Blocks, bytes.len(), &mut |b| b.copy_from_slice(bytes))?;
                        self.res.archive_answers += 1;
                    }
                }
            }
        }
        Ok(())
    }

    /// Take a robot's report (RoundDone or Bye): its counters.
    fn note_counters(&mut self, c: &Control) -> (u64, u64) {
        let (counters, held, digest) = RobotCounters::from_words(&c.words());
        self.members[usize::from(c.robot)].current = counters;
        (held, digest)
    }

    /// Wait for one message of `kind` from each robot of `from` still alive. In strict
    /// mode a silent robot fails the run; in tolerant mode it is presumed dead.
    fn collect(
        &mut self,
        t: &mut dyn Transport,
        what: &str,
        from: &[u16],
        kind: ControlKind,
        round: Option<u32>,
        step: Option<u32>,
    ) -> Result<BTreeMap<u16, Control>, RuntimeError> {
        let deadline = Instant::now() + self.spec.phase_timeout;
        let mut got: BTreeMap<u16, Control> = BTreeMap::new();
        loop {
            for &r in from {
                if !got.contains_key(&r) && self.members[usize::from(r)].alive {
                    if let Some(c) = self.w.pop(kind, r, round, step) {
                        got.insert(r, c);
                    }
                }
            }
            let waiting: Vec<u16> = from
                .iter()
                .copied()
                .filter(|r| !got.contains_key(r) && self.members[usize::from(*r)].alive)
                .collect();
            if waiting.is_empty() {
                // Messages from robots that died meanwhile are not used.
                got.retain(|r, _| self.members[usize::from(*r)].alive);
                return Ok(got);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                if !self.spec.tolerant {
                    return Err(RuntimeError::RobotSilent {
                        robots: waiting,
                        what: what.to_string(),
                        after: self.spec.phase_timeout,
                    });
                }
                for r in waiting {
                    self.presume_dead(r);
                }
                continue;
            }
            self.pump(t, left.min(Duration::from_millis(20)))?;
        }
    }

    /// Admit the restarted robots waiting to rejoin, at global round `round`: Start with
    /// their cell, the manifests of the episode so far, then wait for Ready.
    fn admit(&mut self, t: &mut dyn Transport, round: u32, world: &World) -> Result<(), RuntimeError> {
        for r in 0..self.team() {
            let Some(nonce) = self.members[usize::from(r)].pending else {
                continue;
            };
            let pos = world.position(usize::from(r));
            let mut c = Control::new(ControlKind::Start, r, self.team(), round, 0);
            (c.x, c.y, c.arg) = (pos.0, pos.1, 1);
            self.send(t, c)?;
            for (&mr, &mask) in &self.manifests {
                let mut m = Control::new(ControlKind::Manifest, r, self.team(), mr, 0);
                (m.t_recv_ns, m.arg) = (mask, 1);
                self.send(t, m)?;
            }
            // Half a phase: the robots already admitted are waiting for the round start.
            let deadline = Instant::now() + self.spec.phase_timeout / 2;
            let ready = loop {
                if let Some(k) = self
                    .w
                    .control
                    .iter()
                    .position(|c| c.kind == ControlKind::Ready as u8 && c.robot == r && c.round == round)
                {
                    self.w.control.remove(k);
                    break true;
                }
                if Instant::now() >= deadline || self.members[usize::from(r)].pending != Some(nonce) {
                    break false;
                }
                self.pump(t, Duration::from_millis(20))?;
            };
            let m = &mut self.members[usize::from(r)];
            if ready && m.pending == Some(nonce) {
                // A new process starts its counters from zero; one that only lost touch
                // goes on counting.
                if m.pending_pid != m.pid {
                    let last = std::mem::take(&mut m.current);
                    m.earlier.add(&last);
                }
                (m.alive, m.nonce, m.pid, m.pending) = (true, nonce, m.pending_pid, None);
                self.res.recoveries += 1;
            }
        }
        Ok(())
    }
}

fn other_settings(r: u16) -> RuntimeError {
    RuntimeError::Protocol(format!(
        "robot {r} runs a different team configuration (map, team size, seed, trial, episodes, arm, encoding, prior or fault tolerance); start every process with the same settings"
    ))
}

/// Run the world of the team described by `spec` until the episodes end (or, with
/// `stop_after`, until the first episode that ends after that much time).
pub fn run_world(t: &mut dyn Transport, spec: &TeamSpec) -> Result<WorldReport, RuntimeError> {
    run_world_for(t, spec, None)
}

/// [`run_world`], ending early after the episode during which `stop_after` has passed.
pub fn run_world_for(
    t: &mut dyn Transport,
    spec: &TeamSpec,
    stop_after: Option<Duration>,
) -> Result<WorldReport, RuntimeError> {
    let cfg = spec.config();
    let n = spec.robots;
    let team = n as u16;
    let layout = Layout::draw(&cfg, spec.seed, spec.trial);
    let mut sv = Server {
        spec,
        w: Watch {
            schema: crate::team::rocksample::schema(cfg.rocks, n),
            team,
            current_round: 0,
            first_round: 0,
            control: Vec::new(),
            kinds: BTreeMap::new(),
            snapshots: BTreeMap::new(),
            archive: BTreeMap::new(),
            requests: Vec::new(),
            rejected_blocks: 0,
            rejected_by_cause: BTreeMap::new(),
            rejected_control: 0,
            retransmitted_seen: 0,
            requests_seen: 0,
            hist: Histograms::new(),
        },
        members: vec![Member::default(); n],
        asked: BTreeMap::new(),
        manifests: BTreeMap::new(),
        res: Resilience::default(),
        running: false,
    };
    let family = Finite::binary(cfg.rocks).expect("at least one rock");

    // Handshake: answer every Hello with Start until every robot is Ready.
    let deadline = Instant::now() + spec.startup_timeout;
    let mut ready = BTreeSet::new();
    while ready.len() < n {
        if Instant::now() > deadline {
            let missing: Vec<usize> = (0..n).filter(|i| !ready.contains(&(*i as u16))).collect();
            return Err(RuntimeError::Timeout(format!("robots {missing:?} did not connect")));
        }
        sv.pump(t, Duration::from_millis(20))?;
        for r in 0..team {
            while let Some(hello) = sv.w.pop(ControlKind::Hello, r, None, None) {
                if hello.t_send_ns != spec.fingerprint() || hello.team != team {
                    return Err(other_settings(r));
                }
                let start = layout.starts[usize::from(r)];
                let mut c = Control::new(ControlKind::Start, r, team, 0, 0);
                c.x = start.0;
                c.y = start.1;
                sv.send(t, c)?;
                sv.members[usize::from(r)].nonce = hello.t_recv_ns;
                sv.members[usize::from(r)].pid = hello.arg;
            }
            if sv.w.pop(ControlKind::Ready, r, None, None).is_some() {
                ready.insert(r);
                sv.members[usize::from(r)].alive = true;
            }
        }
    }
    sv.running = true;
    let began = Instant::now();
    let coordinated = matches!(spec.arm.planning, crate::experiment::Planning::Coordinated(_));

    let mut episodes = Vec::with_capacity(spec.episodes.min(1 << 16) as usize);
    let mut total_rounds = 0u64;
    for e in 0..spec.episodes {
        let trial = spec.trial + e;
        let mut world = World::new(&cfg, spec.seed, trial);
        let mut reward = 0.0;
        let mut actions = vec![Vec::new(); n];
        let mut rounds = 0;
        sv.w.first_round = spec.global_round(e, 0);
        sv.w.archive.clear();
        sv.manifests.clear();
        sv.asked.clear();
        for local in 0..cfg.rounds() {
            let t0 = local * cfg.period;
            let round = spec.global_round(e, local);
            sv.w.current_round = round;
            sv.admit(t, round, &world)?;
            let alive = sv.alive();
            let active: Vec<usize> = alive
                .iter()
                .map(|&r| usize::from(r))
                .filter(|&i| !world.has_exited(i))
                .collect();
            sv.res.skipped_slots += (0..n).filter(|&i| !world.has_exited(i) && !sv.members[i].alive).count() as u64;
            if active.is_empty() || t0 >= cfg.horizon {
                break;
            }
            rounds += 1;
            let order = commit_order(spec.seed, trial, local, &active);
            let round_start = monotonic_ns();
            // One round start per live robot, carrying its cell (exited robots still fuse).
            let mut c = Control::new(ControlKind::RoundStart, ALL_ROBOTS, team, round, t0).with_order(&order);
            for &i in &alive {
                let pos = world.position(usize::from(i));
                c.robot = i;
                c.x = pos.0;
                c.y = pos.1;
                sv.send(t, c)?;
            }
            for step in 0..cfg.period {
                let tt = t0 + step;
                if tt >= cfg.horizon {
                    break;
                }
                let acting: Vec<u16> = order
                    .iter()
                    .filter(|&&i| !world.has_exited(i) && sv.members[i].alive)
                    .map(|&i| i as u16)
                    .collect();
                if acting.is_empty() {
                    break;
                }
                let got = sv.collect(
                    t,
                    &format!("action for step {tt}"),
                    &acting,
                    ControlKind::Act,
                    Some(round),
                    Some(tt),
                )?;
                let step_start = Instant::now();
                // The world applies the step's actions in robot-id order.
                for (r, msg) in &got {
                    let i = usize::from(*r);
                    let a = msg
                        .action_value()
                        .map_err(|e| RuntimeError::Protocol(format!("robot {i}: {e}")))?;
                    if matches!(a, Action::Sense(r) if r >= cfg.rocks) {
                        return Err(RuntimeError::Protocol(format!(
                            "robot {i} senses a rock that is not on this map ({a:?}); does it run the same team configuration?"
                        )));
                    }
                    let res = world.step(i, tt, a);
                    reward += cfg.discount.powi(tt as i32) * res.reward;
                    actions[i].push((tt, a));
                    sv.send(
                        t,
                        Control::new(ControlKind::Step, *r, team, round, tt).with_step(&res, world.position(i)),
                    )?;
                }
                sv.w.hist
                    .act_step
                    .saturating_record(step_start.elapsed().as_nanos() as u64);
            }
            let done = sv.collect(
                t,
                &format!("end of round {round}"),
                &alive,
                ControlKind::RoundDone,
                Some(round),
                None,
            )?;
            for c in done.values() {
                sv.note_counters(c);
            }
            // Every robot that finished the round has published its realized message
            // before saying so: wait until the world has seen them, then announce.
            let finished: Vec<u16> = order
                .iter()
                .map(|&r| r as u16)
                .filter(|r| done.contains_key(r))
                .collect();
            let wait_until = Instant::now() + spec.phase_timeout;
            while finished.iter().any(|&r| !sv.w.has_realized(r, round)) && Instant::now() < wait_until {
                sv.pump(t, Duration::from_millis(5))?;
            }
            let mask = (0..team)
                .filter(|&r| sv.w.has_realized(r, round))
                .fold(0u64, |m, r| m | 1 << r);
            sv.manifests.insert(round, mask);
            let mut m = Control::new(ControlKind::Manifest, ALL_ROBOTS, team, round, 0);
            m.t_recv_ns = mask;
            sv.send(t, m)?;
            // Latencies of complete rounds only (a robot that died took its timestamps with it).
            if coordinated && order.iter().all(|r| done.contains_key(&(*r as u16))) {
                let sends: Vec<u64> = order.iter().map(|r| done[&(*r as u16)].t_send_ns).collect();
                if let Some(&last) = sends.last() {
                    sv.w.hist.commitment.saturating_record(last.saturating_sub(round_start));
                }
                for k in 1..order.len() {
                    let recv = done[&(order[k] as u16)].t_recv_ns;
                    sv.w.hist.hop.saturating_record(recv.saturating_sub(sends[k - 1]));
                }
            }
            for c in done.values() {
                sv.w.hist.fusion.saturating_record(c.fuse_ns);
            }
        }
        total_rounds += u64::from(rounds);
        // End of the episode: every live robot finishes its repair and reports its belief.
        let end_round = spec.global_round(e, cfg.rounds());
        sv.w.current_round = end_round;
        let last = e + 1 == spec.episodes || stop_after.is_some_and(|d| began.elapsed() >= d);
        let mut bye = Control::new(ControlKind::Shutdown, ALL_ROBOTS, team, end_round, 0);
        bye.arg = i32::from(last);
        let alive = sv.alive();
        sv.send(t, bye)?;
        let byes = sv.collect(t, "goodbye", &alive, ControlKind::Bye, Some(end_round), None)?;
        // The snapshots travel on the block topic: let it drain.
        let deadline = Instant::now() + spec.phase_timeout;
        while byes.keys().any(|r| !sv.w.snapshots.contains_key(&(end_round, *r))) && Instant::now() < deadline {
            sv.pump(t, Duration::from_millis(5))?;
        }
        let central = central_logodds(&cfg, &world);
        let published: BTreeSet<(u32, u16)> =
            sv.w.archive
                .keys()
                .filter(|k| k.2 == BlockKind::Realized.code())
                .map(|k| (k.0, k.1))
                .collect();
        let first = spec.global_round(e, 0);
        let published_central = central_logodds_where(&cfg, &world, |robot, local| {
            published.contains(&(first + local, robot as u16))
        });
        let digest = id_digest(published.iter().copied());
        let exact = spec.arm.fusion == Some(crate::fusion::FusionRule::Exact);
        let mut report = EpisodeReport {
            trial,
            reward,
            rounds,
            actions,
            reported: Vec::new(),
            final_eta: Vec::new(),
            central,
            published_central,
            kl: 0.0,
            max_deviation: 0.0,
            published: published.len(),
            ledger_mismatch: Vec::new(),
            improper: Vec::new(),
        };
        for (r, c) in &byes {
            let (held, dig) = sv.note_counters(c);
            let Some(entries) = sv.w.snapshots.remove(&(end_round, *r)) else {
                if spec.tolerant {
                    continue; // counted as a missing report
                }
                return Err(RuntimeError::Protocol(format!("robot {r} sent no belief snapshot")));
            };
            let mut eta = vec![0.0; cfg.rocks];
            for (k, v) in entries {
                eta[k as usize] = v;
            }
            if exact && (held != published.len() as u64 || dig != digest) {
                report.ledger_mismatch.push(*r);
            }
            if !family.is_proper(&eta) {
                report.improper.push(*r);
            }
            let dev = eta
                .iter()
                .zip(&report.published_central)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            report.max_deviation = report.max_deviation.max(dev);
            report.reported.push(*r);
            report.final_eta.push(eta);
        }
        report.kl = report
            .final_eta
            .iter()
            .map(|eta| logodds_kl(&report.central, eta))
            .sum::<f64>()
            / report.final_eta.len().max(1) as f64;
        sv.w.snapshots.retain(|k, _| k.0 > end_round);
        episodes.push(report);
        if last {
            break;
        }
    }
    let mut res = sv.res.clone();
    res.retransmitted_seen = sv.w.retransmitted_seen;
    res.requests_seen = sv.w.requests_seen;
    for m in &sv.members {
        res.robots.add(&m.earlier);
        res.robots.add(&m.current);
    }
    Ok(WorldReport {
        episodes,
        rounds: total_rounds,
        kinds: sv.w.kinds,
        rejected_blocks: sv.w.rejected_blocks,
        rejected_by_cause: sv.w.rejected_by_cause,
        rejected_control: sv.w.rejected_control,
        hist: sv.w.hist,
        elapsed: began.elapsed(),
        resilience: res,
    })
}

/// A one-line summary of a run's repair figures (for logs and reports).
pub fn resilience_summary(r: &WorldReport) -> String {
    let x = &r.resilience;
    let mut s = String::new();
    let _ = write!(
        s,
        "crashes {}, recoveries {}, retransmitted {} (archive {}), requests {}",
        x.crashes, x.recoveries, x.retransmitted_seen, x.archive_answers, x.requests_seen
    );
    s
}
