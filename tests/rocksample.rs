//! Cooperative RockSample (paper, Sec. 8.1): the world and model rules, determinism,
//! and the paper's claims on seeded runs (small enough for `cargo test`; the full
//! 1,000-trial runs are recorded in the README).

use fedaif::experiment::rocksample::run_trial;
use fedaif::experiment::stats::wilcoxon_signed_rank;
use fedaif::experiment::{Arm, STANDARD_ARMS, TrialMetrics, run_paired};
use fedaif::family::{ConjugateFamily, Finite};
use fedaif::plan::Rollouts;
use fedaif::testbed::rocksample::{Action, Layout, RoverModel, RsConfig, World, model_accuracy, sensor_accuracy};

fn arms(names: &[&str]) -> Vec<Arm> {
    names.iter().map(|n| Arm::parse(n, None).unwrap()).collect()
}

fn run(cfg: &RsConfig, trials: u64, names: &[&str]) -> Vec<(String, Vec<TrialMetrics>)> {
    run_paired(trials, &arms(names), false, |t, a| run_trial(cfg, 11, t, a))
}

fn col<'a>(r: &'a [(String, Vec<TrialMetrics>)], name: &str) -> &'a [TrialMetrics] {
    &r.iter().find(|(a, _)| a == name).unwrap().1
}

fn diffs(a: &[TrialMetrics], b: &[TrialMetrics], f: impl Fn(&TrialMetrics) -> f64) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| f(y) - f(x)).collect()
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

#[test]
fn sensor_model_matches_the_paper() {
    assert_eq!(sensor_accuracy(0.0), 1.0);
    assert!((sensor_accuracy(20.0) - 0.75).abs() < 1e-15);
    assert!((sensor_accuracy(40.0) - 0.625).abs() < 1e-15);
    assert!(model_accuracy(0.0) < 1.0);
    assert_eq!(model_accuracy(3.0), sensor_accuracy(3.0));
}

#[test]
fn worlds_are_paired_by_seed() {
    let cfg = RsConfig::new(7, 8, 3);
    let a = World::new(&cfg, 5, 17);
    let b = World::new(&cfg, 5, 17);
    assert_eq!(a.truth(), b.truth());
    assert_eq!(Layout::draw(&cfg, 5, 17), Layout::draw(&cfg, 5, 17));
    assert_ne!(Layout::draw(&cfg, 5, 17), Layout::draw(&cfg, 5, 18));
    let layout = Layout::draw(&cfg, 5, 17);
    let mut cells = layout.rocks.clone();
    cells.sort();
    cells.dedup();
    assert_eq!(cells.len(), 8, "rocks on distinct cells");
    assert!(layout.starts.iter().all(|s| s.0 == 0), "rovers start on the west edge");
}

#[test]
fn world_rules() {
    let cfg = RsConfig::new(7, 8, 2);
    let layout = Layout::draw(&cfg, 3, 0);
    let mut w = World::new(&cfg, 3, 0);
    let rock = 0;
    let target = layout.rocks[rock];
    // Walk rover 0 to rock 0 (x first, then y) and sample it twice.
    let model = RoverModel {
        cfg: &cfg,
        rocks: &layout.rocks,
        pos: w.position(0),
        t0: 0,
        known: None,
    };
    let script = model.script(rock);
    let senses = script.actions.iter().filter(|a| matches!(a, Action::Sense(_))).count();
    assert_eq!(senses, 2, "two en-route readings");
    assert_eq!(script.actions.last(), Some(&Action::Sample));
    let mut t = 0;
    for a in &script.actions {
        let r = w.step(0, t, *a);
        t += 1;
        if let Action::Sense(k) = a {
            assert_eq!(r.reading.map(|x| x.0), Some(*k));
        }
        if *a == Action::Sample {
            assert_eq!(r.sampled, Some(rock));
            assert_eq!(r.reward, if w.truth()[rock] { 10.0 } else { -10.0 });
        }
    }
    assert_eq!(w.position(0), target);
    let again = w.step(0, t, Action::Sample);
    assert_eq!(
        (again.sampled, again.reward),
        (Some(rock), 0.0),
        "a consumed rock earns nothing"
    );
    assert_eq!(w.log().len(), 2);
    // Exit: move east off the grid earns +10, then the rover is inactive.
    let mut reward = 0.0;
    for k in 0..cfg.size {
        reward += w.step(1, 100 + k as u32, Action::Move(1, 0)).reward;
    }
    assert_eq!(reward, 10.0);
    assert!(w.has_exited(1));
    assert_eq!(w.step(1, 200, Action::Sense(0)).reading, None);
}

/// The pragmatic value of a rock policy, computed here by brute force from the rules.
#[test]
fn rollout_value_is_the_exact_enumeration() {
    let cfg = RsConfig::new(7, 8, 1);
    let rocks = vec![(4, 3), (6, 6)];
    let model = RoverModel {
        cfg: &cfg,
        rocks: &rocks,
        pos: (0, 3),
        t0: 0,
        known: None,
    };
    let eta = vec![0.4, -0.2];
    let cands = model.candidates(&eta, &[1.0, 1.0]);
    assert_eq!(cands.len(), 3, "two rocks and the exit");
    let c = &cands[0];
    // Path of 4 moves east; readings after 1 and 2 moves (at distances 3 and 2).
    let (z1, z2) = (model_accuracy(3.0), model_accuracy(2.0));
    let p = 1.0 / (1.0 + (-0.4f64).exp());
    let mut value = 0.0;
    for (o1, o2) in [(true, true), (true, false), (false, true), (false, false)] {
        let l = |good: bool, z: f64, o: bool| if o == good { z } else { 1.0 - z };
        let lg = l(true, z1, o1) * l(true, z2, o2);
        let lb = l(false, z1, o1) * l(false, z2, o2);
        let po = p * lg + (1.0 - p) * lb;
        let post = p * lg / po;
        if post > 0.5 {
            value += po * 10.0 * (2.0 * post - 1.0);
        }
    }
    // Sample at step 6 (4 moves + 2 readings), then 3 moves east to exit from x = 4.
    let expected = 0.95f64.powi(6) * value + 0.95f64.powi(9) * 10.0;
    assert!((c.value - expected).abs() < 1e-12, "{} vs {expected}", c.value);
    assert_eq!(c.plan.readings.len(), 2);
    assert!((c.plan.readings[0].accuracy - z1).abs() < 1e-15);
    // The exit policy: 7 moves east from x = 0, reward at step 6.
    assert!((cands[2].value - 0.95f64.powi(6) * 10.0).abs() < 1e-12);
    // A rock known to be consumed is no candidate.
    assert_eq!(model.candidates(&eta, &[0.0, 1.0]).len(), 2);
}

#[test]
fn same_seed_same_numbers_whatever_the_thread_count() {
    let cfg = RsConfig::new(7, 8, 3);
    let names = ["Local", "NF-NP", "CF-CP-exact", "Oracle"];
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let strip = |mut r: Vec<(String, Vec<TrialMetrics>)>| {
        for (_, ts) in &mut r {
            for t in ts {
                t.plan_us = 0.0; // wall clock, the only nondeterministic field
            }
        }
        r
    };
    let a = strip(one.install(|| run(&cfg, 24, &names)));
    let b = strip(two.install(|| run(&cfg, 24, &names)));
    assert_eq!(a, b);
}

/// Corrected fusion matches the centralized posterior (KL ≤ 1e-12, natural parameters to
/// 1e-12); naive fusion does not.
#[test]
fn corrected_fusion_matches_the_centralized_posterior() {
    let cfg = RsConfig::new(7, 8, 3);
    let r = run(&cfg, 40, &["NF-NP", "CF-NP", "CF-CP-mean", "CF-CP-exact"]);
    for name in ["CF-NP", "CF-CP-mean", "CF-CP-exact"] {
        for t in col(&r, name) {
            assert!(t.fusion_error <= 1e-12, "{name} trial {}: {}", t.trial, t.fusion_error);
            assert!(
                t.kl <= 1e-12 && t.kl_reverse <= 1e-12,
                "{name}: {} {}",
                t.kl,
                t.kl_reverse
            );
        }
    }
    let nf = col(&r, "NF-NP");
    assert!(nf.iter().all(|t| t.fusion_error > 1.0));
    // Both directions are clearly away from zero for naive fusion (the paper's
    // direction, KL(q_robot ‖ q_central), is the smaller: the naive belief is
    // overconfident, mostly on the right side).
    assert!(mean(&nf.iter().map(|t| t.kl).collect::<Vec<_>>()) > 1e-3);
    assert!(mean(&nf.iter().map(|t| t.kl_reverse).collect::<Vec<_>>()) > 0.1);
}

/// Coordination with the exact gain removes co-sensing and adds reward (p < 0.001);
/// the mean increment carries no epistemic information at the common prior.
#[test]
fn coordination_removes_co_sensing_and_adds_reward() {
    let cfg = RsConfig::new(7, 8, 3);
    let r = run(&cfg, 300, &["CF-NP", "CF-CP-exact"]);
    let (np, cp) = (col(&r, "CF-NP"), col(&r, "CF-CP-exact"));
    let dr = diffs(np, cp, |t| t.reward);
    let dc = diffs(np, cp, |t| t.co_sense);
    assert!(mean(&dr) > 0.0 && wilcoxon_signed_rank(&dr).p_value < 1e-3);
    assert!(mean(&dc) < 0.0 && wilcoxon_signed_rank(&dc).p_value < 1e-3);
    // With the pragmatic channel off, the mean message leaves co-sensing where naive
    // planning has it, and the exact finite sum lowers it.
    let abl = run_paired(
        300,
        &[
            Arm::parse("CF-NP", None).unwrap(),
            Arm::parse("CF-CP-mean", Some(fedaif::experiment::Channel::Pragmatic)).unwrap(),
            Arm::parse("CF-CP-exact", Some(fedaif::experiment::Channel::Pragmatic)).unwrap(),
        ],
        false,
        |t, a| run_trial(&cfg, 11, t, a),
    );
    let co = |name: &str| mean(&col(&abl, name).iter().map(|t| t.co_sense).collect::<Vec<_>>());
    assert!(
        (co("CF-CP-mean") - co("CF-NP")).abs() < 0.1 * co("CF-NP"),
        "{} vs {}",
        co("CF-CP-mean"),
        co("CF-NP")
    );
    assert!(co("CF-CP-exact") < co("CF-CP-mean"));
}

/// Under a misspecified common prior (log-odds −1.5) the fusion correction raises reward
/// and belief accuracy, because naive fusion re-counts the wrong prior.
#[test]
fn fusion_correction_matters_under_a_misspecified_prior() {
    let mut cfg = RsConfig::new(7, 8, 3);
    cfg.prior_logodds = -1.5;
    let r = run(&cfg, 300, &["NF-NP", "CF-NP"]);
    let (nf, cf) = (col(&r, "NF-NP"), col(&r, "CF-NP"));
    let dr = diffs(nf, cf, |t| t.reward);
    let da = diffs(nf, cf, |t| t.belief_accuracy);
    assert!(mean(&dr) > 0.0 && wilcoxon_signed_rank(&dr).p_value < 1e-3);
    assert!(mean(&da) > 0.0 && wilcoxon_signed_rank(&da).p_value < 1e-3);
}

#[test]
fn every_standard_arm_parses_and_bad_names_are_refused() {
    for n in STANDARD_ARMS {
        assert_eq!(Arm::parse(n, None).unwrap().name, n);
    }
    assert!(Arm::parse("CI-CP-exact", None).is_ok());
    let err = Arm::parse("XF-NP", None).unwrap_err().to_string();
    assert!(err.contains("XF-NP"), "{err}");
    assert!(Arm::parse("CF-ZZ", None).is_err());
    let f = Finite::binary(3).unwrap();
    assert_eq!(f.dim(), 3);
}
