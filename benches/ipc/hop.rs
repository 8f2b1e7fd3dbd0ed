//! One hop, as ping-pong between two processes (or two threads for crossbeam): the pinger
//! publishes a message, the ponger answers with one of the same size, and the pinger
//! records the round trip. Three variants:
//!
//! - **fedaif**: two [`Iox2`] endpoints (robots 0 and 1 of a team of 2) exchanging real
//!   wire blocks on the block topic: encoded in place into the loan by
//!   [`Transport::publish_to`] addressed to the peer (only its doorbell is rung),
//!   validated with [`wire::decode`] on receipt. The block topic also delivers each
//!   endpoint's own blocks back to it; `Iox2` skips them by publisher id, as in the runtime.
//! - **raw**: a minimal iceoryx2 0.10 `[u8]` publisher/subscriber pair per direction plus
//!   an event notifier/listener pair (blocking mode only), no fedaif code: the payload is
//!   written once with `loan_slice_uninit` + `write_from_slice`; the receiver reads every
//!   byte once ([`read_all`]) and takes the 8-byte sequence number.
//! - **crossbeam**: two threads of one process and two bounded crossbeam channels; a
//!   buffer moves back and forth and each side writes the payload into it once per hop.
//!
//! The orchestrator pins the two processes of a pair to CPUs 0 and 1 (or both to CPU 0
//! for the shared-core rows), because a pair left to the scheduler switches between
//! sharing a core and not during a run, and its latency distribution with it. Spinning is
//! only measured on separate cores: a busy-polling receiver on the sender's core delays
//! the sender by up to its time slice.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use crossbeam_channel::{Receiver, Sender, TryRecvError, bounded};
use fedaif::runtime::iox2::{Iox2, Role};
use fedaif::runtime::{Addressee, Topic, Transport, TransportError};
use fedaif::wire;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

use super::common::{self, STOP, check_deadline, entries, meta};

/// Set-up deadline (services, peers).
pub const SETUP: Duration = Duration::from_secs(10);
/// Longest a ponger waits for the next ping.
pub const IDLE: Duration = Duration::from_secs(30);
/// Longest a pinger waits for one answer once the exchange runs.
pub const ANSWER: Duration = Duration::from_secs(5);

/// How a receiver waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Wait {
    /// Block on the doorbell / event listener / channel (the default).
    Block,
    /// Busy-poll the receive call.
    Spin,
    /// fedaif only: busy-poll for this many µs, then block.
    SpinThenBlock(u64),
}

impl Wait {
    pub fn name(self) -> String {
        match self {
            Self::Block => "blocking".into(),
            Self::Spin => "spinning".into(),
            Self::SpinThenBlock(us) => format!("spin {us} µs, then block"),
        }
    }

    fn fedaif(self) -> Option<Duration> {
        match self {
            Self::Block => None,
            Self::Spin => Some(Duration::MAX),
            Self::SpinThenBlock(us) => Some(Duration::from_micros(us)),
        }
    }
}

/// What both processes of a pair are given.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HopParams {
    pub run: String,
    /// 0: the pinger (measures), 1: the ponger.
    pub side: u8,
    pub wait: Wait,
    /// Block entries per size (fedaif).
    pub entries: Vec<usize>,
    /// Bytes per size (raw, crossbeam): the fedaif block's wire length.
    pub wire: Vec<usize>,
    pub warmup: usize,
    pub iters: usize,
    /// Time cap per size (after at least `min_iters` measured round trips).
    pub max_secs: f64,
    pub min_iters: usize,
    pub out: PathBuf,
}

/// Round trips in ns, per size.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
pub struct HopResult {
    pub rtt_ns: Vec<Vec<u64>>,
}

/// The measuring loop shared by all variants: `exchange(size index, seq)` sends one ping
/// and returns when its answer arrived.
pub fn measure(p: &HopParams, mut exchange: impl FnMut(usize, u32, bool) -> Result<()>) -> Result<HopResult> {
    let mut seq = 0u32;
    let mut out = HopResult::default();
    for k in 0..p.entries.len() {
        let mut rtts = Vec::with_capacity(p.iters);
        let mut started = None;
        for i in 0..p.warmup + p.iters {
            seq += 1;
            let t0 = Instant::now();
            exchange(k, seq, seq == 1)?;
            let dt = t0.elapsed();
            if i >= p.warmup {
                rtts.push(dt.as_nanos() as u64);
                let s = *started.get_or_insert(t0);
                if rtts.len() >= p.min_iters && s.elapsed().as_secs_f64() > p.max_secs {
                    break;
                }
            }
        }
        out.rtt_ns.push(rtts);
    }
    Ok(out)
}

// ---------------------------------------------------------------- fedaif

/// Encode a block in place into the transport's loan and publish it.
pub fn fedaif_send(t: &mut dyn Transport, sender: u16, round: u32, idx: &[u16], val: &[f64]) -> Result<()> {
    fedaif_send_to(t, &[], sender, round, idx, val)
}

/// [`fedaif_send`] with an addressee hint ([`Transport::publish_to`]); `to` empty: no
/// hint, every subscriber's doorbell is rung.
pub fn fedaif_send_to(
    t: &mut dyn Transport,
    to: &[Addressee],
    sender: u16,
    round: u32,
    idx: &[u16],
    val: &[f64],
) -> Result<()> {
    let m = meta(sender, round);
    let len = wire::block_len(idx.len(), common::ENCODING);
    let mut fill = |buf: &mut [u8]| {
        wire::encode_entries_into(buf, &m, idx, val)
            .map(drop)
            .map_err(|e| TransportError::Encode(Box::new(e)))
    };
    if to.is_empty() {
        t.publish(Topic::Blocks, len, &mut fill)?;
    } else {
        t.publish_to(Topic::Blocks, to, len, &mut fill)?;
    }
    Ok(())
}

/// Wait until `deadline` for a valid block accepted by `want(sender, round)`; returns its
/// sender, round and entry count. Every block received is validated, as the runtime does.
pub fn fedaif_recv(
    t: &mut dyn Transport,
    deadline: Instant,
    want: &dyn Fn(u16, u32) -> bool,
) -> Result<Option<(u16, u32, usize)>> {
    let mut got = None;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(None);
        }
        t.poll(left.min(Duration::from_millis(100)), &mut |topic, bytes| {
            if topic != Topic::Blocks || got.is_some() {
                return;
            }
            if let Ok(view) = wire::decode(bytes) {
                let m = view.meta();
                if want(m.sender, m.round) {
                    got = Some((m.sender, m.round, view.len()));
                }
            }
        })?;
        if got.is_some() {
            return Ok(got);
        }
    }
}

/// Open robot `me` of a team of `team` and wait until `subscribers` block subscribers exist.
pub fn fedaif_open(run: &str, me: usize, team: usize, subscribers: usize, wait: Option<Duration>) -> Result<Iox2> {
    let mut t = Iox2::open(run, Role::Robot(me), team)?;
    t.set_spin(wait);
    let deadline = Instant::now() + SETUP;
    while t.subscriber_count(Topic::Blocks) < subscribers {
        check_deadline(deadline, "block subscribers of the team")?;
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(t)
}

/// Wait (draining) until only `left` block subscribers remain, so that no peer loses the
/// last message when this endpoint goes away.
pub fn fedaif_linger(t: &mut Iox2, left: usize) {
    let deadline = Instant::now() + Duration::from_secs(5);
    while t.subscriber_count(Topic::Blocks) > left && Instant::now() < deadline {
        let _ = t.poll(Duration::from_millis(1), &mut |_, _| {});
    }
}

/// Open endpoint `role` of run `run` (a team of `team`) over fedaif's Zenoh transport,
/// the world listening on `endpoint` and the robots connecting to it, waiting as `wait`
/// says.
#[cfg(feature = "zenoh")]
pub fn zenoh_open(
    run: &str,
    role: Role,
    team: usize,
    endpoint: &str,
    wait: Option<Duration>,
) -> Result<fedaif::runtime::zenoh::Zenoh> {
    use fedaif::runtime::zenoh::{Zenoh, ZenohOptions};
    let options = ZenohOptions {
        endpoint: Some(endpoint.to_string()),
        ..ZenohOptions::loopback(SETUP)
    };
    let mut t = Zenoh::open(run, role, team, &options)?;
    t.set_spin(wait);
    Ok(t)
}

/// A robot's endpoint in a benchmark of many processes: fedaif's iceoryx2 transport, or
/// its Zenoh one (connected to a world process).
pub enum End {
    Iox(Box<Iox2>),
    #[cfg(feature = "zenoh")]
    Zenoh(Box<fedaif::runtime::zenoh::Zenoh>),
}

impl End {
    /// Robot `me` of a team of `team`: over iceoryx2 once every robot's block subscriber
    /// is there ([`fedaif_open`]); over Zenoh (`zenoh`: the world's endpoint) at once.
    pub fn open(run: &str, me: usize, team: usize, wait: Option<Duration>, zenoh: Option<&str>) -> Result<Self> {
        let Some(endpoint) = zenoh else {
            return Ok(Self::Iox(Box::new(fedaif_open(run, me, team, team, wait)?)));
        };
        #[cfg(feature = "zenoh")]
        return Ok(Self::Zenoh(Box::new(zenoh_open(
            run,
            Role::Robot(me),
            team,
            endpoint,
            wait,
        )?)));
        #[cfg(not(feature = "zenoh"))]
        bail!("over Zenoh ({endpoint}): this bench was built without the feature zenoh")
    }

    pub fn transport(&mut self) -> &mut dyn Transport {
        match self {
            Self::Iox(t) => &mut **t,
            #[cfg(feature = "zenoh")]
            Self::Zenoh(t) => &mut **t,
        }
    }

    /// After the last message: over iceoryx2, until the others' subscribers are gone
    /// ([`fedaif_linger`]); over Zenoh (no subscriber count), draining for `zenoh_wait`
    /// for the message to leave.
    pub fn linger(&mut self, zenoh_wait: Duration) {
        match self {
            Self::Iox(t) => fedaif_linger(t, 1),
            #[cfg(feature = "zenoh")]
            Self::Zenoh(t) => {
                let _ = fedaif_recv(&mut **t, Instant::now() + zenoh_wait, &|_, _| false);
            }
        }
        #[cfg(not(feature = "zenoh"))]
        let _ = zenoh_wait;
    }
}

pub fn fedaif(p: HopParams) -> Result<()> {
    let me = usize::from(p.side);
    let mut t = fedaif_open(&p.run, me, 2, 2, p.wait.fedaif())?;
    if me == 0 {
        let blocks: Vec<_> = p.entries.iter().map(|&c| entries(c)).collect();
        // Each block is for the peer only: the world's doorbell (no world runs here) and
        // any other endpoint's are left alone.
        let peer = [Addressee::Robot(1)];
        let result = measure(&p, |k, seq, first| {
            let (idx, val) = &blocks[k];
            fedaif_send_to(&mut t, &peer, 0, seq, idx, val)?;
            // The first ping is repeated until answered (the peer's ports may still connect).
            let patience = if first { Duration::from_millis(200) } else { ANSWER };
            let give_up = Instant::now() + SETUP;
            loop {
                match fedaif_recv(&mut t, Instant::now() + patience, &|s, r| s == 1 && r == seq)? {
                    Some(_) => return Ok(()),
                    None if first && Instant::now() < give_up => fedaif_send_to(&mut t, &peer, 0, seq, idx, val)?,
                    None => bail!("fedaif pinger: no answer to ping {seq}"),
                }
            }
        })?;
        let (idx, val) = entries(1);
        fedaif_send(&mut t, 0, STOP, &idx, &val)?;
        fedaif_linger(&mut t, 1);
        common::write_result(&p.out, &result)
    } else {
        let mut cache: HashMap<usize, (Vec<u16>, Vec<f64>)> = HashMap::new();
        loop {
            let Some((_, round, count)) = fedaif_recv(&mut t, Instant::now() + IDLE, &|s, _| s == 0)? else {
                bail!("fedaif ponger: no ping for {IDLE:?}");
            };
            if round == STOP {
                return Ok(());
            }
            let (idx, val) = cache.entry(count).or_insert_with(|| entries(count));
            fedaif_send_to(&mut t, &[Addressee::Robot(0)], 1, round, idx, val)?;
        }
    }
}

// ---------------------------------------------------------------- raw iceoryx2

type RawPub = Publisher<ipc::Service, [u8], ()>;
type RawSub = Subscriber<ipc::Service, [u8], ()>;
type RawFactory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>;

struct RawEnd {
    out_svc: RawFactory,
    in_svc: RawFactory,
    publisher: RawPub,
    subscriber: RawSub,
    notifier: Notifier<ipc::Service>,
    listener: Listener<ipc::Service>,
    spin: bool,
    _node: Node<ipc::Service>,
}

fn err<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> anyhow::Error {
    move |e| anyhow::anyhow!("{what}: {e:?}")
}

impl RawEnd {
    fn open(run: &str, side: u8, spin: bool) -> Result<Self> {
        let node = NodeBuilder::new()
            .name(&NodeName::new(&format!("raw{side}-{run}")).map_err(err("node name"))?)
            .config(&common::raw_config())
            .create::<ipc::Service>()
            .map_err(err("node"))?;
        let svc = |dir: &str| -> Result<RawFactory> {
            node.service_builder(&ServiceName::new(&format!("fedaif/{run}/raw/{dir}")).map_err(err("name"))?)
                .publish_subscribe::<[u8]>()
                .payload_alignment(Alignment::new(8).expect("power of two"))
                .max_publishers(1)
                .max_subscribers(1)
                .history_size(0)
                .open_or_create()
                .map_err(err("publish-subscribe service"))
        };
        let ev = |dir: &str| {
            node.service_builder(&ServiceName::new(&format!("fedaif/{run}/raw/ev{dir}")).map_err(err("name"))?)
                .event()
                .max_notifiers(1)
                .max_listeners(1)
                .open_or_create()
                .map_err(err("event service"))
        };
        let (out, inn) = if side == 0 { ("a2b", "b2a") } else { ("b2a", "a2b") };
        let out_svc = svc(out)?;
        let in_svc = svc(inn)?;
        let publisher = out_svc
            .publisher_builder()
            .initial_max_slice_len(256)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(err("publisher"))?;
        let subscriber = in_svc.subscriber_builder().create().map_err(err("subscriber"))?;
        let notifier = ev(out)?.notifier_builder().create().map_err(err("notifier"))?;
        let listener = ev(inn)?.listener_builder().create().map_err(err("listener"))?;
        let end = Self {
            out_svc,
            in_svc,
            publisher,
            subscriber,
            notifier,
            listener,
            spin,
            _node: node,
        };
        let deadline = Instant::now() + SETUP;
        while end.out_svc.dynamic_config().number_of_subscribers() < 1
            || end.in_svc.dynamic_config().number_of_publishers() < 1
        {
            check_deadline(deadline, "the raw peer")?;
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(end)
    }

    fn send(&self, src: &mut [u8], seq: u64) -> Result<()> {
        src[..8].copy_from_slice(&seq.to_le_bytes());
        let sample = self.publisher.loan_slice_uninit(src.len()).map_err(err("loan"))?;
        sample.write_from_slice(src).send().map_err(err("send"))?;
        if !self.spin {
            self.notifier.notify().map_err(err("notify"))?;
        }
        Ok(())
    }

    /// The next message's sequence number and length, or None at the deadline.
    fn recv(&self, deadline: Instant) -> Result<Option<(u64, usize)>> {
        let mut spins = 0u32;
        loop {
            if let Some(s) = self.subscriber.receive().map_err(err("receive"))? {
                let b = s.payload();
                // Read every byte once, as any receiver that uses the message must (fedaif's
                // validates it): the cost of moving the payload to this core is then paid
                // by both variants.
                std::hint::black_box(read_all(b));
                let seq = u64::from_le_bytes(b[..8].try_into().expect("8 bytes"));
                return Ok(Some((seq, b.len())));
            }
            if self.spin {
                spins = spins.wrapping_add(1);
                if spins % 256 == 0 && Instant::now() > deadline {
                    return Ok(None);
                }
                std::hint::spin_loop();
            } else {
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    return Ok(None);
                }
                self.listener
                    .timed_wait(|_| {}, left.min(Duration::from_millis(100)))
                    .map_err(err("wait"))?;
            }
        }
    }
}

/// A fold over every byte of `b` (8 at a time, vectorized): what reading a message costs.
pub fn read_all(b: &[u8]) -> u64 {
    let words = b.chunks_exact(8);
    let tail = words.remainder().iter().fold(0u64, |a, &x| a ^ u64::from(x));
    words.fold(tail, |a, w| a ^ u64::from_le_bytes(w.try_into().unwrap_or([0; 8])))
}

pub fn raw(p: HopParams) -> Result<()> {
    let end = RawEnd::open(&p.run, p.side, p.wait == Wait::Spin)?;
    if p.side == 0 {
        let mut bufs: Vec<Vec<u8>> = p.wire.iter().map(|&n| vec![0x5a; n]).collect();
        let result = measure(&p, |k, seq, first| {
            end.send(&mut bufs[k], u64::from(seq))?;
            let patience = if first { Duration::from_millis(200) } else { ANSWER };
            let give_up = Instant::now() + SETUP;
            loop {
                match end.recv(Instant::now() + patience)? {
                    Some((s, _)) if s == u64::from(seq) => return Ok(()),
                    Some(_) => {}
                    None if first && Instant::now() < give_up => end.send(&mut bufs[k], u64::from(seq))?,
                    None => bail!("raw pinger: no answer to ping {seq}"),
                }
            }
        })?;
        end.send(&mut [0u8; 8], u64::MAX)?;
        let deadline = Instant::now() + Duration::from_secs(5);
        while end.out_svc.dynamic_config().number_of_subscribers() > 0 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
        common::write_result(&p.out, &result)
    } else {
        let mut cache: HashMap<usize, Vec<u8>> = HashMap::new();
        loop {
            let Some((seq, len)) = end.recv(Instant::now() + IDLE)? else {
                bail!("raw ponger: no ping for {IDLE:?}");
            };
            if seq == u64::MAX {
                return Ok(());
            }
            let buf = cache.entry(len).or_insert_with(|| vec![0xa5; len]);
            end.send(buf, seq)?;
        }
    }
}

// ---------------------------------------------------------------- crossbeam

fn xb_recv(rx: &Receiver<Vec<u8>>, spin: bool) -> Result<Vec<u8>> {
    if !spin {
        return Ok(rx.recv_timeout(IDLE)?);
    }
    let deadline = Instant::now() + IDLE;
    let mut spins = 0u32;
    loop {
        match rx.try_recv() {
            Ok(v) => return Ok(v),
            Err(TryRecvError::Empty) => {
                spins = spins.wrapping_add(1);
                if spins % 1024 == 0 {
                    check_deadline(deadline, "crossbeam receive")?;
                }
                std::hint::spin_loop();
            }
            Err(TryRecvError::Disconnected) => bail!("crossbeam peer gone"),
        }
    }
}

fn xb_write(buf: &mut [u8], src: &[u8], seq: u64) {
    buf.copy_from_slice(src);
    buf[..8].copy_from_slice(&seq.to_le_bytes());
}

/// The crossbeam variant, in this process: a pinger thread (the caller) and a ponger.
pub fn crossbeam(p: &HopParams) -> Result<HopResult> {
    let spin = p.wait == Wait::Spin;
    let (to_pong, pong_rx): (Sender<Vec<u8>>, Receiver<Vec<u8>>) = bounded(1);
    let (to_ping, ping_rx): (Sender<Vec<u8>>, Receiver<Vec<u8>>) = bounded(1);
    let ponger = std::thread::spawn(move || -> Result<()> {
        let mut cache: HashMap<usize, Vec<u8>> = HashMap::new();
        loop {
            let mut buf = xb_recv(&pong_rx, spin)?;
            let seq = u64::from_le_bytes(buf[..8].try_into().expect("8 bytes"));
            if seq == u64::MAX {
                return Ok(());
            }
            let len = buf.len();
            let src = cache.entry(len).or_insert_with(|| vec![0xa5; len]);
            xb_write(&mut buf, src, seq);
            to_ping.send(buf)?;
        }
    });
    let srcs: Vec<Vec<u8>> = p.wire.iter().map(|&n| vec![0x5a; n]).collect();
    let mut spare: Vec<Option<Vec<u8>>> = p.wire.iter().map(|&n| Some(vec![0; n])).collect();
    let result = measure(p, |k, seq, _| {
        let mut buf = spare[k].take().expect("the buffer is back");
        xb_write(&mut buf, &srcs[k], u64::from(seq));
        to_pong.send(buf)?;
        let back = xb_recv(&ping_rx, spin)?;
        if u64::from_le_bytes(back[..8].try_into().expect("8 bytes")) != u64::from(seq) {
            bail!("crossbeam: answer out of order");
        }
        spare[k] = Some(back);
        Ok(())
    });
    let mut stop = vec![0u8; 8];
    stop.copy_from_slice(&u64::MAX.to_le_bytes());
    let _ = to_pong.send(stop);
    ponger
        .join()
        .map_err(|_| anyhow::anyhow!("crossbeam ponger panicked"))??;
    result
}
