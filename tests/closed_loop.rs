//! Closed loops of the experiment-1 scenario: convergence, determinism, and that the
//! trajectory file is a faithful record of the simulation.

use crate::util::{calm_config, run_auvctl, run_loop, temp_dir};
use auvmpc::config::FilterChoice;
use auvmpc::control::Scheme;
use auvmpc::model::{Plant, PlantForces, state_difference};
use auvmpc::record::read_trajectory;
use std::fs;

#[test]
fn every_scheme_reaches_the_setpoint_with_perfect_state_feedback() {
    let mut config = calm_config();
    config.estimator.filter = FilterChoice::Truth;
    for scheme in Scheme::ALL {
        let (_, closed_loop) = run_loop(&config, scheme, 1);
        let e = state_difference(closed_loop.vehicle().state(), &config.reference());
        // The bar at t = K·Ts = 20 s.
        assert!(e[0].abs() <= 0.05 && e[1].abs() <= 0.05, "{scheme}: position error ({}, {}) m", e[0], e[1]);
        assert!(e[2].abs() <= 0.06, "{scheme}: heading error {} rad", e[2]);
    }
}

#[test]
fn every_scheme_reaches_the_setpoint_with_its_filter_in_the_loop() {
    // The controller regulates x̂, so |x − x_ref| ≤ |x̂ − x_ref| + |x − x̂|. The first term is
    // bounded as with perfect feedback (0.05 m, 0.06 rad); the second is the filter's error:
    // for positions at most about one sensor σ (0.05 m) once the filter has settled, for the
    // heading the bias the mismatched model leaves in the tuned EKF/KF (< 0.08 rad, DESIGN §2).
    // Hence 0.10 m and 0.14 rad, over ten seeds (the worst of 40 seeds measured 0.037 m and
    // 0.095 rad).
    let config = calm_config();
    for scheme in Scheme::ALL {
        for seed in 0..10 {
            let (_, closed_loop) = run_loop(&config, scheme, seed);
            let e = state_difference(closed_loop.vehicle().state(), &config.reference());
            assert!(e[0].abs() <= 0.10 && e[1].abs() <= 0.10, "{scheme} seed {seed}: position ({}, {}) m", e[0], e[1]);
            assert!(e[2].abs() <= 0.14, "{scheme} seed {seed}: heading {} rad", e[2]);
        }
    }
}

fn sim(dir: &std::path::Path, scheme: &str, seed: u64) -> Vec<u8> {
    let out = run_auvctl(&["sim", "--scheme", scheme, "--seed", &seed.to_string(), "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "auvctl sim failed: {}", String::from_utf8_lossy(&out.stderr));
    fs::read(dir.join("trajectory.csv")).expect("trajectory.csv written")
}

#[test]
fn same_seed_gives_identical_bytes_and_other_seeds_differ() {
    let tmp = temp_dir();
    for scheme in ["lmpc", "nmpc", "rnn", "qp"] {
        let a = sim(&tmp.path().join(format!("{scheme}-a")), scheme, 42);
        let b = sim(&tmp.path().join(format!("{scheme}-b")), scheme, 42);
        let c = sim(&tmp.path().join(format!("{scheme}-c")), scheme, 43);
        assert_eq!(a, b, "{scheme}: the same seed must reproduce trajectory.csv byte for byte");
        assert_ne!(a, c, "{scheme}: another seed must give another trajectory");
    }
}

#[test]
fn integrating_row_k_reproduces_row_k_plus_1_exactly() {
    // The CSV numbers round-trip exactly, and row k holds x(k) with the τ(k), b(k), w(k) that
    // acted over [kTs, (k+1)Ts): the plant stepped from row k must give row k+1 bit for bit.
    let tmp = temp_dir();
    let dir = tmp.path().join("run");
    sim(&dir, "nmpc", 5);
    let rows = read_trajectory(std::io::BufReader::new(fs::File::open(dir.join("trajectory.csv")).unwrap())).unwrap();
    assert_eq!(rows.len(), 100);
    let config = auvmpc::config::Config::default();
    let plant = Plant::new(config.plant_parameters()).unwrap();
    for pair in rows.windows(2) {
        let forces =
            PlantForces { thrust: pair[0].command, drift_earth: pair[0].drift, random_body: pair[0].random_force };
        let next = plant.step(&pair[0].state, &forces, config.scenario.ts);
        assert_eq!(next, pair[1].state, "tick {}", pair[0].tick);
        assert_eq!(pair[1].delta, pair[1].command - pair[0].command, "Δu is the applied change");
        assert_eq!(pair[1].t, pair[1].tick as f64 * config.scenario.ts);
    }
}
