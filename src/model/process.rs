//! The interface the filters and predictors need from a continuous-time model
//! ẋ = f(x, τ), with the RK4 discretization every consumer shares.

use super::rk4::rk4_integrate;
use super::state::{InputMatrix, InputVector, StateMatrix, StateVector};

/// A continuous-time model ẋ = f(x, τ) that is affine in τ.
pub trait ProcessModel {
    /// f(x, τ).
    fn derivative(&self, x: &StateVector, tau: &InputVector) -> StateVector;

    /// A_c = ∂f/∂x at x (independent of τ because f is affine in τ).
    fn state_jacobian(&self, x: &StateVector) -> StateMatrix;

    /// B_c = ∂f/∂τ (constant because f is affine in τ).
    fn input_jacobian(&self) -> InputMatrix;

    /// A T for A = [`Self::state_jacobian`] at some state (a model may exploit A's zeros).
    #[inline]
    fn jacobian_product(&self, a: &StateMatrix, t: &InputMatrix) -> InputMatrix {
        a * t
    }

    /// B_c D for a 3×3 D (a model may exploit B_c's zeros).
    #[inline]
    fn input_product(&self, d: &nalgebra::Matrix3<f64>) -> InputMatrix {
        self.input_jacobian() * d
    }

    /// f(x, τ) and A_c(x) together (a model may share work between them, e.g. sin ψ, cos ψ).
    #[inline]
    fn derivative_and_jacobian(&self, x: &StateVector, tau: &InputVector) -> (StateVector, StateMatrix) {
        (self.derivative(x, tau), self.state_jacobian(x))
    }

    /// x after `ts` seconds with τ held, by `substeps` RK4 steps.
    #[inline]
    fn step(&self, x: &StateVector, tau: &InputVector, ts: f64, substeps: usize) -> StateVector {
        rk4_integrate(|s| self.derivative(s, tau), x, ts, substeps)
    }

    /// The RK4 map of [`Self::step`] together with its exact derivatives Φ_x = ∂x⁺/∂x and
    /// Φ_u = ∂x⁺/∂τ, obtained by differentiating every RK4 stage (chain rule through
    /// k₁…k₄). Jacobians built from it are exact for the discrete predictor, not an Euler
    /// approximation of it.
    fn step_with_sensitivities(
        &self,
        x: &StateVector,
        tau: &InputVector,
        ts: f64,
        substeps: usize,
    ) -> (StateVector, StateMatrix, InputMatrix) {
        let h = ts / substeps as f64;
        let b = self.input_jacobian();
        let mut state = *x;
        let mut phi_x = StateMatrix::identity();
        let mut phi_u = InputMatrix::zeros();
        for _ in 0..substeps {
            let k1 = self.derivative(&state, tau);
            let a1 = self.state_jacobian(&state);
            let k1x = a1 * phi_x;
            let k1u = a1 * phi_u + b;

            let s2 = state + k1 * (0.5 * h);
            let k2 = self.derivative(&s2, tau);
            let a2 = self.state_jacobian(&s2);
            let k2x = a2 * (phi_x + k1x * (0.5 * h));
            let k2u = a2 * (phi_u + k1u * (0.5 * h)) + b;

            let s3 = state + k2 * (0.5 * h);
            let k3 = self.derivative(&s3, tau);
            let a3 = self.state_jacobian(&s3);
            let k3x = a3 * (phi_x + k2x * (0.5 * h));
            let k3u = a3 * (phi_u + k2u * (0.5 * h)) + b;

            let s4 = state + k3 * h;
            let k4 = self.derivative(&s4, tau);
            let a4 = self.state_jacobian(&s4);
            let k4x = a4 * (phi_x + k3x * h);
            let k4u = a4 * (phi_u + k3u * h) + b;

            state += (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
            phi_x += (k1x + (k2x + k3x) * 2.0 + k4x) * (h / 6.0);
            phi_u += (k1u + (k2u + k3u) * 2.0 + k4u) * (h / 6.0);
        }
        (state, phi_x, phi_u)
    }

    /// The RK4 map of [`Self::step`] in forward mode: on entry `tangents[l]` holds ∂x/∂p_l for
    /// parameter blocks p_l of three values each; τ depends on p_l with ∂τ/∂p_l = I where
    /// `driven[l]` and not at all elsewhere. On return `tangents[l]` holds ∂x⁺/∂p_l, the exact
    /// derivative of the RK4 map (the chain rule through k₁…k₄, as in
    /// [`Self::step_with_sensitivities`]), at the cost of one 6×6·6×3 product per stage and
    /// block — instead of forming Φ_x with 6×6·6×6 products. Blocks that are zero and not
    /// driven are skipped.
    fn step_with_tangents(
        &self,
        x: &StateVector,
        tau: &InputVector,
        ts: f64,
        substeps: usize,
        tangents: &mut [InputMatrix],
        driven: &[bool],
    ) -> StateVector {
        let b = self.input_jacobian();
        rk4_tangents(self, x, tau, ts, substeps, tangents, |l| driven[l].then_some(b))
    }

    /// Like [`Self::step_with_tangents`], with ∂τ/∂p_l = `inputs[l]` (3×3, held over the step)
    /// instead of I or 0: for an input that feeds back the state, τ = w − K(x − x̂), whose
    /// derivative C_l − K·(∂x/∂p_l) the caller forms at the start of the step.
    fn step_with_input_tangents(
        &self,
        x: &StateVector,
        tau: &InputVector,
        ts: f64,
        substeps: usize,
        tangents: &mut [InputMatrix],
        inputs: &[nalgebra::Matrix3<f64>],
    ) -> StateVector {
        rk4_tangents(self, x, tau, ts, substeps, tangents, |l| {
            let input = self.input_product(&inputs[l]);
            (!input.iter().all(|v| *v == 0.0)).then_some(input)
        })
    }
}

/// The RK4 map with forward-mode tangents shared by [`ProcessModel::step_with_tangents`] and
/// [`ProcessModel::step_with_input_tangents`]: `input(l)` is ∂ẋ/∂p_l through τ (B·∂τ/∂p_l),
/// `None` for none; a tangent that is zero and not driven is skipped.
fn rk4_tangents<M: ProcessModel + ?Sized>(
    model: &M,
    x: &StateVector,
    tau: &InputVector,
    ts: f64,
    substeps: usize,
    tangents: &mut [InputMatrix],
    input: impl Fn(usize) -> Option<InputMatrix>,
) -> StateVector {
    let h = ts / substeps as f64;
    let mut state = *x;
    for _ in 0..substeps {
        let (k1, a1) = model.derivative_and_jacobian(&state, tau);
        let (k2, a2) = model.derivative_and_jacobian(&(state + k1 * (0.5 * h)), tau);
        let (k3, a3) = model.derivative_and_jacobian(&(state + k2 * (0.5 * h)), tau);
        let (k4, a4) = model.derivative_and_jacobian(&(state + k3 * h), tau);
        let stages = [a1, a2, a3, a4];
        for (l, t) in tangents.iter_mut().enumerate() {
            let drive = input(l);
            if drive.is_none() && t.iter().all(|v| *v == 0.0) {
                continue;
            }
            let input = drive.unwrap_or_else(InputMatrix::zeros);
            let d1 = model.jacobian_product(&stages[0], t) + input;
            let d2 = model.jacobian_product(&stages[1], &(*t + d1 * (0.5 * h))) + input;
            let d3 = model.jacobian_product(&stages[2], &(*t + d2 * (0.5 * h))) + input;
            let d4 = model.jacobian_product(&stages[3], &(*t + d3 * h)) + input;
            *t += (d1 + (d2 + d3) * 2.0 + d4) * (h / 6.0);
        }
        state += (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
    }
    state
}
