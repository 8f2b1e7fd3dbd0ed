//! The two dense kernels of Gaussian planning: the Cholesky factorization of a precision
//! and the forward substitution of many feature vectors against its factor.
//!
//! Both give the same bits as nalgebra's `Cholesky::new` and
//! `solve_lower_triangular_unchecked_mut`: every entry sees nalgebra's operations
//! (separate IEEE multiplications and subtractions, no fused multiply-add, no
//! reassociation) in nalgebra's order. They are faster because they keep a panel of
//! entries in registers across the inner loop, so that it runs over contiguous memory in
//! vector registers. On x86-64 CPUs with AVX2 (detected at run time) the same code is
//! compiled for 256-bit registers, and with AVX-512F for 512-bit ones; elsewhere for the
//! baseline (SSE2). IEEE arithmetic is
//! the same at every vector width, so the two paths agree bit for bit (tested).

/// Entries kept in registers at once (rows of a column, or columns of a row).
const PANEL: usize = 8;

/// Rows of the factor a forward substitution advances together.
const BLOCK: usize = 4;

/// An instruction set a kernel is compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// The target's baseline (SSE2 on x86-64).
    Portable,
    /// AVX2: 256-bit registers.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// AVX-512F: 512-bit registers.
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Isa {
    /// Every instruction set this CPU runs, the baseline first.
    pub fn available() -> Vec<Isa> {
        #[allow(unused_mut)]
        let mut out = vec![Isa::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                out.push(Isa::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                out.push(Isa::Avx512);
            }
        }
        out
    }

    /// The instruction set the kernels use: the widest this CPU runs, unless
    /// [`use_isa`] chose another.
    pub fn best() -> Isa {
        static BEST: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
        let widest = *BEST.get_or_init(|| *Isa::available().last().expect("the baseline"));
        match CHOSEN.load(std::sync::atomic::Ordering::Relaxed) {
            0 => widest,
            k => Isa::available().get(k as usize - 1).copied().unwrap_or(widest),
        }
    }
}

/// The index + 1 in [`Isa::available`] chosen by [`use_isa`] (0: the widest).
static CHOSEN: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

/// Make this process's kernels use `isa` (`None`: the widest available), for benchmarks
/// that compare instruction sets in one run; the results are the same bits either way.
/// An instruction set this CPU lacks is refused.
pub fn use_isa(isa: Option<Isa>) -> Result<(), Isa> {
    let k = match isa {
        None => 0,
        Some(i) => Isa::available().iter().position(|a| *a == i).ok_or(i)? + 1,
    };
    CHOSEN.store(k as u8, std::sync::atomic::Ordering::Relaxed);
    Ok(())
}

/// Factor the symmetric positive definite `n × n` matrix `a` (column-major; only the
/// lower triangle is read) in place: afterwards its lower triangle is `L` with
/// `a = LLᵀ`, and its strict upper triangle is untouched. Returns `false`, leaving `a`
/// partly overwritten, at the first pivot that is zero, negative or NaN (nalgebra's
/// `Cholesky::new` returns `None` there).
pub(super) fn cholesky_in_place(a: &mut [f64], n: usize) -> bool {
    cholesky_with(Isa::best(), a, n)
}

/// `X ← L⁻¹X` for the `m × N` matrix `x` (column-major) and the lower-triangular `L`
/// given by its rows (`rows[j·m + i] = L_ji`, `i ≤ j`; the rest is not read).
pub(super) fn forward_substitute(rows: &[f64], m: usize, x: &mut [f64]) {
    forward_substitute_with(Isa::best(), rows, m, x)
}

/// [`cholesky_in_place`] compiled for `isa`, which must be one of [`Isa::available`].
pub(super) fn cholesky_with(isa: Isa, a: &mut [f64], n: usize) -> bool {
    match isa {
        Isa::Portable => cholesky_generic(a, n),
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => {
            assert!(std::arch::is_x86_feature_detected!("avx2"));
            #[allow(unsafe_code)]
            // SAFETY: the CPU supports AVX2, checked just above.
            unsafe {
                cholesky_avx2(a, n)
            }
        }
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => {
            assert!(std::arch::is_x86_feature_detected!("avx512f"));
            #[allow(unsafe_code)]
            // SAFETY: the CPU supports AVX-512F, checked just above.
            unsafe {
                cholesky_avx512(a, n)
            }
        }
    }
}

/// [`forward_substitute`] compiled for `isa`, which must be one of [`Isa::available`].
pub(super) fn forward_substitute_with(isa: Isa, rows: &[f64], m: usize, x: &mut [f64]) {
    match isa {
        Isa::Portable => forward_substitute_generic(rows, m, x),
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => {
            assert!(std::arch::is_x86_feature_detected!("avx2"));
            #[allow(unsafe_code)]
            // SAFETY: the CPU supports AVX2, checked just above.
            unsafe {
                forward_substitute_avx2(rows, m, x)
            }
        }
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => {
            assert!(std::arch::is_x86_feature_detected!("avx512f"));
            #[allow(unsafe_code)]
            // SAFETY: the CPU supports AVX-512F, checked just above.
            unsafe {
                forward_substitute_avx512(rows, m, x)
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn cholesky_avx2(a: &mut [f64], n: usize) -> bool {
    cholesky_generic(a, n)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn forward_substitute_avx2(rows: &[f64], m: usize, x: &mut [f64]) {
    forward_substitute_generic(rows, m, x)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn cholesky_avx512(a: &mut [f64], n: usize) -> bool {
    cholesky_generic(a, n)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn forward_substitute_avx512(rows: &[f64], m: usize, x: &mut [f64]) {
    forward_substitute_generic(rows, m, x)
}

/// nalgebra's left-looking factorization: for each column `j`, for `k = 0..j` in turn,
/// `a_ij ← a_ij + (−L_jk)·L_ik` on the rows `i ≥ j` (nalgebra's `axpy`, whose
/// `a·x·1 + 1·y` is that sum exactly), then `L_jj = √a_jj` and `L_ij = a_ij / L_jj`.
/// Here each panel of rows accumulates over `k` in registers instead of sweeping the
/// column once per `k`; each entry's sequence of operations is unchanged.
#[inline(always)]
fn cholesky_generic(a: &mut [f64], n: usize) -> bool {
    assert_eq!(a.len(), n * n, "a Cholesky factorization needs an n × n matrix");
    for j in 0..n {
        let (done, rest) = a.split_at_mut(j * n);
        let col_j = &mut rest[..n];
        let mut i = j;
        // BLOCK panels at once: independent chains of additions sharing each `L_jk`.
        while n - i >= BLOCK * PANEL {
            let mut acc = [[0.0; PANEL]; BLOCK];
            for (b, a) in acc.iter_mut().enumerate() {
                a.copy_from_slice(&col_j[i + b * PANEL..i + (b + 1) * PANEL]);
            }
            let [mut a0, mut a1, mut a2, mut a3] = acc;
            for col_k in done.chunks_exact(n) {
                let f = -col_k[j];
                let seg: &[f64; BLOCK * PANEL] = col_k[i..i + BLOCK * PANEL].try_into().expect("full panels");
                for p in 0..PANEL {
                    a0[p] += f * seg[p];
                    a1[p] += f * seg[PANEL + p];
                    a2[p] += f * seg[2 * PANEL + p];
                    a3[p] += f * seg[3 * PANEL + p];
                }
            }
            for (b, a) in [a0, a1, a2, a3].iter().enumerate() {
                col_j[i + b * PANEL..i + (b + 1) * PANEL].copy_from_slice(a);
            }
            i += BLOCK * PANEL;
        }
        while i < n {
            let w = (n - i).min(PANEL);
            let mut acc = [0.0; PANEL];
            acc[..w].copy_from_slice(&col_j[i..i + w]);
            if w == PANEL {
                for col_k in done.chunks_exact(n) {
                    let f = -col_k[j];
                    let seg: &[f64; PANEL] = col_k[i..i + PANEL].try_into().expect("a full panel");
                    for p in 0..PANEL {
                        acc[p] += f * seg[p];
                    }
                }
            } else {
                for col_k in done.chunks_exact(n) {
                    let f = -col_k[j];
                    for (v, l) in acc[..w].iter_mut().zip(&col_k[i..i + w]) {
                        *v += f * l;
                    }
                }
            }
            col_j[i..i + w].copy_from_slice(&acc[..w]);
            i += w;
        }
        let d = a[j * n + j];
        // nalgebra: a zero pivot, or one `try_sqrt` refuses (negative or NaN), fails.
        if d == 0.0 || d.is_nan() || d < 0.0 {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for v in &mut a[j * n + j + 1..(j + 1) * n] {
            *v /= d;
        }
    }
    true
}

/// Every entry sees the operations of nalgebra's `solve_lower_triangular_unchecked_mut`
/// in the same order, `x_j = (b_j − x_0 L_j0 − x_1 L_j1 − … − x_{j−1} L_{j,j−1}) / L_jj`;
/// the columns go through in panels of [`PANEL`], row-major, so that the inner loop runs
/// over the panel's columns with `L_ji` fixed.
#[inline(always)]
fn forward_substitute_generic(rows: &[f64], m: usize, x: &mut [f64]) {
    debug_assert_eq!(rows.len(), m * m);
    debug_assert_eq!(x.len() % m.max(1), 0);
    let mut xt = vec![0.0; m * PANEL];
    for panel in x.chunks_mut(m * PANEL) {
        let width = panel.len() / m;
        if width < PANEL {
            // A full panel overwrites every entry below; a short one leaves padding.
            xt.iter_mut().for_each(|v| *v = 0.0);
        }
        for (p, col) in panel.chunks_exact(m).enumerate() {
            for (i, v) in col.iter().enumerate() {
                xt[i * PANEL + p] = *v;
            }
        }
        // Rows j0..j0+r (r ≤ BLOCK) at once: their sums over the solved entries
        // x_0..x_{j0−1} share each load of x_i and run as r independent chains (one
        // row's chain of dependent subtractions alone is latency-bound); then each row
        // in turn takes x_{j0}..x_{j−1}, as they are solved, and divides. Row j still
        // subtracts x_0 L_j0, x_1 L_j1, … in that order.
        let mut j0 = 0;
        while j0 < m {
            let r = (m - j0).min(BLOCK);
            let (done, rest) = xt.split_at_mut(j0 * PANEL);
            let mut acc = [[0.0; PANEL]; BLOCK];
            for (k, a) in acc.iter_mut().enumerate().take(r) {
                a.copy_from_slice(&rest[k * PANEL..(k + 1) * PANEL]);
            }
            if r == BLOCK {
                let row = |k: usize| &rows[(j0 + k) * m..(j0 + k) * m + j0];
                let [mut a0, mut a1, mut a2, mut a3] = acc;
                let ls = row(0).iter().zip(row(1)).zip(row(2).iter().zip(row(3)));
                for (xi, ((&l0, &l1), (&l2, &l3))) in done.chunks_exact(PANEL).zip(ls) {
                    let xi: &[f64; PANEL] = xi.try_into().expect("a full panel");
                    for p in 0..PANEL {
                        a0[p] -= xi[p] * l0;
                        a1[p] -= xi[p] * l1;
                        a2[p] -= xi[p] * l2;
                        a3[p] -= xi[p] * l3;
                    }
                }
                acc = [a0, a1, a2, a3];
            } else {
                for (k, a) in acc.iter_mut().enumerate().take(r) {
                    let row = &rows[(j0 + k) * m..(j0 + k) * m + j0];
                    for (xi, &lji) in done.chunks_exact(PANEL).zip(row) {
                        for p in 0..PANEL {
                            a[p] -= xi[p] * lji;
                        }
                    }
                }
            }
            for k in 0..r {
                let row = &rows[(j0 + k) * m..(j0 + k + 1) * m];
                let mut a = acc[k];
                for (i, xi) in rest[..k * PANEL].chunks_exact(PANEL).enumerate() {
                    let lji = row[j0 + i];
                    for p in 0..PANEL {
                        a[p] -= xi[p] * lji;
                    }
                }
                let d = row[j0 + k];
                for p in 0..PANEL {
                    rest[k * PANEL + p] = a[p] / d;
                }
            }
            j0 += r;
        }
        for (p, col) in panel.chunks_exact_mut(m).enumerate().take(width) {
            for (i, v) in col.iter_mut().enumerate() {
                *v = xt[i * PANEL + p];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Cholesky, DMatrix};
    use proptest::prelude::*;

    use super::*;

    /// A random symmetric positive definite matrix `BBᵀ + δI` (lower and upper both set).
    fn spd(n: usize, seed: &[f64], ridge: f64) -> DMatrix<f64> {
        let b = DMatrix::from_fn(n, n + 2, |i, j| {
            seed[(i * 7 + j * 13) % seed.len()] * ((i + 2 * j) as f64).sin()
        });
        let mut a = &b * b.transpose();
        for i in 0..n {
            a[(i, i)] += ridge;
        }
        a
    }

    fn bits(m: &DMatrix<f64>) -> Vec<u64> {
        m.iter().map(|v| v.to_bits()).collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        /// Both compiled paths give nalgebra's factor bit for bit (upper triangle too).
        #[test]
        fn cholesky_is_nalgebras_bit_for_bit(
            n in 1usize..72,
            seed in proptest::collection::vec(-3.0f64..3.0, 5..30),
            ridge in 1e-6f64..10.0,
        ) {
            let a = spd(n, &seed, ridge);
            let want = Cholesky::new(a.clone()).expect("SPD").unpack_dirty();
            for isa in Isa::available() {
                let mut got = a.clone();
                prop_assert!(cholesky_with(isa, got.as_mut_slice(), n), "{:?} refused an SPD matrix", isa);
                prop_assert_eq!(bits(&got), bits(&want), "{:?}", isa);
            }
        }

        /// Both compiled paths solve as nalgebra's vector solve does, bit for bit.
        #[test]
        fn forward_substitution_is_nalgebras_bit_for_bit(
            n in 1usize..40,
            cols in 1usize..20,
            seed in proptest::collection::vec(-3.0f64..3.0, 5..30),
        ) {
            let l = Cholesky::new(spd(n, &seed, 0.5)).expect("SPD").l();
            let rows = l.transpose().as_slice().to_vec();
            let b = DMatrix::from_fn(n, cols, |i, j| seed[(3 * i + j) % seed.len()] + (i * j) as f64 * 0.01);
            let mut want = b.clone();
            for mut c in want.column_iter_mut() {
                l.solve_lower_triangular_unchecked_mut(&mut c);
            }
            for isa in Isa::available() {
                let mut got = b.clone();
                forward_substitute_with(isa, &rows, n, got.as_mut_slice());
                prop_assert_eq!(bits(&got), bits(&want), "{:?}", isa);
            }
        }
    }

    #[test]
    fn cholesky_refuses_what_nalgebra_refuses() {
        // Indefinite, singular, and NaN pivots.
        for a in [
            DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]),
            DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]),
            DMatrix::from_row_slice(2, 2, &[f64::NAN, 0.0, 0.0, 1.0]),
            DMatrix::from_row_slice(1, 1, &[-0.0]),
        ] {
            let n = a.nrows();
            assert!(Cholesky::new(a.clone()).is_none());
            for isa in Isa::available() {
                assert!(!cholesky_with(isa, a.clone().as_mut_slice(), n), "{isa:?}");
            }
        }
    }
}
