//! The position/heading sensor: y = (x, y, ψ) + v, v ~ N(0, diag(σ²)) (chapter §3.4, C = [I₃ 0]).

use crate::model::state::{PSI, StateVector, X, Y};
use crate::rng::SimRng;
use nalgebra::Vector3;
use rand::RngExt;
use rand_distr::StandardNormal;

/// A measurement y = (x, y, ψ) in m, m, rad (earth frame).
pub type Measurement = Vector3<f64>;

/// Draws noisy measurements of the true position and heading.
#[derive(Debug, Clone)]
pub struct Sensor {
    noise_std: Vector3<f64>,
    rng: SimRng,
}

impl Sensor {
    /// A sensor with per-channel noise standard deviations (m, m, rad).
    pub fn new(noise_std: [f64; 3], rng: SimRng) -> Self {
        Self { noise_std: Vector3::from(noise_std), rng }
    }

    /// One measurement of `truth`; draws exactly three standard normals.
    pub fn measure(&mut self, truth: &StateVector) -> Measurement {
        let mut y = Vector3::new(truth[X], truth[Y], truth[PSI]);
        for i in 0..3 {
            let xi: f64 = self.rng.sample(StandardNormal);
            y[i] += self.noise_std[i] * xi;
        }
        y
    }
}
