//! Seeing a run: `fedaif team --trace FILE --out DIR` and `fedaif soak --trace` write a
//! Chrome Trace Event timeline whose structure is checked here (every process a track,
//! every span closed, every arrow with both ends, timestamps in order per track), and a
//! report directory whose page `fedaif report` writes; the page is rendered in headless
//! Chromium (skipped, saying so, where Debian's `chromium` is not installed). Every
//! process is bounded by a deadline and nothing is left in /dev/shm.

mod common;
use common::wait_with_deadline;
use common::{exe, iox_files, pids_with};

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::Duration;

use serde_json::Value;

static SERIAL: Mutex<()> = Mutex::new(());

/// Run `fedaif ARGS` to its end within `limit`; returns (success, stdout, stderr).
fn run(args: &[&str], limit: Duration) -> (bool, String, String) {
    let mut child = Command::new(exe())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Drain the pipes on threads so a chatty child never blocks on a full pipe.
    let mut so = child.stdout.take().unwrap();
    let mut se = child.stderr.take().unwrap();
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut so, &mut s).unwrap();
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut se, &mut s).unwrap();
        s
    });
    let status = wait_with_deadline(&mut child, limit, &format!("fedaif {}", args.join(" ")));
    (status.success(), t_out.join().unwrap(), t_err.join().unwrap())
}

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fedaif-report-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// What the structure check found: per process name, the span names it recorded.
struct Structure {
    spans: BTreeMap<String, BTreeSet<String>>,
    flows: usize,
    unfinished: usize,
}

/// Check a Chrome trace: every process named and holding spans, begin and end events
/// matched per track (same name, nothing left open), every flow id with exactly one
/// start and one end (start not after end, each inside a span of its track), and
/// timestamps in order per track.
fn check_trace(path: &Path) -> Structure {
    let v: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).expect("the trace is JSON");
    let events = v["traceEvents"].as_array().expect("traceEvents");
    let mut names: BTreeMap<u64, String> = BTreeMap::new();
    let mut stacks: BTreeMap<(u64, u64), Vec<String>> = BTreeMap::new();
    let mut last_ts: BTreeMap<(u64, u64), f64> = BTreeMap::new();
    let mut spans: BTreeMap<u64, BTreeSet<String>> = BTreeMap::new();
    let mut flow_s: BTreeMap<u64, f64> = BTreeMap::new();
    let mut flow_f: BTreeMap<u64, f64> = BTreeMap::new();
    let mut unfinished = 0;
    for e in events {
        let ph = e["ph"].as_str().expect("ph");
        let pid = e["pid"].as_u64().expect("pid");
        let tid = e["tid"].as_u64().expect("tid");
        if ph == "M" {
            if e["name"] == "process_name" {
                names.insert(pid, e["args"]["name"].as_str().unwrap().to_string());
            }
            continue;
        }
        let ts = e["ts"].as_f64().expect("ts");
        let track = (pid, tid);
        let prev = last_ts.insert(track, ts).unwrap_or(f64::NEG_INFINITY);
        assert!(ts >= prev, "track {track:?}: ts {ts} after {prev}: {e}");
        let name = e["name"].as_str().unwrap_or("").to_string();
        let stack = stacks.entry(track).or_default();
        match ph {
            "B" => {
                spans.entry(pid).or_default().insert(name.clone());
                stack.push(name);
            }
            "E" => {
                let open = stack
                    .pop()
                    .unwrap_or_else(|| panic!("track {track:?}: end without begin: {e}"));
                assert_eq!(open, name, "track {track:?}: spans cross");
                if e["args"]["unfinished"] == true {
                    unfinished += 1;
                }
            }
            "s" | "f" => {
                assert!(!stack.is_empty(), "track {track:?}: flow event outside a span: {e}");
                let id = e["id"].as_u64().expect("flow id");
                let side = if ph == "s" { &mut flow_s } else { &mut flow_f };
                assert!(side.insert(id, ts).is_none(), "flow {id}: two {ph} events");
            }
            other => panic!("unexpected event phase {other}: {e}"),
        }
    }
    for (track, s) in &stacks {
        assert!(s.is_empty(), "track {track:?}: spans left open: {s:?}");
    }
    assert_eq!(
        flow_s.keys().collect::<Vec<_>>(),
        flow_f.keys().collect::<Vec<_>>(),
        "flows without both ends"
    );
    for (id, s) in &flow_s {
        assert!(*s <= flow_f[id], "flow {id} ends before it starts");
    }
    for pid in spans.keys() {
        assert!(names.contains_key(pid), "track {pid} has no process name");
    }
    Structure {
        spans: spans.into_iter().map(|(p, s)| (names[&p].clone(), s)).collect(),
        flows: flow_s.len(),
        unfinished,
    }
}

/// A tolerant team with some loss (so that repair happens) under --trace and --out: the
/// trace has one track per process with every kind of span and message arrows, and the
/// report directory holds the results, logs, figures and a self-contained page.
#[test]
fn a_traced_team_writes_a_valid_timeline_and_a_report() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let dir = scratch("team");
    let trace = dir.join("trace.json");
    let out = dir.join("out");
    let run_id = format!("rep-{}", std::process::id());
    let (ok, stdout, stderr) = run(
        &[
            "team",
            "--run",
            &run_id,
            "--robots",
            "3",
            "--episodes",
            "3",
            "--seed",
            "3",
            "--tolerate-faults",
            "--drop",
            "0.1",
            "--wait-ms",
            "20",
            "--trace",
            trace.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(90),
    );
    assert!(ok, "{stdout}\n{stderr}");
    assert!(stderr.contains("trace of 4 processes written to"), "{stderr}");
    let s = check_trace(&trace);
    let expected: BTreeSet<String> = ["world", "robot 0", "robot 1", "robot 2"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    assert_eq!(s.spans.keys().cloned().collect::<BTreeSet<_>>(), expected);
    assert_eq!(s.unfinished, 0, "a clean run leaves no span open");
    assert!(s.flows > 50, "{} flows", s.flows);
    let robot: BTreeSet<&str> = s.spans["robot 0"].iter().map(String::as_str).collect();
    let world: BTreeSet<&str> = s.spans["world"].iter().map(String::as_str).collect();
    for k in [
        "round",
        "wait",
        "planning",
        "act",
        "fusion",
        "publish realized",
        "receive RoundStart",
    ] {
        assert!(robot.contains(k), "robot 0 has no {k:?} span: {robot:?}");
    }
    assert!(
        s.spans.values().any(|n| n.contains("repair")),
        "no robot repaired: {:?}",
        s.spans
    );
    for k in [
        "round",
        "round start",
        "act",
        "wait",
        "round end",
        "publish RoundStart",
        "receive realized",
    ] {
        assert!(world.contains(k), "the world has no {k:?} span: {world:?}");
    }
    // The report directory.
    for f in [
        "run.json",
        "results.json",
        "trace.json",
        "report.html",
        "hdr/commitment_ns.hlog",
        "figures/latency.png",
        "figures/latency.svg",
        "figures/blocks.png",
        "figures/soak.png",
        "figures/timeline.png",
    ] {
        assert!(out.join(f).exists(), "{f} missing in the report directory");
    }
    let run_json: Value = serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(run_json["version"]["package"], env!("CARGO_PKG_VERSION"));
    assert_eq!(run_json["robots"], 3);
    assert_eq!(run_json["outcome"], "completed");
    let page = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(page.contains("data:image/png;base64,"), "figures are embedded");
    assert!(
        !page.contains("src=\"http") && !page.contains("href=\"http"),
        "the page loads nothing from the network"
    );
    for t in ["commitment phase", "planned-readings", "team specification", "Perfetto"] {
        assert!(page.contains(t), "the page has no {t:?}");
    }
    // `fedaif report` writes the page again from the directory alone.
    std::fs::remove_file(out.join("report.html")).unwrap();
    let (ok, o, e) = run(&["report", out.to_str().unwrap()], Duration::from_secs(60));
    assert!(ok && o.contains("report.html"), "{o}\n{e}");
    assert!(out.join("report.html").exists());
    assert!(
        pids_with(&format!("--run {run_id}")).is_empty(),
        "processes left running"
    );
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
    // The parts' directory is gone.
    let parts: Vec<_> = std::fs::read_dir(std::env::temp_dir())
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(&format!("{run_id}.trace")))
        .collect();
    assert!(parts.is_empty(), "trace parts left: {parts:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A soak whose robots are killed: the killed robots' parts are cut short, and the
/// merged trace is still valid (their open spans closed and marked unfinished), with a
/// track for every process that ran.
#[test]
fn a_soak_with_killed_robots_still_gives_a_valid_timeline() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let dir = scratch("soak");
    let trace = dir.join("trace.json");
    let out = dir.join("out");
    let run_id = format!("repsoak-{}", std::process::id());
    let (ok, stdout, stderr) = run(
        &[
            "soak",
            "--run",
            &run_id,
            "--robots",
            "3",
            "--seed",
            "5",
            "--minutes",
            "0.2",
            "--drop",
            "0.1",
            "--kill-every",
            "4",
            "--phase-timeout",
            "2",
            "--trace",
            trace.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(90),
    );
    assert!(ok, "{stdout}\n{stderr}");
    assert!(stdout.lines().last().unwrap().starts_with("soak PASS"), "{stdout}");
    let s = check_trace(&trace);
    assert_eq!(s.spans.len(), 4, "{:?}", s.spans.keys());
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&trace).unwrap()).unwrap();
    let parts = v["otherData"]["parts"].as_u64().unwrap();
    assert!(parts >= 5, "restarted robots record parts of their own: {parts}");
    // A killed robot's part ends where it was last written out: inside a wait (its open
    // spans closed by the merger, marked unfinished) or between rounds.
    println!("{parts} parts, {} spans closed by the merger", s.unfinished);
    assert!(out.join("figures/soak.png").exists() && out.join("report.html").exists());
    let run_json: Value = serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert!(run_json["verdict"].as_str().unwrap().starts_with("soak PASS"));
    assert!(
        pids_with(&format!("--run {run_id}")).is_empty(),
        "processes left running"
    );
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The headless browser of Debian's `chromium` package, if installed.
fn chromium() -> Option<PathBuf> {
    ["chromium", "chromium-browser"].iter().find_map(|name| {
        std::env::var_os("PATH")?
            .to_str()?
            .split(':')
            .map(|d| Path::new(d).join(name))
            .find(|p| p.exists())
    })
}

/// The fraction of pixels of a PNG that are not (near) white, and its size.
fn ink(png: &Path) -> (f64, u32, u32) {
    let decoder = png::Decoder::new(std::fs::File::open(png).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    let px = &buf[..info.buffer_size()];
    let mut inked = 0usize;
    let total = px.len() / channels;
    for p in px.chunks(channels) {
        if p[..3.min(channels)].iter().any(|&c| c < 200) {
            inked += 1;
        }
    }
    (inked as f64 / total.max(1) as f64, info.width, info.height)
}

/// The report page opens in headless Chromium with the network cut off (a proxy that
/// does not exist): no console error, no failed load, and the screenshot shows the
/// figures (not a blank page).
#[test]
fn the_report_renders_in_headless_chromium() {
    let Some(browser) = chromium() else {
        println!(
            "SKIPPED the_report_renders_in_headless_chromium: no `chromium` on PATH (install Debian's package: apt-get install -y chromium)"
        );
        return;
    };
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let before = iox_files();
    let dir = scratch("chromium");
    let out = dir.join("out");
    let trace = dir.join("trace.json");
    let run_id = format!("repweb-{}", std::process::id());
    let (ok, o, e) = run(
        &[
            "team",
            "--run",
            &run_id,
            "--robots",
            "3",
            "--episodes",
            "5",
            "--trace",
            trace.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(90),
    );
    assert!(ok, "{o}\n{e}");
    assert_eq!(iox_files(), before, "iceoryx2 files left behind");
    let page = out.join("report.html");
    let shot = dir.join("screenshot.png");
    let profile = dir.join("profile");
    let url = format!("file://{}", page.display());
    let common = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--no-first-run",
        "--hide-scrollbars",
        "--proxy-server=127.0.0.1:9",
        "--enable-logging=stderr",
        "--v=0",
    ];
    let mut child = Command::new(&browser)
        .args(common)
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--screenshot={}", shot.display()))
        .arg("--window-size=1280,2200")
        .arg(&url)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = wait_with_deadline(&mut child, Duration::from_secs(90), "chromium --screenshot");
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "chromium failed: {status}\n{err}");
    let console: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("CONSOLE") || l.contains("Failed to load") || l.contains("net::ERR"))
        .collect();
    assert!(console.is_empty(), "the page logged errors: {console:#?}");
    // The DOM as loaded: the title and every figure are there.
    let dom = Command::new(&browser)
        .args(common)
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg("--dump-dom")
        .arg(&url)
        .output()
        .unwrap();
    let dom = String::from_utf8_lossy(&dom.stdout);
    assert!(dom.contains("<h1>fedaif team"), "{:.300}", dom);
    assert!(dom.matches("<img ").count() >= 3, "figures missing from the DOM");
    let (ink, w, h) = ink(&shot);
    println!(
        "screenshot {} ({w}x{h}): {:.1}% of pixels not white",
        shot.display(),
        ink * 100.0
    );
    assert!((w, h) == (1280, 2200), "{w}x{h}");
    assert!(ink > 0.03, "the screenshot is (nearly) blank: {:.2}% ink", ink * 100.0);
    if let Ok(keep) = std::env::var("FEDAIF_KEEP_SCREENSHOT") {
        std::fs::copy(&shot, keep).unwrap();
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A trace or report directory that cannot be written is refused, naming it, before any
/// process starts.
#[test]
fn unwritable_trace_and_report_paths_are_refused_before_the_team_starts() {
    for (flag, path, says) in [
        (
            "--trace",
            "/proc/no-such-dir/trace.json",
            "--trace: creating the directory /proc/no-such-dir",
        ),
        (
            "--out",
            "/proc/version",
            "--out: a file, not a directory: /proc/version",
        ),
    ] {
        let run_id = format!("repbad-{}", std::process::id());
        let (ok, _, err) = run(
            &["team", "--run", &run_id, "--robots", "2", flag, path],
            Duration::from_secs(30),
        );
        assert!(!ok, "{flag} {path} was accepted");
        assert!(err.contains(says), "{flag}: {err}");
        assert!(pids_with(&format!("--run {run_id}")).is_empty());
    }
}
