//! The rover as a robot model: the known layout, its observed cell, the script of its
//! committed policy, and the log-likelihood-ratio increment of each reading. Its belief
//! and planner live in the generic member state ([`crate::round::Member`]).

use std::collections::VecDeque;

use super::{Action, Cell, Obs, RockSample, RoverModel, RsConfig, distance, model_accuracy};
use crate::family::{Finite, FinitePlan, Reading};
use crate::plan::{Candidate, Rollouts};
use crate::testbed::{LocalView, RobotModel};

/// One rover's model of RockSample.
#[derive(Debug, Clone)]
pub struct Rover {
    cfg: RsConfig,
    rocks: Vec<Cell>,
    /// True qualities, for the Oracle arm only.
    known: Option<Vec<bool>>,
    pos: Cell,
    exited: bool,
    script: VecDeque<Action>,
    sensed: Vec<bool>,
}

impl Rover {
    /// A rover at `start` on a map with `rocks`; `known` only for the Oracle.
    pub fn new(cfg: &RsConfig, rocks: &[Cell], start: Cell, known: Option<Vec<bool>>) -> Self {
        Self {
            cfg: *cfg,
            rocks: rocks.to_vec(),
            known,
            pos: start,
            exited: false,
            script: VecDeque::new(),
            sensed: vec![false; cfg.rocks],
        }
    }

    /// The rover's cell.
    pub fn position(&self) -> Cell {
        self.pos
    }

    fn rollouts(&self, t0: u32) -> RoverModel<'_> {
        RoverModel {
            cfg: &self.cfg,
            rocks: &self.rocks,
            pos: self.pos,
            t0,
            known: self.known.as_deref(),
        }
    }
}

impl RobotModel<RockSample> for Rover {
    fn begin_round(&mut self, _t0: u32, state: &Cell) {
        self.pos = *state;
        self.sensed.iter_mut().for_each(|s| *s = false);
        self.script.clear();
    }

    fn candidates(&self, t: u32, eta: &[f64], rho: &[f64]) -> Vec<Candidate<FinitePlan>> {
        self.rollouts(t).candidates(eta, rho)
    }

    fn adopt(&mut self, policy: usize, t: u32) {
        self.script = self.rollouts(t).script(policy).actions.into();
    }

    /// A rover whose script has ended replans alone (when the configuration says so).
    fn needs_plan(&self) -> bool {
        !self.exited && self.script.is_empty() && self.cfg.replan_when_done
    }

    /// The script's next action, with the terminal sample taken only if the current
    /// local posterior favors a good rock and the rock is not known to be consumed.
    fn next_action(&mut self, _t: u32, local: &LocalView<'_>) -> Action {
        if self.exited {
            return Action::Idle;
        }
        let action = self.script.pop_front().unwrap_or(Action::Idle);
        if action != Action::Sample {
            return action;
        }
        let favorable = self.rocks.iter().position(|&c| c == self.pos).is_some_and(|r| {
            let lo = local.eta[r]
                + local
                    .delta
                    .iter()
                    .filter(|d| d.0 as usize == r)
                    .map(|d| d.1)
                    .sum::<f64>();
            let p = match &self.known {
                Some(k) => f64::from(u8::from(k[r])),
                None => 1.0 / (1.0 + (-lo).exp()),
            };
            p > 0.5 && local.rho[r] > 0.0 && !local.used.iter().any(|u| u.0 as usize == r)
        });
        if favorable { Action::Sample } else { Action::Idle }
    }

    fn observe(&mut self, family: &Finite, obs: &Obs, delta: &mut Vec<(u32, f64)>, used: &mut Vec<(u32, f64)>) {
        self.pos = obs.cell;
        if let Some((rock, good)) = obs.reading {
            let z = model_accuracy(distance(self.pos, self.rocks[rock]));
            let inc = family.data_increment(&[(
                Reading {
                    unknown: rock as u32,
                    accuracy: z,
                },
                usize::from(good),
            )]);
            delta.extend(inc.iter().map(|(k, v)| (k as u32, v)));
            self.sensed[rock] = true;
        }
        if let Some(rock) = obs.sampled {
            used.push((rock as u32, -1.0));
        }
        if obs.exited {
            self.exited = true;
        }
    }

    fn finished(&self) -> bool {
        self.exited
    }

    fn touched(&self) -> &[bool] {
        &self.sensed
    }
}
