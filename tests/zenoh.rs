//! The multi-process team over the Zenoh transport (`--transport zenoh`, cargo feature
//! `zenoh`), on loopback: the real `fedaif` executable as a launcher, a world and robot
//! processes. Every test bounds every process it starts with a deadline and stops it, and
//! uses a run identifier and a TCP port of its own, so the tests may run in parallel.
#![cfg(feature = "zenoh")]

mod common;
use common::{exe, pids_with, run_bounded, soak_command, text};

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use fedaif::runtime::iox2::Role;
use fedaif::runtime::transport::TransportError;
use fedaif::runtime::zenoh::{Zenoh, ZenohOptions, default_port};
use fedaif::runtime::{Addressee, Topic, Transport};

/// A loopback TCP port that nobody listens on now (the kernel's choice of a free one).
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a loopback port");
    l.local_addr().expect("its address").port()
}

/// The Zenoh endpoint of a free loopback port.
fn endpoint() -> String {
    format!("tcp/127.0.0.1:{}", free_port())
}

/// A scratch directory of this test's own (removed by the caller).
fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fedaif-zenoh-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Every registered testbed as a team of real processes over Zenoh on loopback equals
/// its in-process run of the same seed: rewards, every robot's actions, and the final
/// natural parameters bit for bit (f64 encoding).
#[test]
fn every_testbed_over_zenoh_equals_its_in_process_run() {
    use fedaif::testbed::{Testbed, TestbedName, Visit};

    struct Check<'a>(&'a Path);
    impl Visit for Check<'_> {
        type Out = ();
        fn visit<T: Testbed>(self) {
            let json = self.0.join(format!("{}.json", T::NAME));
            let run = format!("zeq-{}-{}", T::NAME, std::process::id());
            let testbed: &[&str] = match T::NAME {
                "foraging-dirichlet" => &["--testbed", "foraging", "--variant", "dirichlet"],
                name => &["--testbed", name],
            };
            let listen = endpoint();
            let mut cmd = Command::new(exe());
            cmd.args(["team", "--run", &run, "--robots", "3", "--seed", "3", "--trial", "5"])
                .args(testbed)
                .args(["--transport", "zenoh", "--zenoh-listen", &listen])
                .args(["--episodes", "2", "--json", json.to_str().unwrap()]);
            let (out, _) = run_bounded(&mut cmd, Duration::from_secs(90), "the team over Zenoh");
            assert!(
                out.status.success(),
                "{}: {}\n{}\n{}",
                T::NAME,
                out.status,
                text(&out.stdout),
                text(&out.stderr)
            );
            assert!(pids_with(&format!("--run {run}")).is_empty(), "processes left running");
            let stdout = text(&out.stdout);
            assert!(
                stdout.contains("CLOCK_MONOTONIC") && stdout.contains("all four hold"),
                "the report says what its latencies mean over Zenoh: {stdout}"
            );
            let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
            common::assert_equals_in_process::<T>(&report);
        }
    }

    let dir = scratch("every");
    for &t in TestbedName::ALL {
        t.visit(Check(&dir));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A world or robot process of run `run` with the secret file `secret`.
fn party(role: &[&str], run: &str, secret: &Path) -> Command {
    let mut c = Command::new(exe());
    c.args(role)
        .args(["--run", run, "--robots", "2", "--secret", secret.to_str().unwrap()])
        .args(["--transport", "zenoh"]);
    c
}

/// A configuration file that Zenoh cannot read, one that is missing, and an endpoint
/// that is not one are refused at once, naming what is wrong; a robot whose world is
/// unreachable fails when its stated time (the startup timeout) is up, saying where it
/// tried, instead of hanging.
#[test]
fn bad_zenoh_settings_fail_clearly_and_in_time() {
    let dir = scratch("bad");
    let secret = dir.join("run.secret");
    let run = format!("zbad-{}", std::process::id());

    // JSON5 that does not parse.
    let broken = dir.join("broken.json5");
    std::fs::write(&broken, "{ mode: \"peer\", listen: { endpoints: [ }").unwrap();
    // A well-formed file with a field Zenoh does not know.
    let unknown = dir.join("unknown.json5");
    std::fs::write(&unknown, "{ mode: \"peer\", no_such_setting: 1 }").unwrap();
    let missing = dir.join("missing.json5");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec!["--zenoh-config".into(), broken.display().to_string()],
            "broken.json5",
        ),
        (
            vec!["--zenoh-config".into(), unknown.display().to_string()],
            "unknown.json5",
        ),
        (
            vec!["--zenoh-config".into(), missing.display().to_string()],
            "missing.json5",
        ),
        (
            vec!["--zenoh-listen".into(), "tcp/no-port-here".into()],
            "tcp/no-port-here",
        ),
    ];
    for (args, names) in &cases {
        for role in [&["world"][..], &["robot", "--id", "0"][..]] {
            let (out, took) = run_bounded(
                party(role, &run, &secret).args(args),
                Duration::from_secs(20),
                "a process with a bad Zenoh setting",
            );
            let err = text(&out.stderr);
            assert!(!out.status.success(), "{role:?} {args:?}: succeeded\n{err}");
            assert!(err.contains("Zenoh") && err.contains(names), "{role:?} {args:?}: {err}");
            assert!(took < Duration::from_secs(5), "{role:?} {args:?}: took {took:?}");
        }
    }

    // Nobody listens on the port: the robot tries for its startup timeout (2 s), then
    // fails within the grace of 2 s more.
    let listen = endpoint();
    let (out, took) = run_bounded(
        party(&["robot", "--id", "1"], &run, &secret).args(["--zenoh-listen", &listen, "--startup-timeout", "2"]),
        Duration::from_secs(20),
        "a robot whose world is unreachable",
    );
    let err = text(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains(&format!("reaching the world at {listen}")) && err.contains("2.0 s"),
        "{err}"
    );
    assert!(took >= Duration::from_secs(2), "gave up after {took:?}, before its 2 s");
    assert!(took < Duration::from_secs(6), "took {took:?}");
    assert!(pids_with(&format!("--run {run}")).is_empty(), "processes left running");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A short soak over Zenoh: 3 robots under 20% loss, 2-round delays, duplicates and
/// reordering, a robot killed by SIGKILL and restarted every 5 s; after repair every
/// robot's belief is the centralized posterior (1e-12), every ledger the data log.
#[test]
fn a_soak_over_zenoh_repairs_to_the_centralized_posterior() {
    let dir = scratch("soak");
    let json = dir.join("soak.json");
    let run = format!("zsoak-{}", std::process::id());
    let listen = endpoint();
    let mut cmd = soak_command(&run, "0.2");
    cmd.args(["--transport", "zenoh", "--zenoh-listen", &listen])
        .args(["--drop", "0.2", "--delay", "2", "--dup", "0.1", "--reorder"])
        .args(["--kill-every", "5", "--phase-timeout", "3"])
        .args(["--json", json.to_str().unwrap()]);
    let (out, _) = run_bounded(&mut cmd, Duration::from_secs(80), "the soak over Zenoh");
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert!(out.status.success(), "{}\n{stdout}\n{stderr}", out.status);
    assert!(stderr.contains("killed robot"), "{stderr}");
    let last = stdout.lines().last().unwrap_or_default();
    assert!(last.starts_with("soak PASS: "), "{last}");
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(r["failures"].as_array().unwrap().len(), 0, "{}", r["failures"]);
    let res = &r["resilience"];
    for k in ["dropped", "duplicated", "requests", "retransmitted"] {
        assert!(res["robots"][k].as_u64().unwrap() > 0, "{k}: {res}");
    }
    assert_eq!(res["robots"]["improper"], 0);
    assert!(res["crashes"].as_u64().unwrap() >= 1, "{res}");
    assert!(res["recoveries"].as_u64().unwrap() >= 1, "{res}");
    let episodes = r["episodes"].as_array().unwrap();
    assert!(episodes.len() >= 2, "{} episodes", episodes.len());
    for ep in episodes {
        let dev = ep["max_deviation"].as_f64().unwrap();
        assert!(dev <= 1e-12, "trial {}: deviation {dev}", ep["trial"]);
        assert_eq!(ep["ledger_mismatch"].as_array().unwrap().len(), 0);
        let etas = ep["final_eta"].as_array().unwrap();
        assert!(!etas.is_empty());
        assert!(etas.iter().all(|e| e == &etas[0]), "trial {}", ep["trial"]);
    }
    assert!(pids_with(&format!("--run {run}")).is_empty(), "processes left running");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn json(c: &zenoh::Config, key: &str) -> serde_json::Value {
    serde_json::from_str(&c.get_json(key).expect("a key Zenoh knows")).expect("JSON")
}

/// Without a file: the world a peer listening on the run's loopback port, a robot a
/// client connecting to it for the connect timeout, no multicast.
#[test]
fn the_default_is_a_loopback_star() {
    let o = ZenohOptions::loopback(Duration::from_millis(2500));
    let port = default_port("run-1");
    assert!((20_000..32_000).contains(&port), "{port}");
    assert_ne!(port, default_port("run-2"));
    let want = format!("tcp/127.0.0.1:{port}");
    let w = o.zenoh_config("run-1", Role::World).expect("world");
    assert_eq!(json(&w, "mode"), "peer");
    assert_eq!(json(&w, "listen/endpoints"), serde_json::json!([want]));
    assert_eq!(json(&w, "scouting/multicast/enabled"), false);
    let r = o.zenoh_config("run-1", Role::Robot(2)).expect("robot");
    assert_eq!(json(&r, "mode"), "client");
    assert_eq!(json(&r, "connect/endpoints"), serde_json::json!([want]));
    assert_eq!(json(&r, "connect/timeout_ms"), 2500);
    assert_eq!(json(&r, "connect/exit_on_failure"), true);
}

/// A file is Zenoh's configuration as written; `--zenoh-listen` adds to it, and the
/// connect timeout fills only what the file leaves unset.
#[test]
fn a_file_is_read_as_zenoh_reads_it() {
    let dir = std::env::temp_dir().join(format!("fedaif-zenoh-unit-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("z.json5");
    std::fs::write(
        &file,
        "{ mode: 'peer', connect: { endpoints: ['tcp/127.0.0.1:7001'], timeout_ms: 900 }, // JSON5\n }",
    )
    .unwrap();
    let mut o = ZenohOptions {
        config: Some(file.clone()),
        ..ZenohOptions::loopback(Duration::from_secs(3))
    };
    assert_eq!(o.world_endpoint("r"), None);
    let r = o.zenoh_config("r", Role::Robot(0)).expect("robot");
    assert_eq!(json(&r, "mode"), "peer");
    assert_eq!(json(&r, "connect/endpoints"), serde_json::json!(["tcp/127.0.0.1:7001"]));
    assert_eq!(json(&r, "connect/timeout_ms"), 900);
    o.endpoint = Some("tcp/127.0.0.1:7002".into());
    let r = o.zenoh_config("r", Role::Robot(0)).expect("robot");
    assert_eq!(
        json(&r, "connect/endpoints"),
        serde_json::json!(["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"])
    );
    let w = o.zenoh_config("r", Role::World).expect("world");
    assert_eq!(json(&w, "listen/endpoints"), serde_json::json!(["tcp/127.0.0.1:7002"]));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A tolerant team closes a link that holds a publisher up after a quarter of the phase
/// timeout and a silent one after the phase timeout (bounded), unless the file says.
#[test]
fn a_tolerant_team_closes_stuck_links_sooner_unless_the_file_says() {
    let key_close = "transport/link/tx/queue/congestion_control/block/wait_before_close";
    let key_lease = "transport/link/tx/lease";
    let strict = ZenohOptions::loopback(Duration::from_secs(3));
    let c = strict.zenoh_config("r", Role::Robot(0)).expect("strict");
    let default = zenoh::Config::default();
    assert_eq!(json(&c, key_close), json(&default, key_close));
    assert_eq!(json(&c, key_lease), json(&default, key_lease));
    for (phase, close_us, lease_ms) in [(6.0, 1_500_000, 6000), (1.0, 500_000, 1000), (60.0, 5_000_000, 10_000)] {
        let o = ZenohOptions {
            tolerant_phase: Some(Duration::from_secs_f64(phase)),
            ..strict.clone()
        };
        for role in [Role::World, Role::Robot(1)] {
            let c = o.zenoh_config("r", role).expect("tolerant");
            assert_eq!(json(&c, key_close), close_us, "phase {phase}");
            assert_eq!(json(&c, key_lease), lease_ms, "phase {phase}");
        }
    }
    let dir = std::env::temp_dir().join(format!("fedaif-zenoh-lease-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("z.json5");
    std::fs::write(&file, "{ transport: { link: { tx: { lease: 4321 } } } }").unwrap();
    let o = ZenohOptions {
        config: Some(file),
        tolerant_phase: Some(Duration::from_secs(6)),
        ..strict
    };
    let c = o.zenoh_config("r", Role::Robot(0)).expect("with a file");
    assert_eq!(json(&c, key_lease), 4321, "the file's lease stays");
    assert_eq!(json(&c, key_close), 1_500_000);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn endpoints_without_host_and_port_are_refused() {
    let with = |e: &str| ZenohOptions {
        endpoint: Some(e.into()),
        ..ZenohOptions::loopback(Duration::from_secs(1))
    };
    for bad in ["tcp/127.0.0.1", "tcp/:7447", "tcp/localhost:port", "no-protocol"] {
        let e = with(bad).zenoh_config("r", Role::World).expect_err(bad).to_string();
        assert!(e.contains(bad) && e.contains("PROTOCOL/HOST:PORT"), "{e}");
    }
    for good in [
        "tcp/127.0.0.1:7447",
        "tcp/[::1]:7447",
        "udp/localhost:9",
        "unixsock-stream//tmp/z.sock",
    ] {
        with(good)
            .zenoh_config("r", Role::Robot(0))
            .unwrap_or_else(|e| panic!("{good}: {e}"));
    }
}

/// Two endpoints of one team exchange messages on their keys; control goes to its
/// addressee alone, and nobody receives its own messages.
#[test]
fn world_and_robots_exchange_messages_over_loopback() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let o = ZenohOptions {
        endpoint: Some(format!("tcp/127.0.0.1:{port}")),
        ..ZenohOptions::loopback(Duration::from_secs(5))
    };
    let run = format!("unit-{}", std::process::id());
    let mut world = Zenoh::open(&run, Role::World, 2, &o).expect("world");
    let mut r0 = Zenoh::open(&run, Role::Robot(0), 2, &o).expect("robot 0");
    let mut r1 = Zenoh::open(&run, Role::Robot(1), 2, &o).expect("robot 1");
    let bytes = |b: &'static [u8]| {
        move |buf: &mut [u8]| -> Result<(), TransportError> {
            buf.copy_from_slice(b);
            Ok(())
        }
    };
    let got = |t: &mut Zenoh| {
        let mut v = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(5);
        while v.is_empty() && Instant::now() < deadline {
            t.poll(Duration::from_millis(200), &mut |topic, b| v.push((topic, b.to_vec())))
                .expect("poll");
        }
        // Whatever else arrives at once.
        let _ = t.poll(Duration::from_millis(100), &mut |topic, b| v.push((topic, b.to_vec())));
        v
    };
    // Subscriptions take a moment to reach the publishers: repeat until heard, as the
    // handshake does.
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut heard = Vec::new();
    while heard.is_empty() && Instant::now() < deadline {
        world
            .publish_to(Topic::Control, &[Addressee::Robot(1)], 3, &mut bytes(b"one"))
            .expect("publish");
        r1.poll(Duration::from_millis(50), &mut |topic, b| {
            heard.push((topic, b.to_vec()))
        })
        .expect("poll");
    }
    assert_eq!(heard.first(), Some(&(Topic::Control, b"one".to_vec())));
    assert!(
        world
            .publish_to(Topic::Control, &[Addressee::Robot(2)], 1, &mut bytes(b"x"))
            .is_err(),
        "robot 2 is not on a team of 2"
    );
    let _ = got(&mut r1);
    r0.publish(Topic::Blocks, 5, &mut bytes(b"block")).expect("publish");
    assert_eq!(got(&mut r1), [(Topic::Blocks, b"block".to_vec())]);
    assert_eq!(got(&mut world), [(Topic::Blocks, b"block".to_vec())]);
    let quiet = |t: &mut Zenoh| {
        let mut n = 0;
        let _ = t.poll(Duration::from_millis(300), &mut |_, _| n += 1);
        n
    };
    // Neither its own block nor robot 1's control messages reach robot 0.
    assert_eq!(quiet(&mut r0), 0, "robot 0 heard its own block or robot 1's control");
    r0.publish(Topic::Actions, 3, &mut bytes(b"act")).expect("publish");
    assert_eq!(got(&mut world), [(Topic::Actions, b"act".to_vec())]);
    assert_eq!(quiet(&mut r1), 0, "actions reach the world only");
}

/// The world's note on latencies says whether the clocks of its figures compare.
#[test]
fn the_latency_note_says_whether_the_clocks_compare() {
    use fedaif::runtime::launcher::{TransportArgs, TransportName};
    let zenoh = TransportArgs {
        transport: TransportName::Zenoh,
        ..TransportArgs::default()
    };
    assert_eq!(TransportArgs::default().latency_note("r"), None);
    let on_loopback = zenoh.latency_note("r").expect("a note");
    assert!(
        on_loopback.contains("CLOCK_MONOTONIC") && on_loopback.contains("all four hold"),
        "{on_loopback}"
    );
    let remote = TransportArgs {
        zenoh_listen: Some("tcp/192.0.2.7:7447".into()),
        ..zenoh.clone()
    };
    let note = remote.latency_note("r").expect("a note");
    assert!(note.contains("mean nothing") && note.contains("192.0.2.7"), "{note}");
}
