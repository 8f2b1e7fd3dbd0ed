//! The command-line arguments of the team commands, validated into a team specification.

use std::path::{Path, PathBuf};
use std::time::Duration;

use super::super::faults::FaultConfig;
use super::super::{Phase, PhaseTimeouts, TeamSettings, TeamSpec};
use super::error::{LaunchError, Result};
use crate::testbed::{Testbed, TestbedArgs, TestbedName};
use crate::wire::Encoding;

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
    /// The testbed: rocksample, foraging (binary variant), foraging-dirichlet or monitoring.
    #[arg(long, default_value = "rocksample")]
    pub testbed: String,
    /// The foraging variant (`--testbed foraging --variant dirichlet` is
    /// foraging-dirichlet); only with foraging.
    #[arg(long, value_enum)]
    pub variant: Option<crate::testbed::foraging::Variant>,
    #[command(flatten)]
    /// The testbed's settings.
    pub bed: TestbedArgs,
    /// Episodes to run one after the other (trials TRIAL, TRIAL+1, ...).
    #[arg(long, default_value_t = 1, value_parser = parse_unsigned::<u64>, allow_hyphen_values = true)]
    pub episodes: u64,
    /// Master seed.
    #[arg(long, default_value_t = 1, value_parser = parse_unsigned::<u64>, allow_hyphen_values = true)]
    pub seed: u64,
    /// Trial index of the first episode.
    #[arg(long, default_value_t = 0, value_parser = parse_unsigned::<u64>, allow_hyphen_values = true)]
    pub trial: u64,
    /// Fusion and planning: FUSION-PLAN with FUSION in NF, CF, CI and PLAN in NP, CP-mean, CP-exact.
    #[arg(long, default_value = "CF-CP-exact")]
    pub arm: String,
    /// Value encoding of the increment blocks (f64 reproduces the in-process run exactly).
    #[arg(long, value_enum, default_value = "f64")]
    pub encoding: EncodingName,
    /// Seconds to wait for every process to connect (default: 20, or half a second per
    /// robot in a team of more than 40: every process opens a block stream of each party).
    #[arg(long, allow_hyphen_values = true)]
    pub startup_timeout: Option<f64>,
    /// Seconds a phase may take before a silent process is reported dead (strict: the
    /// run fails; tolerant: the team goes on without it).
    #[arg(long, default_value_t = 10.0, allow_hyphen_values = true)]
    pub phase_timeout: f64,
    /// One phase's own timeout instead of --phase-timeout, PHASE=SECONDS, with PHASE one
    /// of round (a robot waits for the world's next message), commit (for a
    /// predecessor's anticipated message), act (the world waits for the actions), fusion
    /// (for realized messages and ends of rounds), repair (end-of-episode repair and a
    /// restarted robot's readiness, half of it each); repeat for more phases.
    #[arg(long = "timeout", value_name = "PHASE=SECONDS")]
    pub timeouts: Vec<String>,
    /// Tolerate lost, late and duplicated blocks and crashed robots (exact fusion only):
    /// bounded waits, repair of missing increments, restarted robots admitted again.
    #[arg(long)]
    pub tolerate_faults: bool,
    /// Tolerant mode: milliseconds a robot waits for a teammate's block before it plans
    /// without it.
    #[arg(long, default_value_t = 100.0, allow_hyphen_values = true)]
    pub wait_ms: f64,
    /// How every process of the team waits for messages: blocking on its doorbell (no CPU
    /// while idle), spinning (one core per process, lowest latency: keep the team smaller
    /// than the cores), or spinning for --spin-us before blocking. Not part of the
    /// team's specification: each process may choose its own.
    #[arg(long, value_enum, default_value = "blocking")]
    pub wait_mode: WaitMode,
    /// Microseconds of busy-polling before blocking, with --wait-mode spin-then-block.
    #[arg(long, default_value_t = 50, value_parser = parse_unsigned::<u64>, allow_hyphen_values = true)]
    pub spin_us: u64,
    #[command(flatten)]
    /// The transport (iceoryx2 or Zenoh) and Zenoh's settings.
    pub net: super::net::TransportArgs,
}

/// How a process waits for messages (`--wait-mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WaitMode {
    /// Block on the doorbell at once.
    Blocking,
    /// Only busy-poll.
    Spin,
    /// Busy-poll for `--spin-us`, then block.
    SpinThenBlock,
}

impl TeamArgs {
    /// The busy-poll budget of [`crate::runtime::iox2::Iox2::set_spin`] for these options.
    pub fn spin(&self) -> Option<Duration> {
        match self.wait_mode {
            WaitMode::Blocking => None,
            WaitMode::Spin => Some(Duration::MAX),
            WaitMode::SpinThenBlock => Some(Duration::from_micros(self.spin_us)),
        }
    }

    /// The options that pass the wait mode on to a child process.
    pub fn wait_args(&self) -> Vec<String> {
        let mode =
            clap::ValueEnum::to_possible_value(&self.wait_mode).map_or_else(String::new, |v| v.get_name().to_string());
        vec!["--wait-mode".into(), mode, "--spin-us".into(), self.spin_us.to_string()]
    }
}

/// Faults a robot's fault injector applies to the blocks it receives, on each link
/// (sender to this robot) independently; seeded, so a run replays exactly.
#[derive(Debug, Clone, clap::Args)]
pub struct FaultArgs {
    /// Probability that a block is lost.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub drop: f64,
    /// Rounds by which a delayed block is late (0: no delays).
    #[arg(long, default_value_t = 0, value_parser = parse_unsigned::<u32>, allow_hyphen_values = true)]
    pub delay: u32,
    /// Probability that a block is delayed (when --delay is above 0).
    #[arg(long, default_value_t = 0.2, allow_hyphen_values = true)]
    pub delay_prob: f64,
    /// Probability that a block is delivered twice.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub dup: f64,
    /// Shuffle the blocks delivered by each poll.
    #[arg(long)]
    pub reorder: bool,
    /// Seed of the fault decisions (default: the team's seed).
    #[arg(long, value_parser = parse_unsigned::<u64>, allow_hyphen_values = true)]
    pub fault_seed: Option<u64>,
    /// Loss on one link instead of --drop: FROM:TO:P (blocks from robot FROM lost at
    /// robot TO with probability P); repeat for more links.
    #[arg(long, value_name = "FROM:TO:P")]
    pub link_drop: Vec<String>,
    /// Robot ROBOT lies when it repairs: every realized block it republishes in a
    /// teammate's name goes out with one value changed (an insider holding the run's
    /// secret; its teammates and the world must refuse these copies by their digest).
    #[arg(long, value_name = "ROBOT", value_parser = parse_unsigned::<usize>)]
    pub corrupt_relays: Option<usize>,
}

impl FaultArgs {
    /// Validate into the fault configuration of robot `receiver` of the team `spec`
    /// (`None`: no faults). Faults need a tolerant team.
    pub fn config<T: Testbed>(&self, spec: &TeamSpec<T>, receiver: usize) -> Result<Option<FaultConfig>> {
        let (team_seed, team) = (spec.seed(), spec.robots());
        for (name, p) in [
            ("--drop", self.drop),
            ("--delay-prob", self.delay_prob),
            ("--dup", self.dup),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(LaunchError::arg(name, p, "must be a probability from 0 to 1"));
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
                return Err(LaunchError::arg(
                    "--link-drop",
                    l,
                    "expected FROM:TO:P with robot ids on the team and a probability P from 0 to 1",
                ));
            };
            if to == receiver {
                link_drop.insert(from, p);
            }
        }
        let any_link = !self.link_drop.is_empty();
        if let Some(liar) = self.corrupt_relays.filter(|&r| r >= team) {
            return Err(LaunchError::arg(
                "--corrupt-relays",
                liar,
                "must be a robot id on the team",
            ));
        }
        let cfg = FaultConfig {
            corrupt_relays: self.corrupt_relays == Some(receiver),
            link_drop,
            drop: self.drop,
            delay_prob: if self.delay > 0 { self.delay_prob } else { 0.0 },
            delay_rounds: self.delay,
            dup: self.dup,
            reorder: self.reorder,
            seed: self.fault_seed.unwrap_or(team_seed),
        };
        let none = cfg.drop == 0.0
            && cfg.delay_prob == 0.0
            && cfg.dup == 0.0
            && !cfg.reorder
            && !any_link
            && self.corrupt_relays.is_none();
        if !none && !spec.tolerant() {
            return Err(LaunchError::FaultsNeedTolerance);
        }
        Ok((!none).then_some(cfg))
    }

    pub(super) fn to_args(&self) -> Vec<String> {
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
        if let Some(liar) = self.corrupt_relays {
            a.extend(["--corrupt-relays".into(), liar.to_string()]);
        }
        a
    }
}

impl TeamArgs {
    /// The testbed named by `--testbed` and `--variant` (the error names the ones that
    /// exist).
    pub fn testbed(&self) -> Result<TestbedName> {
        use crate::testbed::foraging::Variant;
        let name = match (self.testbed.as_str(), self.variant) {
            (_, None) => self.testbed.as_str(),
            ("foraging", Some(Variant::Binary)) => "foraging",
            ("foraging" | "foraging-dirichlet", Some(Variant::Dirichlet)) => "foraging-dirichlet",
            (other, Some(v)) => {
                return Err(LaunchError::Arg {
                    flag: "--variant",
                    value: format!("{v:?} (with --testbed {other})").to_lowercase(),
                    need: "applies to --testbed foraging only",
                });
            }
        };
        Ok(TestbedName::parse(name)?)
    }

    /// Validate into a [`TeamSpec`] of testbed `T`.
    pub fn spec<T: Testbed>(&self) -> Result<TeamSpec<T>> {
        let startup_timeout = self
            .startup_timeout
            .unwrap_or_else(|| default_startup_timeout(self.bed.robots));
        for (name, v) in [
            ("--startup-timeout", startup_timeout),
            ("--phase-timeout", self.phase_timeout),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 86_400.0) {
                return Err(LaunchError::arg(
                    name,
                    v,
                    "must be a positive number of seconds, at most a day",
                ));
            }
        }
        if !(self.wait_ms.is_finite() && self.wait_ms > 0.0 && self.wait_ms <= 86_400e3) {
            return Err(LaunchError::arg(
                "--wait-ms",
                self.wait_ms,
                "must be a positive number of milliseconds",
            ));
        }
        let mut phases = PhaseTimeouts::default();
        for t in &self.timeouts {
            let parsed = t
                .split_once('=')
                .and_then(|(p, v)| Phase::parse(p).zip(v.parse::<f64>().ok()));
            let Some((phase, secs)) = parsed.filter(|(_, v)| v.is_finite() && *v >= 1e-3 && *v <= 86_400.0) else {
                return Err(LaunchError::arg(
                    "--timeout",
                    t,
                    "expected PHASE=SECONDS with PHASE one of round, commit, act, fusion, repair and 0.001 to 86400 seconds",
                ));
            };
            phases.set(phase, Duration::from_secs_f64(secs));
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
            startup_timeout: Duration::from_secs_f64(startup_timeout),
            phase_timeout: Duration::from_secs_f64(self.phase_timeout),
            phases,
            tolerant: self.tolerate_faults,
            wait: Duration::from_secs_f64(self.wait_ms / 1e3),
        })?)
    }
}

/// The start-up timeout of a team of `robots` when none is given: 20 s, or half a second
/// per robot past 40 robots (a team of 64 starts in 5 to 8 s on a 2-core machine, and
/// start-up grows with the square of the team).
pub fn default_startup_timeout(robots: usize) -> f64 {
    (0.5 * robots as f64).max(20.0)
}

/// A specification file the launcher writes for its children: the testbed's name and
/// the serialized [`TeamSpec`].
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub(super) struct SpecFile {
    pub testbed: TestbedName,
    pub spec: serde_json::Value,
}

/// Read the testbed named in a specification file.
fn spec_file_testbed(path: &Path) -> Result<(TestbedName, String)> {
    let text = std::fs::read_to_string(path).map_err(LaunchError::file("reading the team specification", path))?;
    let f: SpecFile = serde_json::from_str(&text).map_err(|source| LaunchError::SpecFile {
        path: path.to_path_buf(),
        source,
    })?;
    Ok((f.testbed, f.spec.to_string()))
}

/// The team of a world or robot process: from `--spec FILE` when given (as the
/// launcher passes it), otherwise from the team options.
pub(super) fn child_spec<T: Testbed>(file: Option<&(TestbedName, String)>, team: &TeamArgs) -> Result<TeamSpec<T>> {
    match file {
        Some((_, json)) => Ok(TeamSpec::from_json(json)?),
        None => team.spec(),
    }
}

/// The testbed of a world or robot process.
pub(super) fn child_testbed(
    spec: &Option<PathBuf>,
    team: &TeamArgs,
) -> Result<(TestbedName, Option<(TestbedName, String)>)> {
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

/// What a team or soak run records for people to look at: a timeline and a report.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RecordArgs {
    /// Write the run's timeline here as a Chrome Trace Event JSON file (open it in
    /// Perfetto, ui.perfetto.dev, or chrome://tracing): one track per process, spans of
    /// every phase, an arrow from each message's publish to its receipt.
    #[arg(long, value_name = "FILE")]
    pub trace: Option<PathBuf>,
    /// Write a report directory here: results.json, the HdrHistogram logs (hdr/),
    /// run.json (settings and version), the trace when --trace is given (trace.json),
    /// the figures (figures/, PNG and SVG) and report.html, one self-contained page.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

impl RecordArgs {
    /// Check the outputs before anything runs, as [`OutputArgs::prepare`] does, and
    /// return the outputs the world writes: `out`'s, with results.json and hdr/ in the
    /// report directory unless `--json` and `--hdr-log` name other places.
    pub fn prepare(&self, out: &OutputArgs) -> Result<OutputArgs> {
        if let Some(trace) = &self.trace {
            probe_file("--trace", trace)?;
        }
        let mut world = out.clone();
        if let Some(dir) = &self.out {
            if dir.exists() && !dir.is_dir() {
                return Err(LaunchError::File {
                    what: "--out: a file, not a directory:",
                    path: dir.clone(),
                    source: std::io::Error::from(std::io::ErrorKind::NotADirectory),
                });
            }
            std::fs::create_dir_all(dir.join("figures"))
                .map_err(LaunchError::file("--out: creating the directory", dir))?;
            probe_file("--out", &dir.join("report.html"))?;
            world.json.get_or_insert_with(|| dir.join("results.json"));
            world.hdr_log.get_or_insert_with(|| dir.join("hdr"));
        }
        world.prepare()?;
        Ok(world)
    }
}

/// Create `path`'s directory and check that the file can be written, leaving none
/// behind if it is new; refuse a directory. `flag` names the option in the error.
fn probe_file(flag: &'static str, path: &Path) -> Result<()> {
    let (is_dir, mkdir, cannot) = match flag {
        "--trace" => (
            "--trace: a directory, not a file:",
            "--trace: creating the directory",
            "--trace: cannot write",
        ),
        _ => (
            "--out: a directory, not a file:",
            "--out: creating the directory",
            "--out: cannot write",
        ),
    };
    if path.is_dir() {
        return Err(LaunchError::File {
            what: is_dir,
            path: path.to_path_buf(),
            source: std::io::Error::from(std::io::ErrorKind::IsADirectory),
        });
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(LaunchError::file(mkdir, dir))?;
    }
    let existed = path.exists();
    std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(path)
        .map_err(LaunchError::file(cannot, path))?;
    if !existed {
        let _ = std::fs::remove_file(path);
    }
    Ok(())
}

/// Parse a whole number of at least 0 for an unsigned option, with a message that says so
/// for a negative or malformed value (clap's own would call "-1" an unexpected argument).
pub fn parse_unsigned<T: std::str::FromStr>(s: &str) -> std::result::Result<T, String> {
    if s.trim_start().starts_with('-') {
        return Err(format!("{s}: must be at least 0 (a whole number)"));
    }
    s.parse::<T>()
        .map_err(|_| format!("{s}: must be a whole number, at least 0 and within range"))
}

impl OutputArgs {
    /// Make sure the outputs can be written before anything runs: create missing
    /// directories (the JSON file's and the log directory), and refuse, naming the path,
    /// where that fails, so that no run's results are lost at its end.
    pub fn prepare(&self) -> Result<()> {
        if let Some(json) = &self.json {
            if json.is_dir() {
                return Err(LaunchError::File {
                    what: "--json: a directory, not a file:",
                    path: json.clone(),
                    source: std::io::Error::from(std::io::ErrorKind::IsADirectory),
                });
            }
            if let Some(dir) = json.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(LaunchError::file("--json: creating the directory", dir))?;
            }
            // Probe that the file can be written (and leave none behind if it is new).
            let existed = json.exists();
            std::fs::OpenOptions::new()
                .append(true)
                .create(true)
                .open(json)
                .map_err(LaunchError::file("--json: cannot write", json))?;
            if !existed {
                let _ = std::fs::remove_file(json);
            }
        }
        if let Some(dir) = &self.hdr_log {
            std::fs::create_dir_all(dir).map_err(LaunchError::file("--hdr-log: creating the directory", dir))?;
        }
        Ok(())
    }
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
    /// The run's secret, which every process of the team must know (a file of 64
    /// hexadecimal digits, mode 0600; created when missing). Default:
    /// `fedaif-run-<run>.secret` in the temporary directory, so processes started by
    /// hand with the same --run share it. `fedaif team` passes its own.
    #[arg(long)]
    pub secret: Option<PathBuf>,
    /// End after the episode during which this many seconds have passed (soak runs).
    #[arg(long, allow_hyphen_values = true)]
    pub stop_after: Option<f64>,
    /// Record this process's part of a timeline into this directory (`fedaif team
    /// --trace` passes it and merges the parts).
    #[arg(long, value_name = "DIR")]
    pub trace_dir: Option<PathBuf>,
}

/// `fedaif robot`.
#[derive(Debug, Clone, clap::Args)]
pub struct RobotArgs {
    /// Run identifier: the team's service names carry it.
    #[arg(long)]
    pub run: String,
    /// This robot's id, 0 to robots − 1.
    #[arg(long, value_parser = parse_unsigned::<usize>, allow_hyphen_values = true)]
    pub id: usize,
    /// Read the team from this specification file (as `fedaif team` writes it for its
    /// children) instead of the team options.
    #[arg(long)]
    pub spec: Option<PathBuf>,
    #[command(flatten)]
    /// The team.
    pub team: TeamArgs,
    /// The run's secret, which every process of the team must know (a file of 64
    /// hexadecimal digits, mode 0600; created when missing). Default:
    /// `fedaif-run-<run>.secret` in the temporary directory, so processes started by
    /// hand with the same --run share it. `fedaif team` passes its own.
    #[arg(long)]
    pub secret: Option<PathBuf>,
    #[command(flatten)]
    /// Faults injected into the blocks this robot receives.
    pub faults: FaultArgs,
    /// Record this process's part of a timeline into this directory (`fedaif team
    /// --trace` passes it and merges the parts).
    #[arg(long, value_name = "DIR")]
    pub trace_dir: Option<PathBuf>,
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
    #[command(flatten)]
    /// The timeline and the report directory.
    pub record: RecordArgs,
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
    #[command(flatten)]
    /// The timeline and the report directory.
    pub record: RecordArgs,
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

/// The run's secret for a world or robot process: from `--secret FILE`, or the default
/// file of run `run`; created when missing.
pub(super) fn run_secret(file: &Option<PathBuf>, run: &str) -> Result<crate::runtime::secret::RunSecret> {
    let path = file
        .clone()
        .unwrap_or_else(|| std::env::temp_dir().join(format!("fedaif-run-{run}.secret")));
    Ok(crate::runtime::secret::RunSecret::read_or_create(&path)?)
}

pub(super) fn check_run_id(run: &str) -> Result<()> {
    if run.is_empty() || run.len() > 40 || !run.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        return Err(LaunchError::arg(
            "--run",
            format!("{run:?}"),
            "use 1 to 40 letters, digits, '-' or '_'",
        ));
    }
    Ok(())
}
