//! Cross-process IPC benchmarks of increment blocks and commitment rounds (issue 6), over
//! real processes: this binary starts copies of itself (`--role <name> <json>`) for every
//! party, waits for each with a deadline (killing it on a timeout), and prints one
//! Markdown report.
//!
//! 1. **One hop**: ping-pong latency between two processes (one-way = RTT / 2) for 7 B to
//!    1 MiB, through fedaif's iceoryx2 transport, raw iceoryx2 and (in-process) crossbeam,
//!    blocking and spinning, with the ratio fedaif / raw and the zero-copy check; with the
//!    cargo feature `zenoh`, fedaif over Zenoh on loopback TCP too (blocking).
//! 2. **Commitment round**: a chain of n = 2, 3, 5, 8, 16 robot processes, no-op planning.
//! 3. **Bandwidth**: one publisher to n = 1, 3 subscriber processes.
//! 4. **CPU** of a waiting robot in blocking, spin-then-block and spinning modes.
//! 5. **Wait modes**: for n = 3 and 8, the chain of part 2 and a RockSample team
//!    (`fedaif team`, its commitment phase) in each wait mode of a team: blocking,
//!    spin-then-block (50 µs) and spinning.
//!
//! Run: `cargo bench --bench ipc` (about 2 minutes on a 2-core VM); `-- --quick` for the
//! seconds-long CI run; `-- --report PATH` also writes the report to PATH; `-- --json
//! PATH` its figures as JSON (what `fedaif report` draws); `-- --only
//! hop,chain,bw,cpu,modes` runs only those parts. What is
//! measured and how to read it: `docs/benchmarks.md`.

mod ipc {
    pub mod bw;
    pub mod chain;
    pub mod common;
    pub mod cpu;
    pub mod hop;
    pub mod report;
    #[cfg(feature = "zenoh")]
    pub mod zhop;
}

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

use ipc::bw::{BwParams, BwResult};
use ipc::chain::{ChainParams, ChainResult};
use ipc::common::{self, Group, Size, run_id, scratch};
use ipc::cpu::{CpuParams, CpuResult};
use ipc::hop::{HopParams, HopResult, Wait};
use ipc::report::{Bandwidth, Chain, Cpu, HopKey, Mode, Report};

/// Iteration counts and time caps of one run.
#[derive(Debug, Clone)]
struct Plan {
    quick: bool,
    /// Interleaved repetitions of every hop pair (their samples are merged).
    rounds: usize,
    hop_iters: usize,
    hop_warmup: usize,
    hop_min_iters: usize,
    hop_max_secs: f64,
    chain_ns: Vec<usize>,
    chain_rounds: usize,
    chain_warmup: usize,
    chain_max_secs: f64,
    bw_ns: Vec<usize>,
    bw_secs: f64,
    cpu_secs: f64,
    /// Team sizes of the wait-mode part, and the episodes of each team run there.
    mode_ns: Vec<usize>,
    mode_episodes: usize,
    /// Parts to run (`--only hop,chain,bw,cpu,modes`); empty: all.
    only: Vec<String>,
}

impl Plan {
    fn runs(&self, part: &str) -> bool {
        self.only.is_empty() || self.only.iter().any(|p| p == part)
    }
}

impl Plan {
    fn new(quick: bool) -> Self {
        if quick {
            Self {
                quick,
                rounds: 1,
                hop_iters: 30,
                hop_warmup: 3,
                hop_min_iters: 10,
                hop_max_secs: 0.03,
                chain_ns: vec![2, 3, 5, 8, 16],
                chain_rounds: 20,
                chain_warmup: 3,
                chain_max_secs: 0.2,
                bw_ns: vec![1, 3],
                bw_secs: 0.02,
                cpu_secs: 0.1,
                mode_ns: vec![3],
                mode_episodes: 2,
                only: Vec::new(),
            }
        } else {
            Self {
                quick,
                rounds: 6,
                hop_iters: 10_000,
                hop_warmup: 300,
                hop_min_iters: 300,
                hop_max_secs: 0.25,
                chain_ns: vec![2, 3, 5, 8, 16],
                chain_rounds: 3_000,
                chain_warmup: 50,
                chain_max_secs: 2.5,
                bw_ns: vec![1, 3],
                bw_secs: 1.0,
                cpu_secs: 1.0,
                mode_ns: vec![3, 8],
                mode_episodes: 20,
                only: Vec::new(),
            }
        }
    }
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if let Some(k) = args.iter().position(|a| a == "--role") {
        let (role, json) = (
            args.get(k + 1).context("--role needs a name")?,
            args.get(k + 2).context("--role needs parameters")?,
        );
        return child(role, json);
    }
    // `cargo bench` adds `--bench`; `--test` is what criterion benches take for CI.
    let quick = args.iter().any(|a| a == "--quick" || a == "--test");
    let report_path = args
        .iter()
        .position(|a| a == "--report")
        .and_then(|k| args.get(k + 1))
        .map(PathBuf::from);
    let json_path = args
        .iter()
        .position(|a| a == "--json")
        .and_then(|k| args.get(k + 1))
        .map(PathBuf::from);
    let mut plan = Plan::new(quick);
    if let Some(only) = args.iter().position(|a| a == "--only").and_then(|k| args.get(k + 1)) {
        plan.only = only.split(',').map(str::to_string).collect();
    }
    let dir = scratch();
    std::fs::create_dir_all(&dir)?;
    let result = run_all(&plan, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    let report = result?;
    let text = report.markdown();
    println!("{text}");
    if let Some(p) = report_path {
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent)?;
        }
        std::fs::write(&p, &text).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = json_path {
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent)?;
        }
        let json = serde_json::to_string_pretty(&report.json())? + "\n";
        std::fs::write(&p, json).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

fn child(role: &str, json: &str) -> Result<()> {
    let r = match role {
        "hop-fedaif" => ipc::hop::fedaif(serde_json::from_str(json)?),
        "hop-raw" => ipc::hop::raw(serde_json::from_str(json)?),
        #[cfg(feature = "zenoh")]
        "hop-zenoh" => ipc::zhop::run(serde_json::from_str(json)?),
        "chain" => ipc::chain::robot(serde_json::from_str(json)?),
        #[cfg(feature = "zenoh")]
        "chain-world" => ipc::chain::world(serde_json::from_str(json)?),
        "bw" => ipc::bw::run(serde_json::from_str(json)?),
        "cpu" => ipc::cpu::run(serde_json::from_str(json)?),
        other => bail!("unknown role {other}"),
    };
    if let Err(e) = &r {
        eprintln!("ipc bench child {role}: {e:#}");
    }
    r
}

/// Names of the files iceoryx2 keeps (shared memory and its root directory).
fn iceoryx2_files() -> Vec<String> {
    fn walk(p: &Path, out: &mut Vec<String>) {
        if let Ok(rd) = std::fs::read_dir(p) {
            for e in rd.flatten() {
                let path = e.path();
                if path.is_dir() {
                    walk(&path, out);
                } else {
                    out.push(path.display().to_string());
                }
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new("/dev/shm"), &mut out);
    walk(Path::new("/tmp/iceoryx2"), &mut out);
    out.sort();
    out
}

fn run_all(plan: &Plan, dir: &Path) -> Result<Report> {
    let started = Instant::now();
    let files_before = iceoryx2_files();
    let cleaned_before = fedaif::runtime::iox2::cleanup_dead_nodes().unwrap_or(0);
    let sizes = common::sizes();
    let mut report = Report {
        quick: plan.quick,
        sizes: sizes.clone(),
        ..Report::default()
    };
    if plan.runs("hop") {
        hop_all(plan, dir, &sizes, &mut report)?;
    }
    if plan.runs("chain") {
        chain_all(plan, dir, &mut report)?;
    }
    if plan.runs("bw") {
        bandwidth_all(plan, dir, &sizes, &mut report)?;
    }
    if plan.runs("cpu") {
        cpu_all(plan, dir, &mut report)?;
    }
    if plan.runs("modes") {
        modes_all(plan, dir, &mut report)?;
    }
    report.cleaned = cleaned_before + fedaif::runtime::iox2::cleanup_dead_nodes().unwrap_or(0);
    report.files_before = files_before;
    report.files_after = iceoryx2_files();
    report.elapsed = started.elapsed();
    Ok(report)
}

/// Deadline of a measurement group.
fn limit(plan: &Plan, expected_secs: f64) -> Duration {
    Duration::from_secs_f64(30.0 + 3.0 * expected_secs + if plan.quick { 0.0 } else { 30.0 })
}

fn hop_params(plan: &Plan, sizes: &[Size], run: &str, side: u8, wait: Wait, out: &Path) -> HopParams {
    HopParams {
        run: run.to_string(),
        side,
        wait,
        entries: sizes.iter().map(|s| s.entries).collect(),
        wire: sizes.iter().map(|s| s.wire).collect(),
        warmup: plan.hop_warmup,
        iters: plan.hop_iters.div_ceil(plan.rounds),
        max_secs: plan.hop_max_secs,
        min_iters: plan.hop_min_iters,
        out: out.to_path_buf(),
    }
}

fn hop_all(plan: &Plan, dir: &Path, sizes: &[Size], report: &mut Report) -> Result<()> {
    // Pinned: pinger on CPU 0, ponger on CPU 1 (or both on CPU 0: `true`). Left to the
    // scheduler, a pair moves between sharing a core and not, and its latencies with it.
    let mut variants = vec![
        ("fedaif", Wait::Block, false),
        ("raw iceoryx2", Wait::Block, false),
        ("fedaif", Wait::Spin, false),
        ("raw iceoryx2", Wait::Spin, false),
        ("fedaif", Wait::SpinThenBlock(50), false),
        ("fedaif", Wait::Block, true),
        ("raw iceoryx2", Wait::Block, true),
    ];
    // With the feature: fedaif's Zenoh transport on loopback TCP, beside iceoryx2.
    if cfg!(feature = "zenoh") {
        variants.push((ipc::report::ZENOH, Wait::Block, false));
    }
    let mut merged: BTreeMap<HopKey, Vec<Vec<u64>>> = BTreeMap::new();
    let mut rounds: BTreeMap<HopKey, Vec<Vec<f64>>> = BTreeMap::new();
    let mut add = |key: HopKey, r: HopResult| {
        let p50s = r.rtt_ns.iter().map(|v| ipc::report::q(v, 0.5).p50).collect();
        rounds.entry(key).or_default().push(p50s);
        let slot = merged.entry(key).or_insert_with(|| vec![Vec::new(); sizes.len()]);
        for (s, v) in slot.iter_mut().zip(r.rtt_ns) {
            s.extend(v);
        }
    };
    let expected = sizes.len() as f64 * plan.hop_max_secs * 2.0;
    for round in 0..plan.rounds {
        for &(variant, wait, shared) in &variants {
            let run = run_id("h");
            let out = dir.join(format!("{run}.json"));
            let role = match variant {
                "fedaif" => "hop-fedaif",
                ipc::report::ZENOH => "hop-zenoh",
                _ => "hop-raw",
            };
            let mut g = Group::new();
            g.spawn_on(
                role,
                &hop_params(plan, sizes, &run, 1, wait, &out),
                Some(usize::from(!shared)),
            )?;
            g.spawn_on(role, &hop_params(plan, sizes, &run, 0, wait, &out), Some(0))?;
            g.wait(limit(plan, expected))
                .with_context(|| format!("one hop, {variant}, {}, round {round}", wait.name()))?;
            add(HopKey::new(variant, wait, shared), common::read_result(&out)?);
        }
        for wait in [Wait::Block, Wait::Spin] {
            let p = hop_params(plan, sizes, "", 0, wait, Path::new(""));
            add(HopKey::new("crossbeam", wait, false), ipc::hop::crossbeam(&p)?);
        }
    }
    report.hops = merged;
    report.hop_rounds = rounds;
    report.pinned = common::can_pin();
    Ok(())
}

fn chain_all(plan: &Plan, dir: &Path, report: &mut Report) -> Result<()> {
    for &n in &plan.chain_ns {
        report.chains.push(chain_of(plan, dir, n, None, false)?);
    }
    // With the feature: the same chains over fedaif's Zenoh transport on loopback TCP,
    // the blocks passing through a world process as in a team.
    if cfg!(feature = "zenoh") {
        for &n in &plan.chain_ns {
            report.zenoh_chains.push(chain_of(plan, dir, n, None, true)?);
        }
    }
    Ok(())
}

/// A Zenoh endpoint on a loopback TCP port nobody listens on now (the kernel's choice),
/// for the world process of a measurement over Zenoh.
fn loopback_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_or(0, |a| a.port());
    format!("tcp/127.0.0.1:{port}")
}

/// One commitment chain of `n` robot processes waiting as `wait` says.
fn chain_of(plan: &Plan, dir: &Path, n: usize, wait: Option<Duration>, zenoh: bool) -> Result<Chain> {
    let entries = common::sizes()[1].entries; // the 64 B block
    let run = run_id("c");
    let mut g = Group::new();
    let outs: Vec<PathBuf> = (0..n).map(|i| dir.join(format!("{run}-{i}.json"))).collect();
    let endpoint = zenoh.then(loopback_endpoint);
    let params = |id: usize| ChainParams {
        run: run.clone(),
        n,
        id,
        warmup: plan.chain_warmup,
        rounds: plan.chain_rounds,
        max_secs: plan.chain_max_secs,
        entries,
        out: outs.get(id).cloned().unwrap_or_default(),
        wait,
        zenoh: endpoint.clone(),
    };
    if zenoh {
        g.spawn("chain-world", &params(n))?;
    }
    for id in (0..n).rev() {
        g.spawn("chain", &params(id))?;
    }
    g.wait(limit(plan, plan.chain_max_secs))
        .with_context(|| format!("commitment chain, n = {n}"))?;
    let ts: Vec<ChainResult> = outs.iter().map(|o| common::read_result(o)).collect::<Result<_>>()?;
    let rounds = ts.iter().map(|r| r.t_ns.len()).min().unwrap_or(0);
    let mut chain = Vec::with_capacity(rounds);
    let mut hops = Vec::with_capacity(rounds * (n - 1));
    for r in 0..rounds {
        chain.push(ts[n - 1].t_ns[r].saturating_sub(ts[0].t_ns[r]));
        for i in 1..n {
            hops.push(ts[i].t_ns[r].saturating_sub(ts[i - 1].t_ns[r]));
        }
    }
    Ok(Chain { n, chain, hops })
}

/// Part 5: for each team size and wait mode, the no-op chain and a RockSample team
/// (`fedaif team`, the same executable a user runs) whose report gives its commitment
/// phase and hop.
fn modes_all(plan: &Plan, dir: &Path, report: &mut Report) -> Result<()> {
    let modes: [(&'static str, Option<Duration>, &[&str]); 3] = [
        ("blocking", None, &["--wait-mode", "blocking"]),
        (
            "spin-then-block 50 µs",
            Some(Duration::from_micros(50)),
            &["--wait-mode", "spin-then-block", "--spin-us", "50"],
        ),
        ("spin", Some(Duration::MAX), &["--wait-mode", "spin"]),
    ];
    for &n in &plan.mode_ns {
        for (mode, wait, args) in modes {
            let chain = chain_of(plan, dir, n, wait, false)?;
            let team = team_latency(plan, dir, n, args).with_context(|| format!("RockSample team, n = {n}, {mode}"))?;
            report.modes.push(Mode { mode, chain, team });
        }
    }
    Ok(())
}

/// Run `fedaif team` (RockSample, seed 1) with `args` and read the latency percentiles
/// of its JSON report (µs): commitment phase and hop.
fn team_latency(plan: &Plan, dir: &Path, n: usize, args: &[&str]) -> Result<serde_json::Value> {
    let run = run_id("t");
    let json = dir.join(format!("{run}.json"));
    let log = dir.join(format!("{run}.log"));
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_fedaif"))
        .args(["team", "--run", &run, "--robots", &n.to_string(), "--seed", "1"])
        .args(["--episodes", &plan.mode_episodes.to_string()])
        .args(args)
        .arg("--json")
        .arg(&json)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log)?)
        .spawn()
        .context("starting fedaif team")?;
    let patience = Duration::from_secs(if plan.quick { 60 } else { 300 });
    let deadline = Instant::now() + patience;
    let status = loop {
        if let Some(s) = child.try_wait()? {
            break s;
        }
        if Instant::now() > deadline {
            // SIGTERM: the launcher stops its team and removes its files.
            let _ = std::process::Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            let _ = child.wait();
            bail!("fedaif team did not finish within {patience:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    if !status.success() {
        let err = std::fs::read_to_string(&log).unwrap_or_default();
        bail!("fedaif team failed: {status}: {err}");
    }
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json)?)?;
    Ok(r["latency_us"].clone())
}

fn bandwidth_all(plan: &Plan, dir: &Path, sizes: &[Size], report: &mut Report) -> Result<()> {
    // (raw, over Zenoh): with the feature, fedaif's Zenoh transport too, through a world.
    let variants: &[(bool, bool)] = if cfg!(feature = "zenoh") {
        &[(false, false), (true, false), (false, true)]
    } else {
        &[(false, false), (true, false)]
    };
    for &(raw, zenoh) in variants {
        for &n in &plan.bw_ns {
            let run = run_id("b");
            let mut g = Group::new();
            let outs: Vec<PathBuf> = (0..=n).map(|i| dir.join(format!("{run}-{i}.json"))).collect();
            let endpoint = zenoh.then(loopback_endpoint);
            if zenoh {
                g.spawn(
                    "chain-world",
                    &ChainParams {
                        run: run.clone(),
                        n: n + 1,
                        id: n + 1,
                        warmup: 0,
                        rounds: 0,
                        max_secs: 0.0,
                        entries: 1,
                        out: PathBuf::new(),
                        wait: None,
                        zenoh: endpoint.clone(),
                    },
                )?;
            }
            for id in (0..=n).rev() {
                // n = 1: publisher and subscriber on their own cores; n = 3: the scheduler's.
                g.spawn_on(
                    "bw",
                    &BwParams {
                        run: run.clone(),
                        raw,
                        n,
                        id,
                        entries: sizes.iter().map(|s| s.entries).collect(),
                        wire: sizes.iter().map(|s| s.wire).collect(),
                        secs: plan.bw_secs,
                        out: outs[id].clone(),
                        zenoh: endpoint.clone(),
                    },
                    Some(id.min(1)).filter(|_| n == 1),
                )?;
            }
            g.wait(limit(plan, plan.bw_secs * sizes.len() as f64))
                .with_context(|| format!("bandwidth, raw = {raw}, Zenoh = {zenoh}, n = {n}"))?;
            let subs: Vec<BwResult> = outs[1..]
                .iter()
                .map(|o| common::read_result(o))
                .collect::<Result<_>>()?;
            report.bandwidth.push(Bandwidth {
                variant: match (raw, zenoh) {
                    (true, _) => "raw iceoryx2",
                    (false, true) => ipc::report::ZENOH,
                    (false, false) => "fedaif",
                },
                n,
                subs,
            });
        }
    }
    Ok(())
}

fn cpu_all(plan: &Plan, dir: &Path, report: &mut Report) -> Result<()> {
    for period_ms in [None, Some(10)] {
        for wait in [Wait::Block, Wait::SpinThenBlock(50), Wait::Spin] {
            let run = run_id("u");
            let out = dir.join(format!("{run}.json"));
            let p = CpuParams {
                run,
                id: 1,
                wait,
                secs: plan.cpu_secs,
                period_ms,
                entries: common::sizes()[1].entries,
                out: out.clone(),
            };
            let mut g = Group::new();
            if period_ms.is_some() {
                g.spawn("cpu", &CpuParams { id: 0, ..p.clone() })?;
            }
            g.spawn("cpu", &p)?;
            g.wait(limit(plan, plan.cpu_secs))
                .with_context(|| format!("cpu, {}", wait.name()))?;
            let r: CpuResult = common::read_result(&out)?;
            report.cpu.push(Cpu { period_ms, wait, r });
        }
    }
    Ok(())
}
