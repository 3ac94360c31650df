//! NMPC (paired with the EKF): the nonlinear tracking problem of [`problem`] solved every
//! tick, warm-started from the previous solution shifted by one move, by one of two methods
//! ([`NmpcMethod`]): SQP with a Gauss–Newton Hessian and the exact active-set QP as its
//! subproblem ([`sqp`], ours), or the projected Levenberg–Marquardt method of [`lm`] (the
//! chapter's).
//!
//! **Safeguard against bad local optima** (SQP only): the warm start carries the last tick's
//! local optimum forward, and a far set-point can leave it in a worse basin than a plain start.
//! After the warm-started solve, Φ is evaluated at three cheap cold starts — every move held at
//! u(k−1), every move zero, and every move the brake's input ([`SafetyNet::brake`]) — and if one
//! of them costs less than the solution found, SQP runs again from the cheapest and the better
//! certified result is taken. Such ticks are counted ([`Nmpc::restarts`]).

pub mod lm;
pub mod problem;
pub mod sqp;

pub use lm::{LeastSquares, LevenbergMarquardt, LmReport, LmSettings, OutputLimit};
pub use problem::{JacobianMethod, TrackingResiduals};
pub use sqp::{Hessian, KktResidual, Sqp, SqpReport, SqpSettings};

use super::fallback::{Fallback, SafetyNet};
use super::{ControlInput, ControlOutput, Controller, MpcSettings, Scheme, SolveStatus, YawRateBias};
use crate::clock::Stopwatch;
use crate::model::control_model::ControlModel;
use crate::model::state::InputVector;
use nalgebra::DVector;
use serde::{Deserialize, Serialize};

/// How NMPC solves its problem each tick (`nmpc.method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum NmpcMethod {
    /// SQP to convergence (KKT residual within `nmpc.kkt_tolerance`), with the safeguard.
    Sqp,
    /// The real-time iteration: one SQP step per tick from the shifted solution, applied
    /// uncertified (status `real_time_iteration`, or `solved` when the warm start was already
    /// a KKT point). Linearized at the tick, after its estimate arrives.
    SqpRti,
    /// The real-time iteration split as acados' `SQP_RTI` is ([`sqp`]'s `rti`): linearized at
    /// the predicted next tick after each command is out, and at the tick one QP on the
    /// prepared model moved to the tick's estimate (`real_time_iteration`).
    SqpRtiSplit,
    /// Advanced-step NMPC (Zavala & Biegler, "The advanced-step NMPC controller: Optimality,
    /// stability and robustness", Automatica 45, 2009): SQP to convergence at the predicted
    /// next tick after each command is out, and at the tick the same feedback as
    /// `sqp_rti_split` from that solution — the tangential predictor, exact to first order in
    /// the prediction's error (`real_time_iteration`: the applied step is not certified).
    SqpAdvancedStep,
    /// Levenberg–Marquardt (the chapter's reading, and the default).
    #[default]
    Lm,
}

impl NmpcMethod {
    /// True if the method works for the next tick after each command is out
    /// ([`Controller::prepare`]).
    pub fn prepares(self) -> bool {
        matches!(self, NmpcMethod::SqpRtiSplit | NmpcMethod::SqpAdvancedStep)
    }

    /// The name used in files.
    pub fn name(self) -> &'static str {
        match self {
            NmpcMethod::Sqp => "sqp",
            NmpcMethod::SqpRti => "sqp_rti",
            NmpcMethod::SqpRtiSplit => "sqp_rti_split",
            NmpcMethod::SqpAdvancedStep => "sqp_advanced_step",
            NmpcMethod::Lm => "lm",
        }
    }
}

/// Settings of the NMPC beyond the shared MPC ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NmpcSettings {
    /// Which solver runs.
    pub method: NmpcMethod,
    /// Stopping rules and damping of LM.
    pub lm: LmSettings,
    /// Stopping rules of SQP (`max_iterations` is 1 for the real-time iteration).
    pub sqp: SqpSettings,
    /// Analytic or forward-difference Jacobian.
    pub jacobian: JacobianMethod,
    /// Start from the previous solution shifted by one move (else from u(k−1)).
    pub warm_start: bool,
}

impl Default for NmpcSettings {
    fn default() -> Self {
        Self {
            method: NmpcMethod::Lm,
            lm: LmSettings::default(),
            sqp: SqpSettings::default(),
            jacobian: JacobianMethod::Analytic,
            warm_start: true,
        }
    }
}

/// The NMPC controller.
#[derive(Debug, Clone)]
pub struct Nmpc {
    settings: MpcSettings,
    nmpc: NmpcSettings,
    problem: TrackingResiduals,
    solver: LevenbergMarquardt,
    sqp: Sqp,
    decision: DVector<f64>,
    /// A cold start of the safeguard, and the best solution found so far this tick.
    candidate: DVector<f64>,
    best: DVector<f64>,
    /// Ticks on which the safeguard's cold start won, and whether it did on the last one.
    restarts: u64,
    restarted: bool,
    /// U⁰ of the last solve: the guess it started from, before the box clamps it.
    start: DVector<f64>,
    previous: DVector<f64>,
    has_previous: bool,
    /// The inputs u_j, j < Nu, of the solved plan (3·Nu values), for the fallback chain.
    plan: DVector<f64>,
    lower: DVector<f64>,
    upper: DVector<f64>,
    net: SafetyNet,
    bias: YawRateBias,
    last_report: Option<LmReport>,
    last_sqp: Option<SqpReport>,
    /// The real-time iteration's split ([`Nmpc::prepare`]): the last applied tick's input,
    /// command and yaw-rate bias, whether the next tick is prepared, the preparations' count
    /// and the prepared ticks the feedback refused.
    last_tick: Option<(ControlInput, InputVector, f64)>,
    prepared: bool,
    preparations: u64,
    rejected_feedbacks: u64,
}

impl Nmpc {
    /// Allocates the workspace for the settings' horizon.
    pub fn new(settings: MpcSettings, nmpc: NmpcSettings, model: ControlModel) -> Self {
        let problem = TrackingResiduals::new(settings, model, nmpc.jacobian);
        let n = problem.dimension();
        let limit = OutputLimit {
            max: settings.yaw_rate_max,
            penalty: settings.yaw_rate.penalty(),
            merit: settings.yaw_rate.weights,
        };
        let solver = LevenbergMarquardt::new(nmpc.lm, limit, n, problem.residual_count(), problem.limit_count())
            .with_rounding_stop(problem.is_prestabilized());
        let mut sqp_settings = nmpc.sqp;
        if matches!(nmpc.method, NmpcMethod::SqpRti | NmpcMethod::SqpRtiSplit) {
            sqp_settings.max_iterations = 1;
        }
        let sqp = Sqp::new(sqp_settings, limit, n, problem.residual_count(), problem.limit_count());
        let lower = DVector::from_fn(n, |i, _| settings.limits.lower[i % 3]);
        let upper = DVector::from_fn(n, |i, _| settings.limits.upper[i % 3]);
        Self {
            settings,
            nmpc,
            problem,
            solver,
            sqp,
            decision: DVector::zeros(n),
            candidate: DVector::zeros(n),
            best: DVector::zeros(n),
            restarts: 0,
            restarted: false,
            start: DVector::zeros(n),
            previous: DVector::zeros(n),
            has_previous: false,
            plan: DVector::zeros(n),
            lower,
            upper,
            net: SafetyNet::new(settings, model, None),
            bias: YawRateBias::new(&settings, model),
            last_report: None,
            last_sqp: None,
            last_tick: None,
            prepared: false,
            preparations: 0,
            rejected_feedbacks: 0,
        }
    }

    /// Preparation phases run so far (`sqp_rti_split`, `sqp_advanced_step`; their times are
    /// the callers', who time [`Controller::prepare`]).
    pub fn preparations(&self) -> u64 {
        self.preparations
    }

    /// True if the method prepares each next tick (`sqp_rti_split`, `sqp_advanced_step`).
    pub fn prepares(&self) -> bool {
        self.nmpc.method.prepares()
    }

    /// Prepared ticks the feedback phase refused (the tick too far from the prediction), each
    /// then solved whole.
    pub fn rejected_feedbacks(&self) -> u64 {
        self.rejected_feedbacks
    }

    /// Ticks on which the safeguard's cold start gave a better solution than the warm start.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// True if the safeguard runs (`nmpc.method = "sqp"`).
    pub fn has_safeguard(&self) -> bool {
        self.nmpc.method == NmpcMethod::Sqp
    }

    /// SQP's last subproblem (for cross-checks).
    pub fn sqp_subproblem(&self) -> &crate::control::qp::DenseQp {
        self.sqp.subproblem()
    }

    /// SQP's report of the last solve (`None` with LM).
    pub fn last_sqp_report(&self) -> Option<SqpReport> {
        self.last_sqp
    }

    /// The solve of this tick from the guess in `decision`: (status, iterations).
    fn solve(&mut self, input: &ControlInput) -> (SolveStatus, u32) {
        if self.nmpc.method == NmpcMethod::Lm {
            let report = self.solver.solve(&mut self.problem, &mut self.decision, &self.lower, &self.upper);
            self.last_report = Some(report);
            return (report.status, report.iterations);
        }
        self.restarted = false;
        let mut report = self.sqp.solve(&mut self.problem, &mut self.decision, &self.lower, &self.upper);
        let mut iterations = report.iterations;
        if self.nmpc.method == NmpcMethod::Sqp
            && report.cost.is_finite()
            && self.cheapest_cold_start(input, report.cost)
        {
            {
                self.best.copy_from(&self.decision);
                self.decision.copy_from(&self.candidate);
                let again = self.sqp.solve(&mut self.problem, &mut self.decision, &self.lower, &self.upper);
                iterations += again.iterations;
                let better = again.cost < report.cost
                    && (again.status == SolveStatus::Solved || report.status != SolveStatus::Solved);
                if better {
                    self.restarts += 1;
                    self.restarted = true;
                    report = again;
                } else {
                    self.decision.copy_from(&self.best);
                }
            }
        }
        self.last_sqp = Some(report);
        (report.status, iterations)
    }

    /// The cheapest of the safeguard's cold starts (hold u(k−1), zero, the brake) if it costs
    /// less than `cost`, in `candidate`.
    fn cheapest_cold_start(&mut self, input: &ControlInput, cost: f64) -> bool {
        let brake = self.net.brake(input);
        let mut best = (cost, None);
        for (which, u) in [input.applied_previous, InputVector::zeros(), brake].iter().enumerate() {
            for i in 0..self.candidate.len() {
                self.candidate[i] = u[i % 3].clamp(self.lower[i], self.upper[i]);
            }
            let phi = self.sqp.cost_at(&mut self.problem, &self.candidate);
            if phi < best.0 {
                best = (phi, Some(which));
            }
        }
        let Some(which) = best.1 else { return false };
        let u = [input.applied_previous, InputVector::zeros(), brake][which];
        for i in 0..self.candidate.len() {
            self.candidate[i] = u[i % 3].clamp(self.lower[i], self.upper[i]);
        }
        true
    }

    /// U of the last solve (absolute inputs, N, N, N·m).
    pub fn decision(&self) -> &DVector<f64> {
        &self.decision
    }

    /// The inputs u_j, j < Nu, of the last solved plan (3·Nu values, N, N, N·m): what the
    /// fallback chain replays. With held inputs they are U; pre-stabilized, the fed-back inputs.
    pub fn plan(&self) -> &DVector<f64> {
        &self.plan
    }

    /// U⁰ of the last solve (absolute inputs, N, N, N·m): the warm start (or u(k−1) held)
    /// it began from, before the box clamped it.
    pub fn warm_start(&self) -> &DVector<f64> {
        &self.start
    }

    /// The solver's name, as `nmpc.method` spells it.
    pub fn method(&self) -> &'static str {
        self.nmpc.method.name()
    }

    /// True if the safeguard's cold start replaced the warm-started solution on the last tick.
    pub fn safeguard_acted(&self) -> bool {
        self.restarted
    }

    /// The MPC settings.
    pub fn settings(&self) -> &MpcSettings {
        &self.settings
    }

    /// The residual function as set up for the last tick.
    pub fn problem(&self) -> &TrackingResiduals {
        &self.problem
    }

    /// LM's report of the last solve.
    pub fn last_report(&self) -> Option<LmReport> {
        self.last_report
    }

    /// The residual function as set up for the last tick (for cross-checks).
    pub fn problem_mut(&mut self) -> &mut TrackingResiduals {
        &mut self.problem
    }

    /// Box bounds of the decision.
    pub fn bounds(&self) -> (&DVector<f64>, &DVector<f64>) {
        (&self.lower, &self.upper)
    }

    /// U⁰ of this tick. `carried` is the last tick's feedback at this tick's estimate,
    /// K(ψ̂(k−1))(x̂(k) − x̂(k−1)) (zero for held inputs): the last plan applied
    /// U_{j+1} − K(x − x̂(k−1)) along its prediction, and this tick's feedback is anchored
    /// at x̂(k), so the shifted plan keeps its inputs with U⁰_j = U_{j+1} − carried (exact at
    /// x̂(k), to the heading's change of K further on). Shifting U alone starts a long
    /// pre-stabilized horizon far from its optimum (measured at N = 100: Φ⁰ ≈ 20–50× Φ*).
    fn initial_guess(&mut self, input: &ControlInput, carried: &InputVector) {
        let n = self.decision.len();
        if self.has_previous && self.nmpc.warm_start {
            // Shift: move j of this tick starts from move j+1 of the last one.
            for i in 0..n {
                self.decision[i] = self.previous[(i + 3).min(n - 3 + i % 3)] - carried[i % 3];
            }
        } else {
            for i in 0..n {
                self.decision[i] = input.applied_previous[i % 3];
            }
        }
    }
}

impl Controller for Nmpc {
    fn scheme(&self) -> Scheme {
        Scheme::Nmpc
    }

    fn step(&mut self, input: &ControlInput) -> ControlOutput {
        let prepared = std::mem::take(&mut self.prepared);
        self.last_tick = None;
        if !input.is_finite() {
            return self.net.fallback(input, SolveStatus::NumericalError, 0, 0);
        }
        let yaw_bias = self.bias.update(input);
        if prepared {
            return self.feedback_step(input, yaw_bias);
        }
        self.set_up_tick(input, yaw_bias);
        let clock = Stopwatch::start();
        let (status, iterations) = self.solve(input);
        let solve_ns = clock.elapsed_ns();
        self.finish(input, yaw_bias, status, iterations, solve_ns)
    }

    /// The preparation phase (`nmpc.method = "sqp_rti_split"` or `"sqp_advanced_step"`;
    /// nothing for the other methods): after tick k's command is out, the next tick is
    /// predicted — x̂⁻ = f_d(x̂(k), τ(k)) by the controller's model with d̂(k), the reference
    /// moved one interval on if it moves, u(k−1)⁻ = τ(k) — and the shifted plan is linearized
    /// there (the advanced step first solves the problem there to convergence, from the shifted
    /// plan, and linearizes at its solution with its multipliers), with the sensitivities the
    /// feedback phase moves it by ([`problem`]'s `rebase`). Only after a tick whose own command
    /// was applied (a fallback leaves the next tick to a whole iteration).
    fn prepare(&mut self) -> bool {
        self.prepared = false;
        let Some((input, command, yaw_bias)) = self.last_tick.take() else { return false };
        if !self.nmpc.method.prepares() || !self.has_previous {
            return false;
        }
        let s = self.settings;
        // d̂(k), the newest estimate: the prediction and the prepared model use it.
        self.problem.set_disturbance(&input.disturbance);
        let predicted = crate::model::process::ProcessModel::step(
            self.problem.model(),
            &input.estimate,
            &command,
            s.ts,
            s.substeps,
        );
        let reference = if s.moving_reference {
            crate::model::state::reference_ahead(&input.reference, s.ts)
        } else {
            input.reference
        };
        let carried = self.problem.feedback_at(&predicted);
        self.problem.set_tick(predicted, reference, command, yaw_bias);
        self.initial_guess(&input, &carried);
        self.start.copy_from(&self.decision);
        let solved_there = self.nmpc.method == NmpcMethod::SqpAdvancedStep
            && self.sqp.solve(&mut self.problem, &mut self.decision, &self.lower, &self.upper).cost.is_finite();
        if !solved_there {
            self.decision.copy_from(&self.start);
        }
        let (lower, upper) = (&self.lower, &self.upper);
        self.prepared = self.sqp.prepare(&mut self.problem, &mut self.decision, lower, upper, solved_there).is_ok()
            && self.problem.prepare_rebase(&self.decision, self.sqp.output_multipliers());
        self.preparations += 1;
        true
    }

    fn reset(&mut self) {
        self.has_previous = false;
        self.prepared = false;
        self.last_tick = None;
        self.net.forget();
        self.bias.reset();
    }
}

impl Nmpc {
    /// The problem set to this tick (d̂, x̂, x_ref, u(k−1), the yaw-rate bias) and the solve's
    /// start: the warm start (kept in `start`) for a whole solve.
    fn set_up_tick(&mut self, input: &ControlInput, yaw_bias: f64) {
        let carried = self.problem.feedback_at(&input.estimate);
        self.problem.set_disturbance(&input.disturbance);
        self.problem.set_tick(input.estimate, input.reference, input.applied_previous, yaw_bias);
        self.initial_guess(input, &carried);
        self.start.copy_from(&self.decision);
    }

    /// The feedback phase on a prepared tick: the prepared model moved to this tick's data,
    /// one QP, its step — or, where one rollout shows the tick too far from the prediction for
    /// the prepared model (`nmpc.feedback_tolerance`), the tick solved whole (counted:
    /// [`Nmpc::rejected_feedbacks`]).
    fn feedback_step(&mut self, input: &ControlInput, yaw_bias: f64) -> ControlOutput {
        let clock = Stopwatch::start();
        self.problem.rebase(input.estimate, input.reference, input.applied_previous, yaw_bias);
        self.sqp.observe_tick(&mut self.problem, &self.decision);
        let shift = self.problem.shift();
        let fed_back = self.sqp.feedback(&mut self.decision, &self.lower, &self.upper, shift);
        let (status, iterations) = match fed_back {
            Some(report) => {
                self.last_sqp = Some(report);
                (report.status, report.iterations)
            }
            None => {
                self.rejected_feedbacks += 1;
                self.set_up_tick(input, yaw_bias);
                self.solve(input)
            }
        };
        let solve_ns = clock.elapsed_ns();
        self.finish(input, yaw_bias, status, iterations, solve_ns)
    }

    /// After the solve: the command, or the fallback chain if the solve gave none.
    fn finish(
        &mut self,
        input: &ControlInput,
        yaw_bias: f64,
        status: SolveStatus,
        iterations: u32,
        solve_ns: u64,
    ) -> ControlOutput {
        // The real-time iteration's step is applied as the scheme's own command, uncertified.
        let applied = matches!(status, SolveStatus::Solved | SolveStatus::RealTimeIteration);
        let solved = applied && self.decision.iter().all(|u| u.is_finite());
        if !solved {
            // The last solution no longer fits the vehicle the fallback leaves: start the next
            // solve from what was applied.
            self.has_previous = false;
            return self.net.fallback(input, status, iterations, solve_ns);
        }
        self.previous.copy_from(&self.decision);
        self.has_previous = true;
        self.problem.planned_inputs(&self.decision, self.plan.as_mut_slice());
        self.net.record_inputs(input, self.plan.as_slice());
        let command = self.settings.limits.saturate(&nalgebra::Vector3::new(
            self.decision[0],
            self.decision[1],
            self.decision[2],
        ));
        self.last_tick = Some((*input, command, yaw_bias));
        ControlOutput { command, iterations, status, fallback: Fallback::None, solve_ns }
    }
}
