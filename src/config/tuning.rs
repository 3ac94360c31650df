//! `mpc.tuning`: the weights Q and R of J = Σ‖x − x_ref‖²_Q + Σ‖Δu‖²_R, resolved once when a
//! configuration is loaded ([`super::load`]) or a cell is applied
//! ([`super::overrides::with_cell`]), so that every file a run writes (config.toml, plan.toml)
//! holds the Q and R it ran with and reading that file back gives the same run.
//!
//! **Bryson's rule** (A. E. Bryson & Y.-C. Ho, *Applied Optimal Control*, 1975, §5.4; G. F.
//! Franklin, J. D. Powell & A. Emami-Naeini, *Feedback Control of Dynamic Systems*): scale each
//! weight by the square of the largest acceptable value of its variable,
//! Q_ii = 1/x_i,max², R_jj = 1/u_j,max², so that every term of the cost is 1 when its variable
//! is at its acceptable extreme. x_max is `mpc.state_range`. Our cost weighs the input
//! *change* Δu (the chapter's eq. 2.34), so R's range is that of Δu: the largest change the
//! actuators allow in one tick from rest, Δu_j,max = max(|tau_min_j|, |tau_max_j|) (400 N,
//! 400 N, 100 N·m by default, giving R = diag(6.25e-6, 6.25e-6, 1e-4)).

use super::schema::{Config, RANGE_BOUNDS, Tuning};

/// Why `mpc.tuning` cannot resolve: the key to blame (`mpc.tuning` is the related one) and what
/// to do.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// Dotted key.
    pub key: String,
    /// What is wrong and how to fix it.
    pub message: String,
    /// `mpc.tuning`.
    pub related: Option<String>,
}

/// Two weights are the same when within this relative difference: a resolved file holds them
/// in shortest round-trip form (exact), a hand-written one perhaps as `25.0` for
/// 24.999999999999996.
const SAME_WEIGHT: f64 = 1e-12;

/// Which weights the user wrote (in the file, a `--set`, or a cell), as opposed to defaults.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Explicit {
    /// `mpc.state_weight` was given.
    pub state_weight: bool,
    /// `mpc.input_rate_weight` was given.
    pub input_rate_weight: bool,
}

/// Δu_j,max = max(|tau_min_j|, |tau_max_j|) per channel (N, N, N·m).
pub fn input_range(config: &Config) -> [f64; 3] {
    std::array::from_fn(|j| config.plant.tau_min[j].abs().max(config.plant.tau_max[j].abs()))
}

/// Bryson's Q = diag(1/state_range²) and R = diag(1/Δu_max²) of `config`.
pub fn bryson_weights(config: &Config) -> ([f64; 6], [f64; 3]) {
    let inverse_square = |r: f64| 1.0 / (r * r);
    (config.mpc.state_range.map(inverse_square), input_range(config).map(inverse_square))
}

fn same(a: &[f64], b: &[f64]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= SAME_WEIGHT * x.abs().max(y.abs()))
}

/// Resolves `mpc.tuning` in a validated `config`: `chapter` leaves the weights; `bryson` sets
/// `mpc.state_weight` and `mpc.input_rate_weight` to Bryson's. A weight the user wrote
/// (`explicit`) that differs from Bryson's is refused, naming the key, both values and the fix.
pub fn resolve_tuning(config: &mut Config, explicit: Explicit) -> Result<(), Problem> {
    if config.mpc.tuning == Tuning::Chapter {
        return Ok(());
    }
    let [low, high] = RANGE_BOUNDS;
    if !config.mpc.state_range.iter().all(|r| (low..=high).contains(r)) {
        return Err(Problem {
            key: "mpc.state_range".into(),
            message: format!("each must be in [{low:e}, {high:e}], got {:?}", config.mpc.state_range),
            related: Some("mpc.tuning".into()),
        });
    }
    let range = input_range(config);
    if let Some(j) = range.iter().position(|r| !(low..=high).contains(r)) {
        return Err(Problem {
            key: "plant.tau_max".into(),
            message: format!(
                "mpc.tuning = \"bryson\" takes R from the actuator range max(|tau_min|, |tau_max|) = {range:?}, \
                 each of which must be in [{low:e}, {high:e}] (channel {j} is not); set mpc.tuning = \"chapter\" \
                 and mpc.input_rate_weight instead"
            ),
            related: Some("mpc.tuning".into()),
        });
    }
    let (q, r) = bryson_weights(config);
    let conflict = |key: &str, given: &[f64], computed: &[f64], from: &str| Problem {
        key: key.to_owned(),
        message: format!(
            "is {given:?}, but mpc.tuning = \"bryson\" computes it from {from}: {computed:?}; remove {key} \
             (Bryson's rule sets it) or set mpc.tuning = \"chapter\" to use your own weights"
        ),
        related: Some("mpc.tuning".into()),
    };
    if explicit.state_weight && !same(&config.mpc.state_weight, &q) {
        return Err(conflict("mpc.state_weight", &config.mpc.state_weight, &q, "1/mpc.state_range²"));
    }
    if explicit.input_rate_weight && !same(&config.mpc.input_rate_weight, &r) {
        return Err(conflict(
            "mpc.input_rate_weight",
            &config.mpc.input_rate_weight,
            &r,
            "1/max(|plant.tau_min|, |plant.tau_max|)²",
        ));
    }
    config.mpc.state_weight = q;
    config.mpc.input_rate_weight = r;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn bryson_weights_are_the_inverse_squared_ranges() {
        let mut c = Config::default();
        c.mpc.tuning = Tuning::Bryson;
        resolve_tuning(&mut c, Explicit::default()).unwrap();
        // By hand: 1/0.2² = 25, 1/0.1² = 100, 1/0.5² = 4, 1/(π/6)² = 36/π² = 3.6476; 1/400² =
        // 6.25e-6, 1/100² = 1e-4.
        let q = [25.0, 25.0, 100.0, 4.0, 4.0, 36.0 / (PI * PI)];
        assert!(same(&c.mpc.state_weight, &q), "{:?}", c.mpc.state_weight);
        assert!(same(&c.mpc.input_rate_weight, &[6.25e-6, 6.25e-6, 1e-4]), "{:?}", c.mpc.input_rate_weight);
        // The asymmetric range takes the larger bound.
        c.plant.tau_min = [-50.0, -400.0, -100.0];
        c.plant.tau_max = [20.0, 400.0, 100.0];
        resolve_tuning(&mut c, Explicit::default()).unwrap();
        assert_eq!(c.mpc.input_rate_weight[0], 1.0 / 2500.0);
    }

    #[test]
    fn chapter_tuning_leaves_the_weights_and_bryson_refuses_other_explicit_ones() {
        let mut c = Config::default();
        c.mpc.state_weight = [1.0; 6];
        resolve_tuning(&mut c, Explicit { state_weight: true, input_rate_weight: true }).unwrap();
        assert_eq!(c.mpc.state_weight, [1.0; 6]);
        c.mpc.tuning = Tuning::Bryson;
        let p = resolve_tuning(&mut c, Explicit { state_weight: true, input_rate_weight: false }).unwrap_err();
        assert_eq!(p.key, "mpc.state_weight");
        assert!(p.message.contains("remove mpc.state_weight"), "{}", p.message);
        // The computed values themselves (what a resolved file holds) are accepted.
        let mut resolved = c.clone();
        resolve_tuning(&mut resolved, Explicit::default()).unwrap();
        let mut again = resolved.clone();
        resolve_tuning(&mut again, Explicit { state_weight: true, input_rate_weight: true }).unwrap();
        assert_eq!(again, resolved);
    }
}
