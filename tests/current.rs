//! The ocean current as a velocity (`disturbance.current`, `src/model/plant.rs`): the kinetics
//! act on the velocity relative to the water, so an unforced vehicle comes to drift with it;
//! without a current the plant is the chapter's, bit for bit; and a current is an offset the
//! offset-free estimator removes.

use crate::util::run_loop;
use auvmpc::config::{Config, load};
use auvmpc::control::Scheme;
use auvmpc::model::plant::{Plant, PlantForces, PlantParameters};
use auvmpc::model::state::{PSI, R, StateVector, U, V, rotation};
use nalgebra::{Vector2, Vector3};

#[test]
fn an_unforced_vehicle_comes_to_drift_with_the_current() {
    // 0.3 m/s toward 0.7 rad (north-east-ish, NED), the vehicle at rest heading 0.2 rad.
    let (speed, direction): (f64, f64) = (0.3, 0.7);
    let current = Vector2::new(speed * direction.cos(), speed * direction.sin());
    let plant = Plant::new(PlantParameters { current, ..PlantParameters::default() }).unwrap();
    let mut x = StateVector::from_column_slice(&[0.0, 0.0, 0.2, 0.0, 0.0, 0.0]);
    // 2000 s: the slowest relative mode (surge, m_u/d_u ≈ 13 s) has decayed by e⁻¹⁵⁰.
    for _ in 0..10_000 {
        x = plant.step(&x, &PlantForces::default(), 0.2);
    }
    let earth = rotation(x[PSI]) * Vector3::new(x[U], x[V], x[R]);
    // 1e-6 m/s: the bar; the residual is the RK4 step's rounding.
    assert!((earth[0] - current[0]).abs() < 1e-6 && (earth[1] - current[1]).abs() < 1e-6, "{earth} vs {current}");
    assert!(earth[2].abs() < 1e-6, "the vehicle still turns: r = {}", earth[2]);
}

#[test]
fn without_a_current_the_plant_is_the_chapters_bit_for_bit() {
    // The chapter's equations written out here, in the order the plant always evaluated them.
    let plant = Plant::new(PlantParameters::default()).unwrap();
    let p = PlantParameters::default();
    let m_inv = p.mass.try_inverse().unwrap();
    let mut rng = crate::util::test_rng(11);
    use rand::RngExt;
    for _ in 0..1000 {
        let x = StateVector::from_fn(|i, _| rng.random_range(-2.0..2.0) * if i == PSI { 1.5 } else { 1.0 });
        let forces = PlantForces {
            thrust: Vector3::from_fn(|_, _| rng.random_range(-400.0..400.0)),
            drift_earth: Vector2::from_fn(|_, _| rng.random_range(-3.0..3.0)),
            random_body: Vector3::from_fn(|_, _| rng.random_range(0.0..0.05)),
        };
        let nu = Vector3::new(x[U], x[V], x[R]);
        let rot = rotation(x[PSI]);
        let drift_body = rot.transpose() * Vector3::new(forces.drift_earth[0], forces.drift_earth[1], 0.0);
        let expected_nu_dot =
            m_inv * (forces.thrust + drift_body + forces.random_body - plant.coriolis(&nu) * nu - p.damping * nu);
        let d = plant.derivative(&x, &forces);
        let eta_dot = rot * nu;
        for i in 0..3 {
            assert_eq!(d[i].to_bits(), eta_dot[i].to_bits(), "η̇[{i}] at {x}");
            assert_eq!(d[3 + i].to_bits(), expected_nu_dot[i].to_bits(), "ν̇[{i}] at {x}");
        }
    }
}

#[test]
fn a_current_is_an_offset_the_offset_free_estimator_removes() {
    // 0.2 m/s toward 1 rad for 60 s: without the disturbance model the loop stops short by the
    // current's drag over the position gain (0.53 m measured), with it within 0.1 m (0.072 m).
    let final_error = |model: &str| {
        let sets = ["scenario.ticks=300", "disturbance.current={speed = 0.2, direction = 1.0}", model];
        let config: Config = load(None, &sets.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap().config;
        let (_, closed_loop) = run_loop(&config, Scheme::Lmpc, 1);
        let (x, goal) = (closed_loop.vehicle().state(), config.scenario.setpoint_position);
        (x[0] - goal[0]).hypot(x[1] - goal[1])
    };
    let (without, with) = (final_error("estimator.disturbance=none"), final_error("estimator.disturbance=input"));
    assert!(without > 0.2, "without the disturbance model: {without} m");
    assert!(with < 0.1, "with it: {with} m");
}

#[test]
fn a_current_out_of_range_is_refused_naming_its_key() {
    for (set, key) in [
        ("disturbance.current.speed=11", "disturbance.current.speed"),
        ("disturbance.current.speed=-0.1", "disturbance.current.speed"),
        ("disturbance.current={speed = 0.1, heading = 1}", "disturbance.current"),
        ("disturbance.current.direction=nan", "disturbance.current.direction"),
    ] {
        let error = load(None, &[set.to_owned()]).unwrap_err().to_string();
        assert!(error.contains(key), "{set}: {error}");
    }
}
