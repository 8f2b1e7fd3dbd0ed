//! The validation passes over a block's entries: index order and range, value rules.

use super::*;

/// What the values of a block must satisfy beyond finiteness.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum ValueRule {
    Free,
    Count,
    Accuracy,
    Round,
}

pub(super) fn value_rule(family: FamilyKind, kind: BlockKind) -> ValueRule {
    match (family, kind) {
        (_, BlockKind::PlannedReadings) => ValueRule::Accuracy,
        (_, BlockKind::Request) => ValueRule::Round,
        (
            FamilyKind::Dirichlet,
            BlockKind::Realized | BlockKind::Anticipated | BlockKind::PlannedVisits | BlockKind::Snapshot,
        ) => ValueRule::Count,
        _ => ValueRule::Free,
    }
}

/// Entry-by-entry validation shared by the encoder and the decoder, on wire values.
pub(super) struct EntryChecker {
    dim: u32,
    repeats: bool,
    rule: ValueRule,
    prev: Option<u32>,
}

impl EntryChecker {
    pub(super) fn new(meta: &BlockMeta) -> Self {
        Self {
            dim: meta.dim,
            repeats: meta.kind.allows_repeats(),
            rule: value_rule(meta.family, meta.kind),
            prev: None,
        }
    }

    pub(super) fn check(&mut self, position: usize, index: u32, value: f64) -> Result<(), WireError> {
        if index >= self.dim {
            return Err(WireError::IndexOutOfRange {
                position,
                index,
                dim: self.dim,
            });
        }
        if let Some(previous) = self.prev {
            if index < previous {
                return Err(WireError::Unsorted {
                    position,
                    index,
                    previous,
                });
            }
            if index == previous && !self.repeats {
                return Err(WireError::RepeatedIndex { position, index });
            }
        }
        self.prev = Some(index);
        if !value.is_finite() {
            return Err(WireError::NonFinite { position, value });
        }
        match self.rule {
            ValueRule::Free => {}
            ValueRule::Count => {
                if value < 0.0 {
                    return Err(WireError::NegativeCount { position, value });
                }
            }
            ValueRule::Accuracy => {
                if !(value > 0.0 && value < 1.0) {
                    return Err(WireError::BadAccuracy { position, value });
                }
            }
            ValueRule::Round => {
                if !is_round_number(value) {
                    return Err(WireError::BadRound { position, value });
                }
            }
        }
        Ok(())
    }
}

/// Whether every value is finite and obeys `rule`, folded without early exits.
pub(super) fn check_values<I: Iterator<Item = f64>>(values: I, rule: ValueRule) -> bool {
    match rule {
        ValueRule::Free => values.fold(true, |ok, v| ok & v.is_finite()),
        ValueRule::Count => values.fold(true, |ok, v| ok & v.is_finite() & (v >= 0.0)),
        ValueRule::Accuracy => values.fold(true, |ok, v| ok & (v > 0.0) & (v < 1.0)),
        ValueRule::Round => values.fold(true, |ok, v| ok & is_round_number(v)),
    }
}

/// Whether `v` is a round number: an integer in `[0, 2^32)`.
pub(super) fn is_round_number(v: f64) -> bool {
    (v >= 0.0) & (v <= f64::from(u32::MAX)) & (v.trunc() == v)
}

/// Whether every index is below `dim` and each index is above (or, with `repeats`, not
/// below) the one before, over a slice: one branch-free pass over adjacent pairs, without
/// loop-carried state, which the compiler vectorizes. Nondecreasing indices are all below
/// `dim` exactly when the last one is, so the range needs no pass of its own.
pub(super) fn check_index_slice<T: Copy + Ord + Into<u32>>(idx: &[T], dim: u32, repeats: bool) -> bool {
    let in_range = idx.last().is_none_or(|&i| i.into() < dim);
    let pairs = idx.iter().zip(idx.get(1..).unwrap_or_default());
    let ordered = if repeats {
        pairs.fold(true, |ok, (a, b)| ok & (b >= a))
    } else {
        pairs.fold(true, |ok, (a, b)| ok & (b > a))
    };
    in_range & ordered
}

/// [`check_values`] over a slice of `f64` (vectorized); the values must already be as on
/// the wire.
pub(super) fn check_value_slice(values: &[f64], rule: ValueRule) -> bool {
    check_values(values.iter().copied(), rule)
}

/// [`check_values`] over a slice of `f32` wire values, widened to `f64` (vectorized).
pub(super) fn check_f32_slice(values: &[f32], rule: ValueRule) -> bool {
    check_values(values.iter().map(|&v| f64::from(v)), rule)
}

/// Checks on the metadata alone: dimension, kind for family, count.
pub(super) fn check_meta(meta: &BlockMeta, count: usize) -> Result<(), WireError> {
    if !meta.kind.allowed_for(meta.family) {
        return Err(WireError::KindNotForFamily {
            kind: meta.kind,
            family: meta.family,
        });
    }
    if meta.dim > MAX_DIM {
        return Err(WireError::DimTooLarge { dim: meta.dim });
    }
    if !meta.kind.allows_repeats() && count > meta.dim as usize {
        return Err(WireError::CountExceedsDim { count, dim: meta.dim });
    }
    Ok(())
}

/// The value as it will be on the wire, or why it cannot be.
pub(super) fn wire_value(encoding: Encoding, position: usize, value: f64) -> Result<f64, WireError> {
    if !value.is_finite() {
        return Err(WireError::NonFinite { position, value });
    }
    let on_wire = encoding.round_trip(value);
    if on_wire.is_infinite() {
        return Err(WireError::F32Overflow { position, value });
    }
    Ok(on_wire)
}
