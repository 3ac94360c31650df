//! The controllers' internal model: the diagonal 3-DOF model of seed eq. 3.19 with the sway
//! sign fixed.
//!
//! ẋ = u cos ψ − v sin ψ,  ẏ = u sin ψ + v cos ψ,  ψ̇ = r                     (3.19a–c)
//! m_u u̇ − m_v v r + d_u u = τ_u                                              (3.19d)
//! m_v v̇ + m_u u r + d_v v = τ_v                                              (3.19e)
//! m_r ṙ + (m_v − m_u) u v + d_r r = τ_r                                      (3.19f)
//!
//! The chapter prints "−m_u u r" in (3.19e), but its own A_k and its C(ν) both say "+"; we
//! follow A_k. The off-diagonal terms of the plant's M and D are dropped on purpose: the
//! plant/model mismatch is part of the study.
//!
//! With `estimator.disturbance = "input"` the model carries the estimate d̂ = (d_X, d_Y, d_N)
//! of three integrating input disturbances ([`ControlModel::with_disturbance`]): τ in
//! (3.19d–f) becomes τ + Γ(ψ) d̂ with Γ(ψ) = diag(Rᵀ₂(ψ), 1) ([`disturbance_force`]), so d_X,
//! d_Y are an earth-frame force, as the plant's current Rᵀ(ψ) b is (see
//! [`super::plant`]), and d_N a body-frame moment. The offset-free design built on it is in
//! [`crate::estimate::augmented`].

use super::process::ProcessModel;
use super::state::{InputMatrix, InputVector, PSI, R, StateMatrix, StateVector, U, V, X, Y};

/// Γ(ψ) d = (cos ψ d_X + sin ψ d_Y, −sin ψ d_X + cos ψ d_Y, d_N): the body-frame force and
/// moment of the earth-frame force (d_X, d_Y) and the body moment d_N, given sin ψ and cos ψ.
#[inline]
pub fn disturbance_force(d: &InputVector, s: f64, c: f64) -> InputVector {
    InputVector::new(c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2])
}

/// ∂(Γ(ψ) d)/∂ψ, given sin ψ and cos ψ (the moment does not turn).
#[inline]
fn disturbance_force_turn(d: &InputVector, s: f64, c: f64) -> InputVector {
    InputVector::new(-s * d[0] + c * d[1], -c * d[0] - s * d[1], 0.0)
}

/// Coefficients of the diagonal model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlModelParameters {
    /// (m_u, m_v, m_r): surge and sway mass (kg), yaw inertia (kg·m²), added mass included.
    pub mass: [f64; 3],
    /// (d_u, d_v, d_r): linear damping (N·s/m, N·s/m, N·m·s).
    pub damping: [f64; 3],
}

impl Default for ControlModelParameters {
    /// The diagonal of the seed's M and D.
    fn default() -> Self {
        Self { mass: [25.8, 33.8, 2.76], damping: [2.0, 7.0, 0.5] }
    }
}

/// The controllers' model ẋ = f(x, τ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlModel {
    p: ControlModelParameters,
    /// d̂, and whether it is non-zero: an undisturbed model evaluates exactly the
    /// expressions it did before the disturbance existed (so `disturbance = "none"` runs are
    /// bit for bit what they were).
    disturbance: InputVector,
    disturbed: bool,
}

impl ControlModel {
    /// A model with the given coefficients (masses must be positive; configs validate it).
    pub fn new(p: ControlModelParameters) -> Self {
        Self { p, disturbance: InputVector::zeros(), disturbed: false }
    }

    /// This model with the input disturbance d̂ = (d_X N, d_Y N earth frame, d_N N·m body
    /// frame) acting through Γ(ψ) (see the module docs).
    pub fn with_disturbance(mut self, d: &InputVector) -> Self {
        self.disturbance = *d;
        self.disturbed = d.iter().any(|&v| v != 0.0);
        self
    }

    /// d̂ (zero for an undisturbed model).
    pub fn disturbance(&self) -> &InputVector {
        &self.disturbance
    }

    /// The coefficients.
    pub fn parameters(&self) -> &ControlModelParameters {
        &self.p
    }

    /// ‖ν‖_M = √(νᵀMν) of the velocity part of x (√(2·kinetic energy)).
    pub fn kinetic_norm(&self, x: &StateVector) -> f64 {
        (0..3).map(|i| self.p.mass[i] * x[U + i] * x[U + i]).sum::<f64>().sqrt()
    }

    /// The largest ‖ν‖_M the model can reach from ‖ν₀‖_M = `from` with |τ_i| ≤ `tau_max_i`:
    /// max(from, ‖τ̄‖_{M⁻¹}/γ), γ = min_i d_i/m_i. Along the model, d/dt ½‖ν‖²_M = νᵀτ − Σ d_i ν_i²
    /// (the Coriolis and Munk terms do no work), so d‖ν‖_M/dt ≤ ‖τ‖_{M⁻¹} − γ‖ν‖_M. Infinite if
    /// some d_i = 0. A rollout beyond it has diverged numerically, not physically.
    pub fn kinetic_bound(&self, from: f64, tau_max: &InputVector) -> f64 {
        let gamma = (0..3).map(|i| self.p.damping[i] / self.p.mass[i]).fold(f64::INFINITY, f64::min);
        // |Γ(ψ) d̂|_i ≤ ‖(d_X, d_Y)‖ on the force axes and |d_N| on the moment, for any ψ.
        let d = &self.disturbance;
        let reach = [d[0].hypot(d[1]), d[0].hypot(d[1]), d[2].abs()];
        let tau_max = InputVector::from_fn(|i, _| if self.disturbed { tau_max[i] + reach[i] } else { tau_max[i] });
        let force = (0..3).map(|i| tau_max[i] * tau_max[i] / self.p.mass[i]).sum::<f64>().sqrt();
        if gamma > 0.0 { from.max(force / gamma) } else { f64::INFINITY }
    }

    /// The bound a rollout from `x` must stay within under the limits (lower, upper): 1.5× the
    /// [`Self::kinetic_bound`] from x's ‖ν‖_M with τ̄_i = max(|lower_i|, |upper_i|). A rollout
    /// beyond it is a diverging integration, never a problem to solve.
    pub fn rollout_bound(&self, x: &StateVector, lower: &InputVector, upper: &InputVector) -> f64 {
        let tau_max = InputVector::from_fn(|i, _| lower[i].abs().max(upper[i].abs()));
        1.5 * self.kinetic_bound(self.kinetic_norm(x), &tau_max)
    }

    /// f(x, τ) given sin ψ and cos ψ.
    #[inline]
    fn derivative_at(&self, x: &StateVector, tau: &InputVector, s: f64, c: f64) -> StateVector {
        let [mu, mv, mr] = self.p.mass;
        let [du, dv, dr] = self.p.damping;
        let (u, v, r) = (x[U], x[V], x[R]);
        let forced;
        let tau = if self.disturbed {
            forced = tau + disturbance_force(&self.disturbance, s, c);
            &forced
        } else {
            tau
        };
        StateVector::from_column_slice(&[
            u * c - v * s,
            u * s + v * c,
            r,
            (tau[0] + mv * v * r - du * u) / mu,
            (tau[1] - mu * u * r - dv * v) / mv,
            (tau[2] - (mv - mu) * u * v - dr * r) / mr,
        ])
    }

    /// A_c(x) given sin ψ and cos ψ.
    #[inline]
    fn jacobian_at(&self, x: &StateVector, s: f64, c: f64) -> StateMatrix {
        let [mu, mv, mr] = self.p.mass;
        let [du, dv, dr] = self.p.damping;
        let (u, v, r) = (x[U], x[V], x[R]);
        let mut a = StateMatrix::zeros();
        a[(X, PSI)] = -u * s - v * c;
        a[(X, U)] = c;
        a[(X, V)] = -s;
        a[(Y, PSI)] = u * c - v * s;
        a[(Y, U)] = s;
        a[(Y, V)] = c;
        a[(PSI, R)] = 1.0;
        a[(U, U)] = -du / mu;
        a[(U, V)] = mv * r / mu;
        a[(U, R)] = mv * v / mu;
        a[(V, U)] = -mu * r / mv;
        a[(V, V)] = -dv / mv;
        a[(V, R)] = -mu * u / mv;
        a[(R, U)] = -(mv - mu) * v / mr;
        a[(R, V)] = -(mv - mu) * u / mr;
        a[(R, R)] = -dr / mr;
        if self.disturbed {
            let turn = disturbance_force_turn(&self.disturbance, s, c);
            a[(U, PSI)] = turn[0] / mu;
            a[(V, PSI)] = turn[1] / mv;
        }
        a
    }
}

impl ProcessModel for ControlModel {
    /// f(x, τ) of eq. 3.19.
    #[inline]
    fn derivative(&self, x: &StateVector, tau: &InputVector) -> StateVector {
        let (sn, cs) = x[PSI].sin_cos();
        self.derivative_at(x, tau, sn, cs)
    }

    /// A_c = ∂f/∂x (the seed's A_k, continuous time). It does not depend on τ, which
    /// enters f linearly.
    #[inline]
    fn state_jacobian(&self, x: &StateVector) -> StateMatrix {
        let (sn, cs) = x[PSI].sin_cos();
        self.jacobian_at(x, sn, cs)
    }

    /// B_c·D over B_c's three entries: rows u, v, r of D scaled by 1/m (rows x, y, ψ zero).
    #[inline]
    fn input_product(&self, d: &nalgebra::Matrix3<f64>) -> InputMatrix {
        let mut out = InputMatrix::zeros();
        for i in 0..3 {
            let scale = 1.0 / self.p.mass[i];
            for c in 0..3 {
                out[(U + i, c)] = scale * d[(i, c)];
            }
        }
        out
    }

    /// A T over the 16 entries A_c can have (rows x, y: ψ, u, v; ψ: r; u, v, r: u, v, r),
    /// summed in the dense product's order, so the result equals `a * t`. A disturbed model's
    /// u and v rows also depend on ψ: it takes the dense product.
    #[inline(always)]
    fn jacobian_product(&self, a: &StateMatrix, t: &InputMatrix) -> InputMatrix {
        if self.disturbed {
            return a * t;
        }
        let mut out = InputMatrix::zeros();
        for c in 0..3 {
            let (tp, tu, tv, tr) = (t[(PSI, c)], t[(U, c)], t[(V, c)], t[(R, c)]);
            out[(X, c)] = a[(X, PSI)] * tp + a[(X, U)] * tu + a[(X, V)] * tv;
            out[(Y, c)] = a[(Y, PSI)] * tp + a[(Y, U)] * tu + a[(Y, V)] * tv;
            out[(PSI, c)] = a[(PSI, R)] * tr;
            for row in [U, V, R] {
                out[(row, c)] = a[(row, U)] * tu + a[(row, V)] * tv + a[(row, R)] * tr;
            }
        }
        out
    }

    /// Both, with one sin/cos.
    #[inline]
    fn derivative_and_jacobian(&self, x: &StateVector, tau: &InputVector) -> (StateVector, StateMatrix) {
        let (sn, cs) = x[PSI].sin_cos();
        (self.derivative_at(x, tau, sn, cs), self.jacobian_at(x, sn, cs))
    }

    /// B_c = ∂f/∂τ = [0; diag(1/m_u, 1/m_v, 1/m_r)] (the seed's B_k).
    #[inline]
    fn input_jacobian(&self) -> InputMatrix {
        let mut b = InputMatrix::zeros();
        for i in 0..3 {
            b[(U + i, i)] = 1.0 / self.p.mass[i];
        }
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::state::state_from_parts;

    /// Central differences with step 1e-6 have truncation error O(h²·f''') ≈ 1e-12 and
    /// rounding error O(ε/h) ≈ 1e-10 on these O(1) quantities; 1e-7 leaves margin for both.
    const FD_TOL: f64 = 1e-7;

    fn sample_states() -> Vec<StateVector> {
        vec![
            state_from_parts([0.0, 0.0, 0.2], [0.0, 0.0, 0.0]),
            state_from_parts([1.2, -0.7, 2.9], [1.4, -0.6, 0.5]),
            state_from_parts([-3.0, 4.0, -1.7], [-0.3, 0.9, -0.8]),
        ]
    }

    /// Column j of the central-difference Jacobian of `f` at `at` with step `h`.
    fn central<const N: usize>(
        f: impl Fn(&nalgebra::SVector<f64, N>) -> StateVector,
        at: &nalgebra::SVector<f64, N>,
        j: usize,
        h: f64,
    ) -> StateVector {
        let (mut plus, mut minus) = (*at, *at);
        plus[j] += h;
        minus[j] -= h;
        (f(&plus) - f(&minus)) / (2.0 * h)
    }

    fn assert_close<const C: usize>(analytic: &nalgebra::SMatrix<f64, 6, C>, j: usize, fd: &StateVector, tol: f64) {
        for i in 0..6 {
            assert!((analytic[(i, j)] - fd[i]).abs() < tol, "[{i},{j}]: {} vs fd {}", analytic[(i, j)], fd[i]);
        }
    }

    #[test]
    fn state_jacobian_matches_central_differences() {
        let m = ControlModel::new(ControlModelParameters::default());
        let tau = InputVector::new(120.0, -40.0, 7.0);
        for x in sample_states() {
            let a = m.state_jacobian(&x);
            for j in 0..6 {
                assert_close(&a, j, &central(|s| m.derivative(s, &tau), &x, j, 1e-6), FD_TOL);
            }
        }
    }

    #[test]
    fn the_disturbed_model_and_its_jacobian_match_central_differences() {
        // f_d(x, τ) = f(x, τ + Γ(ψ) d): the ψ column gains ∂(Γ(ψ)d)/∂ψ; the sensitivities and
        // the (dense) tangent product follow.
        let d = InputVector::new(3.0, -2.0, 0.4);
        let m = ControlModel::new(ControlModelParameters::default()).with_disturbance(&d);
        let plain = ControlModel::new(ControlModelParameters::default());
        let tau = InputVector::new(120.0, -40.0, 7.0);
        let t = InputMatrix::from_fn(|i, j| (i as f64 - 2.5) * 0.7 + j as f64 * 0.3);
        for x in sample_states() {
            let (s, c) = x[PSI].sin_cos();
            assert_eq!(m.derivative(&x, &tau), plain.derivative(&x, &(tau + disturbance_force(&d, s, c))));
            let a = m.state_jacobian(&x);
            for j in 0..6 {
                assert_close(&a, j, &central(|s| m.derivative(s, &tau), &x, j, 1e-6), FD_TOL);
            }
            assert!((m.jacobian_product(&a, &t) - a * t).amax() < 1e-15);
            let (_, phi_x, _) = m.step_with_sensitivities(&x, &tau, 0.2, 2);
            for j in 0..6 {
                assert_close(&phi_x, j, &central(|s| m.step(s, &tau, 0.2, 2), &x, j, 1e-6), FD_TOL);
            }
        }
        // A zero disturbance is no disturbance: the same model, bit for bit.
        assert_eq!(plain.with_disturbance(&InputVector::zeros()), plain);
    }

    #[test]
    fn input_jacobian_matches_central_differences() {
        let m = ControlModel::new(ControlModelParameters::default());
        let x = sample_states()[1];
        let b = m.input_jacobian();
        let tau = InputVector::new(10.0, 20.0, 3.0);
        for j in 0..3 {
            // f is affine in τ: any step is exact up to rounding.
            assert_close(&b, j, &central(|t| m.derivative(&x, t), &tau, j, 1e-3), 1e-12);
        }
    }

    #[test]
    fn rk4_sensitivities_match_central_differences() {
        let m = ControlModel::new(ControlModelParameters::default());
        let tau = InputVector::new(300.0, -150.0, 40.0);
        for x in sample_states() {
            let (_, phi_x, phi_u) = m.step_with_sensitivities(&x, &tau, 0.2, 2);
            for j in 0..6 {
                assert_close(&phi_x, j, &central(|s| m.step(s, &tau, 0.2, 2), &x, j, 1e-6), FD_TOL);
            }
            for j in 0..3 {
                // τ is O(100): step 1e-4 is relative 1e-6.
                assert_close(&phi_u, j, &central(|t| m.step(&x, t, 0.2, 2), &tau, j, 1e-4), 1e-9);
            }
        }
    }

    #[test]
    fn the_sparse_product_equals_the_dense_one() {
        let m = ControlModel::new(ControlModelParameters::default());
        let t = InputMatrix::from_fn(|i, j| (i as f64 - 2.5) * 0.7 + j as f64 * 0.3);
        for x in sample_states() {
            let a = m.state_jacobian(&x);
            assert!((m.jacobian_product(&a, &t) - a * t).amax() < 1e-15);
        }
    }

    #[test]
    fn the_sparse_input_product_equals_the_dense_one() {
        let m = ControlModel::new(ControlModelParameters::default());
        let d = nalgebra::Matrix3::from_fn(|i, j| (i as f64 - 1.5) * 0.9 + j as f64 * 0.4);
        assert_eq!(m.input_product(&d), m.input_jacobian() * d);
    }

    #[test]
    fn the_joint_evaluation_equals_the_separate_ones() {
        let m = ControlModel::new(ControlModelParameters::default());
        let tau = InputVector::new(120.0, -40.0, 7.0);
        for x in sample_states() {
            assert_eq!(m.derivative_and_jacobian(&x, &tau), (m.derivative(&x, &tau), m.state_jacobian(&x)));
        }
    }

    #[test]
    fn forward_mode_tangents_equal_the_sensitivities() {
        let m = ControlModel::new(ControlModelParameters::default());
        let tau = InputVector::new(300.0, -150.0, 40.0);
        for x in sample_states() {
            let (next, phi_x, phi_u) = m.step_with_sensitivities(&x, &tau, 0.2, 2);
            // Block 0: driven, starting at zero → Φ_u. Block 1: not driven, starting at a
            // tangent T → Φ_x T.
            let t = InputMatrix::from_fn(|i, j| (i as f64 - 2.0) * 0.1 + j as f64 * 0.3);
            let mut tangents = [InputMatrix::zeros(), t];
            let after = m.step_with_tangents(&x, &tau, 0.2, 2, &mut tangents, &[true, false]);
            assert_eq!(after, next);
            assert!((tangents[0] - phi_u).amax() < 1e-12 * phi_u.amax().max(1.0));
            assert!((tangents[1] - phi_x * t).amax() < 1e-12 * (phi_x * t).amax().max(1.0));
        }
    }

    #[test]
    fn no_rollout_under_bounded_thrust_leaves_the_kinetic_bound() {
        let m = ControlModel::new(ControlModelParameters::default());
        let tau_max = InputVector::new(400.0, 400.0, 100.0);
        let x0 = state_from_parts([0.0; 3], [1.0, -0.5, 0.3]);
        let bound = m.kinetic_bound(m.kinetic_norm(&x0), &tau_max);
        for tau in [tau_max, -tau_max, InputVector::new(400.0, -400.0, 100.0)] {
            let mut x = x0;
            for _ in 0..2000 {
                // Fine steps: the continuous model's bound, up to RK4's error.
                x = m.step(&x, &tau, 0.2, 20);
                assert!(m.kinetic_norm(&x) <= bound * (1.0 + 1e-6), "{} > {bound}", m.kinetic_norm(&x));
            }
        }
    }

    #[test]
    fn sway_equation_has_the_corrected_sign() {
        // With u, r > 0 and no thrust, the Munk/Coriolis term −m_u u r must push v negative.
        let m = ControlModel::new(ControlModelParameters::default());
        let x = state_from_parts([0.0; 3], [1.0, 0.0, 0.5]);
        let f = m.derivative(&x, &InputVector::zeros());
        assert!((f[V] - (-25.8 * 0.5 / 33.8)).abs() < 1e-15);
    }
}
