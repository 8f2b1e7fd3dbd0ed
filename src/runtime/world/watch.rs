//! What the world receives: the robots' control messages, and every block on the
//! team's topic, counted and sized by kind, checked, and archived (realized pieces of
//! the episode, first copy wins) for manifests and repair.

use std::collections::BTreeMap;

use hdrhistogram::Histogram;

use super::super::protocol::{Kind, Message};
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
    pub requests_seen: u64,
    pub hist: Histograms,
    /// Every block publisher admitted for robot i (from its Hellos): blocks on robot i's
    /// stream from any other port are refused.
    pub publishers: Vec<Vec<u128>>,
}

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
            requests_seen: 0,
            hist: Histograms::new(),
            publishers: vec![Vec::new(); usize::from(team)],
        }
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
                Ok(c) => self.control.push(c),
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
        match origin {
            Origin::Unchecked => {}
            Origin::Observer(..) => return self.reject("ObserverStream"),
            Origin::World(_) => return self.reject("NotAdmitted"),
            Origin::Robot(i, id) => {
                if !self.publishers.get(i).is_some_and(|ids| ids.contains(&id)) {
                    return self.reject("NotAdmitted");
                }
            }
        }
        let m = view.meta();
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
                    // is a conflicting replay.
                    Some(_) => self.reject("ConflictingReplay"),
                    None => {
                        self.archive.insert((m.round, m.sender, kind.code()), bytes.to_vec());
                    }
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

    /// Whether the realized message (both pieces) of (sender, round) has been seen.
    pub fn has_realized(&self, sender: u16, round: u32) -> bool {
        [BlockKind::Realized, BlockKind::ResourceRealized]
            .iter()
            .all(|k| self.archive.contains_key(&(round, sender, k.code())))
    }
}
