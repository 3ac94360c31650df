//! Long horizons (issue 16): every scheme at N ∈ {9, 20, 50, 100} × Nu ∈ {1, 3, 10} in the
//! experiment-1 scenario, the pre-stabilized prediction against the held one, and the QPs of
//! long horizons against Clarabel.

use crate::reference::clarabel_solve;
use crate::util::{recorded_inputs, relative_error, run_loop};
use auvmpc::config::{Config, Prestabilize};
use auvmpc::control::qp::DenseQp;
use auvmpc::control::{AnyController, Controller, Fallback, Scheme, SolveStatus};
use auvmpc::model::state_difference;
use nalgebra::DVector;

const HORIZONS: [usize; 4] = [9, 20, 50, 100];
const CONTROL_HORIZONS: [usize; 3] = [1, 3, 10];
const SEEDS: [u64; 5] = [1, 2, 3, 4, 5];

/// The experiment-1 scenario (`Config::default`) at (N, Nu).
fn at(n: usize, nu: usize) -> Config {
    let mut c = Config::default();
    (c.mpc.horizon, c.mpc.control_horizon) = (n, nu);
    c
}

/// (N, Nu) of the grid that are valid (Nu ≤ N: N = 9 takes Nu ≤ 9).
fn grid() -> impl Iterator<Item = (usize, usize)> {
    HORIZONS.into_iter().flat_map(|n| CONTROL_HORIZONS.into_iter().filter(move |&nu| nu <= n).map(move |nu| (n, nu)))
}

/// Final position error (m) of one loop and the statuses it met.
fn final_error_and_statuses(config: &Config, scheme: Scheme, seed: u64) -> (f64, Vec<(SolveStatus, Fallback)>) {
    let mut closed_loop = auvmpc::sim::ClosedLoop::new(config, scheme, seed, 1);
    let mut statuses = Vec::new();
    while !closed_loop.finished() {
        let out = closed_loop.step().output;
        statuses.push((out.status, out.fallback));
    }
    let e = state_difference(closed_loop.vehicle().state(), &config.reference());
    (e[0].hypot(e[1]), statuses)
}

#[test]
fn linear_mpc_and_the_qp_schemes_solve_every_tick_of_every_long_horizon() {
    // Every tick solved by the scheme's own solver (MPC-RNN: or by the exact QP it falls back
    // to first, whose answer is the optimum as well), never `numerical_error`. The final error
    // is judged against the same scheme at N = 9 and the same Nu (Nu = 9 for Nu = 10) and seed:
    // a longer horizon may not make it worse by more than 0.10 m — the filter's own position
    // error bound (closed_loop.rs), which no horizon removes.
    for scheme in [Scheme::Lmpc, Scheme::Qp, Scheme::Rnn] {
        let (mut worst, mut largest) = (f64::NEG_INFINITY, 0.0f64);
        for seed in SEEDS {
            let base: Vec<f64> = CONTROL_HORIZONS
                .iter()
                .map(|&nu| final_error_and_statuses(&at(9, nu.min(9)), scheme, seed).0)
                .collect();
            for (n, nu) in grid() {
                let (error, statuses) = final_error_and_statuses(&at(n, nu), scheme, seed);
                for (k, &(status, fallback)) in statuses.iter().enumerate() {
                    let ok = status == SolveStatus::Solved
                        || (scheme == Scheme::Rnn && status == SolveStatus::MaxIterations && fallback == Fallback::Qp);
                    assert!(ok, "{scheme} N={n} Nu={nu} seed {seed} tick {k}: {status} ({fallback})");
                }
                let reference = base[CONTROL_HORIZONS.iter().position(|&v| v == nu).unwrap()];
                if n > 9 {
                    (worst, largest) = (worst.max(error - reference), largest.max(error));
                }
                assert!(
                    error <= reference + 0.10,
                    "{scheme} N={n} Nu={nu} seed {seed}: final error {error:.3} m vs {reference:.3} m at N = 9"
                );
            }
        }
        eprintln!("{scheme}, N > 9: largest final error {largest:.3} m, largest excess over N = 9 {worst:+.3} m");
    }
}

#[test]
fn nmpc_solves_every_tick_of_every_long_horizon() {
    // NMPC predicts pre-stabilized too (for N > 11): every tick solved by LM, none at its
    // iteration cap or `numerical_error`, and the final error judged against N = 9 as above.
    let (mut worst, mut largest) = (f64::NEG_INFINITY, 0.0f64);
    for seed in SEEDS {
        let base: Vec<f64> = CONTROL_HORIZONS
            .iter()
            .map(|&nu| final_error_and_statuses(&at(9, nu.min(9)), Scheme::Nmpc, seed).0)
            .collect();
        for (n, nu) in grid().filter(|&(n, _)| n > 9) {
            let (error, statuses) = final_error_and_statuses(&at(n, nu), Scheme::Nmpc, seed);
            for (k, &(status, _)) in statuses.iter().enumerate() {
                assert_eq!(status, SolveStatus::Solved, "nmpc N={n} Nu={nu} seed {seed} tick {k}");
            }
            let reference = base[CONTROL_HORIZONS.iter().position(|&v| v == nu).unwrap()];
            assert!(error <= reference + 0.10, "nmpc N={n} Nu={nu} seed {seed}: {error:.3} m vs {reference:.3} m");
            (worst, largest) = (worst.max(error - reference), largest.max(error));
        }
    }
    eprintln!("nmpc, N > 9: largest final error {largest:.3} m, largest excess over N = 9 {worst:+.3} m");
}

#[test]
fn long_horizon_qps_are_solved_to_clarabels_optimum() {
    // Every 10th tick of a loop: the QP MPC-QP and MPC-RNN solved, the solution they used
    // against Clarabel's (1e-6 relative, as in qp_solver.rs; Clarabel's 1e-10 tolerances leave
    // it ~1e-9 accurate); linear MPC's unconstrained optimum against Clarabel on W = 2H, c = −2g.
    for (n, nu) in [(20, 3), (50, 10), (100, 3), (100, 10)] {
        let config = at(n, nu);
        for scheme in [Scheme::Qp, Scheme::Rnn] {
            let mut closed_loop = auvmpc::sim::ClosedLoop::new(&config, scheme, 1, 1);
            while !closed_loop.finished() {
                let tick = closed_loop.step().row.tick;
                if !tick.is_multiple_of(10) {
                    continue;
                }
                let c = closed_loop.controller().qp_controller().expect("a QP scheme");
                let (reference, status) = clarabel_solve(c.qp());
                assert_eq!(status, clarabel::solver::SolverStatus::Solved, "{scheme} N={n} Nu={nu} tick {tick}");
                let error = relative_error(c.solution(), &reference);
                assert!(error <= 1e-6, "{scheme} N={n} Nu={nu} tick {tick}: relative error {error:e}");
            }
        }
        let mut closed_loop = auvmpc::sim::ClosedLoop::new(&config, Scheme::Lmpc, 1, 1);
        while !closed_loop.finished() {
            let tick = closed_loop.step().row.tick;
            if !tick.is_multiple_of(10) {
                continue;
            }
            let AnyController::Lmpc(lmpc) = closed_loop.controller() else { unreachable!() };
            let p = lmpc.problem();
            let moves = p.hessian().nrows();
            let qp = DenseQp::hard(
                p.hessian() * 2.0,
                -p.gradient() * 2.0,
                nalgebra::DMatrix::identity(moves, moves),
                DVector::from_element(moves, f64::NEG_INFINITY),
                DVector::from_element(moves, f64::INFINITY),
            );
            let (reference, _) = clarabel_solve(&qp);
            let error = relative_error(lmpc.moves(), &reference);
            assert!(error <= 1e-6, "lmpc N={n} Nu={nu} tick {tick}: relative error {error:e}");
        }
    }
}

#[test]
fn without_move_blocking_prestabilized_and_held_predictions_give_the_same_move() {
    // Nu = N: u_i = w_i − K(x_i − x̂) is a change of variables of the same problem, and
    // u₀ = u(k−1) + Δw₀, so linear MPC's applied move is the same up to the rounding of two
    // different solves: 1e-9 relative to the move's size, the bar. Both linear models:
    // the affine one relinearized each tick and the chapter's fixed one.
    for fixed in [false, true] {
        let mut config = at(9, 9);
        if fixed {
            config = config.for_reading(auvmpc::config::Reading::ChapterTuned);
        }
        let (rows, _) = run_loop(&config, Scheme::Lmpc, 1);
        let mut held = config.clone();
        held.mpc.prestabilize = Prestabilize::None;
        let mut stabilized = config.clone();
        stabilized.mpc.prestabilize = Prestabilize::Feedback;
        let (mut a, mut b) = (held.controller(Scheme::Lmpc), stabilized.controller(Scheme::Lmpc));
        for (k, input) in recorded_inputs(&config, &rows).iter().enumerate() {
            a.step(input);
            b.step(input);
            let (AnyController::Lmpc(a), AnyController::Lmpc(b)) = (&a, &b) else { unreachable!() };
            let (da, db) = (a.moves().rows(0, 3).into_owned(), b.moves().rows(0, 3).into_owned());
            let error = (&da - &db).amax() / da.amax().max(1.0);
            assert!(error <= 1e-9, "fixed={fixed} tick {k}: Δu₀ {da} vs {db} (relative {error:e})");
        }
    }
}

#[test]
fn long_horizon_nmpc_costs_match_panoc() {
    // NMPC at N = 50 and 100, Nu = 3, on every 10th tick of its loop: LM's merit within 1e-6
    // (relative) of OpEn PANOC's on the same (pre-stabilized) problem where PANOC converges (as
    // in nmpc.rs).
    for n in [50, 100] {
        panoc_agrees(&at(n, 3));
    }
}

fn panoc_agrees(config: &Config) {
    let config = config.clone();
    let (rows, _) = run_loop(&config, Scheme::Nmpc, 1);
    let mut controller = config.controller(Scheme::Nmpc);
    let mut compared = 0;
    for (k, input) in recorded_inputs(&config, &rows).iter().enumerate() {
        let out = controller.step(input);
        if !k.is_multiple_of(10) {
            continue;
        }
        assert_eq!(out.status, SolveStatus::Solved, "tick {k}");
        let AnyController::Nmpc(nmpc) = &controller else { unreachable!() };
        let lm = nmpc.last_report().expect("solved").cost;
        if let Ok((open, _)) = crate::reference::panoc_solve(&config, input) {
            let gap = (lm - open) / open.max(1e-12);
            assert!(gap <= 1e-6, "N={} tick {k}: LM {lm} vs PANOC {open} (relative {gap:e})", config.mpc.horizon);
            compared += 1;
        }
    }
    assert!(compared >= 5, "PANOC converged on only {compared} of 10 sampled ticks");
}

#[test]
fn the_chapters_reading_predicts_long_horizons_without_a_numerical_error() {
    // The chapter's models: linear MPC on its one fixed linear model (pre-stabilized by K at
    // that model's own heading) and the QP schemes linearized at the current point (MPC-NPL).
    // At N ≥ 20 no tick meets `numerical_error` (at N = 9 MPC-NPL's Nu ≥ 3 loops diverge, the
    // chapter's own reading; see config/exp2.toml).
    for scheme in [Scheme::Lmpc, Scheme::Qp, Scheme::Rnn] {
        for seed in [1, 2] {
            for (n, nu) in grid().filter(|&(n, _)| n >= 20) {
                let config = at(n, nu).for_reading(auvmpc::config::Reading::ChapterTuned);
                let (_, statuses) = final_error_and_statuses(&config, scheme, seed);
                for (k, &(status, fallback)) in statuses.iter().enumerate() {
                    assert_ne!(
                        status,
                        SolveStatus::NumericalError,
                        "{scheme} N={n} Nu={nu} seed {seed} tick {k} ({fallback})"
                    );
                }
            }
        }
    }
}

#[test]
fn pre_stabilized_nmpc_plans_the_inputs_its_prediction_applies() {
    // The fallback replays the plan's inputs. Pre-stabilized, they are not the decision U but
    // u_j = sat(U_j − K(ψ̂)(x_j − x̂)) along the rollout; recomputed here from the model and
    // the LQR gain directly. Agreement to 1e-9 N (rounding of one RK4 step and a 3×6 product
    // on inputs of O(100) N), and U_1 must differ from u_1 for the check to mean anything.
    let config = at(20, 3);
    let (rows, _) = run_loop(&config, Scheme::Nmpc, 1);
    let settings = config.mpc_settings();
    let model = config.control_model();
    let gain = auvmpc::predict::PrestabilizingGain::lqr(
        &model,
        &settings.state_weight,
        &settings.input_rate_weight,
        settings.ts,
        settings.discretization,
    )
    .expect("the LQR gain exists");
    let mut controller = config.controller(Scheme::Nmpc);
    let mut largest_difference: f64 = 0.0;
    for input in recorded_inputs(&config, &rows).iter().take(30) {
        controller.step(input);
        let AnyController::Nmpc(nmpc) = &controller else { unreachable!() };
        if nmpc.last_report().map(|r| r.status) != Some(SolveStatus::Solved) {
            continue;
        }
        let (u, plan) = (nmpc.decision(), nmpc.plan());
        let k = gain.at_heading(input.estimate[auvmpc::model::state::PSI]);
        let model = model.with_disturbance(&input.disturbance);
        let mut x = input.estimate;
        for j in 0..3 {
            let block = auvmpc::model::InputVector::new(u[3 * j], u[3 * j + 1], u[3 * j + 2]);
            let expected = settings.limits.saturate(&(block - k * state_difference(&x, &input.estimate)));
            for c in 0..3 {
                assert!(
                    (plan[3 * j + c] - expected[c]).abs() <= 1e-9,
                    "tick {} u_{j}: {plan} vs {expected}",
                    input.tick
                );
            }
            largest_difference = largest_difference.max((block - expected).amax());
            x = auvmpc::model::ProcessModel::step(&model, &x, &expected, settings.ts, settings.substeps);
        }
    }
    assert!(
        largest_difference > 1.0,
        "U and the planned inputs never differed by 1 N: the test would not tell them apart"
    );
}
