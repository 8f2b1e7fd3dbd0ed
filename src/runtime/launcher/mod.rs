//! The process entry points of a team: `fedaif world`, `fedaif robot` and the launcher
//! `fedaif team`, which starts the world and N robot processes (the same executable,
//! found with `std::env::current_exe()`), waits for them, and stops them all, on
//! success, on a failure of any one of them, and on SIGINT or SIGTERM.

mod output;

pub use output::print_report;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use rand::Rng;

use super::faults::{FaultConfig, Faulty};
use super::iox2::{Iox2, OnFull, Role, cleanup_dead_nodes};
use super::world::WorldReport;
use super::{TeamSettings, TeamSpec, run_robot, world::run_world_for};
use crate::testbed::{Testbed, TestbedArgs, TestbedName, Visit};
use crate::wire::Encoding;
use output::{write_hdr_logs, write_json};

/// Value encodings on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EncodingName {
    /// 8-byte values: exact.
    F64,
    /// 4-byte values: the paper's compact blocks.
    F32,
}

/// What the world and every robot of a team must agree on (the launcher passes it on).
#[derive(Debug, Clone, clap::Args)]
pub struct TeamArgs {
    /// The testbed (rocksample).
    #[arg(long, default_value = "rocksample")]
    pub testbed: String,
    #[command(flatten)]
    /// The testbed's settings.
    pub bed: TestbedArgs,
    /// Episodes to run one after the other (trials TRIAL, TRIAL+1, ...).
    #[arg(long, default_value_t = 1)]
    pub episodes: u64,
    /// Master seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Trial index of the first episode.
    #[arg(long, default_value_t = 0)]
    pub trial: u64,
    /// Fusion and planning: FUSION-PLAN with FUSION in NF, CF, CI and PLAN in NP, CP-mean, CP-exact.
    #[arg(long, default_value = "CF-CP-exact")]
    pub arm: String,
    /// Value encoding of the increment blocks (f64 reproduces the in-process run exactly).
    #[arg(long, value_enum, default_value = "f64")]
    pub encoding: EncodingName,
    /// Seconds to wait for every process to connect.
    #[arg(long, default_value_t = 20.0)]
    pub startup_timeout: f64,
    /// Seconds a phase may take before a silent process is reported dead (strict: the
    /// run fails; tolerant: the team goes on without it).
    #[arg(long, default_value_t = 10.0)]
    pub phase_timeout: f64,
    /// Tolerate lost, late and duplicated blocks and crashed robots (exact fusion only):
    /// bounded waits, repair of missing increments, restarted robots admitted again.
    #[arg(long)]
    pub tolerate_faults: bool,
    /// Tolerant mode: milliseconds a robot waits for a teammate's block before it plans
    /// without it.
    #[arg(long, default_value_t = 100.0)]
    pub wait_ms: f64,
}

/// Faults a robot's fault injector applies to the blocks it receives, on each link
/// (sender to this robot) independently; seeded, so a run replays exactly.
#[derive(Debug, Clone, clap::Args)]
pub struct FaultArgs {
    /// Probability that a block is lost.
    #[arg(long, default_value_t = 0.0)]
    pub drop: f64,
    /// Rounds by which a delayed block is late (0: no delays).
    #[arg(long, default_value_t = 0)]
    pub delay: u32,
    /// Probability that a block is delayed (when --delay is above 0).
    #[arg(long, default_value_t = 0.2)]
    pub delay_prob: f64,
    /// Probability that a block is delivered twice.
    #[arg(long, default_value_t = 0.0)]
    pub dup: f64,
    /// Shuffle the blocks delivered by each poll.
    #[arg(long)]
    pub reorder: bool,
    /// Seed of the fault decisions (default: the team's seed).
    #[arg(long)]
    pub fault_seed: Option<u64>,
    /// Loss on one link instead of --drop: FROM:TO:P (blocks from robot FROM lost at
    /// robot TO with probability P); repeat for more links.
    #[arg(long, value_name = "FROM:TO:P")]
    pub link_drop: Vec<String>,
}

impl FaultArgs {
    /// Validate into the fault configuration of robot `receiver` of the team `spec`
    /// (`None`: no faults). Faults need a tolerant team.
    pub fn config<T: Testbed>(&self, spec: &TeamSpec<T>, receiver: usize) -> anyhow::Result<Option<FaultConfig>> {
        let (team_seed, team) = (spec.seed(), spec.robots());
        for (name, p) in [
            ("--drop", self.drop),
            ("--delay-prob", self.delay_prob),
            ("--dup", self.dup),
        ] {
            if !(0.0..=1.0).contains(&p) {
                bail!("{name} {p}: must be a probability from 0 to 1");
            }
        }
        let mut link_drop = std::collections::BTreeMap::new();
        for l in &self.link_drop {
            let parts: Vec<&str> = l.split(':').collect();
            let parsed = match parts[..] {
                [f, t, p] => f
                    .parse::<u16>()
                    .ok()
                    .zip(t.parse::<usize>().ok())
                    .zip(p.parse::<f64>().ok()),
                _ => None,
            };
            let ok = |((f, t), p): &((u16, usize), f64)| usize::from(*f) < team && *t < team && (0.0..=1.0).contains(p);
            let Some(((from, to), p)) = parsed.filter(ok) else {
                bail!(
                    "--link-drop {l:?}: expected FROM:TO:P with robot ids below {team} and a probability P from 0 to 1"
                );
            };
            if to == receiver {
                link_drop.insert(from, p);
            }
        }
        let any_link = !self.link_drop.is_empty();
        let cfg = FaultConfig {
            link_drop,
            drop: self.drop,
            delay_prob: if self.delay > 0 { self.delay_prob } else { 0.0 },
            delay_rounds: self.delay,
            dup: self.dup,
            reorder: self.reorder,
            seed: self.fault_seed.unwrap_or(team_seed),
        };
        let none = cfg.drop == 0.0 && cfg.delay_prob == 0.0 && cfg.dup == 0.0 && !cfg.reorder && !any_link;
        if !none && !spec.tolerant() {
            bail!("fault injection (--drop, --delay, --dup, --reorder, --link-drop) needs --tolerate-faults");
        }
        Ok((!none).then_some(cfg))
    }

    fn to_args(&self) -> Vec<String> {
        let mut a = vec![
            "--drop".to_string(),
            self.drop.to_string(),
            "--delay".into(),
            self.delay.to_string(),
            "--delay-prob".into(),
            self.delay_prob.to_string(),
            "--dup".into(),
            self.dup.to_string(),
        ];
        if self.reorder {
            a.push("--reorder".into());
        }
        if let Some(seed) = self.fault_seed {
            a.extend(["--fault-seed".into(), seed.to_string()]);
        }
        for l in &self.link_drop {
            a.extend(["--link-drop".into(), l.clone()]);
        }
        a
    }
}

impl TeamArgs {
    /// The testbed named by `--testbed` (the error names the ones that exist).
    pub fn testbed(&self) -> anyhow::Result<TestbedName> {
        TestbedName::parse(&self.testbed).map_err(|e| anyhow::anyhow!("--testbed: {e}"))
    }

    /// Validate into a [`TeamSpec`] of testbed `T`.
    pub fn spec<T: Testbed>(&self) -> anyhow::Result<TeamSpec<T>> {
        for (name, v) in [
            ("--startup-timeout", self.startup_timeout),
            ("--phase-timeout", self.phase_timeout),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 86_400.0) {
                bail!("{name} {v}: must be a positive number of seconds, at most a day");
            }
        }
        if !(self.wait_ms.is_finite() && self.wait_ms > 0.0 && self.wait_ms <= 86_400e3) {
            bail!("--wait-ms {}: must be a positive number of milliseconds", self.wait_ms);
        }
        let config = T::configure(&self.bed)?;
        Ok(TeamSpec::new(TeamSettings {
            config,
            seed: self.seed,
            trial: self.trial,
            episodes: self.episodes,
            arm: self.arm.clone(),
            encoding: match self.encoding {
                EncodingName::F64 => Encoding::F64,
                EncodingName::F32 => Encoding::F32,
            },
            startup_timeout: Duration::from_secs_f64(self.startup_timeout),
            phase_timeout: Duration::from_secs_f64(self.phase_timeout),
            tolerant: self.tolerate_faults,
            wait: Duration::from_secs_f64(self.wait_ms / 1e3),
        })?)
    }
}

/// A specification file the launcher writes for its children: the testbed's name and
/// the serialized [`TeamSpec`].
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct SpecFile {
    testbed: TestbedName,
    spec: serde_json::Value,
}

/// Read the testbed named in a specification file.
fn spec_file_testbed(path: &Path) -> anyhow::Result<(TestbedName, String)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading the team specification {}", path.display()))?;
    let f: SpecFile =
        serde_json::from_str(&text).with_context(|| format!("{}: not a fedaif team specification", path.display()))?;
    Ok((f.testbed, f.spec.to_string()))
}

/// The team of a world or robot process: from `--spec FILE` when given (as the
/// launcher passes it), otherwise from the team options.
fn child_spec<T: Testbed>(file: Option<&(TestbedName, String)>, team: &TeamArgs) -> anyhow::Result<TeamSpec<T>> {
    match file {
        Some((_, json)) => Ok(TeamSpec::from_json(json)?),
        None => team.spec(),
    }
}

/// The testbed of a world or robot process.
fn child_testbed(
    spec: &Option<PathBuf>,
    team: &TeamArgs,
) -> anyhow::Result<(TestbedName, Option<(TestbedName, String)>)> {
    match spec {
        Some(p) => {
            let f = spec_file_testbed(p)?;
            Ok((f.0, Some(f)))
        }
        None => Ok((team.testbed()?, None)),
    }
}

/// Where a run writes its results.
#[derive(Debug, Clone, clap::Args)]
pub struct OutputArgs {
    /// Write the per-episode results (rewards, actions, final beliefs) as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write HdrHistogram interval logs (one file per histogram) into this directory.
    #[arg(long)]
    pub hdr_log: Option<PathBuf>,
}

/// `fedaif world`.
#[derive(Debug, Clone, clap::Args)]
pub struct WorldArgs {
    /// Run identifier: the team's service names carry it.
    #[arg(long)]
    pub run: String,
    /// Read the team from this specification file (as `fedaif team` writes it for its
    /// children) instead of the team options.
    #[arg(long)]
    pub spec: Option<PathBuf>,
    #[command(flatten)]
    /// The team.
    pub team: TeamArgs,
    #[command(flatten)]
    /// Outputs.
    pub out: OutputArgs,
    /// End after the episode during which this many seconds have passed (soak runs).
    #[arg(long)]
    pub stop_after: Option<f64>,
}

/// `fedaif robot`.
#[derive(Debug, Clone, clap::Args)]
pub struct RobotArgs {
    /// Run identifier: the team's service names carry it.
    #[arg(long)]
    pub run: String,
    /// This robot's id, 0 to robots − 1.
    #[arg(long)]
    pub id: usize,
    /// Read the team from this specification file (as `fedaif team` writes it for its
    /// children) instead of the team options.
    #[arg(long)]
    pub spec: Option<PathBuf>,
    #[command(flatten)]
    /// The team.
    pub team: TeamArgs,
    #[command(flatten)]
    /// Faults injected into the blocks this robot receives.
    pub faults: FaultArgs,
}

/// `fedaif team`.
#[derive(Debug, Clone, clap::Args)]
pub struct LaunchArgs {
    #[command(flatten)]
    /// The team.
    pub team: TeamArgs,
    #[command(flatten)]
    /// Outputs.
    pub out: OutputArgs,
    /// Run identifier (default: from the launcher's pid and the clock).
    #[arg(long)]
    pub run: Option<String>,
    #[command(flatten)]
    /// Faults injected into the blocks every robot receives (needs --tolerate-faults).
    pub faults: FaultArgs,
}

/// `fedaif soak`: a tolerant team under injected faults and robot crashes for a set time.
#[derive(Debug, Clone, clap::Args)]
pub struct SoakArgs {
    #[command(flatten)]
    /// The team (run tolerant, episodes until the time is up).
    pub team: TeamArgs,
    #[command(flatten)]
    /// Faults injected into the blocks every robot receives.
    pub faults: FaultArgs,
    #[command(flatten)]
    /// Outputs.
    pub out: OutputArgs,
    /// Minutes to run (the episode under way when the time is up is finished).
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    pub minutes: f64,
    /// Kill a robot (SIGKILL, chosen by the seed) every this many seconds and restart it
    /// (0: never).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub kill_every: f64,
    /// Run identifier (default: from the launcher's pid and the clock).
    #[arg(long)]
    pub run: Option<String>,
}

fn check_run_id(run: &str) -> anyhow::Result<()> {
    if run.is_empty() || run.len() > 40 || !run.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        bail!("--run {run:?}: use 1 to 40 letters, digits, '-' or '_'");
    }
    Ok(())
}

/// Environment variable through which the launcher tells its children its pid.
const LAUNCHED_BY: &str = "FEDAIF_LAUNCHER_PID";

/// A process started by `fedaif team` asks the kernel for SIGTERM when the launcher dies,
/// so that a SIGKILLed launcher leaves no team running; one started by hand does nothing.
fn die_with_launcher() {
    let Some(parent) = std::env::var(LAUNCHED_BY).ok().and_then(|p| p.parse::<i32>().ok()) else {
        return;
    };
    let _ = rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM));
    // The launcher may have died before the request was in place.
    if rustix::process::getppid().map(|p| p.as_raw_nonzero().get()) != Some(parent) {
        std::process::exit(130);
    }
}

/// Entry point of `fedaif world`: run the world and print its report.
pub fn world_main(args: &WorldArgs) -> anyhow::Result<()> {
    die_with_launcher();
    check_run_id(&args.run)?;
    let (testbed, file) = child_testbed(&args.spec, &args.team)?;
    struct W<'a>(&'a WorldArgs, Option<(TestbedName, String)>);
    impl Visit for W<'_> {
        type Out = anyhow::Result<()>;
        fn visit<T: Testbed>(self) -> anyhow::Result<()> {
            world_for::<T>(self.0, child_spec(self.1.as_ref(), &self.0.team)?)
        }
    }
    testbed.visit(W(args, file))
}

fn world_for<T: Testbed>(args: &WorldArgs, spec: TeamSpec<T>) -> anyhow::Result<()> {
    if let Err(e) = cleanup_dead_nodes() {
        tracing::warn!("fedaif world: cleaning up after earlier crashed runs: {e}");
    }
    let stop_after = match args.stop_after {
        Some(s) if s.is_finite() && (0.0..=1e9).contains(&s) => Some(Duration::from_secs_f64(s)),
        Some(s) => bail!("--stop-after {s}: must be a number of seconds, 0 or more"),
        None => None,
    };
    let mut t = Iox2::open_with(&args.run, Role::World, spec.robots(), on_full(&spec))
        .context("opening the world's transport")?;
    let report = run_world_for(&mut t, &spec, stop_after)?;
    drop(t);
    print_report(&mut std::io::stdout(), &spec, &report)?;
    if let Some(path) = &args.out.json {
        write_json(path, &spec, &report).with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(dir) = &args.out.hdr_log {
        write_hdr_logs(dir, &report).with_context(|| format!("writing interval logs into {}", dir.display()))?;
    }
    if spec.tolerant() {
        let failed = soak_failures(&spec, &report);
        if !failed.is_empty() {
            bail!(
                "after repair the team's beliefs are not the centralized posterior: {}",
                failed.join("; ")
            );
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
pub fn robot_main(args: &RobotArgs) -> anyhow::Result<()> {
    die_with_launcher();
    check_run_id(&args.run)?;
    let (testbed, file) = child_testbed(&args.spec, &args.team)?;
    struct R<'a>(&'a RobotArgs, Option<(TestbedName, String)>);
    impl Visit for R<'_> {
        type Out = anyhow::Result<()>;
        fn visit<T: Testbed>(self) -> anyhow::Result<()> {
            robot_for::<T>(self.0, child_spec(self.1.as_ref(), &self.0.team)?)
        }
    }
    testbed.visit(R(args, file))
}

fn robot_for<T: Testbed>(args: &RobotArgs, spec: TeamSpec<T>) -> anyhow::Result<()> {
    if args.id >= spec.robots() {
        bail!("--id {}: the team has robots 0 to {}", args.id, spec.robots() - 1);
    }
    let faults = args.faults.config(&spec, args.id)?;
    let t = Iox2::open_with(&args.run, Role::Robot(args.id), spec.robots(), on_full(&spec))
        .with_context(|| format!("opening robot {}'s transport", args.id))?;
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

/// Entry point of `fedaif team`: start the world and the robots, wait, stop them all.
pub fn team_main(args: &LaunchArgs) -> anyhow::Result<ExitCode> {
    struct L<'a>(&'a LaunchArgs);
    impl Visit for L<'_> {
        type Out = anyhow::Result<ExitCode>;
        fn visit<T: Testbed>(self) -> Self::Out {
            let a = self.0;
            let spec = a.team.spec::<T>()?;
            a.faults.config(&spec, 0)?;
            launch(&spec, &a.faults, &a.out, a.run.as_deref(), None)
        }
    }
    args.team.testbed()?.visit(L(args))
}

/// Entry point of `fedaif soak`: a tolerant team under faults and crashes for a set time.
pub fn soak_main(args: &SoakArgs) -> anyhow::Result<ExitCode> {
    let mut team = args.team.clone();
    team.tolerate_faults = true;
    // Episodes until the time is up (the world ends the run).
    team.episodes = 1_000_000;
    if !(args.minutes.is_finite() && args.minutes > 0.0) {
        bail!("--minutes {}: must be a positive number", args.minutes);
    }
    if !(args.kill_every.is_finite() && args.kill_every >= 0.0) {
        bail!(
            "--kill-every {}: must be a number of seconds, 0 for never",
            args.kill_every
        );
    }
    let plan = SoakPlan {
        seconds: args.minutes * 60.0,
        kill_every: (args.kill_every > 0.0).then(|| Duration::from_secs_f64(args.kill_every)),
    };
    struct S<'a>(&'a SoakArgs, TeamArgs, SoakPlan);
    impl Visit for S<'_> {
        type Out = anyhow::Result<ExitCode>;
        fn visit<T: Testbed>(self) -> Self::Out {
            let spec = self.1.spec::<T>()?;
            self.0.faults.config(&spec, 0)?;
            launch(&spec, &self.0.faults, &self.0.out, self.0.run.as_deref(), Some(self.2))
        }
    }
    team.testbed()?.visit(S(args, team.clone(), plan))
}

/// A soak run's schedule.
#[derive(Debug, Clone, Copy)]
struct SoakPlan {
    seconds: f64,
    kill_every: Option<Duration>,
}

fn launch<T: Testbed>(
    spec: &TeamSpec<T>,
    faults: &FaultArgs,
    out: &OutputArgs,
    run: Option<&str>,
    soak: Option<SoakPlan>,
) -> anyhow::Result<ExitCode> {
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
    // A failed clean-up does not stop this run: its services have names of their own.
    match cleanup_dead_nodes() {
        Ok(0) => {}
        Ok(stale) => tracing::info!("fedaif: removed {stale} dead iceoryx2 node(s) left by an earlier run"),
        Err(e) => tracing::warn!("fedaif: cleaning up after earlier crashed runs: {e}"),
    }
    let exe = std::env::current_exe().context("finding this executable to start the world and the robots")?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing the signal handlers")?;
    }
    // The children read the team from one file: the specification as validated here.
    let spec_path = std::env::temp_dir().join(format!("fedaif-{run}.spec.json"));
    let file = SpecFile {
        testbed: TestbedName::parse(T::NAME)?,
        spec: serde_json::from_str(&spec.to_json()).expect("a specification is JSON"),
    };
    std::fs::write(&spec_path, serde_json::to_string(&file)?)
        .with_context(|| format!("writing the team specification {}", spec_path.display()))?;
    let _remove_spec = RemoveOnDrop(spec_path.clone());
    let spawn = |name: String, mut cmd: Command| -> anyhow::Result<Party> {
        // The children stop when the launcher dies, even by SIGKILL (see `die_with_launcher`).
        cmd.env(LAUNCHED_BY, std::process::id().to_string());
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {name} from {}", exe.display()))?;
        Ok(Party {
            name,
            child,
            status: None,
        })
    };
    let robot_cmd = |i: usize| {
        let mut robot = Command::new(&exe);
        robot
            .arg("robot")
            .arg("--run")
            .arg(&run)
            .arg("--id")
            .arg(i.to_string())
            .arg("--spec")
            .arg(&spec_path)
            .args(faults.to_args());
        robot
    };
    let mut parties = Vec::with_capacity(spec.robots() + 1);
    let mut world = Command::new(&exe);
    world.arg("world").arg("--run").arg(&run).arg("--spec").arg(&spec_path);
    if let Some(j) = &out.json {
        world.arg("--json").arg(j);
    }
    if let Some(d) = &out.hdr_log {
        world.arg("--hdr-log").arg(d);
    }
    if let Some(plan) = soak {
        world.arg("--stop-after").arg(plan.seconds.to_string());
    }
    parties.push(spawn("the world".into(), world)?);
    for i in 0..spec.robots() {
        match spawn(format!("robot {i}"), robot_cmd(i)) {
            Ok(p) => parties.push(p),
            Err(e) => {
                stop_all(&mut parties, Duration::from_secs(3));
                return Err(e);
            }
        }
    }
    let began = Instant::now();
    let mut kills = 0u64;
    let mut next_kill = soak.and_then(|p| p.kill_every).map(|d| began + d);
    let result = loop {
        if stop.load(Ordering::Relaxed) {
            eprintln!("fedaif: stopping on a signal");
            stop_all(&mut parties, Duration::from_secs(3));
            let _ = cleanup_dead_nodes();
            return Ok(ExitCode::from(130));
        }
        for p in parties.iter_mut().filter(|p| p.status.is_none()) {
            match p.child.try_wait() {
                Ok(status) => p.status = status,
                Err(e) => {
                    stop_all(&mut parties, Duration::from_secs(3));
                    let _ = cleanup_dead_nodes();
                    return Err(e).context("waiting for a child process");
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
            if !(soak.is_some() && world_done.is_some_and(|s| s.success())) {
                let msg = format!(
                    "{} (pid {}) died: {}",
                    failed.name,
                    failed.child.id(),
                    failed.status.expect("has exited")
                );
                eprintln!("fedaif: {msg}; stopping the others");
                stop_all(&mut parties, Duration::from_secs(3));
                let _ = cleanup_dead_nodes();
                break Err(anyhow::anyhow!(msg));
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
            stop_all(&mut parties, Duration::from_secs(3));
            break Ok(ExitCode::SUCCESS);
        }
        if let Some(at) = next_kill.filter(|at| Instant::now() >= *at) {
            let victim = 1
                + (crate::rng::stream(spec.seed(), kills, 0, 0, crate::rng::Purpose::Faults)
                    .random_range(0..spec.robots()));
            let p = &mut parties[victim];
            if p.status.is_none() {
                let _ = p.child.kill();
                let _ = p.child.wait();
                // The dead robot's ports go before its successor opens its own.
                if let Err(e) = cleanup_dead_nodes() {
                    eprintln!("fedaif soak: warning: cleaning up after the killed robot: {e}");
                }
                kills += 1;
                eprintln!(
                    "fedaif soak: killed robot {} at {:.1} s (kill {kills}); restarting it",
                    victim - 1,
                    began.elapsed().as_secs_f64()
                );
                parties[victim] = spawn(format!("robot {}", victim - 1), robot_cmd(victim - 1))?;
            }
            next_kill = Some(at + soak.and_then(|p| p.kill_every).expect("scheduled"));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let _ = cleanup_dead_nodes();
    if soak.is_some() {
        println!(
            "soak: {kills} robot(s) killed with SIGKILL and restarted, {:.1} s",
            began.elapsed().as_secs_f64()
        );
    }
    result
}

/// Removes a file when dropped (the launcher's specification file, on every exit path).
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}
