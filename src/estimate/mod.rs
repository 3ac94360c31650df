//! State estimation: the sensor model and the filters that turn measurements into x̂.

pub mod kalman;
pub mod noise;
pub mod sensor;

pub use kalman::{FilterKind, FilterSettings, KalmanFilter, TransitionJacobian};
pub use noise::NoiseProfile;
pub use sensor::{Measurement, Sensor};

use crate::model::{ControlModel, InputVector, StateVector};

/// What produces x̂ each tick.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)] // one per process, never moved in a hot path
pub enum Estimator {
    /// A KF or EKF over the controller model.
    Filter(KalmanFilter<ControlModel>),
    /// Perfect state feedback: x̂ = x (for studies that isolate the controller).
    Truth,
}

impl Estimator {
    /// x̂(k) from the measurement y(k) and the input τ(k−1) that acted over the last
    /// interval (`None` at k = 0, where the filter's prior is the configured initial state).
    pub fn step(
        &mut self,
        truth: &StateVector,
        measurement: &Measurement,
        applied_previous: Option<&InputVector>,
    ) -> StateVector {
        match self {
            Estimator::Filter(filter) => {
                if let Some(u) = applied_previous {
                    filter.predict(u);
                }
                // A non-positive-definite S would mean a corrupted P; keep the prediction.
                let _ = filter.update(measurement);
                *filter.mean()
            }
            Estimator::Truth => *truth,
        }
    }

    /// Propagates through an interval whose measurement never arrived (the filter predicts
    /// with `applied`, the best guess of the input that acted, and skips the update).
    pub fn coast(&mut self, applied: &InputVector) {
        if let Estimator::Filter(filter) = self {
            filter.predict(applied);
        }
    }
}
