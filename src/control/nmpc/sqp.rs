//! Sequential quadratic programming (exact Newton or Gauss–Newton Hessian, [`Hessian`]) for
//! box-constrained nonlinear least squares with limited outputs — the same problem
//! [`super::lm`] solves,
//!   min Φ(x) = ‖ρ(x)‖² + Σ_i φ(v_i(x))  subject to  lower ≤ x ≤ upper,
//! v_i = max(0, |g_i(x)| − g_max) and φ(v) = ρ₁v + ρ₂v² the exact penalty of the excess (hard
//! limits |g_i| ≤ g_max are rows of the subproblem instead, judged by the merit with the
//! `merit` weights).
//!
//! **Subproblem** (generalized Gauss–Newton, Bock 1983; Sℓ1QP, Fletcher 1987 §14.5; with the
//! Newton Hessian W = ∇²L in place of 2JᵀJ): at x,
//!   min_δ ½δᵀ(2JᵀJ)δ + (2Jᵀρ)ᵀδ + Σ_i φ(dist(g_i + ∇g_iᵀδ, [−g_max, g_max]))
//!   s.t. lower − x ≤ δ ≤ upper − x,
//! solved exactly by the dense dual active-set solver ([`crate::control::qp::ActiveSetSolver`]):
//! the box as bounds, each limited output as a soft row (its slack eliminated inside the
//! solver, exactly the slack form s_i ≥ 0, |g_i + ∇g_iᵀδ| ≤ g_max + s_i with cost ρ₁s_i + ρ₂s_i²),
//! warm-started from the previous iteration's working set. JᵀJ is positive definite for the
//! tracking problem (its Δu rows √R(u_j − u_{j−1}) have full column rank), so the subproblem is
//! strictly convex and its solution unique. Unlike LM there is no damping μ‖δ‖²: the step is
//! the full Gauss–Newton–SQP step, and globalization is by line search.
//!
//! **Globalization: a trust region on an ℓ1 merit of the slack form** (Fletcher's Sℓ1QP,
//! Fletcher 1987 §14.5; Nocedal & Wright 2006 §18.5). The exact penalty is the slack form
//! min ‖ρ‖² + Σ φ(s_i) s.t. |g_i| ≤ g_max + s_i, s ≥ 0, and the subproblem's implicit slacks are its
//! step in s. Steps are judged by the merit M(x, s) = ‖ρ‖² + Σ φ(s_i) + ν Σ max(0, |g_i| − g_max − s_i)
//! with ν > ‖y‖∞ over the outputs' multipliers (Nocedal & Wright eq. 18.36; ν never decreases in a
//! solve): the subproblem's step is then a descent direction of M (their Theorem 18.2), and the
//! merit charges the outputs' linearization error at the multipliers' price rather than at ρ₁
//! (1e7 by default) — with Φ itself as the merit, a far set-point's first tick accepted steps of
//! α ≤ 1/64 and gained 0.3 % of Φ per iteration. The step is taken when
//! ϱ = (M(x, s) − M(x + δ, s⁺)) / (M(x, s) − L(δ)) ≥ η; the radius Δ of the trust region
//! |δ_j| ≤ Δ·(upper_j − lower_j) (Δ = 1: the box alone) is quartered to the rejected step's size and
//! doubled after a good step it bounded; a trust region recomputes the step for the smaller
//! region instead of shortening a direction the model got wrong far out. When the full step is
//! rejected, a second-order correction (Nocedal & Wright §18.5) re-anchors the outputs'
//! linearization at the trial point first (the Maratos effect). Below Φ's rounding
//! (Δ-prediction ≤ 16ε·M) the ratio says nothing: up to three such steps are taken unchecked and
//! the residual test decides.
//!
//! **Nonmonotone steps.** M(x, s) charges an output's excess beyond its slack at ν, which may be
//! below ρ₁, so an accepted step can raise Φ itself (the far first tick at Nu = 3 with
//! r_max = 0.05 rad/s: 7.9e6 → 1.4e7 at the second accepted point). Forcing each row's weight up
//! to φ's slope made Φ monotone but measurably worse: on that loop (N9/Nu3, 3×, seed 1, 100
//! ticks) 31 ticks ended `max_iterations` instead of 3, and 83 instead of 75 of the IPOPT
//! reference's 222 ticks ended worse than 1e-6. So the steps stay nonmonotone in Φ and the
//! solver keeps the cheapest point it accepted (the watchdog idea: Chamberlain, Powell,
//! Lemaréchal & Pedersen, "The watchdog technique for forcing convergence in algorithms for
//! constrained optimization", Math. Prog. Study 16, 1982): a solve that ends uncertified returns
//! that point, never one costlier than its start.
//!
//! **KKT residual and `solved`.** At an iterate x the subproblem gives the step δ and its
//! multipliers y (the network's convention: Wδ + c = Eᵀy, E the box rows then the output rows).
//! x is a KKT point of the nonsmooth problem exactly when δ = 0 solves its subproblem (the
//! Gauss–Newton Hessian does not enter the optimality conditions at δ = 0), so the residual is
//! measured by how far the subproblem moves x and how much its multipliers would have to
//! change, each scaled to be dimensionless:
//! - stationarity r_s = max_j |(2Jᵀρ − Eᵀy)_j|·(upper_j − lower_j) / max(1, Φ(x)): the gradient of
//!   the Lagrangian at x with the subproblem's multipliers (= −Wδ), as the relative change of Φ
//!   that moving each variable across its range at that slope would make;
//! - complementarity r_c = max_i |y_i|·|(Eδ)_i| / max(1, Φ(x)) (an active row's value at x differs
//!   from the value it is held at by |(Eδ)_i|; times its multiplier, in units of Φ);
//! - primal r_p = max_j |δ_j| / (upper_j − lower_j) (box rows hold exactly at every iterate; this
//!   is the next step relative to each variable's range), and for hard limits the largest
//!   violation max(0, |g_i| − g_max)/g_max.
//!
//! `solved` means max(r_s, r_c, r_p) ≤ ε_KKT; the solver stops there (before taking the step),
//! so the returned point is the certified one. The residual of the returned point is in the
//! report.
//!
//! **Real-time iteration** (Diehl, Bock & Schlöder 2005; acados' `SQP_RTI`): with
//! `max_iterations = 1` one subproblem is solved and its full step taken (no line search, no
//! certificate). Its report then says `real_time_iteration` (applied, not certified) unless the
//! starting point was already certified: the point returned was not checked.

mod rti;

use crate::control::SolveStatus;
use crate::control::nmpc::lm::{LeastSquares, OutputLimit};
use crate::control::qp::{ActiveSetSettings, ActiveSetSolver, DenseQp};
use nalgebra::{DMatrix, DVector};

/// Stopping rules and line search of [`Sqp`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SqpSettings {
    /// Iteration cap: subproblems solved (each with one Jacobian and a line search). 1 is the
    /// real-time iteration.
    pub max_iterations: u32,
    /// ε_KKT: `solved` when the scaled KKT residual (module docs) is at most this.
    pub kkt_tolerance: f64,
    /// η: a step is taken when the merit falls by at least η times the model's prediction,
    /// in (0, 1).
    pub accept_ratio: f64,
    /// The subproblem's Hessian.
    pub hessian: Hessian,
    /// The split real-time iteration's and the advanced step's gate: the feedback phase runs
    /// only where the prepared model predicts the tick's residuals within this relative error
    /// (`rti` module docs), else the tick is solved whole. > 0.
    pub feedback_tolerance: f64,
}

/// The Hessian W of the SQP subproblem (`nmpc.hessian`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Hessian {
    /// W = 2JᵀJ: no second derivatives, positive definite, but it drops Σρ_i∇²ρ_i and the
    /// outputs' curvature, so far from the set-point (large residuals) SQP converges only
    /// linearly (measured: a factor ≈ 0.64 per iteration at the chapter's first tick).
    GaussNewton,
    /// W = ∇²L, the Lagrangian's Hessian with the last subproblem's multipliers: exactly where
    /// the problem has its curvature ([`LeastSquares::lagrangian_curvature`]; the tracking
    /// problem's second-order adjoint, one rollout with tangents and one sweep per iteration),
    /// else by forward differences of its analytic gradient 2Jᵀρ − Gᵀy (n extra Jacobians per
    /// iteration; Nocedal & Wright 2006, §8.1); made positive definite by adding τI
    /// (Nocedal & Wright, Algorithm 3.3): superlinear convergence near a solution.
    #[default]
    Newton,
}

impl Default for SqpSettings {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            kkt_tolerance: 1e-8,
            accept_ratio: 1e-4,
            hessian: Hessian::Newton,
            feedback_tolerance: 0.05,
        }
    }
}

/// The scaled KKT residual of an iterate (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KktResidual {
    /// r_s, stationarity of the Lagrangian.
    pub stationarity: f64,
    /// r_c, complementarity of the active rows.
    pub complementarity: f64,
    /// r_p, the step relative to the variables' ranges and the hard limits' violation.
    pub primal: f64,
}

impl KktResidual {
    /// max(r_s, r_c, r_p); NaN propagates as +∞ (never "solved").
    pub fn max(&self) -> f64 {
        let parts = [self.stationarity, self.complementarity, self.primal];
        if parts.iter().any(|v| v.is_nan()) { f64::INFINITY } else { parts.into_iter().fold(0.0, f64::max) }
    }
}

/// The residual of a point not checked: +∞, never `solved`.
const UNCHECKED: KktResidual = KktResidual { stationarity: f64::INFINITY, complementarity: 0.0, primal: 0.0 };

/// The outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SqpReport {
    /// How it ended: `solved` only with the KKT residual within tolerance.
    pub status: SolveStatus,
    /// Subproblems solved.
    pub iterations: u32,
    /// Φ at the returned point.
    pub cost: f64,
    /// The KKT residual of the returned point (of the last point checked; +∞ if none was).
    pub kkt: KktResidual,
}

/// Workspace of the solver, allocated once for (n, m, p).
#[derive(Debug, Clone)]
pub struct Sqp {
    settings: SqpSettings,
    limit: OutputLimit,
    residual: DVector<f64>,
    trial_residual: DVector<f64>,
    jacobian: DMatrix<f64>,
    limited: DVector<f64>,
    trial_limited: DVector<f64>,
    limited_jacobian: DMatrix<f64>,
    gradient: DVector<f64>,
    step: DVector<f64>,
    trial: DVector<f64>,
    /// Eδ of the subproblem's rows (box rows, then the outputs' rows).
    moved: DVector<f64>,
    subproblem: DenseQp,
    qp: ActiveSetSolver,
    /// Per variable: held at its upper (`Some(true)`) or lower bound by the last subproblem.
    at_bound: Vec<Option<bool>>,
    /// The step, its bounds and slacks kept while a second-order correction is tried.
    saved_step: DVector<f64>,
    saved_slack: DVector<f64>,
    saved_bounds: Vec<Option<bool>>,
    /// Wδ.
    along: DVector<f64>,
    /// The slacks s of the outputs at the iterate and at the trial (the subproblem's excesses),
    /// and ν, the merit's weight of the outputs' violation beyond s.
    slack: DVector<f64>,
    trial_slack: DVector<f64>,
    nu: f64,
    /// The perturbed point's Jacobians and the Lagrangian's gradient (Newton Hessian), the
    /// outputs' multipliers of the last subproblem, and a Cholesky workspace.
    trial_jacobian: DMatrix<f64>,
    trial_limited_jacobian: DMatrix<f64>,
    lagrangian_gradient: DVector<f64>,
    perturbed_gradient: DVector<f64>,
    output_multipliers: DVector<f64>,
    factor: DMatrix<f64>,
    /// The cheapest point accepted so far in a solve and its Φ: returned when the solve ends
    /// uncertified (module docs, "Nonmonotone steps").
    best: DVector<f64>,
    best_cost: f64,
}

impl Sqp {
    /// A solver for problems with `n` variables, `m` residuals and `p` limited outputs.
    pub fn new(settings: SqpSettings, limit: OutputLimit, n: usize, m: usize, p: usize) -> Self {
        // The subproblem is solved to 1e-12: its residual must sit well below ε_KKT = 1e-8.
        let qp_settings =
            ActiveSetSettings { tolerance: 1e-12, max_iterations: 500, warm_start: true, cold_retry: true };
        let subproblem = limit.subproblem(n, p);
        Self {
            settings,
            limit,
            residual: DVector::zeros(m),
            trial_residual: DVector::zeros(m),
            jacobian: DMatrix::zeros(m, n),
            limited: DVector::zeros(p),
            trial_limited: DVector::zeros(p),
            limited_jacobian: DMatrix::zeros(p, n),
            gradient: DVector::zeros(n),
            step: DVector::zeros(n),
            trial: DVector::zeros(n),
            moved: DVector::zeros(n + p),
            subproblem,
            qp: ActiveSetSolver::new(qp_settings, n, n + p),
            at_bound: vec![None; n],
            saved_step: DVector::zeros(n),
            saved_slack: DVector::zeros(p),
            saved_bounds: vec![None; n],
            along: DVector::zeros(n),
            slack: DVector::zeros(p),
            trial_slack: DVector::zeros(p),
            nu: 0.0,
            trial_jacobian: DMatrix::zeros(m, n),
            trial_limited_jacobian: DMatrix::zeros(p, n),
            lagrangian_gradient: DVector::zeros(n),
            perturbed_gradient: DVector::zeros(n),
            output_multipliers: DVector::zeros(p),
            factor: DMatrix::zeros(n, n),
            best: DVector::zeros(n),
            best_cost: f64::INFINITY,
        }
    }

    /// The settings.
    pub fn settings(&self) -> &SqpSettings {
        &self.settings
    }

    /// The last subproblem: its W, c, rows and bounds (for cross-checks).
    pub fn subproblem(&self) -> &DenseQp {
        &self.subproblem
    }

    /// Φ = ‖ρ‖² + Σ φ(v_i).
    fn merit(&self, residual: &DVector<f64>, limited: &DVector<f64>) -> f64 {
        residual.norm_squared() + limited.iter().map(|&g| self.limit.cost(g)).sum::<f64>()
    }

    /// Φ at `x` (a residual evaluation; for comparing starting points).
    pub fn cost_at(&mut self, problem: &mut impl LeastSquares, x: &DVector<f64>) -> f64 {
        problem.residual(x, &mut self.trial_residual, &mut self.trial_limited);
        self.merit(&self.trial_residual, &self.trial_limited)
    }

    /// Φ at `trial`.
    fn trial_cost(&mut self, problem: &mut impl LeastSquares) -> f64 {
        problem.residual(&self.trial, &mut self.trial_residual, &mut self.trial_limited);
        self.merit(&self.trial_residual, &self.trial_limited)
    }

    /// The step's merit M(x, s) = ‖ρ‖² + Σ φ(s_i) + ν Σ max(0, |g_i| − g_max − s_i) of the slack
    /// form (module docs); φ ≡ 0 and s ≡ 0 for hard limits.
    fn slack_merit(&self, residual: &DVector<f64>, limited: &DVector<f64>, slack: &DVector<f64>) -> f64 {
        let max = self.limit.max;
        let mut m = residual.norm_squared();
        for (k, &g) in limited.iter().enumerate() {
            let s = slack[k];
            if let Some(p) = self.limit.penalty {
                m += p.cost(s);
            }
            m += self.nu * (g.abs() - max - s).max(0.0);
        }
        m
    }

    /// s = max(0, |g| − g_max) at the current point (then M = Φ; zero for hard limits).
    fn reset_slack(&mut self) {
        let max = self.limit.max;
        let soft = self.limit.penalty.is_some();
        for k in 0..self.limited.len() {
            self.slack[k] = if soft { (self.limited[k].abs() - max).max(0.0) } else { 0.0 };
        }
    }

    /// Minimizes from `x` (clamped into the box first); the result is left in `x` and lies in
    /// the box exactly. A certified (`solved`) point is returned as found; otherwise (except
    /// the real-time iteration's one full step) the cheapest point the solve accepted, so the
    /// returned Φ is never above the start's.
    pub fn solve(
        &mut self,
        problem: &mut impl LeastSquares,
        x: &mut DVector<f64>,
        lower: &DVector<f64>,
        upper: &DVector<f64>,
    ) -> SqpReport {
        for i in 0..x.len() {
            x[i] = x[i].clamp(lower[i], upper[i]);
        }
        self.best_cost = f64::INFINITY;
        let mut report = self.iterate(problem, x, lower, upper);
        let keeps_its_point = matches!(report.status, SolveStatus::Solved | SolveStatus::RealTimeIteration);
        // `!(a <= b)`: a NaN cost is replaced too.
        #[expect(clippy::neg_cmp_op_on_partial_ord, reason = "NaN must compare as worse")]
        let worse = !(report.cost <= self.best_cost);
        if !keeps_its_point && self.best_cost.is_finite() && worse {
            x.copy_from(&self.best);
            report.cost = self.best_cost;
            report.kkt = UNCHECKED;
        }
        report
    }

    /// Keeps `best` the cheapest accepted point.
    fn remember(&mut self, x: &DVector<f64>, cost: f64) {
        if cost < self.best_cost {
            self.best_cost = cost;
            self.best.copy_from(x);
        }
    }

    /// The SQP iterations from the clamped `x` (see `solve`).
    fn iterate(
        &mut self,
        problem: &mut impl LeastSquares,
        x: &mut DVector<f64>,
        lower: &DVector<f64>,
        upper: &DVector<f64>,
    ) -> SqpReport {
        self.qp.reset();
        self.output_multipliers.fill(0.0);
        let unchecked = UNCHECKED;
        let mut kkt = unchecked;
        let mut radius = 1.0;
        if let Err(status) = self.build_model(problem, x) {
            return SqpReport { status, iterations: 0, cost: f64::NAN, kkt };
        }
        let mut cost = self.merit(&self.residual, &self.limited);
        self.remember(x, cost);
        self.reset_slack();
        self.nu = 0.0;
        let mut noise_steps = 0;
        for iteration in 0..self.settings.max_iterations {
            let model = match self.solve_model(x, lower, upper, radius) {
                Ok(model) => model,
                Err(status) => return SqpReport { status, iterations: iteration, cost, kkt },
            };
            let bounded = self.trust_region_binds(lower, upper, x, radius);
            if !bounded {
                kkt = self.kkt_residual(x, lower, upper, cost);
                if kkt.max() <= self.settings.kkt_tolerance {
                    return SqpReport { status: SolveStatus::Solved, iterations: iteration + 1, cost, kkt };
                }
            }
            let merit = self.slack_merit(&self.residual, &self.limited, &self.slack);
            let predicted = (merit - model).max(0.0);
            if self.settings.max_iterations == 1 {
                // The real-time iteration: the full step, unchecked.
                self.move_to_trial(x, lower, upper);
                x.copy_from(&self.trial);
                let cost = self.trial_cost(problem);
                let status =
                    if cost.is_finite() { SolveStatus::RealTimeIteration } else { SolveStatus::NumericalError };
                return SqpReport { status, iterations: 1, cost, kkt };
            }
            // Below Φ's rounding the ratio says nothing: such a step (Newton's, near a
            // solution, of ~1e-12 of the range) is taken while M stays finite, at most three
            // in a row; the next residual check decides.
            let rounding = 16.0 * f64::EPSILON * merit.abs();
            let (trial_merit, ratio) = self.judge_step(problem, x, lower, upper, merit, predicted.max(rounding));
            let accepted = if predicted <= rounding {
                noise_steps += 1;
                trial_merit.is_finite() && noise_steps <= 3
            } else {
                noise_steps = 0;
                ratio >= self.settings.accept_ratio
            };
            if predicted <= rounding && !accepted {
                return SqpReport { status: SolveStatus::MaxIterations, iterations: iteration + 1, cost, kkt };
            }
            let step = self.relative_step(lower, upper);
            if accepted {
                x.copy_from(&self.trial);
                self.slack.copy_from(&self.trial_slack);
                if ratio > 0.75 && bounded {
                    radius = (2.0 * radius).min(1.0);
                }
                if let Err(status) = self.build_model(problem, x) {
                    return SqpReport { status, iterations: iteration + 1, cost, kkt: unchecked };
                }
                cost = self.merit(&self.residual, &self.limited);
                self.remember(x, cost);
                kkt = unchecked;
            } else {
                radius = 0.25 * step;
                if radius < 1e-15 {
                    return SqpReport { status: SolveStatus::MaxIterations, iterations: iteration + 1, cost, kkt };
                }
            }
        }
        SqpReport { status: SolveStatus::MaxIterations, iterations: self.settings.max_iterations, cost, kkt }
    }

    /// ρ, J, g, G, the gradient and W at x (the subproblem's data that do not depend on the
    /// trust region).
    fn build_model(&mut self, problem: &mut impl LeastSquares, x: &DVector<f64>) -> Result<(), SolveStatus> {
        self.linearize(problem, x);
        let finite = |m: &DMatrix<f64>| m.iter().all(|v| v.is_finite());
        if !self.merit(&self.residual, &self.limited).is_finite()
            || !finite(&self.jacobian)
            || !finite(&self.limited_jacobian)
        {
            return Err(SolveStatus::NumericalError);
        }
        let n = x.len();
        let qp = &mut self.subproblem;
        // ‖ρ + Jδ‖² = ½δᵀ(2JᵀJ)δ + (2Jᵀρ)ᵀδ + ‖ρ‖²; JᵀJ's upper triangle mirrored.
        for a in 0..n {
            for b in a..n {
                let v = 2.0 * self.jacobian.column(a).dot(&self.jacobian.column(b));
                qp.w[(a, b)] = v;
                qp.w[(b, a)] = v;
            }
            qp.c[a] = 2.0 * self.gradient[a];
        }
        if self.settings.hessian == Hessian::Newton {
            self.newton_hessian(problem, x);
        }
        Ok(())
    }

    /// The subproblem inside the trust region ‖δ_j‖ ≤ radius·(upper_j − lower_j) (radius 1: the
    /// box alone) into `step`; the model value L(δ).
    fn solve_model(
        &mut self,
        x: &DVector<f64>,
        lower: &DVector<f64>,
        upper: &DVector<f64>,
        radius: f64,
    ) -> Result<f64, SolveStatus> {
        let n = x.len();
        let qp = &mut self.subproblem;
        for a in 0..n {
            qp.lower[a] = lower[a] - x[a];
            qp.upper[a] = upper[a] - x[a];
            if radius < 1.0 {
                let r = radius * range(lower, upper, a);
                qp.lower[a] = qp.lower[a].max(-r);
                qp.upper[a] = qp.upper[a].min(r);
            }
        }
        self.set_output_rows(None);
        self.solve_subproblem()?;
        for k in 0..self.limited.len() {
            self.output_multipliers[k] = self.qp.multipliers()[n + k];
        }
        // ν > ‖y‖∞ makes the subproblem's step a descent direction of M (Nocedal & Wright
        // 2006, Theorem 18.2 and eq. 18.36); it never decreases within a solve.
        let largest = self.output_multipliers.iter().fold(0.0_f64, |m, y| m.max(y.abs()));
        self.nu = self.nu.max(1.1 * largest + 1e-8);
        Ok(self.model_value())
    }

    /// True if a row of the trust region (not of the box) holds the step.
    fn trust_region_binds(&self, lower: &DVector<f64>, upper: &DVector<f64>, x: &DVector<f64>, radius: f64) -> bool {
        radius < 1.0
            && (0..x.len()).any(|j| {
                let r = radius * range(lower, upper, j);
                let inside_box = x[j] + self.step[j] > lower[j] && x[j] + self.step[j] < upper[j];
                inside_box && self.step[j].abs() >= r * (1.0 - 1e-12)
            })
    }

    /// max_j |δ_j| / (upper_j − lower_j).
    fn relative_step(&self, lower: &DVector<f64>, upper: &DVector<f64>) -> f64 {
        (0..self.step.len()).map(|j| self.step[j].abs() / range(lower, upper, j)).fold(0.0, f64::max)
    }

    /// Evaluates x + δ (and, if the outputs' curvature rejects it, the second-order correction
    /// of δ) with its slacks: the trial in `trial` and `trial_slack`, and the ratio
    /// ϱ = (M(x, s) − M(trial)) / Δ.
    fn judge_step(
        &mut self,
        problem: &mut impl LeastSquares,
        x: &DVector<f64>,
        lower: &DVector<f64>,
        upper: &DVector<f64>,
        merit: f64,
        predicted: f64,
    ) -> (f64, f64) {
        let ratio = |trial: f64| if trial.is_finite() { (merit - trial) / predicted } else { f64::NEG_INFINITY };
        self.move_to_trial(x, lower, upper);
        problem.residual(&self.trial, &mut self.trial_residual, &mut self.trial_limited);
        let full = self.slack_merit(&self.trial_residual, &self.trial_limited, &self.trial_slack);
        if ratio(full) >= self.settings.accept_ratio || self.limited.is_empty() || !full.is_finite() {
            return (full, ratio(full));
        }
        // Second-order correction (Nocedal & Wright 2006, §18.5; Fletcher 1987, §14.4): the
        // outputs' linearization re-anchored at the trial, so that their curvature (the
        // Maratos effect) does not reject a good step; judged against the same prediction.
        self.saved_step.copy_from(&self.step);
        self.saved_bounds.copy_from_slice(&self.at_bound);
        self.saved_slack.copy_from(&self.trial_slack);
        self.set_output_rows(Some(()));
        if self.solve_subproblem().is_ok() {
            self.subproblem_slacks();
            self.move_to_trial(x, lower, upper);
            problem.residual(&self.trial, &mut self.trial_residual, &mut self.trial_limited);
            let corrected = self.slack_merit(&self.trial_residual, &self.trial_limited, &self.trial_slack);
            if ratio(corrected) >= self.settings.accept_ratio {
                return (corrected, ratio(corrected));
            }
        }
        self.step.copy_from(&self.saved_step);
        self.at_bound.copy_from_slice(&self.saved_bounds);
        self.trial_slack.copy_from(&self.saved_slack);
        self.move_to_trial(x, lower, upper);
        (full, ratio(full))
    }

    /// The subproblem's slacks at its solution, s_k = max(0, distance of row k's linearized
    /// value from [−g_max, g_max]), into `trial_slack` (zero for hard rows).
    fn subproblem_slacks(&mut self) {
        let n = self.step.len();
        let qp = &self.subproblem;
        for k in 0..self.limited.len() {
            let value = (0..n).map(|c| qp.e[(n + k, c)] * self.step[c]).sum::<f64>();
            let excess = (value - qp.upper[n + k]).max(qp.lower[n + k] - value).max(0.0);
            self.trial_slack[k] = if self.limit.penalty.is_some() { excess } else { 0.0 };
        }
    }

    /// ρ, J, g, G at x and the gradient Jᵀρ.
    fn linearize(&mut self, problem: &mut impl LeastSquares, x: &DVector<f64>) {
        problem.residual_and_jacobian(
            x,
            &mut self.residual,
            &mut self.jacobian,
            &mut self.limited,
            &mut self.limited_jacobian,
        );
        self.gradient.gemv_tr(1.0, &self.jacobian, &self.residual, 0.0);
    }

    /// ∇L(x) = 2J(x)ᵀρ(x) − G(x)ᵀy for the Jacobians given, into `out`.
    fn lagrangian_gradient_of(
        jacobian: &DMatrix<f64>,
        residual: &DVector<f64>,
        limited_jacobian: &DMatrix<f64>,
        y: &DVector<f64>,
        out: &mut DVector<f64>,
    ) {
        out.gemv_tr(2.0, jacobian, residual, 0.0);
        out.gemv_tr(-1.0, limited_jacobian, y, 1.0);
    }

    /// W = ∇²L(x) with the outputs' multipliers of the last subproblem (box rows are linear
    /// and add no curvature), symmetrized, plus τI if it is not positive definite (τ from
    /// 1e-8·max|W_ii|, ×10 until a Cholesky factor exists).
    ///
    /// ∇²L is 2JᵀJ plus the problem's exact curvature where it has one
    /// ([`LeastSquares::lagrangian_curvature`]: the tracking problem's second-order adjoint, one
    /// rollout and one sweep); otherwise forward differences of ∇L
    /// ([`Self::differenced_hessian`]).
    fn newton_hessian(&mut self, problem: &mut impl LeastSquares, x: &DVector<f64>) {
        let n = x.len();
        let gauss_newton_scale = (0..n).map(|i| self.subproblem.w[(i, i)].abs()).fold(0.0, f64::max);
        let exact = problem.lagrangian_curvature(
            x,
            &self.output_multipliers,
            &mut self.trial_residual,
            &mut self.trial_limited,
            &mut self.factor,
        );
        if exact {
            // W = 2JᵀJ (in the subproblem) + S.
            self.factor += &self.subproblem.w;
        } else {
            self.differenced_hessian(problem, x);
        }
        let finite = self.factor.iter().all(|v| v.is_finite());
        if !finite {
            // Keep Gauss–Newton's W (already in the subproblem).
            return;
        }
        let qp = &mut self.subproblem;
        for a in 0..n {
            for b in a..n {
                let v = 0.5 * (self.factor[(a, b)] + self.factor[(b, a)]);
                qp.w[(a, b)] = v;
                qp.w[(b, a)] = v;
            }
        }
        let mut tau = 0.0;
        let scale = (0..n).map(|i| qp.w[(i, i)].abs()).fold(gauss_newton_scale, f64::max).max(f64::MIN_POSITIVE);
        loop {
            self.factor.copy_from(&qp.w);
            for i in 0..n {
                self.factor[(i, i)] += tau;
            }
            if crate::linalg::cholesky_in_place(&mut self.factor) {
                break;
            }
            tau = if tau == 0.0 { 1e-8 * scale } else { 10.0 * tau };
            if !tau.is_finite() || tau > 1e8 * scale {
                return;
            }
        }
        for i in 0..n {
            qp.w[(i, i)] += tau;
        }
    }

    /// ∇²L by forward differences of ∇L = 2Jᵀρ − Gᵀy into `factor` (unsymmetrized; see
    /// [`Self::newton_hessian`]), each ∇L from the Jacobians at its point: for problems
    /// without an exact curvature (the tracking problem with `jacobian = forward_difference`).
    fn differenced_hessian(&mut self, problem: &mut impl LeastSquares, x: &DVector<f64>) {
        let n = x.len();
        Self::lagrangian_gradient_of(
            &self.jacobian,
            &self.residual,
            &self.limited_jacobian,
            &self.output_multipliers,
            &mut self.lagrangian_gradient,
        );
        self.trial.copy_from(x);
        for j in 0..n {
            // h ≈ √ε·max(1, |x_j|): the forward difference's truncation and rounding balance.
            let h = 1.5e-8 * x[j].abs().max(1.0);
            self.trial[j] = x[j] + h;
            problem.residual_and_jacobian(
                &self.trial,
                &mut self.trial_residual,
                &mut self.trial_jacobian,
                &mut self.trial_limited,
                &mut self.trial_limited_jacobian,
            );
            Self::lagrangian_gradient_of(
                &self.trial_jacobian,
                &self.trial_residual,
                &self.trial_limited_jacobian,
                &self.output_multipliers,
                &mut self.perturbed_gradient,
            );
            self.trial[j] = x[j];
            for i in 0..n {
                self.factor[(i, j)] = (self.perturbed_gradient[i] - self.lagrangian_gradient[i]) / h;
            }
        }
    }

    /// The outputs' rows g + Gd ∈ [−g_max, g_max], or (second-order correction, `anchor` = the
    /// trial's outputs and the step taken) g(x + δ) + G(d − δ).
    fn set_output_rows(&mut self, anchor: Option<()>) {
        let n = self.step.len();
        let qp = &mut self.subproblem;
        for k in 0..self.limited.len() {
            for c in 0..n {
                qp.e[(n + k, c)] = self.limited_jacobian[(k, c)];
            }
            let value = match anchor {
                None => self.limited[k],
                Some(()) => {
                    let along = (0..n).map(|c| self.limited_jacobian[(k, c)] * self.step[c]).sum::<f64>();
                    self.trial_limited[k] - along
                }
            };
            qp.lower[n + k] = -self.limit.max - value;
            qp.upper[n + k] = self.limit.max - value;
        }
    }

    /// Runs the QP; the step into `step`, the box rows it holds into `at_bound`.
    fn solve_subproblem(&mut self) -> Result<(), SolveStatus> {
        // (A warm start that runs into the cap is solved again cold by the solver itself.)
        let report = self.qp.solve(&self.subproblem);
        match report.status {
            SolveStatus::Solved => {}
            SolveStatus::Infeasible => return Err(SolveStatus::Infeasible),
            SolveStatus::MaxIterations => return Err(SolveStatus::MaxIterations),
            _ => return Err(SolveStatus::NumericalError),
        }
        if !self.qp.solution().iter().all(|s| s.is_finite()) {
            return Err(SolveStatus::NumericalError);
        }
        self.step.copy_from(self.qp.solution());
        for (i, bound) in self.at_bound.iter_mut().enumerate() {
            let u = self.qp.multipliers()[i];
            *bound = (u != 0.0).then_some(u < 0.0);
        }
        Ok(())
    }

    /// The model of M at the step in `step`: L(δ) = ‖ρ‖² + 2(Jᵀρ)ᵀδ + ½δᵀWδ + Σ φ(s_k) with s the
    /// subproblem's slacks (into `trial_slack`; the linearized outputs hold within g_max + s,
    /// so the ν term is zero). With Gauss–Newton's W = 2JᵀJ it is ‖ρ + Jδ‖² + Σ φ(s).
    fn model_value(&mut self) -> f64 {
        self.subproblem_slacks();
        self.along.gemv(1.0, &self.subproblem.w, &self.step, 0.0);
        let mut model =
            self.residual.norm_squared() + 2.0 * self.gradient.dot(&self.step) + 0.5 * self.along.dot(&self.step);
        if let Some(p) = self.limit.penalty {
            model += self.trial_slack.iter().map(|&s| p.cost(s)).sum::<f64>();
        }
        model
    }

    /// The scaled KKT residual at x from the subproblem just solved (module docs).
    fn kkt_residual(&mut self, x: &DVector<f64>, lower: &DVector<f64>, upper: &DVector<f64>, cost: f64) -> KktResidual {
        let n = x.len();
        let y = self.qp.multipliers();
        let qp = &self.subproblem;
        let range = |j: usize| range(lower, upper, j);
        // Eδ: the box rows are the identity.
        for i in 0..n {
            self.moved[i] = self.step[i];
        }
        for k in 0..self.limited.len() {
            self.moved[n + k] = (0..n).map(|c| qp.e[(n + k, c)] * self.step[c]).sum::<f64>();
        }
        let mut stationarity: f64 = 0.0;
        for i in 0..n {
            // (2Jᵀρ − Eᵀy)_i, column i of E: the box row i and the outputs' column i, times
            // the variable's range: what moving it across its range changes the Lagrangian by.
            let mut lagrangian = qp.c[i] - y[i];
            for k in 0..self.limited.len() {
                lagrangian -= qp.e[(n + k, i)] * y[n + k];
            }
            stationarity = stationarity.max(lagrangian.abs() * range(i));
        }
        let complementarity =
            (0..y.len()).map(|i| y[i].abs() * self.moved[i].abs()).fold(0.0, f64::max) / cost.max(1.0);
        let mut primal = (0..n).map(|j| self.step[j].abs() / range(j)).fold(0.0, f64::max);
        if self.limit.penalty.is_none() {
            let max = self.limit.max;
            let violation = self.limited.iter().map(|g| (g.abs() - max).max(0.0)).fold(0.0, f64::max);
            primal = primal.max(violation / max.max(f64::MIN_POSITIVE));
        }
        KktResidual { stationarity: stationarity / cost.max(1.0), complementarity, primal }
    }

    /// x + δ into `trial` (the box rows the subproblem holds exactly on their bounds, not one
    /// rounding off).
    fn move_to_trial(&mut self, x: &DVector<f64>, lower: &DVector<f64>, upper: &DVector<f64>) {
        for i in 0..x.len() {
            self.trial[i] = match self.at_bound[i] {
                Some(true) if x[i] + self.step[i] >= upper[i] - 1e-12 * range(lower, upper, i) => upper[i],
                Some(false) if x[i] + self.step[i] <= lower[i] + 1e-12 * range(lower, upper, i) => lower[i],
                _ => (x[i] + self.step[i]).clamp(lower[i], upper[i]),
            };
        }
    }
}

/// upper_j − lower_j (1 for an unbounded variable: its own units).
fn range(lower: &DVector<f64>, upper: &DVector<f64>, j: usize) -> f64 {
    let r = upper[j] - lower[j];
    if r > 0.0 && r.is_finite() { r } else { 1.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::nmpc::lm::tests::{Rosenbrock, limit};

    fn boxed(l: f64, u: f64) -> (DVector<f64>, DVector<f64>) {
        (DVector::from_element(2, l), DVector::from_element(2, u))
    }

    #[test]
    fn newton_sqp_finds_the_rosenbrock_minimum_and_certifies_it() {
        let mut sqp = Sqp::new(SqpSettings::default(), limit(10.0, 1.0), 2, 2, 1);
        let (lower, upper) = boxed(-5.0, 5.0);
        let mut x = DVector::from_vec(vec![-1.2, 1.0]);
        let report = sqp.solve(&mut Rosenbrock, &mut x, &lower, &upper);
        assert_eq!(report.status, SolveStatus::Solved, "{report:?}");
        assert!(report.kkt.max() <= 1e-8, "{report:?}");
        assert!((x[0] - 1.0).abs() < 1e-8 && (x[1] - 1.0).abs() < 1e-8, "{x}");
    }

    #[test]
    fn the_exact_penalty_holds_the_output_limit_at_the_constrained_minimum() {
        // |x₂| ≤ 0.5: the minimum is on x₂ = 0.5 with x₁ = argmin 100(0.5 − x₁²)² + (1 − x₁)²,
        // the root of 400x₁³ − 198x₁ − 2 = 0 near 0.7057 (computed here by bisection), where the
        // limit's multiplier 200(0.5 − x₁²) ≈ 0.40 is below ρ₁ = 10.
        let mut sqp = Sqp::new(SqpSettings::default(), limit(0.5, 10.0), 2, 2, 1);
        let (lower, upper) = boxed(-5.0, 5.0);
        let mut x = DVector::from_vec(vec![-1.2, 1.0]);
        let report = sqp.solve(&mut Rosenbrock, &mut x, &lower, &upper);
        assert_eq!(report.status, SolveStatus::Solved, "{report:?}");
        let (mut a, mut b) = (0.6, 0.8);
        for _ in 0..100 {
            let m = 0.5 * (a + b);
            if 400.0 * m * m * m - 198.0 * m - 2.0 > 0.0 { b = m } else { a = m }
        }
        assert!((x[1] - 0.5).abs() < 1e-9, "{x}");
        assert!((x[0] - a).abs() < 1e-7, "{x} vs {a}");
    }

    #[test]
    fn a_bound_is_held_exactly() {
        // x₁ ≤ 0.5: the minimum is (0.5, 0.25) on the bound.
        let mut sqp = Sqp::new(SqpSettings::default(), limit(10.0, 1.0), 2, 2, 1);
        let lower = DVector::from_vec(vec![-2.0, -2.0]);
        let upper = DVector::from_vec(vec![0.5, 2.0]);
        let mut x = DVector::from_vec(vec![-1.2, 1.0]);
        let report = sqp.solve(&mut Rosenbrock, &mut x, &lower, &upper);
        assert_eq!(report.status, SolveStatus::Solved, "{report:?}");
        assert_eq!(x[0], 0.5);
        assert!((x[1] - 0.25).abs() < 1e-9, "{x}");
    }

    #[test]
    fn an_uncertified_point_is_never_called_solved() {
        // Gauss–Newton converges only linearly on Rosenbrock from far away; three iterations
        // end far from the minimum, and the report must say so.
        let settings = SqpSettings { max_iterations: 3, hessian: Hessian::GaussNewton, ..SqpSettings::default() };
        let mut sqp = Sqp::new(settings, limit(10.0, 1.0), 2, 2, 1);
        let (lower, upper) = boxed(-5.0, 5.0);
        let mut x = DVector::from_vec(vec![-1.2, 1.0]);
        let report = sqp.solve(&mut Rosenbrock, &mut x, &lower, &upper);
        assert!((x[0] - 1.0).abs() > 1e-3, "{x}");
        assert_eq!(report.status, SolveStatus::MaxIterations, "{report:?}");
        // One iteration is the real-time iteration: applied, not certified.
        let rti = SqpSettings { max_iterations: 1, ..SqpSettings::default() };
        let mut sqp = Sqp::new(rti, limit(10.0, 1.0), 2, 2, 1);
        let mut x = DVector::from_vec(vec![-1.2, 1.0]);
        let report = sqp.solve(&mut Rosenbrock, &mut x, &lower, &upper);
        assert_eq!(report.status, SolveStatus::RealTimeIteration, "{report:?}");
        assert_ne!(x, DVector::from_vec(vec![-1.2, 1.0]), "the step is taken");
    }
}
