//! The NMPC tracking problem as nonlinear least squares in the absolute inputs, with the
//! predicted yaw rates as limited outputs.
//!
//! Decision U = (u₀, …, u_{Nu−1}) ∈ ℝ^{3Nu}, so the actuator limits are a box; u_i = u_{Nu−1}
//! for i ≥ Nu (move blocking). With x₀ = x̂ and x_{i+1} = RK4(x_i, u_i) over Ts,
//!   ρ(U) = [√Q (x_i − x_ref)]_{i=1..N}            (ψ_ref on the branch nearest ψ̂)
//!        ⊕ [√R (u_j − u_{j−1})]_{j=0..Nu−1}       (u_{−1} = u(k−1), applied)
//!   g(U) = (r_1, …, r_N) + d                      (limited: |g_i| ≤ r_max; d the model's last
//!                                                  one-step yaw-rate error, see
//!                                                  [`crate::control::YawRateBias`])
//! **Pre-stabilized** (`mpc.prestabilize`, as the condensed problems, [`crate::predict::feedback`]):
//! u_i = sat(U_{min(i, Nu−1)} − K(ψ̂)(x_i − x̂)) — U stays the box-bounded decision (u₀ = U₀, as
//! x₀ = x̂), the tail follows the feedback, the saturation is the plant's own — and the rate
//! rows weigh the predicted moves u_j − u_{j−1}, j < Nu.
//!
//! **Terminal cost** (`mpc.terminal_cost = "dare"`, [`crate::control::terminal`]): nine more
//! rows L z_N, z_N = (x_N − x_s, u_{N−1} − u_s), LᵀL = P_f, with the Jacobian rows
//! L [∂x_N/∂U; ∂u_{N−1}/∂U] (∂u_{N−1}/∂U: the last block's identity held; pre-stabilized,
//! the fed-back input's derivative with saturated channels zeroed). The rows are always there
//! when configured (so the residual count is fixed) and zero at ticks whose reference moves.
//!
//! so ‖ρ‖² is the chapter's cost (eq. 2.34) (plus V_f(z_N)), and the solver ([`super::lm`]) adds the exact
//! penalty ρ₁v + ρ₂v² of each excess v_i = max(0, |g_i| − r_max) — the same the QP schemes
//! carry. The Jacobians are analytic: the state sensitivities S_i = ∂x_i/∂U propagate through
//! every RK4 stage in forward mode ([`ProcessModel::step_with_tangents`]), or come from
//! forward differences as an option.

mod adjoint;
mod hessian;
mod rebase;

pub use rebase::Shift;

use super::lm::LeastSquares;
use crate::control::MpcSettings;
use crate::control::terminal::{AugmentedVector, TerminalCost, TerminalCostKind};
use crate::model::control_model::ControlModel;
use crate::model::process::ProcessModel;
use crate::model::state::{InputMatrix, InputVector, PSI, R, StateVector, reference_near, state_difference};
use crate::predict::{FeedbackMatrix, PrestabilizingGain};
use nalgebra::Matrix3;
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
    jacobian_method: JacobianMethod,
    estimate: StateVector,
    reference: StateVector,
    /// With a moving reference, the reference of each predicted state x_1 … x_N.
    references: Vec<StateVector>,
    applied_previous: InputVector,
    yaw_bias: f64,
    /// 1.5× the model's kinetic bound from x̂ ([`ControlModel::kinetic_bound`]): a rollout past
    /// it has diverged numerically (explicit RK4 at Ts on a fast, spinning vehicle), and its
    /// residuals are NaN, so that LM reports `numerical_error` rather than minimizing garbage.
    divergence: f64,
    tangents: Vec<InputMatrix>,
    driven: Vec<bool>,
    perturbed: DVector<f64>,
    perturbed_residual: DVector<f64>,
    perturbed_limited: DVector<f64>,
    /// The pre-stabilizing gain (`None`: inputs held, the chapter's) and K(ψ̂) of this tick.
    feedback: Option<PrestabilizingGain>,
    gain: FeedbackMatrix,
    /// Pre-stabilized: the predicted inputs u_j, j < Nu, of the last rollout, ∂u_j/∂U_l
    /// (row-major j·Nu + l), and this step's ∂u_i/∂U_l.
    planned: Vec<InputVector>,
    planned_derivatives: Vec<Matrix3<f64>>,
    step_derivatives: Vec<Matrix3<f64>>,
    /// The terminal cost (`None`: none configured) and whether this tick carries it.
    terminal: Option<TerminalCost>,
    terminal_active: bool,
    /// The reverse-mode gradient's record of a rollout ([`adjoint`]).
    adjoint: adjoint::AdjointWorkspace,
    /// The real-time iteration's prepared tick and its sensitivities ([`rebase`]).
    rebase: rebase::RebaseWorkspace,
}

impl TrackingResiduals {
    /// A problem for the settings' horizon.
    pub fn new(settings: MpcSettings, model: ControlModel, jacobian_method: JacobianMethod) -> Self {
        let n = 3 * settings.horizon.control;
        let m = Self::count(&settings);
        let nu = settings.horizon.control;
        Self {
            settings,
            model,
            sqrt_state_weight: settings.state_weight.map(f64::sqrt),
            sqrt_rate_weight: settings.input_rate_weight.map(f64::sqrt),
            jacobian_method,
            estimate: StateVector::zeros(),
            reference: StateVector::zeros(),
            references: vec![StateVector::zeros(); settings.horizon.prediction],
            applied_previous: InputVector::zeros(),
            yaw_bias: 0.0,
            divergence: f64::INFINITY,
            tangents: vec![InputMatrix::zeros(); nu],
            driven: vec![false; nu],
            perturbed: DVector::zeros(n),
            perturbed_residual: DVector::zeros(m),
            perturbed_limited: DVector::zeros(settings.horizon.prediction),
            feedback: if settings.prestabilize {
                PrestabilizingGain::lqr(
                    &model,
                    &settings.state_weight,
                    &settings.input_rate_weight,
                    settings.ts,
                    settings.discretization,
                )
            } else {
                None
            },
            gain: FeedbackMatrix::zeros(),
            planned: vec![InputVector::zeros(); nu],
            planned_derivatives: vec![Matrix3::zeros(); nu * nu],
            step_derivatives: vec![Matrix3::zeros(); nu],
            terminal: TerminalCost::new(&settings, &model),
            terminal_active: false,
            adjoint: adjoint::AdjointWorkspace::new(settings.horizon.prediction, settings.substeps, nu),
            rebase: rebase::RebaseWorkspace::new(n, m, settings.horizon.prediction),
        }
    }

    fn count(settings: &MpcSettings) -> usize {
        let terminal = if settings.terminal_cost == TerminalCostKind::Dare { 9 } else { 0 };
        6 * settings.horizon.prediction + 3 * settings.horizon.control + terminal
    }

    /// The first terminal row: after the tracking and rate rows.
    fn terminal_base(&self) -> usize {
        6 * self.settings.horizon.prediction + 3 * self.settings.horizon.control
    }

    /// True if the tick set last carries the terminal cost.
    pub fn has_terminal_cost(&self) -> bool {
        self.terminal_active
    }

    /// The terminal cost, if configured.
    pub fn terminal_cost(&self) -> Option<&TerminalCost> {
        self.terminal.as_ref()
    }

    /// The 9 terminal rows L z_N from x_N and u_{N−1} (zero when the tick carries none).
    fn write_terminal_rows(&self, x: &StateVector, u: &InputVector, r: &mut DVector<f64>) {
        let Some(terminal) = self.terminal.as_ref() else { return };
        let base = self.terminal_base();
        if !self.terminal_active {
            r.rows_mut(base, 9).fill(0.0);
            return;
        }
        let mut z = AugmentedVector::zeros();
        // x_s = (η_ref, 0): the reference itself, at rest when the terminal cost applies.
        for j in 0..6 {
            z[j] = x[j] - self.reference[j];
        }
        let steady = terminal.steady_input();
        for c in 0..3 {
            z[6 + c] = u[c] - steady[c];
        }
        let l = terminal.factor();
        for i in 0..9 {
            let mut sum = 0.0;
            for k in i..9 {
                sum += l[(i, k)] * z[k];
            }
            r[base + i] = sum;
        }
    }

    /// The terminal Jacobian rows L [∂x_N/∂U; ∂u_{N−1}/∂U] from the tangents after the last
    /// step and `input_derivative(l)` = ∂u_{N−1}/∂U_l.
    fn write_terminal_jacobian(&self, jac: &mut DMatrix<f64>, input_derivative: impl Fn(usize) -> Matrix3<f64>) {
        let Some(terminal) = self.terminal.as_ref() else { return };
        let base = self.terminal_base();
        let nu = self.settings.horizon.control;
        if !self.terminal_active {
            jac.rows_mut(base, 9).fill(0.0);
            return;
        }
        let l = terminal.factor();
        for block in 0..nu {
            let t = &self.tangents[block];
            let d = input_derivative(block);
            for c in 0..3 {
                let col = 3 * block + c;
                for i in 0..9 {
                    let mut sum = 0.0;
                    for k in i..9 {
                        let v = if k < 6 { t[(k, c)] } else { d[(k - 6, c)] };
                        sum += l[(i, k)] * v;
                    }
                    jac[(base + i, col)] = sum;
                }
            }
        }
    }

    /// True if the rollout is pre-stabilized.
    pub fn is_prestabilized(&self) -> bool {
        self.feedback.is_some()
    }

    /// Sets the input-disturbance estimate d̂(k) the rollouts predict with (call before
    /// [`Self::set_tick`], whose divergence bound depends on it).
    pub fn set_disturbance(&mut self, disturbance: &InputVector) {
        self.model = self.model.with_disturbance(disturbance);
    }

    /// Sets x̂(k), x_ref, u(k−1) and the yaw-rate correction of the limited outputs
    /// ([`crate::control::YawRateBias`]) for the next solve.
    pub fn set_tick(
        &mut self,
        estimate: StateVector,
        reference: StateVector,
        applied_previous: InputVector,
        yaw_bias: f64,
    ) {
        self.set_tick_data(estimate, reference, applied_previous, yaw_bias);
        let disturbance = *self.model.disturbance();
        self.terminal_active =
            self.terminal.as_mut().is_some_and(|t| t.update(&reference, estimate[PSI], &disturbance));
        let l = &self.settings.limits;
        self.divergence = self.model.rollout_bound(&estimate, &l.lower, &l.upper);
    }

    /// What every tick sets: x̂(k), the references it is compared with, u(k−1), the yaw-rate
    /// bias and the pre-stabilizing gain at ψ̂ (not the terminal cost's anchor nor the
    /// divergence bound, which [`Self::set_tick`] adds and the real-time iteration's feedback
    /// keeps from its preparation).
    fn set_tick_data(
        &mut self,
        estimate: StateVector,
        reference: StateVector,
        applied_previous: InputVector,
        yaw_bias: f64,
    ) {
        self.estimate = estimate;
        self.reference = reference_near(&reference, &estimate);
        if self.settings.moving_reference {
            for (i, slot) in self.references.iter_mut().enumerate() {
                *slot = self.settings.reference_for_step(&reference, &estimate, i + 1);
            }
        }
        self.applied_previous = applied_previous;
        self.yaw_bias = yaw_bias;
        if let Some(f) = &self.feedback {
            self.gain = f.at_heading(estimate[PSI]);
        }
    }

    /// The settings the problem was built for.
    pub fn settings(&self) -> &MpcSettings {
        &self.settings
    }

    /// The model of the rollouts, with the d̂(k) of [`Self::set_disturbance`].
    pub fn model(&self) -> &ControlModel {
        &self.model
    }

    /// x̂(k) of the tick set last.
    pub fn estimate(&self) -> &StateVector {
        &self.estimate
    }

    /// The reference the tracking rows compare x_i with (i = 1…N), as [`Self::set_tick`] set it:
    /// ψ_ref on the branch nearest ψ̂, moved i intervals on with a moving reference.
    pub fn reference_for(&self, i: usize) -> &StateVector {
        if self.settings.moving_reference { &self.references[i - 1] } else { &self.reference }
    }

    /// u(k−1) of the tick set last.
    pub fn applied_previous(&self) -> &InputVector {
        &self.applied_previous
    }

    /// The yaw-rate correction added to every limited output g_i of the tick set last.
    pub fn yaw_bias(&self) -> f64 {
        self.yaw_bias
    }

    /// K(ψ̂) of the tick set last, if the rollout is pre-stabilized.
    pub fn gain(&self) -> Option<&FeedbackMatrix> {
        self.feedback.is_some().then_some(&self.gain)
    }

    /// The pre-stabilizing feedback K(ψ̂)(x − x̂) of the tick set last, heading difference
    /// wrapped (zero when the inputs are held).
    pub fn feedback_at(&self, x: &StateVector) -> InputVector {
        if self.feedback.is_none() {
            return InputVector::zeros();
        }
        self.gain * state_difference(x, &self.estimate)
    }

    /// The inputs u_j, j < Nu, that the prediction applies under `u` (3·Nu values, N, N, N·m,
    /// into `out`): U's blocks when they are held; pre-stabilized, the fed-back and saturated
    /// inputs of the rollout's first Nu steps — the plan a fallback replays.
    pub fn planned_inputs(&self, u: &DVector<f64>, out: &mut [f64]) {
        let s = &self.settings;
        let mut x = self.estimate;
        for j in 0..s.horizon.control {
            let uj = if self.feedback.is_some() { self.fed_back(u, j, &x).0 } else { self.input(u, j) };
            out[3 * j..3 * j + 3].copy_from_slice(uj.as_slice());
            if self.feedback.is_some() && j + 1 < s.horizon.control {
                x = self.model.step(&x, &uj, s.ts, s.substeps);
            }
        }
    }

    /// True if x is beyond what the model can reach (see `divergence`).
    fn diverged(&self, x: &StateVector) -> bool {
        let norm = self.model.kinetic_norm(x);
        norm.is_nan() || norm > self.divergence
    }

    /// ‖ρ(U)‖² plus the exact penalty of the yaw-rate excesses with `weights` — the NMPC's
    /// merit function Φ, for references that minimize it by other means.
    pub fn merit(&mut self, u: &DVector<f64>, weights: crate::control::qp::SoftPenalty) -> f64 {
        let mut r = DVector::zeros(self.residual_count());
        let mut g = DVector::zeros(self.limit_count());
        self.residual(u, &mut r, &mut g);
        let max = self.settings.yaw_rate_max;
        r.norm_squared() + g.iter().map(|v| weights.cost((v.abs() - max).max(0.0))).sum::<f64>()
    }

    fn input(&self, u: &DVector<f64>, i: usize) -> InputVector {
        let block = i.min(self.settings.horizon.control - 1);
        InputVector::new(u[3 * block], u[3 * block + 1], u[3 * block + 2])
    }

    /// The pre-stabilized input of step i at x_i: sat(U_block − K(x_i − x̂)), and which
    /// channels saturated.
    fn fed_back(&self, u: &DVector<f64>, i: usize, x: &StateVector) -> (InputVector, [bool; 3]) {
        let raw = self.input(u, i) - self.gain * (x - self.estimate);
        let l = &self.settings.limits;
        let saturated = [0, 1, 2].map(|c| raw[c] < l.lower[c] || raw[c] > l.upper[c]);
        (l.saturate(&raw), saturated)
    }

    /// The 6 tracking rows of the state x_i (i ≥ 1).
    fn write_state_rows(&self, i: usize, x: &StateVector, r: &mut DVector<f64>) {
        let reference = self.reference_for(i);
        for j in 0..6 {
            let e = x[j] - reference[j];
            r[6 * (i - 1) + j] = self.sqrt_state_weight[j] * e;
        }
    }

    /// The Jacobian rows of x_{i+1} (tracking) and r_{i+1} (limited) from the tangents of the
    /// blocks 0…`block` that have acted by step i.
    fn write_sensitivity_rows(&self, i: usize, block: usize, jac: &mut DMatrix<f64>, gj: &mut DMatrix<f64>) {
        for (l, t) in self.tangents.iter().enumerate().take(block + 1) {
            for c in 0..3 {
                for j in 0..6 {
                    jac[(6 * i + j, 3 * l + c)] = self.sqrt_state_weight[j] * t[(j, c)];
                }
                gj[(i, 3 * l + c)] = t[(R, c)];
            }
        }
    }

    /// Zeroes the Jacobian entries the analytic rollout does not write: the tracking and
    /// limited rows of the steps before a block acts (steps i < l for block l) and the rate
    /// rows. Per column they are contiguous runs (column-major), a few percent of J at long
    /// horizons — clearing all of J each evaluation cost 7 % of NMPC's instructions at N = 100.
    fn zero_unwritten(&self, jac: &mut DMatrix<f64>, gj: &mut DMatrix<f64>) {
        let (m, p) = (jac.nrows(), gj.nrows());
        let base = 6 * self.settings.horizon.prediction;
        let jac = jac.as_mut_slice();
        let gj = gj.as_mut_slice();
        for col in 0..3 * self.settings.horizon.control {
            let block = col / 3;
            jac[col * m..col * m + 6 * block].fill(0.0);
            jac[col * m + base..(col + 1) * m].fill(0.0);
            gj[col * p..col * p + block].fill(0.0);
        }
    }

    fn write_rate_rows(&self, u: &DVector<f64>, r: &mut DVector<f64>) {
        let base = 6 * self.settings.horizon.prediction;
        let fed_back = self.feedback.is_some();
        let input = |j: usize| if fed_back { self.planned[j] } else { self.input(u, j) };
        for j in 0..self.settings.horizon.control {
            let previous = if j == 0 { self.applied_previous } else { input(j - 1) };
            let current = input(j);
            for c in 0..3 {
                r[base + 3 * j + c] = self.sqrt_rate_weight[c] * (current[c] - previous[c]);
            }
        }
    }

    fn analytic(
        &mut self,
        u: &DVector<f64>,
        r: &mut DVector<f64>,
        jac: &mut DMatrix<f64>,
        g: &mut DVector<f64>,
        gj: &mut DMatrix<f64>,
    ) {
        if self.feedback.is_some() {
            return self.analytic_fed_back(u, r, jac, g, gj);
        }
        let s = self.settings;
        let nu = s.horizon.control;
        self.zero_unwritten(jac, gj);
        for t in self.tangents.iter_mut() {
            t.fill(0.0);
        }
        let mut x = self.estimate;
        for i in 0..s.horizon.prediction {
            let ui = self.input(u, i);
            // u_i = U_{min(i, Nu−1)}: only that block drives step i.
            let block = i.min(nu - 1);
            for (l, d) in self.driven.iter_mut().enumerate() {
                *d = l == block;
            }
            x = self.model.step_with_tangents(&x, &ui, s.ts, s.substeps, &mut self.tangents, &self.driven);
            if self.diverged(&x) {
                r.fill(f64::NAN);
                return;
            }
            self.write_state_rows(i + 1, &x, r);
            g[i] = x[R] + self.yaw_bias;
            self.write_sensitivity_rows(i, block, jac, gj);
        }
        self.write_rate_rows(u, r);
        let base = 6 * s.horizon.prediction;
        for j in 0..nu {
            for c in 0..3 {
                jac[(base + 3 * j + c, 3 * j + c)] = self.sqrt_rate_weight[c];
                if j > 0 {
                    jac[(base + 3 * j + c, 3 * (j - 1) + c)] = -self.sqrt_rate_weight[c];
                }
            }
        }
        // u_{N−1} = U_{Nu−1}.
        self.write_terminal_rows(&x, &self.input(u, s.horizon.prediction - 1), r);
        self.write_terminal_jacobian(jac, |l| if l == nu - 1 { Matrix3::identity() } else { Matrix3::zeros() });
    }

    /// [`Self::analytic`] for the pre-stabilized rollout: ∂u_i/∂U_l = ([l = block(i)] I − K T_l)
    /// with the saturated channels' rows zeroed, T_l = ∂x_i/∂U_l through every RK4 stage
    /// ([`ProcessModel::step_with_input_tangents`]); the rate rows are dense in l ≤ j.
    fn analytic_fed_back(
        &mut self,
        u: &DVector<f64>,
        r: &mut DVector<f64>,
        jac: &mut DMatrix<f64>,
        g: &mut DVector<f64>,
        gj: &mut DMatrix<f64>,
    ) {
        let s = self.settings;
        let nu = s.horizon.control;
        self.zero_unwritten(jac, gj);
        for t in self.tangents.iter_mut() {
            t.fill(0.0);
        }
        let mut x = self.estimate;
        let mut last = InputVector::zeros();
        for i in 0..s.horizon.prediction {
            let (ui, saturated) = self.fed_back(u, i, &x);
            last = ui;
            let block = i.min(nu - 1);
            for l in 0..nu {
                let mut d = -(self.gain * self.tangents[l]);
                if l == block {
                    d += Matrix3::identity();
                }
                for (c, &sat) in saturated.iter().enumerate() {
                    if sat {
                        d.row_mut(c).fill(0.0);
                    }
                }
                self.step_derivatives[l] = d;
            }
            if i < nu {
                self.planned[i] = ui;
                self.planned_derivatives[i * nu..(i + 1) * nu].copy_from_slice(&self.step_derivatives);
            }
            x = self.model.step_with_input_tangents(
                &x,
                &ui,
                s.ts,
                s.substeps,
                &mut self.tangents,
                &self.step_derivatives,
            );
            if self.diverged(&x) {
                r.fill(f64::NAN);
                return;
            }
            self.write_state_rows(i + 1, &x, r);
            g[i] = x[R] + self.yaw_bias;
            self.write_sensitivity_rows(i, block, jac, gj);
        }
        self.write_rate_rows(u, r);
        let base = 6 * s.horizon.prediction;
        for j in 0..nu {
            for l in 0..=j {
                let mut d = self.planned_derivatives[j * nu + l];
                if j > 0 {
                    d -= self.planned_derivatives[(j - 1) * nu + l];
                }
                for c in 0..3 {
                    for col in 0..3 {
                        jac[(base + 3 * j + c, 3 * l + col)] = self.sqrt_rate_weight[c] * d[(c, col)];
                    }
                }
            }
        }
        // ∂u_{N−1}/∂U_l: the last step's input derivatives, still in `step_derivatives`.
        self.write_terminal_rows(&x, &last, r);
        let derivatives = std::mem::take(&mut self.step_derivatives);
        self.write_terminal_jacobian(jac, |l| derivatives[l]);
        self.step_derivatives = derivatives;
    }

    fn forward_difference(
        &mut self,
        u: &DVector<f64>,
        r: &mut DVector<f64>,
        jac: &mut DMatrix<f64>,
        g: &mut DVector<f64>,
        gj: &mut DMatrix<f64>,
    ) {
        self.residual(u, r, g);
        let mut perturbed = std::mem::replace(&mut self.perturbed, DVector::zeros(0));
        let mut perturbed_residual = std::mem::replace(&mut self.perturbed_residual, DVector::zeros(0));
        let mut perturbed_limited = std::mem::replace(&mut self.perturbed_limited, DVector::zeros(0));
        for col in 0..u.len() {
            perturbed.copy_from(u);
            let h = 1e-6 * u[col].abs().max(1.0);
            perturbed[col] += h;
            self.residual(&perturbed, &mut perturbed_residual, &mut perturbed_limited);
            for row in 0..r.len() {
                jac[(row, col)] = (perturbed_residual[row] - r[row]) / h;
            }
            for row in 0..g.len() {
                gj[(row, col)] = (perturbed_limited[row] - g[row]) / h;
            }
        }
        self.perturbed = perturbed;
        self.perturbed_residual = perturbed_residual;
        self.perturbed_limited = perturbed_limited;
    }
}

impl LeastSquares for TrackingResiduals {
    fn dimension(&self) -> usize {
        3 * self.settings.horizon.control
    }

    fn residual_count(&self) -> usize {
        Self::count(&self.settings)
    }

    fn limit_count(&self) -> usize {
        self.settings.horizon.prediction
    }

    fn residual(&mut self, u: &DVector<f64>, r: &mut DVector<f64>, g: &mut DVector<f64>) {
        let s = self.settings;
        let mut x = self.estimate;
        let mut last = InputVector::zeros();
        for i in 0..s.horizon.prediction {
            let ui = if self.feedback.is_some() {
                let (ui, _) = self.fed_back(u, i, &x);
                if i < s.horizon.control {
                    self.planned[i] = ui;
                }
                ui
            } else {
                self.input(u, i)
            };
            last = ui;
            x = self.model.step(&x, &ui, s.ts, s.substeps);
            if self.diverged(&x) {
                r.fill(f64::NAN);
                return;
            }
            self.write_state_rows(i + 1, &x, r);
            g[i] = x[R] + self.yaw_bias;
        }
        self.write_rate_rows(u, r);
        self.write_terminal_rows(&x, &last, r);
    }

    fn residual_and_jacobian(
        &mut self,
        u: &DVector<f64>,
        r: &mut DVector<f64>,
        jac: &mut DMatrix<f64>,
        g: &mut DVector<f64>,
        gj: &mut DMatrix<f64>,
    ) {
        match self.jacobian_method {
            JacobianMethod::Analytic => self.analytic(u, r, jac, g, gj),
            JacobianMethod::ForwardDifference => self.forward_difference(u, r, jac, g, gj),
        }
    }

    /// In reverse mode ([`adjoint`]) with analytic derivatives; with forward differences the
    /// caller forms it from the Jacobian, as it always did.
    fn lagrangian_gradient(
        &mut self,
        u: &DVector<f64>,
        multipliers: &DVector<f64>,
        r: &mut DVector<f64>,
        g: &mut DVector<f64>,
        gradient: &mut DVector<f64>,
    ) -> bool {
        if self.jacobian_method != JacobianMethod::Analytic {
            return false;
        }
        self.adjoint_gradient(u, multipliers, r, g, gradient);
        true
    }

    /// Exactly, by the second-order adjoint ([`hessian`]), with analytic derivatives.
    fn lagrangian_curvature(
        &mut self,
        u: &DVector<f64>,
        multipliers: &DVector<f64>,
        r: &mut DVector<f64>,
        g: &mut DVector<f64>,
        curvature: &mut DMatrix<f64>,
    ) -> bool {
        if self.jacobian_method != JacobianMethod::Analytic {
            return false;
        }
        self.exact_curvature(u, multipliers, r, g, curvature);
        true
    }
}
