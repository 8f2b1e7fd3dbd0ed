//! The two foraging variants as [`Testbed`]s: configuration checks, family and prior,
//! schema, and the world's side of the trait.

use super::{Action, Cell, Forager, ForagingConfig, Layout, Obs, Variant, World, sigmoid};
use crate::family::{Dirichlet, FamilyKind, Finite, SparseVec};
use crate::testbed::{ConfigError, Outcome, Testbed, TestbedArgs, TestbedWorld, Timing};
use crate::wire::Schema;

/// Binary foraging (finite-class beliefs) as a [`Testbed`]: `foraging`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ForagingBinary;

/// Dirichlet foraging (Dirichlet counts) as a [`Testbed`]: `foraging-dirichlet`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ForagingDirichlet;

/// The configuration of `variant` from the command line: `--robots`, and for the binary
/// variant `--prior-logodds`; `--map` is RockSample's and is not read.
fn configure(variant: Variant, args: &TestbedArgs) -> Result<ForagingConfig, ConfigError> {
    args.refuse_monitoring("foraging")?;
    if !(2..=super::MAX_ROBOTS).contains(&args.robots) {
        return Err(ConfigError(format!(
            "--robots {}: foraging needs 2 to {} robots",
            args.robots,
            super::MAX_ROBOTS
        )));
    }
    let mut cfg = ForagingConfig::new(variant, args.robots);
    match variant {
        Variant::Binary => cfg.prior_logodds = args.prior_logodds,
        Variant::Dirichlet if args.prior_logodds != 0.0 => {
            return Err(ConfigError(format!(
                "--prior-logodds {}: the Dirichlet variant has prior counts (1, 1, 1), not log-odds",
                args.prior_logodds
            )));
        }
        Variant::Dirichlet => {}
    }
    cfg.validate(variant)?;
    Ok(cfg)
}

fn timing(cfg: &ForagingConfig) -> Timing {
    Timing {
        horizon: cfg.horizon,
        period: 1,
        discount: 1.0,
        order: crate::testbed::CommitOrder::PerEpisode,
    }
}

fn model(cfg: &ForagingConfig, seed: u64, trial: u64, robot: usize) -> Forager {
    let layout = Layout::draw(cfg, seed, trial);
    let start = layout.starts[robot];
    Forager::new(cfg, layout, start)
}

fn describe(cfg: &ForagingConfig) -> String {
    let v = match cfg.variant {
        Variant::Binary => "binary",
        Variant::Dirichlet => "Dirichlet",
    };
    format!("Foraging {v} {}x{}, {} sites", cfg.size, cfg.size, cfg.sites)
}

impl Testbed for ForagingBinary {
    const NAME: &'static str = "foraging";
    type Family = Finite;
    type Config = ForagingConfig;
    type World = World;
    type Model = Forager;
    type Action = Action;
    type Obs = Obs;
    type State = Cell;

    fn validate(cfg: &ForagingConfig) -> Result<(), ConfigError> {
        cfg.validate(Variant::Binary)
    }

    fn configure(args: &TestbedArgs) -> Result<ForagingConfig, ConfigError> {
        configure(Variant::Binary, args)
    }

    fn robots(cfg: &ForagingConfig) -> usize {
        cfg.robots
    }

    fn timing(cfg: &ForagingConfig) -> Timing {
        timing(cfg)
    }

    fn family(cfg: &ForagingConfig) -> Finite {
        Finite::binary(cfg.uncertain()).expect("a validated configuration has an uncertain site")
    }

    fn prior(cfg: &ForagingConfig) -> Vec<f64> {
        Self::family(cfg).prior_logodds(cfg.prior_logodds)
    }

    /// Availability of each site (1: not yet emptied).
    fn resources(cfg: &ForagingConfig) -> Vec<f64> {
        vec![1.0; cfg.sites]
    }

    fn schema(cfg: &ForagingConfig) -> Schema {
        let u = cfg.uncertain() as u32;
        Schema {
            family: FamilyKind::Finite,
            param_dim: u,
            contexts: 0,
            unknowns: u,
            resources: cfg.sites as u32,
            team: cfg.robots as u32,
        }
    }

    fn world(cfg: &ForagingConfig, seed: u64, trial: u64) -> World {
        World::new(cfg, seed, trial)
    }

    /// The Oracle arm's truth is not used: foraging has no Oracle model.
    fn model(cfg: &ForagingConfig, seed: u64, trial: u64, robot: usize, _oracle: Option<&World>) -> Forager {
        model(cfg, seed, trial, robot)
    }

    /// An emptied site (a negative change) is gone: availability 0, however many robots
    /// report it.
    fn apply_resource(rho: &mut [f64], change: &SparseVec) {
        for (s, v) in change.iter() {
            if v < 0.0
                && let Some(x) = rho.get_mut(s)
            {
                *x = 0.0;
            }
        }
    }

    fn describe(cfg: &ForagingConfig) -> String {
        describe(cfg)
    }

    /// The nearest of the robots targeting a site collects it (ties: the lowest id).
    fn team_value(
        models: &[&Forager],
        eta: &[f64],
        rho: &[f64],
        assignment: &[&crate::plan::Candidate<<Self::Family as crate::family::ConjugateFamily>::Plan>],
    ) -> f64 {
        Forager::team_value(models, eta, rho, assignment)
    }
}

impl Testbed for ForagingDirichlet {
    const NAME: &'static str = "foraging-dirichlet";
    type Family = Dirichlet;
    type Config = ForagingConfig;
    type World = World;
    type Model = Forager;
    type Action = Action;
    type Obs = Obs;
    type State = Cell;

    fn validate(cfg: &ForagingConfig) -> Result<(), ConfigError> {
        cfg.validate(Variant::Dirichlet)
    }

    fn configure(args: &TestbedArgs) -> Result<ForagingConfig, ConfigError> {
        configure(Variant::Dirichlet, args)
    }

    fn robots(cfg: &ForagingConfig) -> usize {
        cfg.robots
    }

    fn timing(cfg: &ForagingConfig) -> Timing {
        timing(cfg)
    }

    fn family(cfg: &ForagingConfig) -> Dirichlet {
        Dirichlet::uniform(cfg.uncertain(), 3).expect("a validated configuration has an uncertain site")
    }

    fn prior(cfg: &ForagingConfig) -> Vec<f64> {
        Self::family(cfg).prior(cfg.prior_count)
    }

    /// One claim per site (1 at every round start; only anticipated claims change it).
    fn resources(cfg: &ForagingConfig) -> Vec<f64> {
        vec![1.0; cfg.sites]
    }

    fn schema(cfg: &ForagingConfig) -> Schema {
        let u = cfg.uncertain() as u32;
        Schema {
            family: FamilyKind::Dirichlet,
            param_dim: 3 * u,
            contexts: u,
            unknowns: 0,
            resources: cfg.sites as u32,
            team: cfg.robots as u32,
        }
    }

    fn world(cfg: &ForagingConfig, seed: u64, trial: u64) -> World {
        World::new(cfg, seed, trial)
    }

    /// The Oracle arm's truth is not used: foraging has no Oracle model.
    fn model(cfg: &ForagingConfig, seed: u64, trial: u64, robot: usize, _oracle: Option<&World>) -> Forager {
        model(cfg, seed, trial, robot)
    }

    fn describe(cfg: &ForagingConfig) -> String {
        describe(cfg)
    }

    /// The nearest of the robots targeting a site collects it (ties: the lowest id).
    fn team_value(
        models: &[&Forager],
        eta: &[f64],
        rho: &[f64],
        assignment: &[&crate::plan::Candidate<<Self::Family as crate::family::ConjugateFamily>::Plan>],
    ) -> f64 {
        Forager::team_value(models, eta, rho, assignment)
    }
}

fn outcome(w: &mut World, robot: usize, t: u32, action: &Action) -> Outcome<Obs> {
    let (reward, obs) = w.step(robot, t, *action);
    Outcome { reward, obs }
}

impl TestbedWorld<ForagingBinary> for World {
    fn state(&self, robot: usize) -> Cell {
        self.position(robot)
    }

    fn is_active(&self, _robot: usize) -> bool {
        true
    }

    fn step(&mut self, robot: usize, t: u32, action: &Action) -> Outcome<Obs> {
        outcome(self, robot, t, action)
    }

    fn central(&self, keep: &dyn Fn(usize, u32) -> bool) -> Vec<f64> {
        self.central_where(keep)
    }

    /// Fraction of uncertain sites whose belief (P > 1/2) agrees with the truth; ties 1/2.
    fn belief_accuracy(&self, eta: &[f64]) -> f64 {
        let apples = &self.apples()[1..];
        eta.iter()
            .zip(apples)
            .map(|(&lo, &apple)| {
                let p = sigmoid(lo);
                if p == 0.5 {
                    0.5
                } else {
                    f64::from(u8::from((p > 0.5) == apple))
                }
            })
            .sum::<f64>()
            / apples.len() as f64
    }
}

impl TestbedWorld<ForagingDirichlet> for World {
    fn state(&self, robot: usize) -> Cell {
        self.position(robot)
    }

    fn is_active(&self, _robot: usize) -> bool {
        true
    }

    fn step(&mut self, robot: usize, t: u32, action: &Action) -> Outcome<Obs> {
        outcome(self, robot, t, action)
    }

    fn central(&self, keep: &dyn Fn(usize, u32) -> bool) -> Vec<f64> {
        self.central_where(keep)
    }

    /// One minus the mean total-variation distance between each uncertain site's
    /// posterior mean yield distribution and its true one.
    fn belief_accuracy(&self, eta: &[f64]) -> f64 {
        let theta = &self.theta()[1..];
        let tv: f64 = theta
            .iter()
            .enumerate()
            .map(|(j, th)| {
                let a = &eta[3 * j..3 * j + 3];
                let n: f64 = a.iter().sum();
                0.5 * a.iter().zip(th).map(|(x, p)| (x / n - p).abs()).sum::<f64>()
            })
            .sum();
        1.0 - tv / theta.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::Arm;
    use crate::family::DirichletPlan;
    use crate::round::run_trial;

    fn args(robots: usize) -> TestbedArgs {
        TestbedArgs {
            map: "7x8".into(),
            robots,
            prior_logodds: 0.0,
            field: None,
            truncate: None,
        }
    }

    /// Corrected fusion matches the centralized posterior (the world's own sum over its
    /// log) at 1e-12 at every synchronization, in both variants; naive fusion does not.
    #[test]
    fn corrected_fusion_matches_the_centralized_posterior() {
        for n in [2, 3, 4] {
            let cfg = ForagingBinary::configure(&args(n)).unwrap();
            let dcfg = ForagingDirichlet::configure(&args(n)).unwrap();
            for arm in ["CF-NP", "CF-CP-exact"] {
                let arm = Arm::parse(arm, None).unwrap();
                for trial in 0..6 {
                    let m = run_trial::<ForagingBinary>(&cfg, 3, trial, &arm);
                    assert!(m.fusion_error < 1e-12, "binary n={n} {}: {}", arm.name, m.fusion_error);
                    let m = run_trial::<ForagingDirichlet>(&dcfg, 3, trial, &arm);
                    assert!(
                        m.fusion_error < 1e-12,
                        "Dirichlet n={n} {}: {}",
                        arm.name,
                        m.fusion_error
                    );
                }
            }
            let naive = Arm::parse("NF-NP", None).unwrap();
            let worst = (0..6)
                .map(|t| run_trial::<ForagingDirichlet>(&dcfg, 3, t, &naive).fusion_error)
                .fold(0.0, f64::max);
            assert!(worst > 0.5, "naive fusion re-counts the prior: {worst}");
        }
    }

    #[test]
    fn configurations_follow_the_paper_and_refuse_what_does_not_apply() {
        let c = ForagingBinary::configure(&args(2)).unwrap();
        assert_eq!((c.size, c.sites, c.horizon, c.step_cost), (3, 2, 9, 0.3));
        let c = ForagingDirichlet::configure(&args(4)).unwrap();
        assert_eq!((c.size, c.sites, c.horizon, c.apple_reward), (5, 4, 15, 5.0));
        assert!(ForagingBinary::configure(&args(1)).is_err());
        let mut a = args(3);
        a.prior_logodds = -1.5;
        assert!(ForagingDirichlet::configure(&a).is_err());
        assert_eq!(ForagingBinary::configure(&a).unwrap().prior_logodds, -1.5);
        assert!(ForagingDirichlet::validate(&ForagingBinary::configure(&args(3)).unwrap()).is_err());
    }

    /// The coordinated arms see a teammate's commitment: the pragmatic channel keeps a
    /// later robot off the site an earlier one targets (binary), or claimed (Dirichlet).
    #[test]
    fn coordination_reduces_co_targeting() {
        let (mut naive, mut cp) = (0.0, 0.0);
        let cfg = ForagingBinary::configure(&args(3)).unwrap();
        let dcfg = ForagingDirichlet::configure(&args(3)).unwrap();
        let (np, cpa) = (
            Arm::parse("CF-NP", None).unwrap(),
            Arm::parse("CF-CP-exact", None).unwrap(),
        );
        for t in 0..20 {
            naive += run_trial::<ForagingBinary>(&cfg, 1, t, &np).co_sense;
            cp += run_trial::<ForagingBinary>(&cfg, 1, t, &cpa).co_sense;
            naive += run_trial::<ForagingDirichlet>(&dcfg, 1, t, &np).co_sense;
            cp += run_trial::<ForagingDirichlet>(&dcfg, 1, t, &cpa).co_sense;
        }
        assert!(cp < naive, "co-targeting: CP {cp}, NP {naive}");
    }

    /// Theorem 1(b) on recorded runs: at every round of CF-CP Dirichlet trials, the gain
    /// each robot credited to its commitment from the planned visit counts it received
    /// equals the conditional gain enumerated over the predecessors' predictive tallies
    /// (Dirichlet-multinomial), and the replayed commitments are the recorded ones.
    #[test]
    fn the_mean_count_increment_is_the_enumerated_conditional_gain() {
        use crate::family::ConjugateFamily;
        use crate::plan::sequential_commitment;
        use crate::round::run_trial_traced;
        let arm = Arm::parse("CF-CP-exact", None).unwrap();
        let plan_cfg = match arm.planning {
            crate::experiment::Planning::Coordinated(c) => c,
            crate::experiment::Planning::Naive => unreachable!(),
        };
        let mut checked = 0;
        for n in [2, 3, 4] {
            let cfg = ForagingDirichlet::configure(&args(n)).unwrap();
            let family = ForagingDirichlet::family(&cfg);
            for trial in 0..4 {
                let mut rounds = Vec::new();
                run_trial_traced::<ForagingDirichlet>(&cfg, 7, trial, &arm, &mut |r| rounds.push(r.clone()));
                let layout = Layout::draw(&cfg, 7, trial);
                let mut pos = layout.starts.clone();
                let mut eta = ForagingDirichlet::prior(&cfg);
                for r in &rounds {
                    let models: Vec<Forager> = (0..n).map(|i| Forager::new(&cfg, layout.clone(), pos[i])).collect();
                    let t0 = r.round;
                    let rollouts: Vec<_> = models
                        .iter()
                        .map(|m| move |e: &[f64], rho: &[f64]| m.dirichlet_candidates(t0, e, rho))
                        .collect();
                    let dyns: Vec<&dyn crate::plan::Rollouts<_>> =
                        rollouts.iter().map(|f| f as &dyn crate::plan::Rollouts<_>).collect();
                    let order = crate::testbed::CommitOrder::PerEpisode.order(
                        7,
                        trial,
                        r.round,
                        n,
                        &(0..n).collect::<Vec<_>>(),
                    );
                    assert_eq!(order, r.order);
                    let rho = ForagingDirichlet::resources(&cfg);
                    let plan = sequential_commitment(&family, &eta, &rho, &dyns, &order, r.round, &plan_cfg);
                    let replayed: Vec<(usize, usize)> =
                        plan.commitments.iter().map(|c| (c.robot, c.candidate.policy)).collect();
                    assert_eq!(replayed, r.commitments, "n={n} trial {trial} round {}", r.round);
                    let mut before: Vec<DirichletPlan> = Vec::new();
                    for c in &plan.commitments {
                        // Enumerate the predecessors' tallies on each context the plan visits.
                        let mut enumerated = 0.0;
                        for &(j, _) in &c.candidate.plan.visits {
                            let g: u32 = before
                                .iter()
                                .flat_map(|p| &p.visits)
                                .filter(|v| v.0 == j)
                                .map(|v| v.1)
                                .sum();
                            let column = family.column(&eta, j).to_vec();
                            for (tally, p) in Dirichlet::predictive_tallies(&column, g) {
                                let mut e = eta.clone();
                                for (m, &k) in tally.iter().enumerate() {
                                    e[family.index(j, m)] += f64::from(k);
                                }
                                enumerated += p * family.gain(&e, &DirichletPlan::single(j, 1));
                            }
                        }
                        assert!(
                            (c.gain - enumerated).abs() < 1e-15,
                            "n={n} trial {trial} round {}: {} vs {enumerated}",
                            r.round,
                            c.gain
                        );
                        before.push(c.candidate.plan.clone());
                        checked += 1;
                    }
                    for (i, _, a) in &r.actions {
                        if let Action::Move(dx, dy) = *a {
                            let k = cfg.size - 1;
                            pos[*i] = ((pos[*i].0 + dx).clamp(0, k), (pos[*i].1 + dy).clamp(0, k));
                        }
                    }
                    eta.clone_from(&r.eta[0]);
                }
            }
        }
        assert!(checked > 100, "{checked}");
    }

    /// Sequential commitment never beats the round optimum of joint enumeration over the
    /// same candidates and objective (a fraction above 1 would mean the two score
    /// assignments differently), and attains well above the 1/2 greedy bound in
    /// aggregate, in both variants at n = 2, 3, 4.
    #[test]
    fn sequential_commitment_is_within_the_round_optimum() {
        fn check<T: Testbed>(n: usize) {
            let cfg = T::configure(&args(n)).unwrap();
            let arm = Arm::parse("CF-CP-exact", None).unwrap();
            let (mut sum, mut rounds, mut traced, mut skipped) = (0.0, 0usize, 0usize, 0usize);
            for trial in 0..10 {
                let m = crate::round::run_trial_traced::<T>(&cfg, 5, trial, &arm, &mut |r| {
                    let Some(f) = r.optimum_fraction else {
                        skipped += 1;
                        return;
                    };
                    traced += 1;
                    assert!(
                        f <= 1.0 + 1e-12,
                        "{} n={n} trial {trial} round {}: {f}",
                        T::NAME,
                        r.round
                    );
                    sum += f;
                    rounds += 1;
                });
                assert_eq!(m.optimum_rounds as usize, traced);
                traced = 0;
            }
            let mean = sum / rounds as f64;
            // Unmeasured rounds are those whose optimum is 0 (every robot idle: nothing is
            // left to collect or learn), mostly late in binary episodes.
            assert!(rounds >= 30, "{} n={n}: {rounds} measured, {skipped} not", T::NAME);
            assert!(mean > 0.5, "{} n={n}: {mean}", T::NAME);
            // The naive arm is not measured.
            let naive = Arm::parse("CF-NP", None).unwrap();
            let m = run_trial::<T>(&cfg, 5, 0, &naive);
            assert_eq!(m.optimum_rounds, 0.0);
        }
        for n in [2, 3, 4] {
            check::<ForagingBinary>(n);
            check::<ForagingDirichlet>(n);
        }
    }
}
