//! The in-process team: every robot an [`Agent`] in one address space, driven by
//! [`play_episode`]; the paired experiments' trial runner and its metrics, computed
//! against the centralized posterior that the world rebuilds from its own data log.
//!
//! Per round: plan (naive arms: every robot alone; coordinated: sequential commitment
//! in the round's seeded order over the active robots, each given the anticipated
//! messages of those before it), act for T steps with the world, fuse the realized
//! increments by the arm's rule (every robot, finished ones included) and share the
//! resource changes.

use std::time::Instant;

use super::member::PlanOf;
use super::{Agent, Parties, Realized, Referee, RoundInfo, play_episode};
use crate::experiment::{Arm, Planning, TrialMetrics};
use crate::plan::{AnticipatedMessage, Epistemic};
use crate::testbed::{Outcome, RobotModel, Testbed, TestbedWorld};
use crate::wire::{Encoding, block_len, payload_bytes};

/// What the in-process driver did in one round, for equivalence checks against other
/// drivers: the commitment order, each robot's chosen policy, and the beliefs after fusion.
#[derive(Debug, Clone, PartialEq)]
pub struct RoundTrace<A> {
    /// The round.
    pub round: u32,
    /// Commitment order (active robots; id order for naive planning).
    pub order: Vec<usize>,
    /// (robot, committed policy) in commitment order.
    pub commitments: Vec<(usize, usize)>,
    /// Each robot's natural parameter after fusion.
    pub eta: Vec<Vec<f64>>,
    /// The actions taken in the round: (robot, step, action), in step order.
    pub actions: Vec<(usize, u32, A)>,
    /// Discounted team reward so far.
    pub reward: f64,
    /// The fraction of the round-optimal team objective that sequential commitment
    /// attained in this round, where it was measured (see [`TrialMetrics`]'s field).
    pub optimum_fraction: Option<f64>,
}

/// Payload and on-wire bytes of a message made of blocks with these entry counts (f32).
fn message_bytes(counts: &[usize]) -> (usize, usize) {
    let payload = counts.iter().map(|&c| payload_bytes(c, Encoding::F32)).sum();
    let wire = counts.iter().map(|&c| block_len(c, Encoding::F32)).sum();
    (payload, wire)
}

/// Entry counts of the blocks of an anticipated message.
pub fn anticipated_counts<P: PlanEntries>(msg: &AnticipatedMessage<P>) -> Vec<usize> {
    let mut counts = Vec::with_capacity(2);
    if let Some(e) = &msg.epistemic {
        counts.push(match e {
            Epistemic::Mean(s) => s.nnz(),
            Epistemic::Plan(p) => p.entries(),
        });
    }
    if let Some(r) = &msg.resource {
        counts.push(r.nnz());
    }
    counts
}

/// The number of wire entries a plan takes.
pub trait PlanEntries {
    /// Entries of the plan's block.
    fn entries(&self) -> usize;
}

impl PlanEntries for crate::family::FinitePlan {
    fn entries(&self) -> usize {
        self.readings.len()
    }
}

impl PlanEntries for crate::family::DirichletPlan {
    fn entries(&self) -> usize {
        self.visits.len()
    }
}

impl PlanEntries for crate::family::GaussianPlan {
    fn entries(&self) -> usize {
        self.len()
    }
}

/// Running sums of the metrics of one trial.
#[derive(Debug, Default)]
struct Sums {
    kl: f64,
    kl_rev: f64,
    kl_count: usize,
    plan_us: f64,
    plan_rounds: usize,
    ant_payload: usize,
    ant_wire: usize,
    ant_msgs: usize,
    real_payload: usize,
    real_wire: usize,
    real_msgs: usize,
    opt_fraction: f64,
    opt_rounds: usize,
}

struct Team<'a, T: Testbed> {
    cfg: &'a T::Config,
    arm: &'a Arm,
    agents: Vec<Agent<T>>,
    m: TrialMetrics,
    sums: Sums,
    commitments: Vec<(usize, usize)>,
    taken: Vec<(usize, u32, T::Action)>,
    fraction: Option<f64>,
    measure_optimum: Option<bool>,
    trace: &'a mut dyn FnMut(&RoundTrace<T::Action>),
}

/// Most assignments a joint-enumeration round evaluates (the arm panics past it: the
/// caller sizes the experiment, as the paper does not run joint enumeration at n = 6).
pub const MAX_JOINT_ASSIGNMENTS: u64 = 1 << 20;

/// Most assignments per round for which a coordinated arm also measures the fraction of
/// the round optimum that sequential commitment attains (an extra joint enumeration per
/// round, outside the planning time): (sites + 1)^n ≤ 10^4 covers foraging up to n = 5.
pub const MAX_OPTIMUM_CHECK: u64 = 10_000;

/// Every active robot's candidates at the round start and the joint optimum over them.
type JointRound<P> = (Vec<Vec<crate::plan::Candidate<P>>>, crate::plan::JointOptimum);

impl<T: Testbed> Team<'_, T> {
    /// Call `f` with the testbed's team value of an assignment of the active robots
    /// under the shared belief and resources (those of the first active robot).
    fn with_team_value<R>(&self, info: &RoundInfo, f: impl FnOnce(&crate::plan::TeamValue<'_, PlanOf<T>>) -> R) -> R {
        let lead = &self.agents[info.active[0]].member;
        let (eta, rho) = (lead.eta(), lead.resources());
        let models: Vec<&T::Model> = info.active.iter().map(|&i| &self.agents[i].model).collect();
        f(&|a: &[&crate::plan::Candidate<PlanOf<T>>]| T::team_value(&models, eta, rho, a))
    }

    /// Centralized joint enumeration over every active robot's candidates under the
    /// shared belief and resources (those of the first active robot), scoring an
    /// assignment by the testbed's team value plus `w` times the joint gain; `None` past
    /// `bound` assignments.
    fn joint_round(&self, info: &RoundInfo, w: f64, bound: u64) -> Option<JointRound<PlanOf<T>>> {
        let lead = &self.agents[info.active[0]].member;
        let (eta, rho) = (lead.eta(), lead.resources());
        let cands: Vec<Vec<crate::plan::Candidate<PlanOf<T>>>> = info
            .active
            .iter()
            .map(|&i| self.agents[i].model.candidates(info.t0, eta, rho))
            .collect();
        let best = self.with_team_value(info, |tv| {
            crate::plan::joint_enumeration(lead.family(), eta, &cands, tv, w, bound)
        })?;
        Some((cands, best))
    }

    /// The joint arm: every active robot adopts its part of the round optimum.
    fn plan_jointly(&mut self, info: &RoundInfo) {
        let w = self.arm.naive_config().epistemic_weight;
        let (cands, best) = self
            .joint_round(info, w, MAX_JOINT_ASSIGNMENTS)
            .expect("joint enumeration within MAX_JOINT_ASSIGNMENTS");
        for (k, &i) in info.active.iter().enumerate() {
            let policy = cands[k][best.choice[k]].policy;
            self.agents[i].model.adopt(policy, info.t0);
            self.commitments.push((i, policy));
        }
    }

    /// For a coordinated arm with exact fusion (one shared belief): the team objective of
    /// the assignment sequential commitment just made, over the round optimum of joint
    /// enumeration on the same candidates and objective (the arm's epistemic weight, 0
    /// with the epistemic channel off). Skipped (no sample) for the whole trial when its
    /// first round has more than [`MAX_OPTIMUM_CHECK`] assignments, and for a round past
    /// that bound, whose optimum is not positive, or where a committed policy is not
    /// among the round-start candidates.
    fn optimum_fraction(&mut self, info: &RoundInfo, cfg: &crate::plan::PlanConfig) -> Option<f64> {
        let w = match cfg.epistemic {
            crate::plan::EpistemicMode::Off => 0.0,
            _ => cfg.epistemic_weight,
        };
        // Decided on the first round, which has the most candidates: a team too large to
        // enumerate then is not measured at all, rather than only in its late rounds.
        if self.measure_optimum == Some(false) {
            return None;
        }
        let round = self.joint_round(info, w, MAX_OPTIMUM_CHECK);
        if !*self.measure_optimum.get_or_insert(round.is_some()) {
            return None;
        }
        let (cands, best) = round?;
        if best.objective <= 0.0 {
            return None;
        }
        let mut chosen = Vec::with_capacity(info.active.len());
        for (k, &i) in info.active.iter().enumerate() {
            let &(_, policy) = self.commitments.iter().find(|(r, _)| *r == i)?;
            chosen.push(cands[k].iter().find(|c| c.policy == policy)?);
        }
        let lead = &self.agents[info.active[0]].member;
        let seq = self.with_team_value(info, |tv| {
            crate::plan::round_objective(lead.family(), lead.eta(), &chosen, tv, w)
        });
        Some(seq / best.objective)
    }
}

impl<T: Testbed> Parties<T> for Team<'_, T> {
    type Error = std::convert::Infallible;

    fn start(&mut self, referee: &Referee<T>, info: &RoundInfo) -> Result<(), Self::Error> {
        for &i in &info.active {
            let state = referee.world().state(i);
            self.agents[i].begin_round(info.round, &state);
        }
        let started = Instant::now();
        let coordinated = matches!(self.arm.planning, Planning::Coordinated(_));
        let mut messages: Vec<AnticipatedMessage<PlanOf<T>>> = Vec::new();
        self.commitments.clear();
        self.taken.clear();
        self.fraction = None;
        if self.arm.joint {
            self.plan_jointly(info);
            self.sums.plan_us += started.elapsed().as_secs_f64() * 1e6;
            self.sums.plan_rounds += 1;
            return Ok(());
        }
        for &i in if coordinated { &info.order } else { &info.active } {
            let c = self.agents[i].plan(&messages);
            self.commitments.push((i, c.candidate.policy));
            if coordinated {
                let (p, w) = message_bytes(&anticipated_counts(&c.message));
                self.sums.ant_payload += p;
                self.sums.ant_wire += w;
                self.sums.ant_msgs += 1;
                messages.push(c.message);
            }
        }
        self.sums.plan_us += started.elapsed().as_secs_f64() * 1e6;
        self.sums.plan_rounds += 1;
        if let (Planning::Coordinated(cfg), Some(crate::fusion::FusionRule::Exact)) =
            (&self.arm.planning, self.arm.fusion)
            && !self.arm.oracle
            && let Some(f) = self.optimum_fraction(info, cfg)
        {
            self.sums.opt_fraction += f;
            self.sums.opt_rounds += 1;
            self.fraction = Some(f);
        }
        Ok(())
    }

    fn act(&mut self, t: u32, acting: &[usize]) -> Result<Vec<(usize, T::Action)>, Self::Error> {
        Ok(acting
            .iter()
            .map(|&i| {
                let a = self.agents[i].act(t);
                self.taken.push((i, t, a));
                (i, a)
            })
            .collect())
    }

    fn observe(&mut self, _t: u32, outcomes: &[(usize, Outcome<T::Obs>)]) -> Result<(), Self::Error> {
        for (i, out) in outcomes {
            self.agents[*i].observe(&out.obs);
        }
        Ok(())
    }

    fn end_round(&mut self, referee: &Referee<T>, info: &RoundInfo) -> Result<(), Self::Error> {
        let active = &info.active;
        let unknowns = active.first().map_or(0, |&i| self.agents[i].model.touched().len());
        self.m.co_sense += (0..unknowns)
            .filter(|&r| active.iter().filter(|&&i| self.agents[i].model.touched()[r]).count() >= 2)
            .count() as f64;
        let realized: Vec<(usize, Realized)> = active.iter().map(|&i| (i, self.agents[i].member.realized())).collect();
        if self.arm.fusion.is_some() {
            for (_, r) in &realized {
                let (p, w) = message_bytes(&[r.increment.nnz(), r.resource.nnz()]);
                self.sums.real_payload += p;
                self.sums.real_wire += w;
                self.sums.real_msgs += 1;
            }
        }
        let refs: Vec<(usize, &Realized)> = realized.iter().map(|(i, r)| (*i, r)).collect();
        for a in &mut self.agents {
            let refused = a.member.fuse(info.round, &refs);
            debug_assert_eq!(refused, 0, "in-process increments are always valid");
        }
        let central = referee.world().central(&|_, _| true);
        let mut last: Option<(usize, f64, f64)> = None;
        for &i in active {
            let eta = self.agents[i].member.eta();
            // The paper's direction: the robot's belief from the centralized posterior.
            // Robots that hold the same bits (every robot, under a fusion rule applied
            // alike) share one evaluation: KL costs O(m³) for a Gaussian belief.
            let (kl, kl_rev) = match last {
                Some((j, kl, rev)) if self.agents[j].member.eta() == eta => (kl, rev),
                _ => (T::kl(self.cfg, eta, &central), T::kl(self.cfg, &central, eta)),
            };
            last = Some((i, kl, kl_rev));
            self.sums.kl += kl;
            self.sums.kl_rev += kl_rev;
            self.sums.kl_count += 1;
            let err = eta.iter().zip(&central).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            self.m.fusion_error = self.m.fusion_error.max(err);
        }
        let coordinated = matches!(self.arm.planning, Planning::Coordinated(_));
        (self.trace)(&RoundTrace {
            round: info.round,
            order: if coordinated {
                info.order.clone()
            } else {
                info.active.clone()
            },
            commitments: std::mem::take(&mut self.commitments),
            eta: self.agents.iter().map(|a| a.member.eta().to_vec()).collect(),
            actions: std::mem::take(&mut self.taken),
            reward: referee.reward(),
            optimum_fraction: self.fraction,
        });
        Ok(())
    }
}

/// Run trial `trial` of `arm` under `seed` and return its metrics.
pub fn run_trial<T: Testbed>(cfg: &T::Config, seed: u64, trial: u64, arm: &Arm) -> TrialMetrics {
    run_trial_traced::<T>(cfg, seed, trial, arm, &mut |_| {})
}

/// [`run_trial`], calling `trace` after every round.
pub fn run_trial_traced<T: Testbed>(
    cfg: &T::Config,
    seed: u64,
    trial: u64,
    arm: &Arm,
    trace: &mut dyn FnMut(&RoundTrace<T::Action>),
) -> TrialMetrics {
    let mut referee = Referee::<T>::new(cfg, seed, trial);
    let n = T::robots(cfg);
    let agents = (0..n)
        .map(|i| Agent::new(cfg, seed, trial, i, arm, Some(referee.world())))
        .collect();
    let mut team = Team {
        cfg,
        arm,
        agents,
        m: TrialMetrics {
            trial,
            ..Default::default()
        },
        sums: Sums::default(),
        commitments: Vec::new(),
        taken: Vec::new(),
        fraction: None,
        measure_optimum: None,
        trace,
    };
    let Ok(_rounds) = play_episode(&mut referee, &mut team);
    let Team {
        agents, mut m, sums: s, ..
    } = team;
    m.reward = referee.reward();
    m.episode_steps = f64::from(referee.steps_played());
    m.kl = s.kl / s.kl_count.max(1) as f64;
    m.kl_reverse = s.kl_rev / s.kl_count.max(1) as f64;
    m.belief_accuracy = agents
        .iter()
        .map(|a| referee.world().belief_accuracy(a.member.eta()))
        .sum::<f64>()
        / n as f64;
    m.plan_us = s.plan_us / s.plan_rounds.max(1) as f64;
    m.anticipated_msgs = s.ant_msgs as f64;
    m.anticipated_payload = s.ant_payload as f64 / s.ant_msgs.max(1) as f64;
    m.anticipated_wire = s.ant_wire as f64 / s.ant_msgs.max(1) as f64;
    m.realized_msgs = s.real_msgs as f64;
    m.realized_payload = s.real_payload as f64 / s.real_msgs.max(1) as f64;
    m.realized_wire = s.real_wire as f64 / s.real_msgs.max(1) as f64;
    m.optimum_fraction = s.opt_fraction;
    m.optimum_rounds = s.opt_rounds as f64;
    m
}
