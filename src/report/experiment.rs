//! The experiment report: `report.md`, `summary.json`, `figures/*.svg` and merged latency
//! histograms, all computed from the experiment's run directories.

use super::chapter;
use super::figures;
use crate::config::{Config, ReportKind};
use crate::control::Scheme;
use crate::plan::{ExperimentResults, RunResult};
use crate::record::latency::LatencySummary;
use crate::record::latency::{read_interval_log, summarize, write_percentile_distribution};
use hdrhistogram::Histogram;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs;
use std::path::Path;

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

fn mean3(results: &[&RunResult], pick: impl Fn(&RunResult) -> [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let mut mean = [0.0; 3];
    let mut std = [0.0; 3];
    for i in 0..3 {
        let values: Vec<f64> = results.iter().map(|r| pick(r)[i]).collect();
        (mean[i], std[i]) = mean_std(&values);
    }
    (mean, std)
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

/// One scheme of a tracking experiment (means over seeds; `*_std` their standard deviations).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SchemeSummary {
    /// Seeds aggregated.
    pub seeds: usize,
    /// MSE of x − x̂ for (x, y, ψ) (the chapter's reading).
    pub mse_est: [f64; 3],
    /// MSE of x − x_ref.
    pub mse_track: [f64; 3],
    /// |x − x̂| at the last tick.
    pub ess_est: [f64; 3],
    /// |x − x_ref| at the last tick.
    pub ess_track: [f64; 3],
    /// Σ (x − x̂)²·Ts.
    pub jt_est: [f64; 3],
    /// Σ (x − x_ref)²·Ts.
    pub jt_track: [f64; 3],
    /// J_c for (X, Y, N).
    pub jc: [f64; 3],
    /// Σ J_c.
    pub jc_total: f64,
    /// Per-tick controller compute (estimate received → command ready) over all seeds, from
    /// the merged HDR histogram.
    pub runtime_us: Runtime,
    /// Mean solver iterations per tick.
    pub iterations_mean: f64,
    /// Deadline misses over all seeds.
    pub missed_ticks: u64,
    /// Ticks whose command came from each fallback level, over all seeds.
    #[serde(default)]
    pub fallbacks: crate::record::summary::FallbackCounts,
    /// Standard deviations over seeds of the arrays above.
    pub mse_est_std: [f64; 3],
    /// …
    pub mse_track_std: [f64; 3],
    /// …
    pub ess_est_std: [f64; 3],
    /// …
    pub ess_track_std: [f64; 3],
    /// …
    pub jt_est_std: [f64; 3],
    /// …
    pub jt_track_std: [f64; 3],
    /// …
    pub jc_std: [f64; 3],
    /// …
    pub jc_total_std: f64,
}

/// One cell of a horizon sweep.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GridCell {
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
    /// Mean solver iterations per tick.
    pub iterations_mean: f64,
    /// Mean over seeds of the tracking MSE of (x, y, ψ).
    pub mse_track: [f64; 3],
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
}

/// `summary.json` of an experiment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExperimentSummary {
    /// The experiment's name.
    pub experiment: String,
    /// Its resolved configuration.
    pub config: Config,
    /// Per scheme (tracking experiments).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub schemes: BTreeMap<String, SchemeSummary>,
    /// Per (scheme, N, Nu) (horizon sweeps).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub grid: Vec<GridCell>,
    /// Where the time went.
    pub timing: Timing,
}

/// Merges the `.hlog` files `latency/<name>.hlog` of `results`.
fn merged(results: &[&RunResult], name: &str) -> Result<Histogram<u64>, String> {
    let mut total = crate::record::latency::new_histogram();
    for r in results {
        let path = r.dir.join("latency").join(format!("{name}.hlog"));
        let bytes = fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let (h, _) = read_interval_log(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
        total.add(&h).map_err(|e| format!("{}: {e:?}", path.display()))?;
    }
    Ok(total)
}

/// Writes `<dir>/latency/<tag>.hgrm` and `.hlog` for a merged histogram. The `.hlog` holds one
/// untagged interval per run (so HdrHistogram's `HistogramLogProcessor` reads it without `-tag`),
/// each after a comment line `#run <run directory>` naming its run.
fn write_merged(dir: &Path, tag: &str, results: &[&RunResult], name: &str) -> Result<Histogram<u64>, String> {
    use hdrhistogram::serialization::V2DeflateSerializer;
    use hdrhistogram::serialization::interval_log::IntervalLogWriterBuilder;
    let latency = dir.join("latency");
    fs::create_dir_all(&latency).map_err(|e| e.to_string())?;
    let total = merged(results, name)?;
    let mut hgrm = Vec::new();
    write_percentile_distribution(&total, &mut hgrm, 1000.0).map_err(|e| e.to_string())?;
    fs::write(latency.join(format!("{tag}.hgrm")), hgrm).map_err(|e| e.to_string())?;
    let mut hlog = Vec::new();
    let mut serializer = V2DeflateSerializer::new();
    let mut builder = IntervalLogWriterBuilder::new();
    builder.add_comment(&format!(
        "auvmpc: `{name}` of {} runs, one interval per run (after its `#run` line), values in ns",
        results.len()
    ));
    builder.with_max_value_divisor(1000.0);
    let mut writer = builder.begin_log_with(&mut hlog, &mut serializer).map_err(|e| e.to_string())?;
    for (i, r) in results.iter().enumerate() {
        let bytes = fs::read(r.dir.join("latency").join(format!("{name}.hlog"))).map_err(|e| e.to_string())?;
        let (h, _) = read_interval_log(&bytes)?;
        writer.write_comment(&format!("run {}", r.spec.dir_name())).map_err(|e| e.to_string())?;
        writer
            .write_histogram(&h, std::time::Duration::from_secs(i as u64), std::time::Duration::from_secs(1), None)
            .map_err(|e| e.to_string())?;
    }
    drop(writer);
    fs::write(latency.join(format!("{tag}.hlog")), hlog).map_err(|e| e.to_string())?;
    Ok(total)
}

fn sci(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.is_finite() {
        format!("{v:.3e}")
    } else {
        "–".into()
    }
}

fn pm(mean: f64, std: f64) -> String {
    format!("{} ± {}", sci(mean), sci(std))
}

/// The text of one `summary.json`-reported number as it appears in `report.md` (so a test
/// can find it).
pub fn shown(mean: f64, std: f64) -> String {
    pm(mean, std)
}

/// Writes the report of `runs` into its experiment directory and returns the summary.
pub fn write_report(config: &Config, runs: &ExperimentResults) -> Result<ExperimentSummary, String> {
    let dir = &runs.dir;
    let results: Vec<&RunResult> = runs.results.iter().collect();
    let timing = Timing {
        wall_s: runs.wall.as_secs_f64(),
        jobs: runs.jobs,
        startup_s: results.iter().filter_map(|r| r.summary.pipeline.as_ref()).map(|p| p.startup_s).sum(),
        loops_s: results.iter().filter_map(|r| r.summary.pipeline.as_ref()).map(|p| p.wall_time_s).sum(),
        compute_s: results.iter().map(|r| r.summary.compute_us.mean * r.summary.compute_us.count as f64 / 1e6).sum(),
    };
    let mut summary = ExperimentSummary {
        experiment: config.experiment.name.clone(),
        config: config.clone(),
        schemes: BTreeMap::new(),
        grid: Vec::new(),
        timing,
    };
    let figures_dir = dir.join("figures");
    fs::create_dir_all(&figures_dir).map_err(|e| e.to_string())?;
    let mut report = String::new();
    match config.experiment.report {
        ReportKind::Tracking => tracking_report(config, dir, &results, &mut summary, &mut report)?,
        ReportKind::Horizons => horizons_report(config, dir, &results, &mut summary, &mut report)?,
    }
    timing_section(&summary.timing, results.len(), &mut report);
    recompute_section(config, &mut report);
    fs::write(dir.join("report.md"), report).map_err(|e| e.to_string())?;
    let json = serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())?;
    fs::write(dir.join("summary.json"), json + "\n").map_err(|e| e.to_string())?;
    Ok(summary)
}

fn scheme_results<'a>(results: &[&'a RunResult], scheme: Scheme) -> Vec<&'a RunResult> {
    results.iter().copied().filter(|r| r.spec.scheme == scheme).collect()
}

fn header(config: &Config, title: &str, report: &mut String) {
    let x = &config.experiment;
    let d = &config.disturbance;
    let _ = writeln!(report, "# {title}\n");
    let _ = writeln!(
        report,
        "Experiment `{}`: {} seeds ({}…{}) per cell, {} ticks of Ts = {} s, every loop run as three \
         processes over iceoryx2 with the lockstep clock. Set-point η_d = ({}, {}, {:.4} rad) from \
         η₀ = ({}, {}, {:.4} rad). Filters: KF for linear MPC, EKF otherwise, Q_c profile `{:?}` \
         (the chapter's Q_c × 1e6; `estimator.profile = \"seed\"` restores the chapter's). Drift σ_b = \
         {:?} N (T_b = {} s), random force scale {:?}. The chapter's numbers are from its Tables \
         3.2–3.7 (MATLAB, 20 runs).\n",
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
        config.estimator.profile,
        d.drift_std,
        d.drift_time_constant,
        d.random_force_scale,
    );
}

/// (mean, std) of one metric for x, y, ψ.
type Pick = fn(&SchemeSummary) -> ([f64; 3], [f64; 3]);

/// One of Tables 3.2–3.4: the chapter's values and our two readings.
struct MetricTable<'a> {
    title: &'a str,
    published: fn(Scheme) -> Option<[f64; 3]>,
    estimation: Pick,
    tracking: Pick,
}

fn tracking_report(
    config: &Config,
    dir: &Path,
    results: &[&RunResult],
    summary: &mut ExperimentSummary,
    report: &mut String,
) -> Result<(), String> {
    let title = format!(
        "Experiment 1: set-point tracking, N = {}, Nu = {}",
        config.experiment.horizons.first().copied().unwrap_or(config.mpc.horizon),
        config.experiment.control_horizons.first().copied().unwrap_or(config.mpc.control_horizon)
    );
    header(config, &title, report);
    let ticks = config.scenario.ticks;
    let schemes: Vec<Scheme> = config.experiment.schemes.clone();
    let _ = writeln!(
        report,
        "Every number is mean ± standard deviation over the seeds. \"chapter\" is the thesis's \
         value; \"ours, est.\" is the same metric computed as the chapter does, on the estimation \
         error x − x̂; \"ours, track.\" is the true tracking error x − x_ref (see \"How to recompute\").\n"
    );
    for &scheme in &schemes {
        let rs = scheme_results(results, scheme);
        if rs.is_empty() {
            continue;
        }
        let m = |f: fn(&RunResult) -> [f64; 3]| mean3(&rs, f);
        let (mse_est, mse_est_std) = m(|r| r.summary.metrics.estimation.mse);
        let (mse_track, mse_track_std) = m(|r| r.summary.metrics.tracking.mse);
        let (ess_est, ess_est_std) = m(|r| r.summary.metrics.estimation.steady_state);
        let (ess_track, ess_track_std) = m(|r| r.summary.metrics.tracking.steady_state);
        let (jt_est, jt_est_std) = m(|r| r.summary.metrics.estimation.error_cost);
        let (jt_track, jt_track_std) = m(|r| r.summary.metrics.tracking.error_cost);
        let (jc, jc_std) = m(|r| r.summary.metrics.control_cost);
        let (jc_total, jc_total_std) =
            mean_std(&rs.iter().map(|r| r.summary.metrics.control_cost_total).collect::<Vec<_>>());
        let compute = write_merged(dir, &format!("{scheme}.compute"), &rs, "controller-1.compute")?;
        write_merged(dir, &format!("{scheme}.solve"), &rs, "controller-1.solve")?;
        summary.schemes.insert(
            scheme.name().to_owned(),
            SchemeSummary {
                seeds: rs.len(),
                mse_est,
                mse_track,
                ess_est,
                ess_track,
                jt_est,
                jt_track,
                jc,
                jc_total,
                runtime_us: summarize(&compute).into(),
                iterations_mean: mean_std(&rs.iter().map(|r| r.summary.metrics.iterations_mean).collect::<Vec<_>>()).0,
                missed_ticks: rs.iter().filter_map(|r| r.summary.missed_ticks).sum(),
                fallbacks: rs.iter().fold(Default::default(), |mut a, r| {
                    let f = r.summary.metrics.fallbacks;
                    a.qp += f.qp;
                    a.shifted_plan += f.shifted_plan;
                    a.brake += f.brake;
                    a
                }),
                mse_est_std,
                mse_track_std,
                ess_est_std,
                ess_track_std,
                jt_est_std,
                jt_track_std,
                jc_std,
                jc_total_std,
            },
        );
    }
    let present: Vec<Scheme> = schemes.iter().copied().filter(|s| summary.schemes.contains_key(s.name())).collect();
    let mse_title = format!("Table 3.2 — MSE over {ticks} ticks (m², m², rad²)");
    let tables = [
        MetricTable {
            title: &mse_title,
            published: chapter::mse,
            estimation: |s| (s.mse_est, s.mse_est_std),
            tracking: |s| (s.mse_track, s.mse_track_std),
        },
        MetricTable {
            title: "Table 3.3 — steady-state error at the last tick (m, m, rad)",
            published: chapter::steady_state,
            estimation: |s| (s.ess_est, s.ess_est_std),
            tracking: |s| (s.ess_track, s.ess_track_std),
        },
        MetricTable {
            title: "Table 3.4 — error cost Σe²·Ts (m²·s, m²·s, rad²·s)",
            published: chapter::error_cost,
            estimation: |s| (s.jt_est, s.jt_est_std),
            tracking: |s| (s.jt_track, s.jt_track_std),
        },
    ];
    for MetricTable { title, published, estimation: est, tracking: track } in tables {
        let _ = writeln!(report, "## {title}\n");
        let mut head = "| state |".to_owned();
        let mut rule = "|---|".to_owned();
        for s in &present {
            let _ = write!(head, " {}: chapter | ours, est. | ours, track. |", s.title());
            rule.push_str("---|---|---|");
        }
        let _ = writeln!(report, "{head}\n{rule}");
        for (i, state) in ["x", "y", "ψ"].iter().enumerate() {
            let mut line = format!("| {state} |");
            for s in &present {
                let ss = &summary.schemes[s.name()];
                let (e, es) = est(ss);
                let (t, ts) = track(ss);
                let chapter = published(*s).map_or(f64::NAN, |p| p[i]);
                let _ = write!(line, " {} | {} | {} |", sci(chapter), pm(e[i], es[i]), pm(t[i], ts[i]));
            }
            let _ = writeln!(report, "{line}");
        }
        let _ = writeln!(report);
    }
    let _ = writeln!(report, "## Table 3.5 — runtime per tick\n");
    let _ = writeln!(
        report,
        "Controller compute (estimate received → command ready) over all ticks of all seeds, from the \
         merged HDR histograms `latency/<scheme>.compute.hlog`; the chapter's figure is its MATLAB mean.\n"
    );
    let _ = writeln!(
        report,
        "| scheme | chapter | ours: mean | p50 | p99 | max | speed-up (chapter / our mean) | iterations/tick | missed ticks | fallbacks (qp / shifted plan / brake) |"
    );
    let _ = writeln!(report, "|---|---|---|---|---|---|---|---|---|---|");
    for s in &present {
        let ss = &summary.schemes[s.name()];
        let r = ss.runtime_us;
        let chapter_us = chapter::runtime_s(*s).map(|t| t * 1e6);
        let _ = writeln!(
            report,
            "| {} | {} | {:.2} µs | {:.2} µs | {:.2} µs | {:.2} µs | {} | {:.2} | {} | {} / {} / {} |",
            s.title(),
            chapter_us.map_or("–".into(), |c| format!("{:.1} ms", c / 1e3)),
            r.mean,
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
    let _ = writeln!(report, "\n## Table 3.6 — average control cost J_c = (1/K) Σ Δu²\n");
    let _ = writeln!(report, "Δu is the applied (saturated) change of τ per tick, τ(−1) = 0.\n");
    let mut head = "| input |".to_owned();
    let mut rule = "|---|".to_owned();
    for s in &present {
        let _ = write!(head, " {}: chapter | ours |", s.title());
        rule.push_str("---|---|");
    }
    let _ = writeln!(report, "{head}\n{rule}");
    for (i, input) in ["X (N²)", "Y (N²)", "N ((N·m)²)", "total"].iter().enumerate() {
        let mut line = format!("| {input} |");
        for s in &present {
            let ss = &summary.schemes[s.name()];
            let (parts, total) = chapter::control_cost(*s).unwrap_or(([f64::NAN; 3], f64::NAN));
            let (published, ours) =
                if i < 3 { (parts[i], pm(ss.jc[i], ss.jc_std[i])) } else { (total, pm(ss.jc_total, ss.jc_total_std)) };
            let _ = write!(line, " {} | {} |", sci(published), ours);
        }
        let _ = writeln!(report, "{line}");
    }
    let _ = writeln!(report);
    let _ = writeln!(
        report,
        "The chapter's J_c ≈ 400 N² for X means an RMS move of 20 N on every one of its 100 ticks; \
         with Nu = 1 an optimal move stays small after the first ticks (the held input acts over \
         the whole horizon), so our J_c are smaller. The chapter gives only J_c = (1/100)∫‖Δu‖²dt.\n"
    );
    let figure_list = figures::tracking_figures(config, results, &present, &dir.join("figures"))?;
    latency_figure(dir, &present, &figure_list, report)?;
    Ok(())
}

fn latency_figure(
    dir: &Path,
    present: &[Scheme],
    figure_list: &[(String, String)],
    report: &mut String,
) -> Result<(), String> {
    let mut curves = Vec::new();
    for s in present {
        let path = dir.join("latency").join(format!("{s}.compute.hlog"));
        let (h, _) = read_interval_log(&fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?)?;
        curves.push((s.title().to_owned(), figures::CurveColour::Scheme(*s), h));
    }
    figures::latency_percentiles(&curves, &dir.join("figures/latency.svg"))?;
    let _ = writeln!(report, "## Figures\n");
    for (file, caption) in figure_list {
        let _ = writeln!(report, "![{caption}](figures/{file})\n\n*{caption}*\n");
    }
    let _ = writeln!(
        report,
        "![latency](figures/latency.svg)\n\n*Per-tick compute, percentile distribution (log scales), \
         all seeds merged, one curve per scheme.*\n"
    );
    Ok(())
}

fn horizons_report(
    config: &Config,
    dir: &Path,
    results: &[&RunResult],
    summary: &mut ExperimentSummary,
    report: &mut String,
) -> Result<(), String> {
    header(config, "Experiment 2: runtime against the prediction and control horizons", report);
    let mut cells: BTreeMap<(usize, usize, Scheme), Vec<&RunResult>> = BTreeMap::new();
    for r in results {
        cells.entry((r.spec.control_horizon, r.spec.horizon, r.spec.scheme)).or_default().push(r);
    }
    for ((nu, n, scheme), rs) in &cells {
        let compute = write_merged(dir, &format!("{scheme}-N{n}-Nu{nu}.compute"), rs, "controller-1.compute")?;
        summary.grid.push(GridCell {
            scheme: *scheme,
            horizon: *n,
            control_horizon: *nu,
            seeds: rs.len(),
            runtime_us: summarize(&compute).into(),
            iterations_mean: mean_std(&rs.iter().map(|r| r.summary.metrics.iterations_mean).collect::<Vec<_>>()).0,
            mse_track: mean3(rs, |r| r.summary.metrics.tracking.mse).0,
        });
    }
    let horizons: Vec<usize> = {
        let mut v: Vec<usize> = summary.grid.iter().map(|c| c.horizon).collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    let controls: Vec<usize> = {
        let mut v: Vec<usize> = summary.grid.iter().map(|c| c.control_horizon).collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    let cell = |scheme: Scheme, n: usize, nu: usize| {
        summary.grid.iter().find(|c| c.scheme == scheme && c.horizon == n && c.control_horizon == nu)
    };
    let _ = writeln!(report, "## Table 3.7 — runtime per tick: mean / p99 (µs), ours beside the chapter's mean\n");
    let _ = writeln!(
        report,
        "Controller compute from the merged HDR histograms `latency/<scheme>-N<N>-Nu<Nu>.compute.hlog`.\n"
    );
    let mut head = "| Nu | scheme |".to_owned();
    let mut rule = "|---|---|".to_owned();
    for n in &horizons {
        let _ = write!(head, " N = {n}: ours | chapter |");
        rule.push_str("---|---|");
    }
    let _ = writeln!(report, "{head}\n{rule}");
    for &nu in &controls {
        for &scheme in &config.experiment.schemes {
            let mut line = format!("| {nu} | {} |", scheme.title());
            for &n in &horizons {
                let ours = cell(scheme, n, nu)
                    .map_or("–".into(), |c| format!("{:.1} / {:.1}", c.runtime_us.mean, c.runtime_us.p99));
                let published =
                    chapter::horizon_runtime_s(scheme, n, nu).map_or("–".into(), |s| format!("{:.1} ms", s * 1e3));
                let _ = write!(line, " {ours} | {published} |");
            }
            let _ = writeln!(report, "{line}");
        }
        let mut ratio = format!("| {nu} | NMPC / MPC-RNN (mean) |");
        for &n in &horizons {
            let ours = match (cell(Scheme::Nmpc, n, nu), cell(Scheme::Rnn, n, nu)) {
                (Some(a), Some(b)) => format!("{:.1}×", a.runtime_us.mean / b.runtime_us.mean),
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
        if config.experiment.schemes.contains(&Scheme::Qp) {
            let mut ratio = format!("| {nu} | MPC-RNN / MPC-QP (mean) |");
            for &n in &horizons {
                let ours = match (cell(Scheme::Rnn, n, nu), cell(Scheme::Qp, n, nu)) {
                    (Some(a), Some(b)) => format!("{:.1}×", a.runtime_us.mean / b.runtime_us.mean),
                    _ => "–".into(),
                };
                let _ = write!(ratio, " {ours} | – |");
            }
            let _ = writeln!(report, "{ratio}");
        }
    }
    let _ = writeln!(report);
    growth_comment(summary, &horizons, &controls, report);
    let points: Vec<figures::HorizonPoint> = summary
        .grid
        .iter()
        .map(|g| figures::HorizonPoint {
            scheme: g.scheme,
            horizon: g.horizon,
            control_horizon: g.control_horizon,
            mean_us: g.runtime_us.mean,
        })
        .collect();
    figures::runtime_vs_horizon(&points, &config.experiment.schemes, &controls, &dir.join("figures/runtime.svg"))?;
    let _ = writeln!(
        report,
        "![runtime](figures/runtime.svg)\n\n*Mean per-tick compute against N, one panel per Nu (log scale); \
         dashed: the chapter's MATLAB figures.*\n"
    );
    let _ = writeln!(report, "## Iterations per tick and tracking MSE per cell\n");
    let _ = writeln!(report, "| scheme | N | Nu | seeds | iterations/tick | MSE x (m²) | MSE y (m²) | MSE ψ (rad²) |");
    let _ = writeln!(report, "|---|---|---|---|---|---|---|---|");
    for c in &summary.grid {
        let _ = writeln!(
            report,
            "| {} | {} | {} | {} | {:.2} | {} | {} | {} |",
            c.scheme,
            c.horizon,
            c.control_horizon,
            c.seeds,
            c.iterations_mean,
            sci(c.mse_track[0]),
            sci(c.mse_track[1]),
            sci(c.mse_track[2])
        );
    }
    let _ = writeln!(report);
    Ok(())
}

fn growth_comment(summary: &ExperimentSummary, horizons: &[usize], controls: &[usize], report: &mut String) {
    let mean = |scheme: Scheme, n: usize, nu: usize| {
        summary
            .grid
            .iter()
            .find(|c| c.scheme == scheme && c.horizon == n && c.control_horizon == nu)
            .map(|c| c.runtime_us.mean)
    };
    let (Some(&n0), Some(&n1), Some(&u0), Some(&u1)) =
        (horizons.first(), horizons.last(), controls.first(), controls.last())
    else {
        return;
    };
    let _ = writeln!(report, "How cost grows with N·Nu (ours, mean compute, from the smallest to the largest cell):\n");
    for scheme in [Scheme::Nmpc, Scheme::Rnn, Scheme::Qp, Scheme::Lmpc] {
        if let (Some(a), Some(b)) = (mean(scheme, n0, u0), mean(scheme, n1, u1)) {
            let _ = writeln!(
                report,
                "- {}: {:.1} µs at N·Nu = {} → {:.1} µs at N·Nu = {} ({:.1}×, for {:.1}× the N·Nu).",
                scheme.title(),
                a,
                n0 * u0,
                b,
                n1 * u1,
                b / a,
                (n1 * u1) as f64 / (n0 * u0) as f64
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
         cost follows the few rows that bind. The chapter's MPC-RNN is nearly flat in Nu, \
         presumably because its network's size depended on N only (its \"27 neurons\" at N = 9 \
         are N·m).\n"
    );
}

fn timing_section(t: &Timing, runs: usize, report: &mut String) {
    let _ = writeln!(report, "## Where the time went\n");
    let _ = writeln!(
        report,
        "{runs} loops in {:.1} s wall with {} at a time. Summed over the loops: process start-up until \
         all three were ready {:.1} s, tick loops {:.1} s, of which controller compute {:.3} s; the \
         rest of each loop is the transport (three wake-ups per tick) and the plant's per-tick files.\n",
        t.wall_s, t.jobs, t.startup_s, t.loops_s, t.compute_s
    );
}

fn recompute_section(config: &Config, report: &mut String) {
    let _ = writeln!(report, "## How to recompute every number\n");
    let _ = writeln!(
        report,
        "Each loop's run directory is `runs/<scheme>-N<N>-Nu<Nu>-s<seed>/`, with the resolved \
         `config.toml`, `trajectory.csv`, `timing.csv` and `latency/*.hlog`.\n\n\
         - From `trajectory.csv` (K = {} rows, Ts = {} s), for each of x, y, ψ: estimation error \
           e = x − x̂ (columns `x,y,psi` minus `xhat,yhat,psihat`), tracking error e = x − x_ref \
           (x_ref = `scenario.setpoint_position`), headings wrapped to (−π, π]; MSE = mean(e²); \
           steady-state error = |e| in the last row; error cost = Σ e²·Ts. J_c per input = mean of \
           `du_x`², `du_y`², `du_n`²; total = their sum. Each table entry is the mean and sample \
           standard deviation (n − 1) over the seeds of these per-run values (also in each run's \
           `summary.json` under `metrics`).\n\
         - Runtime: merge the runs' `latency/controller-1.compute.hlog` (HdrHistogram interval logs, \
           ns) — the merged histograms are `latency/*.hlog` here — and read mean, p50, p90, p99 and \
           max (µs); exact per-tick values are in each run's `timing.csv` (`compute_ns`).\n\
         - `summary.json` here holds all of it with full precision.\n",
        config.scenario.ticks, config.scenario.ts
    );
}

/// The few lines `auvctl exp` prints when it is done.
pub fn main_table(summary: &ExperimentSummary) -> String {
    let mut out = String::new();
    if !summary.schemes.is_empty() {
        let _ = writeln!(
            out,
            "{:<28} {:>11} {:>11} {:>11} {:>12} {:>12} {:>10} {:>10}",
            "scheme", "MSE x", "MSE y", "MSE ψ", "runtime mean", "runtime p99", "chapter", "speed-up"
        );
        let _ = writeln!(out, "{:<28} {:>35} {:>12} {:>12}", "", "(tracking, m² m² rad²)", "(µs)", "(µs)");
        for scheme in Scheme::ALL {
            if let Some(s) = summary.schemes.get(scheme.name()) {
                let chapter_us = chapter::runtime_s(scheme).map(|t| t * 1e6);
                let _ = writeln!(
                    out,
                    "{:<28} {:>11} {:>11} {:>11} {:>12.2} {:>12.2} {:>10} {:>10}",
                    scheme.title(),
                    sci(s.mse_track[0]),
                    sci(s.mse_track[1]),
                    sci(s.mse_track[2]),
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
            "{:<6} {:>3} {:>3} {:>14} {:>14} {:>12}",
            "scheme", "N", "Nu", "mean (µs)", "p99 (µs)", "chapter"
        );
        for c in &summary.grid {
            let published = chapter::horizon_runtime_s(c.scheme, c.horizon, c.control_horizon)
                .map_or("–".to_owned(), |s| format!("{:.1} ms", s * 1e3));
            let _ = writeln!(
                out,
                "{:<6} {:>3} {:>3} {:>14.2} {:>14.2} {:>12}",
                c.scheme.name(),
                c.horizon,
                c.control_horizon,
                c.runtime_us.mean,
                c.runtime_us.p99,
                published
            );
        }
    }
    out
}
