//! Finite hypothesis classes (paper, Sec. 6 "Finite hypothesis classes", Theorem 1(c)).
//!
//! [`Finite`] holds `U` independent unknowns `θ_u`, each over `L ≥ 2` hypotheses
//! `{0, …, L−1}`, observed through symmetric noisy [`Reading`]s. Here the expected
//! (anticipated) increment of Definition 4 is *not* a sufficient message: by
//! Theorem 1(c) every coordinate of the increment depends on the outcomes, so
//! [`ConjugateFamily::conditional_gain`] evaluates the exact finite sum
//! `Σ_δ P(Δ = δ) f(η + δ)` over the support of the teammates' increment, while
//! [`super::gain_after_mean`] (which evaluates `f(η + E[Δ])`) is only an approximation.
//!
//! # Layout of the natural parameter
//!
//! For each unknown `u` the `L − 1` log posterior ratios against hypothesis 0,
//!
//! ```text
//! eta[u*(L−1) + (l−1)] = ln p_u(l) − ln p_u(0),   l = 1..L−1,
//! ```
//!
//! unknown after unknown ([`Finite::index`]). The paper calls the natural parameter the
//! "log posterior vector" `(ln p_u(l))_l`; subtracting its hypothesis-0 entry removes
//! only the normalizer `ln p_u(0)`, which is the same for every `l`, so the ratio vector
//! carries the same information, is minimal (no redundant coordinate), and every real
//! vector is a proper belief: `p_u = softmax(0, eta_u)`. For `L = 2` the single
//! coordinate of an unknown is the log-odds of hypothesis 1 (in RockSample, the log-odds
//! that a rock is good), and fusion (Prop. 1) is the log-odds recursion: the increment
//! of a reading is its log-likelihood ratio `ln P(o | θ = l) − ln P(o | θ = 0)`.
//!
//! # Sensor model
//!
//! A reading of accuracy `ζ` reports the true hypothesis with probability `ζ` and each
//! other hypothesis with probability `ε = (1 − ζ)/(L − 1)`. Valid accuracies are
//! `ζ ∈ [1/L, 1)`: `ζ = 1/L` is an uninformative reading, `ζ < 1/L` would be an
//! anti-informative sensor, and `ζ = 1` would make the log-likelihood ratio infinite
//! (a reading then rules hypotheses out, which no finite natural parameter can
//! represent). A testbed whose sensor is perfect at distance 0 (RockSample's
//! `½ + ½·2^{−d/20}` at `d = 0`) must clamp the accuracy, e.g. to [`MAX_ACCURACY`]
//! with [`Finite::clamp_accuracy`], or not sense at distance 0.
//!
//! # Enumeration of the readings of one unknown
//!
//! Gains and the finite sum enumerate the outcomes of a set of readings on one unknown.
//! The readings are grouped by accuracy (exact `f64` equality). Within a group of `g`
//! readings of common accuracy `ζ`, the likelihood `P(o | θ = l) = ζ^{c_l} ε^{g − c_l}`
//! of an outcome vector depends only on the vector `c` of counts of reported hypotheses,
//! so the group's outcomes are enumerated as the compositions `c` of `g` into `L` parts,
//! each with multiplicity `g! / Π_k c_k!`; across groups the classes multiply. Each
//! [`SupportPoint`] is one such class: its per-hypothesis log-likelihood vector (of any
//! single outcome vector in it) and its multiplicity. Uninformative readings (`ζ = 1/L`)
//! are skipped, since they move no belief. The number of points is
//! `Π_groups C(g + L − 1, L − 1)` ([`Finite::support_size_unknown`]): `m + 1` for `m`
//! readings of a binary unknown with a common accuracy (Theorem 1(c)), `L^m` when all
//! `m` accuracies differ.
//!
//! Costs, with `S(A)` the number of support points of a set `A` of readings on one
//! unknown: [`ConjugateFamily::gain`] costs `O(L · S(A))` per unknown, and
//! [`ConjugateFamily::conditional_gain`] costs `O(L · S(G) · S(A))` per unknown, where `G`
//! are the teammates' readings on that unknown (each of the `S(G)` terms of the finite
//! sum is one evaluation of `f`).
//!
//! All methods that take `eta` assume it is proper ([`ConjugateFamily::is_proper`]) and
//! that readings are valid ([`Finite::check_reading`], [`Finite::check_plan`]); only the
//! `check_*` functions and the constructors check their input.

use std::collections::BTreeMap;

use thiserror::Error;

use super::{ConjugateFamily, FamilyError, FamilyKind, SparseVec};

/// The largest accuracy that [`Finite::clamp_accuracy`] returns: `1 − 1e-9`.
pub const MAX_ACCURACY: f64 = 1.0 - 1e-9;

/// `unknowns` independent unknowns, each over `hypotheses` hypotheses (see the module
/// docs for the layout of the natural parameter).
#[derive(Debug, Clone, PartialEq)]
pub struct Finite {
    unknowns: usize,
    hypotheses: usize,
}

/// One planned or realized reading of an unknown by a sensor of the given accuracy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// Which unknown is read.
    pub unknown: u32,
    /// Probability `ζ ∈ [1/L, 1)` that the reading reports the true hypothesis; every
    /// other hypothesis is reported with probability `(1 − ζ)/(L − 1)`.
    pub accuracy: f64,
}

impl Reading {
    /// A reading of `unknown` with accuracy `accuracy`.
    pub fn new(unknown: u32, accuracy: f64) -> Self {
        Self { unknown, accuracy }
    }
}

/// Planned readings.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FinitePlan {
    /// The readings, in any order.
    pub readings: Vec<Reading>,
}

impl FinitePlan {
    /// A plan of the given readings.
    pub fn new(readings: Vec<Reading>) -> Self {
        Self { readings }
    }

    /// `m` readings of `unknown`, all of accuracy `accuracy`.
    pub fn repeated(unknown: u32, accuracy: f64, m: usize) -> Self {
        Self {
            readings: vec![Reading::new(unknown, accuracy); m],
        }
    }
}

/// Why a [`Finite`] family, a reading, or a prior was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FiniteError {
    /// The family needs at least one unknown.
    #[error("a finite family needs at least one unknown")]
    NoUnknowns,
    /// Each unknown needs at least two hypotheses.
    #[error("{hypotheses} hypotheses per unknown; at least 2 are needed")]
    TooFewHypotheses {
        /// The number given.
        hypotheses: usize,
    },
    /// The natural parameter would not be indexable by `u32` sparse indices.
    #[error("{unknowns} unknowns of {hypotheses} hypotheses exceed the u32 index range")]
    TooLarge {
        /// The number of unknowns.
        unknowns: usize,
        /// The number of hypotheses.
        hypotheses: usize,
    },
    /// A reading or a prior names an unknown that does not exist.
    #[error("unknown {unknown} is out of range for {unknowns} unknowns")]
    UnknownOutOfRange {
        /// The unknown named.
        unknown: usize,
        /// The number of unknowns.
        unknowns: usize,
    },
    /// A reading's accuracy is outside `[1/L, 1)` or not finite.
    #[error("accuracy {accuracy} is outside [{min}, 1)")]
    AccuracyOutOfRange {
        /// The accuracy given.
        accuracy: f64,
        /// The smallest valid accuracy, `1/L`.
        min: f64,
    },
    /// A realized reading reports a hypothesis that does not exist.
    #[error("reported hypothesis {reported} is out of range for {hypotheses} hypotheses")]
    ReportOutOfRange {
        /// The reported hypothesis.
        reported: usize,
        /// The number of hypotheses.
        hypotheses: usize,
    },
    /// A prior has the wrong number of unknowns or of hypotheses for one unknown.
    #[error("prior has {got} entries where {expected} are expected")]
    PriorShape {
        /// The expected count.
        expected: usize,
        /// The count given.
        got: usize,
    },
    /// A prior probability is not positive and finite.
    #[error("prior probability {value} of hypothesis {hypothesis} of unknown {unknown} is not positive and finite")]
    BadProbability {
        /// The unknown.
        unknown: usize,
        /// The hypothesis.
        hypothesis: usize,
        /// The value given.
        value: f64,
    },
    /// A prior's probabilities for one unknown do not sum to 1 (tolerance 1e-9).
    #[error("prior probabilities of unknown {unknown} sum to {sum}, not 1")]
    NotNormalized {
        /// The unknown.
        unknown: usize,
        /// Their sum.
        sum: f64,
    },
}

/// One point of the support of the outcomes of a set of readings on one unknown: a
/// class of outcome vectors that share their likelihood under every hypothesis.
#[derive(Debug, Clone, PartialEq)]
pub struct SupportPoint {
    /// Number of outcome vectors in the class (a product of multinomial coefficients).
    pub multiplicity: f64,
    /// `ln P(o | θ = l)` for `l = 0..L` of any single outcome vector `o` in the class.
    pub log_likelihood: Vec<f64>,
    /// The increment `δ_l = ln P(o | θ = l) − ln P(o | θ = 0)`, `l = 1..L`, the class adds
    /// to the unknown's coordinates.
    pub increment: Vec<f64>,
    /// Probability of the class under the predictive belief, `multiplicity · P(o)`.
    pub probability: f64,
}

/// Internal support of an outcome: per point its log multiplicity and its
/// per-hypothesis log-likelihood (`l` values a point, stored flat, one allocation for
/// the whole support).
#[derive(Debug, Clone)]
struct Support {
    l: usize,
    ln_mult: Vec<f64>,
    loglik: Vec<f64>,
}

impl Support {
    /// The points: (log multiplicity, log-likelihood vector).
    fn points(&self) -> impl Iterator<Item = (f64, &[f64])> {
        self.ln_mult.iter().copied().zip(self.loglik.chunks_exact(self.l))
    }
}

/// `ln Σ exp(x)`, `−∞` for an empty or all-`−∞` input.
fn log_sum_exp(xs: impl Iterator<Item = f64> + Clone) -> f64 {
    let m = xs.clone().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + xs.map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// `ln ζ` and `ln ε = ln((1 − ζ)/(L − 1))` of a reading of accuracy `zeta`.
fn log_rates(l: usize, zeta: f64) -> (f64, f64) {
    (zeta.ln(), ((1.0 - zeta) / (l - 1) as f64).ln())
}

/// All compositions of `g` into `parts` nonnegative parts.
fn compositions(g: usize, parts: usize) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    let mut cur = vec![0usize; parts];
    fn rec(k: usize, left: usize, cur: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
        if k + 1 == cur.len() {
            cur[k] = left;
            out.push(cur.clone());
            return;
        }
        for c in 0..=left {
            cur[k] = c;
            rec(k + 1, left - c, cur, out);
        }
    }
    rec(0, g, &mut cur, &mut out);
    out
}

/// The informative accuracies grouped by exact equality: (accuracy, count), sorted.
fn groups(l: usize, accuracies: &[f64]) -> Vec<(f64, usize)> {
    let mut acc: Vec<f64> = accuracies
        .iter()
        .copied()
        .filter(|&z| {
            let (lz, le) = log_rates(l, z);
            lz != le
        })
        .collect();
    acc.sort_by(f64::total_cmp);
    let mut out: Vec<(f64, usize)> = Vec::new();
    for z in acc {
        match out.last_mut() {
            Some((a, n)) if *a == z => *n += 1,
            _ => out.push((z, 1)),
        }
    }
    out
}

/// `C(n, k)` as `usize`, saturating.
fn binomial(n: usize, k: usize) -> usize {
    let k = k.min(n - k);
    let mut r: usize = 1;
    for i in 0..k {
        // r * (n - i) / (i + 1) stays an integer at every step.
        r = match r.checked_mul(n - i) {
            Some(x) => x / (i + 1),
            None => return usize::MAX,
        };
    }
    r
}

/// Support of the outcomes of readings of the given accuracies on one unknown with `l`
/// hypotheses (see the module docs).
fn enumerate(l: usize, accuracies: &[f64]) -> Support {
    let gs = groups(l, accuracies);
    let gmax = gs.iter().map(|g| g.1).max().unwrap_or(0);
    let mut ln_fact = vec![0.0; gmax + 1];
    for k in 1..=gmax {
        ln_fact[k] = ln_fact[k - 1] + (k as f64).ln();
    }
    let mut points = Support {
        l,
        ln_mult: vec![0.0],
        loglik: vec![0.0; l],
    };
    for &(zeta, g) in &gs {
        let (lz, le) = log_rates(l, zeta);
        let comps = compositions(g, l);
        let mut comp_mult = Vec::with_capacity(comps.len());
        let mut comp_ll = Vec::with_capacity(comps.len() * l);
        for c in &comps {
            comp_mult.push(ln_fact[g] - c.iter().map(|&k| ln_fact[k]).sum::<f64>());
            comp_ll.extend(c.iter().map(|&k| k as f64 * lz + (g - k) as f64 * le));
        }
        let mut next = Support {
            l,
            ln_mult: Vec::with_capacity(points.ln_mult.len() * comps.len()),
            loglik: Vec::with_capacity(points.loglik.len() * comps.len()),
        };
        for (pm, pl) in points.points() {
            for (cm, cl) in comp_mult.iter().zip(comp_ll.chunks_exact(l)) {
                next.ln_mult.push(pm + cm);
                next.loglik.extend(pl.iter().zip(cl).map(|(a, b)| a + b));
            }
        }
        points = next;
    }
    points
}

/// `ln P(o) = ln Σ_l p_l P(o | l)` of one outcome vector with log-likelihood `loglik`.
fn log_predictive(logp: &[f64], loglik: &[f64]) -> f64 {
    log_sum_exp(logp.iter().zip(loglik).map(|(a, b)| a + b))
}

/// `I(θ; o)` in nats under log-probabilities `logp`, `o` having the support `points`:
/// `Σ_o Σ_l p_l P(o|l) ln(P(o|l)/P(o))`.
fn mi_points(logp: &[f64], points: &Support) -> f64 {
    let mut total = 0.0;
    for (ln_mult, loglik) in points.points() {
        let lpo = log_predictive(logp, loglik);
        for (&lp, &ll) in logp.iter().zip(loglik) {
            if lp == f64::NEG_INFINITY {
                continue;
            }
            total += (ln_mult + lp + ll).exp() * (ll - lpo);
        }
    }
    total
}

/// `E_{Δ ~ given}[ I_{q + Δ}(θ; own) ]`: the finite sum of Theorem 1(c) on one unknown.
fn conditional_mi_points(logp: &[f64], given: &Support, own: &Support) -> f64 {
    let mut total = 0.0;
    let mut post = vec![0.0; logp.len()];
    for (ln_mult, loglik) in given.points() {
        let lpo = log_predictive(logp, loglik);
        for ((q, &lp), &ll) in post.iter_mut().zip(logp).zip(loglik) {
            *q = lp + ll - lpo;
        }
        total += (ln_mult + lpo).exp() * mi_points(&post, own);
    }
    total
}

/// Readings of `readings` grouped by unknown: unknown → accuracies.
fn by_unknown<'a>(readings: impl Iterator<Item = &'a Reading>) -> BTreeMap<u32, Vec<f64>> {
    let mut m: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
    for r in readings {
        m.entry(r.unknown).or_default().push(r.accuracy);
    }
    m
}

impl Finite {
    /// `unknowns >= 1` independent unknowns of `hypotheses >= 2` hypotheses each.
    pub fn new(unknowns: usize, hypotheses: usize) -> Result<Self, FiniteError> {
        if unknowns == 0 {
            return Err(FiniteError::NoUnknowns);
        }
        if hypotheses < 2 {
            return Err(FiniteError::TooFewHypotheses { hypotheses });
        }
        match unknowns.checked_mul(hypotheses - 1) {
            Some(d) if d as u64 <= u32::MAX as u64 + 1 => Ok(Self { unknowns, hypotheses }),
            _ => Err(FiniteError::TooLarge { unknowns, hypotheses }),
        }
    }

    /// `unknowns` binary unknowns (`L = 2`; the coordinate of each is its log-odds).
    pub fn binary(unknowns: usize) -> Result<Self, FiniteError> {
        Self::new(unknowns, 2)
    }

    /// Number of unknowns `U`.
    pub fn unknowns(&self) -> usize {
        self.unknowns
    }

    /// Number of hypotheses `L` per unknown.
    pub fn hypotheses(&self) -> usize {
        self.hypotheses
    }

    /// Coordinate of `ln p_u(l) − ln p_u(0)`: `u*(L−1) + (l−1)`; panics unless `u < U` and `1 <= l < L`.
    pub fn index(&self, u: usize, l: usize) -> usize {
        assert!(
            u < self.unknowns && l >= 1 && l < self.hypotheses,
            "index({u}, {l}) out of range"
        );
        u * (self.hypotheses - 1) + (l - 1)
    }

    /// The uniform prior over every unknown: all zeros.
    pub fn prior_uniform(&self) -> Vec<f64> {
        vec![0.0; self.dim()]
    }

    /// Every coordinate set to `lo`: for `L = 2`, log-odds `lo` of hypothesis 1 for every
    /// unknown (for `L > 2`, every `l >= 1` has log ratio `lo` against hypothesis 0).
    pub fn prior_logodds(&self, lo: f64) -> Vec<f64> {
        vec![lo; self.dim()]
    }

    /// The natural parameter of the prior `probs[u][l]` (`U` rows of `L` positive
    /// probabilities, each row summing to 1 within 1e-9).
    pub fn prior_from_probs(&self, probs: &[Vec<f64>]) -> Result<Vec<f64>, FiniteError> {
        if probs.len() != self.unknowns {
            return Err(FiniteError::PriorShape {
                expected: self.unknowns,
                got: probs.len(),
            });
        }
        let mut eta = Vec::with_capacity(self.dim());
        for (u, row) in probs.iter().enumerate() {
            if row.len() != self.hypotheses {
                return Err(FiniteError::PriorShape {
                    expected: self.hypotheses,
                    got: row.len(),
                });
            }
            for (l, &v) in row.iter().enumerate() {
                if !(v.is_finite() && v > 0.0) {
                    return Err(FiniteError::BadProbability {
                        unknown: u,
                        hypothesis: l,
                        value: v,
                    });
                }
            }
            let sum: f64 = row.iter().sum();
            if (sum - 1.0).abs() > 1e-9 {
                return Err(FiniteError::NotNormalized { unknown: u, sum });
            }
            let l0 = row[0].ln();
            eta.extend(row[1..].iter().map(|v| v.ln() - l0));
        }
        Ok(eta)
    }

    /// The coordinates `eta_u` of unknown `u` (length `L − 1`).
    fn block<'a>(&self, eta: &'a [f64], u: usize) -> &'a [f64] {
        let w = self.hypotheses - 1;
        &eta[u * w..(u + 1) * w]
    }

    /// `(x − max x, ln Σ exp(x − max x))` for `x = (0, eta_u)`.
    fn shifted(&self, eta: &[f64], u: usize) -> (Vec<f64>, f64) {
        let block = self.block(eta, u);
        let m = block.iter().copied().fold(0.0, f64::max);
        let mut x = Vec::with_capacity(self.hypotheses);
        x.push(-m);
        x.extend(block.iter().map(|v| v - m));
        let ln_s = x.iter().map(|v| v.exp()).sum::<f64>().ln();
        (x, ln_s)
    }

    /// `ln p_u(l)`, `l = 0..L`, by a stable log-softmax of `(0, eta_u)`.
    pub fn log_posterior(&self, eta: &[f64], u: usize) -> Vec<f64> {
        let (mut x, ln_s) = self.shifted(eta, u);
        x.iter_mut().for_each(|v| *v -= ln_s);
        x
    }

    /// Posterior probabilities `p_u(l)`, `l = 0..L`, of unknown `u` (stable softmax).
    pub fn posterior(&self, eta: &[f64], u: usize) -> Vec<f64> {
        let (x, _) = self.shifted(eta, u);
        let e: Vec<f64> = x.iter().map(|v| v.exp()).collect();
        let s: f64 = e.iter().sum();
        e.into_iter().map(|v| v / s).collect()
    }

    /// `P(reported | θ = truth)` of a reading of accuracy `accuracy`: `ζ` or `(1 − ζ)/(L − 1)`.
    pub fn likelihood(&self, accuracy: f64, reported: usize, truth: usize) -> f64 {
        if reported == truth {
            accuracy
        } else {
            (1.0 - accuracy) / (self.hypotheses - 1) as f64
        }
    }

    /// Clamp an accuracy into the valid range `[1/L, MAX_ACCURACY]` (NaN maps to `1/L`).
    pub fn clamp_accuracy(&self, accuracy: f64) -> f64 {
        let min = 1.0 / self.hypotheses as f64;
        if accuracy.is_nan() {
            min
        } else {
            accuracy.clamp(min, MAX_ACCURACY)
        }
    }

    /// The log-likelihood-ratio increment of one realized reading that reported
    /// hypothesis `reported < L`: `+a` at `(u, reported)` if `reported >= 1`, else `−a`
    /// at every `(u, l)`, where `a = ln(ζ/ε)`; empty for an uninformative reading.
    pub fn reading_increment(&self, reading: &Reading, reported: usize) -> SparseVec {
        debug_assert!(reported < self.hypotheses, "reported hypothesis out of range");
        let (lz, le) = log_rates(self.hypotheses, reading.accuracy);
        let a = lz - le;
        if a == 0.0 {
            return SparseVec::new();
        }
        let u = reading.unknown as usize;
        if reported >= 1 {
            SparseVec::from_pairs(vec![(self.index(u, reported) as u32, a)])
        } else {
            SparseVec::from_pairs((1..self.hypotheses).map(|l| (self.index(u, l) as u32, -a)).collect())
        }
    }

    /// The summed increment of realized `(reading, reported hypothesis)` pairs; entries
    /// that cancel exactly are dropped.
    pub fn data_increment(&self, data: &[(Reading, usize)]) -> SparseVec {
        let mut pairs = Vec::new();
        for (r, k) in data {
            pairs.extend(self.reading_increment(r, *k).iter().map(|(i, v)| (i as u32, v)));
        }
        drop_zeros(SparseVec::from_pairs(pairs))
    }

    /// Check that a reading names an existing unknown and has accuracy in `[1/L, 1)`.
    pub fn check_reading(&self, r: &Reading) -> Result<(), FiniteError> {
        if r.unknown as usize >= self.unknowns {
            return Err(FiniteError::UnknownOutOfRange {
                unknown: r.unknown as usize,
                unknowns: self.unknowns,
            });
        }
        let min = 1.0 / self.hypotheses as f64;
        if !(r.accuracy >= min && r.accuracy < 1.0) {
            return Err(FiniteError::AccuracyOutOfRange {
                accuracy: r.accuracy,
                min,
            });
        }
        Ok(())
    }

    /// Check every reading of a plan ([`Self::check_reading`]).
    pub fn check_plan(&self, plan: &FinitePlan) -> Result<(), FiniteError> {
        plan.readings.iter().try_for_each(|r| self.check_reading(r))
    }

    /// Check realized data: valid readings and reported hypotheses `< L`.
    pub fn check_data(&self, data: &[(Reading, usize)]) -> Result<(), FiniteError> {
        for (r, k) in data {
            self.check_reading(r)?;
            if *k >= self.hypotheses {
                return Err(FiniteError::ReportOutOfRange {
                    reported: *k,
                    hypotheses: self.hypotheses,
                });
            }
        }
        Ok(())
    }

    /// Number of support points enumerated for readings of the given accuracies on one
    /// unknown: `Π_groups C(g + L − 1, L − 1)` over the groups of equal informative
    /// accuracy (saturating).
    pub fn support_size_unknown(&self, accuracies: &[f64]) -> usize {
        groups(self.hypotheses, accuracies)
            .iter()
            .map(|&(_, g)| binomial(g + self.hypotheses - 1, self.hypotheses - 1))
            .fold(1usize, usize::saturating_mul)
    }

    /// Number of terms the finite sum enumerates for `readings`: the sum over the
    /// unknowns they read of [`Self::support_size_unknown`] (`m + 1` for `m` readings of
    /// one binary unknown with a common accuracy).
    pub fn support_size(&self, readings: &[Reading]) -> usize {
        by_unknown(readings.iter())
            .values()
            .map(|acc| self.support_size_unknown(acc))
            .fold(0usize, usize::saturating_add)
    }

    /// The support of the outcomes of readings of the given accuracies on unknown `u`,
    /// with the increment and predictive probability of each point under `q_eta`
    /// (the probabilities sum to 1).
    pub fn support(&self, eta: &[f64], u: usize, accuracies: &[f64]) -> Vec<SupportPoint> {
        let logp = self.log_posterior(eta, u);
        enumerate(self.hypotheses, accuracies)
            .points()
            .map(|(ln_mult, loglik)| {
                let lpo = log_predictive(&logp, loglik);
                SupportPoint {
                    multiplicity: ln_mult.exp().round(),
                    increment: loglik[1..].iter().map(|v| v - loglik[0]).collect(),
                    probability: (ln_mult + lpo).exp(),
                    log_likelihood: loglik.to_vec(),
                }
            })
            .collect()
    }

    /// `I(θ; readings)` in nats for one unknown with posterior probabilities `p` (length
    /// `L`, zeros allowed) read with the given accuracies, by the grouped enumeration.
    pub fn mutual_information_unknown(p: &[f64], accuracies: &[f64]) -> f64 {
        let logp: Vec<f64> = p.iter().map(|v| v.ln()).collect();
        mi_points(&logp, &enumerate(p.len(), accuracies))
    }
}

/// The same sparse vector without its exact-zero entries.
fn drop_zeros(s: SparseVec) -> SparseVec {
    let (idx, val): (Vec<u32>, Vec<f64>) = s
        .indices()
        .iter()
        .copied()
        .zip(s.values().iter().copied())
        .filter(|&(_, v)| v != 0.0)
        .unzip();
    SparseVec::from_parts(idx, val).expect("subsequence of sorted indices")
}

impl ConjugateFamily for Finite {
    type Plan = FinitePlan;

    fn kind(&self) -> FamilyKind {
        FamilyKind::Finite
    }

    fn dim(&self) -> usize {
        self.unknowns * (self.hypotheses - 1)
    }

    /// Right length and every coordinate finite (every real vector is a proper belief).
    fn is_proper(&self, eta: &[f64]) -> bool {
        eta.len() == self.dim() && eta.iter().all(|v| v.is_finite())
    }

    /// Range and finiteness only ([`SparseVec::check_dim`]): any real increment is valid.
    fn check_increment(&self, inc: &SparseVec) -> Result<(), FamilyError> {
        inc.check_dim(self.dim())
    }

    /// `Σ_u KL(p_u ‖ q_u)` of the categorical posteriors (clamped at 0 against rounding).
    fn kl(&self, p: &[f64], q: &[f64]) -> f64 {
        let mut total = 0.0;
        for u in 0..self.unknowns {
            let lp = self.log_posterior(p, u);
            let lq = self.log_posterior(q, u);
            total += lp.iter().zip(&lq).map(|(a, b)| a.exp() * (a - b)).sum::<f64>();
        }
        total.max(0.0)
    }

    /// `Σ_u I(θ_u; plan's readings on u)` by the grouped enumeration; cost
    /// `O(L · Σ_u S(readings on u))`.
    fn gain(&self, eta: &[f64], plan: &FinitePlan) -> f64 {
        by_unknown(plan.readings.iter())
            .iter()
            .map(|(&u, acc)| mi_points(&self.log_posterior(eta, u as usize), &enumerate(self.hypotheses, acc)))
            .sum()
    }

    /// `Σ_readings E[LLR vector]` under the predictive belief: for a reading of `u`,
    /// `E[δ_l] = ln(ζ/ε) · (ζ − ε) · (p_u(l) − p_u(0))`; exact-zero entries are dropped
    /// (so at a uniform belief the mean increment is empty, Theorem 1(c)).
    fn mean_increment(&self, eta: &[f64], plan: &FinitePlan) -> SparseVec {
        let mut pairs = Vec::new();
        for (&u, acc) in &by_unknown(plan.readings.iter()) {
            let p = self.posterior(eta, u as usize);
            // Σ over readings of ln(ζ/ε)(ζ − ε), a common factor for all l.
            let w: f64 = acc
                .iter()
                .map(|&z| {
                    let (lz, le) = log_rates(self.hypotheses, z);
                    (lz - le) * (z - (1.0 - z) / (self.hypotheses - 1) as f64)
                })
                .sum();
            for l in 1..self.hypotheses {
                pairs.push((self.index(u as usize, l) as u32, w * (p[l] - p[0])));
            }
        }
        drop_zeros(SparseVec::from_pairs(pairs))
    }

    /// Theorem 1(c): for each unknown `u` the plan reads, `Σ_δ P(Δ_u = δ) f_u(η_u + δ)`
    /// over the support of the teammates' increment `Δ_u` on `u`, with
    /// `f_u(η) = I_{q_η}(θ_u; own readings on u)`; unknowns no teammate reads contribute
    /// their unconditional gain. Cost `O(L · Σ_u S(G_u) · S(A_u))`.
    fn conditional_gain(&self, eta: &[f64], plan: &FinitePlan, given: &[FinitePlan]) -> f64 {
        let theirs = by_unknown(given.iter().flat_map(|g| g.readings.iter()));
        by_unknown(plan.readings.iter())
            .iter()
            .map(|(&u, acc)| {
                let logp = self.log_posterior(eta, u as usize);
                let own = enumerate(self.hypotheses, acc);
                match theirs.get(&u) {
                    Some(g) => conditional_mi_points(&logp, &enumerate(self.hypotheses, g), &own),
                    None => mi_points(&logp, &own),
                }
            })
            .sum()
    }

    /// `I(θ; all readings of all plans pooled)` ([`ConjugateFamily::gain`] of the union).
    fn joint_gain(&self, eta: &[f64], plans: &[FinitePlan]) -> f64 {
        let pooled = FinitePlan {
            readings: plans.iter().flat_map(|p| p.readings.iter().copied()).collect(),
        };
        self.gain(eta, &pooled)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_and_constructor() {
        let f = Finite::new(3, 4).unwrap();
        assert_eq!(f.dim(), 9);
        assert_eq!(f.index(0, 1), 0);
        assert_eq!(f.index(1, 1), 3);
        assert_eq!(f.index(2, 3), 8);
        assert_eq!(Finite::new(0, 2), Err(FiniteError::NoUnknowns));
        assert_eq!(Finite::new(1, 1), Err(FiniteError::TooFewHypotheses { hypotheses: 1 }));
        let eta = f
            .prior_from_probs(&[vec![0.1, 0.2, 0.3, 0.4], vec![0.25; 4], vec![0.4, 0.3, 0.2, 0.1]])
            .unwrap();
        assert!((eta[f.index(0, 3)] - 4f64.ln()).abs() < 1e-15);
        assert_eq!(&eta[3..6], &[0.0, 0.0, 0.0]);
        let p = f.posterior(&eta, 2);
        for (a, b) in p.iter().zip([0.4, 0.3, 0.2, 0.1]) {
            assert!((a - b).abs() < 1e-15);
        }
        assert_eq!(f.prior_uniform(), vec![0.0; 9]);
        let b = Finite::binary(2).unwrap();
        assert_eq!(b.prior_logodds(-1.5), vec![-1.5, -1.5]);
        assert!((b.posterior(&[-1.5, 0.0], 0)[1] - 1.0 / (1.0 + 1.5f64.exp())).abs() < 1e-15);
    }

    #[test]
    fn likelihood_is_a_channel() {
        let f = Finite::new(1, 3).unwrap();
        assert_eq!(f.likelihood(0.7, 1, 1), 0.7);
        assert!((f.likelihood(0.7, 0, 1) - 0.15).abs() < 1e-15);
        for truth in 0..3 {
            let s: f64 = (0..3).map(|k| f.likelihood(0.7, k, truth)).sum();
            assert!((s - 1.0).abs() < 1e-15);
        }
    }

    #[test]
    fn binary_log_odds_increments() {
        let f = Finite::binary(2).unwrap();
        let z: f64 = 0.8;
        let r = Reading::new(1, z);
        let up = f.reading_increment(&r, 1);
        assert_eq!(up.indices(), &[1]);
        assert!((up.values()[0] - (z / (1.0 - z)).ln()).abs() < 1e-15);
        let down = f.reading_increment(&r, 0);
        assert!((down.values()[0] + (z / (1.0 - z)).ln()).abs() < 1e-15);
        assert!(f.data_increment(&[(r, 1), (r, 0)]).is_empty());
        assert!(f.reading_increment(&Reading::new(0, 0.5), 1).is_empty());
        // Mean increment at the uniform belief is zero (Theorem 1(c)).
        assert!(
            f.mean_increment(&f.prior_uniform(), &FinitePlan::repeated(0, 0.9, 2))
                .is_empty()
        );
    }

    #[test]
    fn support_sizes() {
        let b = Finite::binary(1).unwrap();
        assert_eq!(b.support_size(&FinitePlan::repeated(0, 0.9, 5).readings), 6);
        assert_eq!(b.support_size_unknown(&[0.6, 0.7, 0.8]), 8);
        assert_eq!(b.support_size_unknown(&[0.5, 0.5]), 1);
        let f = Finite::new(2, 3).unwrap();
        assert_eq!(f.support_size_unknown(&[0.6, 0.6, 0.8]), 6 * 3);
        let s = f.support(&[0.3, -0.2, 0.0, 0.0], 0, &[0.6, 0.6, 0.8]);
        assert_eq!(s.len(), 18);
        assert!((s.iter().map(|p| p.probability).sum::<f64>() - 1.0).abs() < 1e-14);
        assert_eq!(s.iter().map(|p| p.multiplicity).sum::<f64>(), 27.0);
    }

    #[test]
    fn clamp_and_checks() {
        let f = Finite::new(2, 3).unwrap();
        assert_eq!(f.clamp_accuracy(1.0), MAX_ACCURACY);
        assert_eq!(f.clamp_accuracy(0.0), 1.0 / 3.0);
        assert!(f.check_reading(&Reading::new(1, f.clamp_accuracy(1.0))).is_ok());
        assert!(f.check_reading(&Reading::new(2, 0.9)).is_err());
        assert!(f.check_data(&[(Reading::new(0, 0.9), 3)]).is_err());
    }
}
