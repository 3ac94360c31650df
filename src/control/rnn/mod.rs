//! MPC-RNN and MPC-QP (both paired with the EKF): the free response from the nonlinear model
//! and G from its linearization (by default along the previous plan, see
//! [`PredictionModel::PlannedTrajectory`]), the QP of [`qp`] solved every tick
//! - by the recurrent network of [`dual_network`], warm-started from the previous multipliers
//!   (`rnn`), with the exact active-set solution of the same QP as its first fallback;
//! - or exactly, by the dual active-set solver of [`crate::control::qp::active_set`],
//!   warm-started from the previous working set (`qp`).
//!
//! When both fail, the shared chain of [`crate::control::fallback`] takes over.

pub mod dual_network;
pub mod qp;

pub use dual_network::{DualNetwork, KktResiduals, NetworkReport, NetworkSettings};
pub use qp::{AmplitudeRows, DenseQp, QpLayout};

use super::condensed::{CondensedProblem, PredictionModel};
use super::fallback::{Fallback, SafetyNet};
use super::qp::{ActiveSetReport, ActiveSetSettings, ActiveSetSolver};
use super::{
    ControlInput, ControlOutput, Controller, MpcSettings, Scheme, SolveStatus, YawRateBias, saturated_command,
};
use crate::clock::Stopwatch;
use crate::model::control_model::ControlModel;
use nalgebra::DVector;

/// Settings of MPC-RNN and MPC-QP beyond the shared MPC ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RnnSettings {
    /// The network's stopping rules.
    pub network: NetworkSettings,
    /// The active-set solver's (MPC-QP's solver, MPC-RNN's first fallback).
    pub active_set: ActiveSetSettings,
    /// Which rows the QP carries.
    pub layout: QpLayout,
    /// Start the network from the previous tick's multipliers (else from zero).
    pub warm_start: bool,
    /// How X_free and G are formed (along the planned or the free trajectory, or MPC-NPL at
    /// the current point).
    pub prediction: PredictionModel,
}

/// Which solver a QP scheme runs first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpSolver {
    /// The recurrent network (`rnn`).
    Network,
    /// The dual active-set solver (`qp`).
    ActiveSet,
}

/// The MPC-RNN controller (and, with [`QpSolver::ActiveSet`], MPC-QP).
#[derive(Debug, Clone)]
pub struct MpcRnn {
    settings: MpcSettings,
    rnn: RnnSettings,
    solver: QpSolver,
    problem: CondensedProblem,
    qp: DenseQp,
    network: DualNetwork,
    exact: ActiveSetSolver,
    multipliers: DVector<f64>,
    solution: DVector<f64>,
    plan: DVector<f64>,
    has_plan: bool,
    nominal: DVector<f64>,
    net: SafetyNet,
    bias: YawRateBias,
    last_report: Option<NetworkReport>,
    last_exact: Option<ActiveSetReport>,
}

impl MpcRnn {
    /// Allocates the workspace for the settings' horizon and layout.
    pub fn new(settings: MpcSettings, rnn: RnnSettings, model: ControlModel, solver: QpSolver) -> Self {
        let (n, m) = rnn.layout.dimensions(settings.horizon.prediction, settings.horizon.control);
        Self {
            settings,
            rnn,
            solver,
            problem: CondensedProblem::new(settings, model),
            qp: DenseQp::zeros(n, m),
            network: DualNetwork::new(rnn.network, n, m),
            exact: ActiveSetSolver::new(rnn.active_set, n, m),
            multipliers: DVector::zeros(m),
            solution: DVector::zeros(n),
            plan: DVector::zeros(3 * settings.horizon.control),
            has_plan: false,
            nominal: DVector::zeros(3 * settings.horizon.control),
            net: SafetyNet::new(settings, model, rnn.layout.rate_limit),
            bias: YawRateBias::new(&settings, model),
            last_report: None,
            last_exact: None,
        }
    }

    /// Number of neurons (rows of E).
    pub fn neurons(&self) -> usize {
        self.qp.rows()
    }

    /// Which solver runs first.
    pub fn solver(&self) -> QpSolver {
        self.solver
    }

    /// The QP of the last step, as solved.
    pub fn qp(&self) -> &DenseQp {
        &self.qp
    }

    /// The solution z = ΔU of the last step that was used (the network's, or the exact one
    /// after the network failed); after a level-2/3 fallback, the failed solver's last answer.
    pub fn solution(&self) -> &DVector<f64> {
        &self.solution
    }

    /// The network's report of the last step (`None` for MPC-QP).
    pub fn last_report(&self) -> Option<NetworkReport> {
        self.last_report
    }

    /// The active-set solver's report of the last step in which it ran.
    pub fn last_exact_report(&self) -> Option<ActiveSetReport> {
        self.last_exact
    }

    /// Sets or clears the wall-time budget of the network (realtime use only).
    pub fn set_time_budget(&mut self, budget_ns: Option<u64>) {
        let mut s = *self.network.settings();
        s.time_budget_ns = budget_ns;
        self.network.set_settings(s);
    }

    /// ΔU⁰ for this tick: the last plan's absolute inputs shifted by one move, relative to
    /// the applied u(k−1) (zeros without a plan).
    fn shift_plan(&mut self, input: &ControlInput) {
        self.nominal.fill(0.0);
        let nu = self.settings.horizon.control;
        if !self.has_plan || nu < 2 {
            return;
        }
        // plan holds absolute inputs U_0 … U_{Nu−1} of the last tick.
        let mut previous = input.applied_previous;
        for j in 0..nu {
            let source = (j + 1).min(nu - 1);
            for c in 0..3 {
                let u = self.plan[3 * source + c];
                self.nominal[3 * j + c] = u - previous[c];
                previous[c] = u;
            }
        }
    }

    /// Keeps the solved plan's predicted inputs (for the next tick's nominal moves and the
    /// fallback chain).
    fn store_plan(&mut self, input: &ControlInput) {
        self.problem.planned_inputs(&input.applied_previous, self.solution.as_slice(), self.plan.as_mut_slice());
        self.has_plan = self.plan.iter().all(|v| v.is_finite());
        if self.problem.is_prestabilized() {
            self.net.record_inputs(input, self.plan.as_slice());
        } else {
            self.net.record_moves(input, self.solution.as_slice());
        }
    }

    /// The exact solve; true if it succeeded (the solution then in `solution`).
    fn solve_exactly(&mut self) -> bool {
        let report = self.exact.solve(&self.qp);
        self.last_exact = Some(report);
        let ok = report.status == SolveStatus::Solved && self.exact.solution().iter().all(|v| v.is_finite());
        if ok {
            self.solution.copy_from(self.exact.solution());
        }
        ok
    }
}

impl Controller for MpcRnn {
    fn scheme(&self) -> Scheme {
        match self.solver {
            QpSolver::Network => Scheme::Rnn,
            QpSolver::ActiveSet => Scheme::Qp,
        }
    }

    fn step(&mut self, input: &ControlInput) -> ControlOutput {
        if !input.is_finite() {
            return self.net.fallback(input, SolveStatus::NumericalError, 0, 0);
        }
        let yaw_bias = self.bias.update(input);
        self.shift_plan(input);
        self.problem.build(input, self.rnn.prediction, self.nominal.as_slice());
        self.rnn.layout.fill(&mut self.qp, &self.problem, &input.applied_previous, yaw_bias);
        if !self.problem.is_valid() {
            self.multipliers.fill(0.0);
            return self.net.fallback(input, SolveStatus::NumericalError, 0, 0);
        }
        let clock = Stopwatch::start();
        let (status, iterations, fallback) = match self.solver {
            QpSolver::Network => {
                if !self.rnn.warm_start {
                    self.multipliers.fill(0.0);
                }
                let report = self.network.solve(&self.qp, &mut self.multipliers);
                self.last_report = Some(report);
                self.solution.copy_from(self.network.solution());
                let solved = report.status == SolveStatus::Solved && self.solution.iter().all(|v| v.is_finite());
                let fallback = if solved {
                    Some(Fallback::None)
                } else if self.solve_exactly() {
                    // The exact multipliers are the network's best next start.
                    self.multipliers.copy_from(self.exact.multipliers());
                    Some(Fallback::Qp)
                } else {
                    None
                };
                (report.status, report.iterations, fallback)
            }
            QpSolver::ActiveSet => {
                let solved = self.solve_exactly();
                #[expect(clippy::expect_used, reason = "solve_exactly sets the report it returns from")]
                let report = self.last_exact.expect("just solved");
                (report.status, report.iterations, solved.then_some(Fallback::None))
            }
        };
        let solve_ns = clock.elapsed_ns();
        match fallback {
            Some(fallback) => {
                self.store_plan(input);
                ControlOutput {
                    command: saturated_command(&self.settings, &input.applied_previous, self.solution.as_slice()),
                    iterations,
                    status,
                    fallback,
                    solve_ns,
                }
            }
            None => self.net.fallback(input, status, iterations, solve_ns),
        }
    }

    fn reset(&mut self) {
        self.multipliers.fill(0.0);
        self.has_plan = false;
        self.exact.reset();
        self.net.forget();
        self.bias.reset();
    }
}
