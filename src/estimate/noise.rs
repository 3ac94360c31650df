//! Noise covariances of the filters.
//!
//! The chapter lists R_c and Q_c with five entries for three outputs and six states; we use
//! the first three of R_c, R_c = diag(0.05, 0.05, 0.05)², and pad Q_c with its last value,
//! Q_c = diag(5e-5, 5e-5, 1e-5, 1e-5, 1e-5, 1e-5)² (the `seed` profile). That Q_c makes the
//! filter trust the mismatched diagonal model so much that its heading estimate is biased by
//! about 0.2 rad at 20 s; the `tuned` profile multiplies Q_c by 1e6 (σ ×1e3), which keeps the
//! bias under 0.08 rad.

use serde::{Deserialize, Serialize};

/// A named choice of the process-noise covariance Q_c.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum NoiseProfile {
    /// The chapter's Q_c (padded to six states).
    Seed,
    /// Q_c × 1e6: the default of the experiments.
    #[default]
    Tuned,
}

impl NoiseProfile {
    /// Standard deviations √diag(Q_c) per interval, in state units (m, m, rad, m/s, m/s, rad/s).
    pub fn process_noise_std(self) -> [f64; 6] {
        let seed = [5e-5, 5e-5, 1e-5, 1e-5, 1e-5, 1e-5];
        match self {
            NoiseProfile::Seed => seed,
            NoiseProfile::Tuned => seed.map(|s| s * 1e3),
        }
    }
}

/// √diag(R_c) of the chapter (m, m, rad), used for the sensor and for the filters.
pub const SEED_MEASUREMENT_STD: [f64; 3] = [0.05, 0.05, 0.05];
