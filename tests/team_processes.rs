//! The multi-process team: the real `fedaif` executable started as a launcher, a world
//! and robot processes over iceoryx2. Every test bounds every process it starts with a
//! deadline, stops what it started, and checks that no iceoryx2 files are left behind.
//! The tests run one at a time (they compare the shared-memory folders before and after).

mod common;
use common::wait_with_deadline;
use common::{exe, iox_files, pids_with, run_bounded, soak_command, text};

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use fedaif::experiment::Arm;
use fedaif::experiment::rocksample::run_trial_traced;
use fedaif::testbed::rocksample::RsConfig;

static SERIAL: Mutex<()> = Mutex::new(());

/// Wait until `n` processes of run `run` are up (launcher, world and robots).
fn wait_for_team(run: &str, n: usize) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while pids_with(&format!("--run {run}")).len() < n {
        assert!(Instant::now() < deadline, "the team of run {run} did not start");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The process id of robot `id` of run `run` (there must be exactly one).
fn robot_pid(run: &str, id: usize) -> i32 {
    let pids = pids_with(&format!("robot --run {run} --id {id}"));
    assert_eq!(pids.len(), 1, "robot {id} of run {run}: {pids:?}");
    pids[0]
}

fn kill(pid: i32, sig: i32) {
    let _ = Command::new("kill")
        .arg(format!("-{sig}"))
        .arg(pid.to_string())
        .stderr(Stdio::null())
        .status();
}

fn team(run: &str, extra: &[&str]) -> Command {
    let mut c = Command::new(exe());
    c.args(["team", "--run", run, "--robots", "3", "--seed", "3", "--trial", "5"])
        .args(extra);
    c
}

#[test]
fn processes_reproduce_the_in_process_run_and_leave_nothing_behind() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let dir = std::env::temp_dir().join(format!("fedaif-eq-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for arm in ["CF-CP-exact", "CF-CP-mean", "NF-NP"] {
        let json = dir.join(format!("{arm}.json"));
        let run = format!("eq-{}-{arm}", std::process::id());
        let mut child = team(
            &run,
            &["--episodes", "3", "--arm", arm, "--json", json.to_str().unwrap()],
        )
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
        let status = wait_with_deadline(&mut child, Duration::from_secs(60), "the team");
        assert!(status.success(), "{arm}: {status}");
        let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(report["rejected_blocks"], 0);
        let cfg = RsConfig::new(7, 8, 3);
        let a = Arm::parse(arm, None).unwrap();
        for ep in report["episodes"].as_array().unwrap() {
            let trial = ep["trial"].as_u64().unwrap();
            let mut traces = Vec::new();
            let m = run_trial_traced(&cfg, 3, trial, &a, &mut |r| traces.push(r.clone()));
            assert_eq!(ep["reward"].as_f64().unwrap(), m.reward, "{arm} trial {trial}: reward");
            assert_eq!(ep["rounds"].as_u64().unwrap(), traces.len() as u64);
            // Actions, robot by robot, in step order.
            for robot in 0..3 {
                let want: Vec<String> = traces
                    .iter()
                    .flat_map(|r| r.actions.iter())
                    .filter(|(i, _, _)| *i == robot)
                    .map(|(_, t, a)| format!("{t}:{a:?}"))
                    .collect();
                let got: Vec<String> = ep["actions"][robot]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_str().unwrap().to_string())
                    .collect();
                assert_eq!(got, want, "{arm} trial {trial} robot {robot}: actions");
                let eta = &traces.last().unwrap().eta[robot];
                for (k, v) in ep["final_eta"][robot].as_array().unwrap().iter().enumerate() {
                    let v = v.as_f64().unwrap();
                    assert!(
                        (v - eta[k]).abs() <= 1e-12 * v.abs().max(1.0),
                        "{arm} robot {robot}: {v} vs {}",
                        eta[k]
                    );
                }
            }
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

#[test]
fn sigterm_to_the_launcher_stops_every_process() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let run = format!("term-{}", std::process::id());
    let mut child = team(&run, &["--episodes", "100000"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Wait until the world and the robots are up.
    wait_for_team(&run, 5);
    std::thread::sleep(Duration::from_millis(300));
    let sent = Instant::now();
    kill(child.id() as i32, 15);
    let status = wait_with_deadline(&mut child, Duration::from_secs(15), "the launcher after SIGTERM");
    assert_eq!(status.code(), Some(130), "{status}");
    // The launcher SIGKILLs what is still running after 3 s: the processes must have
    // obeyed SIGTERM well before that.
    assert!(
        sent.elapsed() < Duration::from_millis(2500),
        "stopping took {:?}",
        sent.elapsed()
    );
    assert!(pids_with(&format!("--run {run}")).is_empty(), "processes left running");
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

#[test]
fn a_dead_robot_is_reported_and_the_next_run_cleans_up_after_sigkill() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let run = format!("kill-{}", std::process::id());
    let mut child = team(&run, &["--episodes", "100000", "--phase-timeout", "5"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let robot1 = format!("--run {run} --id 1 ");
    let deadline = Instant::now() + Duration::from_secs(20);
    let pid = loop {
        if let Some(&p) = pids_with(&robot1).first() {
            break p;
        }
        assert!(Instant::now() < deadline, "robot 1 did not start");
        std::thread::sleep(Duration::from_millis(20));
    };
    std::thread::sleep(Duration::from_millis(300));
    let killed = Instant::now();
    kill(pid, 9);
    let status = wait_with_deadline(&mut child, Duration::from_secs(15), "the launcher after a robot died");
    let reported_after = killed.elapsed();
    assert!(!status.success());
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(
        err.contains("robot 1"),
        "the launcher's message does not name robot 1: {err}"
    );
    assert!(
        reported_after < Duration::from_secs(5),
        "reported after {reported_after:?}"
    );
    assert!(pids_with(&format!("--run {run}")).is_empty(), "processes left running");

    // Now SIGKILL a whole team, launcher included, so that nothing can clean up.
    let run2 = format!("crash-{}", std::process::id());
    let mut crash = team(&run2, &["--episodes", "100000"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_team(&run2, 5);
    std::thread::sleep(Duration::from_millis(200));
    // Children first: a launcher's death alone makes them exit cleanly (they ask the
    // kernel for SIGTERM when it dies), and this test wants a crash that leaves files.
    for p in pids_with(&format!("--run {run2}")) {
        if p != crash.id() as i32 {
            kill(p, 9);
        }
    }
    let crashed_launcher = crash.id();
    kill(crash.id() as i32, 9);
    wait_with_deadline(&mut crash, Duration::from_secs(5), "the killed launcher");
    let spec_file = std::env::temp_dir().join(format!("fedaif-{crashed_launcher}-{run2}.spec.json"));
    assert!(
        spec_file.exists(),
        "the killed launcher's specification file is left for the next run"
    );
    let deadline = Instant::now() + Duration::from_secs(5);
    while !pids_with(&format!("--run {run2}")).is_empty() {
        assert!(Instant::now() < deadline, "killed processes still listed");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_ne!(
        iox_files(),
        before,
        "a SIGKILLed team should leave stale files for the next run to clean"
    );
    // The next run starts cleanly, removes the dead nodes, and leaves nothing.
    let run3 = format!("after-{}", std::process::id());
    let mut next = team(&run3, &["--episodes", "2"]).stdout(Stdio::null()).spawn().unwrap();
    let status = wait_with_deadline(&mut next, Duration::from_secs(60), "the run after the crash");
    assert!(status.success(), "{status}");
    assert_eq!(iox_files(), before, "stale iceoryx2 files were not cleaned up");
    assert!(
        !spec_file.exists(),
        "the next run did not remove the killed launcher's specification file"
    );
}

#[test]
fn bad_arguments_are_refused_with_a_message() {
    for (args, needle) in [
        (vec!["team", "--robots", "0"], "--robots"),
        (vec!["team", "--robots", "257"], "--robots"),
        (vec!["team", "--testbed", "nosuch"], "rocksample"),
        (vec!["team", "--robots", "-1"], "at least 0"),
        (vec!["team", "--seed", "-1"], "at least 0"),
        (vec!["team", "--episodes", "-3"], "at least 0"),
        (vec!["team", "--phase-timeout", "-1"], "--phase-timeout"),
        (vec!["soak", "--drop", "-0.5"], "--drop"),
        (vec!["experiment", "rocksample", "--trials", "0"], "--trials"),
        (vec!["experiment", "rocksample", "--robots", "-2"], "at least 0"),
        (vec!["experiment", "foraging", "--robots", "-2"], "at least 0"),
        (vec!["experiment", "foraging", "--trials", "0"], "--trials"),
        (vec!["team", "--variant", "dirichlet"], "foraging only"),
        (vec!["team", "--testbed", "foraging", "--variant", "nosuch"], "binary"),
        (vec!["team", "--episodes", "300000000"], "episodes"),
        (vec!["team", "--arm", "Local"], "Local"),
        (vec!["team", "--map", "7x"], "--map"),
        (vec!["robot", "--run", "x", "--id", "7", "--robots", "3"], "--id 7"),
        (vec!["world", "--run", "bad/run"], "--run"),
        (vec!["team", "--drop", "0.1"], "--tolerate-faults"),
        (vec!["team", "--tolerate-faults", "--arm", "NF-NP"], "exact fusion"),
        (vec!["soak", "--minutes", "0"], "--minutes"),
        (vec!["soak", "--drop", "1.5"], "--drop"),
        (vec!["soak", "--kill-every", "-1"], "--kill-every"),
        (vec!["soak", "--link-drop", "0:9:0.5"], "--link-drop"),
        (vec!["soak", "--wait-ms", "0"], "--wait-ms"),
    ] {
        let out = Command::new(exe()).args(&args).output().unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn hostile_blocks_are_dropped_counted_and_change_no_belief() {
    use fedaif::family::{FamilyKind, SparseVec};
    use fedaif::runtime::iox2::{Iox2, Role};
    use fedaif::runtime::{Topic, Transport};
    use fedaif::wire::{self, BlockKind, BlockMeta, Encoding};

    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let run = format!("hostile-{}", std::process::id());
    let json = std::env::temp_dir().join(format!("fedaif-hostile-{}.json", std::process::id()));
    let _removed = common::RemovedAtEnd(json.clone());
    let mut child = team(&run, &["--episodes", "300", "--json", json.to_str().unwrap()])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_team(&run, 5);
    let valid = |sender: u16, idx: u32, v: f64| {
        let meta = BlockMeta {
            family: FamilyKind::Finite,
            kind: BlockKind::Realized,
            encoding: Encoding::F64,
            sender,
            round: 0,
            dim: 8,
        };
        wire::encode(&meta, &SparseVec::from_parts(vec![idx], vec![v]).unwrap()).unwrap()
    };
    let mut hostile: Vec<Vec<u8>> = Vec::new();
    hostile.push((0..50u8).map(|i| i.wrapping_mul(37)).collect()); // random bytes
    let mut b = valid(0, 1, 0.5);
    b[4] = 2; // version 2
    hostile.push(b);
    let mut b = valid(0, 1, 0.5);
    b[32] = 9; // index 9 of dimension 8
    hostile.push(b);
    let mut b = valid(0, 1, 0.5);
    b[40..48].copy_from_slice(&f64::NAN.to_le_bytes()); // NaN
    hostile.push(b);
    hostile.push(valid(99, 1, 0.5)); // unknown sender
    let injected = hostile.len() as u64;
    // The tap stays open (and subscribed) until the team is done.
    let status = {
        let mut tap = Iox2::open(&run, Role::Tap(0), 3).expect("a tap joins the team");
        // Wait until the world and the three robots (and this tap) subscribe to the blocks.
        let deadline = Instant::now() + Duration::from_secs(20);
        while tap.subscriber_count(Topic::Blocks) < 5 {
            assert!(Instant::now() < deadline, "the team did not subscribe");
            std::thread::sleep(Duration::from_millis(2));
        }
        for msg in &hostile {
            tap.publish(Topic::Blocks, msg.len(), &mut |buf| {
                buf.copy_from_slice(msg);
                Ok(())
            })
            .unwrap();
        }
        // A subscriber must keep reading (nothing is dropped silently, so a full buffer
        // would hold the team up): drain while the team runs.
        let deadline = Instant::now() + Duration::from_secs(120);
        loop {
            tap.poll(Duration::from_millis(20), &mut |_, _| {}).unwrap();
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                let _ = child.wait();
                panic!("the team did not finish within 120 s");
            }
        }
    };
    assert!(status.success(), "{status}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    std::fs::remove_file(&json).unwrap();
    assert_eq!(
        report["rejected_blocks"].as_u64().unwrap(),
        injected,
        "every hostile block is counted once"
    );
    // Counted by cause: random bytes, wrong version, index out of range, NaN, unknown sender.
    let causes = &report["rejected_by_cause"];
    for cause in ["UnsupportedVersion", "IndexOutOfRange", "NonFinite", "UnknownSender"] {
        assert_eq!(causes[cause].as_u64(), Some(1), "{cause}: {causes}");
    }
    let total: u64 = causes.as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(total, injected);
    // No belief changed: every episode still equals the in-process run.
    let cfg = RsConfig::new(7, 8, 3);
    let a = Arm::parse("CF-CP-exact", None).unwrap();
    for ep in report["episodes"].as_array().unwrap() {
        let trial = ep["trial"].as_u64().unwrap();
        let mut last = None;
        let m = run_trial_traced(&cfg, 3, trial, &a, &mut |r| last = Some(r.clone()));
        assert_eq!(ep["reward"].as_f64().unwrap(), m.reward);
        let last = last.unwrap();
        for robot in 0..3 {
            for (k, v) in ep["final_eta"][robot].as_array().unwrap().iter().enumerate() {
                assert_eq!(v.as_f64().unwrap(), last.eta[robot][k], "trial {trial} robot {robot}");
            }
        }
    }
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// The probe of a forger, over real processes: an observer (a tap, which holds a block
/// stream of its own) publishes well-formed realized blocks in robot 1's name, one round
/// ahead of robot 1 and with the ids robot 1 will use, all through a strict team's 1500
/// episodes; a second endpoint of robot 1 tries to take robot 1's stream. The second
/// endpoint is refused; the forged blocks change nothing (actions, rewards and final
/// natural parameters equal the in-process run bit for bit), every robot and the world
/// count them by cause, and nothing of robot 1's own is counted as wrong.
#[test]
fn a_forger_in_robot_1s_name_changes_nothing_and_is_counted_by_cause() {
    use fedaif::family::{FamilyKind, SparseVec};
    use fedaif::runtime::iox2::{Iox2, Role};
    use fedaif::runtime::{Topic, Transport, TransportError};
    use fedaif::wire::{self, BlockKind, BlockMeta, Encoding};

    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let run = format!("forger-{}", std::process::id());
    let json = std::env::temp_dir().join(format!("fedaif-forger-{}.json", std::process::id()));
    let _removed = common::RemovedAtEnd(json.clone());
    // Long enough (a few seconds) for the second robot 1's 2 s of retries to end while
    // robot 1 still holds its stream.
    const EPISODES: usize = 1500;
    let episodes = EPISODES.to_string();
    let mut child = team(&run, &["--episodes", &episodes, "--json", json.to_str().unwrap()])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_team(&run, 5);
    let forged_block = |round: u32| {
        let meta = BlockMeta {
            family: FamilyKind::Finite,
            kind: BlockKind::Realized,
            encoding: Encoding::F64,
            sender: 1,
            round,
            dim: 8,
        };
        wire::encode(&meta, &SparseVec::from_parts(vec![0, 3], vec![1e6, 5e5]).unwrap()).unwrap()
    };
    let (published, status, second) = {
        let mut tap = Iox2::open(&run, Role::Tap(0), 3).expect("a tap joins the team");
        let deadline = Instant::now() + Duration::from_secs(20);
        while tap.subscriber_count(Topic::Blocks) < 5 {
            assert!(Instant::now() < deadline, "the team did not subscribe");
            std::thread::sleep(Duration::from_millis(2));
        }
        // A second robot 1 cannot take robot 1's stream while robot 1 holds it: tried
        // once robot 1 has published (its publisher exists from then on).
        let mut second = None;
        let mut published = 0u64;
        let mut forged_rounds = std::collections::BTreeSet::new();
        let deadline = Instant::now() + Duration::from_secs(120);
        let status = loop {
            // Robot 1's blocks tell the round; the forger goes one round ahead.
            let mut ahead = Vec::new();
            tap.poll(Duration::from_millis(2), &mut |_, b| {
                if let Ok(v) = wire::decode(b) {
                    if v.meta().sender == 1 {
                        ahead.push(v.meta().round + 1);
                    }
                }
            })
            .unwrap();
            if second.is_none() && !ahead.is_empty() {
                // On a thread of its own: the refusal takes 2 s of retries, during which
                // the tap must go on reading (a strict team fails on a full reader).
                let run = run.clone();
                second = Some(std::thread::spawn(move || {
                    Iox2::open(&run, Role::Robot(1), 3).map(|_| ()).map_err(|e| match e {
                        TransportError::PublisherTaken { party, holder, .. } => format!("{party}: {holder}"),
                        other => format!("another error: {other}"),
                    })
                }));
            }
            for round in ahead {
                if forged_rounds.insert(round) {
                    let bytes = forged_block(round);
                    if tap
                        .publish(Topic::Blocks, bytes.len(), &mut |b| {
                            b.copy_from_slice(&bytes);
                            Ok(())
                        })
                        .is_ok()
                    {
                        published += 1;
                    }
                }
            }
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                let _ = child.wait();
                panic!("the team did not finish within 120 s");
            }
        };
        (published, status, second)
    };
    assert!(status.success(), "{status}");
    let holder = second
        .expect("the tap saw a block of robot 1")
        .join()
        .expect("the second robot 1 did not panic")
        .expect_err("a second publisher for robot 1's stream was created");
    assert!(holder.starts_with("robot 1: node \"fedaif-robot1-"), "{holder}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    std::fs::remove_file(&json).unwrap();
    assert!(published >= 30, "the forger published only {published} blocks");
    // The world counts what it read of them by cause, and nothing else.
    let causes = report["rejected_by_cause"].as_object().unwrap();
    let at_world = causes.get("ObserverStream").and_then(|v| v.as_u64()).unwrap_or(0);
    assert!(
        at_world >= 1 && at_world <= published,
        "{at_world} of {published}: {causes:?}"
    );
    assert_eq!(causes.len(), 1, "only the forged blocks are refused: {causes:?}");
    assert_eq!(report["rejected_blocks"].as_u64(), Some(at_world));
    // Every robot counts them (robot 1 too, which reads the tap's stream like the
    // others), and none refused anything else.
    let by_robot: Vec<u64> = report["resilience"]["forged_by_robot"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(by_robot.len(), 3);
    for (i, n) in by_robot.iter().enumerate() {
        assert!(*n >= 1 && *n <= published, "robot {i} counted {n} of {published}");
    }
    let robots = &report["resilience"]["robots"];
    assert_eq!(robots["rejected"].as_u64(), Some(0), "{robots}");
    // No belief changed: every episode equals the in-process run, bit for bit.
    common::assert_episodes_equal_in_process::<fedaif::testbed::rocksample::RockSample>(&report, EPISODES);
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

#[test]
fn a_robot_with_other_settings_is_refused_by_name() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let run = format!("mismatch-{}", std::process::id());
    // Both share one secret (a file of this test's own, removed at the end).
    let secret = std::env::temp_dir().join(format!("fedaif-test-{run}.secret"));
    let _ = std::fs::remove_file(&secret);
    let secret_arg = secret.to_str().unwrap();
    let mut world = Command::new(exe())
        .args(["world", "--run", &run, "--robots", "1", "--startup-timeout", "10"])
        .args(["--secret", secret_arg])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut robot = Command::new(exe())
        .args([
            "robot",
            "--run",
            &run,
            "--id",
            "0",
            "--robots",
            "1",
            "--map",
            "7x12",
            "--startup-timeout",
            "5",
            "--secret",
            secret_arg,
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let status = wait_with_deadline(&mut world, Duration::from_secs(20), "the world");
    assert!(!status.success());
    let mut err = String::new();
    std::io::Read::read_to_string(world.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(err.contains("robot 0 runs a different team configuration"), "{err}");
    let status = wait_with_deadline(&mut robot, Duration::from_secs(20), "the robot");
    assert!(!status.success());
    std::fs::remove_file(&secret).expect("the world created the secret file");
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// Run a soak of 3 robot processes of `testbed` for `minutes` under 20% loss, 2-round
/// delays, duplicates and reordering, with a robot killed by SIGKILL and restarted every
/// `kill_every` seconds, and check it: after repair every robot's belief is the
/// centralized posterior of what was published (1e-12), every ledger holds exactly the
/// published messages (none twice), no belief was ever improper, at least
/// `min_episodes` episodes ran, and nothing is left behind.
fn soak_check(testbed: &[&str], minutes: &str, kill_every: &str, min_episodes: usize) {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let tag = match testbed.last() {
        Some(&"dirichlet") => "dirichlet",
        Some(t) => t,
        None => "default",
    };
    let dir = std::env::temp_dir().join(format!("fedaif-soak-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("soak.json");
    let run = format!("soak-{tag}-{}", std::process::id());
    let mut cmd = soak_command(&run, minutes);
    cmd.args(testbed)
        .args(["--drop", "0.2", "--delay", "2", "--dup", "0.1", "--reorder"])
        .args(["--kill-every", kill_every])
        .args(["--phase-timeout", "3", "--json", json.to_str().unwrap()]);
    let (output, _) = run_bounded(&mut cmd, Duration::from_secs(80), "the soak");
    let (status, out, err) = (output.status, text(&output.stdout), text(&output.stderr));
    assert!(status.success(), "{tag}: {status}\n{out}\n{err}");
    assert!(err.contains("killed robot"), "{tag}: {err}");
    assert!(
        out.contains("faults and repair") && out.contains("properness violations 0"),
        "{tag}: {out}"
    );
    // A time-bounded soak says so in its header, and ends with one verdict line.
    let header = out.lines().next().unwrap();
    let seconds = (minutes.parse::<f64>().unwrap() * 60.0).round();
    assert!(
        header.contains(&format!("episodes until {seconds} s have passed")),
        "{header}"
    );
    let last = out.lines().last().unwrap();
    assert!(last.starts_with("soak PASS: "), "{last}");
    assert_eq!(out.matches("soak PASS").count() + out.matches("soak FAIL").count(), 1);
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(r["failures"].as_array().unwrap().len(), 0, "{tag}: {}", r["failures"]);
    let res = &r["resilience"];
    let robots = &res["robots"];
    for k in ["dropped", "delayed", "duplicated", "requests", "retransmitted"] {
        assert!(robots[k].as_u64().unwrap() > 0, "{tag}: {k}: {res}");
    }
    assert_eq!(robots["improper"], 0);
    assert!(res["crashes"].as_u64().unwrap() >= 1, "{tag}: {res}");
    assert!(res["recoveries"].as_u64().unwrap() >= 1, "{tag}: {res}");
    let episodes = r["episodes"].as_array().unwrap();
    assert!(episodes.len() >= min_episodes, "{tag}: {} episodes", episodes.len());
    for ep in episodes {
        let dev = ep["max_deviation"].as_f64().unwrap();
        assert!(dev <= 1e-12, "{tag} trial {}: deviation {dev}", ep["trial"]);
        assert_eq!(ep["ledger_mismatch"].as_array().unwrap().len(), 0);
        assert_eq!(ep["improper"].as_array().unwrap().len(), 0);
        assert!(ep["published"].as_u64().unwrap() > 0);
        // Every robot that reported holds the same bits.
        let etas = ep["final_eta"].as_array().unwrap();
        assert!(!etas.is_empty());
        assert!(etas.iter().all(|e| e == &etas[0]), "{tag} trial {}", ep["trial"]);
    }
    assert!(pids_with(&format!("--run {run}")).is_empty(), "processes left running");
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// The CI soak of RockSample: 25 s, a robot killed every 10 s.
#[test]
fn soak_with_losses_delays_duplicates_and_a_killed_robot() {
    soak_check(&["--testbed", "rocksample"], "0.42", "10", 3);
}

/// The same soak of both foraging variants (binary: finite-class log-odds and consumed
/// sites; Dirichlet: counts and claims), 12 s each, a robot killed every 5 s.
#[test]
fn foraging_soaks_repair_to_the_centralized_posterior() {
    soak_check(&["--testbed", "foraging"], "0.2", "5", 3);
    soak_check(&["--testbed", "foraging", "--variant", "dirichlet"], "0.2", "5", 3);
}

/// A forged retransmission over real processes: robot 0 is an insider (it holds the
/// run's secret and its own publisher) that lies whenever it repairs, republishing its
/// teammates' realized blocks with one value changed. Its copies carry the right ids and
/// come from an admitted publisher, so only their content gives them away: the digests
/// of the world's manifest. Robots 1 and 2 refuse them (counted as forged relays), the
/// world refuses them (ForgedRelay, and nothing else), and every belief still ends at
/// the centralized posterior, bit for bit across the team.
#[test]
fn retransmissions_changed_by_a_lying_robot_are_refused_by_their_digest() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let run = format!("liar-{}", std::process::id());
    let json = std::env::temp_dir().join(format!("fedaif-liar-{}.json", std::process::id()));
    let _removed = common::RemovedAtEnd(json.clone());
    let mut cmd = soak_command(&run, "0.2");
    cmd.args(["--drop", "0.3", "--corrupt-relays", "0", "--phase-timeout", "3"])
        .args(["--json", json.to_str().unwrap()]);
    let (output, _) = run_bounded(&mut cmd, Duration::from_secs(60), "the soak");
    let (status, out, err) = (output.status, text(&output.stdout), text(&output.stderr));
    assert!(status.success(), "{status}\n{out}\n{err}");
    // Robot 0 says at each episode's end how many blocks it has changed so far.
    let lies: u64 = err
        .lines()
        .filter_map(|l| l.split("robot 0: republished ").nth(1))
        .filter_map(|l| l.split(' ').next()?.parse().ok())
        .max()
        .unwrap_or_else(|| panic!("robot 0 did not say how often it lied: {err}"));
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(r["failures"].as_array().unwrap().len(), 0, "{}", r["failures"]);
    let res = &r["resilience"];
    assert!(res["robots"]["retransmitted"].as_u64().unwrap() > 0, "{res}");
    // The teammates refused robot 0's copies; robot 0 got only honest ones.
    let by_robot: Vec<u64> = res["forged_relays_by_robot"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(by_robot.len(), 3);
    assert_eq!(by_robot[0], 0, "{by_robot:?}");
    assert!(by_robot[1] + by_robot[2] >= 1, "{by_robot:?} of {lies} lies");
    assert!(by_robot[1] + by_robot[2] <= 2 * lies, "{by_robot:?} of {lies} lies");
    assert_eq!(res["robots"]["rejected"].as_u64(), Some(0), "{res}");
    // The world read them on robot 0's stream and refused them by cause, and nothing else.
    let causes = r["rejected_by_cause"].as_object().unwrap();
    let at_world = causes.get("ForgedRelay").and_then(|v| v.as_u64()).unwrap_or(0);
    assert!(at_world >= 1 && at_world <= lies, "{at_world} of {lies}: {causes:?}");
    assert_eq!(causes.len(), 1, "only the lies are refused: {causes:?}");
    let episodes = r["episodes"].as_array().unwrap();
    assert!(episodes.len() >= 3, "{} episodes", episodes.len());
    for ep in episodes {
        let dev = ep["max_deviation"].as_f64().unwrap();
        assert!(dev <= 1e-12, "trial {}: deviation {dev}", ep["trial"]);
        let etas = ep["final_eta"].as_array().unwrap();
        assert!(etas.iter().all(|e| e == &etas[0]), "trial {}", ep["trial"]);
    }
    assert!(pids_with(&format!("--run {run}")).is_empty(), "processes left running");
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// Continues and stops a stopped process when the test ends, passed or failed: SIGTERM
/// (it removes its files), SIGKILL if it is still there after 5 s.
struct Stopped(i32);

impl Drop for Stopped {
    fn drop(&mut self) {
        kill(self.0, 15);
        kill(self.0, 18); // SIGCONT
        let alive = || Path::new(&format!("/proc/{}", self.0)).exists();
        let grace = Instant::now() + Duration::from_secs(5);
        while alive() && Instant::now() < grace {
            std::thread::sleep(Duration::from_millis(20));
        }
        kill(self.0, 9);
    }
}

/// A phase's own timeout is the one that counts: a strict team whose --phase-timeout
/// is 60 s but whose act, fusion, round and repair phases may take 1 to 4 s (only the
/// commit phase keeps 60 s), with robot 1 stopped (SIGSTOP) at a random moment of the
/// run. Whatever phase the team was in, the run fails within seconds naming that
/// phase's timeout (with one timeout for every phase it would wait 60 s), and every
/// process stops and leaves no iceoryx2 files.
#[test]
fn a_stopped_robot_fails_a_strict_run_after_the_timeout_of_its_phase() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let run = format!("phase-{}", std::process::id());
    let mut child = team(&run, &["--episodes", "1000000", "--phase-timeout", "60"])
        .args(["--timeout", "act=1", "--timeout", "fusion=2"])
        .args(["--timeout", "round=3", "--timeout", "repair=4"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_team(&run, 5);
    std::thread::sleep(Duration::from_millis(500));
    let robot = robot_pid(&run, 1);
    let _stopped = Stopped(robot);
    assert!(child.try_wait().unwrap().is_none(), "the team ended before the stop");
    let stopped_at = Instant::now();
    kill(robot, 19); // SIGSTOP
    let status = wait_with_deadline(&mut child, Duration::from_secs(30), "the team with a stopped robot");
    let took = stopped_at.elapsed();
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    println!("the run failed {took:?} after the stop:\n{err}");
    assert!(!status.success(), "a strict run with a stopped robot succeeded: {err}");
    // The world gives up on the actions (robot 1's, or its teammates' too, when they
    // were waiting for robot 1's anticipated message), or the world or a robot on
    // robot 1's realized message, end-of-episode report or repair, whichever comes
    // first. The commit phase (60 s) must never be the one named: the bound below
    // would catch it, and so does this.
    let named = ["act", "fusion", "round", "repair"]
        .iter()
        .any(|p| err.contains(&format!("(the {p} timeout)")) || err.contains(&format!("({p} phase)")));
    assert!(
        named,
        "the failure does not name the act, fusion, round or repair timeout: {err}"
    );
    assert!(
        !err.contains("(commit phase)") && !err.contains("(the commit timeout)"),
        "{err}"
    );
    assert!(took < Duration::from_secs(20), "{took:?}: {err}");
    let deadline = Instant::now() + Duration::from_secs(10);
    while !pids_with(&format!("--run {run}")).is_empty() {
        assert!(Instant::now() < deadline, "processes left running");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// Results are never lost at the end of a run: `--json` into a path that cannot be
/// written (under a regular file) is refused before any process starts, naming the path;
/// A team too large for the machine's memory is refused before any process starts (the
/// kernel would otherwise kill its robots one by one), naming the size and the memory; a
/// small team with the same memory runs. The memory available is set by the test hook.
#[test]
fn a_team_too_large_for_the_memory_is_refused_before_it_starts() {
    for cmd in ["team", "soak"] {
        let run = format!("mem-{cmd}-{}", std::process::id());
        let (out, took) = run_bounded(
            Command::new(exe())
                .args([cmd, "--run", &run, "--robots", "200"])
                .env(fedaif::runtime::launcher::MEM_AVAILABLE_VAR, "2000"),
            Duration::from_secs(20),
            "a team too large",
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{cmd}: {err}");
        assert!(
            err.contains("--robots 200") && err.contains("2000 MB are available"),
            "{cmd}: {err}"
        );
        assert!(took < Duration::from_secs(10), "{cmd}: refused after {took:?}");
        assert!(
            pids_with(&format!("--run {run}")).is_empty(),
            "{cmd}: processes started"
        );
    }
    let (out, _) = run_bounded(
        Command::new(exe())
            .args(["team", "--robots", "2", "--episodes", "1"])
            .env(fedaif::runtime::launcher::MEM_AVAILABLE_VAR, "2000"),
        Duration::from_secs(60),
        "a small team",
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// `--json` into a directory that does not exist yet creates it and writes the results.
#[test]
fn unwritable_outputs_are_refused_before_the_team_starts() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(format!("fedaif-out-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let bad = file.join("results.json");
    let run = format!("out-{}", std::process::id());
    let started = Instant::now();
    let mut child = team(&run, &["--json", bad.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = wait_with_deadline(&mut child, Duration::from_secs(20), "the refused team");
    assert!(!status.success());
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(err.contains("--json") && err.contains("a-file"), "{err}");
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "refused only after {:?}",
        started.elapsed()
    );
    assert!(pids_with(&format!("--run {run}")).is_empty(), "a process was started");
    // A missing directory is created, and the results are written into it.
    let good = dir.join("new").join("deeper").join("results.json");
    let run = format!("out2-{}", std::process::id());
    let mut child = team(&run, &["--json", good.to_str().unwrap()])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let status = wait_with_deadline(&mut child, Duration::from_secs(60), "the team");
    assert!(status.success(), "{status}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&good).unwrap()).unwrap();
    assert_eq!(report["episodes"].as_array().unwrap().len(), 1);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every registered testbed as a team of real processes over iceoryx2 equals its
/// in-process run of the same seed: rewards, every robot's actions, and the final
/// natural parameters bit for bit (f64 encoding).
#[test]
fn every_testbed_as_processes_equals_its_in_process_run() {
    use fedaif::testbed::{Testbed, TestbedName, Visit};

    struct Check<'a>(&'a Path);
    impl Visit for Check<'_> {
        type Out = ();
        fn visit<T: Testbed>(self) {
            let json = self.0.join(format!("{}.json", T::NAME));
            let run = format!("every-{}-{}", T::NAME, std::process::id());
            // The Dirichlet variant is named as a user would: foraging with --variant.
            let testbed: &[&str] = match T::NAME {
                "foraging-dirichlet" => &["--testbed", "foraging", "--variant", "dirichlet"],
                name => &["--testbed", name],
            };
            let mut child = team(&run, testbed)
                .args(["--episodes", "2", "--json", json.to_str().unwrap()])
                .stdout(Stdio::null())
                .spawn()
                .unwrap();
            let status = wait_with_deadline(&mut child, Duration::from_secs(60), "the team");
            assert!(status.success(), "{}: {status}", T::NAME);
            let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
            // Compared with the in-process run at the launcher's defaults, as `team` passes them.
            common::assert_equals_in_process::<T>(&report);
        }
    }

    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let dir = std::env::temp_dir().join(format!("fedaif-every-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for &t in TestbedName::ALL {
        t.visit(Check(&dir));
    }
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// Bytes of shared memory the fedaif files in /dev/shm occupy (allocated pages, as
/// `du` counts them).
fn shm_bytes() -> u64 {
    use std::os::unix::fs::MetadataExt;
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with("fedaif_"))
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.blocks() * 512)
                .sum()
        })
        .unwrap_or(0)
}

/// The advertised largest team, 64 RockSample robots (65 processes on however many cores
/// the machine has), runs two episodes, stays under 512 MB of shared memory while it
/// runs, and leaves nothing behind.
#[test]
fn a_team_of_64_robots_runs_two_episodes() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let run = format!("big-{}", std::process::id());
    let mut c = Command::new(exe());
    c.args([
        "team",
        "--run",
        &run,
        "--robots",
        "64",
        "--episodes",
        "2",
        "--seed",
        "3",
    ])
    .args(["--startup-timeout", "120", "--phase-timeout", "60"])
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    let mut child = c.spawn().unwrap();
    let mut out = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut out, &mut s).unwrap();
        s
    });
    let mut err = child.stderr.take().unwrap();
    let err_reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut err, &mut s).unwrap();
        s
    });
    let started = Instant::now();
    let limit = Duration::from_secs(300);
    let mut peak = 0;
    let status = loop {
        peak = peak.max(shm_bytes());
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the team of 64 did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let stdout = reader.join().unwrap();
    let stderr = err_reader.join().unwrap();
    assert!(status.success(), "{status}: {stderr}");
    assert!(stdout.contains("64 robots"), "{stdout}");
    assert_eq!(stdout.matches("  trial ").count(), 2, "{stdout}");
    eprintln!(
        "64 robots, 2 episodes: {:.1} s, peak fedaif shared memory {:.0} MB",
        started.elapsed().as_secs_f64(),
        peak as f64 / 1e6
    );
    assert!(peak < 512 << 20, "peak shared memory {peak} B");
    assert!(stderr.lines().count() <= 2, "stderr is not quiet: {stderr}");
    assert!(pids_with(&format!("--run {run}")).is_empty(), "processes left running");
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// What a crash leaves (dead nodes; a connection file a robot was creating when it was
/// killed, 0 bytes and write-only; a node entry without a monitor) and a launcher killed
/// while it cleaned up do not hold up the next run: it starts, finishes within 30 s, and
/// removes them all.
#[test]
fn leftovers_of_a_robot_killed_while_connecting_do_not_block_the_next_run() {
    use std::os::unix::fs::PermissionsExt;
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Start from a clean state (an earlier failed test may have left some of the same).
    fedaif::runtime::cleanup::clean_now();
    let before = iox_files();
    let run = format!("leftover-{}", std::process::id());
    let mut crash = team(&run, &["--episodes", "100000"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_team(&run, 5);
    let robot1 = pids_with(&format!("--run {run} --id 1 "))[0];
    let of_robot1 = |p: &PathBuf| {
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        name.ends_with(".connection")
            && name
                .split(['_', '.'])
                .filter_map(|x| x.parse::<u128>().ok())
                .any(|id| (id >> 64) as u32 == robot1 as u32)
    };
    let deadline = Instant::now() + Duration::from_secs(20);
    while !iox_files().iter().any(of_robot1) {
        assert!(Instant::now() < deadline, "robot 1 made no connection");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(200));
    for p in pids_with(&format!("--run {run}")) {
        if p != crash.id() as i32 {
            kill(p, 9);
        }
    }
    kill(crash.id() as i32, 9);
    wait_with_deadline(&mut crash, Duration::from_secs(5), "the killed launcher");
    let deadline = Instant::now() + Duration::from_secs(5);
    while !pids_with(&format!("--run {run}")).is_empty() {
        assert!(Instant::now() < deadline, "killed processes still listed");
        std::thread::sleep(Duration::from_millis(20));
    }
    // Robot 1 "was creating" one of its connections: 0 bytes, write-only, as iceoryx2
    // leaves a connection between its creation and its initialization.
    let new: Vec<PathBuf> = iox_files().difference(&before).cloned().collect();
    let robot1_conn = new
        .iter()
        .find(|p| of_robot1(p))
        .expect("a connection of robot 1")
        .clone();
    std::fs::File::create(&robot1_conn).unwrap();
    std::fs::set_permissions(&robot1_conn, std::fs::Permissions::from_mode(0o200)).unwrap();
    // A node entry of robot 1 without a monitor (killed between the two), made a minute old.
    let node_id: u128 = (9u128 << 96) | ((robot1 as u128) << 64) | 12345;
    let orphan = PathBuf::from(format!("/tmp/iceoryx2/nodes/{node_id}"));
    std::fs::create_dir_all(&orphan).unwrap();
    std::fs::write(orphan.join("fedaif_node.details"), b"").unwrap();
    let _ = Command::new("touch").args(["-d", "1 minute ago"]).arg(&orphan).status();
    // A launcher killed while it cleans up (it starts with the clean-up).
    let mut killed = team(&format!("{run}-cut"), &[])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(30));
    let _ = killed.kill();
    let _ = killed.wait();
    std::thread::sleep(Duration::from_millis(200));
    for p in pids_with(&format!("--run {run}-cut")) {
        kill(p, 9);
    }
    // The next run starts, finishes and cleans everything up.
    let started = Instant::now();
    let mut next = team(&format!("{run}-next"), &["--episodes", "2"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = wait_with_deadline(&mut next, Duration::from_secs(30), "the run after the leftovers");
    let mut err = String::new();
    std::io::Read::read_to_string(next.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "{status}: {err}");
    eprintln!(
        "the run after the leftovers took {:.1} s",
        started.elapsed().as_secs_f64()
    );
    assert!(!robot1_conn.exists(), "the half-created connection is left");
    assert!(!orphan.exists(), "the node entry without a monitor is left");
    assert!(!err.contains("No config file"), "{err}");
    let deadline = Instant::now() + Duration::from_secs(5);
    while !pids_with(&format!("--run {run}")).is_empty() {
        assert!(Instant::now() < deadline, "processes left running");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// Results that cannot be written where asked at the end of a run (the directory was
/// replaced by a file meanwhile) are written to a named fallback file instead.
#[test]
fn results_that_cannot_be_written_are_saved_in_a_fallback_file() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(format!("fedaif-fallback-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_file(&dir);
    let json = dir.join("results.json");
    let run = format!("fallback-{}", std::process::id());
    let mut child = team(&run, &["--episodes", "1000", "--json", json.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_team(&run, 5);
    // The world has checked the path at its start; replace the directory after that.
    std::thread::sleep(Duration::from_millis(1000));
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::write(&dir, b"now a file").unwrap();
    let status = wait_with_deadline(&mut child, Duration::from_secs(60), "the team");
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    std::fs::remove_file(&dir).unwrap();
    assert!(!status.success(), "the failed write is reported: {err}");
    let saved = err
        .split("saved in ")
        .nth(1)
        .and_then(|r| r.split(" instead").next())
        .unwrap_or_else(|| panic!("no fallback named: {err}"));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(saved).unwrap()).unwrap();
    assert_eq!(report["episodes"].as_array().unwrap().len(), 1000);
    std::fs::remove_file(saved).unwrap();
    assert!(pids_with(&format!("--run {run}")).is_empty(), "processes left running");
}

/// The report's text: singular and plural, the summary with its legend, and after a
/// SIGINT the partial report of what completed, one line from the launcher and status 130.
#[test]
fn the_report_ends_with_a_summary_and_sigint_prints_what_completed() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let run = format!("text-{}", std::process::id());
    let out = Command::new(exe())
        .args(["team", "--run", &run, "--robots", "1", "--episodes", "3"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.starts_with("fedaif team: RockSample 7x8, 1 robot, arm CF-CP-exact, 3 episodes, seed 1\n"),
        "{text}"
    );
    let summary = text
        .split("\nsummary over 3 episodes\n")
        .nth(1)
        .unwrap_or_else(|| panic!("{text}"));
    assert!(
        summary.contains("reward (team total)") && summary.contains(" ± "),
        "{summary}"
    );
    assert!(
        summary.contains("KL(robot || central)") && summary.contains("bytes per round"),
        "{summary}"
    );
    assert!(
        summary.contains("legend\n  arm CF-CP-exact = exact fusion"),
        "{summary}"
    );
    assert!(
        summary.contains("near 0: the robots hold the central belief"),
        "{summary}"
    );
    // The block table's columns line up with its header.
    let lines: Vec<&str> = text.lines().collect();
    let head = lines.iter().position(|l| l.starts_with("blocks by kind")).unwrap();
    let count_end = lines[head].find("count").unwrap() + "count".len();
    for row in lines[head + 1..].iter().take_while(|l| !l.starts_with("  per round")) {
        let digits_end = row[..count_end].trim_end().len();
        assert_eq!(digits_end, count_end, "misaligned row {row:?} under {:?}", lines[head]);
    }

    let run = format!("text-int-{}", std::process::id());
    let mut child = team(&run, &["--episodes", "100000"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_team(&run, 5);
    std::thread::sleep(Duration::from_millis(800));
    kill(child.id() as i32, 2);
    let status = wait_with_deadline(&mut child, Duration::from_secs(20), "the interrupted team");
    let mut out = String::new();
    std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut out).unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(130), "{status}");
    assert_eq!(err.lines().count(), 1, "one line on stderr: {err}");
    assert!(err.starts_with("fedaif: interrupted"), "{err}");
    let done = out.matches("\n  trial ").count();
    assert!(done > 0, "no episode in the partial report: {out}");
    assert!(
        out.contains(&format!(
            "interrupted by a signal: the report covers the {done} episode"
        )),
        "{out}"
    );
    assert!(out.contains(&format!("summary over {done} episode")), "{out}");
    assert!(pids_with(&format!("--run {run}")).is_empty(), "processes left running");
}

/// `scripts/start-team.sh` without a role prints its usage (the comment block, without
/// the script's code) and exits 2, without building anything.
#[test]
fn start_team_usage_is_the_comment_block_only() {
    let out = Command::new("bash")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/start-team.sh"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("scripts/start-team.sh world"), "{text}");
    assert!(!text.contains("set -euo"), "{text}");
    assert!(!text.lines().any(|l| l.starts_with('#')), "{text}");
}

/// A process that does not know the run's secret says Hello as robot 1, with the team's
/// own fingerprint (unsigned, and signed with another key), before the real robots
/// start: the world answers none of them, counts each, and the team then runs exactly
/// as the in-process run. The world and robots are started by hand, pointed at one
/// secret file; nothing is left behind.
#[test]
fn a_hello_without_the_runs_secret_is_refused_and_counted() {
    use fedaif::runtime::iox2::{Iox2, Role};
    use fedaif::runtime::protocol::{Body, Hello, Message};
    use fedaif::runtime::secret::RunSecret;
    use fedaif::runtime::{Topic, Transport};
    use fedaif::testbed::rocksample::RockSample;

    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let run = format!("forged-hello-{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("fedaif-{run}"));
    std::fs::create_dir_all(&dir).unwrap();
    let spec = common::rs_spec("CF-CP-exact", 3, 2);
    let spec_file = dir.join("team.spec.json");
    let file = serde_json::json!({
        "testbed": "rocksample",
        "spec": serde_json::from_str::<serde_json::Value>(&spec.to_json()).unwrap(),
    });
    std::fs::write(&spec_file, file.to_string()).unwrap();
    let secret = dir.join("run.secret");
    RunSecret::create(&secret).unwrap();
    let json = dir.join("world.json");
    let party = |role: &[&str]| {
        let mut c = Command::new(exe());
        c.args(role)
            .args(["--run", &run, "--spec", spec_file.to_str().unwrap()])
            .args(["--secret", secret.to_str().unwrap()])
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        c
    };
    let mut world = party(&["world"])
        .args(["--json", json.to_str().unwrap()])
        .spawn()
        .unwrap();
    // The forger: an endpoint of robot 1 (before robot 1 exists) saying Hello.
    let forged = {
        let mut forger = Iox2::open(&run, Role::Robot(1), 3).expect("the forger opens robot 1's endpoint");
        let hello = |mac| Hello {
            nonce: 99,
            fingerprint: spec.fingerprint(),
            pid: 4242,
            reserved: 0,
            sent_ns: 0,
            publisher: [0; 16],
            mac,
        };
        let mut other_key = hello([0; 32]);
        RunSecret::generate().sign_hello(1, &mut other_key);
        let (mut sent, mut answers) = (0u64, 0usize);
        let deadline = Instant::now() + Duration::from_millis(600);
        while Instant::now() < deadline {
            for h in [hello([0; 32]), other_key] {
                let bytes = Message::<RockSample>::new(1, 3, 0, Body::Hello(h)).to_bytes();
                forger
                    .publish(Topic::Actions, bytes.len(), &mut |b| {
                        b.copy_from_slice(&bytes);
                        Ok(())
                    })
                    .unwrap();
                sent += 1;
            }
            forger
                .poll(Duration::from_millis(30), &mut |t, _| {
                    answers += usize::from(t == Topic::Control)
                })
                .unwrap();
        }
        assert_eq!(answers, 0, "the world answered a Hello without the run's secret");
        sent
    };
    let mut robots: Vec<_> = (0..3)
        .map(|i| party(&["robot", "--id", &i.to_string()]).spawn().unwrap())
        .collect();
    let status = wait_with_deadline(&mut world, Duration::from_secs(60), "the world");
    let mut err = String::new();
    std::io::Read::read_to_string(world.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "{status}: {err}");
    assert!(err.contains("refused a Hello as robot 1 (claiming pid 4242)"), "{err}");
    for (i, r) in robots.iter_mut().enumerate() {
        assert!(wait_with_deadline(r, Duration::from_secs(20), &format!("robot {i}")).success());
    }
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    // Every forged Hello the world read is counted (a few sent as it stopped polling for
    // Hellos may go unread), and no other message was refused.
    let counted = report["unauthenticated_hellos"].as_u64().unwrap();
    assert!(counted >= 2 && counted <= forged, "{counted} of {forged}");
    assert_eq!(report["rejected_control"].as_u64(), Some(0));
    let a = Arm::parse("CF-CP-exact", None).unwrap();
    let episodes = report["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 2);
    for ep in episodes {
        let m = run_trial_traced(
            &RsConfig::new(7, 8, 3),
            3,
            ep["trial"].as_u64().unwrap(),
            &a,
            &mut |_| {},
        );
        assert_eq!(ep["reward"].as_f64().unwrap(), m.reward, "the run changed");
    }
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// A termination request buried among other signals still stops the robot promptly:
/// the robot is stopped (SIGSTOP), sent SIGTERM, then SIGURG and SIGCONT, which iceoryx2
/// also catches and which are delivered after SIGTERM when it resumes. iceoryx2 keeps
/// only the last signal it caught; fedaif keeps a sticky termination flag beside it, so
/// the robot stops within seconds, not at the next phase timeout (60 s here). (The
/// binary before the flag also stopped in this test on this machine: the loss is a race
/// this test does not force; the test guards the behaviour, the flag the cause.)
#[test]
fn a_termination_request_followed_by_another_signal_is_not_lost() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let run = format!("sticky-{}", std::process::id());
    let mut child = Command::new(exe())
        .args(["team", "--testbed", "monitoring", "--run", &run, "--robots", "3"])
        .args(["--episodes", "200", "--phase-timeout", "60"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_team(&run, 5);
    // Let the team get into its rounds (past the handshake).
    std::thread::sleep(Duration::from_millis(1500));
    let robot = robot_pid(&run, 1);
    let sent = Instant::now();
    let py = format!(
        "import os, signal, time; os.kill({0}, signal.SIGSTOP); time.sleep(0.05); \
         os.kill({0}, signal.SIGTERM); os.kill({0}, signal.SIGURG); os.kill({0}, signal.SIGCONT)",
        robot
    );
    assert!(Command::new("python3").args(["-c", &py]).status().unwrap().success());
    while Path::new(&format!("/proc/{}", robot)).exists() && sent.elapsed() < Duration::from_secs(20) {
        // A zombie until the launcher reaps it: its state is Z.
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", robot)).unwrap_or_default();
        if stat.split(") ").nth(1).is_some_and(|s| s.starts_with('Z')) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let took = sent.elapsed();
    kill(child.id() as i32, 15);
    let _ = wait_with_deadline(&mut child, Duration::from_secs(30), "the team");
    assert!(took < Duration::from_secs(5), "the robot took {took:?} to stop");
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// A tap the test stopped: killed (which a stopped process also obeys) if the test
/// panics before it has ended.
struct StoppedTap(Option<std::process::Child>);

impl Drop for StoppedTap {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// An observer cannot hold up a team: a `fedaif tap` stopped with SIGSTOP for 30 s in
/// the middle of a strict team's run. The team goes on at the speed it had before the
/// stop (measured by a second observer in this test), finishes, and exits 0; the tap,
/// continued, says how many blocks it lost and reads on to the team's end.
#[test]
fn a_tap_stopped_for_30_s_does_not_hold_up_a_strict_team() {
    use fedaif::runtime::iox2::Observer;

    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    // The team's usual speed on this machine, from a short run without taps.
    let start = Instant::now();
    let mut base = team(&format!("tapbase-{}", std::process::id()), &["--episodes", "200"])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    assert!(wait_with_deadline(&mut base, Duration::from_secs(60), "the baseline team").success());
    let per_episode = start.elapsed().as_secs_f64() / 200.0;
    // Long enough to outlast the stop by about 45 s at the baseline's speed, so that it
    // still outlasts it when the team runs up to twice as fast as the short baseline
    // did (a baseline slowed by other work on the machine once left the team only 33 s).
    let episodes = ((75.0 / per_episode) as usize).clamp(400, 400_000);
    let run = format!("tapstop-{}", std::process::id());
    let started = Instant::now();
    let mut child = team(&run, &["--episodes", &episodes.to_string()])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_team(&run, 5);
    let mut watcher = Observer::open(&run, Duration::from_secs(20)).expect("the test's observer");
    let mut tap = StoppedTap(Some(
        Command::new(exe())
            .args(["tap", "--run", &run, "--timeout", "300"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    ));
    let tap_pid = tap.0.as_ref().unwrap().id() as i32;
    let stderr = tap.0.as_mut().unwrap().stderr.take().unwrap();
    let said = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    // Count the blocks the team publishes in a window (the test's own observer reads on).
    let mut count_for = |d: Duration| {
        let (until, mut n) = (Instant::now() + d, 0u64);
        while Instant::now() < until {
            if watcher
                .next(Duration::from_millis(20))
                .expect("the test's observer reads")
                .is_some()
            {
                n += 1;
            }
        }
        n as f64 / d.as_secs_f64()
    };
    let with_tap = count_for(Duration::from_secs(3));
    kill(tap_pid, 19); // SIGSTOP
    let stopped_at = Instant::now();
    let while_stopped = count_for(Duration::from_secs(30));
    let team_running = child.try_wait().unwrap().is_none();
    kill(tap_pid, 18); // SIGCONT
    let status = wait_with_deadline(&mut child, Duration::from_secs(240), "the team");
    let took = started.elapsed().as_secs_f64();
    let tap_status = wait_with_deadline(tap.0.as_mut().unwrap(), Duration::from_secs(30), "the tap");
    tap.0 = None;
    let said = said.join().unwrap();
    let expected = per_episode * episodes as f64;
    println!(
        "blocks/s with the tap reading {with_tap:.0}, while it was stopped {while_stopped:.0}; \
         {episodes} episodes in {took:.1} s ({expected:.1} s at the baseline's speed); the tap: {}",
        said.lines().last().unwrap_or("")
    );
    assert!(status.success(), "the team failed: {status}");
    assert!(
        team_running,
        "the team ended within {:?} of the stop",
        stopped_at.elapsed()
    );
    assert!(with_tap > 0.0, "the test's observer saw nothing");
    assert!(
        while_stopped >= 0.5 * with_tap,
        "the team slowed from {with_tap:.0} to {while_stopped:.0} blocks/s while the tap was stopped"
    );
    assert!(took < 2.0 * expected + 15.0, "{took:.1} s against {expected:.1} s");
    assert!(tap_status.success(), "the tap: {tap_status}: {said}");
    let lost: u64 = said
        .lines()
        .filter_map(|l| l.strip_prefix("tap: lost ")?.split(' ').next()?.parse::<u64>().ok())
        .sum();
    assert!(lost > 0, "a tap stopped for 30 s lost nothing? {said}");
    assert!(said.contains("the team has ended"), "{said}");
    drop(watcher);
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// A robot whose clock is 5 s ahead of the host's (as one on another host may be): with
/// `--clock-offsets on` the world puts its readings on the world's clock by the offset
/// its handshake estimated, which is within half the handshake's round trip of the true
/// -5 s, and the commitment hops stay in milliseconds; read as they are
/// (`--clock-offsets off`), the hops into and out of that robot are off by 5 s.
#[test]
fn clock_offsets_from_the_handshake_put_a_skewed_robot_on_the_worlds_clock() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    const SKEW: i64 = 5_000_000_000;
    let mut hops = Vec::new();
    for mode in ["on", "off"] {
        let json = std::env::temp_dir().join(format!("fedaif-clock-{mode}-{}.json", std::process::id()));
        let _removed = common::RemovedAtEnd(json.clone());
        let run = format!("clock-{mode}-{}", std::process::id());
        let mut child = team(
            &run,
            &[
                "--episodes",
                "3",
                "--clock-offsets",
                mode,
                "--json",
                json.to_str().unwrap(),
            ],
        )
        .env(fedaif::runtime::launcher::CLOCK_SKEW_VAR, format!("1:{SKEW}"))
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
        let status = wait_with_deadline(&mut child, Duration::from_secs(60), "the team");
        let mut stdout = String::new();
        std::io::Read::read_to_string(&mut child.stdout.take().unwrap(), &mut stdout).unwrap();
        assert!(status.success(), "{mode}: {status}\n{stdout}");
        let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let offsets = r["clocks"]["offsets"].as_array().unwrap();
        assert_eq!(offsets.len(), 3);
        // Estimated either way; used only when on.
        for (i, o) in offsets.iter().enumerate() {
            let (offset, rtt) = (o["offset_ns"].as_i64().unwrap(), o["round_trip_ns"].as_i64().unwrap());
            let truth = if i == 1 { -SKEW } else { 0 };
            assert!(
                (offset - truth).abs() <= rtt / 2 + 1,
                "{mode}: robot {i}: offset {offset} ns, round trip {rtt} ns, true offset {truth}"
            );
        }
        assert_eq!(
            r["clocks"]["read_on"],
            if mode == "on" { "estimated offsets" } else { "one clock" }
        );
        if mode == "on" {
            assert!(
                stdout.contains("clock offsets (world − robot") && stdout.contains("NTP-style"),
                "{stdout}"
            );
        }
        hops.push(r["latency_us"]["hop"]["max"].as_f64().unwrap());
    }
    // Corrected: a hop is at most the largest estimate's error plus a real hop; as they
    // are, the hop into robot 1 reads 5 s more than it took.
    assert!(hops[0] < 1e6, "corrected hops up to {} µs", hops[0]);
    assert!(hops[1] > 4e6, "uncorrected hops only up to {} µs", hops[1]);
    assert_eq!(iox_files(), before, "shared-memory files left behind");
}
