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

/// On a TLS link fedaif sends keepalives every hundredth of the lease (Zenoh 1.10's TLS
/// link can hold a message until its next write), unless the file sets them; TCP links
/// keep Zenoh's default.
#[test]
fn tls_links_get_frequent_keepalives_unless_the_file_says() {
    use fedaif::runtime::zenoh::TLS_KEEP_ALIVE;
    let key = "transport/link/tx/keep_alive";
    let default = json(&zenoh::Config::default(), key);
    let tcp = ZenohOptions::loopback(Duration::from_secs(3));
    for role in [Role::World, Role::Robot(0)] {
        assert_eq!(json(&tcp.zenoh_config("r", role).unwrap(), key), default);
        let tls = ZenohOptions {
            endpoint: Some("tls/127.0.0.1:7447".into()),
            ..tcp.clone()
        };
        assert_eq!(json(&tls.zenoh_config("r", role).unwrap(), key), TLS_KEEP_ALIVE);
    }
    let dir = scratch("keepalive");
    let file = dir.join("z.json5");
    std::fs::write(
        &file,
        "{ mode: 'client', connect: { endpoints: ['tls/127.0.0.1:7447'] }, transport: { link: { tx: { keep_alive: 7 } } } }",
    )
    .unwrap();
    let o = ZenohOptions {
        config: Some(file),
        ..tcp
    };
    assert_eq!(json(&o.zenoh_config("r", Role::Robot(0)).unwrap(), key), 7);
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

/// The world's note on latencies says whose clock its figures are read on: over Zenoh on
/// loopback the host's, as they are; with the world elsewhere each robot's shifted by
/// its estimated offset, unless `--clock-offsets off` (then they mean nothing).
#[test]
fn the_latency_note_says_whether_the_clocks_compare() {
    use fedaif::runtime::ClockEstimate;
    use fedaif::runtime::launcher::{ClockOffsets, TransportArgs, TransportName};
    let zenoh = TransportArgs {
        transport: TransportName::Zenoh,
        ..TransportArgs::default()
    };
    let offsets = [
        Some(ClockEstimate {
            offset_ns: 10,
            round_trip_ns: 4_000,
        }),
        Some(ClockEstimate {
            offset_ns: -5,
            round_trip_ns: 9_000,
        }),
    ];
    assert_eq!(TransportArgs::default().latency_note("r", &offsets), None);
    let on_loopback = zenoh.latency_note("r", &offsets).expect("a note");
    assert!(
        on_loopback.contains("CLOCK_MONOTONIC") && on_loopback.contains("all four hold"),
        "{on_loopback}"
    );
    let remote = TransportArgs {
        zenoh_listen: Some("tcp/192.0.2.7:7447".into()),
        ..zenoh.clone()
    };
    let note = remote.latency_note("r", &offsets).expect("a note");
    assert!(note.contains("estimated") && note.contains("4.5 µs"), "{note}");
    let raw = TransportArgs {
        clock_offsets: ClockOffsets::Off,
        ..remote.clone()
    };
    let note = raw.latency_note("r", &offsets).expect("a note");
    assert!(note.contains("mean nothing"), "{note}");
    let forced = TransportArgs {
        clock_offsets: ClockOffsets::On,
        ..TransportArgs::default()
    };
    let note = forced
        .latency_note("r", &[None, offsets[0]])
        .expect("a note over iceoryx2 too");
    assert!(
        note.contains("2.0 µs") && note.contains("1 robot(s) without an estimate"),
        "{note}"
    );
}

/// `fedaif zenoh-tls` writes one private file per party and the authority's certificate,
/// overwrites nothing, and refuses an address without a port, naming it.
#[test]
fn tls_files_are_private_and_never_overwritten() {
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch("tlsfiles");
    let tls = dir.join("tls");
    let make = |world: &str| {
        run_bounded(
            Command::new(exe()).args([
                "zenoh-tls",
                "--dir",
                tls.to_str().unwrap(),
                "--robots",
                "2",
                "--world",
                world,
            ]),
            Duration::from_secs(30),
            "fedaif zenoh-tls",
        )
        .0
    };
    let out = make("127.0.0.1:7447");
    assert!(out.status.success(), "{}", text(&out.stderr));
    let files = fedaif::runtime::zenoh_tls::team_files(&tls, 2);
    let names: Vec<_> = files.iter().map(|f| f.file_name().unwrap().to_str().unwrap()).collect();
    assert_eq!(names, ["world.json5", "robot0.json5", "robot1.json5", "ca.pem"]);
    for f in &files {
        let mode = std::fs::metadata(f).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{}", f.display());
        assert!(text(&out.stdout).contains(&f.display().to_string()));
    }
    for f in &files[..3] {
        zenoh::Config::from_file(f).unwrap_or_else(|e| panic!("Zenoh refuses {}: {e}", f.display()));
    }
    let before: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(f).unwrap()).collect();
    let again = make("127.0.0.1:7447");
    let err = text(&again.stderr);
    assert!(
        !again.status.success() && err.contains("world.json5") && err.contains("exists already"),
        "{err}"
    );
    let after: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(f).unwrap()).collect();
    assert_eq!(before, after, "a file was overwritten");
    std::fs::remove_dir_all(&tls).unwrap();
    let bad = make("127.0.0.1");
    let err = text(&bad.stderr);
    assert!(
        !bad.status.success() && err.contains("\"127.0.0.1\"") && err.contains("HOST:PORT"),
        "{err}"
    );
    assert!(!tls.join("world.json5").exists());
    // A --dir that is a file is named, and left as it was.
    std::fs::remove_dir_all(&tls).ok();
    std::fs::write(&tls, "not a directory").unwrap();
    let file = make("127.0.0.1:7447");
    let err = text(&file.stderr);
    assert!(
        !file.status.success() && err.contains(tls.to_str().unwrap()) && err.contains("is not a directory"),
        "{err}"
    );
    assert_eq!(std::fs::read(&tls).unwrap(), b"not a directory");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Write `value` as a Zenoh configuration file `dir/name`.
fn config_file(dir: &Path, name: &str, value: &serde_json::Value) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, serde_json::to_string_pretty(value).unwrap()).unwrap();
    path
}

/// A well-formed realized block of RockSample (RS(7,8): 8 coordinates) in robot
/// `sender`'s name for `round`, with evidence no robot ever gathers.
fn forged_block(sender: u16, round: u32) -> Vec<u8> {
    use fedaif::family::{FamilyKind, SparseVec};
    use fedaif::wire::{self, BlockKind, BlockMeta, Encoding};
    let meta = BlockMeta {
        family: FamilyKind::Finite,
        kind: BlockKind::Realized,
        encoding: Encoding::F64,
        sender,
        round,
        dim: 8,
    };
    wire::encode(&meta, &SparseVec::from_parts(vec![0, 3], vec![1e6, 5e5]).unwrap()).unwrap()
}

/// The common name of the intruder's certificate.
const INTRUDER: &str = "fedaif-intruder";

/// A team over TLS with mutual authentication and access control (the configurations of
/// `fedaif zenoh-tls`), on loopback: the world and each robot started by hand with a file
/// of its own. A robot with a certificate of another authority, and one without TLS,
/// cannot join (each fails within its startup timeout, saying so). A process with a
/// certificate of the team's authority that is no robot's puts well-formed blocks in
/// robot 1's name and garbage on robot 1's streams, and garbage on robot 0's control key,
/// the whole run through: nothing reaches anyone (the world and every robot count
/// nothing refused, the intruder hears nothing), and every robot that reports ends with
/// the centralized posterior (1e-12). The team is tolerant, and a robot may drop out:
/// Zenoh 1.10's TLS link can lose a message (its reads and writes share one TLS session
/// unsoundly; see the README). The same intruder admitted by the world's rules as robot 1 is heard: its
/// garbage reaches the world, which refuses it (so the first run's zeros mean something).
#[test]
fn a_team_over_tls_with_access_control() {
    use fedaif::runtime::zenoh_tls::{Authority, WORLD_NAME, robot_config, robot_name, world_config};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU64, Ordering};
    use zenoh::Wait;

    let dir = scratch("tls");
    let address = format!("127.0.0.1:{}", free_port());
    let ca = Authority::new("the team's authority", 1).unwrap();
    let world_own = ca.issue(WORLD_NAME, &["127.0.0.1".into()]).unwrap();
    let world_file = config_file(
        &dir,
        "world.json5",
        &world_config(ca.cert_pem(), &world_own, &address, 3).unwrap(),
    );
    let robot_files: Vec<PathBuf> = (0..3)
        .map(|i| {
            let own = ca.issue(&robot_name(i), &[]).unwrap();
            config_file(
                &dir,
                &format!("robot{i}.json5"),
                &robot_config(ca.cert_pem(), &own, &address).unwrap(),
            )
        })
        .collect();
    let intruder_own = ca.issue(INTRUDER, &[]).unwrap();
    let intruder_config = robot_config(ca.cert_pem(), &intruder_own, &address).unwrap();
    let secret = dir.join("run.secret");
    fedaif::runtime::secret::RunSecret::create(&secret).unwrap();
    // A tolerant team: Zenoh 1.10's TLS link can hold a message up (see the README), which
    // a strict team cannot outlast.
    let team = ["--robots", "3", "--seed", "3", "--trial", "5", "--transport", "zenoh"];
    // A robot that lost the world gives up 5 s after trying again.
    let tolerant = ["--tolerate-faults", "--phase-timeout", "3", "--startup-timeout", "5"];
    let party = |role: &[&str], run: &str| {
        let mut c = Command::new(exe());
        c.args(role)
            .args(["--run", run, "--secret", secret.to_str().unwrap()])
            .args(team);
        c
    };

    // Those who cannot join: another authority's certificate, and no TLS at all. The
    // world waits for its robots meanwhile.
    let run = format!("ztls-{}", std::process::id());
    let mut world = party(&["world"], &run)
        .args(["--zenoh-config", world_file.to_str().unwrap(), "--episodes", "1"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let rogue = Authority::new("another authority", 1).unwrap();
    let rogue_own = rogue.issue(&robot_name(0), &[]).unwrap();
    let rogue_file = config_file(
        &dir,
        "rogue.json5",
        &robot_config(rogue.cert_pem(), &rogue_own, &address).unwrap(),
    );
    for (what, how) in [
        (
            "another authority's certificate",
            ["--zenoh-config".to_string(), rogue_file.display().to_string()],
        ),
        ("no TLS", ["--zenoh-listen".to_string(), format!("tcp/{address}")]),
    ] {
        let mut c = party(&["robot", "--id", "0"], &run);
        c.args(&how).args(["--startup-timeout", "2"]);
        let (out, took) = run_bounded(&mut c, Duration::from_secs(20), "a robot that cannot join");
        let err = text(&out.stderr);
        assert!(!out.status.success(), "{what}: joined\n{err}");
        assert!(err.contains("opening the Zenoh session"), "{what}: {err}");
        assert!(took < Duration::from_secs(6), "{what}: took {took:?}");
    }
    let _ = world.kill();
    let _ = world.wait();

    // A team run with the intruder at work: the world's report, the messages the intruder
    // put, and those it heard.
    // `forge`: well-formed blocks in robot 1's name too (not only garbage).
    let run_team = |run: &str, world_file: &Path, episodes: &str, forge: bool| -> (serde_json::Value, u64, u64) {
        let json = dir.join(format!("{run}.json"));
        let mut world = party(&["world"], run)
            .args(tolerant)
            .args(["--zenoh-config", world_file.to_str().unwrap()])
            .args(["--episodes", episodes, "--json", json.to_str().unwrap()])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut robots: Vec<_> = robot_files
            .iter()
            .enumerate()
            .map(|(i, file)| {
                party(&["robot", "--id", &i.to_string()], run)
                    .args(tolerant)
                    .args(["--zenoh-config", file.to_str().unwrap(), "--episodes", episodes])
                    .stdout(std::process::Stdio::null())
                    .stderr(std::fs::File::create(dir.join(format!("{run}-r{i}.err"))).unwrap())
                    .spawn()
                    .unwrap()
            })
            .collect();
        let mut config = zenoh::Config::from_json5(&intruder_config.to_string()).unwrap();
        // The world may not listen yet: keep trying for 20 s.
        config.insert_json5("connect/timeout_ms", "20000").unwrap();
        config
            .insert_json5("connect/retry", "{ period_init_ms: 50, period_max_ms: 200 }")
            .unwrap();
        let session = zenoh::open(config)
            .wait()
            .expect("the intruder's session (its certificate is the team's authority's)");
        let heard = Arc::new(AtomicU64::new(0));
        // Everything of the run, and the blocks (which a robot may read).
        let _subs: Vec<_> = [format!("fedaif/{run}/**"), format!("fedaif/{run}/blocks/*")]
            .into_iter()
            .map(|key| {
                let counter = heard.clone();
                session
                    .declare_subscriber(key)
                    .allowed_origin(zenoh::sample::Locality::Remote)
                    .callback(move |_| {
                        counter.fetch_add(1, Ordering::Relaxed);
                    })
                    .wait()
                    .unwrap()
            })
            .collect();
        let deadline = Instant::now() + Duration::from_secs(90);
        let mut puts = 0u64;
        let mut round = 0u32;
        let status = loop {
            if let Some(s) = world.try_wait().unwrap() {
                break Some(s);
            }
            if Instant::now() > deadline {
                break None;
            }
            let forged = [
                (format!("fedaif/{run}/blocks/robot1"), forged_block(1, round % 40)),
                (format!("fedaif/{run}/blocks/world"), forged_block(1, round % 40)),
            ];
            let garbage = [
                (format!("fedaif/{run}/blocks/robot1"), b"garbage".to_vec()),
                (format!("fedaif/{run}/actions/1"), b"garbage".to_vec()),
                (format!("fedaif/{run}/control/0"), b"garbage".to_vec()),
            ];
            for (key, bytes) in forged.into_iter().filter(|_| forge).chain(garbage) {
                session.put(key, bytes).wait().unwrap();
                puts += 1;
            }
            round += 1;
            std::thread::sleep(Duration::from_millis(5));
        };
        for (i, r) in robots.iter_mut().enumerate() {
            if status.is_none() {
                let _ = r.kill();
            }
            let err = dir.join(format!("{run}-r{i}.err"));
            let what = format!("robot {i} over TLS (its stderr: {})", err.display());
            let _ = common::wait_with_deadline(r, Duration::from_secs(40), &what);
        }
        if status.is_none() {
            let _ = world.kill();
        }
        let out = world.wait_with_output().unwrap();
        let status = status.unwrap_or_else(|| panic!("the world over TLS did not finish within 90 s"));
        assert!(
            status.success(),
            "{status}\n{}\n{}",
            text(&out.stdout),
            text(&out.stderr)
        );
        let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert!(pids_with(&format!("--run {run}")).is_empty(), "processes left running");
        drop(session);
        (report, puts, heard.load(Ordering::Relaxed))
    };

    let (report, puts, heard) = run_team(&format!("{run}-a"), &world_file, "2", true);
    // Every robot that reported holds the centralized posterior of what was published.
    // (Zenoh 1.10's TLS link can lose a message, so a robot may have dropped out.)
    let episodes = report["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 2);
    let mut reported = 0;
    for ep in episodes {
        assert!(
            ep["max_deviation"].as_f64().unwrap() <= 1e-12,
            "{}",
            ep["max_deviation"]
        );
        assert_eq!(ep["ledger_mismatch"].as_array().unwrap().len(), 0);
        reported += ep["reported"].as_array().unwrap().len();
    }
    assert!(reported > 0, "no robot reported a belief");
    assert!(puts > 100, "the intruder put only {puts} messages");
    assert_eq!(heard, 0, "the intruder heard the team");
    assert_eq!(report["rejected_blocks"], 0, "{}", report["rejected_by_cause"]);
    assert_eq!(report["rejected_control"], 0);
    let res = &report["resilience"]["robots"];
    for k in ["rejected", "forged", "forged_relays"] {
        assert_eq!(res[k], 0, "robots counted {k}: {res}");
    }

    // The same intruder, admitted as robot 1 by the world's rules: heard, and its garbage
    // refused. (Its well-formed blocks would now be robot 1's, as any process holding
    // robot 1's key could send: the certificate is the identity.)
    let mut lax: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&world_file).unwrap()).unwrap();
    let subjects = lax["access_control"]["subjects"].as_array_mut().unwrap();
    let robot1 = subjects.iter_mut().find(|s| s["id"] == "robot1").unwrap();
    robot1["cert_common_names"]
        .as_array_mut()
        .unwrap()
        .push(INTRUDER.into());
    let lax_file = config_file(&dir, "lax-world.json5", &lax);
    let (lax_report, _, lax_heard) = run_team(&format!("{run}-b"), &lax_file, "1", false);
    let refused = lax_report["rejected_blocks"].as_u64().unwrap();
    assert!(
        refused > 0,
        "the admitted intruder's blocks were not seen: {}",
        lax_report["rejected_by_cause"]
    );
    assert!(lax_heard > 0, "the admitted intruder heard nothing");
    println!(
        "TLS with access control: {puts} intruding messages, none delivered, none heard; {reported} of 6 \
         beliefs reported, each the centralized posterior ({} repair requests, {} robots presumed dead); \
         the intruder admitted as robot 1: {refused} blocks refused by the world ({}), {lax_heard} \
         messages heard",
        res["requests"], report["resilience"]["crashes"], lax_report["rejected_by_cause"]
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A sample's stream is the last chunk of its key: `world`, `robot<i>` or `<i>` of a robot
/// of the team; any other key is no party's.
#[test]
fn the_key_names_the_stream() {
    use fedaif::runtime::Origin;
    use fedaif::runtime::zenoh::{STREAM_ID, origin_of};
    let no_one = Origin::Observer(usize::MAX, 0);
    assert_eq!(origin_of(Topic::Blocks, "world", 3), Origin::World(STREAM_ID));
    assert_eq!(origin_of(Topic::Blocks, "robot2", 3), Origin::Robot(2, STREAM_ID));
    assert_eq!(origin_of(Topic::Actions, "0", 3), Origin::Robot(0, STREAM_ID));
    assert_eq!(origin_of(Topic::Control, "1", 3), Origin::World(STREAM_ID));
    for (topic, chunk) in [
        (Topic::Blocks, "robot3"),
        (Topic::Blocks, "robot02"),
        (Topic::Blocks, "robot+1"),
        (Topic::Blocks, "intruder"),
        (Topic::Blocks, "2"),
        (Topic::Actions, "3"),
        (Topic::Actions, "01"),
        (Topic::Actions, "robot1"),
        (Topic::Actions, "world"),
    ] {
        assert_eq!(origin_of(topic, chunk, 3), no_one, "{topic:?} {chunk}");
    }
}
