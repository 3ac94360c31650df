//! The step-response dynamic matrix G (see the module docs of [`crate::predict`]).

use super::Horizon;
use crate::model::state::{InputMatrix, StateMatrix};
use nalgebra::DMatrix;

/// G, (6N) × (3Nu), with its workspace; refilled in place every tick.
#[derive(Debug, Clone)]
pub struct StepResponse {
    horizon: Horizon,
    matrix: DMatrix<f64>,
    coefficients: Vec<InputMatrix>,
}

impl StepResponse {
    /// An all-zero G for the horizon.
    pub fn new(horizon: Horizon) -> Self {
        Self {
            horizon,
            matrix: DMatrix::zeros(6 * horizon.prediction, 3 * horizon.control),
            coefficients: vec![InputMatrix::zeros(); horizon.prediction],
        }
    }

    /// The horizon G was built for.
    pub fn horizon(&self) -> Horizon {
        self.horizon
    }

    /// G itself.
    pub fn matrix(&self) -> &DMatrix<f64> {
        &self.matrix
    }

    /// The step-response coefficients S_0 … S_{N−1} ([`Self::fill`]), or the per-step input
    /// sensitivities ([`Self::fill_time_varying`]).
    pub fn coefficients(&self) -> &[InputMatrix] {
        &self.coefficients
    }

    /// Rebuilds G for a time-varying linearization along a trajectory, with
    /// `transitions[i]` = ∂x_{i+1}/∂x_i and `inputs[i]` = ∂x_{i+1}/∂u_i:
    /// block (i, l) = Σ_{q=l..i} (Π_{p=q+1..i} ∂x_{p+1}/∂x_p) ∂x_{q+1}/∂u_q, built by the
    /// recursion block(l, l) = inputs[l], block(i, l) = transitions[i]·block(i−1, l) + inputs[i].
    /// For constant (A_d, B_d) it equals [`Self::fill`].
    pub fn fill_time_varying(&mut self, transitions: &[StateMatrix], inputs: &[InputMatrix]) {
        for l in 0..self.horizon.control {
            let mut block = InputMatrix::zeros();
            for i in 0..self.horizon.prediction {
                if i >= l {
                    block = transitions[i] * block + inputs[i];
                }
                self.matrix.fixed_view_mut::<6, 3>(6 * i, 3 * l).copy_from(&block);
            }
        }
        self.coefficients.copy_from_slice(&inputs[..self.horizon.prediction]);
    }

    /// Rebuilds G from A_d and B_d: S_0 = B_d, S_j = S_{j−1} + A_dʲ B_d.
    pub fn fill(&mut self, a: &StateMatrix, b: &InputMatrix) {
        let mut impulse = *b;
        let mut step = *b;
        self.coefficients[0] = step;
        for j in 1..self.horizon.prediction {
            impulse = a * impulse;
            step += impulse;
            self.coefficients[j] = step;
        }
        for i in 0..self.horizon.prediction {
            for l in 0..self.horizon.control {
                let mut block = self.matrix.fixed_view_mut::<6, 3>(6 * i, 3 * l);
                if i >= l {
                    block.copy_from(&self.coefficients[i - l]);
                } else {
                    block.fill(0.0);
                }
            }
        }
    }
}
