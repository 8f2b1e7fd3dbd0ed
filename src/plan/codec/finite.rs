//! The plan codec of finite classes: planned readings, with the support of the exact sum bounded.

use super::*;

// ---------------------------------------------------------------- finite classes

impl Finite {
    /// Range and domain of one planned reading at `position`.
    fn check_planned_reading(&self, position: usize, unknown: u32, accuracy: f64) -> Result<(), PlanError> {
        if unknown as usize >= self.unknowns() {
            return Err(PlanError::UnknownOutOfRange {
                position,
                index: u64::from(unknown),
                unknowns: self.unknowns(),
            });
        }
        if !accuracy.is_finite() {
            return Err(PlanError::NonFinite {
                position,
                value: accuracy,
            });
        }
        // The rule of `Finite::check_reading`.
        let min = 1.0 / self.hypotheses() as f64;
        if !(accuracy >= min && accuracy < 1.0) {
            return Err(PlanError::AccuracyOutOfRange {
                position,
                unknown,
                accuracy,
                min,
            });
        }
        Ok(())
    }

    /// Check the support limits on `sorted`, readings sorted by unknown.
    fn check_support(&self, sorted: &[Reading], limits: &PlanLimits) -> Result<(), PlanError> {
        let mut total = 0usize;
        let mut accuracies: Vec<f64> = Vec::new();
        for run in sorted.chunk_by(|a, b| a.unknown == b.unknown) {
            accuracies.clear();
            accuracies.extend(run.iter().map(|r| r.accuracy));
            let support = self.support_size_unknown(&accuracies);
            if support > limits.max_support {
                return Err(PlanError::SupportOverLimit {
                    unknown: run[0].unknown,
                    support,
                    limit: limits.max_support,
                });
            }
            total = total.saturating_add(support);
        }
        if total > limits.max_total_support {
            return Err(PlanError::TotalSupportOverLimit {
                support: total,
                limit: limits.max_total_support,
            });
        }
        Ok(())
    }

    /// The largest pooled support of `given` (all readings of all plans, pooled by
    /// unknown) on the unknowns `plan` reads: what the finite sum enumerates.
    fn pooled_support_read_by(&self, plan: &FinitePlan, given: &[FinitePlan]) -> usize {
        let mut read: Vec<u32> = plan.readings.iter().map(|r| r.unknown).collect();
        read.sort_unstable();
        read.dedup();
        read.iter()
            .map(|&u| {
                let acc: Vec<f64> = given
                    .iter()
                    .flat_map(|g| g.readings.iter())
                    .filter(|r| r.unknown == u)
                    .map(|r| r.accuracy)
                    .collect();
                self.support_size_unknown(&acc)
            })
            .max()
            .unwrap_or(0)
    }
}

/// Whether the pooled support of `given` on the unknowns `plan` reads is within
/// [`SUPPORT_CEILING`] (the receiving side's debug check).
pub(in crate::plan) fn pooled_support_within_ceiling(family: &Finite, plan: &FinitePlan, given: &[FinitePlan]) -> bool {
    family.pooled_support_read_by(plan, given) <= SUPPORT_CEILING
}

/// The readings of `plan`, sorted by unknown (stable), borrowed when already so.
fn sorted_readings(plan: &FinitePlan) -> std::borrow::Cow<'_, [Reading]> {
    if plan.readings.is_sorted_by_key(|r| r.unknown) {
        std::borrow::Cow::Borrowed(&plan.readings)
    } else {
        let mut r = plan.readings.clone();
        r.sort_by_key(|r| r.unknown);
        std::borrow::Cow::Owned(r)
    }
}

impl PlanCodec for Finite {
    /// `Mean` as [`BlockKind::Anticipated`]; `Plan` as [`BlockKind::PlannedReadings`],
    /// one (unknown, accuracy) entry per reading, sorted by unknown (stable).
    fn encode_epistemic(
        &self,
        msg: &Epistemic<FinitePlan>,
        idx: &mut Vec<u16>,
        val: &mut Vec<f64>,
    ) -> Result<BlockKind, PlanError> {
        encode_with(idx, val, |idx, val| match msg {
            Epistemic::Mean(s) => encode_mean(s, idx, val),
            Epistemic::Plan(p) => {
                for (position, r) in sorted_readings(p).iter().enumerate() {
                    idx.push(wire_index(position, u64::from(r.unknown))?);
                    val.push(r.accuracy);
                }
                Ok(BlockKind::PlannedReadings)
            }
        })
    }

    /// `Anticipated`: a mean increment, coordinates strictly increasing below
    /// [`ConjugateFamily::dim`], values finite. `PlannedReadings`: at most
    /// [`PlanLimits::max_entries`] readings, unknowns nondecreasing and below
    /// [`Finite::unknowns`], accuracies in `[1/L, 1)`, support within
    /// [`PlanLimits::max_support`] per unknown and [`PlanLimits::max_total_support`] in all.
    fn decode_epistemic(
        &self,
        kind: BlockKind,
        entries: impl IntoIterator<Item = (u32, f64)>,
        limits: &PlanLimits,
    ) -> Result<Epistemic<FinitePlan>, PlanError> {
        match kind {
            BlockKind::Anticipated => decode_mean(self.dim(), entries).map(Epistemic::Mean),
            BlockKind::PlannedReadings => {
                let mut readings: Vec<Reading> = Vec::new();
                for (position, (unknown, accuracy)) in entries.into_iter().enumerate() {
                    if position >= limits.max_entries {
                        return Err(PlanError::TooManyEntries {
                            count: position + 1,
                            max: limits.max_entries,
                        });
                    }
                    self.check_planned_reading(position, unknown, accuracy)?;
                    check_order(position, unknown, readings.last().map(|r| r.unknown), true)?;
                    readings.push(Reading::new(unknown, accuracy));
                }
                self.check_support(&readings, limits)?;
                Ok(Epistemic::Plan(FinitePlan::new(readings)))
            }
            _ => Err(PlanError::KindNotUsed {
                family: FamilyKind::Finite,
                kind,
            }),
        }
    }

    fn check_epistemic(&self, msg: &Epistemic<FinitePlan>, limits: &PlanLimits) -> Result<(), PlanError> {
        match msg {
            Epistemic::Mean(s) => check_mean(s, self.dim()),
            Epistemic::Plan(p) => {
                if p.readings.len() > limits.max_entries {
                    return Err(PlanError::TooManyEntries {
                        count: p.readings.len(),
                        max: limits.max_entries,
                    });
                }
                for (position, r) in p.readings.iter().enumerate() {
                    self.check_planned_reading(position, r.unknown, r.accuracy)?;
                }
                self.check_support(&sorted_readings(p), limits)
            }
        }
    }

    /// Pool the readings of the plans in `received` by unknown, message after message,
    /// as the finite sum does, and refuse at the first message after which an unknown's
    /// pooled support exceeds [`PlanLimits::max_pooled_support`]. Mean increments pool
    /// nothing (they are added to the belief the sum is taken under).
    fn check_pooled(&self, received: &[&Epistemic<FinitePlan>], limits: &PlanLimits) -> Result<(), PlanError> {
        let mut pooled: std::collections::BTreeMap<u32, Vec<f64>> = std::collections::BTreeMap::new();
        for (message, msg) in received.iter().enumerate() {
            let Epistemic::Plan(p) = msg else { continue };
            let mut touched: Vec<u32> = Vec::with_capacity(p.readings.len());
            for r in &p.readings {
                pooled.entry(r.unknown).or_default().push(r.accuracy);
                touched.push(r.unknown);
            }
            touched.sort_unstable();
            touched.dedup();
            for unknown in touched {
                let support = self.support_size_unknown(&pooled[&unknown]);
                if support > limits.max_pooled_support {
                    return Err(PlanError::PooledSupportOverLimit {
                        message,
                        unknown,
                        support,
                        limit: limits.max_pooled_support,
                    });
                }
            }
        }
        Ok(())
    }
}
