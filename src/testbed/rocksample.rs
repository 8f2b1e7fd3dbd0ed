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
//! - **Perfect readings**: at d = 0, η = 1; the world reports the truth, and the model
//!   uses accuracy `1 − 2⁻²⁰` so that the log-likelihood ratio stays finite.
//! - **Co-sense**: the (round, rock) pairs in which two or more rovers took at least one
//!   reading of the same rock during the act phase.

use rand::Rng;
use rand::seq::SliceRandom;

use crate::family::{FinitePlan, Reading, SparseVec};
use crate::plan::{Candidate, Rollouts};
use crate::rng::{ANY_ROBOT, Purpose, stream};

/// Largest accuracy the model uses (keeps log-likelihood ratios finite at d = 0).
pub const ACCURACY_CAP: f64 = 1.0 - 1.0 / 1_048_576.0;

/// Largest grid side accepted (cells are `i32`; squared distances stay exact).
pub const MAX_SIZE: i32 = 1024;

/// Parameters of a RockSample instance.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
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

/// The rover's model: known layout, own observed cell, and the candidate policies.
#[derive(Debug, Clone)]
pub struct RoverModel<'a> {
    /// Instance parameters.
    pub cfg: &'a RsConfig,
    /// Rock cells (known layout).
    pub rocks: &'a [Cell],
    /// The rover's cell.
    pub pos: Cell,
    /// Step at which the round starts (for discounting).
    pub t0: u32,
    /// Known qualities instead of the belief (the Oracle arm, the named exception).
    pub known: Option<&'a [bool]>,
}

/// A candidate's executable script and its planned readings.
#[derive(Debug, Clone, PartialEq)]
pub struct Script {
    /// The actions, in order; `Sample` stands for "sample if favorable".
    pub actions: Vec<Action>,
}

impl RoverModel<'_> {
    /// Policy id of the exit policy (rock policies are the rock indices).
    pub fn exit_policy(&self) -> usize {
        self.rocks.len()
    }

    /// The path (x first, then y) from the rover's cell to `target`.
    fn path(&self, target: Cell) -> Vec<(i32, i32)> {
        let (mut x, mut y) = self.pos;
        let mut moves = Vec::new();
        while x != target.0 {
            let dx = (target.0 - x).signum();
            moves.push((dx, 0));
            x += dx;
        }
        while y != target.1 {
            let dy = (target.1 - y).signum();
            moves.push((0, dy));
            y += dy;
        }
        moves
    }

    /// The script of policy `policy` from the rover's cell.
    pub fn script(&self, policy: usize) -> Script {
        if policy >= self.rocks.len() {
            let n = (self.cfg.size - self.pos.0).max(1) as usize;
            return Script {
                actions: vec![Action::Move(1, 0); n],
            };
        }
        let moves = self.path(self.rocks[policy]);
        let d = moves.len();
        let (r1, r2) = (d / 3, 2 * d / 3);
        let mut actions = Vec::with_capacity(d + 3);
        for (k, &(dx, dy)) in moves.iter().enumerate() {
            if k == r1 {
                actions.push(Action::Sense(policy));
            }
            if k == r2 {
                actions.push(Action::Sense(policy));
            }
            actions.push(Action::Move(dx, dy));
        }
        // Readings not yet placed (D < 3 puts them at the end of the path).
        while actions.iter().filter(|a| matches!(a, Action::Sense(_))).count() < 2 {
            actions.push(Action::Sense(policy));
        }
        actions.push(Action::Sample);
        Script { actions }
    }

    /// The planned readings of a rock policy, at the distances the script takes them.
    fn planned_readings(&self, rock: usize, script: &Script) -> Vec<Reading> {
        let mut cell = self.pos;
        let mut out = Vec::with_capacity(2);
        for a in &script.actions {
            match *a {
                Action::Move(dx, dy) => cell = (cell.0 + dx, cell.1 + dy),
                Action::Sense(r) => out.push(Reading {
                    unknown: r as u32,
                    accuracy: model_accuracy(distance(cell, self.rocks[rock])),
                }),
                _ => {}
            }
        }
        out
    }

    /// Probability the model assigns to rock `r` being good.
    fn p_good(&self, eta: &[f64], r: usize) -> f64 {
        match self.known {
            Some(k) => f64::from(u8::from(k[r])),
            None => 1.0 / (1.0 + (-eta[r]).exp()),
        }
    }
}

impl Rollouts<FinitePlan> for RoverModel<'_> {
    fn candidates(&self, eta: &[f64], resources: &[f64]) -> Vec<Candidate<FinitePlan>> {
        let g = self.cfg.discount;
        // Rewards at or past the horizon are never collected.
        let disc = |t: usize| {
            let at = self.t0 as usize + t;
            if at >= self.cfg.horizon as usize {
                0.0
            } else {
                g.powi(at as i32)
            }
        };
        let exit_steps = |x: i32| (self.cfg.size - x).max(1) as usize;
        let mut out = Vec::with_capacity(self.rocks.len() + 1);
        for (r, &rock) in self.rocks.iter().enumerate() {
            let avail = resources[r].clamp(0.0, 1.0);
            if avail <= 1e-12 {
                continue;
            }
            let script = self.script(r);
            let readings = self.planned_readings(r, &script);
            let p = self.p_good(eta, r);
            let t_sample = script.actions.len() - 1;
            // Exact enumeration of the two readings' outcomes.
            let (mut value, mut p_sample) = (0.0, 0.0);
            for o1 in [true, false] {
                for o2 in [true, false] {
                    let lik = |good: bool| {
                        readings
                            .iter()
                            .zip([o1, o2])
                            .map(|(rd, o)| if o == good { rd.accuracy } else { 1.0 - rd.accuracy })
                            .product::<f64>()
                    };
                    let (lg, lb) = (lik(true), lik(false));
                    let po = p * lg + (1.0 - p) * lb;
                    if po <= 0.0 {
                        continue;
                    }
                    let post = p * lg / po;
                    // Expected reward of sampling: nothing if a teammate consumed it first.
                    let sample_value = self.cfg.reward * avail * (2.0 * post - 1.0);
                    // The executed rule samples when the posterior favors a good rock.
                    if post > 0.5 {
                        value += po * sample_value;
                        p_sample += po;
                    }
                }
            }
            let total = disc(t_sample) * value + disc(t_sample + exit_steps(rock.0)) * self.cfg.reward;
            let mut c = Candidate::new(r, total, FinitePlan { readings });
            c.resource = SparseVec::from_pairs(vec![(r as u32, -avail * p_sample)]);
            if c.resource.values()[0] == 0.0 {
                c.resource = SparseVec::new();
            }
            out.push(c);
        }
        let exit = Candidate::new(
            self.exit_policy(),
            disc(exit_steps(self.pos.0) - 1) * self.cfg.reward,
            FinitePlan::default(),
        );
        out.push(exit);
        out
    }
}
