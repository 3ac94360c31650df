//! The pre-stabilizing feedback of long-horizon predictions (Rossiter, Kouvaritakis & Rice,
//! "A numerically robust state-space approach to stable-predictive control strategies",
//! Automatica 34(1), 1998; Rossiter 2003, *Model-Based Predictive Control*, §6.5).
//!
//! The controller model's linearization at speed is open-loop unstable (the Munk moment
//! (m_v − m_u)uv turns a surging vehicle broadside), so predictions with the input held grow
//! like λⁱ: at N = 100 and 0.8 m/s G and X_free reach 1e9 and H = GᵀQ̄G + R̄ has a condition
//! number past 1e16, which no factorization survives. Predicted with
//!   u_i = w_i − K(ψ̂) (x_i − x̂),   w_i = u(k−1) + Σ_{l ≤ min(i, Nu−1)} Δw_l,
//! the prediction's dynamics are A − BK, whose powers stay bounded; Δw are the decision. At
//! x_0 = x̂ the feedback term vanishes, so the applied input is u(k−1) + Δw₀ as before.
//!
//! K is the LQR gain of the MPC's own weights (Q on the state, R on the input) for the
//! model linearized at rest, where it is exactly rotation-equivariant: with T(ψ) the rotation
//! of the earth-frame position block, A(ψ) = T A(0) Tᵀ, B(ψ) = T B(0) = B(0), hence
//! K(ψ) = K(0) T(ψ)ᵀ — one Riccati solve at construction, one rotation per tick.

use crate::model::discretize::{Discretization, discretize};
use crate::model::process::ProcessModel;
use crate::model::state::{InputMatrix, InputVector, StateMatrix, StateVector, X, Y};
use nalgebra::{Matrix3, SMatrix};

/// K, 3×6: input (N, N, N·m) per state unit.
pub type FeedbackMatrix = SMatrix<f64, 3, 6>;

/// The pre-stabilizing gain K(0) and its rotation to a heading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrestabilizingGain {
    at_zero: FeedbackMatrix,
}

impl PrestabilizingGain {
    /// The LQR gain for `model` at rest (x = 0, τ = 0), discretized over `ts` by `method`, with
    /// stage cost xᵀ diag(q) x + uᵀ diag(r) u; `None` if the Riccati iteration does not
    /// converge (it does whenever (A, B) is stabilizable and q, r > 0).
    pub fn lqr(model: &impl ProcessModel, q: &[f64; 6], r: &[f64; 3], ts: f64, method: Discretization) -> Option<Self> {
        let rest = StateVector::zeros();
        let d = discretize(
            &model.state_jacobian(&rest),
            &model.input_jacobian(),
            &model.derivative(&rest, &InputVector::zeros()),
            ts,
            method,
        );
        lqr_gain(&d.a, &d.b, q, r).map(|at_zero| Self { at_zero })
    }

    /// K(ψ) = K(0) T(ψ)ᵀ: the position error rotated into the frame of heading ψ first.
    pub fn at_heading(&self, psi: f64) -> FeedbackMatrix {
        let (s, c) = psi.sin_cos();
        let mut k = self.at_zero;
        for row in 0..3 {
            let (kx, ky) = (self.at_zero[(row, X)], self.at_zero[(row, Y)]);
            // (T(ψ)ᵀ)_{x·} = (cos ψ, sin ψ), (T(ψ)ᵀ)_{y·} = (−sin ψ, cos ψ)
            k[(row, X)] = kx * c - ky * s;
            k[(row, Y)] = kx * s + ky * c;
        }
        k
    }

    /// K(0).
    pub fn at_rest(&self) -> &FeedbackMatrix {
        &self.at_zero
    }
}

/// The infinite-horizon LQR gain of x⁺ = A x + B u with stage cost xᵀ diag(q) x + uᵀ diag(r) u:
/// P ← Q + AᵀP(A − BK), K = (R + BᵀPB)⁻¹BᵀPA from P = Q (the value iteration of the
/// discrete algebraic Riccati equation) to a relative change of 1e-13. `None` if it does not
/// converge in 10⁵ iterations or leaves the finite numbers (an unstabilizable pair).
pub fn lqr_gain(a: &StateMatrix, b: &InputMatrix, q: &[f64; 6], r: &[f64; 3]) -> Option<FeedbackMatrix> {
    let q = StateMatrix::from_diagonal(&StateVector::from_column_slice(q));
    let r = Matrix3::from_diagonal(&InputVector::from_column_slice(r));
    let mut p = q;
    for _ in 0..100_000 {
        let s = r + b.transpose() * p * b;
        let k: FeedbackMatrix = s.cholesky()?.solve(&(b.transpose() * p * a));
        let next = q + a.transpose() * p * (a - b * k);
        let next = (next + next.transpose()) * 0.5;
        let change = (next - p).amax();
        p = next;
        if !p.iter().all(|v| v.is_finite()) {
            return None;
        }
        if change <= 1e-13 * p.amax() {
            return Some(k);
        }
    }
    None
}
