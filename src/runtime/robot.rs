//! The robot's side of a team (Algorithm 1 for one robot, over a [`Transport`]): wait
//! for the anticipated blocks of the robots ordered before it, plan, publish its own
//! anticipated blocks, act for T steps with the world, publish its realized blocks, and
//! fuse what it receives. The phases are those of [`Rover`], the same code the
//! in-process experiment runs.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use super::protocol::{ALL_ROBOTS, Control, ControlKind, monotonic_ns};
use super::transport::{Topic, Transport, TransportError};
use super::{RuntimeError, TeamSpec};
use crate::family::{FamilyKind, FinitePlan, Reading, SparseVec};
use crate::plan::{AnticipatedMessage, Epistemic, EpistemicMode};
use crate::team::rocksample::{Realized, Rover};
use crate::testbed::rocksample::Layout;
use crate::wire::{self, BlockKind, BlockMeta, Schema, WireError};

/// Counters a robot keeps about the blocks it saw.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RobotCounters {
    /// Blocks published.
    pub sent: u64,
    /// Blocks from teammates accepted.
    pub received: u64,
    /// Blocks that failed validation and were dropped.
    pub rejected: u64,
    /// Control messages that failed validation and were dropped.
    pub rejected_control: u64,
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
    /// Blocks of earlier rounds are no longer wanted.
    current_round: u32,
    schema: Schema,
    control: VecDeque<Control>,
    anticipated: BTreeMap<(u32, u16), Pending>,
    realized: BTreeMap<(u32, u16), Pending>,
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
                    if meta.sender == self.id {
                        return;
                    }
                    // A block from no teammate, or for a round already fused, is dropped.
                    if meta.sender >= self.team || meta.round < self.current_round {
                        self.counters.rejected += 1;
                        return;
                    }
                    self.counters.received += 1;
                    let key = (meta.round, meta.sender);
                    let entries: Vec<(u32, f64)> = view.iter().collect();
                    let sparse = || SparseVec::from_pairs(entries.clone());
                    match meta.kind {
                        BlockKind::Anticipated | BlockKind::PlannedReadings => {
                            self.anticipated.entry(key).or_default().epistemic = Some((meta.kind, entries.clone()))
                        }
                        BlockKind::ResourceChange => self.anticipated.entry(key).or_default().resource = Some(sparse()),
                        BlockKind::Realized => {
                            self.realized.entry(key).or_default().epistemic = Some((meta.kind, entries.clone()))
                        }
                        BlockKind::ResourceRealized => self.realized.entry(key).or_default().resource = Some(sparse()),
                        _ => {}
                    }
                }
                Err(_) => self.counters.rejected += 1,
            },
            Topic::Actions => {}
        }
    }
}

/// The entries of a block to publish.
enum Entries<'a> {
    /// A sparse vector in natural-parameter or resource coordinates.
    Sparse(&'a SparseVec),
    /// Planned readings: one (unknown, accuracy) entry per reading.
    Readings(&'a [Reading]),
}

/// Encode a block straight into the transport's loaned buffer (no intermediate copy of
/// the entries) and publish it.
fn publish_block(
    t: &mut dyn Transport,
    meta: &BlockMeta,
    entries: Entries<'_>,
    counters: &mut RobotCounters,
) -> Result<(), RuntimeError> {
    let count = match &entries {
        Entries::Sparse(s) => s.nnz(),
        Entries::Readings(r) => r.len(),
    };
    let len = wire::block_len(count, meta.encoding);
    let mut result: Result<usize, WireError> = Ok(0);
    t.publish(Topic::Blocks, len, &mut |buf| {
        result = match &entries {
            Entries::Sparse(s) => wire::encode_into(buf, meta, s),
            Entries::Readings(r) => {
                let idx: Vec<u16> = r.iter().map(|x| x.unknown as u16).collect();
                let val: Vec<f64> = r.iter().map(|x| x.accuracy).collect();
                wire::encode_entries_into(buf, meta, &idx, &val)
            }
        };
        // The encoder writes nothing when it refuses; never let a loan go out holding
        // an earlier sample's bytes: zeros are rejected by every receiver.
        if result.is_err() {
            buf.fill(0);
        }
    })?;
    result.map_err(|e| RuntimeError::Protocol(format!("encoding a {} block: {e}", meta.kind.name())))?;
    counters.sent += 1;
    Ok(())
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
    let new_rover = |e: u64| {
        let layout = Layout::draw(&cfg, spec.seed, spec.trial + e);
        Rover::new(id, &cfg, &layout.rocks, layout.starts[id], &spec.arm, None)
    };
    let mut episode = 0u64;
    let mut rover = new_rover(episode);
    let rocks = cfg.rocks as u32;
    let mut inbox = Inbox {
        id: id as u16,
        team: spec.robots as u16,
        current_round: 0,
        schema: crate::team::rocksample::schema(cfg.rocks),
        control: VecDeque::new(),
        anticipated: BTreeMap::new(),
        realized: BTreeMap::new(),
        counters: RobotCounters::default(),
    };
    let team = spec.robots as u16;
    let meta = |kind: BlockKind, round: u32, dim: u32| BlockMeta {
        family: FamilyKind::Finite,
        kind,
        encoding: spec.encoding,
        sender: id as u16,
        round,
        dim,
    };
    let send_ctl = |t: &mut dyn Transport, c: Control| -> Result<(), TransportError> {
        t.publish(Topic::Actions, super::protocol::CONTROL_LEN, &mut |buf| {
            buf.copy_from_slice(c.as_bytes())
        })
    };

    // Start-up handshake: say Hello until the world answers Start, then Ready.
    let started = Instant::now();
    loop {
        let mut hello = Control::new(ControlKind::Hello, id as u16, team, 0, 0);
        hello.t_send_ns = spec.fingerprint();
        send_ctl(t, hello)?;
        t.poll(Duration::from_millis(20), &mut |tp, b| inbox.take(tp, b))?;
        if inbox.control.iter().any(|c| c.kind() == ControlKind::Start) {
            inbox.control.retain(|c| c.kind() != ControlKind::Start);
            break;
        }
        if started.elapsed() > spec.startup_timeout {
            return Err(RuntimeError::Timeout(format!("robot {id}: no Start from the world")));
        }
    }
    send_ctl(t, Control::new(ControlKind::Ready, id as u16, team, 0, 0))?;

    let phase = spec.phase_timeout;
    // Wait until `done` holds, pumping the transport; time out after `phase`.
    macro_rules! wait_for {
        ($what:expr, $done:expr) => {{
            let deadline = Instant::now() + phase;
            while !$done(&inbox) {
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    return Err(RuntimeError::Timeout(format!("robot {id}: {}", $what)));
                }
                t.poll(left.min(Duration::from_millis(100)), &mut |tp, b| inbox.take(tp, b))?;
            }
        }};
    }
    let coordinated = matches!(spec.arm.planning, crate::experiment::Planning::Coordinated(_));
    let pcfg = match spec.arm.planning {
        crate::experiment::Planning::Coordinated(c) => Some(c),
        crate::experiment::Planning::Naive => None,
    };

    loop {
        wait_for!("no round start or shutdown from the world", |ib: &Inbox| ib
            .control
            .iter()
            .any(|c| matches!(c.kind(), ControlKind::RoundStart | ControlKind::Shutdown)));
        let pos = inbox
            .control
            .iter()
            .position(|c| matches!(c.kind(), ControlKind::RoundStart | ControlKind::Shutdown));
        let msg = inbox.control.remove(pos.expect("checked")).expect("present");
        if msg.kind() == ControlKind::Shutdown {
            // End of an episode: report the belief; exit after the last one.
            let snap = SparseVec::from_dense(rover.eta());
            publish_block(
                t,
                &meta(BlockKind::Snapshot, msg.round, rocks),
                Entries::Sparse(&snap),
                &mut inbox.counters,
            )?;
            send_ctl(t, Control::new(ControlKind::Bye, id as u16, team, msg.round, 0))?;
            if msg.arg != 0 {
                return Ok(inbox.counters);
            }
            episode += 1;
            rover = new_rover(episode);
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
        if msg.team != team || !unique || msg.t % cfg.period != 0 || round < inbox.current_round {
            return Err(RuntimeError::Protocol(format!(
                "robot {id}: a round start that does not fit this team (team {}, order {order:?}, step {}, round {round})",
                msg.team, msg.t
            )));
        }
        let me_active = order.contains(&id);
        let mut done = Control::new(ControlKind::RoundDone, id as u16, team, round, 0);
        if me_active {
            rover.begin_round(local, (msg.x, msg.y));
            // Plan.
            let before: Vec<u16> = if coordinated {
                order.iter().take_while(|&&r| r != id).map(|&r| r as u16).collect()
            } else {
                Vec::new()
            };
            wait_for!(
                format!("anticipated messages of {before:?} in round {round}"),
                |ib: &Inbox| before.iter().all(|s| ib
                    .anticipated
                    .get(&(round, *s))
                    .is_some_and(|p| p.epistemic.is_some() && p.resource.is_some()))
            );
            done.t_recv_ns = monotonic_ns();
            let received: Vec<AnticipatedMessage<FinitePlan>> = before
                .iter()
                .map(|s| {
                    let p = inbox.anticipated.remove(&(round, *s)).expect("waited for");
                    let pc = pcfg.expect("coordinated");
                    let (kind, entries) = p.epistemic.expect("waited for");
                    AnticipatedMessage {
                        sender: *s,
                        round,
                        epistemic: (pc.epistemic != EpistemicMode::Off).then(|| match kind {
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
                        }),
                        resource: pc.pragmatic.then(|| p.resource.expect("waited for")),
                    }
                })
                .collect();
            let c = rover.plan(&received);
            if coordinated {
                let empty = SparseVec::new();
                let (kind, entries) = match &c.message.epistemic {
                    Some(Epistemic::Plan(p)) => (BlockKind::PlannedReadings, Entries::Readings(&p.readings)),
                    Some(Epistemic::Mean(s)) => (BlockKind::Anticipated, Entries::Sparse(s)),
                    None => (BlockKind::Anticipated, Entries::Sparse(&empty)),
                };
                publish_block(t, &meta(kind, round, rocks), entries, &mut inbox.counters)?;
                let res = c.message.resource.as_ref().unwrap_or(&empty);
                done.t_send_ns = monotonic_ns();
                publish_block(
                    t,
                    &meta(BlockKind::ResourceChange, round, rocks),
                    Entries::Sparse(res),
                    &mut inbox.counters,
                )?;
            }
            // Act.
            for step in 0..cfg.period {
                let tt = msg.t + step;
                if tt >= cfg.horizon || rover.has_exited() {
                    break;
                }
                let a = rover.next_action(tt);
                send_ctl(
                    t,
                    Control::new(ControlKind::Act, id as u16, team, round, tt).with_action(a),
                )?;
                wait_for!(format!("the world's answer to step {tt}"), |ib: &Inbox| ib
                    .control
                    .iter()
                    .any(|c| c.kind() == ControlKind::Step && c.t == tt && c.round == round));
                let k = inbox
                    .control
                    .iter()
                    .position(|c| c.kind() == ControlKind::Step && c.t == tt && c.round == round)
                    .expect("waited for");
                let step_msg = inbox.control.remove(k).expect("present");
                let (res, cell) = step_msg.step_value();
                let rock_ok = |r: Option<usize>| r.is_none_or(|r| r < cfg.rocks);
                let inside = (0..cfg.size).contains(&cell.0) && (0..cfg.size).contains(&cell.1);
                if !rock_ok(res.reading.map(|r| r.0)) || !rock_ok(res.sampled) || !inside {
                    return Err(RuntimeError::Protocol(format!(
                        "robot {id}: the world's answer to step {tt} names a rock or cell outside the map"
                    )));
                }
                rover.observe(&res, cell);
            }
            // Publish the realized increment and consumption.
            let r = rover.realized();
            publish_block(
                t,
                &meta(BlockKind::Realized, round, rocks),
                Entries::Sparse(&r.increment),
                &mut inbox.counters,
            )?;
            publish_block(
                t,
                &meta(BlockKind::ResourceRealized, round, rocks),
                Entries::Sparse(&r.resource()),
                &mut inbox.counters,
            )?;
        }
        // Fuse the realized messages of every active robot, in sender order.
        let fuse_start = monotonic_ns();
        let others: Vec<u16> = order.iter().filter(|&&r| r != id).map(|&r| r as u16).collect();
        wait_for!(
            format!("realized increments of {others:?} in round {round}"),
            |ib: &Inbox| others.iter().all(|s| ib
                .realized
                .get(&(round, *s))
                .is_some_and(|p| p.epistemic.is_some() && p.resource.is_some()))
        );
        let mut msgs: Vec<(usize, Realized)> = others
            .iter()
            .map(|s| {
                let p = inbox.realized.remove(&(round, *s)).expect("waited for");
                let (_, entries) = p.epistemic.expect("waited for");
                (
                    usize::from(*s),
                    Realized::from_blocks(SparseVec::from_pairs(entries), &p.resource.expect("waited for")),
                )
            })
            .collect();
        if me_active {
            msgs.push((id, rover.realized()));
        }
        msgs.sort_by_key(|m| m.0);
        let refs: Vec<(usize, &Realized)> = msgs.iter().map(|(s, m)| (*s, m)).collect();
        inbox.counters.rejected += rover.fuse(local, &refs) as u64;
        // Forget what is left of this round (anticipated blocks of later robots).
        inbox.current_round = round + 1;
        inbox.anticipated.retain(|k, _| k.0 > round);
        inbox.realized.retain(|k, _| k.0 > round);
        done.fuse_ns = monotonic_ns() - fuse_start;
        send_ctl(t, done)?;
    }
}
