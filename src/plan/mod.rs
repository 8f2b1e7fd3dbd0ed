//! Coordinated planning (paper, Secs. 5 and 7: Definitions 2-4, Prop. 4, Theorem 1,
//! Corollary 1, Remark 2, Algorithm 1 step 1).
//!
//! A testbed supplies, per robot, a [`Rollouts`] implementation that evaluates the
//! robot's candidate policies under a given (anticipated) belief and resource state:
//! each [`Candidate`] carries the expected task value, the own-state term and the
//! policy's *evidence plan* in the family's coordinates. The planners then differ only
//! in which information gain they add to the value:
//!
//! - [`naive_plan`] (NP): every robot scores its candidates by the unconditional gain
//!   under the shared belief, so the team chases the same unknown;
//! - [`sequential_commitment`] (CP): robots commit in a seeded random order, and each
//!   scores its candidates by the conditional gain given the anticipated messages
//!   ([`AnticipatedMessage`]) of the robots that committed before it (Definition 3);
//! - [`joint_enumeration`]: the centralized upper bound, all assignments of one
//!   candidate per robot, cost `Π_i |Π_i|`.
//!
//! The epistemic channel ([`EpistemicMode`]) and the pragmatic channel (consumable
//! resources, Remark 2) can each be switched off, as the paper's ablations do.
//!
//! [`PlanCodec`] carries the epistemic channel across processes: it turns an
//! [`Epistemic`] message into the entries of a wire block and back, and validates a
//! received message, its cost to evaluate included ([`PlanLimits`]).

mod codec;
mod coordinated;
mod planners;

pub use codec::{PlanCodec, PlanError, PlanLimits, SUPPORT_CEILING};
pub use coordinated::{Coordinated, Epistemic};
pub use planners::{
    Commitment, JointOptimum, RoundPlan, TeamValue, commit, exactness_errors, joint_enumeration, naive_plan,
    round_objective, sequential_commitment,
};

use crate::family::SparseVec;

/// One candidate policy of one robot, evaluated by a rollout.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate<P> {
    /// The testbed's identifier of the policy (e.g. target rock, waypoint); stable across rounds.
    pub policy: usize,
    /// Expected task value `E[C(o)]` of the rollout (higher is better).
    pub value: f64,
    /// Expected information gain about the robot's own state (the modular own-state term).
    pub own_state: f64,
    /// The planned observations in the family's coordinates.
    pub plan: P,
    /// Expected change of the consumable resources `ρ` (Remark 2), sparse over resources.
    pub resource: SparseVec,
}

impl<P> Candidate<P> {
    /// A candidate with no own-state term and no resource use.
    pub fn new(policy: usize, value: f64, plan: P) -> Self {
        Self {
            policy,
            value,
            own_state: 0.0,
            plan,
            resource: SparseVec::new(),
        }
    }
}

/// A robot's model: its candidate policies rolled out under a given belief.
pub trait Rollouts<P> {
    /// The candidates, rolled out under natural parameter `eta` and resource state
    /// `resources`. Must return at least one candidate.
    fn candidates(&self, eta: &[f64], resources: &[f64]) -> Vec<Candidate<P>>;
}

impl<P, F: Fn(&[f64], &[f64]) -> Vec<Candidate<P>>> Rollouts<P> for F {
    fn candidates(&self, eta: &[f64], resources: &[f64]) -> Vec<Candidate<P>> {
        self(eta, resources)
    }
}

/// How the epistemic channel carries a committed teammate's plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum EpistemicMode {
    /// No epistemic coordination: later robots score by the unconditional gain.
    Off,
    /// The mean increment of eq. (anticipated), eq. (counterfactual): exact for Gaussian
    /// and Dirichlet (Theorem 1(a),(b)), uninformative at the common prior for finite classes.
    Mean,
    /// The exact conditional gain: as `Mean` for Gaussian and Dirichlet, the finite sum of
    /// Theorem 1(c) over the teammates' reported readings for finite classes.
    Exact,
}

/// Planner settings shared by every planner.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PlanConfig {
    /// Epistemic channel.
    pub epistemic: EpistemicMode,
    /// Pragmatic channel: later robots roll out under the resources as committed
    /// teammates are expected to leave them (Remark 2).
    pub pragmatic: bool,
    /// Weight of the information gain (nats) against the task value in the expected
    /// free energy; 1 in the paper.
    pub epistemic_weight: f64,
}

impl Default for PlanConfig {
    fn default() -> Self {
        Self {
            epistemic: EpistemicMode::Exact,
            pragmatic: true,
            epistemic_weight: 1.0,
        }
    }
}

/// What a committed robot broadcasts (Definition 4 and Remark 2).
#[derive(Debug, Clone, PartialEq)]
pub struct AnticipatedMessage<P> {
    /// The committed robot.
    pub sender: u16,
    /// The round.
    pub round: u32,
    /// Epistemic channel (absent when the channel is off).
    pub epistemic: Option<Epistemic<P>>,
    /// Pragmatic channel: expected change of consumable resources (absent when off).
    pub resource: Option<SparseVec>,
}
