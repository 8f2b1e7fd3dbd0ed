//! A timeline of a team run (`fedaif team --trace FILE`), in the Chrome Trace Event
//! format that Perfetto (ui.perfetto.dev) and chrome://tracing open.
//!
//! Each process records its own part: spans (round, round start, wait, planning,
//! publish, receive, act, fusion, repair, end of episode) and, for every block or
//! control message it publishes or receives, the message's identity. The launcher
//! merges the parts into one file at the end ([`merge`]): one track per process,
//! and a flow arrow from each receipt back to the publish it came from, matched by the
//! message's identity alone ((sender, round, kind) of a block; (robot, round, kind) of
//! a control message), so publisher and receiver never coordinate. Timestamps are
//! `CLOCK_MONOTONIC` ([`monotonic_ns`]), which every process of one host shares, so the
//! tracks line up.
//!
//! Recording is per thread and off unless [`start`] was called: then every call here
//! is one relaxed atomic load and returns (no allocation, no clock read). A process
//! records on the thread that runs its party (one per process in a team).
//!
//! A part file is JSON lines, written through a 64 KiB buffer that is also written out
//! every 250 ms, when the process begins to wait or between rounds. A robot killed in a soak leaves a part
//! cut anywhere, its last line possibly half-written: the merger drops a
//! line that does not parse and everything after it, and **closes** the spans the part
//! left open at the last timestamp it recorded, marking them (`args.unfinished`), so the
//! timeline shows what the robot was doing when it died. Receipts whose publish is not
//! in any part (the publisher's buffered tail was lost with it) get no arrow.

use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::protocol::monotonic_ns;
use super::transport::{Addressee, Fill, Topic, Transport, TransportError};

/// Whether any thread of this process records (the fast path of every call).
static ON: AtomicBool = AtomicBool::new(false);

thread_local! {
    static REC: RefCell<Option<Recorder>> = const { RefCell::new(None) };
}

/// Marks "no round" in a span.
const NO_ROUND: u32 = u32::MAX;

struct Recorder {
    out: BufWriter<File>,
    path: PathBuf,
    failed: bool,
    /// Spans open now.
    depth: u32,
    /// When the buffer was last written out.
    flushed: u64,
    /// The outermost open span is a publish or a receive (not a moment to write out:
    /// the process may be about to act on the message).
    top_message: bool,
}

/// How often a recorder writes its buffer out: at the start of a wait, or at the end of
/// an outermost span other than a publish or receive, once this long has passed (so a
/// killed process loses little of its record).
const FLUSH_EVERY_NS: u64 = 250_000_000;

impl Recorder {
    fn flush_if_due(&mut self, now: u64) {
        if self.failed || now.saturating_sub(self.flushed) < FLUSH_EVERY_NS {
            return;
        }
        self.flushed = now;
        if let Err(e) = self.out.flush() {
            self.failed = true;
            tracing::warn!(
                "trace: writing {} failed ({e}); this process records no more",
                self.path.display()
            );
        }
    }

    fn line(&mut self, args: std::fmt::Arguments<'_>) {
        if self.failed {
            return;
        }
        if let Err(e) = self.out.write_fmt(args).and_then(|()| self.out.write_all(b"\n")) {
            self.failed = true;
            tracing::warn!(
                "trace: writing {} failed ({e}); this process records no more",
                self.path.display()
            );
        }
    }
}

fn with(f: impl FnOnce(&mut Recorder)) {
    if !ON.load(Ordering::Relaxed) {
        return;
    }
    REC.with(|r| {
        if let Some(rec) = r.borrow_mut().as_mut() {
            f(rec);
        }
    });
}

/// Start recording this thread's part into `path` (created or truncated), as the track
/// `party` (`"world"`, `"robot 3"`); `index` orders the tracks (0 for the world, i + 1
/// for robot i).
pub fn start(path: &Path, party: &str, index: u32) -> std::io::Result<()> {
    let mut out = BufWriter::with_capacity(64 * 1024, File::create(path)?);
    let now = monotonic_ns();
    writeln!(
        out,
        "{}",
        serde_json::json!({
            "fedaif_trace_part": 1,
            "party": party,
            "index": index,
            "pid": std::process::id(),
            "start_ns": now,
        })
    )?;
    out.flush()?;
    REC.with(|r| {
        *r.borrow_mut() = Some(Recorder {
            out,
            path: path.to_path_buf(),
            failed: false,
            depth: 0,
            flushed: now,
            top_message: false,
        })
    });
    ON.store(true, Ordering::Relaxed);
    Ok(())
}

/// Whether this thread records.
pub fn enabled() -> bool {
    ON.load(Ordering::Relaxed) && REC.with(|r| r.borrow().is_some())
}

/// Stop recording on this thread and write out what is buffered.
pub fn finish() -> std::io::Result<()> {
    if !ON.load(Ordering::Relaxed) {
        return Ok(());
    }
    match REC.with(|r| r.borrow_mut().take()) {
        Some(mut rec) => rec.out.flush(),
        None => Ok(()),
    }
}

/// Open a span named `name` (of global round `round`, if any); close it with [`end`].
pub fn begin(name: &'static str, round: Option<u32>) {
    with(|r| {
        let ts = monotonic_ns();
        let round = round.unwrap_or(NO_ROUND);
        if r.depth == 0 {
            r.top_message = matches!(name, "publish" | "receive");
        }
        r.depth += 1;
        r.line(format_args!(
            r#"{{"ph":"B","ts":{ts},"name":"{name}","round":{round}}}"#
        ));
        // About to block: a good moment to write out (and a process killed while it
        // waits leaves its open spans in the part).
        if name == "wait" {
            r.flush_if_due(ts);
        }
    });
}

/// Close the innermost open span.
pub fn end() {
    with(|r| {
        let ts = monotonic_ns();
        r.line(format_args!(r#"{{"ph":"E","ts":{ts}}}"#));
        r.depth = r.depth.saturating_sub(1);
        if r.depth == 0 && !r.top_message {
            r.flush_if_due(ts);
        }
    });
}

/// A span that closes when dropped (see [`span`]).
#[must_use = "the span closes when this is dropped"]
pub struct Span(bool);

impl Drop for Span {
    fn drop(&mut self) {
        if self.0 {
            end();
        }
    }
}

/// Open a span that closes when the returned guard is dropped.
pub fn span(name: &'static str, round: Option<u32>) -> Span {
    if !ON.load(Ordering::Relaxed) {
        return Span(false);
    }
    begin(name, round);
    Span(true)
}

/// A guard that closes, when dropped, a span opened earlier with [`begin`] (one that
/// began in another function).
pub fn closing() -> Span {
    Span(ON.load(Ordering::Relaxed))
}

/// The identity of a message, as publisher and receiver both read it from its header:
/// class (`b` block, `c` world → robot, `a` robot → world), kind code, sender of a
/// block or robot of a control message, round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Deserialize)]
struct Key {
    c: char,
    k: u8,
    a: u16,
    r: u32,
}

fn key(topic: Topic, b: &[u8]) -> Option<Key> {
    let u16_at = |o: usize| b.get(o..o + 2).map(|x| u16::from_le_bytes([x[0], x[1]]));
    let u32_at = |o: usize| b.get(o..o + 4).map(|x| u32::from_le_bytes([x[0], x[1], x[2], x[3]]));
    match topic {
        Topic::Blocks if b.starts_with(&crate::wire::MAGIC) => Some(Key {
            c: 'b',
            k: *b.get(7)?,
            a: u16_at(10)?,
            r: u32_at(12)?,
        }),
        Topic::Control | Topic::Actions if b.starts_with(&super::protocol::CONTROL_MAGIC) => Some(Key {
            c: if topic == Topic::Control { 'c' } else { 'a' },
            k: *b.get(6)?,
            a: u16_at(8)?,
            r: u32_at(12)?,
        }),
        _ => None,
    }
}

/// The name of a message's kind, for its publish and receive spans.
fn kind_name(k: &Key) -> &'static str {
    if k.c == 'b' {
        return crate::wire::BlockKind::from_code(k.k).map_or("block", |b| b.name());
    }
    match k.k {
        1 => "Hello",
        2 => "Start",
        3 => "RoundStart",
        4 => "Act",
        5 => "Step",
        6 => "RoundDone",
        7 => "Shutdown",
        8 => "Bye",
        9 => "Ready",
        10 => "Manifest",
        _ => "control",
    }
}

fn message(ph: &str, k: &Key) {
    with(|r| {
        let ts = monotonic_ns();
        let name = kind_name(k);
        let Key { c, k, a, r: round } = *k;
        r.line(format_args!(
            r#"{{"ph":"{ph}","ts":{ts},"name":"{name}","c":"{c}","k":{k},"a":{a},"r":{round}}}"#
        ));
    });
}

/// A transport that records a publish span for every message it sends and a receive
/// span for every message it hands on, with the message's identity for the flow arrows.
/// A process wraps its transport in it only when it records, so a run without a trace
/// pays nothing.
pub struct Traced<'a>(pub &'a mut dyn Transport);

impl Traced<'_> {
    fn send(
        &mut self,
        topic: Topic,
        to: Option<&[Addressee]>,
        len: usize,
        fill: &mut Fill<'_>,
    ) -> Result<(), TransportError> {
        begin("publish", None);
        let mut id = None;
        let mut fill_and_read = |buf: &mut [u8]| {
            fill(buf)?;
            id = key(topic, buf);
            Ok(())
        };
        let r = match to {
            Some(to) => self.0.publish_to(topic, to, len, &mut fill_and_read),
            None => self.0.publish(topic, len, &mut fill_and_read),
        };
        if let (Ok(()), Some(k)) = (&r, id) {
            message("pub", &k);
        }
        end();
        r
    }
}

impl Transport for Traced<'_> {
    fn publish(&mut self, topic: Topic, len: usize, fill: &mut Fill<'_>) -> Result<(), TransportError> {
        self.send(topic, None, len, fill)
    }

    fn publish_to(
        &mut self,
        topic: Topic,
        to: &[Addressee],
        len: usize,
        fill: &mut Fill<'_>,
    ) -> Result<(), TransportError> {
        self.send(topic, Some(to), len, fill)
    }

    fn poll(&mut self, timeout: Duration, on: &mut dyn FnMut(Topic, &[u8])) -> Result<usize, TransportError> {
        self.0.poll(timeout, &mut |topic, bytes| {
            begin("receive", None);
            if let Some(k) = key(topic, bytes) {
                message("rcv", &k);
            }
            on(topic, bytes);
            end();
        })
    }

    fn fault_stats(&self) -> super::faults::FaultStats {
        self.0.fault_stats()
    }
}

/// The part file of a process in a run's trace directory: `world.jsonl`, or
/// `robot-<id>-<pid>.jsonl` (a restarted robot writes a part of its own).
pub fn part_path(dir: &Path, robot: Option<usize>) -> PathBuf {
    match robot {
        None => dir.join("world.jsonl"),
        Some(i) => dir.join(format!("robot-{i}-{}.jsonl", std::process::id())),
    }
}

/// What [`merge`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct MergeStats {
    /// Part files read (one per process).
    pub parts: usize,
    /// Spans written.
    pub spans: u64,
    /// Spans a part left open (its process was killed, or stopped by a signal), closed
    /// by the merger at that part's last timestamp.
    pub closed_unfinished: u64,
    /// Flow arrows (publish → receipt).
    pub flows: u64,
    /// Receipts whose publish is in no part (no arrow).
    pub unmatched_receipts: u64,
    /// Parts whose last line was cut (dropped).
    pub truncated_parts: usize,
}

#[derive(serde::Deserialize)]
struct Header {
    party: String,
    index: u32,
    pid: u32,
}

#[derive(serde::Deserialize)]
struct Line {
    ph: String,
    ts: u64,
    #[serde(default)]
    name: String,
    #[serde(default)]
    round: Option<u32>,
    #[serde(default)]
    c: Option<char>,
    #[serde(default)]
    k: u8,
    #[serde(default)]
    a: u16,
    #[serde(default)]
    r: u32,
}

struct Part {
    header: Header,
    lines: Vec<Line>,
    truncated: bool,
}

fn read_part(path: &Path) -> std::io::Result<Option<Part>> {
    let mut lines = BufReader::new(File::open(path)?).lines();
    let Some(Ok(first)) = lines.next() else {
        return Ok(None);
    };
    let Ok(header) = serde_json::from_str::<Header>(&first) else {
        return Ok(None);
    };
    let mut out = Vec::new();
    let mut truncated = false;
    for l in lines {
        match l.ok().and_then(|l| serde_json::from_str::<Line>(&l).ok()) {
            Some(x) => out.push(x),
            None => {
                truncated = true;
                break;
            }
        }
    }
    Ok(Some(Part {
        header,
        lines: out,
        truncated,
    }))
}

/// Merge the part files in `dir` into one Chrome Trace Event JSON file at `out`.
pub fn merge(dir: &Path, out: &Path, run: &str) -> std::io::Result<MergeStats> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "jsonl"))
        .collect();
    paths.sort();
    let mut parts = Vec::new();
    for p in &paths {
        if let Some(part) = read_part(p)? {
            parts.push(part);
        }
    }
    let mut stats = MergeStats::default();
    std::fs::write(out, render(&parts, run, &mut stats)?)?;
    Ok(stats)
}

/// The merged trace of `parts`, counting into `stats`.
fn render(parts: &[Part], run: &str, stats: &mut MergeStats) -> std::io::Result<String> {
    use serde_json::{Value, json};
    stats.parts = parts.len();
    stats.truncated_parts = parts.iter().filter(|p| p.truncated).count();
    let t0 = parts
        .iter()
        .flat_map(|p| p.lines.first().map(|l| l.ts))
        .min()
        .unwrap_or(0);
    let us = |ts: u64| (ts.saturating_sub(t0)) as f64 / 1e3;
    // Every publish of a message identity, by time: a receipt's arrow starts at the
    // latest publish of its identity at or before it (a retransmission, if any).
    let mut published: HashMap<Key, Vec<(u64, usize)>> = HashMap::new();
    for (i, p) in parts.iter().enumerate() {
        for l in p.lines.iter().filter(|l| l.ph == "pub") {
            if let Some(c) = l.c {
                let k = Key {
                    c,
                    k: l.k,
                    a: l.a,
                    r: l.r,
                };
                published.entry(k).or_default().push((l.ts, i));
            }
        }
    }
    for v in published.values_mut() {
        v.sort_unstable();
    }
    // Flow starts to emit, per (part, publish ts, key): the flow ids.
    let mut starts: BTreeMap<(usize, u64, Key), Vec<u64>> = BTreeMap::new();
    let mut ends: BTreeMap<(usize, usize), u64> = BTreeMap::new();
    let mut next_id = 1u64;
    for (i, p) in parts.iter().enumerate() {
        for (j, l) in p.lines.iter().enumerate().filter(|(_, l)| l.ph == "rcv") {
            let Some(c) = l.c else { continue };
            let k = Key {
                c,
                k: l.k,
                a: l.a,
                r: l.r,
            };
            let from = published.get(&k).and_then(|v| {
                let n = v.partition_point(|&(ts, _)| ts <= l.ts);
                n.checked_sub(1).map(|m| v[m])
            });
            match from {
                Some((ts, src)) if src != i => {
                    starts.entry((src, ts, k)).or_default().push(next_id);
                    ends.insert((i, j), next_id);
                    next_id += 1;
                    stats.flows += 1;
                }
                _ => stats.unmatched_receipts += 1,
            }
        }
    }
    // Tracks: pid orders the processes (world first), tid is the OS process.
    let mut events: Vec<(u64, Value)> = Vec::new();
    let mut meta: Vec<Value> = Vec::new();
    let mut named = std::collections::BTreeSet::new();
    for (i, p) in parts.iter().enumerate() {
        let pid = p.header.index + 1;
        let tid = p.header.pid;
        if named.insert(pid) {
            meta.push(json!({"ph":"M","name":"process_name","pid":pid,"tid":tid,"args":{"name":p.header.party}}));
            meta.push(json!({"ph":"M","name":"process_sort_index","pid":pid,"tid":tid,"args":{"sort_index":pid}}));
        }
        let restarted = parts[..i].iter().any(|q| q.header.index == p.header.index);
        let thread = if restarted {
            format!("pid {tid} (restarted)")
        } else {
            format!("pid {tid}")
        };
        meta.push(json!({"ph":"M","name":"thread_name","pid":pid,"tid":tid,"args":{"name":thread}}));
        let mut open: Vec<(&str, Option<u32>)> = Vec::new();
        let mut pending_name: Option<&str> = None;
        let mut last = 0u64;
        for (j, l) in p.lines.iter().enumerate() {
            last = last.max(l.ts);
            let ts = us(l.ts);
            match l.ph.as_str() {
                "B" => {
                    let round = l.round.filter(|&r| r != NO_ROUND);
                    open.push((l.name.as_str(), round));
                    // A publish or receive span is named after its message, known only
                    // once the message is read: the name is set when the record comes.
                    let mut args = serde_json::Map::new();
                    if let Some(r) = round {
                        args.insert("round".into(), json!(r));
                    }
                    events.push((
                        l.ts,
                        json!({"ph":"B","name":l.name,"cat":"fedaif","ts":ts,"pid":pid,"tid":tid,"args":args}),
                    ));
                    stats.spans += 1;
                }
                "E" => {
                    if let Some((name, _)) = open.pop() {
                        let name = if matches!(name, "publish" | "receive") {
                            pending_name.take().map_or(name.to_string(), |n| format!("{name} {n}"))
                        } else {
                            name.to_string()
                        };
                        events.push((
                            l.ts,
                            json!({"ph":"E","name":name,"cat":"fedaif","ts":ts,"pid":pid,"tid":tid}),
                        ));
                    }
                }
                "pub" | "rcv" => {
                    pending_name = Some(l.name.as_str());
                    let Some(c) = l.c else { continue };
                    let k = Key {
                        c,
                        k: l.k,
                        a: l.a,
                        r: l.r,
                    };
                    if l.ph == "pub" {
                        for id in starts.get(&(i, l.ts, k)).into_iter().flatten() {
                            events.push((
                                l.ts,
                                json!({"ph":"s","name":"message","cat":"flow","id":id,"ts":ts,"pid":pid,"tid":tid}),
                            ));
                        }
                    } else if let Some(id) = ends.get(&(i, j)) {
                        events.push((l.ts, json!({"ph":"f","bp":"e","name":"message","cat":"flow","id":id,"ts":ts,"pid":pid,"tid":tid})));
                    }
                    // The span's name and arguments: the message.
                    if let Some((_, v)) = events
                        .iter_mut()
                        .rev()
                        .find(|(_, v)| v["ph"] == "B" && v["pid"] == pid && v["tid"] == tid)
                    {
                        v["args"]["message"] = json!(format!(
                            "{} {} of {} {}, round {}",
                            if c == 'b' { "block" } else { "control" },
                            l.name,
                            if c == 'b' { "sender" } else { "robot" },
                            l.a,
                            l.r
                        ));
                    }
                }
                _ => {}
            }
        }
        // Spans a killed process left open end where its record ends.
        while let Some((name, _)) = open.pop() {
            stats.closed_unfinished += 1;
            events.push((
                last,
                json!({"ph":"E","name":name,"cat":"fedaif","ts":us(last),"pid":pid,"tid":tid,"args":{"unfinished":true}}),
            ));
        }
    }
    // B events carry the generic name until here: rename publish/receive spans after
    // their closing event's name so both ends agree.
    let mut stacks: HashMap<(u64, u64), Vec<usize>> = HashMap::new();
    for idx in 0..events.len() {
        let v = &events[idx].1;
        let track = (v["pid"].as_u64().unwrap_or(0), v["tid"].as_u64().unwrap_or(0));
        match v["ph"].as_str() {
            Some("B") => stacks.entry(track).or_default().push(idx),
            Some("E") => {
                if let Some(b) = stacks.get_mut(&track).and_then(|s| s.pop()) {
                    let name = events[idx].1["name"].clone();
                    events[b].1["name"] = name;
                }
            }
            _ => {}
        }
    }
    events.sort_by_key(|(ts, _)| *ts);
    let mut all = meta;
    all.extend(events.into_iter().map(|(_, v)| v));
    let doc = json!({
        "traceEvents": all,
        "displayTimeUnit": "ns",
        "otherData": {
            "producer": format!("fedaif {}", env!("CARGO_PKG_VERSION")),
            "run": run,
            "clock": "CLOCK_MONOTONIC, microseconds from the first event",
            "parts": stats.parts,
            "spans": stats.spans,
            "closed_unfinished": stats.closed_unfinished,
            "flows": stats.flows,
            "unmatched_receipts": stats.unmatched_receipts,
            "truncated_parts": stats.truncated_parts,
        },
    });
    Ok(serde_json::to_string(&doc)? + "\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) {
        std::fs::write(dir.join(name), text).unwrap();
    }

    /// Two parts: flows join a publish and its receipt by identity; a part cut mid-line
    /// (a killed robot) has its open spans closed and its last line dropped.
    #[test]
    fn merge_pairs_flows_and_closes_a_killed_part() {
        let dir = std::env::temp_dir().join(format!("fedaif-trace-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        write(
            &dir,
            "world.jsonl",
            concat!(
                r#"{"fedaif_trace_part":1,"party":"world","index":0,"pid":10,"start_ns":0}"#,
                "\n",
                r#"{"ph":"B","ts":1000,"name":"round","round":0}"#,
                "\n",
                r#"{"ph":"B","ts":1100,"name":"publish","round":4294967295}"#,
                "\n",
                r#"{"ph":"pub","ts":1150,"name":"RoundStart","c":"c","k":3,"a":0,"r":0}"#,
                "\n",
                r#"{"ph":"E","ts":1200}"#,
                "\n",
                r#"{"ph":"E","ts":9000}"#,
                "\n"
            ),
        );
        write(
            &dir,
            "robot-0-11.jsonl",
            concat!(
                r#"{"fedaif_trace_part":1,"party":"robot 0","index":1,"pid":11,"start_ns":0}"#,
                "\n",
                r#"{"ph":"B","ts":1300,"name":"receive","round":4294967295}"#,
                "\n",
                r#"{"ph":"rcv","ts":1310,"name":"RoundStart","c":"c","k":3,"a":0,"r":0}"#,
                "\n",
                r#"{"ph":"E","ts":1320}"#,
                "\n",
                r#"{"ph":"B","ts":1400,"name":"round","round":0}"#,
                "\n",
                r#"{"ph":"B","ts":1500,"name":"planning","round":0}"#,
                "\n",
                r#"{"ph":"E","ts":16"#
            ),
        );
        let out = dir.join("trace.json");
        let stats = merge(&dir, &out, "test").unwrap();
        assert_eq!(stats.parts, 2);
        assert_eq!(stats.flows, 1);
        assert_eq!(stats.closed_unfinished, 2);
        assert_eq!(stats.truncated_parts, 1);
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        let ev = v["traceEvents"].as_array().unwrap();
        let names: Vec<&str> = ev
            .iter()
            .filter(|e| e["ph"] == "B")
            .map(|e| e["name"].as_str().unwrap())
            .collect();
        assert!(
            names.contains(&"publish RoundStart") && names.contains(&"receive RoundStart"),
            "{names:?}"
        );
        let s = ev.iter().find(|e| e["ph"] == "s").unwrap();
        let f = ev.iter().find(|e| e["ph"] == "f").unwrap();
        assert_eq!(s["id"], f["id"]);
        assert_eq!(s["pid"], 1);
        assert_eq!(f["pid"], 2);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Off, a span is a no-op.
    #[test]
    fn off_records_nothing() {
        assert!(!enabled());
        let s = span("x", None);
        assert!(!s.0);
    }
}
