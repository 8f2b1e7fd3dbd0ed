//! The report page: one HTML file with its figures embedded as PNG data URIs and its
//! style inline, so it opens from a mail attachment or a USB stick with no network.

use std::collections::BTreeMap;
use std::fmt::Write;

use serde_json::Value;

use super::{Figure, Inputs, LATENCIES, ReportError, Result, span_kind, trace_spans};

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn num(v: f64) -> String {
    if !v.is_finite() {
        "–".into()
    } else {
        super::plots::short(v)
    }
}

/// A table: header cells, then rows of cells (already escaped HTML).
fn table(out: &mut String, head: &[&str], rows: &[Vec<String>]) {
    if head.iter().all(|h| h.is_empty()) {
        // A key-value table: no header row, values left-aligned.
        out.push_str("<table class=\"kv\"><tbody>");
        for r in rows {
            out.push_str("<tr>");
            for c in r {
                let _ = write!(out, "<td>{c}</td>");
            }
            out.push_str("</tr>");
        }
        out.push_str("</tbody></table>\n");
        return;
    }
    out.push_str("<table><thead><tr>");
    for h in head {
        let _ = write!(out, "<th>{}</th>", esc(h));
    }
    out.push_str("</tr></thead><tbody>");
    for r in rows {
        out.push_str("<tr>");
        for c in r {
            let _ = write!(out, "<td>{c}</td>");
        }
        out.push_str("</tr>");
    }
    out.push_str("</tbody></table>\n");
}

const STYLE: &str = "body{font-family:'DejaVu Sans',Verdana,sans-serif;margin:2em auto;max-width:1250px;color:#222;padding:0 1em}\
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;margin-top:1.8em;border-bottom:1px solid #ccc}\
.sub{color:#555;margin-top:0}table{border-collapse:collapse;margin:.6em 0}\
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:right}th{background:#f2f2f2}\
td:first-child,th:first-child{text-align:left}figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}\
figcaption{color:#444;font-size:.92em;max-width:900px}pre{background:#f7f7f7;padding:.8em;overflow-x:auto;font-size:.85em}\
code{background:#f2f2f2;padding:0 .2em}table.kv td{text-align:left}table.kv td:first-child{font-weight:bold;background:#f7f7f7}.pass{color:#176b2c;font-weight:bold}.fail{color:#a31515;font-weight:bold}";

/// The page.
pub(super) fn page(inputs: &Inputs, figures: &[Figure]) -> Result<String> {
    use base64::Engine as _;
    let run = inputs.run.clone().unwrap_or(Value::Null);
    let command = run["command"]
        .as_str()
        .unwrap_or(if inputs.ipc.is_some() { "bench" } else { "run" });
    let mut o = String::new();
    let title = match command {
        "team" | "soak" => format!(
            "fedaif {command}: {}, {} robots",
            run["testbed_description"].as_str().unwrap_or("?"),
            run["robots"]
        ),
        "bench" => "fedaif IPC benchmarks".to_string(),
        _ => "fedaif run".to_string(),
    };
    let _ = write!(
        o,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{STYLE}</style></head><body>\n<h1>{}</h1>\n",
        esc(&title),
        esc(&title)
    );
    let version = if run["version"].is_object() {
        run["version"].clone()
    } else {
        super::version()
    };
    let when = run["unix_time"]
        .as_u64()
        .map(unix_date)
        .unwrap_or_else(|| "date unknown".into());
    let _ = writeln!(
        o,
        "<p class=\"sub\">fedaif {} (commit {}), {}; {}</p>",
        esc(version["package"].as_str().unwrap_or("?")),
        esc(version["commit"].as_str().unwrap_or("unknown")),
        esc(&when),
        esc(&host_line(&run["host"]))
    );
    summary(&mut o, &run, inputs);
    // Figures, each with the table it summarizes after it.
    for fig in figures {
        let png = std::fs::read(&fig.png).map_err(|source| ReportError::Io {
            what: "reading",
            path: fig.png.clone(),
            source,
        })?;
        let svg = fig
            .svg
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let _ = writeln!(
            o,
            "<h2>{}</h2>\n<figure><img alt=\"{}\" src=\"data:image/png;base64,{}\"><figcaption>{} (Vector version: <code>figures/{}</code>.)</figcaption></figure>",
            esc(&fig.title),
            esc(&fig.title),
            base64::engine::general_purpose::STANDARD.encode(&png),
            esc(&fig.caption),
            esc(&svg)
        );
        let stem = fig.png.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        match stem {
            "latency" => latency_table(&mut o, inputs),
            "blocks" => blocks_table(&mut o, inputs),
            "soak" => resilience_table(&mut o, inputs),
            "timeline" => trace_table(&mut o, inputs),
            "chain" => chain_table(&mut o, inputs),
            "hop" => hop_table(&mut o, inputs),
            _ => {}
        }
    }
    if figures.iter().all(|f| !f.png.ends_with("latency.png")) && !inputs.hists.is_empty() {
        latency_table(&mut o, inputs);
    }
    if inputs.trace.is_some() && figures.iter().all(|f| !f.png.ends_with("timeline.png")) {
        o.push_str("<h2>Timeline</h2>");
        trace_table(&mut o, inputs);
    }
    episodes_table(&mut o, inputs);
    settings(&mut o, &run);
    o.push_str("</body></html>\n");
    Ok(o)
}

fn host_line(h: &Value) -> String {
    if !h.is_object() {
        return "host unknown".into();
    }
    format!(
        "{} cores ({}), Linux {}",
        h["cores"],
        h["cpu"].as_str().unwrap_or("?"),
        h["kernel"].as_str().unwrap_or("?")
    )
}

/// A UTC date from seconds since the epoch (civil-from-days, no time zone database).
fn unix_date(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let (h, m) = ((secs % 86_400) / 3600, (secs % 3600) / 60);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let mo = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(mo <= 2);
    format!("{y:04}-{mo:02}-{d:02} {h:02}:{m:02} UTC")
}

fn summary(o: &mut String, run: &Value, inputs: &Inputs) {
    let mut rows: Vec<Vec<String>> = Vec::new();
    let mut row = |k: &str, v: String| rows.push(vec![esc(k), v]);
    if run.is_object() {
        row("command", format!("<code>{}</code>", esc(&argv(run))));
        row("run", esc(run["run"].as_str().unwrap_or("?")));
        row(
            "team",
            esc(&format!(
                "{} ({}), {} robots, arm {}, seed {}, {}",
                run["testbed_description"].as_str().unwrap_or("?"),
                run["testbed"].as_str().unwrap_or("?"),
                run["robots"],
                run["arm"].as_str().unwrap_or("?"),
                run["seed"],
                if run["tolerant"].as_bool() == Some(true) {
                    "tolerant"
                } else {
                    "strict"
                }
            )),
        );
        if let Some(s) = run["soak"].as_object() {
            row(
                "soak",
                esc(&format!(
                    "{} s, a robot killed every {} s ({} kills)",
                    num(super::f(&s["seconds"])),
                    s["kill_every_s"].as_f64().map_or("–".into(), num),
                    s["kills"]
                )),
            );
        }
        let outcome = run["outcome"].as_str().unwrap_or("?");
        let class = if outcome == "completed" { "pass" } else { "fail" };
        row("outcome", format!("<span class=\"{class}\">{}</span>", esc(outcome)));
        if let Some(v) = run["verdict"].as_str() {
            let class = if v.starts_with("soak PASS") { "pass" } else { "fail" };
            row("verdict", format!("<span class=\"{class}\">{}</span>", esc(v)));
        }
        row("wall clock", format!("{} s", num(super::f(&run["wall_clock_s"]))));
    }
    if let Some(r) = &inputs.results {
        row(
            "rounds, episodes",
            format!(
                "{} rounds, {} episodes in {} s after the handshake",
                r["rounds"],
                r["episodes"].as_array().map_or(0, Vec::len),
                num(super::f(&r["elapsed_s"]))
            ),
        );
        let rejected = r["rejected_blocks"].as_u64().unwrap_or(0) + r["rejected_control"].as_u64().unwrap_or(0);
        row("rejected messages", rejected.to_string());
    }
    if let Some(ipc) = &inputs.ipc {
        row(
            "benchmark",
            esc(&format!(
                "{} s, {}; processes {} to CPUs",
                num(super::f(&ipc["elapsed_s"])),
                if ipc["quick"].as_bool() == Some(true) {
                    "quick mode (tiny counts: a smoke test, not a measurement)"
                } else {
                    "full counts"
                },
                if ipc["pinned"].as_bool() == Some(true) {
                    "pinned"
                } else {
                    "not pinned"
                }
            )),
        );
    }
    if !rows.is_empty() {
        o.push_str("<h2>Run</h2>");
        table(o, &["", ""], &rows);
    }
}

fn argv(run: &Value) -> String {
    let mut a: Vec<String> = run["argv"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|s| s.as_str().map(str::to_string))
        .collect();
    if let Some(first) = a.first_mut() {
        *first = "fedaif".into();
    }
    a.join(" ")
}

fn latency_table(o: &mut String, inputs: &Inputs) {
    let mut rows = Vec::new();
    for (stem, name) in LATENCIES {
        let Some(h) = inputs.hists.get(stem).filter(|h| !h.is_empty()) else {
            continue;
        };
        let q = |p: f64| num(h.value_at_quantile(p) as f64 / 1e3);
        rows.push(vec![
            esc(name),
            q(0.5),
            q(0.9),
            q(0.99),
            q(0.999),
            num(h.max() as f64 / 1e3),
            h.len().to_string(),
        ]);
    }
    if !rows.is_empty() {
        table(
            o,
            &["latency (µs)", "p50", "p90", "p99", "p99.9", "max", "count"],
            &rows,
        );
        o.push_str("<p>Commitment phase: round start to the last robot's anticipated message. Commitment hop: a predecessor's publish to its successor's receipt. Act phase: the world's answers to every robot's action, per step. Fusion phase: per robot and round (a strict robot waits there for the slowest teammate's realized message).</p>\n");
    }
}

fn blocks_table(o: &mut String, inputs: &Inputs) {
    let Some(r) = &inputs.results else { return };
    let Some(kinds) = r["kinds"].as_object() else { return };
    let rounds = super::f(&r["rounds"]).max(1.0);
    let mut rows = Vec::new();
    let (mut blocks, mut wire) = (0.0, 0.0);
    for (k, v) in kinds {
        let n = super::f(&v["blocks"]).max(1.0);
        blocks += super::f(&v["blocks"]);
        wire += super::f(&v["wire_bytes"]);
        rows.push(vec![
            esc(k),
            v["blocks"].to_string(),
            num(super::f(&v["payload_bytes"]) / n),
            num(super::f(&v["wire_bytes"]) / n),
        ]);
    }
    table(o, &["block kind", "count", "payload B/block", "wire B/block"], &rows);
    let _ = writeln!(
        o,
        "<p>Per round: {} blocks, {} bytes on the wire.</p>",
        num(blocks / rounds),
        num(wire / rounds)
    );
}

fn resilience_table(o: &mut String, inputs: &Inputs) {
    let Some(r) = &inputs.results else { return };
    let x = &r["resilience"];
    let c = &x["robots"];
    let rows = vec![
        vec![
            "crashes detected, recoveries".into(),
            format!("{}, {}", x["crashes"], x["recoveries"]),
        ],
        vec![
            "received: dropped, delayed, duplicated (injected)".into(),
            format!("{}, {}, {}", c["dropped"], c["delayed"], c["duplicated"]),
        ],
        vec![
            "repair: requests; retransmitted by robots; by the world's archive".into(),
            format!("{}; {}; {}", c["requests"], c["retransmitted"], x["archive_answers"]),
        ],
        vec!["repeats ignored".into(), c["duplicates"].to_string()],
        vec![
            "stale; anticipated slots skipped".into(),
            format!("{}; {}", c["stale"], c["skipped"]),
        ],
        vec![
            "checks that failed".into(),
            match r["failures"].as_array() {
                Some(f) if !f.is_empty() => format!(
                    "<span class=\"fail\">{}</span>",
                    esc(&f.iter().filter_map(|s| s.as_str()).collect::<Vec<_>>().join("; "))
                ),
                _ => "<span class=\"pass\">none</span>".into(),
            },
        ],
    ];
    table(o, &["faults and repair", "count"], &rows);
}

fn trace_table(o: &mut String, inputs: &Inputs) {
    let Some(trace) = &inputs.trace else { return };
    let (spans, names) = trace_spans(trace);
    // Per (process kind, span kind): count, total, p50, p99.
    let mut by: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    for s in &spans {
        let who = names
            .get(&s.pid)
            .map_or("?", |n| if n == "world" { "world" } else { "robots" });
        by.entry((who.to_string(), span_kind(&s.name).to_string()))
            .or_default()
            .push(s.end - s.start);
    }
    let mut rows = Vec::new();
    for ((who, kind), mut d) in by {
        d.sort_by(f64::total_cmp);
        let at = |p: f64| d[((d.len() as f64 - 1.0) * p).round() as usize];
        rows.push(vec![
            esc(&who),
            esc(&kind),
            d.len().to_string(),
            num(d.iter().sum::<f64>() / 1e3),
            num(at(0.5)),
            num(at(0.99)),
            num(d[d.len() - 1]),
        ]);
    }
    table(
        o,
        &[
            "process",
            "span",
            "count",
            "total (ms)",
            "p50 (µs)",
            "p99 (µs)",
            "max (µs)",
        ],
        &rows,
    );
    let other = &trace["otherData"];
    let _ = writeln!(
        o,
        "<p>The trace (<code>trace.json</code>, Chrome Trace Event format) holds {} processes, {} spans and {} message arrows; {} spans left open by a process that was stopped or killed were closed at its last event. To look at it, open <code>ui.perfetto.dev</code> (or <code>chrome://tracing</code>), choose <em>Open trace file</em> and pick trace.json: one track per process, click a span to see its round and message, follow an arrow from a publish to its receipt.</p>",
        other["parts"], other["spans"], other["flows"], other["closed_unfinished"]
    );
}

fn chain_table(o: &mut String, inputs: &Inputs) {
    let Some(ipc) = &inputs.ipc else { return };
    let rows: Vec<Vec<String>> = ipc["chains"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|c| {
            vec![
                c["n"].to_string(),
                num(super::f(&c["chain"]["p50_us"])),
                num(super::f(&c["chain"]["p99_us"])),
                num(super::f(&c["hop"]["p50_us"])),
                num(super::f(&c["hop"]["p99_us"])),
                c["chain"]["n"].to_string(),
            ]
        })
        .collect();
    table(
        o,
        &["n", "chain p50 (µs)", "chain p99", "hop p50", "hop p99", "rounds"],
        &rows,
    );
}

fn hop_table(o: &mut String, inputs: &Inputs) {
    let Some(ipc) = &inputs.ipc else { return };
    let rows: Vec<Vec<String>> = ipc["hops"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|h| {
            vec![
                esc(h["variant"].as_str().unwrap_or("?")),
                esc(h["wait"].as_str().unwrap_or("?")),
                if h["shared_core"].as_bool() == Some(true) {
                    "1".into()
                } else {
                    "2".into()
                },
                esc(h["size"].as_str().unwrap_or("?")),
                h["wire_bytes"].to_string(),
                num(super::f(&h["p50_us"])),
                num(super::f(&h["p99_us"])),
                h["n"].to_string(),
            ]
        })
        .collect();
    table(
        o,
        &[
            "variant",
            "wait",
            "cores",
            "size",
            "wire B",
            "p50 (µs)",
            "p99 (µs)",
            "samples",
        ],
        &rows,
    );
}

fn episodes_table(o: &mut String, inputs: &Inputs) {
    let Some(eps) = inputs.results.as_ref().and_then(|r| r["episodes"].as_array()) else {
        return;
    };
    if eps.is_empty() {
        return;
    }
    let rewards: Vec<f64> = eps.iter().map(|e| super::f(&e["reward"])).collect();
    let kls: Vec<f64> = eps.iter().map(|e| super::f(&e["kl"])).collect();
    let m = crate::experiment::stats::mean_ci(&rewards);
    let kl = crate::experiment::stats::mean_ci(&kls);
    o.push_str("<h2>Episodes</h2>");
    let ci = |m: &crate::experiment::stats::MeanCi| {
        if m.n < 2 {
            format!("{} (one episode)", num(m.mean))
        } else {
            format!("{} ± {}", num(m.mean), num(m.half_width))
        }
    };
    table(
        o,
        &[
            "episodes",
            "reward (team total, mean ± 95% CI)",
            "KL(robot ‖ central), mean",
            "max |η_robot − η_central|",
        ],
        &[vec![
            eps.len().to_string(),
            ci(&m),
            format!("{:.3e}", kl.mean),
            format!(
                "{:.3e}",
                eps.iter().map(|e| super::f(&e["max_deviation"])).fold(0.0, f64::max)
            ),
        ]],
    );
}

fn settings(o: &mut String, run: &Value) {
    if !run.is_object() {
        return;
    }
    o.push_str("<h2>Settings</h2><p>The team specification every process ran with (its fingerprint is a hash of this), and the launcher's options.</p>");
    let spec = serde_json::to_string_pretty(&run["spec"]).unwrap_or_default();
    let _ = writeln!(
        o,
        "<details open><summary>team specification</summary><pre>{}</pre></details>",
        esc(&spec)
    );
    let faults = run["faults"]
        .as_array()
        .map(|a| a.iter().filter_map(|s| s.as_str()).collect::<Vec<_>>().join(" "))
        .unwrap_or_default();
    let _ = writeln!(
        o,
        "<p>Robot fault options: <code>{}</code>. Report written by <code>fedaif report</code> {}.</p>",
        esc(&faults),
        esc(super::version()["package"].as_str().unwrap_or("?"))
    );
}

#[cfg(test)]
mod tests {
    #[test]
    fn dates() {
        assert_eq!(super::unix_date(0), "1970-01-01 00:00 UTC");
        assert_eq!(super::unix_date(1_700_000_000), "2023-11-14 22:13 UTC");
    }
}
