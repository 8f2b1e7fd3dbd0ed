use proptest::prelude::*;

use super::*;
use crate::testbed::rocksample::{Action, Obs, RockSample, RsConfig};

type M = Message<RockSample>;

fn cfg() -> RsConfig {
    RsConfig::new(7, 8, 3)
}

fn samples() -> Vec<M> {
    let obs = Obs {
        reading: Some((4, true)),
        sampled: None,
        exited: false,
        cell: (3, 4),
    };
    vec![
        M::new(
            1,
            3,
            0,
            Body::Hello(Hello {
                nonce: 7,
                fingerprint: 9,
                pid: 42,
                reserved: 0,
                sent_ns: 0x1122_3344_5566_7788,
                publisher: [0; 16],
                mac: [5; 32],
            }),
        ),
        M::new(
            2,
            3,
            4,
            Body::Start(Start {
                rejoin: true,
                nonce: 0x0102_0304_0506_0708,
                clock: Handshake {
                    hello_sent_ns: 11,
                    hello_received_ns: u64::MAX,
                    sent_ns: 1 << 63,
                },
                state: (0, 6),
            }),
        ),
        M::new(
            0,
            3,
            5,
            Body::RoundStart(RoundStart {
                t: 25,
                state: (6, 6),
                order: vec![2, 0, 1],
            }),
        ),
        M::new(
            2,
            3,
            4,
            Body::Act {
                t: 17,
                action: Action::Move(0, -1),
            },
        ),
        M::new(
            1,
            3,
            0,
            Body::Step(Step {
                t: 2,
                reward: -10.0,
                obs,
            }),
        ),
        M::new(
            1,
            3,
            7,
            Body::RoundDone(RoundDone {
                t_recv_ns: 1,
                t_send_ns: 2,
                fuse_ns: 3,
                ..Default::default()
            }),
        ),
        M::new(0, 3, 20, Body::Shutdown { last: true }),
        M::new(
            0,
            3,
            20,
            Body::Bye(Report {
                held: 5,
                digest: 6,
                ..Default::default()
            }),
        ),
        M::new(
            0,
            3,
            0,
            Body::Ready(ClockEstimate {
                offset_ns: -5_000_000_000,
                round_trip_ns: 123_456,
            }),
        ),
        M::new(
            2,
            3,
            3,
            Body::Manifest(Manifest {
                replay: false,
                seen: vec![true, false, true],
                digests: vec![[[1; 16], [2; 16]], [[3; 16], [4; 16]]],
            }),
        ),
    ]
}

#[test]
fn every_kind_round_trips_and_its_length_is_bounded() {
    for m in samples() {
        let b = m.to_bytes();
        assert!(b.len() <= M::max_len(3), "{m:?}");
        assert_eq!(M::decode(&cfg(), 3, &b).unwrap(), m);
    }
}

#[test]
fn bad_fields_are_refused_by_cause() {
    let good = samples()[2].to_bytes();
    let mut b = good.clone();
    b[0] = b'X';
    assert_eq!(M::decode(&cfg(), 3, &b).unwrap_err().cause(), "Magic");
    let mut b = good.clone();
    b[6] = 99;
    assert_eq!(M::decode(&cfg(), 3, &b).unwrap_err().cause(), "Kind");
    // The same message for a team of another size, or for a robot not on it.
    assert_eq!(M::decode(&cfg(), 4, &good).unwrap_err().cause(), "Team");
    let mut b = good.clone();
    b[8] = 3;
    assert_eq!(M::decode(&cfg(), 3, &b).unwrap_err().cause(), "Team");
    // A repeated robot in the order, and a cell off the map.
    let rs = |order: Vec<u16>, state| M::new(0, 3, 5, Body::RoundStart(RoundStart { t: 25, state, order })).to_bytes();
    assert_eq!(
        M::decode(&cfg(), 3, &rs(vec![1, 1], (0, 0))).unwrap_err().cause(),
        "Order"
    );
    assert_eq!(M::decode(&cfg(), 3, &rs(vec![3], (0, 0))).unwrap_err().cause(), "Order");
    assert_eq!(
        M::decode(&cfg(), 3, &rs(vec![0], (7, 0))).unwrap_err().cause(),
        "OutOfRange"
    );
    // A sense of a rock that is not on the map.
    let act = M::new(
        0,
        3,
        0,
        Body::Act {
            t: 0,
            action: Action::Sense(8),
        },
    )
    .to_bytes();
    assert_eq!(M::decode(&cfg(), 3, &act).unwrap_err().cause(), "OutOfRange");
    // A truncated message, and a manifest bit past the team.
    assert_eq!(
        M::decode(&cfg(), 3, &good[..good.len() - 1]).unwrap_err().cause(),
        "Length"
    );
    let good_man = samples()[9].to_bytes();
    let mut man = good_man.clone();
    man[HEADER_LEN + 4] |= 0x80;
    assert_eq!(M::decode(&cfg(), 3, &man).unwrap_err().cause(), "Manifest");
    // A manifest with one digest pair fewer, or more, than robots seen.
    for len in [good_man.len() - 32, good_man.len() + 32] {
        let mut man = good_man.clone();
        man.resize(len, 9);
        assert!(
            M::decode(&cfg(), 3, &man).is_err(),
            "a manifest of {len} bytes was accepted"
        );
    }
    // A NaN reward.
    let mut step = samples()[4].to_bytes();
    step[HEADER_LEN + 8..HEADER_LEN + 16].copy_from_slice(&f64::NAN.to_le_bytes());
    assert_eq!(M::decode(&cfg(), 3, &step).unwrap_err().cause(), "NonFinite");
}

/// Teams larger than 64: orders and manifests are sized by the team.
#[test]
fn a_team_of_200_fits() {
    let c = RsConfig::new(7, 8, 200);
    let order: Vec<u16> = (0..200).rev().collect();
    let m = M::new(
        199,
        200,
        1,
        Body::RoundStart(RoundStart {
            t: 5,
            state: (1, 1),
            order,
        }),
    );
    assert_eq!(M::decode(&c, 200, &m.to_bytes()).unwrap(), m);
    let seen: Vec<bool> = (0..200).map(|r| r % 3 == 0).collect();
    let digests = (0..seen.iter().filter(|s| **s).count())
        .map(|k| [[k as u8; 16], [!(k as u8); 16]])
        .collect();
    let m = M::new(
        150,
        200,
        1,
        Body::Manifest(Manifest {
            replay: true,
            seen,
            digests,
        }),
    );
    assert_eq!(M::decode(&c, 200, &m.to_bytes()).unwrap(), m);
}

proptest! {
    /// Random bytes, and random mutations of valid messages, never panic; whatever is
    /// accepted encodes back to the same bytes.
    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..96), pick in 0usize..10, flips in proptest::collection::vec((0usize..96, any::<u8>()), 0..6)) {
        let _ = M::decode(&cfg(), 3, &bytes);
        let mut b = samples()[pick].to_bytes();
        for (k, v) in flips {
            let n = b.len();
            b[k % n] = v;
        }
        if let Ok(m) = M::decode(&cfg(), 3, &b) {
            prop_assert_eq!(m.to_bytes(), b);
        }
    }
}

mod clock {
    use super::super::Handshake;
    use proptest::prelude::*;

    /// One exchange: the world's clock is the robot's plus `offset`; the Hello takes `up`
    /// ns, the world holds it `held` ns, the Start takes `down` ns.
    fn exchange(t0: u64, offset: i64, up: u64, held: u64, down: u64) -> (Handshake, u64) {
        let t1 = (t0 + up).saturating_add_signed(offset);
        let t2 = t1 + held;
        let t3 = (t2 + down).saturating_add_signed(-offset);
        (
            Handshake {
                hello_sent_ns: t0,
                hello_received_ns: t1,
                sent_ns: t2,
            },
            t3,
        )
    }

    proptest! {
        /// The estimate is off by exactly half the difference of the two ways (rounded
        /// down), so by at most half the round trip, which it reports exactly; equal ways
        /// give the offset itself.
        #[test]
        fn the_offset_is_within_half_the_round_trip(
            t0 in 1u64 << 40..1u64 << 50,
            offset in -(1i64 << 38)..(1i64 << 38),
            up in 0u64..1 << 30,
            held in 0u64..1 << 30,
            down in 0u64..1 << 30,
        ) {
            let (h, t3) = exchange(t0, offset, up, held, down);
            let e = h.estimate(t3);
            prop_assert_eq!(e.round_trip_ns, up + down);
            let error = i128::from(e.offset_ns) - i128::from(offset);
            prop_assert_eq!(error, (i128::from(up) - i128::from(down)).div_euclid(2));
            prop_assert!(error.unsigned_abs() <= u128::from(e.round_trip_ns / 2 + 1));
            let (h, t3) = exchange(t0, offset, up, held, up);
            prop_assert_eq!(h.estimate(t3).offset_ns, offset);
            // A reading of the robot's clock lands on the world's.
            let r = t0 + up;
            prop_assert_eq!(i128::from(e.to_world(r)), i128::from(r) + i128::from(e.offset_ns));
        }
    }

    /// A Start that seems to come before its Hello (clocks stepped, or forged
    /// timestamps) gives a round trip of zero, not a wrapped one.
    #[test]
    fn impossible_timestamps_saturate() {
        let h = Handshake {
            hello_sent_ns: 1_000,
            hello_received_ns: 5_000,
            sent_ns: 9_000,
        };
        let e = h.estimate(2_000);
        assert_eq!(e.round_trip_ns, 0);
        assert_eq!(e.offset_ns, 5_500);
        let far = Handshake {
            hello_sent_ns: 0,
            hello_received_ns: u64::MAX,
            sent_ns: u64::MAX,
        };
        assert_eq!(far.estimate(0).offset_ns, i64::MAX);
    }
}
