//! The quadratic program of MPC-RNN (and MPC-QP, which solves the same one exactly).
//!
//! min ½ zᵀ W z + cᵀ z  subject to  l ≤ E z ≤ h,  W ≻ 0.
//!
//! The decision is z = ΔU, the Nu moves. With H, g of [`crate::control::condensed`], W = 2H
//! and c = −2g, so the objective equals J(ΔU) up to a constant, plus Σ ρ₁ v_i + ρ₂ v_i² over
//! the yaw-rate excesses v_i when those rows are soft — the exact penalty of
//! [`YawRateConstraint::penalty`] (soft rows, `hard = false`), the same the NMPC uses (see [`crate::control::qp`] for how a
//! soft row is solved). The rows of E are
//! - amplitude (hard): u_min − u(k−1) ≤ Σ_{l ≤ min(j, Nu−1)} Δu_l ≤ u_max − u(k−1), for
//!   j < Nu (default) or j < N (the chapter's "N·m neurons" layout, which repeats rows);
//! - rate (hard, optional): −Δ_max ≤ Δu_l ≤ Δ_max, l < Nu;
//! - yaw rate over the first n_y predicted steps, r_i = r_free,i + G_r,i ΔU (G_r,i the yaw-rate
//!   row of G): −r_max − r_free,i ≤ G_r,i ΔU ≤ r_max − r_free,i, soft by default; hard rows
//!   make the QP infeasible when the held surge/sway thrust drives r through the Munk term
//!   faster than the yaw moment can hold it, and the fallback chain then takes over.
//!
//! One neuron per row: 3·Nu (or 3·N) + rate rows + n_y, as in the chapter's network.

use crate::control::YawRateConstraint;
use crate::control::condensed::CondensedProblem;
pub use crate::control::qp::DenseQp;
use crate::model::state::{InputVector, R};
use serde::{Deserialize, Serialize};

/// Which amplitude rows the QP carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AmplitudeRows {
    /// One block of three rows per free move (3·Nu rows).
    #[default]
    ControlHorizon,
    /// One block per predicted step (3·N rows): the chapter's "27 neurons" for N = 9.
    PredictionHorizon,
}

/// The row layout of the MPC QP.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpLayout {
    /// Amplitude row layout.
    pub amplitude_rows: AmplitudeRows,
    /// |Δu| limits per move (N, N, N·m); `None` for no rate rows.
    pub rate_limit: Option<[f64; 3]>,
    /// n_y, how many predicted steps carry yaw-rate rows (0 ≤ n_y ≤ N).
    pub yaw_rate_rows: usize,
    /// Soft (exact penalty) or hard yaw-rate rows.
    pub yaw_rate: YawRateConstraint,
}

impl QpLayout {
    /// (variables, rows) for the horizon (N, Nu).
    pub fn dimensions(&self, prediction: usize, control: usize) -> (usize, usize) {
        let amplitude_blocks = match self.amplitude_rows {
            AmplitudeRows::ControlHorizon => control,
            AmplitudeRows::PredictionHorizon => prediction,
        };
        let rate = if self.rate_limit.is_some() { 3 * control } else { 0 };
        (3 * control, 3 * amplitude_blocks + rate + self.yaw_rate_rows)
    }

    /// (variables, rows) of the QP in slack form (one slack per soft yaw-rate row, two rows
    /// each: see [`DenseQp::with_slacks`]), as `--dump-qp` writes it.
    pub fn slack_dimensions(&self, prediction: usize, control: usize) -> (usize, usize) {
        let (n, m) = self.dimensions(prediction, control);
        let soft = if self.yaw_rate.hard { 0 } else { self.yaw_rate_rows };
        (n + soft, m + 2 * soft)
    }

    /// Fills `qp` (sized by [`Self::dimensions`]) from the condensed problem of this tick;
    /// `yaw_bias` is added to every predicted yaw rate of the limit rows
    /// ([`crate::control::YawRateBias`]).
    pub fn fill(&self, qp: &mut DenseQp, problem: &CondensedProblem, applied_previous: &InputVector, yaw_bias: f64) {
        let settings = problem.settings();
        let nu = settings.horizon.control;
        let moves = 3 * nu;
        let h = problem.hessian();
        let g = problem.gradient();
        qp.w.as_mut_slice().fill(0.0);
        qp.e.as_mut_slice().fill(0.0);
        qp.soft.fill(None);
        for r in 0..moves {
            for c in 0..moves {
                qp.w[(r, c)] = 2.0 * h[(r, c)];
            }
            qp.c[r] = -2.0 * g[r];
        }
        let mut row = 0;
        let amplitude_blocks = match self.amplitude_rows {
            AmplitudeRows::ControlHorizon => nu,
            AmplitudeRows::PredictionHorizon => settings.horizon.prediction,
        };
        match problem.input_rows() {
            None => {
                for j in 0..amplitude_blocks {
                    for ch in 0..3 {
                        for l in 0..=j.min(nu - 1) {
                            qp.e[(row, 3 * l + ch)] = 1.0;
                        }
                        qp.lower[row] = settings.limits.lower[ch] - applied_previous[ch];
                        qp.upper[row] = settings.limits.upper[ch] - applied_previous[ch];
                        row += 1;
                    }
                }
            }
            Some((response, free)) => {
                // Pre-stabilized: u_j = u_free,j + (∂u_j/∂ΔU) ΔU, dense rows after the first.
                for j in 0..amplitude_blocks {
                    for ch in 0..3 {
                        for c in 0..moves {
                            qp.e[(row, c)] = response[(3 * j + ch, c)];
                        }
                        qp.lower[row] = settings.limits.lower[ch] - free[j][ch];
                        qp.upper[row] = settings.limits.upper[ch] - free[j][ch];
                        row += 1;
                    }
                }
            }
        }
        if let Some(limit) = self.rate_limit {
            let move_rows = problem.move_rows();
            for l in 0..nu {
                for (ch, &bound) in limit.iter().enumerate() {
                    let offset = match move_rows {
                        None => {
                            qp.e[(row, 3 * l + ch)] = 1.0;
                            0.0
                        }
                        Some((response, free)) => {
                            for c in 0..moves {
                                qp.e[(row, c)] = response[(3 * l + ch, c)];
                            }
                            free[3 * l + ch]
                        }
                    };
                    qp.lower[row] = -bound - offset;
                    qp.upper[row] = bound - offset;
                    row += 1;
                }
            }
        }
        let step_response = problem.step_response();
        let free = problem.free_response();
        let soft = self.yaw_rate.penalty();
        for (i, free) in free.iter().enumerate().take(self.yaw_rate_rows) {
            for c in 0..moves {
                qp.e[(row, c)] = step_response[(6 * i + R, c)];
            }
            qp.lower[row] = -settings.yaw_rate_max - free[R] - yaw_bias;
            qp.upper[row] = settings.yaw_rate_max - free[R] - yaw_bias;
            qp.soft[row] = soft;
            row += 1;
        }
        debug_assert_eq!(row, qp.rows());
    }
}
