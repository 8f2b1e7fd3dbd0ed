//! Fault injection for soak tests (issue 7): a [`Transport`] wrapper that loses, delays,
//! duplicates and reorders the increment blocks an endpoint receives, the same for every
//! transport it wraps (in-process or iceoryx2).
//!
//! Faults act per link (sender → this receiver) on the [`Topic::Blocks`] stream; control
//! messages between the world and the robots pass untouched. Every decision is a
//! function of the seed, the receiver and the block's identity (sender, round, kind,
//! and how many times that identity has been seen), not of arrival times, so a failing
//! soak replays exactly.

use std::collections::BTreeMap;
use std::time::Duration;

use rand::Rng;

use super::transport::{Addressee, Fill, Origin, Topic, Transport, TransportError};
use crate::family::SparseVec;
use crate::rng::{Purpose, stream};
use crate::wire;

/// What to inject on each link.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultConfig {
    /// Probability that a block is lost.
    pub drop: f64,
    /// Per link: the loss probability of blocks from a given sender at this receiver,
    /// instead of `drop`.
    pub link_drop: BTreeMap<u16, f64>,
    /// Probability that a (not lost) block is delayed.
    pub delay_prob: f64,
    /// By how many rounds a delayed block is late: it is delivered once a block of a
    /// round at least this much later has arrived.
    pub delay_rounds: u32,
    /// Probability that a (not lost) block is delivered twice.
    pub dup: f64,
    /// Whether the blocks delivered by one poll are shuffled.
    pub reorder: bool,
    /// Seed of the fault decisions.
    pub seed: u64,
    /// Whether this endpoint lies when it republishes: every realized block it publishes
    /// in a teammate's name (a repair answer) goes out with one value changed. A robot
    /// with this fault is an insider that holds the run's secret and its own publisher;
    /// receivers must refuse its copies by their digest (the world's manifest).
    pub corrupt_relays: bool,
}

impl FaultConfig {
    /// No faults.
    pub fn none() -> Self {
        Self {
            drop: 0.0,
            link_drop: BTreeMap::new(),
            delay_prob: 0.0,
            delay_rounds: 0,
            dup: 0.0,
            reorder: false,
            seed: 0,
            corrupt_relays: false,
        }
    }
}

/// What the injector did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FaultStats {
    /// Blocks seen.
    pub seen: u64,
    /// Blocks lost.
    pub dropped: u64,
    /// Blocks delayed.
    pub delayed: u64,
    /// Extra copies delivered.
    pub duplicated: u64,
    /// Polls whose blocks were shuffled.
    pub reordered: u64,
    /// Republished blocks sent with a changed value ([`FaultConfig::corrupt_relays`]).
    pub corrupted: u64,
}

/// A transport whose incoming blocks suffer the configured faults.
#[derive(Debug)]
pub struct Faulty<T> {
    inner: T,
    cfg: FaultConfig,
    receiver: u32,
    copies: BTreeMap<(u16, u32, u8), u32>,
    /// Delayed blocks with the round at which they are due: a block's round plus
    /// `delay_rounds`, in `u64` so that no round or delay can overflow; one due past
    /// `u32::MAX` is never due and waits for [`Faulty::release_all`].
    held: Vec<(u64, Origin, Vec<u8>)>,
    latest_round: u32,
    stats: FaultStats,
}

impl<T: Transport> Faulty<T> {
    /// Wrap `inner`, the endpoint of `receiver` (its id within the team; the world may
    /// use any id not taken by a robot).
    pub fn new(inner: T, receiver: u32, cfg: FaultConfig) -> Self {
        Self {
            inner,
            cfg,
            receiver,
            copies: BTreeMap::new(),
            held: Vec::new(),
            latest_round: 0,
            stats: FaultStats::default(),
        }
    }

    /// What the injector did so far.
    pub fn stats(&self) -> &FaultStats {
        &self.stats
    }

    /// Blocks still held back (delayed and not yet due).
    pub fn held(&self) -> usize {
        self.held.len()
    }

    /// Deliver every block still held back (e.g. once a soak's fault phase is over).
    pub fn release_all(&mut self) -> Vec<Vec<u8>> {
        self.held.drain(..).map(|(_, _, b)| b).collect()
    }

    /// The fault decisions for one arrival of a block: (lost, delayed, duplicated).
    fn decide(&mut self, bytes: &[u8]) -> (bool, bool, bool) {
        // Blocks that do not decode are passed on (and rejected by the receiver).
        let Ok(view) = wire::decode(bytes) else {
            return (false, false, false);
        };
        let m = view.meta();
        let copy = self.copies.entry((m.sender, m.round, m.kind.code())).or_insert(0);
        // Saturating: a block replayed 2^32 times must not overflow (it keeps its last key).
        *copy = copy.saturating_add(1);
        let key = (u64::from(m.sender) << 40) ^ (u64::from(m.kind.code()) << 32) ^ u64::from(*copy);
        let mut rng = stream(self.cfg.seed, key, self.receiver, m.round, Purpose::Faults);
        let drop = self.cfg.link_drop.get(&m.sender).copied().unwrap_or(self.cfg.drop);
        let lost = rng.random::<f64>() < drop;
        let delayed = rng.random::<f64>() < self.cfg.delay_prob && self.cfg.delay_rounds > 0;
        let duplicated = rng.random::<f64>() < self.cfg.dup;
        self.latest_round = self.latest_round.max(m.round);
        // Forget the copy counts of long-past rounds, so that a long soak stays small
        // (a block of such a round seen again restarts its count).
        if self.copies.len() > 4096 {
            let horizon = self.latest_round.saturating_sub(64);
            self.copies.retain(|k, _| k.1 >= horizon);
        }
        (lost, delayed, duplicated)
    }

    /// The lie of [`FaultConfig::corrupt_relays`]: a realized piece of a teammate's,
    /// re-encoded with its first value changed (`None`: `bytes` is not such a block).
    fn corrupted(&self, bytes: &[u8]) -> Option<Vec<u8>> {
        let view = wire::decode(bytes).ok()?;
        let meta = view.meta();
        let relayed = u32::from(meta.sender) != self.receiver;
        if !relayed || !meta.kind.is_realized_piece() || view.is_empty() {
            return None;
        }
        let (idx, mut val): (Vec<u32>, Vec<f64>) = view.iter().unzip();
        // Still a valid increment of every family (a count stays a count).
        val[0] += 1.0;
        wire::encode(&meta, &SparseVec::from_parts(idx, val).ok()?).ok()
    }

    /// Publish through `inner`, with the lie of [`FaultConfig::corrupt_relays`] applied.
    fn publish_with(
        &mut self,
        topic: Topic,
        to: Option<&[Addressee]>,
        len: usize,
        fill: &mut Fill<'_>,
    ) -> Result<(), TransportError> {
        if topic != Topic::Blocks || !self.cfg.corrupt_relays {
            return self.inner.publish_for(topic, to, len, fill);
        }
        let mut bytes = vec![0u8; len];
        fill(&mut bytes)?;
        if let Some(lie) = self.corrupted(&bytes) {
            self.stats.corrupted += 1;
            bytes = lie;
        }
        let mut copy = |b: &mut [u8]| {
            b.copy_from_slice(&bytes);
            Ok(())
        };
        self.inner.publish_for(topic, to, bytes.len(), &mut copy)
    }
}

impl<T: Transport> Transport for Faulty<T> {
    fn publish(&mut self, topic: Topic, len: usize, fill: &mut Fill<'_>) -> Result<(), TransportError> {
        self.publish_with(topic, None, len, fill)
    }

    fn publish_to(
        &mut self,
        topic: Topic,
        to: &[Addressee],
        len: usize,
        fill: &mut Fill<'_>,
    ) -> Result<(), TransportError> {
        self.publish_with(topic, Some(to), len, fill)
    }

    fn poll_from(
        &mut self,
        timeout: Duration,
        on: &mut dyn FnMut(Topic, Origin, &[u8]),
    ) -> Result<usize, TransportError> {
        let mut batch: Vec<(Topic, Origin, Vec<u8>)> = Vec::new();
        let got = self.inner.poll_from(timeout, &mut |topic, origin, bytes| {
            batch.push((topic, origin, bytes.to_vec()))
        })?;
        let mut out: Vec<(Topic, Origin, Vec<u8>)> = Vec::with_capacity(batch.len());
        for (topic, origin, bytes) in batch {
            if topic != Topic::Blocks {
                out.push((topic, origin, bytes));
                continue;
            }
            self.stats.seen += 1;
            let (lost, delayed, duplicated) = self.decide(&bytes);
            if lost {
                self.stats.dropped += 1;
                continue;
            }
            if duplicated {
                self.stats.duplicated += 1;
                out.push((topic, origin, bytes.clone()));
            }
            if delayed {
                self.stats.delayed += 1;
                let round = wire::decode(&bytes).map_or(0, |v| v.meta().round);
                self.held
                    .push((u64::from(round) + u64::from(self.cfg.delay_rounds), origin, bytes));
            } else {
                out.push((topic, origin, bytes));
            }
        }
        // Release what is due.
        let latest = self.latest_round;
        let (due, keep): (Vec<_>, Vec<_>) = self.held.drain(..).partition(|(at, _, _)| *at <= u64::from(latest));
        self.held = keep;
        out.extend(due.into_iter().map(|(_, o, b)| (Topic::Blocks, o, b)));
        if self.cfg.reorder && out.len() > 1 {
            self.stats.reordered += 1;
            let mut rng = stream(
                self.cfg.seed,
                self.stats.reordered,
                self.receiver,
                latest,
                Purpose::Faults,
            );
            // Fisher-Yates over the blocks only; control messages keep their order.
            let blocks: Vec<usize> = (0..out.len()).filter(|&k| out[k].0 == Topic::Blocks).collect();
            for i in (1..blocks.len()).rev() {
                let j = rng.random_range(0..=i);
                out.swap(blocks[i], blocks[j]);
            }
        }
        let n = out.len();
        for (topic, origin, bytes) in &out {
            on(*topic, *origin, bytes);
        }
        Ok(if got == 0 { 0 } else { n })
    }

    fn fault_stats(&self) -> FaultStats {
        self.stats.clone()
    }

    fn reconnect(&mut self) -> Result<(), TransportError> {
        self.inner.reconnect()
    }

    fn block_publisher(&self) -> Option<u128> {
        self.inner.block_publisher()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::family::{FamilyKind, SparseVec};
    use crate::runtime::transport::InProc;
    use crate::wire::{BlockKind, BlockMeta, Encoding};

    fn block(sender: u16, round: u32) -> Vec<u8> {
        let meta = BlockMeta {
            family: FamilyKind::Finite,
            kind: BlockKind::Realized,
            encoding: Encoding::F64,
            sender,
            round,
            dim: 4,
        };
        wire::encode(&meta, &SparseVec::from_parts(vec![1], vec![0.5]).unwrap()).unwrap()
    }

    /// Send 400 blocks through a faulty link and record what arrives, in order.
    fn run(cfg: FaultConfig) -> (Vec<(u16, u32)>, FaultStats) {
        let mut ends = InProc::team(&[vec![], vec![Topic::Blocks]]);
        let rx = ends.pop().unwrap();
        let mut tx = ends.pop().unwrap();
        let mut rx = Faulty::new(rx, 1, cfg);
        let mut arrived = Vec::new();
        for round in 0..100u32 {
            for sender in 0..4u16 {
                let b = block(sender, round);
                tx.publish(Topic::Blocks, b.len(), &mut |buf| {
                    buf.copy_from_slice(&b);
                    Ok(())
                })
                .unwrap();
            }
            rx.poll(Duration::from_millis(50), &mut |_, bytes| {
                let m = wire::decode(bytes).unwrap().meta();
                arrived.push((m.sender, m.round));
            })
            .unwrap();
        }
        for b in rx.release_all() {
            let m = wire::decode(&b).unwrap().meta();
            arrived.push((m.sender, m.round));
        }
        (arrived, rx.stats().clone())
    }

    #[test]
    fn faults_are_seeded_and_replay_exactly() {
        let cfg = FaultConfig {
            drop: 0.2,
            link_drop: BTreeMap::new(),
            delay_prob: 0.3,
            delay_rounds: 2,
            dup: 0.1,
            reorder: true,
            seed: 42,
            corrupt_relays: false,
        };
        let (a, sa) = run(cfg.clone());
        let (b, sb) = run(cfg.clone());
        assert_eq!(a, b, "same seed, same deliveries in the same order");
        assert_eq!(sa, sb);
        let (c, _) = run(FaultConfig {
            seed: 43,
            ..cfg.clone()
        });
        assert_ne!(a, c);
        // Rates near the configured ones (400 blocks).
        assert!((50..=110).contains(&sa.dropped), "{sa:?}");
        assert!(sa.delayed > 50 && sa.duplicated > 10, "{sa:?}");
        assert_eq!(a.len() as u64, sa.seen - sa.dropped + sa.duplicated);
        // Delayed blocks arrive after blocks of later rounds.
        assert!(a.windows(2).any(|w| w[1].1 + 1 < w[0].1), "no block arrived late");
    }

    /// A liar changes exactly the realized pieces it republishes in a teammate's name:
    /// its own blocks, anticipated blocks and requests go out as they came.
    #[test]
    fn a_liar_changes_only_what_it_republishes() {
        let mut ends = InProc::team(&[vec![], vec![Topic::Blocks]]);
        let mut rx = ends.pop().unwrap();
        let tx = ends.pop().unwrap();
        let cfg = FaultConfig {
            corrupt_relays: true,
            ..FaultConfig::none()
        };
        let mut tx = Faulty::new(tx, 0, cfg);
        let with = |sender: u16, kind: BlockKind| {
            let meta = BlockMeta {
                family: FamilyKind::Finite,
                kind,
                encoding: Encoding::F64,
                sender,
                round: 7,
                dim: 4,
            };
            wire::encode(&meta, &SparseVec::from_parts(vec![1, 3], vec![0.5, 2.0]).unwrap()).unwrap()
        };
        let sent = [
            with(0, BlockKind::Realized),
            with(2, BlockKind::Realized),
            with(2, BlockKind::Anticipated),
            with(1, BlockKind::Realized),
        ];
        for b in &sent {
            tx.publish(Topic::Blocks, b.len(), &mut |buf| {
                buf.copy_from_slice(b);
                Ok(())
            })
            .unwrap();
        }
        let mut got = Vec::new();
        rx.poll(Duration::from_millis(50), &mut |_, b| got.push(b.to_vec()))
            .unwrap();
        assert_eq!(got.len(), 4);
        assert_eq!(tx.stats().corrupted, 2);
        for (i, (g, s)) in got.iter().zip(&sent).enumerate() {
            let (g, s) = (wire::decode(g).unwrap(), wire::decode(s).unwrap());
            assert_eq!(g.meta(), s.meta());
            let (gv, sv): (Vec<_>, Vec<_>) = (g.iter().collect(), s.iter().collect());
            if i == 1 || i == 3 {
                assert_eq!(gv, vec![(1, 1.5), (3, 2.0)], "block {i}");
            } else {
                assert_eq!(gv, sv, "block {i}");
            }
        }
    }

    /// A per-link loss overrides the run's: here every block from sender 2 is lost and
    /// nothing else is.
    #[test]
    fn per_link_loss() {
        let cfg = FaultConfig {
            link_drop: [(2u16, 1.0)].into_iter().collect(),
            ..FaultConfig::none()
        };
        let (a, s) = run(cfg);
        assert_eq!(s.dropped, 100);
        assert!(a.iter().all(|(sender, _)| *sender != 2));
        assert_eq!(a.len(), 300);
    }

    /// A delay past the last round (a huge round from a hostile or corrupt block, or a
    /// huge `delay_rounds`) neither overflows (it panicked in a debug build) nor wraps
    /// (in release the block came out at once): the block is held until `release_all`.
    #[test]
    fn a_delay_past_the_last_round_holds_the_block() {
        let mut ends = InProc::team(&[vec![], vec![Topic::Blocks]]);
        let rx = ends.pop().unwrap();
        let mut tx = ends.pop().unwrap();
        let cfg = FaultConfig {
            delay_prob: 1.0,
            delay_rounds: 5,
            ..FaultConfig::none()
        };
        let mut rx = Faulty::new(rx, 1, cfg);
        let mut arrived = Vec::new();
        for (round, delay) in [(u32::MAX - 1, 5), (u32::MAX, 5), (3, u32::MAX)] {
            rx.cfg.delay_rounds = delay;
            let b = block(0, round);
            tx.publish(Topic::Blocks, b.len(), &mut |buf| {
                buf.copy_from_slice(&b);
                Ok(())
            })
            .unwrap();
            rx.poll(Duration::from_millis(50), &mut |_, bytes| {
                arrived.push(wire::decode(bytes).unwrap().meta().round);
            })
            .unwrap();
        }
        assert_eq!(arrived, Vec::<u32>::new(), "nothing is due before a later round exists");
        assert_eq!(rx.stats().delayed, 3);
        assert_eq!(rx.held(), 3);
        let released: Vec<u32> = rx
            .release_all()
            .iter()
            .map(|b| wire::decode(b).unwrap().meta().round)
            .collect();
        assert_eq!(released, vec![u32::MAX - 1, u32::MAX, 3]);
    }

    #[test]
    fn no_faults_is_the_identity() {
        let (a, s) = run(FaultConfig::none());
        let want: Vec<(u16, u32)> = (0..100u32).flat_map(|r| (0..4u16).map(move |s| (s, r))).collect();
        assert_eq!(a, want);
        assert_eq!(s.dropped + s.delayed + s.duplicated, 0);
    }
}
