//! The KF/EKF against a plain textbook Kalman filter on linear systems, and their
//! consistency (NEES) over Monte Carlo runs.

use crate::util::test_rng;
use auvmpc::config::Config;
use auvmpc::estimate::{FilterKind, FilterSettings, KalmanFilter, TransitionJacobian};
use auvmpc::model::state::{InputMatrix, StateMatrix, state_difference, state_from_parts};
use auvmpc::model::{InputVector, ProcessModel, StateVector};
use nalgebra::{Matrix3, SMatrix, Vector3};
use rand::RngExt;
use rand_distr::StandardNormal;

/// ẋ = A x + B u.
#[derive(Clone)]
struct Linear {
    a: StateMatrix,
    b: InputMatrix,
}

impl ProcessModel for Linear {
    fn derivative(&self, x: &StateVector, u: &InputVector) -> StateVector {
        self.a * x + self.b * u
    }
    fn state_jacobian(&self, _: &StateVector) -> StateMatrix {
        self.a
    }
    fn input_jacobian(&self) -> InputMatrix {
        self.b
    }
}

fn linear_system() -> Linear {
    // A stable, coupled system: damped velocities feeding positions, a weak cross term.
    let mut a = StateMatrix::zeros();
    for i in 0..3 {
        a[(i, i + 3)] = 1.0;
        a[(i + 3, i + 3)] = -0.3 - 0.1 * i as f64;
    }
    a[(3, 4)] = 0.2;
    a[(5, 3)] = -0.1;
    let mut b = InputMatrix::zeros();
    for i in 0..3 {
        b[(i + 3, i)] = 1.0 / (10.0 + 5.0 * i as f64);
    }
    Linear { a, b }
}

/// The textbook discrete KF (Kalman 1960; Simon 2006, eq. 5.19): x⁺ = F x + G u,
/// P⁺ = F P Fᵀ + Q; K = P Hᵀ (H P Hᵀ + R)⁻¹, x = x + K(y − Hx), P = (I − KH) P.
struct PlainKf {
    f: StateMatrix,
    g: InputMatrix,
    q: StateMatrix,
    r: Matrix3<f64>,
    x: StateVector,
    p: StateMatrix,
}

impl PlainKf {
    fn predict(&mut self, u: &InputVector) {
        self.x = self.f * self.x + self.g * u;
        self.p = self.f * self.p * self.f.transpose() + self.q;
    }
    fn update(&mut self, y: &Vector3<f64>) {
        let h = SMatrix::<f64, 3, 6>::from_fn(|r, c| if r == c { 1.0 } else { 0.0 });
        let s = h * self.p * h.transpose() + self.r;
        let k = self.p * h.transpose() * s.try_inverse().expect("S invertible");
        self.x += k * (y - h * self.x);
        self.p = (StateMatrix::identity() - k * h) * self.p;
    }
}

fn settings(kind: FilterKind, jacobian: TransitionJacobian) -> FilterSettings {
    let config = Config::default();
    FilterSettings { kind, jacobian, substeps: 1, ..config.filter_settings(kind) }
}

/// Drives our filter and the plain one through `steps` — the input over the last interval
/// (none at tick 0) and the measurement — and returns the largest relative difference of
/// means and covariances.
fn worst_difference<M: ProcessModel>(
    filter: &mut KalmanFilter<M>,
    plain: &mut PlainKf,
    steps: impl Iterator<Item = (Option<InputVector>, Vector3<f64>)>,
) -> f64 {
    let mut worst = 0.0f64;
    for (u, y) in steps {
        if let Some(u) = u {
            filter.predict(&u);
            plain.predict(&u);
        }
        filter.update(&y);
        plain.update(&y);
        worst = worst.max((filter.mean() - plain.x).amax() / plain.x.amax().max(1e-3));
        worst = worst.max((filter.covariance() - plain.p).amax() / plain.p.amax());
    }
    worst
}

/// Our filter and the plain one with the same inputs and measurements over 200 ticks.
fn compare(model: Linear, ours: FilterSettings, f: StateMatrix, g: InputMatrix) -> f64 {
    let x0 = state_from_parts([0.1, -0.2, 0.05], [0.0; 3]);
    let mut filter = KalmanFilter::new(model, ours, x0);
    let mut plain =
        PlainKf { f, g, q: ours.process_noise, r: ours.measurement_noise, x: x0, p: ours.initial_covariance };
    let mut rng = test_rng(11);
    let steps = (0..200).map(|k| {
        let u = InputVector::new(5.0 * (0.05 * k as f64).sin(), 3.0, -2.0 * (0.03 * k as f64).cos());
        let y = Vector3::new(
            0.2 * (0.1 * k as f64).sin() + 0.05 * rng.sample::<f64, _>(StandardNormal),
            0.1 + 0.05 * rng.sample::<f64, _>(StandardNormal),
            0.05 * rng.sample::<f64, _>(StandardNormal),
        );
        ((k > 0).then_some(u), y)
    });
    worst_difference(&mut filter, &mut plain, steps)
}

#[test]
fn kf_equals_the_plain_kalman_filter_on_a_linear_system() {
    let model = linear_system();
    let ts = 0.2;
    let ours = settings(FilterKind::Kf, TransitionJacobian::Euler);
    let f = StateMatrix::identity() + model.a * ts;
    let g = model.b * ts;
    // Joseph and standard covariance forms are equal for the optimal gain; in floating point
    // they differ by rounding only (1e-10 relative over 200 ticks).
    let worst = compare(model, ours, f, g);
    assert!(worst < 1e-10, "relative difference {worst:e}");
}

#[test]
fn ekf_equals_the_plain_kalman_filter_on_a_linear_system() {
    // The EKF predicts with one RK4 step; on ẋ = Ax + Bu that step is exactly
    // x⁺ = T x + Γ u with T = Σ_{k≤4} (hA)^k/k! and Γ = h Σ_{k≤3} (hA)^k/(k+1)! B, and with
    // the exact transition Jacobian Φ = T. So the EKF must be the plain KF with (T, Γ).
    let model = linear_system();
    let h = 0.2;
    let ha = model.a * h;
    let i = StateMatrix::identity();
    let t = i + ha + ha * ha / 2.0 + ha * ha * ha / 6.0 + ha * ha * ha * ha / 24.0;
    let gamma = (i + ha / 2.0 + ha * ha / 6.0 + ha * ha * ha / 24.0) * model.b * h;
    let ours = settings(FilterKind::Ekf, TransitionJacobian::Exact);
    let worst = compare(model, ours, t, gamma);
    assert!(worst < 1e-10, "relative difference {worst:e}");
}

/// Two-sided 95 % band of χ²(k)/M by the Wilson–Hilferty approximation, accurate to < 0.1 %
/// for k in the hundreds.
fn chi_square_band(k: f64, runs: f64) -> (f64, f64) {
    let quantile = |z: f64| k * (1.0 - 2.0 / (9.0 * k) + z * (2.0 / (9.0 * k)).sqrt()).powi(3) / runs;
    (quantile(-1.959_964), quantile(1.959_964))
}

/// Monte Carlo NEES: the truth follows the filter's own transition plus N(0, Q) noise and is
/// measured with N(0, R) noise, so a consistent filter has E[eᵀP⁻¹e] = 6 at every tick.
fn nees_fraction_inside(kind: FilterKind, jacobian: TransitionJacobian) -> (f64, f64) {
    let config = Config::default();
    let model = config.control_model();
    let s = FilterSettings { jacobian, ..config.filter_settings(kind) };
    let q_std = s.process_noise.diagonal().map(f64::sqrt);
    let r_std = s.measurement_noise.diagonal().map(f64::sqrt);
    let p0_std = s.initial_covariance.diagonal().map(f64::sqrt);
    // The KF's transition is an Euler step, and an Euler-stepped truth grows without bound
    // once the yaw rate and the Coriolis coupling are large (|1 + iωTs| > 1), so the KF is
    // exercised at speeds below 1 m/s; the EKF's RK4 truth takes 10× the thrust.
    let amplitude = match kind {
        FilterKind::Kf => [2.0, 1.0, 0.05],
        FilterKind::Ekf => [20.0, 10.0, 1.0],
    };
    let runs = 100;
    let ticks = 100;
    let mut nees = vec![0.0; ticks];
    let mut rng = test_rng(2024);
    let mut normal = move || -> f64 { rng.sample(StandardNormal) };
    for _ in 0..runs {
        let estimate0 = state_from_parts([0.0, 0.0, 0.2], [0.0; 3]);
        let mut truth = estimate0 + StateVector::from_fn(|i, _| p0_std[i] * normal());
        let mut filter = KalmanFilter::new(model, s, estimate0);
        for (k, slot) in nees.iter_mut().enumerate() {
            let u = InputVector::new(
                amplitude[0] * (0.1 * k as f64).sin(),
                amplitude[1] * (0.07 * k as f64).cos(),
                amplitude[2] * (0.2 * k as f64).sin(),
            );
            if k > 0 {
                truth = match kind {
                    FilterKind::Kf => truth + model.derivative(&truth, &u) * s.ts,
                    FilterKind::Ekf => model.step(&truth, &u, s.ts, s.substeps),
                } + StateVector::from_fn(|i, _| q_std[i] * normal());
                filter.predict(&u);
            }
            let y = Vector3::new(truth[0], truth[1], truth[2]) + Vector3::from_fn(|i, _| r_std[i] * normal());
            filter.update(&y);
            let e = state_difference(&truth, filter.mean());
            let p_inv = filter.covariance().try_inverse().expect("P invertible");
            *slot += (e.transpose() * p_inv * e)[0] / runs as f64;
        }
    }
    let (low, high) = chi_square_band(6.0 * runs as f64, runs as f64);
    let inside = nees.iter().filter(|&&v| v >= low && v <= high).count() as f64 / ticks as f64;
    (inside, nees.iter().sum::<f64>() / ticks as f64)
}

#[test]
fn filters_are_consistent_over_monte_carlo_runs() {
    // For a consistent filter 95 % of the tick averages fall in the band; linearization error
    // and the finite sample move that a little, so require 85 %, and the overall mean within
    // ±10 % of 6 (a filter whose P is off by 2× fails both by a wide margin).
    for (kind, jacobian) in [(FilterKind::Ekf, TransitionJacobian::Exact), (FilterKind::Kf, TransitionJacobian::Euler)]
    {
        let (inside, mean) = nees_fraction_inside(kind, jacobian);
        eprintln!("{kind:?}/{jacobian:?}: {:.0} % of ticks inside the 95 % band, mean NEES {mean:.3}", 100.0 * inside);
        assert!(inside >= 0.85, "{kind:?}/{jacobian:?}: only {:.0} % inside", 100.0 * inside);
        assert!((mean - 6.0).abs() < 0.6, "{kind:?}/{jacobian:?}: mean NEES {mean}");
    }
}

#[test]
fn the_chapters_euler_jacobian_makes_the_ekf_conservative_not_overconfident() {
    // With RK4 for the mean but Φ = I + Ts·A_c for the covariance (Algorithm 1), the EKF's P
    // is a little larger than its errors: NEES below 6, outside the band at many ticks. That
    // is why `exact` is the default; the chapter's choice must at least never be
    // overconfident (mean NEES > 6 would be).
    let (inside, mean) = nees_fraction_inside(FilterKind::Ekf, TransitionJacobian::Euler);
    eprintln!("Ekf/Euler: {:.0} % of ticks inside the 95 % band, mean NEES {mean:.3}", 100.0 * inside);
    assert!(mean < 6.0, "mean NEES {mean}");
}

/// Experiment 1's scenario under the chapter's reading: linear MPC and its KF on one linear
/// model, linearized at the initial estimate with zero input.
fn fixed_model_config() -> Config {
    Config::default().for_reading(auvmpc::config::Reading::Chapter)
}

/// (F, G) of the fixed model written out by hand, not by the library: at x̄ = (η₀, 0), ū = 0
/// the Jacobians of eq. 3.19 are A_c = [[0, R(ψ₀)-block, 0]; [0, 0, 0, 0, 0, 1]; [0, −diag(d/m)]]
/// (every Coriolis and ψ term carries a velocity, which is 0) and B_c = [0; diag(1/m)];
/// Euler gives F = I + Ts·A_c, G = Ts·B_c.
fn fixed_model_by_hand(config: &Config) -> (StateMatrix, InputMatrix) {
    let psi0 = config.scenario.initial_position[2];
    let (m, d, ts) = (config.model.mass, config.model.damping, config.scenario.ts);
    let mut a = StateMatrix::zeros();
    a[(0, 3)] = psi0.cos();
    a[(0, 4)] = -psi0.sin();
    a[(1, 3)] = psi0.sin();
    a[(1, 4)] = psi0.cos();
    a[(2, 5)] = 1.0;
    let mut b = InputMatrix::zeros();
    for i in 0..3 {
        a[(3 + i, 3 + i)] = -d[i] / m[i];
        b[(3 + i, i)] = 1.0 / m[i];
    }
    (StateMatrix::identity() + a * ts, b * ts)
}

#[test]
fn the_linear_kf_on_the_fixed_model_is_the_textbook_kf_along_a_closed_loop() {
    // The filter the configuration builds for the chapter's linear MPC, driven along a real
    // closed loop of it (ψ turns from 0.21 to 0.79 rad, |u|, |v| up to ~1 m/s), against the
    // plain KF with the hand-written (F, G). A filter that relinearized anywhere — Φ or the
    // mean at x̂ — would differ by O(Ts·|ν|) ≈ 0.1 at once, so 1e-10 relative (the rounding
    // of Joseph vs standard form over 100 ticks, as above) pins it to the textbook.
    let config = fixed_model_config();
    let (f, g) = fixed_model_by_hand(&config);
    let auvmpc::estimate::Estimator::Filter(mut filter) = config.estimator(auvmpc::config::Filter::Kf) else {
        panic!("the KF is a filter")
    };
    let linear = filter.linear_model().expect("lmpc.model = fixed gives the KF the fixed model");
    assert!((linear.discrete.a - f).amax() < 1e-15 && (linear.discrete.b - g).amax() < 1e-15);
    assert_eq!(linear.discrete.offset, StateVector::zeros(), "an equilibrium: no affine term");
    let s = *filter.settings();
    let x0 = config.initial_state();
    let mut plain = PlainKf { f, g, q: s.process_noise, r: s.measurement_noise, x: x0, p: s.initial_covariance };
    let (rows, _) = crate::util::run_loop(&config, auvmpc::control::Scheme::Lmpc, 3);
    let mut rng = test_rng(5);
    let steps = rows.iter().enumerate().map(|(k, row)| {
        let y = Vector3::from_fn(|i, _| row.state[i] + 0.05 * rng.sample::<f64, _>(StandardNormal));
        ((k > 0).then(|| rows[k - 1].command), y)
    });
    let worst = worst_difference(&mut filter, &mut plain, steps);
    assert!(worst < 1e-10, "relative difference {worst:e}");
}

#[test]
fn the_linear_kfs_transition_does_not_depend_on_the_estimate() {
    // Two filters on the fixed model from far-apart estimates (at rest, and turning fast at
    // speed with another heading), the same covariance and input: a linear KF predicts the
    // same covariance bit for bit, and means whose difference is F times the old difference.
    let config = fixed_model_config();
    let (f, _) = fixed_model_by_hand(&config);
    let settings = config.filter_settings(FilterKind::Kf);
    let a = state_from_parts([0.0, 0.0, 0.2], [0.0; 3]);
    let b = state_from_parts([3.0, -2.0, 2.5], [1.5, -0.8, 0.9]);
    let mut at_rest = KalmanFilter::on_linear_model(config.control_model(), settings, config.linear_model(), a);
    let mut moving = KalmanFilter::on_linear_model(config.control_model(), settings, config.linear_model(), b);
    let u = InputVector::new(120.0, -40.0, 6.0);
    for _ in 0..5 {
        // (Headings are wrapped to (−π, π]; compare them modulo 2π.)
        let before = state_difference(moving.mean(), at_rest.mean());
        at_rest.predict(&u);
        moving.predict(&u);
        assert_eq!(at_rest.covariance(), moving.covariance(), "Φ depends on x̂");
        let gap = state_difference(&state_difference(moving.mean(), at_rest.mean()), &(f * before)).amax();
        assert!(gap < 1e-12, "the mean is not linear: {gap:e}");
    }
    // The relinearized KF (lmpc.model = successive) does depend on x̂: the check above can fail.
    let mut rest = KalmanFilter::new(config.control_model(), settings, a);
    let mut turning = KalmanFilter::new(config.control_model(), settings, b);
    rest.predict(&u);
    turning.predict(&u);
    assert_ne!(rest.covariance(), turning.covariance());
}

#[test]
fn the_augmented_linear_kf_is_the_textbook_kf_on_the_augmented_model() {
    // `estimator.disturbance = "input"` on the fixed model: the 9-state KF on z = (x, d) with
    // F_z = [[F, G Γ(ψ₀)], [0, I]], G_z = [G; 0], Q_z = diag(Q_c, Q_d), H = [I₃ 0], written
    // out here (standard form, explicit inverse) against ours (Joseph form, Cholesky) along a
    // closed loop under a current; 1e-10 relative as for the plain linear KF above.
    let mut config = fixed_model_config();
    config.estimator.disturbance = auvmpc::config::DisturbanceModel::Input;
    config.disturbance.drift_initial = [3.0, -2.0];
    let (f, g) = fixed_model_by_hand(&config);
    let psi0 = config.scenario.initial_position[2];
    let gamma = Matrix3::new(psi0.cos(), psi0.sin(), 0.0, -psi0.sin(), psi0.cos(), 0.0, 0.0, 0.0, 1.0);
    let mut fz = SMatrix::<f64, 9, 9>::identity();
    fz.fixed_view_mut::<6, 6>(0, 0).copy_from(&f);
    fz.fixed_view_mut::<6, 3>(0, 6).copy_from(&(g * gamma));
    let mut gz = SMatrix::<f64, 9, 3>::zeros();
    gz.fixed_view_mut::<6, 3>(0, 0).copy_from(&g);
    let s = config.filter_settings(FilterKind::Kf);
    let d = config.disturbance_settings();
    let block = |a: &StateMatrix, b: &Matrix3<f64>| {
        let mut m = SMatrix::<f64, 9, 9>::zeros();
        m.fixed_view_mut::<6, 6>(0, 0).copy_from(a);
        m.fixed_view_mut::<3, 3>(6, 6).copy_from(b);
        m
    };
    let qz = block(&s.process_noise, &d.process_noise);
    let mut p = block(&s.initial_covariance, &d.initial_covariance);
    let mut z = SMatrix::<f64, 9, 1>::zeros();
    z.fixed_rows_mut::<6>(0).copy_from(&config.initial_state());
    let h = SMatrix::<f64, 3, 9>::from_fn(|r, c| if r == c { 1.0 } else { 0.0 });
    let auvmpc::estimate::Estimator::Augmented(mut filter) = config.estimator(auvmpc::config::Filter::Kf) else {
        panic!("the disturbance model gives the augmented filter")
    };
    let (rows, _) = crate::util::run_loop(&config, auvmpc::control::Scheme::Lmpc, 3);
    let mut rng = test_rng(7);
    let mut worst = 0.0f64;
    for (k, row) in rows.iter().enumerate() {
        if k > 0 {
            let u = rows[k - 1].command;
            filter.predict(&u);
            z = fz * z + gz * u;
            p = fz * p * fz.transpose() + qz;
        }
        let y = Vector3::from_fn(|i, _| row.state[i] + 0.05 * rng.sample::<f64, _>(StandardNormal));
        filter.update(&y);
        let gain = p * h.transpose() * (h * p * h.transpose() + s.measurement_noise).try_inverse().unwrap();
        z += gain * (y - h * z);
        p = (SMatrix::<f64, 9, 9>::identity() - gain * h) * p;
        let ours = filter.state().iter().chain(filter.disturbance().iter()).copied().collect::<Vec<_>>();
        let difference = ours.iter().zip(z.iter()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        worst = worst.max(difference / z.amax().max(1e-3));
        worst = worst.max((filter.covariance() - p).amax() / p.amax());
    }
    assert!(filter.disturbance().norm() > 0.5, "the loop exercised d̂: {}", filter.disturbance());
    assert!(worst < 1e-10, "relative difference {worst:e}");
}
