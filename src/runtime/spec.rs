//! The team specification: everything the world and the robots of a team must agree on,
//! validated once by [`TeamSpec::new`], serialized as one JSON value that the launcher
//! hands to its children, and fingerprinted by a hash of that serialization.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::experiment::{Arm, UnknownArm};
use crate::testbed::{ConfigError, Testbed};
use crate::wire::Encoding;

/// The largest team the runtime runs (robot ids are `u16` on the wire; every list and
/// bitmap of the control protocol is sized by the team).
pub const MAX_TEAM: usize = 256;

/// The settings of a team, as given (see [`TeamSpec::new`] for the checks).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeamSettings<C> {
    /// The testbed's configuration (its team size is the team's).
    pub config: C,
    /// Master seed.
    pub seed: u64,
    /// Trial index of the first episode under the seed.
    pub trial: u64,
    /// Episodes to run, trials `trial .. trial + episodes`, one after the other.
    pub episodes: u64,
    /// Fusion and planning, by name (Local and Oracle are not team arms).
    pub arm: String,
    /// Value encoding of the increment blocks.
    pub encoding: Encoding,
    /// How long to wait for every party at start-up.
    pub startup_timeout: Duration,
    /// How long to wait for any one phase before a silent party is reported (strict
    /// mode: the run fails) or presumed dead (tolerant mode: the world goes on without it):
    /// the timeout of every phase that [`TeamSettings::phases`] does not set.
    pub phase_timeout: Duration,
    /// Timeouts of single phases, instead of `phase_timeout`.
    #[serde(default)]
    pub phases: PhaseTimeouts,
    /// Tolerate lost, late and duplicated blocks and crashed robots (exact fusion only).
    pub tolerant: bool,
    /// Tolerant mode: how long a robot waits for a predecessor's anticipated message, or
    /// for the realized messages a manifest announced, before planning without them.
    pub wait: Duration,
}

/// A phase of a team's round that a party waits in, each with its own timeout (see
/// [`TeamSpec::timeout`]). Start-up has its own, [`TeamSettings::startup_timeout`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Phase {
    /// A robot waits for the world's next control message (a round start, a step, the
    /// shutdown); the world waits for goodbyes and final snapshots. A tolerant robot
    /// waits three times this, since its world may itself wait out a dead teammate.
    Round,
    /// A robot waits for a predecessor's anticipated message (strict mode; a tolerant
    /// robot waits `wait` and plans without it).
    Commit,
    /// The world waits for the robots' actions of a step (this covers their planning and
    /// commitment).
    Act,
    /// A robot waits for its teammates' realized messages; the world waits for every
    /// robot's end of round and for the realized messages its manifest announces.
    Fusion,
    /// A robot asks for missing realized messages at the end of an episode before it
    /// reports, and the world waits for a restarted robot to be ready; half the timeout,
    /// so that both fit in what the others wait meanwhile.
    Repair,
}

impl Phase {
    /// Every phase, in the order of a round.
    pub const ALL: [Phase; 5] = [Phase::Round, Phase::Commit, Phase::Act, Phase::Fusion, Phase::Repair];

    /// The phase's name on the command line and in messages.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Round => "round",
            Phase::Commit => "commit",
            Phase::Act => "act",
            Phase::Fusion => "fusion",
            Phase::Repair => "repair",
        }
    }

    /// The phase of a name (see [`Phase::name`]).
    pub fn parse(name: &str) -> Option<Phase> {
        Phase::ALL.into_iter().find(|p| p.name() == name)
    }
}

/// Timeouts of single phases (`None`: the team's phase timeout).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseTimeouts {
    /// [`Phase::Round`].
    pub round: Option<Duration>,
    /// [`Phase::Commit`].
    pub commit: Option<Duration>,
    /// [`Phase::Act`].
    pub act: Option<Duration>,
    /// [`Phase::Fusion`].
    pub fusion: Option<Duration>,
    /// [`Phase::Repair`].
    pub repair: Option<Duration>,
}

impl PhaseTimeouts {
    /// The timeout set for `phase`, if any.
    pub fn get(&self, phase: Phase) -> Option<Duration> {
        match phase {
            Phase::Round => self.round,
            Phase::Commit => self.commit,
            Phase::Act => self.act,
            Phase::Fusion => self.fusion,
            Phase::Repair => self.repair,
        }
    }

    /// Set the timeout of `phase`.
    pub fn set(&mut self, phase: Phase, d: Duration) {
        let slot = match phase {
            Phase::Round => &mut self.round,
            Phase::Commit => &mut self.commit,
            Phase::Act => &mut self.act,
            Phase::Fusion => &mut self.fusion,
            Phase::Repair => &mut self.repair,
        };
        *slot = Some(d);
    }
}

/// Why a team specification was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    /// The testbed refused its configuration.
    #[error("testbed configuration: {0}")]
    Config(#[from] ConfigError),
    /// The arm is unknown.
    #[error(transparent)]
    Arm(#[from] UnknownArm),
    /// The arm cannot run as a team.
    #[error("arm {0}: {1}")]
    ArmNotForTeam(String, &'static str),
    /// A count or duration is out of range.
    #[error("{0}")]
    Range(String),
    /// The serialized specification could not be read.
    #[error("team specification: {0}")]
    Parse(String),
}

/// A validated team specification of testbed `T`.
#[derive(Debug, Clone, PartialEq)]
pub struct TeamSpec<T: Testbed> {
    settings: TeamSettings<T::Config>,
    arm: Arm,
    robots: usize,
    rounds: u32,
    /// The run's secret (not part of the serialization or the fingerprint).
    secret: super::secret::RunSecret,
}

impl<T: Testbed> TeamSpec<T> {
    /// Check `settings`: the testbed's configuration, a team of 1 to [`MAX_TEAM`], an
    /// arm that shares beliefs and never sees the truth, tolerance with exact fusion
    /// only, at least one episode and global round numbers that fit `u32`, durations of
    /// at least a millisecond and at most a day.
    pub fn new(settings: TeamSettings<T::Config>) -> Result<Self, SpecError> {
        T::validate(&settings.config)?;
        let robots = T::robots(&settings.config);
        if robots == 0 || robots > MAX_TEAM {
            return Err(SpecError::Range(format!(
                "a team of {robots} robots: need 1 to {MAX_TEAM}"
            )));
        }
        if matches!(settings.arm.as_str(), "Voronoi" | "Lawnmower") {
            return Err(SpecError::ArmNotForTeam(
                settings.arm.clone(),
                "the Voronoi and Lawnmower baselines run in process only (fedaif experiment monitoring)",
            ));
        }
        let arm = Arm::parse(&settings.arm, None)?;
        if arm.oracle || arm.fusion.is_none() {
            return Err(SpecError::ArmNotForTeam(
                arm.name,
                "a team shares beliefs and never sees the truth",
            ));
        }
        if arm.joint {
            return Err(SpecError::ArmNotForTeam(
                arm.name,
                "joint enumeration is a centralized in-process baseline",
            ));
        }
        if settings.tolerant && arm.fusion != Some(crate::fusion::FusionRule::Exact) {
            return Err(SpecError::ArmNotForTeam(
                arm.name,
                "only exact fusion (CF) can fold late increments and repair, so only CF arms tolerate faults",
            ));
        }
        let rounds = T::timing(&settings.config).rounds();
        let total = u64::from(rounds).checked_mul(settings.episodes.saturating_add(1));
        if settings.episodes == 0 || total.is_none_or(|t| t > u64::from(u32::MAX)) {
            return Err(SpecError::Range(format!(
                "{} episodes of {rounds} rounds: need 1 to {} episodes (round numbers are 32-bit)",
                settings.episodes,
                u64::from(u32::MAX) / u64::from(rounds.max(1)) - 1
            )));
        }
        let phases = Phase::ALL
            .into_iter()
            .filter_map(|p| settings.phases.get(p).map(|d| (format!("{} timeout", p.name()), d)));
        for (name, d) in [
            ("startup timeout".to_string(), settings.startup_timeout),
            ("phase timeout".to_string(), settings.phase_timeout),
            ("wait".to_string(), settings.wait),
        ]
        .into_iter()
        .chain(phases)
        {
            if d < Duration::from_millis(1) || d > Duration::from_secs(86_400) {
                return Err(SpecError::Range(format!("{name} {d:?}: need 1 ms to 1 day")));
            }
        }
        if settings.trial.checked_add(settings.episodes).is_none() {
            return Err(SpecError::Range("trial + episodes overflows".into()));
        }
        Ok(Self {
            settings,
            arm,
            robots,
            rounds,
            secret: Default::default(),
        })
    }

    /// This specification with `change` applied to its settings, checked again.
    pub fn with(&self, change: impl FnOnce(&mut TeamSettings<T::Config>)) -> Result<Self, SpecError> {
        let mut settings = self.settings.clone();
        change(&mut settings);
        Self::new(settings)
    }

    /// Read a specification serialized by [`TeamSpec::to_json`], and check it.
    pub fn from_json(text: &str) -> Result<Self, SpecError> {
        let settings: TeamSettings<T::Config> =
            serde_json::from_str(text).map_err(|e| SpecError::Parse(e.to_string()))?;
        Self::new(settings)
    }

    /// The specification as one JSON value.
    pub fn to_json(&self) -> String {
        serde_json::to_string(&self.settings).expect("a team specification serializes")
    }

    /// The settings.
    pub fn settings(&self) -> &TeamSettings<T::Config> {
        &self.settings
    }

    /// The testbed's configuration.
    pub fn config(&self) -> &T::Config {
        &self.settings.config
    }

    /// Team size n.
    pub fn robots(&self) -> usize {
        self.robots
    }

    /// Team size as on the wire.
    pub fn team(&self) -> u16 {
        self.robots as u16
    }

    /// The arm.
    pub fn arm(&self) -> &Arm {
        &self.arm
    }

    /// Master seed.
    pub fn seed(&self) -> u64 {
        self.settings.seed
    }

    /// First trial.
    pub fn trial(&self) -> u64 {
        self.settings.trial
    }

    /// Episodes.
    pub fn episodes(&self) -> u64 {
        self.settings.episodes
    }

    /// Value encoding.
    pub fn encoding(&self) -> Encoding {
        self.settings.encoding
    }

    /// Start-up timeout.
    pub fn startup_timeout(&self) -> Duration {
        self.settings.startup_timeout
    }

    /// The phase timeout: of every phase not given one of its own.
    pub fn phase_timeout(&self) -> Duration {
        self.settings.phase_timeout
    }

    /// How long a party waits in `phase` (its own timeout, else the phase timeout).
    pub fn timeout(&self, phase: Phase) -> Duration {
        self.settings.phases.get(phase).unwrap_or(self.settings.phase_timeout)
    }

    /// Tolerant mode.
    pub fn tolerant(&self) -> bool {
        self.settings.tolerant
    }

    /// Tolerant mode's bounded wait.
    pub fn wait(&self) -> Duration {
        self.settings.wait
    }

    /// Rounds per episode.
    pub fn rounds(&self) -> u32 {
        self.rounds
    }

    /// The largest block a party of this team publishes, in bytes: a block of each kind
    /// holds at most its dimension's entries (a snapshot the whole natural parameter),
    /// except a plan (planned readings or visits, kinds 3 and 4), which holds at most
    /// [`PlanLimits::max_entries`](crate::plan::PlanLimits) (receivers refuse a longer
    /// one), and a repair request, at most [`REQUEST_MAX`](super::robot::REQUEST_MAX)
    /// (robot, round) pairs; f64 values, the larger encoding.
    pub fn max_block_len(&self) -> usize {
        let s = T::schema(&self.settings.config);
        let plans = if s.contexts > 0 || s.unknowns > 0 {
            crate::plan::PlanLimits::default().max_entries
        } else {
            0
        };
        let count = [s.param_dim, s.contexts, s.unknowns, s.resources]
            .into_iter()
            .map(|d| d as usize)
            .chain([super::robot::REQUEST_MAX, plans])
            .max()
            .unwrap_or(0);
        crate::wire::block_len(count, Encoding::F64)
    }

    /// The largest control or action message of this team, in bytes.
    pub fn max_control_len(&self) -> usize {
        super::protocol::Message::<T>::max_len(self.robots)
    }

    /// The global round of local round `round` of episode `e` (unique within a run, so
    /// blocks of different episodes never mix); in range by construction.
    pub fn global_round(&self, e: u64, round: u32) -> u32 {
        u32::try_from(e * u64::from(self.rounds) + u64::from(round)).expect("validated: round numbers fit u32")
    }

    /// The episode of global round `round`.
    pub fn episode_of(&self, round: u32) -> u64 {
        u64::from(round / self.rounds.max(1))
    }

    /// This specification with the run's secret `secret` (which Hellos prove; the
    /// default, for in-process teams, is the all-zero key).
    pub fn with_secret(mut self, secret: super::secret::RunSecret) -> Self {
        self.secret = secret;
        self
    }

    /// The run's secret.
    pub fn secret(&self) -> &super::secret::RunSecret {
        &self.secret
    }

    /// A fingerprint of everything the parties must agree on: FNV-1a over the testbed's
    /// name and the serialized specification. A robot sends it with its Hello, and the
    /// world refuses a robot whose differs.
    pub fn fingerprint(&self) -> u64 {
        T::NAME
            .bytes()
            .chain([0])
            .chain(self.to_json().into_bytes())
            .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testbed::rocksample::{RockSample, RsConfig};

    fn settings() -> TeamSettings<RsConfig> {
        TeamSettings {
            config: RsConfig::new(7, 8, 3),
            seed: 1,
            trial: 0,
            episodes: 1,
            arm: "CF-CP-exact".into(),
            encoding: Encoding::F64,
            startup_timeout: Duration::from_secs(20),
            phase_timeout: Duration::from_secs(10),
            phases: PhaseTimeouts::default(),
            tolerant: false,
            wait: Duration::from_millis(100),
        }
    }

    #[test]
    fn a_spec_round_trips_and_its_fingerprint_follows_every_field() {
        let spec = TeamSpec::<RockSample>::new(settings()).unwrap();
        let back = TeamSpec::<RockSample>::from_json(&spec.to_json()).unwrap();
        assert_eq!(back, spec);
        assert_eq!(back.fingerprint(), spec.fingerprint());
        let mut other = settings();
        other.config.prior_logodds = 0.5;
        assert_ne!(
            TeamSpec::<RockSample>::new(other).unwrap().fingerprint(),
            spec.fingerprint()
        );
        let mut other = settings();
        other.wait = Duration::from_millis(101);
        assert_ne!(
            TeamSpec::<RockSample>::new(other).unwrap().fingerprint(),
            spec.fingerprint()
        );
        // A phase's own timeout is part of the spec, and only that phase's changes.
        let mut other = settings();
        other.phases.set(Phase::Act, Duration::from_millis(1500));
        let other = TeamSpec::<RockSample>::new(other).unwrap();
        assert_ne!(other.fingerprint(), spec.fingerprint());
        assert_eq!(TeamSpec::<RockSample>::from_json(&other.to_json()).unwrap(), other);
        for p in Phase::ALL {
            let want = if p == Phase::Act { 1500 } else { 10_000 };
            assert_eq!(other.timeout(p), Duration::from_millis(want), "{}", p.name());
            assert_eq!(Phase::parse(p.name()), Some(p));
        }
        // A specification written before phases had timeouts of their own still reads.
        let json = spec.to_json().replace(
            ",\"phases\":{\"round\":null,\"commit\":null,\"act\":null,\"fusion\":null,\"repair\":null}",
            "",
        );
        assert!(!json.contains("phases"), "{json}");
        assert_eq!(TeamSpec::<RockSample>::from_json(&json).unwrap(), spec);
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        let check = |f: &dyn Fn(&mut TeamSettings<RsConfig>), needle: &str| {
            let mut s = settings();
            f(&mut s);
            let e = TeamSpec::<RockSample>::new(s).unwrap_err().to_string();
            assert!(e.contains(needle), "{e}");
        };
        check(&|s| s.config.robots = 0, "rovers");
        check(&|s| s.config.robots = MAX_TEAM + 1, "rovers");
        check(&|s| s.episodes = 0, "episodes");
        // Global rounds overflowed u32 before: 20 rounds × 2^28 episodes.
        check(&|s| s.episodes = 1 << 28, "episodes");
        check(&|s| s.arm = "Oracle".into(), "truth");
        check(&|s| s.arm = "XX".into(), "unknown arm");
        check(
            &|s| {
                s.arm = "NF-NP".into();
                s.tolerant = true
            },
            "exact fusion",
        );
        check(&|s| s.wait = Duration::ZERO, "wait");
        check(
            &|s| s.phases.set(Phase::Fusion, Duration::from_secs(90_000)),
            "fusion timeout",
        );
        check(&|s| s.config.size = 1, "grid side");
        assert!(TeamSpec::<RockSample>::from_json("{\"seed\": 1}").is_err());
    }
}
