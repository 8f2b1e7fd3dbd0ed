//! The foraging sweep of the paper's Fig. 3: both variants at several team sizes, the
//! arms naive (CF-NP, and NF-NP for the fusion error), CF-CP and centralized joint
//! enumeration (CF-JP, where a round has at most [`JOINT_DEFAULT_BOUND`] assignments),
//! each size paired over its own trials; the rows of `sweep.csv` and the figure (reward
//! per planner against n for both variants, planning time per round against n on a log
//! axis).

use std::path::{Path, PathBuf};

use super::report::summarize;
use super::stats::MeanCi;
use super::{Arm, TrialMetrics, run_paired};
use crate::figure::{FigureError, Panel, Series, draw};
use crate::testbed::foraging::{ForagingBinary, ForagingConfig, ForagingDirichlet, Variant};
use crate::testbed::{ConfigError, Testbed, TestbedArgs};

/// Most joint-enumeration assignments per round for which the joint arm runs by
/// default: 10^4, so (n + 1)^n up to n = 5; the paper does not run it at n = 6.
pub const JOINT_DEFAULT_BOUND: u64 = 10_000;

/// The arms of the sweep, in the figure's order.
pub const SWEEP_ARMS: [&str; 4] = ["NF-NP", "CF-NP", "CF-CP-exact", "CF-JP"];

/// Assignments per round of joint enumeration at this configuration: (sites + 1)^n.
pub fn joint_assignments(cfg: &ForagingConfig) -> u64 {
    ((cfg.sites + 1) as u64)
        .checked_pow(cfg.robots as u32)
        .unwrap_or(u64::MAX)
}

/// The default arms at this configuration: [`SWEEP_ARMS`], without the joint arm where a
/// round has more than [`JOINT_DEFAULT_BOUND`] assignments.
pub fn default_arms(cfg: &ForagingConfig) -> Vec<&'static str> {
    SWEEP_ARMS
        .into_iter()
        .filter(|a| *a != "CF-JP" || joint_assignments(cfg) <= JOINT_DEFAULT_BOUND)
        .collect()
}

/// The fraction of rounds in which two or more robots targeted one site, averaged over
/// trials (a round is a step: the co-sense count per step).
pub fn co_target_rate(trials: &[TrialMetrics]) -> f64 {
    trials
        .iter()
        .map(|m| m.co_sense / m.episode_steps.max(1.0))
        .sum::<f64>()
        / trials.len().max(1) as f64
}

/// One (variant, n, arm) cell of the sweep.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SweepRow {
    /// The variant.
    pub variant: Variant,
    /// Team size.
    pub robots: usize,
    /// Arm label.
    pub arm: String,
    /// Paired trials.
    pub trials: u64,
    /// Team reward.
    pub reward: MeanCi,
    /// Planning time per round (µs, wall clock, mean over trials).
    pub plan_us: MeanCi,
    /// Rounds in which two or more robots targeted one site, as a fraction of rounds.
    pub co_target_rate: f64,
    /// Fraction of the round-optimal team objective attained (CF-CP only).
    pub optimum_fraction: Option<f64>,
}

/// The paper's trial counts: 300, 150 for n >= 4.
pub fn paper_trials(robots: usize) -> u64 {
    if robots >= 4 { 150 } else { 300 }
}

fn rows_of<T: Testbed<Config = ForagingConfig>>(
    variant: Variant,
    robots: usize,
    trials: u64,
    seed: u64,
    progress: bool,
) -> Result<Vec<SweepRow>, ConfigError> {
    let cfg = T::configure(&TestbedArgs {
        map: String::new(),
        robots,
        prior_logodds: 0.0,
        field: None,
        truncate: None,
    })?;
    let arms: Vec<Arm> = default_arms(&cfg)
        .into_iter()
        .map(|a| Arm::parse(a, None).expect("the sweep's arms parse"))
        .collect();
    let results = run_paired(trials, &arms, progress, |trial, arm| {
        crate::round::run_trial::<T>(&cfg, seed, trial, arm)
    });
    Ok(results
        .iter()
        .map(|(arm, t)| {
            let s = summarize(arm, t);
            SweepRow {
                variant,
                robots,
                arm: arm.clone(),
                trials,
                reward: s.reward,
                plan_us: s.plan_us,
                co_target_rate: co_target_rate(t),
                optimum_fraction: s.optimum_fraction,
            }
        })
        .collect())
}

/// Run the sweep: for each variant and each n in `robots`, `trials(n)` paired trials
/// under `seed`.
pub fn sweep(
    robots: &[usize],
    trials: impl Fn(usize) -> u64,
    seed: u64,
    progress: bool,
) -> Result<Vec<SweepRow>, ConfigError> {
    let mut rows = Vec::new();
    for &n in robots {
        rows.extend(rows_of::<ForagingBinary>(
            Variant::Binary,
            n,
            trials(n),
            seed,
            progress,
        )?);
        rows.extend(rows_of::<ForagingDirichlet>(
            Variant::Dirichlet,
            n,
            trials(n),
            seed,
            progress,
        )?);
    }
    Ok(rows)
}

fn label(arm: &str) -> &str {
    match arm {
        "NF-NP" => "naive, naive fusion (NF-NP)",
        "CF-NP" => "naive (CF-NP)",
        "CF-CP-exact" => "CF-CP",
        "CF-JP" => "joint enumeration",
        other => other,
    }
}

fn variant_name(v: Variant) -> &'static str {
    match v {
        Variant::Binary => "binary",
        Variant::Dirichlet => "Dirichlet",
    }
}

/// The figure's panels: reward per planner against n for each variant, and planning
/// time per round against n (log axis) for CF-CP and joint enumeration of both.
pub fn panels(rows: &[SweepRow]) -> Vec<Panel> {
    let mut out = Vec::new();
    for v in [Variant::Binary, Variant::Dirichlet] {
        let series = SWEEP_ARMS
            .iter()
            .map(|arm| Series {
                name: label(arm).into(),
                points: rows
                    .iter()
                    .filter(|r| r.variant == v && r.arm == *arm)
                    .map(|r| (r.robots as f64, r.reward.mean, r.reward.half_width))
                    .collect(),
                dashed: arm.ends_with("NP"),
                points_only: false,
            })
            .filter(|s| !s.points.is_empty())
            .collect();
        out.push(Panel {
            title: format!("{} variant: team reward", variant_name(v)),
            x_label: "robots n".into(),
            y_label: "team reward (mean ± 95% CI)".into(),
            log_y: false,
            categories: Vec::new(),
            series,
        });
    }
    let mut time = Vec::new();
    for v in [Variant::Binary, Variant::Dirichlet] {
        for arm in ["CF-CP-exact", "CF-JP"] {
            let points: Vec<(f64, f64, f64)> = rows
                .iter()
                .filter(|r| r.variant == v && r.arm == arm && r.plan_us.mean > 0.0)
                .map(|r| (r.robots as f64, r.plan_us.mean, 0.0))
                .collect();
            if !points.is_empty() {
                time.push(Series {
                    name: format!("{} {}", variant_name(v), label(arm)),
                    points,
                    dashed: v == Variant::Dirichlet,
                    points_only: false,
                });
            }
        }
    }
    // The paper's reported times (binary variant): joint enumeration 0.14 / 1.5 / 22 ms
    // at n = 2 / 3 / 4, CF-CP "0.07 to 0.78 ms" (drawn at n = 2 and 6).
    time.push(Series {
        name: "paper, joint enumeration".into(),
        points: vec![(2.0, 140.0, 0.0), (3.0, 1_500.0, 0.0), (4.0, 22_000.0, 0.0)],
        dashed: true,
        points_only: false,
    });
    time.push(Series {
        name: "paper, CF-CP (range)".into(),
        points: vec![(2.0, 70.0, 0.0), (6.0, 780.0, 0.0)],
        dashed: true,
        points_only: false,
    });
    out.push(Panel {
        title: "planning time per round".into(),
        x_label: "robots n".into(),
        y_label: "µs per round (wall clock, log scale)".into(),
        log_y: true,
        categories: Vec::new(),
        series: time,
    });
    out
}

/// Write `sweep.csv` (one row per variant, n and arm) into `dir`.
pub fn write_csv(dir: &Path, rows: &[SweepRow]) -> std::io::Result<PathBuf> {
    std::fs::create_dir_all(dir)?;
    let path = dir.join("sweep.csv");
    let mut w = csv::Writer::from_path(&path)?;
    w.write_record([
        "variant",
        "robots",
        "arm",
        "trials",
        "reward",
        "reward_ci95",
        "plan_us",
        "co_target_rate",
        "optimum_fraction",
    ])?;
    for r in rows {
        w.write_record([
            variant_name(r.variant).to_lowercase(),
            r.robots.to_string(),
            r.arm.clone(),
            r.trials.to_string(),
            r.reward.mean.to_string(),
            r.reward.half_width.to_string(),
            r.plan_us.mean.to_string(),
            r.co_target_rate.to_string(),
            r.optimum_fraction.map(|f| f.to_string()).unwrap_or_default(),
        ])?;
    }
    w.flush()?;
    Ok(path)
}

/// Draw the figure `foraging.png` and `foraging.svg` into `dir`.
pub fn figure(dir: &Path, rows: &[SweepRow], seed: u64) -> Result<(PathBuf, PathBuf), FigureError> {
    let title = format!("Foraging: CF-CP against naive planning and centralized joint enumeration (seed {seed})");
    draw(&dir.join("foraging"), &title, &panels(rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small sweep has every arm at n = 2, no joint arm where enumeration is past its
    /// default bound (n = 6), the CF-CP rows alone carry the round-optimum fraction, and
    /// its CSV and figure are written.
    #[test]
    fn a_small_sweep_writes_its_rows_and_figure() {
        let rows = sweep(&[2, 6], |_| 3, 1, false).unwrap();
        let arms = |v: Variant, n: usize| -> Vec<&str> {
            rows.iter()
                .filter(|r| r.variant == v && r.robots == n)
                .map(|r| r.arm.as_str())
                .collect()
        };
        for v in [Variant::Binary, Variant::Dirichlet] {
            assert_eq!(arms(v, 2), SWEEP_ARMS);
            assert_eq!(arms(v, 6), &SWEEP_ARMS[..3]);
        }
        for r in &rows {
            assert_eq!(r.trials, 3);
            assert_eq!(r.reward.n, 3);
            let measured = r.arm == "CF-CP-exact" && r.robots == 2;
            assert_eq!(r.optimum_fraction.is_some(), measured, "{} n={}", r.arm, r.robots);
        }
        let dir = std::env::temp_dir().join(format!("fedaif-sweep-{}", std::process::id()));
        let csv = write_csv(&dir, &rows).unwrap();
        assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), rows.len() + 1);
        let (png, svg) = figure(&dir, &rows, 1).unwrap();
        assert!(png.exists() && svg.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
