//! The run's report: the table on stdout, the JSON file and the HdrHistogram logs.

use std::io::Write;
use std::path::Path;
use std::time::Duration;

use hdrhistogram::Histogram;

use super::super::TeamSpec;
use super::super::world::WorldReport;
use super::soak_failures;
use crate::testbed::Testbed;

fn percentiles(h: &Histogram<u64>, scale: f64) -> String {
    if h.is_empty() {
        return format!("{:>10} {:>10} {:>10} {:>10} {:>10} {:>8}", "-", "-", "-", "-", "-", 0);
    }
    let q = |p: f64| h.value_at_quantile(p) as f64 / scale;
    format!(
        "{:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>8}",
        q(0.5),
        q(0.9),
        q(0.99),
        q(0.999),
        h.max() as f64 / scale,
        h.len()
    )
}

/// `n` and the noun, plural when `n` is not 1 ("1 robot", "3 robots").
pub(super) fn count(n: u64, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

/// What an arm's name means, in a line.
fn arm_legend(name: &str) -> String {
    let mut parts = name.splitn(2, '-');
    let fusion = match parts.next() {
        Some("CF") => "exact fusion (CF: only new evidence is added, the common prior counts once)",
        Some("NF") => "naive fusion (NF: local posteriors multiplied, the common prior counted once per robot)",
        Some("CI") => "covariance-intersection fusion (CI)",
        _ => "fusion as named",
    };
    let plan = match parts.next() {
        Some("NP") => "every robot plans alone (NP)",
        Some("CP-mean") => "coordinated planning on the teammates' anticipated mean increments (CP-mean)",
        Some("CP-exact") => "coordinated planning by exact conditional information gain (CP-exact)",
        _ => "planning as named",
    };
    format!("arm {name} = {fusion}, {plan}")
}

/// Print the run's report: episodes, latency percentiles, message sizes, and a summary
/// with a legend. `until` is a soak's time bound (episodes run until it has passed).
pub fn print_report<T: Testbed>(
    out: &mut dyn Write,
    spec: &TeamSpec<T>,
    r: &WorldReport,
    until: Option<Duration>,
) -> std::io::Result<()> {
    let episodes = match until {
        Some(d) => format!("episodes until {:.0} s have passed", d.as_secs_f64()),
        None => count(spec.episodes(), "episode", "episodes"),
    };
    writeln!(
        out,
        "fedaif team: {}, {}, arm {}, {}, seed {}",
        T::describe(spec.config()),
        count(spec.robots() as u64, "robot", "robots"),
        spec.arm().name,
        episodes,
        spec.seed()
    )?;
    if r.interrupted {
        writeln!(
            out,
            "  interrupted by a signal: the report covers the {} completed",
            count(r.episodes.len() as u64, "episode", "episodes")
        )?;
    }
    for e in &r.episodes {
        writeln!(
            out,
            "  trial {:>4}: reward {:>7.2}, {} rounds, KL(robot || central) {:.3e}",
            e.trial, e.reward, e.rounds, e.kl
        )?;
    }
    writeln!(
        out,
        "\nlatency (µs)         {:>10} {:>10} {:>10} {:>10} {:>10} {:>8}",
        "p50", "p90", "p99", "p99.9", "max", "count"
    )?;
    writeln!(out, "  commitment phase   {}", percentiles(&r.hist.commitment, 1e3))?;
    writeln!(out, "  commitment hop     {}", percentiles(&r.hist.hop, 1e3))?;
    writeln!(out, "  act phase / step   {}", percentiles(&r.hist.act_step, 1e3))?;
    writeln!(out, "  fusion phase       {}", percentiles(&r.hist.fusion, 1e3))?;
    if r.clocks == crate::runtime::world::Clocks::Estimated {
        let offsets: Vec<String> = r
            .offsets
            .iter()
            .enumerate()
            .map(|(i, c)| match c {
                Some(c) => format!(
                    "robot {i} {:+.3} ms (±{:.1} µs)",
                    c.offset_ns as f64 / 1e6,
                    c.round_trip_ns as f64 / 2e3
                ),
                None => format!("robot {i} unknown"),
            })
            .collect();
        writeln!(
            out,
            "  clock offsets (world − robot, from each handshake): {}",
            offsets.join(", ")
        )?;
    }
    writeln!(
        out,
        "\n{:<20} {:>8} {:>16} {:>13}",
        "blocks by kind", "count", "payload B/block", "wire B/block"
    )?;
    for (kind, k) in &r.kinds {
        writeln!(
            out,
            "  {:<18} {:>8} {:>16.1} {:>13.1}",
            kind,
            k.blocks,
            k.payload as f64 / k.blocks.max(1) as f64,
            k.wire as f64 / k.blocks.max(1) as f64
        )?;
    }
    let blocks: u64 = r.kinds.values().map(|k| k.blocks).sum();
    let bytes: u64 = r.kinds.values().map(|k| k.wire).sum();
    writeln!(
        out,
        "  per round: {:.1} blocks, {:.0} bytes on the wire ({} rounds)",
        blocks as f64 / r.rounds.max(1) as f64,
        bytes as f64 / r.rounds.max(1) as f64,
        r.rounds
    )?;
    writeln!(
        out,
        "  rejected: {} blocks, {} control messages (dropped unread), {} Hellos without the run's secret (nobody admitted)",
        r.rejected_blocks, r.rejected_control, r.unauthenticated_hellos
    )?;
    let forged = &r.resilience.per_robot;
    if forged.iter().any(|c| c.forged > 0) {
        let each: Vec<String> = forged.iter().map(|c| c.forged.to_string()).collect();
        writeln!(
            out,
            "  blocks the robots refused for their publisher (an observer's stream or a port not admitted): {} (robot by robot)",
            each.join(", ")
        )?;
    }
    if forged.iter().any(|c| c.forged_relays > 0) || r.resilience.relays_unseen > 0 {
        let each: Vec<String> = forged.iter().map(|c| c.forged_relays.to_string()).collect();
        writeln!(
            out,
            "  retransmissions refused as not their sender's block (digest not the manifest's): {} (robot by robot); teammates' copies of blocks the world never saw from their sender, left aside: {}",
            each.join(", "),
            r.resilience.relays_unseen
        )?;
    }
    let failed = soak_failures(spec, r);
    if failed.is_empty() {
        let what = if spec.arm().fusion == Some(crate::fusion::FusionRule::Exact) {
            "every robot's belief equals the centralized posterior, every ledger the data log, none improper"
        } else {
            "no belief improper (this fusion rule differs from the centralized posterior by design)"
        };
        writeln!(out, "  beliefs checked: {what}")?;
    } else {
        writeln!(out, "  beliefs checked: FAILED: {}", failed.join("; "))?;
    }
    for (cause, n) in &r.rejected_by_cause {
        writeln!(out, "    {cause}: {n}")?;
    }
    writeln!(
        out,
        "  wall clock after the handshake: {:.3} s",
        r.elapsed.as_secs_f64()
    )?;
    if spec.tolerant() {
        print_resilience(out, spec, r)?;
    }
    print_summary(out, spec, r, bytes)
}

/// The last lines of the report: the means over episodes and what they mean.
fn print_summary<T: Testbed>(
    out: &mut dyn Write,
    spec: &TeamSpec<T>,
    r: &WorldReport,
    bytes: u64,
) -> std::io::Result<()> {
    let rewards: Vec<f64> = r.episodes.iter().map(|e| e.reward).collect();
    let kls: Vec<f64> = r.episodes.iter().map(|e| e.kl).collect();
    writeln!(
        out,
        "\nsummary over {}",
        count(r.episodes.len() as u64, "episode", "episodes")
    )?;
    if rewards.is_empty() {
        writeln!(out, "  no episode completed")?;
    } else {
        let reward = crate::experiment::stats::mean_ci(&rewards);
        let kl = crate::experiment::stats::mean_ci(&kls);
        let ci = |m: &crate::experiment::stats::MeanCi, digits: usize| {
            if m.n < 2 {
                format!("{:.digits$} (one episode: no interval)", m.mean)
            } else {
                format!("{:.digits$} ± {:.digits$}", m.mean, m.half_width)
            }
        };
        writeln!(out, "  reward (team total)       {}", ci(&reward, 2))?;
        writeln!(
            out,
            "  KL(robot || central)      {:.3e} mean, {:.3e} max",
            kl.mean,
            kls.iter().copied().fold(0.0, f64::max)
        )?;
    }
    writeln!(
        out,
        "  bytes per round           {:.0} on the wire ({})",
        bytes as f64 / r.rounds.max(1) as f64,
        count(r.rounds, "round", "rounds")
    )?;
    writeln!(out, "legend")?;
    writeln!(out, "  {}", arm_legend(&spec.arm().name))?;
    writeln!(
        out,
        "  reward: mean ± 95% CI (Student t) over episodes; KL(robot || central): divergence of each robot's belief from the centralized posterior of all the team's data, averaged over synchronizations and robots (near 0: the robots hold the central belief)"
    )
}

/// The fault-tolerance part of the report: faults, repair, crashes, and the checks.
fn print_resilience<T: Testbed>(out: &mut dyn Write, spec: &TeamSpec<T>, r: &WorldReport) -> std::io::Result<()> {
    let x = &r.resilience;
    let c = &x.robots;
    let sent: u64 = r
        .kinds
        .iter()
        .filter(|(k, _)| **k != "snapshot")
        .map(|(_, k)| k.blocks)
        .sum::<u64>()
        .saturating_sub(x.retransmitted_seen);
    writeln!(
        out,
        "\nfaults and repair (robot counters summed over every robot process)"
    )?;
    writeln!(out, "  rounds {}, episodes {}", r.rounds, r.episodes.len())?;
    writeln!(
        out,
        "  blocks sent {sent} (first copies, snapshots excluded); received: dropped {}, delayed {}, duplicated {}",
        c.dropped, c.delayed, c.duplicated
    )?;
    writeln!(
        out,
        "  repair: {} requests, {} blocks retransmitted by robots, {} by the world's archive; {} repeats ignored",
        c.requests, c.retransmitted, x.archive_answers, c.duplicates
    )?;
    writeln!(
        out,
        "  rejected: {} by the world, {} by robots; stale {}, too far in the future {}; anticipated slots skipped {} \
         ({} pieces of them came after the robot had planned without)",
        r.rejected_blocks, c.rejected, c.stale, c.future, c.skipped, c.late_after_skip
    )?;
    writeln!(
        out,
        "  crashes detected {}, recoveries {}, robot-rounds skipped while dead {}",
        x.crashes, x.recoveries, x.skipped_slots
    )?;
    let max_dev = r.episodes.iter().map(|e| e.max_deviation).fold(0.0, f64::max);
    let mismatched = r.episodes.iter().filter(|e| !e.ledger_mismatch.is_empty()).count();
    let improper = r.episodes.iter().map(|e| e.improper.len() as u64).sum::<u64>() + c.improper;
    let missing = r
        .episodes
        .iter()
        .map(|e| spec.robots() - e.reported.len())
        .sum::<usize>();
    writeln!(
        out,
        "  after repair: largest |eta_robot - eta_central| {max_dev:.3e}; episodes with a ledger unlike the data log {mismatched}; properness violations {improper}; end-of-episode reports missing (robot dead) {missing}"
    )
}

pub(super) fn write_json<T: Testbed>(path: &Path, spec: &TeamSpec<T>, r: &WorldReport) -> std::io::Result<()> {
    let episodes: Vec<serde_json::Value> = r
        .episodes
        .iter()
        .map(|e| {
            serde_json::json!({
                "trial": e.trial,
                "reward": e.reward,
                "rounds": e.rounds,
                "kl": e.kl,
                "reported": e.reported,
                "final_eta": e.final_eta,
                "central": e.central,
                "published_central": e.published_central,
                "max_deviation": e.max_deviation,
                "published": e.published,
                "ledger_mismatch": e.ledger_mismatch,
                "improper": e.improper,
                "actions": e.actions.iter().map(|a| a.iter().map(|(t, x)| format!("{t}:{x}")).collect::<Vec<_>>()).collect::<Vec<_>>(),
            })
        })
        .collect();
    let json = serde_json::json!({
        "seed": spec.seed(), "trial": spec.trial(), "robots": spec.robots(), "arm": spec.arm().name,
        "rejected_blocks": r.rejected_blocks, "rejected_by_cause": r.rejected_by_cause,
        "rejected_control": r.rejected_control,
        "unauthenticated_hellos": r.unauthenticated_hellos,
        "tolerant": spec.tolerant(),
        "rounds": r.rounds,
        "resilience": {
            "crashes": r.resilience.crashes, "recoveries": r.resilience.recoveries,
            "skipped_slots": r.resilience.skipped_slots,
            "retransmitted_seen": r.resilience.retransmitted_seen,
            "archive_answers": r.resilience.archive_answers,
            "requests_seen": r.resilience.requests_seen,
            "robots": {
                "sent": r.resilience.robots.sent, "received": r.resilience.robots.received,
                "rejected": r.resilience.robots.rejected, "stale": r.resilience.robots.stale,
                "future": r.resilience.robots.future, "duplicates": r.resilience.robots.duplicates,
                "requests": r.resilience.robots.requests, "retransmitted": r.resilience.robots.retransmitted,
                "skipped": r.resilience.robots.skipped, "late_after_skip": r.resilience.robots.late_after_skip, "improper": r.resilience.robots.improper,
                "dropped": r.resilience.robots.dropped, "delayed": r.resilience.robots.delayed,
                "duplicated": r.resilience.robots.duplicated, "forged": r.resilience.robots.forged,
                "forged_relays": r.resilience.robots.forged_relays,
            },
            "forged_by_robot": r.resilience.per_robot.iter().map(|c| c.forged).collect::<Vec<_>>(),
            "forged_relays_by_robot": r.resilience.per_robot.iter().map(|c| c.forged_relays).collect::<Vec<_>>(),
            "relays_unseen": r.resilience.relays_unseen,
        },
        "failures": soak_failures(spec, r),
        "elapsed_s": r.elapsed.as_secs_f64(),
        "clocks": {
            "read_on": match r.clocks {
                crate::runtime::world::Clocks::Shared => "one clock",
                crate::runtime::world::Clocks::Estimated => "estimated offsets",
            },
            "offsets": r.offsets,
        },
        "latency_us": {
            "commitment": percentile_json(&r.hist.commitment),
            "hop": percentile_json(&r.hist.hop),
            "act_step": percentile_json(&r.hist.act_step),
            "fusion": percentile_json(&r.hist.fusion),
        },
        "kinds": r.kinds.iter().map(|(k, s)| (k.to_string(), serde_json::json!({
            "blocks": s.blocks, "payload_bytes": s.payload, "wire_bytes": s.wire,
        }))).collect::<serde_json::Map<_, _>>(),
        "timeline": r.timeline,
        "episodes": episodes,
    });
    std::fs::write(path, serde_json::to_string_pretty(&json)? + "\n")
}

/// Percentiles of a latency histogram (ns) in µs, as the report's table shows them.
fn percentile_json(h: &Histogram<u64>) -> serde_json::Value {
    if h.is_empty() {
        return serde_json::json!({ "count": 0 });
    }
    let q = |p: f64| h.value_at_quantile(p) as f64 / 1e3;
    serde_json::json!({
        "count": h.len(),
        "p50": q(0.5), "p90": q(0.9), "p99": q(0.99), "p99.9": q(0.999),
        "max": h.max() as f64 / 1e3,
    })
}

pub(super) fn write_hdr_logs(dir: &Path, r: &WorldReport) -> std::io::Result<()> {
    use hdrhistogram::serialization::V2Serializer;
    use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
    std::fs::create_dir_all(dir)?;
    let mut all: Vec<(String, &Histogram<u64>)> = vec![
        ("commitment_ns".into(), &r.hist.commitment),
        ("hop_ns".into(), &r.hist.hop),
        ("act_step_ns".into(), &r.hist.act_step),
        ("fusion_ns".into(), &r.hist.fusion),
    ];
    for (k, h) in &r.hist.block_size {
        all.push((format!("block_bytes_{k}"), h));
    }
    for (name, h) in all {
        let mut file = std::fs::File::create(dir.join(format!("{name}.hlog")))?;
        let mut ser = V2Serializer::new();
        let mut w = IntervalLogWriterBuilder::new()
            .add_comment(&format!("fedaif {name}"))
            .with_start_time(std::time::SystemTime::now())
            .begin_log_with(&mut file, &mut ser)?;
        w.write_histogram(h, Duration::ZERO, r.elapsed, Tag::new(&name))
            .map_err(|e| std::io::Error::other(format!("{e:?}")))?;
    }
    Ok(())
}
