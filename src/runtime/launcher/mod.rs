//! The process entry points of a team: `fedaif world`, `fedaif robot` and the launcher
//! `fedaif team`, which starts the world and N robot processes (the same executable,
//! found with `std::env::current_exe()`), waits for them, and stops them all, on
//! success, on a failure of any one of them, and on SIGINT or SIGTERM.

mod args;
mod error;
mod output;
mod spawn;

pub use args::{
    EncodingName, FaultArgs, LaunchArgs, OutputArgs, RobotArgs, SoakArgs, TeamArgs, WorldArgs, parse_unsigned,
};
pub use error::{LaunchError, Result};
pub use output::print_report;

use std::process::ExitCode;
use std::time::Duration;

use super::faults::Faulty;
use super::iox2::{Iox2, OnFull, Role, cleanup_dead_nodes};
use super::world::WorldReport;
use super::{TeamSpec, run_robot, world::run_world_for};
use crate::testbed::{Testbed, TestbedName, Visit};
use crate::wire::Encoding;
use args::{check_run_id, child_spec, child_testbed};
use output::{write_hdr_logs, write_json};
use spawn::{SoakPlan, die_with_launcher, launch};

/// Entry point of `fedaif world`: run the world and print its report.
pub fn world_main(args: &WorldArgs) -> Result<()> {
    die_with_launcher();
    check_run_id(&args.run)?;
    let (testbed, file) = child_testbed(&args.spec, &args.team)?;
    struct W<'a>(&'a WorldArgs, Option<(TestbedName, String)>);
    impl Visit for W<'_> {
        type Out = Result<()>;
        fn visit<T: Testbed>(self) -> Result<()> {
            world_for::<T>(self.0, child_spec(self.1.as_ref(), &self.0.team)?)
        }
    }
    testbed.visit(W(args, file))
}

fn world_for<T: Testbed>(args: &WorldArgs, spec: TeamSpec<T>) -> Result<()> {
    args.out.prepare()?;
    if let Err(e) = cleanup_dead_nodes() {
        tracing::warn!("fedaif world: cleaning up after earlier crashed runs: {e}");
    }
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
    let mut t = Iox2::open_with(&args.run, Role::World, spec.robots(), on_full(&spec)).map_err(|source| {
        LaunchError::Transport {
            who: "the world".into(),
            source,
        }
    })?;
    let report = run_world_for(&mut t, &spec, stop_after)?;
    drop(t);
    print_report(&mut std::io::stdout(), &spec, &report).map_err(|e| LaunchError::Process {
        what: "printing the report".into(),
        source: e,
    })?;
    if let Some(path) = &args.out.json {
        write_json(path, &spec, &report).map_err(LaunchError::file("writing the results", path))?;
    }
    if let Some(dir) = &args.out.hdr_log {
        write_hdr_logs(dir, &report).map_err(LaunchError::file("writing interval logs into", dir))?;
    }
    if spec.tolerant() {
        let failed = soak_failures(&spec, &report);
        if !failed.is_empty() {
            return Err(LaunchError::Checks(failed));
        }
    }
    Ok(())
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

/// What a tolerant run's checks found wrong, per episode (empty: every check passed).
pub fn soak_failures<T: Testbed>(spec: &TeamSpec<T>, r: &WorldReport) -> Vec<String> {
    let tol = deviation_tolerance(spec);
    let mut out = Vec::new();
    for e in &r.episodes {
        let scale = e.published_central.iter().fold(1.0f64, |m, x| m.max(x.abs()));
        if e.max_deviation > tol * scale {
            out.push(format!("trial {}: deviation {:.3e}", e.trial, e.max_deviation));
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

/// Entry point of `fedaif robot`.
pub fn robot_main(args: &RobotArgs) -> Result<()> {
    die_with_launcher();
    check_run_id(&args.run)?;
    let (testbed, file) = child_testbed(&args.spec, &args.team)?;
    struct R<'a>(&'a RobotArgs, Option<(TestbedName, String)>);
    impl Visit for R<'_> {
        type Out = Result<()>;
        fn visit<T: Testbed>(self) -> Result<()> {
            robot_for::<T>(self.0, child_spec(self.1.as_ref(), &self.0.team)?)
        }
    }
    testbed.visit(R(args, file))
}

fn robot_for<T: Testbed>(args: &RobotArgs, spec: TeamSpec<T>) -> Result<()> {
    if args.id >= spec.robots() {
        return Err(LaunchError::RobotId {
            id: args.id,
            last: spec.robots() - 1,
        });
    }
    let faults = args.faults.config(&spec, args.id)?;
    let t = Iox2::open_with(&args.run, Role::Robot(args.id), spec.robots(), on_full(&spec)).map_err(|source| {
        LaunchError::Transport {
            who: format!("robot {}", args.id),
            source,
        }
    })?;
    let counters = match faults {
        Some(cfg) => run_robot(&mut Faulty::new(t, args.id as u32, cfg), &spec, args.id)?,
        None => run_robot(&mut { t }, &spec, args.id)?,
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
            let spec = a.team.spec::<T>()?;
            a.faults.config(&spec, 0)?;
            a.out.prepare()?;
            launch(&spec, &a.faults, &a.out, a.run.as_deref(), None)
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
            let spec = self.1.spec::<T>()?;
            self.0.faults.config(&spec, 0)?;
            self.0.out.prepare()?;
            launch(&spec, &self.0.faults, &self.0.out, self.0.run.as_deref(), Some(self.2))
        }
    }
    team.testbed()?.visit(S(args, team.clone(), plan))
}
