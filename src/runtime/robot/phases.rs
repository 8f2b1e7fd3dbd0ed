//! The phases of a robot's round (Algorithm 1 for one robot): plan after the
//! predecessors' anticipated messages, act with the world, publish the realized message,
//! fuse; and the end of an episode.

use std::time::{Duration, Instant};

use super::super::RuntimeError;
use super::super::protocol::{Body, Kind, Message, RoundDone, RoundStart, monotonic_ns};
use super::super::spec::Phase;
use super::super::trace;
use super::super::transport::{Addressee, Transport};
use super::{ANTICIPATED_COPIES, Entries, Robot, publish_block, send_ctl};
use crate::family::SparseVec;
use crate::plan::{AnticipatedMessage, EpistemicMode, PlanCodec};
use crate::round::Realized;
use crate::round::member::PlanOf;
use crate::testbed::Testbed;
use crate::wire::BlockKind;

impl<T: Testbed> Robot<'_, T> {
    /// The rounds and episodes, from the robot's admission until the world's last Shutdown.
    pub(super) fn play(&mut self, t: &mut dyn Transport) -> Result<(), RuntimeError> {
        loop {
            let msg = self.next_control(t, &|c| matches!(c.kind(), Kind::RoundStart | Kind::Shutdown), &|| {
                "no round start or shutdown from the world".into()
            })?;
            match msg.body {
                Body::Shutdown { last } => {
                    self.end_episode(t, msg.round)?;
                    if last {
                        return Ok(());
                    }
                    let e = self.spec.episode_of(self.inbox.first_round) + 1;
                    if e >= self.spec.episodes() {
                        return Err(RuntimeError::PastLastEpisode {
                            robot: self.id as u16,
                            episodes: self.spec.episodes(),
                        });
                    }
                    self.begin_episode(e, msg.round);
                }
                Body::RoundStart(rs) => self.round(t, msg.round, rs)?,
                _ => unreachable!("filtered by kind"),
            }
        }
    }

    /// End of an episode: finish the repair, report the belief. (Within half the repair
    /// timeout, so that the report reaches a world that waits for it.)
    fn end_episode(&mut self, t: &mut dyn Transport, round: u32) -> Result<(), RuntimeError> {
        let _span = trace::span("end of episode", Some(round));
        self.wait(
            t,
            self.spec.timeout(Phase::Repair) / 2,
            true,
            &|| "repair at the end of the episode (repair phase)".into(),
            &|r| r.missing(usize::MAX, false).is_empty(),
        )?;
        // What no roster admitted by now never will be: counted before the report.
        self.inbox.refuse_unverified();
        let snap = SparseVec::from_dense(self.agent.member.eta());
        let meta = self.meta(BlockKind::Snapshot, self.id as u16, round);
        publish_block(t, None, &meta, Entries::Sparse(&snap), &mut self.inbox.counters)?;
        let bye = Body::Bye(self.report(t));
        send_ctl(t, &Message::<T>::new(self.id as u16, self.spec.team(), round, bye))?;
        Ok(())
    }

    /// One round: plan and act if the robot is in the order, then fuse.
    fn round(&mut self, t: &mut dyn Transport, round: u32, rs: RoundStart<T::State>) -> Result<(), RuntimeError> {
        let _span = trace::span("round", Some(round));
        let period = T::timing(self.spec.config()).period;
        let local = rs.t / period;
        if rs.t % period != 0 || round < self.inbox.current_round || self.local(round) != Some(local) {
            return Err(RuntimeError::RoundStartMisfit {
                robot: self.id as u16,
                t: rs.t,
                round,
            });
        }
        self.inbox.current_round = round;
        self.inbox.anticipated.retain(|k, _| k.0 >= round);
        self.inbox.skipped.retain(|k| k.0 >= round);
        let mut done = RoundDone::default();
        if rs.order.contains(&(self.id as u16)) {
            self.plan_phase(t, round, local, &rs, &mut done)?;
            self.act_phase(t, round, rs.t)?;
            self.publish_realized(t, round)?;
        }
        let fuse_start = monotonic_ns();
        self.fuse_phase(t, round, local, &rs.order)?;
        done.fuse_ns = monotonic_ns() - fuse_start;
        done.report = self.report(t);
        send_ctl(
            t,
            &Message::<T>::new(self.id as u16, self.spec.team(), round, Body::RoundDone(done)),
        )?;
        Ok(())
    }

    /// Plan on every realized message announced so far (tolerant: wait a little for the
    /// ones still missing, asking for them), then after the predecessors' anticipated
    /// messages, and publish this robot's.
    fn plan_phase(
        &mut self,
        t: &mut dyn Transport,
        round: u32,
        local: u32,
        rs: &RoundStart<T::State>,
        done: &mut RoundDone,
    ) -> Result<(), RuntimeError> {
        let spec = self.spec;
        let patience = if spec.tolerant() {
            spec.wait()
        } else {
            spec.timeout(Phase::Commit)
        };
        // Tolerant: missing realized messages are asked for and folded in whenever they
        // come (repair), so planning waits only about a hop for ones still in flight.
        let realized_patience = if spec.tolerant() {
            self.gaps.ask_after().min(patience)
        } else {
            spec.timeout(Phase::Fusion)
        };
        self.wait(
            t,
            realized_patience,
            true,
            &|| "realized messages (fusion phase)".into(),
            &|r| r.missing(1, false).is_empty(),
        )?;
        self.agent.begin_round(local, &rs.state);
        let id = self.id as u16;
        let coordinated = self.agent.member.coordinated();
        let before: Vec<u16> = if coordinated {
            rs.order.iter().take_while(|&&r| r != id).copied().collect()
        } else {
            Vec::new()
        };
        // Predecessors one at a time, each with its own bounded wait (tolerant), so a
        // skipped slot does not eat into the wait for the next one.
        let waiting = trace::span("wait", Some(round));
        let mut since = Instant::now();
        for &s in &before {
            let arrived = self.await_anticipated(t, round, s, self.predecessor_patience(patience))?;
            if arrived {
                self.gaps.record(since.elapsed());
            } else {
                self.inbox.counters.skipped += 1;
                self.inbox.skipped.insert((round, s));
            }
            since = Instant::now();
        }
        drop(waiting);
        done.t_recv_ns = monotonic_ns();
        let received: Vec<AnticipatedMessage<PlanOf<T>>> =
            before.iter().filter_map(|&s| self.received(round, s)).collect();
        self.check_proper();
        let c = {
            let _span = trace::span("planning", Some(round));
            self.agent.plan(&received)
        };
        // Plans refused for the pooled limits (the same rule as in-process).
        self.inbox.counters.rejected += self.agent.member.take_refused_plans();
        if coordinated {
            self.publish_anticipated(t, round, &rs.order, &c.message, done)?;
        }
        Ok(())
    }

    /// Wait up to `patience` for predecessor `s`'s anticipated message of `round`
    /// (complete: every piece). A tolerant robot asks the world for it after
    /// [`super::Gaps::ask_after`], and again after twice as long each time: the world
    /// holds every piece it saw and answers at once, so a message whose copies were all
    /// lost on the way to this robot costs a request's round trip, not the whole wait.
    fn await_anticipated(
        &mut self,
        t: &mut dyn Transport,
        round: u32,
        s: u16,
        patience: Duration,
    ) -> Result<bool, RuntimeError> {
        let what = || format!("the anticipated message of robot {s} in round {round} (commit phase)");
        let done = |r: &Self| r.inbox.anticipated.get(&(round, s)).is_some_and(|p| p.complete());
        if !self.spec.tolerant() {
            return self.wait(t, patience, false, &what, &done);
        }
        let start = Instant::now();
        let mut ask_after = self.gaps.ask_after();
        loop {
            let slice = ask_after.min(patience.saturating_sub(start.elapsed()));
            if self.wait(t, slice, false, &what, &done)? {
                return Ok(true);
            }
            if start.elapsed() >= patience {
                return Ok(false);
            }
            // The world holds every piece it saw; robot s holds its own message even
            // when no copy reached the world.
            self.request(
                t,
                Some(&[Addressee::World, Addressee::Robot(usize::from(s))]),
                round,
                &[self.spec.team() + s],
                &[f64::from(round)],
            )?;
            ask_after = ask_after.saturating_mul(2);
        }
    }

    /// Publish this robot's anticipated message: the epistemic block (waking no one),
    /// then the resource block (waking only the next robot in the order, which acts on
    /// it now; the later ones find it when their own predecessor wakes them).
    fn publish_anticipated(
        &mut self,
        t: &mut dyn Transport,
        round: u32,
        order: &[u16],
        msg: &AnticipatedMessage<PlanOf<T>>,
        done: &mut RoundDone,
    ) -> Result<(), RuntimeError> {
        let id = self.id as u16;
        // Only the next robot in the order acts on the anticipated message now (the
        // later ones find it when their own predecessor wakes them): the first piece
        // wakes no one, the second wakes the successor.
        let next: Vec<Addressee> = order
            .iter()
            .skip_while(|&&r| r != id)
            .nth(1)
            .map(|&r| Addressee::Robot(usize::from(r)))
            .into_iter()
            .collect();
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        let kind = match &msg.epistemic {
            Some(e) => self
                .agent
                .member
                .family()
                .encode_epistemic(e, &mut idx, &mut val)
                .map_err(|e| RuntimeError::Plan(self.id, e))?,
            None => BlockKind::Anticipated,
        };
        // Tolerant teams send each piece twice (a lost piece then costs nothing unless
        // both copies are lost); receivers keep the first copy and count the other as a
        // duplicate. Strict teams lose nothing, so send one.
        let copies = if self.spec.tolerant() { ANTICIPATED_COPIES } else { 1 };
        let meta = self.meta(kind, id, round);
        for _ in 0..copies {
            publish_block(
                t,
                Some(&[]),
                &meta,
                Entries::Pairs(&idx, &val),
                &mut self.inbox.counters,
            )?;
        }
        let empty = SparseVec::new();
        let res = msg.resource.as_ref().unwrap_or(&empty);
        done.t_send_ns = monotonic_ns();
        let res_meta = self.meta(BlockKind::ResourceChange, id, round);
        for _ in 0..copies {
            publish_block(
                t,
                Some(&next),
                &res_meta,
                Entries::Sparse(res),
                &mut self.inbox.counters,
            )?;
        }
        self.own_anticipated = Some(super::OwnAnticipated {
            round,
            kind,
            idx,
            val,
            resource: res.clone(),
        });
        Ok(())
    }

    /// The anticipated message of predecessor `s`, from whatever part of it arrived
    /// (tolerant mode plans with that), with a plan that fails the codec's checks or
    /// bounds dropped and counted.
    fn received(&mut self, round: u32, s: u16) -> Option<AnticipatedMessage<PlanOf<T>>> {
        let p = self.inbox.anticipated.remove(&(round, s))?;
        let pc = self.agent.member.plan_config()?;
        let family = self.agent.member.family();
        let epistemic = match p.epistemic {
            Some((kind, entries)) => {
                match family.decode_epistemic(kind, entries.iter().copied(), &Default::default()) {
                    Ok(e) => Some(e),
                    Err(_) => {
                        self.inbox.counters.rejected += 1;
                        None
                    }
                }
            }
            None => None,
        };
        Some(AnticipatedMessage {
            sender: s,
            round,
            epistemic: epistemic.filter(|_| pc.epistemic != EpistemicMode::Off),
            resource: p.resource.filter(|_| pc.pragmatic),
        })
    }

    /// Act for the round's steps with the world.
    fn act_phase(&mut self, t: &mut dyn Transport, round: u32, t0: u32) -> Result<(), RuntimeError> {
        let _span = trace::span("act", Some(round));
        let timing = T::timing(self.spec.config());
        let (id, team) = (self.id as u16, self.spec.team());
        for tt in t0..(t0 + timing.period).min(timing.horizon) {
            if self.agent.finished() {
                break;
            }
            let action = self.agent.act(tt);
            send_ctl(t, &Message::<T>::new(id, team, round, Body::Act { t: tt, action }))?;
            let step = self.next_control(
                t,
                &|c| c.round == round && matches!(&c.body, Body::Step(s) if s.t == tt),
                &|| format!("the world's answer to step {tt}"),
            )?;
            let Body::Step(s) = step.body else {
                unreachable!("filtered by kind")
            };
            self.agent.observe(&s.obs);
        }
        Ok(())
    }

    /// Publish the realized increment and resource change, as the teammates decode
    /// them (f32 rounds), so that every robot holds the same bits.
    fn publish_realized(&mut self, t: &mut dyn Transport, round: u32) -> Result<(), RuntimeError> {
        let r = self.agent.member.realized().as_sent(self.spec.encoding());
        let id = self.id as u16;
        let meta = self.meta(BlockKind::Realized, id, round);
        publish_block(t, None, &meta, Entries::Sparse(&r.increment), &mut self.inbox.counters)?;
        let meta = self.meta(BlockKind::ResourceRealized, id, round);
        publish_block(t, None, &meta, Entries::Sparse(&r.resource), &mut self.inbox.counters)?;
        if self.exact {
            // The robot's own message goes through the inbox like a teammate's.
            let own = self.inbox.realized.entry((round, id)).or_default();
            own.epistemic = Some((
                BlockKind::Realized,
                r.increment.iter().map(|(k, v)| (k as u32, v)).collect(),
            ));
            own.resource = Some(r.resource);
        }
        Ok(())
    }

    /// Fuse the realized messages of every active robot.
    fn fuse_phase(&mut self, t: &mut dyn Transport, round: u32, local: u32, order: &[u16]) -> Result<(), RuntimeError> {
        let _span = trace::span("fusion", Some(round));
        let id = self.id as u16;
        let others: Vec<u16> = order.iter().copied().filter(|&r| r != id).collect();
        let phase = self.spec.timeout(Phase::Fusion);
        if self.exact {
            self.absorb();
            if !self.spec.tolerant() {
                self.wait(
                    t,
                    phase,
                    true,
                    &|| format!("realized increments of {others:?} in round {round} (fusion phase)"),
                    &|r| others.iter().all(|s| r.holds(*s, round)),
                )?;
            }
            return Ok(());
        }
        // Naive and covariance-intersection fusion take a round's messages together.
        self.wait(
            t,
            phase,
            false,
            &|| format!("realized increments of {others:?} in round {round} (fusion phase)"),
            &|r| {
                others
                    .iter()
                    .all(|s| r.inbox.realized.get(&(round, *s)).is_some_and(|p| p.complete()))
            },
        )?;
        let mut msgs: Vec<(usize, Realized)> = others
            .iter()
            .map(|s| {
                let p = self.inbox.realized.remove(&(round, *s)).expect("waited for");
                let (_, entries) = p.epistemic.expect("waited for");
                let resource = p.resource.expect("waited for");
                (
                    usize::from(*s),
                    Realized {
                        increment: SparseVec::from_pairs(entries),
                        resource,
                    },
                )
            })
            .collect();
        if order.contains(&id) {
            msgs.push((self.id, self.agent.member.realized().as_sent(self.spec.encoding())));
        }
        let refs: Vec<(usize, &Realized)> = msgs.iter().map(|(s, m)| (*s, m)).collect();
        self.inbox.counters.rejected += self.agent.member.fuse(local, &refs) as u64;
        self.inbox.realized.retain(|k, _| k.0 > round);
        Ok(())
    }
}
