//! The rover's candidate policies and their rollouts: per rock, the shortest path with
//! two readings en route and a sample on arrival, or the exit; the pragmatic value by
//! exact enumeration of the readings' outcomes (module docs of [`super`]).

use super::{Action, Cell, RsConfig, distance, model_accuracy};
use crate::family::{FinitePlan, Reading, SparseVec};
use crate::plan::{Candidate, Rollouts};

/// The rover's model: known layout, own observed cell, and the candidate policies.
#[derive(Debug, Clone)]
pub struct RoverModel<'a> {
    /// Instance parameters.
    pub cfg: &'a RsConfig,
    /// Rock cells (known layout).
    pub rocks: &'a [Cell],
    /// The rover's cell.
    pub pos: Cell,
    /// The decision step (rollouts are discounted from it; the horizon cuts them off).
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
        // The expected free energy is evaluated from now: a reward `t` steps ahead is
        // discounted by γ^t (not γ^(t0 + t), which late in an episode would weigh the
        // epistemic term γ^−t0 more than the reward). Rewards at or past the horizon are
        // never collected.
        let disc = |t: usize| {
            let at = self.t0 as usize + t;
            if at >= self.cfg.horizon as usize {
                0.0
            } else {
                g.powi(t as i32)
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
