//! Properties of the planning layer (paper, Prop. 3, Prop. 4, Theorem 1, Corollary 1):
//! the planners and messages of `fedaif::plan`, on random instances of every family.

use fedaif::family::{
    ConjugateFamily, Dirichlet, DirichletPlan, Finite, FinitePlan, Gaussian, GaussianPlan, Reading, SparseVec,
};
use fedaif::fusion::FusionRule;
use fedaif::plan::{
    Candidate, Coordinated, EpistemicMode, PlanConfig, Rollouts, exactness_errors, joint_enumeration, naive_plan,
    round_objective, sequential_commitment,
};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const EXACT: PlanConfig = PlanConfig {
    epistemic: EpistemicMode::Exact,
    pragmatic: false,
    epistemic_weight: 1.0,
};
const MEAN: PlanConfig = PlanConfig {
    epistemic: EpistemicMode::Mean,
    pragmatic: false,
    epistemic_weight: 1.0,
};
const NAIVE: PlanConfig = PlanConfig {
    epistemic: EpistemicMode::Off,
    pragmatic: false,
    epistemic_weight: 1.0,
};

/// A robot whose candidates are fixed plans with zero task value (pure information gain).
struct Fixed<P> {
    plans: Vec<P>,
}

impl<P: Clone> Rollouts<P> for Fixed<P> {
    fn candidates(&self, _eta: &[f64], _resources: &[f64]) -> Vec<Candidate<P>> {
        self.plans
            .iter()
            .enumerate()
            .map(|(k, p)| Candidate::new(k, 0.0, p.clone()))
            .collect()
    }
}

fn gaussian_instance(rng: &mut ChaCha8Rng) -> (Gaussian, Vec<f64>, Vec<Fixed<GaussianPlan>>) {
    let m = rng.random_range(2..=5);
    let fam = Gaussian::new(m, rng.random_range(0.2..1.0)).unwrap();
    let eta = fam.prior_isotropic(rng.random_range(0.5..2.0));
    let robots = rng.random_range(2..=3);
    let teams = (0..robots)
        .map(|_| Fixed {
            plans: (0..rng.random_range(2..=4))
                .map(|_| GaussianPlan {
                    features: (0..rng.random_range(1..=2))
                        .map(|_| (0..m).map(|_| rng.random_range(-1.0..1.0)).collect())
                        .collect(),
                })
                .collect(),
        })
        .collect();
    (fam, eta, teams)
}

fn finite_instance(rng: &mut ChaCha8Rng) -> (Finite, Vec<f64>, Vec<Fixed<FinitePlan>>) {
    let unknowns = rng.random_range(1..=3);
    let fam = Finite::binary(unknowns).unwrap();
    let probs: Vec<Vec<f64>> = (0..unknowns)
        .map(|_| {
            let p = rng.random_range(0.1..0.9);
            vec![1.0 - p, p]
        })
        .collect();
    let eta = fam.prior_from_probs(&probs).unwrap();
    let robots = rng.random_range(2..=3);
    let teams = (0..robots)
        .map(|_| Fixed {
            plans: (0..rng.random_range(2..=3))
                .map(|_| FinitePlan {
                    readings: (0..rng.random_range(1..=2))
                        .map(|_| Reading {
                            unknown: rng.random_range(0..unknowns) as u32,
                            accuracy: rng.random_range(0.6..0.95),
                        })
                        .collect(),
                })
                .collect(),
        })
        .collect();
    (fam, eta, teams)
}

fn dirichlet_instance(rng: &mut ChaCha8Rng) -> (Dirichlet, Vec<f64>, Vec<Fixed<DirichletPlan>>) {
    let contexts = rng.random_range(2..=4);
    let fam = Dirichlet::new((0..contexts).map(|_| rng.random_range(2..=4)).collect()).unwrap();
    let eta: Vec<f64> = (0..fam.dim()).map(|_| rng.random_range(0.2..5.0)).collect();
    let robots = rng.random_range(2..=3);
    let teams = (0..robots)
        .map(|_| Fixed {
            plans: (0..rng.random_range(2..=4))
                .map(|_| DirichletPlan {
                    visits: vec![(rng.random_range(0..contexts), rng.random_range(1..=3))],
                })
                .collect(),
        })
        .collect();
    (fam, eta, teams)
}

fn refs<P>(teams: &[Fixed<P>]) -> Vec<&dyn Rollouts<P>>
where
    P: Clone,
{
    teams.iter().map(|t| t as &dyn Rollouts<P>).collect()
}

/// Sum of credited gains along the order, and the joint gain of the committed plans.
fn chain<F: Coordinated>(fam: &F, eta: &[f64], teams: &[Fixed<F::Plan>], cfg: &PlanConfig) -> (f64, f64) {
    let order: Vec<usize> = (0..teams.len()).rev().collect();
    let plan = sequential_commitment(fam, eta, &[], &refs(teams), &order, 0, cfg);
    let credited: f64 = plan.commitments.iter().map(|c| c.gain).sum();
    let plans: Vec<F::Plan> = plan.commitments.iter().map(|c| c.candidate.plan.clone()).collect();
    (credited, fam.joint_gain(eta, &plans))
}

/// Greedy ratio: the joint gain of sequential commitment over the brute-force optimum.
fn greedy_ratio<F: Coordinated>(fam: &F, eta: &[f64], teams: &[Fixed<F::Plan>]) -> f64 {
    let order: Vec<usize> = (0..teams.len()).collect();
    let plan = sequential_commitment(fam, eta, &[], &refs(teams), &order, 0, &EXACT);
    let zero = |_: &[&Candidate<F::Plan>]| 0.0;
    let committed: Vec<&Candidate<F::Plan>> = plan.commitments.iter().map(|c| &c.candidate).collect();
    let got = round_objective(fam, eta, &committed, &zero, 1.0);
    let cands: Vec<_> = teams.iter().map(|t| t.candidates(eta, &[])).collect();
    let best = joint_enumeration(fam, eta, &cands, &zero, 1.0, 1 << 20).unwrap();
    assert!(
        got <= best.objective + 1e-12,
        "sequential {got} beats the optimum {}",
        best.objective
    );
    got / best.objective
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn chain_rule_gaussian(seed in any::<u64>()) {
        let (fam, eta, teams) = gaussian_instance(&mut ChaCha8Rng::seed_from_u64(seed));
        let (credited, joint) = chain(&fam, &eta, &teams, &EXACT);
        prop_assert!((credited - joint).abs() <= 1e-12 * joint.max(1.0), "{credited} vs {joint}");
    }

    #[test]
    fn chain_rule_finite(seed in any::<u64>()) {
        let (fam, eta, teams) = finite_instance(&mut ChaCha8Rng::seed_from_u64(seed));
        let (credited, joint) = chain(&fam, &eta, &teams, &EXACT);
        prop_assert!((credited - joint).abs() <= 1e-12, "{credited} vs {joint}");
    }

    #[test]
    fn chain_rule_dirichlet_telescopes_to_dirteam(seed in any::<u64>()) {
        let (fam, eta, teams) = dirichlet_instance(&mut ChaCha8Rng::seed_from_u64(seed));
        let order: Vec<usize> = (0..teams.len()).collect();
        let plan = sequential_commitment(&fam, &eta, &[], &refs(&teams), &order, 0, &EXACT);
        let credited: f64 = plan.commitments.iter().map(|c| c.gain).sum();
        let plans: Vec<DirichletPlan> = plan.commitments.iter().map(|c| c.candidate.plan.clone()).collect();
        let dirteam = fam.team_objective(&eta, &plans);
        prop_assert!((credited - dirteam).abs() <= 1e-12, "{credited} vs {dirteam}");
    }

    /// Theorem 1(b): the mean count increment rebuilt from the visit-count message gives
    /// the enumerated conditional novelty gain (teammates' tallies enumerated exactly).
    #[test]
    fn dirichlet_message_is_exact(seed in any::<u64>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (fam, eta, teams) = dirichlet_instance(&mut rng);
        let order: Vec<usize> = (0..teams.len()).collect();
        let plan = sequential_commitment(&fam, &eta, &[], &refs(&teams), &order, 0, &MEAN);
        let mut given: Vec<u32> = vec![0; fam.contexts()];
        for c in &plan.commitments {
            // Enumerate the predecessors' tallies context by context and average the
            // novelty gain of this robot's visits at a + c.
            let mut enumerated = 0.0;
            for &(j, visits) in &c.candidate.plan.visits {
                let column = fam.column(&eta, j);
                let m_j = column.len();
                for (tally, p) in Dirichlet::predictive_tallies(column, given[j]) {
                    let n_after: f64 = column.iter().zip(&tally).map(|(a, t)| a + f64::from(*t)).sum();
                    enumerated += p * Dirichlet::novelty_visits(m_j, n_after, f64::from(visits));
                }
            }
            prop_assert!((c.gain - enumerated).abs() <= 1e-15 * enumerated.max(1.0), "{} vs {enumerated}", c.gain);
            for &(j, visits) in &c.candidate.plan.visits {
                given[j] += visits;
            }
        }
    }

    /// The exactness metric: zero (to rounding) where Theorem 1 says the message suffices.
    #[test]
    fn exactness_errors_vanish_for_exact_messages(seed in any::<u64>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (g, eta_g, teams_g) = gaussian_instance(&mut rng);
        let order: Vec<usize> = (0..teams_g.len()).collect();
        let plan = sequential_commitment(&g, &eta_g, &[], &refs(&teams_g), &order, 0, &MEAN);
        for e in exactness_errors(&g, &eta_g, &plan) {
            prop_assert!(e <= 1e-12, "gaussian {e}");
        }
        let (f, eta_f, teams_f) = finite_instance(&mut rng);
        let order: Vec<usize> = (0..teams_f.len()).collect();
        let plan = sequential_commitment(&f, &eta_f, &[], &refs(&teams_f), &order, 0, &EXACT);
        for e in exactness_errors(&f, &eta_f, &plan) {
            prop_assert!(e <= 1e-12, "finite {e}");
        }
        // Independently of the finite-sum code: the credited gain is the increase of the
        // joint gain, I(θ; o_<i, o_i) − I(θ; o_<i).
        let mut before: Vec<FinitePlan> = Vec::new();
        for c in &plan.commitments {
            let mut with = before.clone();
            with.push(c.candidate.plan.clone());
            let increase = f.joint_gain(&eta_f, &with) - f.joint_gain(&eta_f, &before);
            prop_assert!((c.gain - increase).abs() <= 1e-12, "{} vs {increase}", c.gain);
            before = with;
        }
    }

    /// Joint enumeration and sequential commitment agree with one robot, and with n = 1
    /// both corrections vanish: CP = NP, and every fusion rule is exact fusion.
    #[test]
    fn one_robot_needs_no_correction(seed in any::<u64>()) {
        let (fam, eta, mut teams) = gaussian_instance(&mut ChaCha8Rng::seed_from_u64(seed));
        teams.truncate(1);
        let cp = sequential_commitment(&fam, &eta, &[], &refs(&teams), &[0], 0, &EXACT);
        let np = naive_plan(&fam, &eta, &[], &refs(&teams), 0, &NAIVE);
        prop_assert_eq!(cp.commitments[0].candidate.policy, np.commitments[0].candidate.policy);
        prop_assert_eq!(cp.commitments[0].gain, np.commitments[0].gain);
        let cands = vec![teams[0].candidates(&eta, &[])];
        let zero = |_: &[&Candidate<GaussianPlan>]| 0.0;
        let joint = joint_enumeration(&fam, &eta, &cands, &zero, 1.0, 1000).unwrap();
        prop_assert!((joint.objective - cp.commitments[0].gain).abs() <= 1e-12);
        let inc = fam.increment(&[(&[0.5; 5][..fam.features()], 0.3)]);
        for rule in [FusionRule::Naive, FusionRule::Exact, FusionRule::CovarianceIntersection] {
            prop_assert_eq!(rule.fuse(&eta, 1, &[&inc]), FusionRule::Exact.fuse(&eta, 1, &[&inc]));
        }
    }
}

/// Prop. 4(b) / Corollary 1: sequential commitment with exact conditional gains attains
/// at least half of the brute-force optimum on every random instance.
#[test]
fn greedy_attains_half_of_the_optimum() {
    let mut worst = f64::INFINITY;
    let (mut sum, mut count) = (0.0, 0);
    for seed in 0..300u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let ratios = [
            {
                let (f, e, t) = gaussian_instance(&mut rng);
                greedy_ratio(&f, &e, &t)
            },
            {
                let (f, e, t) = finite_instance(&mut rng);
                greedy_ratio(&f, &e, &t)
            },
            {
                let (f, e, t) = dirichlet_instance(&mut rng);
                greedy_ratio(&f, &e, &t)
            },
        ];
        for r in ratios {
            assert!(r >= 0.5, "seed {seed}: ratio {r} below the 1/2 guarantee");
            worst = worst.min(r);
            sum += r;
            count += 1;
        }
    }
    println!(
        "greedy / optimum over {count} instances: min {worst:.4}, mean {:.4}",
        sum / count as f64
    );
}

/// Theorem 1(c) through the planner: at the common prior the mean message carries no
/// epistemic information (the conditional gain equals the unconditional one), while the
/// exact finite sum gives the brute-force conditional mutual information.
#[test]
fn finite_mean_message_fails_at_the_common_prior() {
    let fam = Finite::binary(1).unwrap();
    let eta = fam.prior_uniform();
    let read = FinitePlan {
        readings: vec![Reading {
            unknown: 0,
            accuracy: 0.9,
        }],
    };
    let teams = vec![
        Fixed {
            plans: vec![read.clone()],
        },
        Fixed {
            plans: vec![read.clone()],
        },
    ];
    let unconditional = fam.gain(&eta, &read);
    let mean = sequential_commitment(&fam, &eta, &[], &refs(&teams), &[0, 1], 0, &MEAN);
    assert!((mean.commitments[1].gain - unconditional).abs() < 1e-15);
    let exact = sequential_commitment(&fam, &eta, &[], &refs(&teams), &[0, 1], 0, &EXACT);
    let hb = |p: f64| -p * p.ln() - (1.0 - p) * (1.0 - p).ln();
    let brute = hb(0.9 * 0.9 + 0.1 * 0.1) - hb(0.9);
    assert!((exact.commitments[1].gain - brute).abs() < 1e-12);
    assert!(exact.commitments[1].gain < 0.5 * unconditional);
}

/// Prop. 3: the redundancy of naive plans equals the total correlation of the planned
/// streams and is fixed by the plans and the shared belief; a fusion rule applied after
/// the plans are executed cannot remove it from the next round either.
#[test]
fn redundancy_is_total_correlation_and_fusion_does_not_remove_it() {
    let fam = Gaussian::new(3, 0.3).unwrap();
    let eta = fam.prior_isotropic(1.0);
    let phi = vec![0.9, 0.2, -0.4];
    let same = Fixed {
        plans: vec![
            GaussianPlan {
                features: vec![phi.clone()],
            },
            GaussianPlan {
                features: vec![vec![0.1, 0.1, 0.1]],
            },
        ],
    };
    let teams = [same];
    let models: Vec<&dyn Rollouts<GaussianPlan>> = vec![&teams[0], &teams[0], &teams[0]];
    let np = naive_plan(&fam, &eta, &[], &models, 0, &NAIVE);
    let plans: Vec<GaussianPlan> = np.commitments.iter().map(|c| c.candidate.plan.clone()).collect();
    let redundancy = |eta: &[f64]| plans.iter().map(|p| fam.gain(eta, p)).sum::<f64>() - fam.joint_gain(eta, &plans);
    // Total correlation from the predictive covariance S = Φ Λ⁻¹ Φᵀ + σ² I of the three
    // identical samples: Σ ½ ln S_ii − ½ ln det S, computed in closed form for rank one.
    let v = fam.predictive(&eta, &phi).unwrap().1;
    let s2 = 0.09;
    let tc = 1.5 * (v + s2).ln() - 0.5 * (s2 * s2 * (s2 + 3.0 * v)).ln();
    assert!((redundancy(&eta) - tc).abs() < 1e-12, "{} vs {tc}", redundancy(&eta));
    // Execute, fuse under each rule, and plan naively again: redundancy stays positive.
    let data: Vec<SparseVec> = (0..3).map(|k| fam.increment(&[(&phi[..], 0.1 * k as f64)])).collect();
    let refs: Vec<&SparseVec> = data.iter().collect();
    for rule in [FusionRule::Naive, FusionRule::Exact, FusionRule::CovarianceIntersection] {
        let next = rule.fuse(&eta, 3, &refs);
        let np2 = naive_plan(&fam, &next, &[], &models, 1, &NAIVE);
        let p2: Vec<GaussianPlan> = np2.commitments.iter().map(|c| c.candidate.plan.clone()).collect();
        let r2 = p2.iter().map(|p| fam.gain(&next, p)).sum::<f64>() - fam.joint_gain(&next, &p2);
        assert!(r2 > 1e-6, "{rule:?}: redundancy {r2}");
    }
}
