//! The NMPC tracking problem as nonlinear least squares in the absolute inputs.
//!
//! Decision U = (u₀, …, u_{Nu−1}) ∈ ℝ^{3Nu}, so the actuator limits are a box; u_i = u_{Nu−1}
//! for i ≥ Nu (move blocking). With x₀ = x̂ and x_{i+1} = RK4(x_i, u_i) over Ts,
//!   ρ(U) = [√Q (x_i − x_ref)]_{i=1..N}            (ψ_ref on the branch nearest ψ̂)
//!        ⊕ [√R (u_j − u_{j−1})]_{j=0..Nu−1}       (u_{−1} = u(k−1), applied)
//!        ⊕ [√ρ_r · max(0, |r_i| − r_max)]_{i=1..N} (yaw-rate limit as a penalty)
//! so F = ‖ρ‖² is the chapter's cost (eq. 2.34) plus the yaw-rate penalty. The Jacobian is
//! analytic: the state sensitivities S_i = ∂x_i/∂U follow S_{i+1} = Φ_x S_i + Φ_u ∂u_i/∂U
//! with Φ the exact derivatives of the RK4 map ([`ProcessModel::step_with_sensitivities`]),
//! or forward differences as an option.

use super::lm::LeastSquares;
use crate::control::MpcSettings;
use crate::model::control_model::ControlModel;
use crate::model::process::ProcessModel;
use crate::model::state::{InputVector, R, StateVector, reference_near};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// How the NMPC Jacobian is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum JacobianMethod {
    /// Exact sensitivities of the RK4 rollout.
    #[default]
    Analytic,
    /// Forward differences with step 1e-6·max(1, |U_j|) (3Nu extra rollouts).
    ForwardDifference,
}

/// The residual function of one tick.
#[derive(Debug, Clone)]
pub struct TrackingResiduals {
    settings: MpcSettings,
    model: ControlModel,
    sqrt_state_weight: [f64; 6],
    sqrt_rate_weight: [f64; 3],
    sqrt_yaw_penalty: f64,
    jacobian_method: JacobianMethod,
    estimate: StateVector,
    reference: StateVector,
    applied_previous: InputVector,
    sensitivity: DMatrix<f64>,
    propagated: DMatrix<f64>,
    perturbed: DVector<f64>,
    perturbed_residual: DVector<f64>,
}

impl TrackingResiduals {
    /// A problem for the settings' horizon; `yaw_rate_penalty` is ρ_r (per (rad/s)²).
    pub fn new(
        settings: MpcSettings,
        model: ControlModel,
        yaw_rate_penalty: f64,
        jacobian_method: JacobianMethod,
    ) -> Self {
        let n = 3 * settings.horizon.control;
        let m = Self::count(&settings);
        Self {
            settings,
            model,
            sqrt_state_weight: settings.state_weight.map(f64::sqrt),
            sqrt_rate_weight: settings.input_rate_weight.map(f64::sqrt),
            sqrt_yaw_penalty: yaw_rate_penalty.sqrt(),
            jacobian_method,
            estimate: StateVector::zeros(),
            reference: StateVector::zeros(),
            applied_previous: InputVector::zeros(),
            sensitivity: DMatrix::zeros(6, n),
            propagated: DMatrix::zeros(6, n),
            perturbed: DVector::zeros(n),
            perturbed_residual: DVector::zeros(m),
        }
    }

    fn count(settings: &MpcSettings) -> usize {
        7 * settings.horizon.prediction + 3 * settings.horizon.control
    }

    /// Sets x̂(k), x_ref and u(k−1) for the next solve.
    pub fn set_tick(&mut self, estimate: StateVector, reference: StateVector, applied_previous: InputVector) {
        self.estimate = estimate;
        self.reference = reference_near(&reference, &estimate);
        self.applied_previous = applied_previous;
    }

    fn input(&self, u: &DVector<f64>, i: usize) -> InputVector {
        let block = i.min(self.settings.horizon.control - 1);
        InputVector::new(u[3 * block], u[3 * block + 1], u[3 * block + 2])
    }

    /// Residual rows of the state x_i (i ≥ 1): 6 tracking rows, then the yaw-rate row.
    fn write_state_rows(&self, i: usize, x: &StateVector, r: &mut DVector<f64>) {
        for j in 0..6 {
            let e = x[j] - self.reference[j];
            r[6 * (i - 1) + j] = self.sqrt_state_weight[j] * e;
        }
        let yaw_row = self.yaw_row(i);
        r[yaw_row] = self.sqrt_yaw_penalty * (x[R].abs() - self.settings.yaw_rate_max).max(0.0);
    }

    fn yaw_row(&self, i: usize) -> usize {
        6 * self.settings.horizon.prediction + 3 * self.settings.horizon.control + (i - 1)
    }

    fn write_rate_rows(&self, u: &DVector<f64>, r: &mut DVector<f64>) {
        let base = 6 * self.settings.horizon.prediction;
        for j in 0..self.settings.horizon.control {
            let previous = if j == 0 { self.applied_previous } else { self.input(u, j - 1) };
            let current = self.input(u, j);
            for c in 0..3 {
                r[base + 3 * j + c] = self.sqrt_rate_weight[c] * (current[c] - previous[c]);
            }
        }
    }

    fn analytic(&mut self, u: &DVector<f64>, r: &mut DVector<f64>, jac: &mut DMatrix<f64>) {
        let s = self.settings;
        let n_dec = 3 * s.horizon.control;
        jac.fill(0.0);
        self.sensitivity.fill(0.0);
        let mut x = self.estimate;
        for i in 0..s.horizon.prediction {
            let ui = self.input(u, i);
            let (next, phi_x, phi_u) = self.model.step_with_sensitivities(&x, &ui, s.ts, s.substeps);
            // S_{i+1} = Φ_x S_i + Φ_u E_i, with E_i selecting the block that drives step i.
            let block = i.min(s.horizon.control - 1);
            for row in 0..6 {
                for col in 0..n_dec {
                    let mut v = 0.0;
                    for k in 0..6 {
                        v += phi_x[(row, k)] * self.sensitivity[(k, col)];
                    }
                    self.propagated[(row, col)] = v;
                }
                for c in 0..3 {
                    self.propagated[(row, 3 * block + c)] += phi_u[(row, c)];
                }
            }
            std::mem::swap(&mut self.sensitivity, &mut self.propagated);
            x = next;
            self.write_state_rows(i + 1, &x, r);
            for j in 0..6 {
                for col in 0..n_dec {
                    jac[(6 * i + j, col)] = self.sqrt_state_weight[j] * self.sensitivity[(j, col)];
                }
            }
            let yaw_row = self.yaw_row(i + 1);
            if x[R].abs() > s.yaw_rate_max {
                let sign = x[R].signum();
                for col in 0..n_dec {
                    jac[(yaw_row, col)] = self.sqrt_yaw_penalty * sign * self.sensitivity[(R, col)];
                }
            }
        }
        self.write_rate_rows(u, r);
        let base = 6 * s.horizon.prediction;
        for j in 0..s.horizon.control {
            for c in 0..3 {
                jac[(base + 3 * j + c, 3 * j + c)] = self.sqrt_rate_weight[c];
                if j > 0 {
                    jac[(base + 3 * j + c, 3 * (j - 1) + c)] = -self.sqrt_rate_weight[c];
                }
            }
        }
    }

    fn forward_difference(&mut self, u: &DVector<f64>, r: &mut DVector<f64>, jac: &mut DMatrix<f64>) {
        self.residual(u, r);
        let mut perturbed = std::mem::replace(&mut self.perturbed, DVector::zeros(0));
        let mut perturbed_residual = std::mem::replace(&mut self.perturbed_residual, DVector::zeros(0));
        for col in 0..u.len() {
            perturbed.copy_from(u);
            let h = 1e-6 * u[col].abs().max(1.0);
            perturbed[col] += h;
            self.residual(&perturbed, &mut perturbed_residual);
            for row in 0..r.len() {
                jac[(row, col)] = (perturbed_residual[row] - r[row]) / h;
            }
        }
        self.perturbed = perturbed;
        self.perturbed_residual = perturbed_residual;
    }
}

impl LeastSquares for TrackingResiduals {
    fn dimension(&self) -> usize {
        3 * self.settings.horizon.control
    }

    fn residual_count(&self) -> usize {
        Self::count(&self.settings)
    }

    fn residual(&mut self, u: &DVector<f64>, r: &mut DVector<f64>) {
        let s = self.settings;
        let mut x = self.estimate;
        for i in 0..s.horizon.prediction {
            x = self.model.step(&x, &self.input(u, i), s.ts, s.substeps);
            self.write_state_rows(i + 1, &x, r);
        }
        self.write_rate_rows(u, r);
    }

    fn residual_and_jacobian(&mut self, u: &DVector<f64>, r: &mut DVector<f64>, jac: &mut DMatrix<f64>) {
        match self.jacobian_method {
            JacobianMethod::Analytic => self.analytic(u, r, jac),
            JacobianMethod::ForwardDifference => self.forward_difference(u, r, jac),
        }
    }
}
