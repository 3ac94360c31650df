//! Per-tick cost of the controllers and the filters, and of the reference solvers on the same
//! problems, with divan's allocation profiler.
//!
//! Run: `cargo bench --bench controllers` (release; run alone, the machine is shared).
//! Every controller bench replays the estimates of a recorded closed loop of its own scheme
//! tick by tick, so warm starts evolve as in the loop. `controller::*` is one tick of
//! linearize + predict + solve; `solver::*` is the QP solve alone (the network and Clarabel
//! on the QPs those ticks produced) and OpEn's PANOC on the NMPC's problems.

#[path = "../tests/support/reference.rs"]
mod reference;

use auvmpc::config::Config;
use auvmpc::control::rnn::{DenseQp, DualNetwork};
use auvmpc::control::{AnyController, ControlInput, Controller, Scheme};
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

fn config(case: &str) -> Config {
    let mut c = Config::default();
    (c.mpc.horizon, c.mpc.control_horizon) = match case {
        "N9_Nu1" => (9, 1),
        "N11_Nu5" => (11, 5),
        other => panic!("unknown case {other}"),
    };
    c
}

fn recorded(config: &Config, scheme: Scheme) -> (Vec<TrajectoryRow>, Vec<ControlInput>) {
    let mut closed_loop = ClosedLoop::new(config, scheme, 1, 1);
    let mut rows = Vec::new();
    while !closed_loop.finished() {
        rows.push(closed_loop.step(config.scenario.ts).row);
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

    /// MPC-RNN: rollout with sensitivities, QP build, dual network.
    #[divan::bench(args = CASES)]
    fn rnn(bencher: Bencher, case: &str) {
        replay(bencher, case, Scheme::Rnn);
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

    /// The QPs MPC-RNN solved in its recorded loop, with the multipliers it started from.
    fn captured_qps(config: &Config) -> Vec<DenseQp> {
        let mut closed_loop = ClosedLoop::new(config, Scheme::Rnn, 1, 1);
        let mut qps = Vec::new();
        while !closed_loop.finished() {
            closed_loop.step(config.scenario.ts);
            if let AnyController::Rnn(rnn) = closed_loop.controller() {
                qps.push(rnn.qp().clone());
            }
        }
        qps
    }

    /// The recurrent network alone, warm-started tick to tick as in the loop.
    #[divan::bench(args = CASES)]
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

    /// Clarabel (interior point, tolerances 1e-10) on the same QPs.
    #[divan::bench(args = CASES)]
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
