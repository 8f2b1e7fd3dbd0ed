//! The world's side of a team: it owns the truth, announces each round and its
//! commitment order (drawn from the seeded stream), takes each robot's action and
//! returns its observation, and keeps the data log from which the centralized posterior
//! is computed. It never sends a robot the truth. It also watches the increment blocks
//! on the team's topic, so that it can count them, their sizes, and the ones that fail
//! validation.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;

use super::protocol::{ALL_ROBOTS, CONTROL_LEN, Control, ControlKind, monotonic_ns};
use super::transport::{Topic, Transport};
use super::{RuntimeError, TeamSpec};
use crate::experiment::rocksample::{central_logodds, commit_order, logodds_kl};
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
    /// Each robot's final natural parameter, from its snapshot block.
    pub final_eta: Vec<Vec<f64>>,
    /// The centralized posterior from the world's data log.
    pub central: Vec<f64>,
    /// Mean over robots of `KL(q_central ‖ q_robot)` at the end.
    pub kl: f64,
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
}

struct Watch {
    schema: Schema,
    team: u16,
    control: Vec<Control>,
    kinds: BTreeMap<&'static str, KindStats>,
    snapshots: BTreeMap<(u32, u16), Vec<(u32, f64)>>,
    rejected_blocks: u64,
    rejected_by_cause: BTreeMap<String, u64>,
    rejected_control: u64,
    hist: Histograms,
}

impl Watch {
    fn take(&mut self, topic: Topic, bytes: &[u8]) {
        match topic {
            Topic::Actions => match Control::decode(bytes) {
                Ok(c) if c.robot < self.team => self.control.push(c),
                _ => self.rejected_control += 1,
            },
            Topic::Blocks => match wire::decode_for(bytes, &self.schema) {
                Ok(view) if view.meta().sender < self.team => {
                    let kind = view.meta().kind;
                    let k = self.kinds.entry(kind.name()).or_default();
                    k.blocks += 1;
                    k.payload += view.payload_bytes() as u64;
                    k.wire += view.wire_bytes() as u64;
                    self.hist
                        .block_size
                        .entry(kind.name())
                        .or_insert_with(|| Histogram::new_with_bounds(1, 1 << 30, 3).expect("valid bounds"))
                        .saturating_record(view.wire_bytes() as u64);
                    if kind == BlockKind::Snapshot {
                        self.snapshots
                            .insert((view.meta().round, view.meta().sender), view.iter().collect());
                    }
                }
                Ok(_) => {
                    self.rejected_blocks += 1;
                    *self.rejected_by_cause.entry("UnknownSender".into()).or_default() += 1;
                }
                Err(e) => {
                    self.rejected_blocks += 1;
                    // The error variant's name, e.g. "NonFinite" or "BadMagic".
                    let cause: String = format!("{e:?}").chars().take_while(|c| c.is_alphanumeric()).collect();
                    *self.rejected_by_cause.entry(cause).or_default() += 1;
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
}

/// Run the world of the team described by `spec` until the episode ends.
pub fn run_world(t: &mut dyn Transport, spec: &TeamSpec) -> Result<WorldReport, RuntimeError> {
    let cfg = spec.config();
    let n = spec.robots;
    let team = n as u16;
    let layout = Layout::draw(&cfg, spec.seed, spec.trial);
    let mut w = Watch {
        schema: crate::team::rocksample::schema(cfg.rocks),
        team,
        control: Vec::new(),
        kinds: BTreeMap::new(),
        snapshots: BTreeMap::new(),
        rejected_blocks: 0,
        rejected_by_cause: BTreeMap::new(),
        rejected_control: 0,
        hist: Histograms::new(),
    };
    let send = |t: &mut dyn Transport, c: Control| {
        t.publish(Topic::Control, CONTROL_LEN, &mut |b| b.copy_from_slice(c.as_bytes()))
    };

    // Handshake: answer every Hello with Start until every robot is Ready.
    let deadline = Instant::now() + spec.startup_timeout;
    let mut ready = BTreeSet::new();
    while ready.len() < n {
        if Instant::now() > deadline {
            let missing: Vec<usize> = (0..n).filter(|i| !ready.contains(&(*i as u16))).collect();
            return Err(RuntimeError::Timeout(format!("robots {missing:?} did not connect")));
        }
        t.poll(Duration::from_millis(20), &mut |tp, b| w.take(tp, b))?;
        for r in 0..team {
            while let Some(hello) = w.pop(ControlKind::Hello, r, None, None) {
                if hello.t_send_ns != spec.fingerprint() || hello.team != team {
                    return Err(RuntimeError::Protocol(format!(
                        "robot {r} runs a different team configuration (map, team size, seed, trial, episodes, arm, encoding or prior); start every process with the same settings"
                    )));
                }
                let start = layout.starts[usize::from(r)];
                let mut c = Control::new(ControlKind::Start, r, team, 0, 0);
                c.x = start.0;
                c.y = start.1;
                send(t, c)?;
            }
            if w.pop(ControlKind::Ready, r, None, None).is_some() {
                ready.insert(r);
            }
        }
    }
    let began = Instant::now();

    // Wait for one message per robot in `from`, failing with the robots that stayed silent.
    macro_rules! collect {
        ($what:expr, $from:expr, $kind:expr, $round:expr, $t:expr) => {{
            let from: Vec<u16> = $from;
            let deadline = Instant::now() + spec.phase_timeout;
            let mut got: BTreeMap<u16, Control> = BTreeMap::new();
            loop {
                for &r in &from {
                    if !got.contains_key(&r) {
                        if let Some(c) = w.pop($kind, r, $round, $t) {
                            got.insert(r, c);
                        }
                    }
                }
                if got.len() == from.len() {
                    break got;
                }
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    let silent: Vec<u16> = from.iter().copied().filter(|r| !got.contains_key(r)).collect();
                    return Err(RuntimeError::RobotSilent {
                        robots: silent,
                        what: $what.to_string(),
                        after: spec.phase_timeout,
                    });
                }
                t.poll(left.min(Duration::from_millis(100)), &mut |tp, b| w.take(tp, b))?;
            }
        }};
    }

    let mut episodes = Vec::with_capacity(spec.episodes as usize);
    let mut total_rounds = 0u64;
    for e in 0..spec.episodes {
        let trial = spec.trial + e;
        let mut world = World::new(&cfg, spec.seed, trial);
        let mut reward = 0.0;
        let mut actions = vec![Vec::new(); n];
        let mut rounds = 0;
        for local in 0..cfg.rounds() {
            let t0 = local * cfg.period;
            let active: Vec<usize> = (0..n).filter(|&i| !world.has_exited(i)).collect();
            if active.is_empty() || t0 >= cfg.horizon {
                break;
            }
            rounds += 1;
            let round = spec.global_round(e, local);
            let order = commit_order(spec.seed, trial, local, &active);
            let round_start = monotonic_ns();
            // One round start per robot, carrying its cell (exited robots still fuse).
            let mut c = Control::new(ControlKind::RoundStart, ALL_ROBOTS, team, round, t0).with_order(&order);
            for i in 0..n {
                let pos = world.position(i);
                c.robot = i as u16;
                c.x = pos.0;
                c.y = pos.1;
                send(t, c)?;
            }
            for step in 0..cfg.period {
                let tt = t0 + step;
                if tt >= cfg.horizon {
                    break;
                }
                let acting: Vec<u16> = (0..n).filter(|&i| !world.has_exited(i)).map(|i| i as u16).collect();
                if acting.is_empty() {
                    break;
                }
                let got = collect!(
                    format!("action for step {tt}"),
                    acting.clone(),
                    ControlKind::Act,
                    Some(round),
                    Some(tt)
                );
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
                    send(
                        t,
                        Control::new(ControlKind::Step, *r, team, round, tt).with_step(&res, world.position(i)),
                    )?;
                }
                w.hist
                    .act_step
                    .saturating_record(step_start.elapsed().as_nanos() as u64);
            }
            let done = collect!(
                format!("end of round {round}"),
                (0..team).collect(),
                ControlKind::RoundDone,
                Some(round),
                None
            );
            if matches!(spec.arm.planning, crate::experiment::Planning::Coordinated(_)) {
                let sends: Vec<u64> = order.iter().map(|r| done[&(*r as u16)].t_send_ns).collect();
                if let Some(&last) = sends.last() {
                    w.hist.commitment.saturating_record(last.saturating_sub(round_start));
                }
                for k in 1..order.len() {
                    let recv = done[&(order[k] as u16)].t_recv_ns;
                    w.hist.hop.saturating_record(recv.saturating_sub(sends[k - 1]));
                }
            }
            for c in done.values() {
                w.hist.fusion.saturating_record(c.fuse_ns);
            }
        }
        total_rounds += u64::from(rounds);
        // End of the episode: every robot reports its belief.
        let end_round = spec.global_round(e, cfg.rounds());
        let mut bye = Control::new(ControlKind::Shutdown, ALL_ROBOTS, team, end_round, 0);
        bye.arg = i32::from(e + 1 == spec.episodes);
        send(t, bye)?;
        collect!("goodbye", (0..team).collect(), ControlKind::Bye, Some(end_round), None);
        // The snapshots travel on the block topic: let it drain.
        let deadline = Instant::now() + spec.phase_timeout;
        while (0..team).any(|r| !w.snapshots.contains_key(&(end_round, r))) && Instant::now() < deadline {
            t.poll(Duration::from_millis(20), &mut |tp, b| w.take(tp, b))?;
        }
        let central = central_logodds(&cfg, &world);
        let mut final_eta = Vec::with_capacity(n);
        for r in 0..team {
            let entries = w
                .snapshots
                .remove(&(end_round, r))
                .ok_or_else(|| RuntimeError::Protocol(format!("robot {r} sent no belief snapshot")))?;
            let mut eta = vec![0.0; cfg.rocks];
            for (k, v) in entries {
                eta[k as usize] = v;
            }
            final_eta.push(eta);
        }
        let kl = final_eta.iter().map(|eta| logodds_kl(&central, eta)).sum::<f64>() / n as f64;
        episodes.push(EpisodeReport {
            trial,
            reward,
            rounds,
            actions,
            final_eta,
            central,
            kl,
        });
    }
    Ok(WorldReport {
        episodes,
        rounds: total_rounds,
        kinds: w.kinds,
        rejected_blocks: w.rejected_blocks,
        rejected_by_cause: w.rejected_by_cause,
        rejected_control: w.rejected_control,
        hist: w.hist,
        elapsed: began.elapsed(),
    })
}
