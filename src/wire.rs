//! Fixed-layout sparse increment blocks: the one message robots exchange (paper, Sec. 7,
//! "Complexity and communication"; DESIGN principle 6).
//!
//! A block is a 32-byte little-endian [`BlockHeader`] (a `#[repr(C)]` bytemuck `Pod`),
//! then `count` `u16` indices, zero padding to the next multiple of 8 bytes, then `count`
//! values (`f64`, exact, or `f32`, compact). It is written in place into a caller's buffer
//! ([`encode_into`], later an iceoryx2 loan) and validated in place on receipt
//! ([`decode`], [`decode_for`]) without copying the entries and without allocating;
//! decoding never panics, whatever the bytes. The byte-by-byte layout, the validation
//! rules per [`BlockKind`] and a Python decoder are in `docs/wire-format.md`.
//!
//! Each entry costs 2 + 4 = 6 payload bytes in `f32` (the paper's count,
//! [`payload_bytes`]); the block on the wire adds the header and padding ([`block_len`]).
//!
//! ```
//! use fedaif::family::{FamilyKind, SparseVec};
//! use fedaif::wire::{self, BlockKind, BlockMeta, Encoding};
//!
//! let meta = BlockMeta {
//!     family: FamilyKind::Gaussian,
//!     kind: BlockKind::Realized,
//!     encoding: Encoding::F32,
//!     sender: 2,
//!     round: 7,
//!     dim: 10,
//! };
//! let inc = SparseVec::from_parts(vec![1, 4, 9], vec![0.5, -1.25, 3.0])?;
//! let mut buf = vec![0u8; wire::block_len(inc.nnz(), meta.encoding)];
//! assert_eq!(wire::encode_into(&mut buf, &meta, &inc)?, 52); // 32 + 8 + 3·4
//!
//! let view = wire::decode(&buf)?;
//! assert_eq!(view.meta(), meta);
//! assert_eq!(view.payload_bytes(), 18); // 3 entries · 6 bytes
//! assert_eq!(view.to_sparse()?, inc);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::mem::{offset_of, size_of};

use bytemuck::{Pod, Zeroable};
use thiserror::Error;

use crate::family::{FamilyError, FamilyKind, SparseVec};

/// The first four bytes of every block.
pub const MAGIC: [u8; 4] = *b"FAIE";
/// The wire format version this crate writes and reads.
pub const VERSION: u16 = 1;
/// Length of the header in bytes.
pub const HEADER_LEN: usize = 32;
/// Largest dimension a block may refer to (indices are `u16`).
pub const MAX_DIM: u32 = 1 << 16;

/// What a block's entries mean; the value is the wire code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum BlockKind {
    /// Realized evidence increment: (natural-parameter coordinate, increment).
    Realized = 1,
    /// Anticipated mean increment of a committed plan: (coordinate, increment).
    Anticipated = 2,
    /// Planned visits, Dirichlet only: (context, planned visits ≥ 0).
    PlannedVisits = 3,
    /// Planned readings, finite classes only: (unknown, accuracy in (0, 1)), one entry per reading.
    PlannedReadings = 4,
    /// Expected resource change: (resource, change).
    ResourceChange = 5,
    /// A whole natural parameter (its nonzero coordinates): a robot's belief reported
    /// for metrics, or sent to a robot that rejoins.
    Snapshot = 6,
    /// Realized resource change of a round (e.g. consumed rocks): (resource, change).
    /// Kind 5 is the anticipated change of a plan; this is what happened.
    ResourceRealized = 7,
    /// A repair request: (robot, round) for each realized message the sender is missing
    /// and asks any holder to send again. Indices are robot ids (nondecreasing, repeats
    /// allowed), values are round numbers (integers in `[0, 2^32)`); the header's round
    /// is the requester's current round.
    Request = 8,
}

impl BlockKind {
    /// All kinds, in code order.
    pub const ALL: [BlockKind; 8] = [
        Self::Realized,
        Self::Anticipated,
        Self::PlannedVisits,
        Self::PlannedReadings,
        Self::ResourceChange,
        Self::Snapshot,
        Self::ResourceRealized,
        Self::Request,
    ];

    /// The kind with wire code `code`, if any.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            1 => Some(Self::Realized),
            2 => Some(Self::Anticipated),
            3 => Some(Self::PlannedVisits),
            4 => Some(Self::PlannedReadings),
            5 => Some(Self::ResourceChange),
            6 => Some(Self::Snapshot),
            7 => Some(Self::ResourceRealized),
            8 => Some(Self::Request),
            _ => None,
        }
    }

    /// The wire code.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// Lower-case name, as used in messages and reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Realized => "realized",
            Self::Anticipated => "anticipated",
            Self::PlannedVisits => "planned-visits",
            Self::PlannedReadings => "planned-readings",
            Self::ResourceChange => "resource-change",
            Self::Snapshot => "snapshot",
            Self::ResourceRealized => "resource-realized",
            Self::Request => "request",
        }
    }

    /// Whether a block of this kind may carry `family`: planned visits only for
    /// Dirichlet, planned readings only for finite classes, the others for all.
    pub fn allowed_for(self, family: FamilyKind) -> bool {
        match self {
            Self::PlannedVisits => family == FamilyKind::Dirichlet,
            Self::PlannedReadings => family == FamilyKind::Finite,
            Self::Realized
            | Self::Anticipated
            | Self::ResourceChange
            | Self::Snapshot
            | Self::ResourceRealized
            | Self::Request => true,
        }
    }

    /// Whether indices may repeat (nondecreasing instead of strictly increasing).
    pub fn allows_repeats(self) -> bool {
        matches!(self, Self::PlannedReadings | Self::Request)
    }
}

/// How values are stored; the value is the wire code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default, serde::Serialize, serde::Deserialize)]
#[repr(u8)]
pub enum Encoding {
    /// 8-byte IEEE 754 `f64`: exact, the default.
    #[default]
    F64 = 1,
    /// 4-byte IEEE 754 `f32`: compact, values rounded to nearest.
    F32 = 2,
}

impl Encoding {
    /// The encoding with wire code `code`, if any.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            1 => Some(Self::F64),
            2 => Some(Self::F32),
            _ => None,
        }
    }

    /// The wire code.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// `value` as a receiver reads it back: unchanged in `f64`, rounded to nearest in
    /// `f32` (infinite if it overflows `f32`, which the encoder refuses).
    pub fn round_trip(self, value: f64) -> f64 {
        match self {
            Self::F64 => value,
            Self::F32 => f64::from(value as f32),
        }
    }

    /// Bytes per value: 8 or 4.
    pub fn value_size(self) -> usize {
        match self {
            Self::F64 => 8,
            Self::F32 => 4,
        }
    }
}

/// The 32-byte block header, exactly as on the wire (little-endian). Field order is the
/// protocol: see `docs/wire-format.md` for the offsets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable)]
#[repr(C)]
pub struct BlockHeader {
    /// Offset 0: [`MAGIC`], `b"FAIE"`.
    pub magic: [u8; 4],
    /// Offset 4: format version, [`VERSION`].
    pub version: u16,
    /// Offset 6: [`FamilyKind`] code.
    pub family: u8,
    /// Offset 7: [`BlockKind`] code.
    pub kind: u8,
    /// Offset 8: [`Encoding`] code.
    pub encoding: u8,
    /// Offset 9: flags, zero in version 1.
    pub flags: u8,
    /// Offset 10: sender robot id.
    pub sender: u16,
    /// Offset 12: round number.
    pub round: u32,
    /// Offset 16: dimension of the coordinate space the indices refer to.
    pub dim: u32,
    /// Offset 20: number of entries.
    pub count: u32,
    /// Offset 24: reserved, zero in version 1.
    pub reserved: [u8; 8],
}

const _: () = {
    assert!(size_of::<BlockHeader>() == HEADER_LEN);
    assert!(offset_of!(BlockHeader, magic) == 0);
    assert!(offset_of!(BlockHeader, version) == 4);
    assert!(offset_of!(BlockHeader, family) == 6);
    assert!(offset_of!(BlockHeader, kind) == 7);
    assert!(offset_of!(BlockHeader, encoding) == 8);
    assert!(offset_of!(BlockHeader, flags) == 9);
    assert!(offset_of!(BlockHeader, sender) == 10);
    assert!(offset_of!(BlockHeader, round) == 12);
    assert!(offset_of!(BlockHeader, dim) == 16);
    assert!(offset_of!(BlockHeader, count) == 20);
    assert!(offset_of!(BlockHeader, reserved) == 24);
};

/// The header fields a sender chooses (everything but magic, version and count).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct BlockMeta {
    /// Family of the belief the block refers to.
    pub family: FamilyKind,
    /// What the entries mean.
    pub kind: BlockKind,
    /// How values are stored.
    pub encoding: Encoding,
    /// Sender robot id.
    pub sender: u16,
    /// Round number.
    pub round: u32,
    /// Dimension of the coordinate space the indices refer to (at most [`MAX_DIM`]).
    pub dim: u32,
}

/// The receiver's model: the family and the dimension each block kind must have.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Schema {
    /// The receiver's family.
    pub family: FamilyKind,
    /// Natural-parameter dimension (kinds 1 and 2).
    pub param_dim: u32,
    /// Number of Dirichlet contexts (kind 3).
    pub contexts: u32,
    /// Number of finite-class unknowns (kind 4).
    pub unknowns: u32,
    /// Number of resources (kinds 5 and 7).
    pub resources: u32,
    /// Team size: the robot ids a request (kind 8) may name.
    pub team: u32,
}

impl Schema {
    /// The dimension a block of `kind` must declare for this receiver.
    pub fn dim_for(&self, kind: BlockKind) -> u32 {
        match kind {
            BlockKind::Realized | BlockKind::Anticipated | BlockKind::Snapshot => self.param_dim,
            BlockKind::PlannedVisits => self.contexts,
            BlockKind::PlannedReadings => self.unknowns,
            BlockKind::ResourceChange | BlockKind::ResourceRealized => self.resources,
            BlockKind::Request => self.team,
        }
    }
}

/// Why a block could not be encoded or was refused on receipt.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum WireError {
    /// The buffer is shorter than the header, or than the length the header implies.
    #[error("truncated block: {needed} bytes needed, {got} given")]
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        got: usize,
    },
    /// The buffer is longer than the length the header implies.
    #[error("trailing bytes: the header implies a {expected}-byte block, {got} bytes given")]
    TrailingBytes {
        /// Block length implied by the header.
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// The output buffer given to an encoder is not exactly [`block_len`] bytes.
    #[error("output buffer is {got} bytes, the block needs exactly {needed}")]
    BufferSize {
        /// Block length needed.
        needed: usize,
        /// Buffer length given.
        got: usize,
    },
    /// The first four bytes are not [`MAGIC`].
    #[error("bad magic {got:02x?}, expected \"FAIE\"")]
    BadMagic {
        /// The four bytes found.
        got: [u8; 4],
    },
    /// The version field is not [`VERSION`].
    #[error("unsupported version {got}, this reader supports version {VERSION}")]
    UnsupportedVersion {
        /// The version found.
        got: u16,
    },
    /// The family field is not a [`FamilyKind`] code.
    #[error("unknown family code {code}")]
    UnknownFamily {
        /// The code found.
        code: u8,
    },
    /// The kind field is not a [`BlockKind`] code.
    #[error("unknown block kind code {code}")]
    UnknownKind {
        /// The code found.
        code: u8,
    },
    /// The encoding field is not an [`Encoding`] code.
    #[error("unknown value encoding code {code}")]
    UnknownEncoding {
        /// The code found.
        code: u8,
    },
    /// The flags field is not zero (version 1 defines no flags).
    #[error("flags field is {flags:#04x}, must be zero in version 1")]
    NonzeroFlags {
        /// The flags found.
        flags: u8,
    },
    /// The reserved header bytes are not all zero.
    #[error("reserved header bytes {reserved:02x?} must be zero in version 1")]
    NonzeroReserved {
        /// The reserved bytes found.
        reserved: [u8; 8],
    },
    /// A padding byte between the indices and the values is not zero.
    #[error("padding byte at offset {offset} is {byte:#04x}, must be zero")]
    NonzeroPadding {
        /// Offset of the byte in the block.
        offset: usize,
        /// Its value.
        byte: u8,
    },
    /// The kind is not defined for the family (planned visits: Dirichlet only; planned
    /// readings: finite only).
    #[error("block kind {kind:?} is not defined for family {family:?}")]
    KindNotForFamily {
        /// The kind.
        kind: BlockKind,
        /// The family.
        family: FamilyKind,
    },
    /// The dimension exceeds [`MAX_DIM`], so `u16` indices cannot address it.
    #[error("dimension {dim} exceeds the maximum {MAX_DIM} addressable by u16 indices")]
    DimTooLarge {
        /// The dimension.
        dim: u32,
    },
    /// More entries than coordinates (kinds without repeats).
    #[error("{count} entries for dimension {dim}")]
    CountExceedsDim {
        /// The entry count.
        count: usize,
        /// The dimension.
        dim: u32,
    },
    /// More entries than the `u32` count field can hold (encoding only).
    #[error("{count} entries do not fit the u32 count field")]
    CountTooLarge {
        /// The entry count.
        count: usize,
    },
    /// Index and value slices of different lengths (encoding only).
    #[error("{indices} indices but {values} values")]
    LengthMismatch {
        /// Number of indices.
        indices: usize,
        /// Number of values.
        values: usize,
    },
    /// An index does not fit in `u16` (encoding only).
    #[error("index {index} at position {position} does not fit in a u16")]
    IndexTooLarge {
        /// Position of the entry.
        position: usize,
        /// The index.
        index: u32,
    },
    /// An index is at or past the declared dimension.
    #[error("index {index} at position {position} is out of range for dimension {dim}")]
    IndexOutOfRange {
        /// Position of the entry.
        position: usize,
        /// The index.
        index: u32,
        /// The declared dimension.
        dim: u32,
    },
    /// An index is smaller than the one before it.
    #[error("index {index} at position {position} is smaller than the index {previous} before it")]
    Unsorted {
        /// Position of the entry.
        position: usize,
        /// The index.
        index: u32,
        /// The index before it.
        previous: u32,
    },
    /// An index equals the one before it, in a kind that requires distinct indices.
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
    /// A finite `f64` value overflows `f32` (encoding with [`Encoding::F32`] only).
    #[error("value {value} at position {position} overflows f32")]
    F32Overflow {
        /// Position of the entry.
        position: usize,
        /// The value.
        value: f64,
    },
    /// A count (Dirichlet increment or planned visits) is negative.
    #[error("count at position {position} is negative ({value})")]
    NegativeCount {
        /// Position of the entry.
        position: usize,
        /// The value (as on the wire).
        value: f64,
    },
    /// A planned reading's accuracy is not in the open interval (0, 1).
    #[error("accuracy at position {position} is {value}, must be in (0, 1)")]
    BadAccuracy {
        /// Position of the entry.
        position: usize,
        /// The value (as on the wire).
        value: f64,
    },
    /// A request names a round that is not an integer in `[0, 2^32)`.
    #[error("round at position {position} is {value}, must be an integer from 0 to 2^32 - 1")]
    BadRound {
        /// Position of the entry.
        position: usize,
        /// The value (as on the wire).
        value: f64,
    },
    /// The block's family is not the receiver's.
    #[error("block is for family {got:?}, the receiver's family is {expected:?}")]
    FamilyMismatch {
        /// The receiver's family.
        expected: FamilyKind,
        /// The block's family.
        got: FamilyKind,
    },
    /// The block's dimension is not the receiver's dimension for that kind.
    #[error("{kind:?} block declares dimension {got}, the receiver expects {expected}")]
    DimensionMismatch {
        /// The block kind.
        kind: BlockKind,
        /// The receiver's dimension for that kind.
        expected: u32,
        /// The block's dimension.
        got: u32,
    },
}

impl WireError {
    /// The variant's name, for counting refusals by cause.
    pub fn cause(&self) -> &'static str {
        match self {
            Self::Truncated { .. } => "Truncated",
            Self::TrailingBytes { .. } => "TrailingBytes",
            Self::BufferSize { .. } => "BufferSize",
            Self::BadMagic { .. } => "BadMagic",
            Self::UnsupportedVersion { .. } => "UnsupportedVersion",
            Self::UnknownFamily { .. } => "UnknownFamily",
            Self::UnknownKind { .. } => "UnknownKind",
            Self::UnknownEncoding { .. } => "UnknownEncoding",
            Self::NonzeroFlags { .. } => "NonzeroFlags",
            Self::NonzeroReserved { .. } => "NonzeroReserved",
            Self::NonzeroPadding { .. } => "NonzeroPadding",
            Self::KindNotForFamily { .. } => "KindNotForFamily",
            Self::DimTooLarge { .. } => "DimTooLarge",
            Self::CountExceedsDim { .. } => "CountExceedsDim",
            Self::CountTooLarge { .. } => "CountTooLarge",
            Self::LengthMismatch { .. } => "LengthMismatch",
            Self::IndexTooLarge { .. } => "IndexTooLarge",
            Self::IndexOutOfRange { .. } => "IndexOutOfRange",
            Self::Unsorted { .. } => "Unsorted",
            Self::RepeatedIndex { .. } => "RepeatedIndex",
            Self::NonFinite { .. } => "NonFinite",
            Self::F32Overflow { .. } => "F32Overflow",
            Self::NegativeCount { .. } => "NegativeCount",
            Self::BadAccuracy { .. } => "BadAccuracy",
            Self::BadRound { .. } => "BadRound",
            Self::FamilyMismatch { .. } => "FamilyMismatch",
            Self::DimensionMismatch { .. } => "DimensionMismatch",
        }
    }
}

/// Round `n` up to the next multiple of 8.
const fn pad8(n: u64) -> u64 {
    n.div_ceil(8) * 8
}

/// Block length in `u64`, free of overflow for any `u32` count.
fn block_len_u32(count: u32, encoding: Encoding) -> u64 {
    let c = u64::from(count);
    HEADER_LEN as u64 + pad8(2 * c) + c * encoding.value_size() as u64
}

/// Offset of the first value in a block of `count` entries.
fn values_offset(count: usize) -> usize {
    HEADER_LEN + (2 * count).div_ceil(8) * 8
}

/// Bytes on the wire of a block with `count` entries: `32 + pad8(2·count) + count·value size`
/// (saturating at `usize::MAX` for absurd counts).
pub fn block_len(count: usize, encoding: Encoding) -> usize {
    let c = count as u128;
    let len = HEADER_LEN as u128 + (2 * c).div_ceil(8) * 8 + c * encoding.value_size() as u128;
    usize::try_from(len).unwrap_or(usize::MAX)
}

/// Payload bytes of `count` entries, as the paper counts them: `count·(2 + value size)`.
pub fn payload_bytes(count: usize, encoding: Encoding) -> usize {
    count.saturating_mul(2 + encoding.value_size())
}

/// What the values of a block must satisfy beyond finiteness.
#[derive(Clone, Copy, PartialEq, Eq)]
enum ValueRule {
    Free,
    Count,
    Accuracy,
    Round,
}

fn value_rule(family: FamilyKind, kind: BlockKind) -> ValueRule {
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
struct EntryChecker {
    dim: u32,
    repeats: bool,
    rule: ValueRule,
    prev: Option<u32>,
}

impl EntryChecker {
    fn new(meta: &BlockMeta) -> Self {
        Self {
            dim: meta.dim,
            repeats: meta.kind.allows_repeats(),
            rule: value_rule(meta.family, meta.kind),
            prev: None,
        }
    }

    fn check(&mut self, position: usize, index: u32, value: f64) -> Result<(), WireError> {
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
fn check_values<I: Iterator<Item = f64>>(values: I, rule: ValueRule) -> bool {
    match rule {
        ValueRule::Free => values.fold(true, |ok, v| ok & v.is_finite()),
        ValueRule::Count => values.fold(true, |ok, v| ok & v.is_finite() & (v >= 0.0)),
        ValueRule::Accuracy => values.fold(true, |ok, v| ok & (v > 0.0) & (v < 1.0)),
        ValueRule::Round => values.fold(true, |ok, v| ok & is_round_number(v)),
    }
}

/// Whether `v` is a round number: an integer in `[0, 2^32)`.
fn is_round_number(v: f64) -> bool {
    (v >= 0.0) & (v <= f64::from(u32::MAX)) & (v.trunc() == v)
}

/// Whether every index is below `dim` and each index is above (or, with `repeats`, not
/// below) the one before, over a slice: one branch-free pass over adjacent pairs, without
/// loop-carried state, which the compiler vectorizes. Nondecreasing indices are all below
/// `dim` exactly when the last one is, so the range needs no pass of its own.
fn check_index_slice<T: Copy + Ord + Into<u32>>(idx: &[T], dim: u32, repeats: bool) -> bool {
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
fn check_value_slice(values: &[f64], rule: ValueRule) -> bool {
    check_values(values.iter().copied(), rule)
}

/// [`check_values`] over a slice of `f32` wire values, widened to `f64` (vectorized).
fn check_f32_slice(values: &[f32], rule: ValueRule) -> bool {
    check_values(values.iter().map(|&v| f64::from(v)), rule)
}

/// Checks on the metadata alone: dimension, kind for family, count.
fn check_meta(meta: &BlockMeta, count: usize) -> Result<(), WireError> {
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
fn wire_value(encoding: Encoding, position: usize, value: f64) -> Result<f64, WireError> {
    if !value.is_finite() {
        return Err(WireError::NonFinite { position, value });
    }
    let on_wire = encoding.round_trip(value);
    if on_wire.is_infinite() {
        return Err(WireError::F32Overflow { position, value });
    }
    Ok(on_wire)
}

/// Validate then write, from parallel index and value slices (`idx.len() == val.len()`).
fn encode_slices<T: Copy + Ord + Into<u32>>(
    buf: &mut [u8],
    meta: &BlockMeta,
    idx: &[T],
    val: &[f64],
) -> Result<usize, WireError> {
    debug_assert_eq!(idx.len(), val.len());
    let count = idx.len();
    let count32 = u32::try_from(count).map_err(|_| WireError::CountTooLarge { count })?;
    check_meta(meta, count)?;
    let needed = block_len(count, meta.encoding);
    if buf.len() != needed {
        return Err(WireError::BufferSize { needed, got: buf.len() });
    }
    // The common case, checked in branch-free passes over the slices; the exact error
    // comes from the entry-by-entry check below.
    let limit = meta.dim.min(MAX_DIM);
    let rule = value_rule(meta.family, meta.kind);
    let indices = check_index_slice(idx, limit, meta.kind.allows_repeats());
    let values = match meta.encoding {
        Encoding::F64 => check_value_slice(val, rule),
        Encoding::F32 => check_values(val.iter().map(|&v| Encoding::F32.round_trip(v)), rule),
    };
    if !(indices && values) {
        let mut checker = EntryChecker::new(meta);
        for (position, (&index, &value)) in idx.iter().zip(val).enumerate() {
            let index = index.into();
            if index > u32::from(u16::MAX) {
                return Err(WireError::IndexTooLarge { position, index });
            }
            let v = wire_value(meta.encoding, position, value)?;
            checker.check(position, index, v)?;
        }
    }

    let header = BlockHeader {
        magic: MAGIC,
        version: VERSION,
        family: meta.family as u8,
        kind: meta.kind.code(),
        encoding: meta.encoding.code(),
        flags: 0,
        sender: meta.sender,
        round: meta.round,
        dim: meta.dim,
        count: count32,
        reserved: [0; 8],
    };
    let (head, rest) = buf.split_at_mut(HEADER_LEN);
    head.copy_from_slice(bytemuck::bytes_of(&header));
    let (idx_region, val_region) = rest.split_at_mut(values_offset(count) - HEADER_LEN);
    let (idx_bytes, padding) = idx_region.split_at_mut(2 * count);
    // Every index fits in a u16 (checked above: below `limit` ≤ 2^16).
    for (dst, &index) in idx_bytes.chunks_exact_mut(2).zip(idx) {
        dst.copy_from_slice(&(index.into() as u16).to_le_bytes());
    }
    padding.fill(0);
    match meta.encoding {
        Encoding::F64 => {
            for (dst, value) in val_region.chunks_exact_mut(8).zip(val) {
                dst.copy_from_slice(&value.to_le_bytes());
            }
        }
        Encoding::F32 => {
            for (dst, &value) in val_region.chunks_exact_mut(4).zip(val) {
                dst.copy_from_slice(&(value as f32).to_le_bytes());
            }
        }
    }
    Ok(needed)
}

/// Write the block for `entries` into `buf`, which must be exactly
/// [`block_len`]`(entries.nnz(), meta.encoding)` bytes; returns that length.
///
/// Everything [`decode`] checks is checked first, on the values as they will be on the
/// wire (after `f32` rounding), so a block that encodes also decodes; on error `buf` is
/// left untouched.
pub fn encode_into(buf: &mut [u8], meta: &BlockMeta, entries: &SparseVec) -> Result<usize, WireError> {
    encode_slices(buf, meta, entries.indices(), entries.values())
}

/// Write a block from parallel `u16` index and value slices into `buf` (exactly
/// [`block_len`] bytes); the form for planned readings, whose indices may repeat.
pub fn encode_entries_into(buf: &mut [u8], meta: &BlockMeta, idx: &[u16], val: &[f64]) -> Result<usize, WireError> {
    if idx.len() != val.len() {
        return Err(WireError::LengthMismatch {
            indices: idx.len(),
            values: val.len(),
        });
    }
    encode_slices(buf, meta, idx, val)
}

/// The block for `entries` in a new buffer (convenience over [`encode_into`]).
pub fn encode(meta: &BlockMeta, entries: &SparseVec) -> Result<Vec<u8>, WireError> {
    let mut buf = vec![0; block_len(entries.nnz(), meta.encoding)];
    encode_into(&mut buf, meta, entries)?;
    Ok(buf)
}

/// A validated block, borrowed in place from the receive buffer.
#[derive(Debug, Clone, Copy)]
pub struct BlockView<'a> {
    buf: &'a [u8],
    meta: BlockMeta,
    count: usize,
}

/// Validate the header, the length and the padding; the entries are left to the caller.
fn parse_header(buf: &[u8]) -> Result<BlockView<'_>, WireError> {
    let Some(head) = buf.get(..HEADER_LEN) else {
        return Err(WireError::Truncated {
            needed: HEADER_LEN,
            got: buf.len(),
        });
    };
    let h: BlockHeader = bytemuck::pod_read_unaligned(head);
    if h.magic != MAGIC {
        return Err(WireError::BadMagic { got: h.magic });
    }
    if h.version != VERSION {
        return Err(WireError::UnsupportedVersion { got: h.version });
    }
    let family = FamilyKind::from_code(h.family).ok_or(WireError::UnknownFamily { code: h.family })?;
    let kind = BlockKind::from_code(h.kind).ok_or(WireError::UnknownKind { code: h.kind })?;
    let encoding = Encoding::from_code(h.encoding).ok_or(WireError::UnknownEncoding { code: h.encoding })?;
    if h.flags != 0 {
        return Err(WireError::NonzeroFlags { flags: h.flags });
    }
    if h.reserved != [0; 8] {
        return Err(WireError::NonzeroReserved { reserved: h.reserved });
    }
    let meta = BlockMeta {
        family,
        kind,
        encoding,
        sender: h.sender,
        round: h.round,
        dim: h.dim,
    };
    let count = usize::try_from(h.count).unwrap_or(usize::MAX);
    check_meta(&meta, count)?;
    let needed = usize::try_from(block_len_u32(h.count, encoding)).unwrap_or(usize::MAX);
    if buf.len() < needed {
        return Err(WireError::Truncated { needed, got: buf.len() });
    }
    if buf.len() > needed {
        return Err(WireError::TrailingBytes {
            expected: needed,
            got: buf.len(),
        });
    }
    let pad_start = HEADER_LEN + 2 * count;
    let pad_end = values_offset(count);
    for (offset, &byte) in buf.iter().enumerate().take(pad_end).skip(pad_start) {
        if byte != 0 {
            return Err(WireError::NonzeroPadding { offset, byte });
        }
    }
    Ok(BlockView { buf, meta, count })
}

impl<'a> BlockView<'a> {
    fn check_entries(self) -> Result<Self, WireError> {
        if self.entries_ok_bulk() {
            return Ok(self);
        }
        let mut checker = EntryChecker::new(&self.meta);
        for (position, (index, value)) in self.iter().enumerate() {
            checker.check(position, index, value)?;
        }
        Ok(self)
    }

    /// Whether every entry passes the checks of [`EntryChecker`], computed over the raw
    /// index and value bytes in branch-free passes without loop-carried state, which the
    /// compiler can vectorize: a valid block costs little more than reading it once. When
    /// it fails, [`EntryChecker`] runs to name the first offending entry.
    fn entries_ok_bulk(&self) -> bool {
        let m = &self.meta;
        let voff = values_offset(self.count);
        let (Some(idx), Some(val)) = (
            self.buf.get(HEADER_LEN..HEADER_LEN + 2 * self.count),
            self.buf.get(voff..),
        ) else {
            return false;
        };
        let rule = value_rule(m.family, m.kind);
        // Fast path: the block sits at an address where its indices and values are
        // aligned (always so in an iceoryx2 sample, whose payload is 8-byte aligned), and
        // the machine is little-endian, so the wire arrays are read as native slices.
        if cfg!(target_endian = "little") {
            let values = match m.encoding {
                Encoding::F64 => bytemuck::try_cast_slice::<u8, f64>(val)
                    .ok()
                    .map(|v| check_value_slice(v, rule)),
                Encoding::F32 => bytemuck::try_cast_slice::<u8, f32>(val)
                    .ok()
                    .map(|v| check_f32_slice(v, rule)),
            };
            if let (Ok(idx), Some(values)) = (bytemuck::try_cast_slice::<u8, u16>(idx), values) {
                return check_index_slice(idx, m.dim, m.kind.allows_repeats()) & values;
            }
        }
        let index = |c: &[u8]| u32::from(u16::from_le_bytes([c[0], c[1]]));
        // Every index in range; each index above (or, where repeats are allowed, not
        // below) the one before: adjacent pairs, no loop-carried state.
        let dim = m.dim;
        let in_range = idx.chunks_exact(2).fold(true, |ok, c| ok & (index(c) < dim));
        let pairs = idx
            .chunks_exact(2)
            .zip(idx.get(2..).unwrap_or_default().chunks_exact(2));
        let ordered = if m.kind.allows_repeats() {
            pairs.fold(true, |ok, (a, b)| ok & (index(b) >= index(a)))
        } else {
            pairs.fold(true, |ok, (a, b)| ok & (index(b) > index(a)))
        };
        let values = match m.encoding {
            Encoding::F64 => check_values(
                val.chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0xff; 8]))),
                rule,
            ),
            Encoding::F32 => check_values(
                val.chunks_exact(4)
                    .map(|c| f64::from(f32::from_le_bytes(c.try_into().unwrap_or([0xff; 4])))),
                rule,
            ),
        };
        in_range & ordered & values
    }

    /// The header fields chosen by the sender.
    pub fn meta(&self) -> BlockMeta {
        self.meta
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.count
    }

    /// True when the block has no entries.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// `(index, value)` entries in wire order; `f32` values are widened to `f64`.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = (u32, f64)> + 'a {
        let encoding = self.meta.encoding;
        let voff = values_offset(self.count);
        let idx = self
            .buf
            .get(HEADER_LEN..HEADER_LEN + 2 * self.count)
            .unwrap_or_default();
        let val = self.buf.get(voff..).unwrap_or_default();
        idx.chunks_exact(2)
            .zip(val.chunks_exact(encoding.value_size()))
            .map(move |(i, v)| (u32::from(u16::from_le_bytes([i[0], i[1]])), read_value(encoding, v)))
    }

    /// The entries as a [`SparseVec`]; fails with [`WireError::RepeatedIndex`] only for a
    /// planned-readings block that reads one unknown more than once (use [`Self::iter`]).
    pub fn to_sparse(&self) -> Result<SparseVec, WireError> {
        let (idx, val): (Vec<u32>, Vec<f64>) = self.iter().unzip();
        let n = idx.len();
        // Decoding checked the indices are nondecreasing, so `from_parts` can only fail
        // on a repeat (planned readings).
        SparseVec::from_parts(idx, val).map_err(|e| match e {
            FamilyError::Unsorted { position, index } => WireError::RepeatedIndex { position, index },
            _ => WireError::LengthMismatch { indices: n, values: n },
        })
    }

    /// Payload bytes as the paper counts them: `len·(2 + value size)`.
    pub fn payload_bytes(&self) -> usize {
        payload_bytes(self.count, self.meta.encoding)
    }

    /// Bytes on the wire: the full block length.
    pub fn wire_bytes(&self) -> usize {
        self.buf.len()
    }

    /// The raw block bytes.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.buf
    }
}

/// Read one little-endian value of `encoding` from a chunk of exactly its size.
fn read_value(encoding: Encoding, bytes: &[u8]) -> f64 {
    match encoding {
        Encoding::F64 => <[u8; 8]>::try_from(bytes).map_or(f64::NAN, f64::from_le_bytes),
        Encoding::F32 => <[u8; 4]>::try_from(bytes).map_or(f64::NAN, |b| f64::from(f32::from_le_bytes(b))),
    }
}

/// Validate a received block completely, in place: structure, codes, length, padding,
/// and every entry against the rules of its kind (see `docs/wire-format.md`).
/// Works at any alignment; never panics and never allocates.
pub fn decode(buf: &[u8]) -> Result<BlockView<'_>, WireError> {
    parse_header(buf)?.check_entries()
}

/// [`decode`], then also check the block against the receiver's model: the family
/// ([`WireError::FamilyMismatch`]) and the dimension for its kind
/// ([`WireError::DimensionMismatch`]). Header checks come before entry checks.
pub fn decode_for<'a>(buf: &'a [u8], schema: &Schema) -> Result<BlockView<'a>, WireError> {
    let view = parse_header(buf)?;
    let meta = view.meta;
    if meta.family != schema.family {
        return Err(WireError::FamilyMismatch {
            expected: schema.family,
            got: meta.family,
        });
    }
    let expected = schema.dim_for(meta.kind);
    if meta.dim != expected {
        return Err(WireError::DimensionMismatch {
            kind: meta.kind,
            expected,
            got: meta.dim,
        });
    }
    view.check_entries()
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(4096))]
        /// The branch-free fast path accepts exactly the blocks the entry-by-entry checker
        /// accepts, for every kind, family and encoding, on arbitrary entry bytes, both
        /// for an aligned block (slices) and for one at an odd address (bytes).
        #[test]
        fn fast_validation_agrees_with_the_exact_checker(
            kind in 1u8..=7,
            family in 1u8..=3,
            f32_values in proptest::bool::ANY,
            dim in 0u32..40,
            mut entries in proptest::collection::vec(
                (
                    0u16..48,
                    proptest::prop_oneof![
                        4 => 0.01f64..0.99,
                        1 => proptest::num::f64::ANY,
                        1 => proptest::sample::select(vec![0.0, -0.0, 1.0, -1.0, f64::NAN, f64::INFINITY, 1e39]),
                    ],
                ),
                0..12,
            ),
            sorted in 0u8..4,
        ) {
            // Indices mostly in range; mostly ordered (strictly, or with repeats).
            for e in &mut entries {
                e.0 %= dim as u16 + 2;
            }
            if sorted > 0 {
                entries.sort_by_key(|e| e.0);
            }
            if sorted > 1 {
                entries.dedup_by_key(|e| e.0);
            }
            let (Some(kind), Some(family)) = (BlockKind::from_code(kind), FamilyKind::from_code(family)) else {
                return Ok(());
            };
            let encoding = if f32_values { Encoding::F32 } else { Encoding::F64 };
            let count = entries.len();
            let mut buf = vec![0u8; block_len(count, encoding)];
            buf[..HEADER_LEN].copy_from_slice(bytemuck::bytes_of(&BlockHeader {
                magic: MAGIC, version: VERSION, family: family as u8, kind: kind.code(),
                encoding: encoding.code(), flags: 0, sender: 0, round: 0, dim, count: count as u32, reserved: [0; 8],
            }));
            let voff = values_offset(count);
            for (k, (i, v)) in entries.iter().enumerate() {
                buf[HEADER_LEN + 2 * k..HEADER_LEN + 2 * k + 2].copy_from_slice(&i.to_le_bytes());
                match encoding {
                    Encoding::F64 => buf[voff + 8 * k..voff + 8 * k + 8].copy_from_slice(&v.to_le_bytes()),
                    Encoding::F32 => buf[voff + 4 * k..voff + 4 * k + 4].copy_from_slice(&(*v as f32).to_le_bytes()),
                }
            }
            let Ok(view) = parse_header(&buf) else { return Ok(()); };
            let mut checker = EntryChecker::new(&view.meta);
            let exact = view.iter().enumerate().all(|(p, (i, v))| checker.check(p, i, v).is_ok());
            proptest::prop_assert_eq!(view.entries_ok_bulk(), exact);
            // The same block one byte off its alignment: the byte-by-byte bulk path.
            let mut shifted = vec![0u8; buf.len() + 1];
            shifted[1..].copy_from_slice(&buf);
            let odd = parse_header(&shifted[1..]).expect("the same header");
            proptest::prop_assert_eq!(odd.entries_ok_bulk(), exact);
        }
    }

    fn meta(family: FamilyKind, kind: BlockKind, encoding: Encoding, dim: u32) -> BlockMeta {
        BlockMeta {
            family,
            kind,
            encoding,
            sender: 3,
            round: 11,
            dim,
        }
    }

    #[test]
    fn lengths_follow_the_padding_rule() {
        assert_eq!(block_len(0, Encoding::F64), 32);
        assert_eq!(block_len(0, Encoding::F32), 32);
        assert_eq!(block_len(1, Encoding::F32), 32 + 8 + 4);
        assert_eq!(block_len(3, Encoding::F32), 52);
        assert_eq!(block_len(4, Encoding::F64), 32 + 8 + 32);
        assert_eq!(block_len(5, Encoding::F64), 32 + 16 + 40);
        assert_eq!(payload_bytes(7, Encoding::F32), 42);
        assert_eq!(payload_bytes(7, Encoding::F64), 70);
        assert_eq!(block_len(usize::MAX, Encoding::F64), usize::MAX);
    }

    #[test]
    fn codes_round_trip() {
        for k in BlockKind::ALL {
            assert_eq!(BlockKind::from_code(k.code()), Some(k));
        }
        assert_eq!(BlockKind::from_code(0), None);
        assert_eq!(BlockKind::from_code(9), None);
        for e in [Encoding::F64, Encoding::F32] {
            assert_eq!(Encoding::from_code(e.code()), Some(e));
        }
        assert_eq!(Encoding::from_code(3), None);
        assert_eq!(Encoding::default(), Encoding::F64);
    }

    #[test]
    fn header_bytes_are_at_documented_offsets() {
        let m = BlockMeta {
            family: FamilyKind::Finite,
            kind: BlockKind::ResourceChange,
            encoding: Encoding::F32,
            sender: 0x0102,
            round: 0x0304_0506,
            dim: 0x0708,
        };
        let buf = encode(&m, &SparseVec::new()).unwrap();
        assert_eq!(&buf[0..4], b"FAIE");
        assert_eq!(&buf[4..6], &[1, 0]);
        assert_eq!(buf[6], 3);
        assert_eq!(buf[7], 5);
        assert_eq!(buf[8], 2);
        assert_eq!(buf[9], 0);
        assert_eq!(&buf[10..12], &[0x02, 0x01]);
        assert_eq!(&buf[12..16], &[0x06, 0x05, 0x04, 0x03]);
        assert_eq!(&buf[16..20], &[0x08, 0x07, 0, 0]);
        assert_eq!(&buf[20..24], &[0, 0, 0, 0]);
        assert_eq!(&buf[24..32], &[0; 8]);
    }

    #[test]
    fn encoder_leaves_buffer_untouched_on_error() {
        let m = meta(FamilyKind::Gaussian, BlockKind::Realized, Encoding::F64, 4);
        let bad = SparseVec::from_parts(vec![0, 5], vec![1.0, 2.0]).unwrap();
        let mut buf = vec![0xAA; block_len(2, Encoding::F64)];
        assert!(matches!(
            encode_into(&mut buf, &m, &bad),
            Err(WireError::IndexOutOfRange {
                position: 1,
                index: 5,
                dim: 4
            })
        ));
        assert!(buf.iter().all(|&b| b == 0xAA));
    }

    /// Repair requests: robot ids may repeat, values are whole round numbers; anything
    /// else is refused by the encoder and, on the wire, by the decoder.
    #[test]
    fn requests_carry_whole_rounds() {
        let m = meta(FamilyKind::Finite, BlockKind::Request, Encoding::F64, 4);
        let (idx, val) = ([0u16, 0, 3], [0.0, 4_294_967_295.0, 17.0]);
        let mut buf = vec![0; block_len(3, Encoding::F64)];
        encode_entries_into(&mut buf, &m, &idx, &val).unwrap();
        let v = decode(&buf).unwrap();
        assert_eq!(
            v.iter().collect::<Vec<_>>(),
            vec![(0, 0.0), (0, 4_294_967_295.0), (3, 17.0)]
        );
        let schema = Schema {
            family: FamilyKind::Finite,
            param_dim: 8,
            contexts: 0,
            unknowns: 8,
            resources: 8,
            team: 4,
        };
        assert!(decode_for(&buf, &schema).is_ok());
        assert!(matches!(
            decode_for(&buf, &Schema { team: 3, ..schema }),
            Err(WireError::DimensionMismatch { .. })
        ));
        for bad in [1.5, -1.0, 4_294_967_296.0, f64::NAN] {
            let mut out = vec![0xAA; block_len(1, Encoding::F64)];
            let e = encode_entries_into(&mut out, &m, &[1], &[bad]).unwrap_err();
            assert!(
                matches!(e, WireError::BadRound { position: 0, .. } | WireError::NonFinite { .. }),
                "{bad}: {e:?}"
            );
            // The same value written onto the wire by hand is refused on receipt.
            let mut wire = buf.clone();
            let voff = values_offset(3);
            wire[voff + 16..voff + 24].copy_from_slice(&bad.to_le_bytes());
            let e = decode(&wire).unwrap_err();
            assert!(
                matches!(
                    e,
                    WireError::BadRound { position: 2, .. } | WireError::NonFinite { position: 2, .. }
                ),
                "{bad}: {e:?}"
            );
        }
    }

    #[test]
    fn encoder_checks_values_after_f32_rounding() {
        let m = meta(FamilyKind::Finite, BlockKind::PlannedReadings, Encoding::F32, 2);
        let mut buf = vec![0; block_len(1, Encoding::F32)];
        // 1 − 1e-9 is in (0, 1) as f64 but rounds to 1.0 in f32.
        assert!(matches!(
            encode_entries_into(&mut buf, &m, &[0], &[1.0 - 1e-9]),
            Err(WireError::BadAccuracy { position: 0, value }) if value == 1.0
        ));
        let m64 = BlockMeta {
            encoding: Encoding::F64,
            ..m
        };
        let mut buf = vec![0; block_len(1, Encoding::F64)];
        assert!(encode_entries_into(&mut buf, &m64, &[0], &[1.0 - 1e-9]).is_ok());
    }

    #[test]
    fn encoder_rejects_what_it_cannot_write() {
        let g = meta(FamilyKind::Gaussian, BlockKind::Realized, Encoding::F32, MAX_DIM);
        let big = SparseVec::from_parts(vec![70_000], vec![1.0]).unwrap();
        let mut buf = vec![0; block_len(1, Encoding::F32)];
        assert!(matches!(
            encode_into(&mut buf, &g, &big),
            Err(WireError::IndexTooLarge {
                position: 0,
                index: 70_000
            })
        ));
        let over = SparseVec::from_parts(vec![1], vec![1e300]).unwrap();
        assert!(matches!(
            encode_into(&mut buf, &g, &over),
            Err(WireError::F32Overflow { position: 0, .. })
        ));
        let inf = SparseVec::from_parts(vec![1], vec![f64::INFINITY]).unwrap();
        assert!(matches!(
            encode_into(&mut buf, &g, &inf),
            Err(WireError::NonFinite { position: 0, .. })
        ));
        let too_big = BlockMeta { dim: MAX_DIM + 1, ..g };
        assert!(matches!(
            encode_into(&mut buf, &too_big, &over),
            Err(WireError::DimTooLarge { dim }) if dim == MAX_DIM + 1
        ));
        let mut short = vec![0; block_len(1, Encoding::F32) - 1];
        assert!(matches!(
            encode_into(&mut short, &g, &over),
            Err(WireError::BufferSize { needed: 44, got: 43 })
        ));
        let mut b = vec![0; block_len(2, Encoding::F32)];
        assert!(matches!(
            encode_entries_into(&mut b, &g, &[1, 2], &[1.0]),
            Err(WireError::LengthMismatch { indices: 2, values: 1 })
        ));
        let visits = meta(FamilyKind::Gaussian, BlockKind::PlannedVisits, Encoding::F64, 4);
        assert!(matches!(
            encode(&visits, &SparseVec::new()),
            Err(WireError::KindNotForFamily { .. })
        ));
    }

    #[test]
    fn readings_may_repeat_but_other_kinds_may_not() {
        let r = meta(FamilyKind::Finite, BlockKind::PlannedReadings, Encoding::F64, 2);
        let mut buf = vec![0; block_len(3, Encoding::F64)];
        encode_entries_into(&mut buf, &r, &[0, 1, 1], &[0.9, 0.8, 0.7]).unwrap();
        let view = decode(&buf).unwrap();
        assert_eq!(view.iter().collect::<Vec<_>>(), vec![(0, 0.9), (1, 0.8), (1, 0.7)]);
        assert!(matches!(
            view.to_sparse(),
            Err(WireError::RepeatedIndex { position: 2, index: 1 })
        ));
        let g = meta(FamilyKind::Finite, BlockKind::Realized, Encoding::F64, 3);
        let mut buf = vec![0; block_len(2, Encoding::F64)];
        assert!(matches!(
            encode_entries_into(&mut buf, &g, &[1, 1], &[0.5, 0.5]),
            Err(WireError::RepeatedIndex { position: 1, index: 1 })
        ));
    }

    #[test]
    fn error_messages_name_the_field_and_value() {
        let e = WireError::UnsupportedVersion { got: 2 };
        assert_eq!(e.to_string(), "unsupported version 2, this reader supports version 1");
        let e = WireError::BadMagic { got: *b"FAIX" };
        assert!(e.to_string().contains("58"), "{e}");
        let e = WireError::DimensionMismatch {
            kind: BlockKind::PlannedVisits,
            expected: 4,
            got: 5,
        };
        assert_eq!(
            e.to_string(),
            "PlannedVisits block declares dimension 5, the receiver expects 4"
        );
    }
}
