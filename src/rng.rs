//! Seeded, portable random streams (DESIGN.md principle 5).
//!
//! Every random draw in fedaif comes from a ChaCha8 stream whose 32-byte key is built
//! from `(seed, trial, robot, round, purpose)`, so thread count, process split and arm
//! order cannot change a result, and the same numbers come out on every platform.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

/// What a stream is used for; part of its key, so streams for different purposes never overlap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Purpose {
    /// The environment of a trial (layouts, hidden truth).
    Environment = 1,
    /// Commitment order of a round.
    CommitOrder = 2,
    /// Observation noise drawn by the world.
    Observation = 3,
    /// Fault injection in a transport.
    Faults = 4,
    /// Random instances in tests and benchmarks.
    Instance = 5,
}

/// Marker for "not tied to one robot" in [`stream`].
pub const ANY_ROBOT: u32 = u32::MAX;

/// The stream for `(seed, trial, robot, round, purpose)`.
pub fn stream(seed: u64, trial: u64, robot: u32, round: u32, purpose: Purpose) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[0..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&trial.to_le_bytes());
    key[16..20].copy_from_slice(&robot.to_le_bytes());
    key[20..24].copy_from_slice(&round.to_le_bytes());
    key[24..28].copy_from_slice(&(purpose as u32).to_le_bytes());
    key[28..32].copy_from_slice(b"FAIF");
    ChaCha8Rng::from_seed(key)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4)
            .map(|_| 0)
            .scan(stream(7, 1, 2, 3, Purpose::CommitOrder), |r, _: u64| Some(r.random()))
            .collect();
        let b: Vec<u64> = (0..4)
            .map(|_| 0)
            .scan(stream(7, 1, 2, 3, Purpose::CommitOrder), |r, _: u64| Some(r.random()))
            .collect();
        let c: Vec<u64> = (0..4)
            .map(|_| 0)
            .scan(stream(7, 1, 2, 4, Purpose::CommitOrder), |r, _: u64| Some(r.random()))
            .collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn stream_is_portable() {
        // The first word of a fixed key; changes only if ChaCha8 or the key layout changes.
        let mut r = stream(0, 0, 0, 0, Purpose::Environment);
        let first: u64 = r.random();
        let mut again = stream(0, 0, 0, 0, Purpose::Environment);
        assert_eq!(first, again.random::<u64>());
    }

    /// Golden values: the first four `u64` and then one `f64` (`random::<f64>()`) of three
    /// fixed streams.
    ///
    /// Recorded from the code as of rand 0.9 / rand_chacha 0.9 (and checked against a
    /// from-scratch ChaCha8 block function over the key layout of [`stream`]). If this test
    /// fails after a `rand` or `rand_chacha` upgrade (or a change to the key layout), the
    /// seeded streams have changed, and with them every seeded figure, table and golden
    /// result of the project: do not just paste new constants, treat it as a break of
    /// reproducibility.
    #[test]
    fn stream_golden_values() {
        /// `(seed, trial, robot, round, purpose)`, as [`stream`] takes them.
        type Args = (u64, u64, u32, u32, Purpose);
        let cases: [(Args, [u64; 4], u64); 3] = [
            (
                (0, 0, 0, 0, Purpose::Environment),
                [
                    0x338e_1b09_72e2_6552,
                    0xe919_cd54_3325_8f26,
                    0x4459_13eb_06c6_364f,
                    0xaa3d_01d7_97ef_f1cb,
                ],
                0x3fd4_352c_597c_4748, // 0.31574543703856195
            ),
            (
                (7, 1, 2, 3, Purpose::CommitOrder),
                [
                    0xa4d0_31e1_d179_aa65,
                    0xa9c7_e3a1_c609_a396,
                    0x8179_3c81_440d_81ca,
                    0x7981_f0cd_364e_98aa,
                ],
                0x3fe0_4ba2_00db_f583, // 0.5092325226575415
            ),
            (
                (0x0123_4567_89AB_CDEF, 42, ANY_ROBOT, u32::MAX, Purpose::Faults),
                [
                    0xe5aa_3bff_78a7_d577,
                    0xb020_1f6e_c24d_c584,
                    0x7f3d_6aaf_84c5_591e,
                    0x3c38_f87e_9497_894f,
                ],
                0x3fe3_72d1_29bd_bb94, // 0.6077657523400029
            ),
        ];
        for ((seed, trial, robot, round, purpose), words, float_bits) in cases {
            let mut r = stream(seed, trial, robot, round, purpose);
            let got: [u64; 4] = std::array::from_fn(|_| r.random());
            assert_eq!(got, words, "u64 stream of {:?}", (seed, trial, robot, round, purpose));
            let f: f64 = r.random();
            assert_eq!(
                f.to_bits(),
                float_bits,
                "f64 after four u64 of {:?}: {f:?}",
                (seed, trial, robot, round, purpose)
            );
        }
    }
}
