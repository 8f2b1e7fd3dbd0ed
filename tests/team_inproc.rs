//! The team runtime over the in-process transport (one thread per party) reproduces the
//! in-process experiment of the same seed: same rewards, rounds and final beliefs.

use std::time::Duration;

use fedaif::experiment::Arm;
use fedaif::experiment::rocksample::run_trial_traced;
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
