//! The tracking reports' statistics over seeds that one runaway seed cannot carry (beside the
//! chapter's mean ± std, which the other tables keep): per reading and scheme the median, IQR
//! and bootstrap 95 % CI of the median of a few headline metrics, runs whose metric is not
//! finite named by seed and left out; and per pair of schemes a Wilcoxon signed-rank test on the
//! seeds both ran, which is what "A is lower than B" in this section rests on.

use super::aggregate::{robust_text, sci};
use super::statistics::{Robust, median, wilcoxon_signed_rank};
use crate::config::Reading;
use crate::control::Scheme;
use crate::plan::RunResult;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// Significance level of the paired comparisons' verdicts.
pub const ALPHA: f64 = 0.05;

/// Pairs whose every difference is within this fraction of B's median magnitude are "the
/// same": MPC-RNN and MPC-QP solve one QP to their solvers' tolerances, and a consistent 1e-9
/// relative difference is significant to a rank test but means nothing to a user.
pub const SAME_RELATIVE: f64 = 1e-6;

/// A headline metric: its key in `summary.json`, its name in the report, and how a run gives it.
struct Metric {
    key: &'static str,
    name: &'static str,
    of: fn(&RunResult) -> f64,
}

const METRICS: [Metric; 3] = [
    Metric { key: "jc_total", name: "J_c total", of: |r| r.summary.metrics.control_cost_total },
    Metric {
        key: "mse_position",
        name: "position MSE, x and y summed (m²)",
        of: |r| r.summary.metrics.tracking.mse[0] + r.summary.metrics.tracking.mse[1],
    },
    Metric { key: "mse_heading", name: "heading MSE (rad²)", of: |r| r.summary.metrics.tracking.mse[2] },
];

/// The robust summaries of one reading and scheme, keyed as `summary.json` writes them.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(transparent)]
pub struct RobustMetrics(pub BTreeMap<&'static str, Robust>);

fn values(rs: &[&RunResult], metric: &Metric) -> Vec<(u64, f64)> {
    rs.iter().map(|r| (r.spec.seed, (metric.of)(r))).collect()
}

impl RobustMetrics {
    /// Of the runs `rs` of one reading and scheme.
    pub fn of(reading: Reading, scheme: Scheme, rs: &[&RunResult]) -> Self {
        Self(
            METRICS
                .iter()
                .map(|m| (m.key, Robust::labelled(&format!("{reading}/{scheme}/{}", m.key), &values(rs, m))))
                .collect(),
        )
    }
}

/// The section: one table per reading, then the paired comparisons.
pub fn seeds_section(
    readings: &[Reading],
    schemes: &[Scheme],
    results: &[&RunResult],
    summaries: &BTreeMap<(Reading, Scheme), RobustMetrics>,
    out: &mut String,
) {
    let _ = writeln!(out, "## Over the seeds: medians, IQRs and paired tests\n");
    let _ = writeln!(
        out,
        "The tables above give the chapter's mean ± standard deviation, which one runaway seed can \
         carry. Here each cell is median [first quartile, third quartile] (bootstrap 95 % interval of \
         the median, 10⁴ percentile resamples from a fixed seed per cell); a run whose metric is not \
         finite is named and left out.\n"
    );
    for &reading in readings {
        let _ = writeln!(out, "Reading `{reading}`:\n");
        let mut head = "| scheme | seeds |".to_owned();
        let mut rule = "|---|---|".to_owned();
        for m in &METRICS {
            let _ = write!(head, " {} |", m.name);
            rule.push_str("---|");
        }
        let _ = writeln!(out, "{head} left out |\n{rule}---|");
        for &scheme in schemes {
            let Some(s) = summaries.get(&(reading, scheme)) else { continue };
            let first = s.0.values().next().map_or(0, |r| r.n + r.diverged.len());
            let mut line = format!("| {} | {first} |", scheme.name());
            let mut left_out = Vec::new();
            for m in &METRICS {
                let r = &s.0[m.key];
                let _ = write!(line, " {} |", robust_text(r));
                if !r.diverged.is_empty() {
                    left_out.push(format!("{}: seeds {:?}", m.key, r.diverged));
                }
            }
            let _ = writeln!(out, "{line} {} |", if left_out.is_empty() { "–".into() } else { left_out.join("; ") });
        }
        let _ = writeln!(out);
    }
    paired_section(readings, schemes, results, out);
}

/// Per reading and metric, every pair of schemes on the seeds both ran.
fn paired_section(readings: &[Reading], schemes: &[Scheme], results: &[&RunResult], out: &mut String) {
    let _ = writeln!(
        out,
        "Paired comparisons: for each pair, the differences A − B on the seeds both ran, their median, \
         and the two-sided Wilcoxon signed-rank p-value (exact without ties up to 50 pairs, else the \
         normal approximation). \"A lower\" means p < {ALPHA} with the differences mostly negative; \
         \"the same\" that every difference is within {SAME_RELATIVE:e} of B's median (the two solved \
         one problem to their tolerances); otherwise no difference is claimed.\n"
    );
    let _ = writeln!(out, "| reading | metric | A | B | pairs | median of A − B | p | verdict |");
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|");
    for &reading in readings {
        // Each scheme's runs of this reading by seed, once.
        let by_seed: BTreeMap<Scheme, BTreeMap<u64, &RunResult>> = schemes
            .iter()
            .map(|&s| {
                let runs = results.iter().filter(|r| r.spec.reading == reading && r.spec.scheme == s);
                (s, runs.map(|r| (r.spec.seed, *r)).collect())
            })
            .collect();
        for m in &METRICS {
            for (i, &a) in schemes.iter().enumerate() {
                for &b in &schemes[i + 1..] {
                    if let Some(row) = pair_row(reading, m, (a, &by_seed[&a]), (b, &by_seed[&b])) {
                        let _ = writeln!(out, "{row}");
                    }
                }
            }
        }
    }
    let _ = writeln!(out);
}

/// One pair's row: A − B on the seeds both ran (`None` if there are none).
fn pair_row(
    reading: Reading,
    m: &Metric,
    (a, ra): (Scheme, &BTreeMap<u64, &RunResult>),
    (b, rb): (Scheme, &BTreeMap<u64, &RunResult>),
) -> Option<String> {
    let d: Vec<f64> = ra
        .iter()
        .filter_map(|(seed, x)| rb.get(seed).map(|y| (m.of)(x) - (m.of)(y)))
        .filter(|v| v.is_finite())
        .collect();
    if d.is_empty() {
        return None;
    }
    let scale = median(rb.values().map(|y| (m.of)(y).abs()).filter(|v| v.is_finite()).collect());
    let same = d.iter().all(|v| v.abs() <= SAME_RELATIVE * scale);
    let test = wilcoxon_signed_rank(&d);
    let below = test.w_plus < test.n as f64 * (test.n as f64 + 1.0) / 4.0;
    let verdict = match (same, test.p_value < ALPHA, below) {
        (true, _, _) => format!("the same to {SAME_RELATIVE:e}"),
        (false, true, true) => format!("{} lower", a.name()),
        (false, true, false) => format!("{} lower", b.name()),
        (false, false, _) => "no difference shown".into(),
    };
    Some(format!(
        "| `{reading}` | {} | {} | {} | {} | {} | {:.3e} | {verdict} |",
        m.key,
        a.name(),
        b.name(),
        d.len(),
        sci(median(d)),
        test.p_value
    ))
}
