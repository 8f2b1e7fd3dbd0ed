//! The team runtime equals the in-process experiment, for every registered testbed: one
//! test written once over the [`Testbed`] trait and run through [`TestbedName::ALL`].
//!
//! For each testbed, a team of three built from the command line's default settings
//! runs a few episodes per arm over the in-process transport (one thread per party), and
//! each episode is compared with [`fedaif::round::run_trial_traced`] of the same seed and
//! trial: the same reward (`==`), the same number of rounds, every robot's actions, and
//! every robot's final natural parameter bit for bit (f64 encoding). The same over real
//! processes is `tests/team_processes.rs` (RockSample).

use std::time::Duration;

use clap::Parser;
use fedaif::round::{RoundTrace, run_trial_traced};
use fedaif::runtime::{TeamSettings, TeamSpec};
use fedaif::testbed::{Testbed, TestbedArgs, TestbedName, Visit};
use fedaif::wire::Encoding;

mod common;

/// The testbed settings as the command line gives them by default (3 robots).
#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    testbed: TestbedArgs,
}

fn default_args() -> TestbedArgs {
    Cli::parse_from(["equivalence", "--robots", "3"]).testbed
}

const ARMS: [&str; 4] = ["CF-CP-exact", "CF-CP-mean", "NF-NP", "CI-CP-exact"];
const EPISODES: u64 = 2;

/// The equivalence check for testbed `T`; returns the episodes compared.
struct Equivalence;

impl Visit for Equivalence {
    type Out = usize;

    fn visit<T: Testbed>(self) -> usize {
        let cfg = T::configure(&default_args()).unwrap_or_else(|e| panic!("{}: default settings: {e}", T::NAME));
        assert_eq!(T::robots(&cfg), 3, "{}: the team size comes from --robots", T::NAME);
        let mut compared = 0;
        for (k, arm) in ARMS.iter().enumerate() {
            let spec = TeamSpec::<T>::new(TeamSettings {
                config: cfg.clone(),
                seed: 17 + k as u64,
                trial: 3,
                episodes: EPISODES,
                arm: (*arm).into(),
                encoding: Encoding::F64,
                startup_timeout: Duration::from_secs(5),
                phase_timeout: Duration::from_secs(5),
                phases: Default::default(),
                tolerant: false,
                wait: Duration::from_millis(100),
            })
            .unwrap_or_else(|e| panic!("{} {arm}: {e}", T::NAME));
            let report = common::run_inproc::<T>(&spec, None, Duration::from_secs(120)).report();
            let what = |trial: u64| format!("{} {arm} trial {trial}", T::NAME);
            assert_eq!(report.episodes.len() as u64, EPISODES, "{}", what(0));
            assert_eq!(report.rejected_blocks, 0, "{}", what(0));
            assert_eq!(report.rejected_control, 0, "{}", what(0));
            for (e, ep) in report.episodes.iter().enumerate() {
                let what = what(ep.trial);
                assert_eq!(ep.trial, spec.trial() + e as u64, "{what}");
                let mut rounds: Vec<RoundTrace<T::Action>> = Vec::new();
                let m = run_trial_traced::<T>(spec.config(), spec.seed(), ep.trial, spec.arm(), &mut |r| {
                    rounds.push(r.clone())
                });
                let last = rounds.last().unwrap_or_else(|| panic!("{what}: no round played"));
                assert_eq!(ep.reward, m.reward, "{what}: reward");
                assert_eq!(ep.reward, last.reward, "{what}: reward after the last round");
                assert_eq!(ep.rounds as usize, rounds.len(), "{what}: rounds");
                assert_eq!(ep.rounds, last.round + 1, "{what}: rounds");
                let n = spec.robots();
                let mut actions: Vec<Vec<(u32, String)>> = vec![Vec::new(); n];
                for r in &rounds {
                    for (i, t, a) in &r.actions {
                        actions[*i].push((*t, format!("{a:?}")));
                    }
                }
                assert!(actions.iter().all(|a| !a.is_empty()), "{what}: every robot acted");
                assert_eq!(ep.actions.len(), n, "{what}: action logs");
                for (i, (team, inproc)) in ep.actions.iter().zip(&actions).enumerate() {
                    assert_eq!(team, inproc, "{what}: robot {i}'s actions");
                }
                assert_eq!(ep.reported, (0..n as u16).collect::<Vec<_>>(), "{what}: reports");
                for (i, eta) in ep.final_eta.iter().enumerate() {
                    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>();
                    assert_eq!(
                        bits(eta),
                        bits(&last.eta[i]),
                        "{what}: robot {i}'s final natural parameter"
                    );
                }
                compared += 1;
            }
        }
        compared
    }
}

#[test]
fn every_testbed_team_equals_the_in_process_experiment() {
    assert!(!TestbedName::ALL.is_empty());
    for &name in TestbedName::ALL {
        let compared = name.visit(Equivalence);
        assert_eq!(compared as u64, ARMS.len() as u64 * EPISODES, "{}", name.name());
    }
}
