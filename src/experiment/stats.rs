//! Statistics the experiments report (paper, Sec. 8 "Design"): mean with a 95%
//! Student-t confidence interval, and the paired Wilcoxon signed-rank test.

use statrs::distribution::{ContinuousCDF, Normal, StudentsT};

/// Mean and half-width of its two-sided 95% confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MeanCi {
    /// Sample mean.
    pub mean: f64,
    /// Half-width `t_{0.975, n−1} · s / √n` (0 for fewer than two samples).
    pub half_width: f64,
    /// Number of samples.
    pub n: usize,
}

/// Mean ± 95% CI of `xs`.
pub fn mean_ci(xs: &[f64]) -> MeanCi {
    let n = xs.len();
    if n == 0 {
        return MeanCi {
            mean: f64::NAN,
            half_width: f64::NAN,
            n,
        };
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return MeanCi {
            mean,
            half_width: 0.0,
            n,
        };
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let t = StudentsT::new(0.0, 1.0, (n - 1) as f64)
        .expect("n >= 2 gives positive degrees of freedom")
        .inverse_cdf(0.975);
    MeanCi {
        mean,
        half_width: t * (var / n as f64).sqrt(),
        n,
    }
}

/// The median of `xs` (the mean of the two middle values for an even count; NaN when
/// empty). NaN values sort last.
pub fn median(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Result of a two-sided paired Wilcoxon signed-rank test.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Wilcoxon {
    /// `min(W⁺, W⁻)`, the statistic scipy reports.
    pub statistic: f64,
    /// Number of nonzero differences used.
    pub n: usize,
    /// Two-sided p-value.
    pub p_value: f64,
    /// Whether the p-value is exact (small samples without ties) or the normal
    /// approximation with tie and continuity corrections.
    pub exact: bool,
}

/// Paired Wilcoxon signed-rank test of the differences `d` (zeros dropped, ties given
/// average ranks). Exact null distribution for up to 25 nonzero differences without
/// ties, otherwise the normal approximation with tie and continuity corrections.
pub fn wilcoxon_signed_rank(d: &[f64]) -> Wilcoxon {
    let mut nz: Vec<f64> = d.iter().copied().filter(|x| *x != 0.0 && !x.is_nan()).collect();
    let n = nz.len();
    if n == 0 {
        return Wilcoxon {
            statistic: 0.0,
            n,
            p_value: 1.0,
            exact: true,
        };
    }
    nz.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    let mut ranks = vec![0.0; n];
    let mut tie_term = 0.0;
    let mut has_ties = false;
    let mut i = 0;
    while i < n {
        let mut j = i + 1;
        while j < n && nz[j].abs() == nz[i].abs() {
            j += 1;
        }
        let avg = (i + j + 1) as f64 / 2.0;
        ranks[i..j].iter_mut().for_each(|r| *r = avg);
        let t = (j - i) as f64;
        if j - i > 1 {
            has_ties = true;
            tie_term += t * t * t - t;
        }
        i = j;
    }
    let w_plus: f64 = nz.iter().zip(&ranks).filter(|(x, _)| **x > 0.0).map(|(_, r)| r).sum();
    let total = (n * (n + 1)) as f64 / 2.0;
    let w_minus = total - w_plus;
    let statistic = w_plus.min(w_minus);
    if n <= 25 && !has_ties {
        // Exact: number of subsets of {1..n} with rank sum s, by dynamic programming.
        let max = n * (n + 1) / 2;
        let mut counts = vec![0f64; max + 1];
        counts[0] = 1.0;
        for k in 1..=n {
            for s in (k..=max).rev() {
                counts[s] += counts[s - k];
            }
        }
        let all = 2f64.powi(n as i32);
        let tail: f64 = counts[..=(statistic as usize)].iter().sum::<f64>() / all;
        return Wilcoxon {
            statistic,
            n,
            p_value: (2.0 * tail).min(1.0),
            exact: true,
        };
    }
    let mean = total / 2.0;
    let var = (n * (n + 1) * (2 * n + 1)) as f64 / 24.0 - tie_term / 48.0;
    let z = ((statistic - mean).abs() - 0.5).max(0.0) / var.sqrt();
    let normal = Normal::new(0.0, 1.0).expect("standard normal");
    Wilcoxon {
        statistic,
        n,
        p_value: (2.0 * normal.sf(z)).min(1.0),
        exact: false,
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    use super::*;

    // Reference values from scipy 1.17.1: stats.wilcoxon(d, zero_method='wilcox',
    // correction=True, method='approx') and method='exact'; stats.t.ppf(0.975, df).
    #[test]
    fn matches_scipy_normal_approximation_with_ties_and_zeros() {
        let d = [1.5, -0.3, 2.2, 0.0, 0.9, -1.1, 3.0, 0.4, 0.4, -0.2, 1.7, 2.5];
        let w = wilcoxon_signed_rank(&d);
        assert_eq!(w.statistic, 9.0);
        assert_eq!(w.n, 11);
        assert!(!w.exact);
        // statrs' erfc agrees with scipy's to about 1e-10 relative.
        assert!((w.p_value / 0.036578478167900295 - 1.0).abs() < 1e-9, "{}", w.p_value);
    }

    #[test]
    fn matches_scipy_exact() {
        let d = [0.5, 1.2, -0.7, 2.1, 0.3, 1.9, -0.4, 0.8, 1.1, 2.6];
        let w = wilcoxon_signed_rank(&d);
        assert_eq!(w.statistic, 6.0);
        assert!(w.exact);
        assert!((w.p_value - 0.02734375).abs() < 1e-15, "{}", w.p_value);
    }

    #[test]
    fn symmetric_differences_give_p_one() {
        let d = [1.0, -1.0, 2.0, -2.0, 3.0, -3.0];
        assert!(wilcoxon_signed_rank(&d).p_value > 0.99);
        assert_eq!(wilcoxon_signed_rank(&[0.0, -0.0]).p_value, 1.0);
    }

    #[test]
    fn t_interval_matches_scipy_quantile() {
        let xs: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let ci = mean_ci(&xs);
        let sd = (xs.iter().map(|x| (x - 4.5f64).powi(2)).sum::<f64>() / 9.0).sqrt();
        assert_eq!(ci.mean, 4.5);
        assert!((ci.half_width - 2.262157162798205 * sd / 10f64.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn matches_scipy_large_sample() {
        // numpy default_rng(1).normal(0.5, 1, 200).round(2); scipy p = 6.766499933010771e-10.
        let d = [
            0.85, 1.32, 0.83, -0.8, 1.41, 0.95, -0.04, 1.08, 0.86, 0.79, 0.53, 1.05, -0.24, 0.34, 0.02, 1.1, 0.54,
            0.21, -0.28, 0.24, 0.51, 0.22, 1.79, 1.51, -2.21, -1.39, 0.33, 0.08, 0.71, 0.72, 2.62, -0.61, 0.12, 2.54,
            1.15, 1.16, -0.01, -1.15, 0.67, 0.61, -0.73, -0.18, 0.43, -0.44, 0.4, 0.6, 0.54, -0.01, 1.09, 1.39, 0.82,
            -0.32, 1.23, -0.0, 1.38, -0.57, 1.41, 0.48, -0.75, 0.19, 0.55, 0.77, -0.48, -0.61, 0.7, 0.03, 0.74, 1.26,
            -1.15, 0.75, 1.72, 0.2, -0.31, 1.25, 0.75, 1.4, 0.15, -0.98, 0.39, 0.05, 1.28, 0.69, -1.13, -0.7, 1.38,
            1.18, -0.14, 0.5, 0.95, 0.97, 1.38, 0.76, 0.41, 0.24, 1.56, -1.75, 0.36, 0.53, -0.93, 0.83, -0.15, 1.36,
            0.37, 1.17, 1.72, 0.88, -0.38, -1.01, 2.25, 0.39, -0.19, 0.64, 0.31, 1.35, 0.53, 0.51, -0.21, 0.97, -0.53,
            1.17, 2.02, -1.02, -1.97, 1.12, 3.05, -0.5, -0.75, 1.09, -0.34, -0.01, 0.15, 1.03, 0.09, 0.78, 0.32, -0.34,
            0.18, -0.45, 0.51, -0.62, -0.59, 1.96, 0.45, 0.45, 1.01, 0.08, 0.27, 0.93, 0.78, -0.66, 1.33, -0.09, -0.56,
            -0.4, 0.11, 2.13, -0.68, 0.66, -1.64, 0.5, 1.4, 0.26, -0.13, 0.73, 1.2, 1.16, 2.47, 0.71, -0.09, 0.37,
            0.43, 0.61, 0.47, 0.67, -1.17, 1.33, -0.07, -0.67, 1.14, 1.82, 0.99, 0.66, -0.43, 3.37, 1.38, -0.64, -0.28,
            0.59, -1.05, 0.67, 0.04, 1.73, 1.46, -2.21, 0.54, -1.12, 1.61, 0.67, 1.05, -0.57,
        ];
        let w = wilcoxon_signed_rank(&d);
        assert_eq!(w.statistic, 4929.5);
        assert!((w.p_value / 6.766499933010771e-10 - 1.0).abs() < 1e-9, "{}", w.p_value);
    }
}
