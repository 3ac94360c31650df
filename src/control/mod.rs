//! The three controllers behind one trait.
//!
//! Each tick a controller receives the estimate x̂(k), the reference and the input u(k−1)
//! that was *applied* over the last interval (not its own last output, so that switching
//! controllers is bumpless), and returns the saturated command τ(k) with its solver
//! statistics.
//!
//! - [`linear_mpc`]: linear MPC, closed form of eq. 3.20 by Cholesky, unconstrained,
//!   saturated at application (paired with the KF);
//! - [`nmpc`]: nonlinear MPC by projected Levenberg–Marquardt (paired with the EKF);
//! - [`rnn`]: MPC-RNN, the linearized QP solved by a one-layer recurrent (simplified dual)
//!   network (paired with the EKF).

pub mod condensed;
pub mod linear_mpc;
pub mod nmpc;
pub mod rnn;

pub use linear_mpc::{LinearMpc, LinearPrediction};
pub use nmpc::{Nmpc, NmpcSettings};
pub use rnn::{MpcRnn, RnnSettings};

use crate::model::discretize::Discretization;
use crate::model::plant::InputLimits;
use crate::model::state::{InputVector, StateVector};
use crate::predict::Horizon;
use serde::{Deserialize, Serialize};
use std::fmt;

/// The controller schemes of the chapter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Scheme {
    /// Linear MPC (closed form) with a KF.
    Lmpc,
    /// Nonlinear MPC by Levenberg–Marquardt with an EKF.
    Nmpc,
    /// MPC-RNN (QP by a recurrent network) with an EKF.
    Rnn,
}

impl Scheme {
    /// All schemes, in the chapter's order.
    pub const ALL: [Scheme; 3] = [Scheme::Lmpc, Scheme::Nmpc, Scheme::Rnn];

    /// A small integer code for fixed-layout samples (0, 1, 2).
    pub fn code(self) -> u32 {
        self as u32
    }

    /// The scheme of [`Self::code`] `code`.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.code() == code)
    }

    /// Parses [`Self::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The short name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Scheme::Lmpc => "lmpc",
            Scheme::Nmpc => "nmpc",
            Scheme::Rnn => "rnn",
        }
    }

    /// The chapter's name of the scheme and its filter.
    pub fn title(self) -> &'static str {
        match self {
            Scheme::Lmpc => "Linear MPC with KF",
            Scheme::Nmpc => "NMPC with EKF",
            Scheme::Rnn => "MPC-RNN with EKF",
        }
    }
}

impl fmt::Display for Scheme {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// How a solve ended. Non-convergence is a status, not an error: the controller always
/// returns a finite, saturated command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// Converged to the solver's tolerance (or solved in closed form).
    Solved,
    /// Stopped at the iteration cap; the last iterate was used.
    MaxIterations,
    /// Stopped at the wall-time budget (realtime mode only); the last iterate was used.
    MaxTime,
    /// The problem has no feasible point (the dual network diverged); a fallback was used.
    Infeasible,
    /// A factorization failed or a non-finite number appeared; a fallback was used.
    NumericalError,
    /// No valid command arrived in time; the plant held τ(k−1) (pipeline only).
    Held,
}

impl SolveStatus {
    /// Every status, in code order.
    pub const ALL: [SolveStatus; 6] = [
        SolveStatus::Solved,
        SolveStatus::MaxIterations,
        SolveStatus::MaxTime,
        SolveStatus::Infeasible,
        SolveStatus::NumericalError,
        SolveStatus::Held,
    ];

    /// The name used in files.
    pub fn name(self) -> &'static str {
        match self {
            SolveStatus::Solved => "solved",
            SolveStatus::MaxIterations => "max_iterations",
            SolveStatus::MaxTime => "max_time",
            SolveStatus::Infeasible => "infeasible",
            SolveStatus::NumericalError => "numerical_error",
            SolveStatus::Held => "held",
        }
    }

    /// Parses [`Self::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The status of [`Self::code`] `code`.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.code() == code)
    }

    /// A small integer code for fixed-layout samples.
    pub fn code(self) -> u32 {
        self as u32
    }
}

impl fmt::Display for SolveStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What a controller sees at tick k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlInput {
    /// The tick k.
    pub tick: u64,
    /// x̂(k) (earth-frame position, body-frame velocity).
    pub estimate: StateVector,
    /// The set-point x_ref the state is driven to (velocities included).
    pub reference: StateVector,
    /// u(k−1), the saturated input applied over the last interval (N, N, N·m).
    pub applied_previous: InputVector,
}

/// What a controller answers at tick k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// τ(k), saturated to the actuator limits (N, N, N·m).
    pub command: InputVector,
    /// Solver iterations (LM iterations, network steps; 0 for the closed form).
    pub iterations: u32,
    /// How the solve ended.
    pub status: SolveStatus,
    /// Wall time of the solver proper (ns); measured, so never part of the trajectory.
    pub solve_ns: u64,
}

/// A controller: a plain struct with a step method, no I/O.
///
/// `step` must not block and, after the first call, must not allocate.
pub trait Controller {
    /// Which scheme this is.
    fn scheme(&self) -> Scheme;
    /// Computes τ(k).
    fn step(&mut self, input: &ControlInput) -> ControlOutput;
    /// Forgets warm starts, as after a restart.
    fn reset(&mut self);
}

/// Settings shared by the three MPC formulations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcSettings {
    /// N and Nu.
    pub horizon: Horizon,
    /// Sampling interval Ts (s).
    pub ts: f64,
    /// diag(Q): weights on (x, y, ψ, u, v, r) errors (per m², m², rad², (m/s)², (m/s)², (rad/s)²).
    pub state_weight: [f64; 6],
    /// diag(R): weights on (Δτ_X, Δτ_Y, Δτ_N) (per N², N², (N·m)²).
    pub input_rate_weight: [f64; 3],
    /// Actuator limits (N, N, N·m).
    pub limits: InputLimits,
    /// Yaw-rate limit |r| ≤ r_max (rad/s), Table 3.1; soft in MPC-RNN, a penalty in NMPC.
    pub yaw_rate_max: f64,
    /// How the linearization is discretized.
    pub discretization: Discretization,
    /// RK4 substeps per interval of the controller model.
    pub substeps: usize,
}

/// One of the three controllers, chosen at run time without a trait object.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
pub enum AnyController {
    /// Linear MPC.
    Lmpc(LinearMpc),
    /// NMPC.
    Nmpc(Nmpc),
    /// MPC-RNN.
    Rnn(MpcRnn),
}

impl AnyController {
    /// Builds the controller of `scheme` (only its own settings are used).
    pub fn new(
        scheme: Scheme,
        mpc: MpcSettings,
        lmpc: LinearPrediction,
        nmpc: NmpcSettings,
        rnn: RnnSettings,
        model: crate::model::ControlModel,
    ) -> Self {
        match scheme {
            Scheme::Lmpc => AnyController::Lmpc(LinearMpc::new(mpc, model, lmpc)),
            Scheme::Nmpc => AnyController::Nmpc(Nmpc::new(mpc, nmpc, model)),
            Scheme::Rnn => AnyController::Rnn(MpcRnn::new(mpc, rnn, model)),
        }
    }

    fn inner(&mut self) -> &mut dyn Controller {
        match self {
            AnyController::Lmpc(c) => c,
            AnyController::Nmpc(c) => c,
            AnyController::Rnn(c) => c,
        }
    }
}

impl Controller for AnyController {
    fn scheme(&self) -> Scheme {
        match self {
            AnyController::Lmpc(_) => Scheme::Lmpc,
            AnyController::Nmpc(_) => Scheme::Nmpc,
            AnyController::Rnn(_) => Scheme::Rnn,
        }
    }

    fn step(&mut self, input: &ControlInput) -> ControlOutput {
        self.inner().step(input)
    }

    fn reset(&mut self) {
        self.inner().reset()
    }
}

impl ControlInput {
    /// True if every number is finite. Controllers answer a non-finite input with
    /// [`ControlOutput::hold`] instead of propagating NaN into their warm starts.
    pub fn is_finite(&self) -> bool {
        self.estimate.iter().chain(self.reference.iter()).chain(self.applied_previous.iter()).all(|v| v.is_finite())
    }
}

impl ControlOutput {
    /// Keep applying u(k−1) (zero if it is not finite either), with status `numerical_error`.
    pub fn hold(input: &ControlInput) -> Self {
        let previous = input.applied_previous;
        let command = if previous.iter().all(|v| v.is_finite()) { previous } else { InputVector::zeros() };
        Self { command, iterations: 0, status: SolveStatus::NumericalError, solve_ns: 0 }
    }
}

/// u(k−1) + Δu(k), saturated: what every scheme applies.
pub(crate) fn saturated_command(settings: &MpcSettings, applied_previous: &InputVector, delta: &[f64]) -> InputVector {
    let raw = applied_previous + InputVector::new(delta[0], delta[1], delta[2]);
    settings.limits.saturate(&raw)
}
