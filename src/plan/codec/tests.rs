use super::*;
use crate::family::GaussianPlan;
use crate::plan::EpistemicMode;
use crate::wire::{self, BlockMeta, Encoding, Schema};

fn limits() -> PlanLimits {
    PlanLimits::default()
}

/// Encode, write the block with `encoding`, decode it for the family's schema, and
/// decode the message.
fn through_wire<F: PlanCodec>(
    family: &F,
    schema: &Schema,
    msg: &Epistemic<F::Plan>,
    encoding: Encoding,
) -> Result<Epistemic<F::Plan>, PlanError> {
    let (mut idx, mut val) = (Vec::new(), Vec::new());
    let kind = family.encode_epistemic(msg, &mut idx, &mut val)?;
    let meta = BlockMeta {
        family: family.kind(),
        kind,
        encoding,
        sender: 1,
        round: 2,
        dim: schema.dim_for(kind),
    };
    let mut buf = vec![0; wire::block_len(idx.len(), encoding)];
    wire::encode_entries_into(&mut buf, &meta, &idx, &val).expect("the block encodes");
    let view = wire::decode_for(&buf, schema).expect("the block decodes");
    family.decode_block(&view, &limits())
}

/// Decode the entries `encode_epistemic` writes, without the wire (values exact).
fn direct<F: PlanCodec>(family: &F, msg: &Epistemic<F::Plan>) -> Result<Epistemic<F::Plan>, PlanError> {
    let (mut idx, mut val) = (Vec::new(), Vec::new());
    let kind = family.encode_epistemic(msg, &mut idx, &mut val)?;
    family.decode_epistemic(
        kind,
        idx.iter().map(|&i| u32::from(i)).zip(val.iter().copied()),
        &limits(),
    )
}

fn finite_schema(f: &Finite) -> Schema {
    Schema {
        family: FamilyKind::Finite,
        param_dim: f.dim() as u32,
        contexts: 0,
        unknowns: f.unknowns() as u32,
        resources: 4,
        team: 4,
    }
}

fn dirichlet_schema(d: &Dirichlet) -> Schema {
    Schema {
        family: FamilyKind::Dirichlet,
        param_dim: d.dim() as u32,
        contexts: d.contexts() as u32,
        unknowns: 0,
        resources: 4,
        team: 4,
    }
}

fn readings(pairs: &[(u32, f64)]) -> Epistemic<FinitePlan> {
    Epistemic::Plan(FinitePlan::new(
        pairs.iter().map(|&(u, a)| Reading::new(u, a)).collect(),
    ))
}

fn visits(pairs: &[(usize, u32)]) -> Epistemic<DirichletPlan> {
    Epistemic::Plan(DirichletPlan { visits: pairs.to_vec() })
}

#[test]
fn finite_messages_round_trip() {
    let f = Finite::new(5, 3).unwrap();
    let schema = finite_schema(&f);
    let plan = readings(&[(0, 0.9), (2, 0.7), (2, 0.7), (2, 0.55), (4, 1.0 / 3.0), (4, 1.0 - 1e-9)]);
    let mean = Epistemic::Mean(SparseVec::from_parts(vec![0, 3, 9], vec![-0.25, 1e-300, 7.5]).unwrap());
    for msg in [&plan, &mean, &Epistemic::Plan(FinitePlan::default())] {
        assert_eq!(direct(&f, msg).as_ref(), Ok(msg));
        assert_eq!(through_wire(&f, &schema, msg, Encoding::F64).as_ref(), Ok(msg));
    }
    // f32: every value reads back rounded to nearest.
    let f32_plan = readings(&[(0, 0.9), (2, 0.7), (2, 0.7), (2, 0.55), (4, 1.0 / 3.0)]);
    let Epistemic::Plan(p) = through_wire(&f, &schema, &f32_plan, Encoding::F32).unwrap() else {
        panic!("a plan")
    };
    let Epistemic::Plan(sent) = &f32_plan else {
        unreachable!()
    };
    for (got, sent) in p.readings.iter().zip(&sent.readings) {
        assert_eq!(got.unknown, sent.unknown);
        assert_eq!(got.accuracy, Encoding::F32.round_trip(sent.accuracy));
    }
    let Epistemic::Mean(m) = through_wire(&f, &schema, &mean, Encoding::F32).unwrap() else {
        panic!("a mean")
    };
    assert_eq!(m.values(), &[-0.25, 0.0, 7.5]);
}

#[test]
fn finite_readings_are_sent_sorted_by_unknown_with_the_same_gains() {
    let f = Finite::binary(3).unwrap();
    let plan = FinitePlan::new(vec![
        Reading::new(2, 0.8),
        Reading::new(0, 0.9),
        Reading::new(2, 0.6),
        Reading::new(0, 0.7),
    ]);
    let Ok(Epistemic::Plan(got)) = direct(&f, &Epistemic::Plan(plan.clone())) else {
        panic!("a plan")
    };
    let order: Vec<(u32, f64)> = got.readings.iter().map(|r| (r.unknown, r.accuracy)).collect();
    assert_eq!(order, vec![(0, 0.9), (0, 0.7), (2, 0.8), (2, 0.6)]);
    let eta = [0.3, -1.0, 0.7];
    let own = FinitePlan::new(vec![Reading::new(2, 0.75), Reading::new(0, 0.65)]);
    let g = |p: &FinitePlan| f.conditional_gain(&eta, &own, std::slice::from_ref(p));
    assert_eq!(g(&got).to_bits(), g(&plan).to_bits());
    assert_eq!(f.mean_increment(&eta, &got), f.mean_increment(&eta, &plan));
}

#[test]
fn dirichlet_messages_round_trip() {
    let d = Dirichlet::new(vec![2, 3, 4, 2]).unwrap();
    let schema = dirichlet_schema(&d);
    let plan = visits(&[(0, 1), (1, 0), (3, 40_000)]);
    let mean = Epistemic::Mean(SparseVec::from_parts(vec![2, 3, 4], vec![0.5, 0.25, 0.25]).unwrap());
    for msg in [&plan, &mean, &visits(&[])] {
        assert_eq!(direct(&d, msg).as_ref(), Ok(msg));
        for enc in [Encoding::F64, Encoding::F32] {
            // Every value here is exact in f32.
            assert_eq!(through_wire(&d, &schema, msg, enc).as_ref(), Ok(msg));
        }
    }
    // Repeated contexts are merged, in context order, with the same gains.
    let messy = DirichletPlan {
        visits: vec![(3, 2), (0, 1), (3, 5)],
    };
    let got = direct(&d, &Epistemic::Plan(messy.clone())).unwrap();
    assert_eq!(got, visits(&[(0, 1), (3, 7)]));
    let Epistemic::Plan(got) = got else { unreachable!() };
    let eta = d.prior(0.7);
    let own = DirichletPlan::single(3, 2);
    assert_eq!(
        d.conditional_gain(&eta, &own, std::slice::from_ref(&got)).to_bits(),
        d.conditional_gain(&eta, &own, std::slice::from_ref(&messy)).to_bits()
    );
    assert_eq!(d.mean_increment(&eta, &got), d.mean_increment(&eta, &messy));
}

#[test]
fn gaussian_messages_round_trip() {
    let g = Gaussian::new(3, 0.5).unwrap();
    let schema = Schema {
        family: FamilyKind::Gaussian,
        param_dim: g.dim() as u32,
        contexts: 0,
        unknowns: 0,
        resources: 4,
        team: 4,
    };
    let eta = g.prior_isotropic(1.0);
    let plan = GaussianPlan::new(vec![vec![1.0, 0.5, -0.25], vec![0.0, 1.0, 0.5]]);
    let msg = g.epistemic_message(&eta, &plan, EpistemicMode::Exact);
    assert!(matches!(msg, Epistemic::Mean(_)));
    assert_eq!(direct(&g, &msg).as_ref(), Ok(&msg));
    assert_eq!(through_wire(&g, &schema, &msg, Encoding::F64).as_ref(), Ok(&msg));
    let (mut idx, mut val) = (vec![7], vec![1.0]);
    assert_eq!(
        g.encode_epistemic(&Epistemic::Plan(plan), &mut idx, &mut val),
        Err(PlanError::PlanNotCarried {
            family: FamilyKind::Gaussian
        })
    );
    assert!(idx.is_empty() && val.is_empty(), "buffers are left empty on error");
}

/// The cause of decoding `entries` as a block of `kind`.
fn cause<F: PlanCodec>(family: &F, kind: BlockKind, entries: &[(u32, f64)], limits: &PlanLimits) -> &'static str {
    match family.decode_epistemic(kind, entries.iter().copied(), limits) {
        Ok(m) => panic!("{kind:?} {entries:?} accepted as {m:?}"),
        Err(e) => {
            assert!(!e.to_string().is_empty());
            e.cause()
        }
    }
}

#[test]
fn finite_refusals_name_their_cause() {
    let f = Finite::binary(4).unwrap();
    let l = limits();
    let r = BlockKind::PlannedReadings;
    assert_eq!(cause(&f, BlockKind::PlannedVisits, &[], &l), "KindNotUsed");
    assert_eq!(cause(&f, BlockKind::Realized, &[], &l), "KindNotUsed");
    assert_eq!(cause(&f, r, &[(4, 0.9)], &l), "UnknownOutOfRange");
    assert_eq!(cause(&f, r, &[(2, 0.9), (1, 0.9)], &l), "Unsorted");
    assert_eq!(cause(&f, r, &[(1, f64::NAN)], &l), "NonFinite");
    assert_eq!(cause(&f, r, &[(1, f64::INFINITY)], &l), "NonFinite");
    for bad in [1.0, 0.4999, 0.0, -0.9, 1.5] {
        assert_eq!(cause(&f, r, &[(1, bad)], &l), "AccuracyOutOfRange", "{bad}");
    }
    let small = PlanLimits { max_entries: 3, ..l };
    assert_eq!(cause(&f, r, &[(0, 0.9); 4], &small), "TooManyEntries");
    assert!(f.decode_epistemic(r, [(0, 0.9); 3], &small).is_ok());
    let a = BlockKind::Anticipated;
    assert_eq!(cause(&f, a, &[(4, 1.0)], &l), "CoordinateOutOfRange");
    assert_eq!(cause(&f, a, &[(1, 1.0), (1, 2.0)], &l), "RepeatedIndex");
    assert_eq!(cause(&f, a, &[(2, 1.0), (1, 2.0)], &l), "Unsorted");
    assert_eq!(cause(&f, a, &[(1, f64::NEG_INFINITY)], &l), "NonFinite");
    // Support: 3 distinct accuracies on one binary unknown are 8 points.
    let three = [(1, 0.6), (1, 0.7), (1, 0.8)];
    let tight = PlanLimits { max_support: 7, ..l };
    assert_eq!(cause(&f, r, &three, &tight), "SupportOverLimit");
    assert!(
        f.decode_epistemic(r, three, &PlanLimits { max_support: 8, ..l })
            .is_ok()
    );
    // The common accuracy of Theorem 1(c): m + 1 points.
    assert!(f.decode_epistemic(r, [(1, 0.8); 6], &tight).is_ok());
    assert_eq!(cause(&f, r, &[(1, 0.8); 7], &tight), "SupportOverLimit");
    // Uninformative readings add no point.
    assert!(
        f.decode_epistemic(r, [(1, 0.5); 20], &PlanLimits { max_support: 1, ..l })
            .is_ok()
    );
    let total = PlanLimits {
        max_total_support: 5,
        ..l
    };
    assert_eq!(
        cause(&f, r, &[(0, 0.9), (1, 0.9), (2, 0.9)], &total),
        "TotalSupportOverLimit"
    );
    assert!(f.decode_epistemic(r, [(0, 0.9), (0, 0.9)], &total).is_ok());
}

#[test]
fn accuracies_follow_the_family_rule() {
    let f = Finite::new(1, 4).unwrap();
    let r = BlockKind::PlannedReadings;
    for ok in [0.25, 0.3, MAX_ACCURACY_F64, 1.0 - f64::EPSILON / 2.0] {
        assert!(f.decode_epistemic(r, [(0, ok)], &limits()).is_ok(), "{ok}");
        assert!(f.check_reading(&Reading::new(0, ok)).is_ok());
    }
    for bad in [0.2499, 1.0] {
        assert_eq!(cause(&f, r, &[(0, bad)], &limits()), "AccuracyOutOfRange");
        assert!(f.check_reading(&Reading::new(0, bad)).is_err());
    }
}

const MAX_ACCURACY_F64: f64 = crate::family::MAX_ACCURACY;

/// 40 distinct accuracies on one rock: a 432-byte block whose exact sum would take
/// `2^40` evaluations is refused by its support, before any is made.
#[test]
fn forged_plan_of_forty_distinct_accuracies_is_refused() {
    let f = Finite::binary(8).unwrap();
    let entries: Vec<(u32, f64)> = (0..40).map(|k| (3, 0.6 + 0.009 * f64::from(k))).collect();
    let idx: Vec<u16> = entries.iter().map(|e| e.0 as u16).collect();
    let val: Vec<f64> = entries.iter().map(|e| e.1).collect();
    let meta = BlockMeta {
        family: FamilyKind::Finite,
        kind: BlockKind::PlannedReadings,
        encoding: Encoding::F64,
        sender: 1,
        round: 0,
        dim: 8,
    };
    let mut buf = vec![0; wire::block_len(40, Encoding::F64)];
    assert_eq!(wire::encode_entries_into(&mut buf, &meta, &idx, &val), Ok(432));
    let view = wire::decode_for(&buf, &finite_schema(&f)).expect("the wire accepts it");
    assert_eq!(
        f.decode_block(&view, &limits()),
        Err(PlanError::SupportOverLimit {
            unknown: 3,
            support: 1 << 40,
            limit: 1 << 12
        })
    );
    let forged = readings(&entries);
    assert_eq!(
        f.check_epistemic(&forged, &limits()).unwrap_err().cause(),
        "SupportOverLimit"
    );
    // Twelve distinct accuracies are the most the default admits on one binary unknown.
    assert!(
        f.decode_epistemic(BlockKind::PlannedReadings, entries[..12].iter().copied(), &limits())
            .is_ok()
    );
    assert!(
        f.decode_epistemic(BlockKind::PlannedReadings, entries[..13].iter().copied(), &limits())
            .is_err()
    );
}

#[test]
fn pooled_support_is_bounded_across_messages() {
    let f = Finite::binary(2).unwrap();
    let l = limits();
    // Each message: 8 distinct accuracies on unknown 1 (2^8 points), admitted alone.
    let msg = |offset: f64| readings(&(0..8).map(|k| (1, offset + 0.01 * f64::from(k))).collect::<Vec<_>>());
    let (a, b, c) = (msg(0.6), msg(0.605), msg(0.6));
    for m in [&a, &b] {
        assert!(f.check_epistemic(m, &l).is_ok());
    }
    // a and b pool to 2^16 points; a and c share accuracies, 3^8 points.
    assert_eq!(
        f.check_pooled(&[&a, &b], &l),
        Err(PlanError::PooledSupportOverLimit {
            message: 1,
            unknown: 1,
            support: 1 << 16,
            limit: 1 << 14
        })
    );
    assert!(f.check_pooled(&[&a, &c], &l).is_ok());
    let mean = Epistemic::Mean(SparseVec::from_pairs(vec![(0, 1.0)]));
    assert!(f.check_pooled(&[&mean, &a, &mean], &l).is_ok());
    // RockSample, five rovers on one rock: four teammates' two readings each.
    let rs: Vec<Epistemic<FinitePlan>> = (0..4)
        .map(|k| readings(&[(0, 0.9 - 0.01 * f64::from(k)), (0, 0.8 - 0.01 * f64::from(k))]))
        .collect();
    let refs: Vec<&Epistemic<FinitePlan>> = rs.iter().collect();
    assert!(f.check_pooled(&refs, &l).is_ok());
    let d = Dirichlet::uniform(2, 2).unwrap();
    let v = visits(&[(0, 3)]);
    assert!(d.check_pooled(&[&v, &v], &l).is_ok());
}

#[test]
fn dirichlet_refusals_name_their_cause() {
    let d = Dirichlet::new(vec![2, 3]).unwrap();
    let l = limits();
    let v = BlockKind::PlannedVisits;
    assert_eq!(cause(&d, BlockKind::PlannedReadings, &[], &l), "KindNotUsed");
    assert_eq!(cause(&d, BlockKind::Snapshot, &[], &l), "KindNotUsed");
    assert_eq!(cause(&d, v, &[(2, 1.0)], &l), "ContextOutOfRange");
    assert_eq!(cause(&d, v, &[(1, 1.0), (0, 1.0)], &l), "Unsorted");
    assert_eq!(cause(&d, v, &[(1, 1.0), (1, 1.0)], &l), "RepeatedIndex");
    assert_eq!(cause(&d, v, &[(1, f64::NAN)], &l), "NonFinite");
    for bad in [-1.0, 0.5, 4_294_967_296.0, 1e300] {
        assert_eq!(cause(&d, v, &[(1, bad)], &l), "BadVisits", "{bad}");
    }
    let small = PlanLimits { max_visits: 10, ..l };
    assert_eq!(cause(&d, v, &[(0, 6.0), (1, 5.0)], &small), "VisitsOverLimit");
    assert!(d.decode_epistemic(v, [(0, 5.0), (1, 5.0)], &small).is_ok());
    assert_eq!(
        cause(&d, v, &[(0, 4_294_967_295.0), (1, 4_294_967_295.0)], &l),
        "VisitsOverLimit"
    );
    assert_eq!(
        cause(&d, v, &[(0, 1.0), (1, 1.0)], &PlanLimits { max_entries: 1, ..l }),
        "TooManyEntries"
    );
    let a = BlockKind::Anticipated;
    assert_eq!(cause(&d, a, &[(5, 1.0)], &l), "CoordinateOutOfRange");
    assert_eq!(cause(&d, a, &[(1, 0.5), (3, -0.25)], &l), "NegativeCount");
    assert_eq!(cause(&d, a, &[(1, f64::INFINITY)], &l), "NonFinite");
    assert_eq!(cause(&d, a, &[(0, 6.0), (4, 5.0)], &small), "VisitsOverLimit");
    assert_eq!(
        d.decode_epistemic(a, [(1, 0.5), (3, -0.25)], &l),
        Err(PlanError::NegativeCount {
            position: 1,
            index: 3,
            value: -0.25
        })
    );
    // In process: any order, repeats merged, the same bounds.
    let repeats = visits(&[(1, 6), (0, 2), (1, 3)]);
    assert_eq!(
        d.check_epistemic(&repeats, &small).unwrap_err().cause(),
        "VisitsOverLimit"
    );
    assert!(d.check_epistemic(&repeats, &l).is_ok());
    assert_eq!(
        d.check_epistemic(&visits(&[(2, 1)]), &l).unwrap_err().cause(),
        "ContextOutOfRange"
    );
    let (mut idx, mut val) = (Vec::new(), Vec::new());
    let far = visits(&[(70_000, 1)]);
    assert_eq!(
        d.encode_epistemic(&far, &mut idx, &mut val).unwrap_err().cause(),
        "IndexTooLarge"
    );
}

#[test]
fn gaussian_refusals_name_their_cause() {
    let g = Gaussian::new(2, 1.0).unwrap();
    let l = limits();
    let a = BlockKind::Anticipated;
    for kind in [BlockKind::PlannedVisits, BlockKind::PlannedReadings, BlockKind::Request] {
        assert_eq!(cause(&g, kind, &[], &l), "KindNotUsed");
    }
    assert_eq!(cause(&g, a, &[(5, 1.0)], &l), "CoordinateOutOfRange");
    assert_eq!(cause(&g, a, &[(0, f64::NAN)], &l), "NonFinite");
    // Precision block (Λ_00, Λ_01, Λ_11) at 2, 3, 4: a negative diagonal.
    assert_eq!(cause(&g, a, &[(2, -1.0)], &l), "ImproperIncrement");
    assert!(
        g.decode_epistemic(a, [(0, 3.0), (2, 1.0), (3, 0.5), (4, 1.0)], &l)
            .is_ok()
    );
    let plan = Epistemic::Plan(GaussianPlan::new(vec![vec![1.0, 0.0]]));
    assert_eq!(g.check_epistemic(&plan, &l).unwrap_err().cause(), "PlanNotCarried");
    // A block for another family.
    let meta = BlockMeta {
        family: FamilyKind::Finite,
        kind: BlockKind::Anticipated,
        encoding: Encoding::F64,
        sender: 0,
        round: 0,
        dim: 5,
    };
    let buf = wire::encode(&meta, &SparseVec::from_pairs(vec![(2, 1.0)])).unwrap();
    let view = wire::decode(&buf).unwrap();
    assert_eq!(
        g.decode_block(&view, &l),
        Err(PlanError::FamilyMismatch {
            expected: FamilyKind::Gaussian,
            got: FamilyKind::Finite
        })
    );
    assert!(Finite::new(5, 2).unwrap().decode_block(&view, &l).is_ok());
}

#[test]
fn in_process_finite_plans_are_checked_as_on_receipt() {
    let f = Finite::binary(2).unwrap();
    let l = limits();
    assert!(f.check_epistemic(&readings(&[(1, 0.9), (0, 0.8)]), &l).is_ok());
    assert_eq!(
        f.check_epistemic(&readings(&[(2, 0.9)]), &l).unwrap_err().cause(),
        "UnknownOutOfRange"
    );
    assert_eq!(
        f.check_epistemic(&readings(&[(0, 0.2)]), &l).unwrap_err().cause(),
        "AccuracyOutOfRange"
    );
    let many = readings(&vec![(0, 0.9); 1025]);
    assert_eq!(f.check_epistemic(&many, &l).unwrap_err().cause(), "TooManyEntries");
    let nan = Epistemic::Mean(SparseVec::from_pairs(vec![(1, f64::NAN)]));
    assert_eq!(f.check_epistemic(&nan, &l).unwrap_err().cause(), "NonFinite");
    let (mut idx, mut val) = (Vec::new(), Vec::new());
    let far = readings(&[(70_000, 0.9)]);
    assert_eq!(
        f.encode_epistemic(&far, &mut idx, &mut val),
        Err(PlanError::IndexTooLarge {
            position: 0,
            index: 70_000
        })
    );
    let far = Epistemic::Mean(SparseVec::from_pairs(vec![(1, 1.0), (65_536, 1.0)]));
    assert_eq!(
        f.encode_epistemic(&far, &mut idx, &mut val),
        Err(PlanError::IndexTooLarge {
            position: 1,
            index: 65_536
        })
    );
}

/// The receiving side refuses, in debug builds, to start an exact sum over a pool
/// past the ceiling.
#[test]
#[cfg(debug_assertions)]
#[should_panic(expected = "check_pooled")]
fn the_receiving_side_asserts_the_ceiling() {
    let f = Finite::binary(1).unwrap();
    let forged = readings(&(0..21).map(|k| (0, 0.6 + 0.01 * f64::from(k))).collect::<Vec<_>>());
    let own = FinitePlan::repeated(0, 0.9, 1);
    let eta = f.prior_uniform();
    f.coordinated_gain(&eta, &eta, &own, &[&forged], EpistemicMode::Exact);
}

#[test]
fn the_receiving_side_admits_what_the_limits_admit() {
    let f = Finite::binary(1).unwrap();
    let eta = f.prior_uniform();
    let msg = |o: f64| readings(&(0..7).map(|k| (0, o + 0.01 * f64::from(k))).collect::<Vec<_>>());
    let (a, b) = (msg(0.6), msg(0.605));
    assert!(f.check_pooled(&[&a, &b], &limits()).is_ok());
    let own = FinitePlan::repeated(0, 0.9, 1);
    let g = f.coordinated_gain(&eta, &eta, &own, &[&a, &b], EpistemicMode::Exact);
    assert!(g.is_finite() && g > 0.0);
    // Plans not read by the candidate do not count toward its check.
    let other = Finite::binary(2).unwrap();
    let eta2 = other.prior_uniform();
    let big = readings(&(0..21).map(|k| (1, 0.6 + 0.01 * f64::from(k))).collect::<Vec<_>>());
    let g = other.coordinated_gain(&eta2, &eta2, &own, &[&big], EpistemicMode::Exact);
    assert!(g.is_finite());
}

#[test]
fn causes_are_variant_names() {
    let e = PlanError::SupportOverLimit {
        unknown: 1,
        support: 9,
        limit: 8,
    };
    assert_eq!(e.cause(), "SupportOverLimit");
    assert!(format!("{e:?}").starts_with(e.cause()));
    let e = PlanError::KindNotUsed {
        family: FamilyKind::Gaussian,
        kind: BlockKind::PlannedVisits,
    };
    assert!(format!("{e:?}").starts_with(e.cause()));
    assert_eq!(
        e.to_string(),
        "a PlannedVisits block is not an epistemic message of the Gaussian family"
    );
}
