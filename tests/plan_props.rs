//! Properties of the planning layer (paper, Prop. 3, Prop. 4, Theorem 1, Corollary 1):
//! the planners and messages of `fedaif::plan`, on random instances of every family.

use fedaif::family::{
    ConjugateFamily, Dirichlet, DirichletPlan, Finite, FinitePlan, Gaussian, GaussianPlan, Reading, SparseVec,
};
use fedaif::fusion::FusionRule;
use fedaif::plan::{
    Candidate, Coordinated, Epistemic, EpistemicMode, PlanCodec, PlanConfig, PlanLimits, Rollouts, exactness_errors,
    joint_enumeration, naive_plan, round_objective, sequential_commitment,
};
use fedaif::wire::{self, BlockKind, BlockMeta, Encoding, Schema};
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

// ---------------------------------------------------------------- the plan codec

/// A value for an entry: mostly a point `u ∈ [0, 1)` of the kind's domain (mapped by
/// [`in_domain`]), otherwise any bit pattern or a special value, taken as is.
#[derive(Debug, Clone, Copy)]
enum CodecValue {
    Domain(f64),
    Raw(f64),
}

fn codec_value() -> impl Strategy<Value = CodecValue> {
    prop_oneof![
        8 => (0.0f64..1.0).prop_map(CodecValue::Domain),
        1 => proptest::num::f64::ANY.prop_map(CodecValue::Raw),
        1 => any::<u64>().prop_map(|b| CodecValue::Raw(f64::from_bits(b))),
        2 => proptest::sample::select(vec![
            0.0, -0.0, 0.5, 1.0, -1.0, 1.0 / 3.0, 0.25, 1.0 - 1e-9, f64::NAN, f64::INFINITY, f64::NEG_INFINITY,
            1e300, -1e300, 4_294_967_295.0, 4_294_967_296.0, f64::MIN_POSITIVE, -f64::MIN_POSITIVE,
        ])
        .prop_map(CodecValue::Raw),
    ]
}

/// Raw entries of a block (see [`in_domain`]).
#[derive(Debug, Clone)]
struct RawEntries {
    /// (index, whether it is reduced below the kind's dimension + 2, value).
    entries: Vec<(u32, bool, CodecValue)>,
    /// 0: as drawn; 1: sorted (nondecreasing); 2: sorted and deduplicated.
    order: u8,
    /// Half the cases are clean: every index in range, every value in the domain.
    clean: bool,
}

/// Entries of a block: indices mostly below `dim + 2` of the kind, sometimes any `u32`;
/// values mostly in the kind's domain, sometimes any bit pattern; mostly in the wire's
/// order (strictly increasing, or nondecreasing), sometimes not.
fn codec_entries() -> impl Strategy<Value = RawEntries> {
    (
        proptest::collection::vec(
            (
                any::<u32>(),
                prop_oneof![9 => Just(true), 1 => Just(false)],
                codec_value(),
            ),
            0..24,
        ),
        prop_oneof![1 => Just(0u8), 2 => Just(1u8), 3 => Just(2u8)],
        any::<bool>(),
    )
        .prop_map(|(entries, order, clean)| RawEntries { entries, order, clean })
}

/// The entries for a block of `kind` from the raw draw: `index_dim` is the dimension of
/// the kind's indices, `domain` maps `u ∈ [0, 1)` into the kind's values.
fn in_domain(raw: &RawEntries, index_dim: usize, domain: impl Fn(f64) -> f64) -> Vec<(u32, f64)> {
    let mut e: Vec<(u32, f64)> = raw
        .entries
        .iter()
        .map(|&(i, small, v)| {
            let i = if raw.clean {
                i % index_dim.max(1) as u32
            } else if small {
                i % (index_dim as u32 + 2)
            } else {
                i
            };
            let v = match v {
                CodecValue::Domain(u) => domain(u),
                CodecValue::Raw(_) if raw.clean => domain(0.375),
                CodecValue::Raw(x) => x,
            };
            (i, v)
        })
        .collect();
    if raw.order > 0 {
        e.sort_by_key(|x| x.0);
    }
    if raw.order > 1 {
        e.dedup_by_key(|x| x.0);
    }
    e
}

/// The default limits, or tight ones that refusals by size and support exercise.
fn codec_limits() -> impl Strategy<Value = PlanLimits> {
    prop_oneof![
        1 => Just(PlanLimits::default()),
        1 => (0usize..24, 1usize..64, 1usize..256, 1usize..512, 0u64..24).prop_map(|(e, s, t, p, v)| PlanLimits {
            max_entries: e,
            max_support: s,
            max_total_support: t,
            max_pooled_support: p,
            max_visits: v,
        }),
    ]
}

/// Whatever `decode_epistemic` accepts is accepted again in process, encodes to the
/// entries it came from, decodes back to itself (directly and through an `f64` block
/// the wire accepts), and is within `limits` by `within`.
fn codec_round_trip<F: PlanCodec>(
    family: &F,
    schema: &Schema,
    kind: BlockKind,
    entries: &[(u32, f64)],
    limits: &PlanLimits,
    within: impl Fn(&Epistemic<F::Plan>) -> Result<(), TestCaseError>,
) -> Result<Option<Epistemic<F::Plan>>, TestCaseError>
where
    F::Plan: PartialEq,
{
    let msg = match family.decode_epistemic(kind, entries.iter().copied(), limits) {
        Ok(m) => m,
        Err(e) => {
            prop_assert!(!e.cause().is_empty() && !e.to_string().is_empty());
            prop_assert!(format!("{e:?}").starts_with(e.cause()), "{e:?}");
            return Ok(None);
        }
    };
    within(&msg)?;
    prop_assert_eq!(family.check_epistemic(&msg, limits), Ok(()));
    let (mut idx, mut val) = (Vec::new(), Vec::new());
    let sent = family
        .encode_epistemic(&msg, &mut idx, &mut val)
        .expect("an accepted message encodes");
    prop_assert_eq!(sent, kind);
    let written: Vec<(u32, f64)> = idx.iter().map(|&i| u32::from(i)).zip(val.iter().copied()).collect();
    prop_assert_eq!(&written, &entries.to_vec(), "the entries in wire order");
    let again = family.decode_epistemic(kind, written.iter().copied(), limits);
    prop_assert_eq!(again.as_ref(), Ok(&msg));
    let meta = BlockMeta {
        family: family.kind(),
        kind,
        encoding: Encoding::F64,
        sender: 0,
        round: 0,
        dim: schema.dim_for(kind),
    };
    let mut buf = vec![0; wire::block_len(idx.len(), Encoding::F64)];
    wire::encode_entries_into(&mut buf, &meta, &idx, &val).expect("the wire accepts an accepted message");
    let view = wire::decode_for(&buf, schema).expect("and decodes it");
    let from_block = family.decode_block(&view, limits);
    prop_assert_eq!(from_block.as_ref(), Ok(&msg));
    Ok(Some(msg))
}

fn schema_for(family: fedaif::family::FamilyKind, param_dim: usize, contexts: usize, unknowns: usize) -> Schema {
    Schema {
        family,
        param_dim: param_dim as u32,
        contexts: contexts as u32,
        unknowns: unknowns as u32,
        resources: 3,
        team: 3,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2048))]

    /// Arbitrary entries of any kind never make the finite decoder panic; an accepted
    /// plan round-trips, and its support per unknown and in all is within the limits,
    /// as `Finite::support_size_unknown` counts it; two accepted plans that pass the
    /// pooled check are evaluated (the receiving side's debug check holds).
    #[test]
    fn finite_codec_accepts_only_what_round_trips_within_limits(
        unknowns in 1usize..6,
        hypotheses in 2usize..5,
        code in prop_oneof![1 => 1u8..=8, 2 => Just(2u8), 4 => Just(4u8)],
        raw in codec_entries(),
        other in codec_entries(),
        limits in codec_limits(),
    ) {
        let f = Finite::new(unknowns, hypotheses).unwrap();
        let schema = schema_for(fedaif::family::FamilyKind::Finite, f.dim(), 0, unknowns);
        let kind = BlockKind::from_code(code).unwrap();
        // Accuracies in [1/L, 1) (a few distinct values, so supports stay small), or
        // log-likelihood ratios.
        let min = 1.0 / hypotheses as f64;
        let accuracy = |u: f64| min + (1.0 - min) * (u * 8.0).floor() / 8.0;
        let entries = match kind {
            BlockKind::PlannedReadings => in_domain(&raw, unknowns, accuracy),
            _ => in_domain(&raw, f.dim(), |u| 4.0 * u - 2.0),
        };
        let within = |m: &Epistemic<FinitePlan>| {
            match m {
                Epistemic::Plan(p) => {
                    prop_assert!(p.readings.len() <= limits.max_entries);
                    prop_assert!(f.check_plan(p).is_ok());
                    for u in 0..unknowns as u32 {
                        let acc: Vec<f64> = p.readings.iter().filter(|r| r.unknown == u).map(|r| r.accuracy).collect();
                        prop_assert!(f.support_size_unknown(&acc) <= limits.max_support);
                    }
                    prop_assert!(f.support_size(&p.readings) <= limits.max_total_support);
                }
                Epistemic::Mean(s) => prop_assert!(s.nnz() <= f.dim() && f.check_increment(s).is_ok()),
            }
            Ok(())
        };
        let a = codec_round_trip(&f, &schema, kind, &entries, &limits, within)?;
        let other = in_domain(&other, unknowns, accuracy);
        let b = codec_round_trip(&f, &schema, BlockKind::PlannedReadings, &other, &limits, within)?;
        if let (Some(a), Some(b)) = (a, b) {
            if f.check_pooled(&[&a, &b], &limits).is_ok() {
                let eta = f.prior_logodds(0.3);
                let own = FinitePlan::new((0..unknowns as u32).map(|u| Reading::new(u, 0.8)).collect());
                let g = f.coordinated_gain(&eta, &eta, &own, &[&a, &b], EpistemicMode::Exact);
                prop_assert!(g.is_finite() && g >= -1e-12, "{g}");
            }
        }
    }

    /// The same for Dirichlet counts: accepted visits are integers within the limits.
    #[test]
    fn dirichlet_codec_accepts_only_what_round_trips_within_limits(
        outcomes in proptest::collection::vec(2usize..4, 1..6),
        code in prop_oneof![1 => 1u8..=8, 2 => Just(2u8), 4 => Just(3u8)],
        raw in codec_entries(),
        limits in codec_limits(),
    ) {
        let d = Dirichlet::new(outcomes).unwrap();
        let schema = schema_for(fedaif::family::FamilyKind::Dirichlet, d.dim(), d.contexts(), 0);
        let kind = BlockKind::from_code(code).unwrap();
        let entries = match kind {
            BlockKind::PlannedVisits => in_domain(&raw, d.contexts(), |u| (u * 6.0).floor()),
            _ => in_domain(&raw, d.dim(), |u| 3.0 * u),
        };
        codec_round_trip(&d, &schema, kind, &entries, &limits, |m| {
            match m {
                Epistemic::Plan(p) => {
                    prop_assert!(p.visits.len() <= limits.max_entries.min(d.contexts()));
                    prop_assert!(d.check_plan(p).is_ok());
                    prop_assert!(p.visits.iter().map(|v| u64::from(v.1)).sum::<u64>() <= limits.max_visits);
                }
                Epistemic::Mean(s) => {
                    prop_assert!(s.nnz() <= d.dim() && d.check_increment(s).is_ok());
                    prop_assert!(s.values().iter().sum::<f64>() <= limits.max_visits as f64);
                }
            }
            Ok(())
        })?;
    }

    /// The same for Gaussian weights: only mean increments, valid as increments.
    #[test]
    fn gaussian_codec_accepts_only_what_round_trips_within_limits(
        m in 1usize..4,
        code in prop_oneof![1 => 1u8..=8, 4 => Just(2u8)],
        raw in codec_entries(),
        limits in codec_limits(),
    ) {
        let g = Gaussian::new(m, 0.5).unwrap();
        let schema = schema_for(fedaif::family::FamilyKind::Gaussian, g.dim(), 0, 0);
        let kind = BlockKind::from_code(code).unwrap();
        // Nonnegative values: a diagonal precision increment is positive semidefinite.
        let entries = in_domain(&raw, g.dim(), |u| 2.0 * u);
        codec_round_trip(&g, &schema, kind, &entries, &limits, |msg| {
            match msg {
                Epistemic::Mean(s) => prop_assert!(s.nnz() <= g.dim() && g.check_increment(s).is_ok()),
                Epistemic::Plan(_) => prop_assert!(false, "a Gaussian plan was accepted"),
            }
            Ok(())
        })?;
    }
}
