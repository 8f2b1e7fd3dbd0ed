//! The world process's side of the round loop: [`Parties`] over messages. It tells each
//! robot its round start, collects the step's actions, answers with outcomes, collects
//! the round's end, announces the manifest; it admits restarted robots at round
//! boundaries and presumes silent ones dead (tolerant mode).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use super::super::protocol::{
    Body, ClockEstimate, Handshake, Hello, Kind, Manifest, Message, RobotCounters, Roster, RoundStart, Start, Step,
    monotonic_ns,
};
use super::super::spec::Phase;
use super::super::trace;
use super::super::transport::{Addressee, Topic, Transport};
use super::super::{RuntimeError, TeamSpec};
use super::report::Resilience;
use super::watch::Watch;
use crate::round::{Parties, Referee, RoundInfo};
use crate::testbed::{Outcome, Testbed, TestbedWorld};
use crate::wire::BlockKind;

/// One robot as the world knows it.
#[derive(Debug, Clone, Default)]
pub(super) struct Member {
    pub alive: bool,
    /// The nonce of the process the world admitted (from its Hello).
    pub nonce: u64,
    /// Restarted and waiting to be admitted at the next round start.
    pub pending: Option<u64>,
    /// The process id of the admitted process and of the one waiting.
    pub pid: u32,
    pub pending_pid: u32,
    /// The block publisher of the latest process admitted or waiting (from its Hello).
    pub publisher: Option<u128>,
    /// Counters last reported by the current process, and the sum over earlier ones.
    pub current: RobotCounters,
    pub earlier: RobotCounters,
    /// The waiting process's Hello: its send time (robot's clock) and when the world
    /// received it (world's clock), echoed in its Start.
    pub pending_hello: (u64, u64),
    /// The latest process's clock offset from its handshake (its Ready).
    pub clock: Option<ClockEstimate>,
}

pub(super) struct Server<'s, T: Testbed> {
    pub spec: &'s TeamSpec<T>,
    /// Whose clock the commitment phase and hop are read on.
    pub clocks: super::Clocks,
    pub w: Watch<T>,
    pub members: Vec<Member>,
    /// Per requester and (sender, round): how often it has asked; the world answers
    /// from its archive from the second time on (the peers had their chance).
    pub asked: BTreeMap<(u16, u16, u32), u32>,
    /// Manifests of the episode so far: round → robots seen and their digests.
    pub manifests: BTreeMap<u32, Manifest>,
    pub res: Resilience,
    pub running: bool,
    /// The current episode.
    pub episode: u64,
    /// Hellos refused for not proving the run's secret.
    pub unauthenticated_hellos: u64,
}

pub(super) fn other_settings(r: u16) -> RuntimeError {
    RuntimeError::OtherSpecification(r)
}

impl<T: Testbed> Server<'_, T> {
    /// Send a control message to its addressee alone.
    pub fn send(&self, t: &mut dyn Transport, c: &Message<T>) -> Result<(), RuntimeError> {
        let bytes = c.to_bytes();
        t.publish_to(
            Topic::Control,
            &[Addressee::Robot(usize::from(c.robot))],
            bytes.len(),
            &mut |b| {
                b.copy_from_slice(&bytes);
                Ok(())
            },
        )?;
        Ok(())
    }

    pub fn team(&self) -> u16 {
        self.spec.team()
    }

    pub fn alive(&self) -> Vec<u16> {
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

    /// Record the block publisher of robot `r`'s authentic Hello, and the actions
    /// publisher it came from: admitted from now on.
    pub fn admit_publisher(&mut self, r: u16, hello: &Hello) {
        self.w.admit_actions(r, hello.nonce);
        let id = u128::from_le_bytes(hello.publisher);
        if id != 0 {
            self.w.admit_publisher(r, id);
            self.members[usize::from(r)].publisher = Some(id);
        }
    }

    /// Tell robots `to` the block publishers admitted now (the world's, then each
    /// robot's latest): a robot takes blocks only from those a roster named.
    pub fn announce(&self, t: &mut dyn Transport, to: &[u16]) -> Result<(), RuntimeError> {
        let team = self.team();
        let ids = std::iter::once(t.block_publisher())
            .chain(self.members.iter().map(|m| m.publisher))
            .collect();
        let roster = Roster { ids };
        for &r in to {
            self.send(t, &Message::new(r, team, 0, Body::Roster(roster.clone())))?;
        }
        Ok(())
    }

    /// Whether robot `r`'s Hello proves the run's secret; one that does not is counted
    /// and refused (a warning names the pid it claims, once per run).
    pub fn authentic(&mut self, r: u16, hello: &Hello) -> bool {
        if self.spec.secret().verify_hello(r, hello) {
            return true;
        }
        self.unauthenticated_hellos += 1;
        if self.unauthenticated_hellos == 1 {
            tracing::warn!(
                "refused a Hello as robot {r} (claiming pid {}) that does not prove the run's secret; \
                 later ones are only counted",
                hello.pid
            );
        }
        false
    }

    /// Poll, then handle Hellos of restarted robots and answer repeated requests.
    pub fn pump(&mut self, t: &mut dyn Transport, timeout: Duration) -> Result<(), RuntimeError> {
        let w = &mut self.w;
        t.poll_from(timeout, &mut |tp, o, b| w.take(tp, o, b))?;
        if !self.running {
            return Ok(());
        }
        for r in 0..self.team() {
            while let Some(msg) = self.w.pop(Kind::Hello, r, None, &|_| true) {
                let received_ns = monotonic_ns();
                let Body::Hello(hello) = msg.body else {
                    unreachable!("kind checked")
                };
                if !self.authentic(r, &hello) {
                    continue;
                }
                if hello.fingerprint != self.spec.fingerprint() {
                    return Err(other_settings(r));
                }
                let m = &self.members[usize::from(r)];
                if hello.nonce == m.nonce || m.pending == Some(hello.nonce) {
                    continue; // the admitted (or already queued) process saying Hello again
                }
                if !self.spec.tolerant() {
                    return Err(RuntimeError::RestartedStrict(r));
                }
                self.presume_dead(r);
                self.admit_publisher(r, &hello);
                let m = &mut self.members[usize::from(r)];
                (m.pending, m.pending_pid) = (Some(hello.nonce), hello.pid);
                m.pending_hello = (hello.sent_ns, received_ns);
            }
        }
        let requests = std::mem::take(&mut self.w.requests);
        let team = self.spec.team();
        for (q, wanted) in requests {
            for (s, round) in wanted {
                // Index team + sender asks for an anticipated message: answered at once,
                // waking only the robot that asked. A realized message is answered from
                // the second request on (the peers had their chance).
                let (sender, kinds, to): (u16, &[BlockKind], Option<[Addressee; 1]>) = if s >= team {
                    (
                        s - team,
                        &BlockKind::ANTICIPATED_PIECES,
                        Some([Addressee::Robot(usize::from(q))]),
                    )
                } else {
                    let n = self.asked.entry((q, s, round)).or_default();
                    *n = n.saturating_add(1);
                    if *n < 2 {
                        continue;
                    }
                    (s, &BlockKind::REALIZED_PIECES, None)
                };
                for kind in kinds {
                    if let Some(bytes) = self.w.archive.get(&(round, sender, kind.code())) {
                        let mut fill = |b: &mut [u8]| {
                            b.copy_from_slice(bytes);
                            Ok(())
                        };
                        t.publish_for(Topic::Blocks, to.as_ref().map(|a| a.as_slice()), bytes.len(), &mut fill)?;
                        self.res.archive_answers += 1;
                    }
                }
            }
        }
        Ok(())
    }

    /// Wait for one message of `kind` for `round` from each robot of `from` still alive
    /// that `also` accepts. In strict mode a silent robot fails the run; in tolerant
    /// mode it is presumed dead.
    pub fn collect(
        &mut self,
        t: &mut dyn Transport,
        what: &dyn Fn() -> String,
        from: &[u16],
        kind: Kind,
        round: u32,
        also: &dyn Fn(&Message<T>) -> bool,
    ) -> Result<BTreeMap<u16, Message<T>>, RuntimeError> {
        let phase = match kind {
            Kind::Act => Phase::Act,
            Kind::RoundDone => Phase::Fusion,
            _ => Phase::Round,
        };
        let deadline = Instant::now() + self.spec.timeout(phase);
        let mut got: BTreeMap<u16, Message<T>> = BTreeMap::new();
        loop {
            for &r in from {
                if !got.contains_key(&r)
                    && self.members[usize::from(r)].alive
                    && let Some(c) = self.w.pop(kind, r, Some(round), also)
                {
                    got.insert(r, c);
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
                if !self.spec.tolerant() {
                    return Err(RuntimeError::RobotSilent {
                        robots: waiting,
                        what: what(),
                        after: self.spec.timeout(phase),
                        phase: phase.name(),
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

    /// With every robot presumed dead, wait (up to the start-up timeout) for one to say
    /// Hello again rather than play empty rounds, which would run through the episodes
    /// without a pause to hear Hellos; [`RuntimeError::TeamLost`] if none does.
    pub fn await_anyone(&mut self, t: &mut dyn Transport) -> Result<(), RuntimeError> {
        let waiting = |sv: &Self| sv.members.iter().all(|m| !m.alive && m.pending.is_none());
        if !waiting(self) {
            return Ok(());
        }
        let after = self.spec.startup_timeout();
        let deadline = Instant::now() + after;
        tracing::warn!("every robot is presumed dead; waiting up to {after:?} for one to say Hello again");
        while waiting(self) {
            if Instant::now() >= deadline {
                return Err(RuntimeError::TeamLost { after });
            }
            self.pump(t, Duration::from_millis(20))?;
        }
        Ok(())
    }

    /// Admit the restarted robots waiting to rejoin, at global round `round`: Start with
    /// their state, the manifests of the episode so far, then wait for Ready.
    pub fn admit(&mut self, t: &mut dyn Transport, round: u32, world: &T::World) -> Result<(), RuntimeError> {
        let team = self.team();
        for r in 0..team {
            let Some(nonce) = self.members[usize::from(r)].pending else {
                continue;
            };
            // The team learns the new process's publisher before it can publish.
            let to: Vec<u16> = (0..team)
                .filter(|&k| k == r || self.members[usize::from(k)].alive)
                .collect();
            self.announce(t, &to)?;
            let state = world.state(usize::from(r));
            self.send(
                t,
                &Message::new(
                    r,
                    team,
                    round,
                    Body::Start(Start {
                        rejoin: true,
                        nonce,
                        clock: Handshake {
                            hello_sent_ns: self.members[usize::from(r)].pending_hello.0,
                            hello_received_ns: self.members[usize::from(r)].pending_hello.1,
                            sent_ns: monotonic_ns(),
                        },
                        state,
                    }),
                ),
            )?;
            for (&mr, m) in &self.manifests {
                let body = Body::Manifest(Manifest {
                    replay: true,
                    ..m.clone()
                });
                self.send(t, &Message::new(r, team, mr, body))?;
            }
            // Half the repair timeout: the robots already admitted are waiting for the
            // round start.
            let deadline = Instant::now() + self.spec.timeout(Phase::Repair) / 2;
            let ready = loop {
                if let Some(msg) = self.w.pop(Kind::Ready, r, Some(round), &|_| true) {
                    if let Body::Ready(clock) = msg.body {
                        self.members[usize::from(r)].clock = Some(clock);
                    }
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

/// The world's round loop over messages: a [`Server`] and the transport, with the
/// round's timestamps for the latency histograms.
pub(super) struct Remote<'a, 's, T: Testbed> {
    pub sv: &'a mut Server<'s, T>,
    pub t: &'a mut dyn Transport,
    pub round_start: u64,
    pub step_start: Option<Instant>,
}

impl<T: Testbed> Remote<'_, '_, T> {
    fn global(&self, local: u32) -> u32 {
        self.sv.spec.global_round(self.sv.episode, local)
    }
}

impl<T: Testbed> Parties<T> for Remote<'_, '_, T> {
    type Error = RuntimeError;

    fn alive(&self, robot: usize) -> bool {
        self.sv.members[robot].alive
    }

    fn prepare(&mut self, referee: &Referee<T>) -> Result<(), RuntimeError> {
        if referee.next_round() >= self.sv.spec.rounds() {
            return Ok(());
        }
        let round = self.global(referee.next_round());
        self.sv.w.current_round = round;
        self.sv.await_anyone(self.t)?;
        self.sv.admit(self.t, round, referee.world())
    }

    /// One round start per live robot, carrying its state (finished robots still fuse).
    fn start(&mut self, referee: &Referee<T>, info: &RoundInfo) -> Result<(), RuntimeError> {
        let sv = &mut *self.sv;
        let world = referee.world();
        let n = sv.members.len();
        sv.res.skipped_slots += (0..n).filter(|&i| world.is_active(i) && !sv.members[i].alive).count() as u64;
        let round = sv.spec.global_round(sv.episode, info.round);
        // The round's span closes at the end of `end_round`.
        trace::begin("round", Some(round));
        let _span = trace::span("round start", Some(round));
        self.round_start = monotonic_ns();
        let order: Vec<u16> = info.order.iter().map(|&r| r as u16).collect();
        for i in sv.alive() {
            let body = Body::RoundStart(RoundStart {
                t: info.t0,
                state: world.state(usize::from(i)),
                order: order.clone(),
            });
            sv.send(self.t, &Message::new(i, sv.team(), round, body))?;
        }
        Ok(())
    }

    fn act(&mut self, t: u32, acting: &[usize]) -> Result<Vec<(usize, T::Action)>, RuntimeError> {
        let round = self.global(t / T::timing(self.sv.spec.config()).period);
        let from: Vec<u16> = acting.iter().map(|&i| i as u16).collect();
        let waiting = trace::span("wait", Some(round));
        let got = self.sv.collect(
            self.t,
            &|| format!("action for step {t}"),
            &from,
            Kind::Act,
            round,
            &|c| matches!(c.body, Body::Act { t: x, .. } if x == t),
        )?;
        drop(waiting);
        self.step_start = Some(Instant::now());
        Ok(got
            .into_iter()
            .map(|(r, msg)| match msg.body {
                Body::Act { action, .. } => (usize::from(r), action),
                _ => unreachable!("filtered by kind"),
            })
            .collect())
    }

    fn observe(&mut self, t: u32, outcomes: &[(usize, Outcome<T::Obs>)]) -> Result<(), RuntimeError> {
        let round = self.global(t / T::timing(self.sv.spec.config()).period);
        let _span = trace::span("act", Some(round));
        for (i, out) in outcomes {
            let body = Body::Step(Step {
                t,
                reward: out.reward,
                obs: out.obs.clone(),
            });
            self.sv
                .send(self.t, &Message::new(*i as u16, self.sv.team(), round, body))?;
        }
        if let Some(s) = self.step_start.take() {
            self.sv.w.hist.act_step.saturating_record(s.elapsed().as_nanos() as u64);
        }
        Ok(())
    }

    fn end_round(&mut self, _referee: &Referee<T>, info: &RoundInfo) -> Result<(), RuntimeError> {
        super::end_round(self, info)
    }
}
