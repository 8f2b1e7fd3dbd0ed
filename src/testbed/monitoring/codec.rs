//! Monitoring's fixed-layout codecs, little-endian, every field validated against the
//! configuration.
//!
//! | value | bytes | layout |
//! |---|---:|---|
//! | [`Action`] | 2 | `waypoint u16` (`<` waypoints) |
//! | [`Obs`] | 8 + 24s | `s u16` (samples, `≤` [`MAX_SAMPLES`]), `0u16` ×3, then s × (`x f64`, `y f64` (both in [0, 1]), `value f64` (finite)) |
//! | [`State`] | 16 | `waypoint u16`, `0u16` ×3, `travelled f64` (in [0, budget]) |

use super::{MAX_SAMPLES, MonitoringConfig};
use crate::testbed::{Codec, CodecError};
use crate::testbed::{codec_length as length, u16_at};

/// One leg: go to a waypoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Action {
    /// The waypoint.
    pub waypoint: usize,
}

/// One sample of the field: where, and the noisy value read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Location.
    pub x: [f64; 2],
    /// Noisy reading `f(x) + ε`.
    pub value: f64,
}

/// What a robot observes on a leg: its samples, in order of travel.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Obs {
    /// The samples.
    pub samples: Vec<Sample>,
}

/// A robot's state at a round start: its waypoint and its travel so far.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// The waypoint it stands on.
    pub waypoint: usize,
    /// Travel so far (budget spent).
    pub travelled: f64,
}

fn f64_at(b: &[u8], k: usize) -> f64 {
    f64::from_le_bytes(b[k..k + 8].try_into().expect("8 bytes"))
}

fn waypoint(cfg: &MonitoringConfig, v: u16) -> Result<usize, CodecError> {
    let w = usize::from(v);
    if w < cfg.waypoint_count() {
        Ok(w)
    } else {
        Err(CodecError::OutOfRange {
            what: "waypoint",
            value: i64::from(v),
            allowed: format!("0..{}", cfg.waypoint_count()),
        })
    }
}

fn zeros(b: &[u8]) -> Result<(), CodecError> {
    match b.iter().find(|&&x| x != 0) {
        None => Ok(()),
        Some(&x) => Err(CodecError::OutOfRange {
            what: "padding",
            value: i64::from(x),
            allowed: "0".into(),
        }),
    }
}

fn finite(what: &'static str, v: f64) -> Result<f64, CodecError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(CodecError::NonFinite { what, value: v })
    }
}

fn unit(what: &'static str, v: f64) -> Result<f64, CodecError> {
    finite(what, v)?;
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(CodecError::OutOfRange {
            what,
            value: v.floor() as i64,
            allowed: "[0, 1]".into(),
        })
    }
}

impl Codec<MonitoringConfig> for Action {
    const MAX_LEN: usize = 2;

    fn encode(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&u16::try_from(self.waypoint).unwrap_or(u16::MAX).to_le_bytes());
    }

    fn decode(cfg: &MonitoringConfig, bytes: &[u8]) -> Result<Self, CodecError> {
        length("monitoring action", bytes, 2)?;
        Ok(Self {
            waypoint: waypoint(cfg, u16_at(bytes, 0))?,
        })
    }
}

impl Codec<MonitoringConfig> for Obs {
    const MAX_LEN: usize = 8 + 24 * MAX_SAMPLES;

    fn encode(&self, out: &mut Vec<u8>) {
        let s = self.samples.len().min(MAX_SAMPLES);
        out.extend_from_slice(&(s as u16).to_le_bytes());
        out.extend_from_slice(&[0; 6]);
        for p in &self.samples[..s] {
            for v in [p.x[0], p.x[1], p.value] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    }

    fn decode(_cfg: &MonitoringConfig, bytes: &[u8]) -> Result<Self, CodecError> {
        if bytes.len() < 8 {
            return Err(CodecError::Length {
                what: "monitoring observation",
                got: bytes.len(),
                expected: 8,
            });
        }
        let s = usize::from(u16_at(bytes, 0));
        if s > MAX_SAMPLES {
            return Err(CodecError::OutOfRange {
                what: "samples",
                value: s as i64,
                allowed: format!("0..={MAX_SAMPLES}"),
            });
        }
        zeros(&bytes[2..8])?;
        length("monitoring observation", bytes, 8 + 24 * s)?;
        let samples = (0..s)
            .map(|k| {
                let b = 8 + 24 * k;
                Ok(Sample {
                    x: [
                        unit("sample x", f64_at(bytes, b))?,
                        unit("sample y", f64_at(bytes, b + 8))?,
                    ],
                    value: finite("sample value", f64_at(bytes, b + 16))?,
                })
            })
            .collect::<Result<_, CodecError>>()?;
        Ok(Self { samples })
    }
}

impl Codec<MonitoringConfig> for State {
    const MAX_LEN: usize = 16;

    fn encode(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&u16::try_from(self.waypoint).unwrap_or(u16::MAX).to_le_bytes());
        out.extend_from_slice(&[0; 6]);
        out.extend_from_slice(&self.travelled.to_le_bytes());
    }

    fn decode(cfg: &MonitoringConfig, bytes: &[u8]) -> Result<Self, CodecError> {
        length("monitoring state", bytes, 16)?;
        zeros(&bytes[2..8])?;
        let travelled = finite("travelled", f64_at(bytes, 8))?;
        if !(0.0..=cfg.budget).contains(&travelled) {
            return Err(CodecError::OutOfRange {
                what: "travelled",
                value: travelled.floor() as i64,
                allowed: format!("[0, {}]", cfg.budget),
            });
        }
        Ok(Self {
            waypoint: waypoint(cfg, u16_at(bytes, 0))?,
            travelled,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip<C: Codec<MonitoringConfig> + PartialEq + std::fmt::Debug>(cfg: &MonitoringConfig, v: &C) {
        let mut b = Vec::new();
        v.encode(&mut b);
        assert!(b.len() <= C::MAX_LEN);
        assert_eq!(&C::decode(cfg, &b).unwrap(), v);
    }

    #[test]
    fn codecs_round_trip_and_refuse_what_is_out_of_range() {
        let cfg = MonitoringConfig::synthetic(3);
        round_trip(&cfg, &Action { waypoint: 63 });
        assert!(Action::decode(&cfg, &64u16.to_le_bytes()).is_err());
        let obs = Obs {
            samples: vec![
                Sample {
                    x: [0.25, 1.0],
                    value: -1.5,
                },
                Sample {
                    x: [0.0, 0.5],
                    value: 3.0,
                },
            ],
        };
        round_trip(&cfg, &obs);
        round_trip(&cfg, &Obs::default());
        let mut b = Vec::new();
        obs.encode(&mut b);
        assert!(Obs::decode(&cfg, &b[..b.len() - 1]).is_err());
        let mut bad = b.clone();
        bad[8..16].copy_from_slice(&1.5f64.to_le_bytes());
        assert!(matches!(
            Obs::decode(&cfg, &bad),
            Err(CodecError::OutOfRange { what: "sample x", .. })
        ));
        let mut bad = b.clone();
        bad[24..32].copy_from_slice(&f64::NAN.to_le_bytes());
        assert!(matches!(Obs::decode(&cfg, &bad), Err(CodecError::NonFinite { .. })));
        let mut bad = b;
        bad[3] = 1;
        assert!(Obs::decode(&cfg, &bad).is_err());
        round_trip(
            &cfg,
            &State {
                waypoint: 5,
                travelled: 3.9,
            },
        );
        let mut b = Vec::new();
        State {
            waypoint: 5,
            travelled: 4.5,
        }
        .encode(&mut b);
        assert!(State::decode(&cfg, &b).is_err());
    }
}
