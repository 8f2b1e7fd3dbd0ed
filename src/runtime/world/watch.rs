//! What the world receives: the robots' control messages, and every block on the
//! team's topic, counted and sized by kind, checked, and archived (realized pieces of
//! the episode, first copy wins) for manifests and repair.

use std::collections::BTreeMap;

use hdrhistogram::Histogram;

use super::super::protocol::{Kind, Manifest, Message, block_digest};
use super::super::robot::FUTURE_ROUNDS;
use super::super::transport::{Origin, Topic};
use super::report::{Histograms, KindStats};
use crate::plan::PlanCodec;
use crate::testbed::Testbed;
use crate::wire::{self, BlockKind, Schema};

pub(super) struct Watch<T: Testbed> {
    pub cfg: T::Config,
    pub family: T::Family,
    pub schema: Schema,
    pub team: u16,
    /// The current round: blocks far beyond it are refused.
    pub current_round: u32,
    /// First round of the current episode (the archive holds only this episode).
    pub first_round: u32,
    pub control: Vec<Message<T>>,
    pub kinds: BTreeMap<&'static str, KindStats>,
    pub snapshots: BTreeMap<(u32, u16), Vec<(u32, f64)>>,
    /// Realized pieces of the episode as first seen: (round, sender, kind code) → bytes.
    pub archive: BTreeMap<(u32, u16, u8), Vec<u8>>,
    pub requests: Vec<(u16, Vec<(u16, u32)>)>,
    pub rejected_blocks: u64,
    pub rejected_by_cause: BTreeMap<String, u64>,
    pub rejected_control: u64,
    pub retransmitted_seen: u64,
    /// See [`super::report::Resilience::relays_unseen`].
    pub relays_unseen: u64,
    pub requests_seen: u64,
    pub hist: Histograms,
    /// Every block publisher admitted for robot i (from its Hellos): blocks on robot i's
    /// stream from any other port are refused.
    pub publishers: Vec<Vec<u128>>,
    /// The actions publisher of the process admitted for robot i (the one its Hello
    /// came from): its other messages on robot i's actions stream from any other port are
    /// refused. `None`: none admitted, or a transport without publisher ids.
    pub actions_from: Vec<Option<u128>>,
    /// The actions publisher each Hello came from, by (robot, nonce), until admitted.
    hello_origins: BTreeMap<(u16, u64), u128>,
}

/// Hellos whose publishers [`Watch`] remembers until one is admitted (a forger may say
/// Hello without end).
const HELLO_ORIGINS_MAX: usize = 1024;

impl<T: Testbed> Watch<T> {
    pub fn new(cfg: &T::Config, team: u16) -> Self {
        Self {
            cfg: cfg.clone(),
            family: T::family(cfg),
            schema: T::schema(cfg),
            team,
            current_round: 0,
            first_round: 0,
            control: Vec::new(),
            kinds: BTreeMap::new(),
            snapshots: BTreeMap::new(),
            archive: BTreeMap::new(),
            requests: Vec::new(),
            rejected_blocks: 0,
            rejected_by_cause: BTreeMap::new(),
            rejected_control: 0,
            retransmitted_seen: 0,
            relays_unseen: 0,
            requests_seen: 0,
            hist: Histograms::new(),
            publishers: vec![Vec::new(); usize::from(team)],
            actions_from: vec![None; usize::from(team)],
            hello_origins: BTreeMap::new(),
        }
    }

    /// Admit, for robot `r`, the actions publisher its Hello of `nonce` came from.
    pub fn admit_actions(&mut self, r: u16, nonce: u64) {
        if let (Some(id), Some(slot)) = (
            self.hello_origins.remove(&(r, nonce)),
            self.actions_from.get_mut(usize::from(r)),
        ) {
            *slot = Some(id);
        }
    }

    /// A control message from a robot: refused when it arrived on another robot's
    /// actions stream, or on the robot's own from a port other than the admitted one
    /// (Hellos excepted: they are how a process is admitted).
    fn take_control(&mut self, origin: Origin, c: Message<T>) {
        match origin {
            Origin::Unchecked => {}
            Origin::Robot(i, id) if i == usize::from(c.robot) => {
                if let super::super::protocol::Body::Hello(h) = &c.body {
                    if self.hello_origins.len() >= HELLO_ORIGINS_MAX {
                        self.hello_origins.clear();
                    }
                    self.hello_origins.insert((c.robot, h.nonce), id);
                } else if self.actions_from[i].is_some_and(|a| a != id) {
                    self.rejected_control += 1;
                    return;
                }
            }
            _ => {
                self.rejected_control += 1;
                return;
            }
        }
        self.control.push(c);
    }

    fn reject(&mut self, cause: &str) {
        self.rejected_blocks += 1;
        *self.rejected_by_cause.entry(cause.to_string()).or_default() += 1;
    }

    /// Admit `id` as a block publisher of robot `r` (from its authentic Hello).
    pub fn admit_publisher(&mut self, r: u16, id: u128) {
        if let Some(ids) = self.publishers.get_mut(usize::from(r)) {
            if !ids.contains(&id) {
                ids.push(id);
            }
        }
    }

    pub fn take(&mut self, topic: Topic, origin: Origin, bytes: &[u8]) {
        match topic {
            Topic::Actions => match Message::<T>::decode(&self.cfg, self.team, bytes) {
                Ok(c) => self.take_control(origin, c),
                Err(_) => self.rejected_control += 1,
            },
            Topic::Blocks => self.take_block(origin, bytes),
            Topic::Control => {}
        }
    }

    fn take_block(&mut self, origin: Origin, bytes: &[u8]) {
        let view = match wire::decode_for(bytes, &self.schema) {
            Ok(v) if v.meta().sender < self.team => v,
            Ok(_) => return self.reject("UnknownSender"),
            Err(e) => return self.reject(e.cause()),
        };
        // Only the port the world admitted for a robot speaks on its stream; an
        // observer's stream is read, counted and refused.
        let m = view.meta();
        // Whether the block came on its sender's own stream (`false`: a teammate
        // republished it; unknown without publisher ids, taken as the sender's).
        let original = match origin {
            Origin::Unchecked => true,
            Origin::Observer(..) => return self.reject("ObserverStream"),
            Origin::World(_) => return self.reject("NotAdmitted"),
            Origin::Robot(i, id) => {
                if !self.publishers.get(i).is_some_and(|ids| ids.contains(&id)) {
                    return self.reject("NotAdmitted");
                }
                i == usize::from(m.sender)
            }
        };
        // A teammate republishes only realized pieces in another's name (repair).
        if !original && !m.kind.is_realized_piece() {
            return self.reject("ForgedRelay");
        }
        if m.round > self.current_round.saturating_add(FUTURE_ROUNDS) {
            return self.reject("FarFuture");
        }
        let kind = m.kind;
        if matches!(
            kind,
            BlockKind::Anticipated | BlockKind::PlannedReadings | BlockKind::PlannedVisits
        ) {
            if let Err(e) = self.family.decode_block(&view, &Default::default()) {
                return self.reject(e.cause());
            }
        }
        let k = self.kinds.entry(kind.name()).or_default();
        k.blocks += 1;
        k.payload += view.payload_bytes() as u64;
        k.wire += view.wire_bytes() as u64;
        self.hist
            .block_size
            .entry(kind.name())
            .or_insert_with(|| Histogram::new_with_bounds(1, 1 << 30, 3).expect("valid bounds"))
            .saturating_record(view.wire_bytes() as u64);
        match kind {
            BlockKind::Snapshot => {
                self.snapshots.insert((m.round, m.sender), view.iter().collect());
            }
            BlockKind::Realized | BlockKind::ResourceRealized if m.round >= self.first_round => {
                match self.archive.get(&(m.round, m.sender, kind.code())) {
                    Some(held) if held == bytes => self.retransmitted_seen += 1,
                    // The first copy is the one kept; a different one under the same id
                    // is a conflicting replay from the sender, a forgery from a teammate.
                    Some(_) if original => self.reject("ConflictingReplay"),
                    Some(_) => self.reject("ForgedRelay"),
                    // The archive (and so the manifests' digests) holds only what a
                    // sender published itself; a teammate's copy of a block the world
                    // has not seen from its sender is left aside.
                    None if original => {
                        self.archive.insert((m.round, m.sender, kind.code()), bytes.to_vec());
                    }
                    None => self.relays_unseen += 1,
                }
            }
            // Anticipated pieces are kept too (the first copy), so that a robot whose
            // copies were all lost can ask for them and have them at once.
            kind if kind.is_anticipated_piece() && m.round >= self.first_round => {
                self.archive
                    .entry((m.round, m.sender, kind.code()))
                    .or_insert_with(|| bytes.to_vec());
            }
            BlockKind::Request => {
                self.requests_seen += 1;
                let wanted = view.iter().map(|(s, r)| (s as u16, r as u32)).collect();
                self.requests.push((m.sender, wanted));
            }
            _ => {}
        }
    }

    /// Remove and return the first message of `kind` from `robot` for `round` (any round
    /// if `None`) that `also` accepts.
    pub fn pop(
        &mut self,
        kind: Kind,
        robot: u16,
        round: Option<u32>,
        also: &dyn Fn(&Message<T>) -> bool,
    ) -> Option<Message<T>> {
        let k = self
            .control
            .iter()
            .position(|c| c.kind() == kind && c.robot == robot && round.is_none_or(|r| c.round == r) && also(c))?;
        Some(self.control.remove(k))
    }

    /// The manifest of `round`: the robots whose realized message the world has seen,
    /// and the digests of its pieces.
    pub fn manifest(&self, round: u32) -> Manifest {
        let mut digests = Vec::new();
        let seen = (0..self.team)
            .map(|i| {
                let pieces = BlockKind::REALIZED_PIECES
                    .map(|k| self.archive.get(&(round, i, k.code())).map(|b| block_digest(b)));
                match pieces {
                    [Some(a), Some(b)] => {
                        digests.push([a, b]);
                        true
                    }
                    _ => false,
                }
            })
            .collect();
        Manifest {
            replay: false,
            seen,
            digests,
        }
    }

    /// Whether the realized message (both pieces) of (sender, round) has been seen.
    pub fn has_realized(&self, sender: u16, round: u32) -> bool {
        BlockKind::REALIZED_PIECES
            .iter()
            .all(|k| self.archive.contains_key(&(round, sender, k.code())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::protocol::{Body, Hello};
    use crate::runtime::testing::realized;
    use crate::testbed::rocksample::{Action, RockSample, RsConfig};

    fn act(robot: u16) -> Vec<u8> {
        Message::<RockSample>::new(
            robot,
            3,
            0,
            Body::Act {
                t: 0,
                action: Action::Idle,
            },
        )
        .to_bytes()
    }

    fn hello(robot: u16, nonce: u64) -> Vec<u8> {
        let h = Hello {
            nonce,
            fingerprint: 1,
            pid: 2,
            reserved: 0,
            sent_ns: 0,
            publisher: [0; 16],
            mac: [0; 32],
        };
        Message::<RockSample>::new(robot, 3, 0, Body::Hello(h)).to_bytes()
    }

    /// On a robot's actions stream only that robot's messages count, and once a process
    /// is admitted, only its publisher's: the rest is refused and counted.
    #[test]
    fn actions_count_only_from_the_robots_stream_and_its_admitted_publisher() {
        let mut w = Watch::<RockSample>::new(&RsConfig::new(7, 8, 3), 3);
        let (real, other) = (11u128, 22u128);
        // Robot 2's message on robot 1's stream.
        w.take(Topic::Actions, Origin::Robot(1, real), &act(2));
        assert_eq!((w.control.len(), w.rejected_control), (0, 1));
        // Before an admission any port of robot 1's stream is heard (its Hellos first).
        w.take(Topic::Actions, Origin::Robot(1, real), &hello(1, 5));
        w.take(Topic::Actions, Origin::Robot(1, other), &hello(1, 6));
        assert_eq!(w.control.len(), 2);
        w.admit_actions(1, 5);
        assert_eq!(w.actions_from[1], Some(real));
        w.take(Topic::Actions, Origin::Robot(1, other), &act(1));
        assert_eq!((w.control.len(), w.rejected_control), (2, 2), "another port's act");
        w.take(Topic::Actions, Origin::Robot(1, real), &act(1));
        assert_eq!((w.control.len(), w.rejected_control), (3, 2), "the admitted port's act");
        // A new process's Hello admitted in its turn: the old port is refused from then on.
        w.admit_actions(1, 6);
        w.take(Topic::Actions, Origin::Robot(1, real), &act(1));
        assert_eq!((w.control.len(), w.rejected_control), (3, 3));
        // A transport without publisher ids checks nothing.
        w.take(Topic::Actions, Origin::Unchecked, &act(2));
        assert_eq!(w.control.len(), 4);
    }

    /// The archive, and so the manifest's digests, holds what a sender published on its
    /// own stream: a teammate's copy is compared with it (a different one is a forged
    /// relay), a teammate's copy of a block not seen from its sender is left aside, and
    /// a teammate may not publish an anticipated piece in another's name.
    #[test]
    fn the_archive_and_the_manifest_hold_only_what_senders_published() {
        let mut w = Watch::<RockSample>::new(&RsConfig::new(7, 8, 3), 3);
        for (r, id) in [(0, 10), (1, 11), (2, 12)] {
            w.admit_publisher(r, id);
        }
        let genuine = realized(1, BlockKind::Realized, 1.0);
        let resource = realized(1, BlockKind::ResourceRealized, 1.0);
        // Robot 2 relays robot 1's realized block before robot 1's own arrives.
        w.take(Topic::Blocks, Origin::Robot(2, 12), &genuine);
        assert_eq!((w.relays_unseen, w.archive.len()), (1, 0));
        w.take(Topic::Blocks, Origin::Robot(1, 11), &genuine);
        w.take(Topic::Blocks, Origin::Robot(1, 11), &resource);
        // A faithful relay, then a forged one with the same ids.
        w.take(Topic::Blocks, Origin::Robot(0, 10), &genuine);
        assert_eq!(w.retransmitted_seen, 1);
        w.take(
            Topic::Blocks,
            Origin::Robot(0, 10),
            &realized(1, BlockKind::Realized, 2.0),
        );
        assert_eq!(w.rejected_by_cause.get("ForgedRelay"), Some(&1));
        assert_eq!(w.archive[&(0, 1, BlockKind::Realized.code())], genuine);
        let m = w.manifest(0);
        assert_eq!(m.seen, vec![false, true, false]);
        assert_eq!(
            m.digests_of(1),
            Some(&[block_digest(&genuine), block_digest(&resource)])
        );
        assert_eq!(m.digests_of(0), None);
        // An anticipated piece in robot 1's name on robot 0's stream.
        let mut ant = realized(1, BlockKind::Realized, 1.0);
        ant[7] = BlockKind::Anticipated.code();
        let before = w.rejected_by_cause.get("ForgedRelay").copied();
        w.take(Topic::Blocks, Origin::Robot(0, 10), &ant);
        assert_eq!(w.rejected_by_cause.get("ForgedRelay").copied(), before.map(|n| n + 1));
    }
}
