//! The plan codec of Dirichlet counts: planned visits per context.

use super::*;

// ---------------------------------------------------------------- Dirichlet counts

impl Dirichlet {
    /// Nonnegative counts and total mass within [`PlanLimits::max_visits`] (range and
    /// finiteness already checked).
    fn check_mean_counts(&self, s: &SparseVec, limits: &PlanLimits) -> Result<(), PlanError> {
        self.check_increment(s).map_err(|e| family_refusal(s, e))?;
        let total: f64 = s.values().iter().sum();
        if total > limits.max_visits as f64 {
            return Err(PlanError::VisitsOverLimit {
                total,
                limit: limits.max_visits,
            });
        }
        Ok(())
    }

    /// The total of the visits against [`PlanLimits::max_visits`].
    fn check_visit_total(total: u64, limits: &PlanLimits) -> Result<(), PlanError> {
        if total > limits.max_visits {
            return Err(PlanError::VisitsOverLimit {
                total: total as f64,
                limit: limits.max_visits,
            });
        }
        Ok(())
    }
}

impl PlanCodec for Dirichlet {
    /// `Mean` as [`BlockKind::Anticipated`]; `Plan` as [`BlockKind::PlannedVisits`], one
    /// (context, visits) entry per context in increasing order, repeated contexts merged
    /// (their visits added, as every gain adds them), contexts with zero visits kept.
    fn encode_epistemic(
        &self,
        msg: &Epistemic<DirichletPlan>,
        idx: &mut Vec<u16>,
        val: &mut Vec<f64>,
    ) -> Result<BlockKind, PlanError> {
        encode_with(idx, val, |idx, val| match msg {
            Epistemic::Mean(s) => encode_mean(s, idx, val),
            Epistemic::Plan(p) => {
                let mut push = |position: usize, j: usize, n: u64| -> Result<(), PlanError> {
                    idx.push(wire_index(position, j as u64)?);
                    val.push(n as f64);
                    Ok(())
                };
                if p.visits.is_sorted_by(|a, b| a.0 < b.0) {
                    for (position, &(j, n)) in p.visits.iter().enumerate() {
                        push(position, j, u64::from(n))?;
                    }
                } else {
                    let mut merged: Vec<(usize, u64)> = p.visits.iter().map(|&(j, n)| (j, u64::from(n))).collect();
                    merged.sort_by_key(|e| e.0);
                    merged.dedup_by(|later, kept| {
                        let same = later.0 == kept.0;
                        if same {
                            kept.1 += later.1;
                        }
                        same
                    });
                    for (position, &(j, n)) in merged.iter().enumerate() {
                        push(position, j, n)?;
                    }
                }
                Ok(BlockKind::PlannedVisits)
            }
        })
    }

    /// `Anticipated`: a mean increment, coordinates strictly increasing below
    /// [`ConjugateFamily::dim`], counts finite and nonnegative, summing to at most
    /// [`PlanLimits::max_visits`]. `PlannedVisits`: at most [`PlanLimits::max_entries`]
    /// entries, contexts strictly increasing (so at most one entry per context) and below
    /// [`Dirichlet::contexts`], visits integers in `[0, 2^32)` totalling at most
    /// [`PlanLimits::max_visits`].
    fn decode_epistemic(
        &self,
        kind: BlockKind,
        entries: impl IntoIterator<Item = (u32, f64)>,
        limits: &PlanLimits,
    ) -> Result<Epistemic<DirichletPlan>, PlanError> {
        match kind {
            BlockKind::Anticipated => {
                let s = decode_mean(self.dim(), entries)?;
                self.check_mean_counts(&s, limits)?;
                Ok(Epistemic::Mean(s))
            }
            BlockKind::PlannedVisits => {
                let mut visits: Vec<(usize, u32)> = Vec::new();
                let mut total = 0u64;
                let mut previous = None;
                for (position, (context, value)) in entries.into_iter().enumerate() {
                    if position >= limits.max_entries {
                        return Err(PlanError::TooManyEntries {
                            count: position + 1,
                            max: limits.max_entries,
                        });
                    }
                    if context as usize >= self.contexts() {
                        return Err(PlanError::ContextOutOfRange {
                            position,
                            index: u64::from(context),
                            contexts: self.contexts(),
                        });
                    }
                    check_order(position, context, previous, false)?;
                    previous = Some(context);
                    if !value.is_finite() {
                        return Err(PlanError::NonFinite { position, value });
                    }
                    if !(value >= 0.0 && value <= f64::from(u32::MAX) && value.trunc() == value) {
                        return Err(PlanError::BadVisits {
                            position,
                            context,
                            value,
                        });
                    }
                    // An integer in [0, 2^32): exact as u32; the total of at most
                    // `max_entries` such values fits a u64 for any max_entries < 2^32.
                    let n = value as u32;
                    total = total.saturating_add(u64::from(n));
                    visits.push((context as usize, n));
                }
                Self::check_visit_total(total, limits)?;
                Ok(Epistemic::Plan(DirichletPlan { visits }))
            }
            _ => Err(PlanError::KindNotUsed {
                family: FamilyKind::Dirichlet,
                kind,
            }),
        }
    }

    /// As on receipt, except that a plan's contexts may come in any order and repeat
    /// (the encoder merges them); `max_entries` bounds the entries as given.
    fn check_epistemic(&self, msg: &Epistemic<DirichletPlan>, limits: &PlanLimits) -> Result<(), PlanError> {
        match msg {
            Epistemic::Mean(s) => {
                check_mean(s, self.dim())?;
                self.check_mean_counts(s, limits)
            }
            Epistemic::Plan(p) => {
                if p.visits.len() > limits.max_entries {
                    return Err(PlanError::TooManyEntries {
                        count: p.visits.len(),
                        max: limits.max_entries,
                    });
                }
                let mut total = 0u64;
                for (position, &(j, n)) in p.visits.iter().enumerate() {
                    if j >= self.contexts() {
                        return Err(PlanError::ContextOutOfRange {
                            position,
                            index: j as u64,
                            contexts: self.contexts(),
                        });
                    }
                    total = total.saturating_add(u64::from(n));
                }
                Self::check_visit_total(total, limits)
            }
        }
    }
}
