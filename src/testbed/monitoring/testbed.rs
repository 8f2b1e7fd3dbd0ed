//! Monitoring as a [`Testbed`]: configuration, family and prior, schema, and the
//! world's side of the trait.

use super::codec::{Action, Obs, State};
use super::{Explorer, FieldKind, MonitoringConfig, World};
use crate::family::{FamilyKind, Gaussian};
use crate::testbed::{ConfigError, Outcome, Testbed, TestbedArgs, TestbedWorld, Timing};
use crate::wire::Schema;

/// Field monitoring with Gaussian beliefs as a [`Testbed`]: `monitoring`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Monitoring;

impl Testbed for Monitoring {
    const NAME: &'static str = "monitoring";
    type Family = Gaussian;
    type Config = MonitoringConfig;
    type World = World;
    type Model = Explorer;
    type Action = Action;
    type Obs = Obs;
    type State = State;

    fn validate(cfg: &MonitoringConfig) -> Result<(), ConfigError> {
        cfg.validate()
    }

    /// `--robots`, `--field` (default synthetic) and `--truncate` (default 0, dense);
    /// RockSample's `--prior-logodds` is refused.
    fn configure(args: &TestbedArgs) -> Result<MonitoringConfig, ConfigError> {
        if args.prior_logodds != 0.0 {
            return Err(ConfigError(format!(
                "--prior-logodds {}: monitoring has a Gaussian prior, not log-odds",
                args.prior_logodds
            )));
        }
        if !(1..=super::MAX_ROBOTS).contains(&args.robots) {
            return Err(ConfigError(format!(
                "--robots {}: monitoring takes 1 to {} robots",
                args.robots,
                super::MAX_ROBOTS
            )));
        }
        let mut cfg = match args.field.unwrap_or(FieldKind::Synthetic) {
            FieldKind::Synthetic => MonitoringConfig::synthetic(args.robots),
            FieldKind::Intel => MonitoringConfig::intel(args.robots)?,
        };
        if let Some(t) = args.truncate {
            cfg.truncate = t;
        }
        cfg.validate()?;
        Ok(cfg)
    }

    fn robots(cfg: &MonitoringConfig) -> usize {
        cfg.robots
    }

    /// One leg per step, one step per round, at most `max_legs` legs, no discount.
    fn timing(cfg: &MonitoringConfig) -> Timing {
        Timing {
            horizon: cfg.max_legs,
            period: 1,
            discount: 1.0,
            // One leg a round; a fresh order each round, as the paper does in RockSample.
            order: crate::testbed::CommitOrder::PerRound,
        }
    }

    fn family(cfg: &MonitoringConfig) -> Gaussian {
        Gaussian::new(cfg.features(), cfg.noise_sd).expect("a validated configuration")
    }

    /// `N(0, λ₀⁻¹ I)`.
    fn prior(cfg: &MonitoringConfig) -> Vec<f64> {
        Self::family(cfg).prior_isotropic(cfg.prior_precision)
    }

    /// No consumable resources.
    fn resources(_cfg: &MonitoringConfig) -> Vec<f64> {
        Vec::new()
    }

    fn schema(cfg: &MonitoringConfig) -> Schema {
        Schema {
            family: FamilyKind::Gaussian,
            param_dim: crate::family::ConjugateFamily::dim(&Self::family(cfg)) as u32,
            contexts: 0,
            unknowns: 0,
            resources: 0,
            team: cfg.robots as u32,
        }
    }

    fn world(cfg: &MonitoringConfig, seed: u64, trial: u64) -> World {
        World::new(cfg, seed, trial)
    }

    /// The Oracle arm's truth is not used: monitoring has no Oracle model.
    fn model(cfg: &MonitoringConfig, seed: u64, trial: u64, robot: usize, _oracle: Option<&World>) -> Explorer {
        Explorer::new(
            cfg,
            State {
                waypoint: cfg.starts(seed, trial)[robot],
                travelled: 0.0,
            },
        )
    }

    fn describe(cfg: &MonitoringConfig) -> String {
        let field = match cfg.field {
            FieldKind::Synthetic => "synthetic",
            FieldKind::Intel => "Intel",
        };
        let sparse = if cfg.truncate > 0.0 {
            format!(", features truncated below {}", cfg.truncate)
        } else {
            String::new()
        };
        format!(
            "Monitoring {field}, m = {}, l = {}, prior precision {:.3}{sparse}",
            cfg.features(),
            cfg.lengthscale,
            cfg.prior_precision
        )
    }
}

impl TestbedWorld<Monitoring> for World {
    fn state(&self, robot: usize) -> State {
        self.state_of(robot)
    }

    /// A robot acts while its budget reaches another waypoint.
    fn is_active(&self, robot: usize) -> bool {
        self.can_move(robot)
    }

    /// A leg has no reward: the task value is the map (RMSE), scored by the experiment.
    fn step(&mut self, robot: usize, t: u32, action: &Action) -> Outcome<Obs> {
        Outcome {
            reward: 0.0,
            obs: World::step(self, robot, t, *action),
        }
    }

    fn central(&self, keep: &dyn Fn(usize, u32) -> bool) -> Vec<f64> {
        self.central_where(keep)
    }

    /// The coefficient of determination of the posterior mean on the held-out grid,
    /// `1 − RMSE² / mean(f²)` (the fields have mean about 0), clipped to [0, 1].
    fn belief_accuracy(&self, eta: &[f64]) -> f64 {
        let g = self.truth_grid();
        let ms = g.iter().map(|x| x * x).sum::<f64>() / g.len() as f64;
        let r = self.rmse(eta);
        if r.is_finite() && ms > 0.0 {
            (1.0 - r * r / ms).clamp(0.0, 1.0)
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::Arm;
    use crate::round::run_trial;

    fn args() -> TestbedArgs {
        TestbedArgs {
            map: "7x8".into(),
            robots: 3,
            prior_logodds: 0.0,
            field: None,
            truncate: None,
        }
    }

    /// Exact fusion matches the centralized posterior (summed from the world's log) at
    /// every synchronization, at 1e-12 relative to its largest entry; naive fusion and
    /// covariance intersection do not.
    #[test]
    fn exact_fusion_matches_the_centralized_posterior() {
        let cfg = Monitoring::configure(&args()).unwrap();
        for arm in ["CF-NP", "CF-CP"] {
            let arm = Arm::parse(arm, None).unwrap();
            for trial in 0..3 {
                let mut worst: f64 = 0.0;
                let mut world = World::new(&cfg, 5, trial);
                let mut rounds = Vec::new();
                crate::round::run_trial_traced::<Monitoring>(&cfg, 5, trial, &arm, &mut |r| rounds.push(r.clone()));
                for r in &rounds {
                    for (i, t, a) in &r.actions {
                        World::step(&mut world, *i, *t, *a);
                    }
                    let central = world.central_from_log(&|_, _| true);
                    let scale = central.iter().fold(1.0f64, |a, b| a.max(b.abs()));
                    for eta in &r.eta {
                        let e = eta.iter().zip(&central).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                        worst = worst.max(e / scale);
                    }
                }
                assert!(worst < 1e-12, "{} trial {trial}: {worst}", arm.name);
            }
        }
        for arm in ["NF-NP", "CI-CP"] {
            let m = run_trial::<Monitoring>(&cfg, 5, 0, &Arm::parse(arm, None).unwrap());
            assert!(m.fusion_error > 1.0, "{arm}: {}", m.fusion_error);
        }
    }

    #[test]
    fn configuration_follows_the_command_line_and_refuses_what_does_not_apply() {
        let c = Monitoring::configure(&args()).unwrap();
        assert_eq!((c.robots, c.field, c.truncate), (3, FieldKind::Synthetic, 0.0));
        let mut a = args();
        a.prior_logodds = -1.5;
        assert!(Monitoring::configure(&a).is_err());
        let mut a = args();
        a.truncate = Some(1.5);
        assert!(Monitoring::configure(&a).is_err());
        let mut a = args();
        a.robots = 0;
        assert!(Monitoring::configure(&a).is_err());
    }
}
