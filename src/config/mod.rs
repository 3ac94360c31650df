//! Typed configuration: the TOML schema ([`schema`]), loading with `--set` overrides and
//! located errors ([`load`]), keys set by name ([`overrides`]: `--set` and experiment cells),
//! value checks ([`validate`]), the weights' tuning ([`tuning`]), and the translation into the
//! library's settings (this module).

pub mod grid;
pub mod load;
pub mod overrides;
pub mod schema;
pub mod tuning;
pub mod validate;

pub use grid::{experiment_cell, experiment_cells, grid_position};
pub use load::{LoadedConfig, MAX_INPUT_BYTES, load, read_input_file};
pub use schema::*;

use crate::control::nmpc::{LmSettings, NmpcMethod, NmpcSettings, SqpSettings};
use crate::control::qp::{ActiveSetSettings, SoftPenalty};
use crate::control::rnn::{NetworkSettings, QpLayout, RnnSettings};
use crate::control::{AnyController, LinearPrediction, MpcSettings, ReferencePath, Scheme, YawRateConstraint};
use crate::estimate::{AugmentedFilter, DisturbanceSettings, Estimator, FilterKind, FilterSettings, KalmanFilter};
use crate::model::state::state_from_parts;
use crate::model::{
    ControlModel, ControlModelParameters, CoupledParameters, DisturbanceParameters, InputLimits, InputVector,
    LinearModel, PlantParameters, StateMatrix, StateVector,
};
use crate::predict::Horizon;
use nalgebra::{Matrix3, Vector3};

/// A configuration that cannot be used. Displays as one line:
/// `<file>:<line>:<column>: <key>: <what is wrong>` (or `--set …` / `(default value)`).
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: cannot read the configuration")]
    Read {
        /// The path as given.
        path: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A syntax error, an unknown key, a wrong type or an invalid value.
    #[error("{location}: {key}: {message}")]
    Invalid {
        /// `file:line:column`, `--set key=value`, or `file (default value)`.
        location: String,
        /// The dotted key.
        key: String,
        /// What is wrong.
        message: String,
    },
}

impl Config {
    /// x(0) = (η₀, ν₀).
    pub fn initial_state(&self) -> StateVector {
        state_from_parts(self.scenario.initial_position, self.scenario.initial_velocity)
    }

    /// The set-point x_ref = (η_d, ν_d); for a moving reference (`scenario.reference` = line or
    /// circle) its state at t = 0, with the reference's own velocity.
    pub fn reference(&self) -> StateVector {
        let s = &self.scenario;
        let velocity = match s.reference {
            ReferenceKind::Setpoint => s.setpoint_velocity,
            ReferenceKind::Line => [s.reference_speed, 0.0, 0.0],
            ReferenceKind::Circle => [s.reference_speed, 0.0, s.reference_speed / s.reference_radius],
        };
        state_from_parts(s.setpoint_position, velocity)
    }

    /// The reference as a function of the tick.
    pub fn reference_path(&self) -> ReferencePath {
        ReferencePath::new(self.reference(), self.scenario.reference != ReferenceKind::Setpoint, self.scenario.ts)
    }

    /// Actuator limits.
    pub fn input_limits(&self) -> InputLimits {
        InputLimits { lower: InputVector::from(self.plant.tau_min), upper: InputVector::from(self.plant.tau_max) }
    }

    /// The simulated vehicle's parameters: `plant.mass` and `plant.damping` scaled by
    /// `plant.mass_scale` and `plant.damping_scale` (exact at the default 1).
    pub fn plant_parameters(&self) -> PlantParameters {
        let p = &self.plant;
        PlantParameters {
            mass: Matrix3::from_fn(|r, c| p.mass[r][c] * p.mass_scale),
            damping: Matrix3::from_fn(|r, c| p.damping[r][c] * p.damping_scale),
            limits: self.input_limits(),
            substeps: p.substeps,
            current: nalgebra::Vector2::from(self.disturbance.current.velocity()),
        }
    }

    /// The disturbance model's parameters.
    pub fn disturbance_parameters(&self) -> DisturbanceParameters {
        let d = &self.disturbance;
        DisturbanceParameters {
            drift_std: d.drift_std,
            drift_time_constant: d.drift_time_constant,
            drift_initial: d.drift_initial,
            drift_start: d.drift_start,
            random_force_scale: d.random_force_scale,
        }
    }

    /// The controllers' model (`model.structure`): the diagonal one from `model.mass` and
    /// `model.damping`, or the coupled one from `plant.mass` and `plant.damping` as written
    /// (unscaled by `plant.mass_scale`/`damping_scale`).
    pub fn control_model(&self) -> ControlModel {
        match self.model.structure {
            ModelStructure::Diagonal => {
                ControlModel::new(ControlModelParameters { mass: self.model.mass, damping: self.model.damping })
            }
            ModelStructure::Coupled => {
                let p = &self.plant;
                let parameters = CoupledParameters {
                    mass: Matrix3::from_fn(|r, c| p.mass[r][c]),
                    damping: Matrix3::from_fn(|r, c| p.damping[r][c]),
                };
                #[expect(clippy::expect_used, reason = "a validated configuration's plant.mass and plant.damping are")]
                ControlModel::coupled(parameters)
                    .expect("validated: plant.mass symmetric positive definite, plant.damping's symmetric part too")
            }
        }
    }

    /// Settings shared by the three MPC schemes.
    pub fn mpc_settings(&self) -> MpcSettings {
        MpcSettings {
            horizon: Horizon { prediction: self.mpc.horizon, control: self.mpc.control_horizon },
            ts: self.scenario.ts,
            state_weight: self.mpc.state_weight,
            input_rate_weight: self.mpc.input_rate_weight,
            limits: self.input_limits(),
            yaw_rate_max: self.mpc.yaw_rate_max,
            yaw_rate: self.yaw_rate_constraint(),
            yaw_rate_bias: self.mpc.yaw_rate_bias_correction,
            brake_time_constant: self.mpc.brake_time_constant,
            plan_trust_radius: self.mpc.plan_trust_radius,
            discretization: self.model.discretization,
            substeps: self.model.substeps,
            moving_reference: self.scenario.reference != ReferenceKind::Setpoint,
            prestabilize: self.prediction() == Prediction::Prestabilized,
            terminal_cost: self.mpc.terminal_cost,
        }
    }

    /// The prediction this configuration runs: `mpc.prestabilize` resolved at `mpc.horizon`.
    pub fn prediction(&self) -> Prediction {
        self.mpc.prestabilize.resolve(self.mpc.horizon)
    }

    /// The yaw-rate limit's formulation.
    pub fn yaw_rate_constraint(&self) -> YawRateConstraint {
        YawRateConstraint {
            weights: SoftPenalty { l1: self.mpc.yaw_rate_l1_penalty, quadratic: self.mpc.yaw_rate_penalty },
            hard: self.mpc.yaw_rate_constraint == YawRateKind::Hard,
        }
    }

    /// The `fixed` linear model: the controller model at `lmpc.operating_point` with zero
    /// input, discretized as `model.discretization`.
    pub fn linear_model(&self) -> LinearModel {
        let state = match self.lmpc.operating_point {
            OperatingPoint::Initial => self.initial_state(),
            OperatingPoint::Setpoint => self.reference(),
        };
        LinearModel::at(&self.control_model(), state, InputVector::zeros(), self.scenario.ts, self.model.discretization)
    }

    /// What linear MPC predicts with (`lmpc.model`).
    pub fn linear_prediction(&self) -> LinearPrediction {
        match self.lmpc.model {
            LinearModelChoice::Successive => LinearPrediction::Successive,
            LinearModelChoice::Fixed => LinearPrediction::Fixed(self.linear_model()),
        }
    }

    /// NMPC settings.
    pub fn nmpc_settings(&self) -> NmpcSettings {
        let n = &self.nmpc;
        NmpcSettings {
            method: n.method,
            sqp: SqpSettings {
                max_iterations: n.sqp_max_iterations,
                kkt_tolerance: n.kkt_tolerance,
                hessian: n.hessian,
                feedback_tolerance: n.feedback_tolerance,
                ..SqpSettings::default()
            },
            lm: LmSettings {
                max_iterations: n.max_iterations,
                gradient_tolerance: n.gradient_tolerance,
                cost_tolerance: n.cost_tolerance,
                step_tolerance: n.step_tolerance,
                initial_damping: n.initial_damping.value(self.prediction() == Prediction::Prestabilized),
            },
            jacobian: n.jacobian,
            warm_start: n.warm_start,
        }
    }

    /// MPC-RNN and MPC-QP settings.
    pub fn rnn_settings(&self) -> RnnSettings {
        let r = &self.rnn;
        RnnSettings {
            network: NetworkSettings {
                step: r.step,
                tolerance: r.tolerance,
                max_iterations: r.max_iterations,
                time_budget_ns: None,
            },
            layout: QpLayout {
                amplitude_rows: r.amplitude_rows,
                rate_limit: r.rate_limit,
                yaw_rate_rows: r.yaw_rate_rows.unwrap_or(self.mpc.horizon),
                yaw_rate: self.yaw_rate_constraint(),
            },
            active_set: ActiveSetSettings {
                tolerance: self.qp.tolerance,
                max_iterations: self.qp.max_iterations,
                warm_start: self.qp.warm_start,
                cold_retry: self.qp.cold_retry,
            },
            warm_start: r.warm_start,
            prediction: r.linearization,
        }
    }

    /// This configuration under `reading`: the chapter's readings set `lmpc.model`,
    /// `rnn.linearization`, `estimator.profile`, `mpc.prestabilize` (`auto`, the chapter's
    /// rule), `mpc.terminal_cost` (`none`), `model.structure` (`diagonal`), `nmpc.method`
    /// (`lm`) and `estimator.disturbance` (`none`; an experiment's `disturbance_models` still
    /// apply), and run the chapter's weights Q = 1e4·I, R = I (`mpc.tuning = "chapter"`) whatever
    /// the file tunes for its own reading — so that an experiment can set our reading's weights
    /// (the envelope does) and still compare them with the chapter's; `ours` changes nothing.
    pub fn for_reading(&self, reading: Reading) -> Config {
        let mut c = self.clone();
        let profile = match reading {
            Reading::Ours => return c,
            Reading::Chapter => crate::estimate::NoiseProfile::Seed,
            Reading::ChapterTuned => crate::estimate::NoiseProfile::Tuned,
        };
        c.lmpc.model = LinearModelChoice::Fixed;
        c.nmpc.method = NmpcMethod::Lm;
        c.rnn.linearization = crate::control::condensed::PredictionModel::CurrentPoint;
        c.estimator.profile = profile;
        c.mpc.prestabilize = Prestabilize::Auto;
        // The chapter's weights (Q = 1e4·I, R = I), whatever the file tunes for its own reading.
        let chapter = MpcConfig::default();
        c.mpc.tuning = Tuning::Chapter;
        (c.mpc.state_weight, c.mpc.input_rate_weight) = (chapter.state_weight, chapter.input_rate_weight);
        c.mpc.terminal_cost = crate::control::TerminalCostKind::None;
        c.model.structure = ModelStructure::Diagonal;
        c.estimator.disturbance = DisturbanceModel::None;
        // Added after the chapter readings' runs were recorded; without it they stay bit for bit.
        c.qp.cold_retry = false;
        c
    }

    /// The controller of `scheme`.
    pub fn controller(&self, scheme: Scheme) -> AnyController {
        AnyController::new(
            scheme,
            self.mpc_settings(),
            self.linear_prediction(),
            self.nmpc_settings(),
            self.rnn_settings(),
            self.control_model(),
        )
    }

    /// The estimator feeding `scheme`: the configured filter, or the chapter's pairing (`auto`:
    /// the KF for linear MPC, the EKF otherwise).
    pub fn filter_choice(&self, scheme: Scheme) -> Filter {
        match (self.estimator.filter, scheme) {
            (FilterChoice::Auto, Scheme::Lmpc) => Filter::Kf,
            (FilterChoice::Auto, _) => Filter::Ekf,
            (FilterChoice::Kf, _) => Filter::Kf,
            (FilterChoice::Ekf, _) => Filter::Ekf,
            (FilterChoice::Truth, _) => Filter::Truth,
        }
    }

    /// This configuration with `auto` resolved for `scheme` (what a run writes and runs).
    pub fn resolved_for(&self, scheme: Scheme) -> Config {
        let mut resolved = self.clone();
        resolved.estimator.filter = self.filter_choice(scheme).into();
        resolved
    }

    /// Filter settings for a KF or EKF.
    pub fn filter_settings(&self, kind: FilterKind) -> FilterSettings {
        let e = &self.estimator;
        let q = e.process_noise_std.unwrap_or_else(|| e.profile.process_noise_std());
        let r = e.measurement_noise_std.unwrap_or(self.sensor.noise_std);
        FilterSettings {
            kind,
            process_noise: StateMatrix::from_diagonal(&StateVector::from(q.map(|s| s * s))),
            measurement_noise: Matrix3::from_diagonal(&Vector3::from(r.map(|s| s * s))),
            initial_covariance: StateMatrix::identity() * e.initial_covariance,
            jacobian: e.jacobian,
            ts: self.scenario.ts,
            substeps: e.substeps,
        }
    }

    /// Q_d and P_d(0|−1) of the augmented filter.
    pub fn disturbance_settings(&self) -> DisturbanceSettings {
        let e = &self.estimator;
        let diagonal = |std: &[f64; 3]| Matrix3::from_diagonal(&Vector3::from(std.map(|s| s * s)));
        DisturbanceSettings {
            process_noise: diagonal(&e.disturbance_noise_std),
            initial_covariance: diagonal(&e.disturbance_initial_std),
        }
    }

    /// The estimator `filter`.
    /// The KF filters with linear MPC's model: the linear model of [`Self::linear_model`] if
    /// `lmpc.model = "fixed"`, else the relinearized one.
    /// With `estimator.disturbance = "input"`, the same filter augmented with the input
    /// disturbance ([`AugmentedFilter`]).
    pub fn estimator(&self, filter: Filter) -> Estimator {
        let kind = match filter {
            Filter::Truth => return Estimator::Truth,
            Filter::Kf => FilterKind::Kf,
            Filter::Ekf => FilterKind::Ekf,
        };
        let (model, settings, initial) = (self.control_model(), self.filter_settings(kind), self.initial_state());
        if self.estimator.disturbance == DisturbanceModel::Input {
            let linear = match (kind, self.linear_prediction()) {
                (FilterKind::Kf, LinearPrediction::Fixed(linear)) => Some(linear),
                _ => None,
            };
            return Estimator::Augmented(AugmentedFilter::new(
                model,
                settings,
                self.disturbance_settings(),
                linear,
                initial,
            ));
        }
        Estimator::Filter(match (kind, self.linear_prediction()) {
            (FilterKind::Kf, LinearPrediction::Fixed(linear)) => {
                KalmanFilter::on_linear_model(model, settings, linear, initial)
            }
            _ => KalmanFilter::new(model, settings, initial),
        })
    }
}
