//! A profiling driver for one hop of a block through [`Iox2`], in one thread with no
//! waiting, so that `valgrind --tool=callgrind` or `perf` count only the work of a hop:
//! robot 0 encodes a block into its loan and publishes it, robot 1 receives and validates
//! it, then answers with a block of the same size, which robot 0 receives and validates.
//!
//! `cargo run --release --example hop_profile -- ENTRIES ITERS [raw]`: `ENTRIES` f64
//! planned readings per block (1826 is the 18.3 kB block, 104854 the 1 MiB one), `ITERS`
//! round trips. With `raw`, the same round trips over a minimal iceoryx2 pair (written
//! once with `loan_slice_uninit` + `write_from_slice`, the receiver reads every byte), for
//! comparison. Every port is closed at the end; no file is left behind.

use std::time::{Duration, Instant};

use fedaif::family::FamilyKind;
use fedaif::runtime::iox2::{Iox2, Role};
use fedaif::runtime::{Addressee, Topic, Transport, TransportError};
use fedaif::wire::{self, BlockKind, BlockMeta, Encoding};
use iceoryx2::prelude::*;

fn meta(sender: u16, round: u32) -> BlockMeta {
    BlockMeta {
        family: FamilyKind::Finite,
        kind: BlockKind::PlannedReadings,
        encoding: Encoding::F64,
        sender,
        round,
        dim: 65_535,
    }
}

#[inline(never)]
fn send(t: &mut Iox2, sender: u16, round: u32, idx: &[u16], val: &[f64]) {
    let m = meta(sender, round);
    let len = wire::block_len(idx.len(), Encoding::F64);
    t.publish_to(
        Topic::Blocks,
        &[Addressee::Robot(usize::from(1 - sender))],
        len,
        &mut |buf| {
            wire::encode_entries_into(buf, &m, idx, val)
                .map(drop)
                .map_err(|e| TransportError::Encode(Box::new(e)))
        },
    )
    .expect("publish");
}

#[inline(never)]
fn recv(t: &mut Iox2, round: u32) -> usize {
    let mut got = 0;
    while got == 0 {
        t.poll(Duration::from_secs(1), &mut |_, bytes| {
            let view = wire::decode(bytes).expect("a valid block");
            assert_eq!(view.meta().round, round);
            got = view.len();
        })
        .expect("poll");
    }
    got
}

fn fedaif(entries: usize, iters: u32) {
    let run = format!("prof{}", std::process::id());
    let mut a = Iox2::open(&run, Role::Robot(0), 2).expect("robot 0");
    let mut b = Iox2::open(&run, Role::Robot(1), 2).expect("robot 1");
    a.set_spin(Some(Duration::MAX));
    b.set_spin(Some(Duration::MAX));
    let idx: Vec<u16> = (0..entries).map(|k| ((k * 65_535) / entries) as u16).collect();
    let val: Vec<f64> = (0..entries).map(|k| 0.55 + 0.4 * ((k % 97) as f64 / 97.0)).collect();
    let t0 = Instant::now();
    for round in 1..=iters {
        send(&mut a, 0, round, &idx, &val);
        assert_eq!(recv(&mut b, round), entries);
        send(&mut b, 1, round, &idx, &val);
        assert_eq!(recv(&mut a, round), entries);
    }
    report("fedaif", t0, iters);
}

type RawPub = iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ()>;
type RawSub = iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>;

#[inline(never)]
fn raw_send(p: &RawPub, src: &[u8]) {
    let s = p.loan_slice_uninit(src.len()).expect("loan");
    s.write_from_slice(src).send().expect("send");
}

#[inline(never)]
fn raw_recv(sub: &RawSub) -> u8 {
    let r = sub.receive().expect("receive").expect("a sample");
    // Read every byte, as a receiver that validates must.
    r.payload().iter().fold(0u8, |a, &b| a ^ b)
}

fn raw(entries: usize, iters: u32) {
    let run = format!("profraw{}", std::process::id());
    let mut c = Config::default();
    c.global.prefix = FileName::new(fedaif::runtime::iox2::PREFIX).expect("prefix");
    let node = NodeBuilder::new().config(&c).create::<ipc::Service>().expect("node");
    let svc = node
        .service_builder(&ServiceName::new(&format!("fedaif/{run}/raw")).expect("name"))
        .publish_subscribe::<[u8]>()
        .payload_alignment(Alignment::new(8).expect("power of two"))
        .max_publishers(2)
        .max_subscribers(2)
        .history_size(0)
        .open_or_create()
        .expect("service");
    let publisher = || {
        svc.publisher_builder()
            .initial_max_slice_len(256)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .expect("publisher")
    };
    let (pa, pb) = (publisher(), publisher());
    let sub = svc.subscriber_builder().create().expect("subscriber");
    let len = wire::block_len(entries, Encoding::F64);
    let src = vec![0x5au8; len];
    let hop = |p: &RawPub| {
        raw_send(p, &src);
        raw_recv(&sub)
    };
    let t0 = Instant::now();
    let mut x = 0;
    for _ in 0..iters {
        x ^= hop(&pa);
        x ^= hop(&pb);
    }
    std::hint::black_box(x);
    report("raw", t0, iters);
}

/// Two threads (on separate cores when two are free), spinning: robot 0 pings, robot 1
/// pongs; prints the one-way p50 and p99 (RTT / 2).
fn fedaif_threads(entries: usize, iters: u32) {
    let run = format!("profth{}", std::process::id());
    let idx: Vec<u16> = (0..entries).map(|k| ((k * 65_535) / entries) as u16).collect();
    let val: Vec<f64> = (0..entries).map(|k| 0.55 + 0.4 * ((k % 97) as f64 / 97.0)).collect();
    let open = |me: usize| {
        let mut t = Iox2::open(&run, Role::Robot(me), 2).expect("robot");
        t.set_spin(Some(Duration::MAX));
        while t.subscriber_count(Topic::Blocks) < 2 {
            std::thread::sleep(Duration::from_millis(1));
        }
        t
    };
    std::thread::scope(|s| {
        s.spawn(|| {
            let mut b = open(1);
            for round in 1..=iters {
                recv(&mut b, round);
                send(&mut b, 1, round, &idx, &val);
            }
            // Stay until the pinger has the last answer.
            while b.subscriber_count(Topic::Blocks) > 1 {
                let _ = b.poll(Duration::from_millis(1), &mut |_, _| {});
            }
        });
        let mut a = open(0);
        let mut rtt = Vec::with_capacity(iters as usize);
        for round in 1..=iters {
            let t0 = Instant::now();
            send(&mut a, 0, round, &idx, &val);
            recv(&mut a, round);
            rtt.push(t0.elapsed().as_nanos() as u64);
        }
        drop(a);
        percentiles("fedaif threads", rtt);
    });
}

fn raw_threads(entries: usize, iters: u32, read_all: bool) {
    let run = format!("profrawth{}", std::process::id());
    let len = wire::block_len(entries, Encoding::F64);
    let barrier = std::sync::Barrier::new(2);
    // One side: its node, a publisher on `out`, a subscriber on `inn`; `ping` measures.
    let side = |out: &str, inn: &str, ping: bool| {
        let mut c = Config::default();
        c.global.prefix = FileName::new(fedaif::runtime::iox2::PREFIX).expect("prefix");
        let node = NodeBuilder::new().config(&c).create::<ipc::Service>().expect("node");
        let svc = |dir: &str| {
            node.service_builder(&ServiceName::new(&format!("fedaif/{run}/{dir}")).expect("name"))
                .publish_subscribe::<[u8]>()
                .payload_alignment(Alignment::new(8).expect("power of two"))
                .max_publishers(1)
                .max_subscribers(1)
                .history_size(0)
                .open_or_create()
                .expect("service")
        };
        let (o, i) = (svc(out), svc(inn));
        let publisher = o
            .publisher_builder()
            .initial_max_slice_len(256)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .expect("publisher");
        let sub = i.subscriber_builder().create().expect("subscriber");
        barrier.wait();
        let recv = || loop {
            if let Some(r) = sub.receive().expect("receive") {
                let b = r.payload();
                return if read_all {
                    b.iter().fold(0u8, |a, &x| a ^ x)
                } else {
                    b[0]
                };
            }
            std::hint::spin_loop();
        };
        let src = vec![if ping { 0x5au8 } else { 0xa5 }; len];
        let mut rtt = Vec::with_capacity(iters as usize);
        for _ in 0..iters {
            if ping {
                let t0 = Instant::now();
                raw_send(&publisher, &src);
                std::hint::black_box(recv());
                rtt.push(t0.elapsed().as_nanos() as u64);
            } else {
                std::hint::black_box(recv());
                raw_send(&publisher, &src);
            }
        }
        barrier.wait();
        rtt
    };
    let rtt = std::thread::scope(|s| {
        s.spawn(|| side("ba", "ab", false));
        side("ab", "ba", true)
    });
    percentiles(
        if read_all {
            "raw threads, reading all"
        } else {
            "raw threads, reading 1 byte"
        },
        rtt,
    );
}

fn percentiles(what: &str, mut rtt: Vec<u64>) {
    rtt.sort_unstable();
    let at = |q: f64| rtt[((rtt.len() - 1) as f64 * q) as usize] as f64 / 2000.0;
    println!("{what}: one-way p50 {:.2} µs, p99 {:.2} µs", at(0.5), at(0.99));
}

fn report(what: &str, t0: Instant, iters: u32) {
    let per = t0.elapsed().as_secs_f64() * 1e9 / f64::from(iters) / 2.0;
    println!("{what}: {per:.0} ns per hop (send + receive, one thread)");
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let entries = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1826);
    let iters = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(10_000);
    match args.get(3).map(String::as_str) {
        Some("raw") => raw(entries, iters),
        Some("threads") => fedaif_threads(entries, iters),
        Some("raw-threads") => raw_threads(entries, iters, false),
        Some("raw-threads-all") => raw_threads(entries, iters, true),
        _ => fedaif(entries, iters),
    }
}
