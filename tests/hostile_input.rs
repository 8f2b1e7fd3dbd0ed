//! Hostile or broken input (issue 7, item 4, and Prop. 2): arbitrary bytes and mutated
//! blocks driven through the block decoder and into the ledger never panic, and a block
//! that is rejected (by the decoder or by the ledger) leaves the belief exactly as it was.

use fedaif::family::{ConjugateFamily, Dirichlet, FamilyKind, Finite, SparseVec};
use fedaif::fusion::{IncrementId, Ledger};
use fedaif::wire::{self, BlockKind, BlockMeta, Encoding, Schema};
use proptest::prelude::*;

fn feed<F: ConjugateFamily>(ledger: &mut Ledger<F>, schema: &Schema, bytes: &[u8]) -> Result<(), String> {
    let view = wire::decode_for(bytes, schema).map_err(|e| e.to_string())?;
    let meta = view.meta();
    if meta.kind != BlockKind::Realized {
        return Err("not a realized increment".into());
    }
    let inc = view.to_sparse().map_err(|e| e.to_string())?;
    ledger
        .add(IncrementId::realized(meta.sender, meta.round), inc)
        .map(|_| ())
        .map_err(|e| e.to_string())
}

fn valid_block(family: FamilyKind, dim: u32, sender: u16, round: u32, entries: &[(u32, f64)]) -> Vec<u8> {
    let meta = BlockMeta {
        family,
        kind: BlockKind::Realized,
        encoding: Encoding::F64,
        sender,
        round,
        dim,
    };
    wire::encode(&meta, &SparseVec::from_pairs(entries.to_vec())).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// Random bytes: never a panic; a rejection never changes the belief.
    #[test]
    fn random_bytes_change_nothing(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let f = Dirichlet::uniform(3, 3).unwrap();
        let schema = Schema { family: FamilyKind::Dirichlet, param_dim: f.dim() as u32, contexts: 3, unknowns: 0, resources: 0, team: 4 };
        let mut ledger = Ledger::new(f.clone(), f.prior(1.0)).unwrap();
        let before = ledger.eta().to_vec();
        let held = ledger.len();
        if feed(&mut ledger, &schema, &bytes).is_err() {
            prop_assert_eq!(ledger.eta(), &before[..]);
            prop_assert_eq!(ledger.len(), held);
        }
        prop_assert!(f.is_proper(ledger.eta()));
    }

    /// Valid blocks mutated at random (byte flips, truncation, extension), fed after a
    /// few valid ones: every rejection leaves the belief bit-identical; whatever is
    /// accepted keeps the belief proper (Prop. 2), and a replay of an accepted block with
    /// other content is refused.
    #[test]
    fn mutated_blocks_change_nothing_when_rejected(
        seed_entries in proptest::collection::vec((0u32..8, 0.0f64..5.0), 1..5),
        flips in proptest::collection::vec((0usize..200, any::<u8>()), 0..4),
        cut in 0usize..8,
        negative in any::<bool>(),
    ) {
        let f = Dirichlet::uniform(4, 2).unwrap();
        let schema = Schema { family: FamilyKind::Dirichlet, param_dim: 8, contexts: 4, unknowns: 0, resources: 0, team: 4 };
        let mut ledger = Ledger::new(f.clone(), f.prior(0.5)).unwrap();
        for r in 0..3u32 {
            feed(&mut ledger, &schema, &valid_block(FamilyKind::Dirichlet, 8, 0, r, &seed_entries)).unwrap();
        }
        let mut block = valid_block(FamilyKind::Dirichlet, 8, 1, 9, &seed_entries);
        if negative {
            // A negative tally, written over the first value.
            let at = block.len() - 8 * seed_entries.len().min(block.len() / 8);
            block[at..at + 8].copy_from_slice(&(-1.0f64).to_le_bytes());
        }
        for (pos, byte) in flips {
            let n = block.len();
            block[pos % n] ^= byte;
        }
        block.truncate(block.len().saturating_sub(cut));
        let before = ledger.eta().to_vec();
        let held = ledger.len();
        match feed(&mut ledger, &schema, &block) {
            Err(_) => {
                prop_assert_eq!(ledger.eta(), &before[..]);
                prop_assert_eq!(ledger.len(), held);
            }
            Ok(()) => prop_assert!(f.is_proper(ledger.eta())),
        }
        // Replaying round 0 of sender 0 with other content is a conflict, not an overwrite.
        let replay = valid_block(FamilyKind::Dirichlet, 8, 0, 0, &[(0, 7.0)]);
        let before = ledger.eta().to_vec();
        let same = SparseVec::from_pairs(seed_entries.clone()) == SparseVec::from_pairs(vec![(0, 7.0)]);
        prop_assert!(feed(&mut ledger, &schema, &replay).is_err() || same);
        prop_assert_eq!(ledger.eta(), &before[..]);
    }

    /// Log-odds blocks with NaN, infinities or out-of-range indices are refused.
    #[test]
    fn non_finite_and_out_of_range_are_refused(which in 0usize..4, v in -10.0f64..10.0) {
        let f = Finite::binary(3).unwrap();
        let schema = Schema { family: FamilyKind::Finite, param_dim: 3, contexts: 0, unknowns: 3, resources: 3, team: 4 };
        let mut ledger = Ledger::new(f.clone(), f.prior_uniform()).unwrap();
        let mut block = valid_block(FamilyKind::Finite, 3, 0, 0, &[(1, v + 20.0)]);
        let value_at = block.len() - 8;
        match which {
            0 => block[value_at..].copy_from_slice(&f64::NAN.to_le_bytes()),
            1 => block[value_at..].copy_from_slice(&f64::INFINITY.to_le_bytes()),
            2 => block[value_at..].copy_from_slice(&f64::NEG_INFINITY.to_le_bytes()),
            _ => block[32] = 3, // index 3 of dimension 3
        }
        prop_assert!(feed(&mut ledger, &schema, &block).is_err());
        prop_assert_eq!(ledger.eta(), &f.prior_uniform()[..]);
        prop_assert!(ledger.is_empty());
    }
}
