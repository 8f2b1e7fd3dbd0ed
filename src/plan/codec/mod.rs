//! The wire form of the epistemic channel: one codec per family that turns the epistemic
//! part of an anticipated message ([`Epistemic`], Definition 4) into the kind and entries
//! of a [`crate::wire`] block and back, and validates what it receives (paper, Sec. 7,
//! "Complexity and communication").
//!
//! | family | `Epistemic::Mean` | `Epistemic::Plan` |
//! |---|---|---|
//! | [`Finite`] | [`BlockKind::Anticipated`] | [`BlockKind::PlannedReadings`]: (unknown, accuracy), one entry per reading |
//! | [`Dirichlet`] | [`BlockKind::Anticipated`] (nonnegative) | [`BlockKind::PlannedVisits`]: (context, visits) |
//! | [`Gaussian`] | [`BlockKind::Anticipated`] | not carried: Gaussian robots send the mean increment, exact by Theorem 1(a) (the wire has no kind for feature vectors) |
//!
//! Every other kind is refused ([`PlanError::KindNotUsed`]).
//!
//! # Sending
//!
//! [`PlanCodec::encode_epistemic`] writes `u16` indices and `f64` values into buffers the
//! caller owns and reuses, ready for [`crate::wire::encode_entries_into`] (which checks the
//! block and rounds to `f32` if asked). Entries come out in the order a receiver needs:
//! readings sorted by unknown (a stable sort, so the readings of one unknown keep their
//! order), planned visits by context with repeated contexts merged. The codec does not
//! apply [`PlanLimits`] on the way out; a sender that wants to know whether its
//! teammates will accept a message calls [`PlanCodec::check_epistemic`].
//!
//! # Receiving
//!
//! [`PlanCodec::decode_epistemic`] takes the entries of a block (e.g.
//! [`crate::wire::BlockView::iter`], after [`crate::wire::decode_for`]) and validates
//! them like an increment, whatever their origin: indices in range for the family and in
//! the wire's order, values in their domain, and the cost of evaluating the message
//! bounded by [`PlanLimits`]. Each refusal is one [`PlanError`] variant, so a caller can
//! count refusals by cause ([`PlanError::cause`]). Decoding reads at most
//! `max_entries + 1` entries of a plan (at most `dim + 1` of a mean increment) and
//! allocates accordingly, whatever the iterator would yield.
//!
//! # The cost of a received finite plan, and the support measure
//!
//! The finite sum of Theorem 1(c) ([`Finite`]'s `conditional_gain`) pools the readings of
//! every received plan by unknown, groups the readings of one unknown by accuracy (exact
//! `f64` equality; uninformative readings `ζ = 1/L` dropped), and enumerates
//!
//! ```text
//! S_u = Π_groups C(g + L − 1, L − 1)          (Finite::support_size_unknown)
//! ```
//!
//! support points for unknown `u`: `m + 1` for `m` readings of a binary unknown at a
//! common accuracy, but `L^m` when all `m` accuracies differ. Each point costs one
//! evaluation of the receiver's own gain on `u`, so a candidate reading `u` costs
//! `O(L · S_u(received) · S_u(own))`. `S_u` grows
//!
//! - exponentially in the number of *distinct* accuracies on `u` (a 432-byte block of 40
//!   distinct accuracies on one rock asks for `2^40` evaluations),
//! - polynomially in the number of readings that share an accuracy,
//! - *multiplicatively across messages*: readings of `u` from different teammates are
//!   pooled before grouping, so two admissible messages of `2^12` points each on one
//!   unknown can pool to `2^24`,
//! - additively across unknowns (each unknown is enumerated on its own, and only for
//!   candidates that read it).
//!
//! The codec therefore measures a finite plan by its support per unknown `S_u` (bounded
//! by [`PlanLimits::max_support`]) and in total `Σ_u S_u` ([`Finite::support_size`],
//! bounded by [`PlanLimits::max_total_support`]), which cost `O(R log R)` for `R`
//! readings to compute, and bounds the pooled support of all the messages a robot plans
//! with in one round by [`PlanLimits::max_pooled_support`] ([`PlanCodec::check_pooled`]).
//! The Dirichlet and Gaussian receivers evaluate the mean increment, exact by
//! Theorem 1(a),(b), at a cost linear in the message, so their bounds are on the size of
//! the message and on the planned visits.

use thiserror::Error;

use super::{Coordinated, Epistemic};
use crate::family::{
    ConjugateFamily, Dirichlet, DirichletPlan, FamilyError, FamilyKind, Finite, FinitePlan, Gaussian, Reading,
    SparseVec,
};
use crate::wire::{BlockKind, BlockView};

/// The pooled support per unknown above which [`Finite`]'s receiving side
/// ([`Coordinated::coordinated_gain`]) fails a `debug_assert!`: `2^20`, 64 times the
/// default [`PlanLimits::max_pooled_support`]. Release builds do not check it (the
/// results of legitimate plans are unchanged); checking received plans with
/// [`PlanCodec::check_pooled`] is the documented precondition.
pub const SUPPORT_CEILING: usize = 1 << 20;

/// What a receiver accepts in one anticipated message, and in all the messages it plans
/// with in one round.
///
/// The defaults admit every plan of the paper's testbeds with a wide margin, and keep
/// the evaluation of the messages of a round within milliseconds per candidate. The
/// exact sum costs about 0.3 to 1 µs per received support point against RockSample's own
/// plan of 2 readings (in the test profile: `2^12` points 1.3 ms, `2^14` 13 ms, `2^16`
/// 62 ms, `2^18` 180 ms, one candidate), and only candidates that read the unknown pay.
///
/// - RockSample: a plan has 2 readings of one rock (`S_u ≤ 4`); with `n = 5` rovers all
///   aiming at one rock, the 4 teammates pool to at most `2^8` points (`2^14` at
///   `n = 8`).
/// - Foraging, binary variant: readings of every site within one cell at the common
///   accuracy 0.9 over the steps of a period, so `S_u = m + 1` for `m` readings of a
///   site (pooled over teammates too, since their accuracies coincide).
/// - Foraging, Dirichlet variant: one planned harvest per commitment.
///
/// The per-unknown default, `2^12`, admits 12 distinct accuracies on one binary unknown
/// (or 7 on a ternary one), 4095 readings at a common accuracy (more than
/// [`Self::max_entries`]), or 89 of a ternary unknown; one reading of an unknown with
/// `L` hypotheses has `L` points, so a family with more than `max_support` hypotheses
/// per unknown needs larger limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct PlanLimits {
    /// Most entries of one plan: readings of a finite plan, (context, visits) entries of
    /// a Dirichlet plan. Default 1024: at least 50 times any testbed's plan, and a block
    /// of at most 10 kB in `f64`. (A mean increment is bounded by the dimension instead:
    /// its indices are strictly increasing coordinates.)
    pub max_entries: usize,
    /// Most support points `S_u` of one finite plan on one unknown (see the module
    /// docs). Default `2^12 = 4096`.
    pub max_support: usize,
    /// Most support points `Σ_u S_u` of one finite plan over all unknowns
    /// ([`Finite::support_size`]). Default `2^16`: 16 unknowns at the per-unknown
    /// bound, or one reading of each of 1024 unknowns of up to 64 hypotheses.
    pub max_total_support: usize,
    /// Most support points on one unknown of the readings of all the finite plans a
    /// robot plans with in one round, pooled as the finite sum pools them
    /// ([`PlanCodec::check_pooled`]). Default `2^14 = 16384`, 64 times the worst
    /// RockSample pool of the paper's team sizes; below [`SUPPORT_CEILING`].
    pub max_pooled_support: usize,
    /// Most planned visits of one Dirichlet message in total (for a mean increment, the
    /// sum of its values, which is the total of the visits it anticipates). Default
    /// `2^16`: a commitment plans at most one observation per step of a period. The
    /// Dirichlet gain costs the same for any count; the bound keeps a forged message
    /// from swamping the anticipated belief.
    pub max_visits: u64,
}

impl Default for PlanLimits {
    fn default() -> Self {
        Self {
            max_entries: 1 << 10,
            max_support: 1 << 12,
            max_total_support: 1 << 16,
            max_pooled_support: 1 << 14,
            max_visits: 1 << 16,
        }
    }
}

/// Why the codec refused to encode or decode an anticipated message. Positions are
/// those of entries in the order given (on the wire, the order of the block).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlanError {
    /// The block kind is not one this family's epistemic channel uses (see the table in
    /// the module docs).
    #[error("a {kind:?} block is not an epistemic message of the {family:?} family")]
    KindNotUsed {
        /// The receiver's family.
        family: FamilyKind,
        /// The kind received.
        kind: BlockKind,
    },
    /// A block for another family ([`PlanCodec::decode_block`]).
    #[error("block is for family {got:?}, the receiver's family is {expected:?}")]
    FamilyMismatch {
        /// The receiver's family.
        expected: FamilyKind,
        /// The block's family.
        got: FamilyKind,
    },
    /// The family sends its mean increment, never its plan (Gaussian, encoding only).
    #[error("the {family:?} family does not carry plans on the wire; send the mean increment")]
    PlanNotCarried {
        /// The family.
        family: FamilyKind,
    },
    /// An index does not fit the wire's `u16` (encoding only).
    #[error("index {index} at position {position} does not fit in a u16")]
    IndexTooLarge {
        /// Position of the entry.
        position: usize,
        /// The index.
        index: u64,
    },
    /// A plan has more entries than [`PlanLimits::max_entries`]; decoding stops reading
    /// at the first entry past the limit, so `count` is that entry's count.
    #[error("{count} entries, at most {max} are accepted")]
    TooManyEntries {
        /// Entries read.
        count: usize,
        /// The limit.
        max: usize,
    },
    /// A mean increment names a coordinate at or past the natural parameter's dimension.
    #[error("coordinate {index} at position {position} is out of range for dimension {dim}")]
    CoordinateOutOfRange {
        /// Position of the entry.
        position: usize,
        /// The coordinate.
        index: u64,
        /// The dimension.
        dim: usize,
    },
    /// A planned reading names an unknown the family does not have.
    #[error("unknown {index} at position {position} is out of range for {unknowns} unknowns")]
    UnknownOutOfRange {
        /// Position of the entry.
        position: usize,
        /// The unknown.
        index: u64,
        /// Number of unknowns.
        unknowns: usize,
    },
    /// A planned visit names a context the family does not have.
    #[error("context {index} at position {position} is out of range for {contexts} contexts")]
    ContextOutOfRange {
        /// Position of the entry.
        position: usize,
        /// The context.
        index: u64,
        /// Number of contexts.
        contexts: usize,
    },
    /// An index is smaller than the one before it (entries must come in the wire's order).
    #[error("index {index} at position {position} is smaller than the index {previous} before it")]
    Unsorted {
        /// Position of the entry.
        position: usize,
        /// The index.
        index: u32,
        /// The index before it.
        previous: u32,
    },
    /// An index repeats the one before it where indices must be distinct (mean
    /// increments, decoded planned visits).
    #[error("index {index} at position {position} repeats the index before it")]
    RepeatedIndex {
        /// Position of the entry.
        position: usize,
        /// The index.
        index: u32,
    },
    /// A value is NaN or infinite.
    #[error("value at position {position} is not finite ({value})")]
    NonFinite {
        /// Position of the entry.
        position: usize,
        /// The value.
        value: f64,
    },
    /// A Dirichlet mean increment has a negative count.
    #[error("count {value} at coordinate {index} (position {position}) is negative")]
    NegativeCount {
        /// Position of the entry.
        position: usize,
        /// The coordinate.
        index: u32,
        /// The value.
        value: f64,
    },
    /// A mean increment the family refuses for its own reasons ([`Gaussian`]: the
    /// precision block is not positive semidefinite).
    #[error("the mean increment is not a valid increment: {reason}")]
    ImproperIncrement {
        /// The family's reason.
        reason: String,
    },
    /// A planned reading's accuracy is outside the family's `[1/L, 1)`
    /// ([`Finite::check_reading`]).
    #[error("accuracy {accuracy} of unknown {unknown} at position {position} is outside [{min}, 1)")]
    AccuracyOutOfRange {
        /// Position of the entry.
        position: usize,
        /// The unknown read.
        unknown: u32,
        /// The accuracy.
        accuracy: f64,
        /// The smallest valid accuracy, `1/L`.
        min: f64,
    },
    /// A planned visit count is not an integer in `[0, 2^32)`.
    #[error("visits {value} of context {context} at position {position} are not an integer from 0 to 2^32 - 1")]
    BadVisits {
        /// Position of the entry.
        position: usize,
        /// The context.
        context: u32,
        /// The value.
        value: f64,
    },
    /// The support of one finite plan on one unknown exceeds [`PlanLimits::max_support`]
    /// (saturating at `usize::MAX`).
    #[error("the readings of unknown {unknown} have {support} support points, at most {limit} are accepted")]
    SupportOverLimit {
        /// The unknown.
        unknown: u32,
        /// Its support size.
        support: usize,
        /// The limit.
        limit: usize,
    },
    /// The support of one finite plan summed over unknowns exceeds
    /// [`PlanLimits::max_total_support`].
    #[error("the readings have {support} support points in all, at most {limit} are accepted")]
    TotalSupportOverLimit {
        /// The total support size.
        support: usize,
        /// The limit.
        limit: usize,
    },
    /// The readings of the messages received so far, pooled on one unknown, exceed
    /// [`PlanLimits::max_pooled_support`] once message `message` is added.
    #[error(
        "with message {message}, the pooled readings of unknown {unknown} have {support} support points, at most {limit} are accepted"
    )]
    PooledSupportOverLimit {
        /// Position, in the slice checked, of the message that crossed the limit.
        message: usize,
        /// The unknown.
        unknown: u32,
        /// Its pooled support size.
        support: usize,
        /// The limit.
        limit: usize,
    },
    /// A Dirichlet message plans more visits in total than [`PlanLimits::max_visits`].
    #[error("{total} planned visits in total, at most {limit} are accepted")]
    VisitsOverLimit {
        /// Total visits (the sum of a mean increment's values).
        total: f64,
        /// The limit.
        limit: u64,
    },
}

impl PlanError {
    /// The variant's name (e.g. `"SupportOverLimit"`), for counting refusals by cause.
    pub fn cause(&self) -> &'static str {
        match self {
            Self::KindNotUsed { .. } => "KindNotUsed",
            Self::FamilyMismatch { .. } => "FamilyMismatch",
            Self::PlanNotCarried { .. } => "PlanNotCarried",
            Self::IndexTooLarge { .. } => "IndexTooLarge",
            Self::TooManyEntries { .. } => "TooManyEntries",
            Self::CoordinateOutOfRange { .. } => "CoordinateOutOfRange",
            Self::UnknownOutOfRange { .. } => "UnknownOutOfRange",
            Self::ContextOutOfRange { .. } => "ContextOutOfRange",
            Self::Unsorted { .. } => "Unsorted",
            Self::RepeatedIndex { .. } => "RepeatedIndex",
            Self::NonFinite { .. } => "NonFinite",
            Self::NegativeCount { .. } => "NegativeCount",
            Self::ImproperIncrement { .. } => "ImproperIncrement",
            Self::AccuracyOutOfRange { .. } => "AccuracyOutOfRange",
            Self::BadVisits { .. } => "BadVisits",
            Self::SupportOverLimit { .. } => "SupportOverLimit",
            Self::TotalSupportOverLimit { .. } => "TotalSupportOverLimit",
            Self::PooledSupportOverLimit { .. } => "PooledSupportOverLimit",
            Self::VisitsOverLimit { .. } => "VisitsOverLimit",
        }
    }
}

/// The wire codec of a family's epistemic channel (see the module docs).
pub trait PlanCodec: Coordinated {
    /// Write `msg` as the entries of one block into `idx` and `val` (cleared first, left
    /// empty on error), and return the block's kind; then
    /// `wire::encode_entries_into(buf, &meta_of_kind, idx, val)` writes the block.
    ///
    /// Decoding the entries of a message that [`Self::check_epistemic`] accepts gives it
    /// back exactly (with `f64` values) when it is in canonical form, finite readings
    /// sorted by unknown and Dirichlet contexts strictly increasing; otherwise it gives
    /// the canonical form, which every gain evaluates to the same bits. With `f32` values every value reads back as
    /// [`crate::wire::Encoding::round_trip`] says.
    ///
    /// Fails with [`PlanError::IndexTooLarge`] for an index past `u16::MAX`, and with
    /// [`PlanError::PlanNotCarried`] for a Gaussian plan.
    fn encode_epistemic(
        &self,
        msg: &Epistemic<Self::Plan>,
        idx: &mut Vec<u16>,
        val: &mut Vec<f64>,
    ) -> Result<BlockKind, PlanError>;

    /// The message carried by a block of `kind` with `entries` (index, value), validated
    /// against the family and `limits` (see the module docs): what this accepts,
    /// [`Self::check_epistemic`] accepts. Never panics; reads and allocates at most a
    /// bounded prefix of `entries`.
    fn decode_epistemic(
        &self,
        kind: BlockKind,
        entries: impl IntoIterator<Item = (u32, f64)>,
        limits: &PlanLimits,
    ) -> Result<Epistemic<Self::Plan>, PlanError>;

    /// [`Self::decode_epistemic`] of a decoded block's kind and entries, after checking
    /// that the block is for this family ([`crate::wire::decode_for`] checks that too,
    /// and the dimension of the block's kind).
    fn decode_block(&self, view: &BlockView<'_>, limits: &PlanLimits) -> Result<Epistemic<Self::Plan>, PlanError> {
        let meta = view.meta();
        if meta.family != self.kind() {
            return Err(PlanError::FamilyMismatch {
                expected: self.kind(),
                got: meta.family,
            });
        }
        self.decode_epistemic(meta.kind, view.iter(), limits)
    }

    /// Check a message built in process by the rules [`Self::decode_epistemic`] applies
    /// on receipt (a plan's entries may come in any order here, as the encoder sorts
    /// them; a mean increment is a [`SparseVec`], sorted by construction).
    fn check_epistemic(&self, msg: &Epistemic<Self::Plan>, limits: &PlanLimits) -> Result<(), PlanError>;

    /// Check that the messages a robot plans with in one round, each already accepted by
    /// [`Self::decode_epistemic`] or [`Self::check_epistemic`], are together cheap to
    /// evaluate: the precondition of [`Coordinated::coordinated_gain`] for received plans.
    /// On [`PlanError::PooledSupportOverLimit`], `received[..message]` passes.
    ///
    /// Only finite classes pool plans (the finite sum of Theorem 1(c)); the default, for
    /// families whose receivers evaluate the mean increment at a cost linear in the
    /// messages, accepts everything.
    fn check_pooled(&self, received: &[&Epistemic<Self::Plan>], limits: &PlanLimits) -> Result<(), PlanError> {
        let _ = (received, limits);
        Ok(())
    }
}

/// `index` as a wire index.
fn wire_index(position: usize, index: u64) -> Result<u16, PlanError> {
    u16::try_from(index).map_err(|_| PlanError::IndexTooLarge { position, index })
}

/// Write a sparse vector's entries (the mean increment of every family).
fn encode_mean(s: &SparseVec, idx: &mut Vec<u16>, val: &mut Vec<f64>) -> Result<BlockKind, PlanError> {
    for (position, (i, v)) in s.iter().enumerate() {
        idx.push(wire_index(position, i as u64)?);
        val.push(v);
    }
    Ok(BlockKind::Anticipated)
}

/// Clear the buffers, run `fill`, and clear them again if it fails.
fn encode_with(
    idx: &mut Vec<u16>,
    val: &mut Vec<f64>,
    fill: impl FnOnce(&mut Vec<u16>, &mut Vec<f64>) -> Result<BlockKind, PlanError>,
) -> Result<BlockKind, PlanError> {
    idx.clear();
    val.clear();
    let r = fill(idx, val);
    if r.is_err() {
        idx.clear();
        val.clear();
    }
    r
}

/// The checks every mean-increment entry gets: range and finiteness.
fn check_mean_entry(position: usize, index: u32, value: f64, dim: usize) -> Result<(), PlanError> {
    if index as usize >= dim {
        return Err(PlanError::CoordinateOutOfRange {
            position,
            index: u64::from(index),
            dim,
        });
    }
    if !value.is_finite() {
        return Err(PlanError::NonFinite { position, value });
    }
    Ok(())
}

/// The order of a decoded entry after `previous`: nondecreasing, and strictly
/// increasing unless `repeats`.
fn check_order(position: usize, index: u32, previous: Option<u32>, repeats: bool) -> Result<(), PlanError> {
    match previous {
        Some(previous) if index < previous => Err(PlanError::Unsorted {
            position,
            index,
            previous,
        }),
        Some(previous) if index == previous && !repeats => Err(PlanError::RepeatedIndex { position, index }),
        _ => Ok(()),
    }
}

/// Decode a mean increment: strictly increasing coordinates below `dim`, finite values.
/// At most `dim + 1` entries are read (the one past `dim` cannot be in range and order).
fn decode_mean(dim: usize, entries: impl IntoIterator<Item = (u32, f64)>) -> Result<SparseVec, PlanError> {
    let mut idx: Vec<u32> = Vec::new();
    let mut val: Vec<f64> = Vec::new();
    for (position, (index, value)) in entries.into_iter().enumerate() {
        check_mean_entry(position, index, value, dim)?;
        check_order(position, index, idx.last().copied(), false)?;
        idx.push(index);
        val.push(value);
    }
    Ok(SparseVec::from_parts(idx, val).expect("indices checked strictly increasing"))
}

/// [`check_mean_entry`] over a sparse vector (its indices are increasing by construction).
fn check_mean(s: &SparseVec, dim: usize) -> Result<(), PlanError> {
    s.indices()
        .iter()
        .zip(s.values())
        .enumerate()
        .try_for_each(|(position, (&i, &v))| check_mean_entry(position, i, v, dim))
}

/// A family's refusal of a mean increment that passed range and finiteness.
fn family_refusal(s: &SparseVec, e: FamilyError) -> PlanError {
    let position = |index: u32| s.indices().binary_search(&index).unwrap_or(0);
    match e {
        FamilyError::NegativeCount { index, value } => PlanError::NegativeCount {
            position: position(index),
            index,
            value,
        },
        FamilyError::IndexOutOfRange { index, dim } => PlanError::CoordinateOutOfRange {
            position: position(index),
            index: u64::from(index),
            dim,
        },
        FamilyError::NonFinite { index, value } => PlanError::NonFinite {
            position: position(index),
            value,
        },
        other => PlanError::ImproperIncrement {
            reason: other.to_string(),
        },
    }
}

mod dirichlet;
mod finite;
mod gaussian;
#[cfg(test)]
mod tests;

pub(super) use finite::pooled_support_within_ceiling;
