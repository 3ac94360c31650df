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
//!   network (paired with the EKF), and MPC-QP, the same QP solved exactly by a dual
//!   active-set method ([`qp`]).
//!
//! A failed solve never leaves the vehicle with a stale command: [`fallback`] is the chain
//! every scheme shares.

pub mod condensed;
pub mod fallback;
pub mod linear_mpc;
pub mod nmpc;
pub mod qp;
pub mod rnn;
pub mod terminal;

pub use fallback::Fallback;
pub use linear_mpc::{LinearMpc, LinearPrediction};
pub use nmpc::{Nmpc, NmpcSettings};
pub use rnn::{MpcRnn, QpSolver, RnnSettings};
pub use terminal::{TerminalCost, TerminalCostKind};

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
    /// MPC-QP: MPC-RNN's QP solved exactly by a dual active-set method, with an EKF.
    Qp,
}

impl Scheme {
    /// All schemes: the chapter's three in its order, then MPC-QP.
    pub const ALL: [Scheme; 4] = [Scheme::Lmpc, Scheme::Nmpc, Scheme::Rnn, Scheme::Qp];

    /// A small integer code for fixed-layout samples (0, 1, 2, 3).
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
            Scheme::Qp => "qp",
        }
    }

    /// The chapter's name of the scheme and its filter.
    pub fn title(self) -> &'static str {
        match self {
            Scheme::Lmpc => "Linear MPC with KF",
            Scheme::Nmpc => "NMPC with EKF",
            Scheme::Rnn => "MPC-RNN with EKF",
            Scheme::Qp => "MPC-QP, active set, with EKF",
        }
    }
}

impl fmt::Display for Scheme {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// How a solve ended. Non-convergence is a status, not an error: the controller always
/// returns a finite, saturated command — from the fallback chain when the solve failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// Converged to the solver's tolerance (or solved in closed form).
    Solved,
    /// Stopped at the iteration cap, not within tolerance of the optimum (a fallback acted).
    MaxIterations,
    /// Stopped at the wall-time budget (realtime mode only; a fallback acted).
    MaxTime,
    /// The problem has no feasible point (a fallback acted).
    Infeasible,
    /// A factorization failed or a non-finite number appeared, in the problem or the input
    /// (a fallback acted).
    NumericalError,
    /// No valid command arrived in time; the plant held τ(k−1) (pipeline only).
    Held,
    /// One real-time SQP iteration (`nmpc.method = "sqp_rti"`, or the feedback phase of
    /// `sqp_rti_split` and `sqp_advanced_step`) was applied as the scheme's command without a
    /// convergence check: not a failure (no fallback acted), not certified.
    RealTimeIteration,
}

impl SolveStatus {
    /// Every status, in code order.
    pub const ALL: [SolveStatus; 7] = [
        SolveStatus::Solved,
        SolveStatus::MaxIterations,
        SolveStatus::MaxTime,
        SolveStatus::Infeasible,
        SolveStatus::NumericalError,
        SolveStatus::Held,
        SolveStatus::RealTimeIteration,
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
            SolveStatus::RealTimeIteration => "real_time_iteration",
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
    /// d̂(k), the input-disturbance estimate (N, N earth frame, N·m body frame) every
    /// prediction adds through Γ(ψ) ([`crate::model::ControlModel::with_disturbance`]); zero
    /// with `estimator.disturbance = "none"`.
    pub disturbance: InputVector,
}

/// The steady-state target of offset-free MPC (Muske & Badgwell 2002; Pannocchia & Rawlings
/// 2003, eq. 13; Pannocchia, Gabiccini & Artoni 2015, §3): the model's equilibrium whose
/// tracked outputs (x, y, ψ) are the reference, under the disturbance estimate d̂,
///   x_s = f_d(x_s, u_s) ⇔ ν_s = 0 and u_s + Γ(ψ_ref) d̂ = 0,   H x_s = η_ref
/// (at rest the kinematics, the Coriolis terms and the damping vanish, so the equations are
/// solved in closed form, for the nonlinear model and for any of its linearizations alike).
/// The schemes' costs weigh x − x_s and Δu, never u − u_s, so x_s is what the prediction is
/// driven to for a set-point (a moving reference is tracked along its path instead, and x_s
/// does not apply) and u_s, the input that holds it, is the brake's feed-forward
/// ([`fallback`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SteadyTarget {
    /// x_s = (η_ref, 0).
    pub state: StateVector,
    /// u_s = −Γ(ψ_ref) d̂ (N, N, N·m).
    pub input: InputVector,
}

impl SteadyTarget {
    /// The target for `reference` under `disturbance`.
    pub fn new(reference: &StateVector, disturbance: &InputVector) -> Self {
        let mut state = *reference;
        state.fixed_rows_mut::<3>(crate::model::state::U).fill(0.0);
        let (s, c) = reference[crate::model::state::PSI].sin_cos();
        let input = -crate::model::control_model::disturbance_force(disturbance, s, c);
        Self { state, input }
    }
}

/// The reference x_ref(k) of every tick: a set-point held, or (`moving`) the start state
/// carried along by its own velocity ([`crate::model::state::reference_ahead`]), which is
/// also how the controllers extend x_ref(k) over their horizon.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferencePath {
    start: StateVector,
    moving: bool,
    ts: f64,
}

impl ReferencePath {
    /// The path from x_ref(0) = `start`, sampled every `ts` seconds.
    pub fn new(start: StateVector, moving: bool, ts: f64) -> Self {
        Self { start, moving, ts }
    }

    /// x_ref(k).
    pub fn at(&self, tick: u64) -> StateVector {
        if self.moving { crate::model::state::reference_ahead(&self.start, tick as f64 * self.ts) } else { self.start }
    }

    /// True for a line or circle.
    pub fn is_moving(&self) -> bool {
        self.moving
    }
}

/// What a controller answers at tick k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// τ(k), saturated to the actuator limits (N, N, N·m).
    pub command: InputVector,
    /// Solver iterations (LM iterations, network steps; 0 for the closed form).
    pub iterations: u32,
    /// How the scheme's own solve ended.
    pub status: SolveStatus,
    /// Which fallback produced `command` ([`Fallback::None`] exactly when `status` is solved or
    /// real_time_iteration: the scheme's own command).
    pub fallback: Fallback,
    /// Wall time of the solver proper, fallback solves included (ns); measured, so never
    /// part of the trajectory.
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
    /// Work for the next tick that needs nothing from it, run after this tick's command is
    /// out so that the next tick waits only for the rest: the real-time iteration's
    /// preparation phase (Diehl, Bock & Schlöder 2005). Nothing by default.
    /// True if it did any (its time is then the next tick's preparation time).
    fn prepare(&mut self) -> bool {
        false
    }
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
    /// Yaw-rate limit |r| ≤ r_max (rad/s), Table 3.1.
    pub yaw_rate_max: f64,
    /// How the limit enters MPC-RNN's and MPC-QP's QP and NMPC's subproblems.
    pub yaw_rate: YawRateConstraint,
    /// Correct the predicted yaw rates of the limit by the model's last one-step error
    /// ([`YawRateBias`]).
    pub yaw_rate_bias: bool,
    /// T_b (s): the braking fallback decays the velocities with this time constant.
    pub brake_time_constant: f64,
    /// ρ: the shifted-plan fallback's trust region, ‖x̂(k) − x_p(k)‖_Q ≤ ρ (√ of the stage
    /// cost's units; [`fallback`]).
    pub plan_trust_radius: f64,
    /// How the linearization is discretized.
    pub discretization: Discretization,
    /// RK4 substeps per interval of the controller model.
    pub substeps: usize,
    /// The reference moves (`scenario.reference` = line or circle): the prediction of x(k+i)
    /// is compared with the reference i intervals on, [`crate::model::state::reference_ahead`]
    /// of x_ref(k), not with x_ref(k) itself.
    pub moving_reference: bool,
    /// Predict with the pre-stabilizing feedback u_i = w_i − K(x_i − x̂)
    /// ([`crate::predict::feedback`]): in linear MPC's and the QP schemes' condensed problems
    /// and in NMPC's rollout.
    pub prestabilize: bool,
    /// The terminal cost added to J ([`terminal`]): applied at ticks whose reference is at
    /// rest, in every scheme.
    pub terminal_cost: TerminalCostKind,
}

impl MpcSettings {
    /// The reference for the prediction of x(k + i), on the heading branch nearest x̂(k).
    #[inline]
    pub fn reference_for_step(&self, reference: &StateVector, estimate: &StateVector, i: usize) -> StateVector {
        if self.moving_reference {
            let ahead = crate::model::state::reference_ahead(reference, i as f64 * self.ts);
            crate::model::state::reference_near(&ahead, estimate)
        } else {
            crate::model::state::reference_near(reference, estimate)
        }
    }
}

/// How the yaw-rate limit |r_i| ≤ r_max over the prediction enters the optimizers.
///
/// Soft (the default): an exact penalty on each step's excess v_i = max(0, |r_i| − r_max),
/// ρ₁v_i + ρ₂v_i² — equivalently a slack s_i ≥ 0, |r_i| ≤ r_max + s_i, with that cost. With ρ₁
/// above the largest multiplier of the hard-constrained problem, v = 0 whenever the prediction
/// model can hold the limit (the exact-penalty theorem, Fletcher 1987 §14.3; for MPC Kerrigan
/// & Maciejowski 2000), and when it cannot the excess is spread at the least ℓ1 + ℓ2 cost; ρ₂
/// keeps the problem strictly convex. Hard: rows the problem may be infeasible with, and the
/// fallback chain takes over; NMPC still judges its steps by the penalty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YawRateConstraint {
    /// ρ₁ (per rad/s) and ρ₂ (per (rad/s)²).
    pub weights: qp::SoftPenalty,
    /// Hard rows instead of the penalty.
    pub hard: bool,
}

impl YawRateConstraint {
    /// The penalty of a soft row, `None` for hard rows.
    pub fn penalty(self) -> Option<qp::SoftPenalty> {
        (!self.hard).then_some(self.weights)
    }
}

/// The controller model's last one-step error in the yaw rate, d(k) = r̂(k) − r(k | k−1)
/// with r(k | k−1) the model's prediction from x̂(k−1) under the applied u(k−1): added to every
/// predicted yaw rate of the limit (not of the cost), as DMC's output-disturbance estimate
/// (Cutler & Ramaker 1980; Maciejowski 2002, §2.3) is, assumed constant over the horizon. The
/// diagonal model misses the plant's sway–yaw coupling (M₂₃, D₂₃, the m₂₃ r u Coriolis term),
/// so a limit held exactly by the model is exceeded by the plant by that error; with the
/// correction the plant's yaw rate stays near the limit itself. The coupled model
/// (`model.structure = "coupled"`) has that coupling; its one-step error is left to noise,
/// current and the linearization. Zero after a reset, a skipped
/// tick, or a non-finite number.
#[derive(Debug, Clone)]
pub struct YawRateBias {
    model: crate::model::ControlModel,
    ts: f64,
    substeps: usize,
    enabled: bool,
    previous: Option<(u64, StateVector, InputVector)>,
}

impl YawRateBias {
    /// The correction for `settings` (zero throughout unless `settings.yaw_rate_bias`).
    pub fn new(settings: &MpcSettings, model: crate::model::ControlModel) -> Self {
        Self { model, ts: settings.ts, substeps: settings.substeps, enabled: settings.yaw_rate_bias, previous: None }
    }

    /// d(k) for this tick's input (which must be finite), remembering x̂(k) (and d̂(k), which
    /// the model predicts with) for the next.
    pub fn update(&mut self, input: &ControlInput) -> f64 {
        use crate::model::process::ProcessModel;
        let bias = match self.previous {
            Some((tick, x, d)) if self.enabled && tick + 1 == input.tick => {
                let model = self.model.with_disturbance(&d);
                let predicted = model.step(&x, &input.applied_previous, self.ts, self.substeps);
                let d = input.estimate[crate::model::state::R] - predicted[crate::model::state::R];
                if d.is_finite() { d } else { 0.0 }
            }
            _ => 0.0,
        };
        self.previous = Some((input.tick, input.estimate, input.disturbance));
        bias
    }

    /// Forgets x̂(k−1).
    pub fn reset(&mut self) {
        self.previous = None;
    }
}

/// One of the four controllers, chosen at run time without a trait object.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
pub enum AnyController {
    /// Linear MPC.
    Lmpc(LinearMpc),
    /// NMPC.
    Nmpc(Nmpc),
    /// MPC-RNN.
    Rnn(MpcRnn),
    /// MPC-QP.
    Qp(MpcRnn),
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
            Scheme::Rnn => AnyController::Rnn(MpcRnn::new(mpc, rnn, model, QpSolver::Network)),
            Scheme::Qp => AnyController::Qp(MpcRnn::new(mpc, rnn, model, QpSolver::ActiveSet)),
        }
    }

    fn inner(&mut self) -> &mut dyn Controller {
        match self {
            AnyController::Lmpc(c) => c,
            AnyController::Nmpc(c) => c,
            AnyController::Rnn(c) | AnyController::Qp(c) => c,
        }
    }

    /// The QP controller (MPC-RNN or MPC-QP), if this is one.
    pub fn qp_controller(&self) -> Option<&MpcRnn> {
        match self {
            AnyController::Rnn(c) | AnyController::Qp(c) => Some(c),
            _ => None,
        }
    }

    /// The NMPC, if this is one.
    pub fn nmpc_controller(&self) -> Option<&Nmpc> {
        match self {
            AnyController::Nmpc(c) => Some(c),
            _ => None,
        }
    }
}

impl Controller for AnyController {
    fn scheme(&self) -> Scheme {
        match self {
            AnyController::Lmpc(_) => Scheme::Lmpc,
            AnyController::Nmpc(_) => Scheme::Nmpc,
            AnyController::Rnn(_) => Scheme::Rnn,
            AnyController::Qp(_) => Scheme::Qp,
        }
    }

    fn step(&mut self, input: &ControlInput) -> ControlOutput {
        self.inner().step(input)
    }

    fn prepare(&mut self) -> bool {
        self.inner().prepare()
    }

    fn reset(&mut self) {
        self.inner().reset()
    }
}

impl ControlInput {
    /// True if every number is finite. Controllers answer a non-finite input with
    /// `numerical_error` and the fallback chain, without touching their warm starts.
    pub fn is_finite(&self) -> bool {
        self.estimate
            .iter()
            .chain(self.reference.iter())
            .chain(self.applied_previous.iter())
            .chain(self.disturbance.iter())
            .all(|v| v.is_finite())
    }
}

/// u(k−1) + Δu(k), saturated: what every scheme applies.
pub(crate) fn saturated_command(settings: &MpcSettings, applied_previous: &InputVector, delta: &[f64]) -> InputVector {
    let raw = applied_previous + InputVector::new(delta[0], delta[1], delta[2]);
    settings.limits.saturate(&raw)
}
