//! Paired experiments (paper, Sec. 8 "Design"): arms that cross fusion {NF, CF} with
//! planning {NP, CP-mean, CP-exact}, bracketed by Local (no communication) and Oracle
//! (true parameters known, pragmatic planning only). All arms of a trial share the
//! environment seed, so comparisons are paired; trials run in parallel and the result
//! does not depend on the thread count.

pub mod foraging;
pub mod monitoring;
pub mod report;
pub mod rocksample;
pub mod stats;

use crate::fusion::FusionRule;
use crate::plan::{EpistemicMode, PlanConfig};

/// How an arm plans.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum Planning {
    /// Every robot plans under the shared belief alone (NP).
    Naive,
    /// Sequential commitment with anticipated messages (CP).
    Coordinated(PlanConfig),
}

/// One arm of a paired experiment.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Arm {
    /// Label as in the paper's tables (e.g. "CF-CP-exact").
    pub name: String,
    /// Fusion rule; `None` for Local (no communication).
    pub fusion: Option<FusionRule>,
    /// Planner.
    pub planning: Planning,
    /// Plans with the true parameters (the Oracle arm).
    pub oracle: bool,
    /// Centralized joint enumeration of one candidate per robot (`FUSION-JP`), the
    /// in-process upper bound over the same policy space (Sec. 8.2); never a team arm.
    pub joint: bool,
}

/// A channel the experiments can switch off (Remark 2 ablation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
pub enum Channel {
    /// The epistemic channel (anticipated evidence).
    Epistemic,
    /// The pragmatic channel (anticipated consumption).
    Pragmatic,
}

/// Names of the eight standard arms, in the order of Table 1.
pub const STANDARD_ARMS: [&str; 8] = [
    "Local",
    "NF-NP",
    "CF-NP",
    "NF-CP-mean",
    "CF-CP-mean",
    "NF-CP-exact",
    "CF-CP-exact",
    "Oracle",
];

/// Why an arm name was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "unknown arm {0:?}: expected Local, Oracle, Oracle-NP, or FUSION-PLAN with FUSION in NF, CF, CI and PLAN in NP, CP-mean, CP-exact, JP"
)]
pub struct UnknownArm(pub String);

impl Arm {
    /// Parse an arm name such as "CF-CP-exact", "NF-NP", "CI-CP-mean", "CF-JP" (joint
    /// enumeration, in-process only), "Local", "Oracle"
    /// (true qualities known, pragmatic planning only: coordinated through the
    /// anticipated consumption, no epistemic term) or "Oracle-NP" (true qualities known,
    /// every robot planning alone); `ablate` switches one channel off in the coordinated
    /// arms (not the Oracle's).
    pub fn parse(name: &str, ablate: Option<Channel>) -> Result<Self, UnknownArm> {
        let cp = |epistemic: EpistemicMode| {
            let mut cfg = PlanConfig {
                epistemic,
                pragmatic: true,
                epistemic_weight: 1.0,
            };
            match ablate {
                Some(Channel::Epistemic) => cfg.epistemic = EpistemicMode::Off,
                Some(Channel::Pragmatic) => cfg.pragmatic = false,
                None => {}
            }
            Planning::Coordinated(cfg)
        };
        let (fusion, planning, oracle) = match name {
            "Local" => (None, Planning::Naive, false),
            // True θ known, pragmatic planning only: the teammates' anticipated
            // consumption is kept, the epistemic term is dropped.
            "Oracle" => (
                Some(FusionRule::Exact),
                Planning::Coordinated(PlanConfig {
                    epistemic: EpistemicMode::Off,
                    pragmatic: true,
                    epistemic_weight: 0.0,
                }),
                true,
            ),
            // The earlier reading: true θ known, every robot planning alone.
            "Oracle-NP" => (Some(FusionRule::Exact), Planning::Naive, true),
            _ => {
                let (f, p) = name.split_once('-').ok_or_else(|| UnknownArm(name.into()))?;
                let fusion = match f {
                    "NF" => FusionRule::Naive,
                    "CF" => FusionRule::Exact,
                    "CI" => FusionRule::CovarianceIntersection,
                    _ => return Err(UnknownArm(name.into())),
                };
                let planning = match p {
                    "NP" => Planning::Naive,
                    "CP-mean" => cp(EpistemicMode::Mean),
                    "CP-exact" | "CP" => cp(EpistemicMode::Exact),
                    "JP" => Planning::Naive,
                    _ => return Err(UnknownArm(name.into())),
                };
                (Some(fusion), planning, false)
            }
        };
        Ok(Self {
            name: name.to_string(),
            fusion,
            planning,
            oracle,
            joint: name.ends_with("-JP"),
        })
    }

    /// The naive planner's configuration: no channels; unit epistemic weight, or zero
    /// for the Oracle, which plans by the pragmatic term alone.
    pub fn naive_config(&self) -> PlanConfig {
        PlanConfig {
            epistemic: EpistemicMode::Off,
            pragmatic: false,
            epistemic_weight: if self.oracle { 0.0 } else { 1.0 },
        }
    }
}

/// The metrics of one trial of one arm.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct TrialMetrics {
    /// Trial index.
    pub trial: u64,
    /// Discounted team reward.
    pub reward: f64,
    /// Co-sense count: (round, target) pairs with readings by two or more robots.
    pub co_sense: f64,
    /// Mean over synchronizations and robots of `KL(q_robot ‖ q_central)` (nats), "the
    /// divergence of the team belief from the centralized posterior" as the paper
    /// states it (the headline).
    pub kl: f64,
    /// The same mean of the other direction, `KL(q_central ‖ q_robot)`; it grows
    /// without bound when a robot is confidently wrong where the team's data are not.
    pub kl_reverse: f64,
    /// Largest absolute difference between a robot's natural parameter and the
    /// centralized posterior's, over all synchronizations.
    pub fusion_error: f64,
    /// Fraction of targets whose belief (P > 1/2) agrees with the truth at the end,
    /// averaged over robots (ties count 1/2).
    pub belief_accuracy: f64,
    /// Steps until every robot had finished (exited) or the horizon.
    pub episode_steps: f64,
    /// Mean planning time per round (microseconds, wall clock).
    pub plan_us: f64,
    /// Number of anticipated messages sent.
    pub anticipated_msgs: f64,
    /// Mean payload bytes per anticipated message (6 bytes per f32 entry, as the paper counts).
    pub anticipated_payload: f64,
    /// Mean on-wire bytes per anticipated message (f32 blocks with headers).
    pub anticipated_wire: f64,
    /// Number of realized messages sent (evidence and consumption blocks; none for Local).
    pub realized_msgs: f64,
    /// Mean payload bytes per realized message.
    pub realized_payload: f64,
    /// Mean on-wire bytes per realized message.
    pub realized_wire: f64,
    /// Sum over the measured rounds of the fraction of the round-optimal team objective
    /// that sequential commitment attained (coordinated arms with exact fusion, where
    /// joint enumeration of the round is small enough; see `round::inproc`).
    pub optimum_fraction: f64,
    /// Number of rounds measured for `optimum_fraction`.
    pub optimum_rounds: f64,
}

/// Run `trials` paired trials of every arm with `run(trial, arm)`, in parallel over
/// trials (rayon), and return each arm's metrics in trial order. The result does not
/// depend on the thread count: every trial's randomness comes from its own streams.
/// With `progress`, a progress bar is drawn on stderr.
pub fn run_paired<F>(trials: u64, arms: &[Arm], progress: bool, run: F) -> Vec<(String, Vec<TrialMetrics>)>
where
    F: Fn(u64, &Arm) -> TrialMetrics + Sync,
{
    use rayon::prelude::*;
    let bar = if progress {
        let b = indicatif::ProgressBar::new(trials);
        b.set_style(
            indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} trials ({eta} left)")
                .expect("valid template")
                .progress_chars("=> "),
        );
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let per_trial: Vec<Vec<TrialMetrics>> = (0..trials)
        .into_par_iter()
        .map(|t| {
            let row = arms.iter().map(|a| run(t, a)).collect();
            bar.inc(1);
            row
        })
        .collect();
    bar.finish_and_clear();
    arms.iter()
        .enumerate()
        .map(|(k, a)| (a.name.clone(), per_trial.iter().map(|row| row[k].clone()).collect()))
        .collect()
}
