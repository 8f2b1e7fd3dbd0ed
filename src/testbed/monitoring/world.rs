//! The monitoring world: the true field, the robots' positions and travel, the samples'
//! noise, and the data log from which it computes the centralized posterior.

use nalgebra::{DMatrix, DVector};
use rand::Rng;

use super::codec::{Action, Obs, Sample, State};
use super::intel::ThinPlateSpline;
use super::{FieldKind, MonitoringConfig, dist, leg_samples, reachable};
use crate::family::{ConjugateFamily, Gaussian};
use crate::rng::{ANY_ROBOT, Purpose, stream};

/// One sample in the world's data log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoggedSample {
    /// The robot that took it.
    pub robot: usize,
    /// The step (leg) it was taken in; with T = 1 also the round.
    pub t: u32,
    /// The sample.
    pub sample: Sample,
}

/// The true field of a trial.
#[derive(Debug, Clone, PartialEq)]
pub enum Field {
    /// `f(x) = wᵀφ(x)` with the dense features.
    Weights(Vec<f64>),
    /// The thin-plate spline through the standardized motes.
    Spline(ThinPlateSpline),
}

/// A standard normal draw (Box–Muller, one of the pair).
pub(super) fn normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = rng.random();
    let u2: f64 = rng.random();
    (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The world of one trial.
#[derive(Debug, Clone)]
pub struct World {
    cfg: MonitoringConfig,
    seed: u64,
    trial: u64,
    field: Field,
    at: Vec<usize>,
    travelled: Vec<f64>,
    log: Vec<LoggedSample>,
    /// The prior plus the increments of every logged sample, one leg at a time.
    central_all: Vec<f64>,
    /// The truth and the robots' features on the held-out grid, computed once.
    grid: std::sync::OnceLock<(Vec<f64>, DMatrix<f64>)>,
}

impl World {
    /// The world of trial `trial` under `seed`: synthetic weights from the environment
    /// stream (the same in every arm), or the Intel spline; starts from
    /// [`MonitoringConfig::starts`].
    pub fn new(cfg: &MonitoringConfig, seed: u64, trial: u64) -> Self {
        let field = match cfg.field {
            FieldKind::Synthetic => {
                let mut rng = stream(seed, trial, ANY_ROBOT, 1, Purpose::Environment);
                let sd = cfg.prior_precision.sqrt().recip();
                Field::Weights((0..cfg.features()).map(|_| sd * normal(&mut rng)).collect())
            }
            FieldKind::Intel => {
                Field::Spline(ThinPlateSpline::fit(&cfg.motes).expect("a validated Intel field has a spline"))
            }
        };
        let family = Gaussian::new(cfg.features(), cfg.noise_sd).expect("a validated configuration");
        Self {
            at: cfg.starts(seed, trial),
            travelled: vec![0.0; cfg.robots],
            central_all: family.prior_isotropic(cfg.prior_precision),
            cfg: cfg.clone(),
            seed,
            trial,
            field,
            log: Vec::new(),
            grid: std::sync::OnceLock::new(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &MonitoringConfig {
        &self.cfg
    }

    /// The true field.
    pub fn field(&self) -> &Field {
        &self.field
    }

    /// The true field at `x`.
    pub fn truth(&self, x: [f64; 2]) -> f64 {
        match &self.field {
            Field::Weights(w) => self.cfg.dense_features_at(x).iter().zip(w).map(|(a, b)| a * b).sum(),
            Field::Spline(s) => s.eval(x),
        }
    }

    /// The true field on the held-out grid.
    pub fn truth_grid(&self) -> Vec<f64> {
        self.grid().0.clone()
    }

    fn grid(&self) -> &(Vec<f64>, DMatrix<f64>) {
        self.grid.get_or_init(|| {
            let truth = self.cfg.test_points().into_iter().map(|x| self.truth(x)).collect();
            (truth, test_features(&self.cfg, false))
        })
    }

    /// Robot `robot`'s waypoint.
    pub fn waypoint_of(&self, robot: usize) -> usize {
        self.at[robot]
    }

    /// Robot `robot`'s travel so far.
    pub fn travelled(&self, robot: usize) -> f64 {
        self.travelled[robot]
    }

    /// The data log.
    pub fn log(&self) -> &[LoggedSample] {
        &self.log
    }

    /// Robot `robot`'s state.
    pub fn state_of(&self, robot: usize) -> State {
        State {
            waypoint: self.at[robot],
            travelled: self.travelled[robot],
        }
    }

    /// Whether robot `robot` can still reach another waypoint.
    pub fn can_move(&self, robot: usize) -> bool {
        reachable(&self.cfg, self.at[robot], self.cfg.budget - self.travelled[robot])
            .next()
            .is_some()
    }

    /// Execute a leg of robot `robot` at step `t`: a leg to its own waypoint, or one that
    /// does not fit the remaining budget, leaves it where it is and samples nothing.
    pub fn step(&mut self, robot: usize, t: u32, action: Action) -> Obs {
        let from = self.cfg.waypoint(self.at[robot]);
        let to = self.cfg.waypoint(action.waypoint);
        let len = dist(from, to);
        if action.waypoint == self.at[robot] || self.travelled[robot] + len > self.cfg.budget {
            return Obs::default();
        }
        let mut rng = stream(self.seed, self.trial, robot as u32, t, Purpose::Observation);
        let samples: Vec<Sample> = leg_samples(from, to, self.travelled[robot], self.cfg.spacing)
            .into_iter()
            .map(|x| Sample {
                x,
                value: self.truth(x) + self.cfg.noise_sd * normal(&mut rng),
            })
            .collect();
        self.at[robot] = action.waypoint;
        self.travelled[robot] += len;
        self.log
            .extend(samples.iter().map(|&sample| LoggedSample { robot, t, sample }));
        let data: Vec<(Vec<f64>, f64)> = samples.iter().map(|s| (self.cfg.features_at(s.x), s.value)).collect();
        let refs: Vec<(&[f64], f64)> = data.iter().map(|(p, y)| (p.as_slice(), *y)).collect();
        if !refs.is_empty() {
            let family = Gaussian::new(self.cfg.features(), self.cfg.noise_sd).expect("a validated configuration");
            family.increment(&refs).add_to(&mut self.central_all, 1.0);
        }
        Obs { samples }
    }

    /// The centralized posterior over the logged samples `keep` accepts (given the robot
    /// and the round), with the robots' features: the prior plus
    /// `(Σ φ y, Σ φ φᵀ)/σ²`, summed from the log directly (when `keep` accepts every
    /// sample, the running sum the world keeps leg by leg as it logs them).
    pub fn central_where(&self, keep: &dyn Fn(usize, u32) -> bool) -> Vec<f64> {
        if self.log.iter().all(|o| keep(o.robot, o.t)) {
            return self.central_all.clone();
        }
        self.posterior_from_log(keep, false)
    }

    /// [`Self::central_where`] summed in one pass over the log, never the running sum
    /// (for tests that check the running sum and the fusion against it).
    pub fn central_from_log(&self, keep: &dyn Fn(usize, u32) -> bool) -> Vec<f64> {
        self.posterior_from_log(keep, false)
    }

    /// The centralized posterior of every logged sample under the dense features (the
    /// reference the sparse model's gap is measured against).
    pub fn dense_central(&self) -> Vec<f64> {
        self.posterior_from_log(&|_, _| true, true)
    }

    fn posterior_from_log(&self, keep: &dyn Fn(usize, u32) -> bool, dense: bool) -> Vec<f64> {
        let family = Gaussian::new(self.cfg.features(), self.cfg.noise_sd).expect("a validated configuration");
        let mut eta = family.prior_isotropic(self.cfg.prior_precision);
        let data: Vec<(Vec<f64>, f64)> = self
            .log
            .iter()
            .filter(|o| keep(o.robot, o.t))
            .map(|o| {
                let phi = if dense {
                    self.cfg.dense_features_at(o.sample.x)
                } else {
                    self.cfg.features_at(o.sample.x)
                };
                (phi, o.sample.value)
            })
            .collect();
        let refs: Vec<(&[f64], f64)> = data.iter().map(|(p, y)| (p.as_slice(), *y)).collect();
        family.increment(&refs).add_to(&mut eta, 1.0);
        debug_assert_eq!(eta.len(), family.dim());
        eta
    }

    /// RMSE on the held-out grid of the posterior mean of `eta` (robots' features), or
    /// `NaN` if `eta` is not proper.
    pub fn rmse(&self, eta: &[f64]) -> f64 {
        let (truth, features) = self.grid();
        rmse_of(&self.cfg, features, truth, eta)
    }
}

/// The feature matrix of the held-out grid (rows: points), robots' or dense features.
pub fn test_features(cfg: &MonitoringConfig, dense: bool) -> DMatrix<f64> {
    let pts = cfg.test_points();
    let m = cfg.features();
    let mut out = DMatrix::zeros(pts.len(), m);
    for (r, &x) in pts.iter().enumerate() {
        let phi = if dense {
            cfg.dense_features_at(x)
        } else {
            cfg.features_at(x)
        };
        for (c, v) in phi.into_iter().enumerate() {
            out[(r, c)] = v;
        }
    }
    out
}

/// The posterior mean of `eta` on the grid of `features` (rows: points), or `None` if
/// `eta` is not proper.
pub fn mean_on_grid(cfg: &MonitoringConfig, features: &DMatrix<f64>, eta: &[f64]) -> Option<DVector<f64>> {
    let family = Gaussian::new(cfg.features(), cfg.noise_sd).ok()?;
    let mu = family.mean(eta)?;
    Some(features * mu)
}

/// RMSE of the posterior mean of `eta` against `truth` on the grid of `features`.
pub fn rmse_of(cfg: &MonitoringConfig, features: &DMatrix<f64>, truth: &[f64], eta: &[f64]) -> f64 {
    match mean_on_grid(cfg, features, eta) {
        Some(f) => {
            let se: f64 = f.iter().zip(truth).map(|(a, b)| (a - b).powi(2)).sum();
            (se / truth.len() as f64).sqrt()
        }
        None => f64::NAN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn legs_spend_budget_and_sample_the_truth_with_noise() {
        let cfg = MonitoringConfig::synthetic(3);
        let mut w = World::new(&cfg, 4, 0);
        let start = w.waypoint_of(0);
        // A leg to the own waypoint is no leg.
        assert_eq!(w.step(0, 0, Action { waypoint: start }), Obs::default());
        let to = (start + 4) % 64;
        let len = dist(cfg.waypoint(start), cfg.waypoint(to));
        let o = w.step(0, 0, Action { waypoint: to });
        assert_eq!(o.samples.len(), (len / 0.15).floor() as usize);
        assert_eq!(w.travelled(0), len);
        assert_eq!(w.waypoint_of(0), to);
        assert_eq!(w.log().len(), o.samples.len());
        // Noise of sd 0.1 around the truth.
        let mut sq = 0.0;
        let mut k = 0;
        let mut w2 = World::new(&cfg, 4, 0);
        for t in 0..400 {
            let o = w2.step(
                1,
                t,
                Action {
                    waypoint: w2.waypoint_of(1) ^ 4,
                },
            );
            for s in &o.samples {
                sq += (s.value - w2.truth(s.x)).powi(2);
                k += 1;
            }
            w2.travelled[1] = 0.0;
        }
        let sd = (sq / f64::from(k)).sqrt();
        assert!((sd - 0.1).abs() < 0.01, "{sd} over {k}");
        // A leg past the budget is refused.
        w.travelled[0] = cfg.budget - 0.01;
        assert!(w.step(0, 1, Action { waypoint: start }).samples.is_empty());
        assert!(!w.can_move(0));
    }

    #[test]
    fn the_running_central_sum_is_the_sum_over_the_log() {
        let cfg = MonitoringConfig::synthetic(3);
        let mut w = World::new(&cfg, 9, 1);
        for t in 0..6 {
            for i in 0..3 {
                let to = (w.waypoint_of(i) + 19 + 7 * i) % 64;
                w.step(i, t, Action { waypoint: to });
            }
        }
        assert!(w.log().len() > 20);
        let (a, b) = (w.central_where(&|_, _| true), w.central_from_log(&|_, _| true));
        let scale = b.iter().fold(1.0f64, |m, x| m.max(x.abs()));
        let err = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        assert!(err <= 1e-13 * scale, "{err}");
        // A subset is summed from the log.
        let keep = |r: usize, t: u32| r != 1 || t < 3;
        assert_eq!(w.central_where(&keep), w.central_from_log(&keep));
        assert_ne!(w.central_where(&keep), a);
    }

    #[test]
    fn synthetic_fields_have_about_unit_variance() {
        let cfg = MonitoringConfig::synthetic(3);
        let mut v = 0.0;
        for trial in 0..40 {
            let g = World::new(&cfg, 1, trial).truth_grid();
            v += g.iter().map(|x| x * x).sum::<f64>() / g.len() as f64;
        }
        let v = v / 40.0;
        assert!((0.6..1.4).contains(&v), "{v}");
    }

    #[test]
    fn the_prior_mean_scores_the_truth_rms() {
        let cfg = MonitoringConfig::synthetic(3);
        let w = World::new(&cfg, 2, 5);
        let g = w.truth_grid();
        let rms = (g.iter().map(|x| x * x).sum::<f64>() / g.len() as f64).sqrt();
        let family = Gaussian::new(144, 0.1).unwrap();
        assert!((w.rmse(&family.prior_isotropic(cfg.prior_precision)) - rms).abs() < 1e-12);
    }
}
