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

    /// The step-response coefficients S_0 … S_{N−1} of the last [`Self::fill`].
    pub fn coefficients(&self) -> &[InputMatrix] {
        &self.coefficients
    }

    /// Sets block (i, l) of G (∂x_{i+1}/∂ΔU_l), for G built from a rollout's tangents.
    #[inline]
    pub fn set_block(&mut self, i: usize, l: usize, block: &InputMatrix) {
        self.matrix.fixed_view_mut::<6, 3>(6 * i, 3 * l).copy_from(block);
    }

    /// Sets the six rows of G for x_{i+1} (∂x_{i+1}/∂ΔU, 6 × 3Nu), for G built from a
    /// pre-stabilized rollout's tangents.
    #[inline]
    pub fn set_rows(&mut self, i: usize, rows: &DMatrix<f64>) {
        self.matrix.rows_mut(6 * i, 6).copy_from(rows);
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
