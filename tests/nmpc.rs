//! Levenberg–Marquardt NMPC against OpEn's PANOC on closed-loop problems.

use crate::util::{calm_config, recorded_inputs, run_loop};
use auvmpc::config::Config;
use auvmpc::control::nmpc::{JacobianMethod, LeastSquares, TrackingResiduals};
use auvmpc::control::{AnyController, Controller, Scheme, SolveStatus};
use nalgebra::{DMatrix, DVector};
use optimization_engine::constraints::Rectangle;
use optimization_engine::panoc::{PANOCCache, PANOCOptimizer};
use optimization_engine::Problem;
use std::cell::RefCell;

/// F(U) = ‖ρ(U)‖² of the NMPC problem at one tick and its gradient 2Jᵀρ, for OpEn.
///
/// PANOC's line search may try points far outside the box, where the RK4 rollout of a
/// thrust of 1e4 N overflows; outside the box the function is therefore extended as
/// F(P(U)) + κ‖U − P(U)‖² (κ = 1e4). It equals F on the box, so the box-constrained
/// minimizer — the thing compared — is unchanged.
fn cost_and_gradient(
    problem: &RefCell<TrackingResiduals>,
    bounds: (&[f64], &[f64]),
    u: &[f64],
    gradient: Option<&mut [f64]>,
) -> f64 {
    const KAPPA: f64 = 1e4;
    let mut p = problem.borrow_mut();
    let m = p.residual_count();
    let n = p.dimension();
    let clamped = DVector::from_fn(n, |i, _| u[i].clamp(bounds.0[i], bounds.1[i]));
    let mut r = DVector::zeros(m);
    let mut j = DMatrix::zeros(m, n);
    p.residual_and_jacobian(&clamped, &mut r, &mut j);
    let outside = DVector::from_fn(n, |i, _| u[i] - clamped[i]);
    if let Some(g) = gradient {
        let grad = j.transpose() * &r * 2.0;
        for i in 0..n {
            g[i] = if outside[i] == 0.0 { grad[i] } else { 2.0 * KAPPA * outside[i] };
        }
    }
    r.norm_squared() + KAPPA * outside.norm_squared()
}

/// Runs PANOC (L-BFGS memory 10) from u(k−1) to a fixed-point residual of 1e-6, tight
/// enough that its cost is ~1e-12 relative from the optimum at these scales (F ~ 1e2–1e6).
fn panoc_cost(config: &Config, input: &auvmpc::control::ControlInput) -> (f64, Vec<f64>) {
    let settings = config.mpc_settings();
    let mut residuals =
        TrackingResiduals::new(settings, config.control_model(), config.mpc.yaw_rate_penalty, JacobianMethod::Analytic);
    residuals.set_tick(input.estimate, input.reference, input.applied_previous);
    let problem_cell = RefCell::new(residuals);
    let n = 3 * settings.horizon.control;
    let lower: Vec<f64> = (0..n).map(|i| settings.limits.lower[i % 3]).collect();
    let upper: Vec<f64> = (0..n).map(|i| settings.limits.upper[i % 3]).collect();
    let bounds = Rectangle::new(Some(&lower), Some(&upper));
    let box_bounds = (lower.as_slice(), upper.as_slice());
    let problem = Problem::new(
        &bounds,
        |u: &[f64], grad: &mut [f64]| {
            cost_and_gradient(&problem_cell, box_bounds, u, Some(grad));
            Ok(())
        },
        |u: &[f64], cost: &mut f64| {
            *cost = cost_and_gradient(&problem_cell, box_bounds, u, None);
            Ok(())
        },
    );
    let mut cache = PANOCCache::new(n, 1e-6, 10);
    let mut u: Vec<f64> = (0..n).map(|i| input.applied_previous[i % 3]).collect();
    let status = PANOCOptimizer::new(problem, &mut cache).with_max_iter(20_000).solve(&mut u).expect("PANOC runs");
    assert!(status.has_converged(), "PANOC did not converge: {status:?}");
    (cost_and_gradient(&problem_cell, box_bounds, &u, None), u)
}

fn check_against_panoc(config: &Config, seed: u64) -> usize {
    let (rows, _) = run_loop(config, Scheme::Nmpc, seed);
    let mut controller = config.controller(Scheme::Nmpc);
    let limits = config.input_limits();
    let mut at_bound = 0;
    let mut worst = f64::NEG_INFINITY;
    for (k, input) in recorded_inputs(config, &rows).iter().enumerate() {
        let out = controller.step(input);
        assert_eq!(out.status, SolveStatus::Solved, "tick {k}");
        let AnyController::Nmpc(nmpc) = &controller else { unreachable!() };
        let lm_cost = nmpc.last_report().expect("solved").cost;
        let decision = nmpc.decision();
        for (i, &u) in decision.iter().enumerate() {
            // Bounds hold exactly: the projection clamps, so no tolerance.
            assert!(u >= limits.lower[i % 3] && u <= limits.upper[i % 3], "tick {k}: U[{i}] = {u} outside the box");
            at_bound += usize::from(u == limits.lower[i % 3] || u == limits.upper[i % 3]);
        }
        let (open_cost, _) = panoc_cost(config, input);
        worst = worst.max((lm_cost - open_cost) / open_cost.max(1e-12));
        // 1e-6 relative: the bar. LM may end marginally below PANOC; only LM being
        // worse counts.
        let gap = (lm_cost - open_cost) / open_cost.max(1e-12);
        assert!(gap <= 1e-6, "tick {k}: LM cost {lm_cost} vs PANOC {open_cost} (relative {gap:e})");
    }
    eprintln!("largest (LM − PANOC)/PANOC cost over {} ticks: {worst:e}; {at_bound} inputs on a bound", rows.len());
    at_bound
}

#[test]
fn lm_cost_matches_panoc_on_closed_loop_problems() {
    check_against_panoc(&calm_config(), 6);
}

#[test]
fn lm_cost_matches_panoc_with_active_bounds_and_longer_horizons() {
    let mut config = calm_config();
    config.mpc.horizon = 11;
    config.mpc.control_horizon = 3;
    config.plant.tau_min = [-30.0, -30.0, -3.0];
    config.plant.tau_max = [30.0, 30.0, 3.0];
    let at_bound = check_against_panoc(&config, 7);
    assert!(at_bound >= 10, "only {at_bound} decision entries on a bound: the test would not exercise the box");
}

#[test]
fn analytic_jacobian_matches_forward_differences() {
    // Forward differences with h = 1e-6·max(1, |U|) on residuals of O(1e2–1e3) have error
    // ~ h·|ρ''| + ε|ρ|/h ≈ 1e-4 absolute; compare at 1e-3 of the largest entry.
    let config = calm_config();
    let (rows, _) = run_loop(&config, Scheme::Nmpc, 2);
    let settings = config.mpc_settings();
    for input in recorded_inputs(&config, &rows).iter().step_by(9) {
        let mut analytic = TrackingResiduals::new(settings, config.control_model(), 1e4, JacobianMethod::Analytic);
        let mut numeric =
            TrackingResiduals::new(settings, config.control_model(), 1e4, JacobianMethod::ForwardDifference);
        for p in [&mut analytic, &mut numeric] {
            p.set_tick(input.estimate, input.reference, input.applied_previous);
        }
        let u = DVector::from_fn(3, |i, _| input.applied_previous[i] + 5.0);
        let m = analytic.residual_count();
        let (mut ra, mut rn) = (DVector::zeros(m), DVector::zeros(m));
        let (mut ja, mut jn) = (DMatrix::zeros(m, 3), DMatrix::zeros(m, 3));
        analytic.residual_and_jacobian(&u, &mut ra, &mut ja);
        numeric.residual_and_jacobian(&u, &mut rn, &mut jn);
        assert_eq!(ra, rn, "both evaluate the same residual");
        assert!((&ja - &jn).amax() <= 1e-3 * ja.amax().max(1.0), "{}", (&ja - &jn).amax());
    }
}
