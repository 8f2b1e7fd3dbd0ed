//! The robot's waits and repair: pumping the transport, folding realized increments at
//! Algorithm 1's fusion points, answering teammates' requests, and asking for what the
//! world's manifests say exists but the robot lacks.

use std::time::{Duration, Instant};

use super::super::RuntimeError;
use super::super::protocol::{Body, Kind};
use super::super::spec::Phase;
use super::super::trace;
use super::super::transport::{Addressee, Transport};
use super::{Entries, Robot, publish_block};
use crate::family::{ConjugateFamily, SparseVec};
use crate::fusion::{Admission, IncrementId};
use crate::testbed::Testbed;
use crate::wire::{BlockKind, Encoding};

/// How long after a manifest a missing realized message is first asked for (the
/// original may still be in flight).
const REQUEST_GRACE: Duration = Duration::from_millis(5);
/// How often a robot repeats its request while something is still missing.
pub(super) const REQUEST_RETRY: Duration = Duration::from_millis(40);
/// Realized messages named in one request block (bounds the burst of answers).
pub const REQUEST_MAX: usize = 24;

impl<T: Testbed> Robot<'_, T> {
    /// The local round (within the episode) of global round `round`, if it is in it.
    pub(super) fn local(&self, round: u32) -> Option<u32> {
        let local = round.checked_sub(self.inbox.first_round)?;
        (local < self.spec.rounds()).then_some(local)
    }

    /// Whether the ledger holds (sender, round)'s realized increment.
    fn has_increment(&self, sender: u16, round: u32) -> bool {
        self.local(round)
            .is_some_and(|l| self.agent.member.ledger().contains(&IncrementId::realized(sender, l)))
    }

    /// Whether both pieces of (sender, round)'s realized message are folded in.
    pub(super) fn holds(&self, sender: u16, round: u32) -> bool {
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
    pub(super) fn missing(&self, max: usize, settled: bool) -> Vec<(u16, u32)> {
        if !self.exact {
            return Vec::new();
        }
        let now = Instant::now();
        let mut out = Vec::new();
        'rounds: for (&round, (seen, heard)) in &self.expected {
            if settled && now.duration_since(*heard) < REQUEST_GRACE {
                continue;
            }
            for (s, _) in seen.iter().enumerate().filter(|(_, x)| **x) {
                if !self.has_or_pending(s as u16, round) {
                    out.push((s as u16, round));
                    if out.len() == max {
                        break 'rounds;
                    }
                }
            }
        }
        out.sort_unstable();
        out
    }

    /// Fold every realized piece that has arrived (a fusion point of Algorithm 1).
    pub(super) fn absorb(&mut self) {
        if !self.exact {
            return;
        }
        let arrived = std::mem::take(&mut self.inbox.realized);
        let dim = self.agent.member.resources().len();
        for ((round, sender), p) in arrived {
            let Some(local) = self.local(round) else {
                self.inbox.counters.stale += 1;
                continue;
            };
            if let Some((_, entries)) = p.epistemic {
                match self
                    .agent
                    .member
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
                    None if res.check_dim(dim).is_ok() => {
                        self.agent.member.consume(&res);
                        self.resources.insert((round, sender), res);
                    }
                    None => self.inbox.counters.rejected += 1,
                }
            }
        }
        self.check_proper();
    }

    /// Count an improper belief (Proposition 2 says never).
    pub(super) fn check_proper(&mut self) {
        if !self.agent.member.family().is_proper(self.agent.member.eta()) {
            self.inbox.counters.improper += 1;
        }
    }

    /// Take in manifests, answer requests, and ask for what is missing.
    fn after_poll(&mut self, t: &mut dyn Transport) -> Result<(), RuntimeError> {
        while let Some(k) = self.inbox.control.iter().position(|c| c.kind() == Kind::Manifest) {
            let m = self.inbox.control.remove(k).expect("found");
            if let Body::Manifest(man) = m.body
                && self.local(m.round).is_some()
            {
                self.expected.entry(m.round).or_insert((man.seen, Instant::now()));
            }
        }
        let requests = std::mem::take(&mut self.inbox.requests);
        for wanted in requests {
            for (sender, round) in wanted {
                self.answer(t, sender, round)?;
            }
        }
        for (requester, round) in std::mem::take(&mut self.inbox.own_anticipated_requests) {
            self.answer_anticipated(t, requester, round)?;
        }
        if self.last_request.is_none_or(|at| at.elapsed() >= REQUEST_RETRY) {
            let missing = self.missing(REQUEST_MAX, true);
            if !missing.is_empty() {
                let idx: Vec<u16> = missing.iter().map(|x| x.0).collect();
                let val: Vec<f64> = missing.iter().map(|x| f64::from(x.1)).collect();
                self.request(t, None, self.inbox.current_round, &idx, &val)?;
                self.last_request = Some(Instant::now());
            }
        }
        Ok(())
    }

    /// Publish a request block (wire kind 8) of this robot's `round` with the entries
    /// (`idx`, `val`), to `to` (everyone when `None`), and count it.
    pub(super) fn request(
        &mut self,
        t: &mut dyn Transport,
        to: Option<&[Addressee]>,
        round: u32,
        idx: &[u16],
        val: &[f64],
    ) -> Result<(), RuntimeError> {
        let _span = trace::span("repair", Some(round));
        let mut meta = self.meta(BlockKind::Request, self.id as u16, round);
        // Round numbers need every bit: requests always travel in f64.
        meta.encoding = Encoding::F64;
        publish_block(t, to, &meta, Entries::Pairs(idx, val), &mut self.inbox.counters)?;
        self.inbox.counters.requests += 1;
        Ok(())
    }

    /// Publish again the pieces of (sender, round)'s realized message this robot holds.
    fn answer(&mut self, t: &mut dyn Transport, sender: u16, round: u32) -> Result<(), RuntimeError> {
        let Some(local) = self.local(round) else {
            return Ok(());
        };
        let _span = trace::span("repair", Some(round));
        let id = IncrementId::realized(sender, local);
        if let Some(inc) = self.agent.member.ledger().get(&id).cloned() {
            let meta = self.meta(BlockKind::Realized, sender, round);
            publish_block(t, None, &meta, Entries::Sparse(&inc), &mut self.inbox.counters)?;
            self.inbox.counters.retransmitted += 1;
        }
        if let Some(res) = self.resources.get(&(round, sender)).cloned() {
            let meta = self.meta(BlockKind::ResourceRealized, sender, round);
            publish_block(t, None, &meta, Entries::Sparse(&res), &mut self.inbox.counters)?;
            self.inbox.counters.retransmitted += 1;
        }
        Ok(())
    }

    /// Publish again, to `requester` alone, this robot's anticipated message of `round`
    /// (if it is the latest it published): the requester planned without it otherwise.
    fn answer_anticipated(&mut self, t: &mut dyn Transport, requester: u16, round: u32) -> Result<(), RuntimeError> {
        let kind = match &self.own_anticipated {
            Some(own) if own.round == round && usize::from(requester) != self.id => own.kind,
            _ => return Ok(()),
        };
        let _span = trace::span("repair", Some(round));
        let to = [Addressee::Robot(usize::from(requester))];
        let id = self.id as u16;
        let epistemic = self.meta(kind, id, round);
        let resource = self.meta(BlockKind::ResourceChange, id, round);
        let own = self.own_anticipated.as_ref().expect("matched above");
        let counters = &mut self.inbox.counters;
        publish_block(t, Some(&to), &epistemic, Entries::Pairs(&own.idx, &own.val), counters)?;
        publish_block(t, Some(&to), &resource, Entries::Sparse(&own.resource), counters)?;
        counters.retransmitted += 2;
        Ok(())
    }

    pub(super) fn pump(&mut self, t: &mut dyn Transport, timeout: Duration) -> Result<(), RuntimeError> {
        let inbox = &mut self.inbox;
        t.poll_from(timeout, &mut |tp, o, b| inbox.take(tp, o, b))?;
        self.after_poll(t)
    }

    /// Pump until `done` holds (true) or `patience` has passed: then fail in strict mode
    /// (naming `what`), or return false in tolerant mode. Folds arrivals when `fold`.
    pub(super) fn wait(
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
                if self.spec.tolerant() {
                    return Ok(false);
                }
                return Err(RuntimeError::Timeout {
                    who: format!("robot {}", self.id),
                    waiting_for: format!("{} within {patience:?}", what()),
                });
            }
            self.pump(t, left.min(REQUEST_RETRY))?;
        }
    }

    /// Wait for the world's next message for which `wanted` holds, and take it.
    pub(super) fn next_control(
        &mut self,
        t: &mut dyn Transport,
        wanted: &dyn Fn(&super::super::protocol::Message<T>) -> bool,
        what: &dyn Fn() -> String,
    ) -> Result<super::super::protocol::Message<T>, RuntimeError> {
        let deadline = Instant::now() + self.control_patience();
        loop {
            if let Some(k) = self.inbox.control.iter().position(wanted) {
                return Ok(self.inbox.control.remove(k).expect("found"));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(RuntimeError::Timeout {
                    who: format!("robot {}", self.id),
                    waiting_for: format!("{} within {:?} (round phase)", what(), self.control_patience()),
                });
            }
            self.pump(t, left.min(REQUEST_RETRY))?;
        }
    }

    /// How long to wait for the world's next message. A tolerant world may itself wait
    /// a phase timeout for a dead robot (and another for its realized message) before it
    /// goes on, so its robots wait longer before they conclude they lost touch.
    pub(super) fn control_patience(&self) -> Duration {
        let round = self.spec.timeout(Phase::Round);
        if self.spec.tolerant() { round * 3 } else { round }
    }
}
