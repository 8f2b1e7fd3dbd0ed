//! `fedaif report DIR`: one self-contained HTML page (`DIR/report.html`, figures
//! embedded, nothing fetched from the network) from what a run wrote into its report
//! directory (`fedaif team --out DIR`, `fedaif soak --out DIR`, `scripts/bench.sh --out
//! DIR`):
//!
//! - `run.json`: the settings (the team specification, the command line), the software
//!   version, the host;
//! - `results.json`: the world's results (episodes, latency percentiles, block sizes,
//!   faults and repairs over time);
//! - `hdr/*.hlog`: the HdrHistogram interval logs of the latencies;
//! - `trace.json`: the timeline (when the run was traced);
//! - `ipc.json`: the IPC benchmark's figures (bench runs).
//!
//! The figures go to `DIR/figures/` as PNG and SVG: the percentile spectrum of each
//! latency histogram (x: 1/(1 − p) on a log axis, as HdrHistogram's plotter draws it),
//! message sizes by block kind, faults and repairs over a soak, a few rounds of the
//! timeline, and for a bench the commitment chain against team size and one hop of
//! fedaif beside raw iceoryx2 and crossbeam.

mod html;
pub mod plots;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hdrhistogram::Histogram;
use serde_json::Value;

use crate::figure::FigureError;
use plots::{Axis, Bar, Bars, Chart, Line, Timeline};

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file could not be read or written.
    #[error("{what} {}: {source}", path.display())]
    Io {
        /// What was being done.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A file is not what the report expects.
    #[error("{}: {what}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// A figure could not be drawn.
    #[error(transparent)]
    Figure(#[from] FigureError),
    /// The directory holds none of the files a report is made from.
    #[error(
        "{}: no run.json, results.json, hdr/, trace.json or ipc.json here (write one with `fedaif team --out DIR`, `fedaif soak --out DIR` or `scripts/bench.sh --out DIR`)",
        .0.display()
    )]
    Nothing(PathBuf),
}

type Result<T> = std::result::Result<T, ReportError>;

/// This build: the package version and the git commit it was built from ("unknown"
/// outside a git checkout).
pub fn version() -> Value {
    serde_json::json!({
        "package": env!("CARGO_PKG_VERSION"),
        "commit": option_env!("FEDAIF_GIT_COMMIT").unwrap_or("unknown"),
    })
}

/// The machine: cores, CPU model, kernel.
pub fn host() -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into());
    serde_json::json!({
        "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "cpu": cpu,
        "kernel": kernel,
    })
}

/// What a report directory holds.
#[derive(Debug, Default)]
pub struct Inputs {
    /// `run.json`.
    pub run: Option<Value>,
    /// `results.json`.
    pub results: Option<Value>,
    /// The histograms of `hdr/*.hlog`, by file stem (`commitment_ns`, ...).
    pub hists: BTreeMap<String, Histogram<u64>>,
    /// `trace.json`.
    pub trace: Option<Value>,
    /// `ipc.json`.
    pub ipc: Option<Value>,
}

fn read_json(path: &Path) -> Result<Option<Value>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => {
            return Err(ReportError::Io {
                what: "reading",
                path: path.into(),
                source,
            });
        }
    };
    serde_json::from_str(&text).map(Some).map_err(|e| ReportError::Format {
        path: path.into(),
        what: format!("not JSON: {e}"),
    })
}

/// The histogram of an HdrHistogram interval log (the intervals added up).
pub fn read_hlog(path: &Path) -> Result<Histogram<u64>> {
    use base64::Engine as _;
    use hdrhistogram::serialization::Deserializer;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
    let bytes = std::fs::read(path).map_err(|source| ReportError::Io {
        what: "reading",
        path: path.into(),
        source,
    })?;
    let bad = |what: String| ReportError::Format {
        path: path.into(),
        what,
    };
    let mut total: Option<Histogram<u64>> = None;
    for entry in IntervalLogIterator::new(&bytes) {
        let entry = entry.map_err(|e| bad(format!("not an interval log: {e:?}")))?;
        let LogEntry::Interval(h) = entry else { continue };
        let raw = base64::engine::general_purpose::STANDARD
            .decode(h.encoded_histogram())
            .map_err(|e| bad(format!("a histogram that is not base64: {e}")))?;
        let h: Histogram<u64> = Deserializer::new()
            .deserialize(&mut std::io::Cursor::new(raw))
            .map_err(|e| bad(format!("a histogram that does not decode: {e:?}")))?;
        match &mut total {
            Some(t) => t
                .add(&h)
                .map_err(|e| bad(format!("histograms of other bounds: {e:?}")))?,
            None => total = Some(h),
        }
    }
    total.ok_or_else(|| bad("no histogram in the log".into()))
}

/// Read what `dir` holds.
pub fn load(dir: &Path) -> Result<Inputs> {
    let mut inputs = Inputs {
        run: read_json(&dir.join("run.json"))?,
        results: read_json(&dir.join("results.json"))?,
        trace: read_json(&dir.join("trace.json"))?,
        ipc: read_json(&dir.join("ipc.json"))?,
        ..Inputs::default()
    };
    if let Ok(entries) = std::fs::read_dir(dir.join("hdr")) {
        let mut paths: Vec<PathBuf> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "hlog"))
            .collect();
        paths.sort();
        for p in paths {
            let stem = p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            inputs.hists.insert(stem, read_hlog(&p)?);
        }
    }
    if inputs.run.is_none()
        && inputs.results.is_none()
        && inputs.hists.is_empty()
        && inputs.trace.is_none()
        && inputs.ipc.is_none()
    {
        return Err(ReportError::Nothing(dir.into()));
    }
    Ok(inputs)
}

/// A figure of the report: where it was drawn and what it shows.
#[derive(Debug, Clone)]
pub struct Figure {
    /// Heading.
    pub title: String,
    /// The PNG (embedded in the page).
    pub png: PathBuf,
    /// The SVG beside it.
    pub svg: PathBuf,
    /// What to read in it.
    pub caption: String,
}

/// The latency histograms of a run, in the order the report shows them: (file stem,
/// name).
pub const LATENCIES: [(&str, &str); 4] = [
    ("commitment_ns", "commitment phase"),
    ("hop_ns", "commitment hop"),
    ("act_step_ns", "act phase per step"),
    ("fusion_ns", "fusion phase"),
];

/// The percentile spectrum of a histogram of nanoseconds: (1/(1 − p), µs), from p = 0
/// to the largest value (placed at p = 1 − 1/count). Samples of 0 ns (a tolerant
/// robot that planned without its predecessor's message records a hop of 0) have no
/// place on the log axis: the line starts at the first positive value.
pub fn spectrum(h: &Histogram<u64>) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    if h.is_empty() {
        return out;
    }
    let last = 1.0 - 1.0 / h.len() as f64;
    for v in h.iter_quantiles(5) {
        let q = v.quantile_iterated_to();
        if q >= last || q >= 1.0 {
            break;
        }
        if v.value_iterated_to() > 0 {
            out.push((1.0 / (1.0 - q), v.value_iterated_to() as f64 / 1e3));
        }
    }
    if h.max() > 0 {
        out.push((h.len().max(2) as f64, h.max() as f64 / 1e3));
    }
    out
}

/// The percentile axis: 1/(1 − p) on a log axis, labelled as percentiles.
fn percentile_axis(count: u64) -> Axis {
    let top = (count.max(10) as f64).max(100.0);
    Axis {
        label: "percentile (log scale of 1/(1 − p))".into(),
        log: true,
        ticks: [
            (1.0, "0%"),
            (2.0, "50%"),
            (10.0, "90%"),
            (100.0, "99%"),
            (1e3, "99.9%"),
            (1e4, "99.99%"),
            (1e5, "99.999%"),
            (1e6, "99.9999%"),
        ]
        .iter()
        .map(|(v, s)| (*v, s.to_string()))
        .collect(),
        range: Some((1.0, top * 1.3)),
    }
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// Draw every figure the inputs allow into `dir` (PNG and SVG).
pub fn figures(dir: &Path, inputs: &Inputs) -> Result<Vec<Figure>> {
    std::fs::create_dir_all(dir).map_err(|source| ReportError::Io {
        what: "creating",
        path: dir.into(),
        source,
    })?;
    let mut out = Vec::new();
    let team = inputs
        .run
        .as_ref()
        .map(|r| {
            format!(
                "{}, {} robots, {}",
                r["testbed_description"].as_str().unwrap_or("?"),
                r["robots"],
                r["arm"].as_str().unwrap_or("?")
            )
        })
        .unwrap_or_default();
    // Latency spectra.
    let lines: Vec<Line> = LATENCIES
        .iter()
        .enumerate()
        .filter_map(|(k, (stem, name))| {
            let h = inputs.hists.get(*stem).filter(|h| h.max() > 0)?;
            Some(Line {
                name: format!("{name} (n = {})", h.len()),
                points: spectrum(h),
                color: Some(k),
                ..Line::default()
            })
        })
        .collect();
    if !lines.is_empty() {
        let count = LATENCIES
            .iter()
            .filter_map(|(s, _)| inputs.hists.get(*s).map(|h| h.len()))
            .max()
            .unwrap_or(0);
        let chart = Chart {
            title: team.clone(),
            x: percentile_axis(count),
            y: Axis::log("latency (µs, log scale)"),
            lines,
        };
        let (png, svg) = plots::draw_charts(&dir.join("latency"), "Latency by percentile", &[chart], (900, 520))?;
        out.push(Figure {
            title: "Latency by percentile".into(),
            png,
            svg,
            caption: "Each line is one HdrHistogram of the run: the latency (y) below which a fraction p of the samples lie, with p on a log scale of 1/(1 − p) so that the tail (99%, 99.9%) gets as much room as the median. The last point of a line is its maximum.".into(),
        });
    }
    // Message sizes by block kind.
    if let Some(kinds) = inputs
        .results
        .as_ref()
        .and_then(|r| r["kinds"].as_object())
        .filter(|k| !k.is_empty())
    {
        let per = |field: &str| -> Vec<f64> {
            kinds
                .values()
                .map(|k| f(&k[field]) / f(&k["blocks"]).max(1.0))
                .collect()
        };
        let bars = Bars {
            title: team.clone(),
            y_label: "bytes per block (mean)".into(),
            x_label: "block kind (blocks seen)".into(),
            categories: kinds.iter().map(|(k, v)| format!("{k} ({})", v["blocks"])).collect(),
            groups: vec![
                ("on the wire (header + indices + values)".into(), per("wire_bytes")),
                (
                    "payload (entries only, as the paper counts)".into(),
                    per("payload_bytes"),
                ),
            ],
        };
        let (png, svg) = plots::draw_bars(&dir.join("blocks"), "Message size by block kind", &bars, (900, 480))?;
        out.push(Figure {
            title: "Message size by block kind".into(),
            png,
            svg,
            caption: "Mean bytes per block of each kind the world saw on the team's block topic; the counts are in the table below.".into(),
        });
    }
    // Faults and repairs over time.
    if let Some(tl) = inputs
        .results
        .as_ref()
        .filter(|r| r["tolerant"].as_bool() == Some(true))
        .and_then(|r| r["timeline"].as_array())
        .filter(|t| t.len() >= 2)
    {
        let series = |field: &str, name: &str, color: usize| Line {
            name: name.into(),
            points: tl.iter().map(|s| (f(&s["elapsed_s"]), f(&s[field]))).collect(),
            color: Some(color),
            ..Line::default()
        };
        let faults = Chart {
            title: "blocks: faults injected and repairs (cumulative)".into(),
            x: Axis::linear("time since the handshake (s)"),
            y: Axis::linear("blocks"),
            lines: vec![
                series("dropped", "lost (injected)", 1),
                series("delayed", "delayed (injected)", 4),
                series("duplicated", "duplicated (injected)", 3),
                series("retransmitted", "retransmitted by robots", 2),
                series("requests", "repair requests", 0),
                series("archive_answers", "answered from the world's archive", 5),
            ],
        };
        let mut crash = vec![
            series("crashes", "crashes detected", 1),
            series("recoveries", "recoveries (rejoined)", 2),
        ];
        crash[1].dashed = true;
        let crashes = Chart {
            title: "robots: crashes and recoveries (cumulative)".into(),
            x: Axis::linear("time since the handshake (s)"),
            y: Axis::linear("robots"),
            lines: crash,
        };
        let (png, svg) = plots::draw_charts(
            &dir.join("soak"),
            "Faults and repairs over the run",
            &[faults, crashes],
            (700, 480),
        )?;
        out.push(Figure {
            title: "Faults and repairs over the run".into(),
            png,
            svg,
            caption: "Cumulative counts after each episode: left, the blocks the robots' fault injectors lost, delayed and duplicated and the repair traffic that made up for them; right, robots presumed dead and admitted again.".into(),
        });
    }
    // A few rounds of the timeline.
    if let Some(tl) = inputs.trace.as_ref().and_then(timeline_window) {
        let (png, svg) = plots::draw_timeline(
            &dir.join("timeline"),
            "Timeline of two rounds",
            &tl,
            (1200, 120 + 46 * tl.tracks.len() as u32),
        )?;
        out.push(Figure {
            title: "Timeline of two rounds".into(),
            png,
            svg,
            caption: "Two rounds from the middle of the run's trace, one row per process; nested spans are drawn narrower, grey lines join a message's publish to its receipt. Open trace.json in Perfetto for the whole run.".into(),
        });
    }
    // The IPC benchmark.
    if let Some(ipc) = &inputs.ipc {
        out.extend(bench_figures(dir, ipc)?);
    }
    Ok(out)
}

fn bench_figures(dir: &Path, ipc: &Value) -> Result<Vec<Figure>> {
    let mut out = Vec::new();
    let chains = ipc["chains"].as_array().cloned().unwrap_or_default();
    if chains.len() >= 2 {
        let line = |part: &str, q: &str, name: &str, color: usize, dashed: bool| Line {
            name: name.into(),
            points: chains.iter().map(|c| (f(&c["n"]), f(&c[part][q]))).collect(),
            markers: true,
            dashed,
            color: Some(color),
        };
        let chart = Chart {
            title: "commitment chain of n processes, no-op planning, blocking".into(),
            x: Axis {
                ticks: chains.iter().map(|c| (f(&c["n"]), c["n"].to_string())).collect(),
                ..Axis::linear("team size n (processes)")
            },
            y: Axis::linear("latency (µs)"),
            lines: vec![
                line("chain", "p50_us", "whole chain, p50", 0, false),
                line("chain", "p99_us", "whole chain, p99", 0, true),
                line("hop", "p50_us", "one hop, p50", 1, false),
                line("hop", "p99_us", "one hop, p99", 1, true),
            ],
        };
        let (png, svg) = plots::draw_charts(
            &dir.join("chain"),
            "Commitment round against team size",
            &[chart],
            (900, 520),
        )?;
        out.push(Figure {
            title: "Commitment round against team size".into(),
            png,
            svg,
            caption: "Robot 0 publishes, each robot wakes the next; the chain is robot n − 1 ready minus robot 0 publishing. Linear in n is the target.".into(),
        });
    }
    let hops = ipc["hops"].as_array().cloned().unwrap_or_default();
    if !hops.is_empty() {
        let mut charts = Vec::new();
        for wait in ["blocking", "spinning"] {
            let mut lines = Vec::new();
            for (k, variant) in ["fedaif", "raw iceoryx2", "crossbeam"].iter().enumerate() {
                let rows: Vec<&Value> = hops
                    .iter()
                    .filter(|h| h["variant"] == *variant && h["wait"] == wait && h["shared_core"] == false)
                    .collect();
                if rows.is_empty() {
                    continue;
                }
                for (q, dashed) in [("p50_us", false), ("p99_us", true)] {
                    lines.push(Line {
                        name: format!("{variant} {}", if dashed { "p99" } else { "p50" }),
                        points: rows.iter().map(|h| (f(&h["wire_bytes"]), f(&h[q]))).collect(),
                        markers: true,
                        dashed,
                        color: Some(k),
                    });
                }
            }
            if !lines.is_empty() {
                charts.push(Chart {
                    title: format!("{wait} receiver"),
                    x: Axis::log("block size on the wire (bytes, log scale)"),
                    y: Axis::log("one-way latency, RTT / 2 (µs, log scale)"),
                    lines,
                });
            }
        }
        if !charts.is_empty() {
            let (png, svg) = plots::draw_charts(
                &dir.join("hop"),
                "One hop: fedaif beside raw iceoryx2 and crossbeam",
                &charts,
                (700, 520),
            )?;
            out.push(Figure {
                title: "One hop: fedaif beside raw iceoryx2 and crossbeam".into(),
                png,
                svg,
                caption: "Ping-pong between two processes pinned to two cores (crossbeam: two threads). fedaif within 1.5x of raw iceoryx2 is the target.".into(),
            });
        }
    }
    Ok(out)
}

/// A span of the trace, matched from its begin and end events.
#[derive(Debug, Clone)]
pub struct TraceSpan {
    /// Process track (the trace's pid).
    pub pid: u64,
    /// Nesting depth.
    pub depth: usize,
    /// Name.
    pub name: String,
    /// Start, µs.
    pub start: f64,
    /// End, µs.
    pub end: f64,
    /// The round, if the span names one.
    pub round: Option<u64>,
}

/// The spans of a trace (begin and end events matched per track) and the names of its
/// process tracks.
pub fn trace_spans(trace: &Value) -> (Vec<TraceSpan>, BTreeMap<u64, String>) {
    let mut names = BTreeMap::new();
    // Open spans per (pid, tid): name, start, round.
    type Open = Vec<(String, f64, Option<u64>)>;
    let mut open: BTreeMap<(u64, u64), Open> = BTreeMap::new();
    let mut spans = Vec::new();
    for e in trace["traceEvents"].as_array().into_iter().flatten() {
        let (pid, tid) = (e["pid"].as_u64().unwrap_or(0), e["tid"].as_u64().unwrap_or(0));
        match e["ph"].as_str() {
            Some("M") if e["name"] == "process_name" => {
                names.insert(pid, e["args"]["name"].as_str().unwrap_or("?").to_string());
            }
            Some("B") => open.entry((pid, tid)).or_default().push((
                e["name"].as_str().unwrap_or("").to_string(),
                f(&e["ts"]),
                e["args"]["round"].as_u64(),
            )),
            Some("E") => {
                let stack = open.entry((pid, tid)).or_default();
                if let Some((name, start, round)) = stack.pop() {
                    spans.push(TraceSpan {
                        pid,
                        depth: stack.len(),
                        name,
                        start,
                        end: f(&e["ts"]),
                        round,
                    });
                }
            }
            _ => {}
        }
    }
    (spans, names)
}

/// The span kind a span's name belongs to (publish and receive spans are named after
/// their message).
pub fn span_kind(name: &str) -> &str {
    for k in ["publish", "receive"] {
        if name.starts_with(k) {
            return k;
        }
    }
    name
}

/// Span kinds in the timeline's colour order ("round" grey, at position 7).
const KINDS: [&str; 10] = [
    "round start",
    "wait",
    "planning",
    "publish",
    "receive",
    "act",
    "fusion",
    "round",
    "repair",
    "round end",
];

/// Two rounds from the middle of the run, as a timeline figure.
fn timeline_window(trace: &Value) -> Option<Timeline> {
    let (spans, names) = trace_spans(trace);
    let world_pid = names.iter().find(|(_, n)| *n == "world").map(|(p, _)| *p)?;
    let mut rounds: Vec<&TraceSpan> = spans
        .iter()
        .filter(|s| s.pid == world_pid && s.name == "round")
        .collect();
    rounds.sort_by(|a, b| a.start.total_cmp(&b.start));
    if rounds.is_empty() {
        return None;
    }
    let k = (rounds.len() / 2).min(rounds.len().saturating_sub(2));
    let (t0, t1) = (rounds[k].start, rounds[(k + 1).min(rounds.len() - 1)].end);
    let pids: Vec<u64> = names.keys().copied().collect();
    let track = |pid: u64| pids.iter().position(|p| *p == pid).unwrap_or(0);
    let bars: Vec<Bar> = spans
        .iter()
        .filter(|s| s.end >= t0 && s.start <= t1)
        .map(|s| Bar {
            track: track(s.pid),
            depth: s.depth,
            start: s.start.max(t0) - t0,
            end: s.end.min(t1) - t0,
            name: span_kind(&s.name).to_string(),
        })
        .collect();
    // Arrows: flow starts and ends in the window.
    let mut starts: BTreeMap<u64, (u64, f64)> = BTreeMap::new();
    let mut arrows = Vec::new();
    for e in trace["traceEvents"].as_array().into_iter().flatten() {
        let ts = f(&e["ts"]);
        let (Some(id), Some(pid)) = (e["id"].as_u64(), e["pid"].as_u64()) else {
            continue;
        };
        match e["ph"].as_str() {
            Some("s") => {
                starts.insert(id, (pid, ts));
            }
            Some("f") => {
                if let Some((p0, s0)) = starts.remove(&id)
                    && s0 >= t0
                    && ts <= t1
                {
                    arrows.push((track(p0), s0 - t0, track(pid), ts - t0));
                }
            }
            _ => {}
        }
    }
    Some(Timeline {
        title: format!(
            "rounds {} and {}",
            rounds[k].round.unwrap_or(0),
            rounds[k].round.unwrap_or(0) + 1
        ),
        tracks: pids.iter().map(|p| names[p].clone()).collect(),
        bars,
        arrows,
        kinds: KINDS.iter().map(|s| s.to_string()).collect(),
    })
}

/// Write the figures and `report.html` into `dir` from what it holds; returns the page.
pub fn write(dir: &Path) -> Result<PathBuf> {
    let inputs = load(dir)?;
    let figures = figures(&dir.join("figures"), &inputs)?;
    let page = html::page(&inputs, &figures)?;
    let path = dir.join("report.html");
    std::fs::write(&path, page).map_err(|source| ReportError::Io {
        what: "writing",
        path: path.clone(),
        source,
    })?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spectrum_runs_from_the_median_to_the_maximum() {
        let mut h = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).unwrap();
        for v in 1..=1000u64 {
            h.record(v * 1000).unwrap();
        }
        let s = spectrum(&h);
        assert_eq!(s.first().unwrap().0, 1.0);
        let last = s.last().unwrap();
        assert_eq!(last.0, 1000.0);
        assert!((last.1 - 1000.0).abs() < 1.0, "{last:?}");
        assert!(s.windows(2).all(|w| w[0].0 <= w[1].0 && w[0].1 <= w[1].1));
        let p50 = s.iter().find(|p| p.0 >= 2.0).unwrap();
        assert!((p50.1 - 500.0).abs() < 10.0, "{p50:?}");
    }

    #[test]
    fn an_empty_directory_says_what_is_missing() {
        let dir = std::env::temp_dir().join(format!("fedaif-report-empty-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let err = write(&dir).unwrap_err();
        assert!(err.to_string().contains("--out DIR"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
