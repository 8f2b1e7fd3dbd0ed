//! Monitoring (paper, Sec. 8.3): CF-CP against a separate, straightforward sequential
//! greedy conditional mutual information planner in covariance form with shared planned
//! sample locations (Singh et al. 2007); Theorem 1(a) on every committed plan; exact
//! fusion against the centralized posterior.
//!
//! The reference shares only the geometry with the library (waypoints, the sample
//! locations of a leg, the feature map): it keeps the covariance `Σ` of the weights,
//! conditions it on samples by Kalman updates, and scores a leg by
//! `½ ln det(I + σ⁻² Φ Σ Φᵀ) − c · length`, the first maximum in waypoint order.

use fedaif::experiment::{Arm, Planning};
use fedaif::plan::{Rollouts, exactness_errors, sequential_commitment};
use fedaif::round::{RoundTrace, run_trial_traced};
use fedaif::testbed::monitoring::codec::{Action, State};
use fedaif::testbed::monitoring::{Explorer, Monitoring, MonitoringConfig, dist, leg_samples};
use fedaif::testbed::{RobotModel, Testbed};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

/// Condition `sigma` on a sample with features `phi` and noise variance `s2`.
fn kalman(sigma: &mut DMatrix<f64>, phi: &[f64], s2: f64) {
    let p = DVector::from_column_slice(phi);
    let sp = &*sigma * &p;
    let denom = s2 + p.dot(&sp);
    *sigma -= &sp * sp.transpose() / denom;
}

/// `½ ln det(I + σ⁻² Φ Σ Φᵀ)` of the samples `phis`.
fn mutual_information(sigma: &DMatrix<f64>, phis: &[Vec<f64>], s2: f64) -> f64 {
    if phis.is_empty() {
        return 0.0;
    }
    let k = phis.len();
    let m = sigma.nrows();
    let phi = DMatrix::from_fn(k, m, |r, c| phis[r][c]);
    let mut a = &phi * sigma * phi.transpose() / s2;
    for i in 0..k {
        a[(i, i)] += 1.0;
    }
    0.5 * a.cholesky().expect("I + PSD is positive definite").ln_determinant()
}

/// What the reference decides at one commitment: its best waypoint and every waypoint
/// whose score is within `1e-9` (relative) of the best (floating-point ties).
struct Choice {
    best: usize,
    ties: Vec<usize>,
    /// Each candidate's reference score.
    scores: Vec<(usize, f64)>,
}

/// The reference's choice for a robot at `state` under covariance `sigma`.
fn reference_choice(cfg: &MonitoringConfig, sigma: &DMatrix<f64>, state: State) -> (Choice, Vec<Vec<f64>>) {
    let s2 = cfg.noise_sd * cfg.noise_sd;
    let from = cfg.waypoint(state.waypoint);
    let mut scored: Vec<(usize, f64, Vec<Vec<f64>>)> = Vec::new();
    for w in 0..cfg.waypoint_count() {
        let len = dist(from, cfg.waypoint(w));
        if w == state.waypoint || len > cfg.budget - state.travelled {
            continue;
        }
        let phis: Vec<Vec<f64>> = leg_samples(from, cfg.waypoint(w), state.travelled, cfg.spacing)
            .into_iter()
            .map(|x| cfg.features_at(x))
            .collect();
        let score = mutual_information(sigma, &phis, s2) - cfg.travel_cost * len;
        scored.push((w, score, phis));
    }
    assert!(!scored.is_empty(), "an active robot reaches a waypoint");
    let mut best = 0;
    for k in 1..scored.len() {
        if scored[k].1 > scored[best].1 {
            best = k;
        }
    }
    let top = scored[best].1;
    let ties = scored
        .iter()
        .filter(|s| top - s.1 <= 1e-9 * top.abs().max(1.0))
        .map(|s| s.0)
        .collect();
    (
        Choice {
            best: scored[best].0,
            ties,
            scores: scored.iter().map(|s| (s.0, s.1)).collect(),
        },
        scored.swap_remove(best).2,
    )
}

/// Replay a CF-CP trial: the reference's choices against the recorded commitments, and
/// Theorem 1(a) on every committed plan. Returns (commitments, exact agreements, ties
/// followed, largest relative exactness error, largest relative score gap of a tie
/// followed).
fn check_trial(cfg: &MonitoringConfig, seed: u64, trial: u64) -> (usize, usize, usize, f64, f64) {
    let arm = Arm::parse("CF-CP", None).unwrap();
    let Planning::Coordinated(plan_cfg) = arm.planning else {
        unreachable!("CF-CP coordinates")
    };
    let mut rounds: Vec<RoundTrace<Action>> = Vec::new();
    run_trial_traced::<Monitoring>(cfg, seed, trial, &arm, &mut |r| rounds.push(r.clone()));
    let family = Monitoring::family(cfg);
    let s2 = cfg.noise_sd * cfg.noise_sd;
    let m = cfg.features();
    let mut sigma = DMatrix::identity(m, m) / cfg.prior_precision;
    let mut states: Vec<State> = cfg
        .starts(seed, trial)
        .into_iter()
        .map(|waypoint| State {
            waypoint,
            travelled: 0.0,
        })
        .collect();
    let mut eta = Monitoring::prior(cfg);
    let (mut total, mut exact, mut tied, mut worst, mut gap) = (0, 0, 0, 0.0f64, 0.0f64);
    for r in &rounds {
        // The reference, in the recorded commitment order.
        let mut cond = sigma.clone();
        for &(robot, policy) in &r.commitments {
            let (choice, _) = reference_choice(cfg, &cond, states[robot]);
            total += 1;
            if choice.best == policy {
                exact += 1;
            } else {
                assert!(
                    choice.ties.contains(&policy),
                    "seed {seed} trial {trial} round {} robot {robot}: CF-CP chose {policy}, the reference {} (ties {:?})",
                    r.round,
                    choice.best,
                    choice.ties
                );
                tied += 1;
                let score = |w: usize| choice.scores.iter().find(|s| s.0 == w).map(|s| s.1).unwrap();
                let top = score(choice.best);
                gap = gap.max((top - score(policy)) / top.abs().max(1.0));
            }
            // Share the committed plan's planned sample locations.
            let from = cfg.waypoint(states[robot].waypoint);
            for x in leg_samples(from, cfg.waypoint(policy), states[robot].travelled, cfg.spacing) {
                kalman(&mut cond, &cfg.features_at(x), s2);
            }
        }
        // Theorem 1(a): replay the sequential commitment and compare each credited gain
        // with the conditional gain computed from the predecessors' plans themselves.
        let models: Vec<Explorer> = states.iter().map(|s| Explorer::new(cfg, *s)).collect();
        let rollouts: Vec<_> = models
            .iter()
            .map(|md| move |e: &[f64], rho: &[f64]| md.candidates(r.round, e, rho))
            .collect();
        let dyns: Vec<&dyn Rollouts<_>> = rollouts.iter().map(|f| f as &dyn Rollouts<_>).collect();
        let plan = sequential_commitment(&family, &eta, &[], &dyns, &r.order, r.round, &plan_cfg);
        let replayed: Vec<(usize, usize)> = plan.commitments.iter().map(|c| (c.robot, c.candidate.policy)).collect();
        assert_eq!(replayed, r.commitments, "seed {seed} trial {trial} round {}", r.round);
        for (c, err) in plan.commitments.iter().zip(exactness_errors(&family, &eta, &plan)) {
            let rel = err / c.gain.abs().max(f64::MIN_POSITIVE);
            assert!(
                err <= 1e-12 * c.gain.abs() || err == 0.0,
                "Theorem 1(a), seed {seed} trial {trial} round {}: error {err} on gain {}",
                r.round,
                c.gain
            );
            worst = worst.max(if err == 0.0 { 0.0 } else { rel });
        }
        // Advance: the realized samples are at the planned locations.
        for (i, _, a) in &r.actions {
            let st = states[*i];
            let (from, to) = (cfg.waypoint(st.waypoint), cfg.waypoint(a.waypoint));
            for x in leg_samples(from, to, st.travelled, cfg.spacing) {
                kalman(&mut sigma, &cfg.features_at(x), s2);
            }
            states[*i] = State {
                waypoint: a.waypoint,
                travelled: st.travelled + dist(from, to),
            };
        }
        eta.clone_from(&r.eta[0]);
    }
    (total, exact, tied, worst, gap)
}

/// Every trial of the experiment's default seed (1) and size (100 trials) on the paper's
/// synthetic instance: CF-CP commits to the reference's waypoint at every commitment
/// (or to one tied with it at 1e-9), and Theorem 1(a) holds at 1e-12 relative.
#[test]
fn cf_cp_selects_the_plans_of_sequential_greedy_cmi_on_every_seed() {
    let cfg = MonitoringConfig::synthetic(3);
    let (mut total, mut exact, mut tied) = (0, 0, 0);
    let (mut worst, mut gap) = (0.0f64, 0.0f64);
    for trial in 0..100 {
        let (t, e, ti, w, g) = check_trial(&cfg, 1, trial);
        total += t;
        exact += e;
        tied += ti;
        worst = worst.max(w);
        gap = gap.max(g);
    }
    eprintln!(
        "{total} commitments, {exact} identical, {tied} ties followed (largest relative score gap {gap:e}), \
         worst relative exactness error {worst:e}"
    );
    // Every robot commits at least once per trial.
    assert!(total >= 100 * 3, "{total} commitments");
}

/// The same on the Intel field (fitted lengthscale and precision), a few trials.
#[test]
fn cf_cp_matches_the_reference_on_the_intel_field() {
    let cfg = MonitoringConfig::intel(3).unwrap();
    for trial in 0..5 {
        let (t, e, ti, _, _) = check_trial(&cfg, 1, trial);
        assert_eq!(t, e + ti);
    }
}

/// The Voronoi and Lawnmower baselines are refused for a team, saying why.
#[test]
fn the_geometric_baselines_are_refused_for_a_team() {
    for arm in ["Voronoi", "Lawnmower"] {
        let e = fedaif::runtime::TeamSpec::<Monitoring>::new(fedaif::runtime::TeamSettings {
            config: MonitoringConfig::synthetic(3),
            seed: 1,
            trial: 0,
            episodes: 1,
            arm: arm.into(),
            encoding: fedaif::wire::Encoding::F64,
            startup_timeout: std::time::Duration::from_secs(1),
            phase_timeout: std::time::Duration::from_secs(1),
            phases: Default::default(),
            tolerant: false,
            wait: std::time::Duration::from_millis(10),
        })
        .unwrap_err();
        assert!(e.to_string().contains("in process only"), "{e}");
    }
}

/// Small random instances (fewer features and waypoints, random lengthscale,
/// truncation, budget and team size).
fn small() -> impl Strategy<Value = (MonitoringConfig, u64)> {
    (
        3usize..=6,
        3usize..=5,
        0.08f64..0.3,
        prop_oneof![Just(0.0), 0.005f64..0.2],
        0.8f64..2.0,
        1usize..=4,
        0u64..1000,
    )
        .prop_map(|(c, w, l, tr, b, n, seed)| {
            let mut cfg = MonitoringConfig::synthetic(n);
            cfg.centres = c;
            cfg.waypoints = w;
            cfg.lengthscale = l;
            cfg.truncate = tr;
            cfg.budget = b;
            cfg.test_grid = 10;
            cfg.prior_precision = cfg.unit_variance_precision();
            cfg.validate().unwrap();
            (cfg, seed)
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, failure_persistence: None, ..ProptestConfig::default() })]

    /// On random small instances CF-CP agrees with the reference and Theorem 1(a) holds.
    #[test]
    fn cf_cp_matches_the_reference_on_random_instances((cfg, seed) in small()) {
        let (t, e, ti, w, _) = check_trial(&cfg, seed, 0);
        prop_assert_eq!(t, e + ti);
        prop_assert!(w <= 1e-12);
    }

    /// On random small instances exact fusion is the centralized posterior of the log at
    /// every round (1e-12 relative), for NP and CP alike.
    #[test]
    fn exact_fusion_is_the_centralized_posterior((cfg, seed) in small()) {
        use fedaif::testbed::monitoring::World;
        for arm in ["CF-NP", "CF-CP"] {
            let arm = Arm::parse(arm, None).unwrap();
            let mut world = World::new(&cfg, seed, 0);
            let mut worst = 0.0f64;
            run_trial_traced::<Monitoring>(&cfg, seed, 0, &arm, &mut |r| {
                for (i, t, a) in &r.actions {
                    world.step(*i, *t, *a);
                }
                let central = world.central_from_log(&|_, _| true);
                let scale = central.iter().fold(1.0f64, |a, b| a.max(b.abs()));
                for eta in &r.eta {
                    let e = eta.iter().zip(&central).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                    worst = worst.max(e / scale);
                }
            });
            prop_assert!(worst <= 1e-12, "{}: {}", arm.name, worst);
        }
    }
}
