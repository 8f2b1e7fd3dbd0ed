//! The process entry points of a team: `fedaif world`, `fedaif robot` and the launcher
//! `fedaif team`, which starts the world and N robot processes (the same executable,
//! found with `std::env::current_exe()`), waits for them, and stops them all, on
//! success, on a failure of any one of them, and on SIGINT or SIGTERM.

mod args;
mod error;
mod net;
mod output;
mod spawn;
mod tap;

pub use args::{
    EncodingName, FaultArgs, LaunchArgs, OutputArgs, RecordArgs, RobotArgs, SoakArgs, TeamArgs, WorldArgs,
    parse_unsigned,
};
pub use error::{LaunchError, Result};
pub use net::{ClockOffsets, Endpoint, TransportArgs, TransportName};
pub use output::print_report;
pub use spawn::{MEM_AVAILABLE_VAR, MEMORY_BASE_KB, MEMORY_PER_PEER_KB};
pub use tap::{TapArgs, tap_main};

use std::process::ExitCode;
use std::time::Duration;

use super::cleanup::{CLEANUP_LIMIT, clean_earlier_runs};
use super::faults::Faulty;
use super::iox2::{OnFull, Role, Sizing};
use super::world::WorldReport;
use super::{TeamSpec, run_robot, world::run_world_clocked};
use crate::testbed::{Testbed, TestbedName, Visit};
use crate::wire::Encoding;
use args::{check_run_id, child_spec, child_testbed};
use output::{write_hdr_logs, write_json};
use spawn::{SoakPlan, die_with_launcher, launch};

/// Entry point of `fedaif world`: run the world and print its report.
pub fn world_main(args: &WorldArgs) -> Result<()> {
    die_with_launcher();
    check_run_id(&args.run)?;
    args.team.net.check()?;
    let (testbed, file) = child_testbed(&args.spec, &args.team)?;
    struct W<'a>(&'a WorldArgs, Option<(TestbedName, String)>);
    impl Visit for W<'_> {
        type Out = Result<()>;
        fn visit<T: Testbed>(self) -> Result<()> {
            world_for::<T>(self.0, child_spec(self.1.as_ref(), &self.0.team)?)
        }
    }
    let r = testbed.visit(W(args, file));
    finish_trace();
    exit_if_interrupted(r)
}

/// Start recording this process's part of the timeline, when asked.
fn start_trace(dir: Option<&std::path::Path>, robot: Option<usize>) -> Result<()> {
    let Some(dir) = dir else {
        return Ok(());
    };
    let path = super::trace::part_path(dir, robot);
    let party = robot.map_or_else(|| "world".to_string(), |i| format!("robot {i}"));
    let index = robot.map_or(0, |i| i as u32 + 1);
    super::trace::start(&path, &party, index).map_err(LaunchError::file("--trace-dir: cannot write", &path))
}

/// Write out this process's part of the timeline (before a signal's exit too).
fn finish_trace() {
    if let Err(e) = super::trace::finish() {
        tracing::warn!("trace: writing this process's part failed: {e}");
    }
}

fn world_for<T: Testbed>(args: &WorldArgs, spec: TeamSpec<T>) -> Result<()> {
    args.out.prepare()?;
    let spec = spec.with_secret(args::run_secret(&args.secret, &args.run)?);
    start_trace(args.trace_dir.as_deref(), None)?;
    let outcome = clean_earlier_runs(CLEANUP_LIMIT, &std::sync::atomic::AtomicBool::new(false));
    super::cleanup::report("fedaif world", &outcome);
    let stop_after = match args.stop_after {
        Some(s) if s.is_finite() && (0.0..=1e9).contains(&s) => Some(Duration::from_secs_f64(s)),
        Some(s) => {
            return Err(LaunchError::arg(
                "--stop-after",
                s,
                "must be a number of seconds, 0 or more",
            ));
        }
        None => None,
    };
    let spin = args.team.spin();
    let mut t = net::open(
        &args.team.net,
        &args.run,
        Role::World,
        sizing(&spec),
        on_full(&spec),
        waits(&spec),
        spin,
    )
    .map_err(|source| LaunchError::Transport {
        who: "the world".into(),
        source,
    })?;
    let bar = progress_bar(spec.episodes(), stop_after);
    let mut traced = super::trace::Traced(&mut t);
    let t_run: &mut dyn super::Transport = if args.trace_dir.is_some() {
        &mut traced
    } else {
        traced.0
    };
    let clocks = args.team.net.clocks(&args.run);
    let report = run_world_clocked(t_run, &spec, stop_after, clocks, &mut |p| {
        show_progress(&bar, p, stop_after)
    })?;
    bar.finish_and_clear();
    drop(t);
    print_report(&mut std::io::stdout(), &spec, &report, stop_after).map_err(|e| LaunchError::Process {
        what: "printing the report".into(),
        source: e,
    })?;
    if let Some(note) = args.team.net.latency_note(&args.run, &report.offsets) {
        println!("{note}");
    }
    if let Some(path) = &args.out.json {
        save("the results", path, "json", &|p| write_json(p, &spec, &report))?;
    }
    if let Some(dir) = &args.out.hdr_log {
        save("the interval logs", dir, "hdr", &|p| write_hdr_logs(p, &report))?;
    }
    if report.interrupted {
        return Err(LaunchError::Interrupted);
    }
    let failed = soak_failures(&spec, &report);
    if !failed.is_empty() {
        return Err(LaunchError::Checks(failed));
    }
    Ok(())
}

/// Episodes from which a team shows a progress bar (a soak always does).
const PROGRESS_FROM: u64 = 20;

/// A progress bar on stderr for a long run (many episodes, or a soak), drawn only when
/// stderr is a terminal.
fn progress_bar(episodes: u64, until: Option<Duration>) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    if !std::io::stderr().is_terminal() || (until.is_none() && episodes < PROGRESS_FROM) {
        return indicatif::ProgressBar::hidden();
    }
    let (len, unit) = match until {
        Some(d) => (d.as_secs().max(1), "s"),
        None => (episodes, "episodes"),
    };
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {unit} ({{eta}} left) {{msg}}"
        ))
        .expect("a valid template")
        .progress_chars("=> "),
    );
    bar
}

fn show_progress(bar: &indicatif::ProgressBar, p: super::world::Progress, until: Option<Duration>) {
    let rate = p.rounds as f64 / p.elapsed.as_secs_f64().max(1e-9);
    match until {
        Some(_) => bar.set_position(p.elapsed.as_secs()),
        None => bar.set_position(p.episodes),
    }
    bar.set_message(format!(
        "{} episodes, {rate:.0} rounds/s, crashes {}, recoveries {}, repair requests {}, retransmitted {}",
        p.episodes, p.crashes, p.recoveries, p.requests, p.retransmitted
    ));
}

/// Write `what` to `path`; if that fails, write it to a fallback in the temporary
/// directory (`fedaif-<pid>-<what>.<ext>`) instead and fail naming both, so that a run's
/// results are never lost. The experiments use it for their `--out` directories too.
pub fn save(
    what: &'static str,
    path: &std::path::Path,
    ext: &str,
    write: &dyn Fn(&std::path::Path) -> std::io::Result<()>,
) -> Result<()> {
    let Err(source) = write(path) else {
        return Ok(());
    };
    let fallback = std::env::temp_dir().join(format!("fedaif-{}-{what}.{ext}", std::process::id()).replace(' ', "-"));
    match write(&fallback) {
        Ok(()) => Err(LaunchError::SavedElsewhere {
            what,
            path: path.to_path_buf(),
            fallback,
            source,
        }),
        Err(_) => Err(LaunchError::File {
            what: "writing the results to",
            path: path.to_path_buf(),
            source,
        }),
    }
}

/// Exit quietly with status 130 when a child was stopped by SIGINT or SIGTERM (its
/// resources are released by then; the launcher prints the one line).
fn exit_if_interrupted(r: Result<()>) -> Result<()> {
    match r {
        Err(LaunchError::Interrupted) => std::process::exit(130),
        Err(LaunchError::Run(e)) if e.is_interrupted() => std::process::exit(130),
        Err(LaunchError::Transport {
            source: super::TransportError::Interrupted,
            ..
        }) => std::process::exit(130),
        r => r,
    }
}

/// The team's services and this party's publishers, sized from the specification.
fn sizing<T: Testbed>(spec: &TeamSpec<T>) -> Sizing {
    Sizing {
        team: spec.robots(),
        max_block: Some(spec.max_block_len()),
        max_control: Some(spec.max_control_len()),
    }
}

/// The timeouts the transport needs: the start-up timeout, and a tolerant team's phase
/// timeout.
fn waits<T: Testbed>(spec: &TeamSpec<T>) -> net::Waits {
    net::Waits {
        startup: spec.startup_timeout(),
        tolerant_phase: spec.tolerant().then(|| spec.phase_timeout()),
    }
}

/// A tolerant team skips a stalled subscriber instead of failing.
fn on_full<T: Testbed>(spec: &TeamSpec<T>) -> OnFull {
    if spec.tolerant() { OnFull::Skip } else { OnFull::Fail }
}

/// Tolerance for |η_robot − η_central| after repair: the f64 encoding carries every
/// increment exactly, so only summation order separates the two (f32 rounds each value).
fn deviation_tolerance<T: Testbed>(spec: &TeamSpec<T>) -> f64 {
    match spec.encoding() {
        Encoding::F64 => 1e-12,
        Encoding::F32 => 1e-5,
    }
}

/// What the checks of a run's beliefs found wrong, per episode (empty: every check
/// passed). Strict and tolerant runs alike: with exact fusion every reporting robot's
/// belief must equal the centralized posterior of what was published (named robot by
/// robot when one differs) and its ledger the data log; with any rule no belief may be
/// improper. (Naive and CI fusion differ from the central belief by design.)
pub fn soak_failures<T: Testbed>(spec: &TeamSpec<T>, r: &WorldReport) -> Vec<String> {
    let tol = deviation_tolerance(spec);
    let exact = spec.arm().fusion == Some(crate::fusion::FusionRule::Exact);
    let mut out = Vec::new();
    for e in &r.episodes {
        let scale = e.published_central.iter().fold(1.0f64, |m, x| m.max(x.abs()));
        for (robot, eta) in e.reported.iter().zip(&e.final_eta).filter(|_| exact) {
            let dev = eta
                .iter()
                .zip(&e.published_central)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            if dev > tol * scale || dev.is_nan() {
                out.push(format!(
                    "trial {}: robot {robot}'s belief differs from the centralized posterior by {dev:.3e}",
                    e.trial
                ));
            }
        }
        if !e.ledger_mismatch.is_empty() {
            out.push(format!(
                "trial {}: ledgers of robots {:?} differ from the data log",
                e.trial, e.ledger_mismatch
            ));
        }
        if !e.improper.is_empty() {
            out.push(format!(
                "trial {}: improper beliefs at robots {:?}",
                e.trial, e.improper
            ));
        }
    }
    if r.resilience.robots.improper > 0 {
        out.push(format!(
            "{} improper beliefs seen by robots",
            r.resilience.robots.improper
        ));
    }
    out
}

/// The environment variable that skews robots' clocks, for testing the clock offset
/// estimate: `ROBOT:NANOSECONDS[,ROBOT:NANOSECONDS...]`, such as `1:5000000000` (robot 1's
/// clock 5 s ahead of the host's).
pub const CLOCK_SKEW_VAR: &str = "FEDAIF_TEST_CLOCK_SKEW";

/// Skew this robot's clock as [`CLOCK_SKEW_VAR`] says (a malformed value is an error).
fn test_clock_skew(id: usize) -> Result<()> {
    let Ok(v) = std::env::var(CLOCK_SKEW_VAR) else {
        return Ok(());
    };
    for part in v.split(',') {
        let parsed = part
            .split_once(':')
            .and_then(|(r, ns)| Some((r.trim().parse::<usize>().ok()?, ns.trim().parse::<i64>().ok()?)));
        let Some((robot, ns)) = parsed else {
            return Err(LaunchError::arg(
                CLOCK_SKEW_VAR,
                &v,
                "is not ROBOT:NANOSECONDS[,ROBOT:NANOSECONDS...]",
            ));
        };
        if robot == id {
            super::protocol::set_clock_skew(ns);
        }
    }
    Ok(())
}

/// Entry point of `fedaif robot`.
pub fn robot_main(args: &RobotArgs) -> Result<()> {
    die_with_launcher();
    check_run_id(&args.run)?;
    args.team.net.check()?;
    let (testbed, file) = child_testbed(&args.spec, &args.team)?;
    struct R<'a>(&'a RobotArgs, Option<(TestbedName, String)>);
    impl Visit for R<'_> {
        type Out = Result<()>;
        fn visit<T: Testbed>(self) -> Result<()> {
            robot_for::<T>(self.0, child_spec(self.1.as_ref(), &self.0.team)?)
        }
    }
    let r = testbed.visit(R(args, file));
    finish_trace();
    exit_if_interrupted(r)
}

fn robot_for<T: Testbed>(args: &RobotArgs, spec: TeamSpec<T>) -> Result<()> {
    if args.id >= spec.robots() {
        return Err(LaunchError::RobotId {
            id: args.id,
            last: spec.robots() - 1,
        });
    }
    test_clock_skew(args.id)?;
    let spec = spec.with_secret(args::run_secret(&args.secret, &args.run)?);
    let faults = args.faults.config(&spec, args.id)?;
    start_trace(args.trace_dir.as_deref(), Some(args.id))?;
    let traced = args.trace_dir.is_some();
    let (role, spin) = (Role::Robot(args.id), args.team.spin());
    let t = net::open(
        &args.team.net,
        &args.run,
        role,
        sizing(&spec),
        on_full(&spec),
        waits(&spec),
        spin,
    )
    .map_err(|source| LaunchError::Transport {
        who: format!("robot {}", args.id),
        source,
    })?;
    use super::trace::Traced;
    let id = args.id;
    let counters = match (faults, traced) {
        (Some(cfg), false) => run_robot(&mut Faulty::new(t, id as u32, cfg), &spec, id)?,
        (Some(cfg), true) => run_robot(&mut Traced(&mut Faulty::new(t, id as u32, cfg)), &spec, id)?,
        (None, false) => run_robot(&mut { t }, &spec, id)?,
        (None, true) => run_robot(&mut Traced(&mut { t }), &spec, id)?,
    };
    if counters.rejected > 0 || counters.rejected_control > 0 {
        tracing::warn!(
            "robot {}: dropped {} invalid blocks and {} invalid control messages",
            args.id,
            counters.rejected,
            counters.rejected_control
        );
    }
    Ok(())
}

/// Entry point of `fedaif team`: start the world and the robots, wait, stop them all.
pub fn team_main(args: &LaunchArgs) -> Result<ExitCode> {
    struct L<'a>(&'a LaunchArgs);
    impl Visit for L<'_> {
        type Out = Result<ExitCode>;
        fn visit<T: Testbed>(self) -> Self::Out {
            let a = self.0;
            a.team.net.check()?;
            let spec = a.team.spec::<T>()?;
            spawn::check_memory(&a.team.net, spec.robots())?;
            a.faults.config(&spec, 0)?;
            let out = a.record.prepare(&a.out)?;
            launch(
                &spec,
                &a.faults,
                &out,
                &a.record,
                a.run.as_deref(),
                None,
                &[a.team.wait_args(), a.team.net.to_args()].concat(),
            )
        }
    }
    args.team.testbed()?.visit(L(args))
}

/// Entry point of `fedaif soak`: a tolerant team under faults and crashes for a set time.
pub fn soak_main(args: &SoakArgs) -> Result<ExitCode> {
    let mut team = args.team.clone();
    team.tolerate_faults = true;
    // Episodes until the time is up (the world ends the run).
    team.episodes = 1_000_000;
    if !(args.minutes.is_finite() && args.minutes > 0.0) {
        return Err(LaunchError::arg("--minutes", args.minutes, "must be a positive number"));
    }
    if !(args.kill_every.is_finite() && args.kill_every >= 0.0) {
        return Err(LaunchError::arg(
            "--kill-every",
            args.kill_every,
            "must be a number of seconds, 0 for never",
        ));
    }
    let plan = SoakPlan {
        seconds: args.minutes * 60.0,
        kill_every: (args.kill_every > 0.0).then(|| Duration::from_secs_f64(args.kill_every)),
    };
    struct S<'a>(&'a SoakArgs, TeamArgs, SoakPlan);
    impl Visit for S<'_> {
        type Out = Result<ExitCode>;
        fn visit<T: Testbed>(self) -> Self::Out {
            self.1.net.check()?;
            let spec = self.1.spec::<T>()?;
            spawn::check_memory(&self.1.net, spec.robots())?;
            self.0.faults.config(&spec, 0)?;
            let out = self.0.record.prepare(&self.0.out)?;
            launch(
                &spec,
                &self.0.faults,
                &out,
                &self.0.record,
                self.0.run.as_deref(),
                Some(self.2),
                &[self.1.wait_args(), self.1.net.to_args()].concat(),
            )
        }
    }
    team.testbed()?.visit(S(args, team.clone(), plan))
}
