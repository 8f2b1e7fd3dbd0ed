//! Bandwidth: one publisher pushes blocks as fast as delivery allows (no drops: full
//! subscriber buffers make it wait) to n subscriber processes that drain continuously
//! in the default blocking mode, for a fixed time per payload size. Each subscriber
//! counts what it received between the first and the last block of each size.
//!
//! - **fedaif**: robot 0 of a team of n + 1 publishes blocks; robots 1..=n validate
//!   every block (`wire::decode`). The publisher drains its own copies (the block topic
//!   delivers them back) every 32 blocks with a zero-timeout poll.
//! - **raw**: one iceoryx2 `[u8]` publisher (buffer 256, no safe overflow, retry until
//!   delivered, like fedaif's services) and an event service with n listeners; the
//!   subscribers read the 4-byte phase tag only.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use fedaif::runtime::{Topic, TransportError};
use fedaif::wire;
use iceoryx2::port::backpressure_strategy::BackpressureStrategy;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

use super::common::{self, STOP, check_deadline, entries, meta, now_ns};
use super::hop::{End, SETUP};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BwParams {
    pub run: String,
    pub raw: bool,
    /// Subscribers.
    pub n: usize,
    /// 0: the publisher; 1..=n: subscribers.
    pub id: usize,
    pub entries: Vec<usize>,
    pub wire: Vec<usize>,
    pub secs: f64,
    pub out: PathBuf,
    /// Over fedaif's Zenoh transport instead (cargo feature `zenoh`): the endpoint of the
    /// world process through which the blocks pass, as in a team.
    #[serde(default)]
    pub zenoh: Option<String>,
}

/// What one subscriber saw of one payload size.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, Default)]
pub struct Phase {
    pub count: u64,
    pub bytes: u64,
    pub first_ns: u64,
    pub last_ns: u64,
}

impl Phase {
    fn see(&mut self, bytes: usize) {
        let t = now_ns();
        if self.count == 0 {
            self.first_ns = t;
        }
        self.last_ns = t;
        self.count += 1;
        self.bytes += bytes as u64;
    }

    /// Blocks per second over the phase (the first block opens the window).
    pub fn rate(&self) -> f64 {
        if self.count < 2 || self.last_ns <= self.first_ns {
            return 0.0;
        }
        (self.count - 1) as f64 / ((self.last_ns - self.first_ns) as f64 * 1e-9)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, Default)]
pub struct BwResult {
    pub phases: Vec<Phase>,
}

pub fn run(p: BwParams) -> Result<()> {
    if p.raw { raw(p) } else { fedaif(p) }
}

fn fedaif(p: BwParams) -> Result<()> {
    let team = p.n + 1;
    let mut end = End::open(&p.run, p.id, team, None, p.zenoh.as_deref())?;
    // Over Zenoh the publisher gives the subscribers a second to connect.
    if p.zenoh.is_some() && p.id == 0 {
        std::thread::sleep(Duration::from_secs(1));
    }
    let t = end.transport();
    if p.id == 0 {
        for (k, &count) in p.entries.iter().enumerate() {
            let (idx, val) = entries(count);
            let m = meta(0, k as u32);
            let len = wire::block_len(count, common::ENCODING);
            let end = Instant::now() + Duration::from_secs_f64(p.secs);
            let mut sent = 0u64;
            while Instant::now() < end {
                t.publish(Topic::Blocks, len, &mut |buf| {
                    wire::encode_entries_into(buf, &m, &idx, &val)
                        .map(drop)
                        .map_err(|e| TransportError::Encode(Box::new(e)))
                })?;
                sent += 1;
                if sent % 32 == 0 {
                    t.poll(Duration::ZERO, &mut |_, _| {})?;
                }
            }
        }
        let (idx, val) = entries(1);
        let m = meta(0, STOP);
        t.publish(Topic::Blocks, wire::block_len(1, common::ENCODING), &mut |buf| {
            wire::encode_entries_into(buf, &m, &idx, &val)
                .map(drop)
                .map_err(|e| TransportError::Encode(Box::new(e)))
        })?;
        end.linger(Duration::from_millis(500));
        common::write_result(&p.out, &BwResult::default())
    } else {
        let mut phases = vec![Phase::default(); p.entries.len()];
        let idle = Duration::from_secs(30);
        loop {
            let mut stop = false;
            let deadline = Instant::now() + idle;
            // Drain everything a wake-up brings (not one block per poll).
            let mut got = false;
            while !got {
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    bail!("bandwidth subscriber {}: nothing for {idle:?}", p.id);
                }
                t.poll(left.min(Duration::from_millis(100)), &mut |topic, bytes| {
                    if topic != Topic::Blocks {
                        return;
                    }
                    if let Ok(view) = wire::decode(bytes) {
                        let m = view.meta();
                        if m.sender != 0 {
                            return;
                        }
                        got = true;
                        match phases.get_mut(m.round as usize) {
                            Some(ph) => ph.see(bytes.len()),
                            None if m.round == STOP => stop = true,
                            None => {}
                        }
                    }
                })?;
            }
            if stop {
                break;
            }
        }
        common::write_result(&p.out, &BwResult { phases })
    }
}

fn err<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> anyhow::Error {
    move |e| anyhow::anyhow!("{what}: {e:?}")
}

fn raw(p: BwParams) -> Result<()> {
    let node = NodeBuilder::new()
        .name(&NodeName::new(&format!("rawbw{}-{}", p.id, p.run)).map_err(err("node name"))?)
        .config(&common::raw_config())
        .create::<ipc::Service>()
        .map_err(err("node"))?;
    let svc = node
        .service_builder(&ServiceName::new(&format!("fedaif/{}/rawbw", p.run)).map_err(err("name"))?)
        .publish_subscribe::<[u8]>()
        .payload_alignment(Alignment::new(8).expect("power of two"))
        .max_publishers(1)
        .max_subscribers(p.n)
        .max_nodes(p.n + 1)
        .subscriber_max_buffer_size(fedaif::runtime::iox2::BUFFER)
        .history_size(0)
        .enable_safe_overflow(false)
        .open_or_create()
        .map_err(err("publish-subscribe service"))?;
    let ev = node
        .service_builder(&ServiceName::new(&format!("fedaif/{}/rawbw_ev", p.run)).map_err(err("name"))?)
        .event()
        .max_notifiers(1)
        .max_listeners(p.n)
        .max_nodes(p.n + 1)
        .open_or_create()
        .map_err(err("event service"))?;
    let deadline = Instant::now() + SETUP;
    if p.id == 0 {
        let publisher = svc
            .publisher_builder()
            .initial_max_slice_len(256)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .create()
            .map_err(err("publisher"))?;
        let notifier = ev.notifier_builder().create().map_err(err("notifier"))?;
        while svc.dynamic_config().number_of_subscribers() < p.n || ev.dynamic_config().number_of_listeners() < p.n {
            check_deadline(deadline, "raw bandwidth subscribers")?;
            std::thread::sleep(Duration::from_millis(1));
        }
        let send = |src: &[u8]| -> Result<()> {
            let s = publisher.loan_slice_uninit(src.len()).map_err(err("loan"))?;
            s.write_from_slice(src).send().map_err(err("send"))?;
            notifier.notify().map_err(err("notify"))?;
            Ok(())
        };
        for (k, &len) in p.wire.iter().enumerate() {
            let mut src = vec![0x5a; len];
            src[..4].copy_from_slice(&(k as u32).to_le_bytes());
            let end = Instant::now() + Duration::from_secs_f64(p.secs);
            while Instant::now() < end {
                send(&src)?;
            }
        }
        send(&STOP.to_le_bytes())?;
        let linger = Instant::now() + Duration::from_secs(5);
        while svc.dynamic_config().number_of_subscribers() > 0 && Instant::now() < linger {
            std::thread::sleep(Duration::from_millis(1));
        }
        common::write_result(&p.out, &BwResult::default())
    } else {
        let subscriber = svc.subscriber_builder().create().map_err(err("subscriber"))?;
        let listener = ev.listener_builder().create().map_err(err("listener"))?;
        let mut phases = vec![Phase::default(); p.wire.len()];
        let idle = Duration::from_secs(30);
        let mut last = Instant::now();
        loop {
            match subscriber.receive().map_err(err("receive"))? {
                Some(s) => {
                    last = Instant::now();
                    let b = s.payload();
                    let tag = u32::from_le_bytes(b[..4].try_into().expect("4 bytes"));
                    match phases.get_mut(tag as usize) {
                        Some(ph) => ph.see(b.len()),
                        None if tag == STOP => break,
                        None => {}
                    }
                }
                None => {
                    if last.elapsed() > idle {
                        bail!("raw bandwidth subscriber {}: nothing for {idle:?}", p.id);
                    }
                    listener
                        .timed_wait(|_| {}, Duration::from_millis(100))
                        .map_err(err("wait"))?;
                }
            }
        }
        common::write_result(&p.out, &BwResult { phases })
    }
}
