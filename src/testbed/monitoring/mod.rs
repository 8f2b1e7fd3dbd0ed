//! Multi-robot field monitoring (paper, Sec. 8.3 "Multi-Robot Field Monitoring" and
//! Sec. 8.3.1 "Real field"): n waypoint robots map a scalar field on the unit square
//! with a Gaussian belief over the weights of an RBF feature model (Theorem 1(a)).
//!
//! The field is `f(x) = wᵀφ(x)`, observed as `y = f(x) + ε`, `ε ~ N(0, σ²)`, σ = 0.1.
//! Each round every active robot commits to one waypoint of an 8×8 grid and travels
//! there in a straight line (one *leg*; one step of the round loop, period T = 1),
//! sampling the field once per 0.15 of travel. Fusion every round; the score of a
//! waypoint is the information gain of the leg's samples (nats) minus the travel cost;
//! the coordinated arms condition each robot's gain on the legs its predecessors
//! committed to (the anticipated mean increment, exact by Theorem 1(a)). Coordination
//! acts through the epistemic term alone: there are no consumable resources.
//!
//! Rules the paper leaves open, fixed here:
//! - **Features**: `φ_k(x) = exp(−‖x − c_k‖² / (2ℓ²))`, m = 144 centres `c_k` on the
//!   12×12 grid `((i + ½)/12, (j + ½)/12)`, feature `k = 12 j + i`; ℓ = 0.12 (synthetic).
//!   Computed as the product `exp(−dx²/2ℓ²) · exp(−dy²/2ℓ²)` of the two axes' factors:
//!   24 exponentials a point instead of 144, within a few ulp of the direct form (tested).
//! - **Synthetic prior and truth**: `w ~ N(0, λ₀⁻¹ I)` with λ₀ chosen so that the prior
//!   variance of `f`, averaged over the 40×40 test grid, is 1
//!   (`λ₀ = mean_x ‖φ(x)‖²`, 5.70 for the dense features): a field of unit
//!   variance, like the standardized Intel temperatures. The true weights are a draw
//!   from the same prior (the environment stream of the trial), with the dense features.
//! - **Intel field** ([`intel`]): the 52 mote means of the ten-minute window, positions
//!   mapped to the unit square per axis by the motes' bounding box, temperatures
//!   standardized (mean 0, variance 1 over the motes). The truth everywhere (at the
//!   samples and on the test grid) is the thin-plate spline through the 52 standardized
//!   motes; ℓ and λ₀ are fitted by the marginal likelihood of the motes under the
//!   feature model with σ = 0.1 (grid search; [`intel::fit`]).
//! - **Waypoints**: the 8×8 grid `((i + ½)/8, (j + ½)/8)`, waypoint `8 j + i`. A robot
//!   may not stay (staying costs nothing but samples nothing); it may go to any other
//!   waypoint its remaining budget reaches. The alternative (`may_stop`, `--may-stop` of
//!   the experiment) adds staying as a candidate of score 0, so a robot stops exploring
//!   once no leg's gain exceeds its travel cost; it is measured beside the default.
//! - **Samples**: at every multiple of the spacing (0.15) of the robot's cumulative
//!   travel, so the phase carries over from leg to leg; a leg shorter than the distance
//!   to the next multiple takes no sample. The world and the robot place them with the
//!   same function ([`leg_samples`]), so planned and taken locations are the same bits.
//! - **Score**: `gain − c·length` with travel-cost weight c = 1 nat per unit length.
//! - **Budget**: 4.0 of travel per robot. A leg must fit in the remaining budget; a
//!   robot whose remaining budget reaches no other waypoint has finished (so a robot
//!   ends with less than one grid spacing, 0.125, unspent). The horizon is 32 legs
//!   (4.0 / 0.125), which no robot reaches.
//! - **Starts**: distinct waypoints drawn per trial (a seeded shuffle of the 64
//!   waypoints, environment stream), the same in every arm. Distinct, because a Voronoi
//!   partition of robots at one point is degenerate. The alternative, every robot at
//!   the corner waypoint 0 (`common_start`, `--start corner` of the experiment), is
//!   measured beside it: robots that start together and plan alone move together.
//! - **Co-visits** (co-committed waypoints): the (round, waypoint) pairs that two or more
//!   robots commit to in the same round ([`crate::testbed::RobotModel::touched`] marks
//!   the committed waypoint; the generic co-sense count).
//! - **Held-out grid**: the 40×40 points `((i + ½)/40, (j + ½)/40)`; RMSE of the
//!   posterior mean `φ(x)ᵀμ` against the truth there.
//! - **Sparse increments** (`truncate` = ε > 0): every feature value below ε is set to 0
//!   (compact support of radius `ℓ √(2 ln(1/ε))`), in the robots' model and therefore
//!   in every increment they send; the truth stays dense. ε = 0 is the dense model.
//! - **Voronoi and Lawnmower** (in-process arms, [`crate::experiment::monitoring`]):
//!   exact fusion (CF). Voronoi: each waypoint belongs to the nearest active robot at the
//!   round start (ties to the lower id), and each robot plans greedily (as NP) over the
//!   reachable waypoints of its own cell, or over all reachable ones if its cell has
//!   none. Lawnmower: the 8 rows of waypoints are split into n contiguous bands (rows
//!   `[⌊8i/n⌋, ⌊8(i+1)/n⌋)` for robot i); a robot goes from its start to the first
//!   waypoint of its band and sweeps it in a serpentine (row by row, alternating
//!   direction, one waypoint per leg), reversing along the same route when done, until
//!   the next leg no longer fits the budget.

pub mod codec;
pub mod intel;
mod model;
mod testbed;
pub mod world;

pub use codec::{Obs, Sample};
pub use model::Explorer;
pub use testbed::Monitoring;
pub use world::{LoggedSample, World};

use rand::seq::SliceRandom;

use crate::rng::{ANY_ROBOT, Purpose, stream};
use crate::testbed::ConfigError;

/// Most samples one leg takes (a leg is at most √2 long and the spacing at least 0.1).
pub const MAX_SAMPLES: usize = 16;

/// Most robots (starts are distinct waypoints).
pub const MAX_ROBOTS: usize = 16;

/// Which field the robots map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum FieldKind {
    /// Seeded draws from the model class (one field per trial).
    Synthetic,
    /// The Intel Berkeley lab temperature field (the same field in every trial).
    Intel,
}

/// Parameters of a monitoring instance.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MonitoringConfig {
    /// The field.
    pub field: FieldKind,
    /// Number of robots n.
    pub robots: usize,
    /// Observation noise standard deviation σ.
    pub noise_sd: f64,
    /// Travel between two samples.
    pub spacing: f64,
    /// Travel budget per robot.
    pub budget: f64,
    /// Feature centres per side (m = side²).
    pub centres: usize,
    /// Feature lengthscale ℓ.
    pub lengthscale: f64,
    /// Prior precision λ₀ of each weight.
    pub prior_precision: f64,
    /// Waypoints per side.
    pub waypoints: usize,
    /// Held-out grid points per side.
    pub test_grid: usize,
    /// Travel-cost weight c (nats per unit length).
    pub travel_cost: f64,
    /// Feature values below this are set to 0 (0: dense features).
    pub truncate: f64,
    /// Maximum legs per robot (the horizon).
    pub max_legs: u32,
    /// Every robot starts at waypoint 0 (the corner) instead of distinct seeded waypoints.
    pub common_start: bool,
    /// A robot may stay at its waypoint (score 0: no travel, no samples), so it stops
    /// exploring when no leg's gain exceeds its travel cost.
    pub may_stop: bool,
    /// Intel field: the motes, `(x, y, standardized temperature)` in the unit square
    /// (empty for the synthetic field).
    pub motes: Vec<[f64; 3]>,
}

impl MonitoringConfig {
    /// The paper's synthetic instance with n robots.
    pub fn synthetic(robots: usize) -> Self {
        let mut cfg = Self {
            field: FieldKind::Synthetic,
            robots,
            noise_sd: 0.1,
            spacing: 0.15,
            budget: 4.0,
            centres: 12,
            lengthscale: 0.12,
            prior_precision: 1.0,
            waypoints: 8,
            test_grid: 40,
            travel_cost: 1.0,
            truncate: 0.0,
            max_legs: 32,
            common_start: false,
            may_stop: false,
            motes: Vec::new(),
        };
        cfg.prior_precision = cfg.unit_variance_precision();
        cfg
    }

    /// The Intel instance with n robots: the embedded window, ℓ and λ₀ fitted.
    pub fn intel(robots: usize) -> Result<Self, ConfigError> {
        let motes = intel::embedded().map_err(|e| ConfigError(e.to_string()))?;
        let mut cfg = Self::synthetic(robots);
        cfg.field = FieldKind::Intel;
        cfg.motes = intel::to_unit_square(&motes);
        let fit = intel::fit(&cfg);
        cfg.lengthscale = fit.lengthscale;
        cfg.prior_precision = fit.prior_precision;
        Ok(cfg)
    }

    /// Number of features m.
    pub fn features(&self) -> usize {
        self.centres * self.centres
    }

    /// Number of waypoints.
    pub fn waypoint_count(&self) -> usize {
        self.waypoints * self.waypoints
    }

    /// The position of waypoint `w`.
    pub fn waypoint(&self, w: usize) -> [f64; 2] {
        let s = self.waypoints as f64;
        [
            ((w % self.waypoints) as f64 + 0.5) / s,
            ((w / self.waypoints) as f64 + 0.5) / s,
        ]
    }

    /// The held-out grid points, row by row.
    pub fn test_points(&self) -> Vec<[f64; 2]> {
        let s = self.test_grid as f64;
        (0..self.test_grid * self.test_grid)
            .map(|k| {
                [
                    ((k % self.test_grid) as f64 + 0.5) / s,
                    ((k / self.test_grid) as f64 + 0.5) / s,
                ]
            })
            .collect()
    }

    /// The robots' feature vector at `x` (truncated below [`Self::truncate`]).
    pub fn features_at(&self, x: [f64; 2]) -> Vec<f64> {
        let mut phi = dense_features(self.centres, self.lengthscale, x);
        if self.truncate > 0.0 {
            phi.iter_mut().filter(|v| **v < self.truncate).for_each(|v| *v = 0.0);
        }
        phi
    }

    /// The dense feature vector at `x` (the truth's and the dense model's).
    pub fn dense_features_at(&self, x: [f64; 2]) -> Vec<f64> {
        dense_features(self.centres, self.lengthscale, x)
    }

    /// The precision λ₀ that gives the dense prior field unit variance on average over
    /// the test grid: `mean_x ‖φ(x)‖²`.
    pub fn unit_variance_precision(&self) -> f64 {
        let pts = self.test_points();
        pts.iter()
            .map(|&x| self.dense_features_at(x).iter().map(|v| v * v).sum::<f64>())
            .sum::<f64>()
            / pts.len() as f64
    }

    /// The start waypoints of trial `trial` under `seed`: the first n of a seeded
    /// shuffle, or waypoint 0 for every robot with [`Self::common_start`].
    pub fn starts(&self, seed: u64, trial: u64) -> Vec<usize> {
        if self.common_start {
            return vec![0; self.robots];
        }
        let mut w: Vec<usize> = (0..self.waypoint_count()).collect();
        w.shuffle(&mut stream(seed, trial, ANY_ROBOT, 0, Purpose::Environment));
        w.truncate(self.robots);
        w
    }

    /// Check the instance.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError(m));
        if !(1..=MAX_ROBOTS).contains(&self.robots) {
            return bad(format!("{} robots: monitoring takes 1 to {MAX_ROBOTS}", self.robots));
        }
        if !(2..=16).contains(&self.waypoints) || self.robots > self.waypoint_count() {
            return bad(format!(
                "{} waypoints per side for {} robots: need 2 to 16 and a start each",
                self.waypoints, self.robots
            ));
        }
        if !(1..=16).contains(&self.centres) {
            return bad(format!("{} centres per side is outside 1..=16", self.centres));
        }
        if !(2..=200).contains(&self.test_grid) {
            return bad(format!("test grid side {} is outside 2..=200", self.test_grid));
        }
        let pos = |what: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ConfigError(format!("{what} {v} is not a positive number")))
            }
        };
        pos("noise sd", self.noise_sd)?;
        pos("budget", self.budget)?;
        pos("lengthscale", self.lengthscale)?;
        pos("prior precision", self.prior_precision)?;
        if !(self.spacing >= 0.1 && self.spacing <= 10.0) {
            return bad(format!("sample spacing {} is outside [0.1, 10]", self.spacing));
        }
        if !(self.travel_cost.is_finite() && self.travel_cost >= 0.0) {
            return bad(format!(
                "travel cost {} is not a finite nonnegative number",
                self.travel_cost
            ));
        }
        if !(0.0..1.0).contains(&self.truncate) {
            return bad(format!("feature truncation {} is outside [0, 1)", self.truncate));
        }
        if !(1..=1024).contains(&self.max_legs) {
            return bad(format!("{} legs is outside 1..=1024", self.max_legs));
        }
        match self.field {
            FieldKind::Synthetic if !self.motes.is_empty() => bad("a synthetic field has no motes".into()),
            FieldKind::Intel if self.motes.len() < 3 => bad(format!(
                "the Intel field needs at least 3 motes, got {}",
                self.motes.len()
            )),
            _ => {
                if self.motes.iter().flatten().any(|v| !v.is_finite()) {
                    return bad("a mote has a non-finite coordinate or value".into());
                }
                Ok(())
            }
        }
    }
}

/// `φ_k(x) = exp(−‖x − c_k‖²/(2ℓ²))` over the `side × side` centres, as the product of
/// the factors of the two axes (`2 · side` exponentials instead of `side²`).
pub fn dense_features(side: usize, lengthscale: f64, x: [f64; 2]) -> Vec<f64> {
    let s = side as f64;
    let inv = 1.0 / (2.0 * lengthscale * lengthscale);
    let along = |c: f64| {
        move |i: usize| {
            let d = c - (i as f64 + 0.5) / s;
            (-(d * d) * inv).exp()
        }
    };
    let ex: Vec<f64> = (0..side).map(along(x[0])).collect();
    let mut out = Vec::with_capacity(side * side);
    for ey in (0..side).map(along(x[1])) {
        out.extend(ex.iter().map(|e| ey * e));
    }
    out
}

/// Euclidean distance.
pub fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The sample locations of a leg from `from` to `to` by a robot that has travelled
/// `travelled` before it: one at every multiple of `spacing` of the cumulative travel
/// in `(travelled, travelled + length]`.
pub fn leg_samples(from: [f64; 2], to: [f64; 2], travelled: f64, spacing: f64) -> Vec<[f64; 2]> {
    let len = dist(from, to);
    let mut out = Vec::new();
    if len <= 0.0 {
        return out;
    }
    let end = travelled + len;
    let mut k = (travelled / spacing).floor() + 1.0;
    while k * spacing <= end && out.len() < MAX_SAMPLES {
        let a = (k * spacing - travelled) / len;
        out.push([from[0] + a * (to[0] - from[0]), from[1] + a * (to[1] - from[1])]);
        k += 1.0;
    }
    out
}

/// The waypoints other than `at` reachable from it with `left` budget, in index order.
pub fn reachable(cfg: &MonitoringConfig, at: usize, left: f64) -> impl Iterator<Item = usize> + '_ {
    let p = cfg.waypoint(at);
    (0..cfg.waypoint_count()).filter(move |&w| w != at && dist(p, cfg.waypoint(w)) <= left)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_fall_on_multiples_of_the_spacing_across_legs() {
        // A leg of 0.4 from a fresh start: samples at 0.15 and 0.30.
        let s = leg_samples([0.0, 0.0], [0.4, 0.0], 0.0, 0.15);
        assert_eq!(s.len(), 2);
        assert!((s[0][0] - 0.15).abs() < 1e-15 && (s[1][0] - 0.30).abs() < 1e-15);
        // The next leg continues the phase: after 0.4, the next sample is at 0.45.
        let s = leg_samples([0.4, 0.0], [0.4, 0.3], 0.4, 0.15);
        assert_eq!(s.len(), 2);
        assert!((s[0][1] - 0.05).abs() < 1e-12 && (s[1][1] - 0.2).abs() < 1e-12);
        // A leg shorter than the gap to the next multiple takes none.
        assert!(leg_samples([0.0, 0.0], [0.1, 0.0], 0.0, 0.15).is_empty());
        assert!(leg_samples([0.2, 0.2], [0.2, 0.2], 0.0, 0.15).is_empty());
    }

    #[test]
    fn the_paper_instance_and_its_prior_scale() {
        let c = MonitoringConfig::synthetic(3);
        c.validate().unwrap();
        assert_eq!(
            (c.features(), c.waypoint_count(), c.test_points().len()),
            (144, 64, 1600)
        );
        assert_eq!(c.waypoint(0), [1.0 / 16.0, 1.0 / 16.0]);
        assert_eq!(c.waypoint(9), [3.0 / 16.0, 3.0 / 16.0]);
        // ‖φ‖² integrates to about m π ℓ² in the interior (less near the edges).
        assert!(c.prior_precision > 4.0 && c.prior_precision < 144.0 * std::f64::consts::PI * 0.0144);
        let st = c.starts(1, 2);
        assert_eq!(st.len(), 3);
        assert!(st[0] != st[1] && st[1] != st[2] && st[0] != st[2]);
        let mut bad = c.clone();
        bad.spacing = 0.05;
        assert!(bad.validate().is_err());
        bad = c.clone();
        bad.truncate = 1.0;
        assert!(bad.validate().is_err());
        bad = c;
        bad.motes.push([0.0, 0.0, 0.0]);
        assert!(bad.validate().is_err());
    }

    proptest::proptest! {
        /// The separable product is the RBF `exp(−‖x − c‖²/2ℓ²)` to a few ulp, in
        /// feature order `k = side · j + i`, at any point in and around the square.
        #[test]
        fn features_are_the_rbf_to_a_few_ulp(
            x in -0.2f64..1.2, y in -0.2f64..1.2, side in 1usize..16, l in 0.03f64..0.5,
        ) {
            let phi = dense_features(side, l, [x, y]);
            proptest::prop_assert_eq!(phi.len(), side * side);
            let s = side as f64;
            for j in 0..side {
                for i in 0..side {
                    let (cx, cy) = ((i as f64 + 0.5) / s, (j as f64 + 0.5) / s);
                    let d2 = (x - cx).powi(2) + (y - cy).powi(2);
                    let a = -d2 / (2.0 * l * l);
                    let want = a.exp();
                    let got = phi[side * j + i];
                    // Each form rounds its exponent's argument (relative error about
                    // |a|·ε in the result) and the product rounds once more.
                    let tol = (8.0 + 4.0 * a.abs()) * f64::EPSILON * want + 1e-300;
                    proptest::prop_assert!(
                        (got - want).abs() <= tol,
                        "feature ({}, {}): {} against {}", i, j, got, want
                    );
                }
            }
        }
    }

    #[test]
    fn truncation_zeroes_exactly_the_small_feature_values() {
        let mut c = MonitoringConfig::synthetic(3);
        c.truncate = 0.01;
        let x = [0.3, 0.7];
        let d = c.dense_features_at(x);
        let t = c.features_at(x);
        for (a, b) in d.iter().zip(&t) {
            assert_eq!(*b, if *a < 0.01 { 0.0 } else { *a });
        }
        let nz = t.iter().filter(|v| **v != 0.0).count();
        // Radius ℓ √(2 ln 100) ≈ 0.364: about π r² · 144 ≈ 60 centres in the interior.
        assert!((40..80).contains(&nz), "{nz}");
    }
}
