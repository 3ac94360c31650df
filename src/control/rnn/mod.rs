//! MPC-RNN (paired with the EKF): the free response from the nonlinear model and G from its
//! linearization (by default along the previous plan, see
//! [`PredictionModel::PlannedTrajectory`]), the QP of [`qp`] solved every tick by the
//! recurrent network of [`dual_network`], warm-started from the previous multipliers.

pub mod dual_network;
pub mod qp;

pub use dual_network::{DualNetwork, NetworkReport, NetworkSettings};
pub use qp::{AmplitudeRows, DenseQp, QpLayout};

use super::condensed::{CondensedProblem, PredictionModel};
use super::{ControlInput, ControlOutput, Controller, MpcSettings, Scheme, saturated_command};
use crate::clock::Stopwatch;
use crate::model::control_model::ControlModel;
use nalgebra::DVector;

/// Settings of MPC-RNN beyond the shared MPC ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RnnSettings {
    /// The network's stopping rules.
    pub network: NetworkSettings,
    /// Which rows the QP carries.
    pub layout: QpLayout,
    /// Start from the previous tick's multipliers (else from zero).
    pub warm_start: bool,
    /// How X_free and G are formed (along the planned or the free trajectory, or MPC-NPL at
    /// the current point).
    pub prediction: PredictionModel,
}

/// The MPC-RNN controller.
#[derive(Debug, Clone)]
pub struct MpcRnn {
    settings: MpcSettings,
    rnn: RnnSettings,
    problem: CondensedProblem,
    qp: DenseQp,
    network: DualNetwork,
    multipliers: DVector<f64>,
    plan: DVector<f64>,
    has_plan: bool,
    nominal: DVector<f64>,
    last_report: Option<NetworkReport>,
}

impl MpcRnn {
    /// Allocates the workspace for the settings' horizon and layout.
    pub fn new(settings: MpcSettings, rnn: RnnSettings, model: ControlModel) -> Self {
        let (n, m) = rnn.layout.dimensions(settings.horizon.prediction, settings.horizon.control);
        Self {
            settings,
            rnn,
            problem: CondensedProblem::new(settings, model),
            qp: DenseQp::zeros(n, m),
            network: DualNetwork::new(rnn.network, n, m),
            multipliers: DVector::zeros(m),
            plan: DVector::zeros(3 * settings.horizon.control),
            has_plan: false,
            nominal: DVector::zeros(3 * settings.horizon.control),
            last_report: None,
        }
    }

    /// Number of neurons (rows of E).
    pub fn neurons(&self) -> usize {
        self.qp.rows()
    }

    /// The QP of the last step, as solved.
    pub fn qp(&self) -> &DenseQp {
        &self.qp
    }

    /// The network's solution z = (ΔU, s) of the last step.
    pub fn solution(&self) -> &DVector<f64> {
        self.network.solution()
    }

    /// The network's report of the last step.
    pub fn last_report(&self) -> Option<NetworkReport> {
        self.last_report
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

    fn store_plan(&mut self, input: &ControlInput) {
        let z = self.network.solution();
        let mut u = input.applied_previous;
        for j in 0..self.settings.horizon.control {
            for c in 0..3 {
                u[c] += z[3 * j + c];
                self.plan[3 * j + c] = u[c];
            }
        }
        self.has_plan = self.plan.iter().all(|v| v.is_finite());
    }
}

impl Controller for MpcRnn {
    fn scheme(&self) -> Scheme {
        Scheme::Rnn
    }

    fn step(&mut self, input: &ControlInput) -> ControlOutput {
        if !input.is_finite() {
            return ControlOutput::hold(input);
        }
        self.shift_plan(input);
        self.problem.build(input, self.rnn.prediction, self.nominal.as_slice());
        self.rnn.layout.fill(&mut self.qp, &self.problem, &input.applied_previous);
        if !self.rnn.warm_start {
            self.multipliers.fill(0.0);
        }
        let clock = Stopwatch::start();
        let report = self.network.solve(&self.qp, &mut self.multipliers);
        let solve_ns = clock.elapsed_ns();
        self.last_report = Some(report);
        self.store_plan(input);
        let z = self.network.solution();
        let command = if z.iter().take(3).all(|v| v.is_finite()) {
            saturated_command(&self.settings, &input.applied_previous, z.as_slice())
        } else {
            input.applied_previous
        };
        ControlOutput { command, iterations: report.iterations, status: report.status, solve_ns }
    }

    fn reset(&mut self) {
        self.multipliers.fill(0.0);
        self.has_plan = false;
    }
}
