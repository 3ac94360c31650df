//! Per-tick cost of the controllers and the filters, and of the reference solvers on the same
//! problems, with divan's allocation profiler.
//!
//! Run: `cargo bench --bench controllers` (release; run alone, the machine is shared).
//! Every controller bench replays the estimates of a recorded closed loop of its own scheme
//! tick by tick, so warm starts evolve as in the loop. `controller::*` is one tick of
//! linearize + predict + solve; `solver::*` is the QP solve alone — the network, the
//! active-set solver and Clarabel on the same QPs, those MPC-QP's loop produced, each
//! warm-started tick to tick where it can be — and OpEn's PANOC on the NMPC's problems.
//! `scaling::*` is one tick of each scheme at N ∈ {9, 20, 50, 100} × Nu ∈ {1, 3, 10} (Nu ≤ N;
//! `mpc.prestabilize = "auto"`, so N > 11 predicts pre-stabilized): the README's growth
//! exponents are fitted to its medians (`scripts/scaling_fit.py`).
//! `nmpc_method::*` is one NMPC tick by each `nmpc.method` (lm, sqp, sqp_rti) at N9/Nu1, N9/Nu3
//! and N100/Nu3; for the methods that prepare each next tick (sqp_rti_split, sqp_advanced_step)
//! the tick's own time (`*_feedback`: what the loop waits for) and the preparation's after it
//! (`*_prepare`), each timed alone.
//! `constrained` is the constrained loop: τ limits ±5 N / ±0.5 N·m,
//! `mpc.yaw_rate_max = 0.05`, `mpc.control_horizon = 3` (N = 9).
#![allow(clippy::disallowed_methods)] // tests and benches time things with the clock itself

#[path = "../tests/support/reference.rs"]
mod reference;

use auvmpc::config::Config;
use auvmpc::control::qp::ActiveSetSolver;
use auvmpc::control::rnn::{DenseQp, DualNetwork};
use auvmpc::control::{ControlInput, Controller, Scheme};
use auvmpc::estimate::{Estimator, Sensor};
use auvmpc::record::TrajectoryRow;
use auvmpc::rng::{Stream, stream};
use auvmpc::sim::ClosedLoop;
use divan::Bencher;
use nalgebra::DVector;

#[global_allocator]
static ALLOC: divan::AllocProfiler = divan::AllocProfiler::system();

fn main() {
    divan::main();
}

const CASES: [&str; 2] = ["N9_Nu1", "N11_Nu5"];
const QP_CASES: [&str; 3] = ["N9_Nu1", "N11_Nu5", "constrained"];

fn config(case: &str) -> Config {
    let mut c = Config::default();
    (c.mpc.horizon, c.mpc.control_horizon) = match case {
        "N9_Nu1" => (9, 1),
        "N11_Nu5" => (11, 5),
        "constrained" => {
            c.plant.tau_min = [-5.0, -5.0, -0.5];
            c.plant.tau_max = [5.0, 5.0, 0.5];
            c.mpc.yaw_rate_max = 0.05;
            (9, 3)
        }
        other => panic!("unknown case {other}"),
    };
    c
}

fn recorded(config: &Config, scheme: Scheme) -> (Vec<TrajectoryRow>, Vec<ControlInput>) {
    let mut closed_loop = ClosedLoop::new(config, scheme, 1, 1);
    let mut rows = Vec::new();
    while !closed_loop.finished() {
        rows.push(closed_loop.step().row);
    }
    let inputs = auvmpc::record::controller_inputs(&rows, &config.reference());
    (rows, inputs)
}

fn replay(bencher: Bencher, case: &str, scheme: Scheme) {
    replay_config(bencher, config(case), scheme);
}

fn replay_config(bencher: Bencher, config: Config, scheme: Scheme) {
    let (_, inputs) = recorded(&config, scheme);
    let mut controller = config.controller(scheme);
    let mut k = 0;
    bencher.bench_local(|| {
        let input = &inputs[k % inputs.len()];
        k += 1;
        if k % inputs.len() == 0 {
            controller.reset(); // each pass over the run starts cold, as the run did
        }
        controller.step(divan::black_box(input))
    });
}

mod controller {
    use super::*;

    /// Linear MPC: linearize, affine free response, G, H = GᵀQ̄G + R̄, Cholesky solve.
    #[divan::bench(args = CASES)]
    fn lmpc(bencher: Bencher, case: &str) {
        replay(bencher, case, Scheme::Lmpc);
    }

    /// Linear MPC on the chapter's one fixed model (`lmpc.model = "fixed"`): free response and
    /// G from constant (A_d, B_d), H = GᵀQ̄G + R̄, Cholesky solve.
    #[divan::bench(args = CASES)]
    fn lmpc_fixed(bencher: Bencher, case: &str) {
        replay_config(bencher, config(case).for_reading(auvmpc::config::Reading::ChapterTuned), Scheme::Lmpc);
    }

    /// NMPC: projected Levenberg–Marquardt with analytic RK4 sensitivities.
    #[divan::bench(args = CASES)]
    fn nmpc(bencher: Bencher, case: &str) {
        replay(bencher, case, Scheme::Nmpc);
    }

    /// MPC-RNN: rollout with sensitivities, QP build, dual network (and the exact QP when
    /// the network fails).
    #[divan::bench(args = CASES)]
    fn rnn(bencher: Bencher, case: &str) {
        replay(bencher, case, Scheme::Rnn);
    }

    /// MPC-QP: the same, with the dual active-set solver.
    #[divan::bench(args = CASES)]
    fn qp(bencher: Bencher, case: &str) {
        replay(bencher, case, Scheme::Qp);
    }
}

/// The scaling grid: `N{n}_Nu{nu}`.
const SCALING: [&str; 11] = [
    "N9_Nu1",
    "N9_Nu3",
    "N20_Nu1",
    "N20_Nu3",
    "N20_Nu10",
    "N50_Nu1",
    "N50_Nu3",
    "N50_Nu10",
    "N100_Nu1",
    "N100_Nu3",
    "N100_Nu10",
];

/// Samples per scaling case: the recorded run's 100 ticks, so that (at one iteration per
/// sample) the median is over every tick of the run once — start-up transient and steady
/// state in the run's own proportions, not its first ticks only.
const SCALING_SAMPLES: u32 = 100;

fn scaling_config(case: &str) -> Config {
    let (n, nu) = case.trim_start_matches('N').split_once("_Nu").expect("N{n}_Nu{nu}");
    let mut c = Config::default();
    (c.mpc.horizon, c.mpc.control_horizon) = (n.parse().unwrap(), nu.parse().unwrap());
    c
}

mod scaling {
    use super::*;

    /// Linear MPC.
    #[divan::bench(args = SCALING, sample_count = SCALING_SAMPLES)]
    fn lmpc(bencher: Bencher, case: &str) {
        replay_config(bencher, scaling_config(case), Scheme::Lmpc);
    }

    /// NMPC.
    #[divan::bench(args = SCALING, sample_count = SCALING_SAMPLES)]
    fn nmpc(bencher: Bencher, case: &str) {
        replay_config(bencher, scaling_config(case), Scheme::Nmpc);
    }

    /// MPC-RNN.
    #[divan::bench(args = SCALING, sample_count = SCALING_SAMPLES)]
    fn rnn(bencher: Bencher, case: &str) {
        replay_config(bencher, scaling_config(case), Scheme::Rnn);
    }

    /// MPC-QP.
    #[divan::bench(args = SCALING, sample_count = SCALING_SAMPLES)]
    fn qp(bencher: Bencher, case: &str) {
        replay_config(bencher, scaling_config(case), Scheme::Qp);
    }
}

/// NMPC's solvers side by side (`nmpc.method`): `N{n}_Nu{nu}`, each replaying a loop run with
/// its own method, at the default (chapter) weights and limits.
const NMPC_CASES: [&str; 3] = ["N9_Nu1", "N9_Nu3", "N100_Nu3"];

mod nmpc_method {
    use super::*;
    use auvmpc::control::nmpc::NmpcMethod;

    fn with_method(case: &str, method: NmpcMethod) -> Config {
        let mut c = scaling_config(case);
        c.nmpc.method = method;
        c
    }

    /// Levenberg–Marquardt (the chapter's and the default).
    #[divan::bench(args = NMPC_CASES, sample_count = SCALING_SAMPLES)]
    fn lm(bencher: Bencher, case: &str) {
        replay_config(bencher, with_method(case, NmpcMethod::Lm), Scheme::Nmpc);
    }

    /// SQP to a KKT residual ≤ 1e-8 (Newton Hessian, trust region, cold-start safeguard).
    #[divan::bench(args = NMPC_CASES, sample_count = SCALING_SAMPLES)]
    fn sqp(bencher: Bencher, case: &str) {
        replay_config(bencher, with_method(case, NmpcMethod::Sqp), Scheme::Nmpc);
    }

    /// The real-time iteration: one SQP step per tick, linearized at the tick.
    #[divan::bench(args = NMPC_CASES, sample_count = SCALING_SAMPLES)]
    fn sqp_rti(bencher: Bencher, case: &str) {
        replay_config(bencher, with_method(case, NmpcMethod::SqpRti), Scheme::Nmpc);
    }

    /// The split real-time iteration's tick: the prepared model moved to the tick, one
    /// rollout (the gate), one QP.
    #[divan::bench(args = NMPC_CASES, sample_count = SCALING_SAMPLES, sample_size = 1)]
    fn sqp_rti_split_feedback(bencher: Bencher, case: &str) {
        replay_split(bencher, with_method(case, NmpcMethod::SqpRtiSplit), Phase::Feedback);
    }

    /// The split real-time iteration's preparation after a tick.
    #[divan::bench(args = NMPC_CASES, sample_count = SCALING_SAMPLES, sample_size = 1)]
    fn sqp_rti_split_prepare(bencher: Bencher, case: &str) {
        replay_split(bencher, with_method(case, NmpcMethod::SqpRtiSplit), Phase::Prepare);
    }

    /// The advanced step's tick (the same feedback, from a converged preparation).
    #[divan::bench(args = NMPC_CASES, sample_count = SCALING_SAMPLES, sample_size = 1)]
    fn sqp_advanced_step_feedback(bencher: Bencher, case: &str) {
        replay_split(bencher, with_method(case, NmpcMethod::SqpAdvancedStep), Phase::Feedback);
    }

    /// The advanced step's preparation: SQP to convergence at the predicted tick, then the
    /// linearization and its sensitivities.
    #[divan::bench(args = NMPC_CASES, sample_count = SCALING_SAMPLES, sample_size = 1)]
    fn sqp_advanced_step_prepare(bencher: Bencher, case: &str) {
        replay_split(bencher, with_method(case, NmpcMethod::SqpAdvancedStep), Phase::Prepare);
    }

    /// Which phase of a prepared tick is timed.
    #[derive(Clone, Copy, PartialEq)]
    enum Phase {
        Feedback,
        Prepare,
    }

    /// Replays a loop as the loop runs it — tick, then the next tick's preparation — timing
    /// one phase; the other runs in divan's untimed input step (one iteration per sample, so
    /// the two alternate).
    fn replay_split(bencher: Bencher, config: Config, phase: Phase) {
        use std::cell::{Cell, RefCell};
        let (_, inputs) = recorded(&config, Scheme::Nmpc);
        let controller = RefCell::new(config.controller(Scheme::Nmpc));
        let k = Cell::new(0_usize);
        let next = || {
            let i = k.get();
            k.set(i + 1);
            if i > 0 && i.is_multiple_of(inputs.len()) {
                controller.borrow_mut().reset(); // each pass over the run starts cold
            }
            &inputs[i % inputs.len()]
        };
        match phase {
            Phase::Feedback => bencher
                .with_inputs(|| {
                    controller.borrow_mut().prepare();
                    next()
                })
                .bench_local_values(|input| controller.borrow_mut().step(divan::black_box(input))),
            Phase::Prepare => bencher
                .with_inputs(|| controller.borrow_mut().step(next()))
                .bench_local_values(|_| controller.borrow_mut().prepare()),
        }
    }
}

mod estimator {
    use super::*;

    fn filter_step(bencher: Bencher, scheme: Scheme) {
        filter_step_config(bencher, Config::default(), scheme);
    }

    fn filter_step_config(bencher: Bencher, config: Config, scheme: Scheme) {
        let (rows, _) = recorded(&config, scheme);
        let mut sensor = Sensor::new(config.sensor.noise_std, stream(1, Stream::SensorNoise));
        let measurements: Vec<_> = rows.iter().map(|r| sensor.measure(&r.state)).collect();
        let mut estimator: Estimator = config.estimator(config.filter_choice(scheme));
        let mut k = 0;
        bencher.bench_local(|| {
            let i = k % rows.len();
            k += 1;
            let previous = (i > 0).then(|| &rows[i - 1].command);
            estimator.step(&rows[i].state, divan::black_box(&measurements[i]), previous)
        });
    }

    /// EKF: RK4 prediction, exact transition Jacobian, Joseph update.
    #[divan::bench]
    fn ekf(bencher: Bencher) {
        filter_step(bencher, Scheme::Rnn);
    }

    /// KF on the relinearized model (`lmpc.model = "successive"`): affine Euler prediction,
    /// Joseph update.
    #[divan::bench]
    fn kf(bencher: Bencher) {
        filter_step(bencher, Scheme::Lmpc);
    }

    /// The linear KF on the fixed model (`lmpc.model = "fixed"`): constant Φ, Γ, Joseph update.
    #[divan::bench]
    fn kf_fixed(bencher: Bencher) {
        filter_step_config(bencher, Config::default().for_reading(auvmpc::config::Reading::ChapterTuned), Scheme::Lmpc);
    }
}

mod solver {
    use super::*;

    /// The QPs of MPC-QP's recorded loop (the exact solutions, so the sequence is the same for
    /// every solver).
    fn captured_qps(config: &Config) -> Vec<DenseQp> {
        let mut closed_loop = ClosedLoop::new(config, Scheme::Qp, 1, 1);
        let mut qps = Vec::new();
        while !closed_loop.finished() {
            closed_loop.step();
            qps.push(closed_loop.controller().qp_controller().expect("a QP scheme").qp().clone());
        }
        qps
    }

    /// The recurrent network alone, warm-started tick to tick as in the loop (its default
    /// stopping rule and cap: a tick it does not solve costs the cap).
    #[divan::bench(args = QP_CASES)]
    fn network(bencher: Bencher, case: &str) {
        let config = config(case);
        let qps = captured_qps(&config);
        let mut network = DualNetwork::new(config.rnn_settings().network, qps[0].variables(), qps[0].rows());
        let mut dual = DVector::zeros(qps[0].rows());
        let mut k = 0;
        bencher.bench_local(|| {
            let qp = &qps[k % qps.len()];
            k += 1;
            network.solve(divan::black_box(qp), &mut dual)
        });
    }

    /// The dual active-set solver, warm-started from the previous working set.
    #[divan::bench(args = QP_CASES)]
    fn active_set(bencher: Bencher, case: &str) {
        let config = config(case);
        let qps = captured_qps(&config);
        let mut solver = ActiveSetSolver::new(config.rnn_settings().active_set, qps[0].variables(), qps[0].rows());
        let mut k = 0;
        bencher.bench_local(|| {
            let qp = &qps[k % qps.len()];
            k += 1;
            solver.solve(divan::black_box(qp))
        });
    }

    /// Clarabel (interior point, tolerances 1e-10) on the same QPs.
    #[divan::bench(args = QP_CASES)]
    fn clarabel(bencher: Bencher, case: &str) {
        let qps = captured_qps(&config(case));
        let mut k = 0;
        bencher.bench_local(|| {
            let qp = &qps[k % qps.len()];
            k += 1;
            reference::clarabel_solve(divan::black_box(qp))
        });
    }

    /// OpEn's PANOC (L-BFGS memory 10, fixed-point tolerance 1e-6) on the problems of
    /// `controller::nmpc` (whose time is Levenberg–Marquardt's, bookkeeping aside).
    /// Ticks where PANOC cannot run (its Lipschitz probe of an extreme held thrust overflows
    /// the rollout) are left out.
    #[divan::bench(args = CASES, sample_count = 20)]
    fn panoc(bencher: Bencher, case: &str) {
        let config = config(case);
        let (_, all) = recorded(&config, Scheme::Nmpc);
        let inputs: Vec<_> = all.into_iter().filter(|i| reference::panoc_solve(&config, i).is_ok()).collect();
        let mut k = 0;
        bencher.bench_local(|| {
            let input = &inputs[k % inputs.len()];
            k += 1;
            reference::panoc_solve(&config, divan::black_box(input))
        });
    }
}
