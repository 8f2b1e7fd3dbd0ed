//! Starting, watching and stopping the processes of a team.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rand::Rng;

use super::super::TeamSpec;
use super::super::cleanup::{self, CLEANUP_LIMIT, Outcome, clean_earlier_runs};
use super::args::{FaultArgs, OutputArgs, SpecFile, check_run_id};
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
    let team = Team::write(spec, faults, run, child_args)?;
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
    let result = supervise(&team, &mut parties, &stop, &mut soaker);
    // What the team's processes left if any was killed (never blocks the exit for long).
    let _ = clean_earlier_runs(CLEANUP_LIMIT, &AtomicBool::new(false));
    if soak.is_some() {
        let verdict = soak_verdict(&result, out.json.as_deref(), soaker.kills, began.elapsed());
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

/// Remove the specification and secret files of launchers that are no longer running
/// (killed before they could remove their own): `fedaif-<pid>-<run>.spec.json` and
/// `fedaif-<pid>-<run>.secret` in the temporary directory, whose `<pid>` has no process. A live launcher's file is never touched.
fn remove_stale_spec_files() {
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(rest) = name.to_str().and_then(|n| n.strip_prefix("fedaif-")) else {
            continue;
        };
        if !rest.ends_with(".spec.json") && !rest.ends_with(".secret") {
            continue;
        }
        let Some(pid) = rest.split('-').next().and_then(|p| p.parse::<u32>().ok()) else {
            continue;
        };
        if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = std::fs::remove_file(e.path());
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
