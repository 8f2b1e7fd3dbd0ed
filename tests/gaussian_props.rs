//! Property tests of the Gaussian information-form family against independent
//! computations (explicit inverses, LU determinants, normal equations): exact fusion
//! (Prop. 1), properness (Prop. 2), Theorem 1(a), the chain rule (Prop. 4(a)) and
//! redundancy as total correlation (Prop. 3).
use fedaif::family::gaussian::DetForm;
use fedaif::family::{ConjugateFamily, Gaussian, GaussianPlan, SparseVec, gain_after_mean};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Exact-math tolerance in f64, relative to the larger magnitude (absolute below 1).
const TOL: f64 = 1e-12;

fn rel_err(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1.0)
}

/// A random proper prior: mean O(1), precision `AᵀA/m + c·I` (condition number ≤ ~(4+c)/c).
fn random_prior(rng: &mut ChaCha8Rng, m: usize, c: f64) -> (Vec<f64>, DMatrix<f64>) {
    let a = DMatrix::from_fn(m, m, |_, _| rng.random_range(-1.0..1.0));
    let mut lam = a.tr_mul(&a) / m as f64;
    for i in 0..m {
        lam[(i, i)] += c;
    }
    let mu = (0..m).map(|_| rng.random_range(-2.0..2.0)).collect();
    (mu, lam)
}

/// Feature vectors with entries O(1), about a fifth of them exactly zero.
fn random_features(rng: &mut ChaCha8Rng, m: usize, k: usize) -> Vec<Vec<f64>> {
    (0..k)
        .map(|_| {
            (0..m)
                .map(|_| {
                    if rng.random_bool(0.2) {
                        0.0
                    } else {
                        rng.random_range(-1.5..1.5)
                    }
                })
                .collect()
        })
        .collect()
}

/// `k×m` matrix of feature rows.
fn rows_matrix(m: usize, rows: &[Vec<f64>]) -> DMatrix<f64> {
    DMatrix::from_fn(rows.len(), m, |r, c| rows[r][c])
}

fn ln_det_lu(a: &DMatrix<f64>) -> f64 {
    let d = a.clone().lu().determinant();
    assert!(d > 0.0, "determinant {d} should be positive");
    d.ln()
}

/// `½ ln det(I + σ⁻² Φ Λ⁻¹ Φᵀ)` with an explicit inverse and an LU determinant.
fn explicit_mi(lam_inv: &DMatrix<f64>, phi: &DMatrix<f64>, sigma: f64) -> f64 {
    if phi.nrows() == 0 {
        return 0.0;
    }
    let k = phi.nrows();
    let s = DMatrix::identity(k, k) + phi * lam_inv * phi.transpose() / (sigma * sigma);
    0.5 * ln_det_lu(&s)
}

fn add(eta: &[f64], inc: &SparseVec) -> Vec<f64> {
    let mut out = eta.to_vec();
    inc.add_to(&mut out, 1.0);
    out
}

fn observe(rows: &[Vec<f64>], ys: &[f64]) -> Vec<(Vec<f64>, f64)> {
    rows.iter().cloned().zip(ys.iter().copied()).collect()
}

fn increment_of(g: &Gaussian, data: &[(Vec<f64>, f64)]) -> SparseVec {
    let refs: Vec<(&[f64], f64)> = data.iter().map(|(p, y)| (p.as_slice(), *y)).collect();
    g.increment(&refs)
}

struct Setup {
    g: Gaussian,
    mu: Vec<f64>,
    lam: DMatrix<f64>,
    eta: Vec<f64>,
    rng: ChaCha8Rng,
}

fn setup(m: usize, sigma: f64, c: f64, seed: u64) -> Setup {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let g = Gaussian::new(m, sigma).unwrap();
    let (mu, lam) = random_prior(&mut rng, m, c);
    let eta = g.prior(&mu, &lam);
    Setup { g, mu, lam, eta, rng }
}

fn params() -> impl Strategy<Value = (usize, f64, f64, u64)> {
    (1usize..=8, 0.1f64..=1.0, 0.2f64..=2.0, any::<u64>())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// Prop. 1: additive fusion of any partition equals batch conditioning, and the fused
    /// mean equals the batch least-squares posterior mean (normal equations, LU).
    #[test]
    fn fusion_of_partition_equals_batch((m, sigma, c, seed) in params(), sizes in prop::collection::vec(0usize..=6, 1..=4)) {
        let mut s = setup(m, sigma, c, seed);
        let parts: Vec<Vec<(Vec<f64>, f64)>> = sizes
            .iter()
            .map(|&k| {
                let rows = random_features(&mut s.rng, m, k);
                let ys: Vec<f64> = (0..k).map(|_| s.rng.random_range(-3.0..3.0)).collect();
                observe(&rows, &ys)
            })
            .collect();
        let mut fused = s.eta.clone();
        for p in &parts {
            increment_of(&s.g, p).add_to(&mut fused, 1.0);
        }
        let all: Vec<(Vec<f64>, f64)> = parts.concat();
        let batch = add(&s.eta, &increment_of(&s.g, &all));
        let scale = batch.iter().fold(1.0f64, |a, v| a.max(v.abs()));
        let err = fused.iter().zip(&batch).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        prop_assert!(err <= TOL * scale, "eta error {err} (scale {scale})");

        // Independent batch posterior mean: (Λ0 + ΦᵀΦ/σ²) w = Λ0 μ0 + Φᵀy/σ².
        let rows: Vec<Vec<f64>> = all.iter().map(|d| d.0.clone()).collect();
        let phi = rows_matrix(m, &rows);
        let y = DVector::from_iterator(all.len(), all.iter().map(|d| d.1));
        let s2 = sigma * sigma;
        let a = &s.lam + phi.transpose() * &phi / s2;
        let b = &s.lam * DVector::from_column_slice(&s.mu) + phi.transpose() * y / s2;
        let w = a.clone().lu().solve(&b).unwrap();
        let mean = s.g.mean(&fused).unwrap();
        let rel = (&mean - &w).amax() / w.amax().max(1e-300);
        prop_assert!(rel <= 1e-9, "mean relative error {rel}");
        // The fused precision is Λ0 + ΦᵀΦ/σ².
        let perr = (s.g.precision(&fused) - &a).amax() / a.amax();
        prop_assert!(perr <= TOL, "precision error {perr}");
    }

    /// Theorem 1(a): after the realized increment of a committed plan with fixed
    /// locations, a second plan's gain is the conditional gain whatever the values; the
    /// anticipated belief has precision Λ + σ⁻²ΦᵀΦ and mean μ.
    #[test]
    fn realized_gain_equals_conditional_gain((m, sigma, c, seed) in params(), k1 in 1usize..=6, k2 in 1usize..=6) {
        let mut s = setup(m, sigma, c, seed);
        let committed = GaussianPlan::new(random_features(&mut s.rng, m, k1));
        let plan = GaussianPlan::new(random_features(&mut s.rng, m, k2));
        let given = std::slice::from_ref(&committed);
        let cond = s.g.conditional_gain(&s.eta, &plan, given);
        let via_mean = gain_after_mean(&s.g, &s.eta, &plan, given);
        prop_assert!(rel_err(cond, via_mean) <= TOL, "{cond} vs {via_mean}");
        let via_prepared = s.g.prepare(&s.eta).unwrap().anticipate(given).gain(&plan);
        prop_assert!(rel_err(cond, via_prepared) <= TOL, "{cond} vs {via_prepared}");
        for _ in 0..5 {
            let ys: Vec<f64> = (0..k1).map(|_| s.rng.random_range(-5.0..5.0)).collect();
            let realized = add(&s.eta, &increment_of(&s.g, &observe(&committed.features, &ys)));
            prop_assert!(s.g.is_proper(&realized));
            let after = s.g.gain(&realized, &plan);
            prop_assert!(rel_err(after, cond) <= TOL, "realized {after} vs conditional {cond}");
        }
        // Anticipated belief.
        let mean_inc = s.g.mean_increment(&s.eta, &committed);
        prop_assert!(s.g.check_increment(&mean_inc).is_ok());
        let anticipated = add(&s.eta, &mean_inc);
        let phi = rows_matrix(m, &committed.features);
        let expect = &s.lam + phi.transpose() * &phi / (sigma * sigma);
        let perr = (s.g.precision(&anticipated) - &expect).amax() / expect.amax();
        prop_assert!(perr <= TOL, "anticipated precision error {perr}");
        let mu = DVector::from_column_slice(&s.mu);
        let mean = s.g.mean(&anticipated).unwrap();
        let merr = (&mean - &mu).amax() / mu.amax().max(1.0);
        prop_assert!(merr <= 1e-12, "anticipated mean error {merr}");
        // The mean increment is the increment at the predicted values φᵀμ.
        let yhat: Vec<f64> = committed.features.iter().map(|p| DVector::from_column_slice(p).dot(&mu)).collect();
        let direct = increment_of(&s.g, &observe(&committed.features, &yhat));
        let a = mean_inc.to_dense(s.g.dim());
        let b = direct.to_dense(s.g.dim());
        let scale = b.iter().fold(1.0f64, |x, v| x.max(v.abs()));
        let err = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        prop_assert!(err <= 1e-11 * scale, "mean increment error {err}");
    }

    /// Prop. 4(a): the conditional gains along the commitment order sum to the joint gain.
    #[test]
    fn chain_rule((m, sigma, c, seed) in params(), sizes in prop::collection::vec(0usize..=5, 2..=4)) {
        let mut s = setup(m, sigma, c, seed);
        let plans: Vec<GaussianPlan> = sizes.iter().map(|&k| GaussianPlan::new(random_features(&mut s.rng, m, k))).collect();
        let joint = s.g.joint_gain(&s.eta, &plans);
        let chain: f64 = (0..plans.len()).map(|i| s.g.conditional_gain(&s.eta, &plans[i], &plans[..i])).sum();
        prop_assert!(rel_err(chain, joint) <= TOL, "chain {chain} vs joint {joint}");
        let chain_mean: f64 = (0..plans.len()).map(|i| gain_after_mean(&s.g, &s.eta, &plans[i], &plans[..i])).sum();
        prop_assert!(rel_err(chain_mean, joint) <= TOL, "chain via mean increments {chain_mean} vs joint {joint}");
        // Independent check of the joint gain.
        let lam_inv = s.lam.clone().try_inverse().unwrap();
        let all: Vec<Vec<f64>> = plans.iter().flat_map(|p| p.features.clone()).collect();
        let explicit = explicit_mi(&lam_inv, &rows_matrix(m, &all), sigma);
        prop_assert!(rel_err(joint, explicit) <= TOL, "joint {joint} vs explicit {explicit}");
    }

    /// Prop. 3: redundancy Σ gain − joint gain equals the total correlation of the
    /// planned observations under S = ΦΛ⁻¹Φᵀ + σ²I (explicit inverse, LU determinants).
    #[test]
    fn redundancy_is_total_correlation((m, sigma, c, seed) in params(), sizes in prop::collection::vec(1usize..=5, 2..=4)) {
        let mut s = setup(m, sigma, c, seed);
        let plans: Vec<GaussianPlan> = sizes.iter().map(|&k| GaussianPlan::new(random_features(&mut s.rng, m, k))).collect();
        let sum: f64 = plans.iter().map(|p| s.g.gain(&s.eta, p)).sum();
        let redundancy = sum - s.g.joint_gain(&s.eta, &plans);
        let lam_inv = s.lam.clone().try_inverse().unwrap();
        let all: Vec<Vec<f64>> = plans.iter().flat_map(|p| p.features.clone()).collect();
        let phi = rows_matrix(m, &all);
        let k = all.len();
        let cov = &phi * &lam_inv * phi.transpose() + DMatrix::identity(k, k) * (sigma * sigma);
        let mut tc = -0.5 * ln_det_lu(&cov);
        let mut start = 0;
        for p in &plans {
            let n = p.len();
            tc += 0.5 * ln_det_lu(&cov.view((start, start), (n, n)).into_owned());
            start += n;
        }
        prop_assert!(tc >= -1e-12, "total correlation {tc} should be nonnegative");
        let err = (redundancy - tc).abs() / sum.max(1.0);
        prop_assert!(err <= TOL, "redundancy {redundancy} vs total correlation {tc}");
    }

    /// The k×k and m×m determinant forms agree, and `mutual_information` equals an
    /// explicit-inverse computation.
    #[test]
    fn determinant_forms_agree((m, sigma, c, seed) in params(), k in 1usize..=16) {
        let mut s = setup(m, sigma, c, seed);
        let plan = GaussianPlan::new(random_features(&mut s.rng, m, k));
        let post = s.g.prepare(&s.eta).unwrap();
        let small = post.gain_with(&plan, DetForm::Samples);
        let big = post.gain_with(&plan, DetForm::Features);
        prop_assert!(rel_err(small, big) <= TOL, "k×k {small} vs m×m {big}");
        let lam_inv = s.lam.clone().try_inverse().unwrap();
        let explicit = explicit_mi(&lam_inv, &rows_matrix(m, &plan.features), sigma);
        let refs: Vec<&[f64]> = plan.features.iter().map(|v| v.as_slice()).collect();
        let mi = s.g.mutual_information(&s.eta, &refs);
        prop_assert!(rel_err(mi, explicit) <= TOL, "mutual information {mi} vs explicit {explicit}");
        prop_assert!(rel_err(post.mutual_information(&refs), mi) <= TOL);
        prop_assert!(rel_err(s.g.gain(&s.eta, &plan), mi) <= TOL);
        prop_assert!(rel_err(post.gain(&plan), mi) <= TOL);
        // The m×m form as a difference of log-determinants.
        let phi = rows_matrix(m, &plan.features);
        let post_prec = &s.lam + phi.transpose() * &phi / (sigma * sigma);
        let diff = 0.5 * (ln_det_lu(&post_prec) - ln_det_lu(&s.lam));
        prop_assert!(rel_err(diff, mi) <= TOL, "log-det difference {diff} vs {mi}");
    }

    /// The batched gains of many plans (one forward substitution over all their
    /// samples, panels of 8 columns) are the per-plan gains bit for bit, and agree with
    /// the explicit-inverse formula at 1e-12; empty plans and plans with more samples
    /// than features included. Sizes up to 20 features so panels and remainders vary.
    #[test]
    fn batched_gains_are_the_per_plan_gains((m, sigma, c, seed) in (1usize..=20, 0.1f64..=1.0, 0.2f64..=2.0, any::<u64>()),
                                            sizes in prop::collection::vec(0usize..=24, 0..=12)) {
        let mut s = setup(m, sigma, c, seed);
        let plans: Vec<GaussianPlan> = sizes.iter().map(|&k| GaussianPlan::new(random_features(&mut s.rng, m, k))).collect();
        let refs: Vec<&GaussianPlan> = plans.iter().collect();
        let post = s.g.prepare(&s.eta).unwrap();
        let batched = post.gains(&refs);
        prop_assert_eq!(batched.len(), plans.len());
        let lam_inv = s.lam.clone().try_inverse().unwrap();
        for (plan, b) in plans.iter().zip(&batched) {
            let single = post.gain(plan);
            prop_assert_eq!(b.to_bits(), single.to_bits(), "batched {} vs per-plan {}", b, single);
            let explicit = explicit_mi(&lam_inv, &rows_matrix(m, &plan.features), sigma);
            prop_assert!(rel_err(*b, explicit) <= TOL, "batched {b} vs explicit {explicit}");
        }
    }

    /// KL(p‖p) = 0, KL ≥ 0, and KL equals the explicit-inverse formula.
    #[test]
    fn kl_matches_explicit((m, sigma, c, seed) in params(), c2 in 0.2f64..=2.0) {
        let mut s = setup(m, sigma, c, seed);
        let (mu_q, lam_q) = random_prior(&mut s.rng, m, c2);
        let q = s.g.prior(&mu_q, &lam_q);
        let p = &s.eta;
        let kpp = s.g.kl(p, p);
        prop_assert!(kpp.abs() <= TOL, "KL(p,p) = {kpp}");
        prop_assert!(s.g.kl(&q, &q).abs() <= TOL);
        let kpq = s.g.kl(p, &q);
        let kqp = s.g.kl(&q, p);
        prop_assert!(kpq >= 0.0 && kqp >= 0.0);
        let explicit = |mu_a: &[f64], lam_a: &DMatrix<f64>, mu_b: &[f64], lam_b: &DMatrix<f64>| {
            let cov_a = lam_a.clone().try_inverse().unwrap();
            let d = DVector::from_column_slice(mu_b) - DVector::from_column_slice(mu_a);
            let quad = (d.transpose() * lam_b * &d)[(0, 0)];
            0.5 * ((lam_b * &cov_a).trace() + quad - m as f64 + ln_det_lu(lam_a) - ln_det_lu(lam_b))
        };
        let e_pq = explicit(&s.mu, &s.lam, &mu_q, &lam_q);
        let e_qp = explicit(&mu_q, &lam_q, &s.mu, &s.lam);
        prop_assert!(rel_err(kpq, e_pq) <= TOL, "KL(p,q) {kpq} vs explicit {e_pq}");
        prop_assert!(rel_err(kqp, e_qp) <= TOL, "KL(q,p) {kqp} vs explicit {e_qp}");
        // Same precision, shifted mean: ½ dᵀΛd.
        let shifted = s.g.prior(&mu_q, &s.lam);
        let d = DVector::from_column_slice(&mu_q) - DVector::from_column_slice(&s.mu);
        let half_quad = 0.5 * (d.transpose() * &s.lam * &d)[(0, 0)];
        prop_assert!(rel_err(s.g.kl(p, &shifted), half_quad) <= TOL);
    }

    /// Predictive mean and variance of f equal explicit computations.
    #[test]
    fn predictive_matches_explicit((m, sigma, c, seed) in params()) {
        let mut s = setup(m, sigma, c, seed);
        let lam_inv = s.lam.clone().try_inverse().unwrap();
        let mu = &lam_inv * s.g.info_vector(&s.eta);
        let post = s.g.prepare(&s.eta).unwrap();
        prop_assert!((post.mean() - &mu).amax() <= 1e-12 * mu.amax().max(1.0));
        prop_assert!((post.ln_det_precision() - ln_det_lu(&s.lam)).abs() <= TOL * ln_det_lu(&s.lam).abs().max(1.0));
        for phi in random_features(&mut s.rng, m, 5) {
            let v = DVector::from_column_slice(&phi);
            let mean = v.dot(&mu);
            let var = (v.transpose() * &lam_inv * &v)[(0, 0)];
            let (pm, pv) = s.g.predictive(&s.eta, &phi).unwrap();
            prop_assert!(rel_err(pm, mean) <= TOL, "mean {pm} vs {mean}");
            prop_assert!(rel_err(pv, var) <= TOL, "variance {pv} vs {var}");
            let (qm, qv) = post.predictive(&phi);
            prop_assert!(rel_err(qm, mean) <= TOL && rel_err(qv, var) <= TOL);
            prop_assert!(rel_err(post.variance(&phi), var) <= TOL);
            // One-sample gain is ½ ln(1 + σ_f²/σ²) (Sec. 6).
            let one = GaussianPlan::new(vec![phi.clone()]);
            let expect = 0.5 * (1.0 + var / (sigma * sigma)).ln();
            prop_assert!(rel_err(s.g.gain(&s.eta, &one), expect) <= TOL);
        }
    }

    /// Prop. 2: every subset of realized increments added to a proper prior is proper;
    /// `check_increment` accepts realized and mean increments and rejects a negative
    /// semidefinite precision block, an out-of-range index and a NaN.
    #[test]
    fn properness_and_increment_checks((m, sigma, c, seed) in params(), sizes in prop::collection::vec(0usize..=6, 1..=4)) {
        let mut s = setup(m, sigma, c, seed);
        let mut incs = Vec::new();
        for &k in &sizes {
            let rows = random_features(&mut s.rng, m, k);
            let ys: Vec<f64> = (0..k).map(|_| s.rng.random_range(-3.0..3.0)).collect();
            let inc = increment_of(&s.g, &observe(&rows, &ys));
            prop_assert!(s.g.check_increment(&inc).is_ok(), "realized increment rejected");
            let mean_inc = s.g.mean_increment(&s.eta, &GaussianPlan::new(rows));
            prop_assert!(s.g.check_increment(&mean_inc).is_ok(), "mean increment rejected");
            incs.push(inc);
        }
        prop_assert!(s.g.is_proper(&s.eta));
        for mask in 0u32..(1 << incs.len()) {
            let mut eta = s.eta.clone();
            for (i, inc) in incs.iter().enumerate() {
                if mask & (1 << i) != 0 {
                    inc.add_to(&mut eta, 1.0);
                }
            }
            prop_assert!(s.g.is_proper(&eta), "subset {mask:b} improper");
        }
        // A negative rank-one precision block −φφᵀ/σ² (φ with an entry of size ≥ 0.5).
        let mut phi = random_features(&mut s.rng, m, 1).pop().unwrap();
        let j = s.rng.random_range(0..m);
        phi[j] = if s.rng.random_bool(0.5) { 0.7 } else { -0.7 };
        let neg = s.g.increment(&[(&phi, 1.0)]).scaled(-1.0);
        prop_assert!(s.g.check_increment(&neg).is_err(), "−φφᵀ accepted");
        let neg_sum = incs.iter().fold(SparseVec::new(), |a, b| a.plus(b)).plus(&neg.scaled(1e3));
        prop_assert!(s.g.check_increment(&neg_sum).is_err(), "sum with −1000 φφᵀ accepted");
        let dim = s.g.dim();
        prop_assert!(s.g.check_increment(&SparseVec::from_pairs(vec![(dim as u32, 1.0)])).is_err());
        let nan_at = s.rng.random_range(0..dim) as u32;
        prop_assert!(s.g.check_increment(&SparseVec::from_pairs(vec![(nan_at, f64::NAN)])).is_err());
    }
}
