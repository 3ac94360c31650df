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
use crate::model::state::StateVector;
use crate::model::state::{InputMatrix, InputVector};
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
    tangents: Vec<InputMatrix>,
    driven: Vec<bool>,
    tracking_error: DVector<f64>,
    hessian: DMatrix<f64>,
    gradient: DVector<f64>,
    /// False if the rollout of the last build left the model's kinetic bound (see
    /// [`Self::is_valid`]).
    valid: bool,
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
            tangents: vec![InputMatrix::zeros(); nu],
            driven: vec![false; nu],
            tracking_error: DVector::zeros(6 * n),
            hessian: DMatrix::zeros(3 * nu, 3 * nu),
            gradient: DVector::zeros(3 * nu),
            valid: true,
        }
    }

    /// The settings.
    pub fn settings(&self) -> &MpcSettings {
        &self.settings
    }

    /// Predicts X_free, forms G with `prediction`, and builds H and g. `nominal` holds the
    /// nominal moves ΔU⁰ (3·Nu values) for `PlannedTrajectory` and is ignored otherwise.
    pub fn build(&mut self, input: &ControlInput, prediction: PredictionModel, nominal: &[f64]) {
        self.model = self.model.with_disturbance(&input.disturbance);
        let s = &self.settings;
        let ubar = input.applied_previous;
        if matches!(prediction, PredictionModel::Affine | PredictionModel::CurrentPoint) {
            let (f0, a_c) = self.model.derivative_and_jacobian(&input.estimate, &ubar);
            let b_c = self.model.input_jacobian();
            self.linearization = discretize(&a_c, &b_c, &f0, s.ts, s.discretization);
        }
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
                // G block (i, l) = ∂x_{i+1}/∂ΔU_l by forward-mode RK4 tangents: move l drives the
                // input of every step i ≥ l.
                let planned = prediction == PredictionModel::PlannedTrajectory;
                let mut x = input.estimate;
                let mut u = ubar;
                for t in self.tangents.iter_mut() {
                    t.fill(0.0);
                }
                for i in 0..s.horizon.prediction {
                    if planned && i < s.horizon.control {
                        u += InputVector::new(nominal[3 * i], nominal[3 * i + 1], nominal[3 * i + 2]);
                    }
                    for (l, d) in self.driven.iter_mut().enumerate() {
                        *d = l <= i;
                    }
                    x = self.model.step_with_tangents(&x, &u, s.ts, s.substeps, &mut self.tangents, &self.driven);
                    self.free_response[i] = x;
                    for (l, t) in self.tangents.iter().enumerate() {
                        self.step_response.set_block(i, l, t);
                    }
                }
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
        self.model = self.model.with_disturbance(&input.disturbance);
        let mut x = linear.near(&input.estimate);
        let branch = input.estimate - x;
        // The held input plus Γ(ψ̄) d̂, the disturbance as the fixed model takes it.
        let held = if input.disturbance.iter().all(|&d| d == 0.0) {
            input.applied_previous
        } else {
            input.applied_previous + linear.disturbance_input(&input.disturbance)
        };
        for slot in self.free_response.iter_mut() {
            x = linear.step(&x, &held);
            *slot = x + branch;
        }
        self.assemble(input);
    }

    /// Whether X_free stays within 1.5× the model's kinetic bound (a rollout past it is a
    /// diverging integration, never a problem to solve), the tracking error e = X_ref − X_free,
    /// H and g from X_free and G.
    fn assemble(&mut self, input: &ControlInput) {
        let l = &self.settings.limits;
        let bound = self.model.rollout_bound(&input.estimate, &l.lower, &l.upper);
        self.valid = self.free_response.iter().all(|x| self.model.kinetic_norm(x) <= bound);
        for (i, x) in self.free_response.iter().enumerate() {
            let reference = self.settings.reference_for_step(&input.reference, &input.estimate, i + 1);
            for j in 0..6 {
                self.tracking_error[6 * i + j] = reference[j] - x[j];
            }
        }
        self.weigh();
    }

    /// H = GᵀQ̄G + R̄ and g = GᵀQ̄e, summed over the rows of G that can be nonzero: block (i, l)
    /// of G is zero for l > i (move l acts from step l on), so the blocks of moves a ≤ b meet
    /// only on steps i ≥ b.
    fn weigh(&mut self) {
        let s = &self.settings;
        let (n, nu) = (s.horizon.prediction, s.horizon.control);
        let g = self.step_response.matrix();
        let q = s.state_weight;
        self.hessian.fill(0.0);
        for a in 0..3 * nu {
            for b in a..3 * nu {
                let first = b / 3;
                let mut sum = 0.0;
                for i in first..n {
                    for (j, &qj) in q.iter().enumerate() {
                        let r = 6 * i + j;
                        sum += qj * g[(r, a)] * g[(r, b)];
                    }
                }
                self.hessian[(a, b)] = sum;
                self.hessian[(b, a)] = sum;
            }
            let mut sum = 0.0;
            for i in a / 3..n {
                for (j, &qj) in q.iter().enumerate() {
                    let r = 6 * i + j;
                    sum += qj * g[(r, a)] * self.tracking_error[r];
                }
            }
            self.gradient[a] = sum;
        }
        for l in 0..nu {
            for j in 0..3 {
                self.hessian[(3 * l + j, 3 * l + j)] += s.input_rate_weight[j];
            }
        }
    }

    /// False if the last build's free response left 1.5× the model's kinetic bound from x̂
    /// ([`ControlModel::kinetic_bound`]): the explicit RK4 rollout diverged numerically (a fast,
    /// spinning vehicle at Ts = 0.2 s), and H, g would be garbage of finite size.
    pub fn is_valid(&self) -> bool {
        self.valid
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
