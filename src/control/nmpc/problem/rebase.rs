//! The real-time iteration's feedback phase, problem side: moving a linearization prepared at a
//! predicted tick to the tick that arrives (Diehl, Bock & Schlöder, "Real-time optimization and
//! nonlinear model predictive control of processes governed by differential-algebraic
//! equations", J. Process Control 12, 2002, §4 — the initial-value embedding; acados'
//! `SQP_RTI` preparation/feedback split, Verschueren et al., Math. Prog. Comp. 14, 2022, §5).
//!
//! The preparation linearizes ρ(U; p) and g(U; p) at the shifted plan U and the predicted tick
//! p̄ = (x̂⁻, x_ref⁻, u⁻(k−1), b⁻) — x̂⁻ = f_d(x̂(k−1), u(k−1)) the model's prediction of the next
//! estimate — before that tick is known. When it arrives, the residuals at the tick's own
//! p = (x̂, x_ref, u(k−1), b) are, to first order in Δp,
//!   ρ(U; p) ≈ ρ(U; p̄) + J_x Δx̂ + Δρ_ref + Δρ_rate,   g(U; p) ≈ g(U; p̄) + G_x Δx̂ + Δb,
//! with Δx̂ = x̂ ⊖ x̂⁻ (heading wrapped) and J_x = ∂ρ/∂x̂, G_x = ∂g/∂x̂. The other parts enter
//! linearly and are exact: the tracking rows √Q(x_i − x_ref,i) move by −√Q Δx_ref,i, the first
//! rate row √R(u₀ − u(k−1)) by −√R Δu(k−1), the terminal rows L z_N by −L (Δx_ref, 0), the
//! limited outputs g_i = r_i + b by Δb.
//!
//! The subproblem's gradient c = 2J_Uᵀρ moves by the Lagrangian's exact mixed derivative,
//!   Δc = ∂(∇_U L)/∂x̂ · Δx̂ + 2J_Uᵀ Δρ_exact,   L = ρᵀρ − yᵀg,
//! ∂(∇_U L)/∂x̂ = 2J_UᵀJ_x + Σ 2ρ_i ∂²ρ_i/∂U∂x̂ − Σ y_i ∂²g_i/∂U∂x̂ (y the multipliers of the
//! prepared point: zero for the real-time iteration, the solution's for the advanced step)
//! — not its Gauss–Newton part 2J_UᵀJ_x alone,
//! which far from the set-point (large ρ) makes the feedback's step wrong to first order in
//! Δx̂. J_x, G_x and ∂(∇_U L)/∂x̂ come from forward differences of one reverse-mode gradient
//! per component of x̂ in the preparation (six rollouts and sweeps). The feedback itself does
//! one rollout at the tick: its ρ and g replace the first-order ones in the subproblem, and
//! their distance from them decides whether the prepared model may be used at all
//! ([`crate::control::nmpc::Sqp::feedback`]). W and J_U
//! stay the preparation's, so the feedback's step differs from the whole iteration's at the
//! tick by O(|Δx̂|·|δ| + |Δx̂|²): the tangential predictor (Diehl et al. 2002, §4.2), exact to
//! first order where the prepared point is a solution.
//!
//! What the feedback keeps from the preparation (documented one-tick lags): the disturbance
//! estimate d̂ of the model, the terminal cost's anchor (its P from ψ̂⁻ and d̂, and whether the
//! tick carries it) and the rollout's divergence bound.

use super::TrackingResiduals;
use crate::model::state::{InputVector, PSI, StateVector, state_difference};
use nalgebra::{DMatrix, DVector};

/// The prepared tick and its sensitivities, sized once for the horizon.
#[derive(Debug, Clone)]
pub(super) struct RebaseWorkspace {
    /// J_x = ∂ρ/∂x̂ (m × 6), G_x = ∂g/∂x̂ (p × 6) and ∂(∇_U L)/∂x̂ (n × 6) at the prepared U
    /// and x̂⁻.
    residual_sensitivity: DMatrix<f64>,
    limited_sensitivity: DMatrix<f64>,
    gradient_sensitivity: DMatrix<f64>,
    /// The prepared tick's references (set-point, per step), u(k−1) and bias.
    reference: StateVector,
    references: Vec<StateVector>,
    applied_previous: InputVector,
    yaw_bias: f64,
    estimate: StateVector,
    /// Rollout scratch (the Jacobians for problems without a reverse mode).
    residual: DVector<f64>,
    limited: DVector<f64>,
    gradient: DVector<f64>,
    base_residual: DVector<f64>,
    base_limited: DVector<f64>,
    base_gradient: DVector<f64>,
    jacobian: DMatrix<f64>,
    limited_jacobian: DMatrix<f64>,
    /// y of the Lagrangian ρᵀρ − yᵀg whose mixed derivative moves c (zero for the real-time
    /// iteration's preparation, the solve's multipliers for the advanced step's).
    multipliers: DVector<f64>,
    /// The last rebase's shifts.
    shift: Shift,
}

/// How the prepared linearization moves to the tick that arrived ([`TrackingResiduals::rebase`]).
#[derive(Debug, Clone)]
pub struct Shift {
    /// Δρ = J_x Δx̂ + Δρ_exact (m).
    pub residual: DVector<f64>,
    /// Δg = G_x Δx̂ + Δb (p).
    pub limited: DVector<f64>,
    /// Δc = ∂(∇_U L)/∂x̂ · Δx̂, without the exact parts' 2J_UᵀΔρ_exact (n).
    pub gradient: DVector<f64>,
    /// Δρ_exact, the parts linear in the tick's data (m): the caller adds 2J_UᵀΔρ_exact.
    pub exact: DVector<f64>,
}

impl RebaseWorkspace {
    pub(super) fn new(n: usize, m: usize, p: usize) -> Self {
        Self {
            residual_sensitivity: DMatrix::zeros(m, 6),
            limited_sensitivity: DMatrix::zeros(p, 6),
            gradient_sensitivity: DMatrix::zeros(n, 6),
            reference: StateVector::zeros(),
            references: vec![StateVector::zeros(); p],
            applied_previous: InputVector::zeros(),
            yaw_bias: 0.0,
            estimate: StateVector::zeros(),
            residual: DVector::zeros(m),
            limited: DVector::zeros(p),
            gradient: DVector::zeros(n),
            base_residual: DVector::zeros(m),
            base_limited: DVector::zeros(p),
            base_gradient: DVector::zeros(n),
            jacobian: DMatrix::zeros(m, n),
            limited_jacobian: DMatrix::zeros(p, n),
            multipliers: DVector::zeros(p),
            shift: Shift {
                residual: DVector::zeros(m),
                limited: DVector::zeros(p),
                gradient: DVector::zeros(n),
                exact: DVector::zeros(m),
            },
        }
    }
}

impl TrackingResiduals {
    /// Preparation: keeps the tick set last (by [`Self::set_tick`]) as the prepared one and
    /// computes J_x, G_x and ∂(∇_U L)/∂x̂ at `u` (y = `multipliers`) by forward differences in each component of
    /// x̂, step h = √ε·max(1, |x̂_j|) (the references, the terminal anchor and u(k−1) held; the
    /// pre-stabilizing feedback re-anchored, as a tick at that estimate would). False if a
    /// rollout diverged (then no feedback phase may use it).
    pub fn prepare_rebase(&mut self, u: &DVector<f64>, multipliers: &DVector<f64>) -> bool {
        let mut w = std::mem::replace(&mut self.rebase, RebaseWorkspace::new(0, 0, 0));
        w.reference = self.reference;
        w.references.copy_from_slice(&self.references);
        w.applied_previous = self.applied_previous;
        w.yaw_bias = self.yaw_bias;
        w.estimate = self.estimate;
        let base = (self.estimate, self.gain);
        w.multipliers.copy_from(multipliers);
        self.gradient_into(u, &mut w, true);
        for j in 0..6 {
            let h = 1.5e-8 * base.0[j].abs().max(1.0);
            self.estimate[j] = base.0[j] + h;
            if let Some(f) = &self.feedback {
                self.gain = f.at_heading(self.estimate[PSI]);
            }
            self.gradient_into(u, &mut w, false);
            (self.estimate, self.gain) = base;
            for row in 0..w.residual.len() {
                w.residual_sensitivity[(row, j)] = (w.residual[row] - w.base_residual[row]) / h;
            }
            for row in 0..w.limited.len() {
                w.limited_sensitivity[(row, j)] = (w.limited[row] - w.base_limited[row]) / h;
            }
            for row in 0..w.gradient.len() {
                w.gradient_sensitivity[(row, j)] = (w.gradient[row] - w.base_gradient[row]) / h;
            }
        }
        let finite = w
            .residual_sensitivity
            .iter()
            .chain(w.limited_sensitivity.iter())
            .chain(w.gradient_sensitivity.iter())
            .all(|v| v.is_finite());
        self.rebase = w;
        finite
    }

    /// ρ, g and ∇_U L = 2J_Uᵀρ − G_Uᵀy at `u` and the current estimate, into the base (`base`)
    /// or the perturbed slots of `w`: in reverse mode where the problem has it, else from the
    /// Jacobians.
    fn gradient_into(&mut self, u: &DVector<f64>, w: &mut RebaseWorkspace, base: bool) {
        use super::LeastSquares;
        let (r, g, gradient) = if base {
            (&mut w.base_residual, &mut w.base_limited, &mut w.base_gradient)
        } else {
            (&mut w.residual, &mut w.limited, &mut w.gradient)
        };
        if !self.lagrangian_gradient(u, &w.multipliers, r, g, gradient) {
            self.residual_and_jacobian(u, r, &mut w.jacobian, g, &mut w.limited_jacobian);
            gradient.gemv_tr(2.0, &w.jacobian, r, 0.0);
            gradient.gemv_tr(-1.0, &w.limited_jacobian, &w.multipliers, 1.0);
        }
    }

    /// Feedback: sets the tick that arrived (x̂(k), x_ref(k), u(k−1), the yaw-rate bias) without
    /// touching what the preparation keeps (module docs), and how the prepared linearization
    /// moves to it, to first order (module docs; [`Self::shift`]).
    pub fn rebase(
        &mut self,
        estimate: StateVector,
        reference: StateVector,
        applied_previous: InputVector,
        yaw_bias: f64,
    ) {
        self.set_tick_data(estimate, reference, applied_previous, yaw_bias);
        let w = &mut self.rebase;
        let moved = state_difference(&estimate, &w.estimate);
        let shift = &mut w.shift;
        shift.limited.gemv(1.0, &w.limited_sensitivity, &moved, 0.0);
        shift.gradient.gemv(1.0, &w.gradient_sensitivity, &moved, 0.0);
        shift.exact.fill(0.0);
        let steps = self.settings.horizon.prediction;
        for i in 0..steps {
            let (now, then) = if self.settings.moving_reference {
                (self.references[i], w.references[i])
            } else {
                (self.reference, w.reference)
            };
            for j in 0..6 {
                shift.exact[6 * i + j] -= self.sqrt_state_weight[j] * (now[j] - then[j]);
            }
            shift.limited[i] += yaw_bias - w.yaw_bias;
        }
        let rate = 6 * steps;
        for c in 0..3 {
            shift.exact[rate + c] -= self.sqrt_rate_weight[c] * (applied_previous[c] - w.applied_previous[c]);
        }
        if self.terminal_active
            && let Some(terminal) = self.terminal.as_ref()
        {
            let base = 6 * steps + 3 * self.settings.horizon.control;
            let l = terminal.factor();
            for i in 0..9 {
                let mut sum = 0.0;
                for k in i..6 {
                    sum += l[(i, k)] * (self.reference[k] - w.reference[k]);
                }
                shift.exact[base + i] -= sum;
            }
        }
        shift.residual.gemv(1.0, &w.residual_sensitivity, &moved, 0.0);
        shift.residual += &shift.exact;
    }

    /// The shift of the last [`Self::rebase`].
    pub fn shift(&self) -> &Shift {
        &self.rebase.shift
    }
}
