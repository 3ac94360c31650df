//! Free responses: the predicted states with τ held at u(k−1).

use crate::model::discretize::DiscreteModel;
use crate::model::process::ProcessModel;
use crate::model::state::{InputVector, StateVector};

/// X_free of the affine Taylor model at (x̂, ū) (linear MPC):
/// x₀ = x̂, x_{i+1} = x̂ + A_d (x_i − x̂) + d, written to `out[i] = x_{i+1}`.
pub fn affine_free_response(model: &DiscreteModel, estimate: &StateVector, out: &mut [StateVector]) {
    let mut x = *estimate;
    for slot in out.iter_mut() {
        x = estimate + model.a * (x - estimate) + model.offset;
        *slot = x;
    }
}

/// X_free of the nonlinear controller model (MPC-RNN, "MPC-NPL"): x₀ = x̂,
/// x_{i+1} = RK4(x_i, ū) over Ts, written to `out[i] = x_{i+1}`.
pub fn nonlinear_free_response(
    model: &impl ProcessModel,
    estimate: &StateVector,
    held: &InputVector,
    ts: f64,
    substeps: usize,
    out: &mut [StateVector],
) {
    let mut x = *estimate;
    for slot in out.iter_mut() {
        x = model.step(&x, held, ts, substeps);
        *slot = x;
    }
}
