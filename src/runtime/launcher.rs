//! The process entry points of a team: `fedaif world`, `fedaif robot` and the launcher
//! `fedaif team`, which starts the world and N robot processes (the same executable,
//! found with `std::env::current_exe()`), waits for them, and stops them all, on
//! success, on a failure of any one of them, and on SIGINT or SIGTERM.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use hdrhistogram::Histogram;
use rand::Rng;

use super::faults::{FaultConfig, Faulty};
use super::iox2::{Iox2, OnFull, Role, cleanup_dead_nodes};
use super::protocol::MAX_TEAM;
use super::world::WorldReport;
use super::{TeamSpec, run_robot, world::run_world_for};
use crate::experiment::Arm;
use crate::testbed::rocksample::MAX_SIZE;
use crate::wire::Encoding;

/// The testbeds a team can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TestbedName {
    /// Cooperative RockSample.
    Rocksample,
}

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
    /// The testbed.
    #[arg(long, value_enum, default_value = "rocksample")]
    pub testbed: TestbedName,
    /// RockSample map as GRIDxROCKS.
    #[arg(long, default_value = "7x8")]
    pub map: String,
    /// Number of robots (1 to 64).
    #[arg(long, default_value_t = 3)]
    pub robots: usize,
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
    /// Common prior log-odds.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub prior_logodds: f64,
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
    pub fn config(&self, spec: &TeamSpec, receiver: usize) -> anyhow::Result<Option<FaultConfig>> {
        let (team_seed, team) = (spec.seed, spec.robots);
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
        if !none && !spec.tolerant {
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
    /// Validate into a [`TeamSpec`].
    pub fn spec(&self) -> anyhow::Result<TeamSpec> {
        let (g, r) = self
            .map
            .split_once(['x', 'X'])
            .with_context(|| format!("--map {:?}: expected GRIDxROCKS, e.g. 7x8", self.map))?;
        let size: i32 = g
            .parse()
            .with_context(|| format!("--map {:?}: bad grid size", self.map))?;
        let rocks: usize = r
            .parse()
            .with_context(|| format!("--map {:?}: bad rock count", self.map))?;
        if !(2..=MAX_SIZE).contains(&size) || rocks == 0 || rocks > (size as usize).pow(2).min(u16::MAX as usize) {
            bail!(
                "--map {:?}: need a grid of 2 to {MAX_SIZE} and 1 rock to one per cell",
                self.map
            );
        }
        if self.robots == 0 || self.robots > MAX_TEAM {
            bail!("--robots {}: a team has 1 to {MAX_TEAM} robots", self.robots);
        }
        if self.episodes == 0 {
            bail!("--episodes must be at least 1");
        }
        let arm = Arm::parse(&self.arm, None)?;
        if arm.fusion.is_none() || arm.oracle {
            bail!(
                "--arm {}: a team shares beliefs and never sees the truth; Local and Oracle are experiment arms only",
                self.arm
            );
        }
        for (name, v) in [
            ("--startup-timeout", self.startup_timeout),
            ("--phase-timeout", self.phase_timeout),
        ] {
            if !(v.is_finite() && v > 0.0) {
                bail!("{name} {v}: must be a positive number of seconds");
            }
        }
        if !self.prior_logodds.is_finite() {
            bail!("--prior-logodds must be finite");
        }
        if !(self.wait_ms.is_finite() && self.wait_ms > 0.0) {
            bail!("--wait-ms {}: must be a positive number of milliseconds", self.wait_ms);
        }
        if self.tolerate_faults && arm.fusion != Some(crate::fusion::FusionRule::Exact) {
            bail!(
                "--tolerate-faults with --arm {}: only exact fusion (CF) folds late increments and repairs",
                self.arm
            );
        }
        Ok(TeamSpec {
            size,
            rocks,
            robots: self.robots,
            seed: self.seed,
            trial: self.trial,
            episodes: self.episodes,
            arm,
            encoding: match self.encoding {
                EncodingName::F64 => Encoding::F64,
                EncodingName::F32 => Encoding::F32,
            },
            prior_logodds: self.prior_logodds,
            startup_timeout: Duration::from_secs_f64(self.startup_timeout),
            phase_timeout: Duration::from_secs_f64(self.phase_timeout),
            tolerant: self.tolerate_faults,
            wait: Duration::from_secs_f64(self.wait_ms / 1e3),
        })
    }

    /// The arguments as they are passed on to the world and robot processes.
    fn to_args(&self) -> Vec<String> {
        let enc = match self.encoding {
            EncodingName::F64 => "f64",
            EncodingName::F32 => "f32",
        };
        [
            ("--map", self.map.clone()),
            ("--robots", self.robots.to_string()),
            ("--episodes", self.episodes.to_string()),
            ("--seed", self.seed.to_string()),
            ("--trial", self.trial.to_string()),
            ("--arm", self.arm.clone()),
            ("--encoding", enc.to_string()),
            ("--prior-logodds", self.prior_logodds.to_string()),
            ("--startup-timeout", self.startup_timeout.to_string()),
            ("--phase-timeout", self.phase_timeout.to_string()),
            ("--wait-ms", self.wait_ms.to_string()),
        ]
        .into_iter()
        .flat_map(|(k, v)| [k.to_string(), v])
        .chain(self.tolerate_faults.then(|| "--tolerate-faults".to_string()))
        .collect()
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
    let spec = args.team.spec()?;
    if let Err(e) = cleanup_dead_nodes() {
        eprintln!("fedaif world: warning: cleaning up after earlier crashed runs: {e}");
    }
    let stop_after = match args.stop_after {
        Some(s) if s.is_finite() && s >= 0.0 => Some(Duration::from_secs_f64(s)),
        Some(s) => bail!("--stop-after {s}: must be a number of seconds, 0 or more"),
        None => None,
    };
    let mut t = Iox2::open_with(&args.run, Role::World, spec.robots, on_full(&spec))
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
    if spec.tolerant {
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
fn on_full(spec: &TeamSpec) -> OnFull {
    if spec.tolerant { OnFull::Skip } else { OnFull::Fail }
}

/// Tolerance for |η_robot − η_central| after repair: the f64 encoding carries every
/// increment exactly, so only summation order separates the two (f32 rounds each value).
fn deviation_tolerance(spec: &TeamSpec) -> f64 {
    match spec.encoding {
        Encoding::F64 => 1e-12,
        Encoding::F32 => 1e-5,
    }
}

/// What a tolerant run's checks found wrong, per episode (empty: every check passed).
pub fn soak_failures(spec: &TeamSpec, r: &WorldReport) -> Vec<String> {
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
    let spec = args.team.spec()?;
    if args.id >= spec.robots {
        bail!("--id {}: the team has robots 0 to {}", args.id, spec.robots - 1);
    }
    let faults = args.faults.config(&spec, args.id)?;
    let t = Iox2::open_with(&args.run, Role::Robot(args.id), spec.robots, on_full(&spec))
        .with_context(|| format!("opening robot {}'s transport", args.id))?;
    let counters = match faults {
        Some(cfg) => run_robot(&mut Faulty::new(t, args.id as u32, cfg), &spec, args.id)?,
        None => run_robot(&mut { t }, &spec, args.id)?,
    };
    if counters.rejected > 0 || counters.rejected_control > 0 {
        eprintln!(
            "robot {}: dropped {} invalid blocks and {} invalid control messages",
            args.id, counters.rejected, counters.rejected_control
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
    let spec = args.team.spec()?;
    args.faults.config(&spec, 0)?;
    launch(&args.team, &args.faults, &args.out, args.run.as_deref(), None)
}

/// Entry point of `fedaif soak`: a tolerant team under faults and crashes for a set time.
pub fn soak_main(args: &SoakArgs) -> anyhow::Result<ExitCode> {
    let mut team = args.team.clone();
    team.tolerate_faults = true;
    // Episodes until the time is up (the world ends the run).
    team.episodes = 1_000_000;
    args.faults.config(&team.spec()?, 0)?;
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
    launch(&team, &args.faults, &args.out, args.run.as_deref(), Some(plan))
}

/// A soak run's schedule.
#[derive(Debug, Clone, Copy)]
struct SoakPlan {
    seconds: f64,
    kill_every: Option<Duration>,
}

fn launch(
    team: &TeamArgs,
    faults: &FaultArgs,
    out: &OutputArgs,
    run: Option<&str>,
    soak: Option<SoakPlan>,
) -> anyhow::Result<ExitCode> {
    let spec = team.spec()?;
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
        Ok(stale) => eprintln!("fedaif: removed {stale} dead iceoryx2 node(s) left by an earlier run"),
        Err(e) => eprintln!("fedaif: warning: cleaning up after earlier crashed runs: {e}"),
    }
    let exe = std::env::current_exe().context("finding this executable to start the world and the robots")?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing the signal handlers")?;
    }
    let team_args = team.to_args();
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
            .args(&team_args)
            .args(faults.to_args());
        robot
    };
    let mut parties = Vec::with_capacity(spec.robots + 1);
    let mut world = Command::new(&exe);
    world.arg("world").arg("--run").arg(&run).args(&team_args);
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
    for i in 0..spec.robots {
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
                + (crate::rng::stream(spec.seed, kills, 0, 0, crate::rng::Purpose::Faults)
                    .random_range(0..spec.robots));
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

fn percentiles(h: &Histogram<u64>, scale: f64) -> String {
    if h.is_empty() {
        return format!("{:>10} {:>10} {:>10} {:>10} {:>10} {:>8}", "-", "-", "-", "-", "-", 0);
    }
    let q = |p: f64| h.value_at_quantile(p) as f64 / scale;
    format!(
        "{:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>8}",
        q(0.5),
        q(0.9),
        q(0.99),
        q(0.999),
        h.max() as f64 / scale,
        h.len()
    )
}

/// Print the run's report: episodes, latency percentiles, message sizes.
pub fn print_report(out: &mut dyn Write, spec: &TeamSpec, r: &WorldReport) -> std::io::Result<()> {
    writeln!(
        out,
        "fedaif team: RockSample {}x{}, {} robots, arm {}, {} episode(s), seed {}",
        spec.size, spec.rocks, spec.robots, spec.arm.name, spec.episodes, spec.seed
    )?;
    for e in &r.episodes {
        writeln!(
            out,
            "  trial {:>4}: reward {:>7.2}, {} rounds, KL(central || robot) {:.3e}",
            e.trial, e.reward, e.rounds, e.kl
        )?;
    }
    writeln!(
        out,
        "\nlatency (µs)         {:>10} {:>10} {:>10} {:>10} {:>10} {:>8}",
        "p50", "p90", "p99", "p99.9", "max", "count"
    )?;
    writeln!(out, "  commitment phase   {}", percentiles(&r.hist.commitment, 1e3))?;
    writeln!(out, "  commitment hop     {}", percentiles(&r.hist.hop, 1e3))?;
    writeln!(out, "  act phase / step   {}", percentiles(&r.hist.act_step, 1e3))?;
    writeln!(out, "  fusion phase       {}", percentiles(&r.hist.fusion, 1e3))?;
    writeln!(out, "\nblocks by kind     count  payload B/block  wire B/block")?;
    for (kind, k) in &r.kinds {
        writeln!(
            out,
            "  {:<16} {:>6} {:>16.1} {:>13.1}",
            kind,
            k.blocks,
            k.payload as f64 / k.blocks.max(1) as f64,
            k.wire as f64 / k.blocks.max(1) as f64
        )?;
    }
    let blocks: u64 = r.kinds.values().map(|k| k.blocks).sum();
    let bytes: u64 = r.kinds.values().map(|k| k.wire).sum();
    writeln!(
        out,
        "  per round: {:.1} blocks, {:.0} bytes on the wire ({} rounds)",
        blocks as f64 / r.rounds.max(1) as f64,
        bytes as f64 / r.rounds.max(1) as f64,
        r.rounds
    )?;
    writeln!(
        out,
        "  rejected: {} blocks, {} control messages (dropped, no belief changed)",
        r.rejected_blocks, r.rejected_control
    )?;
    for (cause, n) in &r.rejected_by_cause {
        writeln!(out, "    {cause}: {n}")?;
    }
    writeln!(
        out,
        "  wall clock after the handshake: {:.3} s",
        r.elapsed.as_secs_f64()
    )?;
    if spec.tolerant {
        print_resilience(out, spec, r)?;
    }
    Ok(())
}

/// The fault-tolerance part of the report: faults, repair, crashes, and the checks.
fn print_resilience(out: &mut dyn Write, spec: &TeamSpec, r: &WorldReport) -> std::io::Result<()> {
    let x = &r.resilience;
    let c = &x.robots;
    let sent: u64 = r
        .kinds
        .iter()
        .filter(|(k, _)| **k != "snapshot")
        .map(|(_, k)| k.blocks)
        .sum::<u64>()
        .saturating_sub(x.retransmitted_seen);
    writeln!(
        out,
        "\nfaults and repair (robot counters summed over every robot process)"
    )?;
    writeln!(out, "  rounds {}, episodes {}", r.rounds, r.episodes.len())?;
    writeln!(
        out,
        "  blocks sent {sent} (first copies, snapshots excluded); received: dropped {}, delayed {}, duplicated {}",
        c.dropped, c.delayed, c.duplicated
    )?;
    writeln!(
        out,
        "  repair: {} requests, {} blocks retransmitted by robots, {} by the world's archive; {} repeats ignored",
        c.requests, c.retransmitted, x.archive_answers, c.duplicates
    )?;
    writeln!(
        out,
        "  rejected: {} by the world, {} by robots; stale {}, too far in the future {}; anticipated slots skipped {}",
        r.rejected_blocks, c.rejected, c.stale, c.future, c.skipped
    )?;
    writeln!(
        out,
        "  crashes detected {}, recoveries {}, robot-rounds skipped while dead {}",
        x.crashes, x.recoveries, x.skipped_slots
    )?;
    let max_dev = r.episodes.iter().map(|e| e.max_deviation).fold(0.0, f64::max);
    let mismatched = r.episodes.iter().filter(|e| !e.ledger_mismatch.is_empty()).count();
    let improper = r.episodes.iter().map(|e| e.improper.len() as u64).sum::<u64>() + c.improper;
    let missing = r.episodes.iter().map(|e| spec.robots - e.reported.len()).sum::<usize>();
    writeln!(
        out,
        "  after repair: largest |eta_robot - eta_central| {max_dev:.3e}; episodes with a ledger unlike the data log {mismatched}; properness violations {improper}; end-of-episode reports missing (robot dead) {missing}"
    )
}

fn write_json(path: &Path, spec: &TeamSpec, r: &WorldReport) -> std::io::Result<()> {
    let episodes: Vec<serde_json::Value> = r
        .episodes
        .iter()
        .map(|e| {
            serde_json::json!({
                "trial": e.trial,
                "reward": e.reward,
                "rounds": e.rounds,
                "kl": e.kl,
                "reported": e.reported,
                "final_eta": e.final_eta,
                "central": e.central,
                "published_central": e.published_central,
                "max_deviation": e.max_deviation,
                "published": e.published,
                "ledger_mismatch": e.ledger_mismatch,
                "improper": e.improper,
                "actions": e.actions.iter().map(|a| a.iter().map(|(t, x)| format!("{t}:{x:?}")).collect::<Vec<_>>()).collect::<Vec<_>>(),
            })
        })
        .collect();
    let json = serde_json::json!({
        "seed": spec.seed, "trial": spec.trial, "robots": spec.robots, "arm": spec.arm.name,
        "rejected_blocks": r.rejected_blocks, "rejected_by_cause": r.rejected_by_cause,
        "rejected_control": r.rejected_control,
        "tolerant": spec.tolerant,
        "rounds": r.rounds,
        "resilience": {
            "crashes": r.resilience.crashes, "recoveries": r.resilience.recoveries,
            "skipped_slots": r.resilience.skipped_slots,
            "retransmitted_seen": r.resilience.retransmitted_seen,
            "archive_answers": r.resilience.archive_answers,
            "requests_seen": r.resilience.requests_seen,
            "robots": {
                "sent": r.resilience.robots.sent, "received": r.resilience.robots.received,
                "rejected": r.resilience.robots.rejected, "stale": r.resilience.robots.stale,
                "future": r.resilience.robots.future, "duplicates": r.resilience.robots.duplicates,
                "requests": r.resilience.robots.requests, "retransmitted": r.resilience.robots.retransmitted,
                "skipped": r.resilience.robots.skipped, "improper": r.resilience.robots.improper,
                "dropped": r.resilience.robots.dropped, "delayed": r.resilience.robots.delayed,
                "duplicated": r.resilience.robots.duplicated,
            },
        },
        "failures": if spec.tolerant { soak_failures(spec, r) } else { Vec::new() },
        "episodes": episodes,
    });
    std::fs::write(path, serde_json::to_string_pretty(&json)? + "\n")
}

fn write_hdr_logs(dir: &Path, r: &WorldReport) -> std::io::Result<()> {
    use hdrhistogram::serialization::V2Serializer;
    use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
    std::fs::create_dir_all(dir)?;
    let mut all: Vec<(String, &Histogram<u64>)> = vec![
        ("commitment_ns".into(), &r.hist.commitment),
        ("hop_ns".into(), &r.hist.hop),
        ("act_step_ns".into(), &r.hist.act_step),
        ("fusion_ns".into(), &r.hist.fusion),
    ];
    for (k, h) in &r.hist.block_size {
        all.push((format!("block_bytes_{k}"), h));
    }
    for (name, h) in all {
        let mut file = std::fs::File::create(dir.join(format!("{name}.hlog")))?;
        let mut ser = V2Serializer::new();
        let mut w = IntervalLogWriterBuilder::new()
            .add_comment(&format!("fedaif {name}"))
            .with_start_time(std::time::SystemTime::now())
            .begin_log_with(&mut file, &mut ser)?;
        w.write_histogram(h, Duration::ZERO, r.elapsed, Tag::new(&name))
            .map_err(|e| std::io::Error::other(format!("{e:?}")))?;
    }
    Ok(())
}
