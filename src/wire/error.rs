//! Why a block could not be encoded or was refused on receipt.

use thiserror::Error;

use super::*;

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
