//! The experiment report: `report.md`, `summary.json`, `figures/*.svg` and merged latency
//! histograms, all computed from the experiment's run directories.
//!
//! Every table is generic over the schemes and readings an experiment ran; experiment 1's
//! tables put each of the chapter's numbers beside the one metric and reading of ours that
//! [`chapter`] documents for it (the like-for-like comparison), and the other readings beside.

use super::aggregate::{Runtime, YawRateHold, mean_std, pm, robust_text, sci, write_merged};
use super::chapter::{self, StateMetric, StateTable};
use super::figures;
use super::seeds::{RobustMetrics, seeds_section};
use super::statistics::Robust;
use super::{ReportError, content_error};
use crate::config::{Config, LinearModelChoice, OperatingPoint, Prediction, Reading, ReportKind};
use crate::control::Scheme;
use crate::control::condensed::PredictionModel;
use crate::estimate::NoiseProfile;
use crate::metrics::mean_ci95;
use crate::plan::{ExperimentResults, RunResult};
use crate::record::file_error;
use crate::record::latency::{read_interval_log, summarize};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs;
use std::path::Path;

/// A metric over the seeds: its mean and its sample standard deviation (n − 1), each of the
/// metric's shape (a number, or x / y / ψ, or X / Y / N).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanStd<T> {
    /// Mean over the seeds.
    pub mean: T,
    /// Sample standard deviation over the seeds.
    pub std: T,
}

impl<T> MeanStd<T> {
    /// (mean, std).
    pub fn into_pair(self) -> (T, T) {
        (self.mean, self.std)
    }
}

impl MeanStd<[f64; 3]> {
    /// Both, scaled by `k`.
    fn scaled(self, k: f64) -> Self {
        Self { mean: self.mean.map(|v| v * k), std: self.std.map(|v| v * k) }
    }
}

fn mean1(results: &[&RunResult], pick: impl Fn(&RunResult) -> f64) -> MeanStd<f64> {
    let (mean, std) = mean_std(&results.iter().map(|r| pick(r)).collect::<Vec<_>>());
    MeanStd { mean, std }
}

fn mean3(results: &[&RunResult], pick: impl Fn(&RunResult) -> [f64; 3]) -> MeanStd<[f64; 3]> {
    let mut out = MeanStd { mean: [0.0; 3], std: [0.0; 3] };
    for i in 0..3 {
        let values: Vec<f64> = results.iter().map(|r| pick(r)[i]).collect();
        (out.mean[i], out.std[i]) = mean_std(&values);
    }
    out
}

/// One scheme of a tracking experiment: each metric's mean and standard deviation over the
/// seeds. `summary.json` writes them flat, `<metric>` and `<metric>_std` (the README's schema).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(into = "SchemeSummaryFile")]
pub struct SchemeSummary {
    /// Seeds aggregated.
    pub seeds: usize,
    /// MSE of x − x̂ for (x, y, ψ) (the chapter's reading).
    pub mse_est: MeanStd<[f64; 3]>,
    /// MSE of x − x_ref.
    pub mse_track: MeanStd<[f64; 3]>,
    /// |x − x̂| at the last tick.
    pub ess_est: MeanStd<[f64; 3]>,
    /// |x − x_ref| at the last tick.
    pub ess_track: MeanStd<[f64; 3]>,
    /// Σ (x − x̂)²·Ts.
    pub jt_est: MeanStd<[f64; 3]>,
    /// Σ (x − x_ref)²·Ts.
    pub jt_track: MeanStd<[f64; 3]>,
    /// J_c for (X, Y, N).
    pub jc: MeanStd<[f64; 3]>,
    /// Σ J_c.
    pub jc_total: MeanStd<f64>,
    /// ΣΔu² per input over the run (= K·J_c), the size of the chapter's Table 3.6 values.
    pub du2_sum: MeanStd<[f64; 3]>,
    /// Per-tick controller compute (estimate received → command ready) over all seeds, from
    /// the merged HDR histogram.
    pub runtime_us: Runtime,
    /// Mean solver iterations per tick.
    pub iterations_mean: f64,
    /// Deadline misses over all seeds.
    pub missed_ticks: u64,
    /// Ticks whose command came from each fallback level, over all seeds.
    pub fallbacks: crate::record::summary::FallbackCounts,
    /// The yaw-rate limit as the plant held it (true r, from each run's `trajectory.csv`).
    pub yaw_rate_limit: YawRateHold,
    /// Median, IQR and the median's bootstrap CI of the headline metrics ([`super::seeds`]).
    pub robust: RobustMetrics,
}

/// [`SchemeSummary`] as `summary.json` holds it.
#[derive(Serialize)]
struct SchemeSummaryFile {
    seeds: usize,
    mse_est: [f64; 3],
    mse_track: [f64; 3],
    ess_est: [f64; 3],
    ess_track: [f64; 3],
    jt_est: [f64; 3],
    jt_track: [f64; 3],
    jc: [f64; 3],
    jc_total: f64,
    du2_sum: [f64; 3],
    runtime_us: Runtime,
    iterations_mean: f64,
    missed_ticks: u64,
    fallbacks: crate::record::summary::FallbackCounts,
    yaw_rate_limit: YawRateHold,
    robust: RobustMetrics,
    mse_est_std: [f64; 3],
    mse_track_std: [f64; 3],
    ess_est_std: [f64; 3],
    ess_track_std: [f64; 3],
    jt_est_std: [f64; 3],
    jt_track_std: [f64; 3],
    jc_std: [f64; 3],
    jc_total_std: f64,
    du2_sum_std: [f64; 3],
}

impl From<SchemeSummary> for SchemeSummaryFile {
    fn from(s: SchemeSummary) -> Self {
        Self {
            seeds: s.seeds,
            mse_est: s.mse_est.mean,
            mse_track: s.mse_track.mean,
            ess_est: s.ess_est.mean,
            ess_track: s.ess_track.mean,
            jt_est: s.jt_est.mean,
            jt_track: s.jt_track.mean,
            jc: s.jc.mean,
            jc_total: s.jc_total.mean,
            du2_sum: s.du2_sum.mean,
            runtime_us: s.runtime_us,
            iterations_mean: s.iterations_mean,
            missed_ticks: s.missed_ticks,
            fallbacks: s.fallbacks,
            yaw_rate_limit: s.yaw_rate_limit,
            robust: s.robust,
            mse_est_std: s.mse_est.std,
            mse_track_std: s.mse_track.std,
            ess_est_std: s.ess_est.std,
            ess_track_std: s.ess_track.std,
            jt_est_std: s.jt_est.std,
            jt_track_std: s.jt_track.std,
            jc_std: s.jc.std,
            jc_total_std: s.jc_total.std,
            du2_sum_std: s.du2_sum.std,
        }
    }
}

impl SchemeSummary {
    /// (mean, std over seeds) of a metric of (x, y, ψ).
    pub fn state(&self, metric: StateMetric) -> ([f64; 3], [f64; 3]) {
        match metric {
            StateMetric::MseEstimation => self.mse_est,
            StateMetric::MseTracking => self.mse_track,
            StateMetric::FinalEstimation => self.ess_est,
            StateMetric::FinalTracking => self.ess_track,
            StateMetric::CostEstimation => self.jt_est,
            StateMetric::CostTracking => self.jt_track,
        }
        .into_pair()
    }
}

/// One reading of a tracking experiment: the settings its loops ran with, and per scheme.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReadingSummary {
    /// `lmpc.model`.
    pub lmpc_model: LinearModelChoice,
    /// `lmpc.operating_point` (of the fixed model).
    pub operating_point: OperatingPoint,
    /// `rnn.linearization`.
    pub rnn_linearization: PredictionModel,
    /// `estimator.profile`.
    pub profile: NoiseProfile,
    /// `mpc.prestabilize` resolved at the reading's N: `held` or `prestabilized`.
    pub prediction: Prediction,
    /// Per scheme.
    pub schemes: BTreeMap<String, SchemeSummary>,
}

/// One cell of a horizon sweep.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GridCell {
    /// The reading.
    pub reading: Reading,
    /// The scheme.
    pub scheme: Scheme,
    /// N.
    #[serde(rename = "N")]
    pub horizon: usize,
    /// Nu.
    #[serde(rename = "Nu")]
    pub control_horizon: usize,
    /// Seeds aggregated.
    pub seeds: usize,
    /// Per-tick compute over all seeds (merged HDR histogram).
    pub runtime_us: Runtime,
    /// Mean over seeds of each run's exact mean per-tick compute (µs, from `timing.csv`).
    pub mean_us: f64,
    /// Half-width of the 95 % confidence interval of [`Self::mean_us`] (Student t over the
    /// seeds' means).
    pub mean_ci95_us: f64,
    /// Mean over seeds of each run's mean solver time (µs).
    pub solve_mean_us: f64,
    /// Mean solver iterations per tick.
    pub iterations_mean: f64,
    /// Largest solver iterations of a tick, over all seeds.
    pub iterations_max: u32,
    /// Mean over seeds of the tracking MSE of (x, y, ψ).
    pub mse_track: [f64; 3],
    /// `mpc.prestabilize` resolved at this N: `held` or `prestabilized`.
    pub prediction: Prediction,
    /// The yaw-rate limit as the plant held it.
    pub yaw_rate_limit: YawRateHold,
    /// Each run's exact mean per-tick compute (µs) over the seeds: median, quartiles, the
    /// median's bootstrap 95 % interval.
    pub mean_us_robust: Robust,
    /// The tracking MSE of (x, y) summed (m²), the same way.
    pub mse_position_robust: Robust,
}

/// Where the wall time went.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Timing {
    /// Wall time of this invocation's runs (s).
    pub wall_s: f64,
    /// Loops run at once.
    pub jobs: usize,
    /// Σ over runs of process start-up until all were ready (s).
    pub startup_s: f64,
    /// Σ over runs of the tick loop (s).
    pub loops_s: f64,
    /// Σ over runs of controller compute (s).
    pub compute_s: f64,
    /// The shards it was merged from and where they ran (`auvctl exp merge` only).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub shards: Vec<crate::plan::ShardOrigin>,
}

/// `summary.json` of an experiment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExperimentSummary {
    /// The experiment's name.
    pub experiment: String,
    /// Its resolved configuration.
    pub config: Config,
    /// Per reading, then per scheme (tracking experiments).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub readings: BTreeMap<String, ReadingSummary>,
    /// Per (scheme, N, Nu) (horizon sweeps).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub grid: Vec<GridCell>,
    /// Per (cell, disturbance model, scheme) (stress experiments).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub cells: Vec<super::stress::StressCell>,
    /// Per (reading, scheme, N, Nu, grid cell) (the envelope).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub envelope: Vec<super::envelope::EnvelopeCell>,
    /// Where the time went.
    pub timing: Timing,
}

/// The text of one `summary.json`-reported number as it appears in `report.md` (so a test
/// can find it).
pub fn shown(mean: f64, std: f64) -> String {
    pm(mean, std)
}

/// Writes the report of `runs` into its experiment directory and returns the summary.
pub fn write_report(config: &Config, runs: &ExperimentResults) -> Result<ExperimentSummary, ReportError> {
    let dir = &runs.dir;
    let results: Vec<&RunResult> = runs.results.iter().collect();
    let timing = Timing {
        wall_s: runs.wall.as_secs_f64(),
        jobs: runs.jobs,
        startup_s: results.iter().filter_map(|r| r.summary.pipeline.as_ref()).map(|p| p.startup_s).sum(),
        loops_s: results.iter().filter_map(|r| r.summary.pipeline.as_ref()).map(|p| p.wall_time_s).sum(),
        compute_s: results.iter().map(|r| r.summary.compute_us.mean * r.summary.compute_us.count as f64 / 1e6).sum(),
        shards: runs.shards.clone(),
    };
    let mut summary = ExperimentSummary {
        experiment: config.experiment.name.clone(),
        config: config.clone(),
        readings: BTreeMap::new(),
        grid: Vec::new(),
        cells: Vec::new(),
        envelope: Vec::new(),
        timing,
    };
    let figures_dir = dir.join("figures");
    fs::create_dir_all(&figures_dir).map_err(file_error(&figures_dir))?;
    let mut report = String::new();
    match config.experiment.report {
        ReportKind::Tracking => tracking_report(config, dir, &results, &mut summary, &mut report)?,
        ReportKind::Horizons => horizons_report(config, dir, &results, &mut summary, &mut report)?,
        ReportKind::Stress => summary.cells = super::stress::stress_report(config, dir, &results, &mut report)?,
        ReportKind::Envelope => {
            summary.envelope = super::envelope::envelope_report(config, dir, &results, &mut report)?;
        }
    }
    timing_section(&summary.timing, results.len(), config.experiment.runner, &mut report);
    if !matches!(config.experiment.report, ReportKind::Stress | ReportKind::Envelope) {
        recompute_section(config, &mut report);
    }
    let (report_path, summary_path) = (dir.join("report.md"), dir.join("summary.json"));
    fs::write(&report_path, report).map_err(file_error(&report_path))?;
    let json = serde_json::to_string_pretty(&summary).map_err(content_error(&summary_path))?;
    fs::write(&summary_path, json + "\n").map_err(file_error(&summary_path))?;
    Ok(summary)
}

/// The runs of one reading and scheme (every horizon).
fn cell_results<'a>(results: &[&'a RunResult], reading: Reading, scheme: Scheme) -> Vec<&'a RunResult> {
    results.iter().copied().filter(|r| r.spec.reading == reading && r.spec.scheme == scheme).collect()
}

/// The readings and schemes that have runs, in the configuration's order.
fn present<T: Copy + PartialEq>(listed: &[T], results: &[&RunResult], of: impl Fn(&RunResult) -> T) -> Vec<T> {
    listed.iter().copied().filter(|x| results.iter().any(|r| of(r) == *x)).collect()
}

/// What a reading runs, in words, from the configuration it gives.
fn reading_settings(config: &Config) -> [String; 3] {
    let lmpc = match config.lmpc.model {
        LinearModelChoice::Successive => {
            "successive: relinearized at (x̂, u(k−1)) every tick; its KF relinearizes too".into()
        }
        LinearModelChoice::Fixed => format!(
            "fixed: one linear model at {} with zero input, and a linear KF (constant Φ, Γ) on it",
            match config.lmpc.operating_point {
                OperatingPoint::Initial => "the initial estimate (η₀, ν₀)",
                OperatingPoint::Setpoint => "the set-point (η_d, ν_d)",
            }
        ),
    };
    let rnn = match config.rnn.linearization {
        PredictionModel::CurrentPoint => "current_point: MPC-NPL, G at (x̂, u(k−1))",
        PredictionModel::PlannedTrajectory => "planned_trajectory: G along the shifted previous plan",
        PredictionModel::FreeTrajectory => "free_trajectory: G along the held-input rollout",
        PredictionModel::Affine => "affine",
    };
    let profile = match (config.estimator.process_noise_std, config.estimator.profile) {
        (Some(q), _) => format!("process_noise_std = {q:?}"),
        (None, NoiseProfile::Seed) => "seed: the chapter's".into(),
        (None, NoiseProfile::Tuned) => "tuned: the chapter's × 1e6".into(),
    };
    [lmpc, rnn.to_owned(), profile]
}

fn header(config: &Config, title: &str, report: &mut String) {
    let x = &config.experiment;
    let d = &config.disturbance;
    let _ = writeln!(report, "# {title}\n");
    let _ = writeln!(
        report,
        "Experiment `{}`: {} seeds ({}…{}) per cell, {} ticks of Ts = {} s, every loop run as three \
         processes over iceoryx2 with the lockstep clock. Set-point η_d = ({}, {}, {:.4} rad) from \
         η₀ = ({}, {}, {:.4} rad). Filters: KF for linear MPC, EKF otherwise. Drift σ_b = {:?} N \
         (T_b = {} s), random force scale {:?}. The chapter's numbers are from its Tables 3.2–3.7 \
         (MATLAB, 20 runs).\n",
        x.name,
        x.seeds,
        x.first_seed,
        x.first_seed + x.seeds - 1,
        config.scenario.ticks,
        config.scenario.ts,
        config.scenario.setpoint_position[0],
        config.scenario.setpoint_position[1],
        config.scenario.setpoint_position[2],
        config.scenario.initial_position[0],
        config.scenario.initial_position[1],
        config.scenario.initial_position[2],
        d.drift_std,
        d.drift_time_constant,
        d.random_force_scale,
    );
}

fn readings_section(config: &Config, readings: &[Reading], report: &mut String) {
    let _ = writeln!(report, "## Readings\n");
    let _ = writeln!(
        report,
        "Every scheme ran under each reading (the run directories are `runs/<reading>-<scheme>-…`). \
         A chapter reading sets `lmpc.model`, `rnn.linearization`, `estimator.profile` and \
         `mpc.prestabilize = \"auto\"` (the chapter's rule: held inputs after the last move up to N = 11, \
         pre-stabilized above); `ours` is the configuration as given. \"prediction\" is the formulation \
         `mpc.prestabilize` resolved to at the configuration's N (per row of the horizon tables where N varies).\n"
    );
    let _ = writeln!(
        report,
        "| reading | linear MPC + KF (`lmpc.model`) | MPC-RNN's G (`rnn.linearization`) | Q_c (`estimator.profile`) | prediction (`mpc.prestabilize`) |"
    );
    let _ = writeln!(report, "|---|---|---|---|---|");
    for &reading in readings {
        let c = config.for_reading(reading);
        let [lmpc, rnn, profile] = reading_settings(&c);
        let prediction = format!("{} (`{}` at N = {})", c.prediction(), c.mpc.prestabilize.name(), c.mpc.horizon);
        let _ = writeln!(report, "| `{reading}` | {lmpc} | {rnn} | {profile} | {prediction} |");
    }
    let _ = writeln!(report);
}

/// One row of the at-a-glance table.
struct Glance {
    table: String,
    printed: String,
    ours: String,
    reading: Reading,
    reproduces: String,
    elsewhere: String,
    ratios: String,
    distances: String,
}

impl Glance {
    /// The row of a table ranked as a whole (one verdict per reading); `names` are the table's
    /// number, the chapter's name and our metric.
    fn of_table(
        view: &View,
        names: [&str; 3],
        like: Reading,
        verdicts: &BTreeMap<Reading, &str>,
        ratios: String,
        distances: String,
    ) -> Self {
        let [table, printed, ours] = names.map(str::to_owned);
        let each: BTreeMap<Reading, Vec<&str>> = verdicts.iter().map(|(r, v)| (*r, vec![*v])).collect();
        Self {
            table,
            printed,
            ours,
            reading: like,
            reproduces: verdicts.get(&like).map_or("–", |v| v).into(),
            elsewhere: others_verdicts(&view.others(like), &each),
            ratios,
            distances,
        }
    }
}

/// "`chapter_tuned` no / yes · `ours` …" for the readings other than the like-for-like one.
fn others_verdicts(others: &[Reading], verdicts: &BTreeMap<Reading, Vec<&str>>) -> String {
    let parts: Vec<String> =
        others.iter().filter_map(|r| verdicts.get(r).map(|v| format!("`{r}` {}", v.join(" / ")))).collect();
    if parts.is_empty() { "–".into() } else { parts.join(" · ") }
}

/// The tables' shared view of the summaries.
struct View<'a> {
    readings: &'a BTreeMap<String, ReadingSummary>,
    order: &'a [Reading],
    schemes: &'a [Scheme],
    ticks: u64,
}

impl View<'_> {
    fn get(&self, reading: Reading, scheme: Scheme) -> Option<&SchemeSummary> {
        self.readings.get(reading.name())?.schemes.get(scheme.name())
    }

    fn others(&self, reading: Reading) -> Vec<Reading> {
        self.order.iter().copied().filter(|&r| r != reading).collect()
    }
}

/// Schemes in increasing order of a value, neighbours within the seeds' noise tied.
struct Ranked {
    order: Vec<Scheme>,
    /// For each position of `order`, its group: neighbours joined by "≈" share one.
    groups: Vec<usize>,
    text: String,
}

/// The schemes in increasing order of `value` ("a < b < c"), with "≈" between neighbours whose
/// means differ by less than two standard errors of the difference, √(s_a²/n_a + s_b²/n_b)
/// (so a swapped pair there is within the seeds' noise).
fn ranking(entries: &[(Scheme, f64, f64, usize)]) -> Ranked {
    let mut sorted: Vec<&(Scheme, f64, f64, usize)> = entries.iter().filter(|e| e.1.is_finite()).collect();
    sorted.sort_by(|a, b| a.1.total_cmp(&b.1));
    let mut text = String::new();
    let mut groups = Vec::new();
    for (i, (scheme, mean, std, n)) in sorted.iter().enumerate() {
        if i > 0 {
            let (_, prev_mean, prev_std, prev_n) = sorted[i - 1];
            let se = (prev_std.powi(2) / (*prev_n).max(1) as f64 + std.powi(2) / (*n).max(1) as f64).sqrt();
            let tied = mean - prev_mean < 2.0 * se;
            text.push_str(if tied { " ≈ " } else { " < " });
            groups.push(groups[i - 1] + usize::from(!tied));
        } else {
            groups.push(0);
        }
        text.push_str(scheme.name());
    }
    Ranked { order: sorted.iter().map(|e| e.0).collect(), groups, text }
}

/// The chapter's order of its numbers, as [`ranking`] without noise.
fn published_ranking(entries: &[(Scheme, f64)]) -> Ranked {
    ranking(&entries.iter().map(|&(s, v)| (s, v, 0.0, 1)).collect::<Vec<_>>())
}

/// "unresolved" if all our schemes are tied; else "yes" if our order of the schemes is the
/// chapter's; "within noise" if it differs only inside groups of tied neighbours; else "no".
fn reproduces(chapter: &Ranked, ours: &Ranked) -> &'static str {
    let n = chapter.order.len();
    if n < 2 || ours.order.len() != n {
        return "–";
    }
    if ours.groups.iter().all(|&g| g == 0) {
        return "unresolved";
    }
    if chapter.order == ours.order {
        return "yes";
    }
    let at = |s: Scheme| chapter.order.iter().position(|&c| c == s);
    for i in 0..n {
        for j in i + 1..n {
            if ours.groups[i] != ours.groups[j] && at(ours.order[i]) > at(ours.order[j]) {
                return "no";
            }
        }
    }
    "within noise"
}

/// One line "- label: chapter a < b; **`like` … — reproduces: yes**; `other` …" for a quantity
/// under every reading (the like-for-like one first, bold). `value(reading, scheme)` gives
/// (mean, std, seeds). Returns the verdict per reading.
fn ranking_line(
    label: &str,
    published: &[(Scheme, f64)],
    like: Reading,
    others: &[Reading],
    value: impl Fn(Reading, Scheme) -> Option<(f64, f64, usize)>,
    out: &mut String,
) -> BTreeMap<Reading, &'static str> {
    let chapter_order = published_ranking(published);
    let mut line = format!("- {label}: chapter {}", chapter_order.text);
    let mut verdicts = BTreeMap::new();
    for reading in std::iter::once(like).chain(others.iter().copied()) {
        let ours: Vec<(Scheme, f64, f64, usize)> =
            published.iter().filter_map(|&(s, _)| value(reading, s).map(|(m, sd, n)| (s, m, sd, n))).collect();
        if ours.is_empty() {
            continue;
        }
        let our_order = ranking(&ours);
        let verdict = reproduces(&chapter_order, &our_order);
        verdicts.insert(reading, verdict);
        let (open, close) = if reading == like { ("**", "**") } else { ("", "") };
        let _ = write!(line, "; {open}`{reading}` {} — reproduces: {verdict}{close}", our_order.text);
    }
    let _ = writeln!(out, "{line}");
    verdicts
}

/// Mean |log₁₀(ours/chapter)| over the pairs with both positive: how many decades our numbers
/// lie from the chapter's.
fn decades(pairs: &[(f64, f64)]) -> Option<f64> {
    let logs: Vec<f64> = pairs
        .iter()
        .filter(|(o, c)| *o > 0.0 && *c > 0.0 && o.is_finite())
        .map(|(o, c)| (o / c).log10().abs())
        .collect();
    (!logs.is_empty()).then(|| logs.iter().sum::<f64>() / logs.len() as f64)
}

/// A ratio with three significant digits.
fn quotient(r: f64) -> String {
    match r.abs() {
        a if !a.is_finite() => "–".into(),
        a if a >= 1000.0 || (a < 0.01 && a > 0.0) => format!("{r:.2e}"),
        a if a >= 100.0 => format!("{r:.0}"),
        a if a >= 10.0 => format!("{r:.1}"),
        a if a >= 1.0 => format!("{r:.2}"),
        _ => format!("{r:.3}"),
    }
}

/// A sentence on [`chapter::READING_RULE`] for a table, from these runs' per-scheme distances
/// (`pairs(reading, scheme)` as for [`distances_text`]): whether it picks the documented `like`.
fn rule_check(view: &View, like: Reading, pairs: impl Fn(Reading, Scheme) -> Vec<(f64, f64)>) -> String {
    let (own, tuned) = (Reading::Chapter, Reading::ChapterTuned);
    if !(view.order.contains(&own) && view.order.contains(&tuned)) {
        return String::new();
    }
    let compared: Vec<(f64, f64)> =
        view.schemes.iter().filter_map(|&s| Some((decades(&pairs(own, s))?, decades(&pairs(tuned, s))?))).collect();
    if compared.is_empty() {
        return String::new();
    }
    let pick = if compared.iter().all(|(a, b)| b < a) { tuned } else { own };
    if pick == like {
        format!("The rule for the reading picks `{pick}` from these runs: {}\n", chapter::READING_RULE)
    } else {
        format!(
            "**Note: from these runs the rule for the reading would pick `{pick}`, not the documented \
             `{like}`** (the mapping was chosen from experiment 1 at its defaults): {}\n",
            chapter::READING_RULE
        )
    }
}

fn ratio(ours: f64, chapter: f64) -> String {
    if chapter > 0.0 { quotient(ours / chapter) } else { "–".into() }
}

/// "0.5–3.2" from ratios ours/chapter.
fn ratio_range(ratios: &[f64]) -> String {
    let finite: Vec<f64> = ratios.iter().copied().filter(|r| r.is_finite() && *r > 0.0).collect();
    match (finite.iter().copied().reduce(f64::min), finite.iter().copied().reduce(f64::max)) {
        (Some(lo), Some(hi)) => format!("{}–{}", quotient(lo), quotient(hi)),
        _ => "–".into(),
    }
}

/// "`chapter` 0.81 · `chapter_tuned` 0.40" for each reading with numbers; `pairs(reading,
/// scheme)` gives (ours, chapter) pairs. With `per_scheme`, each reading's distance is followed
/// by its schemes' ("(lmpc 0.66, nmpc 1.40)").
fn distances_text(view: &View, per_scheme: bool, pairs: impl Fn(Reading, Scheme) -> Vec<(f64, f64)>) -> String {
    let parts: Vec<String> = view
        .order
        .iter()
        .filter_map(|&r| {
            let all: Vec<(f64, f64)> = view.schemes.iter().flat_map(|&s| pairs(r, s)).collect();
            let total = decades(&all)?;
            let detail: Vec<String> = view
                .schemes
                .iter()
                .filter_map(|&s| decades(&pairs(r, s)).map(|d| format!("{} {d:.2}", s.name())))
                .collect();
            Some(if per_scheme && detail.len() > 1 {
                format!("`{r}` {total:.2} ({})", detail.join(", "))
            } else {
                format!("`{r}` {total:.2}")
            })
        })
        .collect();
    if parts.is_empty() { "–".into() } else { parts.join(" · ") }
}

const STATES: [&str; 3] = ["x", "y", "ψ"];

/// " a ± s | b ± s |": `metric` of state `i` of `scheme` under each of `readings`.
fn state_cells(view: &View, readings: &[Reading], scheme: Scheme, metric: StateMetric, i: usize) -> String {
    let mut cells = String::new();
    for &r in readings {
        let cell = view.get(r, scheme).map_or("–".into(), |s| {
            let (m, sd) = s.state(metric);
            pm(m[i], sd[i])
        });
        let _ = write!(cells, " {cell} |");
    }
    cells
}

/// One of Tables 3.2–3.4: the chapter's numbers beside our like-for-like metric and reading,
/// the other readings of that metric beside, the rankings, and the table's other metrics.
fn state_table(view: &View, table: &StateTable, glance: &mut Vec<Glance>, out: &mut String) {
    let metric = table.metric;
    let like = table.reading;
    let _ = writeln!(out, "## Table {} — {} ({})\n", table.number, table.caption, table.units);
    let _ = writeln!(
        out,
        "Beside each chapter number: our **{}** under the reading **`{like}`** — the like-for-like \
         comparison. {}\n",
        metric.formula(),
        table.why
    );
    let others = view.others(like);
    let mut head =
        format!("| scheme | state | chapter | **like-for-like: `{}`, `{like}`** | ÷ chapter |", metric.key());
    let mut rule = "|---|---|---|---|---|".to_owned();
    for r in &others {
        let _ = write!(head, " `{}`, `{r}` |", metric.key());
        rule.push_str("---|");
    }
    let _ = writeln!(out, "{head}\n{rule}");
    let mut ratios = Vec::new();
    for &scheme in view.schemes {
        let published = (table.values)(scheme);
        for (i, state) in STATES.iter().enumerate() {
            let chapter = published.map_or("–".into(), |v| sci(v[i]));
            let (ours, quotient) = match view.get(like, scheme) {
                Some(s) => {
                    let (m, sd) = s.state(metric);
                    let q = published.map_or(f64::NAN, |v| m[i] / v[i]);
                    ratios.push(q);
                    (format!("**{}**", pm(m[i], sd[i])), published.map_or("–".into(), |v| ratio(m[i], v[i])))
                }
                None => ("–".into(), "–".into()),
            };
            let cells = state_cells(view, &others, scheme, metric, i);
            let _ = writeln!(out, "| {} | {state} | {chapter} | {ours} | {quotient} |{cells}", scheme.name());
        }
    }
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "Order of the schemes, lowest first (≈: neighbours within two standard errors over the seeds, \
         taken as tied); \"reproduces\" compares it with the chapter's:\n"
    );
    let mut verdicts: BTreeMap<Reading, Vec<&str>> = BTreeMap::new();
    for (i, state) in STATES.iter().enumerate() {
        let published: Vec<(Scheme, f64)> =
            view.schemes.iter().filter_map(|&s| (table.values)(s).map(|v| (s, v[i]))).collect();
        let value = |r: Reading, s: Scheme| {
            view.get(r, s).map(|x| {
                let (m, sd) = x.state(metric);
                (m[i], sd[i], x.seeds)
            })
        };
        for (reading, verdict) in ranking_line(state, &published, like, &others, value, out) {
            verdicts.entry(reading).or_default().push(verdict);
        }
    }
    let pairs = |r: Reading, scheme: Scheme| -> Vec<(f64, f64)> {
        match ((table.values)(scheme), view.get(r, scheme)) {
            (Some(v), Some(s)) => (0..3).map(|i| (s.state(metric).0[i], v[i])).collect(),
            _ => Vec::new(),
        }
    };
    let _ = writeln!(
        out,
        "\nDistance of each reading's `{}` from the chapter's numbers, mean |log₁₀(ours/chapter)| in \
         decades (per scheme in parentheses): {}.\n",
        metric.key(),
        distances_text(view, true, pairs)
    );
    let _ = writeln!(out, "{}", rule_check(view, like, pairs));
    let distances = distances_text(view, false, pairs);
    if !table.also.is_empty() {
        let _ = writeln!(out, "The table's other readings of its name and formula, for every reading:\n");
        let mut head = "| scheme | state | metric |".to_owned();
        let mut rule = "|---|---|---|".to_owned();
        for r in view.order {
            let _ = write!(head, " `{r}` |");
            rule.push_str("---|");
        }
        let _ = writeln!(out, "{head}\n{rule}");
        for &also in table.also {
            for &scheme in view.schemes {
                for (i, state) in STATES.iter().enumerate() {
                    let cells = state_cells(view, view.order, scheme, also, i);
                    let _ = writeln!(out, "| {} | {state} | {} |{cells}", scheme.name(), also.formula());
                }
            }
        }
        let _ = writeln!(out);
    }
    glance.push(Glance {
        table: table.number.to_owned(),
        printed: table.caption.to_owned(),
        ours: metric.formula().to_owned(),
        reading: like,
        reproduces: verdicts.get(&like).map_or("–".into(), |v| v.join(" / ")),
        elsewhere: others_verdicts(&others, &verdicts),
        ratios: ratio_range(&ratios),
        distances,
    });
}

fn runtime_table(view: &View, glance: &mut Vec<Glance>, out: &mut String) {
    let like = chapter::RUNTIME_READING;
    let _ = writeln!(out, "## Table 3.5 — runtime per tick\n");
    let _ = writeln!(
        out,
        "{} Controller compute (estimate received → command ready) over all ticks of all seeds, from \
         the merged HDR histograms `latency/<reading>-<scheme>.compute.hlog`; the chapter's figure is \
         its MATLAB mean. The like-for-like rows are bold.\n",
        chapter::RUNTIME_WHY
    );
    let _ = writeln!(
        out,
        "| scheme | reading | chapter | ours: mean | p50 | p99 | max | speed-up (chapter / our mean) | iterations/tick | missed ticks | fallbacks (qp / shifted plan / brake) |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|");
    let mut ratios = Vec::new();
    for &scheme in view.schemes {
        let chapter_us = chapter::runtime_s(scheme).map(|s| s * 1e6);
        let readings = std::iter::once(like).chain(view.others(like));
        for reading in readings {
            let Some(ss) = view.get(reading, scheme) else { continue };
            let r = ss.runtime_us;
            let bold = |text: String| if reading == like { format!("**{text}**") } else { text };
            if reading == like {
                ratios.extend(chapter_us.map(|c| r.mean / c));
            }
            let _ = writeln!(
                out,
                "| {} | `{reading}` | {} | {} | {:.2} µs | {:.2} µs | {:.2} µs | {} | {:.2} | {} | {} / {} / {} |",
                scheme.name(),
                chapter_us.map_or("–".into(), |c| format!("{:.1} ms", c / 1e3)),
                bold(format!("{:.2} µs", r.mean)),
                r.p50,
                r.p99,
                r.max,
                chapter_us.map_or("–".into(), |c| format!("{:.0}×", c / r.mean)),
                ss.iterations_mean,
                ss.missed_ticks,
                ss.fallbacks.qp,
                ss.fallbacks.shifted_plan,
                ss.fallbacks.brake
            );
        }
    }
    let published: Vec<(Scheme, f64)> =
        view.schemes.iter().filter_map(|&s| chapter::runtime_s(s).map(|v| (s, v))).collect();
    let _ = writeln!(out, "\nOrder of the schemes, fastest first:\n");
    let value = |r: Reading, s: Scheme| view.get(r, s).map(|x| (x.runtime_us.mean, 0.0, 1));
    let verdicts = ranking_line("mean compute", &published, like, &view.others(like), value, out);
    let _ = writeln!(out);
    let names = ["3.5", "performance runtime", "mean controller compute per tick"];
    glance.push(Glance::of_table(view, names, like, &verdicts, ratio_range(&ratios), "–".into()));
}

fn control_cost_table(view: &View, glance: &mut Vec<Glance>, out: &mut String) {
    let like = chapter::CONTROL_COST_READING;
    let k = view.ticks as f64;
    let _ = writeln!(out, "## Table 3.6 — average control cost J_c = (1/K) Σ Δu²\n");
    let _ =
        writeln!(out, "{} Δu is the applied (saturated) change of τ per tick, τ(−1) = 0.\n", chapter::CONTROL_COST_WHY);
    let others = view.others(like);
    let mut head = format!(
        "| input | scheme | chapter | **like-for-like: J_c, `{like}`** | ÷ chapter | K·J_c = ΣΔu², `{like}` | ÷ chapter |"
    );
    let mut rule = "|---|---|---|---|---|---|---|".to_owned();
    for r in &others {
        let _ = write!(head, " J_c, `{r}` |");
        rule.push_str("---|");
    }
    let _ = writeln!(out, "{head}\n{rule}");
    let pick = |s: &SchemeSummary, i: usize| -> (f64, f64) {
        if i < 3 { (s.jc.mean[i], s.jc.std[i]) } else { (s.jc_total.mean, s.jc_total.std) }
    };
    let mut ratios = Vec::new();
    for (i, input) in ["X (N²)", "Y (N²)", "N ((N·m)²)", "total"].iter().enumerate() {
        for &scheme in view.schemes {
            let published = chapter::control_cost(scheme).map(|(parts, total)| if i < 3 { parts[i] } else { total });
            let mut line = format!("| {input} | {} | {} |", scheme.name(), published.map_or("–".into(), sci));
            match view.get(like, scheme) {
                Some(s) => {
                    let (m, sd) = pick(s, i);
                    ratios.extend(published.map(|p| m / p));
                    let q = published.map_or("–".into(), |p| ratio(m, p));
                    let q_sum = published.map_or("–".into(), |p| ratio(m * k, p));
                    let _ = write!(line, " **{}** | {q} | {} | {q_sum} |", pm(m, sd), pm(m * k, sd * k));
                }
                None => line.push_str(" – | – | – | – |"),
            }
            for &r in &others {
                let cell = view.get(r, scheme).map_or("–".into(), |s| {
                    let (m, sd) = pick(s, i);
                    pm(m, sd)
                });
                let _ = write!(line, " {cell} |");
            }
            let _ = writeln!(out, "{line}");
        }
    }
    let published: Vec<(Scheme, f64)> =
        view.schemes.iter().filter_map(|&s| chapter::control_cost(s).map(|(_, t)| (s, t))).collect();
    let _ = writeln!(out, "\nOrder of the schemes, lowest first (≈: within two standard errors over the seeds):\n");
    let value = |r: Reading, s: Scheme| view.get(r, s).map(|x| (x.jc_total.mean, x.jc_total.std, x.seeds));
    let verdicts = ranking_line("total", &published, like, &view.others(like), value, out);
    let pairs = |r: Reading, s: Scheme| match (view.get(r, s), chapter::control_cost(s)) {
        (Some(x), Some((parts, _))) => (0..3).map(|i| (x.jc.mean[i], parts[i])).collect(),
        _ => Vec::new(),
    };
    let _ = writeln!(
        out,
        "\nDistance of each reading's J_c (X, Y, N) from the chapter's, mean |log₁₀(ours/chapter)| in \
         decades (per scheme in parentheses): {}.\n",
        distances_text(view, true, pairs)
    );
    let _ = writeln!(out, "{}", rule_check(view, like, pairs));
    let names = ["3.6", "average control cost", "J_c = (1/K)ΣΔu² (and K·J_c)"];
    let distances = distances_text(view, false, pairs);
    glance.push(Glance::of_table(view, names, like, &verdicts, ratio_range(&ratios), distances));
}

/// The yaw-rate limit as the vehicle held it, per reading and scheme, beside the solver's
/// status: `solved` says the optimizer met its own (model's) limit, this table what the plant did.
fn yaw_rate_table(view: &View, out: &mut String) {
    let _ = writeln!(
        out,
        "## The yaw-rate limit in the plant
"
    );
    let _ = writeln!(
        out,
        "From the true yaw rate r(k) each run's plant recorded (`trajectory.csv`'s `r`, and its per-tick \
         `yaw_excess` = max(0, |r| − r_max)): peak |r|/r_max as mean ± std over the seeds (largest in \
         parentheses), ticks with |r| > r_max (mean per run; runs with any), and ∫ max(0, |r| − r_max) dt \
         (rectangle rule over the recorded ticks, mean per run, rad). Beside it the ticks whose solve \
         was not `solved`: a controller's `solved` judges its own prediction, which misses the plant's \
         sway–yaw coupling. Surge and sway speeds have no configured limit.\n"
    );
    let _ = writeln!(
        out,
        "| reading | prediction | scheme | r_max (rad/s) | peak \\|r\\|/r_max | ticks over (runs) | ∫ excess dt (rad) | not solved (ticks) |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|");
    for &reading in view.order {
        let prediction = view.readings.get(reading.name()).map_or("–".into(), |r| r.prediction.to_string());
        for &scheme in view.schemes {
            let Some(s) = view.get(reading, scheme) else { continue };
            let y = &s.yaw_rate_limit;
            let _ = writeln!(
                out,
                "| `{reading}` | {prediction} | {} | {:.4} | {} | {:.1} ({} of {}) | {} | {} |",
                scheme.title(),
                y.r_max,
                y.peak_text(),
                y.ticks_over,
                y.runs_over,
                s.seeds,
                sci(y.excess_integral),
                y.unsolved_ticks
            );
        }
    }
    let _ = writeln!(out);
}

/// `figures/yaw_rate_peak.svg`: peak |r|/r_max per reading and scheme, mean ± std over the seeds,
/// the limit (1) dashed.
fn yaw_rate_figure(dir: &Path, view: &View, report: &mut String) -> Result<(), ReportError> {
    let names: Vec<String> = view.order.iter().map(|r| r.name().to_owned()).collect();
    let mut bars = Vec::new();
    for (cell, &reading) in view.order.iter().enumerate() {
        for &scheme in view.schemes {
            if let Some(s) = view.get(reading, scheme) {
                bars.push(figures::ErrorBar {
                    cell,
                    scheme,
                    disturbance: crate::config::DisturbanceModel::Input,
                    mean: s.yaw_rate_limit.peak_ratio,
                    std: s.yaw_rate_limit.peak_ratio_std,
                });
            }
        }
    }
    let models = [crate::config::DisturbanceModel::Input];
    figures::error_bars(
        "The plant's peak |r| / r_max per reading and scheme: mean ± std over the seeds (dashed: the limit)",
        &names,
        &models,
        view.schemes,
        &bars,
        (1.0, "peak |r| / r_max in the plant"),
        &dir.join("figures/yaw_rate_peak.svg"),
    )?;
    let _ = writeln!(
        report,
        "![yaw-rate peak](figures/yaw_rate_peak.svg)\n\n*Peak |r|/r_max of the plant's true yaw rate per reading \
         and scheme, mean ± standard deviation over the seeds (log scale); dashed: the limit.*\n"
    );
    Ok(())
}

fn glance_table(glance: &[Glance], out: &mut String) {
    let _ = writeln!(out, "## At a glance: each chapter table against its like-for-like numbers\n");
    let _ = writeln!(
        out,
        "Each of the chapter's numbers is compared with one metric of ours under one reading (why: under \
         each table). \"Reproduces\" asks whether that metric orders the schemes as the chapter's \
         numbers do (per state x / y / ψ, or for the whole table): yes, \"within noise\" (the orders \
         differ only between schemes whose means lie within two standard errors over the seeds), \
         \"unresolved\" (all of ours lie within that noise of each other), or no. \"ours ÷ chapter\" is the range of the like-for-like ratios over the table; the distance \
         is the mean |log₁₀(ours/chapter)| of the metric under each reading (0 = equal, 1 = a factor \
         of 10).\n"
    );
    let _ = writeln!(
        out,
        "| table | chapter's name | our metric (like-for-like) | reading | chapter's ranking reproduces | under the other readings | ours ÷ chapter | distance, decades |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|");
    for g in glance {
        let _ = writeln!(
            out,
            "| {} | {} | {} | `{}` | **{}** | {} | {} | {} |",
            g.table, g.printed, g.ours, g.reading, g.reproduces, g.elsewhere, g.ratios, g.distances
        );
    }
    let _ = writeln!(out);
}

/// Mean and standard deviation over seeds of every metric of one reading and scheme, and its
/// merged latency histograms (`latency/<reading>-<scheme>.{compute,solve}.*`).
fn scheme_summary(
    dir: &Path,
    (reading, scheme): (Reading, Scheme),
    rs: &[&RunResult],
    ticks: u64,
) -> Result<SchemeSummary, ReportError> {
    let tag = format!("{reading}-{scheme}");
    let m = |f: fn(&RunResult) -> [f64; 3]| mean3(rs, f);
    let jc = m(|r| r.summary.metrics.control_cost);
    let k = ticks as f64;
    let compute = write_merged(dir, &format!("{tag}.compute"), rs, "controller-1.compute")?;
    write_merged(dir, &format!("{tag}.solve"), rs, "controller-1.solve")?;
    Ok(SchemeSummary {
        seeds: rs.len(),
        mse_est: m(|r| r.summary.metrics.estimation.mse),
        mse_track: m(|r| r.summary.metrics.tracking.mse),
        ess_est: m(|r| r.summary.metrics.estimation.steady_state),
        ess_track: m(|r| r.summary.metrics.tracking.steady_state),
        jt_est: m(|r| r.summary.metrics.estimation.error_cost),
        jt_track: m(|r| r.summary.metrics.tracking.error_cost),
        jc,
        jc_total: mean1(rs, |r| r.summary.metrics.control_cost_total),
        du2_sum: jc.scaled(k),
        runtime_us: summarize(&compute).into(),
        iterations_mean: mean1(rs, |r| r.summary.metrics.iterations_mean).mean,
        missed_ticks: rs.iter().filter_map(|r| r.summary.missed_ticks).sum(),
        fallbacks: rs.iter().fold(Default::default(), |mut a, r| {
            let f = r.summary.metrics.fallbacks;
            a.qp += f.qp;
            a.shifted_plan += f.shifted_plan;
            a.brake += f.brake;
            a
        }),
        yaw_rate_limit: YawRateHold::of(rs),
        robust: RobustMetrics::of(reading, scheme, rs),
    })
}

fn tracking_report(
    config: &Config,
    dir: &Path,
    results: &[&RunResult],
    summary: &mut ExperimentSummary,
    report: &mut String,
) -> Result<(), ReportError> {
    let title = format!(
        "Experiment 1: set-point tracking, N = {}, Nu = {}",
        config.experiment.horizons.first().copied().unwrap_or(config.mpc.horizon),
        config.experiment.control_horizons.first().copied().unwrap_or(config.mpc.control_horizon)
    );
    header(config, &title, report);
    let readings = present(&config.experiment.readings, results, |r| r.spec.reading);
    let schemes = present(&config.experiment.schemes, results, |r| r.spec.scheme);
    for &reading in &readings {
        let c = config.for_reading(reading);
        let mut per_scheme = BTreeMap::new();
        for &scheme in &schemes {
            let rs = cell_results(results, reading, scheme);
            if !rs.is_empty() {
                per_scheme
                    .insert(scheme.name().to_owned(), scheme_summary(dir, (reading, scheme), &rs, c.scenario.ticks)?);
            }
        }
        summary.readings.insert(
            reading.name().to_owned(),
            ReadingSummary {
                lmpc_model: c.lmpc.model,
                operating_point: c.lmpc.operating_point,
                rnn_linearization: c.rnn.linearization,
                profile: c.estimator.profile,
                prediction: c.prediction(),
                schemes: per_scheme,
            },
        );
    }
    readings_section(config, &readings, report);
    let _ = writeln!(
        report,
        "Every number is mean ± standard deviation over the seeds. \"chapter\" is the thesis's value; \
         \"est.\" metrics are on the estimation error x − x̂, \"track.\" on the true tracking error \
         x − x_ref (see \"How to recompute\").\n"
    );
    let view = View { readings: &summary.readings, order: &readings, schemes: &schemes, ticks: config.scenario.ticks };
    let mut glance = Vec::new();
    let mut tables = String::new();
    for table in &chapter::STATE_TABLES {
        state_table(&view, table, &mut glance, &mut tables);
    }
    runtime_table(&view, &mut glance, &mut tables);
    control_cost_table(&view, &mut glance, &mut tables);
    yaw_rate_table(&view, &mut tables);
    let mut robust = BTreeMap::new();
    for &r in &readings {
        for &s in &schemes {
            if let Some(x) = view.get(r, s) {
                robust.insert((r, s), x.robust.clone());
            }
        }
    }
    seeds_section(&readings, &schemes, results, &robust, &mut tables);
    glance_table(&glance, report);
    report.push_str(&tables);
    let _ = writeln!(report, "## Figures\n");
    yaw_rate_figure(dir, &view, report)?;
    for &reading in &readings {
        let figures_dir = dir.join("figures").join(reading.name());
        fs::create_dir_all(&figures_dir).map_err(file_error(&figures_dir))?;
        let of_reading: Vec<&RunResult> = results.iter().copied().filter(|r| r.spec.reading == reading).collect();
        let label = format!("reading `{reading}`");
        let figure_list = figures::tracking_figures(config, &of_reading, &schemes, &figures_dir, &label)?;
        // A shard may hold some of a reading's schemes only.
        let of_reading_schemes = present(&schemes, &of_reading, |r| r.spec.scheme);
        latency_figure(dir, reading, &of_reading_schemes, &figure_list, &hosts_note(&of_reading), report)?;
    }
    Ok(())
}

/// "; measured on a (12 runs), b (8 runs)" for runs of a sharded experiment, "" otherwise.
fn hosts_note(results: &[&RunResult]) -> String {
    let mut hosts: Vec<(&str, usize)> = Vec::new();
    for host in results.iter().filter_map(|r| r.host.as_deref()) {
        match hosts.iter_mut().find(|(h, _)| *h == host) {
            Some((_, n)) => *n += 1,
            None => hosts.push((host, 1)),
        }
    }
    if hosts.is_empty() {
        return String::new();
    }
    let list: Vec<String> = hosts.iter().map(|(h, n)| format!("{h} ({n} runs)")).collect();
    format!("; measured on {}", list.join(", "))
}

fn latency_figure(
    dir: &Path,
    reading: Reading,
    present: &[Scheme],
    figure_list: &[(String, String)],
    hosts: &str,
    report: &mut String,
) -> Result<(), ReportError> {
    let mut curves = Vec::new();
    for s in present {
        let path = dir.join("latency").join(format!("{reading}-{s}.compute.hlog"));
        let (h, _) = read_interval_log(&fs::read(&path).map_err(file_error(&path))?).map_err(content_error(&path))?;
        curves.push((s.title().to_owned(), figures::CurveColour::Scheme(*s), h));
    }
    figures::latency_percentiles(&curves, &dir.join(format!("figures/{reading}/latency.svg")))?;
    let _ = writeln!(report, "### Reading `{reading}`\n");
    for (file, caption) in figure_list {
        let _ = writeln!(report, "![{caption}](figures/{reading}/{file})\n\n*{caption}*\n");
    }
    let _ = writeln!(
        report,
        "![latency](figures/{reading}/latency.svg)\n\n*Per-tick compute, percentile distribution (log \
         scales), all seeds merged, reading `{reading}`{hosts}.*\n"
    );
    Ok(())
}

fn horizons_report(
    config: &Config,
    dir: &Path,
    results: &[&RunResult],
    summary: &mut ExperimentSummary,
    report: &mut String,
) -> Result<(), ReportError> {
    header(config, "Experiment 2: runtime against the prediction and control horizons", report);
    let readings = present(&config.experiment.readings, results, |r| r.spec.reading);
    let schemes = present(&config.experiment.schemes, results, |r| r.spec.scheme);
    readings_section(config, &readings, report);
    let mut cells: BTreeMap<(Reading, usize, usize, Scheme), Vec<&RunResult>> = BTreeMap::new();
    for r in results {
        cells.entry((r.spec.reading, r.spec.control_horizon, r.spec.horizon, r.spec.scheme)).or_default().push(r);
    }
    for ((reading, nu, n, scheme), rs) in &cells {
        let tag = format!("{reading}-{scheme}-N{n}-Nu{nu}");
        let compute = write_merged(dir, &format!("{tag}.compute"), rs, "controller-1.compute")?;
        write_merged(dir, &format!("{tag}.solve"), rs, "controller-1.solve")?;
        let (mean_us, mean_ci95_us) = mean_ci95(&rs.iter().map(|r| r.summary.compute_us.mean).collect::<Vec<_>>());
        summary.grid.push(GridCell {
            reading: *reading,
            scheme: *scheme,
            horizon: *n,
            control_horizon: *nu,
            seeds: rs.len(),
            runtime_us: summarize(&compute).into(),
            mean_us,
            mean_ci95_us,
            solve_mean_us: mean_std(&rs.iter().map(|r| r.summary.solve_us.mean).collect::<Vec<_>>()).0,
            iterations_mean: mean_std(&rs.iter().map(|r| r.summary.metrics.iterations_mean).collect::<Vec<_>>()).0,
            iterations_max: rs.iter().map(|r| r.summary.metrics.iterations_max).max().unwrap_or(0),
            mse_track: mean3(rs, |r| r.summary.metrics.tracking.mse).mean,
            prediction: rs[0].spec.config(config).prediction(),
            yaw_rate_limit: YawRateHold::of(rs),
            mean_us_robust: Robust::labelled(
                &format!("{tag}/mean_us"),
                &rs.iter().map(|r| (r.spec.seed, r.summary.compute_us.mean)).collect::<Vec<_>>(),
            ),
            mse_position_robust: Robust::labelled(
                &format!("{tag}/mse_position"),
                &rs.iter()
                    .map(|r| (r.spec.seed, r.summary.metrics.tracking.mse[0] + r.summary.metrics.tracking.mse[1]))
                    .collect::<Vec<_>>(),
            ),
        });
    }
    let _ = writeln!(
        report,
        "Per cell, \"mean ± h\" is the mean over the seeds of each run's mean per-tick compute (exact, \
         from `timing.csv`) with h the half-width of its 95 % confidence interval, t_{{0.975, n−1}}·s/√n \
         over the n seeds' means (Student t; each seed is one independent loop); p50 and p99 are over \
         every tick of every seed (merged HDR histograms `latency/<reading>-<scheme>-N<N>-Nu<Nu>.compute.hlog`); \
         \"it\" is the solver's mean iterations per tick (network steps for MPC-RNN, LM iterations for \
         NMPC, active-set iterations for MPC-QP, 0 for linear MPC's closed form). Two cells whose intervals overlap are not ordered by \
         the data.\n"
    );
    for &reading in &readings {
        let grid: Vec<GridCell> = summary.grid.iter().filter(|c| c.reading == reading).cloned().collect();
        horizons_tables(reading, &grid, &schemes, report);
        let figure = dir.join("figures").join(reading.name());
        fs::create_dir_all(&figure).map_err(file_error(&figure))?;
        let controls = sorted_unique(grid.iter().map(|c| c.control_horizon));
        let points: Vec<figures::HorizonPoint> = grid
            .iter()
            .map(|g| figures::HorizonPoint {
                scheme: g.scheme,
                horizon: g.horizon,
                control_horizon: g.control_horizon,
                mean_us: g.mean_us,
                mean_ci95_us: g.mean_ci95_us,
            })
            .collect();
        figures::runtime_vs_horizon(&points, &schemes, &controls, &figure.join("runtime.svg"))?;
        let _ = writeln!(
            report,
            "![runtime](figures/{reading}/runtime.svg)\n\n*Mean per-tick compute against N with its 95 % \
             confidence interval, one panel per Nu (log scale), reading `{reading}`; dashed: the \
             chapter's MATLAB figures.*\n"
        );
    }
    Ok(())
}

fn sorted_unique(values: impl Iterator<Item = usize>) -> Vec<usize> {
    let mut v: Vec<usize> = values.collect();
    v.sort_unstable();
    v.dedup();
    v
}

fn horizons_tables(reading: Reading, grid: &[GridCell], schemes: &[Scheme], report: &mut String) {
    let horizons = sorted_unique(grid.iter().map(|c| c.horizon));
    let controls = sorted_unique(grid.iter().map(|c| c.control_horizon));
    let cell = |scheme: Scheme, n: usize, nu: usize| {
        grid.iter().find(|c| c.scheme == scheme && c.horizon == n && c.control_horizon == nu)
    };
    let _ = writeln!(
        report,
        "## Table 3.7 — runtime per tick, reading `{reading}`: mean ± 95 % CI (µs), p99, iterations; the chapter's mean beside\n"
    );
    let mut head = "| Nu | scheme |".to_owned();
    let mut rule = "|---|---|".to_owned();
    for n in &horizons {
        let prediction = grid.iter().find(|c| c.horizon == *n).map_or("–".into(), |c| c.prediction.to_string());
        let _ = write!(head, " N = {n} ({prediction}): ours | chapter |");
        rule.push_str("---|---|");
    }
    let _ = writeln!(report, "{head}\n{rule}");
    for &nu in &controls {
        for &scheme in schemes {
            let mut line = format!("| {nu} | {} |", scheme.title());
            for &n in &horizons {
                let ours = cell(scheme, n, nu).map_or("–".into(), |c| {
                    format!(
                        "{:.1} ± {:.1} · p99 {:.1} · {:.1} it",
                        c.mean_us, c.mean_ci95_us, c.runtime_us.p99, c.iterations_mean
                    )
                });
                let published =
                    chapter::horizon_runtime_s(scheme, n, nu).map_or("–".into(), |s| format!("{:.1} ms", s * 1e3));
                let _ = write!(line, " {ours} | {published} |");
            }
            let _ = writeln!(report, "{line}");
        }
        let mut ratio = format!("| {nu} | NMPC / MPC-RNN (mean) |");
        for &n in &horizons {
            let ours = match (cell(Scheme::Nmpc, n, nu), cell(Scheme::Rnn, n, nu)) {
                (Some(a), Some(b)) => format!("{:.1}×", a.mean_us / b.mean_us),
                _ => "–".into(),
            };
            let published =
                match (chapter::horizon_runtime_s(Scheme::Nmpc, n, nu), chapter::horizon_runtime_s(Scheme::Rnn, n, nu))
                {
                    (Some(a), Some(b)) => format!("{:.1}×", a / b),
                    _ => "–".into(),
                };
            let _ = write!(ratio, " {ours} | {published} |");
        }
        let _ = writeln!(report, "{ratio}");
        if schemes.contains(&Scheme::Qp) {
            let mut ratio = format!("| {nu} | MPC-RNN / MPC-QP (mean) |");
            for &n in &horizons {
                let ours = match (cell(Scheme::Rnn, n, nu), cell(Scheme::Qp, n, nu)) {
                    (Some(a), Some(b)) => format!("{:.1}×", a.mean_us / b.mean_us),
                    _ => "–".into(),
                };
                let _ = write!(ratio, " {ours} | – |");
            }
            let _ = writeln!(report, "{ratio}");
        }
    }
    let _ = writeln!(report);
    trend_comment(grid, schemes, &horizons, &controls, report);
    let _ = writeln!(report, "### Spread and work per cell, reading `{reading}`\n");
    let _ = writeln!(
        report,
        "| scheme | N | Nu | prediction | seeds | mean (µs) | 95 % CI of the mean (µs) | p50 (µs) | p99 (µs) | max (µs) | solver mean (µs) | iterations/tick: mean, max | µs per iteration | MSE x / y / ψ (tracking) | peak \\|r\\|/r_max in the plant: mean ± std (max) | ticks over r_max (mean) | ∫ excess dt (rad) | not solved (ticks) |"
    );
    let _ = writeln!(report, "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for c in grid {
        let per_iteration =
            if c.iterations_mean > 0.0 { format!("{:.2}", c.solve_mean_us / c.iterations_mean) } else { "–".into() };
        let _ = writeln!(
            report,
            "| {} | {} | {} | {} | {} | {:.2} | [{:.2}, {:.2}] | {:.2} | {:.2} | {:.2} | {:.2} | {:.2}, {} | {} | {} / {} / {} | {} | {:.1} | {} | {} |",
            c.scheme,
            c.horizon,
            c.control_horizon,
            c.prediction,
            c.seeds,
            c.mean_us,
            c.mean_us - c.mean_ci95_us,
            c.mean_us + c.mean_ci95_us,
            c.runtime_us.p50,
            c.runtime_us.p99,
            c.runtime_us.max,
            c.solve_mean_us,
            c.iterations_mean,
            c.iterations_max,
            per_iteration,
            sci(c.mse_track[0]),
            sci(c.mse_track[1]),
            sci(c.mse_track[2]),
            c.yaw_rate_limit.peak_text(),
            c.yaw_rate_limit.ticks_over,
            sci(c.yaw_rate_limit.excess_integral),
            c.yaw_rate_limit.unsolved_ticks
        );
    }
    let _ = writeln!(report);
    let _ = writeln!(
        report,
        "Over the seeds, reading `{reading}`: median [first, third quartile] (bootstrap 95 % interval of \
         the median) of each run's mean per-tick compute and of its position tracking MSE; a run whose value \
         is not finite is named and left out.\n"
    );
    let _ = writeln!(report, "| scheme | N | Nu | seeds | mean compute per run (µs) | MSE x + y (m²) | left out |");
    let _ = writeln!(report, "|---|---|---|---|---|---|---|");
    for c in grid {
        let mut left: Vec<u64> = c.mean_us_robust.diverged.clone();
        left.extend(&c.mse_position_robust.diverged);
        left.sort_unstable();
        left.dedup();
        let left = if left.is_empty() { "–".to_owned() } else { format!("seeds {left:?}") };
        let _ = writeln!(
            report,
            "| {} | {} | {} | {} | {} | {} | {left} |",
            c.scheme,
            c.horizon,
            c.control_horizon,
            c.seeds,
            robust_text(&c.mean_us_robust),
            robust_text(&c.mse_position_robust)
        );
    }
    let _ = writeln!(report);
}

/// Per scheme and Nu: the change of the mean from each N to the next, marked where the two
/// confidence intervals overlap (noise, not a trend), and the growth over the whole sweep.
fn trend_comment(grid: &[GridCell], schemes: &[Scheme], horizons: &[usize], controls: &[usize], report: &mut String) {
    let cell = |scheme: Scheme, n: usize, nu: usize| {
        grid.iter().find(|c| c.scheme == scheme && c.horizon == n && c.control_horizon == nu)
    };
    let _ = writeln!(report, "Trend in N (mean compute; \"~\": the step lies within the two cells' 95 % intervals):\n");
    for &scheme in schemes {
        for &nu in controls {
            let cells: Vec<&GridCell> = horizons.iter().filter_map(|&n| cell(scheme, n, nu)).collect();
            if cells.len() < 2 {
                continue;
            }
            let mut steps = Vec::new();
            let mut noise = 0;
            for w in cells.windows(2) {
                let (a, b) = (w[0], w[1]);
                let overlap = (a.mean_us - b.mean_us).abs() <= a.mean_ci95_us + b.mean_ci95_us;
                noise += usize::from(overlap);
                steps.push(format!(
                    "N {}→{}: {:+.1} µs{}",
                    a.horizon,
                    b.horizon,
                    b.mean_us - a.mean_us,
                    if overlap { " ~" } else { "" }
                ));
            }
            let (first, last) = (cells[0], cells[cells.len() - 1]);
            let _ = writeln!(
                report,
                "- {} at Nu = {nu}: {:.1} → {:.1} µs over N = {}…{} ({:.2}×); {}{}",
                scheme.title(),
                first.mean_us,
                last.mean_us,
                first.horizon,
                last.horizon,
                last.mean_us / first.mean_us,
                steps.join(", "),
                if noise > 0 {
                    format!(" — {noise} of {} steps within noise", cells.len() - 1)
                } else {
                    String::new()
                }
            );
        }
    }
    let _ = writeln!(
        report,
        "\nNMPC evaluates the RK4 rollout and its 6×3Nu sensitivities N times per Levenberg–Marquardt \
         iteration and solves a 3Nu-square system, so its cost grows with N·Nu and with its iteration \
         count; MPC-RNN forms G once per tick (one rollout with sensitivities) and its network works \
         on 3Nu variables with one neuron per row (3Nu amplitude rows and, by default, N yaw-rate rows), so it \
         grows more slowly; MPC-QP solves the same QP exactly with the active-set solver, whose \
         cost follows the few rows that bind. Their runtime is the linearization and the QP build \
         plus the solver's iterations (the columns above separate the solver). The \
         chapter's MPC-RNN is nearly flat in Nu, presumably because its network's size depended on N \
         only (its \"27 neurons\" at N = 9 are N·m).\n"
    );
}

fn timing_section(t: &Timing, runs: usize, runner: crate::config::Runner, report: &mut String) {
    let _ = writeln!(report, "## Where the time went\n");
    if runner == crate::config::Runner::InProcess {
        let _ = writeln!(
            report,
            "{runs} loops in {:.1} s wall with {} at a time, in process (no processes, no transport). Summed \
             over the loops: controller compute {:.3} s; the rest is the plant, the estimator and the files.\n",
            t.wall_s, t.jobs, t.compute_s
        );
    } else {
        let _ = writeln!(
            report,
            "{runs} loops in {:.1} s wall with {} at a time. Summed over the loops: process start-up until \
             all three were ready {:.1} s, tick loops {:.1} s, of which controller compute {:.3} s; the \
             rest of each loop is the transport (three wake-ups per tick) and the plant's per-tick files.\n",
            t.wall_s, t.jobs, t.startup_s, t.loops_s, t.compute_s
        );
    }
    if !t.shards.is_empty() {
        let _ = writeln!(
            report,
            "Merged from {} shards (`auvctl exp merge`); the wall time above is theirs summed and the latency \
             numbers are each shard's machine's (each run's host is on its `#run` line in `latency/*.hlog`):\n",
            t.shards.len()
        );
        for s in &t.shards {
            let _ = writeln!(
                report,
                "- shard {} on {}: {} loops in {:.1} s wall with {} at a time",
                s.shard,
                s.hosts.join(", "),
                s.loops,
                s.wall_s,
                s.jobs
            );
        }
        let _ = writeln!(report);
    }
}

fn recompute_section(config: &Config, report: &mut String) {
    let _ = writeln!(report, "## How to recompute every number\n");
    let _ = writeln!(
        report,
        "Each loop's run directory is `runs/<reading>-<scheme>-N<N>-Nu<Nu>-s<seed>/`, with the resolved \
         `config.toml` (the reading applied), `trajectory.csv`, `timing.csv` and `latency/*.hlog`.\n\n\
         - From `trajectory.csv` (K = {} rows, Ts = {} s), for each of x, y, ψ: estimation error \
           e = x − x̂ (columns `x,y,psi` minus `xhat,yhat,psihat`), tracking error e = x − x_ref \
           (x_ref = `scenario.setpoint_position`), headings wrapped to (−π, π]; MSE = mean(e²); \
           steady-state error = |e| in the last row; error cost = Σ e²·Ts. J_c per input = mean of \
           `du_x`², `du_y`², `du_n`²; total = their sum; K·J_c = the sum of the squares. Each table \
           entry is the mean and sample standard deviation (n − 1) over the seeds of these per-run \
           values (also in each run's `summary.json` under `metrics`); a ratio is our mean over the \
           chapter's number.\n\
         - The yaw-rate limit in the plant, per run (`summary.json`'s `metrics.yaw_rate_limit`): from the \
           column `r` of `trajectory.csv`, peak = max |r| and its tick, `ticks_over` = rows with |r| > r_max \
           (`mpc.yaw_rate_max`), `excess_integral` = Σ max(0, |r| − r_max)·Ts (the column `yaw_excess` times \
           Ts, rectangle rule); the tables show the mean, sample standard deviation and largest of peak/r_max \
           over the seeds.\n\
         - Runtime: merge the runs' `latency/controller-1.compute.hlog` (HdrHistogram interval logs, \
           ns) — the merged histograms are `latency/*.hlog` here — and read mean, p50, p90, p99 and \
           max (µs); exact per-tick values are in each run's `timing.csv` (`compute_ns`), and a run's \
           exact mean is its `summary.json`'s `compute_us.mean`.\n\
         - `summary.json` here holds all of it with full precision.\n",
        config.scenario.ticks, config.scenario.ts
    );
}

/// The few lines `auvctl exp` prints when it is done.
pub fn main_table(summary: &ExperimentSummary) -> String {
    let mut out = String::new();
    if !summary.readings.is_empty() {
        let _ = writeln!(
            out,
            "{:<14} {:<28} {:>11} {:>11} {:>11} {:>12} {:>12} {:>10} {:>10}",
            "reading", "scheme", "MSE x", "MSE y", "MSE ψ", "runtime mean", "runtime p99", "chapter", "speed-up"
        );
        let _ = writeln!(out, "{:<14} {:<28} {:>35} {:>12} {:>12}", "", "", "(tracking, m² m² rad²)", "(µs)", "(µs)");
        for reading in Reading::ALL {
            let Some(r) = summary.readings.get(reading.name()) else { continue };
            for scheme in Scheme::ALL {
                let Some(s) = r.schemes.get(scheme.name()) else { continue };
                let chapter_us = chapter::runtime_s(scheme).map(|v| v * 1e6);
                let _ = writeln!(
                    out,
                    "{:<14} {:<28} {:>11} {:>11} {:>11} {:>12.2} {:>12.2} {:>10} {:>10}",
                    reading.name(),
                    scheme.title(),
                    sci(s.mse_track.mean[0]),
                    sci(s.mse_track.mean[1]),
                    sci(s.mse_track.mean[2]),
                    s.runtime_us.mean,
                    s.runtime_us.p99,
                    chapter_us.map_or("–".into(), |c| format!("{:.1}ms", c / 1e3)),
                    chapter_us.map_or("–".into(), |c| format!("{:.0}×", c / s.runtime_us.mean))
                );
            }
        }
    }
    if !summary.grid.is_empty() {
        let _ = writeln!(
            out,
            "{:<14} {:<6} {:>3} {:>3} {:>20} {:>10} {:>10} {:>12}",
            "reading", "scheme", "N", "Nu", "mean ± 95% CI (µs)", "p99 (µs)", "it/tick", "chapter"
        );
        for c in &summary.grid {
            let published = chapter::horizon_runtime_s(c.scheme, c.horizon, c.control_horizon)
                .map_or("–".to_owned(), |s| format!("{:.1} ms", s * 1e3));
            let _ = writeln!(
                out,
                "{:<14} {:<6} {:>3} {:>3} {:>20} {:>10.2} {:>10.2} {:>12}",
                c.reading.name(),
                c.scheme.name(),
                c.horizon,
                c.control_horizon,
                format!("{:.2} ± {:.2}", c.mean_us, c.mean_ci95_us),
                c.runtime_us.p99,
                c.iterations_mean,
                published
            );
        }
    }
    if !summary.cells.is_empty() {
        out.push_str(&super::stress::main_table(&summary.cells));
    }
    if !summary.envelope.is_empty() {
        out.push_str(&super::envelope::summary_table(&summary.envelope));
    }
    out
}
