//! `fedaif demo`: the two corrections of the paper on small instances, printed.
//!
//! 1. Fusion (Prop. 1): three robots share Dirichlet counts over five synchronizations;
//!    naive fusion multiplies the pseudo-count, covariance intersection discounts the
//!    evidence, exact fusion matches the centralized posterior.
//! 2. Planning (Theorem 1(c)): the numbers of the paper for a binary unknown at belief
//!    1/2 read with accuracy 0.9.
//! 3. Coordination (Definition 3, Prop. 4): three robots choose sampling sites of a
//!    Gaussian field; naive planning sends all three to the same site, sequential
//!    commitment spreads them, and joint enumeration gives the round optimum.

use std::io::Write;

use rand::Rng;

use crate::family::{
    ConjugateFamily, Dirichlet, Finite, FinitePlan, Gaussian, GaussianPlan, Reading, gain_after_mean, nats_to_bits,
};
use crate::fusion::{FusionRule, IncrementId, Ledger};
use crate::plan::{
    Candidate, EpistemicMode, PlanConfig, Rollouts, joint_enumeration, naive_plan, round_objective,
    sequential_commitment,
};
use crate::rng::{ANY_ROBOT, Purpose, stream};

/// Print the demonstration to `out`.
pub fn run(out: &mut dyn Write) -> std::io::Result<()> {
    fusion(out)?;
    theorem_1c(out)?;
    coordination(out)
}

fn fusion(out: &mut dyn Write) -> std::io::Result<()> {
    writeln!(
        out,
        "1. Fusion of Dirichlet counts: 3 robots, 4 contexts x 3 outcomes, prior 1, 5 synchronizations"
    )?;
    let fam = Dirichlet::uniform(4, 3).expect("valid shape");
    let prior = fam.prior(1.0);
    let n = 3;
    let mut rng = stream(7, 0, ANY_ROBOT, 0, Purpose::Instance);
    let mut shared = [prior.clone(), prior.clone(), prior.clone()];
    let mut ledger = Ledger::new(fam.clone(), prior.clone()).expect("proper prior");
    let mut central = prior.clone();
    writeln!(
        out,
        "   sync   total count: naive        CI     exact  centralized   KL(exact‖central)  KL(naive‖central)"
    )?;
    for sync in 1..=5u32 {
        let mut incs = Vec::new();
        for robot in 0..n {
            let obs: Vec<(usize, usize)> = (0..6)
                .map(|_| (rng.random_range(0..4), rng.random_range(0..3)))
                .collect();
            let inc = fam.tally(&obs);
            inc.add_to(&mut central, 1.0);
            ledger
                .add(IncrementId::realized(robot as u16, sync), inc.clone())
                .expect("valid tally");
            incs.push(inc);
        }
        let refs: Vec<_> = incs.iter().collect();
        for (k, rule) in [FusionRule::Naive, FusionRule::CovarianceIntersection, FusionRule::Exact]
            .into_iter()
            .enumerate()
        {
            shared[k] = rule.fuse(&shared[k], n, &refs);
        }
        let total = |eta: &[f64]| eta.iter().sum::<f64>();
        writeln!(
            out,
            "   {sync:>4} {:>20.1} {:>9.1} {:>9.1} {:>12.1} {:>19.2e} {:>18.3}",
            total(&shared[0]),
            total(&shared[1]),
            total(&shared[2]),
            total(&central),
            fam.kl(ledger.eta(), &central),
            fam.kl(&shared[0], &central),
        )?;
    }
    writeln!(out)
}

fn theorem_1c(out: &mut dyn Write) -> std::io::Result<()> {
    writeln!(
        out,
        "2. Theorem 1(c): a binary unknown at belief 1/2, readings of accuracy 0.9"
    )?;
    let fam = Finite::binary(1).expect("one unknown");
    let eta = fam.prior_uniform();
    let plan = FinitePlan {
        readings: vec![Reading {
            unknown: 0,
            accuracy: 0.9,
        }],
    };
    let given = [plan.clone()];
    writeln!(
        out,
        "   gain of one reading                    {:.3} bits",
        nats_to_bits(fam.gain(&eta, &plan))
    )?;
    writeln!(
        out,
        "   second reading, after the mean increment {:.3} bits (the mean increment is {:?})",
        nats_to_bits(gain_after_mean(&fam, &eta, &plan, &given)),
        fam.mean_increment(&eta, &plan).values()
    )?;
    writeln!(
        out,
        "   second reading, exact finite sum          {:.3} bits\n",
        nats_to_bits(fam.conditional_gain(&eta, &plan, &given))
    )
}

struct Sites<'a> {
    features: &'a [Vec<f64>],
}

impl Rollouts<GaussianPlan> for Sites<'_> {
    fn candidates(&self, _eta: &[f64], _resources: &[f64]) -> Vec<Candidate<GaussianPlan>> {
        self.features
            .iter()
            .enumerate()
            .map(|(k, phi)| {
                Candidate::new(
                    k,
                    0.0,
                    GaussianPlan {
                        features: vec![phi.clone(); 3],
                    },
                )
            })
            .collect()
    }
}

fn coordination(out: &mut dyn Write) -> std::io::Result<()> {
    writeln!(
        out,
        "3. Coordination: 3 robots, 6 candidate sites on a line, RBF features (m = 8), 3 samples each"
    )?;
    let m = 8;
    let fam = Gaussian::new(m, 0.1).expect("valid model");
    let eta = fam.prior_isotropic(1.0);
    let centers: Vec<f64> = (0..m).map(|i| i as f64 / (m - 1) as f64).collect();
    // Site 2 is the most uncertain (its features have the largest norm).
    let sites = [0.1, 0.35, 0.5, 0.52, 0.65, 0.9];
    let features: Vec<Vec<f64>> = sites
        .iter()
        .map(|&x| {
            let scale = if x == 0.5 { 1.3 } else { 1.0 };
            centers
                .iter()
                .map(|c| scale * (-((x - c) / 0.15f64).powi(2)).exp())
                .collect()
        })
        .collect();
    let model = Sites { features: &features };
    let models: Vec<&dyn Rollouts<GaussianPlan>> = vec![&model, &model, &model];
    let cfg = PlanConfig {
        epistemic: EpistemicMode::Exact,
        pragmatic: false,
        epistemic_weight: 1.0,
    };
    let np = naive_plan(
        &fam,
        &eta,
        &[],
        &models,
        0,
        &PlanConfig {
            epistemic: EpistemicMode::Off,
            ..cfg
        },
    );
    let cp = sequential_commitment(&fam, &eta, &[], &models, &[0, 1, 2], 0, &cfg);
    let team = |a: &[&Candidate<GaussianPlan>]| a.iter().map(|c| c.value).sum::<f64>();
    let cands: Vec<_> = (0..3).map(|_| model.candidates(&eta, &[])).collect();
    let joint = joint_enumeration(&fam, &eta, &cands, &team, 1.0, 1_000_000).expect("small instance");
    let objective = |plan: &crate::plan::RoundPlan<GaussianPlan>| {
        let a: Vec<_> = (0..3).map(|r| &plan.of(r).expect("committed").candidate).collect();
        round_objective(&fam, &eta, &a, &team, 1.0)
    };
    let sites_of = |plan: &crate::plan::RoundPlan<GaussianPlan>| {
        (0..3)
            .map(|r| sites[plan.of(r).expect("committed").candidate.policy])
            .collect::<Vec<_>>()
    };
    writeln!(
        out,
        "   naive:      sites {:?}  joint gain {:.3} nats",
        sites_of(&np),
        objective(&np)
    )?;
    writeln!(
        out,
        "   sequential: sites {:?}  joint gain {:.3} nats",
        sites_of(&cp),
        objective(&cp)
    )?;
    writeln!(
        out,
        "   joint enumeration ({} assignments): sites {:?}  joint gain {:.3} nats",
        joint.evaluated,
        joint.choice.iter().map(|&k| sites[k]).collect::<Vec<_>>(),
        joint.objective
    )?;
    writeln!(
        out,
        "   sequential commitment attains {:.1}% of the round optimum (Prop. 4(b) guarantees at least 50%)",
        100.0 * objective(&cp) / joint.objective
    )
}
