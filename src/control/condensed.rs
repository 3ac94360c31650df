//! The condensed tracking cost shared by linear MPC and MPC-RNN.
//!
//! With X = X_free + G ΔU (see [`crate::predict`]) and e = X_ref − X_free (the reference
//! heading on the branch nearest ψ̂, see [`reference_near`]),
//!   J(ΔU) = ‖X − X_ref‖²_Q̄ + ‖ΔU‖²_R̄ = ΔUᵀ H ΔU − 2 gᵀ ΔU + eᵀ Q̄ e,
//!   H = Gᵀ Q̄ G + R̄,  g = Gᵀ Q̄ e,  Q̄ = I_N ⊗ Q,  R̄ = I_Nu ⊗ R          (chapter eq. 2.34)
//! so the unconstrained optimum is ΔU* = H⁻¹ g (eq. 3.20) and the QP of MPC-RNN has
//! W = 2H and c = −2g.

use super::{ControlInput, MpcSettings};
use crate::model::control_model::ControlModel;
use crate::model::discretize::{DiscreteModel, LinearModel, discretize};
use crate::model::process::ProcessModel;
use crate::model::state::{InputMatrix, InputVector, StateMatrix};
use crate::model::state::{StateVector, reference_near};
use crate::predict::{StepResponse, affine_free_response, nonlinear_free_response};
use nalgebra::{DMatrix, DVector};

/// Which models produce X_free and G.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PredictionModel {
    /// X_free and G from the affine Taylor model at (x̂, u(k−1)) (linear MPC).
    Affine,
    /// X_free by RK4 on the nonlinear model, G from the linearization at (x̂, u(k−1)) —
    /// the MPC-NPL of Ławryńczuk (2014) that DESIGN §3 names.
    CurrentPoint,
    /// X_free by RK4 on the nonlinear model and G from the exact sensitivities of that same
    /// rollout (MPC-NPLT, Ławryńczuk 2014, §2.4): the QP is then one Gauss–Newton step of the
    /// NMPC problem from U = u(k−1). With Nu > 1 the moves are large, the held-input free
    /// trajectory leaves the region where the current-point linearization holds, and
    /// MPC-NPL diverges.
    FreeTrajectory,
    /// Like `FreeTrajectory`, but the rollout and its sensitivities follow the previous
    /// tick's plan shifted by one move (the nominal moves ΔU⁰) instead of the held input;
    /// X_free is then the linear extrapolation X(ΔU⁰) − G ΔU⁰, so the QP keeps its form in
    /// ΔU. For Nu = 1 the shifted plan is the held input and this equals `FreeTrajectory`.
    PlannedTrajectory,
}

/// The condensed problem of one tick, rebuilt in place.
#[derive(Debug, Clone)]
pub struct CondensedProblem {
    settings: MpcSettings,
    model: ControlModel,
    linearization: DiscreteModel,
    step_response: StepResponse,
    free_response: Vec<StateVector>,
    transitions: Vec<StateMatrix>,
    input_sensitivities: Vec<InputMatrix>,
    tracking_error: DVector<f64>,
    sqrt_state_weight: [f64; 6],
    weighted_step_response: DMatrix<f64>,
    weighted_error: DVector<f64>,
    hessian: DMatrix<f64>,
    gradient: DVector<f64>,
}

impl CondensedProblem {
    /// Allocates every buffer for the settings' horizon.
    pub fn new(settings: MpcSettings, model: ControlModel) -> Self {
        let n = settings.horizon.prediction;
        let nu = settings.horizon.control;
        Self {
            settings,
            model,
            linearization: DiscreteModel { a: Default::default(), b: Default::default(), offset: Default::default() },
            step_response: StepResponse::new(settings.horizon),
            free_response: vec![StateVector::zeros(); n],
            transitions: vec![StateMatrix::zeros(); n],
            input_sensitivities: vec![InputMatrix::zeros(); n],
            tracking_error: DVector::zeros(6 * n),
            sqrt_state_weight: settings.state_weight.map(f64::sqrt),
            weighted_step_response: DMatrix::zeros(6 * n, 3 * nu),
            weighted_error: DVector::zeros(6 * n),
            hessian: DMatrix::zeros(3 * nu, 3 * nu),
            gradient: DVector::zeros(3 * nu),
        }
    }

    /// The settings.
    pub fn settings(&self) -> &MpcSettings {
        &self.settings
    }

    /// Predicts X_free, forms G with `prediction`, and builds H and g. `nominal` holds the
    /// nominal moves ΔU⁰ (3·Nu values) for `PlannedTrajectory` and is ignored otherwise.
    pub fn build(&mut self, input: &ControlInput, prediction: PredictionModel, nominal: &[f64]) {
        let s = &self.settings;
        let ubar = input.applied_previous;
        let a_c = self.model.state_jacobian(&input.estimate);
        let b_c = self.model.input_jacobian();
        let f0 = self.model.derivative(&input.estimate, &ubar);
        self.linearization = discretize(&a_c, &b_c, &f0, s.ts, s.discretization);
        match prediction {
            PredictionModel::Affine => {
                self.step_response.fill(&self.linearization.a, &self.linearization.b);
                affine_free_response(&self.linearization, &input.estimate, &mut self.free_response)
            }
            PredictionModel::CurrentPoint => {
                self.step_response.fill(&self.linearization.a, &self.linearization.b);
                nonlinear_free_response(&self.model, &input.estimate, &ubar, s.ts, s.substeps, &mut self.free_response)
            }
            PredictionModel::FreeTrajectory | PredictionModel::PlannedTrajectory => {
                let planned = prediction == PredictionModel::PlannedTrajectory;
                let mut x = input.estimate;
                let mut u = ubar;
                for i in 0..s.horizon.prediction {
                    if planned && i < s.horizon.control {
                        u += InputVector::new(nominal[3 * i], nominal[3 * i + 1], nominal[3 * i + 2]);
                    }
                    let (next, phi_x, phi_u) = self.model.step_with_sensitivities(&x, &u, s.ts, s.substeps);
                    self.transitions[i] = phi_x;
                    self.input_sensitivities[i] = phi_u;
                    self.free_response[i] = next;
                    x = next;
                }
                self.step_response.fill_time_varying(&self.transitions, &self.input_sensitivities);
                if planned {
                    // X_free = X(ΔU⁰) − G ΔU⁰
                    let g = self.step_response.matrix();
                    for (i, x) in self.free_response.iter_mut().enumerate() {
                        for j in 0..6 {
                            let mut shift = 0.0;
                            for c in 0..g.ncols() {
                                shift += g[(6 * i + j, c)] * nominal[c];
                            }
                            x[j] -= shift;
                        }
                    }
                }
            }
        }
        self.assemble(input);
    }

    /// Like [`Self::build`] for the `fixed` linear MPC: X_free and G from the one linear
    /// model `linear` (x_{i+1} = `linear.step`(x_i, u(k−1)) from x₀ = x̂, and the step
    /// response of its constant (A_d, B_d)), nothing linearized at x̂. The rollout runs on
    /// the heading branch of the operating point and is shifted back to x̂'s by the same
    /// multiple of 2π, so that X_free stays continuous and comparable with the reference near
    /// ψ̂.
    pub fn build_fixed(&mut self, input: &ControlInput, linear: &LinearModel) {
        self.linearization = linear.discrete;
        self.step_response.fill(&linear.discrete.a, &linear.discrete.b);
        let mut x = linear.near(&input.estimate);
        let branch = input.estimate - x;
        for slot in self.free_response.iter_mut() {
            x = linear.step(&x, &input.applied_previous);
            *slot = x + branch;
        }
        self.assemble(input);
    }

    /// The tracking error e = X_ref − X_free, H and g from X_free and G.
    fn assemble(&mut self, input: &ControlInput) {
        let s = &self.settings;
        let reference = reference_near(&input.reference, &input.estimate);
        for (i, x) in self.free_response.iter().enumerate() {
            for j in 0..6 {
                let e = reference[j] - x[j];
                self.tracking_error[6 * i + j] = e;
                self.weighted_error[6 * i + j] = self.sqrt_state_weight[j] * e;
            }
        }
        let g = self.step_response.matrix();
        for r in 0..g.nrows() {
            let w = self.sqrt_state_weight[r % 6];
            for c in 0..g.ncols() {
                self.weighted_step_response[(r, c)] = w * g[(r, c)];
            }
        }
        self.weighted_step_response.tr_mul_to(&self.weighted_step_response, &mut self.hessian);
        for l in 0..s.horizon.control {
            for j in 0..3 {
                self.hessian[(3 * l + j, 3 * l + j)] += s.input_rate_weight[j];
            }
        }
        self.gradient.gemv_tr(1.0, &self.weighted_step_response, &self.weighted_error, 0.0);
    }

    /// H = GᵀQ̄G + R̄.
    pub fn hessian(&self) -> &DMatrix<f64> {
        &self.hessian
    }

    /// g = GᵀQ̄e.
    pub fn gradient(&self) -> &DVector<f64> {
        &self.gradient
    }

    /// G, the step-response matrix.
    pub fn step_response(&self) -> &DMatrix<f64> {
        self.step_response.matrix()
    }

    /// X_free: x(k+1) … x(k+N) with τ held.
    pub fn free_response(&self) -> &[StateVector] {
        &self.free_response
    }

    /// e = X_ref − X_free.
    pub fn tracking_error(&self) -> &DVector<f64> {
        &self.tracking_error
    }

    /// The discrete linearization (A_d, B_d, d) of this tick.
    pub fn linearization(&self) -> &DiscreteModel {
        &self.linearization
    }
}
