//! Regression tests of hazards of the team runtime, one test each: a forged round start
//! off the map, a team larger than 64, global round numbers at the edge of `u32`, a plan
//! index that does not fit the wire, and an encoder that refuses a message.
//!
//! (A delayed block due past `u32::MAX` in the fault injector is tested in
//! `src/runtime/faults.rs`.)

use std::time::{Duration, Instant};

use fedaif::family::{Dirichlet, DirichletPlan, FamilyKind, Finite, FinitePlan, Reading};
use fedaif::plan::{Epistemic, PlanCodec};
use fedaif::round::{RoundTrace, run_trial_traced};
use fedaif::runtime::protocol::{Body, Message, RoundStart};
use fedaif::runtime::{Addressee, InProc, TeamSettings, TeamSpec, Topic, Transport, TransportError, WorldReport};
use fedaif::testbed::CodecError;
use fedaif::testbed::rocksample::{Action, RockSample, RsConfig};
use fedaif::wire::{self, BlockKind, BlockMeta, Encoding};

mod common;

type Spec = TeamSpec<RockSample>;

fn settings(config: RsConfig, arm: &str, episodes: u64) -> TeamSettings<RsConfig> {
    TeamSettings {
        config,
        seed: 7,
        trial: 1,
        episodes,
        arm: arm.into(),
        encoding: Encoding::F64,
        startup_timeout: Duration::from_secs(5),
        phase_timeout: Duration::from_secs(5),
        phases: Default::default(),
        tolerant: false,
        wait: Duration::from_millis(100),
    }
}

/// Every episode of `report` equals the in-process experiment of its trial: reward
/// (`==`), rounds, every robot's actions, final natural parameters bit for bit.
fn assert_equals_in_process(spec: &Spec, report: &WorldReport) {
    assert_eq!(report.episodes.len() as u64, spec.episodes());
    for ep in &report.episodes {
        let mut rounds: Vec<RoundTrace<Action>> = Vec::new();
        let m = run_trial_traced::<RockSample>(spec.config(), spec.seed(), ep.trial, spec.arm(), &mut |r| {
            rounds.push(r.clone())
        });
        let last = rounds.last().expect("a round was played");
        assert_eq!(ep.reward, m.reward, "trial {}: reward", ep.trial);
        assert_eq!(ep.rounds as usize, rounds.len(), "trial {}: rounds", ep.trial);
        let mut actions = vec![Vec::new(); spec.robots()];
        for r in &rounds {
            for (i, t, a) in &r.actions {
                actions[*i].push((*t, format!("{a:?}")));
            }
        }
        assert_eq!(ep.actions.len(), actions.len(), "trial {}: action logs", ep.trial);
        for (i, (team, inproc)) in ep.actions.iter().zip(&actions).enumerate() {
            assert_eq!(team, inproc, "trial {}: robot {i}'s actions", ep.trial);
        }
        assert_eq!(
            ep.final_eta.len(),
            spec.robots(),
            "trial {}: every robot reported",
            ep.trial
        );
        for (i, eta) in ep.final_eta.iter().enumerate() {
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(eta),
                bits(&last.eta[i]),
                "trial {}: robot {i}'s final eta",
                ep.trial
            );
        }
    }
}

/// A round start for robot `robot` with its cell at `(x, 0)`, as bytes.
fn round_start(team: u16, robot: u16, round: u32, t: u32, x: i32) -> Vec<u8> {
    Message::<RockSample>::new(
        robot,
        team,
        round,
        Body::RoundStart(RoundStart {
            t,
            state: (x, 0),
            order: (0..team).collect(),
        }),
    )
    .to_bytes()
}

/// A forged round start whose cell is far off the map (x = 65535) is refused by the
/// control decoder as out of range; published to every robot by an intruder during a
/// run, it is counted in the robots' refused control messages and changes nothing.
#[test]
fn a_round_start_off_the_map_is_refused_and_changes_nothing() {
    let spec = &Spec::new(settings(RsConfig::new(7, 8, 3), "CF-CP-exact", 1)).unwrap();
    let (cfg, team) = (spec.config(), spec.team());

    // The decoder: the same message with an on-map cell decodes; x = 65535 does not.
    let fine = round_start(team, 1, 0, 0, 6);
    assert!(Message::<RockSample>::decode(cfg, team, &fine).is_ok());
    let forged = round_start(team, 1, 0, 0, 65535);
    assert_eq!(forged.len(), fine.len());
    assert_eq!(&forged[24..26], &[0xff, 0xff], "x travels as u16 65535");
    let e = Message::<RockSample>::decode(cfg, team, &forged).unwrap_err();
    assert_eq!(e.cause(), "OutOfRange", "{e}");
    assert!(
        matches!(
            &e,
            fedaif::runtime::protocol::ControlError::Field(CodecError::OutOfRange { value: 65535, .. })
        ),
        "{e:?}"
    );

    // Over the in-process transport, during a run: an intruder (on the block topic
    // alone) sends each robot a forged round start for round 1 just before the world
    // sends the real one.
    let period = cfg.period;
    let act = Box::new(move |end: &mut InProc| {
        for i in 0..team {
            let msg = round_start(team, i, 1, period, 65535);
            end.publish_to(
                Topic::Control,
                &[Addressee::Robot(usize::from(i))],
                msg.len(),
                &mut |b| {
                    b.copy_from_slice(&msg);
                    Ok(())
                },
            )
            .expect("publish");
        }
        usize::from(team)
    });
    let intruder = common::Intrusion {
        topics: vec![Topic::Blocks],
        round: 1,
        act,
    };
    let run = common::run_inproc(spec, Some(intruder), Duration::from_secs(60));
    let sent = run.intruder;
    let report = run.report();
    assert_eq!(sent, Some(3), "the intruder sent one to every robot");
    assert_eq!(
        report.resilience.robots.rejected_control, 3,
        "each robot refused its forged round start"
    );
    assert_eq!(report.rejected_control, 0, "nothing reached the world");
    assert_equals_in_process(spec, &report);
}

/// The map of the 70-robot team: a grid side of at least 70 so that the robots start
/// in distinct cells of the west edge, enough rocks that few robots plan for the same
/// one, and a horizon of 4 rounds (the test profile is not a release build).
const SIZE: i32 = 72;
const ROCKS: usize = 200;
const HORIZON: u32 = 20;

/// A team of 70 robots (more than 64: no robot set fits a 64-bit word) on a map wide
/// enough that every robot starts in a cell of its own, with enough rocks that no plan
/// pooled at a robot passes the plan limits: it runs to the end over the in-process
/// transport and equals the in-process experiment.
#[test]
fn a_team_of_70_robots_equals_the_in_process_experiment() {
    let mut config = RsConfig::new(SIZE, ROCKS, 70);
    config.horizon = HORIZON;
    let spec = &Spec::new(settings(config, "CF-CP-exact", 1)).unwrap();
    assert_eq!(spec.robots(), 70);
    let starts = fedaif::testbed::rocksample::Layout::draw(&config, spec.seed(), spec.trial()).starts;
    let distinct: std::collections::BTreeSet<_> = starts.iter().collect();
    assert_eq!(distinct.len(), 70, "start cells differ");
    let started = Instant::now();
    let report = common::run_inproc::<RockSample>(spec, None, Duration::from_secs(300)).report();
    eprintln!("70 robots: team {:?}", started.elapsed());
    let ep = &report.episodes[0];
    assert_eq!(ep.reported.len(), 70);
    assert_eq!(report.rejected_blocks, 0);
    // Every plan was used whole (none refused for the limits): the comparison is fair.
    assert_eq!(report.resilience.robots.rejected, 0, "{:?}", report.resilience.robots);
    assert!(ep.ledger_mismatch.is_empty() && ep.improper.is_empty());
    let started = Instant::now();
    assert_equals_in_process(spec, &report);
    eprintln!("70 robots: in-process {:?}", started.elapsed());
}

/// 70 robots on RS(11, 11) share 11 start cells, and many plan readings of the same
/// rocks: the pooled anticipated messages at a robot pass the plan limits
/// (`PlanLimits::max_support`). Every driver then plans without the epistemic part of
/// the message that passes them (the agent applies the bound, in-process and in a
/// robot process alike), so the two runs are still equal, and neither enumerates an
/// exponential sum.
#[test]
fn a_team_whose_pooled_plans_pass_the_limits_equals_the_in_process_experiment() {
    let mut config = RsConfig::new(11, 11, 70);
    config.horizon = 10;
    let spec = &Spec::new(settings(config, "CF-CP-exact", 1)).unwrap();
    let report = common::run_inproc::<RockSample>(spec, None, Duration::from_secs(300)).report();
    assert!(
        report.resilience.robots.rejected > 0,
        "the pooled plans passed the limits somewhere (else this tests nothing)"
    );
    assert_equals_in_process(spec, &report);
}

/// `TeamSpec::new` refuses an episode count whose global round numbers (including the
/// shutdown round after the last episode) overflow `u32`, and at the largest accepted
/// count the last episode's rounds are numbered exactly.
#[test]
fn global_rounds_fit_u32_at_the_largest_accepted_episode_count() {
    for (horizon, period) in [(100, 5), (7, 2), (1, 1), (1 << 20, 3)] {
        let mut config = RsConfig::new(7, 8, 3);
        (config.horizon, config.period) = (horizon, period);
        let rounds = u64::from(config.rounds());
        let largest = u64::from(u32::MAX) / rounds - 1;
        let at = |episodes: u64| {
            let mut s = settings(config, "CF-CP-exact", episodes);
            s.trial = 0;
            Spec::new(s)
        };
        let spec = at(largest).unwrap_or_else(|e| panic!("{rounds} rounds, {largest} episodes: {e}"));
        let e = at(largest + 1).unwrap_err().to_string();
        assert!(e.contains("episodes") && e.contains(&largest.to_string()), "{e}");
        for episodes in [u64::MAX, u64::MAX / 2, u64::from(u32::MAX) + 1] {
            assert!(at(episodes).is_err(), "{episodes} episodes of {rounds} rounds");
        }
        let r = spec.rounds();
        assert_eq!(u64::from(r), rounds);
        let last = spec.global_round(largest - 1, r - 1);
        assert_eq!(u64::from(last), (largest - 1) * rounds + rounds - 1);
        assert_eq!(spec.episode_of(last), largest - 1);
        // The shutdown after the last episode is numbered past its last round.
        let shutdown = spec.global_round(largest - 1, r);
        assert_eq!(u64::from(shutdown), largest * rounds);
        assert_eq!(shutdown, last + 1);
        assert_eq!(spec.global_round(0, 0), 0);
    }
}

fn finite_block(dim: u32) -> BlockMeta {
    BlockMeta {
        family: FamilyKind::Finite,
        kind: BlockKind::PlannedReadings,
        encoding: Encoding::F64,
        sender: 0,
        round: 0,
        dim,
    }
}

/// Encode `plan`'s epistemic part as the robot does (plan codec, then the wire encoder
/// into a buffer of exactly the block's length); the block, or the refusal of the codec
/// or of the wire encoder.
fn encode_plan<F: PlanCodec>(
    family: &F,
    plan: &Epistemic<F::Plan>,
    meta: impl Fn(BlockKind) -> BlockMeta,
) -> Result<Vec<u8>, String> {
    let (mut idx, mut val) = (Vec::new(), Vec::new());
    let kind = family
        .encode_epistemic(plan, &mut idx, &mut val)
        .map_err(|e| e.to_string())?;
    let meta = meta(kind);
    let mut buf = vec![0u8; wire::block_len(idx.len(), meta.encoding)];
    wire::encode_entries_into(&mut buf, &meta, &idx, &val)
        .map(|_| buf)
        .map_err(|e| e.to_string())
}

/// A plan reading an unknown whose index does not fit `u16` (70000), or one past the
/// rocks, is refused by the encoder (no panic); in particular it is never sent as
/// 70000 mod 65536 = 4464, a valid rock of a family with more unknowns than that.
#[test]
fn a_plan_index_past_the_unknowns_is_refused_not_truncated() {
    for unknowns in [8usize, 5000] {
        let f = Finite::binary(unknowns).unwrap();
        let dim = unknowns as u32;
        for bad in [70_000u32, unknowns as u32, 65_535, 65_536] {
            let plan = Epistemic::Plan(FinitePlan::new(vec![Reading::new(1, 0.9), Reading::new(bad, 0.8)]));
            let r = encode_plan(&f, &plan, |_| finite_block(dim));
            assert!(
                r.is_err(),
                "{unknowns} unknowns: a reading of unknown {bad} was encoded"
            );
        }
        // The valid part alone encodes, and reads back as sent.
        let plan = Epistemic::Plan(FinitePlan::new(vec![Reading::new(1, 0.9)]));
        let block = encode_plan(&f, &plan, |_| finite_block(dim)).unwrap();
        let view = wire::decode(&block).unwrap();
        assert_eq!(view.iter().collect::<Vec<_>>(), vec![(1, 0.9)]);
    }
    // A Dirichlet plan's context index likewise.
    let d = Dirichlet::new(vec![3, 3]).unwrap();
    let plan = Epistemic::Plan(DirichletPlan {
        visits: vec![(70_000, 2)],
    });
    let r = encode_plan(&d, &plan, |kind| BlockMeta {
        family: FamilyKind::Dirichlet,
        kind,
        dim: 2,
        ..finite_block(2)
    });
    assert!(r.is_err(), "a visit of context 70000 was encoded");
}

/// The same with a family of 65536 unknowns, the most the wire allows: an index that
/// does not fit `u16` (70000) must be refused by the plan codec, not saturated to 65535,
/// which would then be a valid unknown.
#[test]
fn a_plan_index_past_u16_is_refused_with_the_most_unknowns_the_wire_allows() {
    let unknowns = wire::MAX_DIM as usize;
    let f = Finite::binary(unknowns).unwrap();
    let plan = Epistemic::Plan(FinitePlan::new(vec![Reading::new(70_000, 0.8)]));
    let r = encode_plan(&f, &plan, |_| finite_block(wire::MAX_DIM));
    if let Ok(block) = &r {
        let sent: Vec<(u32, f64)> = wire::decode(block).unwrap().iter().collect();
        panic!("a reading of unknown 70000 was encoded as {sent:?}");
    }
}

/// An encoder that refuses a message sends nothing: `publish` returns its error, and no
/// other endpoint receives anything (not even the bytes written before the refusal).
#[test]
fn an_encoding_error_sends_nothing() {
    let mut ends = InProc::team(&[
        vec![Topic::Actions, Topic::Blocks],
        vec![Topic::Control, Topic::Blocks],
        vec![Topic::Control, Topic::Blocks],
    ]);
    let mut b = ends.pop().unwrap();
    let mut a = ends.pop().unwrap();
    let mut world = ends.pop().unwrap();
    let refuse = |buf: &mut [u8]| {
        buf[..4].copy_from_slice(b"FAIE");
        Err(TransportError::Encode("refused by the test".into()))
    };
    let mut received = Vec::new();
    for topic in [Topic::Blocks, Topic::Control, Topic::Actions] {
        let e = world.publish(topic, 64, &mut { refuse }).unwrap_err();
        assert!(
            matches!(&e, TransportError::Encode(m) if m.to_string() == "refused by the test"),
            "{e}"
        );
        let e = world
            .publish_to(topic, &[Addressee::Robot(0), Addressee::Robot(1)], 64, &mut { refuse })
            .unwrap_err();
        assert!(matches!(e, TransportError::Encode(_)), "{e}");
        let e = a.publish(topic, 64, &mut { refuse }).unwrap_err();
        assert!(matches!(e, TransportError::Encode(_)), "{e}");
    }
    // The robot side's real encoder: a block the wire refuses (an index past the dimension).
    let meta = finite_block(8);
    let len = wire::block_len(1, Encoding::F64);
    let e = a
        .publish(Topic::Blocks, len, &mut |buf| {
            wire::encode_entries_into(buf, &meta, &[8], &[0.9])
                .map(|_| ())
                .map_err(|e| TransportError::Encode(Box::new(e)))
        })
        .unwrap_err();
    assert!(matches!(e, TransportError::Encode(_)), "{e}");
    for end in [&mut world, &mut a, &mut b] {
        let n = end
            .poll(Duration::from_millis(50), &mut |t, m| received.push((t, m.to_vec())))
            .unwrap();
        assert_eq!(n, 0);
    }
    assert!(received.is_empty(), "{received:?}");
    // The endpoints still work: a message that encodes arrives whole, once.
    world
        .publish(Topic::Blocks, 4, &mut |buf| {
            buf.copy_from_slice(b"good");
            Ok(())
        })
        .unwrap();
    for end in [&mut a, &mut b] {
        let n = end
            .poll(Duration::from_millis(50), &mut |t, m| received.push((t, m.to_vec())))
            .unwrap();
        assert_eq!(n, 1);
    }
    assert_eq!(
        received,
        vec![(Topic::Blocks, b"good".to_vec()), (Topic::Blocks, b"good".to_vec())]
    );
}
