//! The DARE terminal cost (`mpc.terminal_cost = "dare"`): P against the Riccati equation
//! evaluated independently, the LQR closed loop's stability, the finite-horizon MPC with the
//! terminal cost against the infinite-horizon LQR, the condensed H and g against a direct
//! evaluation of J, NMPC's terminal rows against central differences, and the configuration.

use crate::util::repo_path;
use auvmpc::config::{Config, LinearModelChoice, OperatingPoint, Prestabilize, Reading, load};
use auvmpc::control::condensed::{CondensedProblem, PredictionModel};
use auvmpc::control::nmpc::{JacobianMethod, LeastSquares, TrackingResiduals};
use auvmpc::control::terminal::TerminalCost;
use auvmpc::control::{ControlInput, Controller, LinearMpc, SteadyTarget, TerminalCostKind};
use auvmpc::model::discretize::{Discretization, discretize};
use auvmpc::model::process::ProcessModel;
use auvmpc::model::state::{PSI, reference_near};
use auvmpc::model::{InputVector, StateVector};
use nalgebra::{DMatrix, DVector};

/// A deterministic pseudo-random number in [−1, 1) (a linear congruential generator).
fn uniform(state: &mut u64) -> f64 {
    *state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

/// (Ã, B̃, Q̃, R) of the velocity-form model at rest at `heading` under `d`, built here from the
/// controller model's Jacobians (dynamic matrices, not the library's augmented form).
fn augmented_model(
    config: &Config,
    heading: f64,
    d: &InputVector,
) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let mut at = config.reference();
    at[PSI] = heading;
    let rest = SteadyTarget::new(&at, d);
    let model = config.control_model().with_disturbance(d);
    let (f0, a_c) = model.derivative_and_jacobian(&rest.state, &rest.input);
    let lin = discretize(&a_c, &model.input_jacobian(), &f0, config.scenario.ts, config.model.discretization);
    let a = DMatrix::from_fn(9, 9, |r, c| match (r < 6, c < 6) {
        (true, true) => lin.a[(r, c)],
        (true, false) => lin.b[(r, c - 6)],
        (false, true) => 0.0,
        (false, false) => f64::from(u8::from(r == c)),
    });
    let b = DMatrix::from_fn(9, 3, |r, c| if r < 6 { lin.b[(r, c)] } else { f64::from(u8::from(r - 6 == c)) });
    let q = DMatrix::from_fn(9, 9, |r, c| if r == c && r < 6 { config.mpc.state_weight[r] } else { 0.0 });
    let rw = DMatrix::from_fn(3, 3, |r, c| if r == c { config.mpc.input_rate_weight[r] } else { 0.0 });
    (a, b, q, rw)
}

/// K = (R + BᵀPB)⁻¹BᵀPA by a general LU solve.
fn lqr_gain(a: &DMatrix<f64>, b: &DMatrix<f64>, r: &DMatrix<f64>, p: &DMatrix<f64>) -> DMatrix<f64> {
    let s = r + b.transpose() * p * b;
    s.lu().solve(&(b.transpose() * p * a)).expect("R + BᵀPB is invertible")
}

/// ρ(m) from a real Schur form (capped iterations: `None` never passes a test).
fn spectral_radius(m: &DMatrix<f64>) -> f64 {
    let schur = nalgebra::Schur::try_new(m.clone(), f64::EPSILON, 100_000).expect("the Schur iteration converges");
    schur.complex_eigenvalues().iter().map(|l| l.norm()).fold(0.0, f64::max)
}

#[test]
fn p_satisfies_the_riccati_equation_and_its_lqr_loop_is_stable() {
    // ‖P − (Q̃ + ÃᵀPÃ − ÃᵀPB̃(R + B̃ᵀPB̃)⁻¹B̃ᵀPÃ)‖_max / ‖P‖_max ≤ 1e-9, evaluated with a general
    // LU here; the solver itself stops at 1e-10. Headings, disturbances and both
    // discretizations, so that A's rotation and its disturbed ψ column are exercised.
    for discretization in [Discretization::Euler, Discretization::Zoh] {
        for (heading, d) in [
            (std::f64::consts::FRAC_PI_4, InputVector::zeros()),
            (-2.5, InputVector::zeros()),
            (1.0, InputVector::new(30.0, -20.0, 5.0)),
        ] {
            let mut config = Config::default();
            config.mpc.terminal_cost = TerminalCostKind::Dare;
            config.model.discretization = discretization;
            let mut terminal = TerminalCost::new(&config.mpc_settings(), &config.control_model()).expect("dare");
            assert!(terminal.update(&config.reference(), heading, &d));
            let p = terminal.riccati().expect("solved").p;
            let p = DMatrix::from_fn(9, 9, |r, c| p[(r, c)]);
            let (a, b, q, r) = augmented_model(&config, heading, &d);
            let k = lqr_gain(&a, &b, &r, &p);
            let rhs = &q + a.transpose() * &p * &a - a.transpose() * &p * &b * &k;
            let residual = (&p - rhs).amax() / p.amax();
            assert!(residual <= 1e-9, "{discretization:?} ψ {heading} d {d:?}: residual {residual:e}");
            let rho = spectral_radius(&(&a - &b * &k));
            assert!(rho < 1.0, "{discretization:?} ψ {heading}: closed-loop spectral radius {rho}");
            // The open loop has eigenvalues on the unit circle (the integrators): the gain is
            // what makes it stable.
            assert!(spectral_radius(&a) >= 1.0 - 1e-12);
            // P_f = P − Q̃ is what J gains, and its factor reproduces it.
            let weight = terminal.weight();
            let factor = terminal.factor();
            assert!((factor.transpose() * factor - weight).amax() <= 1e-9 * weight.amax());
            assert!((DMatrix::from_fn(9, 9, |r, c| weight[(r, c)]) - (&p - &q)).amax() <= 1e-12 * p.amax());
        }
    }
}

/// The linear MPC with Nu = N and the terminal cost, and the infinite-horizon LQR, from the
/// same z₀: their first moves.
fn first_moves(
    config: &Config,
    estimate: StateVector,
    previous: InputVector,
    heading: f64,
) -> (DVector<f64>, DVector<f64>) {
    let settings = config.mpc_settings();
    let mut mpc = LinearMpc::new(settings, config.control_model(), config.linear_prediction());
    let input = ControlInput {
        tick: 0,
        estimate,
        reference: config.reference(),
        applied_previous: previous,
        disturbance: InputVector::zeros(),
    };
    mpc.step(&input);
    let moves = mpc.moves().rows(0, 3).into_owned();
    // −K z₀, z₀ = (x̂ − x_s, u(k−1) − u_s), with P from the library and K from it here.
    let mut dare = settings;
    dare.terminal_cost = TerminalCostKind::Dare;
    let mut terminal = TerminalCost::new(&dare, &config.control_model()).expect("dare");
    assert!(terminal.update(&config.reference(), heading, &InputVector::zeros()));
    let p = terminal.riccati().expect("solved").p;
    let (a, b, _, r) = augmented_model(config, heading, &InputVector::zeros());
    let k = lqr_gain(&a, &b, &r, &DMatrix::from_fn(9, 9, |r, c| p[(r, c)]));
    let target = reference_near(&config.reference(), &estimate);
    let z = DVector::from_fn(9, |i, _| if i < 6 { estimate[i] - target[i] } else { previous[i - 6] });
    (moves, -(k * z))
}

#[test]
fn with_the_terminal_cost_the_first_move_is_the_infinite_horizon_lqr_move() {
    // Linear MPC is unconstrained (saturation acts after the solve), and with Nu = N its
    // finite-horizon problem plus V_f = ‖z_N‖²_{P−Q̃} is the infinite-horizon LQ problem on
    // the prediction's own linear model, so Δu₀ = −K z₀ exactly. The tolerance 1e-7 relative
    // covers the Cholesky solve of H (condition number ≤ 1e8 here: the errors are ε·cond ≈
    // 1e-8) and P's residual (1e-10). Without the terminal cost the first move differs by
    // more than 0.1 % (0.9 % at N = 15, more at N = 9), so the comparison can fail.
    let mut seed = 7;
    for (model, prestabilize, horizon) in [
        (LinearModelChoice::Fixed, Prestabilize::None, 9),
        (LinearModelChoice::Fixed, Prestabilize::Feedback, 12),
        (LinearModelChoice::Successive, Prestabilize::None, 9),
        (LinearModelChoice::Successive, Prestabilize::Feedback, 15),
    ] {
        for _ in 0..4 {
            let mut config = Config::default();
            config.mpc.terminal_cost = TerminalCostKind::Dare;
            config.lmpc.model = model;
            config.lmpc.operating_point = OperatingPoint::Setpoint;
            config.mpc.prestabilize = prestabilize;
            (config.mpc.horizon, config.mpc.control_horizon) = (horizon, horizon);
            let reference = config.reference();
            let mut estimate = reference;
            estimate[0] += 0.5 * uniform(&mut seed);
            estimate[1] += 0.5 * uniform(&mut seed);
            // The successive model is the linearization at x̂: at rest it is linear at any
            // heading (the fixed one at ψ̄ = ψ_ref takes velocities and heading errors too).
            let heading = match model {
                LinearModelChoice::Fixed => {
                    estimate[PSI] += 0.2 * uniform(&mut seed);
                    for j in 3..6 {
                        estimate[j] = 0.1 * uniform(&mut seed);
                    }
                    reference[PSI]
                }
                LinearModelChoice::Successive => {
                    estimate[PSI] += 0.3 * uniform(&mut seed);
                    estimate[PSI]
                }
            };
            let previous =
                InputVector::new(20.0 * uniform(&mut seed), 20.0 * uniform(&mut seed), 3.0 * uniform(&mut seed));
            let (mpc, lqr) = first_moves(&config, estimate, previous, heading);
            let error = (&mpc - &lqr).norm() / lqr.norm();
            assert!(error <= 1e-7, "{model:?} {prestabilize:?} N {horizon}: MPC {mpc} vs LQR {lqr}: {error:e}");
            config.mpc.terminal_cost = TerminalCostKind::None;
            let (without, _) = first_moves(&config, estimate, previous, heading);
            let error = (&without - &lqr).norm() / lqr.norm();
            assert!(error > 1e-3, "{model:?} N {horizon}: without the terminal cost the move is {error:e} from LQR's");
        }
    }
}

/// J(ΔU) evaluated directly: the affine model of the last build stepped by hand, inputs held
/// after Nu (or fed back with the build's K), the stage costs, and ‖z_N‖²_{P_f}.
fn direct_cost(problem: &CondensedProblem, input: &ControlInput, moves: &DVector<f64>) -> f64 {
    let s = problem.settings();
    let (n, nu) = (s.horizon.prediction, s.horizon.control);
    let lin = problem.linearization();
    let k = problem.feedback_gain();
    let target = reference_near(&input.reference, &input.estimate);
    let (mut x, mut w, mut before) = (input.estimate, input.applied_previous, input.applied_previous);
    let mut cost = 0.0;
    let mut last = InputVector::zeros();
    for i in 0..n {
        if i < nu {
            w += InputVector::new(moves[3 * i], moves[3 * i + 1], moves[3 * i + 2]);
        }
        let u = w - k * (x - input.estimate);
        if i < nu {
            let du = u - before;
            cost += (0..3).map(|c| s.input_rate_weight[c] * du[c] * du[c]).sum::<f64>();
            before = u;
        }
        last = u;
        x = input.estimate + lin.a * (x - input.estimate) + lin.offset + lin.b * (u - input.applied_previous);
        cost += (0..6).map(|j| s.state_weight[j] * (x[j] - target[j]).powi(2)).sum::<f64>();
    }
    if problem.has_terminal_cost() {
        let t = problem.terminal_cost().expect("configured");
        let z = nalgebra::SVector::<f64, 9>::from_fn(|i, _| {
            if i < 6 { x[i] - target[i] } else { last[i - 6] - t.steady_input()[i - 6] }
        });
        cost += (z.transpose() * t.weight() * z)[0];
    }
    cost
}

#[test]
fn the_condensed_hessian_and_gradient_equal_a_direct_evaluation_of_j() {
    // J(d) − J(0) = dᵀHd − 2gᵀd for a quadratic J: on random d, both ways, relative 1e-9 (the
    // sums are O(1e6) with rounding O(1e-16) per term over ≤ 200 terms).
    let mut seed = 11;
    for (horizon, control, prestabilize, disturbed) in
        [(9, 1, Prestabilize::None, false), (9, 3, Prestabilize::None, true), (20, 4, Prestabilize::Feedback, true)]
    {
        let mut config = Config::default();
        config.mpc.terminal_cost = TerminalCostKind::Dare;
        (config.mpc.horizon, config.mpc.control_horizon) = (horizon, control);
        config.mpc.prestabilize = prestabilize;
        let settings = config.mpc_settings();
        let estimate = StateVector::from_column_slice(&[1.0, 0.5, 0.3, 0.4, 0.1, 0.05]);
        let disturbance = if disturbed { InputVector::new(3.0, -2.0, 0.4) } else { InputVector::zeros() };
        let input = ControlInput {
            tick: 0,
            estimate,
            reference: config.reference(),
            applied_previous: InputVector::new(20.0, -10.0, 2.0),
            disturbance,
        };
        let mut problem = CondensedProblem::new(settings, config.control_model());
        problem.build(&input, PredictionModel::Affine, &[]);
        assert!(problem.has_terminal_cost());
        let (h, g) = (problem.hessian().clone(), problem.gradient().clone());
        let base = direct_cost(&problem, &input, &DVector::zeros(3 * control));
        for _ in 0..5 {
            let d = DVector::from_fn(3 * control, |i, _| (if i % 3 == 2 { 2.0 } else { 30.0 }) * uniform(&mut seed));
            let direct = direct_cost(&problem, &input, &d) - base;
            let quadratic = (d.transpose() * &h * &d)[0] - 2.0 * g.dot(&d);
            let scale = base.abs() + direct.abs();
            assert!(
                (direct - quadratic).abs() <= 1e-9 * scale,
                "N {horizon} Nu {control}: direct {direct} vs quadratic {quadratic}"
            );
        }
        // The terminal cost is a large part of H: the check above sees it.
        config.mpc.terminal_cost = TerminalCostKind::None;
        let mut plain = CondensedProblem::new(config.mpc_settings(), config.control_model());
        plain.build(&input, PredictionModel::Affine, &[]);
        assert!((plain.hessian() - &h).amax() > 1e-2 * h.amax(), "N {horizon} Nu {control}");
    }
}

#[test]
fn nmpc_terminal_rows_and_their_jacobian_match_central_differences() {
    // Central differences with h = 1e-3 N on residuals of O(1e2–1e5): truncation h²|ρ'''| is
    // negligible (the model is nearly linear in τ over a few seconds) and rounding ε|ρ|/h ≈
    // 1e-8; compare at 1e-6 of the largest Jacobian entry.
    for (horizon, control, prestabilize) in
        [(9, 1, Prestabilize::None), (9, 3, Prestabilize::None), (20, 3, Prestabilize::Feedback)]
    {
        let mut config = Config::default();
        config.mpc.terminal_cost = TerminalCostKind::Dare;
        (config.mpc.horizon, config.mpc.control_horizon) = (horizon, control);
        config.mpc.prestabilize = prestabilize;
        let settings = config.mpc_settings();
        let mut problem = TrackingResiduals::new(settings, config.control_model(), JacobianMethod::Analytic);
        let disturbance = InputVector::new(3.0, -2.0, 0.4);
        problem.set_disturbance(&disturbance);
        let estimate = StateVector::from_column_slice(&[1.0, 0.5, 0.3, 0.4, 0.1, 0.05]);
        let previous = InputVector::new(20.0, -10.0, 2.0);
        problem.set_tick(estimate, config.reference(), previous, 0.0);
        assert!(problem.has_terminal_cost());
        let (m, p, n) = (problem.residual_count(), problem.limit_count(), problem.dimension());
        assert_eq!(m, 6 * horizon + 3 * control + 9);
        let u = DVector::from_fn(n, |i, _| previous[i % 3] + 5.0 * (i / 3) as f64 - 3.0);
        let (mut r, mut jac, mut g, mut gj) =
            (DVector::zeros(m), DMatrix::zeros(m, n), DVector::zeros(p), DMatrix::zeros(p, n));
        problem.residual_and_jacobian(&u, &mut r, &mut jac, &mut g, &mut gj);
        let base = 6 * horizon + 3 * control;
        assert!(r.rows(base, 9).norm() > 1.0, "the terminal rows are active");
        let (mut plus, mut minus) = (DVector::zeros(m), DVector::zeros(m));
        let mut numeric = DMatrix::zeros(m, n);
        for col in 0..n {
            let h = 1e-3;
            let (mut up, mut down) = (u.clone(), u.clone());
            up[col] += h;
            down[col] -= h;
            problem.residual(&up, &mut plus, &mut g);
            problem.residual(&down, &mut minus, &mut g);
            numeric.set_column(col, &((&plus - &minus) / (2.0 * h)));
        }
        let error = (&jac - &numeric).amax();
        assert!(error <= 1e-6 * jac.amax(), "N {horizon} Nu {control}: {error:e} of {}", jac.amax());
        let terminal_error = (jac.rows(base, 9) - numeric.rows(base, 9)).amax();
        assert!(terminal_error <= 1e-6 * jac.rows(base, 9).amax(), "terminal rows: {terminal_error:e}");
        if prestabilize == Prestabilize::None {
            // ‖rows‖² = z_Nᵀ P_f z_N with x_N rolled out here.
            let model = config.control_model().with_disturbance(&disturbance);
            let mut x = estimate;
            let last = InputVector::new(u[n - 3], u[n - 2], u[n - 1]);
            for i in 0..horizon {
                let b = 3 * i.min(control - 1);
                x = model.step(&x, &InputVector::new(u[b], u[b + 1], u[b + 2]), settings.ts, settings.substeps);
            }
            let target = reference_near(&config.reference(), &estimate);
            let t = problem.terminal_cost().expect("configured");
            let z = nalgebra::SVector::<f64, 9>::from_fn(|i, _| {
                if i < 6 { x[i] - target[i] } else { last[i - 6] - t.steady_input()[i - 6] }
            });
            let expected = (z.transpose() * t.weight() * z)[0];
            let rows = r.rows(base, 9).norm_squared();
            assert!((rows - expected).abs() <= 1e-10 * expected, "{rows} vs {expected}");
        }
    }
}

#[test]
fn a_moving_reference_carries_no_terminal_cost_and_its_rows_stay_zero() {
    let mut config = Config::default();
    config.mpc.terminal_cost = TerminalCostKind::Dare;
    config.scenario.reference = auvmpc::config::ReferenceKind::Line;
    let mut problem = TrackingResiduals::new(config.mpc_settings(), config.control_model(), JacobianMethod::Analytic);
    problem.set_tick(config.initial_state(), config.reference(), InputVector::zeros(), 0.0);
    assert!(!problem.has_terminal_cost());
    let (m, n) = (problem.residual_count(), problem.dimension());
    let mut r = DVector::from_element(m, f64::NAN);
    let mut g = DVector::zeros(problem.limit_count());
    problem.residual(&DVector::from_element(n, 10.0), &mut r, &mut g);
    assert!(r.rows(m - 9, 9).iter().all(|&v| v == 0.0));
}

#[test]
fn the_default_and_the_chapters_readings_run_none() {
    // `dare` is opt-in: as the default it made linear MPC diverge at N9/Nu1 with a far
    // set-point on 3 of 3 seeds (1 of 3 without it; the README's terminal-cost section).
    let config = Config::default();
    assert_eq!(config.mpc.terminal_cost, TerminalCostKind::None);
    let mut dare = config.clone();
    dare.mpc.terminal_cost = TerminalCostKind::Dare;
    assert_eq!(dare.for_reading(Reading::Ours).mpc.terminal_cost, TerminalCostKind::Dare);
    assert_eq!(dare.for_reading(Reading::Chapter).mpc.terminal_cost, TerminalCostKind::None);
    assert_eq!(config.for_reading(Reading::Chapter).mpc.terminal_cost, TerminalCostKind::None);
    assert_eq!(config.for_reading(Reading::ChapterTuned).mpc.terminal_cost, TerminalCostKind::None);
    for (file, expected) in [
        ("config/exp1.toml", TerminalCostKind::None),
        ("config/exp2.toml", TerminalCostKind::None),
        ("config/exp2_long.toml", TerminalCostKind::None),
        ("config/exp3.toml", TerminalCostKind::None),
    ] {
        let loaded = load(Some(&repo_path(file)), &[]).expect("valid");
        assert_eq!(loaded.config.mpc.terminal_cost, expected, "{file}");
    }
}

#[test]
fn dare_needs_weights_on_position_and_heading() {
    let set = |s: &[&str]| load(None, &s.iter().map(|x| x.to_string()).collect::<Vec<_>>());
    let e = set(&["mpc.state_weight=[0, 1, 1, 1, 1, 1]", "mpc.terminal_cost=\"dare\""]).unwrap_err().to_string();
    assert!(e.contains("mpc.state_weight") && e.contains("terminal_cost"), "{e}");
    assert!(set(&["mpc.state_weight=[0, 1, 1, 1, 1, 1]", "mpc.terminal_cost=\"none\""]).is_ok());
    assert!(
        set(&["mpc.state_weight=[1, 1, 1, 0, 0, 0]", "mpc.terminal_cost=\"dare\""]).is_ok(),
        "velocities may be unweighted"
    );
    assert!(set(&["mpc.terminal_cost=\"lqr\""]).is_err());
}
