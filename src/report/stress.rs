//! Experiment 3's report (`experiment.report = "stress"`): every scheme across a grid of
//! scenario cells where the controllers differ — far set-points, weak actuators, a constant
//! current, a mismatched plant, a tight yaw-rate limit, moving references — with and without
//! offset-free estimation (`estimator.disturbance`).
//!
//! Per (cell, disturbance model, scheme), over the seeds: the success rate (not diverged, and
//! ‖(x, y) − (x_ref, y_ref)‖ < `experiment.success_position` and |ψ − ψ_ref| <
//! `experiment.success_heading` at every tick of the last `experiment.success_hold` seconds
//! recorded: [`crate::record::summary::Outcome`]), the final and RMS errors, the largest
//! yaw-rate excess over r_max, the RMS thrust and moment, fallback and unsolved ticks, the
//! compute percentiles of the merged HDR histogram and the solver's iterations. All of it is
//! computed from the run directories' `summary.json` and `latency/*.hlog`.

use super::ReportError;
use super::aggregate::{Runtime, YawRateHold, mean_std, pm, robust_text, sci, write_merged};
use super::figures;
use super::statistics::Robust;
use crate::config::{CellConfig, Config, DisturbanceModel};
use crate::control::Scheme;
use crate::plan::RunResult;
use crate::record::file_error;
use crate::record::latency::summarize;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs;
use std::path::Path;

/// One (cell, disturbance model, scheme) of a stress experiment, over its seeds
/// (`summary.json`'s `cells`). Means and sample standard deviations (n − 1).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StressCell {
    /// The cell's name (`experiment.cells`).
    pub cell: String,
    /// `estimator.disturbance` of its loops.
    pub disturbance: DisturbanceModel,
    /// The scheme.
    pub scheme: Scheme,
    /// Seeds aggregated.
    pub seeds: usize,
    /// Loops that succeeded (see the module documentation).
    pub successes: usize,
    /// Loops that stopped because their state or estimate became non-finite.
    pub diverged: usize,
    /// successes / seeds.
    pub success_rate: f64,
    /// Final position error ‖(x, y) − (x_ref, y_ref)‖ at t = K·Ts (m): mean.
    pub final_position_m: f64,
    /// … its standard deviation.
    pub final_position_std: f64,
    /// Final heading error |ψ − ψ_ref| (rad): mean.
    pub final_heading_rad: f64,
    /// … its standard deviation.
    pub final_heading_std: f64,
    /// Final position error over the seeds that did not diverge: median, quartiles and the
    /// median's bootstrap 95 % interval; the diverged seeds named and left out.
    pub final_position_robust: Robust,
    /// The same for the final heading error.
    pub final_heading_robust: Robust,
    /// RMS position error over the ticks, √(MSE_x + MSE_y) (m): mean over the seeds.
    pub rms_position_m: f64,
    /// … its standard deviation.
    pub rms_position_std: f64,
    /// RMS heading error √MSE_ψ (rad): mean.
    pub rms_heading_rad: f64,
    /// … its standard deviation.
    pub rms_heading_std: f64,
    /// The largest yaw-rate excess max(0, |r| − r_max) of the plant's true r at any tick of any
    /// seed (rad/s).
    pub yaw_rate_excess_max: f64,
    /// The yaw-rate limit as the plant held it: peak |r|/r_max, ticks over, ∫ excess dt.
    pub yaw_rate_limit: YawRateHold,
    /// `mpc.prestabilize` resolved at the cell's N: `held` or `prestabilized`.
    pub prediction: crate::config::Prediction,
    /// RMS applied thrust √(mean τ_X² + mean τ_Y²) (N): mean over the seeds.
    pub rms_thrust_n: f64,
    /// RMS applied moment √(mean τ_N²) (N·m): mean over the seeds.
    pub rms_moment_nm: f64,
    /// Ticks whose command came from a fallback, summed over the seeds.
    pub fallback_ticks: u64,
    /// Ticks whose status was not `solved`, summed over the seeds.
    pub unsolved_ticks: u64,
    /// Per-tick compute over every tick of every seed (merged HDR histogram, µs).
    pub compute_us: Runtime,
    /// Mean over the seeds of the mean solver iterations per tick.
    pub iterations_mean: f64,
    /// Largest solver iterations of a tick, over all seeds.
    pub iterations_max: u32,
    /// RMS cross-track error (m), mean over the seeds: moving references only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cross_track_rms_m: Option<f64>,
}

impl StressCell {
    /// The group's label in tables: `scheme + model`.
    fn label(&self) -> String {
        format!("{} + {}", self.scheme.title(), self.disturbance)
    }
}

/// Whether a loop succeeded: its recorded [`Outcome`](crate::record::summary::Outcome) —
/// not diverged, and within `experiment.success_position` and `success_heading` over the
/// last `experiment.success_hold` seconds it recorded. A summary written before outcomes were
/// recorded is judged by its final errors, as it was then.
pub fn succeeded(config: &Config, r: &RunResult) -> bool {
    if let Some(outcome) = &r.summary.outcome {
        return outcome.success;
    }
    let x = &config.experiment;
    let m = &r.summary.metrics;
    let e = r.summary.final_error;
    if r.summary.diverged.is_some() {
        return false;
    }
    let finite =
        e.iter().chain(&m.tracking.mse).chain(&m.effort).all(|v| v.is_finite()) && m.yaw_rate_excess_max.is_finite();
    finite && e[0].hypot(e[1]) <= x.success_position && e[2] <= x.success_heading
}

/// Aggregates one group of runs, writing its merged latency histograms
/// (`latency/<cell>-<model>-<scheme>.{compute,solve}.*`).
fn aggregate(config: &Config, dir: &Path, cell: &str, rs: &[&RunResult]) -> Result<StressCell, ReportError> {
    let first = rs[0].spec;
    let tag = format!("{cell}-{}-{}", first.disturbance, first.scheme);
    let compute = write_merged(dir, &format!("{tag}.compute"), rs, "controller-1.compute")?;
    write_merged(dir, &format!("{tag}.solve"), rs, "controller-1.solve")?;
    let of = |pick: &dyn Fn(&RunResult) -> f64| mean_std(&rs.iter().map(|r| pick(r)).collect::<Vec<_>>());
    let (final_position_m, final_position_std) = of(&|r| r.summary.final_error[0].hypot(r.summary.final_error[1]));
    let (final_heading_rad, final_heading_std) = of(&|r| r.summary.final_error[2]);
    let mse = |r: &RunResult| r.summary.metrics.tracking.mse;
    let (rms_position_m, rms_position_std) = of(&|r| (mse(r)[0] + mse(r)[1]).sqrt());
    let (rms_heading_rad, rms_heading_std) = of(&|r| mse(r)[2].sqrt());
    let effort = |r: &RunResult| r.summary.metrics.effort;
    let successes = rs.iter().filter(|r| succeeded(config, r)).count();
    // A diverged loop's metrics cover the ticks before it: it is named, not summarized.
    let robust = |what: &str, pick: &dyn Fn(&RunResult) -> f64| {
        let values: Vec<(u64, f64)> =
            rs.iter().map(|r| (r.spec.seed, if r.summary.diverged.is_some() { f64::NAN } else { pick(r) })).collect();
        Robust::labelled(&format!("{tag}/{what}"), &values)
    };
    let final_position_robust = robust("final_position", &|r| r.summary.final_error[0].hypot(r.summary.final_error[1]));
    let final_heading_robust = robust("final_heading", &|r| r.summary.final_error[2]);
    let moving = rs.iter().all(|r| r.summary.path.is_some());
    Ok(StressCell {
        cell: cell.to_owned(),
        disturbance: first.disturbance,
        scheme: first.scheme,
        seeds: rs.len(),
        successes,
        diverged: rs.iter().filter(|r| r.summary.diverged.is_some()).count(),
        success_rate: successes as f64 / rs.len() as f64,
        final_position_m,
        final_position_std,
        final_heading_rad,
        final_heading_std,
        final_position_robust,
        final_heading_robust,
        rms_position_m,
        rms_position_std,
        rms_heading_rad,
        rms_heading_std,
        // NaN-propagating maximum: one non-finite run makes it NaN.
        yaw_rate_excess_max: rs
            .iter()
            .map(|r| r.summary.metrics.yaw_rate_excess_max)
            .fold(0.0, |a, v| if a.is_nan() || v.is_nan() { f64::NAN } else { a.max(v) }),
        yaw_rate_limit: YawRateHold::of(rs),
        prediction: first.config(config).prediction(),
        rms_thrust_n: of(&|r| (effort(r)[0] + effort(r)[1]).sqrt()).0,
        rms_moment_nm: of(&|r| effort(r)[2].sqrt()).0,
        fallback_ticks: rs.iter().map(|r| r.summary.metrics.fallbacks.total()).sum(),
        unsolved_ticks: rs.iter().map(|r| r.summary.metrics.unsolved_ticks).sum(),
        compute_us: summarize(&compute).into(),
        iterations_mean: of(&|r| r.summary.metrics.iterations_mean).0,
        iterations_max: rs.iter().map(|r| r.summary.metrics.iterations_max).max().unwrap_or(0),
        cross_track_rms_m: moving.then(|| of(&|r| r.summary.path.map_or(f64::NAN, |p| p.cross_track_rms)).0),
    })
}

/// The cells of the experiment in its order (one `base` cell when it has none).
fn cells(config: &Config) -> Vec<CellConfig> {
    let cells = crate::config::experiment_cells(config);
    if cells.is_empty() {
        vec![CellConfig { name: "base".into(), about: "the configuration as given".into(), set: toml::Table::new() }]
    } else {
        cells
    }
}

/// The disturbance models the runs have, in the experiment's order (`none` before `input` when
/// it lists none and its cells set their own).
fn models(config: &Config, results: &[&RunResult]) -> Vec<DisturbanceModel> {
    let listed = config.experiment.models_or(config.estimator.disturbance);
    let all = listed.iter().chain(&[DisturbanceModel::None, DisturbanceModel::Input]).copied();
    let mut present: Vec<DisturbanceModel> = Vec::new();
    for model in all {
        if !present.contains(&model) && results.iter().any(|r| r.spec.disturbance == model) {
            present.push(model);
        }
    }
    present
}

/// Writes experiment 3's report sections and figures; returns `summary.json`'s `cells`.
pub fn stress_report(
    config: &Config,
    dir: &Path,
    results: &[&RunResult],
    report: &mut String,
) -> Result<Vec<StressCell>, ReportError> {
    let mut summary = Vec::new();
    let mut groups: BTreeMap<(usize, DisturbanceModel, Scheme), Vec<&RunResult>> = BTreeMap::new();
    for r in results {
        groups.entry((r.spec.cell, r.spec.disturbance, r.spec.scheme)).or_default().push(r);
    }
    let cells = cells(config);
    let models = models(config, results);
    let schemes: Vec<Scheme> =
        config.experiment.schemes.iter().copied().filter(|s| results.iter().any(|r| r.spec.scheme == *s)).collect();
    // In the configuration's order: cell, model, scheme.
    for (c, cell) in cells.iter().enumerate() {
        for &model in &models {
            for &scheme in &schemes {
                if let Some(rs) = groups.get(&(c, model, scheme)) {
                    summary.push(aggregate(config, dir, &cell.name, rs)?);
                }
            }
        }
    }
    header(config, &cells, models.len(), results.len(), report);
    success_table(&summary, &cells, &models, &schemes, report);
    findings(config, (&summary, results), &cells, &models, &schemes, report);
    detail_tables(&summary, &cells, report);
    let figures_dir = dir.join("figures");
    fs::create_dir_all(&figures_dir).map_err(file_error(&figures_dir))?;
    stress_figures(config, dir, results, &summary, &cells, &models, &schemes, report)?;
    recompute_section(config, report);
    Ok(summary)
}

fn header(config: &Config, cells: &[CellConfig], models: usize, runs: usize, report: &mut String) {
    let x = &config.experiment;
    let s = &config.scenario;
    let _ = writeln!(report, "# Experiment 3: the controllers where they differ\n");
    let _ = writeln!(
        report,
        "Experiment `{}`: {} cells × {} disturbance model(s) × {} scheme(s) × {} seeds ({}…{}) = {runs} loops, each \
         run as three processes over iceoryx2 with the lockstep clock. Every cell is the base scenario — from \
         η₀ = ({}, {}, {:.4} rad) to η_d = ({}, {}, {:.4} rad), {} ticks of Ts = {} s, actuator limits ±{:?} N/N/N·m, \
         |r| ≤ {:.4} rad/s — with the keys below changed. A loop **succeeds** when it did not diverge and its \
         position error stays below {} m and its heading error below {} rad at every tick of the last {} s it \
         recorded (`experiment.success_position`, `success_heading`, `success_hold`; `outcome` of its \
         `summary.json`, from `trajectory.csv` alone).\n",
        x.name,
        cells.len(),
        models,
        x.schemes.len(),
        x.seeds,
        x.first_seed,
        x.first_seed + x.seeds - 1,
        s.initial_position[0],
        s.initial_position[1],
        s.initial_position[2],
        s.setpoint_position[0],
        s.setpoint_position[1],
        s.setpoint_position[2],
        s.ticks,
        s.ts,
        config.plant.tau_max,
        config.mpc.yaw_rate_max,
        x.success_position,
        x.success_heading,
        x.success_hold,
    );
    let _ = writeln!(report, "| cell | changes | why |\n|---|---|---|");
    for cell in cells {
        let changes: Vec<String> = cell.set.iter().map(|(k, v)| format!("`{k} = {v}`")).collect();
        let changes = if changes.is_empty() { "—".to_owned() } else { changes.join(", ") };
        // A `|` in the text would end the table cell.
        let _ = writeln!(report, "| `{}` | {changes} | {} |", cell.name, cell.about.replace('|', "\\|"));
    }
    let _ = writeln!(report);
}

/// The cells of `all` for one (cell name, model, scheme).
fn find<'a>(all: &'a [StressCell], cell: &str, model: DisturbanceModel, scheme: Scheme) -> Option<&'a StressCell> {
    all.iter().find(|c| c.cell == cell && c.disturbance == model && c.scheme == scheme)
}

fn success_table(
    all: &[StressCell],
    cells: &[CellConfig],
    models: &[DisturbanceModel],
    schemes: &[Scheme],
    report: &mut String,
) {
    let _ = writeln!(report, "## Success rate\n");
    let _ = writeln!(report, "Successful seeds of each cell, per scheme and disturbance model (`none` | `input`).\n");
    let mut head = "| cell |".to_owned();
    let mut rule = "|---|".to_owned();
    for &scheme in schemes {
        for &model in models {
            let _ = write!(head, " {} + {model} |", scheme.name());
            rule.push_str("---:|");
        }
    }
    let _ = writeln!(report, "{head}\n{rule}");
    for cell in cells {
        let mut line = format!("| `{}` |", cell.name);
        for &scheme in schemes {
            for &model in models {
                match find(all, &cell.name, model, scheme) {
                    Some(c) => _ = write!(line, " {}/{} |", c.successes, c.seeds),
                    None => line.push_str(" – |"),
                }
            }
        }
        let _ = writeln!(report, "{line}");
    }
    let _ = writeln!(report);
}

/// "What this shows": sentences computed from the numbers (no sentence is written whose
/// numbers do not support it).
fn findings(
    config: &Config,
    (all, results): (&[StressCell], &[&RunResult]),
    cells: &[CellConfig],
    models: &[DisturbanceModel],
    schemes: &[Scheme],
    report: &mut String,
) {
    let _ = writeln!(report, "## What this shows\n");
    let rate = |scheme: Scheme, model: DisturbanceModel| {
        let of: Vec<&StressCell> = all.iter().filter(|c| c.scheme == scheme && c.disturbance == model).collect();
        let (ok, n) = of.iter().fold((0, 0), |(a, b), c| (a + c.successes, b + c.seeds));
        (ok, n)
    };
    let mut overall = Vec::new();
    for &scheme in schemes {
        for &model in models {
            let (ok, n) = rate(scheme, model);
            if n > 0 {
                overall.push(format!("{} + {model} {ok}/{n} ({:.0} %)", scheme.title(), 100.0 * ok as f64 / n as f64));
            }
        }
    }
    let _ = writeln!(report, "- Loops that succeed, over every cell: {}.", overall.join("; "));
    // The offset-free estimator's effect: the final position error without it over with it,
    // per (cell, scheme), as a median.
    if models.contains(&DisturbanceModel::None) && models.contains(&DisturbanceModel::Input) {
        let mut ratios = Vec::new();
        let mut worse = Vec::new();
        for cell in cells {
            for &scheme in schemes {
                let (Some(none), Some(input)) = (
                    find(all, &cell.name, DisturbanceModel::None, scheme),
                    find(all, &cell.name, DisturbanceModel::Input, scheme),
                ) else {
                    continue;
                };
                if none.final_position_m.is_finite() && input.final_position_m > 0.0 {
                    ratios.push(none.final_position_m / input.final_position_m);
                }
                if input.successes < none.successes {
                    worse.push(format!(
                        "`{}` {} ({}/{} → {}/{})",
                        cell.name,
                        scheme.name(),
                        none.successes,
                        none.seeds,
                        input.successes,
                        input.seeds
                    ));
                }
            }
        }
        if let Some(median) = median(&mut ratios) {
            let (lo, hi) = (ratios[0], ratios[ratios.len() - 1]);
            let _ = writeln!(
                report,
                "- Offset-free estimation (`input`) divides the final position error by {median:.2} (median over \
                 {} cell × scheme pairs of the mean errors; range {lo:.2}–{hi:.2}; above 1 means `input` ends \
                 closer). {}",
                ratios.len(),
                paired_input_effect(results)
            );
        }
        if worse.is_empty() {
            let _ = writeln!(report, "- No cell and scheme succeeds less often with `input` than without it.");
        } else {
            let _ = writeln!(report, "- Cells where `input` succeeds less often than `none`: {}.", worse.join(", "));
        }
    }
    // Where the schemes part: cells in which some scheme (with some model) always succeeds and
    // another never does.
    let mut parted = Vec::new();
    for cell in cells {
        for &model in models {
            let of: Vec<&StressCell> = schemes.iter().filter_map(|&s| find(all, &cell.name, model, s)).collect();
            let best: Vec<&str> = of.iter().filter(|c| c.successes == c.seeds).map(|c| c.scheme.name()).collect();
            let never: Vec<&str> = of.iter().filter(|c| c.successes == 0).map(|c| c.scheme.name()).collect();
            if !best.is_empty() && !never.is_empty() {
                parted.push(format!("`{}` + {model}: {} always, {} never", cell.name, best.join("/"), never.join("/")));
            }
        }
    }
    if parted.is_empty() {
        let _ = writeln!(report, "- In no cell does one scheme always succeed where another never does.");
    } else {
        let _ = writeln!(report, "- Where the schemes part (all seeds succeed vs none): {}.", parted.join("; "));
    }
    // The largest yaw-rate excess and where, among groups whose loops all ran to the end (a
    // diverged loop spins without bound).
    let whole = || all.iter().filter(|c| c.diverged == 0 && c.yaw_rate_excess_max.is_finite());
    if let Some(worst) = whole().max_by(|a, b| a.yaw_rate_excess_max.total_cmp(&b.yaw_rate_excess_max)) {
        let _ = writeln!(
            report,
            "- Among groups without a diverged loop, the plant exceeds the yaw-rate limit (r_max = {:.4} rad/s in \
             the base scenario; judged on the vehicle's true r, not the controllers' prediction) by at most {} \
             rad/s, by {} in `{}` (peak |r|/r_max {}).",
            config.mpc.yaw_rate_max,
            sci(worst.yaw_rate_excess_max),
            worst.label(),
            worst.cell,
            worst.yaw_rate_limit.peak_text()
        );
    }
    let diverged: Vec<String> = all
        .iter()
        .filter(|c| c.diverged > 0)
        .map(|c| format!("{} in `{}` ({}/{})", c.label(), c.cell, c.diverged, c.seeds))
        .collect();
    if !diverged.is_empty() {
        let _ = writeln!(report, "- Loops that diverged (state or estimate non-finite): {}.", diverged.join("; "));
    }
    // Compute: the slowest group's p99.
    if let Some(slow) = all.iter().max_by(|a, b| a.compute_us.p99.total_cmp(&b.compute_us.p99)) {
        let _ = writeln!(
            report,
            "- The slowest per-tick compute is {}'s in `{}`: p50 {:.1} µs, p99 {:.1} µs (Ts = {} s).",
            slow.label(),
            slow.cell,
            slow.compute_us.p50,
            slow.compute_us.p99,
            config.scenario.ts
        );
    }
    let _ = writeln!(report);
}

/// The median of `values` (sorted in place), if any.
/// The same claim tested on the loops themselves: final position error without `input` minus
/// with it, paired on (cell, scheme, seed), neither loop diverged; the Wilcoxon signed-rank test
/// of those differences.
fn paired_input_effect(results: &[&RunResult]) -> String {
    let key = |r: &RunResult| (r.spec.cell, r.spec.scheme, r.spec.seed);
    let error = |r: &RunResult| r.summary.final_error[0].hypot(r.summary.final_error[1]);
    let with: BTreeMap<_, f64> = results
        .iter()
        .filter(|r| r.spec.disturbance == DisturbanceModel::Input && r.summary.diverged.is_none())
        .map(|r| (key(r), error(r)))
        .collect();
    let mut d: Vec<f64> = results
        .iter()
        .filter(|r| r.spec.disturbance == DisturbanceModel::None && r.summary.diverged.is_none())
        .filter_map(|r| with.get(&key(r)).map(|w| error(r) - w))
        .filter(|v| v.is_finite())
        .collect();
    if d.is_empty() {
        return String::new();
    }
    let test = super::statistics::wilcoxon_signed_rank(&d);
    let n = d.len();
    let m = median(&mut d).unwrap_or(f64::NAN);
    let verdict = if test.p_value < super::seeds::ALPHA { "" } else { " — not significant at 0.05" };
    format!(
        "Paired on {n} loops (same cell, scheme and seed, neither diverged): the error without `input` minus \
         with it has median {} m, Wilcoxon signed-rank p = {:.3e}{verdict}.",
        sci(m),
        test.p_value
    )
}

/// Sorts `values` (callers read its ends too) and returns their median, `None` if empty.
fn median(values: &mut [f64]) -> Option<f64> {
    values.sort_by(f64::total_cmp);
    (!values.is_empty()).then(|| super::statistics::median_sorted(values))
}

fn detail_tables(all: &[StressCell], cells: &[CellConfig], report: &mut String) {
    let _ = writeln!(report, "## Per cell\n");
    let _ = writeln!(
        report,
        "\"div\": loops stopped because the state or estimate became non-finite (their metrics cover the ticks \
         before it). Final and RMS errors are mean ± standard deviation over the seeds (m, rad; the table under each \
         cell gives the final errors as median [IQR] with the median's bootstrap 95 % interval, the diverged \
         seeds named and left out); the plant's \
         yaw-rate limit from its true r: \"r excess\" the largest max(0, |r| − r_max) of any tick (rad/s), \
         \"peak r/r_max\" peak |r|/r_max mean ± std (max) over the seeds, \"over\" ticks with |r| > r_max (mean \
         per run) and \"∫ exc\" ∫ max(0, |r| − r_max) dt (rectangle rule, rad, mean per run); thrust and moment the RMS applied τ (N, N·m); \"fb\" ticks \
         commanded by a fallback and \"uns\" ticks not `solved`, summed over the seeds; compute p50/p99 over \
         every tick (µs); \"it\" mean/max solver iterations per tick.\n"
    );
    for cell in cells {
        let rows: Vec<&StressCell> = all.iter().filter(|c| c.cell == cell.name).collect();
        if rows.is_empty() {
            continue;
        }
        let path = rows.iter().any(|c| c.cross_track_rms_m.is_some());
        let _ = writeln!(report, "### `{}`\n", cell.name);
        let _ = writeln!(
            report,
            "| scheme | prediction | ok | div | final pos | final ψ | RMS pos | RMS ψ | r excess | peak r/r_max | over | ∫ exc | thrust | moment | fb | uns | p50 | p99 | it |{}",
            if path { " cross-track RMS |" } else { "" }
        );
        let _ = writeln!(
            report,
            "|---|---|---:|---:|---|---|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|{}",
            if path { "---:|" } else { "" }
        );
        for c in &rows {
            let _ = writeln!(
                report,
                "| {} | {} | {}/{} | {} | {} | {} | {} | {} | {} | {} | {:.1} | {} | {:.2} | {:.3} | {} | {} | {:.1} | {:.1} | {:.1}/{} |{}",
                c.label(),
                c.prediction,
                c.successes,
                c.seeds,
                c.diverged,
                pm(c.final_position_m, c.final_position_std),
                pm(c.final_heading_rad, c.final_heading_std),
                pm(c.rms_position_m, c.rms_position_std),
                pm(c.rms_heading_rad, c.rms_heading_std),
                sci(c.yaw_rate_excess_max),
                c.yaw_rate_limit.peak_text(),
                c.yaw_rate_limit.ticks_over,
                sci(c.yaw_rate_limit.excess_integral),
                c.rms_thrust_n,
                c.rms_moment_nm,
                c.fallback_ticks,
                c.unsolved_ticks,
                c.compute_us.p50,
                c.compute_us.p99,
                c.iterations_mean,
                c.iterations_max,
                c.cross_track_rms_m.map_or_else(String::new, |v| format!(" {} |", sci(v))),
            );
        }
        let _ = writeln!(report);
        robust_table(&rows, report);
    }
}

/// A cell's final errors over the seeds as median [quartiles] (bootstrap 95 % interval of the
/// median), the diverged seeds named and left out.
fn robust_table(rows: &[&StressCell], report: &mut String) {
    let _ = writeln!(
        report,
        "| scheme | final pos, median [IQR] (95 % CI) | final ψ, median [IQR] (95 % CI) | diverged seeds |"
    );
    let _ = writeln!(report, "|---|---|---|---|");
    for c in rows {
        let diverged = &c.final_position_robust.diverged;
        let named = if diverged.is_empty() {
            "–".to_owned()
        } else {
            diverged.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
        };
        let _ = writeln!(
            report,
            "| {} | {} | {} | {named} |",
            c.label(),
            robust_text(&c.final_position_robust),
            robust_text(&c.final_heading_robust)
        );
    }
    let _ = writeln!(report);
}

/// The hardest cells: the lowest success rate over every scheme and model (ties: the larger
/// mean final position error), at most `n`.
fn hardest(all: &[StressCell], cells: &[CellConfig], n: usize) -> Vec<String> {
    let mut scored: Vec<(f64, f64, String)> = cells
        .iter()
        .filter_map(|cell| {
            let of: Vec<&StressCell> = all.iter().filter(|c| c.cell == cell.name).collect();
            let (ok, total) = of.iter().fold((0, 0), |(a, b), c| (a + c.successes, b + c.seeds));
            let error = of.iter().map(|c| c.final_position_m).filter(|v| v.is_finite()).sum::<f64>();
            (total > 0).then(|| (ok as f64 / total as f64, -error, cell.name.clone()))
        })
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    scored.into_iter().take(n).map(|(_, _, name)| name).collect()
}

#[allow(clippy::too_many_arguments)]
fn stress_figures(
    config: &Config,
    dir: &Path,
    results: &[&RunResult],
    all: &[StressCell],
    cells: &[CellConfig],
    models: &[DisturbanceModel],
    schemes: &[Scheme],
    report: &mut String,
) -> Result<(), ReportError> {
    let _ = writeln!(report, "## Figures\n");
    let names: Vec<String> = cells.iter().map(|c| c.name.clone()).collect();
    let rate = |cell: &str, model, scheme| find(all, cell, model, scheme).map(|c| c.success_rate);
    let heat = dir.join("figures/success.svg");
    figures::success_heat_map(
        "Success rate per cell (rows) and disturbance model (columns), one panel per scheme (green 100 %, red 0 %)",
        &names,
        models,
        schemes,
        &rate,
        &heat,
    )?;
    let _ = writeln!(
        report,
        "![success](figures/success.svg)\n\n*Success rate per cell (rows) and disturbance model (columns), one \
         panel per scheme.*\n"
    );
    let bars: Vec<figures::ErrorBar> = all
        .iter()
        .map(|c| figures::ErrorBar {
            cell: names.iter().position(|n| *n == c.cell).unwrap_or(0),
            scheme: c.scheme,
            disturbance: c.disturbance,
            mean: c.final_position_m,
            std: c.final_position_std,
        })
        .collect();
    figures::error_bars(
        "Final position error per cell: mean ± std over the seeds (filled: input, open: none; dashed: the tolerance)",
        &names,
        models,
        schemes,
        &bars,
        (config.experiment.success_position, "final position error [m]"),
        &dir.join("figures/final_error.svg"),
    )?;
    let _ = writeln!(
        report,
        "![final error](figures/final_error.svg)\n\n*Final position error per cell, mean ± standard deviation over \
         the seeds (log scale; filled: `input`, open: `none`; dashed: the success tolerance).*\n"
    );
    let peaks: Vec<figures::ErrorBar> = all
        .iter()
        .map(|c| figures::ErrorBar {
            cell: names.iter().position(|n| *n == c.cell).unwrap_or(0),
            scheme: c.scheme,
            disturbance: c.disturbance,
            mean: c.yaw_rate_limit.peak_ratio,
            std: c.yaw_rate_limit.peak_ratio_std,
        })
        .collect();
    figures::error_bars(
        "The plant's peak |r| / r_max per cell: mean ± std over the seeds (filled: input, open: none; dashed: the limit)",
        &names,
        models,
        schemes,
        &peaks,
        (1.0, "peak |r| / r_max in the plant"),
        &dir.join("figures/yaw_rate_peak.svg"),
    )?;
    let _ = writeln!(
        report,
        "![yaw-rate peak](figures/yaw_rate_peak.svg)\n\n*Peak |r|/r_max of the plant's true yaw rate per cell, mean ± \
         standard deviation over the seeds (log scale; filled: `input`, open: `none`; dashed: the limit, each cell's \
         own r_max).*\n"
    );
    for name in hardest(all, cells, 2) {
        let Some(index) = cells.iter().position(|c| c.name == name) else { continue };
        let of_cell: Vec<&RunResult> = results
            .iter()
            .copied()
            .filter(|r| r.spec.cell == index && r.spec.seed == config.experiment.first_seed)
            .collect();
        let cell_config = of_cell.first().map(|r| r.spec.config(config));
        let Some(cell_config) = cell_config else { continue };
        let file = format!("figures/trajectories-{name}.svg");
        figures::plane_trajectories(&cell_config, &of_cell, &format!("cell `{name}`"), &dir.join(&file))?;
        let _ = writeln!(
            report,
            "![{name}]({file})\n\n*The vehicle in the plane in cell `{name}` (one of the two hardest), seed {}, every \
             scheme (solid: `input`, dashed: `none`); black: the reference.*\n",
            config.experiment.first_seed
        );
    }
    Ok(())
}

fn recompute_section(config: &Config, report: &mut String) {
    let _ = writeln!(report, "## How to recompute every number\n");
    let _ = writeln!(
        report,
        "Each loop's run directory is `runs/<reading>-<cell>[-<model>]-<scheme>-N<N>-Nu<Nu>-s<seed>/` (the model \
         when the experiment lists them in `experiment.disturbance_models`), with the resolved `config.toml` (the cell's keys and the model applied), `trajectory.csv`, `summary.json` and \
         `latency/*.hlog`. From each run's `summary.json`: the final error `final_error` (|x − x_ref|, \
         |y − y_ref|, |ψ − ψ_ref| at t = K·Ts; position = the hypotenuse of the first two); RMS position = \
         √(mse_x + mse_y) and RMS ψ = √mse_ψ of `metrics.tracking.mse`; `metrics.yaw_rate_excess_max` and \
         `metrics.yaw_rate_limit` (`peak_ratio`, `ticks_over`, `excess_integral`: from the column `r` of \
         `trajectory.csv`, |r| against r_max per row, ∫ excess dt = Σ `yaw_excess`·Ts); thrust = \
         √(effort_X + effort_Y) and moment = √effort_N of `metrics.effort` (the mean of τ² over the rows of \
         `trajectory.csv`, columns `tau_x`, `tau_y`, `tau_n`); `metrics.fallbacks` and `metrics.unsolved_ticks`; \
         `metrics.iterations_mean`/`_max`. A loop succeeds when `outcome.success`: not diverged (`outcome.diverged`: a \
         non-finite row, |r| > 10 rad/s or a speed > 10 m/s), and position error < {} m and heading error < {} rad \
         at each of the last `outcome.hold_ticks` rows of `trajectory.csv` against the reference \
         (`scripts/outcome.py RUN` recomputes it). Means and sample standard deviations (n − 1) over the seeds; compute \
         percentiles from the merged histograms `latency/<cell>-<model>-<scheme>.compute.hlog` (ns). \
         `summary.json` here holds every number with full precision (`cells`).\n",
        config.experiment.success_position, config.experiment.success_heading
    );
}

/// The lines `auvctl exp` prints when a stress experiment is done: success per scheme and model.
pub fn main_table(cells: &[StressCell]) -> String {
    let mut totals: BTreeMap<(Scheme, DisturbanceModel), (usize, usize)> = BTreeMap::new();
    for c in cells {
        let t = totals.entry((c.scheme, c.disturbance)).or_default();
        t.0 += c.successes;
        t.1 += c.seeds;
    }
    let mut out = format!("{:<28} {:<8} {:>12}\n", "scheme", "model", "succeeded");
    for ((scheme, model), (ok, n)) in totals {
        let _ = writeln!(out, "{:<28} {:<8} {:>12}", scheme.title(), model.name(), format!("{ok}/{n}"));
    }
    out
}
