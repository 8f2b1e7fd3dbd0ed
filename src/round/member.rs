//! A robot's generic state ([`Member`]) and the robot as an agent of Algorithm 1
//! ([`Agent`]: member plus the testbed's model).

use crate::experiment::{Arm, Planning};
use crate::family::{ConjugateFamily, SparseVec};
use crate::fusion::{Admission, FusionRule, IncrementId, Ledger, LedgerError};
use crate::plan::{AnticipatedMessage, Commitment, PlanCodec, PlanConfig, PlanLimits, commit};
use crate::testbed::{LocalView, RobotModel, Testbed};

/// The plan type of a testbed's family.
pub type PlanOf<T> = <<T as Testbed>::Family as ConjugateFamily>::Plan;

/// What a robot broadcasts at the fusion phase: its realized evidence increment and the
/// realized change of the shared resources.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Realized {
    /// Natural-parameter increment of the round's observations.
    pub increment: SparseVec,
    /// Resource change of the round (e.g. −1 for each rock sampled).
    pub resource: SparseVec,
}

impl Realized {
    /// The message with its values as they travel in `encoding` (f32 rounds them).
    pub fn as_sent(&self, encoding: crate::wire::Encoding) -> Self {
        let round =
            |s: &SparseVec| SparseVec::from_pairs(s.iter().map(|(k, v)| (k as u32, encoding.round_trip(v))).collect());
        Self {
            increment: round(&self.increment),
            resource: round(&self.resource),
        }
    }
}

/// A robot's generic state: belief, ledger, resources, fusion rule and planner.
#[derive(Debug, Clone)]
pub struct Member<T: Testbed> {
    id: usize,
    period: u32,
    family: T::Family,
    fusion: Option<FusionRule>,
    planning: Planning,
    naive: PlanConfig,
    ledger: Ledger<T::Family>,
    eta: Vec<f64>,
    rho: Vec<f64>,
    round: u32,
    delta: Vec<(u32, f64)>,
    used: Vec<(u32, f64)>,
    refused_plans: u64,
}

impl<T: Testbed> Member<T> {
    /// Robot `id` with the common prior, for `arm`.
    pub fn new(cfg: &T::Config, id: usize, arm: &Arm) -> Self {
        let family = T::family(cfg);
        let prior = T::prior(cfg);
        Self {
            id,
            period: T::timing(cfg).period,
            ledger: Ledger::new(family.clone(), prior.clone()).expect("the common prior is proper"),
            family,
            fusion: arm.fusion,
            planning: arm.planning,
            naive: arm.naive_config(),
            eta: prior,
            rho: T::resources(cfg),
            round: 0,
            delta: Vec::new(),
            used: Vec::new(),
            refused_plans: 0,
        }
    }

    /// Received plans used without their epistemic part since the last call, because
    /// the round's plans pooled would have taken the exact sum past [`PlanLimits`].
    pub fn take_refused_plans(&mut self) -> u64 {
        std::mem::take(&mut self.refused_plans)
    }

    /// The robot's id.
    pub fn id(&self) -> usize {
        self.id
    }

    /// The family of the shared belief.
    pub fn family(&self) -> &T::Family {
        &self.family
    }

    /// The robot's copy of the shared natural parameter (its own belief for Local).
    pub fn eta(&self) -> &[f64] {
        &self.eta
    }

    /// The ledger of realized increments (exact-fusion arms keep `eta` equal to its sum).
    pub fn ledger(&self) -> &Ledger<T::Family> {
        &self.ledger
    }

    /// The robot's view of the resources.
    pub fn resources(&self) -> &[f64] {
        &self.rho
    }

    /// The fusion rule (`None`: Local, no communication).
    pub fn fusion(&self) -> Option<FusionRule> {
        self.fusion
    }

    /// Whether the robot coordinates (sequential commitment).
    pub fn coordinated(&self) -> bool {
        matches!(self.planning, Planning::Coordinated(_))
    }

    /// The coordinated planner's settings (`None` for naive planning).
    pub fn plan_config(&self) -> Option<PlanConfig> {
        match self.planning {
            Planning::Coordinated(c) => Some(c),
            Planning::Naive => None,
        }
    }

    /// The shared belief plus the robot's own increments of this round.
    pub fn local_belief(&self) -> Vec<f64> {
        let mut e = self.eta.clone();
        for &(k, v) in &self.delta {
            e[k as usize] += v;
        }
        e
    }

    /// The realized message of this round (Algorithm 1 step 3, broadcast).
    pub fn realized(&self) -> Realized {
        Realized {
            increment: SparseVec::from_pairs(self.delta.clone()),
            resource: SparseVec::from_pairs(self.used.clone()),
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

    /// Apply a realized resource change (from any robot).
    pub fn consume(&mut self, change: &SparseVec) {
        T::apply_resource(&mut self.rho, change);
    }

    /// Fuse (Algorithm 1 step 3) the realized messages of round `round` from the robots
    /// active in it, this robot's own included (any order: they are fused by sender id).
    /// Local fuses its own only. A robot that has finished keeps fusing what it
    /// receives. Returns the number of increments the ledger refused (invalid,
    /// conflicting with one held, or making the belief improper); a refused increment
    /// changes nothing.
    pub fn fuse(&mut self, round: u32, msgs: &[(usize, &Realized)]) -> usize {
        let mut refused = 0;
        match self.fusion {
            None => {
                if let Some((_, m)) = msgs.iter().find(|(s, _)| *s == self.id) {
                    m.increment.add_to(&mut self.eta, 1.0);
                    T::apply_resource(&mut self.rho, &m.resource);
                }
            }
            Some(rule) => {
                let mut msgs = msgs.to_vec();
                msgs.sort_by_key(|(s, _)| *s);
                if rule == FusionRule::Exact {
                    // Exact fusion goes through the ledger: each increment once, summed
                    // in canonical order, so every robot holds bit-identical parameters.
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
                    T::apply_resource(&mut self.rho, &m.resource);
                }
            }
        }
        refused
    }
}

/// The received messages with every message whose plan would take the round's plans,
/// pooled, past [`PlanLimits`] kept without its epistemic part (the exact sum of Theorem
/// 1(c) enumerates the pooled plans; every driver applies the same bound, so the
/// in-process experiment and a team of processes decide alike). `None` when all pass,
/// with the number dropped.
#[allow(clippy::type_complexity)]
fn within_limits<F: PlanCodec>(
    family: &F,
    received: &[AnticipatedMessage<F::Plan>],
) -> (Option<Vec<AnticipatedMessage<F::Plan>>>, u64) {
    let limits = PlanLimits::default();
    let all: Vec<_> = received.iter().filter_map(|m| m.epistemic.as_ref()).collect();
    if family.check_pooled(&all, &limits).is_ok() {
        return (None, 0);
    }
    let mut kept: Vec<AnticipatedMessage<F::Plan>> = Vec::with_capacity(received.len());
    let mut refused = 0;
    for m in received {
        let mut m = m.clone();
        if let Some(e) = &m.epistemic {
            let mut pooled: Vec<_> = kept.iter().filter_map(|k| k.epistemic.as_ref()).collect();
            pooled.push(e);
            if family.check_pooled(&pooled, &limits).is_err() {
                m.epistemic = None;
                refused += 1;
            }
        }
        kept.push(m);
    }
    (Some(kept), refused)
}

/// A robot as an agent of Algorithm 1: its generic state and its testbed model.
#[derive(Debug, Clone)]
pub struct Agent<T: Testbed> {
    /// Belief, ledger, fusion and planner.
    pub member: Member<T>,
    /// The testbed's model of the robot.
    pub model: T::Model,
}

impl<T: Testbed> Agent<T> {
    /// Robot `id` of trial `trial` under `seed`, for `arm`; `oracle` for the Oracle arm.
    pub fn new(cfg: &T::Config, seed: u64, trial: u64, id: usize, arm: &Arm, oracle: Option<&T::World>) -> Self {
        Self {
            member: Member::new(cfg, id, arm),
            model: T::model(cfg, seed, trial, id, if arm.oracle { oracle } else { None }),
        }
    }

    /// Start round `round` (within the episode) in the observed `state`.
    pub fn begin_round(&mut self, round: u32, state: &T::State) {
        let m = &mut self.member;
        m.round = round;
        m.delta.clear();
        m.used.clear();
        self.model.begin_round(round * m.period, state);
    }

    /// Plan (Algorithm 1 step 1): commit given the anticipated messages of the robots
    /// ordered before this one (ignored for naive planning), and load the policy's script.
    pub fn plan(&mut self, received: &[AnticipatedMessage<PlanOf<T>>]) -> Commitment<PlanOf<T>> {
        let m = &self.member;
        let t0 = m.round * m.period;
        let (received, cfg) = match &m.planning {
            Planning::Naive => (&[][..], &m.naive),
            Planning::Coordinated(pcfg) => (received, pcfg),
        };
        let (bounded, refused) = within_limits(&m.family, received);
        let received = bounded.as_deref().unwrap_or(received);
        let model = &self.model;
        let rollouts = |eta: &[f64], rho: &[f64]| model.candidates(t0, eta, rho);
        let c = commit(&m.family, &m.eta, &m.rho, m.id, m.round, &rollouts, received, cfg);
        self.member.refused_plans += refused;
        self.model.adopt(c.candidate.policy, t0);
        c
    }

    /// The action for step `t` (Algorithm 1 step 2). A robot whose script has ended
    /// plans alone under its local belief (no messages: the team cannot talk until the
    /// next synchronization).
    pub fn act(&mut self, t: u32) -> T::Action {
        let m = &self.member;
        if self.model.needs_plan() {
            let local = m.local_belief();
            let mut local_rho = m.rho.clone();
            T::apply_resource(&mut local_rho, &SparseVec::from_pairs(m.used.clone()));
            let model = &self.model;
            let rollouts = |eta: &[f64], rho: &[f64]| model.candidates(t, eta, rho);
            let c = commit(&m.family, &local, &local_rho, m.id, m.round, &rollouts, &[], &m.naive);
            self.model.adopt(c.candidate.policy, t);
        }
        let view = LocalView {
            eta: &m.eta,
            delta: &m.delta,
            rho: &m.rho,
            used: &m.used,
        };
        self.model.next_action(t, &view)
    }

    /// Take in the world's answer to the robot's action.
    pub fn observe(&mut self, obs: &T::Obs) {
        let m = &mut self.member;
        self.model.observe(&m.family, obs, &mut m.delta, &mut m.used);
    }

    /// Whether the robot has finished.
    pub fn finished(&self) -> bool {
        self.model.finished()
    }
}
