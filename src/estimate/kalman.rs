//! The Kalman recursion shared by the linear KF and the EKF.
//!
//! Prediction (time update) over one interval with τ(k) held:
//!   x̂⁻(k+1) = F(x̂(k), τ(k)),   P⁻(k+1) = Φ P(k) Φᵀ + Q_c
//! where F is the filter's transition:
//! - **linear KF** (paired with the `fixed` linear MPC, [`KalmanFilter::on_linear_model`]):
//!   one [`LinearModel`] for the whole run, F(x, τ) = x̄ + A_d (x − x̄) + B_d (τ − ū) + d and
//!   Φ = A_d, constant: no f(x̂) and no Jacobian at x̂ anywhere — a Kalman filter proper;
//! - **KF** on the relinearized model (paired with the `successive` linear MPC): the affine
//!   Taylor model at the operating point (x̂(k), τ(k)) with Euler discretization, which
//!   evaluated at x̂ is x̂ + Ts·f(x̂, τ) — an Euler EKF in all but name;
//! - **EKF** (paired with NMPC and MPC-RNN): RK4 on the controller model (seed Algorithm 1).
//!
//! and, but for the linear KF, Φ the transition Jacobian: Euler I + Ts·A_c(x̂) (the
//! chapter's), ZOH e^{A_c(x̂) Ts}, or the exact derivative of the transition (for the
//! relinearized KF that is the Euler one).
//!
//! Update with y = Hx + v, H = [I₃ 0], v ~ N(0, R_c):
//!   S = H P⁻ Hᵀ + R_c,  K = P⁻ Hᵀ S⁻¹,  x̂ = x̂⁻ + K·wrap(y − H x̂⁻)   (heading wrapped)
//!   P = (I − KH) P⁻ (I − KH)ᵀ + K R_c Kᵀ                               (Joseph form)
//!
//! The Joseph form keeps P symmetric positive semi-definite in floating point for any gain.

use crate::model::discretize::{Discretization, LinearModel, discretize};
use crate::model::process::ProcessModel;
use crate::model::state::{InputMatrix, InputVector, PSI, StateMatrix, StateVector, wrap_angle};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

/// Which filter runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FilterKind {
    /// Kalman filter on a linear model: the run's fixed [`LinearModel`] if it has one
    /// ([`KalmanFilter::on_linear_model`]), else the affine Euler model at the current
    /// operating point.
    Kf,
    /// Extended Kalman filter with RK4 prediction.
    Ekf,
}

/// How Φ, the transition Jacobian in the covariance prediction, is formed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TransitionJacobian {
    /// Φ = I + Ts·A_c(x̂) (the chapter's Algorithm 1).
    #[default]
    Euler,
    /// Φ = e^{A_c(x̂) Ts}.
    Zoh,
    /// Φ = ∂F/∂x, the exact derivative of the filter's own transition F.
    Exact,
}

/// Settings of a filter: noise covariances, initial covariance, discretization.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterSettings {
    /// KF or EKF.
    pub kind: FilterKind,
    /// Process noise covariance Q_c per interval (state units²).
    pub process_noise: StateMatrix,
    /// Measurement noise covariance R_c (m², m², rad²).
    pub measurement_noise: Matrix3<f64>,
    /// P(0|−1), the covariance of the initial guess.
    pub initial_covariance: StateMatrix,
    /// How Φ is formed.
    pub jacobian: TransitionJacobian,
    /// Sampling interval Ts (s).
    pub ts: f64,
    /// RK4 substeps per interval in the EKF prediction.
    pub substeps: usize,
}

/// A Kalman filter (KF or EKF) over a [`ProcessModel`].
#[derive(Debug, Clone)]
pub struct KalmanFilter<M> {
    model: M,
    settings: FilterSettings,
    linear: Option<LinearModel>,
    mean: StateVector,
    covariance: StateMatrix,
}

impl<M: ProcessModel> KalmanFilter<M> {
    /// A filter whose prior for tick 0 is `initial` with the settings' initial covariance.
    pub fn new(model: M, settings: FilterSettings, initial: StateVector) -> Self {
        Self { model, settings, linear: None, mean: initial, covariance: settings.initial_covariance }
    }

    /// The linear KF on `linear` (Φ = A_d, Γ = B_d for every tick; `settings.kind` is taken
    /// as `Kf` and `settings.jacobian` does not apply: the exact Jacobian of a linear
    /// transition is its matrix). `model` is not used.
    pub fn on_linear_model(model: M, settings: FilterSettings, linear: LinearModel, initial: StateVector) -> Self {
        let settings = FilterSettings { kind: FilterKind::Kf, ..settings };
        Self { model, settings, linear: Some(linear), mean: initial, covariance: settings.initial_covariance }
    }

    /// The fixed linear model of a linear KF, `None` for the others.
    pub fn linear_model(&self) -> Option<&LinearModel> {
        self.linear.as_ref()
    }

    /// The current mean x̂.
    pub fn mean(&self) -> &StateVector {
        &self.mean
    }

    /// The current covariance P.
    pub fn covariance(&self) -> &StateMatrix {
        &self.covariance
    }

    /// The settings.
    pub fn settings(&self) -> &FilterSettings {
        &self.settings
    }

    /// Time update over one interval with τ held at `applied` (the saturated input that
    /// actually acted on the vehicle).
    pub fn predict(&mut self, applied: &InputVector) {
        let s = &self.settings;
        let x = self.mean;
        let (next, phi) = match &self.linear {
            Some(linear) => (linear.step(&linear.near(&x), applied), linear.discrete.a),
            None => {
                let (next, phi_x, _) = transition(&self.model, s, &x, applied);
                (next, phi_x)
            }
        };
        self.mean = next;
        self.mean[PSI] = wrap_angle(self.mean[PSI]);
        self.covariance = phi * self.covariance * phi.transpose() + s.process_noise;
    }

    /// Measurement update with y = (x, y, ψ) + v. Returns the innovation y − Hx̂⁻ (heading
    /// wrapped), or `None` (state unchanged) if the innovation covariance is not positive
    /// definite, which only a corrupted covariance can cause.
    pub fn update(&mut self, y: &Vector3<f64>) -> Option<Vector3<f64>> {
        measurement_update(&mut self.mean, &mut self.covariance, &self.settings.measurement_noise, y)
    }
}

/// The filter's own transition of x̂ over one interval with τ held at `applied` — Euler for the
/// KF, RK4 for the EKF — and its Jacobians (Φ_x, Φ_u) as `settings.jacobian` says: `exact`
/// (the EKF's RK4 sensitivities; for the KF, Euler is the exact derivative of its transition),
/// `euler` (I + Ts·A_c, Ts·B_c) or `zoh` (the ZOH discretization of (A_c, B_c)). Shared by the
/// plain filters and their disturbance-augmented forms ([`super::augmented`]), which also use
/// Φ_u.
pub(crate) fn transition<M: ProcessModel>(
    model: &M,
    settings: &FilterSettings,
    x: &StateVector,
    applied: &InputVector,
) -> (StateVector, StateMatrix, InputMatrix) {
    let s = settings;
    if let (FilterKind::Ekf, TransitionJacobian::Exact) = (s.kind, s.jacobian) {
        return model.step_with_sensitivities(x, applied, s.ts, s.substeps);
    }
    let next = match s.kind {
        FilterKind::Kf => x + model.derivative(x, applied) * s.ts,
        FilterKind::Ekf => model.step(x, applied, s.ts, s.substeps),
    };
    let a_c = model.state_jacobian(x);
    let b_c = model.input_jacobian();
    let (phi_x, phi_u) = match s.jacobian {
        TransitionJacobian::Zoh => {
            let dm = discretize(&a_c, &b_c, &StateVector::zeros(), s.ts, Discretization::Zoh);
            (dm.a, dm.b)
        }
        TransitionJacobian::Euler | TransitionJacobian::Exact => (StateMatrix::identity() + a_c * s.ts, b_c * s.ts),
    };
    (next, phi_x, phi_u)
}

/// The measurement update of the module docs on an N-state filter whose first three states
/// are the measured (x, y, ψ) (the KF and EKF, N = 6, and their disturbance-augmented forms,
/// N = 9). Returns the innovation, or `None` (nothing changed) if S is not positive definite.
pub(crate) fn measurement_update<const N: usize>(
    mean: &mut SVector<f64, N>,
    covariance: &mut SMatrix<f64, N, N>,
    measurement_noise: &Matrix3<f64>,
    y: &Vector3<f64>,
) -> Option<Vector3<f64>> {
    let p = &*covariance;
    let ph_t: SMatrix<f64, N, 3> = p.fixed_view::<N, 3>(0, 0).into_owned();
    let s = p.fixed_view::<3, 3>(0, 0) + measurement_noise;
    let s_chol = s.cholesky()?;
    // K = P Hᵀ S⁻¹, computed as (S⁻¹ H P)ᵀ since S and P are symmetric.
    let gain: SMatrix<f64, N, 3> = s_chol.solve(&ph_t.transpose()).transpose();
    let mut innovation = y - mean.fixed_rows::<3>(0);
    innovation[2] = wrap_angle(innovation[2]);
    *mean += gain * innovation;
    mean[PSI] = wrap_angle(mean[PSI]);
    let mut i_kh = SMatrix::<f64, N, N>::identity();
    for r in 0..N {
        for c in 0..3 {
            i_kh[(r, c)] -= gain[(r, c)];
        }
    }
    *covariance = i_kh * *covariance * i_kh.transpose() + gain * measurement_noise * gain.transpose();
    Some(innovation)
}
