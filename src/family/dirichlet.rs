//! Dirichlet counts (paper, Sec. 6 "Dirichlet counts", Lemma 1, Theorem 1(b)).
//!
//! [`Dirichlet`] holds independent beliefs `q(θ_·j) = Dir(a_·j)` over the columns
//! (contexts) `j = 0..J` of a categorical array, context `j` with `M_j ≥ 2` outcomes.
//! This module provides the exact expected gain of one observation and the outcome
//! gains `W_mj` of Lemma 1(i) (eq. (Wexact)), the novelty weight `(M_j−1)/(2N_j)` and its
//! bound eq. (novbound) of Lemma 1(ii), the novelty gain of repeated visits
//! `½(M_j−1)[ψ(N_j+m) − ψ(N_j)]`, the closed-form conditional gain of Theorem 1(b)
//! (exact for deterministic visit counts), the team objective eq. (dirteam), the
//! general Dirichlet KL divergence, and an exact Dirichlet-multinomial enumerator.
//!
//! # Layout
//!
//! The parameter vector stores the pseudo-counts themselves, context by context:
//! `eta[offset_j + m] = a_{mj}` with `offset_j = Σ_{k<j} M_k` (see [`Dirichlet::index`]).
//! These are count coordinates, an affine reparametrization `a = η + 1` of the natural
//! parameter `η = a − 1`. Conditioning on data adds the tally (the number of times each
//! outcome was observed in each context), so exact fusion (Prop. 1) is
//! `a^G ← a^G + Σ_i Δa^i` in either coordinate. Naive fusion, the product of the `n`
//! local posteriors, is `n·a^G + Σ_i Δa^i` in count coordinates (up to the affine
//! shift), which counts the prior `n` times and breaks the conservation "total
//! pseudo-count = prior total + number of observations" (paper, Sec. 4 and Sec. 6).
//!
//! Methods that take a parameter vector assume it has length [`ConjugateFamily::dim`]
//! and is proper (every count finite and positive), and that plans name existing
//! contexts (checked by [`Dirichlet::check_plan`]); only [`ConjugateFamily::is_proper`]
//! and [`ConjugateFamily::check_increment`] accept arbitrary input.
use std::collections::BTreeMap;

use statrs::function::gamma::{digamma, ln_gamma};
use thiserror::Error;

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
    /// (context, number of planned observations in it); a context may repeat, its
    /// visits are then added.
    pub visits: Vec<(usize, u32)>,
}

impl DirichletPlan {
    /// A plan of `visits` observations in one context.
    pub fn single(context: usize, visits: u32) -> Self {
        Self {
            visits: vec![(context, visits)],
        }
    }
}

/// Why a [`Dirichlet`] family or a plan was refused.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DirichletError {
    /// The family has no context.
    #[error("a Dirichlet family needs at least one context")]
    NoContexts,
    /// A context has fewer than two outcomes.
    #[error("context {context} has {outcomes} outcomes, at least 2 are needed")]
    TooFewOutcomes {
        /// The context.
        context: usize,
        /// Its number of outcomes.
        outcomes: usize,
    },
    /// A plan or an observation names a context that does not exist.
    #[error("context {context} is out of range for {contexts} contexts")]
    ContextOutOfRange {
        /// The context named.
        context: usize,
        /// Number of contexts of the family.
        contexts: usize,
    },
}

/// Total planned visits per context over all `plans`, repeated contexts merged.
fn visit_totals(plans: &[DirichletPlan]) -> BTreeMap<usize, u64> {
    let mut totals = BTreeMap::new();
    for p in plans {
        for &(j, n) in &p.visits {
            *totals.entry(j).or_insert(0u64) += u64::from(n);
        }
    }
    totals
}

impl Dirichlet {
    /// Contexts with `outcomes[j] >= 2` outcomes each.
    pub fn new(outcomes: Vec<usize>) -> Result<Self, DirichletError> {
        if outcomes.is_empty() {
            return Err(DirichletError::NoContexts);
        }
        let mut offsets = Vec::with_capacity(outcomes.len() + 1);
        let mut o = 0;
        for (j, &m) in outcomes.iter().enumerate() {
            if m < 2 {
                return Err(DirichletError::TooFewOutcomes {
                    context: j,
                    outcomes: m,
                });
            }
            offsets.push(o);
            o += m;
        }
        offsets.push(o);
        Ok(Self { outcomes, offsets })
    }

    /// `contexts` contexts with `outcomes_each` outcomes each.
    pub fn uniform(contexts: usize, outcomes_each: usize) -> Result<Self, DirichletError> {
        Self::new(vec![outcomes_each; contexts])
    }

    /// Number of contexts `J`.
    pub fn contexts(&self) -> usize {
        self.outcomes.len()
    }

    /// Number of outcomes `M_j` of context `j`.
    pub fn outcomes(&self, j: usize) -> usize {
        self.outcomes[j]
    }

    /// Position of `a_{mj}` in the parameter vector, `offset_j + m`.
    ///
    /// Panics if `j` or `m` is out of range.
    pub fn index(&self, j: usize, m: usize) -> usize {
        assert!(m < self.outcomes[j], "outcome {m} out of range for context {j}");
        self.offsets[j] + m
    }

    /// The counts `a_·j` of context `j`.
    pub fn column<'a>(&self, eta: &'a [f64], j: usize) -> &'a [f64] {
        &eta[self.offsets[j]..self.offsets[j + 1]]
    }

    /// Total count `N_j = Σ_m a_{mj}` of context `j`.
    pub fn total(&self, eta: &[f64], j: usize) -> f64 {
        self.column(eta, j).iter().sum()
    }

    /// The symmetric prior with every count equal to `a0`.
    pub fn prior(&self, a0: f64) -> Vec<f64> {
        vec![a0; self.dim()]
    }

    /// The tally of observations `(context, outcome)`: one count per observation.
    ///
    /// Panics if an observation names a context or outcome out of range.
    pub fn tally(&self, obs: &[(usize, usize)]) -> SparseVec {
        SparseVec::from_pairs(obs.iter().map(|&(j, m)| (self.index(j, m) as u32, 1.0)).collect())
    }

    /// Check that every context named by `plan` exists.
    pub fn check_plan(&self, plan: &DirichletPlan) -> Result<(), DirichletError> {
        for &(j, _) in &plan.visits {
            if j >= self.contexts() {
                return Err(DirichletError::ContextOutOfRange {
                    context: j,
                    contexts: self.contexts(),
                });
            }
        }
        Ok(())
    }

    /// Exact expected gain of one observation in context `j` (Lemma 1(i)):
    /// `H(a/N) − E_q[H(θ)]` with `E_q[H(θ)] = ψ(N+1) − Σ_m (a_m/N) ψ(a_m+1)`.
    pub fn exact_gain_one(&self, eta: &[f64], j: usize) -> f64 {
        let a = self.column(eta, j);
        let n: f64 = a.iter().sum();
        let s: f64 = a
            .iter()
            .map(|&am| {
                let p = am / n;
                p * (digamma(am + 1.0) - p.ln())
            })
            .sum();
        s - digamma(n + 1.0)
    }

    /// Outcome gain `W_mj = KL(Dir(a+e_m) ‖ Dir(a)) = ln(N/a_m) + ψ(a_m+1) − ψ(N+1)`
    /// (eq. (Wexact)).
    pub fn outcome_gain(&self, eta: &[f64], j: usize, m: usize) -> f64 {
        let a = self.column(eta, j);
        let n: f64 = a.iter().sum();
        (n / a[m]).ln() + digamma(a[m] + 1.0) - digamma(n + 1.0)
    }

    /// Novelty gain of one observation in context `j`, `(M_j−1)/(2N_j)` (Lemma 1(i)).
    pub fn novelty_one(&self, eta: &[f64], j: usize) -> f64 {
        (self.outcomes[j] as f64 - 1.0) / (2.0 * self.total(eta, j))
    }

    /// Team objective eq. (dirteam): `½ Σ_j (M_j−1)[ψ(N_j + n_j) − ψ(N_j)]`, with `n_j`
    /// the total planned visits to context `j` over all `plans`.
    pub fn team_objective(&self, eta: &[f64], plans: &[DirichletPlan]) -> f64 {
        visit_totals(plans)
            .into_iter()
            .filter(|&(_, n)| n > 0)
            .map(|(j, n)| Self::novelty_visits(self.outcomes[j], self.total(eta, j), n as f64))
            .sum()
    }

    /// Novelty gain of `visits` observations in a context with `m_outcomes` outcomes and
    /// total count `n_total`, counts updated along the way:
    /// `Σ_{k<visits} (M−1)/(2(N+k)) = ½(M−1)[ψ(N+visits) − ψ(N)]` (Sec. 6), for
    /// `n_total > 0`, `visits ≥ 0` (fractional allowed). For integer `visits ≤ 64`
    /// evaluated as the sum (no cancellation), otherwise by digamma differences.
    pub fn novelty_visits(m_outcomes: usize, n_total: f64, visits: f64) -> f64 {
        if visits == 0.0 {
            return 0.0;
        }
        0.5 * (m_outcomes as f64 - 1.0) * psi_diff(n_total, visits)
    }

    /// Every tally `c` of `n` further observations drawn from the predictive of `Dir(column)`
    /// (`Σ_m c_m = n`), with its Dirichlet-multinomial probability
    /// `n!/Π c_m! · Γ(N)/Γ(N+n) · Π Γ(a_m+c_m)/Γ(a_m)`; tallies in lexicographic order.
    ///
    /// For `n ≤ 64` the Gamma ratios are evaluated as the rising-factorial products
    /// `Π_{k<c} (a+k)/(k+1)` and `Π_{t<n} (t+1)/(N+t)`, accurate to a few ulps; otherwise
    /// (or if a product over- or underflows) by `ln_gamma`, whose differences lose about
    /// `1e-13` relative accuracy. `column` must be proper; there are `C(n+M−1, M−1)` tallies.
    pub fn predictive_tallies(column: &[f64], n: u32) -> Vec<(Vec<u32>, f64)> {
        let m_out = column.len();
        let total: f64 = column.iter().sum();
        let direct = n <= DIRECT_MAX;
        // Per outcome: t_m[c] = Γ(a_m + c) / (Γ(a_m) c!).
        let tables: Vec<Vec<Factor>> = column
            .iter()
            .map(|&a| {
                let mut t = Vec::with_capacity(n as usize + 1);
                let mut prod = 1.0f64;
                for c in 0..=n {
                    if c > 0 {
                        prod *= (a + f64::from(c - 1)) / f64::from(c);
                    }
                    let cf = f64::from(c);
                    t.push(Factor::new(direct.then_some(prod), || {
                        ln_gamma(a + cf) - ln_gamma(a) - ln_gamma(cf + 1.0)
                    }));
                }
                t
            })
            .collect();
        // n! Γ(N) / Γ(N + n).
        let base = Factor::new(
            direct.then(|| (0..n).map(|t| f64::from(t + 1) / (total + f64::from(t))).product()),
            || ln_gamma(f64::from(n) + 1.0) + ln_gamma(total) - ln_gamma(total + f64::from(n)),
        );
        let mut out = Vec::new();
        if m_out == 0 {
            return out;
        }
        let mut c = vec![0u32; m_out];
        enumerate(&tables, &base, &mut c, 0, n, &mut out);
        out
    }
}

/// Largest integer increment for which [`psi_diff`] sums `1/(x+k)` instead of
/// subtracting digamma values.
const HARMONIC_MAX: f64 = 64.0;

/// `ψ(x + m) − ψ(x)` for `x > 0`, `m ≥ 0`: for an integer `m ≤ 64` the sum
/// `Σ_{k<m} 1/(x+k)` (exact identity, a few ulps of the result, no cancellation), otherwise
/// the difference of digamma values (absolute error about `1e-16·|ψ|`).
fn psi_diff(x: f64, m: f64) -> f64 {
    if m == m.trunc() && m <= HARMONIC_MAX {
        (0..m as u32).rev().map(|k| 1.0 / (x + f64::from(k))).sum()
    } else {
        digamma(x + m) - digamma(x)
    }
}

/// `KL(Dir(a) ‖ Dir(b))` in nats by the general formula
/// `ln Γ(a₀) − Σ ln Γ(a_m) − ln Γ(b₀) + Σ ln Γ(b_m) + Σ (a_m − b_m)(ψ(a_m) − ψ(a₀))`.
///
/// The `ln Γ` differences are taken as shifts `ln Γ(b + d) − ln Γ(b)` with
/// `d = a − b` ([`ln_gamma_shift`], `d₀ = Σ_m (a_m − b_m)`), exact to a few ulps when the
/// shifts are small integers, as between a posterior and its prior after tallies.
/// Panics if the lengths differ.
///
/// When every `a_m ≥ 10^4` and `a₀ > 10^3·b₀` (a belief far more concentrated than the
/// other, as after naive fusion has multiplied the counts), the terms of the formula
/// are of order `a₀ ln a₀` and cancel to a result of order `ln a₀`; there the part that
/// depends on `a` alone, `ln Γ(a₀) − Σ ln Γ(a_m) + Σ a_m (ψ(a_m) − ψ(a₀))`, is taken in
/// its Stirling form with the cancelling terms removed ([`concentrated_part`]).
pub fn dirichlet_kl(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "Dirichlet KL between different dimensions");
    let b0: f64 = b.iter().sum();
    let a0: f64 = a.iter().sum();
    if a.iter().all(|&am| am >= CONCENTRATED_MIN) && a0 > 1e3 * b0 {
        let psi_a0 = digamma(a0);
        let mut kl = concentrated_part(a) - ln_gamma(b0);
        for (&am, &bm) in a.iter().zip(b) {
            kl += ln_gamma(bm) - bm * (digamma(am) - psi_a0);
        }
        return kl;
    }
    let d0: f64 = a.iter().zip(b).map(|(&am, &bm)| am - bm).sum();
    let psi_a0 = if d0.round().abs() > SHIFT_MAX {
        digamma(a0)
    } else {
        digamma(b0 + d0)
    };
    // `ln Γ(x) − ln Γ(y)` with `d = x − y`: past the shifts the product form takes, from
    // `x` itself (`y + d` may round away from `x`, even to 0, when `y ≫ x`).
    let ratio = |x: f64, y: f64, d: f64| {
        if d.round().abs() > SHIFT_MAX {
            ln_gamma(x) - ln_gamma(y)
        } else {
            ln_gamma_shift(y, d)
        }
    };
    let mut kl = ratio(a0, b0, d0);
    for (&am, &bm) in a.iter().zip(b) {
        let d = am - bm;
        if d != 0.0 {
            kl += d * (digamma(am) - psi_a0) - ratio(am, bm, d);
        }
    }
    kl
}

/// Smallest count for which [`concentrated_part`] is used (its truncated series are then
/// exact to far below one ulp).
const CONCENTRATED_MIN: f64 = 1e4;

/// `ln Γ(a₀) − Σ ln Γ(a_m) + Σ a_m (ψ(a_m) − ψ(a₀))` for counts `a_m ≥ 10^4`, by Stirling's
/// series with the terms of order `a ln a` cancelled analytically:
/// `½ Σ ln a_m − ½ ln a₀ + (1 − M)(½ ln 2π + ½) + r(a₀) − Σ r(a_m) + a₀ s(a₀) − Σ a_m s(a_m)`,
/// where `ln Γ(x) = (x − ½) ln x − x + ½ ln 2π + r(x)` and
/// `ψ(x) = ln x − 1/(2x) − s(x)`.
pub fn concentrated_part(a: &[f64]) -> f64 {
    fn r(x: f64) -> f64 {
        let x2 = x * x;
        (1.0 / 12.0 - (1.0 / 360.0 - 1.0 / (1260.0 * x2)) / x2) / x
    }
    fn s(x: f64) -> f64 {
        let x2 = x * x;
        (1.0 / 12.0 - (1.0 / 120.0 - 1.0 / (252.0 * x2)) / x2) / x2
    }
    let a0: f64 = a.iter().sum();
    let m = a.len() as f64;
    let mut total = -0.5 * a0.ln() + (1.0 - m) * (0.5 * (2.0 * std::f64::consts::PI).ln() + 0.5) + r(a0) + a0 * s(a0);
    for &am in a {
        total += 0.5 * am.ln() - r(am) - am * s(am);
    }
    total
}

/// Largest integer shift for which [`ln_gamma_shift`] uses the rising-factorial product.
const SHIFT_MAX: f64 = 64.0;

/// `ln Γ(y + d) − ln Γ(y)` for `y > 0`, `y + d > 0`.
///
/// When `d = k + δ` with an integer `|k| ≤ 64` and `|δ| ≤ 1e-12·min(y, y + d)`, it is the
/// rising-factorial logarithm `ln Γ(y+k) − ln Γ(y) = ±ln Π (y ± i)` plus the first-order
/// term `ψ(y+d)·δ` (remainder below `δ²/min(y, y+d)²`), accurate to a few ulps of the
/// result; otherwise the difference of `ln_gamma` values (absolute error about
/// `1e-16·|ln Γ|`).
pub fn ln_gamma_shift(y: f64, d: f64) -> f64 {
    let x = y + d;
    let k = d.round();
    let delta = d - k;
    if k.abs() > SHIFT_MAX || delta.abs() > 1e-12 * x.min(y) {
        return ln_gamma(x) - ln_gamma(y);
    }
    // Γ(y+k)/Γ(y) = Π_{i<k} (y+i) for k ≥ 0, 1/Π_{i=1..|k|} (y−i) for k < 0.
    let (mut ln_acc, mut prod) = (0.0f64, 1.0f64);
    for i in 0..k.abs() as u32 {
        prod *= if k >= 0.0 {
            y + f64::from(i)
        } else {
            y - f64::from(i + 1)
        };
        if prod > 1e250 {
            ln_acc += prod.ln();
            prod = 1.0;
        }
    }
    let ln_ratio = ln_acc + prod.ln();
    let shift = if k >= 0.0 { ln_ratio } else { -ln_ratio };
    if delta == 0.0 {
        shift
    } else {
        shift + digamma(x) * delta
    }
}

/// Largest number of tallied observations for which [`Dirichlet::predictive_tallies`] first tries
/// the direct rising-factorial products; beyond it, or when a product is not a normal
/// float, it uses `ln Γ`.
const DIRECT_MAX: u32 = 64;

/// A factor of a Dirichlet-multinomial probability, both as a direct product (when it
/// is a normal float) and as a logarithm.
#[derive(Clone, Copy)]
struct Factor {
    direct: Option<f64>,
    ln: f64,
}

impl Factor {
    fn new(direct: Option<f64>, ln_fallback: impl FnOnce() -> f64) -> Self {
        match direct {
            Some(d) if d.is_normal() => Self { direct, ln: d.ln() },
            _ => Self {
                direct: None,
                ln: ln_fallback(),
            },
        }
    }
}

/// Recursive enumeration of the compositions of `left` into `c[pos..]`.
fn enumerate(
    tables: &[Vec<Factor>],
    base: &Factor,
    c: &mut Vec<u32>,
    pos: usize,
    left: u32,
    out: &mut Vec<(Vec<u32>, f64)>,
) {
    if pos + 1 == c.len() {
        c[pos] = left;
        let factors = || std::iter::once(base).chain(c.iter().zip(tables).map(|(&cm, t)| &t[cm as usize]));
        let direct: Option<f64> = factors().map(|f| f.direct).product();
        let p = match direct {
            Some(p) if p.is_normal() => p,
            _ => factors().map(|f| f.ln).sum::<f64>().exp(),
        };
        out.push((c.clone(), p));
        return;
    }
    for v in 0..=left {
        c[pos] = v;
        enumerate(tables, base, c, pos + 1, left - v, out);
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

    fn is_proper(&self, eta: &[f64]) -> bool {
        eta.len() == self.dim() && eta.iter().all(|&a| a.is_finite() && a > 0.0)
    }

    fn check_increment(&self, inc: &SparseVec) -> Result<(), FamilyError> {
        inc.check_dim(self.dim())?;
        for (i, v) in inc.iter() {
            if v < 0.0 {
                return Err(FamilyError::NegativeCount {
                    index: i as u32,
                    value: v,
                });
            }
        }
        Ok(())
    }

    /// Sum over contexts of `KL(Dir(p_·j) ‖ Dir(q_·j))`.
    fn kl(&self, p: &[f64], q: &[f64]) -> f64 {
        (0..self.contexts())
            .map(|j| dirichlet_kl(self.column(p, j), self.column(q, j)))
            .sum()
    }

    /// The novelty objective `Σ_j ½(M_j−1)[ψ(N_j + n_j) − ψ(N_j)]` of discrete active
    /// inference (an upper bound on the mutual information, Lemma 1(ii)).
    fn gain(&self, eta: &[f64], plan: &DirichletPlan) -> f64 {
        self.conditional_gain(eta, plan, &[])
    }

    /// `n_j · a_·j / N_j` for every planned context `j` (Definition 4; Sec. 6).
    fn mean_increment(&self, eta: &[f64], plan: &DirichletPlan) -> SparseVec {
        let mut pairs = Vec::new();
        for (j, n) in visit_totals(std::slice::from_ref(plan)) {
            if n == 0 {
                continue;
            }
            let a = self.column(eta, j);
            let scale = n as f64 / a.iter().sum::<f64>();
            for (m, &am) in a.iter().enumerate() {
                pairs.push(((self.offsets[j] + m) as u32, scale * am));
            }
        }
        SparseVec::from_pairs(pairs)
    }

    /// `Σ_j ½(M_j−1)[ψ(N_j + g_j + n_j) − ψ(N_j + g_j)]` with `g_j` the visits of the
    /// `given` plans: the gain under the anticipated belief, exact by Theorem 1(b).
    fn conditional_gain(&self, eta: &[f64], plan: &DirichletPlan, given: &[DirichletPlan]) -> f64 {
        let before = visit_totals(given);
        visit_totals(std::slice::from_ref(plan))
            .into_iter()
            .filter(|&(_, n)| n > 0)
            .map(|(j, n)| {
                let g = before.get(&j).copied().unwrap_or(0);
                let big_n = self.total(eta, j);
                let half = 0.5 * (self.outcomes[j] as f64 - 1.0);
                half * psi_diff(big_n + g as f64, n as f64)
            })
            .sum()
    }

    /// The team objective eq. (dirteam), [`Dirichlet::team_objective`].
    fn joint_gain(&self, eta: &[f64], plans: &[DirichletPlan]) -> f64 {
        self.team_objective(eta, plans)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digamma_constants() {
        let cases = [
            (1.0, -0.5772156649015329),
            (0.5, -1.9635100260214235),
            (3.7, 1.16715353936151),
            (10.0, 2.251752589066721),
        ];
        for (x, want) in cases {
            let got = digamma(x);
            assert!(
                (got - want).abs() <= 2e-15 * want.abs().max(1.0),
                "ψ({x}) = {got}, want {want}"
            );
        }
    }

    /// The Stirling form of a concentrated belief's KL agrees with the general formula
    /// where both are accurate (counts 10^4 to 10^5), and at naive-fusion sizes (10^16)
    /// it stays non-negative and grows as `(M − 1)/2 · ln λ` when the counts scale by λ,
    /// where the general formula loses every digit.
    #[test]
    fn concentrated_kl_is_stable() {
        let b = [1.5, 2.0, 4.0];
        let c = [1.0, 2.5, 3.25];
        let direct = |a: &[f64]| {
            let (a0, b0): (f64, f64) = (a.iter().sum(), b.iter().sum());
            let mut kl = ln_gamma(a0) - ln_gamma(b0);
            for (&am, &bm) in a.iter().zip(&b) {
                kl += ln_gamma(bm) - ln_gamma(am) + (am - bm) * (digamma(am) - digamma(a0));
            }
            kl
        };
        for lambda in [1e4, 3e4, 1e5] {
            let a: Vec<f64> = c.iter().map(|v| v * lambda).collect();
            let (x, y) = (dirichlet_kl(&a, &b), direct(&a));
            assert!((x - y).abs() < 1e-8 * y.abs().max(1.0), "λ = {lambda}: {x} vs {y}");
        }
        let at = |lambda: f64| dirichlet_kl(&c.map(|v| v * lambda), &b);
        let (k12, k16) = (at(1e12), at(1e16));
        assert!(k12 > 0.0 && k16 > 0.0, "{k12} {k16}");
        let expected = (3.0 - 1.0) / 2.0 * 1e4f64.ln();
        assert!((k16 - k12 - expected).abs() < 1e-6, "{} vs {expected}", k16 - k12);
        // The general formula at 10^16 is off by far more than the result.
        assert!((direct(&c.map(|v| v * 1e16)) - k16).abs() > 1.0);
        // The other direction, from a diffuse belief to a concentrated one, is finite
        // and huge (of order λ), also where a count of b rounds a − b + b away from a.
        for lambda in [1e10, 2e16, 1e17] {
            let kl = dirichlet_kl(&b, &c.map(|v| v * lambda));
            assert!(kl.is_finite() && kl > lambda, "λ = {lambda}: {kl}");
        }
    }

    #[test]
    fn ln_gamma_shift_paths() {
        // Integer shifts: ln Γ(y+3) − ln Γ(y) = ln(y(y+1)(y+2)), and back.
        let y = 0.37f64;
        let want = (y * (y + 1.0) * (y + 2.0)).ln();
        assert!((ln_gamma_shift(y, 3.0) - want).abs() < 1e-15);
        assert!((ln_gamma_shift(y + 3.0, -3.0) + want).abs() < 1e-15);
        assert_eq!(ln_gamma_shift(2.5, 0.0), 0.0);
        // Products below one (ln < 0) in both directions.
        let z = 0.2f64;
        assert!((ln_gamma_shift(z, 1.0) - z.ln()).abs() < 1e-15);
        assert!((ln_gamma_shift(z + 1.0, -1.0) + z.ln()).abs() < 1e-15);
        // A near-integer shift takes the first-order correction.
        let (y, d) = (3.0f64, 2.0 + 1e-13);
        let want = (3.0f64 * 4.0).ln() + digamma(5.0) * 1e-13;
        assert!((ln_gamma_shift(y, d) - want).abs() < 1e-15);
        // Large arguments (chunked product) against a sum of logarithms; the ln Γ
        // difference is off by ~1e-7 here.
        let (y, d) = (1e7f64, 64.0);
        let logs: f64 = (0..64).map(|i| (y + f64::from(i)).ln()).sum();
        assert!((ln_gamma_shift(y, d) - logs).abs() < 1e-14 * logs);
        // General shifts fall back to ln Γ.
        assert_eq!(ln_gamma_shift(1.2, 2.1), ln_gamma(1.2 + 2.1) - ln_gamma(1.2));
    }

    #[test]
    fn layout_and_index() {
        let d = Dirichlet::new(vec![2, 3, 4]).unwrap();
        assert_eq!(d.dim(), 9);
        assert_eq!(d.contexts(), 3);
        assert_eq!(d.outcomes(1), 3);
        assert_eq!(d.index(0, 0), 0);
        assert_eq!(d.index(0, 1), 1);
        assert_eq!(d.index(1, 0), 2);
        assert_eq!(d.index(1, 2), 4);
        assert_eq!(d.index(2, 3), 8);
        let eta: Vec<f64> = (1..=9).map(f64::from).collect();
        assert_eq!(d.column(&eta, 1), &[3.0, 4.0, 5.0]);
        assert_eq!(d.total(&eta, 2), 6.0 + 7.0 + 8.0 + 9.0);
        let t = d.tally(&[(1, 2), (0, 0), (1, 2)]);
        assert_eq!(t.indices(), &[0, 4]);
        assert_eq!(t.values(), &[1.0, 2.0]);
        assert_eq!(d.prior(0.5), vec![0.5; 9]);
        assert!(d.is_proper(&eta));
        assert!(!d.is_proper(&eta[..8]));
    }

    #[test]
    #[should_panic]
    fn index_out_of_range_panics() {
        let d = Dirichlet::new(vec![2, 3]).unwrap();
        let _ = d.index(0, 2);
    }

    #[test]
    fn constructor_errors() {
        assert_eq!(Dirichlet::new(vec![]), Err(DirichletError::NoContexts));
        assert_eq!(
            Dirichlet::new(vec![3, 1]),
            Err(DirichletError::TooFewOutcomes {
                context: 1,
                outcomes: 1
            })
        );
        assert_eq!(Dirichlet::uniform(0, 3), Err(DirichletError::NoContexts));
        let d = Dirichlet::uniform(2, 3).unwrap();
        assert_eq!(d.dim(), 6);
        assert_eq!(d.kind(), FamilyKind::Dirichlet);
        assert!(d.check_plan(&DirichletPlan::single(1, 3)).is_ok());
        assert_eq!(
            d.check_plan(&DirichletPlan::single(2, 1)),
            Err(DirichletError::ContextOutOfRange {
                context: 2,
                contexts: 2
            })
        );
    }

    #[test]
    fn repeated_contexts_merge() {
        let d = Dirichlet::uniform(2, 3).unwrap();
        let eta = vec![1.0, 2.0, 3.0, 0.5, 0.5, 1.0];
        let split = DirichletPlan {
            visits: vec![(0, 2), (1, 1), (0, 3)],
        };
        let merged = DirichletPlan {
            visits: vec![(0, 5), (1, 1)],
        };
        assert_eq!(d.gain(&eta, &split), d.gain(&eta, &merged));
        assert_eq!(d.mean_increment(&eta, &split), d.mean_increment(&eta, &merged));
        let inc = d.mean_increment(&eta, &merged);
        assert_eq!(inc.indices(), &[0, 1, 2, 3, 4, 5]);
        let want = [5.0 / 6.0, 10.0 / 6.0, 15.0 / 6.0, 0.25, 0.25, 0.5];
        for (v, w) in inc.values().iter().zip(want) {
            assert!((v - w).abs() < 1e-15);
        }
        // One observation: ψ(N+1) − ψ(N) = 1/N.
        let one = d.gain(&eta, &DirichletPlan::single(1, 1));
        assert!((one - d.novelty_one(&eta, 1)).abs() < 1e-15);
        assert_eq!(d.gain(&eta, &DirichletPlan::single(1, 0)), 0.0);
    }

    #[test]
    fn predictive_small_case() {
        // Beta-binomial with a = (1, 1), n = 2: uniform over {0, 1, 2}.
        let t = Dirichlet::predictive_tallies(&[1.0, 1.0], 2);
        assert_eq!(t.len(), 3);
        for (c, p) in &t {
            assert_eq!(c.iter().sum::<u32>(), 2);
            assert!((p - 1.0 / 3.0).abs() < 1e-15);
        }
        assert_eq!(t[0].0, vec![0, 2]);
        // n = 0: the single empty tally.
        assert_eq!(
            Dirichlet::predictive_tallies(&[0.3, 0.7, 2.0], 0),
            vec![(vec![0, 0, 0], 1.0)]
        );
        // The ln Γ path for large n still normalizes.
        let s: f64 = Dirichlet::predictive_tallies(&[0.7, 2.5], 200)
            .iter()
            .map(|x| x.1)
            .sum();
        assert!((s - 1.0).abs() < 1e-11, "{s}");
    }
}
