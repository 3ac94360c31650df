//! Checks on values that the types alone cannot express: signs, consistency, and upper
//! bounds that keep a run within sane memory, time and disk and its numerics finite.
//!
//! Each bound is a constant here, documented with its key in [`super::schema`] and the
//! README's Configuration table, and each refusal says the bound and why.

use super::schema::{Config, DisturbanceModel, FilterChoice, ReferenceKind, ReportKind};
use nalgebra::Matrix3;
use std::f64::consts::PI;

/// `scenario.ticks` ≤ 10⁷: 23 days of simulated time at Ts = 0.2 s. A run directory grows by
/// about 1 KB per tick (see [`crate::record::budget`]) and the summary reads every row back
/// into memory (~230 B each), so 10⁷ ticks are ~11 GB on disk and ~2.3 GB of memory.
pub const MAX_TICKS: u64 = 10_000_000;
/// `scenario.ts` ≥ 1 ms: below it a realtime tick cannot be kept on a general-purpose OS
/// (see the README's Performance section) and nothing in the vehicle is that fast.
pub const MIN_TS: f64 = 1e-3;
/// `scenario.ts` ≤ 60 s: the vehicle's time constants are seconds; a minute between
/// commands is no longer closed-loop control of it.
pub const MAX_TS: f64 = 60.0;
/// The plant's RK4 step h = Ts / plant.substeps ≤ 0.05 s. The Coriolis coupling C(ν)ν makes
/// the step's stability depend on the speed: RK4 keeps the unforced kinetic energy from
/// growing (as the continuous model does, C being skew) up to a speed of about 0.9/h in the
/// worst direction of (u, v, r) — 17.8 at h = 0.05 s, 47 at the default 0.02 s, for the
/// default vehicle — above the ‖(10, 10, π)‖ = 14.5 the velocity bounds allow.
pub const MAX_PLANT_STEP: f64 = 0.05;
/// The plant's RK4 step is also at most this fraction of the plant's fastest linear time
/// constant 1/ρ(M⁻¹D) (4.7 s for the default vehicle): RK4's error on that mode is then
/// ~(hλ)⁵/120 ≈ 1e-7 per step. It only binds for a stiffer vehicle than the default.
pub const PLANT_STEP_FRACTION: f64 = 0.1;
/// `plant.mass_scale` and `plant.damping_scale` in [0.1, 10]: a robustness study's mismatch
/// is tens of percent; a vehicle 10× off its model is another vehicle.
pub const PARAMETER_SCALE: [f64; 2] = [0.1, 10.0];
/// `plant.substeps` ≤ 10⁴: ~1.3 ms of RK4 per tick (measured: 100 ticks of `auvctl sim` in
/// 0.13 s), far below any tick.
pub const MAX_PLANT_SUBSTEPS: usize = 10_000;
/// `model.substeps` and `estimator.substeps` ≤ 100: a prediction step of Ts/100 is far
/// below the model's time constants, and more only costs compute (NMPC integrates
/// N·substeps RK4 steps with sensitivities per iteration).
pub const MAX_MODEL_SUBSTEPS: usize = 100;
/// `mpc.horizon` N ≤ 200: the condensed matrices are (6N)×(3Nu) and the MPC-RNN QP has up
/// to 4N rows; at N = 200, Nu = 20 an NMPC tick takes ~70 ms and an MPC-RNN tick with all
/// 800 rows ~0.5 s (measured), within memory by far (the N = 10⁹ asked for 144 GB).
pub const MAX_HORIZON: usize = 200;
/// `mpc.control_horizon` Nu ≤ N ≤ 200: no move blocking at any horizon (Nu = N); the
/// decision has 3Nu variables, and NMPC's Gauss–Newton system and the QP's W grow with (3Nu)²
/// (N = Nu = 100: an NMPC tick ~0.1 s).
pub const MAX_CONTROL_HORIZON: usize = MAX_HORIZON;
/// |x|, |y| of `scenario.initial_position` and `setpoint_position` ≤ 10 km: far beyond a
/// set-point step (the chapter's is 3 m), and the error terms Q·e² stay ≤ 1e12·4e8.
pub const MAX_POSITION: f64 = 10_000.0;
/// |ψ| ≤ 2π in positions: headings are wrapped to (−π, π], exactly only near that range.
pub const MAX_HEADING: f64 = 2.0 * PI;
/// |u|, |v| ≤ 10 m/s (19 kn; AUVs cruise at 1–3 m/s) and |r| ≤ π rad/s (half a turn per
/// second) in velocities: speeds the plant's RK4 step integrates stably (see
/// [`MAX_PLANT_STEP`]).
pub const MAX_VELOCITY: [f64; 3] = [10.0, 10.0, PI];
/// |τ| ≤ 10⁶ N (N·m) in `plant.tau_min` / `tau_max`: a ship's thrust; beyond it the model is
/// not an underwater vehicle.
pub const MAX_THRUST: f64 = 1e6;
/// |entries| of the vehicle's and the controllers' model's inertia and damping ≤ 10⁶ (kg,
/// kg·m², N·s/m, N·m·s): a 1000-tonne vessel; with the thrust and velocity bounds every
/// product in the dynamics stays far from f64 overflow (`model.mass = [1e308, …]` overflowed
/// in the first prediction).
pub const MAX_INERTIA: f64 = 1e6;
/// Iterations allowed to the 3×3 eigenvalue decomposition behind the plant's time constant
/// (nalgebra's Schur form converges in a handful; its unbounded default never returns on a
/// matrix it cannot reduce): validation must end, whatever the input.
const EIGEN_ITERATIONS: usize = 1_000;
/// Disturbance forces (`disturbance.drift_std`, `drift_initial`, `random_force_scale`) ≤ 10×
/// the actuator limit of their channel: beyond that the thrusters are irrelevant and the
/// run says nothing about control.
pub const DISTURBANCE_MULTIPLE: f64 = 10.0;
/// Position noise σ (sensor, filter R_c and Q_c) ≤ 1 km, heading noise σ ≤ π rad (a
/// wrapped heading carries no information beyond that), velocity σ ≤ [`MAX_VELOCITY`].
pub const MAX_POSITION_NOISE: f64 = 1_000.0;
/// `estimator.initial_covariance` ≤ 10⁶ (σ = 1 km).
pub const MAX_INITIAL_COVARIANCE: f64 = 1e6;
/// Weights (`mpc.state_weight`, `input_rate_weight`, `yaw_rate_penalty`) ≤ 10¹²: with the
/// position bound the cost and its Hessian stay far from f64 overflow (only their ratios
/// matter).
pub const MAX_WEIGHT: f64 = 1e12;
/// `nmpc.max_iterations` ≤ 10⁴ (~0.6 ms per iteration at N = 200, Nu = 20, measured).
pub const MAX_NMPC_ITERATIONS: u32 = 10_000;
/// `rnn.max_iterations` ≤ 10⁵ (~0.2 ms per step with 800 neurons, measured; ~0.1 µs at
/// the default 12).
pub const MAX_RNN_ITERATIONS: u32 = 100_000;
/// `experiment.seeds` ≤ 5·10⁴, and every product of the sweep ≤ 5·10⁴ runs (an experiment-1
/// loop takes ~0.1 s in process and ~0.3 s as processes, so 5·10⁴ runs are 1.5–4 h on 2
/// cores; the chapter's experiments have 60 and 180, the envelope 32 400).
pub const MAX_EXPERIMENT_RUNS: u64 = 50_000;

/// The first problem found: the dotted key, what is wrong, and a related key to blame if
/// the key itself is a default (e.g. `mpc.horizon` for `mpc.control_horizon > mpc.horizon`).
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// Dotted key, e.g. `mpc.control_horizon`.
    pub key: String,
    /// What is wrong and what would be right.
    pub message: String,
    /// Another key involved in the problem.
    pub related: Option<String>,
}

struct Checker(Option<Problem>);

impl Checker {
    fn check(&mut self, ok: bool, key: &str, message: impl FnOnce() -> String) {
        if self.0.is_none() && !ok {
            self.0 = Some(Problem { key: key.to_owned(), message: message(), related: None });
        }
    }

    fn check_related(&mut self, ok: bool, key: &str, related: &str, message: impl FnOnce() -> String) {
        if self.0.is_none() && !ok {
            self.0 = Some(Problem { key: key.to_owned(), message: message(), related: Some(related.to_owned()) });
        }
    }

    fn finite(&mut self, key: &str, values: &[f64]) {
        self.check(values.iter().all(|v| v.is_finite()), key, || format!("must be finite, got {}", shown(values)));
    }

    fn positive(&mut self, key: &str, values: &[f64]) {
        self.finite(key, values);
        self.check(values.iter().all(|&v| v > 0.0), key, || format!("must be > 0, got {}", shown(values)));
    }

    fn non_negative(&mut self, key: &str, values: &[f64]) {
        self.finite(key, values);
        self.check(values.iter().all(|&v| v >= 0.0), key, || format!("must be ≥ 0, got {}", shown(values)));
    }

    fn at_least_one(&mut self, key: &str, value: u64) {
        self.check(value >= 1, key, || format!("must be ≥ 1, got {value}"));
    }

    /// A count in 1..=`bound`; `why` says what the bound protects.
    fn count(&mut self, key: &str, value: u64, bound: u64, why: &str) {
        self.at_least_one(key, value);
        self.check(value <= bound, key, || format!("must be ≤ {bound} ({why}), got {value}"));
    }

    /// Finite values with |value[i]| ≤ bounds[i] (one bound repeats for every value).
    fn magnitudes(&mut self, key: &str, values: &[f64], bounds: &[f64], why: &str) {
        self.finite(key, values);
        let bound = |i: usize| bounds[i.min(bounds.len() - 1)];
        self.check(values.iter().enumerate().all(|(i, v)| v.abs() <= bound(i)), key, || {
            format!("each |value| must be ≤ {} ({why}), got {}", shown(bounds), shown(values))
        });
    }
}

fn shown(values: &[f64]) -> String {
    match values {
        [one] => format!("{one}"),
        many => format!("{many:?}"),
    }
}

fn positive_definite(m: &Matrix3<f64>) -> bool {
    let sym = (m + m.transpose()) * 0.5;
    sym.cholesky().is_some()
}

/// The plant's fastest linear time constant 1/ρ(M⁻¹D) (s), if M is invertible and the
/// eigenvalues are found within [`EIGEN_ITERATIONS`] (never on a non-finite matrix).
pub fn plant_time_constant(mass: &Matrix3<f64>, damping: &Matrix3<f64>) -> Option<f64> {
    let system = mass.try_inverse()? * damping;
    if !system.iter().all(|v| v.is_finite()) {
        return None;
    }
    let schur = nalgebra::Schur::try_new(system, f64::EPSILON, EIGEN_ITERATIONS)?;
    let rate = schur.complex_eigenvalues().iter().map(|l| l.norm()).fold(0.0, f64::max);
    (rate > 0.0 && rate.is_finite()).then(|| 1.0 / rate)
}

/// The controllers' model's fastest time constant min m_i/d_i over damped channels (s).
pub fn model_time_constant(mass: &[f64; 3], damping: &[f64; 3]) -> Option<f64> {
    let t = mass.iter().zip(damping).filter(|(_, d)| **d > 0.0).map(|(m, d)| m / d).fold(f64::INFINITY, f64::min);
    t.is_finite().then_some(t)
}

/// The actuator limit of each channel, max(|τ_min|, |τ_max|).
fn thrust_limits(c: &Config) -> [f64; 3] {
    std::array::from_fn(|i| c.plant.tau_min[i].abs().max(c.plant.tau_max[i].abs()))
}

/// The plant's RK4 step h = Ts / plant.substeps against [`MAX_PLANT_STEP`] and
/// [`PLANT_STEP_FRACTION`] of the fastest time constant, blaming plant.substeps (and saying
/// how many would do).
fn check_plant_step(k: &mut Checker, c: &Config, mass: &Matrix3<f64>, damping: &Matrix3<f64>) {
    let Some(time_constant) = plant_time_constant(mass, damping) else { return };
    let limit = MAX_PLANT_STEP.min(PLANT_STEP_FRACTION * time_constant);
    let (ts, substeps) = (c.scenario.ts, c.plant.substeps.max(1));
    let step = ts / substeps as f64;
    k.check_related(step <= limit, "plant.substeps", "scenario.ts", || {
        format!(
            "the RK4 step Ts/substeps = {ts}/{substeps} = {step:.4} s must be ≤ {limit:.4} s (0.05 s keeps the Coriolis coupling stable at the velocity bounds; a tenth of the fastest time constant {time_constant:.2} s keeps it accurate): set plant.substeps ≥ {}",
            (ts / limit).ceil()
        )
    });
}

/// The largest sensor and measurement noise (m, m, rad).
const MEASUREMENT_NOISE: [f64; 3] = [MAX_POSITION_NOISE, MAX_POSITION_NOISE, PI];
/// Why the noise is bounded.
const WHY_NOISE: &str = "1 km in position, π rad in heading (a wrapped heading carries nothing beyond)";
/// Why the model's and the filter's substeps are bounded.
const WHY_SUBSTEPS: &str = "a step of Ts/100 is far below the model's time constants; more only costs compute";
/// Why N is bounded (for `mpc.horizon` and `experiment.horizons`).
const WHY_HORIZON: &str = "the condensed matrices grow as (6N)×(3Nu); N = 200 is ~70 ms per NMPC tick";
/// Why Nu is bounded.
const WHY_CONTROL: &str = "Nu ≤ N; the dense solvers grow with (3Nu)²";

/// Returns the first problem of `c`, if any: the tables in order, each key against its type's
/// range and its bound (see the constants above for each bound and why).
pub fn validate(c: &Config) -> Result<(), Problem> {
    let mut k = Checker(None);
    check_scenario(&mut k, c);
    check_plant(&mut k, c);
    check_disturbance(&mut k, c);
    check_estimator(&mut k, c);
    check_model(&mut k, c);
    check_mpc(&mut k, c);
    check_nmpc(&mut k, c);
    check_rnn(&mut k, c);
    check_qp(&mut k, c);
    check_experiment(&mut k, c);
    k.0.map_or(Ok(()), Err)
}

/// `[scenario]`: timing, start and set-point.
fn check_scenario(k: &mut Checker, c: &Config) {
    let s = &c.scenario;
    k.positive("scenario.ts", &[s.ts]);
    k.check((MIN_TS..=MAX_TS).contains(&s.ts), "scenario.ts", || {
        format!(
            "must be in [{MIN_TS}, {MAX_TS}] s (below 1 ms no realtime tick is kept; the vehicle's time constants are seconds), got {}",
            s.ts
        )
    });
    k.count("scenario.ticks", s.ticks, MAX_TICKS, "23 days at Ts = 0.2 s; ~1 KB of run directory per tick");
    let position = [MAX_POSITION, MAX_POSITION, MAX_HEADING];
    let why_position = "10 km in x and y, 2π in ψ: far beyond a set-point step, where f64 keeps full precision";
    let why_velocity =
        "10 m/s in u and v, π rad/s in r: beyond any AUV, and what the plant's RK4 step integrates stably";
    k.magnitudes("scenario.initial_position", &s.initial_position, &position, why_position);
    k.magnitudes("scenario.initial_velocity", &s.initial_velocity, &MAX_VELOCITY, why_velocity);
    k.magnitudes("scenario.setpoint_position", &s.setpoint_position, &position, why_position);
    k.magnitudes("scenario.setpoint_velocity", &s.setpoint_velocity, &MAX_VELOCITY, why_velocity);
    k.non_negative("scenario.reference_speed", &[s.reference_speed]);
    k.magnitudes("scenario.reference_speed", &[s.reference_speed], &MAX_VELOCITY[..1], why_velocity);
    k.positive("scenario.reference_radius", &[s.reference_radius]);
    k.magnitudes("scenario.reference_radius", &[s.reference_radius], &[MAX_POSITION], why_position);
    if s.reference != ReferenceKind::Setpoint {
        k.check_related(
            s.setpoint_velocity.iter().all(|&v| v == 0.0),
            "scenario.reference",
            "scenario.setpoint_velocity",
            || "a line or circle moves with its own velocity (scenario.reference_speed): set scenario.setpoint_velocity = [0, 0, 0]".into(),
        );
    }
    if s.reference == ReferenceKind::Circle {
        let rate = s.reference_speed / s.reference_radius;
        k.check_related(rate <= MAX_VELOCITY[2], "scenario.reference_radius", "scenario.reference_speed", || {
            format!("the circle's yaw rate speed/radius = {rate} rad/s must be ≤ π rad/s (the velocity bound): enlarge the radius")
        });
    }
}

/// `[plant]`: the vehicle's matrices, limits and integration step.
fn check_plant(k: &mut Checker, c: &Config) {
    let p = &c.plant;
    let mass = Matrix3::from_fn(|r, col| p.mass[r][col]);
    let damping = Matrix3::from_fn(|r, col| p.damping[r][col]);
    let why_inertia = "a 1000-tonne vessel: every product in the dynamics stays far from overflow";
    k.magnitudes("plant.mass", mass.as_slice(), &[MAX_INERTIA], why_inertia);
    k.check((mass - mass.transpose()).amax() == 0.0, "plant.mass", || "must be symmetric".into());
    k.check(positive_definite(&mass), "plant.mass", || "must be positive definite".into());
    k.magnitudes("plant.damping", damping.as_slice(), &[MAX_INERTIA], why_inertia);
    k.check(positive_definite(&damping), "plant.damping", || {
        "its symmetric part must be positive definite (a dissipative vehicle)".into()
    });
    let why_thrust = "a ship's thrust; beyond it the model is no underwater vehicle";
    k.magnitudes("plant.tau_min", &p.tau_min, &[MAX_THRUST], why_thrust);
    k.magnitudes("plant.tau_max", &p.tau_max, &[MAX_THRUST], why_thrust);
    for i in 0..3 {
        k.check_related(p.tau_min[i] < p.tau_max[i], "plant.tau_max", "plant.tau_min", || {
            format!(
                "each limit must exceed plant.tau_min, got min {:?} ≥ max {:?} in channel {i}",
                p.tau_min, p.tau_max
            )
        });
    }
    k.check(p.tau_min.iter().all(|&v| v <= 0.0), "plant.tau_min", || {
        format!("must be ≤ 0 so that zero thrust is admissible, got {:?}", p.tau_min)
    });
    k.check(p.tau_max.iter().all(|&v| v >= 0.0), "plant.tau_max", || {
        format!("must be ≥ 0 so that zero thrust is admissible, got {:?}", p.tau_max)
    });
    k.count("plant.substeps", p.substeps as u64, MAX_PLANT_SUBSTEPS as u64, "~1.3 ms of RK4 per tick");
    for (key, scale) in [("plant.mass_scale", p.mass_scale), ("plant.damping_scale", p.damping_scale)] {
        k.finite(key, &[scale]);
        k.check((PARAMETER_SCALE[0]..=PARAMETER_SCALE[1]).contains(&scale), key, || {
            format!(
                "must be in [0.1, 10] (a vehicle 10× off its model is another vehicle, not a mismatch), got {scale}"
            )
        });
    }
    // Only on a vehicle that passed every check above: the eigenvalues of a non-finite or
    // indefinite system say nothing (and must not be asked of it).
    if k.0.is_none() {
        check_plant_step(k, c, &(mass * p.mass_scale), &(damping * p.damping_scale));
    }
}

/// `[disturbance]` and `[sensor]`: forces and noise.
fn check_disturbance(k: &mut Checker, c: &Config) {
    let d = &c.disturbance;
    let limits = thrust_limits(c);
    let drift_limit = DISTURBANCE_MULTIPLE * limits[0].max(limits[1]);
    let why_force = "10× the actuator limit of the channel: beyond it the thrusters are irrelevant";
    k.non_negative("disturbance.drift_std", &d.drift_std);
    k.magnitudes("disturbance.drift_std", &d.drift_std, &[drift_limit], why_force);
    k.positive("disturbance.drift_time_constant", &[d.drift_time_constant]);
    k.magnitudes("disturbance.drift_initial", &d.drift_initial, &[drift_limit], why_force);
    let stationary = d.drift_start == crate::model::disturbance::DriftStart::Stationary;
    k.check(!stationary || d.drift_initial == [0.0, 0.0], "disturbance.drift_initial", || {
        format!(
            "is b(0) of drift_start = \"initial\" only; with \"stationary\" b(0) is drawn from N(0, σ_b²): \
             leave drift_initial at [0, 0] (got {:?}) or set drift_start = \"initial\"",
            d.drift_initial
        )
    });
    k.non_negative("disturbance.random_force_scale", &d.random_force_scale);
    let force_limits = limits.map(|l| DISTURBANCE_MULTIPLE * l);
    k.magnitudes("disturbance.random_force_scale", &d.random_force_scale, &force_limits, why_force);
    k.non_negative("disturbance.current.speed", &[d.current.speed]);
    k.magnitudes(
        "disturbance.current.speed",
        &[d.current.speed],
        &[MAX_VELOCITY[0]],
        "the velocity bound of the states (m/s): beyond it the vehicle's model is meaningless",
    );
    k.finite("disturbance.current.direction", &[d.current.direction]);

    k.non_negative("sensor.noise_std", &c.sensor.noise_std);
    k.magnitudes("sensor.noise_std", &c.sensor.noise_std, &MEASUREMENT_NOISE, WHY_NOISE);
}

/// `[estimator]`.
fn check_estimator(k: &mut Checker, c: &Config) {
    let e = &c.estimator;
    if let Some(q) = &e.process_noise_std {
        k.non_negative("estimator.process_noise_std", q);
        let bounds = [MAX_POSITION_NOISE, MAX_POSITION_NOISE, PI, MAX_VELOCITY[0], MAX_VELOCITY[1], MAX_VELOCITY[2]];
        k.magnitudes(
            "estimator.process_noise_std",
            q,
            &bounds,
            "1 km, π rad per interval in η; the velocity bounds in ν",
        );
    }
    if let Some(r) = &e.measurement_noise_std {
        k.positive("estimator.measurement_noise_std", r);
        k.magnitudes("estimator.measurement_noise_std", r, &MEASUREMENT_NOISE, WHY_NOISE);
    } else {
        k.check_related(
            c.sensor.noise_std.iter().all(|&v| v > 0.0) || e.filter == super::schema::FilterChoice::Truth,
            "estimator.measurement_noise_std",
            "sensor.noise_std",
            || "the filter's R_c defaults to sensor.noise_std², which must then be > 0; set estimator.measurement_noise_std".into(),
        );
    }
    k.positive("estimator.initial_covariance", &[e.initial_covariance]);
    k.magnitudes("estimator.initial_covariance", &[e.initial_covariance], &[MAX_INITIAL_COVARIANCE], "σ = 1 km");
    k.count("estimator.substeps", e.substeps as u64, MAX_MODEL_SUBSTEPS as u64, WHY_SUBSTEPS);
    let force_limits = thrust_limits(c).map(|l| DISTURBANCE_MULTIPLE * l);
    let why_force = "10× the actuator limit of the channel: beyond it the thrusters are irrelevant";
    let stds = [
        ("estimator.disturbance_noise_std", &e.disturbance_noise_std),
        ("estimator.disturbance_initial_std", &e.disturbance_initial_std),
    ];
    for (key, values) in stds {
        k.non_negative(key, values);
        k.magnitudes(key, values, &force_limits, why_force);
    }
    if e.disturbance == DisturbanceModel::Input {
        k.check(e.filter != FilterChoice::Truth, "estimator.disturbance", || {
            "\"input\" estimates the disturbance with the KF/EKF; estimator.filter = \"truth\" has none: choose a filter or disturbance = \"none\"".into()
        });
        k.check_related(
            c.scenario.setpoint_velocity.iter().all(|&v| v == 0.0),
            "estimator.disturbance",
            "scenario.setpoint_velocity",
            || "the offset-free target (x_s, u_s) is a state at rest at the set-point: set scenario.setpoint_velocity = [0, 0, 0]".into(),
        );
    }
}

/// `[model]`: the controllers' model.
fn check_model(k: &mut Checker, c: &Config) {
    let s = &c.scenario;
    let m = &c.model;
    let why_inertia = "a 1000-tonne vessel: every product in the predictions stays far from overflow";
    k.positive("model.mass", &m.mass);
    k.magnitudes("model.mass", &m.mass, &[MAX_INERTIA], why_inertia);
    k.non_negative("model.damping", &m.damping);
    k.magnitudes("model.damping", &m.damping, &[MAX_INERTIA], why_inertia);
    k.count("model.substeps", m.substeps as u64, MAX_MODEL_SUBSTEPS as u64, WHY_SUBSTEPS);
    if m.structure == super::schema::ModelStructure::Coupled {
        // The coupled model takes plant.mass and plant.damping, whose own checks (symmetric
        // positive definite M, dissipative D) come first; its time constant is the plant's
        // unscaled one.
        let p = &c.plant;
        let mass = Matrix3::from_fn(|r, col| p.mass[r][col]);
        let damping = Matrix3::from_fn(|r, col| p.damping[r][col]);
        if k.0.is_none()
            && positive_definite(&mass)
            && positive_definite(&damping)
            && let Some(t) = plant_time_constant(&mass, &damping)
        {
            k.check_related(s.ts <= t, "scenario.ts", "model.structure", || {
                format!(
                    "must be ≤ {t:.3} s, the coupled model's fastest time constant 1/ρ(M⁻¹D) of plant.mass and plant.damping: the KF's Euler prediction and A_d = I + Ts·A_c are stable only below 2× that, got {}",
                    s.ts
                )
            });
        }
        return;
    }
    if let Some(t) = model_time_constant(&m.mass, &m.damping) {
        k.check_related(s.ts <= t, "scenario.ts", "model.damping", || {
            format!(
                "must be ≤ {t:.3} s, the controllers' model's fastest time constant min m/d: the KF's Euler prediction and A_d = I + Ts·A_c are stable only below 2× that, got {}",
                s.ts
            )
        });
    }
}

/// `[mpc]`: horizons and weights.
fn check_mpc(k: &mut Checker, c: &Config) {
    let h = &c.mpc;
    k.count("mpc.horizon", h.horizon as u64, MAX_HORIZON as u64, WHY_HORIZON);
    k.count("mpc.control_horizon", h.control_horizon as u64, MAX_CONTROL_HORIZON as u64, WHY_CONTROL);
    k.check_related(h.control_horizon <= h.horizon, "mpc.control_horizon", "mpc.horizon", || {
        format!("must be ≤ mpc.horizon = {}, got {}", h.horizon, h.control_horizon)
    });
    let why_weight = "keeps the cost and its Hessian far from f64 overflow; only ratios matter";
    k.non_negative("mpc.state_weight", &h.state_weight);
    k.magnitudes("mpc.state_weight", &h.state_weight, &[MAX_WEIGHT], why_weight);
    if h.terminal_cost == crate::control::TerminalCostKind::Dare {
        k.check_related(h.state_weight[..3].iter().all(|&q| q > 0.0), "mpc.state_weight", "mpc.terminal_cost", || {
            format!(
                "mpc.terminal_cost = \"dare\" needs the weights on x, y and ψ > 0 (an unweighted position or heading is an undetectable integrator: the Riccati equation has no stabilizing solution); set them > 0 or mpc.terminal_cost = \"none\", got {}",
                shown(&h.state_weight)
            )
        });
    }
    k.positive("mpc.input_rate_weight", &h.input_rate_weight);
    k.magnitudes("mpc.input_rate_weight", &h.input_rate_weight, &[MAX_WEIGHT], why_weight);
    let [low, high] = super::schema::RANGE_BOUNDS;
    k.finite("mpc.state_range", &h.state_range);
    k.check(h.state_range.iter().all(|r| (low..=high).contains(r)), "mpc.state_range", || {
        format!(
            "each must be in [{low:e}, {high:e}] (Bryson's weights 1/range² then stay within [1e-12, 1e12]), got {}",
            shown(&h.state_range)
        )
    });
    k.positive("mpc.yaw_rate_max", &[h.yaw_rate_max]);
    // Both weights are used only by soft rows, but are checked always so that switching
    // `mpc.yaw_rate_constraint` never uncovers a bad value.
    k.positive("mpc.yaw_rate_penalty", &[h.yaw_rate_penalty]);
    k.magnitudes("mpc.yaw_rate_penalty", &[h.yaw_rate_penalty], &[MAX_WEIGHT], why_weight);
    k.positive("mpc.yaw_rate_l1_penalty", &[h.yaw_rate_l1_penalty]);
    k.magnitudes("mpc.yaw_rate_l1_penalty", &[h.yaw_rate_l1_penalty], &[MAX_WEIGHT], why_weight);
    k.positive("mpc.brake_time_constant", &[h.brake_time_constant]);
    k.positive("mpc.plan_trust_radius", &[h.plan_trust_radius]);
    k.at_least_one("mpc.failover_after_fallbacks", h.failover_after_fallbacks);
}

/// `[nmpc]`.
fn check_nmpc(k: &mut Checker, c: &Config) {
    let n = &c.nmpc;
    let why_iterations = "the per-tick compute; ~0.6 ms per iteration at N = 200, Nu = 20";
    k.count("nmpc.max_iterations", n.max_iterations as u64, MAX_NMPC_ITERATIONS as u64, why_iterations);
    k.count("nmpc.sqp_max_iterations", n.sqp_max_iterations as u64, MAX_NMPC_ITERATIONS as u64, why_iterations);
    k.positive("nmpc.gradient_tolerance", &[n.gradient_tolerance]);
    k.positive("nmpc.cost_tolerance", &[n.cost_tolerance]);
    k.positive("nmpc.step_tolerance", &[n.step_tolerance]);
    k.finite("nmpc.kkt_tolerance", &[n.kkt_tolerance]);
    k.check((1e-14..=1e-2).contains(&n.kkt_tolerance), "nmpc.kkt_tolerance", || {
        format!(
            "must be in [1e-14, 1e-2] (below 1e-14 rounding cannot certify a point; above 1e-2 \"solved\" says little), got {}",
            n.kkt_tolerance
        )
    });
    k.finite("nmpc.feedback_tolerance", &[n.feedback_tolerance]);
    k.check(n.feedback_tolerance > 0.0 && n.feedback_tolerance <= 1e3, "nmpc.feedback_tolerance", || {
        format!(
            "must be in (0, 1e3] (a relative error of the prepared model's prediction; 1e3 feeds back almost every tick), got {}",
            n.feedback_tolerance
        )
    });
    // Forward-difference Jacobians are off by ~1e-6 relative (step 1e-6·max(1, |U_j|)), and the
    // KKT residual scales gradients by the actuator range: measured on the envelope's loop
    // (seed 2), `sqp` certified 12 of 200 ticks at 1e-8, 72 at 1e-6, 178 at 1e-5 and 199 at
    // 1e-4 — below 1e-4 the vehicle brakes on most ticks for want of a certificate.
    let certifies =
        matches!(n.method, crate::control::nmpc::NmpcMethod::Sqp | crate::control::nmpc::NmpcMethod::SqpAdvancedStep);
    k.check(
        !(certifies && n.jacobian == crate::control::nmpc::JacobianMethod::ForwardDifference && n.kkt_tolerance < 1e-4),
        "nmpc.kkt_tolerance",
        || {
            format!(
                "must be at least 1e-4 with nmpc.jacobian = \"forward_difference\" and nmpc.method = \"{}\" (a differenced Jacobian cannot certify a tighter KKT residual, and an uncertified tick brakes), got {}; or use nmpc.jacobian = \"analytic\"",
                n.method.name(),
                n.kkt_tolerance
            )
        },
    );
    if let crate::config::schema::InitialDamping::Value(tau) = n.initial_damping {
        k.positive("nmpc.initial_damping", &[tau]);
    }
}

/// `[rnn]`.
fn check_rnn(k: &mut Checker, c: &Config) {
    let h = &c.mpc;
    let r = &c.rnn;
    k.positive("rnn.step", &[r.step]);
    k.check(r.step < 1.5, "rnn.step", || {
        format!("must be < 1.5 (beyond, the relaxed network step is no longer guaranteed to converge), got {}", r.step)
    });
    k.positive("rnn.tolerance", &[r.tolerance]);
    let why_steps = "the per-tick compute; ~0.2 ms per step with 800 neurons";
    k.count("rnn.max_iterations", r.max_iterations as u64, MAX_RNN_ITERATIONS as u64, why_steps);
    if let Some(rows) = r.yaw_rate_rows {
        k.check_related(rows <= h.horizon, "rnn.yaw_rate_rows", "mpc.horizon", || {
            format!("must be ≤ mpc.horizon = {}, got {rows}", h.horizon)
        });
    }
    k.check(r.linearization != crate::control::condensed::PredictionModel::Affine, "rnn.linearization", || {
        "must be `planned_trajectory`, `free_trajectory` or `current_point` (the affine model is linear MPC's)".into()
    });
    if let Some(limit) = &r.rate_limit {
        k.positive("rnn.rate_limit", limit);
    }
}

/// `[qp]`: the active-set solver.
fn check_qp(k: &mut Checker, c: &Config) {
    k.positive("qp.tolerance", &[c.qp.tolerance]);
    k.at_least_one("qp.max_iterations", u64::from(c.qp.max_iterations));
}

/// Cells an experiment may have (each is a column of the report's tables).
pub const MAX_CELLS: usize = 64;

/// `[[experiment.cells]]`: names, and every cell's configuration — with each of the
/// experiment's disturbance models — valid in its own right (the message names the cell).
fn check_cells(k: &mut Checker, c: &Config) {
    if let Some(grid) = &c.experiment.grid {
        check_grid(k, c, grid);
    }
    let cells = &super::experiment_cells(c);
    k.check(cells.len() <= MAX_CELLS, "experiment.cells", || format!("at most {MAX_CELLS} cells, got {}", cells.len()));
    for (i, cell) in cells.iter().enumerate() {
        let name_ok = !cell.name.is_empty()
            && cell.name.len() <= 24
            && cell.name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
        k.check(name_ok, "experiment.cells", || {
            format!("cell {}: its name must be 1–24 of a-z, 0-9, - and _, got {:?}", i + 1, cell.name)
        });
        k.check(!cells[..i].iter().any(|other| other.name == cell.name), "experiment.cells", || {
            format!("two cells are named {:?}; each needs its own name", cell.name)
        });
        if k.0.is_some() {
            return;
        }
        let config = match super::overrides::with_cell(c, cell) {
            Ok(config) => config,
            Err(e) => return k.check(false, "experiment.cells", || e.to_string()),
        };
        let models = c.experiment.models_or(config.estimator.disturbance);
        for model in models {
            let mut run = config.clone();
            run.estimator.disturbance = model;
            if let Err(p) = validate(&run) {
                return k.check(false, "experiment.cells", || {
                    format!("cell `{}` with estimator.disturbance = {model}: {}: {}", cell.name, p.key, p.message)
                });
            }
        }
    }
}

/// `[experiment.grid]`: axes that make cells, given instead of `[[experiment.cells]]`.
fn check_grid(k: &mut Checker, c: &Config, grid: &super::GridConfig) {
    k.check(c.experiment.cells.is_empty(), "experiment.grid", || {
        "give the cells either as [[experiment.cells]] or as [experiment.grid], not both".into()
    });
    let axis = |values: &[f64], ok: fn(f64) -> bool| !values.is_empty() && values.iter().all(|&v| ok(v));
    k.check(axis(&grid.setpoint_scale, |v| v.is_finite() && v > 0.0), "experiment.grid.setpoint_scale", || {
        format!("must list at least one finite multiple > 0 of the set-point distance, got {:?}", grid.setpoint_scale)
    });
    k.check(axis(&grid.yaw_rate_max, |v| v > 0.0), "experiment.grid.yaw_rate_max", || {
        format!("must list at least one limit > 0 rad/s (inf: none), got {:?}", grid.yaw_rate_max)
    });
    k.check(axis(&grid.current_speed, |v| v.is_finite() && v >= 0.0), "experiment.grid.current_speed", || {
        format!("must list at least one finite speed ≥ 0 m/s, got {:?}", grid.current_speed)
    });
    k.finite("experiment.grid.current_direction", &[grid.current_direction]);
    for (key, values) in [
        ("experiment.grid.setpoint_scale", &grid.setpoint_scale),
        ("experiment.grid.yaw_rate_max", &grid.yaw_rate_max),
        ("experiment.grid.current_speed", &grid.current_speed),
    ] {
        k.check(values.iter().enumerate().all(|(i, v)| !values[..i].contains(v)), key, || {
            format!("must list each value once, got {values:?}")
        });
        let long = values.iter().find(|&&v| super::grid::short(v).len() > super::grid::MAX_VALUE_NAME);
        k.check(long.is_none(), key, || {
            format!(
                "each value names the cells it makes (`d3-r0p05-c0p2`): it must print in at most {} characters \
                 (e.g. 0.05 or 1e-4), got {}",
                super::grid::MAX_VALUE_NAME,
                long.copied().unwrap_or_default()
            )
        });
    }
}

/// `[experiment]`: the sweep, against the horizons it sweeps.
fn check_experiment(k: &mut Checker, c: &Config) {
    let (h, r) = (&c.mpc, &c.rnn);
    let x = &c.experiment;
    let name_ok = !x.name.is_empty()
        && x.name.len() <= 32
        && x.name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
    k.check(name_ok, "experiment.name", || format!("must be 1–32 of a-z, 0-9, - and _, got {:?}", x.name));
    k.check(!x.schemes.is_empty(), "experiment.schemes", || "must name at least one scheme".into());
    k.check(!x.readings.is_empty(), "experiment.readings", || "must name at least one reading".into());
    k.check(x.readings.iter().enumerate().all(|(i, r)| !x.readings[..i].contains(r)), "experiment.readings", || {
        format!("must name each reading once, got {:?}", x.readings.iter().map(|r| r.name()).collect::<Vec<_>>())
    });
    k.check(x.schemes.iter().enumerate().all(|(i, s)| !x.schemes[..i].contains(s)), "experiment.schemes", || {
        format!("must name each scheme once, got {:?}", x.schemes.iter().map(|s| s.name()).collect::<Vec<_>>())
    });
    k.count("experiment.seeds", x.seeds, MAX_EXPERIMENT_RUNS, "~0.1 s per experiment-1 loop: 5·10⁴ runs are 1.5–4 h");
    k.check(x.first_seed.checked_add(x.seeds).is_some(), "experiment.first_seed", || {
        "first_seed + seeds overflows".into()
    });
    k.check(x.horizons.iter().all(|&n| (1..=MAX_HORIZON).contains(&n)), "experiment.horizons", || {
        format!("each N must be in 1..={MAX_HORIZON} (as mpc.horizon: {WHY_HORIZON}), got {:?}", x.horizons)
    });
    k.check(
        x.control_horizons.iter().all(|&nu| (1..=MAX_CONTROL_HORIZON).contains(&nu)),
        "experiment.control_horizons",
        || {
            format!(
                "each Nu must be in 1..={MAX_CONTROL_HORIZON} (as mpc.control_horizon: {WHY_CONTROL}), got {:?}",
                x.control_horizons
            )
        },
    );
    let envelope = x.report == ReportKind::Envelope;
    let cell_count = x.grid.as_ref().map_or(x.cells.len(), |g| {
        g.setpoint_scale.len().max(1) * g.yaw_rate_max.len().max(1) * g.current_speed.len().max(1)
    });
    let runs = [
        x.readings.len(),
        x.schemes.len(),
        x.horizons.len().max(1),
        x.control_horizons.len().max(1),
        cell_count.max(1),
        x.disturbance_models.len().max(1),
    ]
    .iter()
    .fold(x.seeds as u128, |product, &n| product * n as u128);
    k.check(runs <= u128::from(MAX_EXPERIMENT_RUNS), "experiment.seeds", || {
        format!(
            "readings × schemes × horizons × control_horizons × cells × disturbance_models × seeds = {runs} runs; at most {MAX_EXPERIMENT_RUNS} (~0.1 s each in process, ~0.3 s as processes)"
        )
    });
    k.positive("experiment.success_position", &[x.success_position]);
    k.positive("experiment.success_heading", &[x.success_heading]);
    k.positive("experiment.success_hold", &[x.success_hold]);
    k.check(
        x.disturbance_models.iter().enumerate().all(|(i, d)| !x.disturbance_models[..i].contains(d)),
        "experiment.disturbance_models",
        || {
            format!(
                "must name each model once, got {:?}",
                x.disturbance_models.iter().map(|d| d.name()).collect::<Vec<_>>()
            )
        },
    );
    // Each report aggregates over what it does not sweep: it must sweep nothing it would mix.
    let stress = x.report == ReportKind::Stress;
    let mixed = |what: &str| {
        format!(
            "{what} need report = \"stress\" or \"envelope\" (the {} report would average them together)",
            x.report.name()
        )
    };
    k.check_related(stress || envelope || cell_count == 0, "experiment.cells", "experiment.report", || mixed("cells"));
    k.check_related(envelope || x.grid.is_none() || stress, "experiment.grid", "experiment.report", || {
        mixed("grid cells")
    });
    // The other reports read the pipeline's own latency histograms (latency/*.hlog).
    k.check_related(envelope || x.runner == super::Runner::Pipeline, "experiment.runner", "experiment.report", || {
        format!(
            "in_process needs report = \"envelope\" (the {} report reads the processes' latency histograms)",
            x.report.name()
        )
    });
    k.check_related(
        stress || x.disturbance_models.len() <= 1,
        "experiment.disturbance_models",
        "experiment.report",
        || mixed("several disturbance models"),
    );
    let single = x.readings.len() == 1 && x.horizons.len() <= 1 && x.control_horizons.len() <= 1;
    k.check_related(!stress || single, "experiment.report", "experiment.readings", || {
        "the stress report aggregates per cell, model and scheme: give it one reading and at most one N and one Nu"
            .into()
    });
    check_cells(k, c);
    let smallest_n = x.horizons.iter().copied().min().unwrap_or(h.horizon);
    let largest_nu = x.control_horizons.iter().copied().max().unwrap_or(h.control_horizon);
    if envelope {
        // The envelope skips the pairs with Nu > N (plan::experiment_runs); each Nu needs one N.
        let largest_n = x.horizons.iter().copied().max().unwrap_or(h.horizon);
        k.check_related(largest_nu <= largest_n, "experiment.control_horizons", "experiment.horizons", || {
            format!("every Nu must be ≤ some N; the largest Nu {largest_nu} exceeds the largest N {largest_n}")
        });
    } else {
        k.check_related(largest_nu <= smallest_n, "experiment.control_horizons", "experiment.horizons", || {
            format!("every Nu must be ≤ every N; the largest Nu {largest_nu} exceeds the smallest N {smallest_n}")
        });
    }
    if let Some(rows) = r.yaw_rate_rows {
        k.check_related(rows <= smallest_n, "rnn.yaw_rate_rows", "experiment.horizons", || {
            format!("must be ≤ the smallest swept N = {smallest_n}, got {rows}")
        });
    }
}
