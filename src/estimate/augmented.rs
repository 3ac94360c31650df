//! Offset-free estimation: the KF and the EKF augmented with three integrating input
//! disturbances (`estimator.disturbance = "input"`).
//!
//! The disturbance model (Pannocchia & Rawlings 2003; Maeder, Borrelli & Morari 2009;
//! Pannocchia, Gabiccini & Artoni 2015, "Offset-free MPC explained"):
//!   ẋ = f(x, τ + Γ(ψ) d),   ḋ = 0 (+ noise),   y = (x, y, ψ) + v
//! with d = (d_X N, d_Y N, d_N N·m): an earth-frame force — the plant's current enters as
//! Rᵀ(ψ) b, [`crate::model::plant`] — and a body-frame moment, Γ(ψ) = diag(Rᵀ₂(ψ), 1)
//! ([`crate::model::control_model::disturbance_force`]). The augmented state is
//! z = (x, d) ∈ ℝ⁹; its transition is F_z(x, d, τ) = (F(x, τ + Γ(ψ)d), d) with F the
//! filter's own ([`super::kalman`]), and
//!   Φ_z = [[Φ_x, Φ_d], [0, I₃]],   Q_z = diag(Q_c, Q_d)
//! where Φ_x is the plain filter's Φ on the disturbed model (its ψ column includes
//! ∂(Γ(ψ)d)/∂ψ) and Φ_d, the response to a unit disturbance held over the interval, is
//! Ts·B_c Γ(ψ̂) (Euler), B_d Γ(ψ̂) (ZOH, exact for the augmented linearization), Φ_u Γ(ψ̂)
//! (`exact`: RK4's input sensitivity, with Γ held at the interval's first heading — the
//! only part not differentiated through the stages), or B_d Γ(ψ̄) on the `fixed` linear
//! model, whose KF stays linear. The update is the plain filter's with H = [I₃ 0 0].
//!
//! What it guarantees: the augmented pair is detectable (rank [[A − I, B Γ], [H, 0]] = 9,
//! the condition of Pannocchia & Rawlings 2003, Lemma 1, checked in tests/offset_free.rs),
//! so a filter gain that makes the estimate converge exists, and at any closed-loop steady
//! state with a constant disturbance the innovation is zero (d̂ absorbs every constant force
//! the model lacks: the current, the random force's mean, the mismatched mass and damping at
//! rest). A controller that predicts with d̂ and drives its prediction to a steady-state
//! target consistent with the reference then has zero offset in the tracked outputs
//! (x, y, ψ) — whatever the mismatch, as long as the loop converges. What it does not: it
//! says nothing about stability under large mismatch, nor about a time-varying current
//! (d̂ lags it by the filter's bandwidth, set by Q_d), nor about the velocities, which are
//! not tracked outputs.

use super::kalman::{FilterKind, FilterSettings, measurement_update, transition};
use crate::model::control_model::ControlModel;
use crate::model::discretize::LinearModel;
use crate::model::state::{InputMatrix, InputVector, PSI, StateMatrix, StateVector, rotation, wrap_angle};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// z = (x, d): the state and the input disturbance.
pub type AugmentedVector = SVector<f64, 9>;
/// A 9×9 matrix over z.
pub type AugmentedMatrix = SMatrix<f64, 9, 9>;

/// What the augmented filter adds to [`FilterSettings`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisturbanceSettings {
    /// Q_d: covariance of the disturbance's random walk per interval (N², N², (N·m)²).
    pub process_noise: Matrix3<f64>,
    /// The disturbance block of P(0|−1) (N², N², (N·m)²); d̂(0) = 0.
    pub initial_covariance: Matrix3<f64>,
}

/// Γ(ψ) as a matrix: the body-frame input of a unit disturbance.
pub fn disturbance_matrix(psi: f64) -> Matrix3<f64> {
    rotation(psi).transpose()
}

/// A KF or EKF on z = (x, d) (see the module docs).
#[derive(Debug, Clone)]
pub struct AugmentedFilter {
    model: ControlModel,
    settings: FilterSettings,
    disturbance: DisturbanceSettings,
    linear: Option<LinearModel>,
    mean: AugmentedVector,
    covariance: AugmentedMatrix,
}

impl AugmentedFilter {
    /// A filter whose prior for tick 0 is (`initial`, 0), with P(0|−1) =
    /// diag(settings' initial covariance, the disturbance's). With `linear`, the linear KF on
    /// that model (`settings.kind` is taken as `Kf`, as [`super::KalmanFilter::on_linear_model`]).
    pub fn new(
        model: ControlModel,
        settings: FilterSettings,
        disturbance: DisturbanceSettings,
        linear: Option<LinearModel>,
        initial: StateVector,
    ) -> Self {
        let settings = if linear.is_some() { FilterSettings { kind: FilterKind::Kf, ..settings } } else { settings };
        let mut mean = AugmentedVector::zeros();
        mean.fixed_rows_mut::<6>(0).copy_from(&initial);
        let covariance = block_diagonal(&settings.initial_covariance, &disturbance.initial_covariance);
        Self { model, settings, disturbance, linear, mean, covariance }
    }

    /// x̂.
    pub fn state(&self) -> StateVector {
        self.mean.fixed_rows::<6>(0).into_owned()
    }

    /// d̂ = (d_X N, d_Y N earth frame, d_N N·m).
    pub fn disturbance(&self) -> InputVector {
        self.mean.fixed_rows::<3>(6).into_owned()
    }

    /// The covariance of z.
    pub fn covariance(&self) -> &AugmentedMatrix {
        &self.covariance
    }

    /// Time update over one interval with τ held at `applied`.
    pub fn predict(&mut self, applied: &InputVector) {
        let s = &self.settings;
        let x = self.state();
        let d = self.disturbance();
        let model = self.model.with_disturbance(&d);
        let gamma = disturbance_matrix(x[PSI]);
        let (next, phi_x, phi_d): (StateVector, StateMatrix, InputMatrix) = match &self.linear {
            Some(linear) => {
                let forced = applied + linear.disturbance_input(&d);
                let phi_d = linear.discrete.b * disturbance_matrix(linear.state[PSI]);
                (linear.step(&linear.near(&x), &forced), linear.discrete.a, phi_d)
            }
            None => {
                let (next, phi_x, phi_u) = transition(&model, s, &x, applied);
                (next, phi_x, phi_u * gamma)
            }
        };
        let mut phi = AugmentedMatrix::identity();
        phi.fixed_view_mut::<6, 6>(0, 0).copy_from(&phi_x);
        phi.fixed_view_mut::<6, 3>(0, 6).copy_from(&phi_d);
        self.mean.fixed_rows_mut::<6>(0).copy_from(&next);
        self.mean[PSI] = wrap_angle(self.mean[PSI]);
        let q = block_diagonal(&s.process_noise, &self.disturbance.process_noise);
        self.covariance = phi * self.covariance * phi.transpose() + q;
    }

    /// Measurement update with y = (x, y, ψ) + v; see [`super::KalmanFilter::update`].
    pub fn update(&mut self, y: &Vector3<f64>) -> Option<Vector3<f64>> {
        measurement_update(&mut self.mean, &mut self.covariance, &self.settings.measurement_noise, y)
    }
}

/// diag(A, B) for the 6 + 3 partition of z.
fn block_diagonal(state: &StateMatrix, disturbance: &Matrix3<f64>) -> AugmentedMatrix {
    let mut m = AugmentedMatrix::zeros();
    m.fixed_view_mut::<6, 6>(0, 0).copy_from(state);
    m.fixed_view_mut::<3, 3>(6, 6).copy_from(disturbance);
    m
}
