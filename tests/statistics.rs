//! The robust statistics of the reports (`src/report/statistics.rs`) against NumPy's quantiles
//! and SciPy's Wilcoxon signed-rank test (PyPI, in the venv of `scripts/py_venv.sh`), and the
//! bootstrap interval's reproducibility and coverage by simulation.

use crate::util::{repo_path, temp_dir, test_rng, venv_python};
use auvmpc::report::statistics::{
    PValueMethod, bootstrap_median_ci, median_sorted, quantile_sorted, wilcoxon_signed_rank,
};
use rand::{RngExt, SeedableRng};
use serde_json::{Value, json};

fn sorted(v: &[f64]) -> Vec<f64> {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s
}

#[test]
fn quantiles_and_signed_rank_p_values_match_numpy_and_scipy() {
    let mut rng = test_rng(27);
    let mut normal = || {
        // Box–Muller: a test's own normal draws, no distribution crate needed.
        let (a, b): (f64, f64) = (rng.random_range(f64::EPSILON..1.0), rng.random_range(0.0..1.0));
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    };
    let quantile_samples: Vec<Vec<f64>> = (1..=40).map(|n| (0..n).map(|_| (normal() * 3.0).exp()).collect()).collect();
    // Tie-free cases (exact up to n = 50, then the normal approximation), and tied ones (the
    // normal approximation with the tie correction), with a shift so that some are significant.
    let mut cases: Vec<(Vec<f64>, PValueMethod)> = Vec::new();
    for (n, shift) in [(5, 0.0), (9, 1.0), (20, 0.3), (33, 0.5), (50, 0.2), (60, 0.4), (200, 0.1)] {
        let d: Vec<f64> = (0..n).map(|_| normal() + shift).collect();
        cases.push((d, if n <= 50 { PValueMethod::Exact } else { PValueMethod::Normal }));
    }
    for (n, shift) in [(8, 0.5), (30, 0.5), (80, 0.2)] {
        let d: Vec<f64> = (0..n).map(|_| ((normal() + shift) * 2.0).round() / 2.0).collect();
        cases.push((d, PValueMethod::Normal));
    }
    let dir = temp_dir();
    let input = dir.path().join("cases.json");
    let wilcoxon: Vec<Value> = cases
        .iter()
        .map(|(d, m)| json!({"d": d, "method": if *m == PValueMethod::Exact { "exact" } else { "approx" }}))
        .collect();
    std::fs::write(&input, json!({"quantiles": quantile_samples, "wilcoxon": wilcoxon}).to_string()).unwrap();
    let output = std::process::Command::new(venv_python())
        .arg(repo_path("tests/support/statistics_reference.py"))
        .arg(&input)
        .output()
        .unwrap();
    assert!(output.status.success(), "statistics_reference.py: {}", String::from_utf8_lossy(&output.stderr));
    let reference: Value = serde_json::from_slice(&output.stdout).unwrap();
    // Quantiles: the same interpolation of the same order statistics, to rounding (1e-13 relative).
    for (sample, expected) in quantile_samples.iter().zip(reference["quantiles"].as_array().unwrap()) {
        let s = sorted(sample);
        for (p, want) in [0.25, 0.5, 0.75].iter().zip(expected.as_array().unwrap()) {
            let (got, want) = (quantile_sorted(&s, *p), want.as_f64().unwrap());
            assert!(
                (got - want).abs() <= 1e-13 * want.abs().max(1.0),
                "n = {}: q({p}) = {got} vs NumPy {want}",
                s.len()
            );
        }
    }
    // p-values: exact ones are ratios of integer counts (1e-12 relative); the normal ones differ
    // by our erfc's error (≤ 1e-12 relative where the tests of erfc check it).
    for ((d, method), expected) in cases.iter().zip(reference["wilcoxon"].as_array().unwrap()) {
        let ours = wilcoxon_signed_rank(d);
        assert_eq!(ours.method, *method, "n = {}", d.len());
        let (p, w) = (expected["p"].as_f64().unwrap(), expected["w_plus"].as_f64().unwrap());
        assert_eq!(ours.w_plus, w, "n = {}: W⁺", d.len());
        let rel = (ours.p_value - p).abs() / p.max(1e-300);
        assert!(rel <= 1e-9, "n = {} ({method:?}): p = {:e} vs SciPy {p:e} (relative {rel:e})", d.len(), ours.p_value);
    }
}

#[test]
fn the_bootstrap_interval_is_reproducible_and_covers_the_median() {
    // Same seed, same bounds, bit for bit; another seed moves them by little.
    let sample: Vec<f64> = (0..20).map(|i| ((i * 37 % 20) as f64 * 0.3).exp()).collect();
    let draw = |seed| bootstrap_median_ci(&sample, 0.95, 10_000, &mut auvmpc::rng::SimRng::seed_from_u64(seed));
    assert_eq!(draw(7), draw(7));
    let s = sorted(&sample);
    let iqr = quantile_sorted(&s, 0.75) - quantile_sorted(&s, 0.25);
    let (a, b) = (draw(7), draw(8));
    assert!((a.0 - b.0).abs() <= 0.05 * iqr && (a.1 - b.1).abs() <= 0.05 * iqr, "{a:?} vs {b:?} (IQR {iqr})");
    // Coverage: 400 samples of 20 from a lognormal with median 1. The percentile interval of a
    // median at n = 20 covers it with probability near 95 %; with 400 trials the estimate's
    // standard error is 1.1 %, so [0.90, 0.99] fails only for a wrong interval.
    let mut rng = test_rng(2027);
    let mut covered = 0;
    for _ in 0..400 {
        let x: Vec<f64> = (0..20)
            .map(|_| {
                let (u, v): (f64, f64) = (rng.random_range(f64::EPSILON..1.0), rng.random_range(0.0..1.0));
                ((-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()).exp()
            })
            .collect();
        let (lo, hi) = bootstrap_median_ci(&x, 0.95, 2000, &mut rng);
        assert!(lo <= median_sorted(&sorted(&x)) && median_sorted(&sorted(&x)) <= hi);
        covered += usize::from(lo <= 1.0 && 1.0 <= hi);
    }
    let coverage = covered as f64 / 400.0;
    assert!((0.90..=0.99).contains(&coverage), "coverage {coverage}");
}
