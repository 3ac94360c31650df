//! Linear MPC (paired with the KF): predict the free response with a linear model and apply
//! the unconstrained optimum
//!   ΔU* = (Gᵀ Q̄ G + R̄)⁻¹ Gᵀ Q̄ (X_ref − X_free)                       (chapter eq. 3.20)
//! by Cholesky — a linear solve, not the Riccati equation the chapter names. The first move
//! is saturated at application; no constraint enters the optimizer (chapter §3.4: "these
//! constraints are only considered in MPC-RNN and NMPC").
//!
//! Two readings of "linear MPC" ([`LinearPrediction`]): `Successive` relinearizes at
//! (x̂(k), u(k−1)) every tick and predicts with that affine Taylor model (so it is a
//! Gauss–Newton relative of MPC-RNN); `Fixed` predicts with one linear model, linearized once
//! at an operating point, for the whole run — the chapter's "linear MPC using KF", whose KF
//! filters with the same model.

use super::condensed::{CondensedProblem, PredictionModel};
use super::fallback::{Fallback, SafetyNet};
use super::{ControlInput, ControlOutput, Controller, MpcSettings, Scheme, SolveStatus, saturated_command};
use crate::clock::Stopwatch;
use crate::linalg::{cholesky_in_place, cholesky_solve};
use crate::model::control_model::ControlModel;
use crate::model::discretize::LinearModel;
use nalgebra::{DMatrix, DVector};

/// The model linear MPC predicts with (`lmpc.model`).
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(clippy::large_enum_variant)] // one per controller, built once; never moved in a hot path
pub enum LinearPrediction {
    /// The affine Taylor model at (x̂(k), u(k−1)), relinearized every tick.
    Successive,
    /// One linear model for the whole run (the KF's too).
    Fixed(LinearModel),
}

/// The linear MPC controller.
#[derive(Debug, Clone)]
pub struct LinearMpc {
    problem: CondensedProblem,
    prediction: LinearPrediction,
    factor: DMatrix<f64>,
    moves: DVector<f64>,
    /// The predicted inputs of the pre-stabilized plan (3·Nu), for the fallback chain.
    plan: DVector<f64>,
    net: SafetyNet,
}

impl LinearMpc {
    /// Allocates the workspace for the settings' horizon.
    pub fn new(settings: MpcSettings, model: ControlModel, prediction: LinearPrediction) -> Self {
        let n = 3 * settings.horizon.control;
        Self {
            problem: CondensedProblem::new(settings, model),
            prediction,
            factor: DMatrix::zeros(n, n),
            moves: DVector::zeros(n),
            plan: DVector::zeros(n),
            net: SafetyNet::new(settings, model, None),
        }
    }

    /// The model it predicts with.
    pub fn prediction(&self) -> &LinearPrediction {
        &self.prediction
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
        match &self.prediction {
            LinearPrediction::Successive => self.problem.build(input, PredictionModel::Affine, &[]),
            LinearPrediction::Fixed(linear) => self.problem.build_fixed(input, linear),
        }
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
        if self.problem.is_prestabilized() {
            self.problem.planned_inputs(&input.applied_previous, self.moves.as_slice(), self.plan.as_mut_slice());
            self.net.record_inputs(input, self.plan.as_slice());
        } else {
            self.net.record_moves(input, self.moves.as_slice());
        }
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
