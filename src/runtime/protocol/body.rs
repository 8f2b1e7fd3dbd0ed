//! The typed bodies of the control messages, one per [`Kind`]. Fixed parts are
//! `#[repr(C)]` `Pod` records; variable parts (a testbed value, a commitment order, a
//! manifest's bitmap) follow with their length in the fixed part, bounded by the team
//! and the testbed's codecs.
//!
//! | kind | body |
//! |---|---|
//! | Hello | `nonce u64`, `fingerprint u64` (of the team specification), `pid u32`, `0u32`, `sent_ns u64` (the robot's clock when it sent this Hello), `publisher [u8; 16]` (the id of the robot's block publisher, `u128`; zero where the transport has none), `mac [u8; 32]` (keyed hash under the run's secret) |
//! | Start | `rejoin u8` (0/1), `0u8`, `state_len u16`, `nonce u64` (of the Hello answered), `hello_sent_ns u64` (that Hello's `sent_ns`), `hello_received_ns u64` and `sent_ns u64` (the world's clock when it received that Hello and sent this Start), the robot's state |
//! | RoundStart | `t u32` (first step), `order_len u16`, `state_len u16`, the state, then `order_len` robot ids `u16` (distinct, on the team) |
//! | Act | `t u32`, `len u16`, `0u16`, the action |
//! | Step | `t u32`, `len u16`, `0u16`, `reward f64` (finite), the observation |
//! | RoundDone | `t_recv_ns u64`, `t_send_ns u64`, `fuse_ns u64`, then a report |
//! | Shutdown | `last u8` (0/1), seven zero bytes |
//! | Bye | a report: [`RobotCounters`] (17 × `u64`), `held u64`, `digest u64` |
//! | Ready | `offset_ns i64`, `round_trip_ns u64`: the robot's estimate of the world's clock minus its own, and the handshake's round trip ([`ClockEstimate`]) |
//! | Manifest | `replay u8` (0/1), `0u8`, `len u16` (= ⌈n/8⌉), a bitmap of the robots seen (bit `r % 8` of byte `r / 8`; no bit at or past n), then for each robot seen, in order, the digests ([`super::block_digest`], 16 bytes each) of its realized and its resource-realized block as the world read them from the robot's own stream |
//! | Roster | `len u16` (= n + 1), `0u16`, `0u32`, then `len` publisher ids `[u8; 16]` (`u128`): the world's block publisher, then robot 0's to robot n − 1's as the world admitted them; zero: none admitted |

use bytemuck::{Pod, Zeroable};

use super::{ControlError, Kind};
use crate::testbed::{Codec, Testbed};

/// Counters a robot keeps over its process's life, reported in every `RoundDone` and `Bye`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Pod, Zeroable, serde::Serialize)]
pub struct RobotCounters {
    /// Blocks published (own messages, requests and retransmissions).
    pub sent: u64,
    /// Blocks from teammates accepted for processing.
    pub received: u64,
    /// Blocks that failed validation, named no teammate, or whose increment the ledger
    /// refused; none changed the belief.
    pub rejected: u64,
    /// Control messages that failed validation and were dropped.
    pub rejected_control: u64,
    /// Blocks no longer wanted (of past rounds or an earlier episode): ignored.
    pub stale: u64,
    /// Blocks refused for naming a round too far in the future.
    pub future: u64,
    /// Realized increments that arrived again (retransmitted or duplicated): ignored.
    pub duplicates: u64,
    /// Request blocks published.
    pub requests: u64,
    /// Blocks published again in answer to a teammate's request.
    pub retransmitted: u64,
    /// Anticipated messages planned without (not there within the bounded wait).
    pub skipped: u64,
    /// Pieces of a skipped anticipated message that arrived after the robot had planned
    /// without it (the wait gave up on a message that was late, not lost).
    pub late_after_skip: u64,
    /// Times the robot's belief was found improper (Proposition 2 says never).
    pub improper: u64,
    /// Fault injector: blocks lost.
    pub dropped: u64,
    /// Fault injector: blocks delayed.
    pub delayed: u64,
    /// Fault injector: extra copies delivered.
    pub duplicated: u64,
    /// Blocks refused for their publisher: from an observer's stream, or from a port
    /// the world did not admit for the stream's party (none changed the belief).
    pub forged: u64,
    /// Retransmitted realized pieces (republished by a teammate or the world) refused
    /// because they are not what their sender published: their digest differs from the
    /// one in the world's manifest, or a teammate republished a piece that is not
    /// retransmitted (an anticipated one) in another's name.
    pub forged_relays: u64,
}

/// Counters in a [`RobotCounters`].
const COUNTERS: usize = std::mem::size_of::<RobotCounters>() / 8;

impl RobotCounters {
    /// Add `other` counter by counter.
    pub fn add(&mut self, other: &Self) {
        let a: &mut [u64; COUNTERS] = bytemuck::cast_mut(self);
        let b: &[u64; COUNTERS] = bytemuck::cast_ref(other);
        for (x, y) in a.iter_mut().zip(b) {
            *x = x.saturating_add(*y);
        }
    }
}

/// A robot's report: its counters, the number of realized increments its ledger holds
/// for the episode and their digest ([`super::id_digest`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct Report {
    /// The counters.
    pub counters: RobotCounters,
    /// Realized increments held in the episode.
    pub held: u64,
    /// Their digest.
    pub digest: u64,
}

/// A robot's Hello.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct Hello {
    /// Tells this process's admission from an earlier one of the same robot.
    pub nonce: u64,
    /// The team specification's fingerprint; the world refuses a robot whose differs.
    pub fingerprint: u64,
    /// The process id (the world sums each process's counters once).
    pub pid: u32,
    /// Zero.
    pub reserved: u32,
    /// When the robot sent this Hello, on its clock (ns): the world echoes it in Start.
    pub sent_ns: u64,
    /// The id of the robot's block publisher (little-endian `u128`; zero where the
    /// transport has none): the world admits this port, and no other, for the robot.
    pub publisher: [u8; 16],
    /// Keyed BLAKE3 hash, under the run's secret, of the robot id and the fields above
    /// ([`crate::runtime::secret::RunSecret::sign_hello`]): the world admits no Hello
    /// without it.
    pub mac: [u8; 32],
}

/// The world admits a robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start<S> {
    /// Admitted mid-run (restarted, or back after losing touch): the message's round is
    /// the first it takes part in.
    pub rejoin: bool,
    /// The nonce of the Hello it answers: a robot takes only the Start of its own Hello
    /// (a Start answering an earlier Hello, or a second answer to the same one, may
    /// arrive while it says Hello again).
    pub nonce: u64,
    /// The timestamps of the exchange, for the robot's clock offset.
    pub clock: Handshake,
    /// The robot's state.
    pub state: S,
}

/// The timestamps of a Hello and the Start answering it: the robot's clock when it sent
/// the Hello (echoed by the world), and the world's when it received the Hello and sent
/// the Start. With the robot's clock when the Start arrived, they give an NTP-style
/// estimate of the offset between the two clocks ([`Handshake::estimate`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Handshake {
    /// The Hello's `sent_ns` (robot's clock).
    pub hello_sent_ns: u64,
    /// When the world received the Hello (world's clock).
    pub hello_received_ns: u64,
    /// When the world sent the Start (world's clock).
    pub sent_ns: u64,
}

impl Handshake {
    /// The estimate of the world's clock minus the robot's from this exchange, the Start
    /// having arrived at `received_ns` on the robot's clock: the mean of the two one-way
    /// differences, `((t1 − t0) + (t2 − t3)) / 2`, exact when the two ways take equal
    /// time, and off by at most half the round trip `(t3 − t0) − (t2 − t1)` otherwise.
    pub fn estimate(&self, received_ns: u64) -> ClockEstimate {
        let (t0, t1, t2, t3) = (
            i128::from(self.hello_sent_ns),
            i128::from(self.hello_received_ns),
            i128::from(self.sent_ns),
            i128::from(received_ns),
        );
        let offset = ((t1 - t0) + (t2 - t3)).div_euclid(2);
        let round_trip = (t3 - t0) - (t2 - t1);
        ClockEstimate {
            offset_ns: offset.clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64,
            round_trip_ns: round_trip.clamp(0, i128::from(u64::MAX)) as u64,
        }
    }
}

/// A robot's estimate of its clock offset, from its handshake (its Ready).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Pod, Zeroable, serde::Serialize)]
pub struct ClockEstimate {
    /// The world's clock minus the robot's (ns): a robot's reading `t` is `t +
    /// offset_ns` on the world's clock.
    pub offset_ns: i64,
    /// The handshake's round trip less the world's time between the two messages (ns):
    /// the estimate is off by at most half of it.
    pub round_trip_ns: u64,
}

impl ClockEstimate {
    /// The robot's reading `t` on the world's clock.
    pub fn to_world(&self, t: u64) -> u64 {
        t.saturating_add_signed(self.offset_ns)
    }
}

/// A round begins.
#[derive(Debug, Clone, PartialEq)]
pub struct RoundStart<S> {
    /// The round's first step.
    pub t: u32,
    /// The addressee's state.
    pub state: S,
    /// The active robots in commitment order.
    pub order: Vec<u16>,
}

/// The outcome of a robot's action.
#[derive(Debug, Clone, PartialEq)]
pub struct Step<O> {
    /// The step.
    pub t: u32,
    /// Undiscounted reward.
    pub reward: f64,
    /// The observation.
    pub obs: O,
}

/// A robot finished a round.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct RoundDone {
    /// When the last predecessor's anticipated message arrived (monotonic ns).
    pub t_recv_ns: u64,
    /// When the robot published its anticipated message.
    pub t_send_ns: u64,
    /// Duration of the fusion phase (ns).
    pub fuse_ns: u64,
    /// Counters.
    pub report: Report,
}

/// The realized messages of a round the world saw.
#[derive(Debug, Clone, PartialEq)]
pub struct Manifest {
    /// Replayed to a robot that rejoins (not the round just ended).
    pub replay: bool,
    /// `seen[r]`: robot r's realized message was seen.
    pub seen: Vec<bool>,
    /// For each robot seen, in order: the [`super::block_digest`] of its realized and of
    /// its resource-realized block, as the world read them from the robot's own stream.
    /// A retransmitted copy is taken only when its digest is the one here.
    pub digests: Vec<[super::Digest; 2]>,
}

impl Manifest {
    /// The digests of robot `r`'s pieces, if the world saw them.
    pub fn digests_of(&self, r: usize) -> Option<&[super::Digest; 2]> {
        if !*self.seen.get(r)? {
            return None;
        }
        let k = self.seen[..r].iter().filter(|s| **s).count();
        self.digests.get(k)
    }
}

/// The block publishers the world admitted: `ids[0]` the world's, `ids[1 + i]` robot
/// i's (`None`: none admitted).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Roster {
    /// The ids, world first.
    pub ids: Vec<Option<u128>>,
}

/// The body of a control message.
#[derive(Debug, Clone, PartialEq)]
pub enum Body<T: Testbed> {
    /// See [`Kind::Hello`].
    Hello(Hello),
    /// See [`Kind::Start`].
    Start(Start<T::State>),
    /// See [`Kind::RoundStart`].
    RoundStart(RoundStart<T::State>),
    /// See [`Kind::Act`].
    Act {
        /// The step.
        t: u32,
        /// The action.
        action: T::Action,
    },
    /// See [`Kind::Step`].
    Step(Step<T::Obs>),
    /// See [`Kind::RoundDone`].
    RoundDone(RoundDone),
    /// See [`Kind::Shutdown`].
    Shutdown {
        /// The last episode: exit after reporting.
        last: bool,
    },
    /// See [`Kind::Bye`].
    Bye(Report),
    /// See [`Kind::Ready`]: with the robot's clock offset.
    Ready(ClockEstimate),
    /// See [`Kind::Manifest`].
    Manifest(Manifest),
    /// See [`Kind::Roster`].
    Roster(Roster),
}

fn exact(b: &[u8], expected: usize) -> Result<(), ControlError> {
    if b.len() == expected {
        Ok(())
    } else {
        Err(ControlError::Length {
            got: b.len() + super::HEADER_LEN,
            expected: expected + super::HEADER_LEN,
        })
    }
}

fn at_least(b: &[u8], n: usize) -> Result<(), ControlError> {
    if b.len() >= n {
        Ok(())
    } else {
        Err(ControlError::Length {
            got: b.len() + super::HEADER_LEN,
            expected: n + super::HEADER_LEN,
        })
    }
}

fn u16_at(b: &[u8], k: usize) -> u16 {
    u16::from_le_bytes([b[k], b[k + 1]])
}

fn u32_at(b: &[u8], k: usize) -> u32 {
    u32::from_le_bytes([b[k], b[k + 1], b[k + 2], b[k + 3]])
}

fn u64_at(b: &[u8], k: usize) -> u64 {
    u64::from_le_bytes(b[k..k + 8].try_into().expect("eight bytes"))
}

fn flag(v: u8, what: &'static str) -> Result<bool, ControlError> {
    match v {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(ControlError::Reserved(what)),
    }
}

fn zero(v: &[u8], what: &'static str) -> Result<(), ControlError> {
    if v.iter().all(|&x| x == 0) {
        Ok(())
    } else {
        Err(ControlError::Reserved(what))
    }
}

/// Bytes of a Start before the state.
const START_FIXED: usize = 36;

/// Encode a testbed value after a placeholder length at `len_at` (a `u16`).
fn put_value<C, V: Codec<C>>(out: &mut Vec<u8>, len_at: usize, v: &V) {
    let start = out.len();
    v.encode(out);
    let len = (out.len() - start) as u16;
    out[len_at..len_at + 2].copy_from_slice(&len.to_le_bytes());
}

/// Decode a testbed value of `len` bytes (at most its codec's bound).
fn get_value<C, V: Codec<C>>(cfg: &C, b: &[u8], len: usize) -> Result<V, ControlError> {
    if len > V::MAX_LEN || len > b.len() {
        return Err(ControlError::Length {
            got: len,
            expected: V::MAX_LEN.min(b.len()),
        });
    }
    Ok(V::decode(cfg, &b[..len])?)
}

impl<T: Testbed> Body<T> {
    /// The kind.
    pub fn kind(&self) -> Kind {
        match self {
            Self::Hello(_) => Kind::Hello,
            Self::Start(_) => Kind::Start,
            Self::RoundStart(_) => Kind::RoundStart,
            Self::Act { .. } => Kind::Act,
            Self::Step(_) => Kind::Step,
            Self::RoundDone(_) => Kind::RoundDone,
            Self::Shutdown { .. } => Kind::Shutdown,
            Self::Bye(_) => Kind::Bye,
            Self::Ready(_) => Kind::Ready,
            Self::Manifest(_) => Kind::Manifest,
            Self::Roster(_) => Kind::Roster,
        }
    }

    /// The largest body of a team of `team` robots.
    pub fn max_len(team: usize) -> usize {
        let fixed = [
            std::mem::size_of::<Hello>(),
            START_FIXED + T::State::MAX_LEN,
            8 + T::State::MAX_LEN + 2 * team,
            8 + T::Action::MAX_LEN,
            16 + T::Obs::MAX_LEN,
            std::mem::size_of::<RoundDone>(),
            8,
            std::mem::size_of::<Report>(),
            4 + team.div_ceil(8) + 2 * super::DIGEST_LEN * team,
            8 + 16 * (team + 1),
        ];
        fixed.into_iter().max().unwrap_or(0)
    }

    /// Append the body's bytes.
    pub fn encode(&self, out: &mut Vec<u8>) {
        match self {
            Self::Hello(h) => out.extend_from_slice(bytemuck::bytes_of(h)),
            Self::Start(s) => {
                let at = out.len() + 2;
                out.extend_from_slice(&[u8::from(s.rejoin), 0, 0, 0]);
                for v in [
                    s.nonce,
                    s.clock.hello_sent_ns,
                    s.clock.hello_received_ns,
                    s.clock.sent_ns,
                ] {
                    out.extend_from_slice(&v.to_le_bytes());
                }
                put_value(out, at, &s.state);
            }
            Self::RoundStart(r) => {
                out.extend_from_slice(&r.t.to_le_bytes());
                out.extend_from_slice(&(r.order.len() as u16).to_le_bytes());
                let at = out.len();
                out.extend_from_slice(&[0, 0]);
                put_value(out, at, &r.state);
                for &o in &r.order {
                    out.extend_from_slice(&o.to_le_bytes());
                }
            }
            Self::Act { t, action } => {
                out.extend_from_slice(&t.to_le_bytes());
                let at = out.len();
                out.extend_from_slice(&[0; 4]);
                put_value(out, at, action);
            }
            Self::Step(s) => {
                out.extend_from_slice(&s.t.to_le_bytes());
                let at = out.len();
                out.extend_from_slice(&[0; 4]);
                out.extend_from_slice(&s.reward.to_le_bytes());
                put_value(out, at, &s.obs);
            }
            Self::RoundDone(d) => out.extend_from_slice(bytemuck::bytes_of(d)),
            Self::Shutdown { last } => out.extend_from_slice(&[u8::from(*last), 0, 0, 0, 0, 0, 0, 0]),
            Self::Bye(r) => out.extend_from_slice(bytemuck::bytes_of(r)),
            Self::Ready(c) => out.extend_from_slice(bytemuck::bytes_of(c)),
            Self::Manifest(m) => {
                let bytes = m.seen.len().div_ceil(8);
                out.extend_from_slice(&[u8::from(m.replay), 0]);
                out.extend_from_slice(&(bytes as u16).to_le_bytes());
                let mut map = vec![0u8; bytes];
                for (r, _) in m.seen.iter().enumerate().filter(|(_, s)| **s) {
                    map[r / 8] |= 1 << (r % 8);
                }
                out.extend_from_slice(&map);
                for d in &m.digests {
                    out.extend_from_slice(&d[0]);
                    out.extend_from_slice(&d[1]);
                }
            }
            Self::Roster(r) => {
                out.extend_from_slice(&(r.ids.len() as u16).to_le_bytes());
                out.extend_from_slice(&[0; 6]);
                for id in &r.ids {
                    out.extend_from_slice(&id.unwrap_or(0).to_le_bytes());
                }
            }
        }
    }

    /// Read and validate a body of `kind` for a team of `team` robots.
    pub fn decode(kind: Kind, cfg: &T::Config, team: u16, b: &[u8]) -> Result<Self, ControlError> {
        Ok(match kind {
            Kind::Hello => {
                exact(b, std::mem::size_of::<Hello>())?;
                let h: Hello = bytemuck::pod_read_unaligned(b);
                zero(&h.reserved.to_le_bytes(), "Hello reserved field")?;
                Self::Hello(h)
            }
            Kind::Start => {
                at_least(b, START_FIXED)?;
                let rejoin = flag(b[0], "Start rejoin flag")?;
                zero(&b[1..2], "Start padding")?;
                let len = usize::from(u16_at(b, 2));
                exact(b, START_FIXED + len)?;
                Self::Start(Start {
                    rejoin,
                    nonce: u64_at(b, 4),
                    clock: Handshake {
                        hello_sent_ns: u64_at(b, 12),
                        hello_received_ns: u64_at(b, 20),
                        sent_ns: u64_at(b, 28),
                    },
                    state: get_value(cfg, &b[START_FIXED..], len)?,
                })
            }
            Kind::RoundStart => Self::RoundStart(decode_round_start::<T>(cfg, team, b)?),
            Kind::Act => {
                at_least(b, 8)?;
                zero(&b[6..8], "Act padding")?;
                let len = usize::from(u16_at(b, 4));
                exact(b, 8 + len)?;
                Self::Act {
                    t: u32_at(b, 0),
                    action: get_value(cfg, &b[8..], len)?,
                }
            }
            Kind::Step => {
                at_least(b, 16)?;
                zero(&b[6..8], "Step padding")?;
                let len = usize::from(u16_at(b, 4));
                exact(b, 16 + len)?;
                let reward = f64::from_le_bytes(b[8..16].try_into().expect("eight bytes"));
                if !reward.is_finite() {
                    return Err(ControlError::NonFinite("Step reward"));
                }
                Self::Step(Step {
                    t: u32_at(b, 0),
                    reward,
                    obs: get_value(cfg, &b[16..], len)?,
                })
            }
            Kind::RoundDone => {
                exact(b, std::mem::size_of::<RoundDone>())?;
                Self::RoundDone(bytemuck::pod_read_unaligned(b))
            }
            Kind::Shutdown => {
                exact(b, 8)?;
                zero(&b[1..], "Shutdown padding")?;
                Self::Shutdown {
                    last: flag(b[0], "Shutdown last flag")?,
                }
            }
            Kind::Bye => {
                exact(b, std::mem::size_of::<Report>())?;
                Self::Bye(bytemuck::pod_read_unaligned(b))
            }
            Kind::Ready => {
                exact(b, std::mem::size_of::<ClockEstimate>())?;
                Self::Ready(bytemuck::pod_read_unaligned(b))
            }
            Kind::Manifest => Self::Manifest(decode_manifest(team, b)?),
            Kind::Roster => {
                at_least(b, 8)?;
                zero(&b[2..8], "Roster padding")?;
                let len = usize::from(u16_at(b, 0));
                if len != usize::from(team) + 1 {
                    return Err(ControlError::Roster(team));
                }
                exact(b, 8 + 16 * len)?;
                let ids = b[8..]
                    .chunks_exact(16)
                    .map(|c| {
                        let id = u128::from_le_bytes(c.try_into().expect("sixteen bytes"));
                        (id != 0).then_some(id)
                    })
                    .collect();
                Self::Roster(Roster { ids })
            }
        })
    }
}

fn decode_round_start<T: Testbed>(cfg: &T::Config, team: u16, b: &[u8]) -> Result<RoundStart<T::State>, ControlError> {
    at_least(b, 8)?;
    let n = usize::from(u16_at(b, 4));
    let len = usize::from(u16_at(b, 6));
    if n > usize::from(team) {
        return Err(ControlError::Order(Vec::new()));
    }
    exact(b, 8 + len + 2 * n)?;
    let state = get_value(cfg, &b[8..], len)?;
    let order: Vec<u16> = (0..n).map(|k| u16_at(b, 8 + len + 2 * k)).collect();
    let mut seen = vec![false; usize::from(team)];
    for &r in &order {
        if r >= team || std::mem::replace(&mut seen[usize::from(r)], true) {
            return Err(ControlError::Order(order));
        }
    }
    Ok(RoundStart {
        t: u32_at(b, 0),
        state,
        order,
    })
}

fn decode_manifest(team: u16, b: &[u8]) -> Result<Manifest, ControlError> {
    at_least(b, 4)?;
    let replay = flag(b[0], "Manifest replay flag")?;
    zero(&b[1..2], "Manifest padding")?;
    let bytes = usize::from(team).div_ceil(8);
    if usize::from(u16_at(b, 2)) != bytes {
        return Err(ControlError::Manifest(team));
    }
    at_least(b, 4 + bytes)?;
    let map = &b[4..4 + bytes];
    let seen: Vec<bool> = (0..usize::from(team)).map(|r| map[r / 8] >> (r % 8) & 1 == 1).collect();
    // No bit at or past the team size.
    let set = map.iter().map(|x| x.count_ones() as usize).sum::<usize>();
    if set != seen.iter().filter(|s| **s).count() {
        return Err(ControlError::Manifest(team));
    }
    let d = super::DIGEST_LEN;
    exact(b, 4 + bytes + 2 * d * set)?;
    let digests = b[4 + bytes..]
        .chunks_exact(2 * d)
        .map(|c| {
            let mut x = [[0u8; super::DIGEST_LEN]; 2];
            x[0].copy_from_slice(&c[..d]);
            x[1].copy_from_slice(&c[d..]);
            x
        })
        .collect();
    Ok(Manifest { replay, seen, digests })
}
