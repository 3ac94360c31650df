//! Linear MPC (paired with the KF): relinearize at (x̂, u(k−1)), predict the free response
//! with the affine Taylor model, and apply the unconstrained optimum
//!   ΔU* = (Gᵀ Q̄ G + R̄)⁻¹ Gᵀ Q̄ (X_ref − X_free)                       (chapter eq. 3.20)
//! by Cholesky — a linear solve, not the Riccati equation the chapter names. The first move
//! is saturated at application; no constraint enters the optimizer (chapter §3.4: "these
//! constraints are only considered in MPC-RNN and NMPC").

use super::condensed::{CondensedProblem, PredictionModel};
use super::fallback::{Fallback, SafetyNet};
use super::{ControlInput, ControlOutput, Controller, MpcSettings, Scheme, SolveStatus, saturated_command};
use crate::clock::Stopwatch;
use crate::linalg::{cholesky_in_place, cholesky_solve};
use crate::model::control_model::ControlModel;
use nalgebra::{DMatrix, DVector};

/// The linear MPC controller.
#[derive(Debug, Clone)]
pub struct LinearMpc {
    problem: CondensedProblem,
    factor: DMatrix<f64>,
    moves: DVector<f64>,
    net: SafetyNet,
}

impl LinearMpc {
    /// Allocates the workspace for the settings' horizon.
    pub fn new(settings: MpcSettings, model: ControlModel) -> Self {
        let n = 3 * settings.horizon.control;
        Self {
            problem: CondensedProblem::new(settings, model),
            factor: DMatrix::zeros(n, n),
            moves: DVector::zeros(n),
            net: SafetyNet::new(settings, model, None),
        }
    }

    /// ΔU* of the last step (all Nu moves).
    pub fn moves(&self) -> &DVector<f64> {
        &self.moves
    }

    /// The condensed problem of the last step.
    pub fn problem(&self) -> &CondensedProblem {
        &self.problem
    }
}

impl Controller for LinearMpc {
    fn scheme(&self) -> Scheme {
        Scheme::Lmpc
    }

    fn step(&mut self, input: &ControlInput) -> ControlOutput {
        if !input.is_finite() {
            return self.net.fallback(input, SolveStatus::NumericalError, 0, 0);
        }
        self.problem.build(input, PredictionModel::Affine, &[]);
        if !self.problem.is_valid() {
            return self.net.fallback(input, SolveStatus::NumericalError, 0, 0);
        }
        let clock = Stopwatch::start();
        self.factor.copy_from(self.problem.hessian());
        let status = if cholesky_in_place(&mut self.factor) {
            self.moves.copy_from(self.problem.gradient());
            cholesky_solve(&self.factor, &mut self.moves);
            if self.moves.iter().all(|m| m.is_finite()) { SolveStatus::Solved } else { SolveStatus::NumericalError }
        } else {
            SolveStatus::NumericalError
        };
        let solve_ns = clock.elapsed_ns();
        if status != SolveStatus::Solved {
            return self.net.fallback(input, status, 0, solve_ns);
        }
        self.net.record_moves(&input.applied_previous, self.moves.as_slice());
        let settings = *self.problem.settings();
        ControlOutput {
            command: saturated_command(&settings, &input.applied_previous, self.moves.as_slice()),
            iterations: 0,
            status,
            fallback: Fallback::None,
            solve_ns,
        }
    }

    fn reset(&mut self) {
        self.net.forget();
    }
}
