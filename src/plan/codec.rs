//! One plan codec per family: the epistemic part of an anticipated message
//! ([`Epistemic`]) as the (kind, entries) of a wire block and back, with every received
//! plan validated like an increment and its cost to evaluate bounded.
//!
//! | family | `Mean` | `Plan` |
//! |---|---|---|
//! | [`Finite`] | `Anticipated`: (coordinate, mean log-likelihood increment) | `PlannedReadings`: (unknown, accuracy), one entry per reading, by unknown |
//! | [`Dirichlet`] | `Anticipated`: (coordinate, mean count increment ≥ 0) | `PlannedVisits`: (context, planned visits, an integer ≥ 0) |
//! | [`Gaussian`] | `Anticipated`: (coordinate, mean information increment) | — (a Gaussian plan travels as its mean increment) |
//!
//! **Bounded cost.** The exact finite sum of Theorem 1(c) enumerates, per unknown, the
//! support of the received readings' increment: `Π_groups C(g + L − 1, L − 1)` over the
//! groups of equal accuracy ([`Finite::support_size_unknown`]), so `k` readings of
//! distinct accuracies on one binary unknown cost `2^k`. A forged 432-byte block with
//! 40 distinct accuracies would stall a robot for `2^40` terms. A received finite plan
//! is refused when its support on any unknown exceeds [`PlanLimits::max_support`]
//! (default 4,096 = 2^12: RockSample's plans have 2 readings, support at most 4; a
//! robot taking one reading per step for a 30-step horizon at one accuracy has 31), or
//! when it has more than [`PlanLimits::max_entries`] readings. A receiver also bounds
//! the support of everything it received in a round pooled per unknown
//! ([`PlanLimits::admit`]), since the sum enumerates the pooled readings.

use std::collections::BTreeMap;

use super::{Coordinated, Epistemic};
use crate::family::{ConjugateFamily, Dirichlet, DirichletPlan, Finite, FinitePlan, Gaussian, Reading, SparseVec};
use crate::wire::BlockKind;

/// Bounds on what a received plan may cost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlanLimits {
    /// Largest support of the finite sum on one unknown (default 4,096).
    pub max_support: usize,
    /// Largest number of entries of a plan (default 4,096).
    pub max_entries: usize,
    /// Largest planned visits of a Dirichlet plan, summed (default 2^20).
    pub max_visits: u64,
}

impl Default for PlanLimits {
    fn default() -> Self {
        Self {
            max_support: 4096,
            max_entries: 4096,
            max_visits: 1 << 20,
        }
    }
}

/// Why a received plan was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The block kind does not carry this family's plans.
    #[error("a {kind} block carries no plan of the {family} family")]
    Kind {
        /// The block's kind name.
        kind: &'static str,
        /// The family's name.
        family: &'static str,
    },
    /// More entries than the limit.
    #[error("{got} entries, at most {max}")]
    TooManyEntries {
        /// Entries given.
        got: usize,
        /// The limit.
        max: usize,
    },
    /// An index does not name an unknown, context or coordinate of the family.
    #[error("index {index} is out of range ({dim})")]
    Index {
        /// The index.
        index: u32,
        /// The range.
        dim: usize,
    },
    /// A value is outside its domain (an accuracy, a visit count, a mean increment).
    #[error("{what} {value} is not allowed")]
    Value {
        /// The field.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// The finite sum over the plan's readings would enumerate too many terms.
    #[error("support of {support} terms on unknown {unknown}, at most {max}")]
    Support {
        /// The unknown.
        unknown: u32,
        /// Its support.
        support: usize,
        /// The limit.
        max: usize,
    },
    /// A Dirichlet plan plans too many visits.
    #[error("{got} planned visits, at most {max}")]
    Visits {
        /// Visits planned.
        got: u64,
        /// The limit.
        max: u64,
    },
}

impl PlanError {
    /// The variant's name, for counting refusals by cause.
    pub fn cause(&self) -> &'static str {
        match self {
            Self::Kind { .. } => "PlanKind",
            Self::TooManyEntries { .. } => "PlanTooManyEntries",
            Self::Index { .. } => "PlanIndex",
            Self::Value { .. } => "PlanValue",
            Self::Support { .. } => "PlanSupport",
            Self::Visits { .. } => "PlanVisits",
        }
    }
}

/// A family whose anticipated messages cross processes.
pub trait PlanCodec: Coordinated {
    /// Write the epistemic part of an anticipated message as block entries into `idx`
    /// and `val` (cleared first), and return the block kind.
    fn encode_epistemic(&self, msg: &Epistemic<Self::Plan>, idx: &mut Vec<u16>, val: &mut Vec<f64>) -> BlockKind;

    /// Read and validate the epistemic part of a received anticipated message from the
    /// entries of a block of `kind`.
    fn decode_epistemic(
        &self,
        kind: BlockKind,
        entries: &[(u32, f64)],
        limits: &PlanLimits,
    ) -> Result<Epistemic<Self::Plan>, PlanError>;

    /// Whether the received messages `given` pooled stay within `limits` (the cost of
    /// the exact conditional gain grows with the pooled plan). The default: always.
    fn within_limits(&self, given: &[&Epistemic<Self::Plan>], limits: &PlanLimits) -> bool {
        let _ = (given, limits);
        true
    }
}

fn sparse_entries(s: &SparseVec, idx: &mut Vec<u16>, val: &mut Vec<f64>) {
    for (k, v) in s.iter() {
        // Coordinates of a validated schema fit the wire's u16 indices.
        idx.push(u16::try_from(k).unwrap_or(u16::MAX));
        val.push(v);
    }
}

/// A mean increment read back, checked against the family's dimension and its own rules.
fn mean<F: ConjugateFamily>(family: &F, entries: &[(u32, f64)], limits: &PlanLimits) -> Result<SparseVec, PlanError> {
    if entries.len() > limits.max_entries.max(family.dim()) {
        return Err(PlanError::TooManyEntries {
            got: entries.len(),
            max: limits.max_entries,
        });
    }
    let s = SparseVec::from_pairs(entries.to_vec());
    if s.nnz() != entries.len() {
        return Err(PlanError::Value {
            what: "repeated coordinate in a mean increment",
            value: f64::NAN,
        });
    }
    family.check_increment(&s).map_err(|_| PlanError::Value {
        what: "mean increment",
        value: entries
            .iter()
            .map(|e| e.1)
            .find(|v| !v.is_finite() || *v < 0.0)
            .unwrap_or(f64::NAN),
    })?;
    Ok(s)
}

fn wrong_kind(kind: BlockKind, family: &'static str) -> PlanError {
    PlanError::Kind {
        kind: kind.name(),
        family,
    }
}

impl PlanCodec for Finite {
    fn encode_epistemic(&self, msg: &Epistemic<FinitePlan>, idx: &mut Vec<u16>, val: &mut Vec<f64>) -> BlockKind {
        idx.clear();
        val.clear();
        match msg {
            Epistemic::Mean(s) => {
                sparse_entries(s, idx, val);
                BlockKind::Anticipated
            }
            Epistemic::Plan(p) => {
                let mut readings = p.readings.clone();
                readings.sort_by_key(|r| r.unknown);
                for r in readings {
                    idx.push(u16::try_from(r.unknown).unwrap_or(u16::MAX));
                    val.push(r.accuracy);
                }
                BlockKind::PlannedReadings
            }
        }
    }

    fn decode_epistemic(
        &self,
        kind: BlockKind,
        entries: &[(u32, f64)],
        limits: &PlanLimits,
    ) -> Result<Epistemic<FinitePlan>, PlanError> {
        match kind {
            BlockKind::Anticipated => mean(self, entries, limits).map(Epistemic::Mean),
            BlockKind::PlannedReadings => {
                if entries.len() > limits.max_entries {
                    return Err(PlanError::TooManyEntries {
                        got: entries.len(),
                        max: limits.max_entries,
                    });
                }
                let readings: Vec<Reading> = entries.iter().map(|&(u, a)| Reading::new(u, a)).collect();
                for r in &readings {
                    if r.unknown as usize >= self.unknowns() {
                        return Err(PlanError::Index {
                            index: r.unknown,
                            dim: self.unknowns(),
                        });
                    }
                    self.check_reading(r).map_err(|_| PlanError::Value {
                        what: "accuracy",
                        value: r.accuracy,
                    })?;
                }
                let plan = FinitePlan::new(readings);
                check_support(self, std::iter::once(&plan), limits)?;
                Ok(Epistemic::Plan(plan))
            }
            _ => Err(wrong_kind(kind, "finite")),
        }
    }

    fn within_limits(&self, given: &[&Epistemic<FinitePlan>], limits: &PlanLimits) -> bool {
        let plans = given.iter().filter_map(|e| match e {
            Epistemic::Plan(p) => Some(p),
            Epistemic::Mean(_) => None,
        });
        check_support(self, plans, limits).is_ok()
    }
}

/// Refuse readings whose support, pooled per unknown, exceeds the limit.
fn check_support<'a>(
    f: &Finite,
    plans: impl Iterator<Item = &'a FinitePlan>,
    limits: &PlanLimits,
) -> Result<(), PlanError> {
    let mut by: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
    for r in plans.flat_map(|p| p.readings.iter()) {
        by.entry(r.unknown).or_default().push(r.accuracy);
    }
    for (u, acc) in by {
        let support = f.support_size_unknown(&acc);
        if support > limits.max_support {
            return Err(PlanError::Support {
                unknown: u,
                support,
                max: limits.max_support,
            });
        }
    }
    Ok(())
}

impl PlanCodec for Dirichlet {
    fn encode_epistemic(&self, msg: &Epistemic<DirichletPlan>, idx: &mut Vec<u16>, val: &mut Vec<f64>) -> BlockKind {
        idx.clear();
        val.clear();
        match msg {
            Epistemic::Mean(s) => {
                sparse_entries(s, idx, val);
                BlockKind::Anticipated
            }
            Epistemic::Plan(p) => {
                let mut visits = p.visits.clone();
                visits.sort_by_key(|v| v.0);
                for (c, n) in visits {
                    idx.push(u16::try_from(c).unwrap_or(u16::MAX));
                    val.push(f64::from(n));
                }
                BlockKind::PlannedVisits
            }
        }
    }

    fn decode_epistemic(
        &self,
        kind: BlockKind,
        entries: &[(u32, f64)],
        limits: &PlanLimits,
    ) -> Result<Epistemic<DirichletPlan>, PlanError> {
        match kind {
            BlockKind::Anticipated => mean(self, entries, limits).map(Epistemic::Mean),
            BlockKind::PlannedVisits => {
                if entries.len() > limits.max_entries {
                    return Err(PlanError::TooManyEntries {
                        got: entries.len(),
                        max: limits.max_entries,
                    });
                }
                let mut total = 0u64;
                let mut visits = Vec::with_capacity(entries.len());
                for &(c, v) in entries {
                    if c as usize >= self.contexts() {
                        return Err(PlanError::Index {
                            index: c,
                            dim: self.contexts(),
                        });
                    }
                    if !(v >= 0.0 && v.fract() == 0.0 && v <= f64::from(u32::MAX)) {
                        return Err(PlanError::Value {
                            what: "planned visits",
                            value: v,
                        });
                    }
                    total = total.saturating_add(v as u64);
                    visits.push((c as usize, v as u32));
                }
                if total > limits.max_visits {
                    return Err(PlanError::Visits {
                        got: total,
                        max: limits.max_visits,
                    });
                }
                Ok(Epistemic::Plan(DirichletPlan { visits }))
            }
            _ => Err(wrong_kind(kind, "dirichlet")),
        }
    }
}

impl PlanCodec for Gaussian {
    fn encode_epistemic(
        &self,
        msg: &Epistemic<crate::family::GaussianPlan>,
        idx: &mut Vec<u16>,
        val: &mut Vec<f64>,
    ) -> BlockKind {
        idx.clear();
        val.clear();
        match msg {
            Epistemic::Mean(s) => sparse_entries(s, idx, val),
            // Never sent: a Gaussian robot broadcasts its mean increment (Sec. 6).
            Epistemic::Plan(p) => {
                let s = self.mean_increment(&vec![0.0; self.dim()], p);
                sparse_entries(&s, idx, val)
            }
        }
        BlockKind::Anticipated
    }

    fn decode_epistemic(
        &self,
        kind: BlockKind,
        entries: &[(u32, f64)],
        limits: &PlanLimits,
    ) -> Result<Epistemic<crate::family::GaussianPlan>, PlanError> {
        match kind {
            BlockKind::Anticipated => mean(self, entries, limits).map(Epistemic::Mean),
            _ => Err(wrong_kind(kind, "gaussian")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_round_trip_and_bad_ones_are_refused_by_cause() {
        let f = Finite::binary(8).unwrap();
        let lim = PlanLimits::default();
        let plan = Epistemic::Plan(FinitePlan::new(vec![Reading::new(3, 0.9), Reading::new(3, 0.8)]));
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        let kind = f.encode_epistemic(&plan, &mut idx, &mut val);
        let entries: Vec<(u32, f64)> = idx.iter().map(|&i| u32::from(i)).zip(val.iter().copied()).collect();
        assert_eq!(f.decode_epistemic(kind, &entries, &lim).unwrap(), plan);
        // 40 distinct accuracies on one rock: 2^40 terms, refused before any work.
        let forged: Vec<(u32, f64)> = (0..40).map(|k| (1, 0.6 + 0.009 * f64::from(k))).collect();
        let e = f
            .decode_epistemic(BlockKind::PlannedReadings, &forged, &lim)
            .unwrap_err();
        assert_eq!(e.cause(), "PlanSupport");
        assert_eq!(
            f.decode_epistemic(BlockKind::PlannedReadings, &[(8, 0.9)], &lim)
                .unwrap_err()
                .cause(),
            "PlanIndex"
        );
        assert_eq!(
            f.decode_epistemic(BlockKind::PlannedReadings, &[(0, 1.0)], &lim)
                .unwrap_err()
                .cause(),
            "PlanValue"
        );
        assert_eq!(
            f.decode_epistemic(BlockKind::PlannedVisits, &[(0, 1.0)], &lim)
                .unwrap_err()
                .cause(),
            "PlanKind"
        );
        // Twelve distinct accuracies pass alone, not pooled with a second such plan.
        let twelve: Vec<Reading> = (0..12).map(|k| Reading::new(1, 0.6 + 0.01 * f64::from(k))).collect();
        let a = Epistemic::Plan(FinitePlan::new(twelve.clone()));
        assert!(f.within_limits(&[&a], &lim));
        let b = Epistemic::Plan(FinitePlan::new(
            twelve.iter().map(|r| Reading::new(1, r.accuracy + 0.001)).collect(),
        ));
        assert!(!f.within_limits(&[&a, &b], &lim));

        let d = Dirichlet::new(vec![3, 3]).unwrap();
        let visits = Epistemic::Plan(DirichletPlan {
            visits: vec![(0, 2), (1, 5)],
        });
        let kind = d.encode_epistemic(&visits, &mut idx, &mut val);
        let entries: Vec<(u32, f64)> = idx.iter().map(|&i| u32::from(i)).zip(val.iter().copied()).collect();
        assert_eq!(d.decode_epistemic(kind, &entries, &lim).unwrap(), visits);
        for bad in [(0, 1.5), (0, -1.0), (2, 1.0), (0, f64::NAN)] {
            assert!(
                d.decode_epistemic(BlockKind::PlannedVisits, &[bad], &lim).is_err(),
                "{bad:?}"
            );
        }
        assert_eq!(
            d.decode_epistemic(BlockKind::PlannedVisits, &[(0, 4e9)], &lim)
                .unwrap_err()
                .cause(),
            "PlanVisits"
        );
        assert!(d.decode_epistemic(BlockKind::Anticipated, &[(0, -1.0)], &lim).is_err());
    }
}
