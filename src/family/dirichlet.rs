//! Dirichlet counts (paper, Sec. 6 and Lemma 1). STUB: replaced by the implementation.
use super::{ConjugateFamily, FamilyError, FamilyKind, SparseVec};

/// Independent Dirichlet beliefs over the columns (contexts) of a categorical array.
#[derive(Debug, Clone, PartialEq)]
pub struct Dirichlet {
    outcomes: Vec<usize>,
    offsets: Vec<usize>,
}

/// Planned visits per context, deterministic (Theorem 1(b)).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DirichletPlan {
    /// (context, number of planned observations in it).
    pub visits: Vec<(usize, u32)>,
}

impl Dirichlet {
    /// Contexts with `outcomes[j] >= 2` outcomes each.
    pub fn new(outcomes: Vec<usize>) -> Result<Self, FamilyError> {
        let mut offsets = Vec::with_capacity(outcomes.len() + 1);
        let mut o = 0;
        for &m in &outcomes {
            offsets.push(o);
            o += m;
        }
        offsets.push(o);
        Ok(Self { outcomes, offsets })
    }
}

impl ConjugateFamily for Dirichlet {
    type Plan = DirichletPlan;
    fn kind(&self) -> FamilyKind {
        FamilyKind::Dirichlet
    }
    fn dim(&self) -> usize {
        *self.offsets.last().unwrap_or(&0)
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
    fn gain(&self, _eta: &[f64], _plan: &DirichletPlan) -> f64 {
        todo!()
    }
    fn mean_increment(&self, _eta: &[f64], _plan: &DirichletPlan) -> SparseVec {
        todo!()
    }
    fn conditional_gain(&self, _eta: &[f64], _plan: &DirichletPlan, _given: &[DirichletPlan]) -> f64 {
        todo!()
    }
    fn joint_gain(&self, _eta: &[f64], _plans: &[DirichletPlan]) -> f64 {
        todo!()
    }
}
