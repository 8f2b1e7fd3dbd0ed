//! The epistemic channel of each family: what a committed robot sends and how a
//! receiver turns it into its conditional gain (Definition 4, Theorem 1, Sec. 6).

use std::borrow::Cow;

use super::EpistemicMode;
use crate::family::{ConjugateFamily, Dirichlet, Finite, Gaussian, SparseVec};

/// The epistemic part of an anticipated message.
#[derive(Debug, Clone, PartialEq)]
pub enum Epistemic<P> {
    /// A mean increment in natural-parameter coordinates, eq. (anticipated).
    Mean(SparseVec),
    /// The plan itself in the family's compact coordinates: planned visit counts per
    /// context (Dirichlet) or the number and accuracy of planned readings per unknown
    /// (finite classes, for the exact finite sum).
    Plan(P),
}

/// A family that can coordinate plans through anticipated messages.
pub trait Coordinated: ConjugateFamily {
    /// What a robot that committed to `plan` under shared belief `eta_g` sends on the
    /// epistemic channel in `mode` (never called with [`EpistemicMode::Off`]).
    fn epistemic_message(&self, eta_g: &[f64], plan: &Self::Plan, mode: EpistemicMode) -> Epistemic<Self::Plan>;

    /// The belief a robot rolls its candidates out under for their task value, given the
    /// shared `eta_g` and the anticipated `eta_tilde`. Algorithm 1 rolls out under
    /// `eta_tilde`; that is the default, and for Gaussian and Dirichlet beliefs it leaves
    /// the predictive mean unchanged (Sec. 6).
    fn rollout_belief<'a>(&self, eta_g: &'a [f64], eta_tilde: &'a [f64]) -> &'a [f64] {
        let _ = eta_g;
        eta_tilde
    }

    /// The anticipated increment a receiver rebuilds from a message (a mean increment is
    /// the message itself, borrowed).
    fn anticipated_increment<'m>(&self, eta_g: &[f64], msg: &'m Epistemic<Self::Plan>) -> Cow<'m, SparseVec> {
        match msg {
            Epistemic::Mean(s) => Cow::Borrowed(s),
            Epistemic::Plan(p) => Cow::Owned(self.mean_increment(eta_g, p)),
        }
    }

    /// The conditional gain of `plan` given the received messages, where
    /// `eta_tilde = eta_g + Σ anticipated increments` (eq. (counterfactual)). The default
    /// evaluates the gain at `eta_tilde`, which Theorem 1(a),(b) makes exact.
    ///
    /// Precondition on `received`: each message passed
    /// [`super::PlanCodec::check_epistemic`] (or was decoded by
    /// [`super::PlanCodec::decode_epistemic`]) and the slice passed
    /// [`super::PlanCodec::check_pooled`], under the receiver's [`super::PlanLimits`].
    /// Otherwise the cost is unbounded: a finite class's exact sum grows exponentially in
    /// the number of distinct accuracies the received plans report on one unknown.
    fn coordinated_gain(
        &self,
        eta_g: &[f64],
        eta_tilde: &[f64],
        plan: &Self::Plan,
        received: &[&Epistemic<Self::Plan>],
        mode: EpistemicMode,
    ) -> f64 {
        let _ = (eta_g, received, mode);
        self.gain(eta_tilde, plan)
    }

    /// [`Self::coordinated_gain`] of many candidate plans under one anticipated belief;
    /// with `received` empty, the unconditional gains at `eta_tilde`. A family overrides
    /// it to share work across candidates (the Gaussian factors `Λ̃` once).
    fn coordinated_gains(
        &self,
        eta_g: &[f64],
        eta_tilde: &[f64],
        plans: &[&Self::Plan],
        received: &[&Epistemic<Self::Plan>],
        mode: EpistemicMode,
    ) -> Vec<f64> {
        plans
            .iter()
            .map(|p| {
                if received.is_empty() {
                    self.gain(eta_tilde, p)
                } else {
                    self.coordinated_gain(eta_g, eta_tilde, p, received, mode)
                }
            })
            .collect()
    }
}

impl Coordinated for Gaussian {
    /// The mean increment `(Σ φ φᵀμ, Σ φ φᵀ)/σ²`, exact for fixed sampling locations.
    fn epistemic_message(&self, eta_g: &[f64], plan: &Self::Plan, _mode: EpistemicMode) -> Epistemic<Self::Plan> {
        Epistemic::Mean(self.mean_increment(eta_g, plan))
    }

    /// Factor the anticipated precision once, then evaluate every candidate against it,
    /// all candidates' samples whitened in one batched solve ([`crate::family::GaussianPosterior::gains`]).
    fn coordinated_gains(
        &self,
        _eta_g: &[f64],
        eta_tilde: &[f64],
        plans: &[&Self::Plan],
        _received: &[&Epistemic<Self::Plan>],
        _mode: EpistemicMode,
    ) -> Vec<f64> {
        match self.prepared(eta_tilde) {
            Some(post) => post.gains(plans),
            None => vec![f64::NAN; plans.len()],
        }
    }
}

impl Coordinated for Dirichlet {
    /// The planned visit counts; the receiver rebuilds `n_j a_j / N_j` (Sec. 6).
    fn epistemic_message(&self, _eta_g: &[f64], plan: &Self::Plan, _mode: EpistemicMode) -> Epistemic<Self::Plan> {
        Epistemic::Plan(plan.clone())
    }
}

impl Coordinated for Finite {
    /// The mean log-likelihood increment (`Mean`), or the planned readings (`Exact`).
    fn epistemic_message(&self, eta_g: &[f64], plan: &Self::Plan, mode: EpistemicMode) -> Epistemic<Self::Plan> {
        match mode {
            EpistemicMode::Exact => Epistemic::Plan(plan.clone()),
            _ => Epistemic::Mean(self.mean_increment(eta_g, plan)),
        }
    }

    /// The shared belief: in a finite class the mean log-likelihood increment moves the
    /// predictive probabilities away from 1/2, but a robot acts on the shared belief plus
    /// its own readings until the next synchronization, so its task value is rolled out
    /// under that belief (the anticipated consumption still enters through the resources).
    fn rollout_belief<'a>(&self, eta_g: &'a [f64], _eta_tilde: &'a [f64]) -> &'a [f64] {
        eta_g
    }

    /// `Mean`: the gain at `eta_tilde` (Theorem 1(c) says it can miss the redundancy);
    /// `Exact`: the finite sum over the support of the reported readings' increment,
    /// under the shared belief plus any mean increments received. Its cost is
    /// `O(L · S(received on u) · S(plan on u))` per unknown `u` the plan reads, so debug
    /// builds assert that the received plans pool to at most
    /// [`super::SUPPORT_CEILING`] support points on each such unknown (see the
    /// precondition on [`Coordinated::coordinated_gain`]).
    fn coordinated_gain(
        &self,
        eta_g: &[f64],
        eta_tilde: &[f64],
        plan: &Self::Plan,
        received: &[&Epistemic<Self::Plan>],
        mode: EpistemicMode,
    ) -> f64 {
        if mode != EpistemicMode::Exact {
            return self.gain(eta_tilde, plan);
        }
        let mut base = eta_g.to_vec();
        let mut given = Vec::new();
        for msg in received {
            match msg {
                Epistemic::Mean(s) => s.add_to(&mut base, 1.0),
                Epistemic::Plan(p) => given.push(p.clone()),
            }
        }
        debug_assert!(
            super::codec::pooled_support_within_ceiling(self, plan, &given),
            "received plans pool to more than {} support points on an unknown the plan reads; \
             check them with PlanCodec::check_pooled",
            super::SUPPORT_CEILING
        );
        self.conditional_gain(&base, plan, &given)
    }
}
