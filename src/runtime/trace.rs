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
//! A part file is a JSON header line and then fixed-size binary records (so that
//! recording a span is two clock reads and two 20-byte copies), written through a
//! 64 KiB buffer that is also written out
//! every 250 ms, when the process begins to wait or between rounds. A robot killed in a soak leaves a part
//! cut anywhere, its last record possibly half-written: the merger drops a
//! partial record, and **closes** the spans the part
//! left open at the last timestamp it recorded, marking them (`args.unfinished`), so the
//! timeline shows what the robot was doing when it died. Receipts whose publish is not
//! in any part (the publisher's buffered tail was lost with it) get no arrow.

use std::cell::RefCell;
use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::protocol::monotonic_ns;
use super::transport::{Addressee, Fill, Origin, Topic, Transport, TransportError};

/// Whether any thread of this process records (the fast path of every call).
static ON: AtomicBool = AtomicBool::new(false);

thread_local! {
    static REC: RefCell<Option<Recorder>> = const { RefCell::new(None) };
}

/// Marks "no round" in a span.
const NO_ROUND: u32 = u32::MAX;

/// A part file is a JSON header line, then records of this many bytes, little-endian:
/// timestamp (u64 ns), operation (u8: 0 begin, 1 end, 2 begin of a message span, 3 end
/// of a message span), span name (u8, an index into [`NAMES`]), message class (u8: `b`,
/// `c`, `a`, or 0), message kind code (u8), sender or robot (u16), 2 bytes of zeros, and
/// the round (u32: the span's, or the message's). Binary, so that recording costs a
/// clock read and a 20-byte copy; the merger writes the JSON.
const RECORD: usize = 20;

/// The span names a record can carry (by index).
const NAMES: [&str; 13] = [
    "span",
    "round",
    "round start",
    "wait",
    "planning",
    "publish",
    "receive",
    "act",
    "fusion",
    "repair",
    "round end",
    "end of episode",
    "handshake",
];

fn name_id(name: &str) -> u8 {
    NAMES.iter().position(|n| *n == name).map_or(0, |k| k as u8)
}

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

    /// Append one record (see [`RECORD`]).
    fn record(&mut self, ts: u64, op: u8, name: u8, key: Option<&Key>, round: u32) {
        if self.failed {
            return;
        }
        let mut rec = [0u8; RECORD];
        rec[..8].copy_from_slice(&ts.to_le_bytes());
        rec[8] = op;
        rec[9] = name;
        let round = match key {
            Some(k) => {
                rec[10] = k.c as u8;
                rec[11] = k.k;
                rec[12..14].copy_from_slice(&k.a.to_le_bytes());
                k.r
            }
            None => round,
        };
        rec[16..20].copy_from_slice(&round.to_le_bytes());
        if let Err(e) = self.out.write_all(&rec) {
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
        r.record(ts, 0, name_id(name), None, round);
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
        r.record(ts, 1, 0, None, NO_ROUND);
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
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

/// A message's line: the begin of a receive span (the message is known before it is
/// handed on) or the end of a publish span (known once it is written), with its
/// identity. `ph` is "B" or "E".
fn message(ph: &str, m: &'static str, k: &Key) {
    with(|r| {
        let ts = monotonic_ns();
        if ph == "B" {
            if r.depth == 0 {
                r.top_message = true;
            }
            r.depth += 1;
        }
        r.record(ts, if ph == "B" { 2 } else { 3 }, name_id(m), Some(k), NO_ROUND);
        if ph == "E" {
            r.depth = r.depth.saturating_sub(1);
            if r.depth == 0 && !r.top_message {
                r.flush_if_due(ts);
            }
        }
    });
}

/// A transport that records a publish span for every message it sends and a receive
/// span for every message it hands on, with the message's identity for the flow arrows
/// (two clock reads and two lines per message). A process wraps its transport in it
/// only when it records, so a run without a trace pays nothing.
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
        let r = self.0.publish_for(topic, to, len, &mut fill_and_read);
        match (&r, id) {
            (Ok(()), Some(k)) => message("E", "publish", &k),
            _ => end(),
        }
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

    fn poll_from(
        &mut self,
        timeout: Duration,
        on: &mut dyn FnMut(Topic, Origin, &[u8]),
    ) -> Result<usize, TransportError> {
        self.0.poll_from(timeout, &mut |topic, origin, bytes| {
            match key(topic, bytes) {
                Some(k) => message("B", "receive", &k),
                None => begin("receive", None),
            }
            on(topic, origin, bytes);
            end();
        })
    }

    fn reconnect(&mut self) -> Result<(), TransportError> {
        self.0.reconnect()
    }

    fn block_publisher(&self) -> Option<u128> {
        self.0.block_publisher()
    }

    fn fault_stats(&self) -> super::faults::FaultStats {
        self.0.fault_stats()
    }
}

/// The part file of a process in a run's trace directory: `world.part`, or
/// `robot-<id>-<pid>.part` (a restarted robot writes a part of its own).
pub fn part_path(dir: &Path, robot: Option<usize>) -> PathBuf {
    match robot {
        None => dir.join("world.part"),
        Some(i) => dir.join(format!("robot-{i}-{}.part", std::process::id())),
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

/// A record of a part, decoded.
struct Line {
    ph: &'static str,
    ts: u64,
    name: &'static str,
    /// A span's round (not a message span's).
    round: Option<u32>,
    /// A message span's message.
    key: Option<Key>,
}

struct Part {
    header: Header,
    lines: Vec<Line>,
    truncated: bool,
}

fn read_part(path: &Path) -> std::io::Result<Option<Part>> {
    let bytes = std::fs::read(path)?;
    let Some(nl) = bytes.iter().position(|&b| b == b'\n') else {
        return Ok(None);
    };
    let Ok(header) = serde_json::from_slice::<Header>(&bytes[..nl]) else {
        return Ok(None);
    };
    let body = &bytes[nl + 1..];
    let mut lines = Vec::with_capacity(body.len() / RECORD);
    for rec in body.chunks_exact(RECORD) {
        let ts = u64::from_le_bytes(rec[..8].try_into().expect("8 bytes"));
        let (op, name) = (rec[8], NAMES.get(usize::from(rec[9])).copied().unwrap_or("span"));
        let round = u32::from_le_bytes(rec[16..20].try_into().expect("4 bytes"));
        let key = (op >= 2).then(|| Key {
            c: char::from(rec[10]),
            k: rec[11],
            a: u16::from_le_bytes([rec[12], rec[13]]),
            r: round,
        });
        lines.push(Line {
            ph: if op % 2 == 0 { "B" } else { "E" },
            ts,
            name,
            round: key.is_none().then_some(round),
            key,
        });
    }
    Ok(Some(Part {
        header,
        lines,
        truncated: body.len() % RECORD != 0,
    }))
}

/// Merge the part files in `dir` into one Chrome Trace Event JSON file at `out`.
pub fn merge(dir: &Path, out: &Path, run: &str) -> std::io::Result<MergeStats> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "part"))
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

/// A publish or receive span of a part: (part, line of its end), its message's
/// identity and kind name, and the middle of the span (µs before the shift), where its
/// flow event goes.
struct Msg {
    part: usize,
    end_line: usize,
    publish: bool,
    key: Key,
    name: &'static str,
    mid: u64,
}

/// The message spans of a part, from begin and end lines matched by nesting.
fn messages(i: usize, p: &Part) -> Vec<Msg> {
    let mut out = Vec::new();
    let mut open: Vec<&Line> = Vec::new();
    for (j, l) in p.lines.iter().enumerate() {
        match l.ph {
            "B" => open.push(l),
            "E" => {
                let Some(b) = open.pop() else { continue };
                if let Some(key) = l.key.or(b.key) {
                    out.push(Msg {
                        part: i,
                        end_line: j,
                        publish: b.name == "publish",
                        key,
                        name: kind_name(&key),
                        mid: b.ts + (l.ts.saturating_sub(b.ts)) / 2,
                    });
                }
            }
            _ => {}
        }
    }
    out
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
    let msgs: Vec<Msg> = parts.iter().enumerate().flat_map(|(i, p)| messages(i, p)).collect();
    // Every publish of a message identity, by time: a receipt's arrow starts at the
    // latest publish of its identity before it (a retransmission, if any).
    let mut published: HashMap<Key, Vec<(u64, usize)>> = HashMap::new();
    for (n, m) in msgs.iter().enumerate().filter(|(_, m)| m.publish) {
        published.entry(m.key).or_default().push((m.mid, n));
    }
    for v in published.values_mut() {
        v.sort_unstable();
    }
    // Flow events by (part, end line of the span): (id, start or end).
    let mut flows: HashMap<(usize, usize), Vec<(u64, bool)>> = HashMap::new();
    let mut next_id = 1u64;
    for m in msgs.iter().filter(|m| !m.publish) {
        let from = published.get(&m.key).and_then(|v| {
            let n = v.partition_point(|&(ts, _)| ts <= m.mid);
            n.checked_sub(1).map(|k| v[k].1)
        });
        match from.map(|n| &msgs[n]) {
            Some(src) if src.part != m.part => {
                flows.entry((src.part, src.end_line)).or_default().push((next_id, true));
                flows.entry((m.part, m.end_line)).or_default().push((next_id, false));
                next_id += 1;
                stats.flows += 1;
            }
            _ => stats.unmatched_receipts += 1,
        }
    }
    let by_end: HashMap<(usize, usize), &Msg> = msgs.iter().map(|m| ((m.part, m.end_line), m)).collect();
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
        // Open spans: (name, index of the begin event).
        let mut open: Vec<(String, usize)> = Vec::new();
        let mut last = 0u64;
        for (j, l) in p.lines.iter().enumerate() {
            last = last.max(l.ts);
            let ts = us(l.ts);
            match l.ph {
                "B" => {
                    let mut args = serde_json::Map::new();
                    if let Some(r) = l.round.filter(|&r| r != NO_ROUND) {
                        args.insert("round".into(), json!(r));
                    }
                    open.push((l.name.to_string(), events.len()));
                    events.push((
                        l.ts,
                        json!({"ph":"B","name":l.name,"cat":"fedaif","ts":ts,"pid":pid,"tid":tid,"args":args}),
                    ));
                    stats.spans += 1;
                }
                "E" => {
                    let Some((mut name, b)) = open.pop() else { continue };
                    // A message span is named after its message, known at its end.
                    if let Some(m) = by_end.get(&(i, j)) {
                        let (kind, mid, Key { c, a, r, .. }) = (m.name, m.mid, m.key);
                        name = format!("{name} {kind}");
                        let v = &mut events[b].1;
                        v["name"] = json!(name);
                        v["args"]["message"] = json!(format!(
                            "{} {kind} of {} {a}, round {r}",
                            if c == 'b' { "block" } else { "control message" },
                            if c == 'b' { "sender" } else { "robot" },
                        ));
                        for &(id, start) in flows.get(&(i, j)).into_iter().flatten() {
                            let ph = if start { "s" } else { "f" };
                            let mut f =
                                json!({"ph":ph,"name":"message","cat":"flow","id":id,"ts":us(mid),"pid":pid,"tid":tid});
                            if !start {
                                f["bp"] = json!("e");
                            }
                            events.push((mid, f));
                        }
                    }
                    events.push((
                        l.ts,
                        json!({"ph":"E","name":name,"cat":"fedaif","ts":ts,"pid":pid,"tid":tid}),
                    ));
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

    /// Two parts recorded by the recorder on two threads: the merger joins a publish
    /// and its receipt by identity; a part cut mid-record (a killed robot) has its
    /// partial record dropped and its open spans closed.
    #[test]
    fn merge_pairs_flows_and_closes_a_killed_part() {
        let dir = std::env::temp_dir().join(format!("fedaif-trace-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let key = Key {
            c: 'c',
            k: 3,
            a: 0,
            r: 0,
        };
        let d = dir.clone();
        std::thread::spawn(move || {
            start(&d.join("world.part"), "world", 0).unwrap();
            assert!(enabled());
            begin("round", Some(0));
            begin("publish", None);
            message("E", "publish", &key);
            end();
            finish().unwrap();
        })
        .join()
        .unwrap();
        let robot = dir.join("robot-0-11.part");
        let r = robot.clone();
        std::thread::spawn(move || {
            start(&r, "robot 0", 1).unwrap();
            message("B", "receive", &key);
            end();
            begin("round", Some(0));
            let _planning = span("planning", Some(0));
            finish().unwrap();
        })
        .join()
        .unwrap();
        // Killed while writing a record.
        std::fs::OpenOptions::new()
            .append(true)
            .open(&robot)
            .unwrap()
            .write_all(&[1, 2, 3, 4, 5, 6, 7])
            .unwrap();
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

    /// Off (this thread never started), nothing is recorded.
    #[test]
    fn off_records_nothing() {
        assert!(!enabled());
        let _s = span("x", None);
        assert!(finish().is_ok());
    }
}
