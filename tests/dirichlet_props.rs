//! Property tests of the Dirichlet family against the paper's Lemma 1, Theorem 1(b),
//! eq. (cebound), eq. (dirteam) and Prop. 1-2 (exact fusion, properness).
use fedaif::family::dirichlet::dirichlet_kl;
use fedaif::family::{ConjugateFamily, Dirichlet, DirichletPlan, FamilyError, SparseVec, gain_after_mean};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use statrs::function::gamma::{digamma, ln_gamma};

const EPS: f64 = f64::EPSILON;

/// One column of counts: M in 2..=5, counts in (0.05, 50).
fn column() -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(0.05f64..50.0, 2..=5)
}

/// A family of J in 1..=5 contexts and a proper parameter for it.
fn family() -> impl Strategy<Value = (Dirichlet, Vec<f64>)> {
    prop::collection::vec(column(), 1..=5).prop_map(|cols| {
        let d = Dirichlet::new(cols.iter().map(Vec::len).collect()).unwrap();
        (d, cols.concat())
    })
}

/// A plan of 1..=3 (context, visits) entries over `contexts` contexts.
fn plan(contexts: usize) -> impl Strategy<Value = DirichletPlan> {
    prop::collection::vec((0..contexts, 0u32..=5), 1..=3).prop_map(|visits| DirichletPlan { visits })
}

fn family_and_plans(
    k: std::ops::RangeInclusive<usize>,
) -> impl Strategy<Value = (Dirichlet, Vec<f64>, Vec<DirichletPlan>)> {
    family().prop_flat_map(move |(d, eta)| {
        let j = d.contexts();
        (Just(d), Just(eta), prop::collection::vec(plan(j), k.clone()))
    })
}

fn with_column(d: &Dirichlet, eta: &[f64], j: usize, col: &[f64]) -> Vec<f64> {
    let mut e = eta.to_vec();
    let start = d.index(j, 0);
    e[start..start + col.len()].copy_from_slice(col);
    e
}

fn plus_e(a: &[f64], m: usize) -> Vec<f64> {
    let mut b = a.to_vec();
    b[m] += 1.0;
    b
}

/// Neumaier-compensated sum, so that the test's own summation adds no rounding.
#[derive(Default)]
struct Sum {
    s: f64,
    c: f64,
}

impl Sum {
    fn add(&mut self, x: f64) {
        let t = self.s + x;
        self.c += if self.s.abs() >= x.abs() {
            (self.s - t) + x
        } else {
            (x - t) + self.s
        };
        self.s = t;
    }
    fn value(&self) -> f64 {
        self.s + self.c
    }
}

/// Errors of the Theorem 1(b) identity on one instance.
struct Thm1b {
    /// `|E_c[gain at a + c] − conditional_gain|`.
    err: f64,
    /// `conditional_gain`, the gain under the anticipated belief.
    value: f64,
    /// `|Σ_c P(c) − 1|`, the enumerator's normalization rounding.
    norm: f64,
    /// `|E_c[gain at a + c] − value · Σ_c P(c)|`: the identity without the normalization.
    beyond: f64,
}

/// Theorem 1(b) on one instance: teammates visit context `j` `n1 + n2` times, the robot
/// `m` times; average the robot's novelty gain at `a + c` over the enumerated tallies `c`.
fn thm1b_check(d: &Dirichlet, eta: &[f64], j: usize, n1: u32, n2: u32, m: u32) -> Thm1b {
    let a = d.column(eta, j).to_vec();
    let big_n: f64 = a.iter().sum();
    let n = n1 + n2;
    let given = [DirichletPlan::single(j, n1), DirichletPlan::single(j, n2)];
    let own = DirichletPlan::single(j, m);
    let tallies = Dirichlet::predictive_tallies(&a, n);
    // C(n + M − 1, M − 1) distinct tallies.
    let count = (1..a.len() as u64).fold(1u64, |acc, i| acc * (u64::from(n) + i) / i);
    assert_eq!(tallies.len() as u64, count);
    let (mut total_p, mut expected) = (Sum::default(), Sum::default());
    let mut mean_c: Vec<Sum> = a.iter().map(|_| Sum::default()).collect();
    for (k, (c, p)) in tallies.iter().enumerate() {
        assert_eq!(c.iter().sum::<u32>(), n);
        assert!(k == 0 || tallies[k - 1].0 < *c, "tallies not distinct and ordered");
        assert!(*p > 0.0 && *p <= 1.0);
        total_p.add(*p);
        for (mc, &cm) in mean_c.iter_mut().zip(c) {
            mc.add(p * f64::from(cm));
        }
        let col: Vec<f64> = a.iter().zip(c).map(|(&am, &cm)| am + f64::from(cm)).collect();
        expected.add(p * d.gain(&with_column(d, eta, j, &col), &own));
    }
    let (total_p, expected) = (total_p.value(), expected.value());
    assert!((total_p - 1.0).abs() <= 64.0 * EPS, "Σ P(c) = {total_p}");
    for (mc, &am) in mean_c.iter().zip(&a) {
        let want = f64::from(n) * am / big_n;
        assert!(
            (mc.value() - want).abs() <= 1e-13 * want.max(1.0),
            "E[c] = {}, n a/N = {want}",
            mc.value()
        );
    }
    let cond = d.conditional_gain(eta, &own, &given);
    let via_mean = gain_after_mean(d, eta, &own, &given);
    assert!(
        (cond - via_mean).abs() <= 1e-12 * cond.abs().max(1.0),
        "{cond} vs {via_mean}"
    );
    Thm1b {
        err: (expected - cond).abs(),
        value: cond,
        norm: (total_p - 1.0).abs(),
        beyond: (expected - cond * total_p).abs(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Lemma 1(i): digamma form = KL form, W closed form = KL, second-order weights sum.
    #[test]
    fn lemma1_i_forms_agree((d, eta) in family()) {
        for j in 0..d.contexts() {
            let a = d.column(&eta, j);
            let big_n: f64 = a.iter().sum();
            let mm = a.len() as f64;
            let kl_form: f64 = (0..a.len()).map(|m| a[m] / big_n * dirichlet_kl(&plus_e(a, m), a)).sum();
            let exact = d.exact_gain_one(&eta, j);
            prop_assert!((exact - kl_form).abs() <= 1e-12, "exact {} vs KL form {}", exact, kl_form);
            for m in 0..a.len() {
                let w = d.outcome_gain(&eta, j, m);
                let kl = dirichlet_kl(&plus_e(a, m), a);
                prop_assert!((w - kl).abs() <= 1e-12, "W {} vs KL {}", w, kl);
            }
            let second: f64 = a.iter().map(|&am| am / big_n * 0.5 * (1.0 / am - 1.0 / big_n)).sum();
            let novelty = (mm - 1.0) / (2.0 * big_n);
            prop_assert!((second - novelty).abs() <= 1e-12 * novelty);
            prop_assert!((d.novelty_one(&eta, j) - novelty).abs() <= 1e-12 * novelty);
        }
    }

    /// Lemma 1(ii), eq. (novbound).
    #[test]
    fn lemma1_ii_novbound((d, eta) in family()) {
        for j in 0..d.contexts() {
            let a = d.column(&eta, j);
            let big_n: f64 = a.iter().sum();
            let upper = d.novelty_one(&eta, j);
            let lower = upper - a.iter().map(|&am| 1.0 / am).sum::<f64>() / (12.0 * big_n);
            let exact = d.exact_gain_one(&eta, j);
            prop_assert!(lower - 1e-15 <= exact && exact <= upper + 1e-15, "{} <= {} <= {}", lower, exact, upper);
        }
    }

    /// Telescoping: Σ_{k<m} (M−1)/(2(N+k)) = ½(M−1)[ψ(N+m) − ψ(N)] = novelty_visits, on
    /// both evaluation paths (harmonic sum for m ≤ 64, digamma beyond and for fractional m).
    #[test]
    fn telescoping(a in column(), m in 0u32..=100) {
        let big_n: f64 = a.iter().sum();
        let mm = a.len();
        let half = 0.5 * (mm as f64 - 1.0);
        let sum: f64 = (0..m).map(|k| (mm as f64 - 1.0) / (2.0 * (big_n + f64::from(k)))).sum();
        let psi = half * (digamma(big_n + f64::from(m)) - digamma(big_n));
        let closed = Dirichlet::novelty_visits(mm, big_n, f64::from(m));
        prop_assert!((sum - closed).abs() <= 1e-12 * sum.abs(), "{} vs {}", sum, closed);
        prop_assert!((psi - closed).abs() <= 1e-12 * sum.abs(), "{} vs {}", psi, closed);
        // Fractional visits (a mean visit count): ψ(N+m+½) − ψ(N) = ψ(N+½) − ψ(N) + Σ_k 1/(N+½+k).
        let frac = Dirichlet::novelty_visits(mm, big_n, f64::from(m) + 0.5);
        let head = Dirichlet::novelty_visits(mm, big_n, 0.5);
        let tail = Dirichlet::novelty_visits(mm, big_n + 0.5, f64::from(m));
        prop_assert!((frac - head - tail).abs() <= 1e-12 * frac.abs(), "{} vs {}", frac, head + tail);
    }

    /// Theorem 1(b), exactness: averaging the novelty gain of own visits over the
    /// teammates' Dirichlet-multinomial tallies equals the gain at the mean increment.
    #[test]
    fn thm1b_exact_under_mean_increment(
        (d, eta, j) in family().prop_flat_map(|(d, eta)| { let c = d.contexts(); (Just(d), Just(eta), 0..c) }),
        n1 in 0u32..=3, n2 in 0u32..=3, m in 1u32..=6,
    ) {
        // In exact arithmetic E_c[gain] = value · Σ_c P(c) = value. The enumerator's
        // normalization rounding |Σ P − 1| is ≤ 64 ε (asserted in the check); the rest,
        // the gain at a + c against the gain at a + mean increment, is ≤ 4 ε of the value.
        let r = thm1b_check(&d, &eta, j, n1, n2, m);
        prop_assert!(r.beyond <= 4.0 * EPS * r.value, "{} ε of the value {}", r.beyond / (EPS * r.value), r.value);
        prop_assert!(r.err <= (r.norm + 4.0 * EPS) * r.value);
        if r.value <= 4.0 {
            prop_assert!(r.err <= 1e-15, "error {} at value {}", r.err, r.value);
        }
    }

    /// Theorem 1(b), bound vs exact MI of one further own observation.
    #[test]
    fn thm1b_bound_vs_exact_mi(
        (d, eta, j) in family().prop_flat_map(|(d, eta)| { let c = d.contexts(); (Just(d), Just(eta), 0..c) }),
        n in 0u32..=6,
    ) {
        let a = d.column(&eta, j).to_vec();
        let big_n: f64 = a.iter().sum();
        let mut averaged = 0.0;
        for (c, p) in Dirichlet::predictive_tallies(&a, n) {
            let col: Vec<f64> = a.iter().zip(&c).map(|(&am, &cm)| am + f64::from(cm)).collect();
            averaged += p * d.exact_gain_one(&with_column(&d, &eta, j, &col), j);
        }
        let x = big_n + f64::from(n);
        let novelty = (a.len() as f64 - 1.0) / (2.0 * x);
        let lower = novelty - a.iter().map(|&am| 1.0 / am).sum::<f64>() / (12.0 * x);
        prop_assert!(lower - 1e-15 <= averaged && averaged <= novelty + 1e-15, "{} <= {} <= {}", lower, averaged, novelty);
        // The anticipated-belief gain of one own observation is that novelty.
        let given = [DirichletPlan::single(j, n)];
        let cond = d.conditional_gain(&eta, &DirichletPlan::single(j, 1), &given);
        prop_assert!((cond - novelty).abs() <= 1e-12 * novelty);
    }

    /// eq. (cebound) for random visit counts.
    #[test]
    fn cebound(a in column(), weights in prop::collection::vec(0.0f64..1.0, 2..=11)) {
        let total_w: f64 = weights.iter().sum();
        prop_assume!(total_w > 1e-3);
        let big_n: f64 = a.iter().sum();
        let mm = a.len() as f64;
        let g = |n: f64| (mm - 1.0) / (2.0 * (big_n + n));
        let pmf: Vec<f64> = weights.iter().map(|w| w / total_w).collect();
        let mean: f64 = pmf.iter().enumerate().map(|(n, p)| p * n as f64).sum();
        let var: f64 = pmf.iter().enumerate().map(|(n, p)| p * (n as f64 - mean).powi(2)).sum();
        let eg: f64 = pmf.iter().enumerate().map(|(n, p)| p * g(n as f64)).sum();
        let gap = eg - g(mean);
        let slack = 8.0 * EPS * g(0.0);
        prop_assert!(gap >= -slack, "Jensen gap {}", gap);
        prop_assert!(gap <= (mm - 1.0) * var / (2.0 * big_n.powi(3)) + slack, "gap {} var {}", gap, var);
    }

    /// Chain rule: conditional gains along the order telescope to eq. (dirteam); the
    /// conditional gain is the gain under the anticipated belief.
    #[test]
    fn chain_rule((d, eta, plans) in family_and_plans(2..=4)) {
        let mut sum = 0.0;
        for i in 0..plans.len() {
            let c = d.conditional_gain(&eta, &plans[i], &plans[..i]);
            let via_mean = gain_after_mean(&d, &eta, &plans[i], &plans[..i]);
            prop_assert!((c - via_mean).abs() <= 1e-12 * c.abs().max(1.0), "{} vs {}", c, via_mean);
            sum += c;
        }
        let joint = d.team_objective(&eta, &plans);
        prop_assert!((sum - joint).abs() <= 1e-12 * joint.abs().max(1.0), "{} vs {}", sum, joint);
        prop_assert_eq!(d.joint_gain(&eta, &plans), joint);
        // Closed form of eq. (dirteam), visits merged by hand.
        let mut n = vec![0u32; d.contexts()];
        for p in &plans {
            for &(j, v) in &p.visits {
                n[j] += v;
            }
        }
        let by_hand: f64 = (0..d.contexts())
            .map(|j| 0.5 * (d.outcomes(j) as f64 - 1.0) * (digamma(d.total(&eta, j) + f64::from(n[j])) - digamma(d.total(&eta, j))))
            .sum();
        prop_assert!((by_hand - joint).abs() <= 1e-12 * joint.abs().max(1.0));
    }

    /// eq. (dirteam) is monotone and submodular over a ground set of plans.
    #[test]
    fn team_objective_monotone_submodular((d, eta, ground) in family_and_plans(3..=5)) {
        let k = ground.len();
        let f = |mask: usize| {
            let sel: Vec<DirichletPlan> = (0..k).filter(|i| mask >> i & 1 == 1).map(|i| ground[i].clone()).collect();
            d.team_objective(&eta, &sel)
        };
        let values: Vec<f64> = (0..1usize << k).map(f).collect();
        let tol = 1e-12;
        for t in 0..1usize << k {
            for p in (0..k).filter(|p| t >> p & 1 == 0) {
                let gain_t = values[t | 1 << p] - values[t];
                prop_assert!(gain_t >= -tol, "not monotone");
                // every subset s of t
                let mut s = t;
                loop {
                    let gain_s = values[s | 1 << p] - values[s];
                    prop_assert!(gain_t <= gain_s + tol, "not submodular: {} > {}", gain_t, gain_s);
                    if s == 0 { break; }
                    s = (s - 1) & t;
                }
            }
        }
    }

    /// Fusion (Prop. 1, 2): adding the tallies of any partition equals the pooled tally,
    /// pseudo-counts are conserved, every subset is proper; naive fusion is not.
    #[test]
    fn fusion_exact_and_conserving(
        (d, _eta, obs) in family().prop_flat_map(|(d, eta)| {
            let outs: Vec<usize> = (0..d.contexts()).map(|j| d.outcomes(j)).collect();
            let ob = (0..d.contexts()).prop_flat_map(move |j| (Just(j), 0..outs[j]));
            (Just(d), Just(eta), prop::collection::vec(ob, 0..40))
        }),
        robots in 1usize..=4,
        owner_seed in any::<u64>(),
        a0 in prop::sample::select(vec![0.25, 0.5, 1.0, 2.0]),
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(owner_seed);
        let mut parts: Vec<Vec<(usize, usize)>> = vec![Vec::new(); robots];
        for &o in &obs {
            parts[rng.random_range(0..robots)].push(o);
        }
        let prior = d.prior(a0);
        let tallies: Vec<SparseVec> = parts.iter().map(|p| d.tally(p)).collect();
        for t in &tallies {
            prop_assert!(d.check_increment(t).is_ok());
            prop_assert!(t.values().iter().all(|&v| v >= 0.0 && v == v.trunc()));
        }
        let mut fused = prior.clone();
        for t in &tallies {
            t.add_to(&mut fused, 1.0);
        }
        let mut pooled = prior.clone();
        d.tally(&obs).add_to(&mut pooled, 1.0);
        prop_assert_eq!(&fused, &pooled);
        let prior_total: f64 = prior.iter().sum();
        prop_assert_eq!(fused.iter().sum::<f64>(), prior_total + obs.len() as f64);
        for j in 0..d.contexts() {
            let visits = obs.iter().filter(|o| o.0 == j).count() as f64;
            prop_assert_eq!(d.total(&fused, j), d.outcomes(j) as f64 * a0 + visits);
        }
        for subset in 0..1usize << robots {
            let mut b = prior.clone();
            for (i, t) in tallies.iter().enumerate() {
                if subset >> i & 1 == 1 {
                    t.add_to(&mut b, 1.0);
                }
            }
            prop_assert!(d.is_proper(&b));
        }
        // Naive fusion: each local posterior contains the prior once.
        let mut naive = vec![0.0; d.dim()];
        for t in &tallies {
            for (x, &p) in naive.iter_mut().zip(&prior) {
                *x += p;
            }
            t.add_to(&mut naive, 1.0);
        }
        prop_assert_eq!(naive.iter().sum::<f64>(), robots as f64 * prior_total + obs.len() as f64);
    }

    /// KL: zero on the diagonal, nonnegative, Beta hand formula, sum over contexts.
    #[test]
    fn kl_properties((d, p) in family(), q_seed in any::<u64>(), ab in prop::collection::vec(0.05f64..50.0, 4)) {
        let mut rng = ChaCha8Rng::seed_from_u64(q_seed);
        let q: Vec<f64> = (0..d.dim()).map(|_| rng.random_range(0.05..50.0)).collect();
        let mut sum = 0.0;
        for j in 0..d.contexts() {
            let (pj, qj) = (d.column(&p, j), d.column(&q, j));
            prop_assert!(dirichlet_kl(pj, pj).abs() <= 1e-12);
            let kl = dirichlet_kl(pj, qj);
            prop_assert!(kl >= -1e-12, "KL {}", kl);
            sum += kl;
        }
        prop_assert!((d.kl(&p, &q) - sum).abs() <= 1e-12 * sum.max(1.0));
        prop_assert!(d.kl(&p, &p).abs() <= 1e-11);
        let (a1, b1, a2, b2) = (ab[0], ab[1], ab[2], ab[3]);
        let ln_beta = |a: f64, b: f64| ln_gamma(a) + ln_gamma(b) - ln_gamma(a + b);
        let hand = ln_beta(a2, b2) - ln_beta(a1, b1)
            + (a1 - a2) * digamma(a1)
            + (b1 - b2) * digamma(b1)
            + (a2 - a1 + b2 - b1) * digamma(a1 + b1);
        let kl = dirichlet_kl(&[a1, b1], &[a2, b2]);
        prop_assert!((kl - hand).abs() <= 1e-12 * hand.abs().max(1.0), "{} vs {}", kl, hand);
    }
}

/// `ln σ(z) = −ln(1 + e^{−z})`, stable for every `z`.
fn ln_sigmoid(z: f64) -> f64 {
    if z > 0.0 {
        -(-z).exp().ln_1p()
    } else {
        z - z.exp().ln_1p()
    }
}

/// Beta KL against a tanh-sinh quadrature of `∫ p ln(p/q)`, endpoint singularities included.
#[test]
fn beta_kl_matches_quadrature() {
    let cases = [
        (2.0, 3.0, 1.5, 1.5),
        (4.5, 2.0, 3.0, 6.0),
        (1.5, 1.5, 2.0, 2.0),
        (10.0, 7.0, 3.0, 4.0),
        (0.5, 0.7, 1.2, 3.0),
        (0.2, 5.0, 0.9, 0.9),
    ];
    for (a1, b1, a2, b2) in cases {
        let ln_b = |a: f64, b: f64| ln_gamma(a) + ln_gamma(b) - ln_gamma(a + b);
        // x = σ(2u), u = (π/2) sinh t, dx/dt = π cosh t · x (1 − x).
        let h = 1.0 / 256.0;
        let mut quad = 0.0;
        for k in -1536i32..=1536 {
            let t = f64::from(k) * h;
            let u = std::f64::consts::FRAC_PI_2 * t.sinh();
            let (lx, l1x) = (ln_sigmoid(2.0 * u), ln_sigmoid(-2.0 * u));
            let lp = (a1 - 1.0) * lx + (b1 - 1.0) * l1x - ln_b(a1, b1);
            let lq = (a2 - 1.0) * lx + (b2 - 1.0) * l1x - ln_b(a2, b2);
            let w = (lp + lx + l1x).exp() * std::f64::consts::PI * t.cosh();
            if w.is_finite() && w > 0.0 {
                quad += h * w * (lp - lq);
            }
        }
        let kl = dirichlet_kl(&[a1, b1], &[a2, b2]);
        assert!((kl - quad).abs() < 1e-12 * kl.max(1.0), "KL {kl} vs quadrature {quad}");
    }
}

/// `check_increment` and `is_proper` reject what they must.
#[test]
fn rejects_bad_increments_and_beliefs() {
    let d = Dirichlet::new(vec![2, 3]).unwrap();
    let neg = SparseVec::from_pairs(vec![(1, 2.0), (3, -1.0)]);
    assert!(matches!(
        d.check_increment(&neg),
        Err(FamilyError::NegativeCount { index: 3, .. })
    ));
    let oob = SparseVec::from_pairs(vec![(5, 1.0)]);
    assert!(matches!(
        d.check_increment(&oob),
        Err(FamilyError::IndexOutOfRange { index: 5, dim: 5 })
    ));
    let nan = SparseVec::from_pairs(vec![(0, f64::NAN)]);
    assert!(matches!(
        d.check_increment(&nan),
        Err(FamilyError::NonFinite { index: 0, .. })
    ));
    let inf = SparseVec::from_pairs(vec![(0, f64::INFINITY)]);
    assert!(matches!(d.check_increment(&inf), Err(FamilyError::NonFinite { .. })));
    assert!(
        d.check_increment(&SparseVec::from_pairs(vec![(0, 0.0), (4, 3.0)]))
            .is_ok()
    );
    assert!(d.check_increment(&SparseVec::new()).is_ok());
    let good = vec![1.0, 0.5, 2.0, 3.0, 0.1];
    assert!(d.is_proper(&good));
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let mut b = good.clone();
        b[2] = bad;
        assert!(!d.is_proper(&b), "{bad} accepted");
    }
    assert!(!d.is_proper(&good[..4]));
    assert!(!d.is_proper(&[good.clone(), vec![1.0]].concat()));
}

/// The mean increment keeps the predictive mean and adds the planned visits to N_j.
#[test]
fn mean_increment_keeps_predictive() {
    let d = Dirichlet::new(vec![3, 2]).unwrap();
    let eta = vec![0.3, 1.7, 4.0, 2.5, 0.5];
    let plan = DirichletPlan {
        visits: vec![(0, 4), (1, 2), (0, 1)],
    };
    let mut ant = eta.clone();
    d.mean_increment(&eta, &plan).add_to(&mut ant, 1.0);
    for (j, n) in [(0usize, 5.0), (1, 2.0)] {
        let (before, after) = (d.total(&eta, j), d.total(&ant, j));
        assert!((after - before - n).abs() < 1e-13);
        for (x, y) in d.column(&eta, j).iter().zip(d.column(&ant, j)) {
            assert!((x / before - y / after).abs() < 1e-15);
        }
    }
}

/// Observed worst cases over many random instances (printed with `--nocapture`): the
/// Theorem 1(b) identity, in units of ε·value and absolute; Σ P(c) − 1; and the
/// Lemma 1(i) digamma form against the ln Γ KL form.
#[test]
fn observed_max_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(20240611);
    let (mut max_abs, mut max_rel, mut max_beyond, mut max_norm) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let (mut max_value, mut max_lemma) = (0.0f64, 0.0f64);
    for _ in 0..3000 {
        let m_out = rng.random_range(2..=5);
        // Small columns too, so that values reach O(1).
        let hi = if rng.random_bool(0.5) { 50.0 } else { 1.0 };
        let col: Vec<f64> = (0..m_out).map(|_| rng.random_range(0.05..hi)).collect();
        let d = Dirichlet::new(vec![m_out]).unwrap();
        let (n1, n2, m) = (
            rng.random_range(0..=3),
            rng.random_range(0..=3),
            rng.random_range(1..=6),
        );
        let r = thm1b_check(&d, &col, 0, n1, n2, m);
        max_abs = max_abs.max(r.err);
        max_rel = max_rel.max(r.err / (EPS * r.value));
        max_beyond = max_beyond.max(r.beyond / (EPS * r.value));
        max_norm = max_norm.max(r.norm);
        max_value = max_value.max(r.value);
        let big_n: f64 = col.iter().sum();
        let kl_form: f64 = (0..m_out)
            .map(|k| col[k] / big_n * dirichlet_kl(&plus_e(&col, k), &col))
            .sum();
        max_lemma = max_lemma.max((kl_form - d.exact_gain_one(&col, 0)).abs());
    }
    eprintln!(
        "Thm 1(b): max |E_c[gain] - conditional_gain| = {max_abs:.3e} ({max_rel:.2} eps x value; values up to \
         {max_value:.2}); max |E_c[gain] - value x sum P| = {max_beyond:.2} eps x value; max |sum P - 1| = \
         {max_norm:.3e} ({:.2} eps); Lemma 1(i) digamma vs KL form: {max_lemma:.3e}",
        max_norm / EPS
    );
    assert!(max_beyond <= 4.0 && max_abs <= 1e-15 && max_norm <= 64.0 * EPS && max_lemma <= 1e-13);
}
