//! The team runtime over the in-process transport (one thread per party) reproduces the
//! in-process experiment of the same seed: same rewards, rounds and final beliefs.

use std::time::Duration;

use fedaif::experiment::rocksample::run_trial_traced;
use fedaif::runtime::faults::{FaultConfig, Faulty};
use fedaif::runtime::protocol::{Body, Kind, Message};
use fedaif::runtime::{
    Fill, InProc, Origin, RuntimeError, TeamSpec, Topic, Transport, TransportError, run_robot, run_world,
};
use fedaif::testbed::rocksample::RockSample;

mod common;
use fedaif::wire::Encoding;

fn spec(arm: &str, robots: usize, episodes: u64) -> Spec {
    common::rs_spec(arm, robots, episodes)
}

type Spec = TeamSpec<RockSample>;

fn run_team(spec: &Spec) -> fedaif::runtime::WorldReport {
    run_team_with_faults(spec, None)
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
            let m = run_trial_traced(spec.config(), spec.seed(), ep.trial, spec.arm(), &mut |r| {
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

/// The in-process endpoints of a team of `robots`: the world's, and each robot's.
fn team_ends(robots: usize) -> (InProc, Vec<InProc>) {
    let mut subs = vec![vec![Topic::Actions, Topic::Blocks]];
    subs.extend((0..robots).map(|_| vec![Topic::Control, Topic::Blocks]));
    let mut ends = InProc::team(&subs);
    let robots: Vec<InProc> = ends.drain(1..).collect();
    (ends.pop().unwrap(), robots)
}

fn run_team_with_faults(spec: &Spec, faults: Option<FaultConfig>) -> fedaif::runtime::WorldReport {
    let (mut world_end, robots) = team_ends(spec.robots());
    std::thread::scope(|s| {
        let handles: Vec<_> = robots
            .into_iter()
            .enumerate()
            .map(|(i, t)| {
                let faults = faults.clone();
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
    let tolerant = strict
        .clone()
        .with(|s| {
            s.tolerant = true;
            s.wait = Duration::from_secs(10);
        })
        .unwrap();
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
        let spec = spec(arm, 4, 3)
            .with(|s| {
                s.tolerant = true;
                s.wait = Duration::from_millis(30);
            })
            .unwrap();
        let faults = FaultConfig {
            drop: 0.2,
            link_drop: Default::default(),
            delay_prob: 0.2,
            delay_rounds: 2,
            dup: 0.1,
            reorder: true,
            seed,
            corrupt_relays: false,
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

/// A conflicting replay of a realized message (same sender and round, other content)
/// and a block of a round far in the future, injected by a fourth party while a strict
/// team runs: each is refused by every robot and counted by the world by cause, and no
/// belief changes (the run still equals the in-process experiment bit for bit).
#[test]
fn replayed_and_far_future_blocks_change_no_belief() {
    use fedaif::family::SparseVec;
    use fedaif::runtime::Transport;
    use fedaif::wire::{self, BlockKind, BlockMeta};
    use std::sync::atomic::{AtomicBool, Ordering};

    let spec = &spec("CF-CP-exact", 3, 1);
    let mut subs = vec![vec![Topic::Actions, Topic::Blocks]];
    subs.extend((0..spec.robots()).map(|_| vec![Topic::Control, Topic::Blocks]));
    subs.push(vec![Topic::Blocks]); // the intruder
    let mut ends = InProc::team(&subs);
    let mut intruder = ends.pop().unwrap();
    let robots: Vec<InProc> = ends.drain(1..).collect();
    let mut world_end = ends.pop().unwrap();
    let done = AtomicBool::new(false);
    let (report, injected) = std::thread::scope(|s| {
        let handles: Vec<_> = robots
            .into_iter()
            .enumerate()
            .map(|(i, mut t)| s.spawn(move || run_robot(&mut t, spec, i)))
            .collect();
        let tap = s.spawn(|| {
            let mut injected = Vec::new();
            while !done.load(Ordering::Relaxed) {
                let mut seen: Vec<Vec<u8>> = Vec::new();
                intruder
                    .poll(Duration::from_millis(5), &mut |_, b| seen.push(b.to_vec()))
                    .unwrap();
                for b in seen {
                    let m = wire::decode(&b).unwrap().meta();
                    if m.kind == BlockKind::Realized && m.round == 1 && injected.is_empty() {
                        // Replay robot m.sender's realized message of round 1 with a changed value.
                        let forged = BlockMeta { ..m };
                        let inc = SparseVec::from_parts(vec![0], vec![3.25]).unwrap();
                        let replay = wire::encode(&forged, &inc).unwrap();
                        let future = wire::encode(
                            &BlockMeta {
                                round: m.round + 1000,
                                ..m
                            },
                            &inc,
                        )
                        .unwrap();
                        for msg in [replay, future] {
                            intruder
                                .publish(Topic::Blocks, msg.len(), &mut |buf| {
                                    buf.copy_from_slice(&msg);
                                    Ok(())
                                })
                                .unwrap();
                        }
                        injected.push(m.sender);
                    }
                }
            }
            injected
        });
        let report = run_world(&mut world_end, spec).expect("world");
        for h in handles {
            h.join().unwrap().expect("robot");
        }
        done.store(true, Ordering::Relaxed);
        (report, tap.join().unwrap())
    });
    assert_eq!(injected.len(), 1, "the intruder saw a round-1 message");
    assert_eq!(
        report.rejected_by_cause.get("ConflictingReplay"),
        Some(&1),
        "{:?}",
        report.rejected_by_cause
    );
    assert_eq!(report.rejected_by_cause.get("FarFuture"), Some(&1));
    assert_eq!(report.rejected_blocks, 2);
    // Every robot refused both: the replay as a conflict, the other as too far ahead.
    assert_eq!(report.resilience.robots.rejected, 3);
    assert_eq!(report.resilience.robots.future, 3);
    let ep = &report.episodes[0];
    let mut last = None;
    let m = run_trial_traced(spec.config(), spec.seed(), ep.trial, spec.arm(), &mut |r| {
        last = Some(r.clone())
    });
    assert_eq!(ep.reward, m.reward);
    let last = last.unwrap();
    for (i, eta) in ep.final_eta.iter().enumerate() {
        assert_eq!(eta, &last.eta[i], "robot {i}");
    }
}

/// With the compact f32 encoding a robot folds its own increments as its teammates
/// decode them, so after repair every robot holds the same bits, no retransmission of a
/// robot's own message conflicts with what it holds, and the belief is the centralized
/// posterior up to f32 rounding.
#[test]
fn f32_teams_hold_the_same_bits_after_repair() {
    let spec = spec("CF-CP-exact", 3, 3)
        .with(|s| {
            s.tolerant = true;
            s.wait = Duration::from_millis(30);
            s.encoding = Encoding::F32;
        })
        .unwrap();
    let faults = FaultConfig {
        drop: 0.3,
        dup: 0.2,
        reorder: true,
        seed: 21,
        ..FaultConfig::none()
    };
    let r = run_team_with_faults(&spec, Some(faults));
    assert!(r.resilience.robots.retransmitted > 0);
    assert_eq!(r.resilience.robots.rejected, 0, "{:?}", r.resilience.robots);
    for ep in &r.episodes {
        for eta in &ep.final_eta {
            assert_eq!(eta, &ep.final_eta[0]);
        }
        assert!(ep.ledger_mismatch.is_empty());
        assert!(
            ep.max_deviation > 0.0 && ep.max_deviation < 1e-4,
            "{}",
            ep.max_deviation
        );
    }
}

/// A robot whose transport fails after `budget` publishes: the process is gone.
struct Dies {
    inner: InProc,
    budget: usize,
}

impl Transport for Dies {
    fn publish(&mut self, topic: Topic, len: usize, fill: &mut Fill<'_>) -> Result<(), TransportError> {
        if self.budget == 0 {
            return Err(TransportError::Interrupted);
        }
        self.budget -= 1;
        self.inner.publish(topic, len, fill)
    }

    fn poll_from(
        &mut self,
        timeout: Duration,
        on: &mut dyn FnMut(Topic, Origin, &[u8]),
    ) -> Result<usize, TransportError> {
        self.inner.poll_from(timeout, on)
    }
}

/// When every robot of a tolerant team is dead, the world does not race through the
/// remaining episodes with nobody (it would never pause to hear a Hello): it waits the
/// start-up timeout for one, then ends the run with an error that says so.
#[test]
fn a_tolerant_world_whose_robots_all_died_waits_for_a_hello_then_says_the_team_is_lost() {
    let spec = spec("CF-CP-exact", 2, 1_000_000)
        .with(|s| {
            s.tolerant = true;
            s.phase_timeout = Duration::from_millis(300);
            s.startup_timeout = Duration::from_millis(1500);
        })
        .unwrap();
    let (mut world_end, robots) = team_ends(spec.robots());
    let began = std::time::Instant::now();
    let (world, robots) = std::thread::scope(|s| {
        let handles: Vec<_> = robots
            .into_iter()
            .enumerate()
            .map(|(i, t)| {
                let spec = &spec;
                // Hello, Ready, then a few rounds of messages.
                s.spawn(move || {
                    run_robot(
                        &mut Dies {
                            inner: t,
                            budget: 40 + 7 * i,
                        },
                        spec,
                        i,
                    )
                })
            })
            .collect();
        let world = run_world(&mut world_end, &spec);
        (
            world,
            handles.into_iter().map(|h| h.join().unwrap()).collect::<Vec<_>>(),
        )
    });
    let took = began.elapsed();
    for r in robots {
        assert!(
            matches!(r, Err(RuntimeError::Transport(TransportError::Interrupted))),
            "{r:?}"
        );
    }
    match world {
        Err(RuntimeError::TeamLost { after }) => assert_eq!(after, Duration::from_millis(1500)),
        other => panic!(
            "expected the team to be lost, got {:?}",
            other.map(|r| r.episodes.len())
        ),
    }
    assert!(
        took >= Duration::from_millis(1500),
        "the world did not wait for a Hello: {took:?}"
    );
}

/// A robot's link that delivers every Start to the robot twice, the copy at the next
/// poll (so the robot holds a spare Start of its admission, as when the world answers
/// two of its Hellos), and is cut both ways from its `cut_at`-th poll for
/// `cut_for`: the robot hears nothing and nothing it sends arrives.
struct CutLink {
    inner: InProc,
    cfg: fedaif::testbed::rocksample::RsConfig,
    /// A copy of the last Start, delivered again at the next poll.
    spare: Option<Vec<u8>>,
    /// The nonces of the Hellos the robot said, heard or not (one per admission it
    /// asked for).
    hellos: std::collections::BTreeSet<u64>,
    polls: usize,
    cut_at: usize,
    cut_for: Duration,
    cut_since: Option<std::time::Instant>,
}

impl CutLink {
    fn cut(&mut self) -> bool {
        if self.polls == self.cut_at && self.cut_since.is_none() {
            self.cut_since = Some(std::time::Instant::now());
        }
        self.cut_since.is_some_and(|s| s.elapsed() < self.cut_for)
    }
}

impl Transport for CutLink {
    fn publish(&mut self, topic: Topic, len: usize, fill: &mut Fill<'_>) -> Result<(), TransportError> {
        let mut bytes = vec![0; len];
        fill(&mut bytes)?;
        if let Ok(Message {
            body: Body::Hello(h), ..
        }) = Message::<RockSample>::decode(&self.cfg, 3, &bytes)
        {
            self.hellos.insert(h.nonce);
        }
        if self.cut() {
            return Ok(());
        }
        self.inner.publish(topic, len, &mut |b| {
            b.copy_from_slice(&bytes);
            Ok(())
        })
    }

    fn poll_from(
        &mut self,
        timeout: Duration,
        on: &mut dyn FnMut(Topic, Origin, &[u8]),
    ) -> Result<usize, TransportError> {
        self.polls += 1;
        let cut = self.cut();
        if cut {
            return self.inner.poll_from(timeout, &mut |_, _, _| {});
        }
        if let Some(b) = self.spare.take() {
            on(Topic::Control, Origin::Unchecked, &b);
        }
        let (cfg, spare) = (&self.cfg, &mut self.spare);
        self.inner.poll_from(timeout, &mut |topic, origin, b| {
            on(topic, origin, b);
            let start = |m: Message<RockSample>| m.kind() == Kind::Start;
            if topic == Topic::Control && Message::decode(cfg, 3, b).is_ok_and(start) {
                *spare = Some(b.to_vec());
            }
        })
    }
}

/// A tolerant robot cut off for longer than its patience (three phase timeouts) says
/// Hello again and is admitted again, although it holds a spare Start of its first
/// admission (the world answers every Hello it hears): it takes only the Start that
/// answers its latest Hello. After repair every belief is the centralized posterior.
#[test]
fn a_robot_cut_off_longer_than_its_patience_is_admitted_again() {
    let spec = spec("CF-CP-exact", 3, 1_000_000)
        .with(|s| {
            s.tolerant = true;
            // Long enough that no robot on a loaded machine gives up without the cut.
            s.phase_timeout = Duration::from_secs(1);
            s.wait = Duration::from_millis(30);
        })
        .unwrap();
    let (mut world_end, robots) = team_ends(spec.robots());
    let (report, hellos) = std::thread::scope(|s| {
        let handles: Vec<_> = robots
            .into_iter()
            .enumerate()
            .map(|(i, t)| {
                let spec = &spec;
                s.spawn(move || {
                    let mut link = CutLink {
                        inner: t,
                        cfg: *spec.config(),
                        spare: None,
                        hellos: Default::default(),
                        polls: 0,
                        cut_at: if i == 1 { 200 } else { usize::MAX },
                        cut_for: Duration::from_millis(4500),
                        cut_since: None,
                    };
                    run_robot(&mut link, spec, i).map(|_| link.hellos.len())
                })
            })
            .collect();
        let report =
            fedaif::runtime::world::run_world_for(&mut world_end, &spec, Some(Duration::from_secs(10))).expect("world");
        let hellos: Vec<usize> = handles.into_iter().map(|h| h.join().unwrap().expect("robot")).collect();
        (report, hellos)
    });
    // Robot 1 asked to be admitted twice: at the start, and once when it gave up on the
    // world during the cut (taking the spare Start, it would wait in vain and ask again).
    assert_eq!(hellos[1], 2, "admissions robot 1 asked for");
    assert!(report.resilience.crashes >= 1, "robot 1 was never presumed dead");
    assert!(report.resilience.recoveries >= 1, "robot 1 was never admitted again");
    let last = report.episodes.last().expect("episodes");
    assert_eq!(
        last.reported,
        vec![0, 1, 2],
        "robot 1 does not report in the last episode"
    );
    for e in &report.episodes {
        assert!(e.max_deviation <= 1e-12, "trial {}: {}", e.trial, e.max_deviation);
        assert!(
            e.ledger_mismatch.is_empty() && e.improper.is_empty(),
            "trial {}",
            e.trial
        );
    }
}
