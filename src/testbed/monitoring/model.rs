//! The waypoint robot as a robot model: its waypoint and travel, the candidate legs
//! with their planned sample features, and the evidence increment of its samples.

use super::codec::{Action, Obs, State};
use super::{Monitoring, MonitoringConfig, dist, leg_samples, reachable};
use crate::family::{Gaussian, GaussianPlan};
use crate::plan::Candidate;
use crate::testbed::{LocalView, RobotModel};

/// One robot's model of the monitoring testbed.
#[derive(Debug, Clone)]
pub struct Explorer {
    cfg: MonitoringConfig,
    state: State,
    target: Option<usize>,
    touched: Vec<bool>,
}

impl Explorer {
    /// A robot at `state`.
    pub fn new(cfg: &MonitoringConfig, state: State) -> Self {
        Self {
            cfg: cfg.clone(),
            state,
            target: None,
            touched: vec![false; cfg.waypoint_count()],
        }
    }

    /// The robot's state (as of the round start).
    pub fn state(&self) -> State {
        self.state
    }

    /// Budget left.
    pub fn left(&self) -> f64 {
        self.cfg.budget - self.state.travelled
    }

    /// The planned sample locations of the leg to waypoint `w`.
    pub fn leg(&self, w: usize) -> Vec<[f64; 2]> {
        leg_samples(
            self.cfg.waypoint(self.state.waypoint),
            self.cfg.waypoint(w),
            self.state.travelled,
            self.cfg.spacing,
        )
    }

    /// The candidate leg to waypoint `w`: value `−c · length`, plan the features of its
    /// samples.
    pub fn candidate(&self, w: usize) -> Candidate<GaussianPlan> {
        let len = dist(self.cfg.waypoint(self.state.waypoint), self.cfg.waypoint(w));
        let features = self.leg(w).into_iter().map(|x| self.cfg.features_at(x)).collect();
        Candidate::new(w, -self.cfg.travel_cost * len, GaussianPlan::new(features))
    }

    /// Every reachable waypoint's candidate, in waypoint order, then staying when the
    /// configuration allows it; if none is reachable, the robot's own waypoint (no leg,
    /// no samples, value 0).
    pub fn all_candidates(&self) -> Vec<Candidate<GaussianPlan>> {
        let mut out: Vec<_> = reachable(&self.cfg, self.state.waypoint, self.left())
            .map(|w| self.candidate(w))
            .collect();
        if self.cfg.may_stop && !out.is_empty() {
            out.push(Candidate::new(self.state.waypoint, 0.0, GaussianPlan::default()));
        }
        if out.is_empty() {
            vec![Candidate::new(self.state.waypoint, 0.0, GaussianPlan::default())]
        } else {
            out
        }
    }
}

impl RobotModel<Monitoring> for Explorer {
    fn begin_round(&mut self, _t0: u32, state: &State) {
        self.state = *state;
        self.target = None;
        self.touched.iter_mut().for_each(|s| *s = false);
    }

    /// One candidate per reachable waypoint (the belief enters only through the gain).
    fn candidates(&self, _t: u32, _eta: &[f64], _rho: &[f64]) -> Vec<Candidate<GaussianPlan>> {
        self.all_candidates()
    }

    fn adopt(&mut self, policy: usize, _t: u32) {
        self.target = Some(policy);
        if policy != self.state.waypoint
            && let Some(t) = self.touched.get_mut(policy)
        {
            *t = true;
        }
    }

    /// One leg per round: the script never ends mid-round.
    fn needs_plan(&self) -> bool {
        false
    }

    fn next_action(&mut self, _t: u32, _local: &LocalView<'_>) -> Action {
        Action {
            waypoint: self.target.unwrap_or(self.state.waypoint),
        }
    }

    /// The samples' increment `(Σ φ y, Σ φ φᵀ)/σ²` with the robot's features.
    fn observe(&mut self, family: &Gaussian, obs: &Obs, delta: &mut Vec<(u32, f64)>, _used: &mut Vec<(u32, f64)>) {
        if let Some(w) = self.target.take() {
            let len = dist(self.cfg.waypoint(self.state.waypoint), self.cfg.waypoint(w));
            if w != self.state.waypoint && self.state.travelled + len <= self.cfg.budget {
                self.state = State {
                    waypoint: w,
                    travelled: self.state.travelled + len,
                };
            }
        }
        if obs.samples.is_empty() {
            return;
        }
        let data: Vec<(Vec<f64>, f64)> = obs
            .samples
            .iter()
            .map(|s| (self.cfg.features_at(s.x), s.value))
            .collect();
        let refs: Vec<(&[f64], f64)> = data.iter().map(|(p, y)| (p.as_slice(), *y)).collect();
        delta.extend(family.increment(&refs).iter().map(|(k, v)| (k as u32, v)));
    }

    /// Whether no other waypoint is within the remaining budget.
    fn finished(&self) -> bool {
        reachable(&self.cfg, self.state.waypoint, self.left()).next().is_none()
    }

    /// The waypoint committed to this round (co-visit counts).
    fn touched(&self) -> &[bool] {
        &self.touched
    }
}
