//! The envelope's report (`experiment.report = "envelope"`): where each scheme works. Its
//! loops are every reading × scheme × (N, Nu) × grid cell (set-point distance × yaw-rate
//! limit × current, `[experiment.grid]`) × seed; each run's [`Outcome`] says whether it
//! arrived (within the tolerances over the last `experiment.success_hold` seconds recorded),
//! diverged, and how it got there.
//!
//! The report gives, from the runs' `summary.json` alone (each recomputable from its
//! `trajectory.csv`, `timing.csv` and `config.toml`):
//! - a summary per reading and scheme (success per distance, diverged runs, the plant's peak
//!   |r| / r_max where a limit is set, the control cost),
//! - the frontier: per (limit, current) and (N, Nu), the farthest distance up to which at
//!   least [`FRONTIER_RATE`] of the runs arrive at every distance,
//! - heat maps of the success rate per (N, Nu) for each distance, limit and current,
//! - cost, settling and compute per (N, Nu): medians over the runs that did not diverge.
//!
//! [`Outcome`]: crate::record::summary::Outcome

use super::ReportError;
use super::aggregate::{robust_text, sci};
use super::figures;
use super::statistics::{Robust, median};
use crate::config::{Config, GridConfig, Reading, grid_position};
use crate::control::Scheme;
use crate::plan::RunResult;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// The success rate at which a scheme still "works" in a cell: 9 of 10 seeds.
pub const FRONTIER_RATE: f64 = 0.9;

/// One (reading, scheme, N, Nu, grid cell) of the envelope, over its seeds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnvelopeCell {
    /// The reading.
    pub reading: Reading,
    /// The scheme.
    pub scheme: Scheme,
    /// N.
    pub horizon: usize,
    /// Nu.
    pub control_horizon: usize,
    /// The set-point distance as a multiple of the configured one.
    pub setpoint_scale: f64,
    /// r_max (rad/s); absent: no limit.
    pub yaw_rate_max: Option<f64>,
    /// The current's speed (m/s).
    pub current_speed: f64,
    /// Runs (seeds).
    pub runs: usize,
    /// Runs whose `outcome.success` is true.
    pub successes: usize,
    /// successes / runs.
    pub success_rate: f64,
    /// The seeds of the runs that diverged (`outcome.diverged`), left out of every median.
    pub diverged: Vec<u64>,
    /// Plant peak |r| / r_max over the runs (absent without a limit).
    pub peak_ratio: Option<Robust>,
    /// Ticks with |r| > r_max, summed over the runs (0 without a limit).
    pub ticks_over: u64,
    /// J_c = Σ_i (1/K) Σ_k Δu_i(k)² (`metrics.control_cost_total`) over the runs.
    pub control_cost: Robust,
    /// Median settling time over the runs that settled (s); NaN when none did.
    pub settle_time_s: f64,
    /// Median overshoot past the set-point (m).
    pub overshoot_m: f64,
    /// Median fraction of ticks with an input at its bound.
    pub saturation_fraction: f64,
    /// Fallback ticks, summed over the runs.
    pub fallback_ticks: u64,
    /// Ticks whose solve was not certified, summed over the runs.
    pub unsolved_ticks: u64,
    /// Median over the runs of each run's compute p50 (µs; measured, machine-dependent).
    pub compute_p50_us: f64,
    /// Median over the runs of each run's compute p99 (µs).
    pub compute_p99_us: f64,
}

impl EnvelopeCell {
    /// (reading, scheme, N, Nu): what the tables group the grid cells by.
    fn pair(&self) -> (Reading, Scheme, usize, usize) {
        (self.reading, self.scheme, self.horizon, self.control_horizon)
    }
}

/// The key that orders the cells: reading, scheme (configured order), N, Nu, grid cell.
type Key = (usize, usize, usize, usize, usize);

/// Groups `results` per (reading, scheme, N, Nu, cell) and summarizes each group.
pub fn envelope_cells(config: &Config, results: &[&RunResult]) -> Vec<EnvelopeCell> {
    let Some(grid) = &config.experiment.grid else { return Vec::new() };
    let x = &config.experiment;
    let mut groups: BTreeMap<Key, Vec<&RunResult>> = BTreeMap::new();
    for r in results {
        let s = r.spec;
        let reading = x.readings.iter().position(|&q| q == s.reading).unwrap_or(usize::MAX);
        let scheme = x.schemes.iter().position(|&q| q == s.scheme).unwrap_or(usize::MAX);
        groups.entry((reading, scheme, s.horizon, s.control_horizon, s.cell)).or_default().push(r);
    }
    groups.into_iter().map(|((.., cell), rs)| summarize(grid, cell, &rs)).collect()
}

fn summarize(grid: &GridConfig, cell: usize, rs: &[&RunResult]) -> EnvelopeCell {
    let first = rs[0].spec;
    let (d, l, c) = grid_position(grid, cell);
    let limit = grid.yaw_rate_max[l];
    let diverged = |r: &RunResult| r.summary.outcome.as_ref().is_none_or(|o| o.diverged);
    let kept: Vec<&RunResult> = rs.iter().copied().filter(|r| !diverged(r)).collect();
    let tag = format!(
        "{}-{}-N{}-Nu{}-cell{cell}",
        first.reading.name(),
        first.scheme.name(),
        first.horizon,
        first.control_horizon
    );
    // Robust::labelled names the NaN-valued (diverged) seeds itself.
    let labelled = |what: &str, pick: &dyn Fn(&RunResult) -> f64| {
        let values: Vec<(u64, f64)> =
            rs.iter().map(|r| (r.spec.seed, if diverged(r) { f64::NAN } else { pick(r) })).collect();
        Robust::labelled(&format!("{tag}/{what}"), &values)
    };
    let outcome_median = |pick: &dyn Fn(&crate::record::summary::Outcome) -> Option<f64>| {
        median(kept.iter().filter_map(|r| r.summary.outcome.as_ref().and_then(pick)).collect())
    };
    let successes = rs.iter().filter(|r| r.summary.outcome.as_ref().is_some_and(|o| o.success)).count();
    EnvelopeCell {
        reading: first.reading,
        scheme: first.scheme,
        horizon: first.horizon,
        control_horizon: first.control_horizon,
        setpoint_scale: grid.setpoint_scale[d],
        yaw_rate_max: limit.is_finite().then_some(limit),
        current_speed: grid.current_speed[c],
        runs: rs.len(),
        successes,
        success_rate: successes as f64 / rs.len() as f64,
        diverged: rs.iter().filter(|r| diverged(r)).map(|r| r.spec.seed).collect(),
        peak_ratio: limit.is_finite().then(|| labelled("peak_ratio", &|r| r.summary.metrics.yaw_rate_limit.peak_ratio)),
        ticks_over: if limit.is_finite() {
            rs.iter().map(|r| r.summary.metrics.yaw_rate_limit.ticks_over).sum()
        } else {
            0
        },
        control_cost: labelled("control_cost", &|r| r.summary.metrics.control_cost_total),
        settle_time_s: outcome_median(&|o| o.settle_time_s),
        overshoot_m: outcome_median(&|o| o.overshoot_m),
        saturation_fraction: outcome_median(&|o| Some(o.saturation_fraction)),
        fallback_ticks: rs.iter().map(|r| r.summary.metrics.fallbacks.total()).sum(),
        unsolved_ticks: rs.iter().map(|r| r.summary.metrics.unsolved_ticks).sum(),
        compute_p50_us: median(kept.iter().map(|r| r.summary.compute_us.p50).collect()),
        compute_p99_us: median(kept.iter().map(|r| r.summary.compute_us.p99).collect()),
    }
}

/// "3×", "0.05" / "none", "0.2": the axes' values as the tables show them.
fn scale_text(scale: f64) -> String {
    format!("{scale}×")
}
fn limit_text(limit: Option<f64>) -> String {
    limit.map_or_else(|| "none".to_owned(), |v| format!("{v}"))
}

/// The (reading, scheme) pairs with cells, in the configuration's order.
fn schemes_of(cells: &[EnvelopeCell]) -> Vec<(Reading, Scheme)> {
    let mut out: Vec<(Reading, Scheme)> = Vec::new();
    for c in cells {
        if !out.contains(&(c.reading, c.scheme)) {
            out.push((c.reading, c.scheme));
        }
    }
    out
}

/// The (N, Nu) pairs with cells, by N then Nu.
fn horizons_of(cells: &[EnvelopeCell]) -> Vec<(usize, usize)> {
    let mut out: Vec<(usize, usize)> = cells.iter().map(|c| (c.horizon, c.control_horizon)).collect();
    out.sort_unstable();
    out.dedup();
    out
}

/// Writes the report's sections and figures; returns the cells for `summary.json`.
pub fn envelope_report(
    config: &Config,
    dir: &Path,
    results: &[&RunResult],
    report: &mut String,
) -> Result<Vec<EnvelopeCell>, ReportError> {
    let cells = envelope_cells(config, results);
    introduction(config, results.len(), report);
    let _ = writeln!(report, "## Summary\n");
    let _ = writeln!(
        report,
        "Arrivals per reading and scheme, over every (N, Nu) and cell, and per distance; diverged runs; the \
         median over the limited cells of each cell's median plant peak |r| / r_max (the worst cell's in \
         brackets); the median over the cells of each cell's median control cost J_c.\n"
    );
    report.push_str(&summary_table(&cells));
    frontier_section(config, &cells, report);
    heat_maps(config, dir, &cells, report)?;
    cost_section(results, &cells, report);
    compute_section(results, &cells, report);
    recompute_section(config, report);
    Ok(cells)
}

fn introduction(config: &Config, runs: usize, report: &mut String) {
    let x = &config.experiment;
    let s = &config.scenario;
    let _ = writeln!(report, "# The envelope: where each scheme works\n");
    let _ = writeln!(
        report,
        "Experiment `{}`: {runs} loops, run {}: reading{} {} × scheme{} {} × N ∈ {:?} × Nu ∈ {:?} (pairs with \
         Nu ≤ N) × set-point distance × yaw-rate limit × current × {} seeds ({}…{}). The base scenario goes from \
         η₀ = ({}, {}, {:.4} rad) to η_d = ({}, {}, {:.4} rad) (NED: x north, y east, ψ from north, clockwise seen \
         from above) in {} ticks of Ts = {} s; a distance of s× puts the set-point at η₀ + s·(η_d − η₀) in x and y \
         (heading kept); the current flows toward {:.4} rad from north. A loop **arrives** when it did not diverge \
         and its position error stays below {} m and its heading error below {} rad at every tick of the last {} s \
         it recorded (`outcome.success`); it **diverged** when a recorded state or estimate is non-finite, |r| \
         exceeds 10 rad/s or the speed 10 m/s (`outcome.diverged`). Diverged runs are counted and named, and left \
         out of every median. Linear MPC does not constrain the yaw rate (by design): it is judged on arrival, with \
         its peak |r| beside the others'.\n",
        x.name,
        match x.runner {
            crate::config::Runner::InProcess => "in process (the loop of `auvctl sim`)",
            crate::config::Runner::Pipeline => "as plant, estimator and controller processes over iceoryx2 (lockstep)",
        },
        if x.readings.len() > 1 { "s" } else { "" },
        x.readings.iter().map(|r| format!("`{r}`")).collect::<Vec<_>>().join(", "),
        if x.schemes.len() > 1 { "s" } else { "" },
        x.schemes.iter().map(|s| format!("`{s}`")).collect::<Vec<_>>().join(", "),
        if x.horizons.is_empty() { vec![config.mpc.horizon] } else { x.horizons.clone() },
        if x.control_horizons.is_empty() { vec![config.mpc.control_horizon] } else { x.control_horizons.clone() },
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
        x.grid.as_ref().map_or(0.0, |g| g.current_direction),
        x.success_position,
        x.success_heading,
        x.success_hold,
    );
}

/// Per reading and scheme: arrivals overall and per distance, diverged runs, and the medians
/// over the grid cells of each cell's median plant peak |r| / r_max (limited cells; the worst
/// cell's in brackets) and J_c (of the runs that did not diverge). The README's summary table
/// is this table from a run, and `auvctl exp` prints it when an envelope is done.
pub fn summary_table(cells: &[EnvelopeCell]) -> String {
    let scales = {
        let mut v: Vec<f64> = cells.iter().map(|c| c.setpoint_scale).collect();
        v.sort_by(f64::total_cmp);
        v.dedup();
        v
    };
    let mut out = String::from("| reading | scheme | runs | arrived |");
    for s in &scales {
        let _ = write!(out, " arrived at {} |", scale_text(*s));
    }
    out.push_str(" diverged | peak \\|r\\|/r_max (worst) | J_c |\n|---|---|---|---|");
    out.push_str(&"---|".repeat(scales.len()));
    out.push_str("---|---|---|\n");
    for (reading, scheme) in schemes_of(cells) {
        let of: Vec<&EnvelopeCell> = cells.iter().filter(|c| (c.reading, c.scheme) == (reading, scheme)).collect();
        let rate = |keep: &dyn Fn(&EnvelopeCell) -> bool| {
            let (ok, n) = of.iter().filter(|c| keep(c)).fold((0, 0), |(a, b), c| (a + c.successes, b + c.runs));
            if n == 0 { "–".to_owned() } else { format!("{:.0} % ({ok}/{n})", 100.0 * ok as f64 / n as f64) }
        };
        let runs: usize = of.iter().map(|c| c.runs).sum();
        let diverged: usize = of.iter().map(|c| c.diverged.len()).sum();
        let _ = write!(out, "| {reading} | {scheme} | {runs} | {} |", rate(&|_| true));
        for s in &scales {
            let _ = write!(out, " {} |", rate(&|c| c.setpoint_scale == *s));
        }
        let finite = |v: &f64| v.is_finite();
        let peaks: Vec<f64> =
            of.iter().filter_map(|c| c.peak_ratio.as_ref()).map(|r| r.median).filter(finite).collect();
        let worst = peaks.iter().copied().fold(f64::NAN, f64::max);
        let costs: Vec<f64> = of.iter().map(|c| c.control_cost.median).filter(finite).collect();
        let _ = writeln!(out, " {diverged} | {} ({}) | {} |", sci(median(peaks)), sci(worst), sci(median(costs)));
    }
    out.push('\n');
    out
}

/// The farthest distance (by index into the sorted scales) up to which every distance of
/// (reading, scheme, N, Nu, limit, current) arrives in ≥ [`FRONTIER_RATE`] of its runs.
fn frontier(of: &[&EnvelopeCell], scales: &[f64]) -> Option<f64> {
    let mut reached = None;
    for s in scales {
        match of.iter().find(|c| c.setpoint_scale == *s) {
            Some(c) if c.success_rate >= FRONTIER_RATE => reached = Some(*s),
            _ => break,
        }
    }
    reached
}

fn frontier_section(config: &Config, cells: &[EnvelopeCell], report: &mut String) {
    let Some(grid) = &config.experiment.grid else { return };
    let mut scales = grid.setpoint_scale.clone();
    scales.sort_by(f64::total_cmp);
    let pairs = horizons_of(cells);
    let _ = writeln!(report, "## The frontier: how far each scheme goes\n");
    let _ = writeln!(
        report,
        "Per yaw-rate limit and current (rows) and (N, Nu) (columns): the farthest set-point distance up to which \
         at least {:.0} % of the runs arrive at *every* distance (`–`: not even the nearest). Where the frontier \
         stops, the scheme stops working.\n",
        100.0 * FRONTIER_RATE
    );
    for (reading, scheme) in schemes_of(cells) {
        let _ = writeln!(report, "**{} ({reading})**\n", scheme.title());
        let mut head = String::from("| r_max (rad/s) | current (m/s) |");
        for (n, nu) in &pairs {
            let _ = write!(head, " N{n}/Nu{nu} |");
        }
        let _ = writeln!(report, "{head}\n|---|---|{}", "---|".repeat(pairs.len()));
        for &limit in &grid.yaw_rate_max {
            let limit = limit.is_finite().then_some(limit);
            for &speed in &grid.current_speed {
                let mut line = format!("| {} | {speed} |", limit_text(limit));
                for &(n, nu) in &pairs {
                    let of: Vec<&EnvelopeCell> = cells
                        .iter()
                        .filter(|c| {
                            c.pair() == (reading, scheme, n, nu) && c.yaw_rate_max == limit && c.current_speed == speed
                        })
                        .collect();
                    let text = if of.is_empty() {
                        " ".to_owned()
                    } else {
                        frontier(&of, &scales).map_or("–".to_owned(), scale_text)
                    };
                    let _ = write!(line, " {text} |");
                }
                let _ = writeln!(report, "{line}");
            }
        }
        report.push('\n');
    }
}

fn heat_maps(config: &Config, dir: &Path, cells: &[EnvelopeCell], report: &mut String) -> Result<(), ReportError> {
    let Some(grid) = &config.experiment.grid else { return Ok(()) };
    let pairs = horizons_of(cells);
    let mut ns: Vec<usize> = pairs.iter().map(|p| p.0).collect();
    ns.dedup();
    let mut nus: Vec<usize> = pairs.iter().map(|p| p.1).collect();
    nus.sort_unstable();
    nus.dedup();
    let _ = writeln!(report, "## Success rate per (N, Nu)\n");
    for (reading, scheme) in schemes_of(cells) {
        let rows: Vec<(f64, f64)> =
            grid.setpoint_scale.iter().flat_map(|&d| grid.current_speed.iter().map(move |&c| (d, c))).collect();
        let row_labels: Vec<String> =
            rows.iter().map(|(d, c)| format!("{} distance, current {c} m/s", scale_text(*d))).collect();
        let limits: Vec<Option<f64>> = grid.yaw_rate_max.iter().map(|&l| l.is_finite().then_some(l)).collect();
        let col_labels: Vec<String> = limits
            .iter()
            .map(|l| l.map_or_else(|| "no yaw-rate limit".to_owned(), |v| format!("|r| ≤ {v} rad/s")))
            .collect();
        let rate = |row: usize, col: usize, n: usize, nu: usize| {
            let (d, c) = rows[row];
            cells
                .iter()
                .find(|x| {
                    x.pair() == (reading, scheme, n, nu)
                        && x.setpoint_scale == d
                        && x.current_speed == c
                        && x.yaw_rate_max == limits[col]
                })
                .map(|x| x.success_rate)
        };
        let name = format!("figures/envelope-{reading}-{scheme}.svg");
        figures::envelope_heat_maps(
            &format!("{}, reading {reading}: success rate per (N, Nu)", scheme.title()),
            &row_labels,
            &col_labels,
            (&ns, &nus),
            &rate,
            &dir.join(&name),
        )?;
        let _ = writeln!(
            report,
            "![{scheme} {reading}]({name})\n\n*{} ({reading}): the fraction of seeds that arrive, per N (columns of \
             each panel) and Nu (rows), for each distance and current (panel rows) and yaw-rate limit (panel \
             columns); blank: Nu > N.*\n",
            scheme.title()
        );
    }
    Ok(())
}

fn cost_section(results: &[&RunResult], cells: &[EnvelopeCell], report: &mut String) {
    let _ = writeln!(report, "## Cost, settling and the limit per (N, Nu)\n");
    let _ = writeln!(
        report,
        "Over every grid cell and seed of a pair: arrivals, diverged runs, J_c (median [IQR] (bootstrap 95 % CI of \
         the median) over the runs that did not diverge); and the medians over the grid cells of each cell's \
         median settling time (of the runs that settled), overshoot past the set-point, fraction of ticks with an \
         input at its bound, and the plant's peak |r| / r_max (limited cells).\n"
    );
    let _ = writeln!(
        report,
        "| reading | scheme | N | Nu | arrived | diverged | J_c | settle (s) | overshoot (m) | saturated | peak \\|r\\|/r_max | fallback ticks |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for (reading, scheme) in schemes_of(cells) {
        for (n, nu) in horizons_of(cells) {
            let of: Vec<&EnvelopeCell> = cells.iter().filter(|c| c.pair() == (reading, scheme, n, nu)).collect();
            if of.is_empty() {
                continue;
            }
            let (ok, runs) = of.iter().fold((0, 0), |(a, b), c| (a + c.successes, b + c.runs));
            let diverged: usize = of.iter().map(|c| c.diverged.len()).sum();
            let costs: Vec<(u64, f64)> = results
                .iter()
                .filter(|r| {
                    (r.spec.reading, r.spec.scheme, r.spec.horizon, r.spec.control_horizon) == (reading, scheme, n, nu)
                })
                .map(|r| {
                    let gone = r.summary.outcome.as_ref().is_none_or(|o| o.diverged);
                    (r.spec.seed, if gone { f64::NAN } else { r.summary.metrics.control_cost_total })
                })
                .collect();
            let cost = Robust::labelled(&format!("{reading}-{scheme}-N{n}-Nu{nu}/control_cost"), &costs);
            let pooled = |pick: &dyn Fn(&EnvelopeCell) -> f64| {
                median(of.iter().map(|c| pick(c)).filter(|v| v.is_finite()).collect())
            };
            let peaks: Vec<f64> = of.iter().filter_map(|c| c.peak_ratio.as_ref()).map(|r| r.median).collect();
            let _ = writeln!(
                report,
                "| {reading} | {scheme} | {n} | {nu} | {ok}/{runs} | {diverged} | {} | {} | {} | {} | {} | {} |",
                robust_text(&cost),
                sci(pooled(&|c| c.settle_time_s)),
                sci(pooled(&|c| c.overshoot_m)),
                sci(pooled(&|c| c.saturation_fraction)),
                sci(median(peaks.into_iter().filter(|v| v.is_finite()).collect())),
                of.iter().map(|c| c.fallback_ticks).sum::<u64>(),
            );
        }
    }
    report.push('\n');
}

/// Compute per tick, measured: the only numbers of the report that depend on the machine.
fn compute_section(results: &[&RunResult], cells: &[EnvelopeCell], report: &mut String) {
    let _ = writeln!(report, "## Compute per tick (measured)\n");
    let _ = writeln!(
        report,
        "Per (N, Nu): the median over the cells of each cell's median run p50 and p99 of the controller's compute \
         per tick (µs, `compute_us` of each run's `summary.json`, from its `timing.csv`). Machine-dependent: a \
         rerun on another machine, or a merge of shards run on several, gives other numbers here and only here.\n"
    );
    // Where the experiment's own time goes: compute summed over the runs (mean × ticks).
    let total = |keep: &dyn Fn(&RunResult) -> bool| -> f64 {
        let seconds = |r: &RunResult| r.summary.compute_us.mean * r.summary.compute_us.count as f64 / 1e6;
        results.iter().filter(|r| keep(r)).map(|r| seconds(r)).sum()
    };
    let all = total(&|_| true);
    let shares: Vec<String> = schemes_of(cells)
        .into_iter()
        .map(|(reading, scheme)| {
            let t = total(&|r| (r.spec.reading, r.spec.scheme) == (reading, scheme));
            format!("{scheme} ({reading}) {t:.1} s ({:.0} %)", 100.0 * t / all)
        })
        .collect();
    let _ = writeln!(report, "Controller compute summed over every run: {all:.1} s — {}.\n", shares.join(", "));
    let _ = writeln!(
        report,
        "| reading | scheme | N | Nu | compute p50 (µs) | compute p99 (µs) |\n|---|---|---|---|---|---|"
    );
    for (reading, scheme) in schemes_of(cells) {
        for (n, nu) in horizons_of(cells) {
            let of: Vec<&EnvelopeCell> = cells.iter().filter(|c| c.pair() == (reading, scheme, n, nu)).collect();
            if of.is_empty() {
                continue;
            }
            let pooled = |pick: &dyn Fn(&EnvelopeCell) -> f64| {
                median(of.iter().map(|c| pick(c)).filter(|v| v.is_finite()).collect())
            };
            let _ = writeln!(
                report,
                "| {reading} | {scheme} | {n} | {nu} | {} | {} |",
                sci(pooled(&|c| c.compute_p50_us)),
                sci(pooled(&|c| c.compute_p99_us))
            );
        }
    }
    report.push('\n');
}

fn recompute_section(config: &Config, report: &mut String) {
    let _ = writeln!(report, "## How to recompute every number\n");
    let _ = writeln!(
        report,
        "Each loop is `runs/<reading>-<cell>-<scheme>-N<N>-Nu<Nu>-s<seed>/` (cell `d3-r0p05-c0p2`: 3× the \
         distance, r_max = 0.05 rad/s, a 0.2 m/s current; `rnone`: no limit, r_max = 1000 rad/s in its \
         `config.toml`) with `config.toml` (everything resolved), `trajectory.csv`, `timing.csv` and `summary.json`. \
         `outcome` in `summary.json` is computed from `trajectory.csv` and `config.toml` alone — `python3 \
         scripts/outcome.py RUN` prints it again, bit for bit: the errors e_p = √(Δx² + Δy²) and \
         e_ψ = |wrap(Δψ)| against the set-point at every row, success = every one of the last \
         round({} / Ts) rows within, settling = the `t` of the first row from which every row is within, \
         overshoot = max over the rows of (p − p_d)·ê with ê from p(0) to p_d. The peak |r| / r_max and the ticks \
         over the limit are `metrics.yaw_rate_limit` (from the `r` column), J_c is `metrics.control_cost_total` \
         (from `du_x`, `du_y`, `du_n`). Medians and quartiles are Hyndman–Fan type 7 (NumPy's default); the 95 % \
         interval of a median is a percentile bootstrap of 10⁴ resamples seeded by the cell's name. `summary.json` \
         here holds every cell (`envelope`) with full precision.\n",
        config.experiment.success_hold
    );
}
