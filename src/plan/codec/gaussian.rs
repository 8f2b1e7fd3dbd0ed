//! The plan codec of Gaussian weights: the mean increment only.

use super::*;

// ---------------------------------------------------------------- Gaussian weights

impl PlanCodec for Gaussian {
    /// `Mean` as [`BlockKind::Anticipated`]; a plan is refused
    /// ([`PlanError::PlanNotCarried`]): Gaussian robots send the mean increment
    /// (exact, Theorem 1(a)).
    fn encode_epistemic(
        &self,
        msg: &Epistemic<crate::family::GaussianPlan>,
        idx: &mut Vec<u16>,
        val: &mut Vec<f64>,
    ) -> Result<BlockKind, PlanError> {
        encode_with(idx, val, |idx, val| match msg {
            Epistemic::Mean(s) => encode_mean(s, idx, val),
            Epistemic::Plan(_) => Err(PlanError::PlanNotCarried {
                family: FamilyKind::Gaussian,
            }),
        })
    }

    /// `Anticipated` only: a mean increment, coordinates strictly increasing below
    /// [`ConjugateFamily::dim`] (so at most `dim` entries), values finite, and the
    /// precision block positive semidefinite as [`ConjugateFamily::check_increment`]
    /// requires of a realized increment.
    fn decode_epistemic(
        &self,
        kind: BlockKind,
        entries: impl IntoIterator<Item = (u32, f64)>,
        _limits: &PlanLimits,
    ) -> Result<Epistemic<crate::family::GaussianPlan>, PlanError> {
        match kind {
            BlockKind::Anticipated => {
                let s = decode_mean(self.dim(), entries)?;
                self.check_increment(&s).map_err(|e| family_refusal(&s, e))?;
                Ok(Epistemic::Mean(s))
            }
            _ => Err(PlanError::KindNotUsed {
                family: FamilyKind::Gaussian,
                kind,
            }),
        }
    }

    /// A mean increment as on receipt; a plan is refused as the encoder refuses it.
    fn check_epistemic(
        &self,
        msg: &Epistemic<crate::family::GaussianPlan>,
        _limits: &PlanLimits,
    ) -> Result<(), PlanError> {
        match msg {
            Epistemic::Mean(s) => {
                check_mean(s, self.dim())?;
                self.check_increment(s).map_err(|e| family_refusal(s, e))
            }
            Epistemic::Plan(_) => Err(PlanError::PlanNotCarried {
                family: FamilyKind::Gaussian,
            }),
        }
    }
}
