//! Checks on values that the types alone cannot express.

use super::schema::Config;
use nalgebra::Matrix3;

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

/// Returns the first problem of `c`, if any.
pub fn validate(c: &Config) -> Result<(), Problem> {
    let mut k = Checker(None);
    let s = &c.scenario;
    k.positive("scenario.ts", &[s.ts]);
    k.at_least_one("scenario.ticks", s.ticks);
    k.finite("scenario.initial_position", &s.initial_position);
    k.finite("scenario.initial_velocity", &s.initial_velocity);
    k.finite("scenario.setpoint_position", &s.setpoint_position);
    k.finite("scenario.setpoint_velocity", &s.setpoint_velocity);

    let p = &c.plant;
    let mass = Matrix3::from_fn(|r, col| p.mass[r][col]);
    let damping = Matrix3::from_fn(|r, col| p.damping[r][col]);
    k.finite("plant.mass", mass.as_slice());
    k.check((mass - mass.transpose()).amax() == 0.0, "plant.mass", || "must be symmetric".into());
    k.check(positive_definite(&mass), "plant.mass", || "must be positive definite".into());
    k.finite("plant.damping", damping.as_slice());
    k.check(positive_definite(&damping), "plant.damping", || {
        "its symmetric part must be positive definite (a dissipative vehicle)".into()
    });
    k.finite("plant.tau_min", &p.tau_min);
    k.finite("plant.tau_max", &p.tau_max);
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
    k.at_least_one("plant.substeps", p.substeps as u64);

    let d = &c.disturbance;
    k.non_negative("disturbance.drift_std", &d.drift_std);
    k.positive("disturbance.drift_time_constant", &[d.drift_time_constant]);
    k.finite("disturbance.drift_initial", &d.drift_initial);
    k.non_negative("disturbance.random_force_scale", &d.random_force_scale);

    k.non_negative("sensor.noise_std", &c.sensor.noise_std);

    let e = &c.estimator;
    if let Some(q) = &e.process_noise_std {
        k.non_negative("estimator.process_noise_std", q);
    }
    if let Some(r) = &e.measurement_noise_std {
        k.positive("estimator.measurement_noise_std", r);
    } else {
        k.check_related(
            c.sensor.noise_std.iter().all(|&v| v > 0.0) || e.filter == super::schema::FilterChoice::Truth,
            "estimator.measurement_noise_std",
            "sensor.noise_std",
            || "the filter's R_c defaults to sensor.noise_std², which must then be > 0; set estimator.measurement_noise_std".into(),
        );
    }
    k.positive("estimator.initial_covariance", &[e.initial_covariance]);
    k.at_least_one("estimator.substeps", e.substeps as u64);

    let m = &c.model;
    k.positive("model.mass", &m.mass);
    k.non_negative("model.damping", &m.damping);
    k.at_least_one("model.substeps", m.substeps as u64);

    let h = &c.mpc;
    k.at_least_one("mpc.horizon", h.horizon as u64);
    k.at_least_one("mpc.control_horizon", h.control_horizon as u64);
    k.check_related(h.control_horizon <= h.horizon, "mpc.control_horizon", "mpc.horizon", || {
        format!("must be ≤ mpc.horizon = {}, got {}", h.horizon, h.control_horizon)
    });
    k.non_negative("mpc.state_weight", &h.state_weight);
    k.positive("mpc.input_rate_weight", &h.input_rate_weight);
    k.positive("mpc.yaw_rate_max", &[h.yaw_rate_max]);
    // Both weights are used only by soft rows, but are checked always so that switching
    // `mpc.yaw_rate_constraint` never uncovers a bad value.
    k.positive("mpc.yaw_rate_penalty", &[h.yaw_rate_penalty]);
    k.positive("mpc.yaw_rate_l1_penalty", &[h.yaw_rate_l1_penalty]);
    k.positive("mpc.brake_time_constant", &[h.brake_time_constant]);
    k.at_least_one("mpc.failover_after_fallbacks", h.failover_after_fallbacks);

    let n = &c.nmpc;
    k.at_least_one("nmpc.max_iterations", n.max_iterations as u64);
    k.positive("nmpc.gradient_tolerance", &[n.gradient_tolerance]);
    k.positive("nmpc.cost_tolerance", &[n.cost_tolerance]);
    k.positive("nmpc.step_tolerance", &[n.step_tolerance]);
    k.positive("nmpc.initial_damping", &[n.initial_damping]);

    let r = &c.rnn;
    k.positive("rnn.step", &[r.step]);
    k.check(r.step < 1.5, "rnn.step", || {
        format!("must be < 1.5 (beyond, the relaxed network step is no longer guaranteed to converge), got {}", r.step)
    });
    k.positive("rnn.tolerance", &[r.tolerance]);
    k.at_least_one("rnn.max_iterations", r.max_iterations as u64);
    if let Some(rows) = r.yaw_rate_rows {
        k.check_related(rows <= h.horizon, "rnn.yaw_rate_rows", "mpc.horizon", || {
            format!("must be ≤ mpc.horizon = {}, got {rows}", h.horizon)
        });
    }
    k.check(r.linearization != crate::control::condensed::PredictionModel::Affine, "rnn.linearization", || {
        "must be `free_trajectory` or `current_point` (the affine model is linear MPC's)".into()
    });
    if let Some(limit) = &r.rate_limit {
        k.positive("rnn.rate_limit", limit);
    }
    k.positive("qp.tolerance", &[c.qp.tolerance]);
    k.at_least_one("qp.max_iterations", u64::from(c.qp.max_iterations));
    let x = &c.experiment;
    let name_ok = !x.name.is_empty()
        && x.name.len() <= 32
        && x.name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
    k.check(name_ok, "experiment.name", || format!("must be 1–32 of a-z, 0-9, - and _, got {:?}", x.name));
    k.check(!x.schemes.is_empty(), "experiment.schemes", || "must name at least one scheme".into());
    k.at_least_one("experiment.seeds", x.seeds);
    k.check(x.first_seed.checked_add(x.seeds).is_some(), "experiment.first_seed", || {
        "first_seed + seeds overflows".into()
    });
    k.check(x.horizons.iter().all(|&n| n >= 1), "experiment.horizons", || {
        format!("each N must be ≥ 1, got {:?}", x.horizons)
    });
    k.check(x.control_horizons.iter().all(|&nu| nu >= 1), "experiment.control_horizons", || {
        format!("each Nu must be ≥ 1, got {:?}", x.control_horizons)
    });
    let smallest_n = x.horizons.iter().copied().min().unwrap_or(h.horizon);
    let largest_nu = x.control_horizons.iter().copied().max().unwrap_or(h.control_horizon);
    k.check_related(largest_nu <= smallest_n, "experiment.control_horizons", "experiment.horizons", || {
        format!("every Nu must be ≤ every N; the largest Nu {largest_nu} exceeds the smallest N {smallest_n}")
    });
    if let Some(rows) = r.yaw_rate_rows {
        k.check_related(rows <= smallest_n, "rnn.yaw_rate_rows", "experiment.horizons", || {
            format!("must be ≤ the smallest swept N = {smallest_n}, got {rows}")
        });
    }
    k.0.map_or(Ok(()), Err)
}
