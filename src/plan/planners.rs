//! Naive planning, sequential commitment (Algorithm 1 step 1) and centralized joint
//! enumeration, generic over the family.

use std::borrow::Cow;

use super::{AnticipatedMessage, Candidate, Coordinated, Epistemic, EpistemicMode, PlanConfig, Rollouts};

/// Scores the task value of an assignment of one candidate per robot (e.g. additive, or
/// "the first arrival collects").
pub type TeamValue<'a, P> = dyn Fn(&[&Candidate<P>]) -> f64 + 'a;

/// One robot's commitment in a round.
#[derive(Debug, Clone, PartialEq)]
pub struct Commitment<P> {
    /// The robot (index into the team).
    pub robot: usize,
    /// The chosen candidate, as rolled out under the anticipated belief and resources.
    pub candidate: Candidate<P>,
    /// The information gain the planner credited to the chosen plan (nats): conditional
    /// on the messages received, or unconditional when the epistemic channel is off.
    pub gain: f64,
    /// The chosen candidate's score `value + own_state + w·gain` (minus the coordinated
    /// expected free energy of Definition 3).
    pub score: f64,
    /// Number of candidates evaluated.
    pub evaluated: usize,
    /// The anticipated message the robot broadcasts.
    pub message: AnticipatedMessage<P>,
}

/// The commitments of one round, in commitment order.
#[derive(Debug, Clone, PartialEq)]
pub struct RoundPlan<P> {
    /// Commitments in the order robots committed.
    pub commitments: Vec<Commitment<P>>,
}

impl<P> RoundPlan<P> {
    /// The commitment of `robot`, if it committed.
    pub fn of(&self, robot: usize) -> Option<&Commitment<P>> {
        self.commitments.iter().find(|c| c.robot == robot)
    }
}

/// One robot's step of sequential commitment: form the anticipated belief and resources
/// from the messages of the robots that committed before it, roll out and score every
/// candidate by the coordinated expected free energy (Definition 3), commit to the best
/// (the first among equals), and build the anticipated message (Definition 4).
///
/// With `received` empty this is the naive planner's step.
#[allow(clippy::too_many_arguments)]
pub fn commit<F: Coordinated, R: Rollouts<F::Plan> + ?Sized>(
    family: &F,
    eta_g: &[f64],
    resources: &[f64],
    robot: usize,
    round: u32,
    model: &R,
    received: &[AnticipatedMessage<F::Plan>],
    cfg: &PlanConfig,
) -> Commitment<F::Plan> {
    let epistemic: Vec<&Epistemic<F::Plan>> = if cfg.epistemic == EpistemicMode::Off {
        Vec::new()
    } else {
        received.iter().filter_map(|m| m.epistemic.as_ref()).collect()
    };
    // Without anticipated messages the belief planned under is the shared one, uncopied.
    let mut eta_tilde = Cow::Borrowed(eta_g);
    for msg in &epistemic {
        family.anticipated_increment(eta_g, msg).add_to(eta_tilde.to_mut(), 1.0);
    }
    let mut rho_tilde = resources.to_vec();
    if cfg.pragmatic {
        for r in received.iter().filter_map(|m| m.resource.as_ref()) {
            r.add_to(&mut rho_tilde, 1.0);
        }
    }
    let candidates = model.candidates(family.rollout_belief(eta_g, &eta_tilde), &rho_tilde);
    assert!(!candidates.is_empty(), "robot {robot} has no candidate policy");
    let evaluated = candidates.len();
    let gains = if cfg.epistemic_weight == 0.0 {
        vec![0.0; evaluated]
    } else {
        let plans: Vec<&F::Plan> = candidates.iter().map(|c| &c.plan).collect();
        family.coordinated_gains(eta_g, &eta_tilde, &plans, &epistemic, cfg.epistemic)
    };
    let mut best: Option<(f64, f64, Candidate<F::Plan>)> = None;
    for (cand, gain) in candidates.into_iter().zip(gains) {
        let score = cand.value + cand.own_state + cfg.epistemic_weight * gain;
        if best
            .as_ref()
            .is_none_or(|(s, _, _)| score > *s || (s.is_nan() && !score.is_nan()))
        {
            best = Some((score, gain, cand));
        }
    }
    let (score, gain, candidate) = best.expect("at least one candidate");
    let message = AnticipatedMessage {
        sender: robot as u16,
        round,
        epistemic: (cfg.epistemic != EpistemicMode::Off)
            .then(|| family.epistemic_message(eta_g, &candidate.plan, cfg.epistemic)),
        resource: cfg.pragmatic.then(|| candidate.resource.clone()),
    };
    Commitment {
        robot,
        candidate,
        gain,
        score,
        evaluated,
        message,
    }
}

/// Naive planning (NP): every robot plans under the shared belief and resources alone.
pub fn naive_plan<F: Coordinated>(
    family: &F,
    eta_g: &[f64],
    resources: &[f64],
    models: &[&dyn Rollouts<F::Plan>],
    round: u32,
    cfg: &PlanConfig,
) -> RoundPlan<F::Plan> {
    let commitments = models
        .iter()
        .enumerate()
        .map(|(robot, model)| commit(family, eta_g, resources, robot, round, *model, &[], cfg))
        .collect();
    RoundPlan { commitments }
}

/// Coordinated planning (CP): sequential commitment in `order` (a permutation of the
/// robots, drawn per round from the seeded RNG by the caller); each robot conditions on
/// the messages of the robots before it.
pub fn sequential_commitment<F: Coordinated>(
    family: &F,
    eta_g: &[f64],
    resources: &[f64],
    models: &[&dyn Rollouts<F::Plan>],
    order: &[usize],
    round: u32,
    cfg: &PlanConfig,
) -> RoundPlan<F::Plan> {
    let mut messages: Vec<AnticipatedMessage<F::Plan>> = Vec::with_capacity(order.len());
    let mut commitments = Vec::with_capacity(order.len());
    for &robot in order {
        let mut c = commit(family, eta_g, resources, robot, round, models[robot], &messages, cfg);
        // The message moves to the list later robots condition on, and back at the end
        // (a Gaussian mean increment is ~130 kB: no copy).
        let placeholder = AnticipatedMessage {
            sender: c.message.sender,
            round,
            epistemic: None,
            resource: None,
        };
        messages.push(std::mem::replace(&mut c.message, placeholder));
        commitments.push(c);
    }
    for (c, m) in commitments.iter_mut().zip(messages) {
        c.message = m;
    }
    RoundPlan { commitments }
}

/// The team objective of an assignment: its team task value, the own-state terms, and
/// `w` times the joint gain of the plans under the shared belief (Corollary 1).
pub fn round_objective<F: Coordinated>(
    family: &F,
    eta_g: &[f64],
    assignment: &[&Candidate<F::Plan>],
    team_value: &TeamValue<F::Plan>,
    epistemic_weight: f64,
) -> f64 {
    let plans: Vec<F::Plan> = assignment.iter().map(|c| c.plan.clone()).collect();
    let own: f64 = assignment.iter().map(|c| c.own_state).sum();
    let gain = if epistemic_weight == 0.0 {
        0.0
    } else {
        family.joint_gain(eta_g, &plans)
    };
    team_value(assignment) + own + epistemic_weight * gain
}

/// The best assignment found by [`joint_enumeration`].
#[derive(Debug, Clone, PartialEq)]
pub struct JointOptimum {
    /// For each robot, the index of its chosen candidate in its candidate list.
    pub choice: Vec<usize>,
    /// The round-optimal team objective.
    pub objective: f64,
    /// Number of assignments evaluated.
    pub evaluated: u64,
}

/// Centralized joint enumeration over all assignments of one candidate per robot
/// (cost `Π_i |Π_i|` evaluations of the team objective). `candidates[i]` are robot i's
/// candidates rolled out under the shared belief and resources; `team_value` scores the
/// task value of an assignment (e.g. first arrival collects). Returns `None` when the
/// number of assignments exceeds `max_assignments`.
pub fn joint_enumeration<F: Coordinated>(
    family: &F,
    eta_g: &[f64],
    candidates: &[Vec<Candidate<F::Plan>>],
    team_value: &TeamValue<F::Plan>,
    epistemic_weight: f64,
    max_assignments: u64,
) -> Option<JointOptimum> {
    let mut total: u64 = 1;
    for c in candidates {
        if c.is_empty() {
            return None;
        }
        total = total.checked_mul(c.len() as u64)?;
    }
    if total > max_assignments {
        return None;
    }
    let n = candidates.len();
    let mut choice = vec![0usize; n];
    let mut best = JointOptimum {
        choice: choice.clone(),
        objective: f64::NEG_INFINITY,
        evaluated: 0,
    };
    loop {
        let assignment: Vec<&Candidate<F::Plan>> = (0..n).map(|i| &candidates[i][choice[i]]).collect();
        let obj = round_objective(family, eta_g, &assignment, team_value, epistemic_weight);
        best.evaluated += 1;
        if obj > best.objective {
            best.objective = obj;
            best.choice.clone_from(&choice);
        }
        // Odometer increment.
        let mut k = 0;
        loop {
            if k == n {
                return Some(best);
            }
            choice[k] += 1;
            if choice[k] < candidates[k].len() {
                break;
            }
            choice[k] = 0;
            k += 1;
        }
    }
}

/// Per-commitment exactness error of the anticipated messages: the absolute difference
/// between the gain each robot credited to its committed plan (computed from the
/// messages it received) and the conditional gain `I(θ; o_i | o_<i)` computed from the
/// predecessors' plans themselves (closed form or finite sum). Zero up to rounding
/// wherever Theorem 1 says the message is sufficient.
pub fn exactness_errors<F: Coordinated>(family: &F, eta_g: &[f64], plan: &RoundPlan<F::Plan>) -> Vec<f64> {
    let mut before: Vec<F::Plan> = Vec::with_capacity(plan.commitments.len());
    let mut errors = Vec::with_capacity(plan.commitments.len());
    for c in &plan.commitments {
        let exact = family.conditional_gain(eta_g, &c.candidate.plan, &before);
        errors.push((c.gain - exact).abs());
        before.push(c.candidate.plan.clone());
    }
    errors
}
