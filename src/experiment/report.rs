//! Summaries of paired experiments: the per-arm table in the layout of the paper's
//! Table 1, paired comparisons with Wilcoxon p-values, per-trial CSV and a JSON summary.

use std::fmt::Write as _;
use std::path::Path;

use super::TrialMetrics;
use super::stats::{MeanCi, Wilcoxon, mean_ci, median, wilcoxon_signed_rank};

/// The per-arm summary.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ArmSummary {
    /// Arm label.
    pub arm: String,
    /// Discounted team reward.
    pub reward: MeanCi,
    /// Co-sense count per trial.
    pub co_sense: MeanCi,
    /// Mean `KL(q_robot ‖ q_central)` (the paper's direction).
    pub kl: MeanCi,
    /// Its median over trials.
    pub kl_median: f64,
    /// Mean `KL(q_central ‖ q_robot)`.
    pub kl_reverse: MeanCi,
    /// Its median over trials.
    pub kl_reverse_median: f64,
    /// Largest fusion exactness error over all trials.
    pub fusion_error_max: f64,
    /// Belief accuracy at the end of the episode.
    pub belief_accuracy: MeanCi,
    /// Planning time per round (µs).
    pub plan_us: MeanCi,
    /// Steps until every robot finished.
    pub episode_steps: MeanCi,
    /// Payload bytes per anticipated message (mean over trials with messages).
    pub anticipated_payload: f64,
    /// On-wire bytes per anticipated message.
    pub anticipated_wire: f64,
    /// Payload bytes per realized message.
    pub realized_payload: f64,
    /// On-wire bytes per realized message.
    pub realized_wire: f64,
    /// Fraction of the round-optimal team objective that sequential commitment
    /// attained, pooled over every measured round of every trial (`None` where no round
    /// was measured: naive, joint and inexact-fusion arms, or teams too large to enumerate).
    pub optimum_fraction: Option<f64>,
    /// Number of rounds behind `optimum_fraction`.
    pub optimum_rounds: f64,
}

/// A paired comparison `b − a` of one metric.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Paired {
    /// Metric name.
    pub metric: String,
    /// Baseline arm.
    pub a: String,
    /// Treatment arm.
    pub b: String,
    /// Mean ± CI of the paired differences `b − a`.
    pub difference: MeanCi,
    /// Wilcoxon signed-rank test of the differences.
    pub test: Wilcoxon,
}

fn column(trials: &[TrialMetrics], f: impl Fn(&TrialMetrics) -> f64) -> Vec<f64> {
    trials.iter().map(f).collect()
}

fn weighted(trials: &[TrialMetrics], count: impl Fn(&TrialMetrics) -> f64, per: impl Fn(&TrialMetrics) -> f64) -> f64 {
    let total: f64 = trials.iter().map(&count).sum();
    if total == 0.0 {
        return 0.0;
    }
    trials.iter().map(|t| count(t) * per(t)).sum::<f64>() / total
}

/// Summarize one arm's trials.
pub fn summarize(arm: &str, trials: &[TrialMetrics]) -> ArmSummary {
    ArmSummary {
        arm: arm.to_string(),
        reward: mean_ci(&column(trials, |t| t.reward)),
        co_sense: mean_ci(&column(trials, |t| t.co_sense)),
        kl: mean_ci(&column(trials, |t| t.kl)),
        kl_median: median(&column(trials, |t| t.kl)),
        kl_reverse: mean_ci(&column(trials, |t| t.kl_reverse)),
        kl_reverse_median: median(&column(trials, |t| t.kl_reverse)),
        fusion_error_max: trials.iter().map(|t| t.fusion_error).fold(0.0, f64::max),
        belief_accuracy: mean_ci(&column(trials, |t| t.belief_accuracy)),
        plan_us: mean_ci(&column(trials, |t| t.plan_us)),
        episode_steps: mean_ci(&column(trials, |t| t.episode_steps)),
        anticipated_payload: weighted(trials, |t| t.anticipated_msgs, |t| t.anticipated_payload),
        anticipated_wire: weighted(trials, |t| t.anticipated_msgs, |t| t.anticipated_wire),
        realized_payload: weighted(trials, |t| t.realized_msgs, |t| t.realized_payload),
        realized_wire: weighted(trials, |t| t.realized_msgs, |t| t.realized_wire),
        optimum_fraction: {
            let rounds: f64 = trials.iter().map(|t| t.optimum_rounds).sum();
            (rounds > 0.0).then(|| trials.iter().map(|t| t.optimum_fraction).sum::<f64>() / rounds)
        },
        optimum_rounds: trials.iter().map(|t| t.optimum_rounds).sum(),
    }
}

/// Paired comparison of `metric` between arms `a` and `b` (trials matched by index).
pub fn paired(
    metric: &str,
    a: (&str, &[TrialMetrics]),
    b: (&str, &[TrialMetrics]),
    f: impl Fn(&TrialMetrics) -> f64,
) -> Paired {
    let d: Vec<f64> = a.1.iter().zip(b.1).map(|(x, y)| f(y) - f(x)).collect();
    Paired {
        metric: metric.to_string(),
        a: a.0.to_string(),
        b: b.0.to_string(),
        difference: mean_ci(&d),
        test: wilcoxon_signed_rank(&d),
    }
}

/// A KL value in at most 8 columns: 3 decimals, or an exponent past 10^4.
fn fmt_kl(x: f64) -> String {
    if x.abs() < 1e4 {
        format!("{x:.3}")
    } else {
        format!("{x:.2e}")
    }
}

fn fmt_exp(x: f64) -> String {
    if x == 0.0 { "0".into() } else { format!("{x:.0e}") }
}

/// The table in the layout of Table 1 (reward ± CI, co-sense, KL, exactness error),
/// followed by message sizes and planning time. KL is `KL(q_robot ‖ q_central)`, mean
/// and median over trials; "KL rev" the other direction.
pub fn table(summaries: &[ArmSummary]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<13} {:>15} {:>9} {:>8} {:>8} {:>8} {:>8} {:>10} {:>8} {:>9} {:>13} {:>13}",
        "arm",
        "reward",
        "co-sense",
        "KL",
        "KL med",
        "KL rev",
        "rev med",
        "exact.err",
        "acc",
        "plan µs",
        "antic. B/wire",
        "real. B/wire"
    );
    for a in summaries {
        let _ = writeln!(
            s,
            "{:<13} {:>7.2} ± {:<5.2} {:>9.2} {:>8} {:>8} {:>8} {:>8} {:>10} {:>8.3} {:>9.1} {:>6.1}/{:<6.1} {:>6.1}/{:<6.1}",
            a.arm,
            a.reward.mean,
            a.reward.half_width,
            a.co_sense.mean,
            fmt_kl(a.kl.mean),
            fmt_kl(a.kl_median),
            fmt_kl(a.kl_reverse.mean),
            fmt_kl(a.kl_reverse_median),
            fmt_exp(a.fusion_error_max),
            a.belief_accuracy.mean,
            a.plan_us.mean,
            a.anticipated_payload,
            a.anticipated_wire,
            a.realized_payload,
            a.realized_wire,
        );
    }
    s
}

/// The paired comparisons as text.
pub fn comparisons(pairs: &[Paired]) -> String {
    let mut s = String::new();
    for p in pairs {
        let _ = writeln!(
            s,
            "{:<9} {:>12} − {:<12} {:>+8.2} ± {:<5.2} Wilcoxon p = {:.2e} (n = {})",
            p.metric, p.b, p.a, p.difference.mean, p.difference.half_width, p.test.p_value, p.test.n
        );
    }
    s
}

/// The arm column of a `trials.csv` row: a row is `(ArmColumn, &TrialMetrics)`, which
/// csv writes as the arm and then [`TrialMetrics`]' fields in declaration order, under
/// the field names (csv cannot `#[serde(flatten)]`, but it flattens a tuple of structs).
#[derive(serde::Serialize)]
struct ArmColumn<'a> {
    arm: &'a str,
}

/// The header of `trials.csv`, taken from the serde field names of a row: `arm`, then
/// those of [`TrialMetrics`]. csv would write it only before a first row, and a run of
/// zero trials still gets a header.
fn trials_header() -> csv::Result<csv::ByteRecord> {
    let mut probe = csv::Writer::from_writer(Vec::new());
    probe.serialize((ArmColumn { arm: "" }, &TrialMetrics::default()))?;
    let bytes = probe.into_inner().map_err(|e| csv::Error::from(e.into_error()))?;
    csv::Reader::from_reader(bytes.as_slice()).byte_headers().cloned()
}

/// Write `trials.csv` (one row per arm and trial) and `summary.json` into `dir`.
///
/// Floats in `trials.csv` are written as csv writes them (shortest round-trip form, as
/// `1.0` or `1e-7`), so every value reads back exactly.
pub fn write_outputs(
    dir: &Path,
    config: &serde_json::Value,
    arms: &[(String, Vec<TrialMetrics>)],
    summaries: &[ArmSummary],
    pairs: &[Paired],
) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut csv = csv::WriterBuilder::new()
        .has_headers(false)
        .from_path(dir.join("trials.csv"))?;
    csv.write_byte_record(&trials_header()?)?;
    for (arm, trials) in arms {
        for t in trials {
            csv.serialize((ArmColumn { arm }, t))?;
        }
    }
    csv.flush()?;
    let json = serde_json::json!({
        "config": config,
        "arms": summaries,
        "paired": pairs,
    });
    std::fs::write(dir.join("summary.json"), serde_json::to_string_pretty(&json)? + "\n")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The columns of `trials.csv` as the hand-written writer had them (and the two
    /// round-optimum columns appended since); readers of the file depend on them.
    const HEADER: &str = "arm,trial,reward,co_sense,kl,kl_reverse,fusion_error,belief_accuracy,episode_steps,plan_us,anticipated_msgs,anticipated_payload,anticipated_wire,realized_msgs,realized_payload,realized_wire,optimum_fraction,optimum_rounds";

    fn metrics(trial: u64, x: f64) -> TrialMetrics {
        TrialMetrics {
            trial,
            reward: x,
            co_sense: 2.0,
            kl: 1e-300,
            kl_reverse: f64::INFINITY,
            fusion_error: f64::NAN,
            belief_accuracy: 0.1 + 0.2,
            episode_steps: 1e21,
            plan_us: -0.0,
            anticipated_msgs: 3.0,
            anticipated_payload: 6.5,
            anticipated_wire: 40.0,
            realized_msgs: f64::MIN_POSITIVE,
            realized_payload: f64::MAX,
            realized_wire: 1.0 / 3.0,
            optimum_fraction: 2.5,
            optimum_rounds: 3.0,
        }
    }

    fn fields(t: &TrialMetrics) -> [f64; 17] {
        [
            t.trial as f64,
            t.reward,
            t.co_sense,
            t.kl,
            t.kl_reverse,
            t.fusion_error,
            t.belief_accuracy,
            t.episode_steps,
            t.plan_us,
            t.anticipated_msgs,
            t.anticipated_payload,
            t.anticipated_wire,
            t.realized_msgs,
            t.realized_payload,
            t.realized_wire,
            t.optimum_fraction,
            t.optimum_rounds,
        ]
    }

    fn read_csv(path: &Path) -> (String, Vec<Vec<String>>) {
        let text = std::fs::read_to_string(path).unwrap();
        let header = text.lines().next().unwrap().to_string();
        let mut r = csv::Reader::from_reader(text.as_bytes());
        let rows = r
            .records()
            .map(|rec| rec.unwrap().iter().map(str::to_string).collect())
            .collect();
        (header, rows)
    }

    #[test]
    fn trials_csv_keeps_its_columns_and_every_value() {
        let dir = std::env::temp_dir().join(format!("fedaif-report-{}", std::process::id()));
        let arms = vec![
            (
                "CF-CP-exact".to_string(),
                vec![metrics(0, 26.09064224163662), metrics(1, -3.5)],
            ),
            ("a, \"quoted\" arm".to_string(), vec![metrics(7, 0.0)]),
        ];
        let summaries: Vec<ArmSummary> = arms.iter().map(|(a, t)| summarize(a, t)).collect();
        write_outputs(&dir, &serde_json::json!({"k": 1}), &arms, &summaries, &[]).unwrap();

        let (header, rows) = read_csv(&dir.join("trials.csv"));
        assert_eq!(header, HEADER);
        let expected: Vec<(&String, &TrialMetrics)> =
            arms.iter().flat_map(|(a, ts)| ts.iter().map(move |t| (a, t))).collect();
        assert_eq!(rows.len(), expected.len());
        for (row, (arm, t)) in rows.iter().zip(expected) {
            assert_eq!(&row[0], arm);
            let got: Vec<f64> = row[1..].iter().map(|v| v.parse().unwrap()).collect();
            let want = fields(t);
            assert_eq!(got.len(), want.len());
            for (g, w) in got.iter().zip(want) {
                assert!(g.to_bits() == w.to_bits() || (g.is_nan() && w.is_nan()), "{g} != {w}");
            }
        }

        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
        assert_eq!(summary["config"]["k"], 1);
        assert_eq!(summary["arms"][1]["arm"], "a, \"quoted\" arm");

        // No trials: the header alone, as before.
        write_outputs(&dir, &serde_json::Value::Null, &[], &[], &[]).unwrap();
        assert_eq!(
            std::fs::read_to_string(dir.join("trials.csv")).unwrap(),
            format!("{HEADER}\n")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
