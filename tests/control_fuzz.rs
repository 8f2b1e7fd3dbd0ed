//! Hostile control messages during a strict team run over the in-process transport: an
//! intruder publishes random bytes and mutations of valid control messages on
//! `Topic::Actions` (to the world) and `Topic::Control` (to a robot) while a team of
//! three plays one RockSample episode, and the run is compared with the in-process
//! experiment of the same seed and trial (reward, every action, every final natural
//! parameter bit for bit). The intruder publishes at a fixed point of the run (just
//! before the world starts round 1, or round 0), so that every case replays exactly.
//!
//! What holds, and is enforced:
//! - `refused_control_messages_change_nothing`: whatever the control decoder refuses
//!   (or a robot refuses as addressed to another robot) panics no party, changes nothing,
//!   and is counted exactly once in `rejected_control` (the world's for `Actions`, the
//!   robots' for `Control`).
//! - `misfit_control_messages_change_nothing`: messages that decode but fit no wait of
//!   the run (a step no robot takes, a round outside the episode, a kind for the other
//!   direction) are ignored.
//!
//! What does not hold (findings, `#[ignore]`d, each asserting the property it should
//! have): the control protocol does not authenticate its sender, and the parties take
//! the first message that matches what they wait for, so a forged message that decodes
//! and fits can change or stop the run: a forged `Act` (the world applies it as the
//! robot's action), a forged `Step` (the robot takes it as the world's answer), a forged
//! `Hello` (a strict world stopped, until Hellos had to prove the run's secret: now
//! enforced by `forged_hello_changes_nothing`), a forged `Shutdown` (the robot leaves, the world then
//! times out), a forged `RoundStart` of the robot's next round (it plays the round on it,
//! then plays the real one as a second round, and the team wedges until a phase
//! timeout). The general property over every mutation is
//! `random_and_mutated_control_messages_change_nothing`.

use std::sync::OnceLock;
use std::time::Duration;

use fedaif::round::{RoundTrace, run_trial_traced};
use fedaif::runtime::protocol::{
    Body, Hello, Manifest, Message, Report, RobotCounters, RoundDone, RoundStart, Start, Step,
};
use fedaif::runtime::{Addressee, InProc, TeamSettings, TeamSpec, Topic, Transport, WorldReport};
use fedaif::testbed::rocksample::{Action, Obs, RockSample, RsConfig};
use fedaif::wire::Encoding;
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::test_runner::Config as ProptestConfig;

mod common;

type Spec = TeamSpec<RockSample>;
type Msg = Message<RockSample>;

const ROBOTS: usize = 3;
const SIZE: i32 = 7;
const ROCKS: usize = 8;

fn spec() -> &'static Spec {
    static SPEC: OnceLock<Spec> = OnceLock::new();
    SPEC.get_or_init(|| {
        TeamSpec::new(TeamSettings {
            config: RsConfig::new(SIZE, ROCKS, ROBOTS),
            seed: 5,
            trial: 2,
            episodes: 1,
            arm: "CF-CP-exact".into(),
            encoding: Encoding::F64,
            startup_timeout: Duration::from_secs(5),
            phase_timeout: Duration::from_secs(5),
            phases: Default::default(),
            tolerant: false,
            wait: Duration::from_millis(100),
        })
        .expect("a valid specification")
        // A run's secret that the intruder does not know.
        .with_secret(fedaif::runtime::secret::RunSecret::generate())
    })
}

fn rounds() -> u32 {
    spec().rounds()
}

fn horizon() -> u32 {
    spec().config().horizon
}

fn period() -> u32 {
    spec().config().period
}

/// The in-process experiment of the team's one episode.
struct Reference {
    reward: f64,
    rounds: u32,
    actions: Vec<Vec<(u32, String)>>,
    typed: Vec<Vec<(u32, Action)>>,
    eta: Vec<Vec<u64>>,
}

fn reference() -> &'static Reference {
    static REF: OnceLock<Reference> = OnceLock::new();
    REF.get_or_init(|| {
        let s = spec();
        let mut trace: Vec<RoundTrace<Action>> = Vec::new();
        let m =
            run_trial_traced::<RockSample>(s.config(), s.seed(), s.trial(), s.arm(), &mut |r| trace.push(r.clone()));
        let mut typed = vec![Vec::new(); ROBOTS];
        for r in &trace {
            for &(i, t, a) in &r.actions {
                typed[i].push((t, a));
            }
        }
        let last = trace.last().expect("a round was played");
        Reference {
            reward: m.reward,
            rounds: trace.len() as u32,
            actions: typed
                .iter()
                .map(|a| a.iter().map(|(t, x)| (*t, format!("{x:?}"))).collect())
                .collect(),
            typed,
            eta: last
                .eta
                .iter()
                .map(|e| e.iter().map(|x| x.to_bits()).collect())
                .collect(),
        }
    })
}

/// Where the intruder sends a message.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Target {
    /// On `Actions`, which only the world receives.
    World,
    /// On `Control`, delivered to robot i alone.
    Robot(usize),
}

#[derive(Debug, Clone)]
struct Injection {
    to: Target,
    bytes: Vec<u8>,
}

impl Injection {
    fn message(to: Target, m: &Msg) -> Self {
        Self {
            to,
            bytes: m.to_bytes(),
        }
    }

    /// Whether the receiver refuses it (as its inbox does: the control decoder with the
    /// team's configuration, and a robot refuses a message addressed to another robot).
    fn refused(&self) -> bool {
        match (Msg::decode(spec().config(), spec().team(), &self.bytes), self.to) {
            (Err(_), _) => true,
            (Ok(m), Target::Robot(i)) => usize::from(m.robot) != i,
            (Ok(_), Target::World) => false,
        }
    }
}

/// Run the team with an intruder (on the block topic) that publishes `injections` just
/// before the world starts global round `at_round`; the world's report if every party
/// succeeded and the episode equals the in-process experiment, else what differed.
fn run(injections: Vec<Injection>, at_round: u32) -> Result<WorldReport, String> {
    let n = injections.len();
    let act = Box::new(move |end: &mut InProc| {
        for inj in &injections {
            let mut fill = |b: &mut [u8]| {
                b.copy_from_slice(&inj.bytes);
                Ok(())
            };
            match inj.to {
                Target::World => end.publish(Topic::Actions, inj.bytes.len(), &mut fill),
                Target::Robot(i) => end.publish_to(Topic::Control, &[Addressee::Robot(i)], inj.bytes.len(), &mut fill),
            }
            .expect("publish");
        }
        injections.len()
    });
    let intruder = common::Intrusion {
        topics: vec![Topic::Blocks],
        round: at_round,
        act,
    };
    let run = common::run_inproc(spec(), Some(intruder), Duration::from_secs(90));
    assert_eq!(run.intruder, Some(n), "the intruder published everything");
    compare(run.world, &run.robots)
}

fn compare(
    world: Result<WorldReport, fedaif::runtime::RuntimeError>,
    robots: &[Result<RobotCounters, fedaif::runtime::RuntimeError>],
) -> Result<WorldReport, String> {
    let report = world.map_err(|e| format!("the world failed: {e}"))?;
    for (i, r) in robots.iter().enumerate() {
        if let Err(e) = r {
            return Err(format!("robot {i} failed: {e}"));
        }
    }
    let r = reference();
    let ep = report.episodes.first().ok_or("no episode")?;
    if ep.reward != r.reward {
        return Err(format!("reward {} instead of {}", ep.reward, r.reward));
    }
    if ep.rounds != r.rounds {
        return Err(format!("{} rounds instead of {}", ep.rounds, r.rounds));
    }
    for i in 0..ROBOTS {
        if ep.actions.get(i) != Some(&r.actions[i]) {
            return Err(format!(
                "robot {i}'s actions {:?} instead of {:?}",
                ep.actions.get(i),
                r.actions[i]
            ));
        }
        let bits: Option<Vec<u64>> = ep.final_eta.get(i).map(|e| e.iter().map(|x| x.to_bits()).collect());
        if bits.as_ref() != Some(&r.eta[i]) {
            return Err(format!("robot {i}'s final natural parameter {:?}", ep.final_eta.get(i)));
        }
    }
    Ok(report)
}

// --- strategies ---------------------------------------------------------------------

fn cell() -> impl Strategy<Value = (i32, i32)> {
    (0..SIZE, 0..SIZE)
}

fn action() -> impl Strategy<Value = Action> {
    prop_oneof![
        Just(Action::Idle),
        Just(Action::Sample),
        (0..ROCKS).prop_map(Action::Sense),
        prop::sample::select(vec![(1, 0), (-1, 0), (0, 1), (0, -1)]).prop_map(|(x, y)| Action::Move(x, y)),
    ]
}

fn obs() -> impl Strategy<Value = Obs> {
    (
        proptest::option::of((0..ROCKS, any::<bool>())),
        proptest::option::of(0..ROCKS),
        any::<bool>(),
        cell(),
    )
        .prop_map(|(reading, sampled, exited, cell)| Obs {
            reading,
            sampled,
            exited,
            cell,
        })
}

fn order() -> impl Strategy<Value = Vec<u16>> {
    (Just((0..ROBOTS as u16).collect::<Vec<_>>()).prop_shuffle(), 0..=ROBOTS).prop_map(|(v, n)| v[..n].to_vec())
}

fn report() -> impl Strategy<Value = Report> {
    (any::<u64>(), any::<u64>(), any::<u64>()).prop_map(|(rejected, held, digest)| Report {
        counters: RobotCounters {
            rejected,
            ..Default::default()
        },
        held,
        digest,
    })
}

/// A manifest with a digest pair (made from `d`) for each robot seen.
fn manifest(replay: bool, seen: Vec<bool>, d: u8) -> Body<RockSample> {
    let digests = seen
        .iter()
        .enumerate()
        .filter(|(_, s)| **s)
        .map(|(r, _)| [[d ^ r as u8; 16], [d.wrapping_add(r as u8); 16]])
        .collect();
    Body::Manifest(Manifest { replay, seen, digests })
}

/// Any body, with fields a decoder accepts; `t` over the episode and a little past it.
fn body() -> impl Strategy<Value = Body<RockSample>> {
    let t = 0..horizon() + 10;
    prop_oneof![
        (any::<u64>(), any::<u64>(), any::<u32>()).prop_map(|(nonce, fingerprint, pid)| Body::Hello(Hello {
            nonce,
            fingerprint,
            pid,
            reserved: 0,
            sent_ns: 0,
            publisher: [0; 16],
            mac: [0; 32],
        })),
        (any::<bool>(), any::<u64>(), any::<[u64; 3]>(), cell()).prop_map(|(rejoin, nonce, [a, b, c], state)| {
            Body::Start(Start {
                rejoin,
                nonce,
                clock: fedaif::runtime::protocol::Handshake {
                    hello_sent_ns: a,
                    hello_received_ns: b,
                    sent_ns: c,
                },
                state,
            })
        }),
        (t.clone(), cell(), order()).prop_map(|(t, state, order)| Body::RoundStart(RoundStart { t, state, order })),
        (t.clone(), action()).prop_map(|(t, action)| Body::Act { t, action }),
        (t, -10.0..10.0f64, obs()).prop_map(|(t, reward, obs)| Body::Step(Step { t, reward, obs })),
        (any::<u64>(), any::<u64>(), report()).prop_map(|(a, b, report)| Body::RoundDone(RoundDone {
            t_recv_ns: a,
            t_send_ns: b,
            fuse_ns: 1,
            report
        })),
        any::<bool>().prop_map(|last| Body::Shutdown { last }),
        report().prop_map(Body::Bye),
        (any::<i64>(), any::<u64>()).prop_map(|(offset_ns, round_trip_ns)| Body::Ready(
            fedaif::runtime::protocol::ClockEstimate {
                offset_ns,
                round_trip_ns
            }
        )),
        (any::<bool>(), vec(any::<bool>(), ROBOTS), any::<u8>())
            .prop_map(|(replay, seen, d)| manifest(replay, seen, d)),
    ]
}

/// Changes to a message's bytes: header fields rewritten (the robot, the round), bytes
/// flipped, the message cut short or extended.
#[derive(Debug, Clone)]
struct Mutation {
    robot: Option<u16>,
    round: Option<u32>,
    flips: Vec<(usize, u8)>,
    cut: Option<usize>,
    tail: Vec<u8>,
}

fn mutation() -> impl Strategy<Value = Mutation> {
    (
        proptest::option::weighted(0.3, 0..ROBOTS as u16 + 1),
        proptest::option::weighted(0.3, prop_oneof![0..rounds() + 3, any::<u32>()]),
        vec((any::<usize>(), 1..=255u8), 0..3),
        proptest::option::weighted(0.15, any::<usize>()),
        prop_oneof![4 => Just(Vec::new()), 1 => vec(any::<u8>(), 1..4)],
    )
        .prop_map(|(robot, round, flips, cut, tail)| Mutation {
            robot,
            round,
            flips,
            cut,
            tail,
        })
}

fn mutate(mut b: Vec<u8>, m: &Mutation) -> Vec<u8> {
    if let Some(r) = m.robot {
        b[8..10].copy_from_slice(&r.to_le_bytes());
    }
    if let Some(r) = m.round {
        b[12..16].copy_from_slice(&r.to_le_bytes());
    }
    let len = b.len();
    for &(at, x) in &m.flips {
        b[at % len] ^= x;
    }
    if let Some(c) = m.cut {
        b.truncate(c % (len + 1));
    }
    b.extend_from_slice(&m.tail);
    b
}

fn target() -> impl Strategy<Value = Target> {
    prop_oneof![Just(Target::World), (0..ROBOTS).prop_map(Target::Robot)]
}

/// Random bytes (some past the magic and version), or a valid message for its target
/// (addressed to the robot it is sent to; from any robot to the world), mutated.
fn injection() -> impl Strategy<Value = Injection> {
    let bytes = prop_oneof![
        1 => vec(any::<u8>(), 0..64).prop_map(Some),
        1 => vec(any::<u8>(), 0..48).prop_map(|b| {
            let mut v = b"FAIC\x02\x00".to_vec();
            v.extend(b);
            Some(v)
        }),
        4 => Just(None),
    ];
    (target(), bytes, 0..ROBOTS as u16, 0..rounds() + 2, body(), mutation()).prop_map(
        |(to, bytes, from, round, body, m)| {
            let bytes = bytes.unwrap_or_else(|| {
                let robot = match to {
                    Target::World => from,
                    Target::Robot(i) => i as u16,
                };
                mutate(Msg::new(robot, ROBOTS as u16, round, body).to_bytes(), &m)
            });
            Injection { to, bytes }
        },
    )
}

/// Messages that decode and are addressed right but fit nothing the run waits for.
fn misfit() -> impl Strategy<Value = Injection> {
    let team = ROBOTS as u16;
    let outside = rounds()..rounds() + 1000; // past the episode (its shutdown round included)
    let late = horizon()..horizon() + 10; // steps no robot takes
    let any_round = 0..rounds() + 2;
    // (t, a round that is not t's)
    let wrong_round = (0..horizon(), 1..4u32).prop_map(|(t, k)| (t, t / period() + k));
    let to_robot = (
        0..ROBOTS,
        prop_oneof![
            (late.clone(), any_round.clone(), -10.0..10.0f64, obs())
                .prop_map(|(t, round, reward, obs)| (round, Body::Step(Step { t, reward, obs }))),
            (wrong_round.clone(), obs())
                .prop_map(|((t, round), obs)| (round, Body::Step(Step { t, reward: 0.0, obs }))),
            (any_round.clone(), any::<bool>(), cell()).prop_map(|(round, rejoin, state)| (
                round,
                Body::Start(Start {
                    rejoin,
                    nonce: 0,
                    clock: Default::default(),
                    state
                })
            )),
            (outside.clone(), any::<bool>(), vec(any::<bool>(), ROBOTS), any::<u8>())
                .prop_map(|(round, replay, seen, d)| (round, manifest(replay, seen, d))),
            (any_round.clone(), body()).prop_filter_map("robot-to-world kinds", |(round, b)| matches!(
                b,
                Body::Hello(_) | Body::Act { .. } | Body::RoundDone(_) | Body::Bye(_) | Body::Ready(_)
            )
            .then_some((round, b))),
        ],
    )
        .prop_map(move |(i, (round, body))| {
            Injection::message(Target::Robot(i), &Msg::new(i as u16, team, round, body))
        });
    let to_world = (
        0..team,
        prop_oneof![
            (late, any_round.clone(), action()).prop_map(|(t, round, action)| (round, Body::Act { t, action })),
            (wrong_round, action()).prop_map(|((t, round), action)| (round, Body::Act { t, action })),
            (outside.clone(), report()).prop_map(|(round, report)| (
                round,
                Body::RoundDone(RoundDone {
                    report,
                    ..Default::default()
                })
            )),
            (
                outside.prop_filter("not the shutdown round", |r| *r != rounds()),
                report()
            )
                .prop_map(|(round, r)| (round, Body::Bye(r))),
            (any_round.clone(), body()).prop_filter_map("world-to-robot kinds, Ready", |(round, b)| matches!(
                b,
                Body::Start(_)
                    | Body::RoundStart(_)
                    | Body::Step(_)
                    | Body::Shutdown { .. }
                    | Body::Manifest(_)
                    | Body::Ready(_)
            )
            .then_some((round, b))),
        ],
    )
        .prop_map(move |(r, (round, body))| Injection::message(Target::World, &Msg::new(r, team, round, body)));
    prop_oneof![to_robot, to_world]
}

fn config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        max_shrink_iters: 16,
        // A failing case is reported, not stored (no file is left behind).
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(config(16))]

    /// Random bytes and mutated messages that the receiver refuses, published as round 1
    /// starts: no party panics, the run equals the in-process experiment, and each is
    /// counted once, by the world (Actions) or by its robot (Control).
    #[test]
    fn refused_control_messages_change_nothing(all in vec(injection(), 1..10)) {
        let refused: Vec<Injection> = all.into_iter().filter(Injection::refused).collect();
        let to_world = refused.iter().filter(|i| i.to == Target::World).count() as u64;
        let to_robots = refused.len() as u64 - to_world;
        let report = run(refused, 1);
        let report = report.map_err(TestCaseError::fail)?;
        prop_assert_eq!(report.rejected_control, to_world);
        prop_assert_eq!(report.resilience.robots.rejected_control, to_robots);
    }

    /// Messages that decode but fit no wait of the run are ignored: the run equals the
    /// in-process experiment and nothing is counted as refused.
    #[test]
    fn misfit_control_messages_change_nothing(all in vec(misfit(), 1..8)) {
        for i in &all {
            prop_assert!(!i.refused(), "{:?}", i);
        }
        let report = run(all, 1);
        let report = report.map_err(TestCaseError::fail)?;
        prop_assert_eq!(report.rejected_control, 0);
        prop_assert_eq!(report.resilience.robots.rejected_control, 0);
    }
}

proptest! {
    #![proptest_config(config(16))]

    /// The general property: no message an intruder publishes, refused or not, changes
    /// the run (published as round 1 starts).
    #[test]
    #[ignore = "finding: forged control messages that decode and fit a wait (Act, Step, Shutdown, \
                RoundStart) change or stop the run; see the forged_* tests"]
    fn random_and_mutated_control_messages_change_nothing(all in vec(injection(), 1..10)) {
        let report = run(all, 1);
        report.map_err(TestCaseError::fail)?;
    }
}

// --- findings: forged messages that decode and fit --------------------------------

/// The first step at or after round `from` at which robot `i` acts in the reference run.
fn step_of(i: usize, from: u32) -> (u32, Action) {
    *reference().typed[i]
        .iter()
        .find(|(t, _)| *t / period() >= from)
        .expect("the robot acts after that round")
}

fn assert_unchanged(injections: Vec<Injection>, at_round: u32) {
    let report = run(injections, at_round);
    if let Err(e) = report {
        panic!("the forged message changed the run: {e}");
    }
}

/// An `Act` claiming to be robot 1's action for its first step, published as round 0
/// starts: the world takes the first matching `Act` and applies it.
#[test]
#[ignore = "finding: the world applies a forged Act (no sender authentication; the first Act for (robot, step) wins)"]
fn forged_act_changes_nothing() {
    let (t, real) = step_of(1, 0);
    let forged = if real == Action::Idle {
        Action::Sample
    } else {
        Action::Idle
    };
    let m = Msg::new(1, ROBOTS as u16, t / period(), Body::Act { t, action: forged });
    assert_unchanged(vec![Injection::message(Target::World, &m)], 0);
}

/// A `Step` to robot 1 for a step it takes in round 3, with a reading it never took,
/// published as round 1 starts: the robot takes the first matching `Step` as the
/// world's answer.
#[test]
#[ignore = "finding: a robot takes a forged Step as the world's answer and folds its reading into its belief"]
fn forged_step_changes_nothing() {
    let (t, _) = step_of(1, 3);
    let obs = Obs {
        reading: Some((0, true)),
        sampled: None,
        exited: false,
        cell: (0, 0),
    };
    let m = Msg::new(1, ROBOTS as u16, t / period(), Body::Step(Step { t, reward: 0.0, obs }));
    assert_unchanged(vec![Injection::message(Target::Robot(1), &m)], 1);
}

/// `Hello`s from "robot 0" as round 1 starts, without the run's secret: one with other
/// settings, one with the team's own fingerprint (which a strict world once took as a
/// restart it does not admit, and stopped), one signed with another run's key. The world
/// refuses them all (it counts them) and the run is unchanged.
#[test]
fn forged_hello_changes_nothing() {
    let hello = |fingerprint| Hello {
        nonce: 1,
        fingerprint,
        pid: 3,
        reserved: 0,
        sent_ns: 0,
        publisher: [0; 16],
        mac: [0; 32],
    };
    let mut other_key = hello(spec().fingerprint());
    fedaif::runtime::secret::RunSecret::generate().sign_hello(0, &mut other_key);
    let forged = [hello(2), hello(spec().fingerprint()), other_key];
    let injections = forged
        .iter()
        .map(|h| Injection::message(Target::World, &Msg::new(0, ROBOTS as u16, 0, Body::Hello(*h))))
        .collect();
    let report = run(injections, 1).unwrap_or_else(|e| panic!("the forged Hellos changed the run: {e}"));
    assert_eq!(report.unauthenticated_hellos, 3, "each is counted once");
}

/// A `Shutdown { last: true }` of round 0 to robot 1 as round 1 starts: the robot takes
/// a Shutdown of any round, reports and exits, and the world times out waiting for it.
#[test]
#[ignore = "finding: a robot obeys a forged Shutdown of any round and exits mid-episode; the world then fails"]
fn forged_shutdown_changes_nothing() {
    let m = Msg::new(1, ROBOTS as u16, 0, Body::Shutdown { last: true });
    assert_unchanged(vec![Injection::message(Target::Robot(1), &m)], 1);
}

/// A `RoundStart` to robot 1 for round 1 (its cell and order valid), published just
/// before the world's own: the robot plays round 1 on it, then takes the real one as a
/// second round 1 instead of refusing or ignoring it, and the team wedges until a phase
/// timeout.
#[test]
#[ignore = "finding: a robot plays a forged RoundStart that fits its round, then the real one as a second round; the run fails"]
fn forged_round_start_changes_nothing() {
    let rs = RoundStart {
        t: period(),
        state: (0, 3),
        order: (0..ROBOTS as u16).collect(),
    };
    let m = Msg::new(1, ROBOTS as u16, 1, Body::RoundStart(rs));
    assert_unchanged(vec![Injection::message(Target::Robot(1), &m)], 1);
}
