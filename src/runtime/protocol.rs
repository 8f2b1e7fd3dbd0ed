//! Control messages between the world and the robots: a fixed-layout `#[repr(C)]`
//! bytemuck `Pod` record of 208 bytes, written in place and validated on receipt, like
//! the increment blocks of [`crate::wire`] (field order is the protocol). The layout
//! serves RockSample's actions and observations; other testbeds will add their own.
//!
//! | off | size | field | meaning |
//! |---:|---:|---|---|
//! | 0 | 4 | magic | `b"FAIC"` |
//! | 4 | 2 | version | 1 |
//! | 6 | 1 | kind | [`ControlKind`] code |
//! | 7 | 1 | action | [`Action`] code for `Act` (0 idle, 1 move, 2 sense, 3 sample) |
//! | 8 | 2 | robot | sender (robot → world) or addressee (world → robot); `0xFFFF` all |
//! | 10 | 2 | team | team size n |
//! | 12 | 4 | round | synchronization round |
//! | 16 | 4 | t | step |
//! | 20 | 4 | arg | move dx, or the rock of a sense |
//! | 24 | 4 | arg2 | move dy |
//! | 28 | 4 | x | the robot's cell after the step (`Step`), or its start (`Start`) |
//! | 32 | 4 | y | |
//! | 36 | 4 | reading | rock read, or −1 |
//! | 40 | 1 | good | reading reported good (0/1) |
//! | 41 | 1 | exited | robot exited in this step (0/1) |
//! | 42 | 2 | order_len | number of robots in `order` |
//! | 44 | 4 | sampled | rock sampled, or −1 |
//! | 48 | 8 | reward | undiscounted reward of the step (f64) |
//! | 56 | 128 | order | `RoundStart`: the active robots in commitment order (u16 each); `RoundDone` and `Bye`: 16 little-endian u64 counters (see [`Control::words`]) |
//! | 184 | 8 | t_recv_ns | `RoundDone`: when the last predecessor's message arrived (monotonic ns); `Manifest`: bit mask of the robots whose realized message of `round` the world saw |
//! | 192 | 8 | t_send_ns | `RoundDone`: when the robot published its anticipated message; `Hello`: the team's configuration fingerprint |
//! | 200 | 8 | fuse_ns | `RoundDone`: duration of the fusion phase (ns) |
//!
//! `Start` with `arg` 1 admits a robot that restarted mid-run: `round` is the first round
//! it takes part in. A `Manifest` follows every round (and is replayed to a rejoining
//! robot for the rounds of the episode so far), so that a robot knows which realized
//! messages exist and can ask for the ones it is missing.
//!
//! Timestamps are `CLOCK_MONOTONIC`, which every process on a host shares.
//! All integers little-endian.

use bytemuck::{Pod, Zeroable};
use thiserror::Error;

use crate::testbed::rocksample::{Action, StepResult};

/// The magic of a control message.
pub const CONTROL_MAGIC: [u8; 4] = *b"FAIC";
/// The control protocol version.
pub const CONTROL_VERSION: u16 = 1;
/// Addressee meaning "every robot".
pub const ALL_ROBOTS: u16 = u16::MAX;
/// The largest team the control messages can describe.
pub const MAX_TEAM: usize = 64;

/// What a control message says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ControlKind {
    /// Robot → world: "I am up and subscribed".
    Hello = 1,
    /// World → robot: "everyone is connected"; carries the robot's start cell.
    Start = 2,
    /// World → all: a round begins; `order` holds the active robots in commitment order.
    RoundStart = 3,
    /// Robot → world: the robot's action for step `t`.
    Act = 4,
    /// World → robot: the outcome of its action at step `t`.
    Step = 5,
    /// Robot → world: the robot fused round `round`.
    RoundDone = 6,
    /// World → all: the episode is over; publish your belief and exit.
    Shutdown = 7,
    /// Robot → world: belief published, exiting.
    Bye = 8,
    /// Robot → world: "I received Start and my subscriptions are connected".
    Ready = 9,
    /// World → all (or one rejoining robot): the robots whose realized message of
    /// `round` the world saw (bit mask in `t_recv_ns`).
    Manifest = 10,
}

impl ControlKind {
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
            _ => return None,
        })
    }
}

/// One control message (see the module docs for the layout).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct Control {
    /// `b"FAIC"`.
    pub magic: [u8; 4],
    /// Protocol version.
    pub version: u16,
    /// [`ControlKind`] code.
    pub kind: u8,
    /// Action code (for `Act`).
    pub action: u8,
    /// Sender or addressee.
    pub robot: u16,
    /// Team size.
    pub team: u16,
    /// Round.
    pub round: u32,
    /// Step.
    pub t: u32,
    /// Move dx, or sensed rock.
    pub arg: i32,
    /// Move dy.
    pub arg2: i32,
    /// Cell x.
    pub x: i32,
    /// Cell y.
    pub y: i32,
    /// Rock read, or −1.
    pub reading: i32,
    /// Reading reported good.
    pub good: u8,
    /// Robot exited.
    pub exited: u8,
    /// Entries of `order` in use.
    pub order_len: u16,
    /// Rock sampled, or −1.
    pub sampled: i32,
    /// Undiscounted reward of the step.
    pub reward: f64,
    /// Active robots in commitment order.
    pub order: [u16; MAX_TEAM],
    /// Arrival of the last predecessor's anticipated message (monotonic ns).
    pub t_recv_ns: u64,
    /// Publication of the robot's own anticipated message (monotonic ns).
    pub t_send_ns: u64,
    /// Duration of the robot's fusion phase (ns).
    pub fuse_ns: u64,
}

/// Number of counters a `RoundDone` or `Bye` message carries.
pub const WORDS: usize = 16;

/// Size of a control message in bytes.
pub const CONTROL_LEN: usize = 208;
const _: () = assert!(std::mem::size_of::<Control>() == CONTROL_LEN);

/// Now on the host's monotonic clock, in nanoseconds (comparable across processes).
pub fn monotonic_ns() -> u64 {
    let ts = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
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

/// Why a control message was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ControlError {
    /// Not [`CONTROL_LEN`] bytes.
    #[error("control message of {0} bytes, expected 208")]
    Length(usize),
    /// Wrong magic.
    #[error("control message magic {0:?}, expected \"FAIC\"")]
    Magic([u8; 4]),
    /// Unsupported version.
    #[error("control protocol version {0}, this build speaks 1")]
    Version(u16),
    /// Unknown kind code.
    #[error("unknown control kind {0}")]
    Kind(u8),
    /// Unknown action code, or a move that is not one unit step.
    #[error("bad action code {code} (arguments {arg}, {arg2})")]
    Action {
        /// The code.
        code: u8,
        /// First argument.
        arg: i32,
        /// Second argument.
        arg2: i32,
    },
    /// `order_len` beyond the array, or an order entry not below the team size.
    #[error("bad commitment order (length {len}, team {team})")]
    Order {
        /// Declared length.
        len: u16,
        /// Team size.
        team: u16,
    },
}

impl Control {
    /// A message of `kind` with every other field zero (−1 for the rock fields).
    pub fn new(kind: ControlKind, robot: u16, team: u16, round: u32, t: u32) -> Self {
        Self {
            magic: CONTROL_MAGIC,
            version: CONTROL_VERSION,
            kind: kind as u8,
            robot,
            team,
            round,
            t,
            reading: -1,
            sampled: -1,
            ..Zeroable::zeroed()
        }
    }

    /// The kind (valid after [`Control::decode`]).
    pub fn kind(&self) -> ControlKind {
        ControlKind::from_code(self.kind).expect("decoded messages have a valid kind")
    }

    /// The bytes of the message.
    pub fn as_bytes(&self) -> &[u8] {
        bytemuck::bytes_of(self)
    }

    /// Read and validate a message from `buf` (any alignment).
    pub fn decode(buf: &[u8]) -> Result<Self, ControlError> {
        if buf.len() != std::mem::size_of::<Self>() {
            return Err(ControlError::Length(buf.len()));
        }
        let c: Self = bytemuck::pod_read_unaligned(buf);
        if c.magic != CONTROL_MAGIC {
            return Err(ControlError::Magic(c.magic));
        }
        if c.version != CONTROL_VERSION {
            return Err(ControlError::Version(c.version));
        }
        let kind = ControlKind::from_code(c.kind).ok_or(ControlError::Kind(c.kind))?;
        if kind == ControlKind::Act {
            c.action_value()?;
        }
        if usize::from(c.order_len) > MAX_TEAM || c.order[..usize::from(c.order_len)].iter().any(|&r| r >= c.team) {
            return Err(ControlError::Order {
                len: c.order_len,
                team: c.team,
            });
        }
        Ok(c)
    }

    /// Set the action of an `Act` message.
    pub fn with_action(mut self, a: Action) -> Self {
        let (code, arg, arg2) = match a {
            Action::Idle => (0, 0, 0),
            Action::Move(dx, dy) => (1, dx, dy),
            Action::Sense(r) => (2, r as i32, 0),
            Action::Sample => (3, 0, 0),
        };
        self.action = code;
        self.arg = arg;
        self.arg2 = arg2;
        self
    }

    /// The action of an `Act` message.
    pub fn action_value(&self) -> Result<Action, ControlError> {
        let bad = || ControlError::Action {
            code: self.action,
            arg: self.arg,
            arg2: self.arg2,
        };
        match self.action {
            0 => Ok(Action::Idle),
            1 if u64::from(self.arg.unsigned_abs()) + u64::from(self.arg2.unsigned_abs()) == 1 => {
                Ok(Action::Move(self.arg, self.arg2))
            }
            2 if self.arg >= 0 => Ok(Action::Sense(self.arg as usize)),
            3 => Ok(Action::Sample),
            _ => Err(bad()),
        }
    }

    /// Set the outcome fields of a `Step` message.
    pub fn with_step(mut self, res: &StepResult, cell: (i32, i32)) -> Self {
        self.reward = res.reward;
        if let Some((rock, good)) = res.reading {
            self.reading = rock as i32;
            self.good = u8::from(good);
        }
        self.sampled = res.sampled.map_or(-1, |r| r as i32);
        self.exited = u8::from(res.exited);
        self.x = cell.0;
        self.y = cell.1;
        self
    }

    /// The outcome of a `Step` message and the robot's cell.
    pub fn step_value(&self) -> (StepResult, (i32, i32)) {
        (
            StepResult {
                reward: self.reward,
                reading: (self.reading >= 0).then_some((self.reading as usize, self.good != 0)),
                sampled: (self.sampled >= 0).then_some(self.sampled as usize),
                exited: self.exited != 0,
            },
            (self.x, self.y),
        )
    }

    /// Set the commitment order of a `RoundStart` message.
    pub fn with_order(mut self, order: &[usize]) -> Self {
        self.order_len = order.len() as u16;
        for (k, &r) in order.iter().enumerate() {
            self.order[k] = r as u16;
        }
        self
    }

    /// Put 16 counters into the `order` field (for `RoundDone` and `Bye`, whose
    /// `order_len` is 0).
    pub fn with_words(mut self, words: &[u64; WORDS]) -> Self {
        self.order_len = 0;
        bytemuck::cast_slice_mut::<u16, u8>(&mut self.order)
            .copy_from_slice(bytemuck::cast_slice(&words.map(u64::to_le)));
        self
    }

    /// The 16 counters of a `RoundDone` or `Bye` message.
    pub fn words(&self) -> [u64; WORDS] {
        let mut w = [0u64; WORDS];
        bytemuck::cast_slice_mut::<u64, u8>(&mut w).copy_from_slice(bytemuck::cast_slice(&self.order));
        w.map(u64::from_le)
    }

    /// The commitment order of a `RoundStart` message.
    pub fn order(&self) -> Vec<usize> {
        self.order[..usize::from(self.order_len)]
            .iter()
            .map(|&r| usize::from(r))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_rejects() {
        let c = Control::new(ControlKind::Act, 2, 3, 4, 17).with_action(Action::Move(0, -1));
        let d = Control::decode(c.as_bytes()).unwrap();
        assert_eq!(d, c);
        assert_eq!(d.action_value().unwrap(), Action::Move(0, -1));
        let s = Control::new(ControlKind::RoundStart, ALL_ROBOTS, 3, 1, 5).with_order(&[2, 0, 1]);
        assert_eq!(Control::decode(s.as_bytes()).unwrap().order(), vec![2, 0, 1]);
        let mut b = c.as_bytes().to_vec();
        b[0] = b'X';
        assert!(matches!(Control::decode(&b), Err(ControlError::Magic(_))));
        let mut b = c.as_bytes().to_vec();
        b[6] = 99;
        assert_eq!(Control::decode(&b), Err(ControlError::Kind(99)));
        let mut bad = c;
        bad.arg = 2;
        assert!(matches!(
            Control::decode(bad.as_bytes()),
            Err(ControlError::Action { .. })
        ));
        assert_eq!(Control::decode(&b[..10]), Err(ControlError::Length(10)));
        let mut o = s;
        o.order[0] = 3;
        assert!(matches!(Control::decode(o.as_bytes()), Err(ControlError::Order { .. })));
        let res = StepResult {
            reward: -10.0,
            reading: Some((4, true)),
            sampled: None,
            exited: false,
        };
        let st = Control::new(ControlKind::Step, 1, 3, 0, 2).with_step(&res, (3, 4));
        assert_eq!(Control::decode(st.as_bytes()).unwrap().step_value(), (res, (3, 4)));
        let words: [u64; WORDS] = std::array::from_fn(|k| (k as u64 + 1) * 0x0102_0304_0506_0708);
        let done = Control::new(ControlKind::RoundDone, 1, 3, 7, 0).with_words(&words);
        assert_eq!(Control::decode(done.as_bytes()).unwrap().words(), words);
    }
}
