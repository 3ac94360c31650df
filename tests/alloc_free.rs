//! After warm-up, a closed-loop tick — estimator, controller and plant — allocates nothing.
//!
//! A counting global allocator (this test binary only) counts the allocations made on the
//! test's own thread while ticks run; the harness's other threads are not counted.
#![allow(clippy::disallowed_methods)] // tests and benches time things with the clock itself

use auvmpc::config::Config;
use auvmpc::control::Scheme;
use auvmpc::sim::ClosedLoop;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            COUNT.with(|c| c.set(c.get() + 1));
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            COUNT.with(|c| c.set(c.get() + 1));
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn allocations_per_tick(config: &Config, scheme: Scheme) -> u64 {
    let mut closed_loop = ClosedLoop::new(config, scheme, 9, 1);
    for _ in 0..10 {
        closed_loop.step();
    }
    COUNT.with(|c| c.set(0));
    COUNTING.with(|c| c.set(true));
    let mut ticks = 0;
    while !closed_loop.finished() {
        closed_loop.step();
        ticks += 1;
    }
    COUNTING.with(|c| c.set(false));
    assert!(ticks > 50);
    COUNT.with(Cell::get)
}

#[test]
fn closed_loop_ticks_allocate_nothing_after_warm_up() {
    // The default `mpc.prestabilize = "auto"`: held at N ≤ 11, pre-stabilized above (both
    // formulations are also covered explicitly below).
    for (horizon, control, rows) in [(9, 1, None), (11, 5, None), (9, 3, Some(0)), (50, 10, None), (100, 3, None)] {
        let mut config = Config::default();
        config.mpc.horizon = horizon;
        config.mpc.control_horizon = control;
        config.rnn.yaw_rate_rows = rows;
        config.mpc.yaw_rate_max = 0.1; // keep the yaw rows active so the network iterates
        for scheme in Scheme::ALL {
            let count = allocations_per_tick(&config, scheme);
            assert_eq!(count, 0, "{scheme} at N = {horizon}, Nu = {control}: {count} allocations");
        }
    }
}

#[test]
fn the_other_jacobians_and_discretizations_allocate_nothing_either() {
    let mut config = Config::default();
    config.nmpc.jacobian = auvmpc::control::nmpc::JacobianMethod::ForwardDifference;
    config.model.discretization = auvmpc::model::Discretization::Zoh;
    config.estimator.jacobian = auvmpc::estimate::TransitionJacobian::Zoh;
    for scheme in Scheme::ALL {
        assert_eq!(allocations_per_tick(&config, scheme), 0, "{scheme}");
    }
}

#[test]
fn nmpc_by_sqp_allocates_nothing_either() {
    // SQP (Newton and Gauss–Newton Hessians, trust-region rejections, second-order
    // corrections at a binding yaw limit, the cold-start safeguard far from the set-point, hard
    // rows) and the real-time iteration, whole and split into preparation and feedback (the
    // loop runs each preparation after its tick), and the advanced step; held and
    // pre-stabilized.
    use auvmpc::control::nmpc::{Hessian, NmpcMethod};
    for (method, hessian) in [
        (NmpcMethod::Sqp, Hessian::Newton),
        (NmpcMethod::Sqp, Hessian::GaussNewton),
        (NmpcMethod::SqpRti, Hessian::Newton),
        (NmpcMethod::SqpRtiSplit, Hessian::Newton),
        (NmpcMethod::SqpAdvancedStep, Hessian::Newton),
    ] {
        for (horizon, control, far, hard) in [(9, 1, false, false), (9, 3, true, false), (20, 3, false, true)] {
            let mut config = Config::default();
            config.nmpc.method = method;
            config.nmpc.hessian = hessian;
            config.nmpc.sqp_max_iterations = 30;
            config.mpc.horizon = horizon;
            config.mpc.control_horizon = control;
            config.mpc.yaw_rate_max = 0.1;
            if far {
                config.scenario.setpoint_position = [7.2, 6.0, std::f64::consts::FRAC_PI_4];
            }
            if hard {
                config.mpc.yaw_rate_constraint = auvmpc::config::YawRateKind::Hard;
            }
            let count = allocations_per_tick(&config, Scheme::Nmpc);
            assert_eq!(count, 0, "{method:?} {hessian:?} N = {horizon}, Nu = {control}: {count} allocations");
        }
    }
}

#[test]
fn fallbacks_exact_penalties_and_hard_limits_allocate_nothing_either() {
    // Every fallback level (a one-step network, then an exact QP capped at two iterations),
    // the binding yaw-rate limit (NMPC's subproblems and second-order corrections, elastic
    // soft rows), and hard yaw-rate rows (infeasible QPs).
    let mut forced = Config::default();
    forced.rnn.max_iterations = 1;
    forced.qp.max_iterations = 2;
    forced.mpc.yaw_rate_max = 0.05;
    let mut hard = Config::default();
    hard.mpc.yaw_rate_max = 0.05;
    hard.mpc.yaw_rate_constraint = auvmpc::config::YawRateKind::Hard;
    hard.mpc.yaw_rate_bias_correction = true;
    for config in [forced, hard] {
        for scheme in Scheme::ALL {
            assert_eq!(allocations_per_tick(&config, scheme), 0, "{scheme}");
        }
    }
}

#[test]
fn the_chapters_reading_allocates_nothing_either() {
    // Linear MPC and the linear KF on the fixed model, MPC-RNN at the current point.
    for reading in [auvmpc::config::Reading::Chapter, auvmpc::config::Reading::ChapterTuned] {
        for prestabilize in [auvmpc::config::Prestabilize::None, auvmpc::config::Prestabilize::Feedback] {
            let mut config = Config::default().for_reading(reading);
            config.mpc.prestabilize = prestabilize;
            for scheme in Scheme::ALL {
                assert_eq!(allocations_per_tick(&config, scheme), 0, "{scheme} under {reading}, {prestabilize:?}");
            }
        }
    }
}

#[test]
fn the_disturbance_augmented_filters_and_their_controllers_allocate_nothing_either() {
    // `estimator.disturbance = "input"` under a constant current: the 9-state KF/EKF (every
    // Jacobian, the fixed model's linear KF), every scheme predicting with d̂, and the
    // fallbacks' disturbed rollouts and brake (a one-step network, a two-iteration QP); the
    // line and circle references carried over the horizon.
    let mut base = Config::default();
    base.estimator.disturbance = auvmpc::config::DisturbanceModel::Input;
    base.disturbance.drift_initial = [3.0, -2.0];
    let mut configs = Vec::new();
    for jacobian in [
        auvmpc::estimate::TransitionJacobian::Exact,
        auvmpc::estimate::TransitionJacobian::Euler,
        auvmpc::estimate::TransitionJacobian::Zoh,
    ] {
        let mut c = base.clone();
        c.estimator.jacobian = jacobian;
        configs.push(c);
    }
    let mut fixed = base.clone();
    fixed.lmpc.model = auvmpc::config::LinearModelChoice::Fixed;
    fixed.lmpc.operating_point = auvmpc::config::OperatingPoint::Setpoint;
    configs.push(fixed);
    let mut line = base.clone();
    line.scenario.reference = auvmpc::config::ReferenceKind::Line;
    configs.push(line);
    let mut circle = base.clone();
    circle.scenario.reference = auvmpc::config::ReferenceKind::Circle;
    configs.push(circle);
    let mut forced = base.clone();
    forced.rnn.max_iterations = 1;
    forced.qp.max_iterations = 2;
    forced.mpc.yaw_rate_max = 0.05;
    configs.push(forced);
    for config in &configs {
        for scheme in Scheme::ALL {
            let count = allocations_per_tick(config, scheme);
            assert_eq!(count, 0, "{scheme} with {:?}: {count} allocations", config.estimator.jacobian);
        }
    }
}

#[test]
fn the_dare_terminal_cost_allocates_nothing_either() {
    // `mpc.terminal_cost = "dare"` (opt-in; the tests above run the default `none`): here, with the DARE re-solved at every tick
    // (the heading estimate and d̂ move), held and pre-stabilized, and the `fixed` model's.
    let mut base = Config::default();
    base.mpc.terminal_cost = auvmpc::control::TerminalCostKind::Dare;
    base.estimator.disturbance = auvmpc::config::DisturbanceModel::Input;
    base.disturbance.drift_initial = [3.0, -2.0];
    let mut configs = Vec::new();
    for (horizon, control) in [(9, 1), (9, 3), (50, 3)] {
        let mut c = base.clone();
        (c.mpc.horizon, c.mpc.control_horizon) = (horizon, control);
        configs.push(c);
    }
    let mut fixed = base.clone();
    fixed.lmpc.model = auvmpc::config::LinearModelChoice::Fixed;
    configs.push(fixed);
    let mut zoh = base.clone();
    zoh.model.discretization = auvmpc::model::Discretization::Zoh;
    zoh.nmpc.jacobian = auvmpc::control::nmpc::JacobianMethod::ForwardDifference;
    configs.push(zoh);
    for config in &configs {
        for scheme in Scheme::ALL {
            let count = allocations_per_tick(config, scheme);
            assert_eq!(
                count, 0,
                "{scheme} at N = {}, Nu = {}: {count} allocations",
                config.mpc.horizon, config.mpc.control_horizon
            );
        }
    }
}

#[test]
fn a_non_finite_input_allocates_nothing() {
    let config = Config::default();
    for scheme in Scheme::ALL {
        let mut controller = config.controller(scheme);
        let mut input = auvmpc::control::ControlInput {
            tick: 0,
            estimate: config.initial_state(),
            reference: config.reference(),
            applied_previous: auvmpc::model::InputVector::zeros(),
            disturbance: auvmpc::model::InputVector::zeros(),
        };
        auvmpc::control::Controller::step(&mut controller, &input);
        input.tick = 1;
        input.estimate[5] = f64::NAN;
        COUNT.with(|c| c.set(0));
        COUNTING.with(|c| c.set(true));
        let out = auvmpc::control::Controller::step(&mut controller, &input);
        COUNTING.with(|c| c.set(false));
        assert_ne!(out.fallback, auvmpc::control::Fallback::None, "{scheme}");
        assert_eq!(COUNT.with(Cell::get), 0, "{scheme}");
    }
}

#[test]
fn the_counter_sees_allocations() {
    COUNT.with(|c| c.set(0));
    COUNTING.with(|c| c.set(true));
    let v: Vec<u64> = std::hint::black_box((0..100).collect());
    COUNTING.with(|c| c.set(false));
    assert_eq!(v.len(), 100);
    assert!(COUNT.with(Cell::get) >= 1, "the counting allocator must notice a Vec");
}

#[test]
fn recording_a_latency_allocates_nothing() {
    // Every process records one latency per tick; closing an interval (once a second, outside
    // the timed part) may allocate, so the interval here never falls due.
    let dir = tempfile::tempdir().unwrap();
    let mut recorder =
        auvmpc::record::latency::LatencyRecorder::create(dir.path(), "hot", std::time::Duration::from_secs(3600))
            .unwrap();
    COUNT.with(|c| c.set(0));
    COUNTING.with(|c| c.set(true));
    for i in 0..10_000u64 {
        recorder.record(std::hint::black_box(i * 997 % 20_000_000_000));
        recorder.roll_if_due().unwrap();
    }
    COUNTING.with(|c| c.set(false));
    assert_eq!(COUNT.with(Cell::get), 0);
    assert_eq!(recorder.total().len(), 10_000);
}
