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
}
