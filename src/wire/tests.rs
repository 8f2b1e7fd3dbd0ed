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
        let mut checker = EntryChecker::new(&view.meta());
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
    // A team of 4: entries 0..4 ask for realized messages, 4..8 for anticipated ones.
    let m = meta(FamilyKind::Finite, BlockKind::Request, Encoding::F64, 8);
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
