//! Property tests of the finite hypothesis family against an independent brute force.
//!
//! The brute force below never groups readings and never forms increments: it
//! enumerates every joint hypothesis vector `θ ∈ {0..L}^U` and every individual outcome
//! vector of all readings (`L^m` of them), and computes posteriors by Bayes' rule from
//! products of per-reading likelihoods.

use fedaif::family::finite::FiniteError;
use fedaif::family::{
    ConjugateFamily, FamilyError, Finite, FinitePlan, Reading, SparseVec, gain_after_mean, nats_to_bits,
};
use proptest::prelude::*;

const TOL: f64 = 1e-12;

/// Binary entropy in bits.
fn hb(p: f64) -> f64 {
    -(p * p.log2() + (1.0 - p) * (1.0 - p).log2())
}

// ---------------------------------------------------------------- brute force

struct Brute<'a> {
    l: usize,
    probs: &'a [Vec<f64>],
}

impl Brute<'_> {
    fn lik(&self, zeta: f64, reported: usize, truth: usize) -> f64 {
        if reported == truth {
            zeta
        } else {
            (1.0 - zeta) / (self.l - 1) as f64
        }
    }

    /// Every joint hypothesis vector with its prior probability.
    fn thetas(&self) -> Vec<(Vec<usize>, f64)> {
        let u = self.probs.len();
        odometer(u, self.l)
            .into_iter()
            .map(|t| {
                let p = t.iter().enumerate().map(|(k, &h)| self.probs[k][h]).product();
                (t, p)
            })
            .collect()
    }

    /// For every outcome vector: (outcome, joint probabilities P(θ, o) per θ).
    fn joint(&self, readings: &[Reading]) -> Vec<(Vec<usize>, Vec<f64>)> {
        let thetas = self.thetas();
        odometer(readings.len(), self.l)
            .into_iter()
            .map(|o| {
                let j = thetas
                    .iter()
                    .map(|(t, pt)| {
                        pt * readings
                            .iter()
                            .zip(&o)
                            .map(|(r, &k)| self.lik(r.accuracy, k, t[r.unknown as usize]))
                            .product::<f64>()
                    })
                    .collect();
                (o, j)
            })
            .collect()
    }

    /// `I(θ; readings) = Σ_o P(o) KL(P(θ|o) ‖ P(θ))`, posterior by Bayes' rule.
    fn mi(&self, readings: &[Reading]) -> f64 {
        let thetas = self.thetas();
        let mut total = 0.0;
        for (_, j) in self.joint(readings) {
            let po: f64 = j.iter().sum();
            for (jt, (_, pt)) in j.iter().zip(&thetas) {
                let post = jt / po;
                if post > 0.0 {
                    total += po * post * (post / pt).ln();
                }
            }
        }
        total
    }

    /// `H(readings)` in nats.
    fn entropy(&self, readings: &[Reading]) -> f64 {
        self.joint(readings)
            .iter()
            .map(|(_, j)| j.iter().sum::<f64>())
            .filter(|&p| p > 0.0)
            .map(|p| -p * p.ln())
            .sum()
    }

    /// `E[Σ_i LLR_i]` in the family's layout, from the predictive over outcome vectors.
    fn expected_llr(&self, f: &Finite, readings: &[Reading]) -> Vec<f64> {
        let mut out = vec![0.0; f.dim()];
        for (o, j) in self.joint(readings) {
            let po: f64 = j.iter().sum();
            for (r, &k) in readings.iter().zip(&o) {
                for l in 1..self.l {
                    let llr = self.lik(r.accuracy, k, l).ln() - self.lik(r.accuracy, k, 0).ln();
                    out[f.index(r.unknown as usize, l)] += po * llr;
                }
            }
        }
        out
    }

    /// `I(θ; own | given) = I(θ; own, given) − I(θ; given)`.
    fn conditional_mi(&self, own: &[Reading], given: &[Reading]) -> f64 {
        let mut all = own.to_vec();
        all.extend_from_slice(given);
        self.mi(&all) - self.mi(given)
    }
}

/// All vectors in `{0..base}^len`.
fn odometer(len: usize, base: usize) -> Vec<Vec<usize>> {
    let mut out = vec![Vec::new()];
    for _ in 0..len {
        out = out
            .into_iter()
            .flat_map(|v| {
                (0..base).map(move |k| {
                    let mut w = v.clone();
                    w.push(k);
                    w
                })
            })
            .collect();
    }
    out
}

// ---------------------------------------------------------------- random instances

#[derive(Debug, Clone)]
struct Case {
    fam: Finite,
    probs: Vec<Vec<f64>>,
    eta: Vec<f64>,
    plans: Vec<FinitePlan>,
}

impl Case {
    fn brute(&self) -> Brute<'_> {
        Brute {
            l: self.fam.hypotheses(),
            probs: &self.probs,
        }
    }
}

/// Largest number of readings in one brute-force enumeration: `L^m <= 4096`.
fn budget(l: usize) -> usize {
    match l {
        2 => 12,
        3 => 7,
        _ => 6,
    }
}

type RawReading = (u32, u8, f64);

fn build(u: usize, l: usize, raw_probs: Vec<Vec<f64>>, pool: (f64, f64), mut raw_plans: Vec<Vec<RawReading>>) -> Case {
    let fam = Finite::new(u, l).unwrap();
    let probs: Vec<Vec<f64>> = raw_probs
        .into_iter()
        .map(|row| {
            let s: f64 = row.iter().sum();
            row.into_iter().map(|v| v / s).collect()
        })
        .collect();
    let eta = fam.prior_from_probs(&probs).unwrap();
    let lo = 1.0 / l as f64 + 0.01;
    let acc = |t: f64| lo + t * (0.99 - lo);
    // Trim round-robin from the back until the brute force stays small.
    let mut k = raw_plans.len();
    while raw_plans.iter().map(Vec::len).sum::<usize>() > budget(l) {
        k = if k == 0 { raw_plans.len() - 1 } else { k - 1 };
        raw_plans[k].pop();
    }
    let plans = raw_plans
        .into_iter()
        .map(|rs| {
            FinitePlan::new(
                rs.into_iter()
                    .map(|(unk, sel, t)| {
                        let a = match sel {
                            0 => acc(pool.0),
                            1 => acc(pool.1),
                            _ => acc(t),
                        };
                        Reading::new(unk % u as u32, a)
                    })
                    .collect(),
            )
        })
        .collect();
    Case { fam, probs, eta, plans }
}

fn case(min_plans: usize, max_plans: usize) -> impl Strategy<Value = Case> {
    (1..=3usize, 2..=4usize)
        .prop_flat_map(move |(u, l)| {
            (
                Just(u),
                Just(l),
                prop::collection::vec(prop::collection::vec(0.05..0.95f64, l), u),
                (0.0..1.0f64, 0.0..1.0f64),
                prop::collection::vec(
                    prop::collection::vec((0..3u32, 0..3u8, 0.0..1.0f64), 0..=4),
                    min_plans..=max_plans,
                ),
            )
        })
        .prop_map(|(u, l, p, pool, plans)| build(u, l, p, pool, plans))
}

fn readings(plans: &[FinitePlan]) -> Vec<Reading> {
    plans.iter().flat_map(|p| p.readings.iter().copied()).collect()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= TOL
}

// ---------------------------------------------------------------- 1. Theorem 1(c) numbers

#[test]
fn theorem_1c_numbers() {
    let f = Finite::binary(1).unwrap();
    let eta = f.prior_uniform();
    let z = 0.9;
    let one = FinitePlan::repeated(0, z, 1);
    let gain = nats_to_bits(f.gain(&eta, &one));
    println!("gain of one reading at 1/2, zeta 0.9: {gain:.6} bits");
    assert!((gain - (1.0 - hb(z))).abs() < TOL);
    assert!((gain - 0.531).abs() < 1e-3);

    let mean = f.mean_increment(&eta, &one);
    assert_eq!(mean.to_dense(1), vec![0.0]);
    let approx = nats_to_bits(gain_after_mean(&f, &eta, &one, std::slice::from_ref(&one)));
    println!("gain after the mean increment: {approx:.6} bits");
    assert!((approx - (1.0 - hb(z))).abs() < TOL);
    assert!((approx - 0.531).abs() < 1e-3);

    let exact = nats_to_bits(f.conditional_gain(&eta, &one, std::slice::from_ref(&one)));
    let closed = hb(z * z + (1.0 - z) * (1.0 - z)) - hb(z);
    println!("exact conditional gain of a second reading: {exact:.6} bits (closed form {closed:.6})");
    assert!((exact - closed).abs() < TOL);
    assert!((exact - 0.211).abs() < 1e-3);
}

// ---------------------------------------------------------------- 3. support size

#[test]
fn common_accuracy_binary_support_has_m_plus_1_points() {
    let f = Finite::binary(2).unwrap();
    let eta = vec![0.7, -0.3];
    let probs = vec![f.posterior(&eta, 0), f.posterior(&eta, 1)];
    let brute = Brute { l: 2, probs: &probs };
    for m in 0..=10usize {
        let plan = FinitePlan::repeated(1, 0.8, m);
        assert_eq!(f.support_size(&plan.readings), if m == 0 { 0 } else { m + 1 });
        assert_eq!(f.support(&eta, 1, &vec![0.8; m]).len(), m + 1);
        assert!(close(f.gain(&eta, &plan), brute.mi(&plan.readings)), "m = {m}");
    }
    // All-different accuracies: L^m points.
    let g = Finite::new(1, 3).unwrap();
    assert_eq!(g.support_size_unknown(&[0.5, 0.6, 0.7, 0.8]), 81);
}

// ---------------------------------------------------------------- 6b. the mean increment fails

#[test]
fn mean_increment_approximation_fails_off_uniform_too() {
    let f = Finite::new(2, 3).unwrap();
    let eta = f.prior_from_probs(&[vec![0.2, 0.5, 0.3], vec![0.6, 0.3, 0.1]]).unwrap();
    let own = FinitePlan::new(vec![Reading::new(0, 0.8), Reading::new(1, 0.7)]);
    let given = vec![FinitePlan::new(vec![
        Reading::new(0, 0.85),
        Reading::new(0, 0.85),
        Reading::new(1, 0.6),
    ])];
    let exact = f.conditional_gain(&eta, &own, &given);
    let approx = gain_after_mean(&f, &eta, &own, &given);
    let probs = vec![f.posterior(&eta, 0), f.posterior(&eta, 1)];
    let brute = Brute { l: 3, probs: &probs };
    assert!(close(exact, brute.conditional_mi(&own.readings, &given[0].readings)));
    println!("exact {exact:.6} nats, after mean increment {approx:.6} nats");
    assert!((exact - approx).abs() > 1e-3);
}

// ---------------------------------------------------------------- 7b. checks

#[test]
fn checks_reject_invalid_input() {
    let f = Finite::new(2, 3).unwrap();
    let bad_idx = SparseVec::from_parts(vec![6], vec![1.0]).unwrap();
    assert!(matches!(
        f.check_increment(&bad_idx),
        Err(FamilyError::IndexOutOfRange { .. })
    ));
    let nan = SparseVec::from_parts(vec![1], vec![f64::NAN]).unwrap();
    assert!(matches!(f.check_increment(&nan), Err(FamilyError::NonFinite { .. })));
    let inf = SparseVec::from_parts(vec![1], vec![f64::INFINITY]).unwrap();
    assert!(f.check_increment(&inf).is_err());
    assert!(
        f.check_increment(&SparseVec::from_parts(vec![0, 3], vec![-3.0, 1e6]).unwrap())
            .is_ok()
    );

    for a in [1.0, 1.5, 0.3, f64::NAN, f64::INFINITY] {
        assert!(
            matches!(
                f.check_reading(&Reading::new(0, a)),
                Err(FiniteError::AccuracyOutOfRange { .. })
            ),
            "{a}"
        );
    }
    assert!(f.check_reading(&Reading::new(0, 1.0 / 3.0)).is_ok());
    assert!(f.check_reading(&Reading::new(1, 0.999)).is_ok());
    assert!(matches!(
        f.check_reading(&Reading::new(2, 0.9)),
        Err(FiniteError::UnknownOutOfRange { .. })
    ));
    assert!(
        f.check_plan(&FinitePlan::new(vec![Reading::new(0, 0.9), Reading::new(0, 1.0)]))
            .is_err()
    );

    assert!(!f.is_proper(&[0.0; 3]));
    assert!(!f.is_proper(&[0.0, 0.0, f64::NAN, 0.0]));
    assert!(f.prior_from_probs(&[vec![0.5, 0.5, 0.0], vec![1.0 / 3.0; 3]]).is_err());
    assert!(f.prior_from_probs(&[vec![0.5, 0.6, 0.1], vec![1.0 / 3.0; 3]]).is_err());
    assert!(f.prior_from_probs(&[vec![0.5, 0.5]]).is_err());
}

// ---------------------------------------------------------------- properties

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// 2. The finite sum of Theorem 1(c) is the conditional mutual information.
    #[test]
    fn finite_sum_is_conditional_mi(c in case(2, 4)) {
        let own = &c.plans[0];
        let given = &c.plans[1..];
        let got = c.fam.conditional_gain(&c.eta, own, given);
        let want = c.brute().conditional_mi(&own.readings, &readings(given));
        prop_assert!(close(got, want), "finite sum {got} vs brute {want}");
    }

    /// 3. The gain is the mutual information.
    #[test]
    fn gain_is_mi(c in case(1, 1)) {
        let got = c.fam.gain(&c.eta, &c.plans[0]);
        let want = c.brute().mi(&c.plans[0].readings);
        prop_assert!(close(got, want), "gain {got} vs brute {want}");
        let p: Vec<f64> = c.fam.posterior(&c.eta, 0);
        let acc: Vec<f64> = c.plans[0].readings.iter().filter(|r| r.unknown == 0).map(|r| r.accuracy).collect();
        let one = FinitePlan::new(acc.iter().map(|&a| Reading::new(0, a)).collect());
        prop_assert!(close(Finite::mutual_information_unknown(&p, &acc), c.fam.gain(&c.eta, &one)));
    }

    /// 4. Chain rule: the conditional gains sum to the joint gain (Prop. 2(a)).
    #[test]
    fn chain_rule(c in case(2, 4)) {
        let sum: f64 = (0..c.plans.len()).map(|i| c.fam.conditional_gain(&c.eta, &c.plans[i], &c.plans[..i])).sum();
        let joint = c.fam.joint_gain(&c.eta, &c.plans);
        prop_assert!(close(sum, joint), "sum {sum} vs joint {joint}");
        prop_assert!(close(joint, c.brute().mi(&readings(&c.plans))));
    }

    /// 5. Prop. 3: redundancy equals total correlation.
    #[test]
    fn redundancy_is_total_correlation(c in case(2, 4)) {
        let b = c.brute();
        let red: f64 = c.plans.iter().map(|p| c.fam.gain(&c.eta, p)).sum::<f64>() - c.fam.joint_gain(&c.eta, &c.plans);
        let tc: f64 = c.plans.iter().map(|p| b.entropy(&p.readings)).sum::<f64>() - b.entropy(&readings(&c.plans));
        prop_assert!(close(red, tc), "redundancy {red} vs total correlation {tc}");
        prop_assert!(red >= -TOL);
    }

    /// 6. The mean increment is the expected LLR vector under the predictive belief.
    #[test]
    fn mean_increment_is_expected_llr(c in case(1, 1)) {
        let got = c.fam.mean_increment(&c.eta, &c.plans[0]);
        prop_assert!(c.fam.check_increment(&got).is_ok());
        let got = got.to_dense(c.fam.dim());
        let want = c.brute().expected_llr(&c.fam, &c.plans[0].readings);
        for (a, b) in got.iter().zip(&want) {
            prop_assert!(close(*a, *b), "{got:?} vs {want:?}");
        }
    }

    /// 7. Fusion of realized increments is exact and order-free; posteriors match Bayes' rule.
    #[test]
    fn fusion_is_exact(
        c in case(1, 1),
        reports in prop::collection::vec(0..4usize, 4),
        parts in prop::collection::vec(0..3usize, 4),
    ) {
        let f = &c.fam;
        let l = f.hypotheses();
        let data: Vec<(Reading, usize)> =
            c.plans[0].readings.iter().zip(&reports).map(|(r, &k)| (*r, k % l)).collect();
        prop_assert!(f.check_data(&data).is_ok());
        let mut fused = c.eta.clone();
        for part in 0..3 {
            let sub: Vec<(Reading, usize)> =
                data.iter().zip(&parts).filter(|(_, p)| **p == part).map(|(d, _)| *d).collect();
            let inc = f.data_increment(&sub);
            prop_assert!(f.check_increment(&inc).is_ok());
            inc.add_to(&mut fused, 1.0);
        }
        let mut central = c.eta.clone();
        f.data_increment(&data).add_to(&mut central, 1.0);
        for (a, b) in fused.iter().zip(&central) {
            prop_assert!(close(*a, *b));
        }
        prop_assert!(f.is_proper(&fused));
        for u in 0..f.unknowns() {
            let mut bayes: Vec<f64> = (0..l)
                .map(|h| {
                    c.probs[u][h]
                        * data
                            .iter()
                            .filter(|(r, _)| r.unknown as usize == u)
                            .map(|(r, k)| f.likelihood(r.accuracy, *k, h))
                            .product::<f64>()
                })
                .collect();
            let s: f64 = bayes.iter().sum();
            bayes.iter_mut().for_each(|v| *v /= s);
            let post = f.posterior(&fused, u);
            for (a, b) in post.iter().zip(&bayes) {
                prop_assert!(close(*a, *b), "{post:?} vs {bayes:?}");
            }
        }
    }

    /// 7. Every real vector of the right length is a proper belief.
    #[test]
    fn every_real_eta_is_proper(u in 1..=3usize, l in 2..=4usize, raw in prop::collection::vec(-800.0..800.0f64, 9)) {
        let f = Finite::new(u, l).unwrap();
        let eta = &raw[..f.dim()];
        prop_assert!(f.is_proper(eta));
        for k in 0..u {
            let p = f.posterior(eta, k);
            prop_assert!(p.iter().all(|v| v.is_finite() && *v >= 0.0));
            prop_assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-14);
        }
        prop_assert!(f.gain(eta, &FinitePlan::repeated(0, 0.9, 3)).is_finite());
    }

    /// 8. KL of the product of categoricals.
    #[test]
    fn kl_is_categorical_kl(p in case(1, 1), raw in prop::collection::vec(prop::collection::vec(0.05..0.95f64, 4), 3)) {
        let f = &p.fam;
        let l = f.hypotheses();
        let qprobs: Vec<Vec<f64>> = raw[..f.unknowns()]
            .iter()
            .map(|row| {
                let s: f64 = row[..l].iter().sum();
                row[..l].iter().map(|v| v / s).collect()
            })
            .collect();
        let q = f.prior_from_probs(&qprobs).unwrap();
        prop_assert_eq!(f.kl(&p.eta, &p.eta), 0.0);
        let got = f.kl(&p.eta, &q);
        prop_assert!(got >= 0.0);
        let want: f64 = p
            .probs
            .iter()
            .zip(&qprobs)
            .map(|(a, b)| a.iter().zip(b).map(|(x, y)| x * (x / y).ln()).sum::<f64>())
            .sum();
        prop_assert!(close(got, want), "kl {got} vs direct {want}");
    }
}
