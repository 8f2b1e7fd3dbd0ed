//! Cooperative RockSample (paper, Sec. 8.1): the world and the rover's model.
//!
//! Layout-randomized RS(k, R): a k×k grid with R rocks at distinct uniform cells,
//! qualities Bernoulli(0.5), n rovers starting on the west edge, deterministic moves,
//! sensing correct with probability `η(d) = 1/2 + 1/2 · 2^(−d/20)` at Euclidean distance
//! d, rewards +10/−10 per sample and +10 for exit, discount 0.95, horizon 100 steps,
//! synchronization every T = 5 steps. Beliefs are log-odds per rock (the finite family
//! with L = 2); the common prior is `p = 0.5` unless set otherwise.
//!
//! Rules the paper leaves open, fixed here:
//! - **Start cells**: rover i of n starts at `(0, ⌊(2i+1)k/(2n)⌋)`, spread along the west edge.
//! - **Shared cells**: any number of rovers may occupy one cell; they do not interact.
//! - **Simultaneous samples**: within a step rovers act in id order, so of two rovers
//!   sampling one rock in the same step the lower id gets its quality's reward and the
//!   other samples a consumed rock.
//! - **Consumption**: a rock can be sampled once. Sampling a rock that is already
//!   consumed earns nothing (0), and the rover then knows it is consumed (the rover's
//!   state, including what is under it, is observed). Sampling is not a reading: the
//!   belief about the rock is not updated by it; consumption is shared as a resource
//!   (Remark 2), realized at fusion.
//! - **Exit**: moving east off the grid earns +10; the rover is then inactive (no
//!   actions, readings, messages of its own, or commitment slot) for the rest of the
//!   episode; it keeps receiving and fusing the team's realized increments.
//! - **Plans and rounds**: a rollout (and the anticipated message) covers the whole
//!   policy, even where its second reading or its sample falls after the next
//!   synchronization; every rover replans at every synchronization, so a policy that
//!   is still the best is recommitted and its remaining readings are planned again.
//! - **Policies**: per rock believed unsampled, the shortest path (x first, then y), two
//!   readings of the rock en route (after ⌊D/3⌋ and ⌊2D/3⌋ of the D moves), and on
//!   arrival a sample if the rover's current posterior favors a good rock (P > 1/2) and
//!   the rock is not known to be consumed; after its terminal the rollout continues with
//!   the exit from the rock, so "rock, then exit" is compared with "exit now". The
//!   pragmatic value is computed exactly by enumerating the four outcomes of the two
//!   readings.
//! - **Between synchronizations**: a rover whose script ends before the next
//!   synchronization replans alone under its local belief (naive planning, no
//!   messages: the team cannot talk until the synchronization) and goes on; with
//!   [`RsConfig::replan_when_done`] off it idles instead.
//! - **Discounting**: the reward is discounted from the start of the episode (γ^t at
//!   step t), but a rollout scores a policy by its expected free energy from the
//!   decision step: a reward k steps ahead counts γ^k, so the epistemic term (in nats,
//!   undiscounted) keeps the same weight against the reward all episode.
//! - **Perfect readings**: at d = 0, η = 1; the world reports the truth, and the model
//!   uses accuracy `1 − 2⁻²⁰` so that the log-likelihood ratio stays finite.
//! - **Co-sense**: the (round, rock) pairs in which two or more rovers took at least one
//!   reading of the same rock during the act phase.

mod codec;
mod model;
mod rollouts;
mod testbed;

pub use codec::Obs;
pub use model::Rover;
pub use rollouts::{RoverModel, Script};
pub use testbed::RockSample;

use rand::Rng;
use rand::seq::SliceRandom;

use crate::family::FamilyKind;
use crate::rng::{ANY_ROBOT, Purpose, stream};
use crate::testbed::ConfigError;
use crate::wire::Schema;

/// Largest accuracy the model uses (keeps log-likelihood ratios finite at d = 0).
pub const ACCURACY_CAP: f64 = 1.0 - 1.0 / 1_048_576.0;

/// Largest grid side accepted (cells are `i32`; squared distances stay exact).
pub const MAX_SIZE: i32 = 1024;

/// Parameters of a RockSample instance.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RsConfig {
    /// Grid side k.
    pub size: i32,
    /// Number of rocks R.
    pub rocks: usize,
    /// Number of rovers n.
    pub robots: usize,
    /// Episode length in steps.
    pub horizon: u32,
    /// Steps between synchronizations (T).
    pub period: u32,
    /// Discount γ.
    pub discount: f64,
    /// Common prior log-odds that a rock is good (0 = p 0.5).
    pub prior_logodds: f64,
    /// Reward for sampling a good rock (and minus that for a bad one), and for exiting.
    pub reward: f64,
    /// A rover whose script ends before the next synchronization replans alone under
    /// its local belief (naive planning, no messages) instead of idling.
    pub replan_when_done: bool,
}

impl RsConfig {
    /// RS(size, rocks) with n rovers and the paper's other settings.
    pub fn new(size: i32, rocks: usize, robots: usize) -> Self {
        Self {
            size,
            rocks,
            robots,
            horizon: 100,
            period: 5,
            discount: 0.95,
            prior_logodds: 0.0,
            reward: 10.0,
            replan_when_done: true,
        }
    }

    /// Number of synchronization rounds in an episode.
    pub fn rounds(&self) -> u32 {
        self.horizon.div_ceil(self.period)
    }
}

/// A grid cell `(x, y)`; x grows eastward, the exit is east of `x = size − 1`.
pub type Cell = (i32, i32);

/// Sensor accuracy at Euclidean distance `d`: `1/2 + 1/2 · 2^(−d/20)`.
pub fn sensor_accuracy(d: f64) -> f64 {
    0.5 + 0.5 * (-d / 20.0).exp2()
}

/// The accuracy the rover's model uses for a reading at distance `d`.
pub fn model_accuracy(d: f64) -> f64 {
    sensor_accuracy(d).min(ACCURACY_CAP)
}

/// Euclidean distance between two cells.
pub fn distance(a: Cell, b: Cell) -> f64 {
    (((a.0 - b.0).pow(2) + (a.1 - b.1).pow(2)) as f64).sqrt()
}

/// The rock positions and start cells of one trial; known to every rover.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Rock cells.
    pub rocks: Vec<Cell>,
    /// Start cells of the rovers.
    pub starts: Vec<Cell>,
}

impl Layout {
    /// The layout of trial `trial` under `seed`: rocks at distinct uniform cells.
    pub fn draw(cfg: &RsConfig, seed: u64, trial: u64) -> Self {
        let mut rng = stream(seed, trial, ANY_ROBOT, 0, Purpose::Environment);
        let mut cells: Vec<Cell> = (0..cfg.size).flat_map(|x| (0..cfg.size).map(move |y| (x, y))).collect();
        cells.shuffle(&mut rng);
        let rocks = cells[..cfg.rocks].to_vec();
        let n = cfg.robots as i32;
        let starts = (0..n)
            .map(|i| {
                (
                    0,
                    ((2 * i64::from(i) + 1) * i64::from(cfg.size) / (2 * i64::from(n))) as i32,
                )
            })
            .collect();
        Self { rocks, starts }
    }
}

/// One rover action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Move one cell; `(dx, dy)` with one nonzero unit component.
    Move(i32, i32),
    /// Read the quality of a rock.
    Sense(usize),
    /// Sample the rock under the rover.
    Sample,
    /// Do nothing.
    Idle,
}

/// What the world returns for one action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResult {
    /// Undiscounted reward.
    pub reward: f64,
    /// For `Sense`: the rock and whether the reading reported it good.
    pub reading: Option<(usize, bool)>,
    /// For `Sample`: the rock sampled.
    pub sampled: Option<usize>,
    /// The rover left the grid.
    pub exited: bool,
}

/// One reading in the world's data log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoggedReading {
    /// Step at which it was taken.
    pub t: u32,
    /// Rover that took it.
    pub robot: usize,
    /// Rock read.
    pub rock: usize,
    /// Reported good.
    pub good: bool,
    /// Euclidean distance at the time.
    pub distance: f64,
}

/// The world: owns the truth, the rovers' positions, consumption, and the data log.
#[derive(Debug, Clone)]
pub struct World {
    cfg: RsConfig,
    seed: u64,
    trial: u64,
    rocks: Vec<Cell>,
    good: Vec<bool>,
    consumed: Vec<bool>,
    pos: Vec<Cell>,
    exited: Vec<bool>,
    log: Vec<LoggedReading>,
}

impl World {
    /// The world of trial `trial` under `seed` (layout and qualities from the
    /// environment stream, so every arm of a trial sees the same world).
    pub fn new(cfg: &RsConfig, seed: u64, trial: u64) -> Self {
        let layout = Layout::draw(cfg, seed, trial);
        let mut rng = stream(seed, trial, ANY_ROBOT, 1, Purpose::Environment);
        let good = (0..cfg.rocks).map(|_| rng.random::<bool>()).collect();
        Self {
            cfg: *cfg,
            seed,
            trial,
            rocks: layout.rocks,
            good,
            consumed: vec![false; cfg.rocks],
            pos: layout.starts,
            exited: vec![false; cfg.robots],
            log: Vec::new(),
        }
    }

    /// The true qualities (for the Oracle arm and for metrics only).
    pub fn truth(&self) -> &[bool] {
        &self.good
    }

    /// The readings the team has taken so far.
    pub fn log(&self) -> &[LoggedReading] {
        &self.log
    }

    /// Rover `robot`'s cell (observed state).
    pub fn position(&self, robot: usize) -> Cell {
        self.pos[robot]
    }

    /// Whether rover `robot` has exited.
    pub fn has_exited(&self, robot: usize) -> bool {
        self.exited[robot]
    }

    /// Execute `action` of rover `robot` at step `t`. Observation noise comes from the
    /// stream of (seed, trial, robot, t), so arms that take the same reading at the
    /// same step see the same outcome.
    pub fn step(&mut self, robot: usize, t: u32, action: Action) -> StepResult {
        let mut out = StepResult {
            reward: 0.0,
            reading: None,
            sampled: None,
            exited: false,
        };
        if self.exited[robot] {
            return out;
        }
        match action {
            Action::Idle => {}
            Action::Move(dx, dy) => {
                let (x, y) = self.pos[robot];
                let (nx, ny) = (x + dx, (y + dy).clamp(0, self.cfg.size - 1));
                if nx >= self.cfg.size {
                    self.exited[robot] = true;
                    out.exited = true;
                    out.reward = self.cfg.reward;
                } else {
                    self.pos[robot] = (nx.max(0), ny);
                }
            }
            Action::Sense(rock) => {
                let d = distance(self.pos[robot], self.rocks[rock]);
                let u: f64 = stream(self.seed, self.trial, robot as u32, t, Purpose::Observation).random();
                let correct = u < sensor_accuracy(d);
                let good = self.good[rock] == correct;
                self.log.push(LoggedReading {
                    t,
                    robot,
                    rock,
                    good,
                    distance: d,
                });
                out.reading = Some((rock, good));
            }
            Action::Sample => {
                if let Some(rock) = self.rocks.iter().position(|&c| c == self.pos[robot]) {
                    out.sampled = Some(rock);
                    out.reward = match (self.consumed[rock], self.good[rock]) {
                        (true, _) => 0.0,
                        (false, true) => self.cfg.reward,
                        (false, false) => -self.cfg.reward,
                    };
                    self.consumed[rock] = true;
                }
            }
        }
        out
    }
}

/// The centralized posterior log-odds over the readings of `log` that `keep` accepts,
/// given the rover and the round (within the episode) each was taken in: the prior plus
/// each reading's log-likelihood ratio, summed directly (not through the fusion code).
pub fn central_logodds_where<K: Fn(usize, u32) -> bool + ?Sized>(
    cfg: &RsConfig,
    log: &[LoggedReading],
    keep: &K,
) -> Vec<f64> {
    let mut eta = vec![cfg.prior_logodds; cfg.rocks];
    for r in log.iter().filter(|r| keep(r.robot, r.t / cfg.period)) {
        let z = model_accuracy(r.distance);
        let llr = (z / (1.0 - z)).ln();
        eta[r.rock] += if r.good { llr } else { -llr };
    }
    eta
}

/// `ln σ(x) = −ln(1 + e^{−x})`, stable for large |x|.
fn ln_sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        -(-x).exp().ln_1p()
    } else {
        x - x.exp().ln_1p()
    }
}

/// `KL(Bern(σ(x)) ‖ Bern(σ(y)))` from log-odds, stable when the probabilities saturate.
fn bernoulli_kl(x: f64, y: f64) -> f64 {
    let (p, q) = (sigmoid(x), sigmoid(-x));
    (p * (ln_sigmoid(x) - ln_sigmoid(y)) + q * (ln_sigmoid(-x) - ln_sigmoid(-y))).max(0.0)
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// `KL(q_a ‖ q_b)` for two vectors of independent log-odds.
pub fn logodds_kl(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| bernoulli_kl(x, y)).sum()
}

/// The wire schema of a RockSample team: log-odds per rock, readings per rock, one
/// resource (availability) per rock.
pub fn schema(cfg: &RsConfig) -> Schema {
    let r = cfg.rocks as u32;
    Schema {
        family: FamilyKind::Finite,
        param_dim: r,
        contexts: 0,
        unknowns: r,
        resources: r,
        team: cfg.robots as u32,
    }
}

/// Parse a map given as GRIDxROCKS (e.g. `7x8`): the grid side and the rock count.
pub fn parse_map(map: &str) -> Result<(i32, usize), ConfigError> {
    let bad = || ConfigError(format!("--map {map:?}: expected GRIDxROCKS, e.g. 7x8"));
    let (g, r) = map.split_once(['x', 'X']).ok_or_else(bad)?;
    let size: i32 = g.trim().parse().map_err(|_| bad())?;
    let rocks: usize = r.trim().parse().map_err(|_| bad())?;
    Ok((size, rocks))
}

/// Largest number of rocks (block indices are `u16`).
pub const MAX_ROCKS: usize = 4096;
