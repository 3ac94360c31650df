//! Projected Levenberg–Marquardt for box-constrained nonlinear least squares,
//!   min F(x) = ‖ρ(x)‖²  subject to  lower ≤ x ≤ upper.
//!
//! Each iteration solves (J_ffᵀ J_ff + μ I) δ_f = −(Jᵀρ)_f on the free variables — those
//! not held at a bound by a gradient pointing out of the box (the active-set safeguard of
//! projected Newton methods, Bertsekas 1982) — projects x + δ onto the box, and judges the
//! projected step δ_p by the gain ratio
//!   ϱ = (F(x) − F(x + δ_p)) / (L(0) − L(δ_p)),  L(δ) = ‖ρ + Jδ‖²
//! (Kanzow, Yamashita & Fukushima 2004). Damping follows Nielsen (Madsen, Nielsen & Tingleff
//! 2004, eq. 3.16): on acceptance μ ← μ·max(1/3, 1 − (2ϱ − 1)³), ν ← 2; on rejection
//! μ ← μν, ν ← 2ν; μ₀ = τ·max diag(JᵀJ).
//!
//! Stops when the projected gradient ‖x − P(x − ∇F)‖∞ ≤ ε_g·max(1, F); when an accepted step
//! reduced F, and the model predicted it would, by at most ε_F·F (MINPACK's `ftol` test,
//! Moré, Garbow & Hillstrom 1980); when an accepted step is below ε_x(‖x‖ + ε_x); or at the
//! iteration cap. The ε_F test matters here: the tracking problem has large residuals at the
//! optimum (the set-point is metres away), so Gauss–Newton converges only linearly, and the
//! gradient test alone would spend tens of iterations on digits of U that change F by less
//! than 1e-10 relative.

use crate::control::SolveStatus;
use crate::linalg::{cholesky_in_place, cholesky_solve};
use nalgebra::{DMatrix, DVector};

/// A residual function ρ: ℝⁿ → ℝᵐ with its Jacobian.
pub trait LeastSquares {
    /// n, the number of decision variables.
    fn dimension(&self) -> usize;
    /// m, the number of residuals.
    fn residual_count(&self) -> usize;
    /// ρ(x) into `residual`.
    fn residual(&mut self, x: &DVector<f64>, residual: &mut DVector<f64>);
    /// ρ(x) into `residual` and J = ∂ρ/∂x into `jacobian`.
    fn residual_and_jacobian(&mut self, x: &DVector<f64>, residual: &mut DVector<f64>, jacobian: &mut DMatrix<f64>);
}

/// Stopping rules and damping of [`LevenbergMarquardt`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmSettings {
    /// Iteration cap (each iteration is one linear solve and one residual evaluation).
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
            initial_damping: 1e-3,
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
    /// F at the returned point.
    pub cost: f64,
}

/// Workspace of the solver, allocated once for (n, m).
#[derive(Debug, Clone)]
pub struct LevenbergMarquardt {
    settings: LmSettings,
    residual: DVector<f64>,
    trial_residual: DVector<f64>,
    jacobian: DMatrix<f64>,
    normal: DMatrix<f64>,
    gradient: DVector<f64>,
    factor: DMatrix<f64>,
    step: DVector<f64>,
    trial: DVector<f64>,
    free: Vec<bool>,
}

impl LevenbergMarquardt {
    /// A solver for problems with `n` variables and `m` residuals.
    pub fn new(settings: LmSettings, n: usize, m: usize) -> Self {
        Self {
            settings,
            residual: DVector::zeros(m),
            trial_residual: DVector::zeros(m),
            jacobian: DMatrix::zeros(m, n),
            normal: DMatrix::zeros(n, n),
            gradient: DVector::zeros(n),
            factor: DMatrix::zeros(n, n),
            step: DVector::zeros(n),
            trial: DVector::zeros(n),
            free: vec![true; n],
        }
    }

    /// The settings.
    pub fn settings(&self) -> &LmSettings {
        &self.settings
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
        problem.residual_and_jacobian(x, &mut self.residual, &mut self.jacobian);
        let mut cost = self.residual.norm_squared();
        if !cost.is_finite() {
            return LmReport { status: SolveStatus::NumericalError, iterations: 0, cost };
        }
        self.refresh_normal_equations();
        let max_diag = (0..n).map(|i| self.normal[(i, i)]).fold(0.0, f64::max);
        let mut mu = self.settings.initial_damping * max_diag.max(f64::MIN_POSITIVE);
        let mut nu = 2.0;

        for iteration in 0..self.settings.max_iterations {
            if self.projected_gradient_norm(x, lower, upper) <= self.settings.gradient_tolerance * cost.max(1.0) {
                return LmReport { status: SolveStatus::Solved, iterations: iteration, cost };
            }
            self.mark_free_variables(x, lower, upper);
            if !self.damped_step(mu) {
                return LmReport { status: SolveStatus::NumericalError, iterations: iteration, cost };
            }
            for i in 0..n {
                self.trial[i] = (x[i] + self.step[i]).clamp(lower[i], upper[i]);
                self.step[i] = self.trial[i] - x[i];
            }
            let step_norm = self.step.norm();
            problem.residual(&self.trial, &mut self.trial_residual);
            let trial_cost = self.trial_residual.norm_squared();
            // L(0) − L(δ) = −2 gᵀδ − δᵀ JᵀJ δ with g = Jᵀρ.
            let quad = quadratic_form(&self.normal, &self.step);
            let predicted = -2.0 * self.gradient.dot(&self.step) - quad;
            let gain = (cost - trial_cost) / predicted;
            if predicted > 0.0 && gain > 0.0 && trial_cost.is_finite() {
                let small_reduction = predicted <= self.settings.cost_tolerance * cost
                    && cost - trial_cost <= self.settings.cost_tolerance * cost;
                x.copy_from(&self.trial);
                problem.residual_and_jacobian(x, &mut self.residual, &mut self.jacobian);
                cost = self.residual.norm_squared();
                self.refresh_normal_equations();
                mu *= (1.0 - (2.0 * gain - 1.0).powi(3)).max(1.0 / 3.0);
                nu = 2.0;
                if small_reduction
                    || step_norm <= self.settings.step_tolerance * (x.norm() + self.settings.step_tolerance)
                {
                    return LmReport { status: SolveStatus::Solved, iterations: iteration + 1, cost };
                }
            } else {
                mu *= nu;
                nu *= 2.0;
                if !mu.is_finite() {
                    // No step of any length decreases F at working precision: a stationary point.
                    return LmReport { status: SolveStatus::Solved, iterations: iteration + 1, cost };
                }
            }
        }
        let converged =
            self.projected_gradient_norm(x, lower, upper) <= self.settings.gradient_tolerance * cost.max(1.0);
        LmReport {
            status: if converged { SolveStatus::Solved } else { SolveStatus::MaxIterations },
            iterations: self.settings.max_iterations,
            cost,
        }
    }

    fn refresh_normal_equations(&mut self) {
        self.jacobian.tr_mul_to(&self.jacobian, &mut self.normal);
        self.gradient.gemv_tr(1.0, &self.jacobian, &self.residual, 0.0);
    }

    /// ‖x − P(x − ∇F)‖∞ with ∇F = 2Jᵀρ.
    fn projected_gradient_norm(&self, x: &DVector<f64>, lower: &DVector<f64>, upper: &DVector<f64>) -> f64 {
        (0..x.len())
            .map(|i| (x[i] - (x[i] - 2.0 * self.gradient[i]).clamp(lower[i], upper[i])).abs())
            .fold(0.0, f64::max)
    }

    fn mark_free_variables(&mut self, x: &DVector<f64>, lower: &DVector<f64>, upper: &DVector<f64>) {
        for i in 0..x.len() {
            let held_low = x[i] <= lower[i] && self.gradient[i] > 0.0;
            let held_high = x[i] >= upper[i] && self.gradient[i] < 0.0;
            self.free[i] = !(held_low || held_high);
        }
    }

    /// Solves (JᵀJ + μI) δ = −Jᵀρ on the free variables, δ = 0 on the held ones.
    fn damped_step(&mut self, mu: f64) -> bool {
        let n = self.step.len();
        for r in 0..n {
            for c in 0..n {
                self.factor[(r, c)] = if self.free[r] && self.free[c] {
                    self.normal[(r, c)] + if r == c { mu } else { 0.0 }
                } else if r == c {
                    1.0
                } else {
                    0.0
                };
            }
            self.step[r] = if self.free[r] { -self.gradient[r] } else { 0.0 };
        }
        if !cholesky_in_place(&mut self.factor) {
            return false;
        }
        cholesky_solve(&self.factor, &mut self.step);
        self.step.iter().all(|s| s.is_finite())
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock as least squares: ρ = (10(x₂ − x₁²), 1 − x₁).
    struct Rosenbrock;
    impl LeastSquares for Rosenbrock {
        fn dimension(&self) -> usize {
            2
        }
        fn residual_count(&self) -> usize {
            2
        }
        fn residual(&mut self, x: &DVector<f64>, r: &mut DVector<f64>) {
            r[0] = 10.0 * (x[1] - x[0] * x[0]);
            r[1] = 1.0 - x[0];
        }
        fn residual_and_jacobian(&mut self, x: &DVector<f64>, r: &mut DVector<f64>, j: &mut DMatrix<f64>) {
            self.residual(x, r);
            j[(0, 0)] = -20.0 * x[0];
            j[(0, 1)] = 10.0;
            j[(1, 0)] = -1.0;
            j[(1, 1)] = 0.0;
        }
    }

    #[test]
    fn finds_the_unconstrained_rosenbrock_minimum() {
        let mut lm = LevenbergMarquardt::new(LmSettings { max_iterations: 200, ..LmSettings::default() }, 2, 2);
        let mut x = DVector::from_vec(vec![-1.2, 1.0]);
        let inf = DVector::from_element(2, f64::INFINITY);
        let report = lm.solve(&mut Rosenbrock, &mut x, &(-&inf), &inf);
        assert_eq!(report.status, SolveStatus::Solved);
        assert!((x[0] - 1.0).abs() < 1e-8 && (x[1] - 1.0).abs() < 1e-8, "{x}");
    }

    #[test]
    fn bounded_rosenbrock_stops_on_the_bound() {
        // With x₁ ≤ 0.5 the minimum is on the bound, x = (0.5, 0.25): F = 0.25.
        let mut lm = LevenbergMarquardt::new(LmSettings { max_iterations: 200, ..LmSettings::default() }, 2, 2);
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
}
