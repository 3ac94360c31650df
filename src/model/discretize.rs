//! Discrete-time linear models from the continuous Jacobians.
//!
//! Around an operating point (x̂, ū) the controller model is approximated by the affine
//! model ẋ = f(x̂, ū) + A_c (x − x̂) + B_c (τ − ū). Over one interval Ts with τ held this
//! gives x⁺ − x̂ = A_d (x − x̂) + B_d (τ − ū) + d with
//! - Euler (what the chapter implies): A_d = I + Ts·A_c, B_d = Ts·B_c, d = Ts·f(x̂, ū);
//! - zero-order hold (exact for the affine model): A_d = e^{A_c Ts}, Γ = ∫₀^Ts e^{A_c s} ds,
//!   B_d = Γ B_c, d = Γ f(x̂, ū).

use super::state::{InputMatrix, StateMatrix, StateVector};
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
