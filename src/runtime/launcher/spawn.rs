//! Starting, watching and stopping the processes of a team.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rand::Rng;

use super::super::TeamSpec;
use super::super::cleanup::{self, CLEANUP_LIMIT, Outcome, clean_earlier_runs};
use super::args::{FaultArgs, OutputArgs, RecordArgs, SpecFile, check_run_id};
use super::error::{LaunchError, Result};
use crate::testbed::{Testbed, TestbedName};

/// Environment variable through which the launcher tells its children its pid.
const LAUNCHED_BY: &str = "FEDAIF_LAUNCHER_PID";

/// A process started by `fedaif team` asks the kernel for SIGTERM when the launcher dies,
/// so that a SIGKILLed launcher leaves no team running; one started by hand does nothing.
pub(super) fn die_with_launcher() {
    let Some(parent) = std::env::var(LAUNCHED_BY).ok().and_then(|p| p.parse::<i32>().ok()) else {
        return;
    };
    let _ = rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM));
    // The launcher may have died before the request was in place.
    if rustix::process::getppid().map(|p| p.as_raw_nonzero().get()) != Some(parent) {
        std::process::exit(130);
    }
}

struct Party {
    name: String,
    child: Child,
    status: Option<std::process::ExitStatus>,
}

fn stop_all(parties: &mut [Party], grace: Duration) {
    for p in parties.iter_mut().filter(|p| p.status.is_none()) {
        if let Some(pid) = rustix::process::Pid::from_raw(p.child.id() as i32) {
            let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
        }
    }
    let deadline = Instant::now() + grace;
    while Instant::now() < deadline && parties.iter().any(|p| p.status.is_none()) {
        for p in parties.iter_mut().filter(|p| p.status.is_none()) {
            p.status = p.child.try_wait().ok().flatten();
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    for p in parties.iter_mut().filter(|p| p.status.is_none()) {
        let _ = p.child.kill();
        p.status = p.child.wait().ok();
    }
}

/// Memory every robot or world process of an iceoryx2 team takes per process of the
/// team, besides the shared memory: iceoryx2's ports and connections to every teammate.
/// Measured (anonymous resident memory of a robot, RockSample, 2026-12-21): 18, 33 and
/// 64 MB at 32, 64 and 128 robots, about 0.5 MB per teammate: with [`MEMORY_BASE_KB`]
/// the estimate is 7-14% above those.
pub const MEMORY_PER_PEER_KB: u64 = 500;

/// Memory of a process apart from its teammates (the executable, the testbed, buffers).
pub const MEMORY_BASE_KB: u64 = 4_000;

/// Test hook: the memory to assume available, in MB, instead of /proc/meminfo's.
pub const MEM_AVAILABLE_VAR: &str = "FEDAIF_TEST_MEM_AVAILABLE_MB";

/// Refuse, before anything starts, a team of `robots` processes over iceoryx2 (as `net`
/// says) that would not fit in this machine's available memory: the kernel would kill
/// its processes one by one (a team of 256 needs about 37 GB). Silent over Zenoh and when
/// the memory cannot be read.
pub(super) fn check_memory(net: &super::TransportArgs, robots: usize) -> Result<()> {
    if net.transport != super::TransportName::Iceoryx2 {
        return Ok(());
    }
    let available_kb = match std::env::var(MEM_AVAILABLE_VAR)
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
    {
        Some(mb) => Some(mb * 1000),
        None => std::fs::read_to_string("/proc/meminfo").ok().and_then(|m| {
            m.lines()
                .find_map(|l| l.strip_prefix("MemAvailable:"))
                .and_then(|v| v.split_whitespace().next()?.parse::<u64>().ok())
        }),
    };
    let Some(available_kb) = available_kb else {
        return Ok(());
    };
    let processes = robots as u64 + 1;
    let shared_kb = super::super::iox2::Sizing::team(robots).footprint() / 1000;
    let need_kb = processes * (MEMORY_BASE_KB + MEMORY_PER_PEER_KB * processes) + shared_kb;
    if need_kb > available_kb {
        return Err(LaunchError::Memory {
            robots,
            need_mb: need_kb / 1000,
            per_peer_kb: MEMORY_PER_PEER_KB,
            available_mb: available_kb / 1000,
        });
    }
    Ok(())
}

/// A soak run's schedule.
#[derive(Debug, Clone, Copy)]
pub(super) struct SoakPlan {
    pub seconds: f64,
    pub kill_every: Option<Duration>,
}

pub(super) fn launch<T: Testbed>(
    spec: &TeamSpec<T>,
    faults: &FaultArgs,
    out: &OutputArgs,
    record: &RecordArgs,
    run: Option<&str>,
    soak: Option<SoakPlan>,
    child_args: &[String],
) -> Result<ExitCode> {
    let run = match run {
        Some(r) => r.to_string(),
        None => format!(
            "{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_millis() % 1_000_000_000)
                .unwrap_or(0)
        ),
    };
    check_run_id(&run)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).map_err(|source| LaunchError::Process {
            what: "installing the signal handlers".into(),
            source,
        })?;
    }
    // A failed or slow clean-up does not stop this run: its services have names of their
    // own. It is bounded, and a signal ends the wait for it.
    let outcome = clean_earlier_runs(CLEANUP_LIMIT, &stop);
    if matches!(outcome, Outcome::Interrupted) {
        eprintln!("fedaif: interrupted while cleaning up after earlier runs; nothing was started");
        return Ok(ExitCode::from(130));
    }
    cleanup::report("fedaif", &outcome);
    let mut team = Team::write(spec, faults, run, child_args)?;
    // Each process records its part of the timeline into a directory of the run's own;
    // the parts are merged into the --trace file at the end.
    let _remove_trace = match &record.trace {
        Some(_) => {
            let dir = std::env::temp_dir().join(format!("fedaif-{}-{}.trace", std::process::id(), team.run));
            std::fs::create_dir_all(&dir).map_err(LaunchError::file("--trace: creating the directory", &dir))?;
            team.trace_dir = Some(dir.clone());
            Some(RemoveDirOnDrop(dir))
        }
        None => None,
    };
    // A soak's verdict reads the world's checks from its JSON results: into the file
    // asked for, or a temporary one removed at the end.
    let mut out = out.clone();
    let _remove_json = match (&soak, &out.json) {
        (Some(_), None) => {
            let p = std::env::temp_dir().join(format!("fedaif-{}-{}.soak.json", std::process::id(), team.run));
            out.json = Some(p.clone());
            Some(RemoveOnDrop(p))
        }
        _ => None,
    };
    let mut parties = team.start(spec.robots(), &out, soak)?;
    let began = Instant::now();
    let mut soaker = Soaker {
        plan: soak,
        kills: 0,
        next: soak.and_then(|p| p.kill_every).map(|d| began + d),
        began,
        seed: spec.seed(),
    };
    let mut result = supervise(&team, &mut parties, &stop, &mut soaker);
    // What the team's processes left if any was killed (never blocks the exit for long).
    let _ = clean_earlier_runs(CLEANUP_LIMIT, &AtomicBool::new(false));
    let mut trace_stats = None;
    if let (Some(path), Some(dir)) = (&record.trace, &team.trace_dir) {
        let merged = std::cell::RefCell::new(None);
        let saved = super::save("the trace", path, "json", &|p| {
            let s = super::super::trace::merge(dir, p, &team.run)?;
            *merged.borrow_mut() = Some(s);
            Ok(())
        });
        trace_stats = merged.into_inner();
        if let Some(s) = &trace_stats {
            eprintln!(
                "fedaif: trace of {} written to {} ({} spans, {} message arrows; {} spans left open by a stopped process were closed)",
                super::output::count(s.parts as u64, "process", "processes"),
                path.display(),
                s.spans,
                s.flows,
                s.closed_unfinished
            );
        }
        if let Err(e) = saved {
            tracing::error!("fedaif: {e}");
            if result.is_ok() {
                result = Err(e);
            }
        }
    }
    let verdict = soak.map(|_| soak_verdict(&result, out.json.as_deref(), soaker.kills, began.elapsed()));
    if let Some(dir) = &record.out {
        let run_info = RunInfo {
            verdict: verdict.as_deref(),
            spec,
            faults,
            out: &out,
            record,
            soak,
            kills: soaker.kills,
            took: began.elapsed(),
            result: &result,
            trace: trace_stats.as_ref(),
            run: &team.run,
        };
        if let Err(e) = write_out_dir(dir, &run_info) {
            tracing::error!("fedaif: {e}");
            if result.is_ok() {
                result = Err(e);
            }
        }
    }
    if let Some(verdict) = verdict {
        println!("{verdict}");
        if verdict.starts_with("soak FAIL") && result.is_ok() {
            return Ok(ExitCode::from(1));
        }
    }
    result
}

/// A soak's last line: PASS, or FAIL naming what failed.
fn soak_verdict(result: &Result<ExitCode>, json: Option<&Path>, kills: u64, took: Duration) -> String {
    let killed = format!(
        "{} killed with SIGKILL and restarted, {:.1} s",
        super::output::count(kills, "robot", "robots"),
        took.as_secs_f64()
    );
    let results: Option<serde_json::Value> = json
        .and_then(|p| std::fs::read_to_string(p).ok())
        .and_then(|t| serde_json::from_str(&t).ok());
    let failures: Vec<String> = results
        .as_ref()
        .and_then(|v| v["failures"].as_array().cloned())
        .unwrap_or_default()
        .iter()
        .filter_map(|f| f.as_str().map(str::to_string))
        .collect();
    match result {
        Ok(code) if *code == ExitCode::from(130) => format!("soak FAIL: interrupted by a signal ({killed})"),
        Ok(_) if results.is_none() => format!("soak FAIL: the world's results could not be read ({killed})"),
        Ok(_) if failures.is_empty() => format!(
            "soak PASS: every robot's belief equals the centralized posterior, every ledger the data log, no improper belief ({killed})"
        ),
        Ok(_) => format!("soak FAIL: {} ({killed})", failures.join("; ")),
        Err(e) if !failures.is_empty() => format!("soak FAIL: {} ({e})", failures.join("; ")),
        Err(e) => format!("soak FAIL: {e} ({killed})"),
    }
}

/// What starting a team's processes needs: the executable, the run, the specification
/// file the children read (removed when this is dropped), the robots' fault options.
struct Team {
    exe: PathBuf,
    run: String,
    spec_path: PathBuf,
    /// The run's secret, created by the launcher for its children (mode 0600).
    secret_path: PathBuf,
    fault_args: Vec<String>,
    /// Options every child gets (the wait mode).
    child_args: Vec<String>,
    /// Where each process records its part of the timeline (--trace).
    trace_dir: Option<PathBuf>,
    _remove_spec: RemoveOnDrop,
    _remove_secret: RemoveOnDrop,
}

impl Team {
    /// Write the specification file for the children of run `run`.
    fn write<T: Testbed>(spec: &TeamSpec<T>, faults: &FaultArgs, run: String, child_args: &[String]) -> Result<Self> {
        let exe = std::env::current_exe().map_err(|source| LaunchError::Process {
            what: "finding this executable to start the world and the robots".into(),
            source,
        })?;
        // The children read the team from one file: the specification as validated here,
        // named by the launcher's pid so that a later launcher can remove it if this one
        // is killed before it removes the file itself.
        remove_stale_spec_files();
        let spec_path = std::env::temp_dir().join(format!("fedaif-{}-{run}.spec.json", std::process::id()));
        let file = SpecFile {
            testbed: TestbedName::parse(T::NAME)?,
            spec: serde_json::from_str(&spec.to_json()).expect("a specification is JSON"),
        };
        let text = serde_json::to_string(&file).expect("a specification file serializes");
        std::fs::write(&spec_path, text).map_err(LaunchError::file("writing the team specification", &spec_path))?;
        let remove_spec = RemoveOnDrop(spec_path.clone());
        // The secret goes to the children in a file only this user can read, never on a
        // command line; it is removed with the specification.
        let secret_path = std::env::temp_dir().join(format!("fedaif-{}-{run}.secret", std::process::id()));
        let _ = std::fs::remove_file(&secret_path);
        crate::runtime::secret::RunSecret::create(&secret_path)?;
        Ok(Self {
            exe,
            run,
            _remove_spec: remove_spec,
            _remove_secret: RemoveOnDrop(secret_path.clone()),
            secret_path,
            spec_path,
            fault_args: faults.to_args(),
            child_args: child_args.to_vec(),
            trace_dir: None,
        })
    }

    /// Start a process; it stops when the launcher dies, even by SIGKILL (see
    /// [`die_with_launcher`]).
    fn spawn(&self, name: String, mut cmd: Command) -> Result<Party> {
        cmd.env(LAUNCHED_BY, std::process::id().to_string());
        let child = cmd.spawn().map_err(|source| LaunchError::Process {
            what: format!("starting {name} from {}", self.exe.display()),
            source,
        })?;
        Ok(Party {
            name,
            child,
            status: None,
        })
    }

    fn robot(&self, i: usize) -> Result<Party> {
        let mut cmd = Command::new(&self.exe);
        cmd.arg("robot")
            .arg("--run")
            .arg(&self.run)
            .arg("--id")
            .arg(i.to_string())
            .arg("--spec")
            .arg(&self.spec_path)
            .arg("--secret")
            .arg(&self.secret_path)
            .args(&self.child_args)
            .args(&self.fault_args);
        if let Some(d) = &self.trace_dir {
            cmd.arg("--trace-dir").arg(d);
        }
        self.spawn(format!("robot {i}"), cmd)
    }

    /// Start the world, then the robots; on a failure, stop what was started.
    fn start(&self, robots: usize, out: &OutputArgs, soak: Option<SoakPlan>) -> Result<Vec<Party>> {
        let mut world = Command::new(&self.exe);
        world
            .arg("world")
            .arg("--run")
            .arg(&self.run)
            .arg("--spec")
            .arg(&self.spec_path)
            .arg("--secret")
            .arg(&self.secret_path)
            .args(&self.child_args);
        if let Some(j) = &out.json {
            world.arg("--json").arg(j);
        }
        if let Some(d) = &out.hdr_log {
            world.arg("--hdr-log").arg(d);
        }
        if let Some(plan) = soak {
            world.arg("--stop-after").arg(plan.seconds.to_string());
        }
        if let Some(d) = &self.trace_dir {
            world.arg("--trace-dir").arg(d);
        }
        let mut parties = Vec::with_capacity(robots + 1);
        parties.push(self.spawn("the world".into(), world)?);
        for i in 0..robots {
            match self.robot(i) {
                Ok(p) => parties.push(p),
                Err(e) => {
                    stop_all(&mut parties, Duration::from_secs(3));
                    return Err(e);
                }
            }
        }
        Ok(parties)
    }
}

/// A soak's robot killer.
struct Soaker {
    plan: Option<SoakPlan>,
    kills: u64,
    next: Option<Instant>,
    began: Instant,
    seed: u64,
}

impl Soaker {
    /// When a kill is due, SIGKILL a robot (chosen by the seed) and start it again.
    fn tick(&mut self, team: &Team, parties: &mut [Party]) -> Result<()> {
        let Some(at) = self.next.filter(|at| Instant::now() >= *at) else {
            return Ok(());
        };
        let robots = parties.len() - 1;
        let victim =
            1 + crate::rng::stream(self.seed, self.kills, 0, 0, crate::rng::Purpose::Faults).random_range(0..robots);
        let p = &mut parties[victim];
        if p.status.is_none() {
            let _ = p.child.kill();
            let _ = p.child.wait();
            // The dead robot's ports go before its successor opens its own.
            cleanup::report(
                "fedaif soak",
                &clean_earlier_runs(CLEANUP_LIMIT, &AtomicBool::new(false)),
            );
            self.kills += 1;
            tracing::warn!(
                "fedaif soak: killed robot {} at {:.1} s (kill {}); restarting it",
                victim - 1,
                self.began.elapsed().as_secs_f64(),
                self.kills
            );
            parties[victim] = team.robot(victim - 1)?;
        }
        self.next = Some(at + self.plan.and_then(|p| p.kill_every).expect("scheduled"));
        Ok(())
    }
}

/// Watch the team until the world ends the run, a process fails, or a signal comes.
fn supervise(team: &Team, parties: &mut [Party], stop: &AtomicBool, soaker: &mut Soaker) -> Result<ExitCode> {
    loop {
        if stop.load(Ordering::Relaxed) {
            stop_all(parties, Duration::from_secs(3));
            eprintln!(
                "fedaif: interrupted: every process of the team is stopped (the report above covers what completed)"
            );
            return Ok(ExitCode::from(130));
        }
        for p in parties.iter_mut().filter(|p| p.status.is_none()) {
            match p.child.try_wait() {
                Ok(status) => p.status = status,
                Err(e) => {
                    stop_all(parties, Duration::from_secs(3));
                    return Err(LaunchError::Process {
                        what: "waiting for a child process".into(),
                        source: e,
                    });
                }
            }
        }
        // A signal to the whole process group stops the children too: report the
        // signal, not their exits.
        if stop.load(Ordering::Relaxed) {
            continue;
        }
        let world_done = parties[0].status;
        if let Some(failed) = parties.iter().find(|p| p.status.is_some_and(|s| !s.success())) {
            // In a soak, robots still waiting to rejoin when the world ends are stopped, not failed.
            if !(soaker.plan.is_some() && world_done.is_some_and(|s| s.success())) {
                let died = LaunchError::Died {
                    name: failed.name.clone(),
                    pid: failed.child.id(),
                    status: failed.status.expect("has exited"),
                };
                tracing::error!("fedaif: {died}; stopping the others");
                stop_all(parties, Duration::from_secs(3));
                return Err(died);
            }
        }
        if world_done.is_some_and(|s| s.success()) {
            // The world has ended the run: every robot has been told; give them a
            // moment to exit, then stop what is left (robots that never rejoined).
            let grace = Instant::now() + Duration::from_secs(5);
            while Instant::now() < grace && parties.iter().any(|p| p.status.is_none()) {
                for p in parties.iter_mut().filter(|p| p.status.is_none()) {
                    p.status = p.child.try_wait().ok().flatten();
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            stop_all(parties, Duration::from_secs(3));
            return Ok(ExitCode::SUCCESS);
        }
        soaker.tick(team, parties)?;
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Remove the specification files, secrets and trace directories of launchers that are
/// no longer running (killed before they could remove their own):
/// `fedaif-<pid>-<run>.spec.json`, `fedaif-<pid>-<run>.secret`,
/// `fedaif-<pid>-<run>.trace` and a secret's temporary `fedaif-<pid>-<run>.tmp<writer>`
/// in the temporary directory, whose `<pid>` (and `<writer>`) has no process.
/// A live launcher's files are never touched.
fn remove_stale_spec_files() {
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(rest) = name.to_str().and_then(|n| n.strip_prefix("fedaif-")) else {
            continue;
        };
        let trace_dir = rest.ends_with(".trace");
        // A secret's temporary file (`fedaif-<pid>-<run>.tmp<writer pid>`, see
        // `RunSecret::create`), left by a process killed while it wrote the secret.
        let writer = rest
            .rsplit_once(".tmp")
            .and_then(|(_, w)| w.parse::<u32>().ok())
            .filter(|w| *w != std::process::id() && !Path::new(&format!("/proc/{w}")).exists());
        if !rest.ends_with(".spec.json") && !rest.ends_with(".secret") && !trace_dir && writer.is_none() {
            continue;
        }
        let Some(pid) = rest.split('-').next().and_then(|p| p.parse::<u32>().ok()) else {
            continue;
        };
        if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            if trace_dir {
                let _ = std::fs::remove_dir_all(e.path());
            } else {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// Removes a file when dropped (the launcher's specification file, on every exit path).
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Removes a directory and what is in it when dropped (the parts of a trace).
struct RemoveDirOnDrop(PathBuf);

impl Drop for RemoveDirOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// What a report directory's run.json says about the run.
struct RunInfo<'a, T: Testbed> {
    spec: &'a TeamSpec<T>,
    faults: &'a FaultArgs,
    out: &'a OutputArgs,
    record: &'a RecordArgs,
    soak: Option<SoakPlan>,
    kills: u64,
    took: Duration,
    result: &'a Result<ExitCode>,
    trace: Option<&'a crate::runtime::trace::MergeStats>,
    run: &'a str,
    verdict: Option<&'a str>,
}

/// Fill the report directory: run.json, copies of the results, logs and trace written
/// elsewhere, then the figures and report.html. A file that cannot be written goes to
/// the fallback of [`super::save`].
fn write_out_dir<T: Testbed>(dir: &Path, info: &RunInfo<'_, T>) -> Result<()> {
    let spec: serde_json::Value = serde_json::from_str(&info.spec.to_json()).expect("a specification is JSON");
    let outcome = match info.result {
        Ok(code) if *code == ExitCode::SUCCESS => "completed".to_string(),
        Ok(code) if *code == ExitCode::from(130) => "interrupted by a signal".to_string(),
        Ok(_) => "failed".to_string(),
        Err(e) => format!("failed: {e}"),
    };
    let json = serde_json::json!({
        "command": if info.soak.is_some() { "soak" } else { "team" },
        "argv": std::env::args().collect::<Vec<_>>(),
        "run": info.run,
        "testbed": T::NAME,
        "testbed_description": T::describe(info.spec.config()),
        "robots": info.spec.robots(),
        "episodes": info.spec.episodes(),
        "arm": info.spec.arm().name,
        "seed": info.spec.seed(),
        "tolerant": info.spec.tolerant(),
        "spec": spec,
        "faults": info.faults.to_args(),
        "soak": info.soak.map(|p| serde_json::json!({
            "seconds": p.seconds,
            "kill_every_s": p.kill_every.map(|d| d.as_secs_f64()),
            "kills": info.kills,
        })),
        "wall_clock_s": info.took.as_secs_f64(),
        "outcome": outcome,
        "verdict": info.verdict,
        "trace": info.trace,
        "version": crate::report::version(),
        "host": crate::report::host(),
        "unix_time": std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0),
    });
    let text = serde_json::to_string_pretty(&json).expect("JSON") + "\n";
    super::save("the run settings", &dir.join("run.json"), "json", &|p| {
        std::fs::write(p, &text)
    })?;
    let copy = |what: &'static str, from: &Option<PathBuf>, to: PathBuf| -> Result<()> {
        match from {
            Some(f) if *f != to && f.exists() => {
                let from = f.clone();
                super::save(what, &to, "copy", &move |p| {
                    if from.is_dir() {
                        std::fs::create_dir_all(p)?;
                        for e in std::fs::read_dir(&from)?.flatten() {
                            std::fs::copy(e.path(), p.join(e.file_name()))?;
                        }
                        Ok(())
                    } else {
                        std::fs::copy(&from, p).map(|_| ())
                    }
                })
            }
            _ => Ok(()),
        }
    };
    copy("the results", &info.out.json, dir.join("results.json"))?;
    copy("the interval logs", &info.out.hdr_log, dir.join("hdr"))?;
    copy("the trace", &info.record.trace, dir.join("trace.json"))?;
    match crate::report::write(dir) {
        Ok(page) => {
            eprintln!("fedaif: report written to {}", page.display());
            Ok(())
        }
        Err(e) => Err(LaunchError::Process {
            what: format!("writing the report in {}", dir.display()),
            source: std::io::Error::other(e.to_string()),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pid above Linux's largest (2²² = 4,194,304), which no process can have.
    const NO_PROCESS: u32 = 4_194_305;

    #[test]
    fn stale_files_of_dead_launchers_are_removed_and_live_ones_kept() {
        let dir = std::env::temp_dir();
        let me = std::process::id();
        let run = format!("stale-unit-{me}");
        let stale = [
            format!("fedaif-{NO_PROCESS}-{run}.spec.json"),
            format!("fedaif-{NO_PROCESS}-{run}.secret"),
            // A secret's temporary file, its writer killed before it linked or removed it.
            format!("fedaif-{NO_PROCESS}-{run}.tmp{NO_PROCESS}"),
        ];
        let live = [
            format!("fedaif-{me}-{run}.spec.json"),
            // Still being written by a live process (this one).
            format!("fedaif-{NO_PROCESS}-{run}-b.tmp{me}"),
        ];
        for name in stale.iter().chain(&live) {
            std::fs::write(dir.join(name), b"x").expect("a file in the temporary directory");
        }
        remove_stale_spec_files();
        for name in &stale {
            assert!(!dir.join(name).exists(), "{name} was left behind");
        }
        for name in &live {
            assert!(dir.join(name).exists(), "{name} was removed");
            std::fs::remove_file(dir.join(name)).expect("cleaning up");
        }
    }
}
