//! Shared fixtures and reference implementations for the integration tests.

#![allow(dead_code)]

use auvmpc::config::Config;
use auvmpc::control::{ControlInput, Scheme};
use auvmpc::record::TrajectoryRow;
use auvmpc::sim::ClosedLoop;
use nalgebra::DVector;

pub use crate::reference::{clarabel_solve, panoc_solve};
use std::path::PathBuf;
use std::process::{Command, Output};

/// The `auvctl` binary of this build.
pub fn auvctl() -> Command {
    Command::new(env!("CARGO_BIN_EXE_auvctl"))
}

/// Runs `auvctl` with `args` and returns its output.
pub fn run_auvctl(args: &[&str]) -> Output {
    auvctl().args(args).output().expect("auvctl starts")
}

/// A fresh temporary directory (removed on drop).
pub fn temp_dir() -> tempfile::TempDir {
    tempfile::Builder::new().prefix("auvmpc-test-").tempdir().expect("temp dir")
}

/// Path of a file in the repository.
pub fn repo_path(relative: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(relative)
}

/// The experiment-1 scenario without drift.
pub fn calm_config() -> Config {
    let mut c = Config::default();
    c.disturbance.drift_std = [0.0, 0.0];
    c
}

/// Runs a closed loop to the end and returns its rows and the loop (for its final state).
pub fn run_loop(config: &Config, scheme: Scheme, seed: u64) -> (Vec<TrajectoryRow>, ClosedLoop) {
    let mut closed_loop = ClosedLoop::new(config, scheme, seed, 1);
    let mut rows = Vec::new();
    while !closed_loop.finished() {
        rows.push(closed_loop.step().row);
    }
    (rows, closed_loop)
}

/// The controller inputs a recorded loop presented at every tick.
pub fn recorded_inputs(config: &Config, rows: &[TrajectoryRow]) -> Vec<ControlInput> {
    auvmpc::record::controller_inputs(rows, &config.reference())
}

/// ‖a − b‖∞ / max(1, ‖b‖∞).
pub fn relative_error(a: &DVector<f64>, b: &DVector<f64>) -> f64 {
    (a - b).amax() / b.amax().max(1.0)
}

/// A seeded generator for test data.
pub fn test_rng(seed: u64) -> auvmpc::rng::SimRng {
    use rand::SeedableRng;
    auvmpc::rng::SimRng::seed_from_u64(seed)
}

/// The Python of the venv `scripts/py_venv.sh` makes (PyPI casadi, scipy among its packages;
/// it installs what is missing).
pub fn venv_python() -> PathBuf {
    let root = repo_path("");
    let out = std::process::Command::new(root.join("scripts/py_venv.sh")).current_dir(&root).output().unwrap();
    assert!(out.status.success(), "scripts/py_venv.sh: {}", String::from_utf8_lossy(&out.stderr));
    root.join(String::from_utf8_lossy(&out.stdout).trim())
}
