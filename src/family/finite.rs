//! Finite hypothesis classes (paper, Sec. 6, Theorem 1(c)). STUB: replaced by the implementation.
use super::{ConjugateFamily, FamilyError, FamilyKind, SparseVec};

/// `unknowns` independent unknowns, each over `hypotheses` hypotheses.
#[derive(Debug, Clone, PartialEq)]
pub struct Finite {
    unknowns: usize,
    hypotheses: usize,
}

/// One planned reading of an unknown by a sensor of the given accuracy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// Which unknown is read.
    pub unknown: u32,
    /// Probability that the reading reports the true hypothesis.
    pub accuracy: f64,
}

/// Planned readings.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FinitePlan {
    /// The readings, in any order.
    pub readings: Vec<Reading>,
}

impl Finite {
    /// `unknowns >= 1`, `hypotheses >= 2`.
    pub fn new(unknowns: usize, hypotheses: usize) -> Result<Self, FamilyError> {
        Ok(Self { unknowns, hypotheses })
    }
}

impl ConjugateFamily for Finite {
    type Plan = FinitePlan;
    fn kind(&self) -> FamilyKind {
        FamilyKind::Finite
    }
    fn dim(&self) -> usize {
        self.unknowns * (self.hypotheses - 1)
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
    fn gain(&self, _eta: &[f64], _plan: &FinitePlan) -> f64 {
        todo!()
    }
    fn mean_increment(&self, _eta: &[f64], _plan: &FinitePlan) -> SparseVec {
        todo!()
    }
    fn conditional_gain(&self, _eta: &[f64], _plan: &FinitePlan, _given: &[FinitePlan]) -> f64 {
        todo!()
    }
    fn joint_gain(&self, _eta: &[f64], _plans: &[FinitePlan]) -> f64 {
        todo!()
    }
}
