//! RockSample's fixed-layout codecs: what crosses a process boundary (a rover's action,
//! its observation, its cell at a round start), little-endian, every field validated
//! against the map on receipt.
//!
//! | value | bytes | layout |
//! |---|---:|---|
//! | [`Action`] | 4 | `code u8` (0 idle, 1 move, 2 sense, 3 sample), `0u8`, `arg u16`: the move's direction (0 east, 1 west, 2 north (+y), 3 south (−y)) or the rock sensed (`< rocks`), else 0 |
//! | [`Obs`] | 10 | `flags u8` (bit 0 a reading, bit 1 it reported good, bit 2 a sample, bit 3 exited), `0u8`, `rock read u16`, `rock sampled u16` (0 when absent), `x u16`, `y u16` (inside the grid) |
//! | [`Cell`] | 4 | `x u16`, `y u16` (inside the grid) |

use super::{Action, Cell, RsConfig};
use crate::testbed::{Codec, CodecError};
use crate::testbed::{codec_length as length, u16_at};

/// What a rover observes after an action: the reading or sample it took, whether it
/// exited, and its cell afterwards.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Obs {
    /// For `Sense`: the rock and whether the reading reported it good.
    pub reading: Option<(usize, bool)>,
    /// For `Sample`: the rock sampled.
    pub sampled: Option<usize>,
    /// The rover left the grid.
    pub exited: bool,
    /// The rover's cell after the step.
    pub cell: Cell,
}

fn rock(cfg: &RsConfig, what: &'static str, r: u16) -> Result<usize, CodecError> {
    if usize::from(r) < cfg.rocks {
        Ok(usize::from(r))
    } else {
        Err(CodecError::OutOfRange {
            what,
            value: i64::from(r),
            allowed: format!("0..{}", cfg.rocks),
        })
    }
}

fn zero(what: &'static str, v: u16) -> Result<(), CodecError> {
    if v == 0 {
        Ok(())
    } else {
        Err(CodecError::OutOfRange {
            what,
            value: i64::from(v),
            allowed: "0".into(),
        })
    }
}

fn coord(cfg: &RsConfig, what: &'static str, v: u16) -> Result<i32, CodecError> {
    if i32::from(v) < cfg.size {
        Ok(i32::from(v))
    } else {
        Err(CodecError::OutOfRange {
            what,
            value: i64::from(v),
            allowed: format!("0..{}", cfg.size),
        })
    }
}

fn put_coord(out: &mut Vec<u8>, v: i32) {
    // Cells of a validated map are in 0..1024.
    out.extend_from_slice(&u16::try_from(v).unwrap_or(u16::MAX).to_le_bytes());
}

const DIRECTIONS: [(i32, i32); 4] = [(1, 0), (-1, 0), (0, 1), (0, -1)];

impl Codec<RsConfig> for Action {
    const MAX_LEN: usize = 4;

    fn encode(&self, out: &mut Vec<u8>) {
        let (code, arg) = match *self {
            Action::Idle => (0u8, 0u16),
            Action::Move(dx, dy) => (
                1,
                DIRECTIONS.iter().position(|&d| d == (dx, dy)).unwrap_or(usize::MAX) as u16,
            ),
            Action::Sense(r) => (2, u16::try_from(r).unwrap_or(u16::MAX)),
            Action::Sample => (3, 0),
        };
        out.extend_from_slice(&[code, 0]);
        out.extend_from_slice(&arg.to_le_bytes());
    }

    fn decode(cfg: &RsConfig, b: &[u8]) -> Result<Self, CodecError> {
        length("action", b, 4)?;
        zero("action padding", u16::from(b[1]))?;
        let arg = u16_at(b, 2);
        match b[0] {
            0 => zero("idle argument", arg).map(|_| Action::Idle),
            1 => DIRECTIONS
                .get(usize::from(arg))
                .map(|&(dx, dy)| Action::Move(dx, dy))
                .ok_or(CodecError::OutOfRange {
                    what: "move direction",
                    value: i64::from(arg),
                    allowed: "0..4".into(),
                }),
            2 => rock(cfg, "sensed rock", arg).map(Action::Sense),
            3 => zero("sample argument", arg).map(|_| Action::Sample),
            code => Err(CodecError::Code { what: "action", code }),
        }
    }
}

impl Codec<RsConfig> for Obs {
    const MAX_LEN: usize = 10;

    fn encode(&self, out: &mut Vec<u8>) {
        let flags = u8::from(self.reading.is_some())
            | u8::from(self.reading.is_some_and(|r| r.1)) << 1
            | u8::from(self.sampled.is_some()) << 2
            | u8::from(self.exited) << 3;
        out.extend_from_slice(&[flags, 0]);
        let r = |x: Option<usize>| u16::try_from(x.unwrap_or(0)).unwrap_or(u16::MAX);
        out.extend_from_slice(&r(self.reading.map(|x| x.0)).to_le_bytes());
        out.extend_from_slice(&r(self.sampled).to_le_bytes());
        put_coord(out, self.cell.0);
        put_coord(out, self.cell.1);
    }

    fn decode(cfg: &RsConfig, b: &[u8]) -> Result<Self, CodecError> {
        length("observation", b, 10)?;
        let flags = b[0];
        if flags & !0b1111 != 0 || (flags & 0b11 == 0b10) {
            return Err(CodecError::Code {
                what: "observation flags",
                code: flags,
            });
        }
        zero("observation padding", u16::from(b[1]))?;
        let (read, sampled) = (u16_at(b, 2), u16_at(b, 4));
        let reading = if flags & 1 != 0 {
            Some((rock(cfg, "rock read", read)?, flags & 2 != 0))
        } else {
            zero("rock read (no reading)", read)?;
            None
        };
        let sampled = if flags & 4 != 0 {
            Some(rock(cfg, "rock sampled", sampled)?)
        } else {
            zero("rock sampled (no sample)", sampled)?;
            None
        };
        Ok(Obs {
            reading,
            sampled,
            exited: flags & 8 != 0,
            cell: (coord(cfg, "cell x", u16_at(b, 6))?, coord(cfg, "cell y", u16_at(b, 8))?),
        })
    }
}

impl Codec<RsConfig> for Cell {
    const MAX_LEN: usize = 4;

    fn encode(&self, out: &mut Vec<u8>) {
        put_coord(out, self.0);
        put_coord(out, self.1);
    }

    fn decode(cfg: &RsConfig, b: &[u8]) -> Result<Self, CodecError> {
        length("cell", b, 4)?;
        Ok((coord(cfg, "cell x", u16_at(b, 0))?, coord(cfg, "cell y", u16_at(b, 2))?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip<T: Codec<RsConfig> + PartialEq + std::fmt::Debug>(cfg: &RsConfig, v: T) {
        let mut b = Vec::new();
        v.encode(&mut b);
        assert!(b.len() <= T::MAX_LEN);
        assert_eq!(T::decode(cfg, &b).unwrap(), v);
    }

    #[test]
    fn values_round_trip_and_bad_fields_are_refused() {
        let cfg = RsConfig::new(7, 8, 3);
        for a in [
            Action::Idle,
            Action::Sample,
            Action::Sense(7),
            Action::Move(1, 0),
            Action::Move(-1, 0),
            Action::Move(0, 1),
            Action::Move(0, -1),
        ] {
            round_trip(&cfg, a);
        }
        round_trip(
            &cfg,
            Obs {
                reading: Some((3, true)),
                sampled: None,
                exited: false,
                cell: (6, 0),
            },
        );
        round_trip(
            &cfg,
            Obs {
                reading: None,
                sampled: Some(0),
                exited: true,
                cell: (0, 6),
            },
        );
        round_trip(&cfg, (6, 6));
        // A rock or cell off the map, an unknown code, a stray bit.
        assert!(matches!(
            Action::decode(&cfg, &[2, 0, 8, 0]),
            Err(CodecError::OutOfRange { .. })
        ));
        assert!(matches!(
            Action::decode(&cfg, &[1, 0, 4, 0]),
            Err(CodecError::OutOfRange { .. })
        ));
        assert!(matches!(
            Action::decode(&cfg, &[9, 0, 0, 0]),
            Err(CodecError::Code { .. })
        ));
        assert!(matches!(
            Action::decode(&cfg, &[0, 0, 0]),
            Err(CodecError::Length { .. })
        ));
        assert!(matches!(
            Cell::decode(&cfg, &[7, 0, 0, 0]),
            Err(CodecError::OutOfRange { .. })
        ));
        // The cell a forged round start carried before cells were checked: (2^31 - 1, 0).
        assert!(Cell::decode(&cfg, &[0xff, 0xff, 0, 0]).is_err());
        assert!(matches!(
            Obs::decode(&cfg, &[0x10, 0, 0, 0, 0, 0, 0, 0, 0, 0]),
            Err(CodecError::Code { .. })
        ));
        assert!(Obs::decode(&cfg, &[1, 0, 8, 0, 0, 0, 0, 0, 0, 0]).is_err());
        assert!(Obs::decode(&cfg, &[0, 0, 1, 0, 0, 0, 0, 0, 0, 0]).is_err());
    }
}
