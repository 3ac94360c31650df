//! The chapter's published numbers (Tables 3.2–3.7 of `shared/seed/`) and, for each of its
//! experiment-1 tables, the one metric and reading of ours it is compared with — the
//! like-for-like number printed beside it ([`STATE_TABLES`], [`RUNTIME_READING`],
//! [`CONTROL_COST_READING`]). Why each is mapped as it is, is written beside it and in the
//! report; the README's *Metrics* section lists the same mapping.
//!
//! MPC-QP is ours, not the chapter's: it answers `None`.

use crate::config::Reading;
use crate::control::Scheme;

/// Table 3.2: MSE of (x, y, ψ) over 100 ticks.
pub fn mse(scheme: Scheme) -> Option<[f64; 3]> {
    match scheme {
        Scheme::Lmpc => Some([0.0074, 0.0987, 0.1049]),
        Scheme::Nmpc => Some([4.9461e-4, 3.0781e-4, 0.0011]),
        Scheme::Rnn => Some([3.5321e-4, 2.2462e-4, 9.2110e-4]),
        Scheme::Qp => None,
    }
}

/// Table 3.3: steady-state error of (x, y, ψ).
pub fn steady_state(scheme: Scheme) -> Option<[f64; 3]> {
    match scheme {
        Scheme::Lmpc => Some([0.0015, 0.0580, 0.0253]),
        Scheme::Nmpc => Some([0.0005, 0.0035, 0.0008]),
        Scheme::Rnn => Some([0.0007, 0.0003, 0.0013]),
        Scheme::Qp => None,
    }
}

/// Table 3.4: tracking error cost of (x, y, ψ).
pub fn error_cost(scheme: Scheme) -> Option<[f64; 3]> {
    match scheme {
        Scheme::Lmpc => Some([0.5081, 0.3666, 0.0536]),
        Scheme::Nmpc => Some([0.8395, 0.4269, 0.0406]),
        Scheme::Rnn => Some([0.5602, 0.3524, 0.0293]),
        Scheme::Qp => None,
    }
}

/// Table 3.5: performance runtime per tick (s), MATLAB on a 2.67 GHz quad core.
pub fn runtime_s(scheme: Scheme) -> Option<f64> {
    match scheme {
        Scheme::Lmpc => Some(0.0002),
        Scheme::Nmpc => Some(0.0912),
        Scheme::Rnn => Some(0.0079),
        Scheme::Qp => None,
    }
}

/// Table 3.6: average control cost of (X, Y, N) and the total.
pub fn control_cost(scheme: Scheme) -> Option<([f64; 3], f64)> {
    match scheme {
        Scheme::Lmpc => Some(([400.88, 120.03, 121.76], 642.67)),
        // The table prints "1.5291 × 10" for N; the total 512.94 confirms 15.291.
        Scheme::Nmpc => Some(([340.96, 156.69, 15.291], 512.94)),
        Scheme::Rnn => Some(([370.56, 242.82, 109.10], 722.48)),
        Scheme::Qp => None,
    }
}

/// Table 3.7: runtime per tick (s) for N = 8…11 and Nu = 1, 3, 5 (NMPC and MPC-RNN only).
pub fn horizon_runtime_s(scheme: Scheme, horizon: usize, control: usize) -> Option<f64> {
    let column = horizon.checked_sub(8).filter(|&c| c < 4)?;
    let row: [f64; 4] = match (scheme, control) {
        (Scheme::Rnn, 1) => [0.0078, 0.0079, 0.0087, 0.0097],
        (Scheme::Nmpc, 1) => [0.0649, 0.0912, 0.1170, 0.1301],
        (Scheme::Rnn, 3) => [0.0082, 0.0084, 0.0090, 0.0110],
        (Scheme::Nmpc, 3) => [0.3168, 0.3550, 0.5432, 0.9932],
        (Scheme::Rnn, 5) => [0.0103, 0.0111, 0.0113, 0.0125],
        (Scheme::Nmpc, 5) => [2.0691, 2.1964, 2.2005, 2.3705],
        _ => return None,
    };
    Some(row[column])
}

/// One of our per-run metrics of (x, y, ψ) (DESIGN §4, [`crate::metrics`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateMetric {
    /// (1/K) Σ (x − x̂)².
    MseEstimation,
    /// (1/K) Σ (x − x_ref)².
    MseTracking,
    /// ‖x − x̂‖ at the last tick.
    FinalEstimation,
    /// ‖x − x_ref‖ at the last tick.
    FinalTracking,
    /// Σ (x − x̂)²·Ts.
    CostEstimation,
    /// Σ (x − x_ref)²·Ts.
    CostTracking,
}

impl StateMetric {
    /// Its key in `summary.json` (`mse_est`, …).
    pub fn key(self) -> &'static str {
        match self {
            StateMetric::MseEstimation => "mse_est",
            StateMetric::MseTracking => "mse_track",
            StateMetric::FinalEstimation => "ess_est",
            StateMetric::FinalTracking => "ess_track",
            StateMetric::CostEstimation => "jt_est",
            StateMetric::CostTracking => "jt_track",
        }
    }

    /// Its formula, as the report prints it.
    pub fn formula(self) -> &'static str {
        match self {
            StateMetric::MseEstimation => "MSE of x − x̂, (1/K)Σ(x − x̂)²",
            StateMetric::MseTracking => "MSE of x − x_ref, (1/K)Σ(x − x_ref)²",
            StateMetric::FinalEstimation => "‖x − x̂‖ at the last tick",
            StateMetric::FinalTracking => "‖x − x_ref‖ at the last tick",
            StateMetric::CostEstimation => "Σ(x − x̂)²·Ts",
            StateMetric::CostTracking => "Σ(x − x_ref)²·Ts",
        }
    }
}

/// How the like-for-like reading of a table was chosen between `chapter` and `chapter_tuned`
/// (both the chapter's controllers and filters, with its own Q_c or the tuned one): the
/// chapter's own Q_c, unless the table's numbers lie nearer the tuned-Q_c run for every scheme
/// (mean |log₁₀(ours/chapter)| over the scheme's numbers) — then they did not come from it.
/// The choice is made once from experiment 1's runs and written into [`STATE_TABLES`] and
/// [`CONTROL_COST_READING`]; the report prints the per-scheme distances under each table and
/// says so if its runs no longer support the choice.
pub const READING_RULE: &str = "The chapter's own Q_c (`chapter`), unless the \
    table's numbers lie nearer the tuned-Q_c run (`chapter_tuned`) for every scheme — then they \
    did not come from it.";

/// A table of the chapter with one number per scheme and state (x, y, ψ), and what it is
/// compared with.
#[derive(Debug, Clone, Copy)]
pub struct StateTable {
    /// "3.2".
    pub number: &'static str,
    /// The chapter's caption, shortened.
    pub caption: &'static str,
    /// Units of x, y, ψ.
    pub units: &'static str,
    /// The published numbers.
    pub values: fn(Scheme) -> Option<[f64; 3]>,
    /// The metric of ours its numbers are compared with.
    pub metric: StateMetric,
    /// The reading of that comparison.
    pub reading: Reading,
    /// Further metrics shown beside it (the other readings of its name and formula).
    pub also: &'static [StateMetric],
    /// Why this metric and this reading.
    pub why: &'static str,
}

/// Tables 3.2–3.4 and their like-for-like metric and reading.
pub const STATE_TABLES: [StateTable; 3] = [
    StateTable {
        number: "3.2",
        caption: "MSE over the 100 ticks",
        units: "m², m², rad²",
        values: mse,
        metric: StateMetric::MseEstimation,
        reading: Reading::Chapter,
        also: &[StateMetric::MseTracking],
        why: "Metric: the chapter gives no formula, but its NMPC and MPC-RNN values (10⁻⁴) are far \
              below the tracking MSE of any loop that starts 3 m and 0.58 rad from its set-point, \
              and its text reads the table with the estimation-error Figures 3.9–3.11 (\"Linear MPC \
              using KF has the highest estimation errors\"): the estimation error x − x̂. Reading: \
              the chapter's Q_c — its linear-MPC numbers lie nearer the chapter's-Q_c run than the \
              tuned one (the distances below), and so does its point: the KF's errors far above \
              the EKFs' in every state need a filter that trusts its fixed linear model.",
    },
    StateTable {
        number: "3.3",
        caption: "steady-state error at the last tick",
        units: "m, m, rad",
        values: steady_state,
        metric: StateMetric::FinalEstimation,
        reading: Reading::ChapterTuned,
        also: &[StateMetric::FinalTracking],
        why: "Metric: its formula, e_ss = ‖x_i(100) − x_est,i(100)‖, is the estimation error at the \
              last tick (our tick K−1 = 99 of 0…99). Reading: the tuned Q_c — every scheme's numbers \
              lie nearer the tuned-Q_c run than the chapter's-Q_c one (the distances below), although \
              both are far above the chapter's.",
    },
    StateTable {
        number: "3.4",
        caption: "\"tracking error cost\"",
        units: "m², m², rad²",
        values: error_cost,
        metric: StateMetric::MseTracking,
        reading: Reading::ChapterTuned,
        also: &[StateMetric::CostTracking, StateMetric::CostEstimation],
        why: "Metric: its formula ∫‖x − x_est‖²dt is written like Table 3.3's, but its numbers \
              (0.03–0.84) are those of the true tracking MSE (1/K)Σ(x − x_ref)²: the integral of the \
              tracking error, Σe²·Ts, is K·Ts = 20 s times larger, and that of the estimation error \
              mostly 2–40× smaller (both below). Reading: the tuned Q_c — every scheme's numbers lie \
              nearer the tuned-Q_c run (the distances below); with the chapter's own Q_c the \
              filters' heading bias enters the tracking error.",
    },
];

/// Table 3.5's like-for-like reading: the chapter's controllers at its settings (linear MPC on
/// its fixed model, MPC-NPL); Q_c does not change the work per tick.
pub const RUNTIME_READING: Reading = Reading::Chapter;

/// Why [`RUNTIME_READING`].
pub const RUNTIME_WHY: &str = "Metric: \"performance runtime\" per tick (its values are below the \
    0.2 s tick), our controller compute from estimate received to command ready. Reading: the \
    chapter's controllers (linear MPC on its fixed model, MPC-NPL); Q_c does not change the work \
    per tick, so its own.";

/// Table 3.6's like-for-like reading.
pub const CONTROL_COST_READING: Reading = Reading::ChapterTuned;

/// Why [`CONTROL_COST_READING`].
pub const CONTROL_COST_WHY: &str = "Metric: its formula J_c = (1/100)∫‖Δu_i‖²dt over the 100 ticks \
    is our (1/K)ΣΔu_i², Δu the applied change of τ per tick. Its X and Y values are, however, of \
    the size of the plain sum ΣΔu_i² = K·J_c (shown below), as if the 1/100 were not applied; its \
    N values match neither. Reading: Q_c changes the moves little, but every scheme's numbers lie \
    (slightly) nearer the tuned-Q_c run (the distances below).";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_cost_totals_add_up() {
        for scheme in Scheme::ALL {
            let Some((parts, total)) = control_cost(scheme) else { continue };
            assert!((parts.iter().sum::<f64>() - total).abs() < 0.02, "{scheme}");
        }
    }
}
