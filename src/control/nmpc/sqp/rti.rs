//! The real-time iteration split into a preparation and a feedback phase (Diehl, Bock &
//! Schlöder 2005; acados' `SQP_RTI`, Verschueren et al. 2022, §5): everything that does not
//! need the tick's estimate — the rollout, the Jacobian, the Hessian, the QP's matrix — is
//! done before it arrives, so the tick itself waits for one gradient update and one QP.
//!
//! The problem says how the prepared linearization moves to the tick that arrives
//! ([`crate::control::nmpc::TrackingResiduals::rebase`]: Δρ, Δg, Δc to first order). Here one
//! rollout at the tick gives its own ρ and g: if the first-order ones are within
//! `feedback_tolerance` of them, the subproblem is rebuilt from the tick's ρ and g with the
//! gradient moved to first order and the prepared W, and solved once; if not, the prepared
//! model is too far from the tick to use and the caller solves the tick whole. The step is the
//! full step, as in the real-time iteration without the split, and no point is certified:
//! the subproblem is not the tick's own linearization, so the status is always
//! `real_time_iteration` (or the subproblem's failure).

use super::{Sqp, SqpReport, UNCHECKED};
use crate::control::SolveStatus;
use crate::control::nmpc::lm::LeastSquares;
use crate::control::nmpc::problem::Shift;
use nalgebra::DVector;

impl Sqp {
    /// The preparation phase at the predicted tick the problem is set to: clamps `x` into the
    /// box and builds the subproblem's model at it (ρ, J, g, G, W). With `after_solve` (x is
    /// the solution of a solve just run on this problem) the Newton Hessian keeps that solve's
    /// multipliers and the QP its working set; otherwise, as a real-time iteration from
    /// scratch, neither. An error if the model is not finite there (then the tick must be
    /// solved whole).
    pub fn prepare(
        &mut self,
        problem: &mut impl LeastSquares,
        x: &mut DVector<f64>,
        lower: &DVector<f64>,
        upper: &DVector<f64>,
        after_solve: bool,
    ) -> Result<(), SolveStatus> {
        for i in 0..x.len() {
            x[i] = x[i].clamp(lower[i], upper[i]);
        }
        if !after_solve {
            self.qp.reset();
            self.output_multipliers.fill(0.0);
        }
        self.build_model(problem, x)
    }

    /// The feedback phase's one rollout: ρ and g of the tick `problem` is now set to, at the
    /// prepared `x` (kept for [`Self::feedback`]).
    pub fn observe_tick(&mut self, problem: &mut impl LeastSquares, x: &DVector<f64>) {
        problem.residual(x, &mut self.trial_residual, &mut self.trial_limited);
    }

    /// The outputs' multipliers of the last subproblem (zero after a preparation from scratch).
    pub fn output_multipliers(&self) -> &DVector<f64> {
        &self.output_multipliers
    }

    /// The feedback phase at the prepared `x`, with `problem` set to the tick: one rollout
    /// there gives the tick's own ρ and g, which the prepared model moved by `shift` (ρ + Δρ,
    /// g + Δg) must predict within `feedback_tolerance` — relatively, max of
    /// ‖ρ_tick − (ρ + Δρ)‖ / ‖ρ_tick‖ and max_i |g_i,tick − (g + Δg)_i| / g_max — or the tick is
    /// too far from the prediction for the prepared model (`None`: nothing changed; solve it
    /// whole). Otherwise the subproblem takes the tick's ρ and g, the gradient
    /// c = 2J_Uᵀρ_tick + (Δc − 2J_UᵀJ_xΔx̂) (the prepared Jacobian, the exact mixed derivative's
    /// curvature part), the prepared W, and its full step goes into `x`. The report's cost is
    /// the model's value at the step.
    ///
    /// [`Self::observe_tick`] must have run first, at the same `x`.
    pub fn feedback(
        &mut self,
        x: &mut DVector<f64>,
        lower: &DVector<f64>,
        upper: &DVector<f64>,
        shift: &Shift,
    ) -> Option<SqpReport> {
        // The prediction's error ρ_tick − (ρ + Δρ), g_tick − (g + Δg).
        let mut residual_error = 0.0;
        for i in 0..self.residual.len() {
            let e = self.trial_residual[i] - self.residual[i] - shift.residual[i];
            residual_error += e * e;
        }
        let scale = self.trial_residual.norm().max(f64::MIN_POSITIVE);
        let limit = self.limit.max.max(f64::MIN_POSITIVE);
        let limited_error = (0..self.limited.len())
            .map(|i| (self.trial_limited[i] - self.limited[i] - shift.limited[i]).abs())
            .fold(0.0, f64::max);
        let error = (residual_error.sqrt() / scale).max(limited_error / limit);
        // `!(a <= b)`: NaN is too far too.
        #[expect(clippy::neg_cmp_op_on_partial_ord, reason = "NaN must compare as too far")]
        if !(error <= self.settings.feedback_tolerance) {
            return None;
        }
        // `gradient` is J_Uᵀρ (half of c): J_Uᵀρ_prep + J_Uᵀ(ρ_tick − ρ_prep − J_xΔx̂) + ½Δc_x,
        // with J_xΔx̂ = Δρ − Δρ_exact; `residual` is the scratch, then the tick's ρ.
        for i in 0..self.residual.len() {
            self.residual[i] = self.trial_residual[i] - (self.residual[i] + shift.residual[i] - shift.exact[i]);
        }
        self.gradient.gemv_tr(1.0, &self.jacobian, &self.residual, 1.0);
        self.gradient.axpy(0.5, &shift.gradient, 1.0);
        self.residual.copy_from(&self.trial_residual);
        self.limited.copy_from(&self.trial_limited);
        for a in 0..x.len() {
            self.subproblem.c[a] = 2.0 * self.gradient[a];
        }
        self.reset_slack();
        self.nu = 0.0;
        let model = match self.solve_model(x, lower, upper, 1.0) {
            Ok(model) => model,
            Err(status) => return Some(SqpReport { status, iterations: 1, cost: f64::NAN, kkt: UNCHECKED }),
        };
        self.move_to_trial(x, lower, upper);
        x.copy_from(&self.trial);
        let finite = model.is_finite() && x.iter().all(|v| v.is_finite());
        let status = if finite { SolveStatus::RealTimeIteration } else { SolveStatus::NumericalError };
        Some(SqpReport { status, iterations: 1, cost: model, kkt: UNCHECKED })
    }
}
