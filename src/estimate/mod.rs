//! State estimation: the sensor model and the filters that turn measurements into x̂.

pub mod augmented;
pub mod kalman;
pub mod noise;
pub mod sensor;

pub use augmented::{AugmentedFilter, DisturbanceSettings};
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
    /// A KF or EKF augmented with the input disturbance d (`estimator.disturbance = "input"`).
    Augmented(AugmentedFilter),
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
            Estimator::Augmented(filter) => {
                if let Some(u) = applied_previous {
                    filter.predict(u);
                }
                let _ = filter.update(measurement);
                filter.state()
            }
            Estimator::Truth => *truth,
        }
    }

    /// d̂(k), the input-disturbance estimate after the last [`Self::step`] (N, N earth frame,
    /// N·m): zero unless the filter is augmented.
    pub fn disturbance(&self) -> InputVector {
        match self {
            Estimator::Augmented(filter) => filter.disturbance(),
            _ => InputVector::zeros(),
        }
    }

    /// Propagates through an interval whose measurement never arrived (the filter predicts
    /// with `applied`, the best guess of the input that acted, and skips the update).
    pub fn coast(&mut self, applied: &InputVector) {
        match self {
            Estimator::Filter(filter) => filter.predict(applied),
            Estimator::Augmented(filter) => filter.predict(applied),
            Estimator::Truth => {}
        }
    }
}

/// The filter's estimate x̂(k) became non-finite at `tick` (the filter diverged, e.g. on a
/// scenario far outside the model it was built on).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error, serde::Serialize, serde::Deserialize)]
#[error("the estimate diverged at tick {tick}: x̂({tick}) = {estimate:?} (the true state was {truth:?})")]
pub struct EstimateDiverged {
    /// The tick.
    pub tick: u64,
    /// x̂(tick) (non-finite values are `null` in JSON).
    #[serde(with = "crate::floats")]
    pub estimate: [f64; 6],
    /// x(tick), the plant's true state then.
    #[serde(with = "crate::floats")]
    pub truth: [f64; 6],
}

/// [`EstimateDiverged`] if x̂(k) is not finite.
pub fn check_estimate(tick: u64, estimate: &StateVector, truth: &StateVector) -> Result<(), EstimateDiverged> {
    if estimate.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(EstimateDiverged { tick, estimate: (*estimate).into(), truth: (*truth).into() })
    }
}
