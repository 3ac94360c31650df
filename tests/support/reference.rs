//! Independent reference solvers, shared by the integration tests and the benches:
//! Clarabel (interior point) for QPs and OpEn's PANOC for the NMPC problem.

#![allow(dead_code)]

use auvmpc::config::Config;
use auvmpc::control::ControlInput;
use auvmpc::control::nmpc::{JacobianMethod, LeastSquares, TrackingResiduals};
use auvmpc::control::qp::SoftPenalty;
use auvmpc::control::rnn::DenseQp;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT, ZeroConeT,
};
use nalgebra::{DMatrix, DVector};
use optimization_engine::Problem;
use optimization_engine::constraints::Rectangle;
use optimization_engine::panoc::{PANOCCache, PANOCOptimizer};
use std::cell::RefCell;

/// Solution of a dense QP by Clarabel (interior point), the independent reference for the
/// network and the active-set solver. Tolerances 1e-10 (gap and feasibility) leave the
/// reference ~1e-9 accurate, three orders below the 1e-6 the solvers are held to. Soft rows are
/// given to Clarabel in their slack form; the z part of its solution is returned.
pub fn clarabel_solve(qp: &DenseQp) -> (DVector<f64>, SolverStatus) {
    if qp.soft_rows() > 0 {
        let slacks = qp.soft_rows();
        let mut standard = DenseQp::zeros(qp.variables() + slacks, qp.rows() + 2 * slacks);
        qp.with_slacks(&mut standard);
        let (z, status) = clarabel_solve(&standard);
        return (z.rows(0, qp.variables()).into_owned(), status);
    }
    let n = qp.variables();
    let mut rows: Vec<Vec<f64>> = Vec::new();
    let mut b = Vec::new();
    let mut equalities = Vec::new();
    let mut equality_b = Vec::new();
    for i in 0..qp.rows() {
        let e: Vec<f64> = (0..n).map(|j| qp.e[(i, j)]).collect();
        if qp.lower[i] == qp.upper[i] {
            equalities.push(e);
            equality_b.push(qp.upper[i]);
            continue;
        }
        if qp.upper[i].is_finite() {
            rows.push(e.clone());
            b.push(qp.upper[i]);
        }
        if qp.lower[i].is_finite() {
            rows.push(e.iter().map(|v| -v).collect());
            b.push(-qp.lower[i]);
        }
    }
    let mut cones: Vec<SupportedConeT<f64>> = Vec::new();
    if !equalities.is_empty() {
        cones.push(ZeroConeT(equalities.len()));
    }
    if !rows.is_empty() {
        cones.push(NonnegativeConeT(rows.len()));
    }
    let all_rows: Vec<Vec<f64>> = equalities.into_iter().chain(rows).collect();
    let all_b: Vec<f64> = equality_b.into_iter().chain(b).collect();
    let a = if all_rows.is_empty() { CscMatrix::zeros((0, n)) } else { CscMatrix::from(&all_rows) };
    let w_rows: Vec<Vec<f64>> = (0..n).map(|r| (0..n).map(|c| qp.w[(r, c)]).collect()).collect();
    let p = CscMatrix::from(&w_rows).to_triu();
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .tol_feas(1e-10)
        .max_iter(200)
        .build()
        .expect("valid Clarabel settings");
    let q: Vec<f64> = qp.c.iter().copied().collect();
    let mut solver = DefaultSolver::new(&p, &q, &a, &all_b, &cones, settings).expect("Clarabel accepts the QP");
    solver.solve();
    (DVector::from_vec(solver.solution.x.clone()), solver.solution.status)
}

/// Φ(U) = ‖ρ(U)‖² + Σ φ(v_i) of the NMPC problem at one tick (φ the exact penalty of the
/// yaw-rate excesses v_i) and its gradient 2Jᵀρ + Σ φ'(v_i) sign(r_i) ∇r_i, for OpEn.
///
/// PANOC's line search may try points far outside the box, where the RK4 rollout of a
/// thrust of 1e4 N overflows; outside the box the function is therefore extended as
/// F(P(U)) + κ‖U − P(U)‖² (κ = 1e4). It equals F on the box, so the box-constrained
/// minimizer — the thing compared — is unchanged.
/// The box (lower, upper) and the yaw-rate limit (r_max, its penalty) of a tick.
type TickBounds<'a> = ((&'a [f64], &'a [f64]), (f64, SoftPenalty));

fn cost_and_gradient(
    problem: &RefCell<TrackingResiduals>,
    (bounds, limit): TickBounds<'_>,
    u: &[f64],
    gradient: Option<&mut [f64]>,
) -> f64 {
    const KAPPA: f64 = 1e4;
    let mut p = problem.borrow_mut();
    let (m, n, k) = (p.residual_count(), p.dimension(), p.limit_count());
    let clamped = DVector::from_fn(n, |i, _| u[i].clamp(bounds.0[i], bounds.1[i]));
    let (mut r, mut j) = (DVector::zeros(m), DMatrix::zeros(m, n));
    let (mut g, mut gj) = (DVector::zeros(k), DMatrix::zeros(k, n));
    p.residual_and_jacobian(&clamped, &mut r, &mut j, &mut g, &mut gj);
    // Clipped so that the extension stays finite for the line search's wildest candidates
    // (a piecewise-linear penalty makes PANOC's Lipschitz estimate small and its trial steps
    // long); it is zero on the box either way.
    let outside = DVector::from_fn(n, |i, _| (u[i] - clamped[i]).clamp(-1e6, 1e6));
    let (max, weights) = limit;
    let excess = |v: f64| (v.abs() - max).max(0.0);
    if let Some(out) = gradient {
        let mut grad = j.transpose() * &r * 2.0;
        for i in 0..k {
            if excess(g[i]) > 0.0 {
                let slope = weights.l1 + 2.0 * weights.quadratic * excess(g[i]);
                grad += gj.row(i).transpose() * (slope * g[i].signum());
            }
        }
        for i in 0..n {
            out[i] = if outside[i] == 0.0 { grad[i] } else { 2.0 * KAPPA * outside[i] };
        }
    }
    let penalty: f64 = g.iter().map(|&v| weights.cost(excess(v))).sum();
    r.norm_squared() + penalty + KAPPA * outside.norm_squared()
}

/// Runs PANOC (L-BFGS memory 10) from u(k−1) to a fixed-point residual of 1e-6, tight
/// enough that its cost is ~1e-12 relative from the optimum at these scales (F ~ 1e2–1e6)
/// where the yaw-rate limit does not bind (there Φ is smooth; where it binds the exact
/// penalty has a kink PANOC is not built for).
pub fn panoc_solve(config: &Config, input: &ControlInput) -> Result<(f64, Vec<f64>), String> {
    let settings = config.mpc_settings();
    let mut residuals = TrackingResiduals::new(settings, config.control_model(), JacobianMethod::Analytic);
    residuals.set_tick(input.estimate, input.reference, input.applied_previous, 0.0);
    let problem_cell = RefCell::new(residuals);
    let n = 3 * settings.horizon.control;
    let lower: Vec<f64> = (0..n).map(|i| settings.limits.lower[i % 3]).collect();
    let upper: Vec<f64> = (0..n).map(|i| settings.limits.upper[i % 3]).collect();
    let bounds = Rectangle::new(Some(&lower), Some(&upper));
    let box_bounds = ((lower.as_slice(), upper.as_slice()), (settings.yaw_rate_max, settings.yaw_rate.weights));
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
    let status = PANOCOptimizer::new(problem, &mut cache)
        .with_max_iter(20_000)
        .solve(&mut u)
        .map_err(|e| format!("PANOC failed: {e:?}"))?;
    if !status.has_converged() {
        return Err(format!("PANOC did not converge: {status:?}"));
    }
    Ok((cost_and_gradient(&problem_cell, box_bounds, &u, None), u))
}

/// A derivative-free check of the NMPC solution that needs no smoothness: compass search
/// (Kolda, Lewis & Torczon, SIAM Review 45(3), 2003, §3) on the merit Φ of the tick, from
/// `start`, polling ±step along each coordinate (clamped to the box), halving the step when
/// no poll improves, down to 1e-7·max(1, |U|). It finds the exact penalty's kinks as well as
/// smooth minima; started at a local minimizer it moves by less than its final step. Returns
/// the best cost and point.
pub fn compass_search(config: &Config, input: &ControlInput, start: &[f64]) -> (f64, Vec<f64>) {
    let settings = config.mpc_settings();
    let mut residuals = TrackingResiduals::new(settings, config.control_model(), JacobianMethod::Analytic);
    residuals.set_tick(input.estimate, input.reference, input.applied_previous, 0.0);
    let n = start.len();
    let lower: Vec<f64> = (0..n).map(|i| settings.limits.lower[i % 3]).collect();
    let upper: Vec<f64> = (0..n).map(|i| settings.limits.upper[i % 3]).collect();
    let mut cost_of = |u: &[f64]| residuals.merit(&DVector::from_column_slice(u), settings.yaw_rate.weights);
    let mut u = start.to_vec();
    let mut best = cost_of(&u);
    let scale = u.iter().fold(1.0f64, |a, v| a.max(v.abs()));
    let mut step = 1e-2 * scale;
    while step > 1e-7 * scale {
        let mut improved = false;
        for i in 0..n {
            for sign in [1.0, -1.0] {
                let mut trial = u.clone();
                trial[i] = (trial[i] + sign * step).clamp(lower[i], upper[i]);
                let cost = cost_of(&trial);
                if cost < best {
                    (best, u, improved) = (cost, trial, true);
                }
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    (best, u)
}
