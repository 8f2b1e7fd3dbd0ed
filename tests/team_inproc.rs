//! The team runtime over the in-process transport (one thread per party) reproduces the
//! in-process experiment of the same seed: same rewards, rounds and final beliefs.

use std::time::Duration;

use fedaif::experiment::Arm;
use fedaif::experiment::rocksample::run_trial_traced;
use fedaif::runtime::faults::{FaultConfig, Faulty};
use fedaif::runtime::{InProc, TeamSpec, Topic, run_robot, run_world};
use fedaif::wire::Encoding;

fn spec(arm: &str, robots: usize, episodes: u64) -> TeamSpec {
    TeamSpec {
        size: 7,
        rocks: 8,
        robots,
        seed: 3,
        trial: 5,
        episodes,
        arm: Arm::parse(arm, None).unwrap(),
        encoding: Encoding::F64,
        prior_logodds: 0.0,
        startup_timeout: Duration::from_secs(10),
        phase_timeout: Duration::from_secs(10),
        tolerant: false,
        wait: Duration::from_millis(100),
    }
}

fn run_team(spec: &TeamSpec) -> fedaif::runtime::WorldReport {
    let mut subs = vec![vec![Topic::Actions, Topic::Blocks]];
    subs.extend((0..spec.robots).map(|_| vec![Topic::Control, Topic::Blocks]));
    let mut ends = InProc::team(&subs);
    let robots: Vec<InProc> = ends.drain(1..).collect();
    let mut world_end = ends.pop().unwrap();
    std::thread::scope(|s| {
        let handles: Vec<_> = robots
            .into_iter()
            .enumerate()
            .map(|(i, mut t)| s.spawn(move || run_robot(&mut t, spec, i)))
            .collect();
        let report = run_world(&mut world_end, spec).expect("world");
        for h in handles {
            h.join().unwrap().expect("robot");
        }
        report
    })
}

#[test]
fn team_equals_in_process_experiment() {
    for arm in ["CF-CP-exact", "CF-CP-mean", "NF-NP", "CF-NP", "NF-CP-exact"] {
        let spec = spec(arm, 3, 3);
        let report = run_team(&spec);
        assert_eq!(report.episodes.len(), 3);
        assert_eq!(report.rejected_blocks, 0);
        for ep in &report.episodes {
            let mut last = None;
            let m = run_trial_traced(&spec.config(), spec.seed, ep.trial, &spec.arm, &mut |r| {
                last = Some(r.clone())
            });
            let last = last.unwrap();
            assert_eq!(ep.reward, m.reward, "{arm} trial {}: reward", ep.trial);
            assert_eq!(ep.rounds, last.round + 1, "{arm}: rounds");
            for (i, eta) in ep.final_eta.iter().enumerate() {
                for (a, b) in eta.iter().zip(&last.eta[i]) {
                    assert!((a - b).abs() <= 1e-12 * a.abs().max(1.0), "{arm} robot {i}: {a} vs {b}");
                }
            }
        }
    }
}

fn run_team_with_faults(spec: &TeamSpec, faults: Option<FaultConfig>) -> fedaif::runtime::WorldReport {
    let mut subs = vec![vec![Topic::Actions, Topic::Blocks]];
    subs.extend((0..spec.robots).map(|_| vec![Topic::Control, Topic::Blocks]));
    let mut ends = InProc::team(&subs);
    let robots: Vec<InProc> = ends.drain(1..).collect();
    let mut world_end = ends.pop().unwrap();
    std::thread::scope(|s| {
        let handles: Vec<_> = robots
            .into_iter()
            .enumerate()
            .map(|(i, t)| {
                s.spawn(move || match faults {
                    Some(cfg) => run_robot(&mut Faulty::new(t, i as u32, cfg), spec, i),
                    None => run_robot(&mut { t }, spec, i),
                })
            })
            .collect();
        let report = run_world(&mut world_end, spec).expect("world");
        for h in handles {
            h.join().unwrap().expect("robot");
        }
        report
    })
}

/// Tolerant mode without faults (and waits long enough never to expire) is the strict
/// team: the same rewards and bit-identical final beliefs.
#[test]
fn tolerant_team_without_faults_equals_the_strict_team() {
    let strict = spec("CF-CP-exact", 3, 3);
    let tolerant = TeamSpec {
        tolerant: true,
        wait: Duration::from_secs(10),
        ..strict.clone()
    };
    let a = run_team(&strict);
    let b = run_team_with_faults(&tolerant, None);
    for (x, y) in a.episodes.iter().zip(&b.episodes) {
        assert_eq!(x.reward, y.reward);
        assert_eq!(x.actions, y.actions);
        assert_eq!(x.final_eta, y.final_eta);
        assert_eq!(y.max_deviation, x.max_deviation);
        assert!(y.ledger_mismatch.is_empty() && y.improper.is_empty());
    }
    assert_eq!(b.resilience.robots.requests, 0, "nothing was missing");
    assert_eq!(b.resilience.robots.skipped, 0);
}

/// Lost, late, duplicated and reordered blocks: after repair every robot's belief is the
/// centralized posterior (1e-12), every ledger holds exactly the published messages, and
/// no belief was ever improper.
#[test]
fn lost_late_duplicated_blocks_are_repaired() {
    for (seed, arm) in [(11, "CF-CP-exact"), (12, "CF-CP-mean"), (13, "CF-NP")] {
        let spec = TeamSpec {
            tolerant: true,
            wait: Duration::from_millis(30),
            ..spec(arm, 4, 3)
        };
        let faults = FaultConfig {
            drop: 0.2,
            delay_prob: 0.2,
            delay_rounds: 2,
            dup: 0.1,
            reorder: true,
            seed,
        };
        let r = run_team_with_faults(&spec, Some(faults));
        assert_eq!(r.episodes.len(), 3);
        let robots = &r.resilience.robots;
        eprintln!("{arm}: {:?} {robots:?}", r.resilience);
        assert!(
            robots.dropped > 20 && robots.delayed > 5 && robots.duplicated > 5,
            "{robots:?}"
        );
        assert!(robots.requests > 0 && robots.retransmitted > 0, "{robots:?}");
        for ep in &r.episodes {
            assert_eq!(ep.reported, vec![0, 1, 2, 3]);
            assert!(
                ep.max_deviation <= 1e-12,
                "{arm} trial {}: {}",
                ep.trial,
                ep.max_deviation
            );
            assert!(ep.ledger_mismatch.is_empty(), "{arm}: {:?}", ep.ledger_mismatch);
            assert!(ep.improper.is_empty());
            // Nobody crashed, so every reading of the data log was published.
            assert_eq!(ep.published_central, ep.central);
            assert!(ep.published > 0);
            for eta in &ep.final_eta {
                assert_eq!(eta, &ep.final_eta[0], "the same bits at every robot");
            }
        }
        assert_eq!(robots.improper, 0);
        assert_eq!(r.resilience.crashes, 0);
    }
}
