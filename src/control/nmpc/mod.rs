//! NMPC (paired with the EKF): the nonlinear tracking problem of [`problem`] solved every
//! tick by the projected Levenberg–Marquardt method of [`lm`], warm-started from the
//! previous solution shifted by one move.

pub mod lm;
pub mod problem;

pub use lm::{LeastSquares, LevenbergMarquardt, LmReport, LmSettings, OutputLimit};
pub use problem::{JacobianMethod, TrackingResiduals};

use super::fallback::{Fallback, SafetyNet};
use super::{ControlInput, ControlOutput, Controller, MpcSettings, Scheme, SolveStatus, YawRateBias};
use crate::clock::Stopwatch;
use crate::model::control_model::ControlModel;
use crate::model::state::InputVector;
use nalgebra::DVector;

/// Settings of the NMPC beyond the shared MPC ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NmpcSettings {
    /// Stopping rules and damping of LM.
    pub lm: LmSettings,
    /// Analytic or forward-difference Jacobian.
    pub jacobian: JacobianMethod,
    /// Start from the previous solution shifted by one move (else from u(k−1)).
    pub warm_start: bool,
}

impl Default for NmpcSettings {
    fn default() -> Self {
        Self { lm: LmSettings::default(), jacobian: JacobianMethod::Analytic, warm_start: true }
    }
}

/// The NMPC controller.
#[derive(Debug, Clone)]
pub struct Nmpc {
    settings: MpcSettings,
    nmpc: NmpcSettings,
    problem: TrackingResiduals,
    solver: LevenbergMarquardt,
    decision: DVector<f64>,
    previous: DVector<f64>,
    has_previous: bool,
    /// The inputs u_j, j < Nu, of the solved plan (3·Nu values), for the fallback chain.
    plan: DVector<f64>,
    lower: DVector<f64>,
    upper: DVector<f64>,
    net: SafetyNet,
    bias: YawRateBias,
    last_report: Option<LmReport>,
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
        let lower = DVector::from_fn(n, |i, _| settings.limits.lower[i % 3]);
        let upper = DVector::from_fn(n, |i, _| settings.limits.upper[i % 3]);
        Self {
            settings,
            nmpc,
            problem,
            solver,
            decision: DVector::zeros(n),
            previous: DVector::zeros(n),
            has_previous: false,
            plan: DVector::zeros(n),
            lower,
            upper,
            net: SafetyNet::new(settings, model, None),
            bias: YawRateBias::new(&settings, model),
            last_report: None,
        }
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
        if !input.is_finite() {
            return self.net.fallback(input, SolveStatus::NumericalError, 0, 0);
        }
        let yaw_bias = self.bias.update(input);
        let carried = self.problem.feedback_at(&input.estimate);
        self.problem.set_disturbance(&input.disturbance);
        self.problem.set_tick(input.estimate, input.reference, input.applied_previous, yaw_bias);
        self.initial_guess(input, &carried);
        let clock = Stopwatch::start();
        let report = self.solver.solve(&mut self.problem, &mut self.decision, &self.lower, &self.upper);
        let solve_ns = clock.elapsed_ns();
        self.last_report = Some(report);
        let solved = report.status == SolveStatus::Solved && self.decision.iter().all(|u| u.is_finite());
        if !solved {
            // The last solution no longer fits the vehicle the fallback leaves: start the next
            // solve from what was applied.
            self.has_previous = false;
            return self.net.fallback(input, report.status, report.iterations, solve_ns);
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
        ControlOutput {
            command,
            iterations: report.iterations,
            status: report.status,
            fallback: Fallback::None,
            solve_ns,
        }
    }

    fn reset(&mut self) {
        self.has_previous = false;
        self.net.forget();
        self.bias.reset();
    }
}
