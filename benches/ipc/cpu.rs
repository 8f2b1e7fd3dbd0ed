//! CPU of a waiting robot: robot 1 of a team of 2 waits on the fedaif [`Iox2`] transport
//! for a fixed wall time the way the runtime's robots wait for a phase (`poll` with at
//! most 100 ms per call), in blocking, spin-then-block or pure-spin mode; its user +
//! system CPU time over the window comes from `CLOCK_PROCESS_CPUTIME_ID` (the same
//! accounting as getrusage, at ns resolution). Either nobody publishes (idle), or robot 0
//! publishes one 64 B block every `period_ms` (a round's trickle of blocks).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Result;
use fedaif::runtime::{Topic, Transport, TransportError};
use fedaif::wire;
use serde::{Deserialize, Serialize};

use super::common::{self, cpu_ns, entries, meta};
use super::hop::{Wait, fedaif_open};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CpuParams {
    pub run: String,
    /// 0: the feeder; 1: the waiter.
    pub id: usize,
    pub wait: Wait,
    pub secs: f64,
    /// One block every this many ms from the feeder; None: no feeder.
    pub period_ms: Option<u64>,
    pub entries: usize,
    pub out: PathBuf,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, Default)]
pub struct CpuResult {
    pub wall_ns: u64,
    pub cpu_ns: u64,
    pub received: u64,
}

impl CpuResult {
    pub fn percent(&self) -> f64 {
        100.0 * self.cpu_ns as f64 / self.wall_ns.max(1) as f64
    }
}

pub fn run(p: CpuParams) -> Result<()> {
    let subscribers = if p.period_ms.is_some() { 2 } else { 1 };
    let spin = match p.wait {
        Wait::Block => None,
        Wait::Spin => Some(Duration::MAX),
        Wait::SpinThenBlock(us) => Some(Duration::from_micros(us)),
    };
    if p.id == 0 {
        // The feeder: one block per period until the waiter has gone.
        let mut t = fedaif_open(&p.run, 0, 2, subscribers, None)?;
        let period = Duration::from_millis(p.period_ms.unwrap_or(10));
        let (idx, val) = entries(p.entries);
        let len = wire::block_len(p.entries, common::ENCODING);
        let give_up = Instant::now() + Duration::from_secs_f64(p.secs) + Duration::from_secs(10);
        let mut round = 0;
        while t.subscriber_count(Topic::Blocks) > 1 && Instant::now() < give_up {
            round += 1;
            let m = meta(0, round);
            t.publish(Topic::Blocks, len, &mut |buf| {
                wire::encode_entries_into(buf, &m, &idx, &val)
                    .map(drop)
                    .map_err(|e| TransportError::Encode(Box::new(e)))
            })?;
            std::thread::sleep(period);
            t.poll(Duration::ZERO, &mut |_, _| {})?;
        }
        return Ok(());
    }
    let mut t = fedaif_open(&p.run, 1, 2, subscribers, spin)?;
    let mut received = 0u64;
    // One-time costs of the first receive (mapping the peers' segments) are not waiting.
    t.poll(Duration::ZERO, &mut |_, _| {})?;
    let window = Duration::from_secs_f64(p.secs);
    let c0 = cpu_ns();
    let w0 = Instant::now();
    let end = w0 + window;
    loop {
        let left = end.saturating_duration_since(Instant::now());
        if left.is_zero() {
            break;
        }
        t.poll(left.min(Duration::from_millis(100)), &mut |topic, bytes| {
            if topic == Topic::Blocks && wire::decode(bytes).is_ok_and(|v| v.meta().sender == 0) {
                received += 1;
            }
        })?;
    }
    let result = CpuResult {
        wall_ns: w0.elapsed().as_nanos() as u64,
        cpu_ns: cpu_ns() - c0,
        received,
    };
    common::write_result(&p.out, &result)
}
