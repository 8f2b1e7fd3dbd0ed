//! Fusion rules and the increment ledger (paper, Prop. 1, Prop. 2, Sec. 4), on random
//! instances of every family.

use fedaif::family::{ConjugateFamily, Dirichlet, Finite, Gaussian, Reading, SparseVec};
use fedaif::fusion::{Admission, EvidenceKind, FusionRule, IncrementId, Ledger, LedgerError};
use proptest::prelude::*;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A family with a prior and a generator of per-robot data increments.
trait Instance: ConjugateFamily + Sized {
    fn draw(rng: &mut ChaCha8Rng) -> (Self, Vec<f64>);
    fn data(&self, rng: &mut ChaCha8Rng) -> SparseVec;
}

impl Instance for Dirichlet {
    fn draw(rng: &mut ChaCha8Rng) -> (Self, Vec<f64>) {
        let f = Dirichlet::new((0..rng.random_range(1..=4)).map(|_| rng.random_range(2..=4)).collect()).unwrap();
        let prior = (0..f.dim()).map(|_| rng.random_range(0.1..3.0)).collect();
        (f, prior)
    }
    fn data(&self, rng: &mut ChaCha8Rng) -> SparseVec {
        let obs: Vec<(usize, usize)> = (0..rng.random_range(0..6))
            .map(|_| {
                let j = rng.random_range(0..self.contexts());
                (j, rng.random_range(0..self.outcomes(j)))
            })
            .collect();
        self.tally(&obs)
    }
}

impl Instance for Finite {
    fn draw(rng: &mut ChaCha8Rng) -> (Self, Vec<f64>) {
        let f = Finite::new(rng.random_range(1..=4), rng.random_range(2..=4)).unwrap();
        let prior = (0..f.dim()).map(|_| rng.random_range(-2.0..2.0)).collect();
        (f, prior)
    }
    fn data(&self, rng: &mut ChaCha8Rng) -> SparseVec {
        let l = self.hypotheses();
        let data: Vec<(Reading, usize)> = (0..rng.random_range(0..5))
            .map(|_| {
                let r = Reading {
                    unknown: rng.random_range(0..self.unknowns()) as u32,
                    accuracy: rng.random_range((1.0 / l as f64 + 0.01)..0.99),
                };
                (r, rng.random_range(0..l))
            })
            .collect();
        self.data_increment(&data)
    }
}

impl Instance for Gaussian {
    fn draw(rng: &mut ChaCha8Rng) -> (Self, Vec<f64>) {
        let f = Gaussian::new(rng.random_range(1..=5), rng.random_range(0.1..1.0)).unwrap();
        let prior = f.prior_isotropic(rng.random_range(0.5..3.0));
        (f, prior)
    }
    fn data(&self, rng: &mut ChaCha8Rng) -> SparseVec {
        let m = self.features();
        let rows: Vec<(Vec<f64>, f64)> = (0..rng.random_range(0..4))
            .map(|_| {
                (
                    (0..m).map(|_| rng.random_range(-1.0..1.0)).collect(),
                    rng.random_range(-2.0..2.0),
                )
            })
            .collect();
        let refs: Vec<(&[f64], f64)> = rows.iter().map(|(p, y)| (p.as_slice(), *y)).collect();
        self.increment(&refs)
    }
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// The algebra of the rules: exact fusion over rounds equals the prior plus every
/// increment (that these sums equal batch conditioning on the pooled raw data is tested
/// per family in `*_props.rs`); naive fusion over k
/// synchronizations gives `n^k η_0 + Σ_s n^(k−s) Σ_i Δ_{i,s}`, i.e. counts the prior
/// n^k-fold; CI gives `η_0 + (1/n) Σ Δ`.
fn rules_over_rounds<F: Instance>(seed: u64) -> Result<(), TestCaseError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (f, prior) = F::draw(&mut rng);
    let n = rng.random_range(2..=4);
    let k = rng.random_range(1..=4);
    let (mut nf, mut cf, mut ci) = (prior.clone(), prior.clone(), prior.clone());
    let mut batch = prior.clone();
    let mut expected_nf: Vec<f64> = prior.iter().map(|x| x * (n as f64).powi(k)).collect();
    let mut expected_ci = prior.clone();
    for s in 1..=k {
        let incs: Vec<SparseVec> = (0..n).map(|_| f.data(&mut rng)).collect();
        let refs: Vec<&SparseVec> = incs.iter().collect();
        FusionRule::Naive.fuse_into(&mut nf, n, &refs);
        FusionRule::Exact.fuse_into(&mut cf, n, &refs);
        FusionRule::CovarianceIntersection.fuse_into(&mut ci, n, &refs);
        for inc in &incs {
            inc.add_to(&mut batch, 1.0);
            inc.add_to(&mut expected_nf, (n as f64).powi(k - s));
            inc.add_to(&mut expected_ci, 1.0 / n as f64);
        }
    }
    let scale = batch.iter().fold(1.0f64, |m, x| m.max(x.abs()));
    prop_assert!(max_abs_diff(&cf, &batch) <= 1e-12 * scale);
    prop_assert!(max_abs_diff(&ci, &expected_ci) <= 1e-12 * scale);
    let nf_scale = expected_nf.iter().fold(1.0f64, |m, x| m.max(x.abs()));
    prop_assert!(max_abs_diff(&nf, &expected_nf) <= 1e-12 * nf_scale);
    prop_assert!(f.is_proper(&cf));
    Ok(())
}

/// The ledger: any arrival order, with duplicates, gives bit-identical parameters equal
/// to the canonical-order sum; every subset of increments is proper (Prop. 2); the
/// ledger records exactly which increments it holds.
fn ledger_properties<F: Instance>(seed: u64) -> Result<(), TestCaseError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (f, prior) = F::draw(&mut rng);
    let mut items: Vec<(IncrementId, SparseVec)> = Vec::new();
    for round in 0..rng.random_range(1..=4u32) {
        for sender in 0..rng.random_range(1..=3u16) {
            items.push((IncrementId::realized(sender, round), f.data(&mut rng)));
        }
    }
    // Canonical order: the order of ids.
    let mut canonical = prior.clone();
    let mut sorted = items.clone();
    sorted.sort_by_key(|(id, _)| *id);
    for (_, inc) in &sorted {
        inc.add_to(&mut canonical, 1.0);
    }
    let mut arrivals = items.clone();
    arrivals.extend(items.iter().filter(|_| rng.random_bool(0.4)).cloned());
    arrivals.shuffle(&mut rng);
    let mut ledger = Ledger::new(f.clone(), prior.clone()).unwrap();
    let mut added = 0;
    for (id, inc) in arrivals {
        match ledger.add(id, inc).unwrap() {
            Admission::Added => added += 1,
            Admission::Duplicate => {}
        }
    }
    prop_assert_eq!(added, items.len());
    prop_assert_eq!(ledger.eta(), &canonical[..], "arrival order changed the sum");
    for (id, _) in &items {
        prop_assert!(ledger.contains(id));
    }
    prop_assert!(!ledger.contains(&IncrementId::realized(99, 99)));
    let missing = ledger.missing([IncrementId::realized(0, 0), IncrementId::realized(77, 0)]);
    prop_assert_eq!(missing, vec![IncrementId::realized(77, 0)]);
    // Prop. 2: every subset (here: random masks) is proper.
    for _ in 0..16 {
        let mask: Vec<bool> = items.iter().map(|_| rng.random_bool(0.5)).collect();
        let keep: Vec<IncrementId> = items.iter().zip(&mask).filter(|(_, k)| **k).map(|(x, _)| x.0).collect();
        let eta = ledger.subset_eta(|id| keep.contains(id));
        prop_assert!(f.is_proper(&eta));
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]
    #[test]
    fn rules_dirichlet(seed in any::<u64>()) { rules_over_rounds::<Dirichlet>(seed)?; }
    #[test]
    fn rules_finite(seed in any::<u64>()) { rules_over_rounds::<Finite>(seed)?; }
    #[test]
    fn rules_gaussian(seed in any::<u64>()) { rules_over_rounds::<Gaussian>(seed)?; }
    #[test]
    fn ledger_dirichlet(seed in any::<u64>()) { ledger_properties::<Dirichlet>(seed)?; }
    #[test]
    fn ledger_finite(seed in any::<u64>()) { ledger_properties::<Finite>(seed)?; }
    #[test]
    fn ledger_gaussian(seed in any::<u64>()) { ledger_properties::<Gaussian>(seed)?; }
}

#[test]
fn ledger_rejects_without_changing_the_belief() {
    let f = Dirichlet::uniform(2, 3).unwrap();
    let prior = f.prior(1.0);
    let mut ledger = Ledger::new(f.clone(), prior.clone()).unwrap();
    let good = f.tally(&[(0, 1), (1, 2)]);
    ledger.add(IncrementId::realized(0, 0), good.clone()).unwrap();
    let before = ledger.eta().to_vec();
    // Negative tally, out of range, NaN.
    let bad = [
        SparseVec::from_parts(vec![0], vec![-1.0]).unwrap(),
        SparseVec::from_parts(vec![6], vec![1.0]).unwrap(),
        SparseVec::from_parts(vec![2], vec![f64::NAN]).unwrap(),
    ];
    for (k, inc) in bad.into_iter().enumerate() {
        let err = ledger.add(IncrementId::realized(1, k as u32), inc).unwrap_err();
        assert!(matches!(err, LedgerError::Invalid { .. }), "{err}");
        assert_eq!(ledger.eta(), &before[..]);
        assert!(!ledger.contains(&IncrementId::realized(1, k as u32)));
    }
    // Same id, different content: a conflict, not a silent overwrite.
    let other = f.tally(&[(0, 0)]);
    assert_eq!(
        ledger.add(IncrementId::realized(0, 0), other),
        Err(LedgerError::Conflict(IncrementId::realized(0, 0)))
    );
    assert_eq!(ledger.add(IncrementId::realized(0, 0), good), Ok(Admission::Duplicate));
    let anticipated = IncrementId {
        round: 5,
        sender: 0,
        kind: EvidenceKind::Anticipated,
    };
    assert_eq!(
        ledger.add(anticipated, f.tally(&[(0, 0)])),
        Err(LedgerError::NotRealized(anticipated))
    );
    assert_eq!(ledger.eta(), &before[..]);
    // An improper prior is refused.
    assert!(Ledger::new(f.clone(), vec![0.0; f.dim()]).is_err());
    assert!(Ledger::new(f, vec![1.0; 2]).is_err());
}

#[test]
fn gaussian_ledger_rejects_an_indefinite_precision() {
    let f = Gaussian::new(2, 0.5).unwrap();
    let mut ledger = Ledger::new(f.clone(), f.prior_isotropic(1.0)).unwrap();
    let phi = [1.0, 0.5];
    let inc = f.increment(&[(&phi[..], 1.0)]).scaled(-10.0);
    let before = ledger.eta().to_vec();
    assert!(ledger.add(IncrementId::realized(0, 0), inc).is_err());
    assert_eq!(ledger.eta(), &before[..]);
}
