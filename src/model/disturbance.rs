//! Environmental forces on the simulated vehicle.
//!
//! - Ocean current as slowly varying drift forces on X and Y (seed eq. 2.19, given there only
//!   in words): each earth-frame component is a first-order Gauss–Markov process, discretized
//!   exactly, b(k+1) = φ b(k) + σ_b √(1 − φ²) ξ(k) with φ = e^{−Ts/T_b} and ξ ~ N(0, 1)
//!   (Fossen 2011, §8.1). σ_b is the stationary standard deviation. It starts at b(0) =
//!   `drift_initial` (the chapter's 0, [`DriftStart::Initial`]: its standard deviation then grows
//!   as σ_b √(1 − e^{−2t/T_b}), 0.43 σ_b at 20 s), or from its stationary distribution,
//!   b(0) ~ N(0, σ_b²) ([`DriftStart::Stationary`]: σ_b at every t).
//! - The chapter's "g(η) = diag(sqrt(Rc))·rand(1, p)", read as a small body-frame random
//!   force per interval, w = σ_w ⊙ U(0, 1)³ (note its mean is σ_w/2, not zero).

use crate::rng::SimRng;
use nalgebra::{Vector2, Vector3};
use rand::RngExt;
use rand_distr::StandardNormal;

/// Settings of the disturbance model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisturbanceParameters {
    /// Stationary standard deviation σ_b of the drift force on X and Y (N); 0 freezes b.
    pub drift_std: [f64; 2],
    /// Correlation time T_b of the drift (s).
    pub drift_time_constant: f64,
    /// Drift force b(0) at t = 0 (N, earth frame).
    pub drift_initial: [f64; 2],
    /// Scale σ_w of the random force w = σ_w ⊙ U(0,1)³ (N, N, N·m, body frame).
    pub random_force_scale: [f64; 3],
    /// Where b starts.
    pub drift_start: DriftStart,
}

/// `disturbance.drift_start`: b(0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriftStart {
    /// b(0) = `drift_initial` (the chapter's: 0).
    #[default]
    Initial,
    /// b(0) ~ N(0, σ_b²) per axis, two normals drawn from the run's disturbance stream before
    /// anything else: the process is stationary from t = 0.
    Stationary,
}

/// The disturbance acting over one interval [kTs, (k+1)Ts).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DisturbanceSample {
    /// Drift force b(k) (N, earth frame).
    pub drift_earth: Vector2<f64>,
    /// Random force w(k) (N, N, N·m, body frame).
    pub random_body: Vector3<f64>,
}

/// Generates the disturbance sequence of one run from its own random stream.
#[derive(Debug, Clone)]
pub struct Disturbance {
    params: DisturbanceParameters,
    decay: f64,
    innovation_scale: f64,
    drift: Vector2<f64>,
    rng: SimRng,
}

impl Disturbance {
    /// Starts the sequence at b(0) for sampling interval `ts` (s).
    pub fn new(params: DisturbanceParameters, ts: f64, rng: SimRng) -> Self {
        let decay = (-ts / params.drift_time_constant).exp();
        let innovation_scale = (1.0 - decay * decay).max(0.0).sqrt();
        let mut rng = rng;
        let drift = match params.drift_start {
            DriftStart::Initial => Vector2::from(params.drift_initial),
            DriftStart::Stationary => Vector2::from_fn(|i, _| {
                let xi: f64 = rng.sample(StandardNormal);
                params.drift_std[i] * xi
            }),
        };
        Self { params, decay, innovation_scale, drift, rng }
    }

    /// The forces acting over the next interval; advances the sequence by one interval.
    /// The draw order (three uniforms for w, then two normals for b) is fixed: it is part
    /// of what makes a seed reproduce a run.
    pub fn next_interval(&mut self) -> DisturbanceSample {
        let s = &self.params.random_force_scale;
        let random_body = Vector3::new(
            s[0] * self.rng.random::<f64>(),
            s[1] * self.rng.random::<f64>(),
            s[2] * self.rng.random::<f64>(),
        );
        let sample = DisturbanceSample { drift_earth: self.drift, random_body };
        for i in 0..2 {
            let xi: f64 = self.rng.sample(StandardNormal);
            self.drift[i] = self.decay * self.drift[i] + self.params.drift_std[i] * self.innovation_scale * xi;
        }
        sample
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, stream};

    #[test]
    fn drift_has_the_configured_stationary_spread() {
        // Start in the stationary distribution's scale and check the sample std over a long
        // run; 200 000 samples of an AR(1) with φ = 0.999 have ~ 1 000 effective samples,
        // so the sample std is within ±10 % with overwhelming probability (and the seed is
        // fixed, so the test is deterministic).
        let params = DisturbanceParameters {
            drift_std: [10.0, 2.0],
            drift_time_constant: 200.0,
            drift_initial: [0.0, 0.0],
            drift_start: DriftStart::Initial,
            random_force_scale: [0.0; 3],
        };
        let mut d = Disturbance::new(params, 0.2, stream(3, Stream::PlantDisturbance));
        let n = 200_000;
        let mut sum_sq = [0.0; 2];
        for _ in 0..n {
            let s = d.next_interval();
            sum_sq[0] += s.drift_earth[0].powi(2);
            sum_sq[1] += s.drift_earth[1].powi(2);
        }
        let std = [(sum_sq[0] / n as f64).sqrt(), (sum_sq[1] / n as f64).sqrt()];
        assert!((std[0] / 10.0 - 1.0).abs() < 0.1, "{std:?}");
        assert!((std[1] / 2.0 - 1.0).abs() < 0.1, "{std:?}");
    }

    #[test]
    fn a_stationary_start_has_the_stationary_spread_at_every_time_and_the_default_grows_into_it() {
        // Over 4000 seeds (the sample std's relative error ≈ 1/√8000 ≈ 1.1 %): b(0) and b(20 s)
        // have std σ_b from a stationary start; from 0, std σ_b√(1 − e^{−2·20/200}) = 0.4257 σ_b at 20 s.
        let spread = |start: DriftStart, ticks: usize| {
            let params = DisturbanceParameters {
                drift_std: [1.0, 1.0],
                drift_time_constant: 200.0,
                drift_initial: [0.0, 0.0],
                drift_start: start,
                random_force_scale: [0.0; 3],
            };
            let mut sum_sq = 0.0;
            for seed in 0..4000 {
                let mut d = Disturbance::new(params, 0.2, stream(seed, Stream::PlantDisturbance));
                let mut b = d.next_interval().drift_earth;
                for _ in 0..ticks {
                    b = d.next_interval().drift_earth;
                }
                sum_sq += b.norm_squared();
            }
            (sum_sq / 8000.0).sqrt()
        };
        for ticks in [0, 100] {
            let s = spread(DriftStart::Stationary, ticks);
            assert!((s - 1.0).abs() < 0.05, "stationary start, {ticks} ticks: std {s}");
        }
        let grown = spread(DriftStart::Initial, 100);
        let expected = (1.0 - (-2.0 * 20.0 / 200.0_f64).exp()).sqrt();
        assert!((grown / expected - 1.0).abs() < 0.05, "from 0: std {grown} vs {expected}");
    }

    #[test]
    fn random_force_stays_in_its_box() {
        let params = DisturbanceParameters {
            drift_std: [0.0; 2],
            drift_time_constant: 200.0,
            drift_initial: [1.0, -1.0],
            drift_start: DriftStart::Initial,
            random_force_scale: [0.05, 0.05, 0.05],
        };
        let mut d = Disturbance::new(params, 0.2, stream(1, Stream::PlantDisturbance));
        let first = d.next_interval();
        assert_eq!(first.drift_earth, Vector2::new(1.0, -1.0));
        for _ in 0..1000 {
            let s = d.next_interval();
            assert!(s.random_body.iter().all(|&w| (0.0..0.05).contains(&w)));
        }
    }
}
