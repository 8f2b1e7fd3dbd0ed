//! RockSample as a [`Testbed`]: its configuration checks, family and prior, schema,
//! and the world's side of the trait (states, steps, the centralized posterior).

use super::{
    Action, Cell, Layout, MAX_ROCKS, MAX_SIZE, Obs, Rover, RsConfig, World, central_logodds_where, logodds_kl,
    parse_map, schema,
};
use crate::family::{Finite, SparseVec};
use crate::testbed::{ConfigError, Outcome, Testbed, TestbedArgs, TestbedWorld, Timing};
use crate::wire::Schema;

/// Cooperative RockSample as a [`Testbed`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RockSample;

impl Testbed for RockSample {
    const NAME: &'static str = "rocksample";
    type Family = Finite;
    type Config = RsConfig;
    type World = World;
    type Model = Rover;
    type Action = Action;
    type Obs = Obs;
    type State = Cell;

    fn validate(cfg: &RsConfig) -> Result<(), ConfigError> {
        let cells = i64::from(cfg.size) * i64::from(cfg.size);
        let bad = |m: String| Err(ConfigError(m));
        if !(2..=MAX_SIZE).contains(&cfg.size) {
            return bad(format!("grid side {} is outside 2..={MAX_SIZE}", cfg.size));
        }
        if cfg.rocks == 0 || cfg.rocks > MAX_ROCKS || cfg.rocks as i64 > cells {
            return bad(format!(
                "{} rocks on a {}x{} grid: need 1 to min({MAX_ROCKS}, cells)",
                cfg.rocks, cfg.size, cfg.size
            ));
        }
        if cfg.robots == 0 || cfg.robots > crate::runtime::MAX_TEAM {
            return bad(format!("{} rovers: need 1 to {}", cfg.robots, crate::runtime::MAX_TEAM));
        }
        if cfg.period == 0 || cfg.horizon == 0 || cfg.horizon > 1 << 20 {
            return bad(format!(
                "horizon {} and period {}: need a period of at least 1 and a horizon of 1 to 2^20 steps",
                cfg.horizon, cfg.period
            ));
        }
        if !(cfg.discount > 0.0 && cfg.discount <= 1.0) {
            return bad(format!("discount {} is outside (0, 1]", cfg.discount));
        }
        if !cfg.prior_logodds.is_finite() || cfg.prior_logodds.abs() > 700.0 {
            return bad(format!(
                "prior log-odds {} is not a finite number in [-700, 700]",
                cfg.prior_logodds
            ));
        }
        if !cfg.reward.is_finite() {
            return bad(format!("reward {} is not finite", cfg.reward));
        }
        Ok(())
    }

    fn configure(args: &TestbedArgs) -> Result<RsConfig, ConfigError> {
        args.refuse_monitoring(Self::NAME)?;
        if args.robots == 0 || args.robots > crate::runtime::MAX_TEAM {
            return Err(ConfigError(format!(
                "--robots {}: a team has 1 to {} robots",
                args.robots,
                crate::runtime::MAX_TEAM
            )));
        }
        if !args.prior_logodds.is_finite() || args.prior_logodds.abs() > 700.0 {
            return Err(ConfigError(format!(
                "--prior-logodds {}: must be a finite number in [-700, 700]",
                args.prior_logodds
            )));
        }
        let (size, rocks) = parse_map(&args.map)?;
        let mut cfg = RsConfig::new(size, rocks, args.robots);
        cfg.prior_logodds = args.prior_logodds;
        Self::validate(&cfg).map_err(|e| ConfigError(format!("--map {}: {e}", args.map)))?;
        Ok(cfg)
    }

    fn robots(cfg: &RsConfig) -> usize {
        cfg.robots
    }

    fn timing(cfg: &RsConfig) -> Timing {
        Timing {
            horizon: cfg.horizon,
            period: cfg.period,
            discount: cfg.discount,
            order: crate::testbed::CommitOrder::PerRound,
        }
    }

    fn family(cfg: &RsConfig) -> Finite {
        Finite::binary(cfg.rocks).expect("a validated configuration has rocks")
    }

    fn prior(cfg: &RsConfig) -> Vec<f64> {
        Self::family(cfg).prior_logodds(cfg.prior_logodds)
    }

    fn resources(cfg: &RsConfig) -> Vec<f64> {
        vec![1.0; cfg.rocks]
    }

    fn schema(cfg: &RsConfig) -> Schema {
        schema(cfg)
    }

    fn world(cfg: &RsConfig, seed: u64, trial: u64) -> World {
        World::new(cfg, seed, trial)
    }

    fn model(cfg: &RsConfig, seed: u64, trial: u64, robot: usize, oracle: Option<&World>) -> Rover {
        let layout = Layout::draw(cfg, seed, trial);
        Rover::new(
            cfg,
            &layout.rocks,
            layout.starts[robot],
            oracle.map(|w| w.truth().to_vec()),
        )
    }

    /// A consumed rock (a negative change) is gone: availability 0, however many rovers
    /// sampled it.
    fn apply_resource(rho: &mut [f64], change: &SparseVec) {
        for (r, v) in change.iter() {
            if v < 0.0
                && let Some(x) = rho.get_mut(r)
            {
                *x = 0.0;
            }
        }
    }

    fn describe(cfg: &RsConfig) -> String {
        format!("RockSample {}x{}", cfg.size, cfg.rocks)
    }

    fn kl(_cfg: &RsConfig, a: &[f64], b: &[f64]) -> f64 {
        logodds_kl(a, b)
    }
}

impl TestbedWorld<RockSample> for World {
    fn state(&self, robot: usize) -> Cell {
        self.position(robot)
    }

    fn is_active(&self, robot: usize) -> bool {
        !self.has_exited(robot)
    }

    fn step(&mut self, robot: usize, t: u32, action: &Action) -> Outcome<Obs> {
        let res = World::step(self, robot, t, *action);
        Outcome {
            reward: res.reward,
            obs: Obs {
                reading: res.reading,
                sampled: res.sampled,
                exited: res.exited,
                cell: self.position(robot),
            },
        }
    }

    fn central(&self, keep: &dyn Fn(usize, u32) -> bool) -> Vec<f64> {
        central_logodds_where(&self.cfg, &self.log, keep)
    }

    /// Fraction of rocks whose belief (P > 1/2) agrees with the truth; ties count 1/2.
    fn belief_accuracy(&self, eta: &[f64]) -> f64 {
        eta.iter()
            .zip(&self.good)
            .map(|(&lo, &good)| {
                if lo == 0.0 {
                    0.5
                } else if (lo > 0.0) == good {
                    1.0
                } else {
                    0.0
                }
            })
            .sum::<f64>()
            / self.cfg.rocks as f64
    }
}
