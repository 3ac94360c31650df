//! Run metrics (DESIGN §4), in both readings of the chapter's tables.
//!
//! For each of x, y, ψ over the K recorded ticks k = 0 … K−1:
//! - *tracking* error e = x − x_ref (what the names say),
//! - *estimation* error e = x − x̂ (what the chapter actually computes: its "steady-state
//!   tracking error ‖x_i(100) − x_est,i(100)‖" and "tracking error cost ∫‖x − x_est‖²dt"),
//!
//! headings wrapped, and from them MSE = (1/K) Σ e², e_ss = |e(K−1)| (the last recorded tick,
//! the chapter's "x_i(100)"), J_t = Σ e²·Ts. The control cost is J_c = (1/K) Σ Δu_i(k)² per
//! input with Δu(k) = τ(k) − τ(k−1) of the applied (saturated) inputs, τ(−1) = 0, plus the
//! total over the three inputs (Table 3.6). The types are `summary.json`'s, in
//! [`crate::record::summary`].

use crate::config::Config;
use crate::control::{Fallback, Scheme, SolveStatus};
use crate::model::state::{PSI, R, StateVector, wrap_angle};
use crate::record::TrajectoryRow;
use crate::record::latency::LatencySummary;
use crate::record::summary::{
    ErrorMetrics, FailureCounts, FallbackCounts, Outcome, PathMetrics, RUNAWAY_SPEED, RUNAWAY_YAW_RATE, RunMetrics,
    RunSummary, YawRateLimit,
};

/// Ticks per status other than `solved`.
fn failure_counts(rows: &[TrajectoryRow]) -> FailureCounts {
    let mut c = FailureCounts::default();
    for row in rows {
        match row.status {
            SolveStatus::Solved => {}
            SolveStatus::MaxIterations => c.max_iterations += 1,
            SolveStatus::MaxTime => c.max_time += 1,
            SolveStatus::Infeasible => c.infeasible += 1,
            SolveStatus::NumericalError => c.numerical_error += 1,
            SolveStatus::Held => c.held += 1,
            SolveStatus::RealTimeIteration => c.real_time_iteration += 1,
        }
    }
    c
}

/// Ticks per fallback level.
fn fallback_counts(rows: &[TrajectoryRow]) -> FallbackCounts {
    let mut c = FallbackCounts::default();
    for row in rows {
        match row.fallback {
            Fallback::None => {}
            Fallback::Qp => c.qp += 1,
            Fallback::ShiftedPlan => c.shifted_plan += 1,
            Fallback::Brake => c.brake += 1,
        }
    }
    c
}

fn errors(rows: &[TrajectoryRow], ts: f64, other: impl Fn(&TrajectoryRow) -> StateVector) -> ErrorMetrics {
    let mut m = ErrorMetrics::default();
    let k = rows.len().max(1) as f64;
    for row in rows {
        let o = other(row);
        for i in 0..3 {
            let mut e = row.state[i] - o[i];
            if i == PSI {
                e = wrap_angle(e);
            }
            m.mse[i] += e * e / k;
            m.error_cost[i] += e * e * ts;
            m.steady_state[i] = e.abs();
        }
    }
    m
}

/// The plant's hold of the yaw-rate limit `yaw_rate_max` (rad/s) over the recorded ticks,
/// from the true yaw rate r(k) of each row (see [`YawRateLimit`]): peak |r| and its tick,
/// ticks with |r| > r_max, and ∫ max(0, |r| − r_max) dt ≈ Σ_k max(0, |r(k)| − r_max)·`ts`
/// (rectangle rule, r held over each interval as it is sampled). A NaN yaw rate makes the
/// peak, its ratio and the integral NaN.
pub fn yaw_rate_limit(rows: &[TrajectoryRow], ts: f64, yaw_rate_max: f64) -> YawRateLimit {
    let mut m = YawRateLimit { r_max: yaw_rate_max, ..YawRateLimit::default() };
    for row in rows {
        let r = row.state[R];
        let magnitude = r.abs();
        if r.is_nan() {
            m.peak = f64::NAN;
        } else if magnitude > m.peak {
            m.peak = magnitude;
            m.peak_tick = row.tick;
        }
        if magnitude > yaw_rate_max {
            m.ticks_over += 1;
        }
        m.excess_integral += crate::record::trajectory::yaw_excess(r, yaw_rate_max) * ts;
    }
    if m.peak.is_nan() {
        m.peak_tick = 0;
    }
    m.peak_ratio = m.peak / yaw_rate_max;
    m
}

/// Metrics of the recorded ticks against `reference` (x_ref(k) for row k, which may move),
/// at the interval `ts` (s), with the yaw-rate limit `yaw_rate_max` (rad/s).
pub fn run_metrics(
    rows: &[TrajectoryRow],
    reference: &crate::control::ReferencePath,
    ts: f64,
    yaw_rate_max: f64,
) -> RunMetrics {
    let k = rows.len().max(1) as f64;
    let mut control_cost = [0.0; 3];
    let mut effort = [0.0; 3];
    let mut yaw_rate_excess_max = 0.0_f64;
    for row in rows {
        for i in 0..3 {
            control_cost[i] += row.delta[i] * row.delta[i] / k;
            effort[i] += row.command[i] * row.command[i] / k;
        }
        // NaN-propagating: a non-finite yaw rate makes the excess NaN, not 0.
        let excess = (row.state[R].abs() - yaw_rate_max).max(0.0);
        yaw_rate_excess_max = if row.state[R].is_nan() { f64::NAN } else { yaw_rate_excess_max.max(excess) };
    }
    let failed = failure_counts(rows);
    RunMetrics {
        tracking: errors(rows, ts, |row| reference.at(row.tick)),
        estimation: errors(rows, ts, |r| r.estimate),
        control_cost,
        control_cost_total: control_cost.iter().sum(),
        effort,
        yaw_rate_excess_max,
        yaw_rate_limit: yaw_rate_limit(rows, ts, yaw_rate_max),
        iterations_mean: rows.iter().map(|r| f64::from(r.iterations)).sum::<f64>() / k,
        iterations_max: rows.iter().map(|r| r.iterations).max().unwrap_or(0),
        unsolved_ticks: failed.total(),
        failed,
        fallbacks: fallback_counts(rows),
    }
}

/// The [`Outcome`] of the recorded `rows` of a loop run with `config` (see its fields for the
/// definitions): only recorded numbers and the configuration, in an order a reader of
/// `trajectory.csv` can repeat operation for operation (`scripts/outcome.py` does).
pub fn outcome(config: &Config, rows: &[TrajectoryRow]) -> Outcome {
    let x = &config.experiment;
    let path = config.reference_path();
    let within = |row: &TrajectoryRow| {
        let (position, heading) = pose_errors(row, &path.at(row.tick));
        position < x.success_position && heading < x.success_heading
    };
    let hold_ticks = ((x.success_hold / config.scenario.ts).round() as u64).max(1);
    let window = rows.len().saturating_sub(hold_ticks as usize);
    let finite = rows.iter().all(|r| r.state.iter().chain(r.estimate.iter()).all(|v| v.is_finite()));
    let runaway_tick = rows
        .iter()
        .find(|r| {
            let speed = (r.state[3] * r.state[3] + r.state[4] * r.state[4]).sqrt();
            speed > RUNAWAY_SPEED || r.state[R].abs() > RUNAWAY_YAW_RATE
        })
        .map(|r| r.tick);
    let diverged = !finite || runaway_tick.is_some();
    let settled_from = rows.iter().rposition(|r| !within(r)).map_or(0, |last_out| last_out + 1);
    let (position_error, heading_error) =
        rows.last().map_or((f64::NAN, f64::NAN), |row| pose_errors(row, &path.at(row.tick)));
    let (low, high) = (config.plant.tau_min, config.plant.tau_max);
    let saturated = rows.iter().filter(|r| (0..3).any(|i| r.command[i] <= low[i] || r.command[i] >= high[i])).count();
    Outcome {
        success: !diverged && !rows.is_empty() && rows[window..].iter().all(within),
        hold_ticks,
        position_error,
        heading_error,
        settle_time_s: rows.get(settled_from).map(|r| r.t),
        overshoot_m: overshoot(config, rows, &path),
        saturation_fraction: saturated as f64 / rows.len().max(1) as f64,
        runaway_tick,
        diverged,
    }
}

/// (e_p, e_ψ) of `row` against the reference pose `reference`: √(Δx² + Δy²) (m) and
/// |wrap(Δψ)| (rad).
fn pose_errors(row: &TrajectoryRow, reference: &StateVector) -> (f64, f64) {
    let (dx, dy) = (row.state[0] - reference[0], row.state[1] - reference[1]);
    ((dx * dx + dy * dy).sqrt(), wrap_angle(row.state[PSI] - reference[PSI]).abs())
}

/// The largest passage beyond a held set-point along the start → set-point line (m, ≥ 0).
fn overshoot(config: &Config, rows: &[TrajectoryRow], path: &crate::control::ReferencePath) -> Option<f64> {
    if path.is_moving() {
        return None;
    }
    let (start, goal) = (config.scenario.initial_position, config.scenario.setpoint_position);
    let (dx, dy) = (goal[0] - start[0], goal[1] - start[1]);
    let distance = (dx * dx + dy * dy).sqrt();
    if distance == 0.0 {
        return None;
    }
    let (ex, ey) = (dx / distance, dy / distance);
    let passed = rows.iter().map(|r| (r.state[0] - goal[0]) * ex + (r.state[1] - goal[1]) * ey);
    Some(passed.fold(0.0_f64, f64::max))
}

/// [`PathMetrics`] of the recorded ticks along `reference`.
pub fn path_metrics(rows: &[TrajectoryRow], reference: &crate::control::ReferencePath) -> PathMetrics {
    let mut m = PathMetrics::default();
    let k = rows.len().max(1) as f64;
    for row in rows {
        let r = reference.at(row.tick);
        let (s, c) = r[PSI].sin_cos();
        let cross = -s * (row.state[0] - r[0]) + c * (row.state[1] - r[1]);
        let heading = wrap_angle(row.state[PSI] - r[PSI]);
        m.cross_track_rms += cross * cross / k;
        m.heading_rms += heading * heading / k;
        m.cross_track_max = m.cross_track_max.max(cross.abs());
        m.heading_max = m.heading_max.max(heading.abs());
    }
    m.cross_track_rms = m.cross_track_rms.sqrt();
    m.heading_rms = m.heading_rms.sqrt();
    m
}

/// The summary of one closed loop of `scheme` (seed `seed`, configuration `config`) from its
/// recorded `rows`, the state after the last of them, and the active controller's compute and
/// solver times (ns): what `auvctl sim` and `auvctl run` both write, the pipeline's own numbers
/// left to the caller.
pub fn run_summary(
    config: &Config,
    scheme: Scheme,
    seed: u64,
    rows: &[TrajectoryRow],
    final_state: &StateVector,
    (compute_ns, solve_ns): (&[u64], &[u64]),
) -> RunSummary {
    let path = config.reference_path();
    let reference = path.at(rows.last().map_or(0, |row| row.tick + 1));
    let final_error = crate::model::state_difference(final_state, &reference);
    let (horizon, control_horizon) = (config.mpc.horizon, config.mpc.control_horizon);
    RunSummary {
        scheme: scheme.name().to_owned(),
        filter: config.filter_choice(scheme).name().to_owned(),
        seed,
        ticks: rows.len() as u64,
        ts: config.scenario.ts,
        horizon,
        control_horizon,
        prediction: Some(config.prediction()),
        neurons: (scheme == Scheme::Rnn).then(|| config.rnn_settings().layout.dimensions(horizon, control_horizon).1),
        final_error: [final_error[0].abs(), final_error[1].abs(), final_error[2].abs()],
        final_state: Some((*final_state).into()),
        metrics: run_metrics(rows, &path, config.scenario.ts, config.mpc.yaw_rate_max),
        compute_us: LatencySummary::from_nanoseconds(compute_ns),
        solve_us: LatencySummary::from_nanoseconds(solve_ns),
        prepare_us: None,
        pipeline: None,
        swaps: None,
        missed_ticks: None,
        safeguard_restarts: None,
        rejected_feedbacks: None,
        diverged: None,
        path: path.is_moving().then(|| path_metrics(rows, &path)),
        outcome: Some(outcome(config, rows)),
    }
}

/// The two-sided 95 % quantile t_{0.975, ν} of Student's t distribution with ν ≥ 1 degrees
/// of freedom: tabulated (7 digits) for ν ≤ 9, else the Cornish–Fisher expansion in 1/ν of
/// Abramowitz & Stegun 26.7.5 to the 1/ν⁴ term, within 5·10⁻⁶ relative of the exact value
/// from ν = 10 on (a test checks tabulated values at ν = 10, 19, 30, 120).
pub fn student_t_975(degrees_of_freedom: u64) -> f64 {
    const SMALL: [f64; 9] =
        [12.706_205, 4.302_653, 3.182_446, 2.776_445, 2.570_582, 2.446_912, 2.364_624, 2.306_004, 2.262_157];
    match degrees_of_freedom {
        0 | 1 => SMALL[0],
        nu @ 2..=9 => SMALL[nu as usize - 1],
        nu => {
            let nu = nu as f64;
            let z: f64 = 1.959_963_984_540_054; // Φ⁻¹(0.975)
            let g1 = (z.powi(3) + z) / 4.0;
            let g2 = (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / 96.0;
            let g3 = (3.0 * z.powi(7) + 19.0 * z.powi(5) + 17.0 * z.powi(3) - 15.0 * z) / 384.0;
            let g4 =
                (79.0 * z.powi(9) + 776.0 * z.powi(7) + 1482.0 * z.powi(5) - 1920.0 * z.powi(3) - 945.0 * z) / 92_160.0;
            z + g1 / nu + g2 / nu.powi(2) + g3 / nu.powi(3) + g4 / nu.powi(4)
        }
    }
}

/// The mean of `values` and the half-width of its 95 % confidence interval,
/// t_{0.975, n−1}·s/√n with s the sample standard deviation (n − 1): the interval of the
/// mean over seeds, each seed one independent draw. NaN half-width for fewer than 2 values.
pub fn mean_ci95(values: &[f64]) -> (f64, f64) {
    let n = values.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, f64::NAN);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, student_t_975(n as u64 - 1) * (var / n as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn student_t_quantiles_match_the_tables() {
        // t_{0.975, ν} to 7 digits (R's qt(0.975, ν)); the expansion takes over at ν = 10.
        for (nu, exact) in
            [(3, 3.182_446), (9, 2.262_157), (10, 2.228_139), (19, 2.093_024), (30, 2.042_272), (120, 1.979_930)]
        {
            let t = student_t_975(nu);
            assert!((t - exact).abs() < 5e-6 * exact + 1e-6, "ν = {nu}: {t} vs {exact}");
        }
    }

    #[test]
    fn the_confidence_interval_of_a_mean() {
        // 1, 2, …, 20: mean 10.5, s = √35 = 5.9161, t₁₉ = 2.0930 → half-width 2.7688.
        let values: Vec<f64> = (1..=20).map(f64::from).collect();
        let (mean, half) = mean_ci95(&values);
        assert_eq!(mean, 10.5);
        assert!((half - 2.0930 * 35f64.sqrt() / 20f64.sqrt()).abs() < 1e-3, "{half}");
        assert!(mean_ci95(&[3.0]).1.is_nan());
    }
}
