//! Control messages between the world and the robots: a 16-byte header and one typed
//! body per kind, little-endian, validated on receipt like the increment blocks of
//! [`crate::wire`] (field order is the protocol; `docs/wire-format.md` gives every
//! byte). Testbed values (a robot's state, an action, an observation) travel in their
//! testbed's bounded [`crate::testbed::Codec`] layouts.
//!
//! Header:
//!
//! | off | size | field | meaning |
//! |---:|---:|---|---|
//! | 0 | 4 | magic | `b"FAIC"` |
//! | 4 | 2 | version | 3 |
//! | 6 | 1 | kind | [`Kind`] code |
//! | 7 | 1 | reserved | 0 |
//! | 8 | 2 | robot | the sender (robot → world) or the addressee (world → robot) |
//! | 10 | 2 | team | team size n |
//! | 12 | 4 | round | the run's global round (`episode × rounds per episode + round`) |
//!
//! World-to-robot messages are addressed to one robot and delivered to it alone (one
//! control stream per robot); robot-to-world messages share one stream.
//!
//! Timestamps are `CLOCK_MONOTONIC`, which every process on a host shares.

mod body;

pub use body::{
    Body, ClockEstimate, Handshake, Hello, Manifest, Report, RobotCounters, Roster, RoundDone, RoundStart, Start, Step,
};

use bytemuck::{Pod, Zeroable};
use thiserror::Error;

use crate::testbed::CodecError;

/// The magic of a control message.
pub const CONTROL_MAGIC: [u8; 4] = *b"FAIC";
/// The control protocol version.
pub const CONTROL_VERSION: u16 = 6;
/// Length of the header.
pub const HEADER_LEN: usize = 16;

/// What a control message says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    /// Robot → world: "I am up and subscribed".
    Hello = 1,
    /// World → robot: admitted; carries the robot's state and whether it rejoins.
    Start = 2,
    /// World → robot: a round begins; the robot's state and the commitment order.
    RoundStart = 3,
    /// Robot → world: the robot's action for a step.
    Act = 4,
    /// World → robot: the outcome of its action.
    Step = 5,
    /// Robot → world: the robot fused the round; its timings and counters.
    RoundDone = 6,
    /// World → robot: the episode is over; report the belief (and exit after the last).
    Shutdown = 7,
    /// Robot → world: belief published; its counters.
    Bye = 8,
    /// Robot → world: "I received Start and my subscriptions are connected".
    Ready = 9,
    /// World → robot: the robots whose realized message of `round` the world saw.
    Manifest = 10,
    /// World → robot: the block publishers it admitted (before every Start, and to the
    /// team whenever a robot rejoins).
    Roster = 11,
}

impl Kind {
    /// The kind with code `c`.
    pub fn from_code(c: u8) -> Option<Self> {
        Some(match c {
            1 => Self::Hello,
            2 => Self::Start,
            3 => Self::RoundStart,
            4 => Self::Act,
            5 => Self::Step,
            6 => Self::RoundDone,
            7 => Self::Shutdown,
            8 => Self::Bye,
            9 => Self::Ready,
            10 => Self::Manifest,
            11 => Self::Roster,
            _ => return None,
        })
    }
}

/// The fixed header of every control message.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable)]
pub struct Header {
    /// `b"FAIC"`.
    pub magic: [u8; 4],
    /// Protocol version.
    pub version: u16,
    /// [`Kind`] code.
    pub kind: u8,
    /// Zero.
    pub reserved: u8,
    /// Sender or addressee.
    pub robot: u16,
    /// Team size.
    pub team: u16,
    /// Global round.
    pub round: u32,
}
const _: () = assert!(std::mem::size_of::<Header>() == HEADER_LEN);

/// Why a control message was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ControlError {
    /// Shorter than a header, or not as long as its body's layout says.
    #[error("control message of {got} bytes, expected {expected}")]
    Length {
        /// Bytes given.
        got: usize,
        /// Bytes expected.
        expected: usize,
    },
    /// Wrong magic.
    #[error("control message magic {0:?}, expected \"FAIC\"")]
    Magic([u8; 4]),
    /// Unsupported version.
    #[error("control protocol version {0}, this build speaks {CONTROL_VERSION}")]
    Version(u16),
    /// Unknown kind code.
    #[error("unknown control kind {0}")]
    Kind(u8),
    /// A message of this team size, or from or for this robot, does not belong here.
    #[error("control message for team {team}, robot {robot}: this team has {expected} robots")]
    Team {
        /// Team size in the header.
        team: u16,
        /// Robot in the header.
        robot: u16,
        /// This team's size.
        expected: u16,
    },
    /// A reserved field or padding is not zero, or a flag is not 0 or 1.
    #[error("{0} is not zero (or not a flag)")]
    Reserved(&'static str),
    /// The commitment order has more robots than the team, a robot twice, or one that
    /// is not on the team.
    #[error("bad commitment order {0:?}")]
    Order(Vec<u16>),
    /// A manifest names a robot that is not on the team.
    #[error("manifest names robots outside a team of {0}")]
    Manifest(u16),
    /// A roster does not list the world and every robot of the team.
    #[error("roster does not list the world and the {0} robots of the team")]
    Roster(u16),
    /// A testbed field (state, action, observation) failed its codec's checks.
    #[error(transparent)]
    Field(#[from] CodecError),
    /// A number is not finite.
    #[error("{0} is not finite")]
    NonFinite(&'static str),
}

impl ControlError {
    /// The variant's name, for counting refusals by cause.
    pub fn cause(&self) -> &'static str {
        match self {
            Self::Length { .. } => "Length",
            Self::Magic(_) => "Magic",
            Self::Version(_) => "Version",
            Self::Kind(_) => "Kind",
            Self::Team { .. } => "Team",
            Self::Reserved(_) => "Reserved",
            Self::Order(_) => "Order",
            Self::Manifest(_) => "Manifest",
            Self::Roster(_) => "Roster",
            Self::Field(e) => e.cause(),
            Self::NonFinite(_) => "NonFinite",
        }
    }
}

/// Now on the host's monotonic clock, in nanoseconds (comparable across processes on
/// one host), plus this process's skew ([`set_clock_skew`], zero unless a test set one).
pub fn monotonic_ns() -> u64 {
    let ts = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    let now = ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64;
    now.saturating_add_signed(CLOCK_SKEW.load(std::sync::atomic::Ordering::Relaxed))
}

static CLOCK_SKEW: std::sync::atomic::AtomicI64 = std::sync::atomic::AtomicI64::new(0);

/// Shift every later [`monotonic_ns`] reading of this process by `ns`: a clock that
/// differs from the host's, as a robot on another host has (for testing the handshake's
/// clock offset estimate; a robot sets it from `FEDAIF_TEST_CLOCK_SKEW`).
pub fn set_clock_skew(ns: i64) {
    CLOCK_SKEW.store(ns, std::sync::atomic::Ordering::Relaxed);
}

/// Bytes of a [`Digest`].
pub const DIGEST_LEN: usize = 16;
/// The content digest of a block: the first 16 bytes of its BLAKE3 hash.
pub type Digest = [u8; DIGEST_LEN];

/// The [`Digest`] of a block's bytes (as published: header and payload).
pub fn block_digest(block: &[u8]) -> Digest {
    let mut d = [0u8; DIGEST_LEN];
    d.copy_from_slice(&blake3::hash(block).as_bytes()[..DIGEST_LEN]);
    d
}

/// FNV-1a digest of a set of realized-message ids `(global round, sender)`, given in
/// ascending order: a robot reports the digest of its ledger, the world compares it with
/// that of its data log.
pub fn id_digest<I: IntoIterator<Item = (u32, u16)>>(ids: I) -> u64 {
    ids.into_iter().fold(0xcbf2_9ce4_8422_2325u64, |h, (round, sender)| {
        round
            .to_le_bytes()
            .into_iter()
            .chain(sender.to_le_bytes())
            .fold(h, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
    })
}

/// A control message: the header's addressing and a typed body.
#[derive(Debug, Clone, PartialEq)]
pub struct Message<T: crate::testbed::Testbed> {
    /// Sender (robot → world) or addressee (world → robot).
    pub robot: u16,
    /// Team size.
    pub team: u16,
    /// Global round.
    pub round: u32,
    /// The body.
    pub body: Body<T>,
}

impl<T: crate::testbed::Testbed> Message<T> {
    /// A message to or from `robot` of a team of `team`.
    pub fn new(robot: u16, team: u16, round: u32, body: Body<T>) -> Self {
        Self {
            robot,
            team,
            round,
            body,
        }
    }

    /// The kind.
    pub fn kind(&self) -> Kind {
        self.body.kind()
    }

    /// Append the message's bytes to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let h = Header {
            magic: CONTROL_MAGIC,
            version: CONTROL_VERSION,
            kind: self.kind() as u8,
            reserved: 0,
            robot: self.robot,
            team: self.team,
            round: self.round,
        };
        out.extend_from_slice(bytemuck::bytes_of(&h));
        self.body.encode(out);
    }

    /// The message's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(64);
        self.encode(&mut out);
        out
    }

    /// Read and validate a message of a team of `team` robots from `buf` (any
    /// alignment): the header, then the body against the team and the configuration.
    pub fn decode(cfg: &T::Config, team: u16, buf: &[u8]) -> Result<Self, ControlError> {
        if buf.len() < HEADER_LEN {
            return Err(ControlError::Length {
                got: buf.len(),
                expected: HEADER_LEN,
            });
        }
        let h: Header = bytemuck::pod_read_unaligned(&buf[..HEADER_LEN]);
        if h.magic != CONTROL_MAGIC {
            return Err(ControlError::Magic(h.magic));
        }
        if h.version != CONTROL_VERSION {
            return Err(ControlError::Version(h.version));
        }
        let kind = Kind::from_code(h.kind).ok_or(ControlError::Kind(h.kind))?;
        if h.reserved != 0 {
            return Err(ControlError::Reserved("header reserved byte"));
        }
        if h.team != team || h.robot >= team {
            return Err(ControlError::Team {
                team: h.team,
                robot: h.robot,
                expected: team,
            });
        }
        let body = Body::decode(kind, cfg, team, &buf[HEADER_LEN..])?;
        Ok(Self {
            robot: h.robot,
            team: h.team,
            round: h.round,
            body,
        })
    }

    /// The largest message of a team of `team` robots of testbed `T`, in bytes.
    pub fn max_len(team: usize) -> usize {
        HEADER_LEN + Body::<T>::max_len(team)
    }
}

#[cfg(test)]
mod tests;
