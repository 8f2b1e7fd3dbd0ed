//! Gaussian information form (paper, Sec. 6 "Gaussian information form", Theorem 1(a),
//! Props. 1, 3 and 4(a)).
//!
//! The unknown is `f(x) = wᵀφ(x)` with weights `w ~ N(μ, Λ⁻¹)`, observed as
//! `y = f(x) + ε`, `ε ~ N(0, σ²)`. Features `φ(x) ∈ ℝᵐ` are supplied by the caller, so
//! everything here works on feature vectors directly.
//!
//! **Layout of the natural parameter** (length `m + m(m+1)/2`):
//! - `eta[0..m] = h = Λμ` (the information vector);
//! - `eta[m + tri(i, j)] = Λ_ij` for `i ≤ j`, with the row-major upper triangle
//!   `tri(i, j) = i·m − i(i−1)/2 + (j − i)` ([`Gaussian::tri_index`]).
//!
//! Conditioning on data `(φ_τ, y_τ)` adds the increment `(Σ φ_τ y_τ, Σ φ_τ φ_τᵀ) / σ²`
//! ([`Gaussian::increment`]), so fusion is addition (Prop. 1). The gain of planned
//! samples with feature rows `Φ` is the mutual information
//! `½ ln det(I + σ⁻² Φ Λ⁻¹ Φᵀ) = ½ [ln det(Λ + σ⁻² ΦᵀΦ) − ln det Λ]`, evaluated in the
//! smaller of its `k×k` and `m×m` forms after whitening by the Cholesky factor of `Λ`
//! (no explicit inverse is formed). It depends on `η` only through `Λ`, and the
//! precision increment of a plan with fixed locations does not depend on the observed
//! values, so the gain after the anticipated (mean) increment
//! `(Σ φ φᵀμ, Σ φ φᵀ) / σ²` (Definition 4) is the exact conditional gain (Theorem 1(a)).
//! The anticipated belief keeps the mean `μ` and has precision `Λ + σ⁻² ΦᵀΦ`.
//!
//! Methods that take `eta` assume it has length [`ConjugateFamily::dim`] and is proper
//! (`Λ` positive definite), except [`ConjugateFamily::is_proper`],
//! [`ConjugateFamily::check_increment`], [`Gaussian::prepare`], [`Gaussian::mean`] and
//! [`Gaussian::predictive`], which return `false`/`Err`/`None` on improper input.
//! Information-theoretic methods return `NaN` rather than panicking when handed a
//! non-positive-definite precision. Feature vectors must have length `m`.
use std::cell::RefCell;
use std::rc::Rc;

use nalgebra::{Cholesky, DMatrix, DVector, Dyn, SymmetricEigen};
use thiserror::Error;

use super::{ConjugateFamily, FamilyError, FamilyKind, SparseVec};

pub mod kernels;

/// Relative tolerance of the positive-semidefiniteness check in
/// [`ConjugateFamily::check_increment`]: the smallest eigenvalue of an `s × s` precision
/// block must be at least `−max(PSD_TOLERANCE, s · F32_ROUNDING) · max(1, max |entry|)`.
pub const PSD_TOLERANCE: f64 = 1e-9;

/// The largest relative rounding error of an f32 value (2⁻²⁴). Rounding every entry of a
/// positive semidefinite `s × s` block to f32 (the f32 wire encoding) moves its smallest
/// eigenvalue by at most `‖E‖₂ ≤ ‖E‖_F ≤ s · 2⁻²⁴ · max |entry|`, so the check accepts the
/// f32 rounding of every semidefinite increment, low-rank ones (a leg of samples) included.
pub const F32_ROUNDING: f64 = 1.0 / 16_777_216.0;

/// How many prepared beliefs [`Gaussian::prepared`] keeps per thread: the shared belief
/// of the round and the anticipated belief of the robot planning.
const MEMO_SIZE: usize = 2;

/// A memo entry: σ's bits, the natural parameter, and its prepared belief.
type MemoEntry = (u64, Vec<f64>, Rc<GaussianPosterior>);

thread_local! {
    /// The beliefs [`Gaussian::prepared`] prepared last on this thread, oldest first.
    static PREPARED: RefCell<Vec<MemoEntry>> = const { RefCell::new(Vec::new()) };
}

/// Why a [`Gaussian`] family could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GaussianError {
    /// The number of features must be at least one.
    #[error("a Gaussian family needs at least one feature")]
    NoFeatures,
    /// The natural parameter would not be addressable by `u32` sparse indices.
    #[error("{0} features give a natural parameter too long for u32 indices")]
    TooManyFeatures(usize),
    /// The noise standard deviation must be finite and positive.
    #[error("noise standard deviation must be finite and positive, got {0}")]
    BadNoise(f64),
}

/// Weights `w ~ N(μ, Λ⁻¹)` of `f(x) = wᵀφ(x)`, observed with noise of standard deviation σ.
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussian {
    m: usize,
    sigma: f64,
}

/// Planned samples: the feature vectors φ(x_τ) of the planned sampling locations.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GaussianPlan {
    /// One feature vector (length m) per planned sample.
    pub features: Vec<Vec<f64>>,
}

impl GaussianPlan {
    /// A plan from its feature vectors, one per planned sample.
    pub fn new(features: Vec<Vec<f64>>) -> Self {
        Self { features }
    }

    /// Number of planned samples.
    pub fn len(&self) -> usize {
        self.features.len()
    }

    /// True when no sample is planned.
    pub fn is_empty(&self) -> bool {
        self.features.is_empty()
    }
}

/// Which determinant identity evaluates `½ ln det(I + σ⁻² Φ Λ⁻¹ Φᵀ)` for `k` samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DetForm {
    /// The smaller of the two forms (`k×k` when `k ≤ m`).
    #[default]
    Auto,
    /// The `k×k` form `det(I_k + σ⁻² BᵀB)` with `B = L⁻¹Φᵀ`.
    Samples,
    /// The `m×m` form `det(I_m + σ⁻² L⁻¹ΦᵀΦL⁻ᵀ) = det(Λ + σ⁻²ΦᵀΦ) / det Λ`.
    Features,
}

/// A belief prepared for repeated evaluation: the Cholesky factor `L` of `Λ = LLᵀ` and
/// the mean `μ`, built by [`Gaussian::prepare`].
#[derive(Debug, Clone)]
pub struct GaussianPosterior {
    chol: Cholesky<f64, Dyn>,
    /// `L` row-major, for the batched forward substitution.
    rows: Vec<f64>,
    mean: DVector<f64>,
    inv_noise_var: f64,
}

impl Gaussian {
    /// `m` features, noise standard deviation `sigma > 0`.
    pub fn new(m: usize, sigma: f64) -> Result<Self, GaussianError> {
        if m == 0 {
            return Err(GaussianError::NoFeatures);
        }
        let dim = m
            .checked_add(1)
            .and_then(|m1| m.checked_mul(m1))
            .map(|t| t / 2)
            .and_then(|t| t.checked_add(m));
        match dim {
            Some(d) if d <= u32::MAX as usize => {}
            _ => return Err(GaussianError::TooManyFeatures(m)),
        }
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(GaussianError::BadNoise(sigma));
        }
        Ok(Self { m, sigma })
    }

    /// Number of features `m`.
    pub fn features(&self) -> usize {
        self.m
    }

    /// Noise standard deviation σ.
    pub fn noise_sd(&self) -> f64 {
        self.sigma
    }

    fn inv_noise_var(&self) -> f64 {
        1.0 / (self.sigma * self.sigma)
    }

    /// Position of `Λ_ij` within the upper triangle (symmetric in `i`, `j`; both `< m`).
    pub fn tri_index(&self, i: usize, j: usize) -> usize {
        let (i, j) = if i <= j { (i, j) } else { (j, i) };
        i * (2 * self.m - i + 1) / 2 + (j - i)
    }

    /// Position of `Λ_ij` in the natural parameter, `m + tri_index(i, j)`.
    pub fn precision_index(&self, i: usize, j: usize) -> usize {
        self.m + self.tri_index(i, j)
    }

    /// Natural parameter of `N(mean, precision⁻¹)`; the precision is symmetrized.
    ///
    /// # Panics
    /// If `mean` does not have length `m` or `precision` is not `m×m`.
    pub fn prior(&self, mean: &[f64], precision: &DMatrix<f64>) -> Vec<f64> {
        let m = self.m;
        assert_eq!(mean.len(), m, "prior mean must have length m = {m}");
        assert_eq!(precision.shape(), (m, m), "prior precision must be {m}×{m}");
        let sym = (precision + precision.transpose()) * 0.5;
        let h = &sym * DVector::from_column_slice(mean);
        let mut eta = vec![0.0; self.dim()];
        eta[..m].copy_from_slice(h.as_slice());
        for i in 0..m {
            for j in i..m {
                eta[m + self.tri_index(i, j)] = sym[(i, j)];
            }
        }
        eta
    }

    /// Natural parameter of `N(0, (precision · I)⁻¹)`.
    pub fn prior_isotropic(&self, precision: f64) -> Vec<f64> {
        let mut eta = vec![0.0; self.dim()];
        for i in 0..self.m {
            eta[self.m + self.tri_index(i, i)] = precision;
        }
        eta
    }

    /// The symmetric precision matrix `Λ` stored in `eta` (of length [`ConjugateFamily::dim`]).
    pub fn precision(&self, eta: &[f64]) -> DMatrix<f64> {
        let m = self.m;
        let tri = &eta[m..];
        let mut lam = DMatrix::zeros(m, m);
        let mut t = 0;
        for i in 0..m {
            for j in i..m {
                lam[(i, j)] = tri[t];
                lam[(j, i)] = tri[t];
                t += 1;
            }
        }
        lam
    }

    /// The information vector `h = Λμ` stored in `eta`.
    pub fn info_vector(&self, eta: &[f64]) -> DVector<f64> {
        DVector::from_column_slice(&eta[..self.m])
    }

    /// Cholesky factor of `Λ`, or `None` if `eta` has the wrong length, a non-finite
    /// entry, or `Λ` is not positive definite.
    fn factor(&self, eta: &[f64]) -> Option<Cholesky<f64, Dyn>> {
        if eta.len() != self.dim() || !eta.iter().all(|v| v.is_finite()) {
            return None;
        }
        cholesky_pd(self.precision(eta))
    }

    /// The mean `μ = Λ⁻¹h`, or `None` if `eta` is not proper.
    pub fn mean(&self, eta: &[f64]) -> Option<DVector<f64>> {
        let chol = self.factor(eta)?;
        Some(chol.solve(&self.info_vector(eta)))
    }

    /// Prepare `eta` for repeated evaluation, or `None` if it is not proper.
    pub fn prepare(&self, eta: &[f64]) -> Option<GaussianPosterior> {
        let chol = self.factor(eta)?;
        let mean = chol.solve(&self.info_vector(eta));
        Some(GaussianPosterior {
            rows: factor_rows(&chol),
            chol,
            mean,
            inv_noise_var: self.inv_noise_var(),
        })
    }

    /// [`Self::prepare`] through a per-thread memo of the last [`MEMO_SIZE`] beliefs
    /// prepared, keyed by the bits of `eta` and σ: a round of sequential commitment
    /// factors the shared belief once for the first robot's gains and every robot's
    /// mean increment, instead of once per use. The result is the same bits as
    /// [`Self::prepare`].
    pub(crate) fn prepared(&self, eta: &[f64]) -> Option<Rc<GaussianPosterior>> {
        let sigma = self.sigma.to_bits();
        let same = |k: &[f64]| k.len() == eta.len() && k.iter().zip(eta).all(|(a, b)| a.to_bits() == b.to_bits());
        let hit = PREPARED.with_borrow_mut(|memo| {
            let at = memo.iter().position(|(s, k, _)| *s == sigma && same(k))?;
            let entry = memo.remove(at);
            let post = Rc::clone(&entry.2);
            memo.push(entry);
            Some(post)
        });
        if hit.is_some() {
            return hit;
        }
        let post = Rc::new(self.prepare(eta)?);
        PREPARED.with_borrow_mut(|memo| {
            if memo.len() == MEMO_SIZE {
                memo.remove(0);
            }
            memo.push((sigma, eta.to_vec(), Rc::clone(&post)));
        });
        Some(post)
    }

    /// Evidence increment `(Σ φ y, Σ φ φᵀ) / σ²` of observations `(φ(x), y)`; exact-zero
    /// products are skipped, so sparse features give sparse increments.
    ///
    /// # Panics
    /// If a feature vector does not have length `m`.
    pub fn increment(&self, data: &[(&[f64], f64)]) -> SparseVec {
        self.accumulate(data.iter().copied())
    }

    /// Shared accumulation of `(Σ φ ŷ, Σ φ φᵀ) / σ²` over `(φ, ŷ)` pairs.
    fn accumulate<'a>(&self, data: impl Iterator<Item = (&'a [f64], f64)> + Clone) -> SparseVec {
        let m = self.m;
        let w = self.inv_noise_var();
        // Estimate the number of entries to choose between a sparse and a dense accumulator.
        let mut pairs_estimate = 0usize;
        for (phi, _) in data.clone() {
            assert_eq!(phi.len(), m, "feature vectors must have length m = {m}");
            let nz = phi.iter().filter(|v| **v != 0.0).count();
            pairs_estimate = pairs_estimate.saturating_add(nz + nz * (nz + 1) / 2);
        }
        let dim = self.dim();
        let mut nz: Vec<(usize, f64)> = Vec::with_capacity(m);
        if pairs_estimate >= dim {
            let mut dense = vec![0.0; dim];
            for (phi, y) in data {
                if phi.iter().all(|v| *v != 0.0) {
                    // Every feature non-zero: row i of the triangle is one contiguous
                    // run, the same operations as below in the same order.
                    for (i, &pi) in phi.iter().enumerate() {
                        dense[i] += pi * y * w;
                        let base = m + self.tri_index(i, i);
                        for (d, &pj) in dense[base..base + m - i].iter_mut().zip(&phi[i..]) {
                            *d += pi * pj * w;
                        }
                    }
                    continue;
                }
                nz.clear();
                nz.extend(phi.iter().copied().enumerate().filter(|p| p.1 != 0.0));
                for (a, &(i, pi)) in nz.iter().enumerate() {
                    dense[i] += pi * y * w;
                    let base = m + self.tri_index(i, i) - i;
                    for &(j, pj) in &nz[a..] {
                        dense[base + j] += pi * pj * w;
                    }
                }
            }
            SparseVec::from_dense(&dense)
        } else {
            let mut pairs: Vec<(u32, f64)> = Vec::with_capacity(pairs_estimate);
            for (phi, y) in data {
                nz.clear();
                nz.extend(phi.iter().copied().enumerate().filter(|p| p.1 != 0.0));
                for (a, &(i, pi)) in nz.iter().enumerate() {
                    let v = pi * y * w;
                    if v != 0.0 {
                        pairs.push((i as u32, v));
                    }
                    let base = m + self.tri_index(i, i) - i;
                    for &(j, pj) in &nz[a..] {
                        let v = pi * pj * w;
                        if v != 0.0 {
                            pairs.push(((base + j) as u32, v));
                        }
                    }
                }
            }
            let summed = SparseVec::from_pairs(pairs);
            if summed.values().iter().all(|v| *v != 0.0) {
                summed
            } else {
                SparseVec::from_pairs(
                    summed
                        .iter()
                        .filter(|p| p.1 != 0.0)
                        .map(|(i, v)| (i as u32, v))
                        .collect(),
                )
            }
        }
    }

    /// Predictive mean `φᵀμ` and variance `φᵀΛ⁻¹φ` of `f(x)` (not of `y`), or `None` if
    /// `eta` is not proper or `phi` does not have length `m`.
    pub fn predictive(&self, eta: &[f64], phi: &[f64]) -> Option<(f64, f64)> {
        if phi.len() != self.m {
            return None;
        }
        Some(self.prepare(eta)?.predictive(phi))
    }

    /// Mutual information `½ ln det(I + σ⁻² Φ Λ⁻¹ Φᵀ)` in nats between `w` and noisy
    /// samples at the feature vectors `phis` (`NaN` if `Λ` is not positive definite).
    ///
    /// # Panics
    /// If a feature vector does not have length `m`.
    pub fn mutual_information(&self, eta: &[f64], phis: &[&[f64]]) -> f64 {
        if phis.is_empty() {
            return 0.0;
        }
        match self.factor(eta) {
            Some(chol) => gain_factored(
                &chol,
                &columns(self.m, phis.iter().copied()),
                self.inv_noise_var(),
                DetForm::Auto,
            ),
            None => f64::NAN,
        }
    }

    /// The anticipated precision `Λ + σ⁻² Σ_given ΦᵀΦ` (Theorem 1(a)); `eta` must have
    /// length [`ConjugateFamily::dim`].
    ///
    /// # Panics
    /// If a feature vector does not have length `m`.
    pub fn anticipated_precision(&self, eta: &[f64], given: &[GaussianPlan]) -> DMatrix<f64> {
        let mut lam = self.precision(eta);
        let w = self.inv_noise_var();
        for g in given {
            for phi in &g.features {
                assert_eq!(phi.len(), self.m, "feature vectors must have length m = {}", self.m);
                let v = DVector::from_column_slice(phi);
                lam.ger(w, &v, &v, 1.0);
            }
        }
        lam
    }

    /// Gain of `plan` under precision `lam` (`NaN` if `lam` is not positive definite).
    fn gain_under(&self, lam: DMatrix<f64>, plan: &GaussianPlan) -> f64 {
        if plan.is_empty() {
            return 0.0;
        }
        match cholesky_pd(lam) {
            Some(chol) => gain_factored(&chol, &plan_columns(self.m, plan), self.inv_noise_var(), DetForm::Auto),
            None => f64::NAN,
        }
    }
}

impl GaussianPosterior {
    /// Number of features `m`.
    pub fn features(&self) -> usize {
        self.mean.len()
    }

    /// The posterior mean `μ`.
    pub fn mean(&self) -> &DVector<f64> {
        &self.mean
    }

    /// The lower-triangular Cholesky factor `L` of `Λ = LLᵀ`.
    pub fn cholesky_factor(&self) -> DMatrix<f64> {
        self.chol.l()
    }

    /// `ln det Λ`.
    pub fn ln_det_precision(&self) -> f64 {
        self.chol.ln_determinant()
    }

    /// Mutual information `½ ln det(I + σ⁻² Φ Λ⁻¹ Φᵀ)` in nats of the planned samples.
    ///
    /// # Panics
    /// If a feature vector does not have length `m`.
    pub fn gain(&self, plan: &GaussianPlan) -> f64 {
        self.gain_with(plan, DetForm::Auto)
    }

    /// [`Self::gain`] evaluated in a chosen determinant form.
    ///
    /// # Panics
    /// If a feature vector does not have length `m`.
    pub fn gain_with(&self, plan: &GaussianPlan, form: DetForm) -> f64 {
        if plan.is_empty() {
            return 0.0;
        }
        gain_factored(
            &self.chol,
            &plan_columns(self.features(), plan),
            self.inv_noise_var,
            form,
        )
    }

    /// [`Self::gain`] of many plans at once, bit for bit: every plan's feature vectors
    /// are whitened together in one `m × N` forward substitution (the operations of the
    /// per-plan solve in the same order on every entry, eight columns at a time), then each plan's `k × k` determinant is formed from its own
    /// columns as in [`Self::gain`]. Plans with more samples than features take the
    /// per-plan path ([`DetForm::Auto`] picks the `m × m` form for them).
    ///
    /// # Panics
    /// If a feature vector does not have length `m`.
    pub fn gains(&self, plans: &[&GaussianPlan]) -> Vec<f64> {
        let m = self.features();
        let batched = |p: &&&GaussianPlan| !p.is_empty() && p.len() <= m;
        let total: usize = plans.iter().filter(batched).map(|p| p.len()).sum();
        let mut data = Vec::with_capacity(m * total);
        for p in plans.iter().filter(batched) {
            for phi in &p.features {
                assert_eq!(phi.len(), m, "feature vectors must have length m = {m}");
                data.extend_from_slice(phi);
            }
        }
        let mut cols = DMatrix::from_vec(m, total, data);
        kernels::forward_substitute(&self.rows, m, cols.as_mut_slice());
        let mut c = 0;
        plans
            .iter()
            .map(|p| {
                if p.is_empty() {
                    0.0
                } else if p.len() > m {
                    self.gain(p)
                } else {
                    let b = cols.columns(c, p.len());
                    c += p.len();
                    det_gain(b.tr_mul(&b) * self.inv_noise_var)
                }
            })
            .collect()
    }

    /// [`Self::gain`] for feature vectors given as slices.
    ///
    /// # Panics
    /// If a feature vector does not have length `m`.
    pub fn mutual_information(&self, phis: &[&[f64]]) -> f64 {
        if phis.is_empty() {
            return 0.0;
        }
        gain_factored(
            &self.chol,
            &columns(self.features(), phis.iter().copied()),
            self.inv_noise_var,
            DetForm::Auto,
        )
    }

    /// Predictive mean `φᵀμ` and variance `φᵀΛ⁻¹φ` of `f(x)`.
    ///
    /// # Panics
    /// If `phi` does not have length `m`.
    pub fn predictive(&self, phi: &[f64]) -> (f64, f64) {
        let v = DVector::from_column_slice(phi);
        (self.mean.dot(&v), self.variance_of(v))
    }

    /// Predictive variance `φᵀΛ⁻¹φ = ‖L⁻¹φ‖²` of `f(x)`.
    ///
    /// # Panics
    /// If `phi` does not have length `m`.
    pub fn variance(&self, phi: &[f64]) -> f64 {
        self.variance_of(DVector::from_column_slice(phi))
    }

    fn variance_of(&self, mut v: DVector<f64>) -> f64 {
        assert_eq!(
            v.len(),
            self.features(),
            "feature vector must have length m = {}",
            self.features()
        );
        self.chol.l_dirty().solve_lower_triangular_unchecked_mut(&mut v);
        v.norm_squared()
    }

    /// The anticipated belief after the committed plans `given` (Theorem 1(a)): same
    /// mean, precision `Λ + σ⁻² Σ ΦᵀΦ`, by rank-one updates of the Cholesky factor.
    ///
    /// # Panics
    /// If a feature vector does not have length `m`.
    pub fn anticipate(&self, given: &[GaussianPlan]) -> GaussianPosterior {
        let m = self.features();
        let mut chol = self.chol.clone();
        for g in given {
            for phi in &g.features {
                assert_eq!(phi.len(), m, "feature vectors must have length m = {m}");
                chol.rank_one_update(&DVector::from_column_slice(phi), self.inv_noise_var);
            }
        }
        GaussianPosterior {
            rows: factor_rows(&chol),
            chol,
            mean: self.mean.clone(),
            inv_noise_var: self.inv_noise_var,
        }
    }
}

/// Cholesky factorization that also rejects non-finite or non-positive pivots.
///
/// The factor is the same bits as nalgebra's `Cholesky::new` (the lower triangle holds
/// `L`, the upper keeps `a`'s): [`cholesky_in_place`] performs nalgebra's operations on
/// every entry in nalgebra's order, rows in panels held in registers.
fn cholesky_pd(mut a: DMatrix<f64>) -> Option<Cholesky<f64, Dyn>> {
    let n = a.nrows();
    assert_eq!(a.ncols(), n, "a Cholesky factorization needs a square matrix");
    if !kernels::cholesky_in_place(a.as_mut_slice(), n) {
        return None;
    }
    if (0..n).all(|i| {
        let d = a[(i, i)];
        d.is_finite() && d > 0.0
    }) {
        Some(Cholesky::pack_dirty(a))
    } else {
        None
    }
}

/// The `m×k` matrix `Φᵀ` whose columns are the given feature vectors.
fn columns<'a>(m: usize, rows: impl ExactSizeIterator<Item = &'a [f64]>) -> DMatrix<f64> {
    let k = rows.len();
    let mut out = DMatrix::zeros(m, k);
    for (c, phi) in rows.enumerate() {
        assert_eq!(phi.len(), m, "feature vectors must have length m = {m}");
        out.column_mut(c).copy_from_slice(phi);
    }
    out
}

fn plan_columns(m: usize, plan: &GaussianPlan) -> DMatrix<f64> {
    columns(m, plan.features.iter().map(|v| v.as_slice()))
}

/// `½ ln det(I + w Φ Λ⁻¹ Φᵀ)` with `Λ = LLᵀ` and `cols = Φᵀ` (`m×k`).
fn gain_factored(chol: &Cholesky<f64, Dyn>, cols: &DMatrix<f64>, w: f64, form: DetForm) -> f64 {
    let (m, k) = cols.shape();
    if k == 0 {
        return 0.0;
    }
    let l = chol.l_dirty();
    let use_samples = match form {
        DetForm::Auto => k <= m,
        DetForm::Samples => true,
        DetForm::Features => false,
    };
    let inner = if use_samples {
        // B = L⁻¹Φᵀ (m×k); I_k + w BᵀB.
        let mut b = cols.clone();
        l.solve_lower_triangular_unchecked_mut(&mut b);
        b.tr_mul(&b) * w
    } else {
        // L⁻¹ (ΦᵀΦ) L⁻ᵀ = L⁻¹ (L⁻¹ G)ᵀ since G = ΦᵀΦ is symmetric.
        let mut x = cols * cols.transpose();
        l.solve_lower_triangular_unchecked_mut(&mut x);
        let mut c = x.transpose();
        l.solve_lower_triangular_unchecked_mut(&mut c);
        c * w
    };
    det_gain(inner)
}

/// `½ ln det(I + inner)`, `NaN` if it is not positive definite.
fn det_gain(mut inner: DMatrix<f64>) -> f64 {
    let n = inner.nrows();
    for i in 0..n {
        inner[(i, i)] += 1.0;
    }
    match Cholesky::new(inner) {
        Some(c) => 0.5 * c.ln_determinant(),
        None => f64::NAN,
    }
}

/// The rows of the lower-triangular factor, `rows[i·m + j] = L_ij` (row-major; the
/// entries above the diagonal are whatever the factorization left there).
fn factor_rows(chol: &Cholesky<f64, Dyn>) -> Vec<f64> {
    let l = chol.l_dirty();
    let m = l.nrows();
    let cols = l.as_slice();
    let mut rows = Vec::with_capacity(m * m);
    for i in 0..m {
        rows.extend(cols[i..].iter().step_by(m));
    }
    rows
}

impl ConjugateFamily for Gaussian {
    type Plan = GaussianPlan;

    fn kind(&self) -> FamilyKind {
        FamilyKind::Gaussian
    }

    fn dim(&self) -> usize {
        self.m + self.m * (self.m + 1) / 2
    }

    /// Right length, finite entries, and `Λ` positive definite (Cholesky succeeds).
    fn is_proper(&self, eta: &[f64]) -> bool {
        self.factor(eta).is_some()
    }

    /// Range and finiteness, then the precision block must be positive semidefinite:
    /// smallest eigenvalue `≥ −max(PSD_TOLERANCE, s · F32_ROUNDING) · max(1, max |entry|)`
    /// for an `s × s` block ([`PSD_TOLERANCE`], [`F32_ROUNDING`]: any f32 rounding of a
    /// semidefinite block passes), checked on the rows and columns the increment touches. A Cholesky factorization
    /// of the block shifted by the tolerance accepts quickly; only when it fails is the
    /// smallest eigenvalue computed, and it decides.
    fn check_increment(&self, inc: &SparseVec) -> Result<(), FamilyError> {
        inc.check_dim(self.dim())?;
        let m = self.m;
        // Walk the (sorted) precision entries, advancing the row pointer monotonically.
        let mut entries: Vec<(usize, usize, f64)> = Vec::new();
        let mut row = 0usize;
        let mut row_start = 0usize; // tri_index(row, row)
        for (idx, v) in inc.iter() {
            if idx < m {
                continue;
            }
            let t = idx - m;
            while t >= row_start + (m - row) {
                row_start += m - row;
                row += 1;
            }
            entries.push((row, row + (t - row_start), v));
        }
        if entries.is_empty() {
            return Ok(());
        }
        let mut support: Vec<usize> = entries.iter().flat_map(|e| [e.0, e.1]).collect();
        support.sort_unstable();
        support.dedup();
        let s = support.len();
        let pos = |i: usize| support.binary_search(&i).unwrap_or(0);
        let mut block = DMatrix::zeros(s, s);
        let mut max_abs: f64 = 0.0;
        for &(i, j, v) in &entries {
            let (a, b) = (pos(i), pos(j));
            block[(a, b)] = v;
            block[(b, a)] = v;
            max_abs = max_abs.max(v.abs());
        }
        let tol = PSD_TOLERANCE.max(s as f64 * F32_ROUNDING) * max_abs.max(1.0);
        let mut shifted = block.clone();
        for a in 0..s {
            shifted[(a, a)] += tol;
        }
        if cholesky_pd(shifted).is_some() {
            return Ok(());
        }
        let min_eig = SymmetricEigen::new(block).eigenvalues.min();
        if min_eig >= -tol {
            Ok(())
        } else {
            Err(FamilyError::Improper(format!(
                "precision block has eigenvalue {min_eig:.6e}, below the tolerance −{tol:.3e}"
            )))
        }
    }

    /// `KL(N_p ‖ N_q) = ½[tr(Λ_q Λ_p⁻¹) + (μ_q−μ_p)ᵀΛ_q(μ_q−μ_p) − m + ln det Λ_p − ln det Λ_q]`,
    /// via Cholesky factors; rounding below zero is clamped to 0 (`NaN` if improper).
    fn kl(&self, p: &[f64], q: &[f64]) -> f64 {
        let (Some(cp), Some(cq)) = (self.factor(p), self.factor(q)) else {
            return f64::NAN;
        };
        let mu_p = cp.solve(&self.info_vector(p));
        let mu_q = cq.solve(&self.info_vector(q));
        let lq = cq.l();
        // tr(Λ_q Λ_p⁻¹) = ‖L_p⁻¹ L_q‖_F².
        let mut x = lq.clone();
        cp.l_dirty().solve_lower_triangular_unchecked_mut(&mut x);
        let trace = x.norm_squared();
        let d = mu_q - mu_p;
        let quad = lq.tr_mul(&d).norm_squared();
        let kl = 0.5 * (trace - self.m as f64 + quad + cp.ln_determinant() - cq.ln_determinant());
        kl.max(0.0)
    }

    /// `½ ln det(I + σ⁻² Φ Λ⁻¹ Φᵀ)` in nats, in the smaller determinant form; 0 for an
    /// empty plan, `NaN` if `Λ` is not positive definite.
    fn gain(&self, eta: &[f64], plan: &GaussianPlan) -> f64 {
        if plan.is_empty() {
            return 0.0;
        }
        match self.factor(eta) {
            Some(chol) => gain_factored(&chol, &plan_columns(self.m, plan), self.inv_noise_var(), DetForm::Auto),
            None => f64::NAN,
        }
    }

    /// `(Σ φ (φᵀμ), Σ φ φᵀ) / σ²` (Definition 4). If `eta` is not proper the mean is
    /// undefined and only the precision block (which does not depend on `eta`) is returned.
    fn mean_increment(&self, eta: &[f64], plan: &GaussianPlan) -> SparseVec {
        match self.prepared(eta) {
            Some(post) => {
                let mu = post.mean();
                let yhat: Vec<f64> = plan
                    .features
                    .iter()
                    .map(|phi| {
                        assert_eq!(phi.len(), self.m, "feature vectors must have length m = {}", self.m);
                        phi.iter().zip(mu.iter()).map(|(a, b)| a * b).sum()
                    })
                    .collect();
                self.accumulate(plan.features.iter().map(|v| v.as_slice()).zip(yhat.iter().copied()))
            }
            None => {
                let inc = self.accumulate(plan.features.iter().map(|v| (v.as_slice(), 0.0)));
                debug_assert!(inc.indices().iter().all(|&i| i as usize >= self.m));
                inc
            }
        }
    }

    /// Gain of `plan` under the anticipated precision `Λ + σ⁻² Σ_given ΦᵀΦ`, exact by
    /// Theorem 1(a).
    fn conditional_gain(&self, eta: &[f64], plan: &GaussianPlan, given: &[GaussianPlan]) -> f64 {
        if plan.is_empty() {
            return 0.0;
        }
        if !eta.iter().all(|v| v.is_finite()) {
            return f64::NAN;
        }
        self.gain_under(self.anticipated_precision(eta, given), plan)
    }

    /// Gain of all plans' feature vectors stacked.
    fn joint_gain(&self, eta: &[f64], plans: &[GaussianPlan]) -> f64 {
        let total: usize = plans.iter().map(GaussianPlan::len).sum();
        if total == 0 {
            return 0.0;
        }
        match self.factor(eta) {
            Some(chol) => gain_factored(
                &chol,
                &columns(
                    self.m,
                    plans
                        .iter()
                        .flat_map(|p| p.features.iter().map(|v| v.as_slice()))
                        .collect::<Vec<_>>()
                        .into_iter(),
                ),
                self.inv_noise_var(),
                DetForm::Auto,
            ),
            None => f64::NAN,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * a.abs().max(b.abs()).max(1.0)
    }

    #[test]
    fn new_rejects_bad_arguments() {
        assert_eq!(Gaussian::new(0, 1.0), Err(GaussianError::NoFeatures));
        assert_eq!(Gaussian::new(2, 0.0), Err(GaussianError::BadNoise(0.0)));
        assert!(matches!(Gaussian::new(2, f64::NAN), Err(GaussianError::BadNoise(_))));
        assert!(matches!(
            Gaussian::new(2, f64::INFINITY),
            Err(GaussianError::BadNoise(_))
        ));
        assert_eq!(Gaussian::new(2, -1.0), Err(GaussianError::BadNoise(-1.0)));
        assert_eq!(
            Gaussian::new(1 << 20, 1.0),
            Err(GaussianError::TooManyFeatures(1 << 20))
        );
        let g = Gaussian::new(3, 0.5).unwrap();
        assert_eq!((g.features(), g.noise_sd(), g.dim()), (3, 0.5, 9));
        assert_eq!(g.kind(), FamilyKind::Gaussian);
    }

    #[test]
    fn tri_index_layout() {
        let g = Gaussian::new(3, 1.0).unwrap();
        let expected = [
            ((0, 0), 0),
            ((0, 1), 1),
            ((0, 2), 2),
            ((1, 1), 3),
            ((1, 2), 4),
            ((2, 2), 5),
        ];
        for ((i, j), t) in expected {
            assert_eq!(g.tri_index(i, j), t);
            assert_eq!(g.tri_index(j, i), t);
            assert_eq!(g.precision_index(i, j), 3 + t);
        }
        for m in 1..=9 {
            let g = Gaussian::new(m, 1.0).unwrap();
            let mut seen = Vec::new();
            for i in 0..m {
                for j in i..m {
                    let t = g.tri_index(i, j);
                    assert_eq!(t, i * m - i * i.saturating_sub(1) / 2 + (j - i));
                    seen.push(t);
                }
            }
            // Row-major order: consecutive and bijective onto 0..m(m+1)/2.
            assert_eq!(seen, (0..m * (m + 1) / 2).collect::<Vec<_>>());
        }
    }

    #[test]
    fn prior_layout_and_accessors() {
        let g = Gaussian::new(2, 1.0).unwrap();
        let lam = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 3.0]);
        let eta = g.prior(&[1.0, -1.0], &lam);
        assert_eq!(eta, vec![1.5, -2.5, 2.0, 0.5, 3.0]);
        assert_eq!(g.precision(&eta), lam);
        assert_eq!(g.info_vector(&eta).as_slice(), &[1.5, -2.5]);
        let mu = g.mean(&eta).unwrap();
        assert!((mu[0] - 1.0).abs() < 1e-15 && (mu[1] + 1.0).abs() < 1e-15);
        assert_eq!(g.prior_isotropic(4.0), vec![0.0, 0.0, 4.0, 0.0, 4.0]);
    }

    #[test]
    fn scalar_gain_and_predictive_by_hand() {
        let (lambda, sigma, phi) = (2.5, 0.3, 1.7);
        let g = Gaussian::new(1, sigma).unwrap();
        let eta = vec![lambda * 0.4, lambda]; // μ = 0.4
        let plan = GaussianPlan::new(vec![vec![phi]]);
        let expect = 0.5 * (1.0 + phi * phi / (lambda * sigma * sigma)).ln();
        assert!(close(g.gain(&eta, &plan), expect, 1e-14));
        let post = g.prepare(&eta).unwrap();
        for form in [DetForm::Auto, DetForm::Samples, DetForm::Features] {
            assert!(close(post.gain_with(&plan, form), expect, 1e-14));
        }
        let (mean, var) = g.predictive(&eta, &[phi]).unwrap();
        assert!(close(mean, phi * 0.4, 1e-15));
        assert!(close(var, phi * phi / lambda, 1e-15));
        // Two samples at the same place: ½ ln(1 + 2φ²/(λσ²)).
        let two = GaussianPlan::new(vec![vec![phi], vec![phi]]);
        let expect2 = 0.5 * (1.0 + 2.0 * phi * phi / (lambda * sigma * sigma)).ln();
        assert!(close(g.gain(&eta, &two), expect2, 1e-14));
        // Conditional gain of the second given the first.
        let cond = g.conditional_gain(&eta, &plan, std::slice::from_ref(&plan));
        let expect_c = 0.5 * (1.0 + phi * phi / ((lambda + phi * phi / (sigma * sigma)) * sigma * sigma)).ln();
        assert!(close(cond, expect_c, 1e-14));
        assert!(close(cond + g.gain(&eta, &plan), expect2, 1e-14));
    }

    #[test]
    fn scalar_kl_by_hand() {
        let g = Gaussian::new(1, 1.0).unwrap();
        let (a, lp, b, lq): (f64, f64, f64, f64) = (0.3, 2.0, -0.5, 5.0);
        let p = vec![a * lp, lp];
        let q = vec![b * lq, lq];
        let expect = 0.5 * (lq / lp + lq * (a - b) * (a - b) - 1.0 + (lp / lq).ln());
        assert!(close(g.kl(&p, &q), expect, 1e-14));
        assert_eq!(g.kl(&p, &p), 0.0);
    }

    #[test]
    fn empty_plans_give_zero() {
        let g = Gaussian::new(3, 0.2).unwrap();
        let eta = g.prior_isotropic(1.0);
        let empty = GaussianPlan::default();
        assert_eq!(g.gain(&eta, &empty), 0.0);
        assert_eq!(g.conditional_gain(&eta, &empty, &[]), 0.0);
        assert_eq!(g.joint_gain(&eta, &[]), 0.0);
        assert_eq!(g.joint_gain(&eta, &[empty.clone(), empty.clone()]), 0.0);
        assert_eq!(g.mutual_information(&eta, &[]), 0.0);
        assert!(g.mean_increment(&eta, &empty).is_empty());
        assert!(g.increment(&[]).is_empty());
        assert_eq!(g.prepare(&eta).unwrap().gain(&empty), 0.0);
    }

    #[test]
    fn sparse_features_give_sparse_increments() {
        let g = Gaussian::new(4, 0.5).unwrap();
        let phi = [0.0, 2.0, 0.0, -1.0];
        let inc = g.increment(&[(&phi, 3.0)]);
        // h: indices 1, 3; Λ: (1,1), (1,3), (3,3).
        let expected = vec![
            (1, 2.0 * 3.0 * 4.0),
            (3, -3.0 * 4.0),
            (g.precision_index(1, 1), 16.0),
            (g.precision_index(1, 3), -8.0),
            (g.precision_index(3, 3), 4.0),
        ];
        assert_eq!(inc.iter().collect::<Vec<_>>(), expected);
        // y = 0 leaves the information vector out.
        let inc0 = g.increment(&[(&phi, 0.0)]);
        assert_eq!(inc0.nnz(), 3);
        assert!(inc0.indices().iter().all(|&i| i >= 4));
        assert!(g.check_increment(&inc).is_ok());
        // Dense accumulator path (many samples) gives the same result as the sparse one.
        let data: Vec<(&[f64], f64)> = (0..20).map(|_| (&phi[..], 3.0)).collect();
        let big = g.increment(&data);
        let mut expect = inc.to_dense(g.dim());
        expect.iter_mut().for_each(|v| *v *= 20.0);
        for (a, b) in big.to_dense(g.dim()).iter().zip(&expect) {
            assert!(close(*a, *b, 1e-14));
        }
        assert_eq!(big.nnz(), inc.nnz());
    }

    /// A leg's low-rank precision increment rounded to f32 entry by entry (what the f32
    /// wire encoding delivers) passes the semidefiniteness check; one with an eigenvalue
    /// of −1e-3 of its largest entry does not.
    #[test]
    fn f32_rounded_low_rank_increments_pass_the_psd_check() {
        let m = 144;
        let g = Gaussian::new(m, 0.1).unwrap();
        let centres: Vec<(f64, f64)> = (0..m)
            .map(|k| ((k % 12) as f64 / 11.0, (k / 12) as f64 / 11.0))
            .collect();
        let phi = |x: (f64, f64)| -> Vec<f64> {
            centres
                .iter()
                .map(|c| (-((x.0 - c.0).powi(2) + (x.1 - c.1).powi(2)) / (2.0 * 0.12f64.powi(2))).exp())
                .collect()
        };
        let xs: Vec<Vec<f64>> = (0..5)
            .map(|i| phi((0.1 + 0.17 * i as f64, 0.33 + 0.05 * i as f64)))
            .collect();
        let data: Vec<(&[f64], f64)> = xs.iter().map(|x| (&x[..], 0.7)).collect();
        let inc = g.increment(&data);
        let rounded = SparseVec::from_pairs(inc.iter().map(|(k, v)| (k as u32, f64::from(v as f32))).collect());
        assert!(
            rounded.iter().zip(inc.iter()).any(|(a, b)| a.1 != b.1),
            "rounding changed nothing"
        );
        assert!(g.check_increment(&inc).is_ok());
        assert!(g.check_increment(&rounded).is_ok(), "{:?}", g.check_increment(&rounded));
        // Minus 1e-3 of the largest entry on the diagonal of the corner feature, which
        // the samples barely touch: indefinite beyond any rounding.
        let max = inc.iter().map(|(_, v)| v.abs()).fold(0.0, f64::max);
        let corner = g.precision_index(m - 1, m - 1) as u32;
        let mut pairs: Vec<(u32, f64)> = inc.iter().map(|(k, v)| (k as u32, v)).collect();
        match pairs.iter_mut().find(|p| p.0 == corner) {
            Some(p) => {
                assert!(p.1 < 1e-6 * max, "the corner is touched: {}", p.1);
                p.1 -= 1e-3 * max;
            }
            None => pairs.push((corner, -1e-3 * max)),
        }
        pairs.sort_by_key(|p| p.0);
        assert!(g.check_increment(&SparseVec::from_pairs(pairs)).is_err());
    }

    #[test]
    fn improper_inputs_are_handled() {
        let g = Gaussian::new(2, 1.0).unwrap();
        let good = g.prior_isotropic(1.0);
        assert!(g.is_proper(&good));
        assert!(!g.is_proper(&good[..4]));
        let mut nan = good.clone();
        nan[0] = f64::NAN;
        assert!(!g.is_proper(&nan));
        let indefinite = vec![0.0, 0.0, 1.0, 2.0, 1.0]; // [[1,2],[2,1]]
        assert!(!g.is_proper(&indefinite));
        let singular = vec![0.0, 0.0, 1.0, 1.0, 1.0];
        assert!(!g.is_proper(&singular));
        assert!(g.mean(&indefinite).is_none());
        assert!(g.prepare(&indefinite).is_none());
        assert!(g.predictive(&indefinite, &[1.0, 0.0]).is_none());
        assert!(g.predictive(&good, &[1.0]).is_none());
        assert!(g.mean(&[1.0]).is_none());
        let plan = GaussianPlan::new(vec![vec![1.0, 0.0]]);
        assert!(g.gain(&indefinite, &plan).is_nan());
        assert!(g.kl(&indefinite, &good).is_nan());
        // The mean increment of an improper belief is its precision block alone.
        let inc = g.mean_increment(&indefinite, &plan);
        assert_eq!(inc.iter().collect::<Vec<_>>(), vec![(g.precision_index(0, 0), 1.0)]);
    }

    #[test]
    fn check_increment_cases() {
        let g = Gaussian::new(3, 1.0).unwrap();
        // Pure information-vector increments are unconstrained.
        assert!(
            g.check_increment(&SparseVec::from_dense(&[-5.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
                .is_ok()
        );
        // A negative diagonal entry is not PSD.
        let neg = SparseVec::from_pairs(vec![(g.precision_index(1, 1) as u32, -1.0)]);
        assert!(matches!(g.check_increment(&neg), Err(FamilyError::Improper(_))));
        // An off-diagonal entry alone is indefinite.
        let off = SparseVec::from_pairs(vec![(g.precision_index(0, 2) as u32, 0.5)]);
        assert!(matches!(g.check_increment(&off), Err(FamilyError::Improper(_))));
        // A rank-one PSD block with rounding is accepted; within-tolerance negativity too.
        let ok = SparseVec::from_pairs(vec![
            (g.precision_index(0, 0) as u32, 1.0),
            (g.precision_index(0, 2) as u32, 1.0),
            (g.precision_index(2, 2) as u32, 1.0 - 1e-12),
        ]);
        assert!(g.check_increment(&ok).is_ok());
        let bad = SparseVec::from_pairs(vec![
            (g.precision_index(0, 0) as u32, 1.0),
            (g.precision_index(0, 2) as u32, 1.0),
            (g.precision_index(2, 2) as u32, 1.0 - 1e-6),
        ]);
        assert!(g.check_increment(&bad).is_err());
        assert!(matches!(
            g.check_increment(&SparseVec::from_pairs(vec![(9, 1.0)])),
            Err(FamilyError::IndexOutOfRange { index: 9, dim: 9 })
        ));
        assert!(matches!(
            g.check_increment(&SparseVec::from_pairs(vec![(4, f64::INFINITY)])),
            Err(FamilyError::NonFinite { .. })
        ));
    }

    #[test]
    fn anticipate_matches_conditional_gain() {
        let g = Gaussian::new(3, 0.4).unwrap();
        let lam = DMatrix::from_row_slice(3, 3, &[2.0, 0.3, -0.1, 0.3, 1.5, 0.2, -0.1, 0.2, 1.0]);
        let eta = g.prior(&[0.5, -0.2, 1.0], &lam);
        let given = [GaussianPlan::new(vec![vec![1.0, 0.5, -0.3], vec![0.2, -1.0, 0.7]])];
        let plan = GaussianPlan::new(vec![vec![0.3, 0.3, 0.9]]);
        let post = g.prepare(&eta).unwrap().anticipate(&given);
        assert!(close(post.gain(&plan), g.conditional_gain(&eta, &plan, &given), 1e-13));
        assert_eq!(post.mean(), g.prepare(&eta).unwrap().mean());
    }
}
