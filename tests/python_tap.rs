//! `scripts/tap.py` against a live team: the real `fedaif team` launcher with three robots,
//! tapped over iceoryx2 from Python, every block decoded with `scripts/decode_block.py`.
//! Needs the iceoryx2 Python package (`pip install iceoryx2==0.10.0`, the optional set-up
//! step): without it the test prints SKIPPED and what to install (see it with
//! `cargo test --test python_tap -- --nocapture`), and with `FEDAIF_REQUIRE_PYTHON_TAP=1`
//! it fails instead (`.ci/run` sets that once it has installed the package, so CI never
//! skips it silently). Every process the test starts is bounded by a deadline and stopped
//! by the test.

mod common;
use common::wait_with_deadline;

use std::io::Read;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Kind names the tap prints (`BlockKind::name` of `src/wire.rs`).
const KINDS: [&str; 8] = [
    "realized",
    "anticipated",
    "planned-visits",
    "planned-readings",
    "resource-change",
    "snapshot",
    "resource-realized",
    "request",
];

/// Run `cmd` to completion within `limit`, returning its status and stdout (stderr is
/// passed through to the test's output).
fn run_with_deadline(mut cmd: Command, limit: Duration, what: &str) -> (ExitStatus, String) {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {what}: {e}"));
    let mut pipe = child.stdout.take().expect("piped stdout");
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = pipe.read_to_string(&mut s);
        s
    });
    let status = wait_with_deadline(&mut child, limit, what);
    (status, reader.join().expect("stdout reader"))
}

/// Send `sig` to `pid` with kill(1).
fn signal(pid: u32, sig: i32) {
    let mut cmd = Command::new("kill");
    cmd.arg(format!("-{sig}")).arg(pid.to_string());
    run_with_deadline(cmd, Duration::from_secs(5), "kill");
}

/// Whether a process whose arguments are `fedaif world ... --run <run> ...` is running.
fn world_is_up(run: &str) -> bool {
    std::fs::read_dir("/proc").expect("/proc").flatten().any(|e| {
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            return false;
        };
        let args: Vec<&[u8]> = cmd.split(|&b| b == 0).collect();
        args.get(1) == Some(&&b"world"[..]) && args.windows(2).any(|w| w[0] == b"--run" && w[1] == run.as_bytes())
    })
}

/// The launcher, stopped with SIGTERM (then SIGKILL) if the test panics before it does.
struct Team(Option<Child>);

impl Drop for Team {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            signal(child.id(), 15);
            let deadline = Instant::now() + Duration::from_secs(15);
            while child.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Check one line of a tap's output (`scripts/tap.py` and `fedaif tap` print the same):
/// `KIND sender=S round=R count=N entries=[i:v ...] from=STREAM`.
fn check_line(line: &str) -> Result<(), String> {
    let (line, stream) = line.rsplit_once(" from=").ok_or("no from=")?;
    if !(stream == "world" || ["robot0", "robot1", "robot2"].contains(&stream)) {
        return Err(format!("from={stream}: not the world or one of the 3 robots"));
    }
    let (kind, rest) = line.split_once(' ').ok_or("no fields")?;
    if !KINDS.contains(&kind) {
        return Err(format!("unknown kind {kind:?}"));
    }
    let mut fields = rest.splitn(4, ' ');
    let mut num = |key: &str| -> Result<u64, String> {
        let f = fields.next().ok_or(format!("no {key}"))?;
        let v = f.strip_prefix(key).ok_or(format!("expected {key}, got {f:?}"))?;
        v.parse().map_err(|e| format!("{key}{v}: {e}"))
    };
    let sender = num("sender=")?;
    let _round = num("round=")?;
    let count = num("count=")?;
    if sender >= 3 {
        return Err(format!("sender {sender} is not one of the 3 robots"));
    }
    let entries = fields
        .next()
        .and_then(|f| f.strip_prefix("entries=[")?.strip_suffix(']'))
        .ok_or("no entries=[...]")?;
    let n = entries.split_whitespace().count() as u64;
    if n != count {
        return Err(format!("count={count} but {n} entries"));
    }
    for e in entries.split_whitespace() {
        let (i, v) = e.split_once(':').ok_or(format!("entry {e:?}"))?;
        i.parse::<u16>().map_err(|x| format!("index {i:?}: {x}"))?;
        v.parse::<f64>().map_err(|x| format!("value {v:?}: {x}"))?;
    }
    Ok(())
}

#[test]
fn the_python_tap_decodes_a_live_teams_blocks() {
    let mut probe = Command::new("python3");
    probe.args(["-c", "import iceoryx2"]).stderr(Stdio::null());
    let has_iceoryx2 = match probe.stdout(Stdio::null()).spawn() {
        Ok(mut child) => {
            wait_with_deadline(&mut child, Duration::from_secs(30), "python3 -c 'import iceoryx2'").success()
        }
        Err(_) => false,
    };
    if !has_iceoryx2 {
        assert!(
            std::env::var_os("FEDAIF_REQUIRE_PYTHON_TAP").is_none_or(|v| v != "1"),
            "FEDAIF_REQUIRE_PYTHON_TAP=1 but the iceoryx2 Python package is not installed: \
             run `python3 -m pip install iceoryx2==0.10.0`"
        );
        eprintln!(
            "SKIPPED: the iceoryx2 Python package is not installed; \
             `python3 -m pip install iceoryx2==0.10.0` runs this test"
        );
        return;
    }

    let run = format!("pytap-{}", std::process::id());
    let launcher = Command::new(env!("CARGO_BIN_EXE_fedaif"))
        .args(["team", "--robots", "3", "--episodes", "100000", "--run", &run])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("starting the team");
    let mut team = Team(Some(launcher));
    let deadline = Instant::now() + Duration::from_secs(20);
    while !world_is_up(&run) {
        assert!(Instant::now() < deadline, "the world process did not start within 20 s");
        std::thread::sleep(Duration::from_millis(20));
    }

    let mut tap = Command::new("python3");
    tap.arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/tap.py")).args([
        "--run",
        &run,
        "--count",
        "20",
        "--timeout",
        "20",
    ]);
    let (status, out) = run_with_deadline(tap, Duration::from_secs(40), "scripts/tap.py");
    assert!(status.success(), "tap.py failed ({status}); output:\n{out}");
    let lines: Vec<&str> = out.lines().collect();
    assert!(lines.len() >= 20, "{} block lines, want 20:\n{out}", lines.len());
    for line in &lines {
        if let Err(e) = check_line(line) {
            panic!("bad tap line {line:?}: {e}");
        }
    }

    // `fedaif tap` prints the same lines.
    let mut rust_tap = Command::new(env!("CARGO_BIN_EXE_fedaif"));
    rust_tap.args(["tap", "--run", &run, "--count", "20", "--timeout", "20"]);
    let (status, out) = run_with_deadline(rust_tap, Duration::from_secs(40), "fedaif tap");
    assert!(status.success(), "fedaif tap failed ({status}); output:\n{out}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 20, "{out}");
    for line in &lines {
        if let Err(e) = check_line(line) {
            panic!("bad `fedaif tap` line {line:?}: {e}");
        }
    }

    let mut launcher = team.0.take().expect("the launcher");
    signal(launcher.id(), 15);
    let status = wait_with_deadline(&mut launcher, Duration::from_secs(15), "the launcher after SIGTERM");
    assert_eq!(status.code(), Some(130), "launcher: {status}");

    // Every block kind has a name, and the tap ends with the team, not at its timeout.
    let tap_py = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/tap.py")).unwrap();
    for (code, kind) in KINDS.iter().enumerate() {
        assert!(
            tap_py.contains(&format!("{}: \"{kind}\"", code + 1)),
            "tap.py does not name kind {kind}"
        );
    }
    let run = format!("pytap-end-{}", std::process::id());
    let launcher = Command::new(env!("CARGO_BIN_EXE_fedaif"))
        .args(["team", "--robots", "3", "--episodes", "1000", "--run", &run])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("starting the team");
    let mut team = Team(Some(launcher));
    let mut tap = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/tap.py"))
        .args(["--run", &run, "--timeout", "300"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting the tap");
    let status = wait_with_deadline(&mut tap, Duration::from_secs(120), "scripts/tap.py until the team ends");
    let mut err = String::new();
    tap.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert!(status.success(), "tap.py failed ({status}): {err}");
    assert!(
        err.contains("the team has ended"),
        "the tap did not see the team end: {err}"
    );
    let mut launcher = team.0.take().expect("the launcher");
    let status = wait_with_deadline(&mut launcher, Duration::from_secs(60), "the team");
    assert!(status.success(), "team: {status}");
}
