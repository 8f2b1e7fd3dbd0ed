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

// ---------------------------------------------------------------- finite classes

impl Finite {
    /// Range and domain of one planned reading at `position`.
    fn check_planned_reading(&self, position: usize, unknown: u32, accuracy: f64) -> Result<(), PlanError> {
        if unknown as usize >= self.unknowns() {
            return Err(PlanError::UnknownOutOfRange {
                position,
                index: u64::from(unknown),
                unknowns: self.unknowns(),
            });
        }
        if !accuracy.is_finite() {
            return Err(PlanError::NonFinite {
                position,
                value: accuracy,
            });
        }
        // The rule of `Finite::check_reading`.
        let min = 1.0 / self.hypotheses() as f64;
        if !(accuracy >= min && accuracy < 1.0) {
            return Err(PlanError::AccuracyOutOfRange {
                position,
                unknown,
                accuracy,
                min,
            });
        }
        Ok(())
    }

    /// Check the support limits on `sorted`, readings sorted by unknown.
    fn check_support(&self, sorted: &[Reading], limits: &PlanLimits) -> Result<(), PlanError> {
        let mut total = 0usize;
        let mut accuracies: Vec<f64> = Vec::new();
        for run in sorted.chunk_by(|a, b| a.unknown == b.unknown) {
            accuracies.clear();
            accuracies.extend(run.iter().map(|r| r.accuracy));
            let support = self.support_size_unknown(&accuracies);
            if support > limits.max_support {
                return Err(PlanError::SupportOverLimit {
                    unknown: run[0].unknown,
                    support,
                    limit: limits.max_support,
                });
            }
            total = total.saturating_add(support);
        }
        if total > limits.max_total_support {
            return Err(PlanError::TotalSupportOverLimit {
                support: total,
                limit: limits.max_total_support,
            });
        }
        Ok(())
    }

    /// The largest pooled support of `given` (all readings of all plans, pooled by
    /// unknown) on the unknowns `plan` reads: what the finite sum enumerates.
    fn pooled_support_read_by(&self, plan: &FinitePlan, given: &[FinitePlan]) -> usize {
        let mut read: Vec<u32> = plan.readings.iter().map(|r| r.unknown).collect();
        read.sort_unstable();
        read.dedup();
        read.iter()
            .map(|&u| {
                let acc: Vec<f64> = given
                    .iter()
                    .flat_map(|g| g.readings.iter())
                    .filter(|r| r.unknown == u)
                    .map(|r| r.accuracy)
                    .collect();
                self.support_size_unknown(&acc)
            })
            .max()
            .unwrap_or(0)
    }
}

/// Whether the pooled support of `given` on the unknowns `plan` reads is within
/// [`SUPPORT_CEILING`] (the receiving side's debug check).
pub(super) fn pooled_support_within_ceiling(family: &Finite, plan: &FinitePlan, given: &[FinitePlan]) -> bool {
    family.pooled_support_read_by(plan, given) <= SUPPORT_CEILING
}

/// The readings of `plan`, sorted by unknown (stable), borrowed when already so.
fn sorted_readings(plan: &FinitePlan) -> std::borrow::Cow<'_, [Reading]> {
    if plan.readings.is_sorted_by_key(|r| r.unknown) {
        std::borrow::Cow::Borrowed(&plan.readings)
    } else {
        let mut r = plan.readings.clone();
        r.sort_by_key(|r| r.unknown);
        std::borrow::Cow::Owned(r)
    }
}

impl PlanCodec for Finite {
    /// `Mean` as [`BlockKind::Anticipated`]; `Plan` as [`BlockKind::PlannedReadings`],
    /// one (unknown, accuracy) entry per reading, sorted by unknown (stable).
    fn encode_epistemic(
        &self,
        msg: &Epistemic<FinitePlan>,
        idx: &mut Vec<u16>,
        val: &mut Vec<f64>,
    ) -> Result<BlockKind, PlanError> {
        encode_with(idx, val, |idx, val| match msg {
            Epistemic::Mean(s) => encode_mean(s, idx, val),
            Epistemic::Plan(p) => {
                for (position, r) in sorted_readings(p).iter().enumerate() {
                    idx.push(wire_index(position, u64::from(r.unknown))?);
                    val.push(r.accuracy);
                }
                Ok(BlockKind::PlannedReadings)
            }
        })
    }

    /// `Anticipated`: a mean increment, coordinates strictly increasing below
    /// [`ConjugateFamily::dim`], values finite. `PlannedReadings`: at most
    /// [`PlanLimits::max_entries`] readings, unknowns nondecreasing and below
    /// [`Finite::unknowns`], accuracies in `[1/L, 1)`, support within
    /// [`PlanLimits::max_support`] per unknown and [`PlanLimits::max_total_support`] in all.
    fn decode_epistemic(
        &self,
        kind: BlockKind,
        entries: impl IntoIterator<Item = (u32, f64)>,
        limits: &PlanLimits,
    ) -> Result<Epistemic<FinitePlan>, PlanError> {
        match kind {
            BlockKind::Anticipated => decode_mean(self.dim(), entries).map(Epistemic::Mean),
            BlockKind::PlannedReadings => {
                let mut readings: Vec<Reading> = Vec::new();
                for (position, (unknown, accuracy)) in entries.into_iter().enumerate() {
                    if position >= limits.max_entries {
                        return Err(PlanError::TooManyEntries {
                            count: position + 1,
                            max: limits.max_entries,
                        });
                    }
                    self.check_planned_reading(position, unknown, accuracy)?;
                    check_order(position, unknown, readings.last().map(|r| r.unknown), true)?;
                    readings.push(Reading::new(unknown, accuracy));
                }
                self.check_support(&readings, limits)?;
                Ok(Epistemic::Plan(FinitePlan::new(readings)))
            }
            _ => Err(PlanError::KindNotUsed {
                family: FamilyKind::Finite,
                kind,
            }),
        }
    }

    fn check_epistemic(&self, msg: &Epistemic<FinitePlan>, limits: &PlanLimits) -> Result<(), PlanError> {
        match msg {
            Epistemic::Mean(s) => check_mean(s, self.dim()),
            Epistemic::Plan(p) => {
                if p.readings.len() > limits.max_entries {
                    return Err(PlanError::TooManyEntries {
                        count: p.readings.len(),
                        max: limits.max_entries,
                    });
                }
                for (position, r) in p.readings.iter().enumerate() {
                    self.check_planned_reading(position, r.unknown, r.accuracy)?;
                }
                self.check_support(&sorted_readings(p), limits)
            }
        }
    }

    /// Pool the readings of the plans in `received` by unknown, message after message,
    /// as the finite sum does, and refuse at the first message after which an unknown's
    /// pooled support exceeds [`PlanLimits::max_pooled_support`]. Mean increments pool
    /// nothing (they are added to the belief the sum is taken under).
    fn check_pooled(&self, received: &[&Epistemic<FinitePlan>], limits: &PlanLimits) -> Result<(), PlanError> {
        let mut pooled: std::collections::BTreeMap<u32, Vec<f64>> = std::collections::BTreeMap::new();
        for (message, msg) in received.iter().enumerate() {
            let Epistemic::Plan(p) = msg else { continue };
            let mut touched: Vec<u32> = Vec::with_capacity(p.readings.len());
            for r in &p.readings {
                pooled.entry(r.unknown).or_default().push(r.accuracy);
                touched.push(r.unknown);
            }
            touched.sort_unstable();
            touched.dedup();
            for unknown in touched {
                let support = self.support_size_unknown(&pooled[&unknown]);
                if support > limits.max_pooled_support {
                    return Err(PlanError::PooledSupportOverLimit {
                        message,
                        unknown,
                        support,
                        limit: limits.max_pooled_support,
                    });
                }
            }
        }
        Ok(())
    }
}

// ---------------------------------------------------------------- Dirichlet counts

impl Dirichlet {
    /// Nonnegative counts and total mass within [`PlanLimits::max_visits`] (range and
    /// finiteness already checked).
    fn check_mean_counts(&self, s: &SparseVec, limits: &PlanLimits) -> Result<(), PlanError> {
        self.check_increment(s).map_err(|e| family_refusal(s, e))?;
        let total: f64 = s.values().iter().sum();
        if total > limits.max_visits as f64 {
            return Err(PlanError::VisitsOverLimit {
                total,
                limit: limits.max_visits,
            });
        }
        Ok(())
    }

    /// The total of the visits against [`PlanLimits::max_visits`].
    fn check_visit_total(total: u64, limits: &PlanLimits) -> Result<(), PlanError> {
        if total > limits.max_visits {
            return Err(PlanError::VisitsOverLimit {
                total: total as f64,
                limit: limits.max_visits,
            });
        }
        Ok(())
    }
}

impl PlanCodec for Dirichlet {
    /// `Mean` as [`BlockKind::Anticipated`]; `Plan` as [`BlockKind::PlannedVisits`], one
    /// (context, visits) entry per context in increasing order, repeated contexts merged
    /// (their visits added, as every gain adds them), contexts with zero visits kept.
    fn encode_epistemic(
        &self,
        msg: &Epistemic<DirichletPlan>,
        idx: &mut Vec<u16>,
        val: &mut Vec<f64>,
    ) -> Result<BlockKind, PlanError> {
        encode_with(idx, val, |idx, val| match msg {
            Epistemic::Mean(s) => encode_mean(s, idx, val),
            Epistemic::Plan(p) => {
                let mut push = |position: usize, j: usize, n: u64| -> Result<(), PlanError> {
                    idx.push(wire_index(position, j as u64)?);
                    val.push(n as f64);
                    Ok(())
                };
                if p.visits.is_sorted_by(|a, b| a.0 < b.0) {
                    for (position, &(j, n)) in p.visits.iter().enumerate() {
                        push(position, j, u64::from(n))?;
                    }
                } else {
                    let mut merged: Vec<(usize, u64)> = p.visits.iter().map(|&(j, n)| (j, u64::from(n))).collect();
                    merged.sort_by_key(|e| e.0);
                    merged.dedup_by(|later, kept| {
                        let same = later.0 == kept.0;
                        if same {
                            kept.1 += later.1;
                        }
                        same
                    });
                    for (position, &(j, n)) in merged.iter().enumerate() {
                        push(position, j, n)?;
                    }
                }
                Ok(BlockKind::PlannedVisits)
            }
        })
    }

    /// `Anticipated`: a mean increment, coordinates strictly increasing below
    /// [`ConjugateFamily::dim`], counts finite and nonnegative, summing to at most
    /// [`PlanLimits::max_visits`]. `PlannedVisits`: at most [`PlanLimits::max_entries`]
    /// entries, contexts strictly increasing (so at most one entry per context) and below
    /// [`Dirichlet::contexts`], visits integers in `[0, 2^32)` totalling at most
    /// [`PlanLimits::max_visits`].
    fn decode_epistemic(
        &self,
        kind: BlockKind,
        entries: impl IntoIterator<Item = (u32, f64)>,
        limits: &PlanLimits,
    ) -> Result<Epistemic<DirichletPlan>, PlanError> {
        match kind {
            BlockKind::Anticipated => {
                let s = decode_mean(self.dim(), entries)?;
                self.check_mean_counts(&s, limits)?;
                Ok(Epistemic::Mean(s))
            }
            BlockKind::PlannedVisits => {
                let mut visits: Vec<(usize, u32)> = Vec::new();
                let mut total = 0u64;
                let mut previous = None;
                for (position, (context, value)) in entries.into_iter().enumerate() {
                    if position >= limits.max_entries {
                        return Err(PlanError::TooManyEntries {
                            count: position + 1,
                            max: limits.max_entries,
                        });
                    }
                    if context as usize >= self.contexts() {
                        return Err(PlanError::ContextOutOfRange {
                            position,
                            index: u64::from(context),
                            contexts: self.contexts(),
                        });
                    }
                    check_order(position, context, previous, false)?;
                    previous = Some(context);
                    if !value.is_finite() {
                        return Err(PlanError::NonFinite { position, value });
                    }
                    if !(value >= 0.0 && value <= f64::from(u32::MAX) && value.trunc() == value) {
                        return Err(PlanError::BadVisits {
                            position,
                            context,
                            value,
                        });
                    }
                    // An integer in [0, 2^32): exact as u32; the total of at most
                    // `max_entries` such values fits a u64 for any max_entries < 2^32.
                    let n = value as u32;
                    total = total.saturating_add(u64::from(n));
                    visits.push((context as usize, n));
                }
                Self::check_visit_total(total, limits)?;
                Ok(Epistemic::Plan(DirichletPlan { visits }))
            }
            _ => Err(PlanError::KindNotUsed {
                family: FamilyKind::Dirichlet,
                kind,
            }),
        }
    }

    /// As on receipt, except that a plan's contexts may come in any order and repeat
    /// (the encoder merges them); `max_entries` bounds the entries as given.
    fn check_epistemic(&self, msg: &Epistemic<DirichletPlan>, limits: &PlanLimits) -> Result<(), PlanError> {
        match msg {
            Epistemic::Mean(s) => {
                check_mean(s, self.dim())?;
                self.check_mean_counts(s, limits)
            }
            Epistemic::Plan(p) => {
                if p.visits.len() > limits.max_entries {
                    return Err(PlanError::TooManyEntries {
                        count: p.visits.len(),
                        max: limits.max_entries,
                    });
                }
                let mut total = 0u64;
                for (position, &(j, n)) in p.visits.iter().enumerate() {
                    if j >= self.contexts() {
                        return Err(PlanError::ContextOutOfRange {
                            position,
                            index: j as u64,
                            contexts: self.contexts(),
                        });
                    }
                    total = total.saturating_add(u64::from(n));
                }
                Self::check_visit_total(total, limits)
            }
        }
    }
}

// ---------------------------------------------------------------- Gaussian weights

impl PlanCodec for Gaussian {
    /// `Mean` as [`BlockKind::Anticipated`]; a plan is refused
    /// ([`PlanError::PlanNotCarried`]): Gaussian robots send the mean increment
    /// (exact, Theorem 1(a)).
    fn encode_epistemic(
        &self,
        msg: &Epistemic<crate::family::GaussianPlan>,
        idx: &mut Vec<u16>,
        val: &mut Vec<f64>,
    ) -> Result<BlockKind, PlanError> {
        encode_with(idx, val, |idx, val| match msg {
            Epistemic::Mean(s) => encode_mean(s, idx, val),
            Epistemic::Plan(_) => Err(PlanError::PlanNotCarried {
                family: FamilyKind::Gaussian,
            }),
        })
    }

    /// `Anticipated` only: a mean increment, coordinates strictly increasing below
    /// [`ConjugateFamily::dim`] (so at most `dim` entries), values finite, and the
    /// precision block positive semidefinite as [`ConjugateFamily::check_increment`]
    /// requires of a realized increment.
    fn decode_epistemic(
        &self,
        kind: BlockKind,
        entries: impl IntoIterator<Item = (u32, f64)>,
        _limits: &PlanLimits,
    ) -> Result<Epistemic<crate::family::GaussianPlan>, PlanError> {
        match kind {
            BlockKind::Anticipated => {
                let s = decode_mean(self.dim(), entries)?;
                self.check_increment(&s).map_err(|e| family_refusal(&s, e))?;
                Ok(Epistemic::Mean(s))
            }
            _ => Err(PlanError::KindNotUsed {
                family: FamilyKind::Gaussian,
                kind,
            }),
        }
    }

    /// A mean increment as on receipt; a plan is refused as the encoder refuses it.
    fn check_epistemic(
        &self,
        msg: &Epistemic<crate::family::GaussianPlan>,
        _limits: &PlanLimits,
    ) -> Result<(), PlanError> {
        match msg {
            Epistemic::Mean(s) => {
                check_mean(s, self.dim())?;
                self.check_increment(s).map_err(|e| family_refusal(s, e))
            }
            Epistemic::Plan(_) => Err(PlanError::PlanNotCarried {
                family: FamilyKind::Gaussian,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::family::GaussianPlan;
    use crate::plan::EpistemicMode;
    use crate::wire::{self, BlockMeta, Encoding, Schema};

    fn limits() -> PlanLimits {
        PlanLimits::default()
    }

    /// Encode, write the block with `encoding`, decode it for the family's schema, and
    /// decode the message.
    fn through_wire<F: PlanCodec>(
        family: &F,
        schema: &Schema,
        msg: &Epistemic<F::Plan>,
        encoding: Encoding,
    ) -> Result<Epistemic<F::Plan>, PlanError> {
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        let kind = family.encode_epistemic(msg, &mut idx, &mut val)?;
        let meta = BlockMeta {
            family: family.kind(),
            kind,
            encoding,
            sender: 1,
            round: 2,
            dim: schema.dim_for(kind),
        };
        let mut buf = vec![0; wire::block_len(idx.len(), encoding)];
        wire::encode_entries_into(&mut buf, &meta, &idx, &val).expect("the block encodes");
        let view = wire::decode_for(&buf, schema).expect("the block decodes");
        family.decode_block(&view, &limits())
    }

    /// Decode the entries `encode_epistemic` writes, without the wire (values exact).
    fn direct<F: PlanCodec>(family: &F, msg: &Epistemic<F::Plan>) -> Result<Epistemic<F::Plan>, PlanError> {
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        let kind = family.encode_epistemic(msg, &mut idx, &mut val)?;
        family.decode_epistemic(
            kind,
            idx.iter().map(|&i| u32::from(i)).zip(val.iter().copied()),
            &limits(),
        )
    }

    fn finite_schema(f: &Finite) -> Schema {
        Schema {
            family: FamilyKind::Finite,
            param_dim: f.dim() as u32,
            contexts: 0,
            unknowns: f.unknowns() as u32,
            resources: 4,
            team: 4,
        }
    }

    fn dirichlet_schema(d: &Dirichlet) -> Schema {
        Schema {
            family: FamilyKind::Dirichlet,
            param_dim: d.dim() as u32,
            contexts: d.contexts() as u32,
            unknowns: 0,
            resources: 4,
            team: 4,
        }
    }

    fn readings(pairs: &[(u32, f64)]) -> Epistemic<FinitePlan> {
        Epistemic::Plan(FinitePlan::new(
            pairs.iter().map(|&(u, a)| Reading::new(u, a)).collect(),
        ))
    }

    fn visits(pairs: &[(usize, u32)]) -> Epistemic<DirichletPlan> {
        Epistemic::Plan(DirichletPlan { visits: pairs.to_vec() })
    }

    #[test]
    fn finite_messages_round_trip() {
        let f = Finite::new(5, 3).unwrap();
        let schema = finite_schema(&f);
        let plan = readings(&[(0, 0.9), (2, 0.7), (2, 0.7), (2, 0.55), (4, 1.0 / 3.0), (4, 1.0 - 1e-9)]);
        let mean = Epistemic::Mean(SparseVec::from_parts(vec![0, 3, 9], vec![-0.25, 1e-300, 7.5]).unwrap());
        for msg in [&plan, &mean, &Epistemic::Plan(FinitePlan::default())] {
            assert_eq!(direct(&f, msg).as_ref(), Ok(msg));
            assert_eq!(through_wire(&f, &schema, msg, Encoding::F64).as_ref(), Ok(msg));
        }
        // f32: every value reads back rounded to nearest.
        let f32_plan = readings(&[(0, 0.9), (2, 0.7), (2, 0.7), (2, 0.55), (4, 1.0 / 3.0)]);
        let Epistemic::Plan(p) = through_wire(&f, &schema, &f32_plan, Encoding::F32).unwrap() else {
            panic!("a plan")
        };
        let Epistemic::Plan(sent) = &f32_plan else {
            unreachable!()
        };
        for (got, sent) in p.readings.iter().zip(&sent.readings) {
            assert_eq!(got.unknown, sent.unknown);
            assert_eq!(got.accuracy, Encoding::F32.round_trip(sent.accuracy));
        }
        let Epistemic::Mean(m) = through_wire(&f, &schema, &mean, Encoding::F32).unwrap() else {
            panic!("a mean")
        };
        assert_eq!(m.values(), &[-0.25, 0.0, 7.5]);
    }

    #[test]
    fn finite_readings_are_sent_sorted_by_unknown_with_the_same_gains() {
        let f = Finite::binary(3).unwrap();
        let plan = FinitePlan::new(vec![
            Reading::new(2, 0.8),
            Reading::new(0, 0.9),
            Reading::new(2, 0.6),
            Reading::new(0, 0.7),
        ]);
        let Ok(Epistemic::Plan(got)) = direct(&f, &Epistemic::Plan(plan.clone())) else {
            panic!("a plan")
        };
        let order: Vec<(u32, f64)> = got.readings.iter().map(|r| (r.unknown, r.accuracy)).collect();
        assert_eq!(order, vec![(0, 0.9), (0, 0.7), (2, 0.8), (2, 0.6)]);
        let eta = [0.3, -1.0, 0.7];
        let own = FinitePlan::new(vec![Reading::new(2, 0.75), Reading::new(0, 0.65)]);
        let g = |p: &FinitePlan| f.conditional_gain(&eta, &own, std::slice::from_ref(p));
        assert_eq!(g(&got).to_bits(), g(&plan).to_bits());
        assert_eq!(f.mean_increment(&eta, &got), f.mean_increment(&eta, &plan));
    }

    #[test]
    fn dirichlet_messages_round_trip() {
        let d = Dirichlet::new(vec![2, 3, 4, 2]).unwrap();
        let schema = dirichlet_schema(&d);
        let plan = visits(&[(0, 1), (1, 0), (3, 40_000)]);
        let mean = Epistemic::Mean(SparseVec::from_parts(vec![2, 3, 4], vec![0.5, 0.25, 0.25]).unwrap());
        for msg in [&plan, &mean, &visits(&[])] {
            assert_eq!(direct(&d, msg).as_ref(), Ok(msg));
            for enc in [Encoding::F64, Encoding::F32] {
                // Every value here is exact in f32.
                assert_eq!(through_wire(&d, &schema, msg, enc).as_ref(), Ok(msg));
            }
        }
        // Repeated contexts are merged, in context order, with the same gains.
        let messy = DirichletPlan {
            visits: vec![(3, 2), (0, 1), (3, 5)],
        };
        let got = direct(&d, &Epistemic::Plan(messy.clone())).unwrap();
        assert_eq!(got, visits(&[(0, 1), (3, 7)]));
        let Epistemic::Plan(got) = got else { unreachable!() };
        let eta = d.prior(0.7);
        let own = DirichletPlan::single(3, 2);
        assert_eq!(
            d.conditional_gain(&eta, &own, std::slice::from_ref(&got)).to_bits(),
            d.conditional_gain(&eta, &own, std::slice::from_ref(&messy)).to_bits()
        );
        assert_eq!(d.mean_increment(&eta, &got), d.mean_increment(&eta, &messy));
    }

    #[test]
    fn gaussian_messages_round_trip() {
        let g = Gaussian::new(3, 0.5).unwrap();
        let schema = Schema {
            family: FamilyKind::Gaussian,
            param_dim: g.dim() as u32,
            contexts: 0,
            unknowns: 0,
            resources: 4,
            team: 4,
        };
        let eta = g.prior_isotropic(1.0);
        let plan = GaussianPlan::new(vec![vec![1.0, 0.5, -0.25], vec![0.0, 1.0, 0.5]]);
        let msg = g.epistemic_message(&eta, &plan, EpistemicMode::Exact);
        assert!(matches!(msg, Epistemic::Mean(_)));
        assert_eq!(direct(&g, &msg).as_ref(), Ok(&msg));
        assert_eq!(through_wire(&g, &schema, &msg, Encoding::F64).as_ref(), Ok(&msg));
        let (mut idx, mut val) = (vec![7], vec![1.0]);
        assert_eq!(
            g.encode_epistemic(&Epistemic::Plan(plan), &mut idx, &mut val),
            Err(PlanError::PlanNotCarried {
                family: FamilyKind::Gaussian
            })
        );
        assert!(idx.is_empty() && val.is_empty(), "buffers are left empty on error");
    }

    /// The cause of decoding `entries` as a block of `kind`.
    fn cause<F: PlanCodec>(family: &F, kind: BlockKind, entries: &[(u32, f64)], limits: &PlanLimits) -> &'static str {
        match family.decode_epistemic(kind, entries.iter().copied(), limits) {
            Ok(m) => panic!("{kind:?} {entries:?} accepted as {m:?}"),
            Err(e) => {
                assert!(!e.to_string().is_empty());
                e.cause()
            }
        }
    }

    #[test]
    fn finite_refusals_name_their_cause() {
        let f = Finite::binary(4).unwrap();
        let l = limits();
        let r = BlockKind::PlannedReadings;
        assert_eq!(cause(&f, BlockKind::PlannedVisits, &[], &l), "KindNotUsed");
        assert_eq!(cause(&f, BlockKind::Realized, &[], &l), "KindNotUsed");
        assert_eq!(cause(&f, r, &[(4, 0.9)], &l), "UnknownOutOfRange");
        assert_eq!(cause(&f, r, &[(2, 0.9), (1, 0.9)], &l), "Unsorted");
        assert_eq!(cause(&f, r, &[(1, f64::NAN)], &l), "NonFinite");
        assert_eq!(cause(&f, r, &[(1, f64::INFINITY)], &l), "NonFinite");
        for bad in [1.0, 0.4999, 0.0, -0.9, 1.5] {
            assert_eq!(cause(&f, r, &[(1, bad)], &l), "AccuracyOutOfRange", "{bad}");
        }
        let small = PlanLimits { max_entries: 3, ..l };
        assert_eq!(cause(&f, r, &[(0, 0.9); 4], &small), "TooManyEntries");
        assert!(f.decode_epistemic(r, [(0, 0.9); 3], &small).is_ok());
        let a = BlockKind::Anticipated;
        assert_eq!(cause(&f, a, &[(4, 1.0)], &l), "CoordinateOutOfRange");
        assert_eq!(cause(&f, a, &[(1, 1.0), (1, 2.0)], &l), "RepeatedIndex");
        assert_eq!(cause(&f, a, &[(2, 1.0), (1, 2.0)], &l), "Unsorted");
        assert_eq!(cause(&f, a, &[(1, f64::NEG_INFINITY)], &l), "NonFinite");
        // Support: 3 distinct accuracies on one binary unknown are 8 points.
        let three = [(1, 0.6), (1, 0.7), (1, 0.8)];
        let tight = PlanLimits { max_support: 7, ..l };
        assert_eq!(cause(&f, r, &three, &tight), "SupportOverLimit");
        assert!(
            f.decode_epistemic(r, three, &PlanLimits { max_support: 8, ..l })
                .is_ok()
        );
        // The common accuracy of Theorem 1(c): m + 1 points.
        assert!(f.decode_epistemic(r, [(1, 0.8); 6], &tight).is_ok());
        assert_eq!(cause(&f, r, &[(1, 0.8); 7], &tight), "SupportOverLimit");
        // Uninformative readings add no point.
        assert!(
            f.decode_epistemic(r, [(1, 0.5); 20], &PlanLimits { max_support: 1, ..l })
                .is_ok()
        );
        let total = PlanLimits {
            max_total_support: 5,
            ..l
        };
        assert_eq!(
            cause(&f, r, &[(0, 0.9), (1, 0.9), (2, 0.9)], &total),
            "TotalSupportOverLimit"
        );
        assert!(f.decode_epistemic(r, [(0, 0.9), (0, 0.9)], &total).is_ok());
    }

    #[test]
    fn accuracies_follow_the_family_rule() {
        let f = Finite::new(1, 4).unwrap();
        let r = BlockKind::PlannedReadings;
        for ok in [0.25, 0.3, MAX_ACCURACY_F64, 1.0 - f64::EPSILON / 2.0] {
            assert!(f.decode_epistemic(r, [(0, ok)], &limits()).is_ok(), "{ok}");
            assert!(f.check_reading(&Reading::new(0, ok)).is_ok());
        }
        for bad in [0.2499, 1.0] {
            assert_eq!(cause(&f, r, &[(0, bad)], &limits()), "AccuracyOutOfRange");
            assert!(f.check_reading(&Reading::new(0, bad)).is_err());
        }
    }

    const MAX_ACCURACY_F64: f64 = crate::family::MAX_ACCURACY;

    /// 40 distinct accuracies on one rock: a 432-byte block whose exact sum would take
    /// `2^40` evaluations is refused by its support, before any is made.
    #[test]
    fn forged_plan_of_forty_distinct_accuracies_is_refused() {
        let f = Finite::binary(8).unwrap();
        let entries: Vec<(u32, f64)> = (0..40).map(|k| (3, 0.6 + 0.009 * f64::from(k))).collect();
        let idx: Vec<u16> = entries.iter().map(|e| e.0 as u16).collect();
        let val: Vec<f64> = entries.iter().map(|e| e.1).collect();
        let meta = BlockMeta {
            family: FamilyKind::Finite,
            kind: BlockKind::PlannedReadings,
            encoding: Encoding::F64,
            sender: 1,
            round: 0,
            dim: 8,
        };
        let mut buf = vec![0; wire::block_len(40, Encoding::F64)];
        assert_eq!(wire::encode_entries_into(&mut buf, &meta, &idx, &val), Ok(432));
        let view = wire::decode_for(&buf, &finite_schema(&f)).expect("the wire accepts it");
        assert_eq!(
            f.decode_block(&view, &limits()),
            Err(PlanError::SupportOverLimit {
                unknown: 3,
                support: 1 << 40,
                limit: 1 << 12
            })
        );
        let forged = readings(&entries);
        assert_eq!(
            f.check_epistemic(&forged, &limits()).unwrap_err().cause(),
            "SupportOverLimit"
        );
        // Twelve distinct accuracies are the most the default admits on one binary unknown.
        assert!(
            f.decode_epistemic(BlockKind::PlannedReadings, entries[..12].iter().copied(), &limits())
                .is_ok()
        );
        assert!(
            f.decode_epistemic(BlockKind::PlannedReadings, entries[..13].iter().copied(), &limits())
                .is_err()
        );
    }

    #[test]
    fn pooled_support_is_bounded_across_messages() {
        let f = Finite::binary(2).unwrap();
        let l = limits();
        // Each message: 8 distinct accuracies on unknown 1 (2^8 points), admitted alone.
        let msg = |offset: f64| readings(&(0..8).map(|k| (1, offset + 0.01 * f64::from(k))).collect::<Vec<_>>());
        let (a, b, c) = (msg(0.6), msg(0.605), msg(0.6));
        for m in [&a, &b] {
            assert!(f.check_epistemic(m, &l).is_ok());
        }
        // a and b pool to 2^16 points; a and c share accuracies, 3^8 points.
        assert_eq!(
            f.check_pooled(&[&a, &b], &l),
            Err(PlanError::PooledSupportOverLimit {
                message: 1,
                unknown: 1,
                support: 1 << 16,
                limit: 1 << 14
            })
        );
        assert!(f.check_pooled(&[&a, &c], &l).is_ok());
        let mean = Epistemic::Mean(SparseVec::from_pairs(vec![(0, 1.0)]));
        assert!(f.check_pooled(&[&mean, &a, &mean], &l).is_ok());
        // RockSample, five rovers on one rock: four teammates' two readings each.
        let rs: Vec<Epistemic<FinitePlan>> = (0..4)
            .map(|k| readings(&[(0, 0.9 - 0.01 * f64::from(k)), (0, 0.8 - 0.01 * f64::from(k))]))
            .collect();
        let refs: Vec<&Epistemic<FinitePlan>> = rs.iter().collect();
        assert!(f.check_pooled(&refs, &l).is_ok());
        let d = Dirichlet::uniform(2, 2).unwrap();
        let v = visits(&[(0, 3)]);
        assert!(d.check_pooled(&[&v, &v], &l).is_ok());
    }

    #[test]
    fn dirichlet_refusals_name_their_cause() {
        let d = Dirichlet::new(vec![2, 3]).unwrap();
        let l = limits();
        let v = BlockKind::PlannedVisits;
        assert_eq!(cause(&d, BlockKind::PlannedReadings, &[], &l), "KindNotUsed");
        assert_eq!(cause(&d, BlockKind::Snapshot, &[], &l), "KindNotUsed");
        assert_eq!(cause(&d, v, &[(2, 1.0)], &l), "ContextOutOfRange");
        assert_eq!(cause(&d, v, &[(1, 1.0), (0, 1.0)], &l), "Unsorted");
        assert_eq!(cause(&d, v, &[(1, 1.0), (1, 1.0)], &l), "RepeatedIndex");
        assert_eq!(cause(&d, v, &[(1, f64::NAN)], &l), "NonFinite");
        for bad in [-1.0, 0.5, 4_294_967_296.0, 1e300] {
            assert_eq!(cause(&d, v, &[(1, bad)], &l), "BadVisits", "{bad}");
        }
        let small = PlanLimits { max_visits: 10, ..l };
        assert_eq!(cause(&d, v, &[(0, 6.0), (1, 5.0)], &small), "VisitsOverLimit");
        assert!(d.decode_epistemic(v, [(0, 5.0), (1, 5.0)], &small).is_ok());
        assert_eq!(
            cause(&d, v, &[(0, 4_294_967_295.0), (1, 4_294_967_295.0)], &l),
            "VisitsOverLimit"
        );
        assert_eq!(
            cause(&d, v, &[(0, 1.0), (1, 1.0)], &PlanLimits { max_entries: 1, ..l }),
            "TooManyEntries"
        );
        let a = BlockKind::Anticipated;
        assert_eq!(cause(&d, a, &[(5, 1.0)], &l), "CoordinateOutOfRange");
        assert_eq!(cause(&d, a, &[(1, 0.5), (3, -0.25)], &l), "NegativeCount");
        assert_eq!(cause(&d, a, &[(1, f64::INFINITY)], &l), "NonFinite");
        assert_eq!(cause(&d, a, &[(0, 6.0), (4, 5.0)], &small), "VisitsOverLimit");
        assert_eq!(
            d.decode_epistemic(a, [(1, 0.5), (3, -0.25)], &l),
            Err(PlanError::NegativeCount {
                position: 1,
                index: 3,
                value: -0.25
            })
        );
        // In process: any order, repeats merged, the same bounds.
        let repeats = visits(&[(1, 6), (0, 2), (1, 3)]);
        assert_eq!(
            d.check_epistemic(&repeats, &small).unwrap_err().cause(),
            "VisitsOverLimit"
        );
        assert!(d.check_epistemic(&repeats, &l).is_ok());
        assert_eq!(
            d.check_epistemic(&visits(&[(2, 1)]), &l).unwrap_err().cause(),
            "ContextOutOfRange"
        );
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        let far = visits(&[(70_000, 1)]);
        assert_eq!(
            d.encode_epistemic(&far, &mut idx, &mut val).unwrap_err().cause(),
            "IndexTooLarge"
        );
    }

    #[test]
    fn gaussian_refusals_name_their_cause() {
        let g = Gaussian::new(2, 1.0).unwrap();
        let l = limits();
        let a = BlockKind::Anticipated;
        for kind in [BlockKind::PlannedVisits, BlockKind::PlannedReadings, BlockKind::Request] {
            assert_eq!(cause(&g, kind, &[], &l), "KindNotUsed");
        }
        assert_eq!(cause(&g, a, &[(5, 1.0)], &l), "CoordinateOutOfRange");
        assert_eq!(cause(&g, a, &[(0, f64::NAN)], &l), "NonFinite");
        // Precision block (Λ_00, Λ_01, Λ_11) at 2, 3, 4: a negative diagonal.
        assert_eq!(cause(&g, a, &[(2, -1.0)], &l), "ImproperIncrement");
        assert!(
            g.decode_epistemic(a, [(0, 3.0), (2, 1.0), (3, 0.5), (4, 1.0)], &l)
                .is_ok()
        );
        let plan = Epistemic::Plan(GaussianPlan::new(vec![vec![1.0, 0.0]]));
        assert_eq!(g.check_epistemic(&plan, &l).unwrap_err().cause(), "PlanNotCarried");
        // A block for another family.
        let meta = BlockMeta {
            family: FamilyKind::Finite,
            kind: BlockKind::Anticipated,
            encoding: Encoding::F64,
            sender: 0,
            round: 0,
            dim: 5,
        };
        let buf = wire::encode(&meta, &SparseVec::from_pairs(vec![(2, 1.0)])).unwrap();
        let view = wire::decode(&buf).unwrap();
        assert_eq!(
            g.decode_block(&view, &l),
            Err(PlanError::FamilyMismatch {
                expected: FamilyKind::Gaussian,
                got: FamilyKind::Finite
            })
        );
        assert!(Finite::new(5, 2).unwrap().decode_block(&view, &l).is_ok());
    }

    #[test]
    fn in_process_finite_plans_are_checked_as_on_receipt() {
        let f = Finite::binary(2).unwrap();
        let l = limits();
        assert!(f.check_epistemic(&readings(&[(1, 0.9), (0, 0.8)]), &l).is_ok());
        assert_eq!(
            f.check_epistemic(&readings(&[(2, 0.9)]), &l).unwrap_err().cause(),
            "UnknownOutOfRange"
        );
        assert_eq!(
            f.check_epistemic(&readings(&[(0, 0.2)]), &l).unwrap_err().cause(),
            "AccuracyOutOfRange"
        );
        let many = readings(&vec![(0, 0.9); 1025]);
        assert_eq!(f.check_epistemic(&many, &l).unwrap_err().cause(), "TooManyEntries");
        let nan = Epistemic::Mean(SparseVec::from_pairs(vec![(1, f64::NAN)]));
        assert_eq!(f.check_epistemic(&nan, &l).unwrap_err().cause(), "NonFinite");
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        let far = readings(&[(70_000, 0.9)]);
        assert_eq!(
            f.encode_epistemic(&far, &mut idx, &mut val),
            Err(PlanError::IndexTooLarge {
                position: 0,
                index: 70_000
            })
        );
        let far = Epistemic::Mean(SparseVec::from_pairs(vec![(1, 1.0), (65_536, 1.0)]));
        assert_eq!(
            f.encode_epistemic(&far, &mut idx, &mut val),
            Err(PlanError::IndexTooLarge {
                position: 1,
                index: 65_536
            })
        );
    }

    /// The receiving side refuses, in debug builds, to start an exact sum over a pool
    /// past the ceiling.
    #[test]
    #[cfg(debug_assertions)]
    #[should_panic(expected = "check_pooled")]
    fn the_receiving_side_asserts_the_ceiling() {
        let f = Finite::binary(1).unwrap();
        let forged = readings(&(0..21).map(|k| (0, 0.6 + 0.01 * f64::from(k))).collect::<Vec<_>>());
        let own = FinitePlan::repeated(0, 0.9, 1);
        let eta = f.prior_uniform();
        f.coordinated_gain(&eta, &eta, &own, &[&forged], EpistemicMode::Exact);
    }

    #[test]
    fn the_receiving_side_admits_what_the_limits_admit() {
        let f = Finite::binary(1).unwrap();
        let eta = f.prior_uniform();
        let msg = |o: f64| readings(&(0..7).map(|k| (0, o + 0.01 * f64::from(k))).collect::<Vec<_>>());
        let (a, b) = (msg(0.6), msg(0.605));
        assert!(f.check_pooled(&[&a, &b], &limits()).is_ok());
        let own = FinitePlan::repeated(0, 0.9, 1);
        let g = f.coordinated_gain(&eta, &eta, &own, &[&a, &b], EpistemicMode::Exact);
        assert!(g.is_finite() && g > 0.0);
        // Plans not read by the candidate do not count toward its check.
        let other = Finite::binary(2).unwrap();
        let eta2 = other.prior_uniform();
        let big = readings(&(0..21).map(|k| (1, 0.6 + 0.01 * f64::from(k))).collect::<Vec<_>>());
        let g = other.coordinated_gain(&eta2, &eta2, &own, &[&big], EpistemicMode::Exact);
        assert!(g.is_finite());
    }

    #[test]
    fn causes_are_variant_names() {
        let e = PlanError::SupportOverLimit {
            unknown: 1,
            support: 9,
            limit: 8,
        };
        assert_eq!(e.cause(), "SupportOverLimit");
        assert!(format!("{e:?}").starts_with(e.cause()));
        let e = PlanError::KindNotUsed {
            family: FamilyKind::Gaussian,
            kind: BlockKind::PlannedVisits,
        };
        assert!(format!("{e:?}").starts_with(e.cause()));
        assert_eq!(
            e.to_string(),
            "a PlannedVisits block is not an epistemic message of the Gaussian family"
        );
    }
}
