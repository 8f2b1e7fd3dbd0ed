//! Reading a received block in place: header checks, then the entries validated against
//! the block's own meta (and a team's schema).

use super::*;

/// A validated block, borrowed in place from the receive buffer.
#[derive(Debug, Clone, Copy)]
pub struct BlockView<'a> {
    buf: &'a [u8],
    meta: BlockMeta,
    count: usize,
}

/// Validate the header, the length and the padding; the entries are left to the caller.
pub(super) fn parse_header(buf: &[u8]) -> Result<BlockView<'_>, WireError> {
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
    pub(super) fn entries_ok_bulk(&self) -> bool {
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
