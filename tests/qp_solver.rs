//! The recurrent network against Clarabel on random and closed-loop QPs.

use crate::util::{calm_config, clarabel_solve, relative_error, run_loop, test_rng};
use auvmpc::control::rnn::{DenseQp, DualNetwork, NetworkSettings};
use auvmpc::control::{AnyController, Controller, Scheme, SolveStatus};
use auvmpc::sim::ClosedLoop;
use clarabel::solver::SolverStatus;
use nalgebra::{DMatrix, DVector};
use rand::RngExt;
use rand_distr::StandardNormal;

/// The network held to a tight stopping rule, so that its error reflects the method, not the
/// default real-time tolerance.
fn tight() -> NetworkSettings {
    NetworkSettings { step: 1.0, tolerance: 1e-13, max_iterations: 500_000, time_budget_ns: None }
}

fn normal(rng: &mut auvmpc::rng::SimRng) -> f64 {
    rng.sample(StandardNormal)
}

/// A strictly convex QP with a known interior point z0 and an unconstrained minimizer pushed
/// far from it, so that constraints are active at the optimum.
fn random_qp(rng: &mut auvmpc::rng::SimRng) -> DenseQp {
    let n = rng.random_range(2..=16usize);
    let m = rng.random_range(1..=n + 4);
    let a = DMatrix::from_fn(n, n, |_, _| normal(rng));
    let w = a.transpose() * &a + DMatrix::identity(n, n) * rng.random_range(0.05..1.0);
    let e = DMatrix::from_fn(m, n, |_, _| normal(rng));
    let z0 = DVector::from_fn(n, |_, _| normal(rng));
    let far = &z0 + DVector::from_fn(n, |_, _| 5.0 * normal(rng));
    let c = -(&w * far);
    let ez0 = &e * &z0;
    let mut lower = DVector::zeros(m);
    let mut upper = DVector::zeros(m);
    for i in 0..m {
        let kind = rng.random_range(0..10u32);
        lower[i] = if kind < 2 { f64::NEG_INFINITY } else { ez0[i] - rng.random_range(0.1..2.0) };
        upper[i] = if (2..4).contains(&kind) { f64::INFINITY } else { ez0[i] + rng.random_range(0.1..2.0) };
        if kind == 9 {
            lower[i] = ez0[i]; // an equality row
            upper[i] = ez0[i];
        }
    }
    DenseQp { w, c, e, lower, upper }
}

fn active_rows(qp: &DenseQp, z: &DVector<f64>) -> usize {
    let ez = &qp.e * z;
    (0..qp.rows()).filter(|&i| (ez[i] - qp.lower[i]).abs() < 1e-6 || (ez[i] - qp.upper[i]).abs() < 1e-6).count()
}

#[test]
fn network_matches_clarabel_on_random_qps_with_active_constraints() {
    let mut rng = test_rng(20261213);
    let mut checked = 0;
    let mut iterations = Vec::new();
    while checked < 220 {
        let qp = random_qp(&mut rng);
        let (reference, status) = clarabel_solve(&qp);
        assert_eq!(status, SolverStatus::Solved, "Clarabel must solve the reference problem");
        if active_rows(&qp, &reference) == 0 {
            continue;
        }
        let mut network = DualNetwork::new(tight(), qp.variables(), qp.rows());
        let mut dual = DVector::zeros(qp.rows());
        let report = network.solve(&qp, &mut dual);
        assert_eq!(report.status, SolveStatus::Solved, "QP {checked}: {report:?}");
        let error = relative_error(network.solution(), &reference);
        // 1e-6 relative: the bar; the reference itself is good to ~1e-9.
        assert!(error <= 1e-6, "QP {checked} (n = {}, m = {}): relative error {error:e}", qp.variables(), qp.rows());
        iterations.push(report.iterations);
        checked += 1;
    }
    iterations.sort_unstable();
    eprintln!(
        "network iterations on {checked} random QPs: median {}, max {}",
        iterations[checked / 2],
        iterations[checked - 1]
    );
}

/// QPs of a closed loop whose yaw-rate limit binds (r_max = 0.05 rad/s), captured tick by tick.
fn closed_loop_qps() -> Vec<(DenseQp, DVector<f64>, SolveStatus)> {
    let mut config = calm_config();
    config.mpc.yaw_rate_max = 0.05;
    let mut closed_loop = ClosedLoop::new(&config, Scheme::Rnn, 3, 1);
    let mut captured = Vec::new();
    while !closed_loop.finished() {
        let record = closed_loop.step();
        if let AnyController::Rnn(rnn) = closed_loop.controller() {
            captured.push((rnn.qp().clone(), rnn.solution().clone(), record.output.status));
        }
    }
    captured
}

#[test]
fn in_loop_solutions_match_clarabel_on_closed_loop_qps() {
    let captured = closed_loop_qps();
    let mut with_active = 0;
    for (k, (qp, solution, status)) in captured.iter().enumerate() {
        let (reference, clarabel_status) = clarabel_solve(qp);
        assert_eq!(clarabel_status, SolverStatus::Solved, "tick {k}");
        assert_eq!(*status, SolveStatus::Solved, "tick {k}");
        // The network ran with the default real-time tolerance (1e-7 on the dual step).
        let error = relative_error(solution, &reference);
        assert!(error <= 1e-6, "tick {k}: relative error {error:e}");
        with_active += usize::from(active_rows(qp, &reference) > 0);
    }
    assert!(with_active >= 20, "only {with_active} ticks had active constraints: the test would not exercise them");
}

#[test]
fn warm_starts_cut_iterations_on_slowly_varying_qps() {
    // A QP whose linear term drifts by ~1 % per step, as a slowly varying plant's would:
    // starting from the last multipliers must need clearly fewer network steps than starting
    // from zero. (On the closed-loop QPs of experiment 1 the optimal multipliers move by
    // 10–50 % per tick and the network needs only ~12 steps cold, so there warm starts save
    // little; the README reports both.)
    let mut rng = test_rng(77);
    let base = loop {
        let qp = random_qp(&mut rng);
        if active_rows(&qp, &clarabel_solve(&qp).0) >= 3 {
            break qp;
        }
    };
    let (n, m) = (base.variables(), base.rows());
    let mut network = DualNetwork::new(NetworkSettings::default(), n, m);
    let mut warm = DVector::zeros(m);
    let (mut cold_total, mut warm_total) = (0u64, 0u64);
    let mut qp = base.clone();
    for _ in 0..50 {
        for v in qp.c.iter_mut() {
            *v *= 1.0 + 0.01 * normal(&mut rng);
        }
        let mut cold = DVector::zeros(m);
        cold_total += u64::from(network.solve(&qp, &mut cold).iterations);
        let report = network.solve(&qp, &mut warm);
        assert_eq!(report.status, SolveStatus::Solved);
        warm_total += u64::from(report.iterations);
    }
    eprintln!("iterations over 50 drifting QPs: cold {cold_total}, warm {warm_total}");
    assert!(warm_total * 10 < cold_total * 7, "warm {warm_total} vs cold {cold_total}: expected ≥ 30 % fewer");
}

fn finite(v: &DVector<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

#[test]
fn infeasible_qp_is_reported_with_a_finite_answer() {
    // Two copies of the row z₁ + z₂ with disjoint intervals [0, 1] and [2, 3].
    let qp = DenseQp {
        w: DMatrix::identity(2, 2),
        c: DVector::from_vec(vec![1.0, -1.0]),
        e: DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]),
        lower: DVector::from_vec(vec![0.0, 2.0]),
        upper: DVector::from_vec(vec![1.0, 3.0]),
    };
    let mut network = DualNetwork::new(NetworkSettings::default(), 2, 2);
    let mut dual = DVector::zeros(2);
    let report = network.solve(&qp, &mut dual);
    assert_eq!(report.status, SolveStatus::Infeasible);
    assert!(finite(network.solution()) && finite(&dual));
    assert_eq!(clarabel_solve(&qp).1, SolverStatus::PrimalInfeasible, "the reference agrees");

    let crossed = DenseQp { lower: DVector::from_vec(vec![2.0, 2.0]), ..qp.clone() };
    let report = network.solve(&crossed, &mut dual);
    assert_eq!(report.status, SolveStatus::Infeasible);
    assert!(finite(network.solution()));
}

#[test]
fn iteration_cap_and_bad_numbers_give_a_status_never_nan() {
    let mut rng = test_rng(5);
    let qp = loop {
        let qp = random_qp(&mut rng);
        if active_rows(&qp, &clarabel_solve(&qp).0) > 2 {
            break qp;
        }
    };
    let capped = NetworkSettings { max_iterations: 2, ..NetworkSettings::default() };
    let mut network = DualNetwork::new(capped, qp.variables(), qp.rows());
    let mut dual = DVector::zeros(qp.rows());
    let report = network.solve(&qp, &mut dual);
    assert_eq!(report.status, SolveStatus::MaxIterations);
    assert!(finite(network.solution()));

    let mut poisoned = qp.clone();
    poisoned.c[0] = f64::NAN;
    let report = network.solve(&poisoned, &mut dual);
    assert_eq!(report.status, SolveStatus::NumericalError);
    assert!(finite(network.solution()));
}

#[test]
fn controllers_answer_a_nan_estimate_with_a_finite_held_command() {
    let config = calm_config();
    let (rows, _) = run_loop(&config, Scheme::Rnn, 1);
    for scheme in Scheme::ALL {
        let mut controller = config.controller(scheme);
        let mut input = crate::util::recorded_inputs(&config, &rows)[10];
        input.estimate[3] = f64::NAN;
        let out = controller.step(&input);
        assert_eq!(out.status, SolveStatus::NumericalError, "{scheme}");
        assert_eq!(out.command, input.applied_previous, "{scheme} holds u(k−1)");
    }
}
