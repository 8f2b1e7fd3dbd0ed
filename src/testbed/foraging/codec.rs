//! Foraging's fixed-layout codecs: a robot's action, its observation and its cell at a
//! round start, little-endian, every field validated against the configuration.
//!
//! | value | bytes | layout |
//! |---|---:|---|
//! | [`Action`] | 2 | `code u8` (0 stay, 1 move), `dir u8` (move: 0 east, 1 west, 2 north (+y), 3 south (−y); stay: 0) |
//! | [`Obs`] | 10 + 4r | `flags u8` (bit 0 a harvest), `yield u8` (≤ 1 binary, ≤ 2 Dirichlet, 2 at the known site; 0 without a harvest), `site u16` (`< sites`; 0 without a harvest), `x u16`, `y u16` (inside the grid), `r u8` (readings, ≤ 9, 0 in the Dirichlet variant), `0u8`, then r × (`site u16` (uncertain: 1..sites, strictly increasing), `good u8` (0 or 1), `0u8`) |
//! | [`Cell`] | 4 | `x u16`, `y u16` (inside the grid) |

use super::{Action, Cell, ForagingConfig, MAX_READINGS, Variant};
use crate::testbed::u16_at;
use crate::testbed::{Codec, CodecError};

/// What a robot observes after an action: its cell, its harvest (site and apples,
/// binary 0 or 1, Dirichlet the yield) and its readings (binary: site, reported apple).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Obs {
    /// The robot's cell after the step.
    pub cell: Cell,
    /// The site it emptied or harvested, and the apples it got.
    pub harvest: Option<(usize, u8)>,
    /// Binary: the readings of the step, in site order.
    pub readings: Vec<(usize, bool)>,
}

fn out_of_range(what: &'static str, value: i64, allowed: String) -> CodecError {
    CodecError::OutOfRange { what, value, allowed }
}

fn put_u16(out: &mut Vec<u8>, v: usize) {
    out.extend_from_slice(&u16::try_from(v).unwrap_or(u16::MAX).to_le_bytes());
}

fn coord(cfg: &ForagingConfig, what: &'static str, v: u16) -> Result<i32, CodecError> {
    if i32::from(v) < cfg.size {
        Ok(i32::from(v))
    } else {
        Err(out_of_range(what, i64::from(v), format!("0..{}", cfg.size)))
    }
}

fn zero(what: &'static str, v: u8) -> Result<(), CodecError> {
    if v == 0 {
        Ok(())
    } else {
        Err(out_of_range(what, i64::from(v), "0".into()))
    }
}

const DIRECTIONS: [(i32, i32); 4] = [(1, 0), (-1, 0), (0, 1), (0, -1)];

impl Codec<ForagingConfig> for Action {
    const MAX_LEN: usize = 2;

    fn encode(&self, out: &mut Vec<u8>) {
        match *self {
            Action::Stay => out.extend_from_slice(&[0, 0]),
            Action::Move(dx, dy) => {
                let dir = DIRECTIONS.iter().position(|&d| d == (dx, dy)).unwrap_or(255);
                out.extend_from_slice(&[1, dir as u8]);
            }
        }
    }

    fn decode(_cfg: &ForagingConfig, b: &[u8]) -> Result<Self, CodecError> {
        if b.len() != 2 {
            return Err(CodecError::Length {
                what: "action",
                got: b.len(),
                expected: 2,
            });
        }
        match b[0] {
            0 => zero("stay argument", b[1]).map(|_| Action::Stay),
            1 => DIRECTIONS
                .get(usize::from(b[1]))
                .map(|&(dx, dy)| Action::Move(dx, dy))
                .ok_or_else(|| out_of_range("move direction", i64::from(b[1]), "0..4".into())),
            code => Err(CodecError::Code { what: "action", code }),
        }
    }
}

impl Codec<ForagingConfig> for Obs {
    const MAX_LEN: usize = 10 + 4 * MAX_READINGS;

    fn encode(&self, out: &mut Vec<u8>) {
        let (site, y) = self.harvest.unwrap_or((0, 0));
        out.extend_from_slice(&[u8::from(self.harvest.is_some()), y]);
        put_u16(out, site);
        put_u16(out, self.cell.0 as usize);
        put_u16(out, self.cell.1 as usize);
        // At most 9 readings in a valid observation; more are cut (and refused on receipt
        // by the count check below).
        let r = self.readings.len().min(MAX_READINGS);
        out.extend_from_slice(&[r as u8, 0]);
        for &(s, good) in &self.readings[..r] {
            put_u16(out, s);
            out.extend_from_slice(&[u8::from(good), 0]);
        }
    }

    fn decode(cfg: &ForagingConfig, b: &[u8]) -> Result<Self, CodecError> {
        if b.len() < 10 {
            return Err(CodecError::Length {
                what: "observation",
                got: b.len(),
                expected: 10,
            });
        }
        let r = usize::from(b[8]);
        let most = match cfg.variant {
            Variant::Binary => MAX_READINGS.min(cfg.uncertain()),
            Variant::Dirichlet => 0,
        };
        if r > most {
            return Err(out_of_range("readings", r as i64, format!("0..={most}")));
        }
        if b.len() != 10 + 4 * r {
            return Err(CodecError::Length {
                what: "observation",
                got: b.len(),
                expected: 10 + 4 * r,
            });
        }
        if b[0] & !1 != 0 {
            return Err(CodecError::Code {
                what: "observation flags",
                code: b[0],
            });
        }
        zero("observation padding", b[9])?;
        let (y, site) = (b[1], u16_at(b, 2));
        let harvest = if b[0] & 1 != 0 {
            let s = usize::from(site);
            if s >= cfg.sites {
                return Err(out_of_range("harvested site", s as i64, format!("0..{}", cfg.sites)));
            }
            let allowed = match (cfg.variant, s) {
                (Variant::Binary, _) => 0..=1,
                (Variant::Dirichlet, 0) => 2..=2,
                (Variant::Dirichlet, _) => 0..=2,
            };
            if !allowed.contains(&y) {
                return Err(out_of_range("apples harvested", i64::from(y), format!("{allowed:?}")));
            }
            Some((s, y))
        } else {
            zero("apples (no harvest)", y)?;
            if site != 0 {
                return Err(out_of_range("site (no harvest)", i64::from(site), "0".into()));
            }
            None
        };
        let cell = (coord(cfg, "cell x", u16_at(b, 4))?, coord(cfg, "cell y", u16_at(b, 6))?);
        let mut readings = Vec::with_capacity(r);
        for k in 0..r {
            let e = &b[10 + 4 * k..14 + 4 * k];
            let s = usize::from(u16_at(e, 0));
            let after = readings.last().map_or(1, |&(p, _): &(usize, bool)| p + 1);
            if s < after || s >= cfg.sites {
                return Err(out_of_range(
                    "site read",
                    s as i64,
                    format!("{after}..{} (uncertain sites, increasing)", cfg.sites),
                ));
            }
            if e[2] > 1 {
                return Err(CodecError::Code {
                    what: "reading",
                    code: e[2],
                });
            }
            zero("reading padding", e[3])?;
            readings.push((s, e[2] == 1));
        }
        Ok(Obs {
            cell,
            harvest,
            readings,
        })
    }
}

impl Codec<ForagingConfig> for Cell {
    const MAX_LEN: usize = 4;

    fn encode(&self, out: &mut Vec<u8>) {
        put_u16(out, self.0 as usize);
        put_u16(out, self.1 as usize);
    }

    fn decode(cfg: &ForagingConfig, b: &[u8]) -> Result<Self, CodecError> {
        if b.len() != 4 {
            return Err(CodecError::Length {
                what: "cell",
                got: b.len(),
                expected: 4,
            });
        }
        Ok((coord(cfg, "cell x", u16_at(b, 0))?, coord(cfg, "cell y", u16_at(b, 2))?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip<T: Codec<ForagingConfig> + PartialEq + std::fmt::Debug>(cfg: &ForagingConfig, v: T) -> Vec<u8> {
        let mut b = Vec::new();
        v.encode(&mut b);
        assert!(b.len() <= T::MAX_LEN);
        assert_eq!(T::decode(cfg, &b).unwrap(), v);
        b
    }

    #[test]
    fn values_round_trip() {
        let bin = ForagingConfig::new(Variant::Binary, 4);
        let dir = ForagingConfig::new(Variant::Dirichlet, 4);
        for cfg in [&bin, &dir] {
            for a in [
                Action::Stay,
                Action::Move(1, 0),
                Action::Move(-1, 0),
                Action::Move(0, 1),
                Action::Move(0, -1),
            ] {
                round_trip(cfg, a);
            }
            round_trip(cfg, (4, 0));
        }
        round_trip(
            &bin,
            Obs {
                cell: (4, 4),
                harvest: Some((0, 1)),
                readings: vec![(1, true), (3, false)],
            },
        );
        round_trip(
            &dir,
            Obs {
                cell: (0, 3),
                harvest: Some((2, 2)),
                readings: vec![],
            },
        );
        round_trip(
            &dir,
            Obs {
                cell: (0, 3),
                harvest: None,
                readings: vec![],
            },
        );
    }

    #[test]
    fn out_of_range_fields_are_refused() {
        let bin = ForagingConfig::new(Variant::Binary, 4);
        let dir = ForagingConfig::new(Variant::Dirichlet, 4);
        let is_range = |r: Result<Obs, CodecError>| matches!(r, Err(CodecError::OutOfRange { .. }));
        // Actions: an unknown code, a direction past 3, a stray argument, a bad length.
        assert!(matches!(Action::decode(&bin, &[2, 0]), Err(CodecError::Code { .. })));
        assert!(matches!(
            Action::decode(&bin, &[1, 4]),
            Err(CodecError::OutOfRange { .. })
        ));
        assert!(matches!(
            Action::decode(&bin, &[0, 1]),
            Err(CodecError::OutOfRange { .. })
        ));
        assert!(matches!(Action::decode(&bin, &[0]), Err(CodecError::Length { .. })));
        // Cells off the 5x5 grid.
        assert!(matches!(
            Cell::decode(&bin, &[5, 0, 0, 0]),
            Err(CodecError::OutOfRange { .. })
        ));
        assert!(Cell::decode(&bin, &[0, 0, 0xff, 0xff]).is_err());
        let obs = |harvest, readings| Obs {
            cell: (1, 1),
            harvest,
            readings,
        };
        let bytes = |o: &Obs| {
            let mut b = Vec::new();
            o.encode(&mut b);
            b
        };
        // A harvested site past the sites; 2 apples in the binary variant; anything but
        // 2 at the known Dirichlet site; 3 apples anywhere.
        assert!(is_range(Obs::decode(&bin, &bytes(&obs(Some((4, 1)), vec![])))));
        assert!(is_range(Obs::decode(&bin, &bytes(&obs(Some((1, 2)), vec![])))));
        assert!(is_range(Obs::decode(&dir, &bytes(&obs(Some((0, 1)), vec![])))));
        assert!(is_range(Obs::decode(&dir, &bytes(&obs(Some((1, 3)), vec![])))));
        // Readings: of the known site, past the sites, repeated, in the Dirichlet variant.
        assert!(is_range(Obs::decode(&bin, &bytes(&obs(None, vec![(0, true)])))));
        assert!(is_range(Obs::decode(&bin, &bytes(&obs(None, vec![(4, true)])))));
        assert!(is_range(Obs::decode(
            &bin,
            &bytes(&obs(None, vec![(2, true), (2, false)]))
        )));
        assert!(is_range(Obs::decode(&dir, &bytes(&obs(None, vec![(1, true)])))));
        // More readings than uncertain sites (3 here), whatever the length says.
        let four = obs(None, vec![(1, true), (2, true), (3, true), (3, true)]);
        assert!(is_range(Obs::decode(&bin, &bytes(&four))));
        // Stray flag bits, a reading value past 1, a truncated reading, a harvest site
        // without a harvest.
        let mut b = bytes(&obs(None, vec![(1, true)]));
        b[0] = 2;
        assert!(matches!(Obs::decode(&bin, &b), Err(CodecError::Code { .. })));
        b[0] = 0;
        b[12] = 2;
        assert!(matches!(Obs::decode(&bin, &b), Err(CodecError::Code { .. })));
        assert!(matches!(Obs::decode(&bin, &b[..12]), Err(CodecError::Length { .. })));
        let mut b = bytes(&obs(None, vec![]));
        b[2] = 1;
        assert!(is_range(Obs::decode(&bin, &b)));
        // A cell off the grid.
        let mut b = bytes(&obs(None, vec![]));
        b[4] = 5;
        assert!(is_range(Obs::decode(&bin, &b)));
    }
}
