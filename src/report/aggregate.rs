//! What every experiment report computes the same way: means and standard deviations over
//! seeds, runtime percentiles, merged latency histograms, and how numbers are printed.

use super::{ReportError, content_error};
use crate::plan::RunResult;
use crate::record::file_error;
use crate::record::latency::LatencySummary;
use crate::record::latency::{read_interval_log, write_percentile_distribution};
use hdrhistogram::Histogram;
use serde::Serialize;
use std::fs;
use std::path::Path;

/// "median [q1, q3] (lo–hi)" of a robust summary, "–" when nothing was summarized.
pub fn robust_text(r: &super::statistics::Robust) -> String {
    if r.n == 0 {
        return "–".into();
    }
    format!("{} [{}, {}] ({}–{})", sci(r.median), sci(r.q1), sci(r.q3), sci(r.ci95.0), sci(r.ci95.1))
}

/// Mean and sample standard deviation of a list.
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 { values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (mean, var.sqrt())
}

/// Runtime percentiles in µs (the `summary.json` shape).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Runtime {
    /// Mean.
    pub mean: f64,
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

impl From<LatencySummary> for Runtime {
    fn from(s: LatencySummary) -> Self {
        Self { mean: s.mean, p50: s.p50, p90: s.p90, p99: s.p99, max: s.max }
    }
}

/// Merges the `.hlog` files `latency/<name>.hlog` of `results`.
pub fn merged(results: &[&RunResult], name: &str) -> Result<Histogram<u64>, ReportError> {
    let mut total = crate::record::latency::new_histogram();
    for r in results {
        let path = r.dir.join("latency").join(format!("{name}.hlog"));
        let bytes = fs::read(&path).map_err(file_error(&path))?;
        let (h, _) = read_interval_log(&bytes).map_err(content_error(&path))?;
        total.add(&h).map_err(|e| content_error(&path)(format!("cannot merge its histogram: {e:?}")))?;
    }
    Ok(total)
}

/// Writes `<dir>/latency/<tag>.hgrm` and `.hlog` for a merged histogram. The `.hlog` holds one
/// untagged interval per run (so HdrHistogram's `HistogramLogProcessor` reads it without `-tag`),
/// each after a comment line `#run <run directory>` naming its run.
pub fn write_merged(dir: &Path, tag: &str, results: &[&RunResult], name: &str) -> Result<Histogram<u64>, ReportError> {
    use hdrhistogram::serialization::V2DeflateSerializer;
    use hdrhistogram::serialization::interval_log::IntervalLogWriterBuilder;
    let latency = dir.join("latency");
    fs::create_dir_all(&latency).map_err(file_error(&latency))?;
    let total = merged(results, name)?;
    let mut hgrm = Vec::new();
    let hgrm_path = latency.join(format!("{tag}.hgrm"));
    write_percentile_distribution(&total, &mut hgrm, 1000.0).map_err(content_error(&hgrm_path))?;
    fs::write(&hgrm_path, hgrm).map_err(file_error(&hgrm_path))?;
    let hlog_path = latency.join(format!("{tag}.hlog"));
    let mut hlog = Vec::new();
    let mut serializer = V2DeflateSerializer::new();
    let mut builder = IntervalLogWriterBuilder::new();
    builder.add_comment(&format!(
        "auvmpc: `{name}` of {} runs, one interval per run (after its `#run` line), values in ns",
        results.len()
    ));
    builder.with_max_value_divisor(1000.0);
    let mut writer = builder.begin_log_with(&mut hlog, &mut serializer).map_err(content_error(&hlog_path))?;
    for (i, r) in results.iter().enumerate() {
        let path = r.dir.join("latency").join(format!("{name}.hlog"));
        let bytes = fs::read(&path).map_err(file_error(&path))?;
        let (h, _) = read_interval_log(&bytes).map_err(content_error(&path))?;
        let host = r.host.as_ref().map(|h| format!(" host {h}")).unwrap_or_default();
        writer.write_comment(&format!("run {}{host}", run_name(r))).map_err(content_error(&hlog_path))?;
        writer
            .write_histogram(&h, std::time::Duration::from_secs(i as u64), std::time::Duration::from_secs(1), None)
            .map_err(|e| content_error(&hlog_path)(format!("{e:?}")))?;
    }
    drop(writer);
    fs::write(&hlog_path, hlog).map_err(file_error(&hlog_path))?;
    Ok(total)
}

/// The name of a run's directory.
pub fn run_name(r: &RunResult) -> String {
    r.dir.file_name().map_or_else(|| r.dir.display().to_string(), |n| n.to_string_lossy().into_owned())
}

/// A number as the reports print it: 3 decimals in scientific notation, 0 as `0`, a
/// non-finite one as `–`.
pub fn sci(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.is_finite() {
        format!("{v:.3e}")
    } else {
        "–".into()
    }
}

/// `mean ± std` as the reports print it.
pub fn pm(mean: f64, std: f64) -> String {
    format!("{} ± {}", sci(mean), sci(std))
}

/// The plant's hold of the yaw-rate limit over a group of runs (each run's
/// `metrics.yaw_rate_limit` in `summary.json`, from the true yaw rate of `trajectory.csv`):
/// what every experiment table prints beside the solver's status.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct YawRateHold {
    /// r_max (rad/s) of the group's runs (they share it).
    pub r_max: f64,
    /// Peak |r| / r_max: mean over the runs.
    pub peak_ratio: f64,
    /// … its sample standard deviation.
    pub peak_ratio_std: f64,
    /// … its largest (NaN if a run's is).
    pub peak_ratio_max: f64,
    /// Ticks with |r| > r_max: mean over the runs.
    pub ticks_over: f64,
    /// Runs in which some tick exceeded the limit.
    pub runs_over: usize,
    /// ∫ max(0, |r| − r_max) dt (rad, rectangle rule): mean over the runs.
    pub excess_integral: f64,
    /// Beside it, the controllers' view: ticks whose status was not `solved`, summed over the runs.
    pub unsolved_ticks: u64,
}

impl YawRateHold {
    /// Of `results`.
    pub fn of(results: &[&RunResult]) -> Self {
        let limit = |r: &&RunResult| r.summary.metrics.yaw_rate_limit;
        let ratios: Vec<f64> = results.iter().map(|r| limit(r).peak_ratio).collect();
        let (peak_ratio, peak_ratio_std) = mean_std(&ratios);
        Self {
            r_max: results.first().map_or(f64::NAN, |r| limit(r).r_max),
            peak_ratio,
            peak_ratio_std,
            peak_ratio_max: ratios.iter().fold(0.0, |a, &v| if a.is_nan() || v.is_nan() { f64::NAN } else { a.max(v) }),
            ticks_over: mean_std(&results.iter().map(|r| limit(r).ticks_over as f64).collect::<Vec<_>>()).0,
            runs_over: results.iter().filter(|r| limit(r).ticks_over > 0).count(),
            excess_integral: mean_std(&results.iter().map(|r| limit(r).excess_integral).collect::<Vec<_>>()).0,
            unsolved_ticks: results.iter().map(|r| r.summary.metrics.unsolved_ticks).sum(),
        }
    }

    /// `peak |r|/r_max` as the tables print it: mean ± std (max), e.g. `1.09 ± 0.03 (1.15)`.
    pub fn peak_text(&self) -> String {
        let fixed = |v: f64| if v.is_finite() { format!("{v:.3}") } else { "–".into() };
        format!("{} ± {} ({})", fixed(self.peak_ratio), fixed(self.peak_ratio_std), fixed(self.peak_ratio_max))
    }
}
