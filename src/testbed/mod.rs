//! The paper's testbeds (Sec. 8) behind one trait, [`Testbed`], that every driver uses:
//! the in-process experiment ([`crate::round`]), the world server and the robot
//! processes ([`crate::runtime`]), the reports and the soak.
//!
//! A testbed is split into a *world* ([`TestbedWorld`]: truth, dynamics, observations,
//! rewards, the data log and the centralized posterior computed from it) and a *robot
//! model* ([`RobotModel`]: candidate policies, rollouts, the next action, and the
//! evidence increment of an observation), which never reads the truth (the Oracle arm
//! is the one named exception), so that the world runs in its own process and every
//! robot in its own. What crosses a process boundary (an action, an observation, a
//! robot's state at a round start) has a bounded fixed-layout [`Codec`] that validates
//! what it reads against the configuration.
//!
//! Adding a testbed: a folder `src/testbed/NAME/` that implements [`Testbed`], and one
//! line in [`TestbedName`] (and its dispatch in `runtime::launcher` and the command line).

pub mod foraging;
pub mod monitoring;
pub mod rocksample;

use crate::family::SparseVec;
use crate::plan::{Candidate, Coordinated, PlanCodec};
use crate::round::inproc::PlanEntries;
use crate::wire::Schema;

/// `Ok` when `bytes` is `expected` long, else the length error naming `what` (for the
/// testbeds' fixed-layout codecs).
pub(crate) fn codec_length(what: &'static str, bytes: &[u8], expected: usize) -> Result<(), CodecError> {
    if bytes.len() == expected {
        Ok(())
    } else {
        Err(CodecError::Length {
            what,
            got: bytes.len(),
            expected,
        })
    }
}

/// The little-endian u16 at byte `k` of `b` (the caller has checked the length).
pub(crate) fn u16_at(b: &[u8], k: usize) -> u16 {
    u16::from_le_bytes([b[k], b[k + 1]])
}

/// Why a field read from another process, or a configuration, was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    /// The bytes are not as long as the layout says.
    #[error("{what}: {got} bytes, expected {expected}")]
    Length {
        /// What was being read.
        what: &'static str,
        /// Bytes given.
        got: usize,
        /// Bytes the layout needs (or at most allows).
        expected: usize,
    },
    /// A field is outside what the configuration allows.
    #[error("{what} {value} is out of range ({allowed})")]
    OutOfRange {
        /// The field.
        what: &'static str,
        /// Its value.
        value: i64,
        /// What is allowed.
        allowed: String,
    },
    /// An unknown code (action kind, flag).
    #[error("unknown {what} code {code}")]
    Code {
        /// The field.
        what: &'static str,
        /// The code.
        code: u8,
    },
    /// A floating-point field is NaN or infinite.
    #[error("{what} is not finite ({value})")]
    NonFinite {
        /// The field.
        what: &'static str,
        /// The value.
        value: f64,
    },
}

impl CodecError {
    /// The variant's name, for counting refusals by cause.
    pub fn cause(&self) -> &'static str {
        match self {
            Self::Length { .. } => "Length",
            Self::OutOfRange { .. } => "OutOfRange",
            Self::Code { .. } => "Code",
            Self::NonFinite { .. } => "NonFinite",
        }
    }
}

/// Why a testbed configuration was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ConfigError(pub String);

/// A value that crosses a process boundary in a bounded fixed layout, validated on
/// receipt against the configuration `C` (a cell on the map, an index in range).
pub trait Codec<C>: Sized {
    /// Largest encoded length in bytes.
    const MAX_LEN: usize;
    /// Append the encoding (at most [`Codec::MAX_LEN`] bytes) to `out`.
    fn encode(&self, out: &mut Vec<u8>);
    /// Read and validate a value from exactly the bytes `bytes`.
    fn decode(cfg: &C, bytes: &[u8]) -> Result<Self, CodecError>;
}

/// The timing of an episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// Episode length in steps.
    pub horizon: u32,
    /// Steps per round (between synchronizations), T.
    pub period: u32,
    /// Discount γ of the reward.
    pub discount: f64,
    /// How the commitment order is drawn.
    pub order: CommitOrder,
}

/// How the world draws the commitment order of sequential commitment (the paper:
/// "commitment order is randomized per round" in RockSample; any fixed order keeps the
/// 1/2 guarantee of a round).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum CommitOrder {
    /// A fresh seeded shuffle of the active robots every round.
    PerRound,
    /// One seeded permutation of the team for the whole episode. For testbeds that
    /// replan every step: a fresh order every step lets two robots swap targets back and
    /// forth, each claiming first the site the other was heading to.
    PerEpisode,
}

impl Timing {
    /// Rounds in an episode.
    pub fn rounds(&self) -> u32 {
        self.horizon.div_ceil(self.period)
    }
}

/// What the world returns for one action.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome<O> {
    /// Undiscounted reward of the step.
    pub reward: f64,
    /// What the robot observes.
    pub obs: O,
}

/// A testbed: its configuration, family and prior, wire schema, world, robot model and
/// the codecs of what crosses processes.
pub trait Testbed: Sized + Send + Sync + 'static {
    /// Name on the command line and in reports.
    const NAME: &'static str;
    /// The conjugate family of the shared belief (its plans count their wire entries, so
    /// that the in-process experiment, [`crate::round::run_trial`], runs for every testbed).
    type Family: Coordinated<Plan: PlanEntries> + PlanCodec + Send + Sync;
    /// The instance's parameters (validated by [`Testbed::validate`]).
    type Config: Clone + std::fmt::Debug + PartialEq + serde::Serialize + serde::de::DeserializeOwned + Send + Sync;
    /// The world (truth, dynamics, data log).
    type World: TestbedWorld<Self>;
    /// A robot's model (never reads the truth).
    type Model: RobotModel<Self>;
    /// One robot action.
    type Action: Codec<Self::Config> + Copy + std::fmt::Debug + PartialEq + Send;
    /// What a robot observes after an action.
    type Obs: Codec<Self::Config> + Clone + std::fmt::Debug + PartialEq + Send;
    /// A robot's observed state at a round start (e.g. its cell).
    type State: Codec<Self::Config> + Copy + std::fmt::Debug + PartialEq + Send;

    /// Check a configuration (sizes, counts, bounds) before anything runs.
    fn validate(cfg: &Self::Config) -> Result<(), ConfigError>;
    /// The configuration the command line describes (validated).
    fn configure(args: &TestbedArgs) -> Result<Self::Config, ConfigError>;
    /// Team size n.
    fn robots(cfg: &Self::Config) -> usize;
    /// The episode's timing.
    fn timing(cfg: &Self::Config) -> Timing;
    /// The shared belief's family.
    fn family(cfg: &Self::Config) -> Self::Family;
    /// The common prior natural parameter.
    fn prior(cfg: &Self::Config) -> Vec<f64>;
    /// The consumable resources at the start of an episode (Remark 2); empty if none.
    fn resources(cfg: &Self::Config) -> Vec<f64>;
    /// The wire schema of a team (block dimensions by kind).
    fn schema(cfg: &Self::Config) -> Schema;
    /// The world of trial `trial` under `seed`.
    fn world(cfg: &Self::Config, seed: u64, trial: u64) -> Self::World;
    /// Robot `robot`'s model of trial `trial` under `seed`; `oracle` is the world, for
    /// the Oracle arm only (the named exception to "a robot never reads the truth").
    fn model(cfg: &Self::Config, seed: u64, trial: u64, robot: usize, oracle: Option<&Self::World>) -> Self::Model;

    /// Apply a realized (or anticipated) change of the resources to `rho`. The default
    /// adds it; a testbed with consumable resources may say otherwise.
    fn apply_resource(rho: &mut [f64], change: &SparseVec) {
        for (k, v) in change.iter() {
            if let Some(x) = rho.get_mut(k) {
                *x += v;
            }
        }
    }

    /// The task value of an assignment of one candidate per robot (`models` and
    /// `assignment` of the active robots in id order, rolled out under the shared `eta`
    /// and `rho`), for centralized joint enumeration. The default adds the candidates'
    /// values; a testbed whose robots compete for a reward says otherwise (e.g. the
    /// first arrival collects).
    fn team_value(
        models: &[&Self::Model],
        eta: &[f64],
        rho: &[f64],
        assignment: &[&Candidate<<Self::Family as crate::family::ConjugateFamily>::Plan>],
    ) -> f64 {
        let _ = (models, eta, rho);
        assignment.iter().map(|c| c.value).sum()
    }

    /// A one-line description of an instance, for reports (e.g. "RockSample 7x8").
    fn describe(cfg: &Self::Config) -> String {
        let _ = cfg;
        Self::NAME.to_string()
    }

    /// `KL(q_a ‖ q_b)` between two natural parameters (the family's, by default).
    fn kl(cfg: &Self::Config, a: &[f64], b: &[f64]) -> f64 {
        crate::family::ConjugateFamily::kl(&Self::family(cfg), a, b)
    }
}

/// The world of a testbed: owns the truth, the robots' states and the data log.
pub trait TestbedWorld<T: Testbed>: Send {
    /// Robot `robot`'s observed state (given to it at each round start).
    fn state(&self, robot: usize) -> T::State;
    /// Whether robot `robot` still acts (it has not exited or finished).
    fn is_active(&self, robot: usize) -> bool;
    /// Execute `action` of robot `robot` at step `t`.
    fn step(&mut self, robot: usize, t: u32, action: &T::Action) -> Outcome<T::Obs>;
    /// The centralized posterior over the data log's observations that `keep` accepts,
    /// given the robot and the round (within the episode) each was taken in; computed
    /// from the log directly, not through the fusion code.
    fn central(&self, keep: &dyn Fn(usize, u32) -> bool) -> Vec<f64>;
    /// How well a natural parameter knows the truth, in [0, 1] (a testbed metric).
    fn belief_accuracy(&self, eta: &[f64]) -> f64;
}

/// What a robot model sees of its robot's belief while it acts: the shared belief of
/// the round, its own increments and resource changes so far in the round.
#[derive(Debug, Clone, Copy)]
pub struct LocalView<'a> {
    /// The shared natural parameter the round began with (after fusion).
    pub eta: &'a [f64],
    /// The robot's own realized increments so far this round, in the order taken.
    pub delta: &'a [(u32, f64)],
    /// The resources as of the round start.
    pub rho: &'a [f64],
    /// The robot's own realized resource changes so far this round.
    pub used: &'a [(u32, f64)],
}

/// A robot's model of its testbed: candidate policies and their rollouts, the script of
/// a committed policy, and the increments of its observations.
pub trait RobotModel<T: Testbed>: Clone + Send {
    /// A round starts at step `t0` with the robot in `state`.
    fn begin_round(&mut self, t0: u32, state: &T::State);
    /// The candidate policies at step `t`, rolled out under `eta` and `rho`.
    fn candidates(
        &self,
        t: u32,
        eta: &[f64],
        rho: &[f64],
    ) -> Vec<Candidate<<T::Family as crate::family::ConjugateFamily>::Plan>>;
    /// Load the script of `policy`, committed at step `t`.
    fn adopt(&mut self, policy: usize, t: u32);
    /// Whether the robot wants to plan alone now (its script has ended mid-round).
    fn needs_plan(&self) -> bool;
    /// The action for step `t`.
    fn next_action(&mut self, t: u32, local: &LocalView<'_>) -> T::Action;
    /// Take in the outcome of the robot's action at step `t`: push the realized
    /// evidence increment onto `delta` and resource changes onto `used`.
    fn observe(&mut self, family: &T::Family, obs: &T::Obs, delta: &mut Vec<(u32, f64)>, used: &mut Vec<(u32, f64)>);
    /// Whether the robot has finished (exited) and acts no more.
    fn finished(&self) -> bool;
    /// The unknowns the robot observed this round (for co-observation counts).
    fn touched(&self) -> &[bool];
}

/// The command-line settings a testbed builds its configuration from (each testbed
/// reads the ones it has and refuses what does not apply).
#[derive(Debug, Clone, clap::Args)]
pub struct TestbedArgs {
    /// RockSample map as GRIDxROCKS (e.g. 7x8 or 11x11).
    #[arg(long, default_value = "7x8")]
    pub map: String,
    /// Number of robots.
    #[arg(long, default_value_t = 3, value_parser = crate::runtime::launcher::parse_unsigned::<usize>, allow_hyphen_values = true)]
    pub robots: usize,
    /// RockSample: common prior log-odds that a rock is good (0 is p = 0.5; the paper's
    /// misspecified prior is -1.5).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub prior_logodds: f64,
    /// Monitoring: the field (default synthetic).
    #[arg(long, value_enum)]
    pub field: Option<monitoring::FieldKind>,
    /// Monitoring: set feature values below this to 0, so increments are sparse
    /// (default 0: dense features).
    #[arg(long, allow_hyphen_values = true)]
    pub truncate: Option<f64>,
}

impl TestbedArgs {
    /// Refuse the monitoring settings for a testbed that has none (`name`).
    pub fn refuse_monitoring(&self, name: &str) -> Result<(), ConfigError> {
        if self.field.is_some() || self.truncate.is_some() {
            return Err(ConfigError(format!(
                "--field and --truncate are monitoring's settings; {name} has none"
            )));
        }
        Ok(())
    }
}

/// Something to do with a testbed chosen at run time: [`TestbedName::visit`] calls
/// [`Visit::visit`] with the testbed's type.
pub trait Visit {
    /// The result.
    type Out;
    /// Do it with testbed `T`.
    fn visit<T: Testbed>(self) -> Self::Out;
}

/// Register the testbeds: one line each, `Name => path::Type`.
macro_rules! testbeds {
    ($($(#[$doc:meta])* $name:ident => $ty:ty),* $(,)?) => {
        /// The testbeds a team or an experiment can run (the registration point).
        #[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
        #[serde(rename_all = "lowercase")]
        pub enum TestbedName {
            $($(#[$doc])* $name,)*
        }

        impl TestbedName {
            /// Call `v` with this testbed's type.
            pub fn visit<V: Visit>(self, v: V) -> V::Out {
                match self {
                    $(Self::$name => v.visit::<$ty>(),)*
                }
            }

            /// Every registered testbed.
            pub const ALL: &'static [TestbedName] = &[$(Self::$name),*];
        }
    };
}

testbeds! {
    /// Cooperative RockSample (Sec. 8.1).
    Rocksample => rocksample::RockSample,
    /// Foraging, binary variant (Sec. 8.2).
    Foraging => foraging::ForagingBinary,
    /// Foraging, Dirichlet variant (Sec. 8.2).
    ForagingDirichlet => foraging::ForagingDirichlet,
    /// Field monitoring with Gaussian beliefs (Sec. 8.3).
    Monitoring => monitoring::Monitoring,
}

impl TestbedName {
    /// The testbed's name on the command line.
    pub fn name(self) -> &'static str {
        struct Name;
        impl Visit for Name {
            type Out = &'static str;
            fn visit<T: Testbed>(self) -> &'static str {
                T::NAME
            }
        }
        self.visit(Name)
    }

    /// The testbed named `name`; the error names the ones that exist.
    pub fn parse(name: &str) -> Result<Self, ConfigError> {
        Self::ALL.iter().copied().find(|t| t.name() == name).ok_or_else(|| {
            let known: Vec<&str> = Self::ALL.iter().map(|t| t.name()).collect();
            ConfigError(format!(
                "unknown testbed {name:?}: the testbeds are {}",
                known.join(", ")
            ))
        })
    }
}
