//! RockSample's trials (Sec. 8.1): the generic trial runner of [`crate::round`] with the
//! [`RockSample`] testbed.

use super::{Arm, TrialMetrics};
use crate::testbed::rocksample::{Action, RockSample, RsConfig};

pub use crate::round::commit_order;
pub use crate::testbed::rocksample::logodds_kl;

/// What the in-process driver did in one RockSample round.
pub type RoundTrace = crate::round::RoundTrace<Action>;

/// Run trial `trial` of `arm` under `seed` and return its metrics.
pub fn run_trial(cfg: &RsConfig, seed: u64, trial: u64, arm: &Arm) -> TrialMetrics {
    crate::round::run_trial::<RockSample>(cfg, seed, trial, arm)
}

/// [`run_trial`], calling `trace` after every round.
pub fn run_trial_traced(
    cfg: &RsConfig,
    seed: u64,
    trial: u64,
    arm: &Arm,
    trace: &mut dyn FnMut(&RoundTrace),
) -> TrialMetrics {
    crate::round::run_trial_traced::<RockSample>(cfg, seed, trial, arm, trace)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logodds_kl_matches_the_closed_form() {
        let kl = |p: f64, q: f64| p * (p / q).ln() + (1.0 - p) * ((1.0 - p) / (1.0 - q)).ln();
        let s = |x: f64| 1.0 / (1.0 + (-x).exp());
        for (x, y) in [(2.2, 6.6), (0.0, 3.0), (4.0, -4.0), (-1.5, 0.3)] {
            let got = logodds_kl(&[x], &[y]);
            assert!((got - kl(s(x), s(y))).abs() < 1e-12, "{x} {y}: {got}");
        }
        assert!((logodds_kl(&[2.2, 0.0], &[6.6, 3.0]) - kl(s(2.2), s(6.6)) - kl(0.5, s(3.0))).abs() < 1e-12);
        // Saturated beliefs stay finite.
        assert!(logodds_kl(&[3.0], &[800.0]).is_finite());
    }
}
