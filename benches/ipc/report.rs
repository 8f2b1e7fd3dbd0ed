//! The Markdown report of one run: tables, hdrhistogram percentiles and the verdicts on
//! the targets of issue 6.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::time::Duration;

use hdrhistogram::Histogram;

use super::bw::BwResult;
use super::common::Size;
use super::cpu::CpuResult;
use super::hop::Wait;

/// The hop variant of fedaif's Zenoh transport (cargo feature `zenoh`).
pub const ZENOH: &str = "fedaif over Zenoh";

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct HopKey {
    pub variant: &'static str,
    pub wait: Wait,
    /// Both processes pinned to one core (else to two).
    pub shared: bool,
}

impl HopKey {
    pub fn new(variant: &'static str, wait: Wait, shared: bool) -> Self {
        Self { variant, wait, shared }
    }
}

pub struct Chain {
    pub n: usize,
    /// Per round: robot n − 1 ready minus robot 0 publishing (ns).
    pub chain: Vec<u64>,
    /// Every single hop i − 1 → i of every round (ns).
    pub hops: Vec<u64>,
}

/// One (team size, wait mode) of part 5: the no-op chain and a RockSample team.
pub struct Mode {
    pub mode: &'static str,
    pub chain: Chain,
    /// The team report's `latency_us` (percentiles in µs per phase).
    pub team: serde_json::Value,
}

pub struct Bandwidth {
    pub variant: &'static str,
    pub n: usize,
    pub subs: Vec<BwResult>,
}

pub struct Cpu {
    pub period_ms: Option<u64>,
    pub wait: Wait,
    pub r: CpuResult,
}

#[derive(Default)]
pub struct Report {
    pub quick: bool,
    pub sizes: Vec<Size>,
    /// Round trips in ns per size.
    pub hops: BTreeMap<HopKey, Vec<Vec<u64>>>,
    /// One-way p50 in ns per round and size: the variants of a round run back to back,
    /// so a round's fedaif / raw ratio is paired in time (see [`Report::paired`]).
    pub hop_rounds: BTreeMap<HopKey, Vec<Vec<f64>>>,
    /// Whether the hop pairs were pinned to CPUs.
    pub pinned: bool,
    pub chains: Vec<Chain>,
    /// The same chains over fedaif's Zenoh transport (loopback TCP, through a world).
    pub zenoh_chains: Vec<Chain>,
    pub bandwidth: Vec<Bandwidth>,
    pub cpu: Vec<Cpu>,
    pub modes: Vec<Mode>,
    pub cleaned: usize,
    pub files_before: Vec<String>,
    pub files_after: Vec<String>,
    pub elapsed: Duration,
}

/// Percentiles of a sample set, in ns.
#[derive(Debug, Clone, Copy, Default)]
pub struct Q {
    pub n: u64,
    pub min: f64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub p9999: f64,
    pub max: f64,
}

pub fn q(v: &[u64], scale: f64) -> Q {
    let mut h = Histogram::<u64>::new_with_bounds(1, 3_600_000_000_000, 3).expect("valid bounds");
    for &x in v {
        h.saturating_record(x.max(1));
    }
    if h.is_empty() {
        return Q::default();
    }
    let at = |p: f64| h.value_at_quantile(p) as f64 * scale;
    Q {
        n: h.len(),
        min: h.min() as f64 * scale,
        p50: at(0.5),
        p90: at(0.9),
        p99: at(0.99),
        p999: at(0.999),
        p9999: at(0.9999),
        max: h.max() as f64 * scale,
    }
}

/// µs with three significant figures.
fn us(ns: f64) -> String {
    let u = ns / 1000.0;
    if u.is_nan() {
        "–".to_string()
    } else if u.abs() >= 100.0 {
        format!("{u:.0}")
    } else if u.abs() >= 10.0 {
        format!("{u:.1}")
    } else {
        format!("{u:.2}")
    }
}

fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 { a / b } else { f64::NAN }
}

/// Least squares y = a + b x; returns (a, b, R²).
fn fit(xs: &[f64], ys: &[f64]) -> (f64, f64, f64) {
    let n = xs.len() as f64;
    let mx = xs.iter().sum::<f64>() / n;
    let my = ys.iter().sum::<f64>() / n;
    let sxy: f64 = xs.iter().zip(ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
    let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    let a = my - b * mx;
    let ss_res: f64 = xs.iter().zip(ys).map(|(x, y)| (y - a - b * x).powi(2)).sum();
    let ss_tot: f64 = ys.iter().map(|y| (y - my).powi(2)).sum();
    let r2 = if ss_tot > 0.0 { 1.0 - ss_res / ss_tot } else { 1.0 };
    (a, b, r2)
}

impl Report {
    /// One-way percentiles (RTT / 2) of `variant` in `wait` for size `k`.
    fn one_way(&self, variant: &'static str, wait: Wait, k: usize) -> Q {
        self.one_way_on(variant, wait, false, k)
    }

    fn one_way_on(&self, variant: &'static str, wait: Wait, shared: bool, k: usize) -> Q {
        self.hops
            .get(&HopKey::new(variant, wait, shared))
            .and_then(|v| v.get(k))
            .map_or_else(Q::default, |v| q(v, 0.5))
    }

    /// The figures of the run as JSON (`--json PATH`), for `fedaif report`: one-way
    /// percentiles per hop variant and size, chain percentiles per team size, in µs.
    pub fn json(&self) -> serde_json::Value {
        let pct = |q: &Q| {
            serde_json::json!({
                "n": q.n, "p50_us": q.p50 / 1e3, "p90_us": q.p90 / 1e3, "p99_us": q.p99 / 1e3,
                "p999_us": q.p999 / 1e3, "max_us": q.max / 1e3,
            })
        };
        let mut hops = Vec::new();
        for (key, per_size) in &self.hops {
            for (k, v) in per_size.iter().enumerate() {
                let Some(size) = self.sizes.get(k) else { continue };
                let mut row = pct(&q(v, 0.5));
                row["variant"] = key.variant.into();
                row["wait"] = key.wait.name().into();
                row["shared_core"] = key.shared.into();
                row["size"] = size.label.into();
                row["wire_bytes"] = size.wire.into();
                hops.push(row);
            }
        }
        let chain_json = |chains: &[Chain]| -> Vec<serde_json::Value> {
            chains
                .iter()
                .map(|c| {
                    serde_json::json!({
                        "n": c.n,
                        "chain": pct(&q(&c.chain, 1.0)),
                        "hop": pct(&q(&c.hops, 1.0)),
                    })
                })
                .collect()
        };
        let chains = chain_json(&self.chains);
        let zenoh_chains = chain_json(&self.zenoh_chains);
        let modes: Vec<serde_json::Value> = self
            .modes
            .iter()
            .map(|m| {
                serde_json::json!({
                    "mode": m.mode,
                    "n": m.chain.n,
                    "chain": pct(&q(&m.chain.chain, 1.0)),
                    "chain_hop": pct(&q(&m.chain.hops, 1.0)),
                    "team": m.team,
                })
            })
            .collect();
        serde_json::json!({
            "quick": self.quick,
            "pinned": self.pinned,
            "elapsed_s": self.elapsed.as_secs_f64(),
            "hops": hops,
            "chains": chains,
            "zenoh_chains": zenoh_chains,
            "modes": modes,
        })
    }

    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let mode = if self.quick {
            "quick mode (tiny counts: a smoke test, not a measurement)"
        } else {
            "full mode"
        };
        let _ = writeln!(s, "# IPC benchmarks (`cargo bench --bench ipc`), {mode}\n");
        let _ = writeln!(
            s,
            "Wall time of the run: {:.1} s. Latencies in µs. Every variant moves the same bytes: the \
             length on the wire of the fedaif block nearest to the nominal size (f64 planned readings, \
             32-byte header; the smallest block, 1 entry, is 48 B for the nominal 7 B).\n",
            self.elapsed.as_secs_f64()
        );
        let _ = writeln!(
            s,
            "| size | nominal bytes | block entries | bytes on the wire |\n|---|---:|---:|---:|"
        );
        for z in &self.sizes {
            let _ = writeln!(s, "| {} | {} | {} | {} |", z.label, z.nominal, z.entries, z.wire);
        }
        let _ = writeln!(s);
        self.hop_tables(&mut s);
        self.chain_table(&mut s);
        self.zenoh_chain_table(&mut s);
        self.bandwidth_table(&mut s);
        self.cpu_table(&mut s);
        self.modes_table(&mut s);
        self.targets(&mut s);
        self.files(&mut s);
        s
    }

    fn modes_table(&self, s: &mut String) {
        if self.modes.is_empty() {
            return;
        }
        let _ = writeln!(
            s,
            "## 5. Wait modes: the no-op chain beside a RockSample team (`fedaif team --wait-mode`)\n\n\
             Chain: part 2's chain in that wait mode. Team: `fedaif team --robots n --seed 1`, its \
             commitment phase (round start to the last robot's anticipated message, so one hop more \
             than the chain, plus planning) and its hop. µs, p50 / p99.\n"
        );
        let _ = writeln!(
            s,
            "| n | wait mode | chain | chain hop | team commitment phase | team hop | team rounds |\n|---:|---|---:|---:|---:|---:|---:|"
        );
        let team = |v: &serde_json::Value, k: &str| {
            let f = |p: &str| v[k][p].as_f64().map_or("–".to_string(), |u| us(u * 1e3));
            format!("{} / {}", f("p50"), f("p99"))
        };
        for m in &self.modes {
            let (c, h) = (q(&m.chain.chain, 1.0), q(&m.chain.hops, 1.0));
            let _ = writeln!(
                s,
                "| {} | {} | {} / {} | {} / {} | {} | {} | {} |",
                m.chain.n,
                m.mode,
                us(c.p50),
                us(c.p99),
                us(h.p50),
                us(h.p99),
                team(&m.team, "commitment"),
                team(&m.team, "hop"),
                m.team["commitment"]["count"].as_u64().unwrap_or(0),
            );
        }
        let _ = writeln!(s);
    }

    fn hop_tables(&self, s: &mut String) {
        let _ = writeln!(s, "## 1. One hop: two processes, ping-pong, one-way = RTT / 2 (µs)\n");
        let _ = writeln!(
            s,
            "{}\n",
            if self.pinned {
                "The two processes of a pair are pinned to CPUs 0 and 1 (`taskset`); the crossbeam \
                 threads are not pinned."
            } else {
                "Not pinned (no `taskset` or one CPU): the scheduler decides whether a pair shares a core."
            }
        );
        for wait in [Wait::Block, Wait::Spin] {
            let _ = writeln!(s, "### {}, separate cores\n", wait.name());
            let _ = writeln!(
                s,
                "| size | bytes | fedaif p50 | p99 | p99.9 | raw iceoryx2 p50 | p99 | p99.9 | crossbeam (threads) p50 | p99 | p99.9 | fedaif/raw p50 | fedaif/raw p99 |"
            );
            let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
            for (k, z) in self.sizes.iter().enumerate() {
                let f = self.one_way("fedaif", wait, k);
                let r = self.one_way("raw iceoryx2", wait, k);
                let c = self.one_way("crossbeam", wait, k);
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.2} | {:.2} |",
                    z.label,
                    z.wire,
                    us(f.p50),
                    us(f.p99),
                    us(f.p999),
                    us(r.p50),
                    us(r.p99),
                    us(r.p999),
                    us(c.p50),
                    us(c.p99),
                    us(c.p999),
                    ratio(f.p50, r.p50),
                    ratio(f.p99, r.p99),
                );
            }
            let _ = writeln!(s);
        }
        if self.hops.keys().any(|k| k.variant == ZENOH) {
            let _ = writeln!(
                s,
                "### fedaif over Zenoh (loopback TCP, the world's endpoint and a client robot), blocking, separate cores\n"
            );
            let _ = writeln!(
                s,
                "| size | bytes | Zenoh p50 | p99 | p99.9 | iceoryx2 p50 | p99 | p99.9 | Zenoh/iceoryx2 p50 | Zenoh/iceoryx2 p99 |"
            );
            let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
            for (k, z) in self.sizes.iter().enumerate() {
                let zn = self.one_way(ZENOH, Wait::Block, k);
                let f = self.one_way("fedaif", Wait::Block, k);
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} | {} | {} | {} | {:.2} | {:.2} |",
                    z.label,
                    z.wire,
                    us(zn.p50),
                    us(zn.p99),
                    us(zn.p999),
                    us(f.p50),
                    us(f.p99),
                    us(f.p999),
                    ratio(zn.p50, f.p50),
                    ratio(zn.p99, f.p99),
                );
            }
            let _ = writeln!(s);
        }
        let stb = Wait::SpinThenBlock(50);
        let _ = writeln!(s, "### fedaif: blocking vs {} vs spinning (one-way, µs)\n", stb.name());
        let _ = writeln!(
            s,
            "| size | blocking p50 | p99 | spin-then-block p50 | p99 | spinning p50 | p99 |"
        );
        let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|");
        for (k, z) in self.sizes.iter().enumerate() {
            let b = self.one_way("fedaif", Wait::Block, k);
            let t = self.one_way("fedaif", stb, k);
            let p = self.one_way("fedaif", Wait::Spin, k);
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} |",
                z.label,
                us(b.p50),
                us(b.p99),
                us(t.p50),
                us(t.p99),
                us(p.p50),
                us(p.p99)
            );
        }
        let _ = writeln!(s);
        if self.pinned {
            let _ = writeln!(s, "### blocking, both processes on one core (one-way, µs)\n");
            let _ = writeln!(
                s,
                "| size | fedaif p50 | p99 | p99.9 | raw iceoryx2 p50 | p99 | p99.9 | fedaif/raw p50 | fedaif/raw p99 |"
            );
            let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---:|---:|");
            for (k, z) in self.sizes.iter().enumerate() {
                let f = self.one_way_on("fedaif", Wait::Block, true, k);
                let r = self.one_way_on("raw iceoryx2", Wait::Block, true, k);
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} | {} | {} | {:.2} | {:.2} |",
                    z.label,
                    us(f.p50),
                    us(f.p99),
                    us(f.p999),
                    us(r.p50),
                    us(r.p99),
                    us(r.p999),
                    ratio(f.p50, r.p50),
                    ratio(f.p99, r.p99)
                );
            }
            let _ = writeln!(s);
        }
        if let Some((small, big)) = self.zero_copy_indices() {
            let _ = writeln!(
                s,
                "### Zero-copy check: one-way p50 of {} minus {} (µs)\n",
                self.sizes[big].label, self.sizes[small].label
            );
            let _ = writeln!(
                s,
                "| wait | fedaif difference | raw iceoryx2 difference | crossbeam difference | fedaif / raw (target ≤ 1.2 when spinning) |"
            );
            let _ = writeln!(s, "|---|---:|---:|---:|---:|");
            for wait in [Wait::Spin, Wait::Block] {
                let d = |v: &'static str| self.one_way(v, wait, big).p50 - self.one_way(v, wait, small).p50;
                let x = ratio(d("fedaif"), d("raw iceoryx2"));
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} |",
                    wait.name(),
                    us(d("fedaif")),
                    us(d("raw iceoryx2")),
                    us(d("crossbeam")),
                    if x.is_nan() {
                        "– (raw's difference ≤ 0)".to_string()
                    } else {
                        format!("{x:.2}")
                    }
                );
            }
            let _ = writeln!(s);
        }
        let _ = writeln!(s, "### Round trips: hdrhistogram percentiles (µs, RTT)\n");
        let _ = writeln!(
            s,
            "| variant | wait | cores | size | samples | min | p50 | p90 | p99 | p99.9 | p99.99 | max |"
        );
        let _ = writeln!(s, "|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|");
        for (key, per) in &self.hops {
            for (k, v) in per.iter().enumerate() {
                let x = q(v, 1.0);
                let cores = match (key.variant, key.shared, self.pinned) {
                    ("crossbeam", ..) | (_, _, false) => "any",
                    (_, true, true) => "one",
                    (_, false, true) => "two",
                };
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    key.variant,
                    key.wait.name(),
                    cores,
                    self.sizes[k].label,
                    x.n,
                    us(x.min),
                    us(x.p50),
                    us(x.p90),
                    us(x.p99),
                    us(x.p999),
                    us(x.p9999),
                    us(x.max)
                );
            }
        }
        let _ = writeln!(s);
    }

    fn zero_copy_indices(&self) -> Option<(usize, usize)> {
        let small = self.sizes.iter().position(|z| z.label == "7 B")?;
        let big = self.sizes.iter().position(|z| z.label == "18.3 kB")?;
        Some((small, big))
    }

    fn chain_fit(&self) -> Option<(f64, f64, f64)> {
        if self.chains.len() < 2 {
            return None;
        }
        let xs: Vec<f64> = self.chains.iter().map(|c| (c.n - 1) as f64).collect();
        let ys: Vec<f64> = self.chains.iter().map(|c| q(&c.chain, 1.0).p50).collect();
        Some(fit(&xs, &ys))
    }

    /// The chains over Zenoh beside iceoryx2's of the same n (blocking).
    fn zenoh_chain_table(&self, s: &mut String) {
        if self.zenoh_chains.is_empty() {
            return;
        }
        let _ = writeln!(
            s,
            "## 2b. The same commitment round over fedaif's Zenoh transport (loopback TCP; every block \
             through the world's session, as in a team), beside iceoryx2 (µs)\n"
        );
        let _ = writeln!(
            s,
            "| n | rounds | Zenoh chain p50 | p99 | hop p50 | hop p99 | iceoryx2 chain p50 | Zenoh / iceoryx2 (chain p50) |"
        );
        let _ = writeln!(s, "|---:|---:|---:|---:|---:|---:|---:|---:|");
        for z in &self.zenoh_chains {
            let x = q(&z.chain, 1.0);
            let h = q(&z.hops, 1.0);
            let iox = self.chains.iter().find(|c| c.n == z.n).map(|c| q(&c.chain, 1.0).p50);
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} |",
                z.n,
                x.n,
                us(x.p50),
                us(x.p99),
                us(h.p50),
                us(h.p99),
                iox.map_or_else(|| "–".into(), us),
                iox.map_or_else(|| "–".into(), |i| format!("{:.2}", x.p50 / i))
            );
        }
        let _ = writeln!(s);
    }

    fn chain_table(&self, s: &mut String) {
        let _ = writeln!(
            s,
            "## 2. Commitment round: n robot processes, no-op planning, blocking (µs)\n\n\
             Chain = robot n − 1 ready to plan minus robot 0 publishing (n − 1 hops, one round); \
             hop = robot i ready minus robot i − 1 ready.\n"
        );
        let _ = writeln!(
            s,
            "| n | rounds | chain p50 | chain p99 | chain p99.9 | chain p50 / (n − 1) | hop p50 | hop p99 | linear fit at n |"
        );
        let _ = writeln!(s, "|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
        let f = self.chain_fit();
        for c in &self.chains {
            let x = q(&c.chain, 1.0);
            let h = q(&c.hops, 1.0);
            let fitted = f.map_or(f64::NAN, |(a, b, _)| a + b * (c.n - 1) as f64);
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                c.n,
                x.n,
                us(x.p50),
                us(x.p99),
                us(x.p999),
                us(x.p50 / (c.n - 1) as f64),
                us(h.p50),
                us(h.p99),
                us(fitted)
            );
        }
        if let Some((a, b, r2)) = f {
            let _ = writeln!(
                s,
                "\nLinear fit of chain p50 against the number of hops n − 1: {} µs + {} µs per hop, R² = {r2:.3}.",
                us(a),
                us(b)
            );
            let xs: Vec<f64> = self.chains.iter().map(|c| c.n as f64).collect();
            let ys: Vec<f64> = self
                .chains
                .iter()
                .map(|c| q(&c.chain, 1.0).p50 / (c.n - 1) as f64)
                .collect();
            let (a2, b2, r22) = fit(&xs, &ys);
            let _ = writeln!(
                s,
                "Per-hop share (chain p50 / (n − 1)) against n: {} µs + {} µs per robot in the team, R² = {r22:.3} \
                 (a per-hop cost that grows with n makes the round grow like n²).",
                us(a2),
                us(b2)
            );
        }
        let _ = writeln!(s);
    }

    fn bandwidth_table(&self, s: &mut String) {
        let _ = writeln!(
            s,
            "## 3. Bandwidth: one publisher, n subscriber processes, blocking\n\n\
             Per subscriber: the rate at which it received (every subscriber receives every block); \
             total = the sum over the subscribers.\n"
        );
        let _ = writeln!(
            s,
            "| size | bytes | variant | n | blocks/s per subscriber (mean) | slowest subscriber | MB/s per subscriber | MB/s total |"
        );
        let _ = writeln!(s, "|---|---:|---|---:|---:|---:|---:|---:|");
        for (k, z) in self.sizes.iter().enumerate() {
            for b in &self.bandwidth {
                let rates: Vec<f64> = b
                    .subs
                    .iter()
                    .filter_map(|r| r.phases.get(k))
                    .map(|p| p.rate())
                    .collect();
                if rates.is_empty() {
                    continue;
                }
                let mean = rates.iter().sum::<f64>() / rates.len() as f64;
                let min = rates.iter().cloned().fold(f64::INFINITY, f64::min);
                let mbs = mean * z.wire as f64 / 1e6;
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {:.0} | {:.0} | {:.1} | {:.1} |",
                    z.label,
                    z.wire,
                    b.variant,
                    b.n,
                    mean,
                    min,
                    mbs,
                    mbs * rates.len() as f64
                );
            }
        }
        let _ = writeln!(s);
    }

    fn cpu_table(&self, s: &mut String) {
        let _ = writeln!(
            s,
            "## 4. CPU of a waiting robot (fedaif transport; user + system CPU over the window)\n"
        );
        let _ = writeln!(
            s,
            "| traffic | wait | window (s) | CPU (ms) | CPU % | blocks received |"
        );
        let _ = writeln!(s, "|---|---|---:|---:|---:|---:|");
        for c in &self.cpu {
            let traffic = c
                .period_ms
                .map_or("idle".to_string(), |p| format!("one 64 B block per {p} ms"));
            let _ = writeln!(
                s,
                "| {} | {} | {:.2} | {:.2} | {:.2} | {} |",
                traffic,
                c.wait.name(),
                c.r.wall_ns as f64 * 1e-9,
                c.r.cpu_ns as f64 * 1e-6,
                c.r.percent(),
                c.r.received
            );
        }
        let _ = writeln!(s);
    }

    /// Per size, the fedaif / raw iceoryx2 ratios of the one-way p50, one per round (the
    /// two measured back to back), sorted: on a shared machine whose speed moves between
    /// minutes, these are steadier than the ratio of the pooled samples.
    pub fn paired(&self, wait: Wait) -> Vec<Vec<f64>> {
        let get = |v: &'static str| self.hop_rounds.get(&HopKey::new(v, wait, false));
        let (Some(f), Some(r)) = (get("fedaif"), get("raw iceoryx2")) else {
            return Vec::new();
        };
        (0..self.sizes.len())
            .map(|k| {
                let mut x: Vec<f64> = f
                    .iter()
                    .zip(r)
                    .filter_map(|(f, r)| Some(ratio(*f.get(k)?, *r.get(k)?)))
                    .filter(|x| x.is_finite())
                    .collect();
                x.sort_by(f64::total_cmp);
                x
            })
            .collect()
    }

    fn targets(&self, s: &mut String) {
        let _ = writeln!(s, "## Targets of issue 6 (ratios from this run)\n");
        let yes = |ok: bool| if ok { "met" } else { "**missed**" };
        for wait in [Wait::Block, Wait::Spin] {
            let paired = self.paired(wait);
            if paired.iter().all(|x| x.len() < 2) {
                continue;
            }
            let cells: Vec<String> = self
                .sizes
                .iter()
                .zip(&paired)
                .map(|(z, x)| {
                    let med = if x.is_empty() { f64::NAN } else { x[x.len() / 2] };
                    format!(
                        "{} {med:.2}x [{:.2}-{:.2}]",
                        z.label,
                        x.first().copied().unwrap_or(f64::NAN),
                        x.last().copied().unwrap_or(f64::NAN)
                    )
                })
                .collect();
            let _ = writeln!(
                s,
                "- paired, {}: fedaif / raw p50 of each round ({} rounds, measured back to back), median [min-max]: {}",
                wait.name(),
                paired.iter().map(Vec::len).max().unwrap_or(0),
                cells.join(", ")
            );
        }
        for wait in [Wait::Block, Wait::Spin] {
            if self.hops.is_empty() {
                break;
            }
            let mut worst = (0.0f64, String::new());
            let mut misses = Vec::new();
            for (k, z) in self.sizes.iter().enumerate() {
                let f = self.one_way("fedaif", wait, k);
                let r = self.one_way("raw iceoryx2", wait, k);
                for (what, x) in [("p50", ratio(f.p50, r.p50)), ("p99", ratio(f.p99, r.p99))] {
                    if x > worst.0 || worst.1.is_empty() {
                        worst = (x, format!("{} {what}", z.label));
                    }
                    if x.is_nan() || x > 1.5 {
                        misses.push(format!("{} {what} {x:.2}x", z.label));
                    }
                }
            }
            let _ = writeln!(
                s,
                "- fedaif within 1.5x of raw iceoryx2, {}, p50 and p99, every size: {} (worst {:.2}x at {}{})",
                wait.name(),
                yes(misses.is_empty()),
                worst.0,
                worst.1,
                if misses.is_empty() {
                    String::new()
                } else {
                    format!("; over: {}", misses.join(", "))
                }
            );
        }
        if let Some((small, big)) = self.zero_copy_indices().filter(|_| !self.hops.is_empty()) {
            let d = |v: &'static str| self.one_way(v, Wait::Spin, big).p50 - self.one_way(v, Wait::Spin, small).p50;
            let x = ratio(d("fedaif"), d("raw iceoryx2"));
            let _ = writeln!(
                s,
                "- zero copy, spinning, (18.3 kB − 7 B) fedaif / raw ≤ 1.2: {} ({x:.2}x: {} µs vs {} µs)",
                yes(x <= 1.2),
                us(d("fedaif")),
                us(d("raw iceoryx2"))
            );
        }
        if let (Some((_, b, r2)), Some(first), Some(last)) = (self.chain_fit(), self.chains.first(), self.chains.last())
        {
            let per = |c: &Chain| q(&c.chain, 1.0).p50 / (c.n - 1) as f64;
            let growth = ratio(per(last), per(first));
            let _ = writeln!(
                s,
                "- commitment round linear in n: {} (R² = {r2:.3}, {} µs per hop; chain p50 per hop {} µs at n = {} vs {} µs at n = {}: {growth:.2}x)",
                yes(r2 >= 0.95 && growth <= 1.5),
                us(b),
                us(per(last)),
                last.n,
                us(per(first)),
                first.n
            );
        }
        for c in self.cpu.iter().filter(|c| c.wait == Wait::Block) {
            let traffic = c
                .period_ms
                .map_or("idle".to_string(), |p| format!("a block per {p} ms"));
            let _ = writeln!(
                s,
                "- under 1% CPU waiting in the default (blocking) mode, {traffic}: {} ({:.3}%)",
                yes(c.r.percent() < 1.0),
                c.r.percent()
            );
        }
        let _ = writeln!(s);
    }

    fn files(&self, s: &mut String) {
        let new: Vec<&String> = self
            .files_after
            .iter()
            .filter(|f| !self.files_before.contains(f))
            .collect();
        let gone: Vec<&String> = self
            .files_before
            .iter()
            .filter(|f| !self.files_after.contains(f))
            .collect();
        let _ = writeln!(
            s,
            "## iceoryx2 files (/dev/shm, /tmp/iceoryx2)\n\n{} before, {} after; {} new, {} removed; dead nodes cleaned: {}.",
            self.files_before.len(),
            self.files_after.len(),
            new.len(),
            gone.len(),
            self.cleaned
        );
        for f in new {
            let _ = writeln!(s, "- new: `{f}`");
        }
        let _ = writeln!(s);
    }
}
