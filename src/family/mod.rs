//! Conjugate exponential families behind one trait (paper, Sec. 6 and Assumption 3).
//!
//! Every family keeps its natural parameter as a flat `Vec<f64>` with a documented,
//! family-specific layout, so that fusion (Prop. 1) is the addition of sparse
//! [`SparseVec`] increments in the same coordinates, whatever the family:
//!
//! | family | natural parameter | increment |
//! |---|---|---|
//! | [`Dirichlet`] | pseudo-counts `a[m, j]`, context by context | tallies (nonnegative) |
//! | [`Gaussian`] | `(Λμ, upper triangle of Λ)` | `(Σ φ y, Σ φ φᵀ) / σ²` |
//! | [`Finite`] | log posterior ratios `ln p(l)/p(0)`, `l = 1..L`, unknown by unknown | log-likelihood ratios |
//!
//! All information quantities are in nats; [`nats_to_bits`] converts.

pub mod dirichlet;
pub mod finite;
pub mod gaussian;

pub use dirichlet::{Dirichlet, DirichletError, DirichletPlan};
pub use finite::{Finite, FiniteError, FinitePlan, MAX_ACCURACY, Reading, SupportPoint};
pub use gaussian::{DetForm, Gaussian, GaussianError, GaussianPlan, GaussianPosterior};

use thiserror::Error;

/// Which conjugate family a belief or a block belongs to; the value is the wire code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[repr(u8)]
pub enum FamilyKind {
    /// Dirichlet pseudo-counts over categorical contexts.
    Dirichlet = 1,
    /// Gaussian weights of a linear-in-features model, information form.
    Gaussian = 2,
    /// Independent unknowns over finitely many hypotheses.
    Finite = 3,
}

impl FamilyKind {
    /// The family with wire code `code`, if any.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            1 => Some(Self::Dirichlet),
            2 => Some(Self::Gaussian),
            3 => Some(Self::Finite),
            _ => None,
        }
    }

    /// Lower-case name, as used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Dirichlet => "dirichlet",
            Self::Gaussian => "gaussian",
            Self::Finite => "finite",
        }
    }
}

/// A sparse vector in the coordinates of a natural parameter: strictly increasing
/// indices, one value each.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SparseVec {
    idx: Vec<u32>,
    val: Vec<f64>,
}

/// Why a [`SparseVec`] or an increment was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FamilyError {
    /// Indices must be strictly increasing.
    #[error("index {index} at position {position} is not greater than the index before it")]
    Unsorted {
        /// Position of the offending entry.
        position: usize,
        /// Its index.
        index: u32,
    },
    /// `idx` and `val` have different lengths.
    #[error("{indices} indices but {values} values")]
    LengthMismatch {
        /// Number of indices.
        indices: usize,
        /// Number of values.
        values: usize,
    },
    /// An index is at or past the dimension of the natural parameter.
    #[error("index {index} is out of range for dimension {dim}")]
    IndexOutOfRange {
        /// The index.
        index: u32,
        /// The dimension.
        dim: usize,
    },
    /// A value is NaN or infinite.
    #[error("value at index {index} is not finite ({value})")]
    NonFinite {
        /// The index.
        index: u32,
        /// The value.
        value: f64,
    },
    /// A tally (Dirichlet increment) is negative.
    #[error("count at index {index} is negative ({value})")]
    NegativeCount {
        /// The index.
        index: u32,
        /// The value.
        value: f64,
    },
    /// A natural parameter has the wrong length.
    #[error("natural parameter has length {got}, the family has dimension {expected}")]
    DimensionMismatch {
        /// The family's dimension.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// Adding the increment would leave the natural parameter space.
    #[error("the increment would make the belief improper: {0}")]
    Improper(String),
}

impl SparseVec {
    /// The empty increment.
    pub fn new() -> Self {
        Self::default()
    }

    /// Build from parallel index and value vectors; indices must be strictly increasing.
    pub fn from_parts(idx: Vec<u32>, val: Vec<f64>) -> Result<Self, FamilyError> {
        if idx.len() != val.len() {
            return Err(FamilyError::LengthMismatch {
                indices: idx.len(),
                values: val.len(),
            });
        }
        for p in 1..idx.len() {
            if idx[p] <= idx[p - 1] {
                return Err(FamilyError::Unsorted {
                    position: p,
                    index: idx[p],
                });
            }
        }
        Ok(Self { idx, val })
    }

    /// Build from (index, value) pairs in any order; values of a repeated index are summed.
    pub fn from_pairs(mut pairs: Vec<(u32, f64)>) -> Self {
        pairs.sort_by_key(|p| p.0);
        let mut idx: Vec<u32> = Vec::with_capacity(pairs.len());
        let mut val: Vec<f64> = Vec::with_capacity(pairs.len());
        for (i, v) in pairs {
            if idx.last() == Some(&i) {
                *val.last_mut().expect("parallel vectors") += v;
            } else {
                idx.push(i);
                val.push(v);
            }
        }
        Self { idx, val }
    }

    /// The nonzero entries of a dense vector.
    pub fn from_dense(dense: &[f64]) -> Self {
        let nz = dense.iter().filter(|v| **v != 0.0).count();
        if nz == dense.len() {
            return Self {
                idx: (0..dense.len() as u32).collect(),
                val: dense.to_vec(),
            };
        }
        let mut s = Self {
            idx: Vec::with_capacity(nz),
            val: Vec::with_capacity(nz),
        };
        for (i, &v) in dense.iter().enumerate() {
            if v != 0.0 {
                s.idx.push(i as u32);
                s.val.push(v);
            }
        }
        s
    }

    /// Indices, strictly increasing.
    pub fn indices(&self) -> &[u32] {
        &self.idx
    }

    /// Values, parallel to [`Self::indices`].
    pub fn values(&self) -> &[f64] {
        &self.val
    }

    /// Number of stored entries.
    pub fn nnz(&self) -> usize {
        self.idx.len()
    }

    /// True when no entry is stored.
    pub fn is_empty(&self) -> bool {
        self.idx.is_empty()
    }

    /// (index, value) pairs in index order.
    pub fn iter(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.idx.iter().map(|&i| i as usize).zip(self.val.iter().copied())
    }

    /// `dense += scale * self`. Indices must be in range (checked by [`Self::check_dim`]).
    pub fn add_to(&self, dense: &mut [f64], scale: f64) {
        for (i, v) in self.iter() {
            dense[i] += scale * v;
        }
    }

    /// The dense vector of length `dim`.
    pub fn to_dense(&self, dim: usize) -> Vec<f64> {
        let mut d = vec![0.0; dim];
        self.add_to(&mut d, 1.0);
        d
    }

    /// Every value multiplied by `s`.
    pub fn scaled(&self, s: f64) -> Self {
        Self {
            idx: self.idx.clone(),
            val: self.val.iter().map(|v| v * s).collect(),
        }
    }

    /// The sum of two sparse vectors.
    pub fn plus(&self, other: &Self) -> Self {
        let mut pairs: Vec<(u32, f64)> = self.idx.iter().copied().zip(self.val.iter().copied()).collect();
        pairs.extend(other.idx.iter().copied().zip(other.val.iter().copied()));
        Self::from_pairs(pairs)
    }

    /// Check that every index is below `dim` and every value is finite.
    pub fn check_dim(&self, dim: usize) -> Result<(), FamilyError> {
        for (i, v) in self.iter() {
            if i >= dim {
                return Err(FamilyError::IndexOutOfRange { index: i as u32, dim });
            }
            if !v.is_finite() {
                return Err(FamilyError::NonFinite {
                    index: i as u32,
                    value: v,
                });
            }
        }
        Ok(())
    }
}

/// A conjugate exponential family `q_η(θ) = exp(<η, u(θ)> − Φ(η))` (Assumption 3).
///
/// The natural parameter is a dense `&[f64]` of length [`Self::dim`]; conditioning on
/// data adds a [`SparseVec`] increment. Methods that take `eta` assume it has the
/// family's dimension and lies in the natural parameter space ([`Self::is_proper`]);
/// the fallible edges (the ledger, the wire decoder) check this before calling them.
pub trait ConjugateFamily: Clone + std::fmt::Debug + Send + Sync {
    /// Planned future observations in the family's own coordinates: feature vectors
    /// (Gaussian), visit counts per context (Dirichlet), readings per unknown (finite).
    type Plan: Clone + std::fmt::Debug + Send + Sync;

    /// The family's wire code.
    fn kind(&self) -> FamilyKind;

    /// Length of the natural parameter.
    fn dim(&self) -> usize;

    /// Whether `eta` is in the natural parameter space (a proper belief).
    fn is_proper(&self, eta: &[f64]) -> bool;

    /// Family-specific checks on a realized or anticipated increment, beyond range and
    /// finiteness: nonnegative tallies for Dirichlet counts, a positive semidefinite
    /// precision block for Gaussians.
    fn check_increment(&self, inc: &SparseVec) -> Result<(), FamilyError>;

    /// `KL(q_p ‖ q_q)` in nats.
    fn kl(&self, p: &[f64], q: &[f64]) -> f64;

    /// Expected information gain `I(θ; o_plan)` in nats of the planned observations
    /// under `q_eta`: the planning objective of the family (mutual information for
    /// Gaussian and finite classes, the novelty objective for Dirichlet counts).
    fn gain(&self, eta: &[f64], plan: &Self::Plan) -> f64;

    /// The mean evidence increment of a plan under the predictive belief `q_eta`
    /// (the anticipated increment of Definition 4, eq. (anticipated)).
    fn mean_increment(&self, eta: &[f64], plan: &Self::Plan) -> SparseVec;

    /// Exact conditional gain `I(θ; o_plan | o_given)` in nats, where `given` are the
    /// committed teammates' plans. Gaussian and Dirichlet: `gain` at `eta` plus the
    /// mean increments (exact by Theorem 1(a),(b)); finite classes: the finite sum of
    /// Theorem 1(c).
    fn conditional_gain(&self, eta: &[f64], plan: &Self::Plan, given: &[Self::Plan]) -> f64;

    /// Joint gain of several plans taken together, `I(θ; o_1, …, o_k)` in nats.
    fn joint_gain(&self, eta: &[f64], plans: &[Self::Plan]) -> f64;
}

/// The gain under the anticipated belief `eta + Σ mean increments of given` (eq.
/// (counterfactual)): exact for Gaussian and Dirichlet, an approximation for finite classes.
pub fn gain_after_mean<F: ConjugateFamily>(family: &F, eta: &[f64], plan: &F::Plan, given: &[F::Plan]) -> f64 {
    if given.is_empty() {
        return family.gain(eta, plan);
    }
    let mut anticipated = eta.to_vec();
    for g in given {
        family.mean_increment(eta, g).add_to(&mut anticipated, 1.0);
    }
    family.gain(&anticipated, plan)
}

/// Convert nats to bits.
pub fn nats_to_bits(x: f64) -> f64 {
    x / std::f64::consts::LN_2
}

/// Natural-log entropy terms `−Σ p ln p`, with `0 ln 0 = 0`.
pub fn entropy(p: &[f64]) -> f64 {
    p.iter().filter(|&&x| x > 0.0).map(|&x| -x * x.ln()).sum()
}
