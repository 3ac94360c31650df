//! Levenberg–Marquardt NMPC against OpEn's PANOC on closed-loop problems.

use crate::reference::compass_search;
use crate::util::{calm_config, panoc_solve, recorded_inputs, run_loop};
use auvmpc::config::Config;
use auvmpc::control::nmpc::{JacobianMethod, LeastSquares, TrackingResiduals};
use auvmpc::control::qp::SoftPenalty;
use auvmpc::control::{AnyController, Controller, Scheme, SolveStatus};
use nalgebra::{DMatrix, DVector};

/// LM's solution of every tick of a closed loop against two independent optimizers of the
/// same merit Φ (tracking cost plus the yaw-rate limit's exact penalty): OpEn's PANOC from
/// u(k−1), where it converges (it is built for smooth costs; where the limit binds Φ has a kink
/// and its line search can fail), and a compass search from LM's own point on every tick,
/// which needs no smoothness and must find nothing better. Returns the inputs on a bound and
/// the ticks PANOC solved.
fn check_against_references(config: &Config, seed: u64, panoc: bool) -> (usize, usize) {
    let (rows, _) = run_loop(config, Scheme::Nmpc, seed);
    let mut controller = config.controller(Scheme::Nmpc);
    let limits = config.input_limits();
    let (mut at_bound, mut compared) = (0, 0);
    let (mut worst_panoc, mut worst_compass) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    for (k, input) in recorded_inputs(config, &rows).iter().enumerate() {
        let out = controller.step(input);
        assert_eq!(out.status, SolveStatus::Solved, "tick {k}");
        let AnyController::Nmpc(nmpc) = &controller else { unreachable!() };
        let lm_cost = nmpc.last_report().expect("solved").cost;
        let decision = nmpc.decision().clone();
        for (i, &u) in decision.iter().enumerate() {
            // Bounds hold exactly: the box is part of every step's subproblem, no tolerance.
            assert!(u >= limits.lower[i % 3] && u <= limits.upper[i % 3], "tick {k}: U[{i}] = {u} outside the box");
            at_bound += usize::from(u == limits.lower[i % 3] || u == limits.upper[i % 3]);
        }
        // 1e-6 relative: the bar. LM may end marginally below a reference; only LM being
        // worse counts.
        if let Some(Ok((open_cost, _))) = panoc.then(|| panoc_solve(config, input)) {
            let gap = (lm_cost - open_cost) / open_cost.max(1e-12);
            worst_panoc = worst_panoc.max(gap);
            assert!(gap <= 1e-6, "tick {k}: LM cost {lm_cost} vs PANOC {open_cost} (relative {gap:e})");
            compared += 1;
        }
        let (compass_cost, _) = compass_search(config, input, decision.as_slice());
        let gap = (lm_cost - compass_cost) / compass_cost.max(1e-12);
        worst_compass = worst_compass.max(gap);
        assert!(gap <= 1e-6, "tick {k}: LM cost {lm_cost} vs compass search {compass_cost} (relative {gap:e})");
    }
    eprintln!(
        "largest relative cost excess of LM over {} ticks: PANOC {worst_panoc:e} (on {compared} ticks), compass \
         search {worst_compass:e}; {at_bound} inputs on a bound",
        rows.len()
    );
    (at_bound, compared)
}

#[test]
fn lm_cost_matches_panoc_on_closed_loop_problems() {
    let (_, compared) = check_against_references(&calm_config(), 6, true);
    assert!(compared >= 90, "PANOC converged on only {compared} of 100 ticks");
}

#[test]
fn lm_holds_the_yaw_rate_limit_where_it_binds_and_matches_the_compass_search() {
    // r_max = 0.05 binds on most ticks: Φ has its exact-penalty kink at the solution, where
    // PANOC's line search fails or stalls (it converged on 32 of 100 ticks, slowly), so only the
    // compass search checks it.
    let mut config = calm_config();
    config.mpc.yaw_rate_max = 0.05;
    check_against_references(&config, 6, false);
}

#[test]
fn lm_cost_matches_panoc_with_active_bounds_and_longer_horizons() {
    let mut config = calm_config();
    config.mpc.horizon = 11;
    config.mpc.control_horizon = 3;
    config.plant.tau_min = [-30.0, -30.0, -3.0];
    config.plant.tau_max = [30.0, 30.0, 3.0];
    let (at_bound, _) = check_against_references(&config, 7, true);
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
        let mut analytic = TrackingResiduals::new(settings, config.control_model(), JacobianMethod::Analytic);
        let mut numeric = TrackingResiduals::new(settings, config.control_model(), JacobianMethod::ForwardDifference);
        for p in [&mut analytic, &mut numeric] {
            p.set_tick(input.estimate, input.reference, input.applied_previous, 0.0);
        }
        let u = DVector::from_fn(3, |i, _| input.applied_previous[i] + 5.0);
        let (m, k) = (analytic.residual_count(), analytic.limit_count());
        let (mut ra, mut rn) = (DVector::zeros(m), DVector::zeros(m));
        let (mut ja, mut jn) = (DMatrix::zeros(m, 3), DMatrix::zeros(m, 3));
        let (mut ga, mut gn) = (DVector::zeros(k), DVector::zeros(k));
        let (mut gja, mut gjn) = (DMatrix::zeros(k, 3), DMatrix::zeros(k, 3));
        analytic.residual_and_jacobian(&u, &mut ra, &mut ja, &mut ga, &mut gja);
        numeric.residual_and_jacobian(&u, &mut rn, &mut jn, &mut gn, &mut gjn);
        assert_eq!((&ra, &ga), (&rn, &gn), "both evaluate the same residual and yaw rates");
        assert!((&ja - &jn).amax() <= 1e-3 * ja.amax().max(1.0), "{}", (&ja - &jn).amax());
        // The yaw rates are O(0.1–1) with sensitivities O(1e-2) per N: h·|r''| + ε|r|/h ≈ 1e-9.
        assert!((&gja - &gjn).amax() <= 1e-6 * gja.amax().max(1e-3), "{}", (&gja - &gjn).amax());
    }
}

#[test]
fn residuals_alone_equal_those_evaluated_with_the_jacobian_bit_for_bit_and_j_is_written_whole() {
    // LM evaluates a trial that may end the solve by its residuals alone, and decides with them
    // exactly as with those of a full evaluation: the two must be the same bits, for the held
    // and the pre-stabilized rollouts, with and without an estimated disturbance.
    let config = calm_config();
    let (rows, _) = run_loop(&config, Scheme::Nmpc, 3);
    let inputs = recorded_inputs(&config, &rows);
    for (n, nu, prestabilize) in [(9, 1, false), (11, 5, false), (20, 3, true), (50, 10, true)] {
        for disturbed in [false, true] {
            let mut c = config.clone();
            (c.mpc.horizon, c.mpc.control_horizon) = (n, nu);
            c.mpc.prestabilize =
                if prestabilize { auvmpc::config::Prestabilize::Feedback } else { auvmpc::config::Prestabilize::None };
            let mut problem = TrackingResiduals::new(c.mpc_settings(), c.control_model(), JacobianMethod::Analytic);
            if disturbed {
                problem.set_disturbance(&auvmpc::model::InputVector::new(4.0, -3.0, 0.5));
            }
            let (m, k, d) = (problem.residual_count(), problem.limit_count(), problem.dimension());
            for input in inputs.iter().step_by(7) {
                problem.set_tick(input.estimate, input.reference, input.applied_previous, 0.01);
                let u = DVector::from_fn(d, |i, _| input.applied_previous[i % 3] + 3.0 * (i / 3) as f64 - 2.0);
                let (mut r_full, mut r_alone) = (DVector::zeros(m), DVector::zeros(m));
                let (mut g_full, mut g_alone) = (DVector::zeros(k), DVector::zeros(k));
                let (mut jac, mut gj) = (DMatrix::zeros(m, d), DMatrix::zeros(k, d));
                problem.residual_and_jacobian(&u, &mut r_full, &mut jac, &mut g_full, &mut gj);
                problem.residual(&u, &mut r_alone, &mut g_alone);
                // The rollout writes only J's structurally nonzero entries and clears the rest:
                // into matrices full of NaN it must give the same J.
                let (mut jac_dirty, mut gj_dirty) =
                    (DMatrix::from_element(m, d, f64::NAN), DMatrix::from_element(k, d, f64::NAN));
                let mut r_dirty = DVector::zeros(m);
                problem.residual_and_jacobian(&u, &mut r_dirty, &mut jac_dirty, &mut g_alone.clone(), &mut gj_dirty);
                assert_eq!(
                    (&jac_dirty, &gj_dirty),
                    (&jac, &gj),
                    "N {n} Nu {nu} disturbed {disturbed}: J into a dirty matrix"
                );
                let bits = |v: &DVector<f64>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&r_full), bits(&r_alone), "N {n} Nu {nu} disturbed {disturbed}: ρ");
                assert_eq!(bits(&g_full), bits(&g_alone), "N {n} Nu {nu} disturbed {disturbed}: g");
            }
        }
    }
}

/// One point of the derivative checks below: the problem set to a recorded tick, a move U and
/// multipliers y, and the case's name.
struct DerivativeCase<'a> {
    problem: &'a mut TrackingResiduals,
    u: DVector<f64>,
    y: DVector<f64>,
    name: String,
    prestabilized: bool,
}

/// Every `stride`-th tick of a recorded calm loop, in every case the derivative checks cover:
/// held and pre-stabilized rollouts at four (N, Nu), × the diagonal model, the coupled one with
/// an estimated disturbance and the DARE terminal rows, and the coupled one with 2 RK4
/// substeps. U is a large move per channel (pre-stabilized, K(x − x̂) drives some channels onto
/// their ±400 N bounds) clamped to ±`bound`; y is nonzero on most yaw-rate rows.
fn for_each_derivative_case(stride: usize, bound: f64, mut check: impl FnMut(DerivativeCase)) {
    use auvmpc::config::{ModelStructure, Prestabilize};
    use auvmpc::control::TerminalCostKind;
    let config = calm_config();
    let (rows, _) = run_loop(&config, Scheme::Nmpc, 3);
    let inputs = recorded_inputs(&config, &rows);
    for (n, nu, prestabilized) in [(9, 1, false), (11, 5, false), (20, 3, true), (50, 10, true)] {
        for (structure, terminal, substeps, disturbed) in [
            (ModelStructure::Diagonal, TerminalCostKind::None, 1, false),
            (ModelStructure::Coupled, TerminalCostKind::Dare, 1, true),
            (ModelStructure::Coupled, TerminalCostKind::Dare, 2, false),
        ] {
            let mut c = config.clone();
            (c.mpc.horizon, c.mpc.control_horizon) = (n, nu);
            c.mpc.prestabilize = if prestabilized { Prestabilize::Feedback } else { Prestabilize::None };
            c.model.structure = structure;
            c.model.substeps = substeps;
            c.mpc.terminal_cost = terminal;
            let mut problem = TrackingResiduals::new(c.mpc_settings(), c.control_model(), JacobianMethod::Analytic);
            if disturbed {
                problem.set_disturbance(&auvmpc::model::InputVector::new(4.0, -3.0, 0.5));
            }
            let (k, d) = (problem.limit_count(), problem.dimension());
            for (t, input) in inputs.iter().enumerate().step_by(stride) {
                problem.set_tick(input.estimate, input.reference, input.applied_previous, 0.01);
                let u = DVector::from_fn(d, |i, _| {
                    (input.applied_previous[i % 3] + 90.0 * ((i + t) % 7) as f64 - 250.0).clamp(-bound, bound)
                });
                let y = DVector::from_fn(k, |i, _| 1e3 * ((i * 7 + t) % 5) as f64 - 2e3);
                let name = format!("N {n} Nu {nu} {structure:?} {terminal:?} substeps {substeps} tick {t}");
                check(DerivativeCase { problem: &mut problem, u, y, name, prestabilized });
            }
        }
    }
}

/// ρ, J, g and G.
type Linearization = (DVector<f64>, DMatrix<f64>, DVector<f64>, DMatrix<f64>);

/// ρ, J, g and G at the case's U, or `None` if the rollout diverged there.
fn residuals_and_jacobians(case: &mut DerivativeCase) -> Option<Linearization> {
    let problem = &mut *case.problem;
    let (m, k, d) = (problem.residual_count(), problem.limit_count(), problem.dimension());
    let (mut r, mut g, mut jac, mut gj) =
        (DVector::zeros(m), DVector::zeros(k), DMatrix::zeros(m, d), DMatrix::zeros(k, d));
    problem.residual_and_jacobian(&case.u, &mut r, &mut jac, &mut g, &mut gj);
    r.iter().all(|v| v.is_finite()).then_some((r, jac, g, gj))
}

fn bits(v: &DVector<f64>) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn the_reverse_mode_gradient_is_two_j_transpose_rho_minus_g_transpose_y() {
    // SQP's differenced Newton Hessian and the real-time iteration's rebase use ∇L = 2Jᵀρ − Gᵀy
    // computed in reverse mode; it must be the forward-mode Jacobians' product, for held and
    // pre-stabilized rollouts (with inputs on their bounds, whose derivative is zero), the
    // diagonal and the coupled model, an estimated disturbance, the DARE terminal rows and 2
    // RK4 substeps. Tolerance: each entry is a sum of O(N) products in another order, so it may
    // differ by a few ε times the sum of the terms' magnitudes; 1e-11 of that sum is ~10⁴ ε.
    // The residuals come from the same rollout formula as `residual`: equal bit for bit.
    let mut compared = 0;
    let mut saturated = 0;
    for_each_derivative_case(11, 400.0, |mut case| {
        let Some((r, jac, g, gj)) = residuals_and_jacobians(&mut case) else { return };
        let (u, y, name) = (&case.u, &case.y, &case.name);
        let expected = 2.0 * jac.transpose() * &r - gj.transpose() * y;
        let magnitude = 2.0 * jac.abs().transpose() * r.abs() + gj.abs().transpose() * y.abs();
        let d = u.len();
        let (mut r_rev, mut g_rev, mut gradient) =
            (DVector::zeros(r.len()), DVector::zeros(g.len()), DVector::zeros(d));
        assert!(case.problem.lagrangian_gradient(u, y, &mut r_rev, &mut g_rev, &mut gradient));
        assert_eq!(bits(&r_rev), bits(&r), "{name}: ρ");
        assert_eq!(bits(&g_rev), bits(&g), "{name}: g");
        for i in 0..d {
            let error = (gradient[i] - expected[i]).abs();
            assert!(
                error <= 1e-11 * magnitude[i].max(f64::MIN_POSITIVE),
                "{name}: ∇L[{i}] = {} by reverse mode, {} from J (error {error:e} of {:e})",
                gradient[i],
                expected[i],
                magnitude[i]
            );
        }
        // Fed back, an input on its bound (among the first Nu steps') was masked.
        let mut planned = vec![0.0; d];
        case.problem.planned_inputs(u, &mut planned);
        saturated += usize::from(case.prestabilized && planned.iter().any(|v| v.abs() == 400.0 || v.abs() == 100.0));
        compared += 1;
    });
    assert!(compared >= 60, "only {compared} points compared");
    assert!(saturated > 0, "no saturated channel: the mask of the fed-back rollout was not exercised");
}

#[test]
fn the_exact_lagrangian_hessian_is_the_central_difference_of_its_gradient() {
    // SQP's Newton W is 2JᵀJ + S with S from the second-order adjoint; it must be the
    // derivative of the reverse-mode ∇L (itself checked against the Jacobians above), in the
    // same cases, with nonzero yaw-rate multipliers. Central differences with h = 1e-3 N on
    // inputs of O(100) N have truncation h²·∂³(∇L)/6 and rounding ~ε·Σ|terms of ∇L|/h;
    // measured, the worst of the ~540 columns is 2e-6 of the column's largest entry (1e-7 at
    // h = 1e-4, where rounding dominates), so the bound is 1e-5 of it. A wrong curvature term
    // would be off by O(|S|), and S is above 1e-3 of the column in most columns (asserted). A
    // column whose one-sided differences disagree (the step straddles a saturation kink, where
    // ∇L is not differentiable) is skipped and counted.
    let (mut compared, mut skipped, mut curved) = (0, 0, 0);
    for_each_derivative_case(23, 399.0, |mut case| {
        let Some((r, jac, _, _)) = residuals_and_jacobians(&mut case) else { return };
        let (u, y, name) = (&case.u, &case.y, &case.name);
        let d = u.len();
        let mut curvature = DMatrix::zeros(d, d);
        let (mut r2, mut g2) = (DVector::zeros(r.len()), DVector::zeros(y.len()));
        assert!(case.problem.lagrangian_curvature(u, y, &mut r2, &mut g2, &mut curvature));
        assert_eq!(bits(&r2), bits(&r), "{name}: ρ");
        assert_eq!(curvature, curvature.transpose(), "{name}: S is symmetric");
        let hessian = 2.0 * jac.transpose() * &jac + &curvature;
        let mut gradient_at = |u: &DVector<f64>| {
            let mut gradient = DVector::zeros(d);
            case.problem.lagrangian_gradient(u, y, &mut r2, &mut g2, &mut gradient);
            gradient
        };
        let base = gradient_at(u);
        let h = 1e-3;
        for j in 0..d {
            let (mut plus, mut minus) = (u.clone(), u.clone());
            plus[j] += h;
            minus[j] -= h;
            let (up, down) = (gradient_at(&plus), gradient_at(&minus));
            let forward = (&up - &base) / h;
            let backward = (&base - &down) / h;
            let central = (&up - &down) / (2.0 * h);
            let scale = central.amax().max(hessian.column(j).amax()).max(f64::MIN_POSITIVE);
            if (&forward - &backward).amax() > 1e-3 * scale {
                skipped += 1;
                continue;
            }
            let error = (&central - hessian.column(j)).amax();
            assert!(error <= 1e-5 * scale, "{name}: column {j} of ∇²L off by {error:e} of {scale:e}");
            curved += usize::from(curvature.column(j).amax() > 1e-3 * scale);
            compared += 1;
        }
    });
    assert!(compared >= 200, "only {compared} columns compared ({skipped} skipped)");
    assert!(skipped * 10 <= compared, "{skipped} of {} columns straddled a kink", compared + skipped);
    assert!(
        curved * 2 >= compared,
        "S is negligible in most columns ({curved} of {compared}): the test would not see it"
    );
}

#[test]
fn an_uncertified_sqp_solve_returns_its_cheapest_point() {
    // The far first tick at Nu = 3 with r_max = 0.05 rad/s, where SQP's (nonmonotone) merit
    // accepts a step that doubles Φ (7.9e6 → 1.4e7 at the second accepted point). The solve is
    // deterministic, so stopping it after k subproblems gives its k-th iterate: what it returns
    // must never cost more than after fewer subproblems, nor than the start.
    use auvmpc::control::nmpc::NmpcMethod;
    let mut config = Config::default();
    config.scenario.setpoint_position = [7.2, 6.0, std::f64::consts::FRAC_PI_4];
    config.scenario.ticks = 1;
    config.mpc.control_horizon = 3;
    config.mpc.yaw_rate_max = 0.05;
    config.nmpc.method = NmpcMethod::Sqp;
    let (rows, _) = run_loop(&config, Scheme::Nmpc, 1);
    let input = &recorded_inputs(&config, &rows)[0];
    let mut previous = f64::INFINITY;
    for k in 2..=40 {
        config.nmpc.sqp_max_iterations = k;
        let mut controller = config.controller(Scheme::Nmpc);
        controller.step(input);
        let AnyController::Nmpc(nmpc) = &mut controller else { unreachable!() };
        let (lower, upper) = nmpc.bounds();
        let start = DVector::from_iterator(
            nmpc.warm_start().len(),
            nmpc.warm_start().iter().enumerate().map(|(i, u)| u.clamp(lower[i], upper[i])),
        );
        let weights = SoftPenalty { l1: config.mpc.yaw_rate_l1_penalty, quadratic: config.mpc.yaw_rate_penalty };
        let start_cost = nmpc.problem_mut().merit(&start, weights);
        let cost = nmpc.last_sqp_report().expect("sqp").cost;
        assert!(cost <= previous, "after {k} subproblems Φ = {cost:e} rose from {previous:e}");
        assert!(cost <= start_cost, "after {k} subproblems Φ = {cost:e} is above the start's {start_cost:e}");
        previous = cost;
    }
}
