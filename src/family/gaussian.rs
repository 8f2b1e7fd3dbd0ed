//! Gaussian information form (paper, Sec. 6, Theorem 1(a)). STUB: replaced by the implementation.
use super::{ConjugateFamily, FamilyError, FamilyKind, SparseVec};

/// Weights `w ~ N(μ, Λ⁻¹)` of `f(x) = wᵀφ(x)`, observed with noise of standard deviation σ.
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussian {
    m: usize,
    sigma: f64,
}

/// Planned samples: the feature vectors φ(x_τ) of the planned sampling locations.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GaussianPlan {
    /// One feature vector (length m) per planned sample.
    pub features: Vec<Vec<f64>>,
}

impl Gaussian {
    /// `m` features, noise standard deviation `sigma > 0`.
    pub fn new(m: usize, sigma: f64) -> Result<Self, FamilyError> {
        Ok(Self { m, sigma })
    }
}

impl ConjugateFamily for Gaussian {
    type Plan = GaussianPlan;
    fn kind(&self) -> FamilyKind {
        FamilyKind::Gaussian
    }
    fn dim(&self) -> usize {
        self.m + self.m * (self.m + 1) / 2
    }
    fn is_proper(&self, _eta: &[f64]) -> bool {
        todo!()
    }
    fn check_increment(&self, _inc: &SparseVec) -> Result<(), FamilyError> {
        todo!()
    }
    fn kl(&self, _p: &[f64], _q: &[f64]) -> f64 {
        todo!()
    }
    fn gain(&self, _eta: &[f64], _plan: &GaussianPlan) -> f64 {
        let _ = self.sigma;
        todo!()
    }
    fn mean_increment(&self, _eta: &[f64], _plan: &GaussianPlan) -> SparseVec {
        todo!()
    }
    fn conditional_gain(&self, _eta: &[f64], _plan: &GaussianPlan, _given: &[GaussianPlan]) -> f64 {
        todo!()
    }
    fn joint_gain(&self, _eta: &[f64], _plans: &[GaussianPlan]) -> f64 {
        todo!()
    }
}
