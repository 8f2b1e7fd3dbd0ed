//! Helpers shared by the integration tests that start processes.

use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

/// Wait for `child` up to `limit`; stop it (and fail) if it takes longer: SIGTERM, so
/// that a launcher stops its team and removes its files, then SIGKILL after 10 s.
#[allow(dead_code)]
pub fn wait_with_deadline(child: &mut Child, limit: Duration, what: &str) -> ExitStatus {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            return s;
        }
        if Instant::now() > deadline {
            let _ = std::process::Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .stderr(std::process::Stdio::null())
                .status();
            let grace = Instant::now() + Duration::from_secs(10);
            while child.try_wait().ok().flatten().is_none() && Instant::now() < grace {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Run `cmd` to its end within `limit` (stopped and failed after it, as
/// [`wait_with_deadline`] does), collecting its output.
#[allow(dead_code)]
pub fn run_bounded(cmd: &mut Command, limit: Duration, what: &str) -> (Output, Duration) {
    let began = Instant::now();
    let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    // Read the pipes on threads, so that a chatty child never blocks on a full pipe.
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let out_t = std::thread::spawn(move || {
        let mut s = Vec::new();
        let _ = std::io::Read::read_to_end(&mut out, &mut s);
        s
    });
    let err_t = std::thread::spawn(move || {
        let mut s = Vec::new();
        let _ = std::io::Read::read_to_end(&mut err, &mut s);
        s
    });
    let status = wait_with_deadline(&mut child, limit, what);
    let took = began.elapsed();
    let output = Output {
        status,
        stdout: out_t.join().unwrap(),
        stderr: err_t.join().unwrap(),
    };
    (output, took)
}

/// Output bytes as text.
#[allow(dead_code)]
pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The soak tests' team: `fedaif soak --run RUN --robots 3 --seed 5 --minutes MINUTES`,
/// for the caller to add its transport, faults and outputs.
#[allow(dead_code)]
pub fn soak_command(run: &str, minutes: &str) -> Command {
    let mut c = Command::new(exe());
    c.args([
        "soak",
        "--run",
        run,
        "--robots",
        "3",
        "--seed",
        "5",
        "--minutes",
        minutes,
    ]);
    c
}

/// A RockSample team specification: RS(7,8), `robots` robots, seed 3, first trial 5.
#[allow(dead_code)]
pub fn rs_spec(
    arm: &str,
    robots: usize,
    episodes: u64,
) -> fedaif::runtime::TeamSpec<fedaif::testbed::rocksample::RockSample> {
    fedaif::runtime::TeamSpec::new(fedaif::runtime::TeamSettings {
        config: fedaif::testbed::rocksample::RsConfig::new(7, 8, robots),
        seed: 3,
        trial: 5,
        episodes,
        arm: arm.into(),
        encoding: fedaif::wire::Encoding::F64,
        startup_timeout: Duration::from_secs(10),
        phase_timeout: Duration::from_secs(10),
        phases: Default::default(),
        tolerant: false,
        wait: Duration::from_millis(100),
    })
    .expect("a valid specification")
}

/// Run `f` on a thread of its own and return its result; fail (panic) if it takes longer
/// than `limit`, so that a wedged run fails the test instead of hanging it. A panic in
/// `f` is passed on. (The parties of a team all stop on their own phase timeouts; this is
/// the outer guard.)
#[allow(dead_code)]
pub fn with_deadline<R: Send + 'static>(limit: Duration, what: &str, f: impl FnOnce() -> R + Send + 'static) -> R {
    let (tx, rx) = std::sync::mpsc::channel();
    let handle = std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    match rx.recv_timeout(limit) {
        Ok(r) => {
            handle.join().expect("finished");
            r
        }
        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => panic!("{what} did not finish within {limit:?}"),
        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => match handle.join() {
            Err(panic) => std::panic::resume_unwind(panic),
            Ok(()) => unreachable!("the thread sends before it ends"),
        },
    }
}

/// What every party of an in-process team run returned.
#[allow(dead_code)]
pub struct TeamRun {
    /// The world's report, or why it failed.
    pub world: Result<fedaif::runtime::WorldReport, fedaif::runtime::RuntimeError>,
    /// Each robot's counters, or why it failed.
    pub robots: Vec<Result<fedaif::runtime::RobotCounters, fedaif::runtime::RuntimeError>>,
    /// What the intruder's action returned, if it ran.
    pub intruder: Option<usize>,
}

#[allow(dead_code)]
impl TeamRun {
    /// The world's report, after checking that every party succeeded.
    pub fn report(self) -> fedaif::runtime::WorldReport {
        for (i, r) in self.robots.iter().enumerate() {
            if let Err(e) = r {
                panic!("robot {i} failed: {e}");
            }
        }
        self.world.unwrap_or_else(|e| panic!("the world failed: {e}"))
    }
}

/// What an intruder does, on its own endpoint; returns a count for the test.
#[allow(dead_code)]
pub type IntruderAct = Box<dyn FnOnce(&mut fedaif::runtime::InProc) -> usize + Send>;

/// An intruder: one more endpoint on a team's in-process transport, subscribed to
/// `topics`, that acts once at a fixed point of the run: just before the world sends
/// the first round start of global round `round` (so before any robot acts in it). Its
/// action runs on the world's thread, on the intruder's own endpoint (what it publishes
/// comes from that endpoint, not from the world), and returns a count for the test.
#[allow(dead_code)]
pub struct Intrusion {
    /// The topics the intruder's endpoint receives.
    pub topics: Vec<fedaif::runtime::Topic>,
    /// The global round before whose start it acts.
    pub round: u32,
    /// What it does.
    pub act: IntruderAct,
}

/// The world's endpoint, which lets the intruder act before the round start it waits for.
struct Hooked {
    inner: fedaif::runtime::InProc,
    hook: Option<(u32, fedaif::runtime::InProc, IntruderAct)>,
    fired: Option<usize>,
}

impl fedaif::runtime::Transport for Hooked {
    fn publish(
        &mut self,
        topic: fedaif::runtime::Topic,
        len: usize,
        fill: &mut fedaif::runtime::transport::Fill<'_>,
    ) -> Result<(), fedaif::runtime::TransportError> {
        self.inner.publish(topic, len, fill)
    }

    fn publish_to(
        &mut self,
        topic: fedaif::runtime::Topic,
        to: &[fedaif::runtime::Addressee],
        len: usize,
        fill: &mut fedaif::runtime::transport::Fill<'_>,
    ) -> Result<(), fedaif::runtime::TransportError> {
        let mut buf = vec![0u8; len];
        fill(&mut buf)?;
        let round_start = fedaif::runtime::protocol::Kind::RoundStart as u8;
        if topic == fedaif::runtime::Topic::Control
            && buf.len() >= fedaif::runtime::protocol::HEADER_LEN
            && buf[6] == round_start
            && self
                .hook
                .as_ref()
                .is_some_and(|h| u32::from_le_bytes(buf[12..16].try_into().expect("four bytes")) >= h.0)
        {
            let (_, mut end, act) = self.hook.take().expect("checked");
            self.fired = Some(act(&mut end));
        }
        self.inner.publish_to(topic, to, len, &mut |b| {
            b.copy_from_slice(&buf);
            Ok(())
        })
    }

    fn poll_from(
        &mut self,
        timeout: Duration,
        on: &mut dyn FnMut(fedaif::runtime::Topic, fedaif::runtime::transport::Origin, &[u8]),
    ) -> Result<usize, fedaif::runtime::TransportError> {
        self.inner.poll_from(timeout, on)
    }
}

/// Run the team `spec` over [`fedaif::runtime::InProc`], one thread per party (endpoint 0
/// the world on Actions and Blocks, endpoint i + 1 robot i on Control and Blocks, and the
/// intruder's endpoint last, if there is one), inside [`with_deadline`]`(limit)`.
#[allow(dead_code)]
pub fn run_inproc<T: fedaif::testbed::Testbed>(
    spec: &fedaif::runtime::TeamSpec<T>,
    intruder: Option<Intrusion>,
    limit: Duration,
) -> TeamRun {
    use fedaif::runtime::{InProc, Topic, run_robot, run_world};

    // (`TeamSpec<T>: Clone` needs `T: Clone`; the settings clone for every testbed.)
    let spec = fedaif::runtime::TeamSpec::<T>::new(spec.settings().clone()).expect("a valid specification");
    with_deadline(limit, "the in-process team", move || {
        let mut subs = vec![vec![Topic::Actions, Topic::Blocks]];
        subs.extend((0..spec.robots()).map(|_| vec![Topic::Control, Topic::Blocks]));
        if let Some(i) = &intruder {
            subs.push(i.topics.clone());
        }
        let mut ends = InProc::team(&subs);
        let hook = intruder.map(|i| (i.round, ends.pop().expect("the intruder's endpoint"), i.act));
        let robots: Vec<InProc> = ends.drain(1..).collect();
        let mut world_end = Hooked {
            inner: ends.pop().expect("the world's endpoint"),
            hook,
            fired: None,
        };
        let spec = &spec;
        std::thread::scope(|s| {
            let handles: Vec<_> = robots
                .into_iter()
                .enumerate()
                .map(|(i, mut t)| s.spawn(move || run_robot(&mut t, spec, i)))
                .collect();
            let world = run_world(&mut world_end, spec);
            // A panicking robot is passed on once every robot has stopped.
            let robots: Vec<_> = handles.into_iter().map(|h| h.join()).collect();
            let robots = robots
                .into_iter()
                .map(|r| r.unwrap_or_else(|p| std::panic::resume_unwind(p)))
                .collect();
            TeamRun {
                world,
                robots,
                intruder: world_end.fired,
            }
        })
    })
}

#[allow(dead_code)]
pub fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_fedaif")
}

/// The iceoryx2 files of fedaif: `/dev/shm/fedaif_*` and everything under the iceoryx2
/// root, except the one global management file iceoryx2 keeps per prefix by design.
#[allow(dead_code)]
pub fn iox_files() -> std::collections::BTreeSet<std::path::PathBuf> {
    use std::collections::BTreeSet;
    use std::path::{Path, PathBuf};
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
#[allow(dead_code)]
pub fn pids_with(needle: &str) -> Vec<i32> {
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

/// Check a team's `--json` report (3 robots, seed 3, two episodes of the launcher's
/// default testbed settings, arm CF-CP-exact) against the in-process run of the same
/// trials: rewards, every robot's actions, and the final natural parameters bit for bit.
#[allow(dead_code)]
pub fn assert_equals_in_process<T: fedaif::testbed::Testbed>(report: &serde_json::Value) {
    assert_episodes_equal_in_process::<T>(report, 2);
}

/// [`assert_equals_in_process`] for a report of `episodes` episodes.
#[allow(dead_code)]
pub fn assert_episodes_equal_in_process<T: fedaif::testbed::Testbed>(report: &serde_json::Value, episodes: usize) {
    use fedaif::experiment::Arm;
    use fedaif::testbed::TestbedArgs;
    let cfg = T::configure(&TestbedArgs {
        map: "7x8".into(),
        robots: 3,
        prior_logodds: 0.0,
        field: None,
        truncate: None,
    })
    .unwrap();
    let arm = Arm::parse("CF-CP-exact", None).unwrap();
    let reported = report["episodes"].as_array().unwrap();
    assert_eq!(reported.len(), episodes, "{}", T::NAME);
    for ep in reported {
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

/// A file removed when the guard goes out of scope, also when the test panics.
#[allow(dead_code)]
pub struct RemovedAtEnd(pub std::path::PathBuf);

impl Drop for RemovedAtEnd {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}
