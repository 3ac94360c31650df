//! The one-layer recurrent network that solves the QP: the simplified dual network of
//! Liu & Wang (IEEE TNN 17(6), 2006), as used for MPC by Yan & Wang (IEEE TII 8(4), 2012).
//!
//! For min ½zᵀWz + cᵀz s.t. l ≤ Ez ≤ h, one neuron per row of E:
//!   state equation   ε du/dt = −E z + g(E z − u)
//!   output equation  z = W⁻¹(Eᵀ u − c)
//! with g the componentwise clamp onto [l, h]. An equilibrium satisfies E z = g(E z − u),
//! which with z = W⁻¹(Eᵀu − c) is the KKT system of the QP with multiplier u (u_i > 0: lower
//! bound active, u_i < 0: upper). The network converges globally for W ≻ 0.
//!
//! In software the network is integrated by forward Euler, u ← u + α(g(Ez − u) − Ez), so only
//! α = step/ε matters (the chapter's λ_RNN = 1/ε = 100 only rescales network time). Unscaled,
//! the eigenvalues of M = EW⁻¹Eᵀ spread over many decades and no single α works. We scale each
//! row so that diag(M) = 1 and take α = min(step, 1.9/λ_max(M)): on the active rows the
//! iteration is u ← (I − αM_AA)u + const, stable only for α < 2/λ_max(M_AA), and strongly
//! coupled rows (λ_max up to m) would otherwise make it diverge; inactive rows just decay as
//! (1 − α)u. λ_max is bounded above by min(Gershgorin, Frobenius norm) — both cheap, neither
//! ever below λ_max, the first tight for weakly coupled rows, the second for blocks of
//! strongly correlated ones (consecutive yaw-rate rows). On the MPC QPs this leaves α close
//! to 1, and the network converges in tens of iterations.
//! Stopping: ‖Δu‖∞ ≤ tol·max(1, ‖u‖∞), an iteration cap, or (realtime only) a time budget.
//! An infeasible QP has no equilibrium: the dual then drifts along a fixed direction, which
//! is how infeasibility is recognized.
//!
//! Per iteration the work is one m×m matrix-vector product with the precomputed scaled
//! M = S E W⁻¹ Eᵀ S; z is formed once at the end.

use super::qp::DenseQp;
use crate::clock::Stopwatch;
use crate::control::SolveStatus;
use crate::linalg::{backward_substitute, cholesky_in_place, forward_substitute};
use nalgebra::{DMatrix, DVector};

/// Stopping rules of the network.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkSettings {
    /// α, the Euler step in units of ε.
    pub step: f64,
    /// tol in ‖Δu‖∞ ≤ tol·max(1, ‖u‖∞).
    pub tolerance: f64,
    /// Iteration cap.
    pub max_iterations: u32,
    /// Wall-time budget (ns): realtime use only, since it makes results depend on the clock.
    pub time_budget_ns: Option<u64>,
}

impl Default for NetworkSettings {
    fn default() -> Self {
        Self { step: 1.0, tolerance: 1e-7, max_iterations: 3000, time_budget_ns: None }
    }
}

/// The outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkReport {
    /// How it ended.
    pub status: SolveStatus,
    /// Euler steps taken.
    pub iterations: u32,
}

/// The network's workspace for QPs of n variables and m rows.
#[derive(Debug, Clone)]
pub struct DualNetwork {
    settings: NetworkSettings,
    factor: DMatrix<f64>,
    scaled_rows: DMatrix<f64>,
    coupling: DMatrix<f64>,
    offset: DVector<f64>,
    linear: DVector<f64>,
    row_scale: DVector<f64>,
    lower: DVector<f64>,
    upper: DVector<f64>,
    dual: DVector<f64>,
    activation: DVector<f64>,
    increment: DVector<f64>,
    previous_increment: DVector<f64>,
    primal: DVector<f64>,
}

impl DualNetwork {
    /// A workspace for n variables and m rows.
    pub fn new(settings: NetworkSettings, n: usize, m: usize) -> Self {
        Self {
            settings,
            factor: DMatrix::zeros(n, n),
            scaled_rows: DMatrix::zeros(n, m),
            coupling: DMatrix::zeros(m, m),
            offset: DVector::zeros(m),
            linear: DVector::zeros(n),
            row_scale: DVector::zeros(m),
            lower: DVector::zeros(m),
            upper: DVector::zeros(m),
            dual: DVector::zeros(m),
            activation: DVector::zeros(m),
            increment: DVector::zeros(m),
            previous_increment: DVector::zeros(m),
            primal: DVector::zeros(n),
        }
    }

    /// The settings.
    pub fn settings(&self) -> &NetworkSettings {
        &self.settings
    }

    /// Changes the settings (e.g. a realtime budget); sizes stay.
    pub fn set_settings(&mut self, settings: NetworkSettings) {
        self.settings = settings;
    }

    /// The primal solution z of the last solve.
    pub fn solution(&self) -> &DVector<f64> {
        &self.primal
    }

    /// The (unscaled) multipliers u of the last solve.
    pub fn dual(&self) -> &DVector<f64> {
        &self.dual
    }

    /// Solves `qp` starting from the unscaled multipliers `warm` (zeros for a cold start);
    /// on return `warm` holds the final multipliers. On `Infeasible` or `NumericalError` the
    /// solution is the unconstrained minimizer −W⁻¹c (finite whenever W is factorizable),
    /// or zero if W is not positive definite.
    pub fn solve(&mut self, qp: &DenseQp, warm: &mut DVector<f64>) -> NetworkReport {
        let clock = self.settings.time_budget_ns.map(|_| Stopwatch::start());
        let n = qp.variables();
        let m = qp.rows();
        let finite = |v: &f64| v.is_finite();
        if !(qp.w.iter().all(finite) && qp.c.iter().all(finite) && qp.e.iter().all(finite))
            || qp.lower.iter().chain(qp.upper.iter()).any(|v| v.is_nan())
        {
            self.primal.fill(0.0);
            return NetworkReport { status: SolveStatus::NumericalError, iterations: 0 };
        }
        self.factor.copy_from(&qp.w);
        if !cholesky_in_place(&mut self.factor) {
            self.primal.fill(0.0);
            return NetworkReport { status: SolveStatus::NumericalError, iterations: 0 };
        }
        let crossed = (0..m).any(|i| qp.lower[i] > qp.upper[i]);
        // Y = L⁻¹Eᵀ column by column; row scale s_i = 1/‖Y_i‖ makes diag(S E W⁻¹ Eᵀ S) = 1.
        for i in 0..m {
            let mut col = self.scaled_rows.column_mut(i);
            for k in 0..n {
                col[k] = qp.e[(i, k)];
            }
            forward_substitute(&self.factor, col.as_mut_slice());
            let norm = col.norm();
            let scale = if norm > 0.0 { 1.0 / norm } else { 1.0 };
            col *= scale;
            self.row_scale[i] = scale;
            self.lower[i] = qp.lower[i] * scale;
            self.upper[i] = qp.upper[i] * scale;
        }
        // M = Ỹᵀ Ỹ, q = Ỹᵀ L⁻¹ c, so that E z = M u − q in scaled units.
        self.scaled_rows.tr_mul_to(&self.scaled_rows, &mut self.coupling);
        self.linear.copy_from(&qp.c);
        forward_substitute(&self.factor, self.linear.as_mut_slice());
        self.offset.gemv_tr(1.0, &self.scaled_rows, &self.linear, 0.0);

        for i in 0..m {
            self.dual[i] = warm[i] / self.row_scale[i];
        }
        let alpha = self.settings.step.min(1.9 / self.largest_eigenvalue());
        let mut status = SolveStatus::MaxIterations;
        let mut iterations = 0;
        if crossed {
            // l_i > h_i: no point satisfies that row; clamp() would not even be defined.
            status = SolveStatus::Infeasible;
            iterations = self.settings.max_iterations;
        }
        while iterations < self.settings.max_iterations {
            iterations += 1;
            // activation = E z = M u − q
            self.activation.gemv(1.0, &self.coupling, &self.dual, 0.0);
            self.activation -= &self.offset;
            std::mem::swap(&mut self.increment, &mut self.previous_increment);
            let mut largest_step = 0.0f64;
            let mut largest_dual = 0.0f64;
            for i in 0..m {
                let ez = self.activation[i];
                let projected = (ez - self.dual[i]).clamp(self.lower[i], self.upper[i]);
                let d = alpha * (projected - ez);
                self.increment[i] = d;
                self.dual[i] += d;
                largest_step = largest_step.max(d.abs());
                largest_dual = largest_dual.max(self.dual[i].abs());
            }
            if !largest_dual.is_finite() {
                status = SolveStatus::NumericalError;
                break;
            }
            if largest_step <= self.settings.tolerance * largest_dual.max(1.0) {
                status = SolveStatus::Solved;
                break;
            }
            if let (Some(budget), Some(clock)) = (self.settings.time_budget_ns, clock)
                && iterations % 16 == 0
                && clock.elapsed_ns() >= budget
            {
                status = SolveStatus::MaxTime;
                break;
            }
        }
        if status == SolveStatus::MaxIterations && !crossed && self.is_drifting() {
            status = SolveStatus::Infeasible;
        }
        match status {
            SolveStatus::Infeasible | SolveStatus::NumericalError => {
                // −W⁻¹c = −L⁻ᵀ (L⁻¹ c); `linear` already holds L⁻¹c.
                self.primal.copy_from(&self.linear);
                self.primal.neg_mut();
                backward_substitute(&self.factor, self.primal.as_mut_slice());
                warm.fill(0.0);
            }
            _ => {
                // z = W⁻¹(Eᵀu − c) = L⁻ᵀ(Ỹ ũ − L⁻¹c)
                self.primal.gemv(1.0, &self.scaled_rows, &self.dual, 0.0);
                self.primal -= &self.linear;
                backward_substitute(&self.factor, self.primal.as_mut_slice());
                for i in 0..m {
                    warm[i] = self.dual[i] * self.row_scale[i];
                }
            }
        }
        NetworkReport { status, iterations }
    }

    /// An upper bound on λ_max of the scaled coupling matrix M (symmetric PSD):
    /// min(max_i Σ_j |M_ij|, ‖M‖_F).
    fn largest_eigenvalue(&self) -> f64 {
        let m = self.coupling.nrows();
        let gershgorin = (0..m).map(|i| (0..m).map(|j| self.coupling[(i, j)].abs()).sum::<f64>()).fold(0.0, f64::max);
        gershgorin.min(self.coupling.norm())
    }

    /// True if the last two increments are the same non-vanishing vector: the dual moves
    /// along a ray, which happens exactly when the QP has no feasible point.
    fn is_drifting(&self) -> bool {
        let size = self.increment.amax();
        let change =
            self.increment.iter().zip(self.previous_increment.iter()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        size > 0.0 && change <= 1e-6 * size
    }
}
