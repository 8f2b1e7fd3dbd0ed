//! Pinned results: the refactors of the round loop and the runtime must not change a
//! single bit of what the experiment and a team compute. Each digest is FNV-1a over the
//! f64 bits of every deterministic figure (everything but wall-clock timings), recorded
//! from the code before the refactor. A digest that changes means the numbers changed:
//! if that is intended (a correction of the model), record the new digest in the same
//! commit and say why in its message.
//!
//! History: recorded before the testbed-trait refactor (Table 1 `0xf3b4_2238_3ff1_5303`,
//! team `0xd44f_23eb_affe_4c2e`), unchanged by it; then changed by the corrections of
//! RockSample's reading of the paper, each in its own commit: rollouts discounted from
//! the decision step (both digests), the Oracle with the pragmatic channel (Table 1),
//! the headline KL in the paper's direction, KL(q_robot ‖ q_central) (Table 1: the two
//! KL columns swap).

use std::time::Duration;

use fedaif::experiment::{Arm, STANDARD_ARMS, TrialMetrics, run_paired};
use fedaif::runtime::{InProc, TeamSettings, TeamSpec, Topic, run_robot, run_world};
use fedaif::testbed::rocksample::{RockSample, RsConfig};
use fedaif::wire::Encoding;

struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn u64(&mut self, x: u64) {
        for b in x.to_le_bytes() {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    }
    fn f64(&mut self, x: f64) {
        self.u64(x.to_bits());
    }
}

fn digest_trial(h: &mut Fnv, t: &TrialMetrics) {
    h.u64(t.trial);
    for x in [
        t.reward,
        t.co_sense,
        t.kl,
        t.kl_reverse,
        t.fusion_error,
        t.belief_accuracy,
        t.episode_steps,
        t.anticipated_msgs,
        t.anticipated_payload,
        t.anticipated_wire,
        t.realized_msgs,
        t.realized_payload,
        t.realized_wire,
    ] {
        h.f64(x);
    }
}

/// Table 1's run (`fedaif experiment rocksample --map 7x8 --robots 3 --trials 1000`,
/// seed 1): every arm's per-trial metrics but the planning time.
#[test]
fn table1_experiment_is_pinned() {
    let cfg = fedaif::testbed::rocksample::RsConfig::new(7, 8, 3);
    let arms: Vec<Arm> = STANDARD_ARMS.iter().map(|a| Arm::parse(a, None).unwrap()).collect();
    let results = run_paired(1000, &arms, false, |trial, arm| {
        fedaif::experiment::rocksample::run_trial(&cfg, 1, trial, arm)
    });
    let mut h = Fnv::new();
    for (name, trials) in &results {
        h.u64(name.len() as u64);
        for t in trials {
            digest_trial(&mut h, t);
        }
    }
    println!("table 1 digest {:#018x}", h.0);
    assert_eq!(h.0, TABLE1_DIGEST, "Table 1's numbers changed");
}

const TABLE1_DIGEST: u64 = 0xff3c_6676_7fb3_694b;

fn spec(arm: &str) -> TeamSpec<RockSample> {
    TeamSpec::new(TeamSettings {
        config: RsConfig::new(7, 8, 3),
        seed: 9,
        trial: 2,
        episodes: 4,
        arm: arm.into(),
        encoding: Encoding::F64,
        startup_timeout: Duration::from_secs(20),
        phase_timeout: Duration::from_secs(20),
        phases: Default::default(),
        tolerant: false,
        wait: Duration::from_millis(100),
    })
    .unwrap()
}

/// A team of three over the in-process transport, four episodes per arm: the rewards,
/// every action, and every robot's final natural parameter.
#[test]
fn team_run_is_pinned() {
    let mut h = Fnv::new();
    for arm in ["CF-CP-exact", "CF-CP-mean", "NF-NP", "CI-CP-exact"] {
        let spec = spec(arm);
        let mut subs = vec![vec![Topic::Actions, Topic::Blocks]];
        subs.extend((0..spec.robots()).map(|_| vec![Topic::Control, Topic::Blocks]));
        let mut ends = InProc::team(&subs);
        let robots: Vec<InProc> = ends.drain(1..).collect();
        let mut world_end = ends.pop().unwrap();
        let report = std::thread::scope(|s| {
            let handles: Vec<_> = robots
                .into_iter()
                .enumerate()
                .map(|(i, mut t)| {
                    let spec = &spec;
                    s.spawn(move || run_robot(&mut t, spec, i))
                })
                .collect();
            let report = run_world(&mut world_end, &spec).expect("world");
            for j in handles {
                j.join().unwrap().expect("robot");
            }
            report
        });
        for ep in &report.episodes {
            h.u64(ep.trial);
            h.f64(ep.reward);
            h.u64(u64::from(ep.rounds));
            for (i, acts) in ep.actions.iter().enumerate() {
                h.u64(i as u64);
                for (t, a) in acts {
                    h.u64(u64::from(*t));
                    // The action as its `Debug` text (how the world reports it).
                    for b in a.bytes() {
                        h.u64(u64::from(b));
                    }
                }
            }
            for eta in &ep.final_eta {
                for &x in eta {
                    h.f64(x);
                }
            }
            for &x in &ep.central {
                h.f64(x);
            }
        }
    }
    println!("team digest {:#018x}", h.0);
    assert_eq!(h.0, TEAM_DIGEST, "a team's numbers changed");
}

const TEAM_DIGEST: u64 = 0xa765_42c3_00a9_a5d9;
