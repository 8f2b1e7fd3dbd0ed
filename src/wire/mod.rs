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

mod check;
mod error;
#[cfg(test)]
mod tests;
mod view;

use check::*;
pub use error::WireError;
#[cfg(test)]
use view::parse_header;
pub use view::{BlockView, decode, decode_for};

use std::mem::{offset_of, size_of};

use bytemuck::{Pod, Zeroable};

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

    /// The kinds that carry a piece of an anticipated message.
    pub const ANTICIPATED_PIECES: [BlockKind; 4] = [
        Self::Anticipated,
        Self::PlannedReadings,
        Self::PlannedVisits,
        Self::ResourceChange,
    ];

    /// The kinds that carry a piece of a realized message.
    pub const REALIZED_PIECES: [BlockKind; 2] = [Self::Realized, Self::ResourceRealized];

    /// Whether this kind carries a piece of an anticipated message.
    pub fn is_anticipated_piece(self) -> bool {
        Self::ANTICIPATED_PIECES.contains(&self)
    }

    /// Whether this kind carries a piece of a realized message.
    pub fn is_realized_piece(self) -> bool {
        Self::REALIZED_PIECES.contains(&self)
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
            // Index `s < team`: the realized message of robot `s`; `team + s`: its
            // anticipated message (asked of the world, which answers from its archive).
            BlockKind::Request => 2 * self.team,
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
