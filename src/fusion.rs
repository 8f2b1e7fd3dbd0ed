//! Fusion rules (paper, Sec. 4 and Sec. 8.3) and the idempotent increment ledger
//! (Prop. 1, Prop. 2, and the Limitations paragraph: "record which increments have
//! been added, as the channel filter does").
//!
//! At a synchronization every robot holds `η^i = η^G + Δη^i`. The rules differ in how
//! many copies of the common `η^G` the fused parameter keeps:
//!
//! | rule | fused natural parameter |
//! |---|---|
//! | [`FusionRule::Naive`] (NF) | `n·η^G + Σ Δη^i` (product of local posteriors) |
//! | [`FusionRule::Exact`] (CF) | `η^G + Σ Δη^i` (eq. (fusion), the centralized posterior) |
//! | [`FusionRule::CovarianceIntersection`] (CI) | `η^G + (1/n) Σ Δη^i` (equal weights) |
//!
//! The [`Ledger`] is exact fusion made idempotent: the shared parameter is the prior plus
//! every accepted increment, each [`IncrementId`] at most once, summed in the canonical
//! order of the ids whatever the arrival order, so that a duplicate changes nothing, a
//! late increment is added when it arrives, and two robots that hold the same set of
//! increments hold bit-identical parameters.

use std::collections::BTreeMap;

use thiserror::Error;

use crate::family::{ConjugateFamily, FamilyError, SparseVec};

/// How local posteriors are combined at a synchronization.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum FusionRule {
    /// Naive product of the local posteriors (NF): counts `η^G` once per robot.
    Naive,
    /// Exact additive fusion (CF), eq. (fusion).
    Exact,
    /// Covariance intersection with equal weights (CI): `η^G + (1/n) Σ Δη^i`.
    CovarianceIntersection,
}

impl FusionRule {
    /// Short name used in arm labels ("NF", "CF", "CI").
    pub fn label(self) -> &'static str {
        match self {
            Self::Naive => "NF",
            Self::Exact => "CF",
            Self::CovarianceIntersection => "CI",
        }
    }

    /// Fuse in place: `eta` holds `η^G` on entry and the fused parameter on return.
    /// `n` is the number of local posteriors combined (the team size); `increments`
    /// are the robots' realized increments `Δη^i`, added in the order given.
    pub fn fuse_into(self, eta: &mut [f64], n: usize, increments: &[&SparseVec]) {
        let (prior_copies, weight) = match self {
            Self::Naive => (n.max(1) as f64, 1.0),
            Self::Exact => (1.0, 1.0),
            Self::CovarianceIntersection => (1.0, 1.0 / n.max(1) as f64),
        };
        if prior_copies != 1.0 {
            eta.iter_mut().for_each(|x| *x *= prior_copies);
        }
        for inc in increments {
            inc.add_to(eta, weight);
        }
    }

    /// The fused parameter for common parameter `eta_g`, `n` robots and their increments.
    pub fn fuse(self, eta_g: &[f64], n: usize, increments: &[&SparseVec]) -> Vec<f64> {
        let mut eta = eta_g.to_vec();
        self.fuse_into(&mut eta, n, increments);
        eta
    }
}

/// What an increment is evidence of: data already gathered, or a plan's expectation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub enum EvidenceKind {
    /// The realized increment of data a robot gathered (fusion).
    Realized,
    /// The anticipated increment of a committed plan (planning; never fused).
    Anticipated,
}

/// Identity of an increment: who sent it, for which round, and of which kind.
///
/// The derived order (round, then sender, then kind) is the canonical summation order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub struct IncrementId {
    /// Synchronization round the evidence belongs to.
    pub round: u32,
    /// Robot that gathered it.
    pub sender: u16,
    /// Realized or anticipated.
    pub kind: EvidenceKind,
}

impl IncrementId {
    /// The id of robot `sender`'s realized increment of round `round`.
    pub fn realized(sender: u16, round: u32) -> Self {
        Self {
            round,
            sender,
            kind: EvidenceKind::Realized,
        }
    }
}

/// What [`Ledger::add`] did with an increment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// New: the belief now contains it.
    Added,
    /// Already held with identical content: ignored.
    Duplicate,
}

/// Why the ledger refused an increment; the belief is unchanged in every case.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LedgerError {
    /// The increment is not valid for the family (range, finiteness, sign, definiteness).
    #[error("increment {id:?} rejected: {source}")]
    Invalid {
        /// The increment's id.
        id: IncrementId,
        /// What was wrong.
        source: FamilyError,
    },
    /// Only realized increments enter the shared belief.
    #[error("increment {0:?} is anticipated evidence, which is never fused")]
    NotRealized(IncrementId),
    /// An increment with this id is already held with different content.
    #[error("increment {0:?} conflicts with the one already held under the same id")]
    Conflict(IncrementId),
    /// The prior given to [`Ledger::new`] is not a proper belief of the family.
    #[error("the prior is not a proper belief: {0}")]
    ImproperPrior(String),
}

/// The shared belief as prior plus a set of accepted realized increments (Prop. 2).
#[derive(Debug, Clone)]
pub struct Ledger<F: ConjugateFamily> {
    family: F,
    prior: Vec<f64>,
    eta: Vec<f64>,
    held: BTreeMap<IncrementId, SparseVec>,
}

impl<F: ConjugateFamily> Ledger<F> {
    /// A ledger holding only the common prior `q_{η_0}`.
    pub fn new(family: F, prior: Vec<f64>) -> Result<Self, LedgerError> {
        if prior.len() != family.dim() {
            return Err(LedgerError::ImproperPrior(format!(
                "length {} but the family has dimension {}",
                prior.len(),
                family.dim()
            )));
        }
        if !family.is_proper(&prior) {
            return Err(LedgerError::ImproperPrior("outside the natural parameter space".into()));
        }
        Ok(Self {
            family,
            eta: prior.clone(),
            prior,
            held: BTreeMap::new(),
        })
    }

    /// The family.
    pub fn family(&self) -> &F {
        &self.family
    }

    /// The common prior `η_0`.
    pub fn prior(&self) -> &[f64] {
        &self.prior
    }

    /// The shared natural parameter: the prior plus every held increment, in canonical order.
    pub fn eta(&self) -> &[f64] {
        &self.eta
    }

    /// Whether the belief contains the increment `id`.
    pub fn contains(&self, id: &IncrementId) -> bool {
        self.held.contains_key(id)
    }

    /// The increment held under `id`.
    pub fn get(&self, id: &IncrementId) -> Option<&SparseVec> {
        self.held.get(id)
    }

    /// Ids of the increments the belief contains, in canonical order.
    pub fn ids(&self) -> impl Iterator<Item = &IncrementId> + '_ {
        self.held.keys()
    }

    /// Number of increments held.
    pub fn len(&self) -> usize {
        self.held.len()
    }

    /// True when only the prior is held.
    pub fn is_empty(&self) -> bool {
        self.held.is_empty()
    }

    /// The ids among `expected` that the belief does not contain.
    pub fn missing<I: IntoIterator<Item = IncrementId>>(&self, expected: I) -> Vec<IncrementId> {
        expected.into_iter().filter(|id| !self.held.contains_key(id)).collect()
    }

    /// Add a realized increment. A duplicate (same id, same content) is ignored; an
    /// increment that arrives after ones later in canonical order is folded in so that
    /// the result equals the canonical-order sum exactly. Any error leaves the belief as
    /// it was.
    pub fn add(&mut self, id: IncrementId, inc: SparseVec) -> Result<Admission, LedgerError> {
        if id.kind != EvidenceKind::Realized {
            return Err(LedgerError::NotRealized(id));
        }
        if let Some(held) = self.held.get(&id) {
            return if *held == inc {
                Ok(Admission::Duplicate)
            } else {
                Err(LedgerError::Conflict(id))
            };
        }
        inc.check_dim(self.family.dim())
            .and_then(|()| self.family.check_increment(&inc))
            .map_err(|source| LedgerError::Invalid { id, source })?;
        let in_order = self.held.keys().next_back().is_none_or(|last| *last < id);
        let candidate = if in_order {
            let mut eta = self.eta.clone();
            inc.add_to(&mut eta, 1.0);
            eta
        } else {
            let mut eta = self.prior.clone();
            for (held_id, held) in &self.held {
                if *held_id > id {
                    break;
                }
                held.add_to(&mut eta, 1.0);
            }
            inc.add_to(&mut eta, 1.0);
            for (_, held) in self.held.range(id..) {
                held.add_to(&mut eta, 1.0);
            }
            eta
        };
        if !self.family.is_proper(&candidate) {
            return Err(LedgerError::Invalid {
                id,
                source: FamilyError::Improper("the fused parameter leaves the natural parameter space".into()),
            });
        }
        self.eta = candidate;
        self.held.insert(id, inc);
        Ok(Admission::Added)
    }

    /// The natural parameter obtained from the prior and the held increments whose ids
    /// satisfy `keep` (Prop. 2: proper for every subset).
    pub fn subset_eta<P: Fn(&IncrementId) -> bool>(&self, keep: P) -> Vec<f64> {
        let mut eta = self.prior.clone();
        for (id, inc) in &self.held {
            if keep(id) {
                inc.add_to(&mut eta, 1.0);
            }
        }
        eta
    }
}
