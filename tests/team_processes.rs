//! The multi-process team: the real `fedaif` executable started as a launcher, a world
//! and robot processes over iceoryx2. Every test bounds every process it starts with a
//! deadline, stops what it started, and checks that no iceoryx2 files are left behind.
//! The tests run one at a time (they compare the shared-memory folders before and after).

mod common;
use common::wait_with_deadline;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use fedaif::experiment::Arm;
use fedaif::experiment::rocksample::run_trial_traced;
use fedaif::testbed::rocksample::RsConfig;

static SERIAL: Mutex<()> = Mutex::new(());

fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_fedaif")
}

/// The iceoryx2 files of fedaif: `/dev/shm/fedaif_*` and everything under the iceoryx2
/// root, except the one global management file iceoryx2 keeps per prefix by design.
fn iox_files() -> BTreeSet<PathBuf> {
    fn walk(p: &Path, out: &mut BTreeSet<PathBuf>) {
        if let Ok(rd) = std::fs::read_dir(p) {
            for e in rd.flatten() {
                let path = e.path();
                if path.is_dir() {
                    walk(&path, out);
                } else {
                    out.insert(path);
                }
            }
        }
    }
    let mut out = BTreeSet::new();
    walk(Path::new("/tmp/iceoryx2"), &mut out);
    if let Ok(rd) = std::fs::read_dir("/dev/shm") {
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if name.starts_with("fedaif_") && !name.ends_with("global_mgmt") {
                out.insert(e.path());
            }
        }
    }
    out
}

/// Pids of the processes whose command line mentions `needle`.
fn pids_with(needle: &str) -> Vec<i32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        if let Ok(cmd) = std::fs::read(format!("/proc/{pid}/cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains(needle) && cmd.contains(exe()) {
                out.push(pid);
            }
        }
    }
    out
}

/// Wait until `n` processes of run `run` are up (launcher, world and robots).
fn wait_for_team(run: &str, n: usize) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while pids_with(&format!("--run {run}")).len() < n {
        assert!(Instant::now() < deadline, "the team of run {run} did not start");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn kill(pid: i32, sig: i32) {
    let _ = Command::new("kill")
        .arg(format!("-{sig}"))
        .arg(pid.to_string())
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

#[test]
fn a_robot_with_other_settings_is_refused_by_name() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let run = format!("mismatch-{}", std::process::id());
    let mut world = Command::new(exe())
        .args(["world", "--run", &run, "--robots", "1", "--startup-timeout", "10"])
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
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// The CI soak (issue 7): a real team of 3 robot processes for 25 s under 20% loss,
/// 2-round delays, duplicates and reordering, with a robot killed by SIGKILL and
/// restarted every 10 s. After repair every robot's belief is the centralized posterior
/// of what was published (1e-12), every ledger holds exactly the published messages
/// (none twice), no belief was ever improper, and nothing is left behind.
#[test]
fn soak_with_losses_delays_duplicates_and_a_killed_robot() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let dir = std::env::temp_dir().join(format!("fedaif-soak-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("soak.json");
    let run = format!("soak-{}", std::process::id());
    let mut child = Command::new(exe())
        .args([
            "soak",
            "--run",
            &run,
            "--robots",
            "3",
            "--seed",
            "5",
            "--minutes",
            "0.42",
        ])
        .args([
            "--drop",
            "0.2",
            "--delay",
            "2",
            "--dup",
            "0.1",
            "--reorder",
            "--kill-every",
            "10",
        ])
        .args(["--phase-timeout", "3", "--json", json.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = wait_with_deadline(&mut child, Duration::from_secs(80), "the soak");
    let mut out = String::new();
    let mut err = String::new();
    std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut out).unwrap();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "{status}\n{out}\n{err}");
    assert!(err.contains("killed robot"), "{err}");
    assert!(
        out.contains("faults and repair") && out.contains("properness violations 0"),
        "{out}"
    );
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(r["failures"].as_array().unwrap().len(), 0, "{}", r["failures"]);
    let res = &r["resilience"];
    let robots = &res["robots"];
    for k in ["dropped", "delayed", "duplicated", "requests", "retransmitted"] {
        assert!(robots[k].as_u64().unwrap() > 0, "{k}: {res}");
    }
    assert_eq!(robots["improper"], 0);
    assert!(res["crashes"].as_u64().unwrap() >= 1, "{res}");
    assert!(res["recoveries"].as_u64().unwrap() >= 1, "{res}");
    let episodes = r["episodes"].as_array().unwrap();
    assert!(episodes.len() >= 3, "{} episodes", episodes.len());
    for ep in episodes {
        let dev = ep["max_deviation"].as_f64().unwrap();
        assert!(dev <= 1e-12, "trial {}: deviation {dev}", ep["trial"]);
        assert_eq!(ep["ledger_mismatch"].as_array().unwrap().len(), 0);
        assert_eq!(ep["improper"].as_array().unwrap().len(), 0);
        assert!(ep["published"].as_u64().unwrap() > 0);
        // Every robot that reported holds the same bits.
        let etas = ep["final_eta"].as_array().unwrap();
        assert!(!etas.is_empty());
        assert!(etas.iter().all(|e| e == &etas[0]), "trial {}", ep["trial"]);
    }
    assert!(pids_with(&format!("--run {run}")).is_empty(), "processes left running");
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
}

/// Results are never lost at the end of a run: `--json` into a path that cannot be
/// written (under a regular file) is refused before any process starts, naming the path;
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
    use fedaif::testbed::{Testbed, TestbedArgs, TestbedName, Visit};

    struct Check<'a>(&'a Path);
    impl Visit for Check<'_> {
        type Out = ();
        fn visit<T: Testbed>(self) {
            let json = self.0.join(format!("{}.json", T::NAME));
            let run = format!("every-{}-{}", T::NAME, std::process::id());
            let mut child = team(
                &run,
                &[
                    "--testbed",
                    T::NAME,
                    "--episodes",
                    "2",
                    "--json",
                    json.to_str().unwrap(),
                ],
            )
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
            let status = wait_with_deadline(&mut child, Duration::from_secs(60), "the team");
            assert!(status.success(), "{}: {status}", T::NAME);
            let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
            // The launcher's defaults, as `team` above passes them.
            let cfg = T::configure(&TestbedArgs {
                map: "7x8".into(),
                robots: 3,
                prior_logodds: 0.0,
                field: None,
                truncate: None,
            })
            .unwrap();
            let arm = Arm::parse("CF-CP-exact", None).unwrap();
            assert_eq!(report["episodes"].as_array().unwrap().len(), 2, "{}", T::NAME);
            for ep in report["episodes"].as_array().unwrap() {
                let trial = ep["trial"].as_u64().unwrap();
                let mut traces = Vec::new();
                let m = fedaif::round::run_trial_traced::<T>(&cfg, 3, trial, &arm, &mut |r| traces.push(r.clone()));
                assert_eq!(ep["reward"].as_f64().unwrap(), m.reward, "{} trial {trial}", T::NAME);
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
                    assert_eq!(got, want, "{} trial {trial} robot {robot}: actions", T::NAME);
                    let eta: Vec<f64> = ep["final_eta"][robot]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|v| v.as_f64().unwrap())
                        .collect();
                    assert_eq!(
                        eta,
                        traces.last().unwrap().eta[robot],
                        "{} trial {trial} robot {robot}",
                        T::NAME
                    );
                }
            }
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
