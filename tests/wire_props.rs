//! Wire format properties: round trips, one error variant per malformed class, no panics
//! on arbitrary input, alignment independence, sizes, and the Python decoder.

use std::collections::BTreeSet;
use std::process::Command;

use fedaif::family::{FamilyKind, SparseVec};
use fedaif::wire::{
    self, BlockKind, BlockMeta, Encoding, MAX_DIM, Schema, WireError, block_len, decode, decode_for, encode,
    encode_entries_into, encode_into, payload_bytes,
};
use proptest::prelude::*;

// ---------------------------------------------------------------- helpers

fn meta(family: FamilyKind, kind: BlockKind, encoding: Encoding, dim: u32) -> BlockMeta {
    BlockMeta {
        family,
        kind,
        encoding,
        sender: 4,
        round: 99,
        dim,
    }
}

fn encode_pairs(m: &BlockMeta, idx: &[u16], val: &[f64]) -> Result<Vec<u8>, WireError> {
    let mut buf = vec![0; block_len(idx.len(), m.encoding)];
    encode_entries_into(&mut buf, m, idx, val)?;
    Ok(buf)
}

/// Re-encode a decoded view from its metadata and entries.
fn reencode(view: &wire::BlockView<'_>) -> Vec<u8> {
    let (idx, val): (Vec<u16>, Vec<f64>) = view.iter().map(|(i, v)| (i as u16, v)).unzip();
    encode_pairs(&view.meta(), &idx, &val).expect("a decoded block re-encodes")
}

fn set_u16(buf: &mut [u8], off: usize, v: u16) {
    buf[off..off + 2].copy_from_slice(&v.to_le_bytes());
}

fn set_u32(buf: &mut [u8], off: usize, v: u32) {
    buf[off..off + 4].copy_from_slice(&v.to_le_bytes());
}

/// Offset of value `p` in a block of `count` entries.
fn value_off(count: usize, p: usize, enc: Encoding) -> usize {
    32 + (2 * count).div_ceil(8) * 8 + p * enc.value_size()
}

fn set_value(buf: &mut [u8], count: usize, p: usize, enc: Encoding, v: f64) {
    let off = value_off(count, p, enc);
    match enc {
        Encoding::F64 => buf[off..off + 8].copy_from_slice(&v.to_le_bytes()),
        Encoding::F32 => buf[off..off + 4].copy_from_slice(&(v as f32).to_le_bytes()),
    }
}

/// A valid Gaussian realized block: dim 10, entries (1, 0.5), (4, -1.25), (9, 3.0).
fn gaussian_block(enc: Encoding) -> Vec<u8> {
    let inc = SparseVec::from_parts(vec![1, 4, 9], vec![0.5, -1.25, 3.0]).unwrap();
    encode(&meta(FamilyKind::Gaussian, BlockKind::Realized, enc, 10), &inc).unwrap()
}

fn gaussian_schema() -> Schema {
    Schema {
        family: FamilyKind::Gaussian,
        param_dim: 10,
        contexts: 0,
        unknowns: 0,
        resources: 2,
        team: 4,
    }
}

// ---------------------------------------------------------------- strategies

fn family_kind() -> impl Strategy<Value = (FamilyKind, BlockKind)> {
    prop_oneof![
        Just((FamilyKind::Dirichlet, BlockKind::Realized)),
        Just((FamilyKind::Dirichlet, BlockKind::Anticipated)),
        Just((FamilyKind::Dirichlet, BlockKind::PlannedVisits)),
        Just((FamilyKind::Dirichlet, BlockKind::ResourceChange)),
        Just((FamilyKind::Gaussian, BlockKind::Realized)),
        Just((FamilyKind::Gaussian, BlockKind::Anticipated)),
        Just((FamilyKind::Gaussian, BlockKind::ResourceChange)),
        Just((FamilyKind::Finite, BlockKind::Realized)),
        Just((FamilyKind::Finite, BlockKind::Anticipated)),
        Just((FamilyKind::Finite, BlockKind::PlannedReadings)),
        Just((FamilyKind::Finite, BlockKind::ResourceChange)),
    ]
}

fn dim() -> impl Strategy<Value = u32> {
    prop_oneof![Just(0u32), Just(1), 1u32..64, 1u32..=MAX_DIM, Just(MAX_DIM)]
}

fn encoding() -> impl Strategy<Value = Encoding> {
    prop_oneof![Just(Encoding::F64), Just(Encoding::F32)]
}

/// A finite value that is valid for (family, kind) and representable in f32.
fn value(family: FamilyKind, kind: BlockKind) -> BoxedStrategy<f64> {
    let free = prop_oneof![
        -1e6f64..1e6,
        Just(0.0),
        Just(-0.0),
        (-1e30f64..1e30),
        any::<f32>()
            .prop_filter("finite", |v| v.is_finite())
            .prop_map(f64::from),
        Just(f64::from(f32::MIN_POSITIVE) / 4.0),
    ];
    match (family, kind) {
        (_, BlockKind::PlannedReadings) => (1e-6f64..(1.0 - 1e-6)).boxed(),
        (FamilyKind::Dirichlet, BlockKind::Realized | BlockKind::Anticipated | BlockKind::PlannedVisits) => {
            free.prop_map(f64::abs).boxed()
        }
        _ => free.boxed(),
    }
}

/// A valid block description: metadata and entries (repeats only for planned readings).
fn valid_block() -> impl Strategy<Value = (BlockMeta, Vec<u16>, Vec<f64>)> {
    (family_kind(), encoding(), dim(), any::<u16>(), any::<u32>()).prop_flat_map(
        |((family, kind), enc, dim, sender, round)| {
            let m = BlockMeta {
                family,
                kind,
                encoding: enc,
                sender,
                round,
                dim,
            };
            let idx: BoxedStrategy<Vec<u16>> = if dim == 0 {
                Just(vec![]).boxed()
            } else if kind == BlockKind::PlannedReadings {
                prop::collection::vec(0..dim, 0..48)
                    .prop_map(|mut v| {
                        v.sort();
                        v.into_iter().map(|i| i as u16).collect()
                    })
                    .boxed()
            } else {
                prop::collection::btree_set(0..dim, 0..=(dim as usize).min(48))
                    .prop_map(|s: BTreeSet<u32>| s.into_iter().map(|i| i as u16).collect())
                    .boxed()
            };
            idx.prop_flat_map(move |idx| {
                let n = idx.len();
                (Just(m), Just(idx), prop::collection::vec(value(family, kind), n))
            })
        },
    )
}

// ---------------------------------------------------------------- round trips

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn round_trip_f64_exact_f32_rounded((m, idx, val) in valid_block()) {
        let buf = encode_pairs(&m, &idx, &val).unwrap();
        prop_assert_eq!(buf.len(), block_len(idx.len(), m.encoding));
        let view = decode(&buf).unwrap();
        prop_assert_eq!(view.meta(), m);
        prop_assert_eq!(view.len(), idx.len());
        prop_assert_eq!(view.wire_bytes(), buf.len());
        prop_assert_eq!(view.payload_bytes(), payload_bytes(idx.len(), m.encoding));
        for (p, (i, v)) in view.iter().enumerate() {
            prop_assert_eq!(i, u32::from(idx[p]));
            let want = match m.encoding {
                Encoding::F64 => val[p],
                Encoding::F32 => f64::from(val[p] as f32),
            };
            prop_assert_eq!(v.to_bits(), want.to_bits(), "entry {}", p);
        }
        // The receiver's own schema accepts it.
        let schema = Schema { family: m.family, param_dim: m.dim, contexts: m.dim, unknowns: m.dim, resources: m.dim, team: 4 };
        prop_assert!(decode_for(&buf, &schema).is_ok());
        // Re-encoding the decoded block gives the same bytes.
        prop_assert_eq!(reencode(&view), buf.clone());
        // SparseVec path agrees when there are no repeats.
        let distinct = idx.windows(2).all(|w| w[0] < w[1]);
        if distinct {
            let sv = SparseVec::from_parts(idx.iter().map(|&i| u32::from(i)).collect(), val.clone()).unwrap();
            prop_assert_eq!(encode(&m, &sv).unwrap(), buf.clone());
            let back = view.to_sparse().unwrap();
            prop_assert_eq!(back.indices(), sv.indices());
        } else {
            let is_repeat = matches!(view.to_sparse(), Err(WireError::RepeatedIndex { .. }));
            prop_assert!(is_repeat);
        }
    }

    #[test]
    fn misaligned_input_decodes_identically((m, idx, val) in valid_block(), shift in 1usize..8) {
        let buf = encode_pairs(&m, &idx, &val).unwrap();
        let mut store = vec![0xEEu8; buf.len() + shift];
        store[shift..].copy_from_slice(&buf);
        let a = decode(&buf).unwrap();
        let b = decode(&store[shift..]).unwrap();
        prop_assert_eq!(a.meta(), b.meta());
        let ea: Vec<(u32, u64)> = a.iter().map(|(i, v)| (i, v.to_bits())).collect();
        let eb: Vec<(u32, u64)> = b.iter().map(|(i, v)| (i, v.to_bits())).collect();
        prop_assert_eq!(ea, eb);
    }

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        let _ = decode(&bytes);
        let _ = decode_for(&bytes, &gaussian_schema());
    }

    #[test]
    fn random_headers_never_panic(
        fields in (0u8..5, 0u8..7, 0u8..4, 0u8..2, any::<u32>(), any::<u32>()),
        tail in prop::collection::vec(any::<u8>(), 0..400),
    ) {
        // A header with valid magic and version and near-valid codes reaches the deeper checks.
        let (family, kind, enc, flags, dim, count) = fields;
        let mut buf = vec![0u8; 32];
        buf[..4].copy_from_slice(b"FAIE");
        set_u16(&mut buf, 4, 1);
        buf[6] = family;
        buf[7] = kind;
        buf[8] = enc;
        buf[9] = flags;
        set_u32(&mut buf, 16, dim % (MAX_DIM + 2));
        set_u32(&mut buf, 20, if count % 2 == 0 { count % 64 } else { count });
        buf.extend_from_slice(&tail);
        if let Ok(view) = decode(&buf) {
            prop_assert_eq!(reencode(&view), buf.clone());
        }
    }

    #[test]
    fn mutated_blocks_error_or_reencode_identically(
        (m, idx, val) in valid_block(),
        flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
        cut in prop_oneof![Just(None), any::<prop::sample::Index>().prop_map(Some)],
        extra in prop::collection::vec(any::<u8>(), 0..3),
    ) {
        let mut buf = encode_pairs(&m, &idx, &val).unwrap();
        for (at, byte) in flips {
            let i = at.index(buf.len());
            buf[i] ^= byte;
        }
        if let Some(c) = cut {
            buf.truncate(c.index(buf.len() + 1));
        }
        buf.extend_from_slice(&extra);
        let _ = decode_for(&buf, &gaussian_schema());
        if let Ok(view) = decode(&buf) {
            prop_assert_eq!(reencode(&view), buf.clone());
        }
    }

    #[test]
    fn f32_payload_is_six_bytes_per_entry((m, idx, val) in valid_block()) {
        let m = BlockMeta { encoding: Encoding::F32, ..m };
        let buf = encode_pairs(&m, &idx, &val).unwrap();
        let view = decode(&buf).unwrap();
        prop_assert_eq!(view.payload_bytes(), 6 * idx.len());
        prop_assert_eq!(view.wire_bytes(), 32 + (2 * idx.len()).div_ceil(8) * 8 + 4 * idx.len());
    }
}

#[test]
fn empty_and_largest_dim_round_trip() {
    for enc in [Encoding::F64, Encoding::F32] {
        let m = meta(FamilyKind::Gaussian, BlockKind::Anticipated, enc, 0);
        let buf = encode(&m, &SparseVec::new()).unwrap();
        assert_eq!(buf.len(), 32);
        let v = decode(&buf).unwrap();
        assert!(v.is_empty());
        assert_eq!(v.payload_bytes(), 0);

        let m = meta(FamilyKind::Gaussian, BlockKind::Realized, enc, MAX_DIM);
        let inc = SparseVec::from_parts(vec![0, 65_535], vec![1.5, -2.5]).unwrap();
        let buf = encode(&m, &inc).unwrap();
        assert_eq!(decode(&buf).unwrap().to_sparse().unwrap(), inc);
    }
}

#[test]
fn sizes() {
    for k in [0usize, 1, 3, 4, 5, 100] {
        assert_eq!(payload_bytes(k, Encoding::F32), 6 * k);
        assert_eq!(payload_bytes(k, Encoding::F64), 10 * k);
    }
    assert_eq!(block_len(3, Encoding::F32), 52);
    assert_eq!(gaussian_block(Encoding::F32).len(), 52);
    assert_eq!(gaussian_block(Encoding::F64).len(), 64);
}

/// The worked example of docs/wire-format.md, byte for byte.
#[test]
fn golden_block_matches_the_documented_hexdump() {
    #[rustfmt::skip]
    let want: [u8; 52] = [
        0x46, 0x41, 0x49, 0x45, 0x01, 0x00, 0x02, 0x01, 0x02, 0x00, 0x02, 0x00, 0x07, 0x00, 0x00, 0x00,
        0x0a, 0x00, 0x00, 0x00, 0x03, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x01, 0x00, 0x04, 0x00, 0x09, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x3f, 0x00, 0x00, 0xa0, 0xbf,
        0x00, 0x00, 0x40, 0x40,
    ];
    let inc = SparseVec::from_parts(vec![1, 4, 9], vec![0.5, -1.25, 3.0]).unwrap();
    let m = BlockMeta {
        family: FamilyKind::Gaussian,
        kind: BlockKind::Realized,
        encoding: Encoding::F32,
        sender: 2,
        round: 7,
        dim: 10,
    };
    assert_eq!(encode(&m, &inc).unwrap(), want);
}

// ---------------------------------------------------------------- one error per malformed class

#[test]
fn header_errors() {
    let good = gaussian_block(Encoding::F64);
    let with = |f: &dyn Fn(&mut Vec<u8>)| {
        let mut b = good.clone();
        f(&mut b);
        decode(&b).unwrap_err()
    };
    assert_eq!(with(&|b| b[0] = b'X'), WireError::BadMagic { got: *b"XAIE" });
    assert_eq!(with(&|b| set_u16(b, 4, 2)), WireError::UnsupportedVersion { got: 2 });
    assert_eq!(with(&|b| set_u16(b, 4, 0)), WireError::UnsupportedVersion { got: 0 });
    assert_eq!(with(&|b| b[6] = 0), WireError::UnknownFamily { code: 0 });
    assert_eq!(with(&|b| b[6] = 4), WireError::UnknownFamily { code: 4 });
    assert_eq!(with(&|b| b[7] = 0), WireError::UnknownKind { code: 0 });
    assert_eq!(with(&|b| b[7] = 9), WireError::UnknownKind { code: 9 });
    assert_eq!(with(&|b| b[8] = 3), WireError::UnknownEncoding { code: 3 });
    assert_eq!(with(&|b| b[9] = 1), WireError::NonzeroFlags { flags: 1 });
    let mut r = [0u8; 8];
    r[7] = 0x80;
    assert_eq!(with(&|b| b[31] = 0x80), WireError::NonzeroReserved { reserved: r });
    assert_eq!(
        with(&|b| b[7] = 3),
        WireError::KindNotForFamily {
            kind: BlockKind::PlannedVisits,
            family: FamilyKind::Gaussian
        }
    );
    assert_eq!(
        with(&|b| b[7] = 4),
        WireError::KindNotForFamily {
            kind: BlockKind::PlannedReadings,
            family: FamilyKind::Gaussian
        }
    );
    assert_eq!(
        with(&|b| set_u32(b, 16, MAX_DIM + 1)),
        WireError::DimTooLarge { dim: MAX_DIM + 1 }
    );
    assert_eq!(
        with(&|b| set_u32(b, 20, 11)),
        WireError::CountExceedsDim { count: 11, dim: 10 }
    );
    // count 3 → 6 index bytes at 32..38, padding at 38..40.
    assert_eq!(with(&|b| b[39] = 7), WireError::NonzeroPadding { offset: 39, byte: 7 });
}

#[test]
fn a_version_2_block_is_rejected_before_anything_else() {
    // A v2 block may change everything after the version field: a v1 reader must not
    // interpret it, whatever follows.
    let mut b = gaussian_block(Encoding::F64);
    set_u16(&mut b, 4, 2);
    b[6] = 200;
    b[9] = 0xff;
    b.truncate(20);
    b.resize(32, 0);
    set_u16(&mut b, 4, 2);
    assert_eq!(decode(&b).unwrap_err(), WireError::UnsupportedVersion { got: 2 });
}

#[test]
fn length_errors() {
    for enc in [Encoding::F64, Encoding::F32] {
        let good = gaussian_block(enc);
        let n = good.len();
        assert_eq!(
            decode(&good[..n - 1]).unwrap_err(),
            WireError::Truncated { needed: n, got: n - 1 }
        );
        assert_eq!(
            decode(&good[..5]).unwrap_err(),
            WireError::Truncated { needed: 32, got: 5 }
        );
        assert_eq!(decode(&[]).unwrap_err(), WireError::Truncated { needed: 32, got: 0 });
        let mut long = good.clone();
        long.push(0);
        assert_eq!(
            decode(&long).unwrap_err(),
            WireError::TrailingBytes {
                expected: n,
                got: n + 1
            }
        );
    }
    // A readings block may declare a huge count: refused as truncated, without overflow.
    let m = meta(FamilyKind::Finite, BlockKind::PlannedReadings, Encoding::F64, 3);
    let mut b = encode_pairs(&m, &[], &[]).unwrap();
    set_u32(&mut b, 20, u32::MAX);
    assert!(matches!(decode(&b), Err(WireError::Truncated { got: 32, .. })));
}

#[test]
fn entry_errors() {
    for enc in [Encoding::F64, Encoding::F32] {
        let good = gaussian_block(enc);
        let with = |f: &dyn Fn(&mut Vec<u8>)| {
            let mut b = good.clone();
            f(&mut b);
            decode(&b).unwrap_err()
        };
        assert_eq!(
            with(&|b| set_u16(b, 36, 10)),
            WireError::IndexOutOfRange {
                position: 2,
                index: 10,
                dim: 10
            }
        );
        assert_eq!(
            with(&|b| set_u16(b, 34, 0)),
            WireError::Unsorted {
                position: 1,
                index: 0,
                previous: 1
            }
        );
        assert_eq!(
            with(&|b| set_u16(b, 34, 1)),
            WireError::RepeatedIndex { position: 1, index: 1 }
        );
        assert!(matches!(
            with(&|b| set_value(b, 3, 1, enc, f64::NAN)),
            WireError::NonFinite { position: 1, value } if value.is_nan()
        ));
        assert_eq!(
            with(&|b| set_value(b, 3, 2, enc, f64::INFINITY)),
            WireError::NonFinite {
                position: 2,
                value: f64::INFINITY
            }
        );
        assert_eq!(
            with(&|b| set_value(b, 3, 0, enc, f64::NEG_INFINITY)),
            WireError::NonFinite {
                position: 0,
                value: f64::NEG_INFINITY
            }
        );
    }
}

#[test]
fn negative_counts_are_refused_for_dirichlet_only() {
    for kind in [BlockKind::Realized, BlockKind::Anticipated, BlockKind::PlannedVisits] {
        let m = meta(FamilyKind::Dirichlet, kind, Encoding::F64, 6);
        let mut b = encode_pairs(&m, &[0, 5], &[1.0, 2.0]).unwrap();
        set_value(&mut b, 2, 1, Encoding::F64, -0.5);
        assert_eq!(
            decode(&b).unwrap_err(),
            WireError::NegativeCount {
                position: 1,
                value: -0.5
            }
        );
        assert!(matches!(
            encode_pairs(&m, &[0], &[-1.0]),
            Err(WireError::NegativeCount { position: 0, .. })
        ));
    }
    // Negative values are fine where they are not counts.
    let m = meta(FamilyKind::Dirichlet, BlockKind::ResourceChange, Encoding::F64, 2);
    assert!(decode(&encode_pairs(&m, &[1], &[-3.0]).unwrap()).is_ok());
    let m = meta(FamilyKind::Finite, BlockKind::Realized, Encoding::F32, 2);
    assert!(decode(&encode_pairs(&m, &[0, 1], &[-3.0, -0.25]).unwrap()).is_ok());
}

#[test]
fn accuracies_must_be_in_the_open_unit_interval() {
    let m = meta(FamilyKind::Finite, BlockKind::PlannedReadings, Encoding::F32, 4);
    let good = encode_pairs(&m, &[2, 2, 3], &[0.75, 0.75, 0.5]).unwrap();
    assert_eq!(decode(&good).unwrap().len(), 3);
    for bad in [0.0, 1.0, 1.5, -0.25] {
        let mut b = good.clone();
        set_value(&mut b, 3, 1, Encoding::F32, bad);
        assert_eq!(
            decode(&b).unwrap_err(),
            WireError::BadAccuracy {
                position: 1,
                value: bad
            }
        );
        assert!(matches!(
            encode_pairs(&m, &[0], &[bad]),
            Err(WireError::BadAccuracy { position: 0, .. })
        ));
    }
    // Readings repeat, but must not go backwards.
    let mut b = good.clone();
    set_u16(&mut b, 34, 1);
    assert_eq!(
        decode(&b).unwrap_err(),
        WireError::Unsorted {
            position: 1,
            index: 1,
            previous: 2
        }
    );
    // More readings than unknowns is fine for this kind.
    let many = encode_pairs(&m, &[0; 9], &[0.5; 9]).unwrap();
    assert_eq!(decode(&many).unwrap().len(), 9);
}

#[test]
fn schema_errors() {
    let good = gaussian_block(Encoding::F64);
    let s = gaussian_schema();
    assert!(decode_for(&good, &s).is_ok());
    assert_eq!(
        decode_for(&good, &Schema { param_dim: 11, ..s }).unwrap_err(),
        WireError::DimensionMismatch {
            kind: BlockKind::Realized,
            expected: 11,
            got: 10
        }
    );
    assert_eq!(
        decode_for(
            &good,
            &Schema {
                family: FamilyKind::Finite,
                ..s
            }
        )
        .unwrap_err(),
        WireError::FamilyMismatch {
            expected: FamilyKind::Finite,
            got: FamilyKind::Gaussian
        }
    );
    // Each kind is checked against its own dimension.
    let visits = encode_pairs(
        &meta(FamilyKind::Dirichlet, BlockKind::PlannedVisits, Encoding::F64, 3),
        &[2],
        &[1.0],
    )
    .unwrap();
    let ds = Schema {
        family: FamilyKind::Dirichlet,
        param_dim: 12,
        contexts: 3,
        unknowns: 0,
        resources: 1,
        team: 4,
    };
    assert!(decode_for(&visits, &ds).is_ok());
    assert_eq!(
        decode_for(&visits, &Schema { contexts: 4, ..ds }).unwrap_err(),
        WireError::DimensionMismatch {
            kind: BlockKind::PlannedVisits,
            expected: 4,
            got: 3
        }
    );
    let res = encode_pairs(
        &meta(FamilyKind::Gaussian, BlockKind::ResourceChange, Encoding::F32, 2),
        &[0, 1],
        &[-1.0, 0.5],
    )
    .unwrap();
    assert!(decode_for(&res, &s).is_ok());
    assert_eq!(
        decode_for(&res, &Schema { resources: 3, ..s }).unwrap_err(),
        WireError::DimensionMismatch {
            kind: BlockKind::ResourceChange,
            expected: 3,
            got: 2
        }
    );
}

#[test]
fn encoder_refuses_indices_beyond_u16_and_dim() {
    let m = meta(FamilyKind::Gaussian, BlockKind::Realized, Encoding::F64, 10);
    let over = SparseVec::from_parts(vec![3, 10], vec![1.0, 1.0]).unwrap();
    assert_eq!(
        encode(&m, &over).unwrap_err(),
        WireError::IndexOutOfRange {
            position: 1,
            index: 10,
            dim: 10
        }
    );
    let m = BlockMeta { dim: MAX_DIM, ..m };
    let wide = SparseVec::from_parts(vec![65_536], vec![1.0]).unwrap();
    assert_eq!(
        encode(&m, &wide).unwrap_err(),
        WireError::IndexTooLarge {
            position: 0,
            index: 65_536
        }
    );
    let mut buf = vec![0u8; 100];
    assert_eq!(
        encode_into(&mut buf, &m, &SparseVec::new()).unwrap_err(),
        WireError::BufferSize { needed: 32, got: 100 }
    );
}

// ---------------------------------------------------------------- documentation and Python

#[test]
fn doc_snippet_is_the_python_script() {
    let root = env!("CARGO_MANIFEST_DIR");
    let doc = std::fs::read_to_string(format!("{root}/docs/wire-format.md")).unwrap();
    let script = std::fs::read_to_string(format!("{root}/scripts/decode_block.py")).unwrap();
    let start = doc.find("```python\n").expect("a python block in the doc") + "```python\n".len();
    let end = start + doc[start..].find("```").unwrap();
    assert_eq!(
        &doc[start..end],
        script,
        "docs/wire-format.md and scripts/decode_block.py differ"
    );
}

#[test]
fn python_decoder_agrees() {
    if Command::new("python3").arg("--version").output().is_err() {
        eprintln!("NOTICE: python3 not found; skipping python_decoder_agrees");
        return;
    }
    let root = env!("CARGO_MANIFEST_DIR");
    let readings = encode_pairs(
        &meta(FamilyKind::Finite, BlockKind::PlannedReadings, Encoding::F32, 5),
        &[0, 3, 3, 4],
        &[0.9, 0.1, 0.7, 1.0 / 3.0],
    )
    .unwrap();
    let dirichlet = encode_pairs(
        &meta(FamilyKind::Dirichlet, BlockKind::Realized, Encoding::F64, MAX_DIM),
        &[0, 7, 65_535],
        &[1e-300, std::f64::consts::PI, 1e300],
    )
    .unwrap();
    let empty = encode(
        &meta(FamilyKind::Gaussian, BlockKind::Anticipated, Encoding::F64, 0),
        &SparseVec::new(),
    )
    .unwrap();
    let blocks = [
        gaussian_block(Encoding::F32),
        gaussian_block(Encoding::F64),
        readings,
        dirichlet,
        empty,
    ];
    for (n, block) in blocks.iter().enumerate() {
        let view = decode(block).unwrap();
        let path = std::env::temp_dir().join(format!("fedaif-wire-{}-{n}.bin", std::process::id()));
        std::fs::write(&path, block).unwrap();
        let out = Command::new("python3")
            .arg(format!("{root}/scripts/decode_block.py"))
            .arg(&path)
            .output()
            .unwrap();
        let _ = std::fs::remove_file(&path);
        assert!(
            out.status.success(),
            "python failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8(out.stdout).unwrap();
        let mut lines = text.lines();
        let m = view.meta();
        assert_eq!(
            lines.next().unwrap(),
            format!(
                "family={} kind={} encoding={} sender={} round={} dim={} count={}",
                m.family as u8,
                m.kind.code(),
                m.encoding.code(),
                m.sender,
                m.round,
                m.dim,
                view.len()
            )
        );
        let got: Vec<(u32, u64)> = lines
            .map(|l| {
                let (i, v) = l.split_once(' ').unwrap();
                (i.parse().unwrap(), v.parse::<f64>().unwrap().to_bits())
            })
            .collect();
        let want: Vec<(u32, u64)> = view.iter().map(|(i, v)| (i, v.to_bits())).collect();
        assert_eq!(got, want, "block {n}");
    }
}
