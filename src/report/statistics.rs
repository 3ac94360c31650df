//! Statistics over seeds that one runaway seed cannot carry: the median, the interquartile range,
//! a bootstrap confidence interval of the median, and the Wilcoxon signed-rank test for paired
//! comparisons of two schemes on the same seeds. Pure functions of their inputs (the bootstrap's
//! generator is seeded by the caller), no I/O.
//!
//! - **Quantiles** are the linear interpolation between order statistics, Hyndman & Fan's
//!   definition 7 (R's default, NumPy's `linear`): q(p) = x₍⌊h⌋₎ + (h − ⌊h⌋)(x₍⌊h⌋+1₎ − x₍⌊h⌋₎),
//!   h = (n − 1)p on the 0-based sorted sample (Hyndman & Fan, "Sample quantiles in statistical
//!   packages", The American Statistician 50(4), 1996).
//! - **Bootstrap CI of the median:** the percentile interval (Efron & Tibshirani, *An
//!   Introduction to the Bootstrap*, 1993, §13.3): B resamples of size n with replacement, the
//!   median of each, and the (α/2, 1 − α/2) quantiles of those medians (definition 7 again).
//! - **Wilcoxon signed-rank** (Wilcoxon 1945; Hollander, Wolfe & Chicken, *Nonparametric
//!   Statistical Methods*, 3rd ed., 2014, §3.1), two-sided, zero differences dropped (Wilcoxon's
//!   convention): W⁺ = the sum of the ranks of |d| over the positive d, ties given their average
//!   rank. Without ties and n ≤ 50 the p-value is exact (the null distribution of W⁺ counted by
//!   dynamic programming over the ranks 1..n); otherwise it is the normal approximation with the
//!   tie-corrected variance n(n+1)(2n+1)/24 − Σ(t³ − t)/48 and no continuity correction — SciPy's
//!   `wilcoxon(..., method="exact" | "approx")`, which `tests/statistics.rs` checks it against.

use crate::rng::SimRng;
use rand::RngExt;
use serde::Serialize;

/// Bootstrap resamples: the CI's bounds then move by at most a few percent of the IQR between
/// seeds of the resampling (`tests/statistics.rs` bounds it by 5 % on a sample of 20).
pub const BOOTSTRAP_RESAMPLES: usize = 10_000;

/// The quantile `p` ∈ [0, 1] of an ascending sample (definition 7); NaN for an empty sample.
pub fn quantile_sorted(sorted: &[f64], p: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return f64::NAN;
    }
    let h = (n - 1) as f64 * p.clamp(0.0, 1.0);
    let low = h.floor() as usize;
    let high = (low + 1).min(n - 1);
    sorted[low] + (h - low as f64) * (sorted[high] - sorted[low])
}

/// The median of an ascending sample.
pub fn median_sorted(sorted: &[f64]) -> f64 {
    quantile_sorted(sorted, 0.5)
}

fn sorted(values: &[f64]) -> Vec<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v
}

/// The median of `values` in any order (sorted here by `total_cmp`); NaN when empty.
pub fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    median_sorted(&values)
}

/// The percentile bootstrap interval of the median at `level` (e.g. 0.95) from `resamples`
/// resamples drawn with `rng`; (NaN, NaN) for an empty sample. Allocates two buffers.
pub fn bootstrap_median_ci(values: &[f64], level: f64, resamples: usize, rng: &mut SimRng) -> (f64, f64) {
    let n = values.len();
    if n == 0 || resamples == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mut medians = Vec::with_capacity(resamples);
    let mut sample = vec![0.0; n];
    for _ in 0..resamples {
        for s in sample.iter_mut() {
            *s = values[rng.random_range(0..n)];
        }
        sample.sort_by(f64::total_cmp);
        medians.push(median_sorted(&sample));
    }
    medians.sort_by(f64::total_cmp);
    let alpha = 1.0 - level.clamp(0.0, 1.0);
    (quantile_sorted(&medians, alpha / 2.0), quantile_sorted(&medians, 1.0 - alpha / 2.0))
}

/// One metric over a set of seeds, robustly: diverged runs (a non-finite value) are named and
/// left out of every other field.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Robust {
    /// Runs with a finite value (the ones summarized).
    pub n: usize,
    /// Median.
    pub median: f64,
    /// First and third quartiles (the IQR is `q3 − q1`).
    pub q1: f64,
    /// Third quartile.
    pub q3: f64,
    /// The bootstrap 95 % interval of the median.
    pub ci95: (f64, f64),
    /// Seeds whose value is not finite, kept out of the fields above.
    pub diverged: Vec<u64>,
}

/// FNV-1a of a label: a summary's bootstrap drawn from `SimRng::seed_from_u64(label_seed(…))`
/// for a label naming what it summarizes reproduces bit for bit, whatever else a report holds.
pub fn label_seed(label: &str) -> u64 {
    label.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

impl Robust {
    /// Of `(seed, value)` pairs, the bootstrap drawn from the stream of `label` ([`label_seed`]).
    pub fn labelled(label: &str, values: &[(u64, f64)]) -> Self {
        use rand::SeedableRng;
        Self::of(values, &mut SimRng::seed_from_u64(label_seed(label)))
    }

    /// Of `(seed, value)` pairs, the bootstrap drawn from `rng`.
    pub fn of(values: &[(u64, f64)], rng: &mut SimRng) -> Self {
        let finite: Vec<f64> = values.iter().map(|&(_, v)| v).filter(|v| v.is_finite()).collect();
        let diverged = values.iter().filter(|(_, v)| !v.is_finite()).map(|&(s, _)| s).collect();
        let s = sorted(&finite);
        Self {
            n: s.len(),
            median: median_sorted(&s),
            q1: quantile_sorted(&s, 0.25),
            q3: quantile_sorted(&s, 0.75),
            ci95: bootstrap_median_ci(&finite, 0.95, BOOTSTRAP_RESAMPLES, rng),
            diverged,
        }
    }
}

/// How a signed-rank p-value was computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PValueMethod {
    /// The exact null distribution (no ties, n ≤ 50).
    Exact,
    /// The normal approximation with the tie-corrected variance.
    Normal,
}

/// The outcome of a Wilcoxon signed-rank test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SignedRank {
    /// Nonzero differences used.
    pub n: usize,
    /// W⁺, the rank sum of the positive differences.
    pub w_plus: f64,
    /// The two-sided p-value (1 when no difference is nonzero).
    pub p_value: f64,
    /// How it was computed.
    pub method: PValueMethod,
}

/// Largest n for the exact distribution (SciPy's threshold too).
const EXACT_UP_TO: usize = 50;

/// The two-sided Wilcoxon signed-rank test of the paired differences `d` (module docs).
pub fn wilcoxon_signed_rank(d: &[f64]) -> SignedRank {
    let mut nonzero: Vec<f64> = d.iter().copied().filter(|v| *v != 0.0 && v.is_finite()).collect();
    let n = nonzero.len();
    if n == 0 {
        return SignedRank { n, w_plus: 0.0, p_value: 1.0, method: PValueMethod::Exact };
    }
    nonzero.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    // Average ranks over runs of equal |d|, and Σ(t³ − t) over those runs.
    let mut ranks = vec![0.0; n];
    let mut tie_term = 0.0;
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && nonzero[j + 1].abs() == nonzero[i].abs() {
            j += 1;
        }
        let average = (i + j) as f64 / 2.0 + 1.0;
        ranks[i..=j].fill(average);
        let t = (j - i + 1) as f64;
        tie_term += t * t * t - t;
        i = j + 1;
    }
    let w_plus: f64 = nonzero.iter().zip(&ranks).filter(|(d, _)| **d > 0.0).map(|(_, r)| r).sum();
    let nf = n as f64;
    let mean = nf * (nf + 1.0) / 4.0;
    if tie_term == 0.0 && n <= EXACT_UP_TO {
        return SignedRank { n, w_plus, p_value: exact_two_sided(n, w_plus), method: PValueMethod::Exact };
    }
    let variance = nf * (nf + 1.0) * (2.0 * nf + 1.0) / 24.0 - tie_term / 48.0;
    let z = (w_plus - mean) / variance.sqrt();
    let p = (2.0 * normal_upper_tail(z.abs())).min(1.0);
    SignedRank { n, w_plus, p_value: p, method: PValueMethod::Normal }
}

/// P(W⁺ ≤ w or W⁺ ≥ n(n+1)/2 − w)-style two-sided exact p-value: 2·min(P(W ≤ w), P(W ≥ w)),
/// capped at 1, from the counts of rank subsets with each sum.
fn exact_two_sided(n: usize, w_plus: f64) -> f64 {
    let total = n * (n + 1) / 2;
    // counts[s] = number of subsets of {1..n} with sum s (f64: 2⁵⁰ is exact in a double).
    let mut counts = vec![0.0f64; total + 1];
    counts[0] = 1.0;
    for rank in 1..=n {
        for s in (rank..=total).rev() {
            counts[s] += counts[s - rank];
        }
    }
    let all = 2f64.powi(n as i32);
    let w = w_plus.round() as usize;
    let lower: f64 = counts[..=w.min(total)].iter().sum::<f64>() / all;
    let upper: f64 = counts[w.min(total)..].iter().sum::<f64>() / all;
    (2.0 * lower.min(upper)).min(1.0)
}

/// 1 − Φ(z) for z ≥ 0 (std has no erfc).
fn normal_upper_tail(z: f64) -> f64 {
    0.5 * erfc(z / std::f64::consts::SQRT_2)
}

/// erfc(x) for x ≥ 0: the Maclaurin series of erf below 2 (its alternating terms stay below
/// 2.5, so the cancellation costs < 1e-15 absolute), the continued fraction
/// erfc(x) = e^{−x²}/√π · 1/(x + 1/2/(x + 1/(x + 3/2/(x + …)))) (Abramowitz & Stegun 7.1.14)
/// by the modified Lentz algorithm above.
fn erfc(x: f64) -> f64 {
    if x < 2.0 {
        // erf(x) = 2/√π Σ (−1)^k x^{2k+1} / (k! (2k+1))
        let mut term = x;
        let mut sum = x;
        let x2 = x * x;
        for k in 1..200 {
            term *= -x2 / k as f64;
            let add = term / (2 * k + 1) as f64;
            sum += add;
            if add.abs() < 1e-17 * sum.abs() {
                break;
            }
        }
        return 1.0 - 2.0 / std::f64::consts::PI.sqrt() * sum;
    }
    // Lentz for f = x + (1/2)/(x + 1/(x + (3/2)/(x + 2/(x + …)))): a_k = k/2, b_k = x.
    let tiny = 1e-300;
    let mut f = x;
    let mut c = x;
    let mut d = 0.0;
    for k in 1..500 {
        let a = k as f64 / 2.0;
        d = x + a * d;
        d = if d.abs() < tiny { tiny } else { d };
        c = x + a / c;
        c = if c.abs() < tiny { tiny } else { c };
        d = 1.0 / d;
        let delta = c * d;
        f *= delta;
        if (delta - 1.0).abs() < 1e-16 {
            break;
        }
    }
    (-x * x).exp() / (std::f64::consts::PI.sqrt() * f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn each_label_has_its_own_stream() {
        assert_ne!(label_seed("chapter/nmpc/jc_total"), label_seed("chapter/rnn/jc_total"));
        assert_eq!(label_seed(""), 0xcbf2_9ce4_8422_2325);
    }

    #[test]
    fn quantiles_interpolate_between_order_statistics() {
        let s = [1.0, 2.0, 4.0, 8.0];
        assert_eq!(median_sorted(&s), 3.0);
        assert_eq!(quantile_sorted(&s, 0.25), 1.75);
        assert_eq!(quantile_sorted(&s, 0.75), 5.0);
        assert_eq!(quantile_sorted(&s, 0.0), 1.0);
        assert_eq!(quantile_sorted(&s, 1.0), 8.0);
        assert!(quantile_sorted(&[], 0.5).is_nan());
        assert_eq!(median_sorted(&[7.0]), 7.0);
    }

    #[test]
    fn one_runaway_seed_moves_the_mean_not_the_median() {
        let mut rng = SimRng::seed_from_u64(1);
        let values: Vec<(u64, f64)> =
            (1..=20).map(|s| (s, if s == 1 { 2747.0 * 20.0 } else { 30.0 + s as f64 * 0.01 })).collect();
        let r = Robust::of(&values, &mut rng);
        assert!((r.median - 30.115).abs() < 1e-9, "{r:?}");
        assert!(r.ci95.1 < 31.0, "the runaway must not reach the median's interval: {r:?}");
    }

    #[test]
    fn non_finite_values_are_named_and_left_out() {
        let mut rng = SimRng::seed_from_u64(1);
        let r = Robust::of(&[(1, 1.0), (2, f64::NAN), (3, 3.0), (4, f64::INFINITY)], &mut rng);
        assert_eq!(r.diverged, vec![2, 4]);
        assert_eq!((r.n, r.median), (2, 2.0));
    }

    #[test]
    fn erfc_matches_known_values() {
        // erfc(0.5), erfc(1), erfc(2), erfc(3), erfc(5) to 1e-14 relative (A&S Table 7.1, and
        // mpmath for 5).
        for (x, v) in [
            (0.5, 0.479_500_122_186_953_5),
            (1.0, 0.157_299_207_050_285_13),
            (2.0, 0.004_677_734_981_047_266),
            (3.0, 2.209_049_699_858_544e-5),
            (5.0, 1.537_459_794_428_034_8e-12),
        ] {
            let rel = (erfc(x) - v).abs() / v;
            assert!(rel < 1e-12, "erfc({x}) = {} vs {v}: {rel:e}", erfc(x));
        }
    }

    #[test]
    fn exact_signed_rank_small_cases() {
        // n = 3, all positive: W⁺ = 6, P(W ≥ 6) = 1/8, two-sided 1/4.
        let r = wilcoxon_signed_rank(&[1.0, 2.0, 3.0]);
        assert_eq!((r.n, r.w_plus, r.method), (3, 6.0, PValueMethod::Exact));
        assert!((r.p_value - 0.25).abs() < 1e-15);
        // Symmetric: W⁺ = 5 of 10 for n = 4 → p = 1 (capped).
        let r = wilcoxon_signed_rank(&[1.0, -2.0, -3.0, 4.0]);
        assert_eq!(r.w_plus, 5.0);
        assert_eq!(r.p_value, 1.0);
        // Zeros are dropped; nothing left → p = 1.
        assert_eq!(wilcoxon_signed_rank(&[0.0, 0.0]).p_value, 1.0);
    }
}
