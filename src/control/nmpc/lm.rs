//! Levenberg–Marquardt for box-constrained nonlinear least squares with limited outputs,
//!   min Φ(x) = ‖ρ(x)‖² + Σ_i φ(v_i(x))  subject to  lower ≤ x ≤ upper,
//! v_i = max(0, |g_i(x)| − g_max) the excess of a limited output g_i and φ(v) = ρ₁v + ρ₂v² its
//! exact penalty (or, with hard limits, |g_i| ≤ g_max as a constraint).
//!
//! **Why not a penalty residual.** ρ₁v is not a square, and no least-squares residual gives an
//! exact penalty: √ρ·v is only quadratic (too weak near the limit: the limit is exceeded in
//! proportion to 1/ρ), and √(ρ₁v) has an infinite slope at v = 0. So the Gauss–Newton model
//! keeps the least-squares part quadratic and linearizes g exactly inside the step, as in
//! composite Gauss–Newton (Burke & Ferris 1995) and Fletcher's Sℓ1QP (Fletcher 1987, §14.5):
//! each iteration solves the QP
//!   min_δ ‖ρ + Jδ‖² + μ‖δ‖² + Σ_i φ(dist(g_i + ∇g_iᵀδ, [−g_max, g_max]))
//!   s.t. lower − x ≤ δ ≤ upper − x
//! with the dual active-set solver ([`crate::control::qp::ActiveSetSolver`], soft rows in slack
//! form, warm-started from the previous iteration's working set). The box is part of the QP,
//! so every step is feasible exactly. The step is judged by the gain ratio of the merit Φ,
//!   ϱ = (Φ(x) − Φ(x + δ)) / (Φ(x) − L(δ)),  L(δ) = ‖ρ + Jδ‖² + Σ_i φ(linearized excess)
//! with Nielsen's damping (Madsen, Nielsen & Tingleff 2004, eq. 3.16): on acceptance
//! μ ← μ·max(1/3, 1 − (2ϱ − 1)³), ν ← 2; on rejection μ ← μν, ν ← 2ν; μ₀ = τ·max diag(JᵀJ).
//! Without limited outputs the QP is the projected LM step of the box alone.
//!
//! Stops when the projected gradient of Φ (where Φ is differentiable: no limited output at
//! its limit) is ≤ ε_g·max(1, Φ); when an accepted step reduced Φ, and the model predicted it
//! would, by at most ε_F·Φ (MINPACK's `ftol` test, Moré, Garbow & Hillstrom 1980); when an
//! accepted step is below ε_x(‖x‖ + ε_x); or at the iteration cap. The ε_F test matters here:
//! the tracking problem has large residuals at the optimum (the set-point is metres away), so
//! Gauss–Newton converges only linearly, and the gradient test alone would spend tens of
//! iterations on digits of U that change Φ by less than 1e-10 relative. A hard-limited
//! subproblem without a feasible step ends `infeasible`.

use crate::control::SolveStatus;
use crate::control::qp::{ActiveSetSettings, ActiveSetSolver, DenseQp, SoftPenalty};
use crate::linalg::{cholesky_in_place, cholesky_solve};
use nalgebra::{DMatrix, DVector};

/// A residual function ρ: ℝⁿ → ℝᵐ with its Jacobian, and limited outputs g: ℝⁿ → ℝᵖ.
pub trait LeastSquares {
    /// n, the number of decision variables.
    fn dimension(&self) -> usize;
    /// m, the number of residuals.
    fn residual_count(&self) -> usize;
    /// p, the number of limited outputs (0 by default).
    fn limit_count(&self) -> usize {
        0
    }
    /// ρ(x) into `residual` and g(x) into `limited`: the same bits as
    /// [`Self::residual_and_jacobian`] gives for them (the solver takes either for the other).
    fn residual(&mut self, x: &DVector<f64>, residual: &mut DVector<f64>, limited: &mut DVector<f64>);
    /// ρ(x), J = ∂ρ/∂x, g(x) and G = ∂g/∂x (p×n).
    fn residual_and_jacobian(
        &mut self,
        x: &DVector<f64>,
        residual: &mut DVector<f64>,
        jacobian: &mut DMatrix<f64>,
        limited: &mut DVector<f64>,
        limited_jacobian: &mut DMatrix<f64>,
    );
    /// ρ(x), g(x) and the gradient of the Lagrangian ‖ρ‖² − yᵀg, 2Jᵀρ − Gᵀy with y =
    /// `multipliers`, computed without forming J and G (reverse mode), if the problem can; false
    /// (the default, nothing written) if not, and the caller forms it from
    /// [`Self::residual_and_jacobian`]. Where ρ is not finite the gradient is NaN.
    fn lagrangian_gradient(
        &mut self,
        _x: &DVector<f64>,
        _multipliers: &DVector<f64>,
        _residual: &mut DVector<f64>,
        _limited: &mut DVector<f64>,
        _gradient: &mut DVector<f64>,
    ) -> bool {
        false
    }
    /// S of ∇²L = 2JᵀJ + S (L = ‖ρ‖² − yᵀg, y = `multipliers`): the curvature beyond
    /// Gauss–Newton's, exactly, into `curvature` (n×n, symmetric), with ρ(x) and g(x) into
    /// `residual` and `limited`. False if the problem has no such evaluation (then the
    /// solver differentiates ∇L instead).
    fn lagrangian_curvature(
        &mut self,
        _x: &DVector<f64>,
        _multipliers: &DVector<f64>,
        _residual: &mut DVector<f64>,
        _limited: &mut DVector<f64>,
        _curvature: &mut DMatrix<f64>,
    ) -> bool {
        false
    }
}

/// How the limited outputs enter: |g_i| ≤ `max`, softly (exact penalty) or hard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputLimit {
    /// g_max.
    pub max: f64,
    /// The exact penalty of the excess; `None` for hard limits.
    pub penalty: Option<SoftPenalty>,
    /// The merit's penalty for hard limits (their steps are judged by Φ with this penalty).
    pub merit: SoftPenalty,
}

impl OutputLimit {
    /// The step subproblem's shape for n variables and p limited outputs: n box rows (the
    /// identity) then p output rows, soft with this limit's penalty (hard without one); W, c, the
    /// outputs' rows and every bound are filled per iteration.
    pub(crate) fn subproblem(&self, n: usize, p: usize) -> DenseQp {
        let mut subproblem = DenseQp::zeros(n, n + p);
        for i in 0..n {
            subproblem.e[(i, i)] = 1.0;
        }
        for i in 0..p {
            subproblem.soft[n + i] = self.penalty;
        }
        subproblem
    }

    /// φ of the excess of |g| over the limit, in the merit function.
    pub fn cost(&self, g: f64) -> f64 {
        self.penalty.unwrap_or(self.merit).cost((g.abs() - self.max).max(0.0))
    }
}

/// Stopping rules and damping of [`LevenbergMarquardt`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmSettings {
    /// Iteration cap (each iteration is one QP step and one residual evaluation).
    pub max_iterations: u32,
    /// ε_g of the projected-gradient test.
    pub gradient_tolerance: f64,
    /// ε_F of the relative cost-reduction test.
    pub cost_tolerance: f64,
    /// ε_x of the step test.
    pub step_tolerance: f64,
    /// τ in μ₀ = τ·max diag(JᵀJ).
    pub initial_damping: f64,
}

impl Default for LmSettings {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            gradient_tolerance: 1e-10,
            cost_tolerance: 1e-10,
            step_tolerance: 1e-12,
            initial_damping: 1e-5,
        }
    }
}

/// The outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmReport {
    /// How it ended.
    pub status: SolveStatus,
    /// Iterations used.
    pub iterations: u32,
    /// Φ at the returned point.
    pub cost: f64,
}

/// Workspace of the solver, allocated once for (n, m, p).
#[derive(Debug, Clone)]
pub struct LevenbergMarquardt {
    settings: LmSettings,
    limit: OutputLimit,
    residual: DVector<f64>,
    trial_residual: DVector<f64>,
    jacobian: DMatrix<f64>,
    trial_jacobian: DMatrix<f64>,
    limited: DVector<f64>,
    trial_limited: DVector<f64>,
    limited_jacobian: DMatrix<f64>,
    trial_limited_jacobian: DMatrix<f64>,
    normal: DMatrix<f64>,
    gradient: DVector<f64>,
    step: DVector<f64>,
    trial: DVector<f64>,
    subproblem: DenseQp,
    qp: ActiveSetSolver,
    factor: DMatrix<f64>,
    /// Per variable: held at its upper (`Some(true)`) or lower bound by the last subproblem.
    at_bound: Vec<Option<bool>>,
    /// Stop as solved when a rejected step's predicted decrease is below 16ε·Φ
    /// ([`Self::with_rounding_stop`]).
    rounding_stop: bool,
}

impl LevenbergMarquardt {
    /// A solver for problems with `n` variables, `m` residuals and `p` limited outputs.
    pub fn new(settings: LmSettings, limit: OutputLimit, n: usize, m: usize, p: usize) -> Self {
        // No cold retry: LM is the chapter readings' method, kept bit for bit.
        let qp_settings =
            ActiveSetSettings { tolerance: 1e-12, max_iterations: 200, warm_start: true, cold_retry: false };
        let subproblem = limit.subproblem(n, p);
        Self {
            settings,
            limit,
            residual: DVector::zeros(m),
            trial_residual: DVector::zeros(m),
            jacobian: DMatrix::zeros(m, n),
            trial_jacobian: DMatrix::zeros(m, n),
            limited: DVector::zeros(p),
            trial_limited: DVector::zeros(p),
            limited_jacobian: DMatrix::zeros(p, n),
            trial_limited_jacobian: DMatrix::zeros(p, n),
            normal: DMatrix::zeros(n, n),
            gradient: DVector::zeros(n),
            step: DVector::zeros(n),
            trial: DVector::zeros(n),
            subproblem,
            qp: ActiveSetSolver::new(qp_settings, n, n + p),
            factor: DMatrix::zeros(n, n),
            at_bound: vec![None; n],
            rounding_stop: false,
        }
    }

    /// Also stop (solved) when a rejected step's predicted decrease is below Φ's rounding,
    /// 16ε·Φ: a stationary point at working precision. The pre-stabilized NMPC needs it (its Φ
    /// carries the feedback's rounding; without it 3 of 100 ticks at N = 20, Nu = 1 raised μ
    /// until the subproblem failed, `numerical_error`); the held NMPC keeps the chapter-time
    /// rules, so experiments 1 and 2 stay byte-identical.
    pub fn with_rounding_stop(mut self, on: bool) -> Self {
        self.rounding_stop = on;
        self
    }

    /// The settings.
    pub fn settings(&self) -> &LmSettings {
        &self.settings
    }

    /// Φ = ‖ρ‖² + Σ φ(v_i).
    fn merit(&self, residual: &DVector<f64>, limited: &DVector<f64>) -> f64 {
        residual.norm_squared() + limited.iter().map(|&g| self.limit.cost(g)).sum::<f64>()
    }

    /// Minimizes from `x` (clamped into the box first); the result is left in `x` and lies
    /// in the box exactly.
    pub fn solve(
        &mut self,
        problem: &mut impl LeastSquares,
        x: &mut DVector<f64>,
        lower: &DVector<f64>,
        upper: &DVector<f64>,
    ) -> LmReport {
        let n = x.len();
        for i in 0..n {
            x[i] = x[i].clamp(lower[i], upper[i]);
        }
        self.qp.reset();
        problem.residual_and_jacobian(
            x,
            &mut self.residual,
            &mut self.jacobian,
            &mut self.limited,
            &mut self.limited_jacobian,
        );
        let mut cost = self.merit(&self.residual, &self.limited);
        if !cost.is_finite() {
            return LmReport { status: SolveStatus::NumericalError, iterations: 0, cost };
        }
        self.refresh_normal_equations();
        let max_diag = (0..n).map(|i| self.normal[(i, i)]).fold(0.0, f64::max);
        let mut mu = self.settings.initial_damping * max_diag.max(f64::MIN_POSITIVE);
        let mut nu = 2.0;

        for iteration in 0..self.settings.max_iterations {
            if self.is_stationary(x, lower, upper, cost) {
                return LmReport { status: SolveStatus::Solved, iterations: iteration, cost };
            }
            let model = match self.damped_step(x, lower, upper, mu) {
                Ok(model) => model,
                Err(status) => return LmReport { status, iterations: iteration, cost },
            };
            let predicted = cost - model;
            let (mut step_norm, mut differentiated) = self.take_step(problem, x, lower, upper, cost, predicted);
            let mut trial_cost = self.merit(&self.trial_residual, &self.trial_limited);
            let mut gain = (cost - trial_cost) / predicted;
            if (gain.is_nan() || gain <= 0.0)
                && predicted > 0.0
                && !self.limited.is_empty()
                && self.correct_step(x, lower, upper)
            {
                // A second-order correction (Nocedal & Wright 2006, §18.5 / Fletcher 1987,
                // §14.4): the exact penalty can reject a good step because of the limited
                // outputs' curvature (the Maratos effect); the same subproblem with their
                // linearization re-anchored at the trial point restores them to second order.
                (step_norm, differentiated) = self.take_step(problem, x, lower, upper, cost, predicted);
                trial_cost = self.merit(&self.trial_residual, &self.trial_limited);
                gain = (cost - trial_cost) / predicted;
            }
            if predicted > 0.0 && gain > 0.0 && trial_cost.is_finite() {
                let small_reduction = predicted <= self.settings.cost_tolerance * cost
                    && cost - trial_cost <= self.settings.cost_tolerance * cost;
                let ends = small_reduction || self.is_short(step_norm);
                if !differentiated {
                    if ends {
                        x.copy_from(&self.trial);
                        return LmReport { status: SolveStatus::Solved, iterations: iteration + 1, cost: trial_cost };
                    }
                    // It could have ended the solve and did not: the next iteration needs the
                    // Jacobian there (the residual comes out the same, bit for bit).
                    self.differentiate_trial(problem);
                }
                x.copy_from(&self.trial);
                std::mem::swap(&mut self.residual, &mut self.trial_residual);
                std::mem::swap(&mut self.jacobian, &mut self.trial_jacobian);
                std::mem::swap(&mut self.limited, &mut self.trial_limited);
                std::mem::swap(&mut self.limited_jacobian, &mut self.trial_limited_jacobian);
                cost = trial_cost;
                self.refresh_normal_equations();
                mu *= (1.0 - (2.0 * gain - 1.0).powi(3)).max(1.0 / 3.0);
                nu = 2.0;
                if ends {
                    return LmReport { status: SolveStatus::Solved, iterations: iteration + 1, cost };
                }
            } else {
                if self.rounding_stop && predicted.abs() <= 16.0 * f64::EPSILON * cost {
                    // The model's decrease is below Φ's own rounding (exactly zero included:
                    // the subproblem minimizes the model, so it cannot be negative beyond
                    // rounding): no step can be judged any more, so this is a stationary point
                    // at working precision (without this, μ grows until the subproblem breaks
                    // down — seen with a zero decrease at N = 50, Nu = 1, τ = 1e-6).
                    return LmReport { status: SolveStatus::Solved, iterations: iteration + 1, cost };
                }
                mu *= nu;
                nu *= 2.0;
                if !mu.is_finite() {
                    // No step of any length decreases Φ at working precision: a stationary point.
                    return LmReport { status: SolveStatus::Solved, iterations: iteration + 1, cost };
                }
            }
        }
        let status =
            if self.is_stationary(x, lower, upper, cost) { SolveStatus::Solved } else { SolveStatus::MaxIterations };
        LmReport { status, iterations: self.settings.max_iterations, cost }
    }

    /// JᵀJ and Jᵀρ. JᵀJ is symmetric: its upper triangle's column dot products are mirrored,
    /// each the same nalgebra dot `tr_mul_to` would take for that entry (so the same bits),
    /// in a little over half its work.
    fn refresh_normal_equations(&mut self) {
        let n = self.jacobian.ncols();
        for a in 0..n {
            for b in a..n {
                let v = self.jacobian.column(a).dot(&self.jacobian.column(b));
                self.normal[(a, b)] = v;
                self.normal[(b, a)] = v;
            }
        }
        self.gradient.gemv_tr(1.0, &self.jacobian, &self.residual, 0.0);
    }

    /// Moves to the trial point x + δ (δ in `step`; an active box row exactly on its bound) and
    /// evaluates it with its Jacobian (most trials are accepted, and then it is the next one) —
    /// or, when accepting it could end the solve (a predicted decrease `predicted` within the
    /// cost tolerance of Φ = `cost`, or a short step), with its residuals only: the last
    /// accepted trial's Jacobian would never be used, and it is most of an evaluation's cost.
    /// Returns ‖δ‖ as taken and whether the Jacobian was evaluated.
    fn take_step(
        &mut self,
        problem: &mut impl LeastSquares,
        x: &DVector<f64>,
        lower: &DVector<f64>,
        upper: &DVector<f64>,
        cost: f64,
        predicted: f64,
    ) -> (f64, bool) {
        for i in 0..x.len() {
            self.trial[i] = match self.at_bound[i] {
                // An active box row of the subproblem: exactly on the bound, not one rounding off.
                Some(true) => upper[i],
                Some(false) => lower[i],
                None => (x[i] + self.step[i]).clamp(lower[i], upper[i]),
            };
            self.step[i] = self.trial[i] - x[i];
        }
        let step_norm = self.step.norm();
        let could_end = predicted <= self.settings.cost_tolerance * cost || self.is_short(step_norm);
        if could_end {
            problem.residual(&self.trial, &mut self.trial_residual, &mut self.trial_limited);
        } else {
            self.differentiate_trial(problem);
        }
        (step_norm, !could_end)
    }

    /// The trial point's residuals and Jacobians.
    fn differentiate_trial(&mut self, problem: &mut impl LeastSquares) {
        problem.residual_and_jacobian(
            &self.trial,
            &mut self.trial_residual,
            &mut self.trial_jacobian,
            &mut self.trial_limited,
            &mut self.trial_limited_jacobian,
        );
    }

    /// The step-length stop: ‖δ‖ ≤ tol·(‖x + δ‖ + tol), with x + δ the trial point.
    fn is_short(&self, step_norm: f64) -> bool {
        let tolerance = self.settings.step_tolerance;
        step_norm <= tolerance * (self.trial.norm() + tolerance)
    }

    /// The second-order correction of the last step δ: the subproblem again, with each limited
    /// output's linearization g(x) + ∇g(x)d replaced by g(x + δ) + ∇g(x)(d − δ). True if it
    /// solved (the new step in `step`).
    fn correct_step(&mut self, x: &DVector<f64>, lower: &DVector<f64>, upper: &DVector<f64>) -> bool {
        let n = x.len();
        let qp = &mut self.subproblem;
        for k in 0..self.limited.len() {
            let along = (0..n).map(|c| self.limited_jacobian[(k, c)] * self.step[c]).sum::<f64>();
            let anchored = self.trial_limited[k] - along;
            qp.lower[n + k] = -self.limit.max - anchored;
            qp.upper[n + k] = self.limit.max - anchored;
        }
        for i in 0..n {
            qp.lower[i] = lower[i] - x[i];
            qp.upper[i] = upper[i] - x[i];
        }
        let report = self.qp.solve(&self.subproblem);
        if report.status != SolveStatus::Solved || !self.qp.solution().iter().all(|v| v.is_finite()) {
            return false;
        }
        self.step.copy_from(self.qp.solution());
        for (i, bound) in self.at_bound.iter_mut().enumerate() {
            let u = self.qp.multipliers()[i];
            *bound = (u != 0.0).then_some(u < 0.0);
        }
        true
    }

    /// The projected-gradient test, where Φ is differentiable (no output at its limit).
    fn is_stationary(&self, x: &DVector<f64>, lower: &DVector<f64>, upper: &DVector<f64>, cost: f64) -> bool {
        let max = self.limit.max;
        let kink = self.limited.iter().any(|g| (g.abs() - max).abs() <= 1e-12 * max.max(1.0));
        if kink {
            return false;
        }
        let penalty = self.limit.penalty.unwrap_or(self.limit.merit);
        (0..x.len()).all(|i| {
            // ∇Φ = 2Jᵀρ + Σ_{v_k > 0} φ'(v_k) sign(g_k) ∇g_k.
            let mut d = 2.0 * self.gradient[i];
            for (k, &g) in self.limited.iter().enumerate() {
                let excess = g.abs() - max;
                if excess > 0.0 {
                    d += (penalty.l1 + 2.0 * penalty.quadratic * excess) * g.signum() * self.limited_jacobian[(k, i)];
                }
            }
            (x[i] - (x[i] - d).clamp(lower[i], upper[i])).abs() <= self.settings.gradient_tolerance * cost.max(1.0)
        })
    }

    /// Solves the damped subproblem into `step`; returns the model value L(δ).
    fn damped_step(
        &mut self,
        x: &DVector<f64>,
        lower: &DVector<f64>,
        upper: &DVector<f64>,
        mu: f64,
    ) -> Result<f64, SolveStatus> {
        let n = x.len();
        let p = self.limited.len();
        let qp = &mut self.subproblem;
        // ‖ρ + Jδ‖² + μ‖δ‖² = ½δᵀ[2(JᵀJ + μI)]δ + (2Jᵀρ)ᵀδ + ‖ρ‖².
        for r in 0..n {
            for c in 0..n {
                qp.w[(r, c)] = 2.0 * self.normal[(r, c)] + if r == c { 2.0 * mu } else { 0.0 };
            }
            qp.c[r] = 2.0 * self.gradient[r];
            qp.lower[r] = lower[r] - x[r];
            qp.upper[r] = upper[r] - x[r];
        }
        for k in 0..p {
            for c in 0..n {
                qp.e[(n + k, c)] = self.limited_jacobian[(k, c)];
            }
            qp.lower[n + k] = -self.limit.max - self.limited[k];
            qp.upper[n + k] = self.limit.max - self.limited[k];
        }
        self.at_bound.fill(None);
        if !self.unconstrained_step(x, lower, upper) {
            let report = self.qp.solve(&self.subproblem);
            match report.status {
                SolveStatus::Solved => {}
                SolveStatus::Infeasible => return Err(SolveStatus::Infeasible),
                SolveStatus::MaxIterations => return Err(SolveStatus::MaxIterations),
                _ => return Err(SolveStatus::NumericalError),
            }
            self.step.copy_from(self.qp.solution());
            for (i, bound) in self.at_bound.iter_mut().enumerate() {
                let u = self.qp.multipliers()[i];
                *bound = (u != 0.0).then_some(u < 0.0);
            }
        }
        if !self.step.iter().all(|s| s.is_finite()) {
            return Err(SolveStatus::NumericalError);
        }
        // L(δ) = ‖ρ‖² + 2gᵀδ + δᵀJᵀJδ + Σ φ(linearized excess).
        let mut model = self.residual.norm_squared()
            + 2.0 * self.gradient.dot(&self.step)
            + quadratic_form(&self.normal, &self.step);
        for k in 0..p {
            let g = self.limited[k] + (0..n).map(|c| self.limited_jacobian[(k, c)] * self.step[c]).sum::<f64>();
            model += self.limit.cost(g);
        }
        Ok(model)
    }
}

impl LevenbergMarquardt {
    /// The subproblem's solution when no row of it is active: the damped Gauss–Newton step
    /// (JᵀJ + μI)δ = −Jᵀρ (in `step`, from the subproblem's W and c), if it stays strictly
    /// inside the box and keeps every linearized limited output strictly inside its limit
    /// while none is exceeded now. Then it is the QP's unique solution, and the QP need not run.
    fn unconstrained_step(&mut self, x: &DVector<f64>, lower: &DVector<f64>, upper: &DVector<f64>) -> bool {
        let max = self.limit.max;
        if self.limited.iter().any(|g| g.abs() >= max) {
            return false;
        }
        let qp = &self.subproblem;
        let n = x.len();
        self.factor.copy_from(&qp.w);
        if !cholesky_in_place(&mut self.factor) {
            return false;
        }
        for i in 0..n {
            self.step[i] = -qp.c[i];
        }
        cholesky_solve(&self.factor, &mut self.step);
        let inside = (0..n).all(|i| {
            let y = x[i] + self.step[i];
            y > lower[i] && y < upper[i]
        });
        inside
            && (0..self.limited.len()).all(|k| {
                let g = self.limited[k] + (0..n).map(|c| self.limited_jacobian[(k, c)] * self.step[c]).sum::<f64>();
                g.abs() < max
            })
    }
}

/// δᵀ A δ without temporaries.
fn quadratic_form(a: &DMatrix<f64>, d: &DVector<f64>) -> f64 {
    let mut sum = 0.0;
    for c in 0..d.len() {
        let mut col = 0.0;
        for r in 0..d.len() {
            col += a[(r, c)] * d[r];
        }
        sum += col * d[c];
    }
    sum
}

/// The unit tests, and their test problem (shared with [`super::sqp`]'s).
#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::control::qp::SoftPenalty;

    /// Rosenbrock as least squares, ρ = (10(x₂ − x₁²), 1 − x₁), with the limited output
    /// g = x₂.
    pub struct Rosenbrock;
    impl LeastSquares for Rosenbrock {
        fn dimension(&self) -> usize {
            2
        }
        fn residual_count(&self) -> usize {
            2
        }
        fn limit_count(&self) -> usize {
            1
        }
        fn residual(&mut self, x: &DVector<f64>, r: &mut DVector<f64>, g: &mut DVector<f64>) {
            r[0] = 10.0 * (x[1] - x[0] * x[0]);
            r[1] = 1.0 - x[0];
            g[0] = x[1];
        }
        fn residual_and_jacobian(
            &mut self,
            x: &DVector<f64>,
            r: &mut DVector<f64>,
            j: &mut DMatrix<f64>,
            g: &mut DVector<f64>,
            gj: &mut DMatrix<f64>,
        ) {
            self.residual(x, r, g);
            j[(0, 0)] = -20.0 * x[0];
            j[(0, 1)] = 10.0;
            j[(1, 0)] = -1.0;
            j[(1, 1)] = 0.0;
            gj[(0, 0)] = 0.0;
            gj[(0, 1)] = 1.0;
        }
    }

    pub fn limit(max: f64, l1: f64) -> OutputLimit {
        let penalty = SoftPenalty { l1, quadratic: 1.0 };
        OutputLimit { max, penalty: Some(penalty), merit: penalty }
    }

    #[test]
    fn finds_the_unconstrained_rosenbrock_minimum() {
        let mut lm = LevenbergMarquardt::new(
            LmSettings { max_iterations: 200, ..LmSettings::default() },
            limit(10.0, 1.0),
            2,
            2,
            1,
        );
        let mut x = DVector::from_vec(vec![-1.2, 1.0]);
        let inf = DVector::from_element(2, f64::INFINITY);
        let report = lm.solve(&mut Rosenbrock, &mut x, &(-&inf), &inf);
        assert_eq!(report.status, SolveStatus::Solved);
        assert!((x[0] - 1.0).abs() < 1e-8 && (x[1] - 1.0).abs() < 1e-8, "{x}");
    }

    #[test]
    fn bounded_rosenbrock_stops_on_the_bound() {
        // With x₁ ≤ 0.5 the minimum is on the bound, x = (0.5, 0.25): F = 0.25.
        let mut lm = LevenbergMarquardt::new(
            LmSettings { max_iterations: 200, ..LmSettings::default() },
            limit(10.0, 1.0),
            2,
            2,
            1,
        );
        let mut x = DVector::from_vec(vec![-1.2, 1.0]);
        let lower = DVector::from_vec(vec![-2.0, -2.0]);
        let upper = DVector::from_vec(vec![0.5, 2.0]);
        let report = lm.solve(&mut Rosenbrock, &mut x, &lower, &upper);
        assert_eq!(report.status, SolveStatus::Solved);
        assert_eq!(x[0], 0.5, "the bound must hold exactly");
        // The cost test stops once F improves by < 1e-10·F: F − F* = 100(x₂ − ¼)² ≤ 2.5e-11
        // allows |x₂ − ¼| ≤ 5e-7.
        assert!((report.cost - 0.25).abs() < 1e-10, "{}", report.cost);
        assert!((x[1] - 0.25).abs() < 1e-6, "{x}");
    }

    #[test]
    fn an_exact_penalty_holds_the_output_limit_and_a_weak_one_does_not() {
        // |x₂| ≤ 0.5 on Rosenbrock: the constrained minimum lies on x₂ = 0.5 with
        // x₁ = argmin 100(0.5 − x₁²)² + (1 − x₁)² ≈ 0.7057 (x₁ > 0), where the multiplier of the
        // limit is 200(0.5 − x₁²) ≈ 0.40. ρ₁ = 10 holds it exactly; ρ₁ = 0.01 does not.
        let inf = DVector::from_element(2, f64::INFINITY);
        let settings = LmSettings { max_iterations: 500, ..LmSettings::default() };
        let mut exact = LevenbergMarquardt::new(settings, limit(0.5, 10.0), 2, 2, 1);
        let mut x = DVector::from_vec(vec![-1.2, 1.0]);
        let report = exact.solve(&mut Rosenbrock, &mut x, &(-&inf), &inf);
        assert_eq!(report.status, SolveStatus::Solved, "{report:?}");
        assert!(x[1] <= 0.5 + 1e-9 && (x[1] - 0.5).abs() < 1e-7, "{x}");
        let mut weak = LevenbergMarquardt::new(settings, limit(0.5, 0.01), 2, 2, 1);
        let mut y = DVector::from_vec(vec![-1.2, 1.0]);
        weak.solve(&mut Rosenbrock, &mut y, &(-&inf), &inf);
        assert!(y[1] > 0.5 + 1e-3, "a weight below the multiplier lets the limit go: {y}");
    }
}
