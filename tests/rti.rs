//! The real-time iteration's preparation/feedback split (`nmpc.method = "sqp_rti"`) against
//! the same iteration done whole at the tick: equal where the tick is the predicted one, and
//! apart only to second order in how far the tick is from the prediction.

use crate::util::{recorded_inputs, run_loop};
use auvmpc::config::Config;
use auvmpc::control::nmpc::NmpcMethod;
use auvmpc::control::{AnyController, ControlInput, Controller, Scheme, SolveStatus};
use auvmpc::model::ProcessModel;

fn rti_config(method: NmpcMethod) -> Config {
    let mut config = Config::default();
    config.nmpc.method = method;
    config.scenario.ticks = 12;
    config
}

/// Two controllers that solved the same `ticks` inputs of a recorded loop: one prepared
/// for the next tick, one not; and the first one's prediction of the next estimate.
fn pair(config: &Config, ticks: usize) -> (AnyController, AnyController, ControlInput) {
    let (rows, _) = run_loop(config, Scheme::Nmpc, 1);
    let inputs = recorded_inputs(config, &rows);
    let (mut split, mut whole) = (config.controller(Scheme::Nmpc), config.controller(Scheme::Nmpc));
    let mut last = None;
    for input in &inputs[..ticks] {
        let a = split.step(input);
        let b = whole.step(input);
        assert_eq!(a.command, b.command, "tick {}: both run the whole iteration until one prepares", input.tick);
        last = Some((*input, a.command));
    }
    assert!(split.prepare(), "a tick whose command was applied prepares the next");
    let (input, command) = last.expect("ticks > 0");
    let model = config.control_model().with_disturbance(&input.disturbance);
    let predicted = ControlInput {
        tick: input.tick + 1,
        estimate: model.step(&input.estimate, &command, config.scenario.ts, config.model.substeps),
        applied_previous: command,
        ..input
    };
    (split, whole, predicted)
}

#[test]
fn the_feedback_phase_at_the_predicted_tick_is_the_whole_iteration_there() {
    // Split: the same linearization, data and QP, so equal but for the rounding of the zero
    // shift and of the gradient's recomputation (1e-9 N on commands of tens of N). Advanced
    // step: one QP step from the solution at that tick against the solve there, both at the
    // KKT tolerance 1e-8 (scaled by the actuator range, 800 N), so within 1e-5 N.
    for (method, tolerance) in [(NmpcMethod::SqpRtiSplit, 1e-9), (NmpcMethod::SqpAdvancedStep, 1e-5)] {
        let config = rti_config(method);
        for ticks in [1, 4, 9] {
            let (mut split, mut whole, predicted) = pair(&config, ticks);
            let a = split.step(&predicted);
            let b = whole.step(&predicted);
            assert_eq!(a.status, SolveStatus::RealTimeIteration, "{a:?}");
            let gap = (a.command - b.command).amax();
            assert!(
                gap <= tolerance,
                "{method:?} after {ticks} ticks: split {} vs whole {} (gap {gap:e})",
                a.command,
                b.command
            );
        }
    }
}

#[test]
fn away_from_the_prediction_the_feedback_gradient_is_off_by_second_order_only() {
    // Move the tick's estimate from the prediction by ε·e (e mixes position, heading and
    // velocities). The feedback takes the tick's own ρ and g from one rollout, so the yaw-rate
    // rows' bounds are the whole iteration's (to rounding), and its gradient c is a
    // first-order expansion of the whole iteration's in ε, so their gap must fall about 4×
    // when ε halves; a wrong or missing sensitivity (the Gauss–Newton part of the mixed
    // derivative alone, say) leaves a first-order gap that falls only 2×.
    let config = rti_config(NmpcMethod::SqpRtiSplit);
    let direction = auvmpc::model::StateVector::from_column_slice(&[0.02, -0.03, 0.02, 0.05, -0.04, 0.03]);
    let mut gaps = Vec::new();
    for eps in [0.04, 0.02, 0.01, 0.005] {
        let (mut split, mut whole, mut tick) = pair(&config, 4);
        tick.estimate += direction * eps;
        split.step(&tick);
        whole.step(&tick);
        let (AnyController::Nmpc(a), AnyController::Nmpc(b)) = (&split, &whole) else { unreachable!() };
        assert_eq!(a.rejected_feedbacks(), 0, "ε = {eps}: the tick was fed back");
        let (a, b) = (a.sqp_subproblem(), b.sqp_subproblem());
        gaps.push((&a.c - &b.c).amax() / b.c.amax());
        let n = a.c.len();
        for k in n..a.lower.len() {
            let gap = (a.lower[k] - b.lower[k]).abs().max((a.upper[k] - b.upper[k]).abs());
            assert!(gap <= 1e-12, "ε = {eps}, row {k}: bounds apart by {gap:e}");
        }
    }
    assert!(gaps[0] > 1e-9, "{gaps:?}: the estimate's move did not reach the gradient");
    for w in gaps.windows(2) {
        let ratio = w[0] / w[1];
        assert!(ratio > 3.2, "gaps {gaps:?}: ratio {ratio} is not second order");
    }
}

#[test]
fn a_tick_too_far_from_the_prediction_is_solved_whole() {
    // 0.2 m/s and 0.1 rad/s from the prediction, on a plan whose predicted yaw rate grows
    // along the horizon (the Munk moment): the prepared model's prediction of the tick's
    // residuals is off by more than `nmpc.feedback_tolerance`, so the tick is linearized at
    // its own estimate — the whole iteration's command exactly — and counted.
    for method in [NmpcMethod::SqpRtiSplit, NmpcMethod::SqpAdvancedStep] {
        let config = rti_config(method);
        let (mut split, mut whole, mut tick) = pair(&config, 4);
        tick.estimate[3] += 0.2;
        tick.estimate[5] += 0.1;
        let a = split.step(&tick);
        let b = whole.step(&tick);
        let AnyController::Nmpc(nmpc) = &split else { unreachable!() };
        assert_eq!(nmpc.rejected_feedbacks(), 1, "{method:?}");
        assert_eq!((a.command, a.status, a.iterations), (b.command, b.status, b.iterations), "{method:?}");
    }
}

#[test]
fn the_split_and_the_advanced_step_arrive_where_the_whole_iteration_does_with_an_offset_free_estimate() {
    // The envelope's own reading (coupled model, terminal cost, its weights, SQP) with its
    // integrating input-disturbance estimate, which changes every tick: the preparation must
    // predict with the newest d̂ (a stale one left the loop off the set-point: measured 0 of
    // 3 arrivals). Every tick after the first is prepared; the feedback phase answers all but
    // the few the gate sends to a whole solve (measured 3–15 of 200), and the loop arrives
    // as the whole real-time iteration's does.
    let mut config = auvmpc::config::load(Some(std::path::Path::new("config/envelope.toml")), &[])
        .expect("config/envelope.toml loads")
        .config;
    assert_eq!(config.estimator.disturbance, auvmpc::config::DisturbanceModel::Input);
    for method in [NmpcMethod::SqpRti, NmpcMethod::SqpRtiSplit, NmpcMethod::SqpAdvancedStep] {
        config.nmpc.method = method;
        for seed in 1..=3 {
            let (rows, closed_loop) = run_loop(&config, Scheme::Nmpc, seed);
            let outcome = auvmpc::metrics::outcome(&config, &rows);
            assert!(outcome.success, "{method:?} seed {seed}: {outcome:?}");
            let AnyController::Nmpc(nmpc) = closed_loop.controller() else { unreachable!() };
            let preparations = nmpc.preparations();
            if !method.prepares() {
                assert_eq!(preparations, 0, "{method:?}");
                continue;
            }
            assert_eq!(preparations, rows.len() as u64, "{method:?} seed {seed}: one preparation after every tick");
            let rejected = nmpc.rejected_feedbacks() as usize;
            assert!(rejected * 10 <= rows.len(), "{method:?} seed {seed}: {rejected} ticks solved whole");
            let fed_back = rows[1..].iter().filter(|r| r.status == SolveStatus::RealTimeIteration).count();
            // A whole solve of the split's is itself a real-time iteration (or `solved`); the
            // advanced step's is SQP to convergence.
            if method == NmpcMethod::SqpAdvancedStep {
                assert_eq!(fed_back, rows.len() - 1 - rejected, "{method:?} seed {seed}");
            } else {
                assert!(fed_back >= rows.len() - 1 - rejected, "{method:?} seed {seed}");
            }
        }
    }
}
