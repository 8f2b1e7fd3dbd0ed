//! What a robot receives, sorted as it arrives: control messages from the world, and the
//! pieces of its teammates' anticipated and realized messages, first copy wins.

use std::collections::{BTreeMap, VecDeque};

use super::super::protocol::{Body, Manifest, Message, RobotCounters, block_digest};
use super::super::transport::{Origin, Topic};
use crate::family::SparseVec;
use crate::testbed::Testbed;
use crate::wire::{self, BlockKind, Schema};

/// Blocks naming a round more than this far beyond the robot's current round are refused.
pub const FUTURE_ROUNDS: u32 = 2;
/// Blocks from a publisher no roster has named yet that a robot holds until one does
/// (a teammate's first blocks may overtake the world's roster naming it); past this, the
/// oldest is refused as forged.
pub const UNVERIFIED_MAX: usize = 256;
/// Retransmitted realized pieces a robot holds until the manifest of their round says
/// what their sender published; past this, the oldest is dropped (counted stale).
pub const RELAYS_MAX: usize = 1024;

/// Pieces of a teammate's anticipated or realized message as they arrive: the
/// epistemic (or evidence) block and the resource block.
#[derive(Debug, Clone, Default)]
pub(super) struct Pending {
    pub epistemic: Option<(BlockKind, Vec<(u32, f64)>)>,
    pub resource: Option<SparseVec>,
}

impl Pending {
    /// Both pieces are there.
    pub fn complete(&self) -> bool {
        self.epistemic.is_some() && self.resource.is_some()
    }
}

pub(super) struct Inbox<T: Testbed> {
    pub cfg: T::Config,
    pub id: u16,
    pub team: u16,
    /// The round of the latest round start (global): anticipated blocks of earlier
    /// rounds are no longer wanted, blocks far beyond it are refused.
    pub current_round: u32,
    /// First global round of the current episode: realized blocks of earlier rounds
    /// belong to an earlier episode.
    pub first_round: u32,
    pub schema: Schema,
    /// The world has admitted this robot (blocks before that are not for it yet).
    pub joined: bool,
    pub control: VecDeque<Message<T>>,
    pub anticipated: BTreeMap<(u32, u16), Pending>,
    /// Anticipated slots of the current round planned without: (round, sender).
    pub skipped: std::collections::BTreeSet<(u32, u16)>,
    /// Realized pieces not yet folded, by (round, sender).
    pub realized: BTreeMap<(u32, u16), Pending>,
    /// Requests received: the (sender, round) pairs a teammate lacks.
    pub requests: Vec<Vec<(u16, u32)>>,
    /// Requests for this robot's own anticipated message: (requester, round).
    pub own_anticipated_requests: Vec<(u16, u32)>,
    pub counters: RobotCounters,
    /// Every block publisher the world's rosters named, per stream (index 0 the world's,
    /// 1 + i robot i's): a block is taken only from one of them.
    pub admitted: Vec<Vec<u128>>,
    /// Blocks from publishers no roster has named yet, in arrival order.
    pub unverified: VecDeque<(Origin, Vec<u8>)>,
    /// The world's manifests of this episode, by global round: the digests a
    /// retransmitted realized piece must have.
    pub manifests: BTreeMap<u32, Manifest>,
    /// Retransmitted realized pieces whose round has no manifest yet: (round, bytes).
    pub relays: VecDeque<(u32, Vec<u8>)>,
}

impl<T: Testbed> Inbox<T> {
    pub fn new(cfg: &T::Config, id: u16, team: u16) -> Self {
        Self {
            cfg: cfg.clone(),
            id,
            team,
            current_round: 0,
            first_round: 0,
            schema: T::schema(cfg),
            joined: false,
            control: VecDeque::new(),
            anticipated: BTreeMap::new(),
            skipped: std::collections::BTreeSet::new(),
            realized: BTreeMap::new(),
            requests: Vec::new(),
            own_anticipated_requests: Vec::new(),
            counters: RobotCounters::default(),
            admitted: vec![Vec::new(); usize::from(team) + 1],
            unverified: VecDeque::new(),
            manifests: BTreeMap::new(),
            relays: VecDeque::new(),
        }
    }

    pub fn take(&mut self, topic: Topic, origin: Origin, bytes: &[u8]) {
        match topic {
            Topic::Control => match Message::<T>::decode(&self.cfg, self.team, bytes) {
                // A roster takes effect at once, before the blocks delivered after it.
                Ok(Message {
                    body: Body::Roster(r),
                    robot,
                    ..
                }) if robot == self.id => self.admit(&r.ids),
                Ok(c) if c.robot == self.id => {
                    if let Body::Manifest(m) = &c.body {
                        self.note_manifest(c.round, m);
                    }
                    self.control.push_back(c)
                }
                _ => self.counters.rejected_control += 1,
            },
            Topic::Blocks => match self.verify(origin) {
                Verdict::Admitted => self.take_block(origin, bytes),
                Verdict::Forged => self.counters.forged += 1,
                Verdict::Unknown => {
                    if self.unverified.len() >= UNVERIFIED_MAX {
                        self.unverified.pop_front();
                        self.counters.forged += 1;
                    }
                    self.unverified.push_back((origin, bytes.to_vec()));
                }
            },
            Topic::Actions => {}
        }
    }

    /// Whether a block from `origin` comes from a publisher the world admitted.
    fn verify(&self, origin: Origin) -> Verdict {
        let (stream, id) = match origin {
            Origin::Unchecked => return Verdict::Admitted,
            Origin::Observer(..) => return Verdict::Forged,
            Origin::World(id) => (0, id),
            Origin::Robot(i, id) => (i + 1, id),
        };
        match self.admitted.get(stream) {
            None => Verdict::Forged,
            Some(ids) if ids.contains(&id) => Verdict::Admitted,
            Some(_) => Verdict::Unknown,
        }
    }

    /// Add a roster's publishers to the admitted ones, and take the held blocks they admit.
    fn admit(&mut self, ids: &[Option<u128>]) {
        for (k, id) in ids.iter().enumerate() {
            if let (Some(id), Some(known)) = (id, self.admitted.get_mut(k)) {
                if !known.contains(id) {
                    known.push(*id);
                }
            }
        }
        let held = std::mem::take(&mut self.unverified);
        for (origin, bytes) in held {
            match self.verify(origin) {
                Verdict::Admitted => self.take_block(origin, &bytes),
                _ => self.unverified.push_back((origin, bytes)),
            }
        }
    }

    /// Refuse, as forged, the held blocks no roster admitted (at the end of an episode).
    pub fn refuse_unverified(&mut self) {
        self.counters.forged += self.unverified.len() as u64;
        self.unverified.clear();
    }

    /// Keep the digests of `round`'s manifest, and check the retransmissions held for it.
    fn note_manifest(&mut self, round: u32, m: &Manifest) {
        let first = self.first_round;
        self.manifests.retain(|r, _| *r >= first);
        self.manifests.entry(round).or_insert_with(|| m.clone());
        let held = std::mem::take(&mut self.relays);
        for (r, bytes) in held {
            if r == round {
                self.take_relay(&bytes);
            } else {
                self.relays.push_back((r, bytes));
            }
        }
    }

    /// A retransmitted realized piece: taken only when it is the block its sender
    /// published (its digest is the one in the manifest of its round); held until that
    /// manifest arrives.
    fn take_relay(&mut self, bytes: &[u8]) {
        let Ok(view) = wire::decode_for(bytes, &self.schema) else {
            self.counters.rejected += 1;
            return;
        };
        let meta = view.meta();
        let Some(manifest) = self.manifests.get(&meta.round) else {
            if meta.round < self.first_round {
                self.counters.stale += 1;
                return;
            }
            if self.relays.len() >= RELAYS_MAX {
                self.relays.pop_front();
                self.counters.stale += 1;
            }
            self.relays.push_back((meta.round, bytes.to_vec()));
            return;
        };
        let piece = usize::from(meta.kind == BlockKind::ResourceRealized);
        match manifest.digests_of(usize::from(meta.sender)) {
            Some(d) if d[piece] == block_digest(bytes) => self.take_verified(&view),
            Some(_) => self.counters.forged_relays += 1,
            // The world never saw it from its sender: nothing to check it against, and
            // the team does not expect it.
            None => self.counters.stale += 1,
        }
    }

    /// A block from `origin`: its sender's own (taken as it is), or a retransmission by a
    /// teammate or the world (checked against the manifest's digests first).
    fn take_block(&mut self, origin: Origin, bytes: &[u8]) {
        let Ok(view) = wire::decode_for(bytes, &self.schema) else {
            self.counters.rejected += 1;
            return;
        };
        let meta = view.meta();
        // A block from no teammate is dropped.
        if meta.sender >= self.team {
            self.counters.rejected += 1;
            return;
        }
        let relayed_by_teammate = matches!(origin, Origin::Robot(i, _) if i != usize::from(meta.sender));
        let relayed = relayed_by_teammate || matches!(origin, Origin::World(_));
        match meta.kind {
            BlockKind::Realized | BlockKind::ResourceRealized if relayed && self.joined => {
                return self.take_relay(bytes);
            }
            // The world relays anticipated pieces from its archive, which holds only
            // what their senders published; no teammate speaks for another otherwise.
            BlockKind::Realized | BlockKind::ResourceRealized => {}
            _ if relayed_by_teammate => {
                self.counters.forged_relays += 1;
                return;
            }
            _ => {}
        }
        self.take_verified(&view);
    }

    /// A block known to be what its sender published.
    fn take_verified(&mut self, view: &wire::BlockView<'_>) {
        let meta = view.meta();
        // Belief reports are for the world; a robot not yet admitted cannot place a
        // block (a restarted robot learns its round from Start).
        if meta.kind == BlockKind::Snapshot || !self.joined {
            return;
        }
        if meta.round > self.current_round.saturating_add(FUTURE_ROUNDS) {
            self.counters.future += 1;
            return;
        }
        let key = (meta.round, meta.sender);
        match meta.kind {
            BlockKind::Request => {
                // Index team + s asks for robot s's anticipated message: the world and
                // robot s itself answer it; index s < team for a realized message.
                let team = u32::from(self.team);
                let wanted = view
                    .iter()
                    .filter(|(s, _)| *s < team)
                    .map(|(s, r)| (s as u16, r as u32))
                    .collect();
                self.requests.push(wanted);
                let own = team + u32::from(self.id);
                for (_, r) in view.iter().filter(|(s, _)| *s == own) {
                    self.own_anticipated_requests.push((meta.sender, r as u32));
                }
            }
            BlockKind::Anticipated
            | BlockKind::PlannedReadings
            | BlockKind::PlannedVisits
            | BlockKind::ResourceChange => {
                if meta.sender == self.id {
                    return;
                }
                if meta.round < self.current_round {
                    self.counters.stale += 1;
                    return;
                }
                if self.skipped.contains(&key) {
                    self.counters.late_after_skip += 1;
                    return;
                }
                let p = self.anticipated.entry(key).or_default();
                if !first_copy_wins(p, meta.kind, view, &mut self.counters) {
                    return;
                }
            }
            // Realized pieces of every sender are kept, this robot's own included: a
            // robot that restarted gets its own back this way.
            BlockKind::Realized | BlockKind::ResourceRealized => {
                if meta.round < self.first_round {
                    self.counters.stale += 1;
                    return;
                }
                let p = self.realized.entry(key).or_default();
                if !first_copy_wins(p, meta.kind, view, &mut self.counters) {
                    return;
                }
            }
            BlockKind::Snapshot => return,
        }
        self.counters.received += 1;
    }
}

/// What [`Inbox::verify`] says of a block's publisher.
enum Verdict {
    /// The world admitted it for its stream (or the transport has no publisher ids).
    Admitted,
    /// An observer's stream, or a stream of no party of the team.
    Forged,
    /// No roster has named it (yet).
    Unknown,
}

/// Put a block's entries into the piece of `p` it fills, unless that piece is already
/// there: a repeat of the same content is a duplicate, different content under the same
/// (sender, round, kind) a conflicting replay that is refused. The first copy wins, as
/// in the ledger. Returns whether the block was taken.
fn first_copy_wins(p: &mut Pending, kind: BlockKind, view: &wire::BlockView<'_>, c: &mut RobotCounters) -> bool {
    let entries: Vec<(u32, f64)> = view.iter().collect();
    let resource = matches!(kind, BlockKind::ResourceChange | BlockKind::ResourceRealized);
    let same = if resource {
        p.resource
            .as_ref()
            .map(|r| r.iter().map(|(k, v)| (k as u32, v)).eq(entries.iter().copied()))
    } else {
        p.epistemic.as_ref().map(|(k, e)| *k == kind && *e == entries)
    };
    match same {
        Some(true) => c.duplicates += 1,
        Some(false) => c.rejected += 1,
        None if resource => p.resource = Some(SparseVec::from_pairs(entries)),
        None => p.epistemic = Some((kind, entries)),
    }
    same.is_none()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::protocol::Roster;
    use crate::runtime::testing::realized;
    use crate::testbed::rocksample::{RockSample, RsConfig};

    fn manifest(round: u32, digests: [[u8; 16]; 2]) -> Vec<u8> {
        Message::<RockSample>::new(
            0,
            3,
            round,
            Body::Manifest(Manifest {
                replay: false,
                seen: vec![false, true, false],
                digests: vec![digests],
            }),
        )
        .to_bytes()
    }

    /// A retransmitted realized piece is taken only when it is the block its sender
    /// published (by the manifest's digest): held until the manifest comes, refused and
    /// counted when it differs; a teammate's anticipated piece in another's name is
    /// refused; the sender's own copy is taken as it comes.
    #[test]
    fn a_retransmission_is_taken_only_with_the_manifests_digest() {
        let mut inbox = Inbox::<RockSample>::new(&RsConfig::new(7, 8, 3), 0, 3);
        inbox.joined = true;
        let roster = Message::<RockSample>::new(
            0,
            3,
            0,
            Body::Roster(Roster {
                ids: vec![Some(9), Some(10), Some(11), Some(12)],
            }),
        );
        inbox.take(Topic::Control, Origin::Unchecked, &roster.to_bytes());
        let genuine = realized(1, BlockKind::Realized, 1.0);
        let resource = realized(1, BlockKind::ResourceRealized, 1.0);
        let forged = realized(1, BlockKind::Realized, 5.0);
        // Robot 2 relays a forged copy, then the world a genuine one, before the manifest.
        inbox.take(Topic::Blocks, Origin::Robot(2, 12), &forged);
        inbox.take(Topic::Blocks, Origin::World(9), &genuine);
        assert_eq!(inbox.relays.len(), 2);
        assert!(inbox.realized.is_empty());
        inbox.take(
            Topic::Control,
            Origin::Unchecked,
            &manifest(0, [block_digest(&genuine), block_digest(&resource)]),
        );
        assert_eq!(inbox.counters.forged_relays, 1);
        assert!(inbox.relays.is_empty());
        let p = &inbox.realized[&(0, 1)];
        assert_eq!(p.epistemic, Some((BlockKind::Realized, vec![(1, 1.0)])));
        // After the manifest: a forged relay is refused at once; robot 1's own resource
        // piece is taken from its stream.
        inbox.take(
            Topic::Blocks,
            Origin::Robot(2, 12),
            &realized(1, BlockKind::ResourceRealized, 7.0),
        );
        assert_eq!(inbox.counters.forged_relays, 2);
        inbox.take(Topic::Blocks, Origin::Robot(1, 11), &resource);
        assert!(inbox.realized[&(0, 1)].complete());
        // An anticipated piece in robot 1's name on robot 2's stream.
        let mut ant = realized(1, BlockKind::Realized, 1.0);
        ant[7] = BlockKind::Anticipated.code();
        inbox.take(Topic::Blocks, Origin::Robot(2, 12), &ant);
        assert_eq!(inbox.counters.forged_relays, 3);
        assert!(!inbox.anticipated.contains_key(&(0, 1)));
        assert_eq!(inbox.counters.forged, 0);
    }

    /// A request names what its sender lacks: index s < n a realized message of robot s
    /// (every holder answers), index n + s robot s's anticipated message (the world
    /// answers, and robot s itself, which queues the requester and the round).
    #[test]
    fn a_request_for_this_robots_anticipated_message_is_queued_for_it() {
        let admitted = |id: u16| {
            let mut inbox = Inbox::<RockSample>::new(&RsConfig::new(7, 8, 3), id, 3);
            inbox.joined = true;
            let roster = Message::<RockSample>::new(
                id,
                3,
                0,
                Body::Roster(Roster {
                    ids: vec![Some(9), Some(10), Some(11), Some(12)],
                }),
            );
            inbox.take(Topic::Control, Origin::Unchecked, &roster.to_bytes());
            inbox
        };
        let mut inbox = admitted(1);
        let meta = wire::BlockMeta {
            family: crate::family::FamilyKind::Finite,
            kind: BlockKind::Request,
            encoding: wire::Encoding::F64,
            sender: 2,
            round: 0,
            dim: 6,
        };
        // Robot 2 lacks robot 0's realized message of round 0 and the anticipated
        // messages of robots 0 (index 3) and 1 (index 4, this robot's) of round 0.
        let v = SparseVec::from_parts(vec![0, 3, 4], vec![0.0, 0.0, 0.0]).expect("a sparse vector");
        inbox.take(
            Topic::Blocks,
            Origin::Robot(2, 12),
            &wire::encode(&meta, &v).expect("a block"),
        );
        assert_eq!(inbox.requests, vec![vec![(0, 0)]]);
        assert_eq!(inbox.own_anticipated_requests, vec![(2, 0)]);
        // Robot 1 asks for robot 0's anticipated message: robot 2 is not asked.
        let mut other = admitted(2);
        let v = SparseVec::from_parts(vec![3], vec![0.0]).expect("a sparse vector");
        let mut meta = meta;
        meta.sender = 1;
        other.take(
            Topic::Blocks,
            Origin::Robot(1, 11),
            &wire::encode(&meta, &v).expect("a block"),
        );
        assert!(other.own_anticipated_requests.is_empty());
        assert_eq!(other.requests, vec![Vec::<(u16, u32)>::new()]);
    }
}
