//! Discrete-time linear models from the continuous Jacobians.
//!
//! Around an operating point (x̂, ū) the controller model is approximated by the affine
//! model ẋ = f(x̂, ū) + A_c (x − x̂) + B_c (τ − ū). Over one interval Ts with τ held this
//! gives x⁺ − x̂ = A_d (x − x̂) + B_d (τ − ū) + d with
//! - Euler (what the chapter implies): A_d = I + Ts·A_c, B_d = Ts·B_c, d = Ts·f(x̂, ū);
//! - zero-order hold (exact for the affine model): A_d = e^{A_c Ts}, Γ = ∫₀^Ts e^{A_c s} ds,
//!   B_d = Γ B_c, d = Γ f(x̂, ū).
//!
//! [`LinearModel`] is such a model fixed once, at one operating point, for a whole run: the
//! linear model of linear MPC's `fixed` reading and of its linear KF.

use super::process::ProcessModel;
use super::state::{InputMatrix, InputVector, StateMatrix, StateVector, state_difference};
use nalgebra::SMatrix;
use serde::{Deserialize, Serialize};

/// How a continuous linearization becomes a discrete one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Discretization {
    /// Forward Euler, A_d = I + Ts·A_c (the chapter's choice).
    #[default]
    Euler,
    /// Zero-order hold through the matrix exponential.
    Zoh,
}

/// The affine discrete model x⁺ − x̂ = A_d (x − x̂) + B_d (τ − ū) + d.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscreteModel {
    /// A_d (dimensionless, per interval).
    pub a: StateMatrix,
    /// B_d (state units per N or N·m).
    pub b: InputMatrix,
    /// d, the state change over one interval if x = x̂ and τ = ū.
    pub offset: StateVector,
}

/// Discretizes ẋ = f0 + A_c (x − x̂) + B_c (τ − ū) over `ts` seconds.
pub fn discretize(
    a_c: &StateMatrix,
    b_c: &InputMatrix,
    f0: &StateVector,
    ts: f64,
    method: Discretization,
) -> DiscreteModel {
    match method {
        Discretization::Euler => DiscreteModel { a: StateMatrix::identity() + a_c * ts, b: b_c * ts, offset: f0 * ts },
        Discretization::Zoh => {
            // exp([[A, I], [0, 0]]·Ts) = [[e^{A Ts}, Γ], [0, I]] (Van Loan 1978, Thm. 1).
            let mut block = Block12::zeros();
            block.fixed_view_mut::<6, 6>(0, 0).copy_from(&(a_c * ts));
            block.fixed_view_mut::<6, 6>(0, 6).copy_from(&(StateMatrix::identity() * ts));
            let e = expm(&block);
            let a = e.fixed_view::<6, 6>(0, 0).into_owned();
            let gamma = e.fixed_view::<6, 6>(0, 6).into_owned();
            DiscreteModel { a, b: gamma * b_c, offset: gamma * f0 }
        }
    }
}

/// The controller model linearized once, at the operating point (x̄, ū), and discretized:
///   x⁺ = x̄ + A_d (x − x̄) + B_d (τ − ū) + d,
/// with (A_d, B_d, d) from [`discretize`] at (x̄, ū). Nothing in it depends on the state it is
/// applied to: it is the one linear model that the `fixed` linear MPC predicts with and its
/// linear KF filters with (Φ = A_d, Γ = B_d).
///
/// At an equilibrium of the vehicle (ν̄ = 0, ū = 0) f(x̄, ū) = 0, so d = 0; and since f does not
/// depend on (x, y), nor on ψ when ν = 0, the first three columns of A_d are unit columns,
/// A_d x̄ = x̄, and the model is the chapter's eq. 3.18 with constant matrices, x⁺ = A_d x + B_d τ.
///
/// The nonlinear model is 2π-periodic in ψ, its linearization is not where ψ enters other
/// rows (ν̄ ≠ 0): a state should be brought to the heading branch of ψ̄ first ([`Self::near`]).
/// At ν̄ = 0 a 2π shift of ψ passes through unchanged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearModel {
    /// x̄, the state linearized at.
    pub state: StateVector,
    /// ū, the input linearized at (N, N, N·m).
    pub input: InputVector,
    /// (A_d, B_d, d) at (x̄, ū).
    pub discrete: DiscreteModel,
}

impl LinearModel {
    /// Linearizes `model` at (x̄, ū) and discretizes over `ts` with `method`.
    pub fn at(
        model: &impl ProcessModel,
        state: StateVector,
        input: InputVector,
        ts: f64,
        method: Discretization,
    ) -> Self {
        let discrete = discretize(
            &model.state_jacobian(&state),
            &model.input_jacobian(),
            &model.derivative(&state, &input),
            ts,
            method,
        );
        Self { state, input, discrete }
    }

    /// x⁺ from x with τ held over one interval (linear in x, no heading wrapped).
    #[inline]
    pub fn step(&self, x: &StateVector, tau: &InputVector) -> StateVector {
        let d = &self.discrete;
        self.state + d.a * (x - self.state) + d.b * (tau - self.input) + d.offset
    }

    /// Γ(ψ̄) d: the input disturbance d = (d_X, d_Y earth frame, d_N) as the body-frame
    /// input it adds, at the heading linearized at — the linearization of Γ(ψ) d at d̄ = 0
    /// (see [`super::control_model::disturbance_force`]). The `fixed` linear model, its KF
    /// and its MPC all take d this way: x⁺ = x̄ + A_d (x − x̄) + B_d (τ + Γ(ψ̄) d − ū) + c.
    pub fn disturbance_input(&self, d: &InputVector) -> InputVector {
        let (s, c) = self.state[super::state::PSI].sin_cos();
        super::control_model::disturbance_force(d, s, c)
    }

    /// x with its heading moved by a multiple of 2π to within π of ψ̄.
    #[inline]
    pub fn near(&self, x: &StateVector) -> StateVector {
        self.state + state_difference(x, &self.state)
    }
}

/// A 12×12 matrix: the Van Loan block [[A, I], [0, 0]] of the ZOH discretization.
pub type Block12 = SMatrix<f64, 12, 12>;

/// The matrix exponential by scaling and squaring with a diagonal (6, 6) Padé approximant
/// (Moler & Van Loan 2003, "Nineteen dubious ways", method 3). The argument is scaled so
/// that ‖A/2^s‖₁ ≤ 0.5, where the (6, 6) approximant's relative error is below 1e-16.
pub fn expm(m: &Block12) -> Block12 {
    let norm1 = (0..12).map(|j| m.column(j).abs().sum()).fold(0.0, f64::max);
    let squarings = if norm1 > 0.5 { (norm1 / 0.5).log2().ceil() as i32 } else { 0 };
    let x = m / 2f64.powi(squarings);
    const P: usize = 6;
    let mut c = 1.0;
    let mut power = Block12::identity();
    let mut numerator = Block12::identity();
    let mut denominator = Block12::identity();
    for k in 1..=P {
        c *= (P - k + 1) as f64 / (k * (2 * P - k + 1)) as f64;
        power *= x;
        numerator += power * c;
        if k % 2 == 0 {
            denominator += power * c;
        } else {
            denominator -= power * c;
        }
    }
    // The denominator is close to I for ‖x‖ ≤ 0.5, so LU never fails here.
    let mut e = denominator.lu().solve(&numerator).unwrap_or(numerator);
    for _ in 0..squarings {
        e = e * e;
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::control_model::{ControlModel, ControlModelParameters};
    use crate::model::process::ProcessModel;
    use crate::model::rk4::rk4_integrate;
    use crate::model::state::{InputVector, state_from_parts};

    #[test]
    fn expm_of_a_rotation_generator_is_a_rotation() {
        // exp of six 2×2 generators [[0, −w], [w, 0]] on the diagonal is six rotations.
        let mut m = Block12::zeros();
        let mut expected = Block12::zeros();
        for k in 0..6 {
            let w = 0.4 + 0.9 * k as f64;
            m[(2 * k, 2 * k + 1)] = -w;
            m[(2 * k + 1, 2 * k)] = w;
            expected[(2 * k, 2 * k)] = w.cos();
            expected[(2 * k, 2 * k + 1)] = -w.sin();
            expected[(2 * k + 1, 2 * k)] = w.sin();
            expected[(2 * k + 1, 2 * k + 1)] = w.cos();
        }
        let e = expm(&m);
        assert!((e - expected).amax() < 1e-14, "{}", (e - expected).amax());
    }

    #[test]
    fn zoh_matches_fine_integration_of_the_affine_model() {
        // Reference: RK4 with 2000 substeps of the same affine ODE; its error is
        // O((Ts/2000)^4) ≈ 1e-17, far below the 1e-11 tolerance.
        let model = ControlModel::new(ControlModelParameters::default());
        let xhat = state_from_parts([1.0, -2.0, 0.6], [1.1, -0.4, 0.7]);
        let ubar = InputVector::new(200.0, -100.0, 30.0);
        let a = model.state_jacobian(&xhat);
        let b = model.input_jacobian();
        let f0 = model.derivative(&xhat, &ubar);
        let ts = 0.2;
        let d = discretize(&a, &b, &f0, ts, Discretization::Zoh);
        let x0 = xhat + state_from_parts([0.1, 0.2, -0.1], [0.3, 0.1, -0.2]);
        let tau = ubar + InputVector::new(50.0, 20.0, -10.0);
        let affine = |x: &StateVector| f0 + a * (x - xhat) + b * (tau - ubar);
        let reference = rk4_integrate(affine, &x0, ts, 2000);
        let predicted = xhat + d.a * (x0 - xhat) + d.b * (tau - ubar) + d.offset;
        assert!((predicted - reference).amax() < 1e-11, "{}", (predicted - reference).amax());
    }

    #[test]
    fn a_linear_model_at_an_equilibrium_is_x_plus_equals_a_x_plus_b_u() {
        // At (η̄, ν̄ = 0), ū = 0: f = 0, and the first three columns of A_d are unit columns, so
        // the affine model collapses to the chapter's x⁺ = A x + B u for any state.
        let model = ControlModel::new(ControlModelParameters::default());
        let point = state_from_parts([1.0, -2.0, 0.3], [0.0; 3]);
        for method in [Discretization::Euler, Discretization::Zoh] {
            let lin = LinearModel::at(&model, point, InputVector::zeros(), 0.2, method);
            assert_eq!(lin.discrete.offset, StateVector::zeros());
            let x = state_from_parts([4.0, 3.0, -2.5], [1.2, -0.4, 0.9]);
            let u = InputVector::new(50.0, -20.0, 3.0);
            let plain = lin.discrete.a * x + lin.discrete.b * u;
            assert!((lin.step(&x, &u) - plain).amax() < 1e-14, "{method:?}");
        }
    }

    #[test]
    fn near_moves_the_heading_to_the_operating_points_branch() {
        // Away from an equilibrium ψ enters the position rows, so a state 2π away must be
        // brought back before stepping: the step of the moved state equals the step of the
        // state on ψ̄'s branch.
        let model = ControlModel::new(ControlModelParameters::default());
        let point = state_from_parts([0.0, 0.0, 3.0], [1.0, 0.5, 0.2]);
        let lin = LinearModel::at(&model, point, InputVector::zeros(), 0.2, Discretization::Euler);
        let x = state_from_parts([0.5, 0.2, -3.0], [0.8, 0.1, 0.1]);
        let same = state_from_parts([0.5, 0.2, -3.0 + std::f64::consts::TAU], [0.8, 0.1, 0.1]);
        assert!((lin.near(&x) - same).amax() < 1e-15);
        let u = InputVector::zeros();
        assert!((lin.step(&lin.near(&x), &u) - lin.step(&same, &u)).amax() < 1e-15);
        assert!((lin.step(&x, &u) - lin.step(&same, &u)).amax() > 1.0, "ψ matters here");
    }

    #[test]
    fn euler_is_first_order_in_ts() {
        let model = ControlModel::new(ControlModelParameters::default());
        let xhat = state_from_parts([0.0, 0.0, 0.3], [0.8, 0.2, 0.4]);
        let a = model.state_jacobian(&xhat);
        let b = model.input_jacobian();
        let f0 = model.derivative(&xhat, &InputVector::zeros());
        let gap = |ts: f64| {
            let e = discretize(&a, &b, &f0, ts, Discretization::Euler);
            let z = discretize(&a, &b, &f0, ts, Discretization::Zoh);
            (e.a - z.a).amax()
        };
        // The gap is Ts²A²/2 + O(Ts³): halving Ts must quarter it.
        let ratio = gap(0.02) / gap(0.01);
        assert!((ratio - 4.0).abs() < 0.1, "ratio {ratio}");
    }
}
