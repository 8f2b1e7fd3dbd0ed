//! The forager as a robot model: the known layout, its observed cell, its target site,
//! the candidate policies with their rollouts (both variants), and the evidence
//! increment of each observation. Its belief and planner live in the generic member
//! state ([`crate::round::Member`]).

use super::{
    Action, Cell, ForagingBinary, ForagingConfig, ForagingDirichlet, Layout, Obs, chebyshev, manhattan, sigmoid,
};
use crate::family::{Dirichlet, DirichletPlan, Finite, FinitePlan, Reading, SparseVec};
use crate::plan::Candidate;
use crate::testbed::{LocalView, RobotModel};

/// One robot's model of the foraging testbed.
#[derive(Debug, Clone)]
pub struct Forager {
    cfg: ForagingConfig,
    layout: Layout,
    pos: Cell,
    target: Option<usize>,
    touched: Vec<bool>,
    t0: u32,
}

impl Forager {
    /// A robot at `start` on the known `layout`.
    pub fn new(cfg: &ForagingConfig, layout: Layout, start: Cell) -> Self {
        Self {
            cfg: *cfg,
            touched: vec![false; cfg.sites],
            layout,
            pos: start,
            target: None,
            t0: 0,
        }
    }

    /// The robot's cell.
    pub fn position(&self) -> Cell {
        self.pos
    }

    /// Policy id of idling (site policies are the site indices).
    pub fn idle_policy(&self) -> usize {
        self.cfg.sites
    }

    /// The cells the shortest path (x first, then y) to `to` passes, after each move.
    fn path(&self, to: Cell) -> Vec<Cell> {
        let mut c = self.pos;
        let mut out = Vec::new();
        while c != to {
            match super::step_toward(c, to) {
                Action::Move(dx, dy) => c = (c.0 + dx, c.1 + dy),
                Action::Stay => break,
            }
            out.push(c);
        }
        out
    }

    /// Binary: the readings a robot plans at `cell`: every uncertain site believed
    /// available within Chebyshev distance 1, except one it stands on (it empties it).
    fn readings_at(&self, cell: Cell, rho: &[f64], out: &mut Vec<Reading>) {
        for (s, &site) in self.layout.sites.iter().enumerate().skip(1) {
            if rho[s] > 1e-12 && site != cell && chebyshev(cell, site) <= 1 {
                out.push(Reading::new((s - 1) as u32, self.cfg.accuracy));
            }
        }
    }

    /// Steps left in the episode from step `t`.
    fn remaining(&self, t: u32) -> i32 {
        self.cfg.horizon.saturating_sub(t) as i32
    }

    /// Binary candidates (module docs of [`super`]).
    pub fn binary_candidates(&self, t: u32, eta: &[f64], rho: &[f64]) -> Vec<Candidate<FinitePlan>> {
        let mut out = Vec::with_capacity(self.cfg.sites + 1);
        let left = self.remaining(t);
        for (s, &site) in self.layout.sites.iter().enumerate() {
            let avail = rho[s].clamp(0.0, 1.0);
            let d = manhattan(self.pos, site);
            if avail <= 1e-12 || d == 0 || d > left {
                continue;
            }
            let p = if s == 0 { 1.0 } else { sigmoid(eta[s - 1]) };
            let value = avail * p * self.cfg.apple_reward - self.cfg.step_cost * f64::from(d);
            let mut readings = Vec::new();
            for c in self.path(site) {
                self.readings_at(c, rho, &mut readings);
            }
            let mut c = Candidate::new(s, value, FinitePlan::new(readings));
            c.resource = SparseVec::from_pairs(vec![(s as u32, -avail)]);
            out.push(c);
        }
        let mut readings = Vec::new();
        self.readings_at(self.pos, rho, &mut readings);
        out.push(Candidate::new(self.idle_policy(), 0.0, FinitePlan::new(readings)));
        out
    }

    /// Dirichlet candidates (module docs of [`super`]).
    pub fn dirichlet_candidates(&self, t: u32, eta: &[f64], rho: &[f64]) -> Vec<Candidate<DirichletPlan>> {
        let mut out = Vec::with_capacity(self.cfg.sites + 1);
        let left = self.remaining(t);
        for (s, &site) in self.layout.sites.iter().enumerate() {
            let avail = rho[s].clamp(0.0, 1.0);
            let d = manhattan(self.pos, site);
            if d > left {
                continue;
            }
            let harvests = f64::from(left + 1 - d.max(1));
            let mean_yield = if s == 0 {
                2.0
            } else {
                let a = &eta[3 * (s - 1)..3 * s];
                (a[1] + 2.0 * a[2]) / a.iter().sum::<f64>()
            };
            let value = avail * harvests * self.cfg.apple_reward * mean_yield - self.cfg.step_cost * f64::from(d);
            let plan = if s > 0 && avail > 1e-12 {
                DirichletPlan::single(s - 1, 1)
            } else {
                DirichletPlan::default()
            };
            let mut c = Candidate::new(s, value, plan);
            if avail > 1e-12 {
                c.resource = SparseVec::from_pairs(vec![(s as u32, -avail)]);
            }
            out.push(c);
        }
        out.push(Candidate::new(self.idle_policy(), 0.0, DirichletPlan::default()));
        out
    }

    /// The team task value of an assignment of one candidate per robot (`models` in id
    /// order), for joint enumeration: every robot pays its moves; of the robots that
    /// target one site the nearest (ties: the lowest id) collects it (binary), or the
    /// site is harvested from the earliest arrival to the horizon (Dirichlet).
    pub fn team_value<P>(models: &[&Forager], eta: &[f64], rho: &[f64], assignment: &[&Candidate<P>]) -> f64 {
        let Some(first) = models.first() else {
            return 0.0;
        };
        let cfg = &first.cfg;
        let mut best: Vec<Option<i32>> = vec![None; cfg.sites];
        let mut cost = 0.0;
        for (m, c) in models.iter().zip(assignment) {
            if c.policy >= cfg.sites {
                continue;
            }
            let d = manhattan(m.pos, m.layout.sites[c.policy]);
            cost += cfg.step_cost * f64::from(d);
            let slot = &mut best[c.policy];
            if slot.is_none_or(|b| d < b) {
                *slot = Some(d);
            }
        }
        let left = first.remaining(first.t0);
        let mut value = -cost;
        for (s, d) in best.iter().enumerate() {
            let Some(d) = *d else { continue };
            let avail = rho[s].clamp(0.0, 1.0);
            value += match cfg.variant {
                super::Variant::Binary => {
                    let p = if s == 0 { 1.0 } else { sigmoid(eta[s - 1]) };
                    avail * p * cfg.apple_reward
                }
                super::Variant::Dirichlet => {
                    let y = if s == 0 {
                        2.0
                    } else {
                        let a = &eta[3 * (s - 1)..3 * s];
                        (a[1] + 2.0 * a[2]) / a.iter().sum::<f64>()
                    };
                    avail * f64::from(left + 1 - d.max(1)) * cfg.apple_reward * y
                }
            };
        }
        value
    }

    fn begin(&mut self, t0: u32, state: &Cell) {
        self.t0 = t0;
        self.pos = *state;
        self.target = None;
        self.touched.iter_mut().for_each(|s| *s = false);
    }

    fn adopt_policy(&mut self, policy: usize) {
        self.target = (policy < self.cfg.sites).then_some(policy);
        if let Some(s) = self.target {
            self.touched[s] = true;
        }
    }

    fn action(&self) -> Action {
        match self.target {
            Some(s) => super::step_toward(self.pos, self.layout.sites[s]),
            None => Action::Stay,
        }
    }
}

impl RobotModel<ForagingBinary> for Forager {
    fn begin_round(&mut self, t0: u32, state: &Cell) {
        self.begin(t0, state);
    }

    fn candidates(&self, t: u32, eta: &[f64], rho: &[f64]) -> Vec<Candidate<FinitePlan>> {
        self.binary_candidates(t, eta, rho)
    }

    fn adopt(&mut self, policy: usize, _t: u32) {
        self.adopt_policy(policy);
    }

    /// Every robot replans at every step (T = 1).
    fn needs_plan(&self) -> bool {
        false
    }

    fn next_action(&mut self, _t: u32, _local: &LocalView<'_>) -> Action {
        self.action()
    }

    /// Readings become log-likelihood-ratio increments; an emptied site a resource change.
    fn observe(&mut self, family: &Finite, obs: &Obs, delta: &mut Vec<(u32, f64)>, used: &mut Vec<(u32, f64)>) {
        self.pos = obs.cell;
        let data: Vec<(Reading, usize)> = obs
            .readings
            .iter()
            .map(|&(s, good)| (Reading::new((s - 1) as u32, self.cfg.accuracy), usize::from(good)))
            .collect();
        delta.extend(family.data_increment(&data).iter().map(|(k, v)| (k as u32, v)));
        if let Some((s, _)) = obs.harvest {
            used.push((s as u32, -1.0));
        }
    }

    fn finished(&self) -> bool {
        false
    }

    /// The site the robot targets this round (co-targeting counts).
    fn touched(&self) -> &[bool] {
        &self.touched
    }
}

impl RobotModel<ForagingDirichlet> for Forager {
    fn begin_round(&mut self, t0: u32, state: &Cell) {
        self.begin(t0, state);
    }

    fn candidates(&self, t: u32, eta: &[f64], rho: &[f64]) -> Vec<Candidate<DirichletPlan>> {
        self.dirichlet_candidates(t, eta, rho)
    }

    fn adopt(&mut self, policy: usize, _t: u32) {
        self.adopt_policy(policy);
    }

    /// Every robot replans at every step (T = 1).
    fn needs_plan(&self) -> bool {
        false
    }

    fn next_action(&mut self, _t: u32, _local: &LocalView<'_>) -> Action {
        self.action()
    }

    /// A harvest of an uncertain site is one count of its yield.
    fn observe(&mut self, family: &Dirichlet, obs: &Obs, delta: &mut Vec<(u32, f64)>, _used: &mut Vec<(u32, f64)>) {
        self.pos = obs.cell;
        if let Some((s, y)) = obs.harvest
            && s > 0
        {
            delta.push((family.index(s - 1, usize::from(y)) as u32, 1.0));
        }
    }

    fn finished(&self) -> bool {
        false
    }

    /// The site the robot targets this round (co-targeting counts).
    fn touched(&self) -> &[bool] {
        &self.touched
    }
}
