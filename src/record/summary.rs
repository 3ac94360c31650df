//! `summary.json` of one run: what `auvctl sim` and `auvctl run` print and write, and the
//! metrics in it (computed by [`crate::metrics`]).

use crate::record::latency::LatencySummary;
use crate::record::plant_report::SwapRecord;
use serde::{Deserialize, Serialize};
use std::fmt;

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
    /// Control effort (1/K) Σ τ_i(k)² per input of the applied commands (N², N², (N·m)²).
    #[serde(default)]
    pub effort: [f64; 3],
    /// The largest excess of the yaw rate over its limit, max_k max(0, |r(k)| − r_max) (rad/s);
    /// NaN if a yaw rate was not finite.
    #[serde(default)]
    pub yaw_rate_excess_max: f64,
    /// The yaw-rate limit as the plant held it (true r, not the controllers' prediction).
    #[serde(default)]
    pub yaw_rate_limit: YawRateLimit,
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

/// How the vehicle held the yaw-rate limit |r| ≤ r_max, judged in the plant: from the true
/// yaw rate r(k) of every recorded tick k = 0 … K−1 (`trajectory.csv`'s `r` column; x(K),
/// after the last interval, is not a recorded tick), whatever status the controller reported.
/// Surge and sway speeds have no configured limit, so there is nothing to judge them against.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct YawRateLimit {
    /// r_max (rad/s), `mpc.yaw_rate_max`.
    pub r_max: f64,
    /// max_k |r(k)| (rad/s); NaN if a recorded yaw rate was NaN.
    pub peak: f64,
    /// `peak` / r_max (1 = at the limit).
    pub peak_ratio: f64,
    /// The first tick k at which |r(k)| = `peak` (0 with no ticks or a NaN peak).
    pub peak_tick: u64,
    /// Ticks with |r(k)| > r_max.
    pub ticks_over: u64,
    /// ∫ max(0, |r| − r_max) dt by the rectangle rule over the recorded ticks,
    /// Σ_k max(0, |r(k)| − r_max)·Ts (rad): the heading the vehicle turned beyond the limit.
    pub excess_integral: f64,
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
    /// One real-time SQP iteration applied uncertified (`nmpc.method = "sqp_rti"`, and the
    /// feedback of `sqp_rti_split` and `sqp_advanced_step`; not a failure: no fallback acted).
    #[serde(default)]
    pub real_time_iteration: u64,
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
    /// All ticks whose status was not `solved` (real-time iterations included: applied, but
    /// not certified).
    pub fn total(&self) -> u64 {
        self.max_iterations
            + self.max_time
            + self.infeasible
            + self.numerical_error
            + self.held
            + self.real_time_iteration
    }
}

impl FallbackCounts {
    /// All ticks that fell back.
    pub fn total(&self) -> u64 {
        self.qp + self.shifted_plan + self.brake
    }
}

/// Everything a run reports about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// `lmpc`, `nmpc`, `rnn` or `qp`.
    pub scheme: String,
    /// The estimator that fed it (`kf`, `ekf`, `truth`).
    pub filter: String,
    /// The run seed.
    pub seed: u64,
    /// K.
    pub ticks: u64,
    /// Ts (s).
    pub ts: f64,
    /// N.
    pub horizon: usize,
    /// Nu.
    pub control_horizon: usize,
    /// Neurons of MPC-RNN's network (rows of E), if the scheme is `rnn`.
    pub neurons: Option<usize>,
    /// The prediction after the last move, `mpc.prestabilize` resolved at N: `held` or
    /// `prestabilized` (absent in summaries written before it was recorded).
    #[serde(default)]
    pub prediction: Option<crate::config::Prediction>,
    /// |x(K) − x_ref| for x (m), y (m), ψ (rad) at t = K·Ts, after the last interval (`null`
    /// where x(K) is not finite).
    #[serde(with = "crate::floats")]
    pub final_error: [f64; 3],
    /// x(K) = (x, y, ψ, u, v, r) after the last interval, which trajectory.csv (one row per
    /// tick with its input) does not hold: `final_error` is recomputable from it (absent in
    /// summaries written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none", with = "crate::floats::option")]
    pub final_state: Option<[f64; 6]>,
    /// Metrics over the recorded ticks.
    pub metrics: RunMetrics,
    /// Estimate received → command ready (µs).
    pub compute_us: LatencySummary,
    /// Solver only (µs).
    pub solve_us: LatencySummary,
    /// The real-time iteration's preparation phase (µs), run after each command is out and
    /// not part of the compute or solver times (`nmpc.method = "sqp_rti_split"` or
    /// `"sqp_advanced_step"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prepare_us: Option<LatencySummary>,
    /// What only a run through the process pipeline has (absent for `auvctl sim`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pipeline: Option<PipelineSummary>,
    /// Every switch of the applied controller (pipeline runs; `trajectory.csv`'s
    /// `controller` column shows the id applied each tick).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub swaps: Option<Vec<SwapRecord>>,
    /// Ticks without a valid command in time, τ held (pipeline runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub missed_ticks: Option<u64>,
    /// NMPC by SQP (`auvctl sim`): ticks on which a cold start (hold, zero, brake) gave a
    /// better certified solution than the warm start ([`crate::control::nmpc`]'s safeguard).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub safeguard_restarts: Option<u64>,
    /// NMPC by `sqp_rti_split` or `sqp_advanced_step` (`auvctl sim`): prepared ticks whose
    /// feedback phase was refused (the tick too far from the prediction,
    /// `nmpc.feedback_tolerance`), each solved whole instead.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rejected_feedbacks: Option<u64>,
    /// Why the loop stopped before its last tick, when it diverged (the state or the estimate
    /// became non-finite) and the experiment records that as its outcome (`experiment.report =
    /// "stress"`); the metrics are then over the ticks before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diverged: Option<String>,
    /// Errors along a moving reference (`scenario.reference` = line or circle; absent for a
    /// set-point).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<PathMetrics>,
    /// How the loop ended, judged on its recorded rows (absent in summaries written before it
    /// was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outcome: Option<Outcome>,
}

/// A recorded speed ‖(u, v)‖ (m/s) beyond which a loop counts as diverged, finite or not:
/// the vehicle (26 kg, ±400 N) cruises at ≲ 3 m/s; at 10 m/s it is no model of anything.
pub const RUNAWAY_SPEED: f64 = 10.0;
/// A recorded yaw rate |r| (rad/s) beyond which a loop counts as diverged: 10 rad/s is more
/// than a turn and a half per second.
pub const RUNAWAY_YAW_RATE: f64 = 10.0;

/// How a loop ended, computed from `trajectory.csv`'s rows and the run's `config.toml` alone
/// ([`crate::metrics::outcome`]; `scripts/outcome.py` recomputes it to the bit). Errors are
/// against the reference at each tick: e_p = √((x − x_ref)² + (y − y_ref)²) (m) and
/// e_ψ = |wrap(ψ − ψ_ref)| (rad); a tick is *within* when e_p < `experiment.success_position`
/// and e_ψ < `experiment.success_heading`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// Arrived: not diverged, and every one of the last `hold_ticks` recorded ticks within.
    pub success: bool,
    /// round(`experiment.success_hold` / Ts) (at least 1), the window the arrival must hold
    /// over; all the rows when the run recorded fewer.
    pub hold_ticks: u64,
    /// e_p at the last recorded tick (m).
    pub position_error: f64,
    /// e_ψ at the last recorded tick (rad).
    pub heading_error: f64,
    /// t (s, the `t` column) of the first tick from which every recorded tick is within;
    /// absent when the last one is not.
    pub settle_time_s: Option<f64>,
    /// How far the vehicle passed the set-point along the line from its start to it (m, ≥ 0):
    /// max over the ticks of (p(k) − p_d)·ê, ê the unit vector from p(0) to p_d; absent for a
    /// moving reference or a set-point at the start.
    pub overshoot_m: Option<f64>,
    /// Fraction of the recorded ticks with some input at its actuator bound (τ_i =
    /// `plant.tau_min[i]` or `plant.tau_max[i]`: the recorded τ is the saturated one).
    pub saturation_fraction: f64,
    /// The first tick whose speed ‖(u, v)‖ exceeds [`RUNAWAY_SPEED`] or whose |r| exceeds
    /// [`RUNAWAY_YAW_RATE`].
    pub runaway_tick: Option<u64>,
    /// A non-finite recorded state or estimate, a runaway, or a loop stopped by divergence
    /// (`diverged` of the summary): its own outcome, never counted in the medians.
    pub diverged: bool,
}

/// Per-controller latency of a pipeline run, from its HDR histograms (µs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerLatency {
    /// Controller id.
    pub id: u32,
    /// Its scheme (`noop` for the transport benchmark's).
    pub scheme: String,
    /// Estimate received → command ready.
    pub compute_us: LatencySummary,
    /// The solver alone.
    pub solve_us: LatencySummary,
    /// The real-time iteration's preparation phase, after the command is out
    /// (`<node>.prepare.hlog`; `sqp_rti_split`, `sqp_advanced_step`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prepare_us: Option<LatencySummary>,
}

/// The process pipeline's own numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PipelineSummary {
    /// `lockstep` or `realtime`.
    pub clock: String,
    /// Realtime tick period (ms).
    pub period_ms: Option<f64>,
    /// Wall time from spawning the processes to all of them being ready (s).
    #[serde(default)]
    pub startup_s: f64,
    /// Wall time from the start order to the plant's exit (s).
    pub wall_time_s: f64,
    /// Commands rejected as invalid.
    pub rejected_commands: u64,
    /// Commands of the active controller that arrived after their tick's deadline.
    pub late_commands: u64,
    /// Ticks a standby covered for the active controller.
    #[serde(default)]
    pub covered_ticks: u64,
    /// Realtime: missed ticks the plant itself lost (it was paused or starved past their
    /// deadline); counted in `missed_ticks` too.
    #[serde(default)]
    pub lost_ticks: u64,
    /// Samples the plant and the supervisor dropped as sent by a process other than the one
    /// registered for their role (`plant.json`'s `foreign_samples` plus the supervisor's own;
    /// each foreign sender is an event `foreign_sample` in `events.jsonl`).
    #[serde(default)]
    pub foreign_samples: u64,
    /// State published → active command received, from `latency/plant.loop.hlog`.
    pub loop_latency_us: LatencySummary,
    /// The estimator's step, from `latency/estimator.hlog`.
    pub estimator_us: LatencySummary,
    /// Each controller's latency.
    pub controllers: Vec<ControllerLatency>,
}

fn row(f: &mut fmt::Formatter<'_>, label: &str, v: &[f64; 3]) -> fmt::Result {
    writeln!(f, "  {label:<26}{:>13.4e}{:>13.4e}{:>13.4e}", v[0], v[1], v[2])
}

/// Tracking errors along a moving reference, over every recorded tick k against x_ref(k):
/// the cross-track error is the position error perpendicular to the reference's course χ_ref
/// = ψ_ref (its sway is 0), e_ct = −sin χ_ref (x − x_ref) + cos χ_ref (y − y_ref) — for a line
/// the distance to it, for a circle the radial error to first order.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct PathMetrics {
    /// RMS of e_ct (m).
    pub cross_track_rms: f64,
    /// max |e_ct| (m).
    pub cross_track_max: f64,
    /// RMS of the wrapped heading error ψ − ψ_ref (rad).
    pub heading_rms: f64,
    /// max |ψ − ψ_ref| (rad).
    pub heading_max: f64,
}

impl fmt::Display for RunSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let m = &self.metrics;
        writeln!(
            f,
            "{} with {} | seed {} | {} ticks × {} s | N = {}, Nu = {}{}{}",
            self.scheme,
            self.filter,
            self.seed,
            self.ticks,
            self.ts,
            self.horizon,
            self.control_horizon,
            self.prediction.map(|p| format!(", {p} prediction")).unwrap_or_default(),
            self.neurons.map(|n| format!(" | {n} neurons")).unwrap_or_default()
        )?;
        writeln!(f, "  {:<26}{:>13}{:>13}{:>13}", "", "x [m]", "y [m]", "psi [rad]")?;
        row(f, &format!("final |error| at {:.1} s", self.ticks as f64 * self.ts), &self.final_error)?;
        row(f, "MSE, tracking x - x_ref", &m.tracking.mse)?;
        row(f, "MSE, estimation x - xhat", &m.estimation.mse)?;
        row(f, "e_ss, tracking", &m.tracking.steady_state)?;
        row(f, "e_ss, estimation", &m.estimation.steady_state)?;
        if let Some(p) = &self.path {
            writeln!(
                f,
                "  along the path          cross-track RMS {:.4e} m, max {:.4e} m; heading RMS {:.4e} rad, max {:.4e} rad",
                p.cross_track_rms, p.cross_track_max, p.heading_rms, p.heading_max
            )?;
        }
        let y = &m.yaw_rate_limit;
        writeln!(
            f,
            "  yaw-rate limit (plant)  peak |r| {:.4} rad/s = {:.3} r_max at tick {} | {} ticks over | ∫excess dt {:.4e} rad",
            y.peak, y.peak_ratio, y.peak_tick, y.ticks_over, y.excess_integral
        )?;
        writeln!(
            f,
            "  control cost J_c        X {:.4e}  Y {:.4e}  N {:.4e}  total {:.4e}",
            m.control_cost[0], m.control_cost[1], m.control_cost[2], m.control_cost_total
        )?;
        let c = &self.compute_us;
        let s = &self.solve_us;
        writeln!(
            f,
            "  compute [µs]            mean {:.1}  p50 {:.1}  p99 {:.1}  max {:.1}",
            c.mean, c.p50, c.p99, c.max
        )?;
        writeln!(
            f,
            "  solver  [µs]            mean {:.1}  p50 {:.1}  p99 {:.1}  max {:.1}",
            s.mean, s.p50, s.p99, s.max
        )?;
        if let Some(p) = &self.prepare_us {
            writeln!(
                f,
                "  prepare [µs]            mean {:.1}  p50 {:.1}  p99 {:.1}  max {:.1}  (after each command, for the next tick){}",
                p.mean,
                p.p50,
                p.p99,
                p.max,
                self.rejected_feedbacks.map(|n| format!(" | ticks solved whole {n}")).unwrap_or_default()
            )?;
        }
        write!(
            f,
            "  iterations              mean {:.1}  max {}  | ticks not solved: {}",
            m.iterations_mean, m.iterations_max, m.unsolved_ticks
        )?;
        let (x, b) = (&m.failed, &m.fallbacks);
        write!(
            f,
            "\n  failed solves           max_iterations {}  max_time {}  infeasible {}  numerical_error {}  held {}\n  \
             fallbacks               qp {}  shifted_plan {}  brake {}",
            x.max_iterations, x.max_time, x.infeasible, x.numerical_error, x.held, b.qp, b.shifted_plan, b.brake
        )?;
        if x.real_time_iteration > 0 {
            write!(
                f,
                "\n  uncertified             real_time_iteration {} (applied, no convergence check)",
                x.real_time_iteration
            )?;
        }
        if let Some(p) = &self.pipeline {
            let l = &p.loop_latency_us;
            write!(
                f,
                "\n  pipeline ({}{})         {:.2} s wall | missed ticks {}{} | covered {} | rejected {} | late {}\n  loop latency [µs]       p50 {:.1}  p99 {:.1}  max {:.1}  (state published → command received)",
                p.clock,
                p.period_ms.map(|ms| format!(", {ms} ms")).unwrap_or_default(),
                p.wall_time_s,
                self.missed_ticks.unwrap_or(0),
                if p.lost_ticks > 0 {
                    format!(" ({} lost to a pause of the plant)", p.lost_ticks)
                } else {
                    String::new()
                },
                p.covered_ticks,
                p.rejected_commands,
                p.late_commands,
                l.p50,
                l.p99,
                l.max
            )?;
            if p.foreign_samples > 0 {
                write!(
                    f,
                    "\n  foreign samples         {} dropped (another process published on the loop's services; events.jsonl names it)",
                    p.foreign_samples
                )?;
            }
            for swap in self.swaps.iter().flatten() {
                write!(f, "\n  switch at tick {:<11} {} → {} ({})", swap.tick, swap.from, swap.to, swap.reason)?;
            }
        }
        Ok(())
    }
}
