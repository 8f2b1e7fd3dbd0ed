//! What a robot receives, sorted as it arrives: control messages from the world, and the
//! pieces of its teammates' anticipated and realized messages, first copy wins.

use std::collections::{BTreeMap, VecDeque};

use super::super::protocol::{Body, Message, RobotCounters};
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
    pub counters: RobotCounters,
    /// Every block publisher the world's rosters named, per stream (index 0 the world's,
    /// 1 + i robot i's): a block is taken only from one of them.
    pub admitted: Vec<Vec<u128>>,
    /// Blocks from publishers no roster has named yet, in arrival order.
    pub unverified: VecDeque<(Origin, Vec<u8>)>,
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
            counters: RobotCounters::default(),
            admitted: vec![Vec::new(); usize::from(team) + 1],
            unverified: VecDeque::new(),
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
                Ok(c) if c.robot == self.id => self.control.push_back(c),
                _ => self.counters.rejected_control += 1,
            },
            Topic::Blocks => match self.verify(origin) {
                Verdict::Admitted => self.take_block(bytes),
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
                Verdict::Admitted => self.take_block(&bytes),
                _ => self.unverified.push_back((origin, bytes)),
            }
        }
    }

    /// Refuse, as forged, the held blocks no roster admitted (at the end of an episode).
    pub fn refuse_unverified(&mut self) {
        self.counters.forged += self.unverified.len() as u64;
        self.unverified.clear();
    }

    fn take_block(&mut self, bytes: &[u8]) {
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
                // Requests for anticipated messages (index team + s) are for the world.
                let team = u32::from(self.team);
                let wanted = view
                    .iter()
                    .filter(|(s, _)| *s < team)
                    .map(|(s, r)| (s as u16, r as u32))
                    .collect();
                self.requests.push(wanted);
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
                if !first_copy_wins(p, meta.kind, &view, &mut self.counters) {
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
                if !first_copy_wins(p, meta.kind, &view, &mut self.counters) {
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
