//! What every role of the IPC benchmark shares: payload sizes and blocks, clocks, the
//! iceoryx2 configuration of the raw variant, child processes with deadlines, results.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use fedaif::family::FamilyKind;
use fedaif::wire::{self, BlockKind, BlockMeta, Encoding};
use serde::{Serialize, de::DeserializeOwned};

/// A payload size of the issue: its label, the nominal byte count, the number of entries
/// of the fedaif block closest to it, and that block's length on the wire (which is what
/// every variant sends, so that all of them move the same bytes).
#[derive(Debug, Clone, Copy)]
pub struct Size {
    pub label: &'static str,
    pub nominal: usize,
    pub entries: usize,
    pub wire: usize,
}

/// The payloads: 7 B, 64 B, 1 KiB, 4.2 kB, 18.3 kB, 1 MiB.
pub fn sizes() -> Vec<Size> {
    [
        ("7 B", 7),
        ("64 B", 64),
        ("1 KiB", 1024),
        ("4.2 kB", 4200),
        ("18.3 kB", 18300),
        ("1 MiB", 1 << 20),
    ]
    .into_iter()
    .map(|(label, nominal)| {
        let entries = (1..=nominal.max(1))
            .min_by_key(|&c| wire::block_len(c, ENCODING).abs_diff(nominal))
            .expect("nonempty");
        Size {
            label,
            nominal,
            entries,
            wire: wire::block_len(entries, ENCODING),
        }
    })
    .collect()
}

/// The blocks are f64 planned readings of a finite class (kind 4, the only kind whose
/// indices may repeat, so a 1 MiB block is valid): the same encoder and validator as
/// every other kind.
pub const ENCODING: Encoding = Encoding::F64;
/// Dimension the indices refer to.
pub const DIM: u32 = 65_535;
/// The round number that tells a peer to stop.
pub const STOP: u32 = u32::MAX;

/// Header of a benchmark block.
pub fn meta(sender: u16, round: u32) -> BlockMeta {
    BlockMeta {
        family: FamilyKind::Finite,
        kind: BlockKind::PlannedReadings,
        encoding: ENCODING,
        sender,
        round,
        dim: DIM,
    }
}

/// Entries of a block of `count` planned readings: nondecreasing indices, accuracies in (0, 1).
pub fn entries(count: usize) -> (Vec<u16>, Vec<f64>) {
    let idx = (0..count)
        .map(|k| ((k as u64 * u64::from(DIM)) / count as u64) as u16)
        .collect();
    let val = (0..count).map(|k| 0.55 + 0.4 * ((k % 97) as f64 / 97.0)).collect();
    (idx, val)
}

/// Monotonic clock in ns, comparable across the processes of one host.
pub fn now_ns() -> u64 {
    fedaif::runtime::protocol::monotonic_ns()
}

/// CPU time (user + system) of this process in ns.
pub fn cpu_ns() -> u64 {
    let ts = rustix::time::clock_gettime(rustix::time::ClockId::ProcessCPUTime);
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// The configuration of the raw iceoryx2 variant: iceoryx2's defaults with fedaif's file
/// prefix, so the raw runs share fedaif's one management file and its dead-node cleanup.
pub fn raw_config() -> iceoryx2::config::Config {
    use iceoryx2::prelude::*;
    let mut c = Config::default();
    c.global.prefix = FileName::new(fedaif::runtime::iox2::PREFIX).expect("a valid prefix");
    c
}

static RUNS: AtomicU32 = AtomicU32::new(0);

/// A run id unique on the host (parent pid and a counter), so runs never share a service.
pub fn run_id(tag: &str) -> String {
    format!(
        "bench{}{}{}",
        std::process::id(),
        tag,
        RUNS.fetch_add(1, Ordering::Relaxed)
    )
}

/// The scratch directory of this benchmark run (results of the children).
pub fn scratch() -> PathBuf {
    std::env::temp_dir().join(format!("fedaif-bench-ipc-{}", std::process::id()))
}

/// Write a child's result.
pub fn write_result<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_vec(value)?)?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// Read a child's result.
pub fn read_result<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(serde_json::from_slice(&bytes)?)
}

/// Children of one measurement, killed if the measurement fails or overruns.
pub struct Group {
    children: Vec<(String, Child)>,
}

impl Group {
    pub fn new() -> Self {
        Self { children: Vec::new() }
    }

    /// Start this executable in `role` with JSON `params`.
    pub fn spawn<T: Serialize>(&mut self, role: &str, params: &T) -> Result<()> {
        self.spawn_on(role, params, None)
    }

    /// [`Group::spawn`], pinned to CPU `cpu` (with `taskset`, when the machine has it and
    /// more than one CPU; otherwise unpinned).
    pub fn spawn_on<T: Serialize>(&mut self, role: &str, params: &T, cpu: Option<usize>) -> Result<()> {
        let exe = std::env::current_exe()?;
        let mut cmd = match cpu.filter(|_| can_pin()) {
            Some(c) => {
                let mut cmd = Command::new("taskset");
                cmd.arg("-c").arg(c.to_string()).arg(exe);
                cmd
            }
            None => Command::new(exe),
        };
        let child = cmd
            .arg("--role")
            .arg(role)
            .arg(serde_json::to_string(params)?)
            .stdin(Stdio::null())
            .stdout(Stdio::inherit())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting the {role} process"))?;
        self.children.push((role.to_string(), child));
        Ok(())
    }

    /// Wait for every child to exit successfully within `limit`; on a failure or when the
    /// deadline passes, kill the others (every child is waited for either way).
    pub fn wait(mut self, limit: Duration) -> Result<()> {
        let deadline = Instant::now() + limit;
        let mut failure: Option<anyhow::Error> = None;
        while !self.children.is_empty() {
            let mut k = 0;
            while k < self.children.len() {
                match self.children[k].1.try_wait()? {
                    Some(status) => {
                        let (role, _) = self.children.swap_remove(k);
                        if !status.success() && failure.is_none() {
                            failure = Some(anyhow!("the {role} process failed: {status}"));
                        }
                    }
                    None => k += 1,
                }
            }
            if self.children.is_empty() {
                break;
            }
            if failure.is_none() && Instant::now() > deadline {
                failure = Some(anyhow!(
                    "timed out after {limit:?} waiting for {:?}",
                    self.children.iter().map(|(r, _)| r.as_str()).collect::<Vec<_>>()
                ));
            }
            if failure.is_some() {
                self.kill();
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        match failure {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn kill(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
        }
    }
}

impl Drop for Group {
    fn drop(&mut self) {
        self.kill();
        for (_, c) in &mut self.children {
            let _ = c.wait();
        }
    }
}

/// Whether children can be pinned to CPUs 0 and 1 (`taskset` exists, two CPUs or more).
pub fn can_pin() -> bool {
    static CAN: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *CAN.get_or_init(|| {
        std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2)
            && Command::new("taskset")
                .args(["-c", "0", "true"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
    })
}

/// A deadline for waits inside a child: every wait of every role is bounded.
pub fn check_deadline(deadline: Instant, what: &str) -> Result<()> {
    if Instant::now() > deadline {
        bail!("timed out: {what}");
    }
    Ok(())
}
