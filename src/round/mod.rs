//! Algorithm 1 (plan, act, fuse), written once over the [`Testbed`] trait.
//!
//! - [`Member`] is a robot's generic state: its copy of the shared natural parameter,
//!   the ledger, the resources, the fusion rule and planner settings, and its own
//!   increments of the current round. With the testbed's [`crate::testbed::RobotModel`] it forms an
//!   [`Agent`], whose phases (begin a round, plan, act, observe, realized message, fold
//!   or fuse) are what every robot runs, in-process or in its own process.
//! - [`Referee`] is the world's side: the active set, the commitment order, the steps of
//!   a round, the discounted reward and the action log.
//! - [`play_episode`] is the round loop. It drives a [`Parties`] implementation: the
//!   in-process team ([`inproc`]), where the agents are values in one address space, or
//!   the world process of a team (`runtime::world`), which reaches the robot processes
//!   through messages, the robots running the same [`Agent`] phases.

pub mod inproc;
pub mod member;

pub use inproc::{RoundTrace, run_trial, run_trial_traced};
pub use member::{Agent, Member, Realized};

use rand::seq::SliceRandom;

use crate::rng::{ANY_ROBOT, Purpose, stream};
use crate::testbed::{CommitOrder, Outcome, Testbed, TestbedWorld, Timing};

/// The commitment order of `round`: the active robots, shuffled by the round's stream
/// ([`CommitOrder::PerRound`]).
pub fn commit_order(seed: u64, trial: u64, round: u32, active: &[usize]) -> Vec<usize> {
    let mut order = active.to_vec();
    order.shuffle(&mut stream(seed, trial, ANY_ROBOT, round, Purpose::CommitOrder));
    order
}

impl CommitOrder {
    /// The commitment order of `round` among the `active` robots of a team of `robots`:
    /// per round, [`commit_order`]; per episode, one seeded permutation of the whole team
    /// (the stream of round 0) restricted to the active robots, so robots that finish or
    /// fail leave the others' relative order unchanged.
    pub fn order(self, seed: u64, trial: u64, round: u32, robots: usize, active: &[usize]) -> Vec<usize> {
        match self {
            CommitOrder::PerRound => commit_order(seed, trial, round, active),
            CommitOrder::PerEpisode => {
                let all: Vec<usize> = (0..robots).collect();
                commit_order(seed, trial, 0, &all)
                    .into_iter()
                    .filter(|i| active.contains(i))
                    .collect()
            }
        }
    }
}

/// A round as the world announces it.
#[derive(Debug, Clone, PartialEq)]
pub struct RoundInfo {
    /// The round within the episode.
    pub round: u32,
    /// Its first step.
    pub t0: u32,
    /// The robots that act in it (alive and not finished), in id order.
    pub active: Vec<usize>,
    /// The commitment order: `active`, shuffled by the round's stream.
    pub order: Vec<usize>,
}

/// The world's side of an episode: the world, the rounds and steps, the reward.
#[derive(Debug)]
pub struct Referee<T: Testbed> {
    timing: Timing,
    seed: u64,
    trial: u64,
    robots: usize,
    world: T::World,
    next_round: u32,
    reward: f64,
    last_step: Option<u32>,
    actions: Vec<Vec<(u32, T::Action)>>,
}

impl<T: Testbed> Referee<T> {
    /// The episode of trial `trial` under `seed`.
    pub fn new(cfg: &T::Config, seed: u64, trial: u64) -> Self {
        let robots = T::robots(cfg);
        Self {
            timing: T::timing(cfg),
            seed,
            trial,
            robots,
            world: T::world(cfg, seed, trial),
            next_round: 0,
            reward: 0.0,
            last_step: None,
            actions: vec![Vec::new(); robots],
        }
    }

    /// The world.
    pub fn world(&self) -> &T::World {
        &self.world
    }

    /// The next round to start (within the episode).
    pub fn next_round(&self) -> u32 {
        self.next_round
    }

    /// The trial.
    pub fn trial(&self) -> u64 {
        self.trial
    }

    /// Discounted team reward so far.
    pub fn reward(&self) -> f64 {
        self.reward
    }

    /// The step after the last one any robot acted in (0 if none did).
    pub fn steps_played(&self) -> u32 {
        self.last_step.map_or(0, |t| t + 1)
    }

    /// Every robot's (step, action) sequence so far.
    pub fn actions(&self) -> &[Vec<(u32, T::Action)>] {
        &self.actions
    }

    /// Take the action log.
    pub fn take_actions(&mut self) -> Vec<Vec<(u32, T::Action)>> {
        std::mem::replace(&mut self.actions, vec![Vec::new(); self.robots])
    }

    /// Begin the next round, with the robots for which `alive` holds: `None` when the
    /// episode is over (the horizon is reached, or no robot is left to act).
    pub fn start_round(&mut self, alive: &dyn Fn(usize) -> bool) -> Option<RoundInfo> {
        let round = self.next_round;
        if round >= self.timing.rounds() {
            return None;
        }
        let t0 = round * self.timing.period;
        let active: Vec<usize> = (0..self.robots)
            .filter(|&i| alive(i) && self.world.is_active(i))
            .collect();
        if active.is_empty() || t0 >= self.timing.horizon {
            return None;
        }
        self.next_round += 1;
        let order = self
            .timing
            .order
            .order(self.seed, self.trial, round, self.robots, &active);
        Some(RoundInfo {
            round,
            t0,
            active,
            order,
        })
    }

    /// The steps of a round.
    pub fn steps(&self, info: &RoundInfo) -> std::ops::Range<u32> {
        info.t0..(info.t0 + self.timing.period).min(self.timing.horizon)
    }

    /// The robots that act at the current step (alive and not finished), in id order.
    pub fn acting(&self, alive: &dyn Fn(usize) -> bool) -> Vec<usize> {
        (0..self.robots)
            .filter(|&i| alive(i) && self.world.is_active(i))
            .collect()
    }

    /// Execute robot `robot`'s action at step `t`: the outcome, the reward discounted
    /// from the start of the episode, the action log.
    pub fn apply(&mut self, robot: usize, t: u32, action: &T::Action) -> Outcome<T::Obs> {
        let out = self.world.step(robot, t, action);
        self.last_step = Some(t);
        self.reward += self.timing.discount.powi(t as i32) * out.reward;
        self.actions[robot].push((t, *action));
        out
    }
}

/// The robots of a team as the round loop reaches them.
pub trait Parties<T: Testbed> {
    /// Why a party failed.
    type Error;
    /// Whether robot `robot` takes part (a team may have lost one).
    fn alive(&self, robot: usize) -> bool {
        let _ = robot;
        true
    }
    /// Before a round starts (a team admits restarted robots here).
    fn prepare(&mut self, referee: &Referee<T>) -> Result<(), Self::Error> {
        let _ = referee;
        Ok(())
    }
    /// A round begins: every robot learns its state, the active ones plan (in the
    /// commitment order when they coordinate).
    fn start(&mut self, referee: &Referee<T>, info: &RoundInfo) -> Result<(), Self::Error>;
    /// The actions at step `t` of the robots `acting` (in id order): (robot, action) for
    /// each that acted, in id order (a team may lose a robot mid-step).
    fn act(&mut self, t: u32, acting: &[usize]) -> Result<Vec<(usize, T::Action)>, Self::Error>;
    /// The outcomes of those actions, in the same order.
    fn observe(&mut self, t: u32, outcomes: &[(usize, Outcome<T::Obs>)]) -> Result<(), Self::Error>;
    /// The round's act phase is over: the robots fuse.
    fn end_round(&mut self, referee: &Referee<T>, info: &RoundInfo) -> Result<(), Self::Error>;
}

/// Algorithm 1 over one episode: rounds of plan, act (the world applies a step's
/// actions in robot-id order) and fuse, until the horizon or until no robot acts.
/// Returns the number of rounds played.
pub fn play_episode<T: Testbed, P: Parties<T>>(referee: &mut Referee<T>, parties: &mut P) -> Result<u32, P::Error> {
    let mut rounds = 0;
    loop {
        parties.prepare(referee)?;
        let Some(info) = referee.start_round(&|i| parties.alive(i)) else {
            return Ok(rounds);
        };
        rounds += 1;
        parties.start(referee, &info)?;
        for t in referee.steps(&info) {
            let acting = referee.acting(&|i| parties.alive(i));
            if acting.is_empty() {
                break;
            }
            let actions = parties.act(t, &acting)?;
            let outcomes: Vec<(usize, Outcome<T::Obs>)> =
                actions.iter().map(|(i, a)| (*i, referee.apply(*i, t, a))).collect();
            parties.observe(t, &outcomes)?;
        }
        parties.end_round(referee, &info)?;
    }
}
