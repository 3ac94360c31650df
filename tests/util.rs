//! Shared fixtures and reference implementations for the integration tests.

#![allow(dead_code)]

use auvmpc::config::Config;
use auvmpc::control::rnn::DenseQp;
use auvmpc::control::{ControlInput, Scheme};
use auvmpc::record::TrajectoryRow;
use auvmpc::sim::ClosedLoop;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT, ZeroConeT,
};
use nalgebra::DVector;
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
        rows.push(closed_loop.step(config.scenario.ts).row);
    }
    (rows, closed_loop)
}

/// The controller inputs a recorded loop presented at every tick.
pub fn recorded_inputs(config: &Config, rows: &[TrajectoryRow]) -> Vec<ControlInput> {
    let mut previous = nalgebra::Vector3::zeros();
    rows.iter()
        .map(|row| {
            let input = ControlInput {
                tick: row.tick,
                estimate: row.estimate,
                reference: config.reference(),
                applied_previous: previous,
            };
            previous = row.command;
            input
        })
        .collect()
}

/// Solution of a dense QP by Clarabel (interior point), the independent reference for the
/// network. Tolerances 1e-10 (gap and feasibility) leave the reference ~1e-9 accurate, three
/// orders below the 1e-6 the network is held to.
pub fn clarabel_solve(qp: &DenseQp) -> (DVector<f64>, SolverStatus) {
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

/// ‖a − b‖∞ / max(1, ‖b‖∞).
pub fn relative_error(a: &DVector<f64>, b: &DVector<f64>) -> f64 {
    (a - b).amax() / b.amax().max(1.0)
}

/// A seeded generator for test data.
pub fn test_rng(seed: u64) -> auvmpc::rng::SimRng {
    use rand::SeedableRng;
    auvmpc::rng::SimRng::seed_from_u64(seed)
}
