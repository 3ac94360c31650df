//! The dynamic matrix against brute-force simulation, and linear MPC against Clarabel.

use crate::util::{calm_config, clarabel_solve, recorded_inputs, relative_error, run_loop};
use auvmpc::control::condensed::{CondensedProblem, PredictionModel};
use auvmpc::control::rnn::DenseQp;
use auvmpc::control::{AnyController, Controller, Scheme};
use auvmpc::model::discretize::{Discretization, discretize};
use auvmpc::model::state::state_from_parts;
use auvmpc::model::{InputVector, ProcessModel, StateVector};
use auvmpc::predict::{Horizon, StepResponse};
use clarabel::solver::SolverStatus;
use nalgebra::{DMatrix, DVector};

/// Simulates the affine model x⁺ = x̂ + A(x − x̂) + B(u − ū) + d for N steps with the moves
/// ΔU (held after Nu) and returns the stacked states.
fn simulate_affine(
    a: &nalgebra::SMatrix<f64, 6, 6>,
    b: &nalgebra::SMatrix<f64, 6, 3>,
    d: &StateVector,
    xhat: &StateVector,
    horizon: Horizon,
    moves: &DVector<f64>,
) -> DVector<f64> {
    let mut x = *xhat;
    let mut u_offset = InputVector::zeros();
    let mut out = DVector::zeros(6 * horizon.prediction);
    for i in 0..horizon.prediction {
        if i < horizon.control {
            u_offset += InputVector::new(moves[3 * i], moves[3 * i + 1], moves[3 * i + 2]);
        }
        x = xhat + a * (x - xhat) + b * u_offset + d;
        out.rows_mut(6 * i, 6).copy_from(&x);
    }
    out
}

/// The unconstrained optimum min ‖√Q̄(X_free + GΔU − X_ref)‖² + ‖√R̄ΔU‖² of a QP built outside
/// the controller's code, by Clarabel (`target`: the reference, its heading near ψ̂).
fn clarabel_moves(
    config: &auvmpc::config::Config,
    free: &DVector<f64>,
    g: &DMatrix<f64>,
    target: &StateVector,
) -> DVector<f64> {
    let (rows, cols) = g.shape();
    let (q, r) = (config.mpc.state_weight, config.mpc.input_rate_weight);
    let error = DVector::from_fn(rows, |row, _| target[row % 6] - free[row]);
    let q_bar = DMatrix::from_fn(rows, rows, |a, b| if a == b { q[a % 6] } else { 0.0 });
    let r_bar = DMatrix::from_fn(cols, cols, |a, b| if a == b { r[a % 3] } else { 0.0 });
    let qp = DenseQp::hard(
        (g.transpose() * &q_bar * g + r_bar) * 2.0,
        -(g.transpose() * &q_bar * error) * 2.0,
        DMatrix::zeros(0, cols),
        DVector::zeros(0),
        DVector::zeros(0),
    );
    let (moves, status) = clarabel_solve(&qp);
    assert_eq!(status, SolverStatus::Solved);
    moves
}

#[test]
fn step_response_matrix_equals_brute_force_simulation() {
    let config = calm_config();
    let model = config.control_model();
    let xhat = state_from_parts([0.5, -0.3, 0.9], [1.2, -0.4, 0.3]);
    let ubar = InputVector::new(80.0, -30.0, 5.0);
    for (n, nu) in [(1, 1), (9, 1), (8, 3), (11, 5), (6, 6)] {
        let horizon = Horizon { prediction: n, control: nu };
        for method in [Discretization::Euler, Discretization::Zoh] {
            let lin = discretize(
                &model.state_jacobian(&xhat),
                &model.input_jacobian(),
                &model.derivative(&xhat, &ubar),
                0.2,
                method,
            );
            let mut g = StepResponse::new(horizon);
            g.fill(&lin.a, &lin.b);
            let free = simulate_affine(&lin.a, &lin.b, &lin.offset, &xhat, horizon, &DVector::zeros(3 * nu));
            // Column j of G is the response to the unit move e_j; the model is linear in ΔU,
            // so the difference is exact up to rounding (1e-12 relative).
            for j in 0..3 * nu {
                let mut unit = DVector::zeros(3 * nu);
                unit[j] = 1.0;
                let response = simulate_affine(&lin.a, &lin.b, &lin.offset, &xhat, horizon, &unit) - &free;
                let column = g.matrix().column(j).into_owned();
                assert!(relative_error(&column, &response) < 1e-12, "N {n} Nu {nu} {method:?} column {j}");
            }
        }
    }
}

#[test]
fn trajectory_linearization_matches_finite_differences_of_the_rollout() {
    // For MPC-RNN's `planned_trajectory` prediction, X(ΔU) ≈ X_free + G ΔU to first order;
    // check G against central differences of the nonlinear RK4 rollout (step 1e-3 N on inputs
    // of O(100) N: truncation O(h²) ≈ 1e-9 relative, far below the 1e-6 tolerance).
    let mut config = calm_config();
    config.mpc.horizon = 8;
    config.mpc.control_horizon = 3;
    let settings = config.mpc_settings();
    let model = config.control_model();
    let mut problem = CondensedProblem::new(settings, model);
    let input = auvmpc::control::ControlInput {
        tick: 0,
        estimate: state_from_parts([0.3, 0.1, 0.4], [0.9, 0.2, 0.25]),
        reference: config.reference(),
        applied_previous: InputVector::new(60.0, 20.0, -3.0),
        disturbance: InputVector::zeros(),
    };
    let nominal = [10.0, -5.0, 1.0, 4.0, 2.0, -0.5, -3.0, 1.0, 0.2];
    problem.build(&input, PredictionModel::PlannedTrajectory, &nominal);
    let rollout = |moves: &[f64]| {
        let mut x = input.estimate;
        let mut u = input.applied_previous;
        let mut out = DVector::zeros(6 * 8);
        for i in 0..8 {
            if i < 3 {
                u += InputVector::new(moves[3 * i], moves[3 * i + 1], moves[3 * i + 2]);
            }
            x = model.step(&x, &u, 0.2, 1);
            out.rows_mut(6 * i, 6).copy_from(&x);
        }
        out
    };
    let g = problem.step_response();
    for j in 0..9 {
        let h = 1e-3;
        let (mut plus, mut minus) = (nominal, nominal);
        plus[j] += h;
        minus[j] -= h;
        let fd = (rollout(&plus) - rollout(&minus)) / (2.0 * h);
        let column = g.column(j).into_owned();
        assert!(relative_error(&column, &fd) < 1e-6, "column {j}: {:e}", relative_error(&column, &fd));
    }
    // And X_free is the linear extrapolation X(ΔU⁰) − G ΔU⁰.
    let x_nominal = rollout(&nominal);
    let shift = g * DVector::from_column_slice(&nominal);
    for (i, x) in problem.free_response().iter().enumerate() {
        for k in 0..6 {
            assert!((x[k] - (x_nominal[6 * i + k] - shift[6 * i + k])).abs() < 1e-9);
        }
    }
}

#[test]
fn linear_mpc_moves_equal_clarabels_unconstrained_optimum() {
    // Closed-loop ticks of linear MPC at two horizons. The reference QP is built without the
    // controller's code: G and X_free by brute-force simulation of the Euler-discretized
    // affine model, then min ‖√Q̄(X_free + GΔU − X_ref)‖² + ‖√R̄ΔU‖² by Clarabel. The moves
    // must agree to 1e-6 relative (the bar; Clarabel is good to ~1e-9 here).
    for (n, nu) in [(9, 1), (11, 5)] {
        let mut config = calm_config();
        // The reference rebuilds J without a terminal cost; the terminal cost's H and g are
        // checked against a direct evaluation of J in terminal_cost.rs.
        config.mpc.terminal_cost = auvmpc::control::TerminalCostKind::None;
        config.mpc.horizon = n;
        config.mpc.control_horizon = nu;
        let horizon = Horizon { prediction: n, control: nu };
        let model = config.control_model();
        let (rows, _) = run_loop(&config, Scheme::Lmpc, 4);
        let mut controller = config.controller(Scheme::Lmpc);
        for (k, input) in recorded_inputs(&config, &rows).iter().enumerate() {
            controller.step(input);
            let AnyController::Lmpc(lmpc) = &controller else { unreachable!() };
            let xhat = input.estimate;
            let lin = discretize(
                &model.state_jacobian(&xhat),
                &model.input_jacobian(),
                &model.derivative(&xhat, &input.applied_previous),
                config.scenario.ts,
                Discretization::Euler,
            );
            let free = simulate_affine(&lin.a, &lin.b, &lin.offset, &xhat, horizon, &DVector::zeros(3 * nu));
            let g = DMatrix::from_fn(6 * n, 3 * nu, |row, j| {
                let mut unit = DVector::zeros(3 * nu);
                unit[j] = 1.0;
                simulate_affine(&lin.a, &lin.b, &lin.offset, &xhat, horizon, &unit)[row] - free[row]
            });
            let target = auvmpc::model::state::reference_near(&input.reference, &xhat);
            let reference = clarabel_moves(&config, &free, &g, &target);
            let gap = relative_error(lmpc.moves(), &reference);
            assert!(gap < 1e-6, "N {n} Nu {nu} tick {k}: {gap:e}");
        }
    }
}

#[test]
fn fixed_linear_mpc_moves_equal_clarabels_on_the_qp_of_its_one_model() {
    // The chapter's linear MPC (lmpc.model = fixed): the reference QP is built without the
    // controller's code from the hand-written model at the operating point x̄ = (η₀, 0),
    // ū = 0 (Euler: F = I + Ts·A_c with A_c's rotation block at ψ₀ and −d/m on the velocity
    // diagonal, G = Ts·B_c; an equilibrium, so no affine term): X_free and the dynamic matrix
    // by brute-force simulation of x⁺ = F x + G u, then Clarabel. Moves agree to 1e-6
    // relative, at every tick of a closed loop whose estimate turns and moves — so the
    // controller never relinearizes: its G is moreover the same bit for bit at every tick.
    for (n, nu) in [(9, 1), (11, 5)] {
        let mut config = calm_config().for_reading(auvmpc::config::Reading::Chapter);
        config.mpc.horizon = n;
        config.mpc.control_horizon = nu;
        let (m, d, ts) = (config.model.mass, config.model.damping, config.scenario.ts);
        let psi0 = config.scenario.initial_position[2];
        let mut a = nalgebra::SMatrix::<f64, 6, 6>::identity();
        let mut b = nalgebra::SMatrix::<f64, 6, 3>::zeros();
        a[(0, 3)] = ts * psi0.cos();
        a[(0, 4)] = -ts * psi0.sin();
        a[(1, 3)] = ts * psi0.sin();
        a[(1, 4)] = ts * psi0.cos();
        a[(2, 5)] = ts;
        for i in 0..3 {
            a[(3 + i, 3 + i)] -= ts * d[i] / m[i];
            b[(3 + i, i)] = ts / m[i];
        }
        let (rows, _) = run_loop(&config, Scheme::Lmpc, 4);
        let mut controller = config.controller(Scheme::Lmpc);
        let mut first_g: Option<DMatrix<f64>> = None;
        let inputs = recorded_inputs(&config, &rows);
        for (k, input) in inputs.iter().enumerate().step_by(7) {
            controller.step(input);
            let AnyController::Lmpc(lmpc) = &controller else { unreachable!() };
            // x⁺ = F x + G (u(k−1) + Σ moves): simulate_affine with x̂ = 0 is exactly that,
            // with the held input's contribution as the constant term.
            let held = b * input.applied_previous;
            let simulate = |moves: &DVector<f64>| {
                let mut x = input.estimate;
                let mut u = InputVector::zeros();
                let mut out = DVector::zeros(6 * n);
                for i in 0..n {
                    if i < nu {
                        u += InputVector::new(moves[3 * i], moves[3 * i + 1], moves[3 * i + 2]);
                    }
                    x = a * x + held + b * u;
                    out.rows_mut(6 * i, 6).copy_from(&x);
                }
                out
            };
            let free = simulate(&DVector::zeros(3 * nu));
            let g = DMatrix::from_fn(6 * n, 3 * nu, |row, j| {
                let mut unit = DVector::zeros(3 * nu);
                unit[j] = 1.0;
                simulate(&unit)[row] - free[row]
            });
            let target = auvmpc::model::state::reference_near(&input.reference, &input.estimate);
            let reference = clarabel_moves(&config, &free, &g, &target);
            let gap = relative_error(lmpc.moves(), &reference);
            assert!(gap < 1e-6, "N {n} Nu {nu} tick {k}: {gap:e}");
            let ours = lmpc.problem().step_response().clone();
            assert!(
                relative_error(&DVector::from_column_slice(ours.as_slice()), &DVector::from_column_slice(g.as_slice()))
                    < 1e-12
            );
            match &first_g {
                None => first_g = Some(ours),
                Some(first) => assert_eq!(first, &ours, "G changed at tick {k}: something relinearized"),
            }
        }
        assert!(inputs.iter().any(|i| i.estimate[3].abs() > 0.3), "the loop moved");
    }
}

/// The pre-stabilized affine prediction simulated step by step, outside the controller's code:
/// x₀ = x̂, w_i = ū + Σ_{l ≤ min(i, Nu−1)} ΔU_l, u_i = w_i − K(x_i − x̂),
/// x_{i+1} = x̂ + A(x_i − x̂) + d + B(u_i − ū). Returns (X, U) stacked.
fn simulate_prestabilized(
    lin: &auvmpc::model::discretize::DiscreteModel,
    k: &nalgebra::SMatrix<f64, 3, 6>,
    xhat: &StateVector,
    ubar: &InputVector,
    horizon: Horizon,
    moves: &DVector<f64>,
) -> (DVector<f64>, DVector<f64>) {
    let (mut x, mut w) = (*xhat, *ubar);
    let mut states = DVector::zeros(6 * horizon.prediction);
    let mut inputs = DVector::zeros(3 * horizon.prediction);
    for i in 0..horizon.prediction {
        if i < horizon.control {
            w += InputVector::new(moves[3 * i], moves[3 * i + 1], moves[3 * i + 2]);
        }
        let u = w - k * (x - xhat);
        inputs.rows_mut(3 * i, 3).copy_from(&u);
        x = xhat + lin.a * (x - xhat) + lin.offset + lin.b * (u - ubar);
        states.rows_mut(6 * i, 6).copy_from(&x);
    }
    (states, inputs)
}

#[test]
fn prestabilized_step_response_equals_brute_force_simulation() {
    // Linear MPC's pre-stabilized G (moves 1…Nu−1 are shifted copies of move 0's columns),
    // X_free and the input rows ∂u/∂ΔU, u_free against the closed-loop affine prediction
    // simulated directly. The prediction is linear in ΔU, so column j of G is the response to
    // the unit move e_j exactly, up to the rounding of two simulations' difference: 1e-9 of the column's
    // size (the closed loop is stable, so nothing grows).
    let mut config = calm_config();
    config.mpc.prestabilize = auvmpc::config::Prestabilize::Feedback;
    let model = config.control_model();
    let xhat = state_from_parts([0.5, -0.3, 0.9], [0.8, -0.2, 0.3]);
    let ubar = InputVector::new(80.0, -30.0, 5.0);
    for (n, nu) in [(12, 1), (20, 3), (50, 10), (9, 9)] {
        (config.mpc.horizon, config.mpc.control_horizon) = (n, nu);
        let horizon = Horizon { prediction: n, control: nu };
        let mut problem = CondensedProblem::new(config.mpc_settings(), model);
        assert!(problem.is_prestabilized());
        let input = auvmpc::control::ControlInput {
            tick: 0,
            estimate: xhat,
            reference: config.reference(),
            applied_previous: ubar,
            disturbance: InputVector::zeros(),
        };
        problem.build(&input, PredictionModel::Affine, &[]);
        let (lin, k) = (*problem.linearization(), problem.feedback_gain());
        let (free, free_inputs) = simulate_prestabilized(&lin, &k, &xhat, &ubar, horizon, &DVector::zeros(3 * nu));
        let stacked = DVector::from_iterator(6 * n, problem.free_response().iter().flat_map(|x| x.iter().copied()));
        assert!(relative_error(&stacked, &free) < 1e-12, "N {n} Nu {nu}: X_free");
        let (rows, offsets) = problem.input_rows().expect("pre-stabilized");
        let offsets = DVector::from_iterator(3 * n, offsets.iter().flat_map(|u| u.iter().copied()));
        assert!(relative_error(&offsets, &free_inputs) < 1e-12, "N {n} Nu {nu}: u_free");
        for j in 0..3 * nu {
            let mut unit = DVector::zeros(3 * nu);
            unit[j] = 1.0;
            let (states, inputs) = simulate_prestabilized(&lin, &k, &xhat, &ubar, horizon, &unit);
            let (g, d) = (problem.step_response().column(j).into_owned(), rows.column(j).into_owned());
            // Relative to the column's own size (G's entries are ~1e-3 m per N).
            let error = (&g - (states - &free)).amax() / g.amax();
            assert!(error < 1e-9, "N {n} Nu {nu} column {j} of G: {error:e}");
            let error = (&d - (inputs - &free_inputs)).amax() / d.amax();
            assert!(error < 1e-9, "N {n} Nu {nu} column {j} of ∂u/∂ΔU: {error:e}");
        }
    }
}
