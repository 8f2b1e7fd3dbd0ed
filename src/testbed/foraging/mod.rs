//! Foraging (paper, Sec. 8.2 "Foraging: Dirichlet Yields and Centralized Joint
//! Planning"): robots on a k×k grid collect apples at n sites, in two variants.
//!
//! - **Binary** ([`ForagingBinary`], testbed `foraging`): one site is known to hold an
//!   apple, each other site holds one with probability 1/2; the first robot to arrive
//!   collects it (+10), no regrowth. Every step each robot reads every uncertain,
//!   not yet emptied site within Chebyshev distance 1 of its cell, with accuracy 0.9.
//!   Beliefs are log-odds per uncertain site (the finite family with L = 2); the
//!   conditional gain is the exact finite sum of Theorem 1(c); the pragmatic channel
//!   carries the anticipated emptying of the target site (Remark 2).
//! - **Dirichlet** ([`ForagingDirichlet`], testbed `foraging-dirichlet`): sites are not
//!   consumed; each step the first robot at a site harvests once and observes a yield
//!   in {0, 1, 2} apples (5 reward per apple) drawn from the site's yield distribution
//!   `θ_s ~ Dir(1, 1, 1)`. Beliefs are Dirichlet counts with prior (1, 1, 1) per
//!   uncertain site; one commitment is one planned harvest, so the anticipated message
//!   is the planned visit counts (`Epistemic::Plan(DirichletPlan)`) and the conditional
//!   gain is the mean count increment (Theorem 1(b)).
//!
//! Both: step cost 0.3 per move, horizon 3k steps, idling allowed (free), no discount.
//!
//! Rules the paper leaves open, fixed here:
//! - **Sites and grid**: n sites for n robots; k = n + 1 for n ≥ 3 and k = 3 at n = 2
//!   (k = max(3, n + 1)). At least 2 robots (one site is known; the belief needs an
//!   uncertain one).
//! - **Placement**: a seeded shuffle of all cells (environment stream of the trial):
//!   the first n cells are the sites, the next n the robots' start cells, so sites and
//!   starts are distinct cells. Site 0 is the known site.
//! - **Known site**: binary, site 0 holds an apple for sure; Dirichlet, site 0 yields 2
//!   apples at every harvest. The robots know it, so site 0 is not part of the belief:
//!   the belief's unknowns (binary) or contexts (Dirichlet) are sites 1..n, unknown
//!   (context) `s − 1` for site `s`.
//! - **Two testbeds, not one**: the [`crate::testbed::Testbed`] trait fixes one family
//!   type per testbed, so the binary (finite family) and Dirichlet variants are two
//!   registered testbeds sharing this module's world, model and codecs;
//!   `fedaif experiment foraging --variant` chooses between them.
//! - **Moves and costs**: a move is one cell east, west, north (+y) or south (−y) and
//!   costs 0.3 (a move off the grid leaves the robot where it is and still costs);
//!   staying in place (idle) is free. Any number of robots may share a cell.
//! - **Arrival, collection and ties**: within a step the world applies the robots'
//!   actions in robot-id order. Binary: a robot whose action leaves it on a site not
//!   yet emptied empties it: it collects the apple (+10) if the site held one, and
//!   either way observes whether it collected; so of two robots arriving in the same
//!   step the lowest id collects. Dirichlet: a robot whose action leaves it on a site
//!   (arriving or staying) harvests it unless a lower-id robot harvested that site in
//!   the same step; it observes its yield (a robot that finds the site already
//!   harvested this step observes nothing).
//! - **Readings** (binary): after its action each robot reads every site that is
//!   uncertain, not yet emptied and within Chebyshev distance 1 of its new cell, in
//!   site order; each reading reports the site's content correctly with probability
//!   0.9 (uniforms from the stream of (seed, trial, robot, step)). Collecting is not a
//!   reading: it does not update the belief about the site, whose emptying is shared
//!   as a resource (availability 1 → 0, Remark 2).
//! - **Yields** (Dirichlet): `θ_s` from normalized exponential draws of the trial's
//!   environment stream; the yield of a harvest from the uniform of (seed, trial,
//!   robot, step).
//! - **Rounds**: replan and fuse every step (period T = 1); every robot acts at every
//!   step. The commitment order is one seeded permutation of the team per episode
//!   ([`crate::testbed::CommitOrder::PerEpisode`]), not a fresh shuffle per round as in
//!   RockSample: with a round of one step, a fresh order lets two robots swap targets
//!   step after step (each, committing first, claims the site the other was heading
//!   to). Measured at seed 1, 300 trials, Dirichlet n = 3: CF-CP 143.6 with a fresh
//!   order per step, 206.5 with one per episode (joint enumeration 221.9).
//! - **Policies**: per site, "go to the site by the shortest path (x first, then y) and
//!   forage there", and idle (policy id n); site policy ids are the site indices.
//!   Binary: only sites not known to be emptied, reachable before the horizon. A robot
//!   passing over another site on its path empties (collects) it too; rollouts ignore
//!   that.
//! - **Rollouts** (under the anticipated belief and resources, expected value minus
//!   step costs): binary, `ρ_s · P(apple at s) · 10 − 0.3 d` for a site at Manhattan
//!   distance d (the rollout ends at the arrival), with the planned readings of the
//!   path (each cell after a move, every uncertain site with `ρ > 0` within distance
//!   1, the target excluded at the arrival cell) and the anticipated resource change
//!   `−ρ_s`; idle, 0 with one step of readings from the current cell. Dirichlet, the
//!   robot forages at the site until the horizon: `ρ_s · h · 5 · E[yield] − 0.3 d` with
//!   `h = R + 1 − max(d, 1)` harvests in the `R` remaining steps and `E[yield]` the
//!   posterior predictive mean (2 at the known site); the plan is one harvest of the
//!   site's context (uncertain sites with `ρ_s > 0`); idle is 0 with no plan.
//! - **Dirichlet occupancy** (the pragmatic channel of the Dirichlet variant): sites
//!   are not consumed, but only one robot per step harvests a site, so the resources
//!   are one claim per site (1 at every round start; no realized change), and a
//!   commitment to site s anticipates `−ρ_s` on it: a later robot in the commitment
//!   order values a claimed site at its step costs only. Without it the known good
//!   site, which is not in the belief, would draw every robot in every arm.
//! - **Co-targeting**: [`crate::testbed::RobotModel::touched`] marks the site a robot
//!   committed to in the round, so the reports' co-sense column counts the (round,
//!   site) pairs two or more robots target (co-targeting; with T = 1 a round is a step).

mod codec;
mod model;
mod testbed;
mod world;

pub use codec::Obs;
pub use model::Forager;
pub use testbed::{ForagingBinary, ForagingDirichlet};
pub use world::{LoggedObs, World};

use rand::seq::SliceRandom;

use crate::rng::{ANY_ROBOT, Purpose, stream};
use crate::testbed::ConfigError;

/// Largest team (sites are `u16` on the wire; the grid side stays small).
pub const MAX_ROBOTS: usize = crate::runtime::MAX_TEAM;

/// Most sites a robot reads in one step (the 3×3 cells around it).
pub const MAX_READINGS: usize = 9;

/// The variant of the testbed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// Consumable apples, noisy readings, finite-class beliefs.
    Binary,
    /// Renewable sites with unknown yield distributions, Dirichlet counts.
    Dirichlet,
}

/// Parameters of a foraging instance.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ForagingConfig {
    /// The variant.
    pub variant: Variant,
    /// Grid side k.
    pub size: i32,
    /// Number of sites (site 0 is the known one).
    pub sites: usize,
    /// Number of robots n.
    pub robots: usize,
    /// Episode length in steps (3k).
    pub horizon: u32,
    /// Cost of one move.
    pub step_cost: f64,
    /// Reward of one apple (10 binary, 5 Dirichlet).
    pub apple_reward: f64,
    /// Accuracy of a reading (binary).
    pub accuracy: f64,
    /// Common prior log-odds that an uncertain site holds an apple (binary; 0 is p = 1/2).
    pub prior_logodds: f64,
    /// Prior count of each yield (Dirichlet; 1 is Dir(1, 1, 1)).
    pub prior_count: f64,
}

impl ForagingConfig {
    /// The paper's instance for n robots: n sites on a max(3, n + 1) grid, horizon 3k.
    pub fn new(variant: Variant, robots: usize) -> Self {
        let size = (robots as i32 + 1).max(3);
        Self {
            variant,
            size,
            sites: robots,
            robots,
            horizon: 3 * size as u32,
            step_cost: 0.3,
            apple_reward: match variant {
                Variant::Binary => 10.0,
                Variant::Dirichlet => 5.0,
            },
            accuracy: 0.9,
            prior_logodds: 0.0,
            prior_count: 1.0,
        }
    }

    /// Number of uncertain sites (unknowns or contexts of the belief).
    pub fn uncertain(&self) -> usize {
        self.sites - 1
    }

    /// Check the instance.
    pub fn validate(&self, variant: Variant) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError(m));
        if self.variant != variant {
            return bad(format!(
                "a {:?} configuration given to the {variant:?} testbed",
                self.variant
            ));
        }
        if !(2..=MAX_ROBOTS).contains(&self.robots) {
            return bad(format!("{} robots: foraging needs 2 to {MAX_ROBOTS}", self.robots));
        }
        if !(3..=1024).contains(&self.size) {
            return bad(format!("grid side {} is outside 3..=1024", self.size));
        }
        let cells = (self.size as usize).pow(2);
        if self.sites < 2 || self.sites > u16::MAX as usize || self.sites + self.robots > cells {
            return bad(format!(
                "{} sites and {} robots on a {}x{} grid: need at least 2 sites and a cell each",
                self.sites, self.robots, self.size, self.size
            ));
        }
        if self.horizon == 0 || self.horizon > 1 << 20 {
            return bad(format!("horizon {} is outside 1..=2^20", self.horizon));
        }
        for (what, v) in [("step cost", self.step_cost), ("apple reward", self.apple_reward)] {
            if !v.is_finite() || v < 0.0 {
                return bad(format!("{what} {v} is not a finite nonnegative number"));
            }
        }
        if !(self.accuracy > 0.5 && self.accuracy < 1.0) {
            return bad(format!("reading accuracy {} is outside (1/2, 1)", self.accuracy));
        }
        if !self.prior_logodds.is_finite() || self.prior_logodds.abs() > 700.0 {
            return bad(format!("prior log-odds {} is outside [-700, 700]", self.prior_logodds));
        }
        if !(self.prior_count.is_finite() && self.prior_count > 0.0) {
            return bad(format!("prior count {} is not a positive number", self.prior_count));
        }
        Ok(())
    }
}

/// A grid cell `(x, y)`.
pub type Cell = (i32, i32);

/// One robot action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Move one cell; `(dx, dy)` with one nonzero unit component.
    Move(i32, i32),
    /// Stay in place (idle; on a site, forage there).
    Stay,
}

/// Manhattan distance (moves on the grid).
pub fn manhattan(a: Cell, b: Cell) -> i32 {
    (a.0 - b.0).abs() + (a.1 - b.1).abs()
}

/// Chebyshev distance (the reading range).
pub fn chebyshev(a: Cell, b: Cell) -> i32 {
    (a.0 - b.0).abs().max((a.1 - b.1).abs())
}

/// The first move of the shortest path from `from` to `to` (x first, then y).
pub fn step_toward(from: Cell, to: Cell) -> Action {
    if from.0 != to.0 {
        Action::Move((to.0 - from.0).signum(), 0)
    } else if from.1 != to.1 {
        Action::Move(0, (to.1 - from.1).signum())
    } else {
        Action::Stay
    }
}

/// The site cells and start cells of one trial; known to every robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Site cells; site 0 is the known one.
    pub sites: Vec<Cell>,
    /// Start cells of the robots.
    pub starts: Vec<Cell>,
}

impl Layout {
    /// The layout of trial `trial` under `seed`: a seeded shuffle of all cells, the first
    /// `sites` are the sites, the next `robots` the start cells.
    pub fn draw(cfg: &ForagingConfig, seed: u64, trial: u64) -> Self {
        let mut rng = stream(seed, trial, ANY_ROBOT, 0, Purpose::Environment);
        let mut cells: Vec<Cell> = (0..cfg.size).flat_map(|x| (0..cfg.size).map(move |y| (x, y))).collect();
        cells.shuffle(&mut rng);
        Self {
            sites: cells[..cfg.sites].to_vec(),
            starts: cells[cfg.sites..cfg.sites + cfg.robots].to_vec(),
        }
    }

    /// The site at `cell`, if any.
    pub fn site_at(&self, cell: Cell) -> Option<usize> {
        self.sites.iter().position(|&c| c == cell)
    }
}

/// `σ(x)`.
fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}
