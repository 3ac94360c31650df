//! The quadratic program of MPC-RNN and its dense container.
//!
//! min ½ zᵀ W z + cᵀ z  subject to  l ≤ E z ≤ h,  W ≻ 0.
//!
//! For the MPC the decision is z = (ΔU, s): the Nu moves and one slack per softened yaw-rate
//! row. With H, g of [`crate::control::condensed`], W = blockdiag(2H, 2ρ_r I) and
//! c = (−2g, 0), so the objective equals J(ΔU) up to a constant plus ρ_r‖s‖² — the same
//! penalty ρ_r·max(0, |r| − r_max)² that the NMPC uses. The rows of E are
//! - amplitude (hard): u_min − u(k−1) ≤ Σ_{l ≤ min(j, Nu−1)} Δu_l ≤ u_max − u(k−1), for
//!   j < Nu (default) or j < N (the chapter's "N·m neurons" layout, which repeats rows);
//! - rate (hard, optional): −Δ_max ≤ Δu_l ≤ Δ_max, l < Nu;
//! - yaw rate (soft): −r_max − r_free,i ≤ G_r,i ΔU − s_i ≤ r_max − r_free,i for the first
//!   n_y predicted steps, where r_free,i is the free-response yaw rate and G_r,i the yaw-rate
//!   row of G. Hard yaw-rate rows make the QP infeasible at some ticks (the held surge/sway
//!   thrust drives r through the Munk term), and a dual network then diverges.

use crate::control::condensed::CondensedProblem;
use crate::model::state::{InputVector, R};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// A dense QP min ½zᵀWz + cᵀz s.t. l ≤ Ez ≤ h (bounds may be ±∞).
#[derive(Debug, Clone, PartialEq)]
pub struct DenseQp {
    /// W, n×n, symmetric positive definite.
    pub w: DMatrix<f64>,
    /// c, n.
    pub c: DVector<f64>,
    /// E, m×n.
    pub e: DMatrix<f64>,
    /// l, m (may hold −∞).
    pub lower: DVector<f64>,
    /// h, m (may hold +∞).
    pub upper: DVector<f64>,
}

impl DenseQp {
    /// An all-zero QP with n variables and m rows.
    pub fn zeros(n: usize, m: usize) -> Self {
        Self {
            w: DMatrix::zeros(n, n),
            c: DVector::zeros(n),
            e: DMatrix::zeros(m, n),
            lower: DVector::zeros(m),
            upper: DVector::zeros(m),
        }
    }

    /// n, the number of variables.
    pub fn variables(&self) -> usize {
        self.c.len()
    }

    /// m, the number of constraint rows (= neurons of the dual network).
    pub fn rows(&self) -> usize {
        self.lower.len()
    }

    /// ½zᵀWz + cᵀz.
    pub fn objective(&self, z: &DVector<f64>) -> f64 {
        0.5 * z.dot(&(&self.w * z)) + self.c.dot(z)
    }

    /// The largest violation max(l − Ez, Ez − h, 0) over the rows.
    pub fn max_violation(&self, z: &DVector<f64>) -> f64 {
        let ez = &self.e * z;
        (0..self.rows()).map(|i| (self.lower[i] - ez[i]).max(ez[i] - self.upper[i]).max(0.0)).fold(0.0, f64::max)
    }
}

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
    /// n_y, how many predicted steps carry a soft yaw-rate row (0 ≤ n_y ≤ N).
    pub yaw_rate_rows: usize,
    /// ρ_r, the slack penalty (per (rad/s)²).
    pub yaw_rate_penalty: f64,
}

impl QpLayout {
    /// (variables, rows) for the horizon (N, Nu).
    pub fn dimensions(&self, prediction: usize, control: usize) -> (usize, usize) {
        let amplitude_blocks = match self.amplitude_rows {
            AmplitudeRows::ControlHorizon => control,
            AmplitudeRows::PredictionHorizon => prediction,
        };
        let rate = if self.rate_limit.is_some() { 3 * control } else { 0 };
        (3 * control + self.yaw_rate_rows, 3 * amplitude_blocks + rate + self.yaw_rate_rows)
    }

    /// Fills `qp` (sized by [`Self::dimensions`]) from the condensed problem of this tick.
    pub fn fill(&self, qp: &mut DenseQp, problem: &CondensedProblem, applied_previous: &InputVector) {
        let settings = problem.settings();
        let nu = settings.horizon.control;
        let moves = 3 * nu;
        let h = problem.hessian();
        let g = problem.gradient();
        qp.w.fill(0.0);
        qp.e.fill(0.0);
        for r in 0..moves {
            for c in 0..moves {
                qp.w[(r, c)] = 2.0 * h[(r, c)];
            }
            qp.c[r] = -2.0 * g[r];
        }
        for i in 0..self.yaw_rate_rows {
            qp.w[(moves + i, moves + i)] = 2.0 * self.yaw_rate_penalty;
            qp.c[moves + i] = 0.0;
        }
        let mut row = 0;
        let amplitude_blocks = match self.amplitude_rows {
            AmplitudeRows::ControlHorizon => nu,
            AmplitudeRows::PredictionHorizon => settings.horizon.prediction,
        };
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
        if let Some(limit) = self.rate_limit {
            for l in 0..nu {
                for (ch, &bound) in limit.iter().enumerate() {
                    qp.e[(row, 3 * l + ch)] = 1.0;
                    qp.lower[row] = -bound;
                    qp.upper[row] = bound;
                    row += 1;
                }
            }
        }
        let step_response = problem.step_response();
        let free = problem.free_response();
        for i in 0..self.yaw_rate_rows {
            for c in 0..moves {
                qp.e[(row, c)] = step_response[(6 * i + R, c)];
            }
            qp.e[(row, moves + i)] = -1.0;
            qp.lower[row] = -settings.yaw_rate_max - free[i][R];
            qp.upper[row] = settings.yaw_rate_max - free[i][R];
            row += 1;
        }
        debug_assert_eq!(row, qp.rows());
    }
}
