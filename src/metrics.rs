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
//! total over the three inputs (Table 3.6).

use crate::control::{Fallback, SolveStatus};
use crate::model::state::{PSI, StateVector, wrap_angle};
use crate::record::TrajectoryRow;
use serde::{Deserialize, Serialize};

/// MSE, steady-state error and error cost for x, y, ψ (m², m, m²·s for positions; rad², rad,
/// rad²·s for the heading).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct ErrorMetrics {
    /// (1/K) Σ e².
    pub mse: [f64; 3],
    /// |e(K−1)|.
    pub steady_state: [f64; 3],
    /// Σ e²·Ts.
    pub error_cost: [f64; 3],
}

/// All metrics of one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct RunMetrics {
    /// Against the set-point.
    pub tracking: ErrorMetrics,
    /// Against the estimate.
    pub estimation: ErrorMetrics,
    /// J_c per input (N², N², (N·m)²).
    pub control_cost: [f64; 3],
    /// Σ of `control_cost`.
    pub control_cost_total: f64,
    /// Mean solver iterations per tick.
    pub iterations_mean: f64,
    /// Largest solver iterations of a tick.
    pub iterations_max: u32,
    /// Ticks whose status was not `solved`.
    pub unsolved_ticks: u64,
    /// Those ticks by status.
    #[serde(default)]
    pub failed: FailureCounts,
    /// Ticks by the fallback that produced the applied command.
    #[serde(default)]
    pub fallbacks: FallbackCounts,
}

/// Ticks per status other than `solved`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct FailureCounts {
    /// Stopped at the iteration cap.
    pub max_iterations: u64,
    /// Stopped at the realtime budget.
    pub max_time: u64,
    /// Infeasible problem.
    pub infeasible: u64,
    /// Non-finite numbers or a failed factorization.
    pub numerical_error: u64,
    /// No command in time: τ(k−1) held by the plant (pipeline runs).
    pub held: u64,
}

/// Ticks per fallback level (see [`crate::control::fallback`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct FallbackCounts {
    /// (1) The exact active-set solution of the same QP.
    pub qp: u64,
    /// (2) The last plan, shifted.
    pub shifted_plan: u64,
    /// (3) The braking command.
    pub brake: u64,
}

impl FailureCounts {
    fn count(rows: &[TrajectoryRow]) -> Self {
        let mut c = Self::default();
        for row in rows {
            match row.status {
                SolveStatus::Solved => {}
                SolveStatus::MaxIterations => c.max_iterations += 1,
                SolveStatus::MaxTime => c.max_time += 1,
                SolveStatus::Infeasible => c.infeasible += 1,
                SolveStatus::NumericalError => c.numerical_error += 1,
                SolveStatus::Held => c.held += 1,
            }
        }
        c
    }
}

impl FallbackCounts {
    fn count(rows: &[TrajectoryRow]) -> Self {
        let mut c = Self::default();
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

    /// All ticks that fell back.
    pub fn total(&self) -> u64 {
        self.qp + self.shifted_plan + self.brake
    }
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

/// Metrics of the recorded ticks for the set-point `reference` and interval `ts` (s).
pub fn run_metrics(rows: &[TrajectoryRow], reference: &StateVector, ts: f64) -> RunMetrics {
    let k = rows.len().max(1) as f64;
    let mut control_cost = [0.0; 3];
    for row in rows {
        for (i, c) in control_cost.iter_mut().enumerate() {
            *c += row.delta[i] * row.delta[i] / k;
        }
    }
    RunMetrics {
        tracking: errors(rows, ts, |_| *reference),
        estimation: errors(rows, ts, |r| r.estimate),
        control_cost,
        control_cost_total: control_cost.iter().sum(),
        iterations_mean: rows.iter().map(|r| f64::from(r.iterations)).sum::<f64>() / k,
        iterations_max: rows.iter().map(|r| r.iterations).max().unwrap_or(0),
        unsolved_ticks: rows.iter().filter(|r| r.status != SolveStatus::Solved).count() as u64,
        failed: FailureCounts::count(rows),
        fallbacks: FallbackCounts::count(rows),
    }
}

/// Percentiles of a latency sample (µs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct LatencySummary {
    /// Number of samples.
    pub count: u64,
    /// Arithmetic mean.
    pub mean: f64,
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest sample.
    pub max: f64,
}

impl LatencySummary {
    /// Exact nearest-rank percentiles (the smallest sample with at least p·n samples at or
    /// below it) of nanosecond samples, reported in µs.
    pub fn from_nanoseconds(samples: &[u64]) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        let mut sorted = samples.to_vec();
        sorted.sort_unstable();
        let n = sorted.len();
        let rank = |p: f64| sorted[((p * n as f64).ceil() as usize).clamp(1, n) - 1] as f64 / 1e3;
        Self {
            count: n as u64,
            mean: sorted.iter().map(|&v| v as f64).sum::<f64>() / n as f64 / 1e3,
            p50: rank(0.5),
            p90: rank(0.9),
            p99: rank(0.99),
            p999: rank(0.999),
            max: sorted[n - 1] as f64 / 1e3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let samples: Vec<u64> = (1..=1000).map(|v| v * 1000).collect();
        let s = LatencySummary::from_nanoseconds(&samples);
        assert_eq!((s.p50, s.p90, s.p99, s.p999, s.max), (500.0, 900.0, 990.0, 999.0, 1000.0));
        assert!((s.mean - 500.5).abs() < 1e-9);
    }
}
