//! The RockSample rover as an agent of Algorithm 1: its phases (plan, act, fuse) over
//! its own belief, model and planner. Every driver (the in-process experiment and the
//! robot process) calls these same phases, so the algorithm is written once.

use std::collections::VecDeque;

use crate::experiment::{Arm, Planning};
use crate::family::{Finite, FinitePlan, Reading, SparseVec};
use crate::fusion::{Admission, FusionRule, IncrementId, Ledger, LedgerError};
use crate::plan::{AnticipatedMessage, Commitment, commit};
use crate::testbed::rocksample::{Action, Cell, RoverModel, RsConfig, StepResult, distance, model_accuracy};

/// What a rover broadcasts at the fusion phase: its realized evidence increment and the
/// rocks it consumed (the realized change of the shared resources).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Realized {
    /// Log-likelihood-ratio increment of the round's readings, by rock.
    pub increment: SparseVec,
    /// Rocks the rover sampled this round.
    pub consumed: Vec<usize>,
}

impl Realized {
    /// The resource block: `−1` for each consumed rock.
    pub fn resource(&self) -> SparseVec {
        SparseVec::from_pairs(self.consumed.iter().map(|&r| (r as u32, -1.0)).collect())
    }

    /// Rebuild from the evidence block and the resource block.
    pub fn from_blocks(increment: SparseVec, resource: &SparseVec) -> Self {
        Self {
            increment,
            consumed: resource.iter().filter(|(_, v)| *v < 0.0).map(|(r, _)| r).collect(),
        }
    }
}

/// One rover: belief, model and planner (Algorithm 1 for one robot).
#[derive(Debug, Clone)]
pub struct Rover {
    id: usize,
    cfg: RsConfig,
    rocks: Vec<Cell>,
    family: Finite,
    fusion: Option<FusionRule>,
    planning: Planning,
    naive: crate::plan::PlanConfig,
    /// True qualities, for the Oracle arm only (the named exception to "a robot never
    /// reads the truth").
    known: Option<Vec<bool>>,
    ledger: Ledger<Finite>,
    eta: Vec<f64>,
    rho: Vec<f64>,
    pos: Cell,
    exited: bool,
    round: u32,
    script: VecDeque<Action>,
    delta: Vec<(u32, f64)>,
    consumed_now: Vec<usize>,
    sensed: Vec<bool>,
}

/// The wire schema of a RockSample team of `team` robots with `rocks` rocks: log-odds per
/// rock, readings per rock, one resource (availability) per rock.
pub fn schema(rocks: usize, team: usize) -> crate::wire::Schema {
    let r = rocks as u32;
    crate::wire::Schema {
        family: crate::family::FamilyKind::Finite,
        param_dim: r,
        contexts: 0,
        unknowns: r,
        resources: r,
        team: team as u32,
    }
}

impl Rover {
    /// Rover `id` at `start`, with the common prior, for `arm` (`known` only for the Oracle).
    pub fn new(id: usize, cfg: &RsConfig, rocks: &[Cell], start: Cell, arm: &Arm, known: Option<Vec<bool>>) -> Self {
        let family = Finite::binary(cfg.rocks).expect("at least one rock");
        let prior = family.prior_logodds(cfg.prior_logodds);
        Self {
            id,
            cfg: *cfg,
            rocks: rocks.to_vec(),
            ledger: Ledger::new(family.clone(), prior.clone()).expect("finite log-odds are proper"),
            family,
            fusion: arm.fusion,
            planning: arm.planning,
            naive: arm.naive_config(),
            known: if arm.oracle { known } else { None },
            eta: prior,
            rho: vec![1.0; cfg.rocks],
            pos: start,
            exited: false,
            round: 0,
            script: VecDeque::new(),
            delta: Vec::new(),
            consumed_now: Vec::new(),
            sensed: vec![false; cfg.rocks],
        }
    }

    /// The rover's id.
    pub fn id(&self) -> usize {
        self.id
    }

    /// The rover's copy of the shared natural parameter (its own belief for Local).
    pub fn eta(&self) -> &[f64] {
        &self.eta
    }

    /// The ledger of realized increments (exact-fusion arms keep `eta` equal to its sum).
    pub fn ledger(&self) -> &Ledger<Finite> {
        &self.ledger
    }

    /// The rover's view of the resources (availability per rock).
    pub fn resources(&self) -> &[f64] {
        &self.rho
    }

    /// Whether the rover has exited.
    pub fn has_exited(&self) -> bool {
        self.exited
    }

    /// Rocks the rover read this round.
    pub fn sensed(&self) -> &[bool] {
        &self.sensed
    }

    /// Start round `round` at the rover's observed cell.
    pub fn begin_round(&mut self, round: u32, pos: Cell) {
        self.round = round;
        self.pos = pos;
        self.delta.clear();
        self.consumed_now.clear();
        self.sensed.iter_mut().for_each(|s| *s = false);
        self.script.clear();
    }

    fn model(&self, t0: u32) -> RoverModel<'_> {
        RoverModel {
            cfg: &self.cfg,
            rocks: &self.rocks,
            pos: self.pos,
            t0,
            known: self.known.as_deref(),
        }
    }

    /// Plan (Algorithm 1 step 1): commit given the anticipated messages of the rovers
    /// ordered before this one (empty for naive planning), and load the policy's script.
    pub fn plan(&mut self, received: &[AnticipatedMessage<FinitePlan>]) -> Commitment<FinitePlan> {
        let t0 = self.round * self.cfg.period;
        let model = self.model(t0);
        let (received, cfg) = match &self.planning {
            Planning::Naive => (&[][..], &self.naive),
            Planning::Coordinated(pcfg) => (received, pcfg),
        };
        let c = commit(
            &self.family,
            &self.eta,
            &self.rho,
            self.id,
            self.round,
            &model,
            received,
            cfg,
        );
        self.script = model.script(c.candidate.policy).actions.into();
        c
    }

    fn local_belief(&self) -> Vec<f64> {
        let mut e = self.eta.clone();
        for &(k, v) in &self.delta {
            e[k as usize] += v;
        }
        e
    }

    /// The action for step `t` (Algorithm 1 step 2): the script's next action, with the
    /// terminal sample taken only if the current local posterior favors a good rock and
    /// the rock is not known to be consumed. A finished script is replaced by a plan made
    /// alone under the local belief (when the configuration says so).
    pub fn next_action(&mut self, t: u32) -> Action {
        if self.exited {
            return Action::Idle;
        }
        if self.script.is_empty() && self.cfg.replan_when_done {
            let local = self.local_belief();
            let mut local_rho = self.rho.clone();
            for &r in &self.consumed_now {
                local_rho[r] = 0.0;
            }
            let model = self.model(t);
            let c = commit(
                &self.family,
                &local,
                &local_rho,
                self.id,
                self.round,
                &model,
                &[],
                &self.naive,
            );
            self.script = model.script(c.candidate.policy).actions.into();
        }
        let action = self.script.pop_front().unwrap_or(Action::Idle);
        if action != Action::Sample {
            return action;
        }
        let favorable = self.rocks.iter().position(|&c| c == self.pos).is_some_and(|r| {
            let lo = self.eta[r]
                + self
                    .delta
                    .iter()
                    .filter(|d| d.0 as usize == r)
                    .map(|d| d.1)
                    .sum::<f64>();
            let p = match &self.known {
                Some(k) => f64::from(u8::from(k[r])),
                None => 1.0 / (1.0 + (-lo).exp()),
            };
            p > 0.5 && self.rho[r] > 0.0 && !self.consumed_now.contains(&r)
        });
        if favorable { Action::Sample } else { Action::Idle }
    }

    /// Take in the world's answer to `action`; `pos` is the rover's cell afterwards.
    pub fn observe(&mut self, res: &StepResult, pos: Cell) {
        self.pos = pos;
        if let Some((rock, good)) = res.reading {
            let z = model_accuracy(distance(pos, self.rocks[rock]));
            let inc = self.family.data_increment(&[(
                Reading {
                    unknown: rock as u32,
                    accuracy: z,
                },
                usize::from(good),
            )]);
            self.delta.extend(inc.iter().map(|(k, v)| (k as u32, v)));
            self.sensed[rock] = true;
        }
        if let Some(rock) = res.sampled {
            self.consumed_now.push(rock);
        }
        if res.exited {
            self.exited = true;
        }
    }

    /// The realized message of this round (Algorithm 1 step 3, broadcast).
    pub fn realized(&self) -> Realized {
        Realized {
            increment: SparseVec::from_pairs(self.delta.clone()),
            consumed: self.consumed_now.clone(),
        }
    }

    /// Fold one realized increment into the shared belief through the ledger, whenever
    /// it arrives: late, repeated or out of order (exact fusion only; the ledger sums in
    /// canonical order, so every arrival order gives the same bits). A duplicate is
    /// ignored; a refused increment changes nothing.
    pub fn fold(&mut self, sender: usize, round: u32, inc: SparseVec) -> Result<Admission, LedgerError> {
        assert_eq!(
            self.fusion,
            Some(FusionRule::Exact),
            "folding increments one at a time is exact fusion"
        );
        let id = IncrementId::realized(sender as u16, round);
        let admitted = self.ledger.add(id, inc)?;
        self.eta.copy_from_slice(self.ledger.eta());
        Ok(admitted)
    }

    /// Mark rocks as consumed (a realized resource change, from any rover).
    pub fn consume(&mut self, rocks: &[usize]) {
        for &r in rocks {
            if let Some(x) = self.rho.get_mut(r) {
                *x = 0.0;
            }
        }
    }

    /// Fuse (Algorithm 1 step 3) the realized messages of round `round` from the rovers
    /// active in it, this rover's own included (any order: they are fused by sender id).
    /// Local fuses its own only. A rover that has exited keeps fusing what it receives.
    /// Returns the number of increments the ledger refused (a received increment that is
    /// invalid, conflicts with one held, or would make the belief improper); a refused
    /// increment changes nothing.
    pub fn fuse(&mut self, round: u32, msgs: &[(usize, &Realized)]) -> usize {
        let mut refused = 0;
        match self.fusion {
            None => {
                let own = msgs.iter().find(|(s, _)| *s == self.id).map(|(_, m)| *m);
                if let Some(m) = own {
                    m.increment.add_to(&mut self.eta, 1.0);
                    for &r in &m.consumed {
                        if let Some(x) = self.rho.get_mut(r) {
                            *x = 0.0;
                        }
                    }
                }
            }
            Some(rule) => {
                let mut msgs = msgs.to_vec();
                msgs.sort_by_key(|(s, _)| *s);
                if rule == FusionRule::Exact {
                    // Exact fusion goes through the ledger: each increment once, summed
                    // in canonical order, so every rover holds bit-identical parameters.
                    for (sender, m) in &msgs {
                        let id = IncrementId::realized(*sender as u16, round);
                        if self.ledger.add(id, m.increment.clone()).is_err() {
                            refused += 1;
                        }
                    }
                    self.eta.copy_from_slice(self.ledger.eta());
                } else {
                    let refs: Vec<&SparseVec> = msgs.iter().map(|(_, m)| &m.increment).collect();
                    rule.fuse_into(&mut self.eta, msgs.len(), &refs);
                }
                for (_, m) in &msgs {
                    for &r in &m.consumed {
                        if let Some(x) = self.rho.get_mut(r) {
                            *x = 0.0;
                        }
                    }
                }
            }
        }
        refused
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Received increments the ledger refuses (here: two that overflow the log-odds) are
    /// counted and change nothing; the rover goes on.
    #[test]
    fn refused_increments_are_counted_not_fatal() {
        let cfg = RsConfig::new(7, 8, 3);
        let rocks: Vec<Cell> = (0..8).map(|i| (i, i % 7)).collect();
        let arm = Arm::parse("CF-CP-exact", None).unwrap();
        let mut rover = Rover::new(0, &cfg, &rocks, (0, 1), &arm, None);
        let huge = Realized {
            increment: SparseVec::from_parts(vec![0], vec![1.7e308]).unwrap(),
            consumed: vec![99],
        };
        let own = Realized::default();
        assert_eq!(rover.fuse(0, &[(0, &own), (1, &huge)]), 0);
        let before = rover.eta().to_vec();
        assert_eq!(
            rover.fuse(1, &[(0, &own), (1, &huge)]),
            1,
            "the overflowing increment is refused"
        );
        assert_eq!(rover.eta(), &before[..]);
        assert!(rover.eta().iter().all(|x| x.is_finite()));
    }
}
