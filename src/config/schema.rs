//! The configuration schema. Every table rejects unknown keys and every key has a default:
//! the defaults are the chapter's experiment-1 scenario (§3.4.1), also written out in
//! `config/exp1.toml`. Units are SI; positions are in the earth frame, velocities and forces
//! in the body frame, angles in rad.

use crate::control::nmpc::JacobianMethod;
use crate::control::rnn::AmplitudeRows;
use crate::estimate::{NoiseProfile, TransitionJacobian};
pub use crate::model::control_model::ModelStructure;
use crate::model::discretize::Discretization;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// The whole configuration of a closed loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Timing, start and set-point.
    pub scenario: ScenarioConfig,
    /// The simulated vehicle.
    pub plant: PlantConfig,
    /// Ocean-current drift and random force.
    pub disturbance: DisturbanceConfig,
    /// The position/heading sensor.
    pub sensor: SensorConfig,
    /// The state estimator.
    pub estimator: EstimatorConfig,
    /// The controllers' internal model.
    pub model: ModelConfig,
    /// Horizons and weights shared by the three controllers.
    pub mpc: MpcConfig,
    /// Linear MPC's model (and its KF's).
    pub lmpc: LmpcConfig,
    /// Levenberg–Marquardt NMPC.
    pub nmpc: NmpcConfig,
    /// MPC-RNN.
    pub rnn: RnnConfig,
    /// The dual active-set QP solver (MPC-QP, and MPC-RNN's first fallback).
    pub qp: QpConfig,
    /// What `auvctl exp` runs (ignored by `auvctl sim` and `auvctl run`).
    pub experiment: ExperimentConfig,
}

/// `[scenario]`: timing, initial state and set-point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Sampling interval Ts (s), in [0.001, 60] and ≤ the controllers' model's fastest m/d
    /// (4.83 s by default; see [`crate::config::validate::MAX_TS`]).
    pub ts: f64,
    /// Closed-loop ticks K (K·Ts is the simulated time), 1 ≤ K ≤ 10⁷
    /// ([`crate::config::validate::MAX_TICKS`]).
    pub ticks: u64,
    /// η₀ = (x m, y m, ψ rad), |x|, |y| ≤ 10 km, |ψ| ≤ 2π. The chapter prints "15π"; it
    /// means π/15.
    pub initial_position: [f64; 3],
    /// ν₀ = (u m/s, v m/s, r rad/s), |u|, |v| ≤ 10 m/s, |r| ≤ π rad/s.
    pub initial_velocity: [f64; 3],
    /// η_d = (x m, y m, ψ rad), the set-point; bounded as η₀.
    pub setpoint_position: [f64; 3],
    /// ν_d = (u m/s, v m/s, r rad/s) at the set-point; bounded as ν₀.
    pub setpoint_velocity: [f64; 3],
    /// `setpoint` | `line` | `circle`: a line starts at the set-point pose and runs along its
    /// heading at `reference_speed`; a circle starts there tangentially, turning to starboard
    /// (r > 0: clockwise seen from above in NED), of
    /// radius `reference_radius` (both need `setpoint_velocity` = 0; the reference's velocity
    /// is (speed, 0, 0) or (speed, 0, speed/radius)).
    pub reference: ReferenceKind,
    /// The moving reference's speed (m/s), in [0, 10].
    pub reference_speed: f64,
    /// The circle's radius (m), in (0, 10 km], with speed/radius ≤ π rad/s.
    pub reference_radius: f64,
}

/// What the vehicle tracks (`scenario.reference`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceKind {
    /// The set-point (η_d, ν_d), held (the chapter's).
    #[default]
    Setpoint,
    /// A straight line at constant speed.
    Line,
    /// A circle at constant speed.
    Circle,
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self {
            ts: 0.2,
            ticks: 100,
            initial_position: [0.0, 0.0, PI / 15.0],
            initial_velocity: [0.0; 3],
            setpoint_position: [2.4, 2.0, PI / 4.0],
            setpoint_velocity: [0.0; 3],
            reference: ReferenceKind::Setpoint,
            reference_speed: 0.5,
            reference_radius: 5.0,
        }
    }
}

/// `[plant]`: the simulated vehicle, M ν̇ + C(ν)ν + Dν = sat(τ) + τ_d + w.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantConfig {
    /// M = M_RB + M_A, rows (kg, kg·m, kg·m²); symmetric positive definite. C(ν) is built from it.
    pub mass: [[f64; 3]; 3],
    /// Linear damping D, rows; its symmetric part must be positive definite.
    pub damping: [[f64; 3]; 3],
    /// Lower actuator limits (N, N, N·m), each < the upper limit and in [−10⁶, 0].
    pub tau_min: [f64; 3],
    /// Upper actuator limits (N, N, N·m), each in [0, 10⁶].
    pub tau_max: [f64; 3],
    /// RK4 substeps per interval, 1 ≤ n ≤ 10⁴, with the step Ts/n ≤ 0.05 s and ≤ a tenth of
    /// the fastest time constant 1/ρ(M⁻¹D) ([`crate::config::validate::MAX_PLANT_STEP`]).
    pub substeps: usize,
    /// The simulated vehicle's M is `mass_scale`·`mass` (the controllers' model keeps
    /// `model.mass`): a mismatch knob for robustness studies, in [0.1, 10]
    /// ([`crate::config::validate::PARAMETER_SCALE`]); 1 is the chapter's vehicle.
    pub mass_scale: f64,
    /// The simulated vehicle's D is `damping_scale`·`damping`, bounded as `mass_scale`.
    pub damping_scale: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            mass: [[25.8, 0.0, 0.0], [0.0, 33.8, 1.0115], [0.0, 1.0115, 2.76]],
            damping: [[2.0, 0.0, 0.0], [0.0, 7.0, 0.1], [0.0, 0.1, 0.5]],
            tau_min: [-400.0, -400.0, -100.0],
            tau_max: [400.0, 400.0, 100.0],
            substeps: 10,
            mass_scale: 1.0,
            damping_scale: 1.0,
        }
    }
}

/// `[disturbance]`: drift force b (earth frame, Gauss–Markov) and random force w (body frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// Stationary standard deviation σ_b of the X/Y drift force (N), ≥ 0 and ≤ 10× the larger
    /// X/Y actuator limit; 0 freezes b at b(0).
    pub drift_std: [f64; 2],
    /// Correlation time T_b of the drift (s), > 0.
    pub drift_time_constant: f64,
    /// b(0), the drift force at t = 0 (N, earth frame), bounded as σ_b; with `drift_start =
    /// "initial"` only.
    pub drift_initial: [f64; 2],
    /// `initial` (b(0) = `drift_initial`, the chapter's) or `stationary` (b(0) ~ N(0, σ_b²):
    /// the drift is stationary from t = 0).
    pub drift_start: crate::model::disturbance::DriftStart,
    /// σ_w of the random force w = σ_w ⊙ U(0,1)³ (N, N, N·m), ≥ 0 and ≤ 10× the channel's
    /// actuator limit (the chapter's diag(sqrt(Rc))·rand).
    pub random_force_scale: [f64; 3],
    /// A uniform, constant ocean current as a velocity (the plant's hydrodynamics act on the
    /// velocity relative to the water; zero, the default, is the chapter's plant bit for bit).
    pub current: CurrentConfig,
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        Self {
            drift_std: [1.0, 1.0],
            drift_time_constant: 200.0,
            drift_initial: [0.0, 0.0],
            drift_start: crate::model::disturbance::DriftStart::Initial,
            random_force_scale: [0.05, 0.05, 0.05],
            current: CurrentConfig::default(),
        }
    }
}

/// `disturbance.current = { speed, direction }`: the water's velocity in the earth frame (NED:
/// x north, y east).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CurrentConfig {
    /// V_c (m/s), in [0, 10].
    pub speed: f64,
    /// β_c, the direction the water flows toward (rad): from north, positive clockwise seen
    /// from above (0 = toward north, π/2 = toward east); finite.
    pub direction: f64,
}

impl CurrentConfig {
    /// (V_N, V_E) = V_c (cos β_c, sin β_c) (m/s, earth frame).
    pub fn velocity(&self) -> [f64; 2] {
        if self.speed == 0.0 {
            return [0.0, 0.0];
        }
        let (s, c) = self.direction.sin_cos();
        [self.speed * c, self.speed * s]
    }
}

/// `[sensor]`: y = (x, y, ψ) + v, v ~ N(0, diag(σ²)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// σ of the measurement noise (m, m, rad), in [0, 1000] m and [0, π] rad.
    pub noise_std: [f64; 3],
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self { noise_std: crate::estimate::noise::SEED_MEASUREMENT_STD }
    }
}

/// Which estimator feeds the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum FilterChoice {
    /// The chapter's pairing: KF for linear MPC, EKF for NMPC and MPC-RNN.
    #[default]
    Auto,
    /// Linear KF.
    Kf,
    /// EKF.
    Ekf,
    /// Perfect state feedback x̂ = x.
    Truth,
}

/// Which disturbance the filter estimates (`estimator.disturbance`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DisturbanceModel {
    /// None: the chapter's filters (experiments 1 and 2).
    #[default]
    None,
    /// Three integrating input disturbances (earth-frame force, body moment) for offset-free
    /// tracking ([`crate::estimate::augmented`]).
    Input,
}

impl DisturbanceModel {
    /// The name used in files (`none`, `input`).
    pub fn name(self) -> &'static str {
        match self {
            DisturbanceModel::None => "none",
            DisturbanceModel::Input => "input",
        }
    }
}

impl std::fmt::Display for DisturbanceModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The estimator a loop runs: [`FilterChoice`] with `auto` resolved for its scheme.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Filter {
    /// Linear KF.
    Kf,
    /// EKF.
    Ekf,
    /// Perfect state feedback x̂ = x.
    Truth,
}

impl Filter {
    /// The short name used in files (`kf`, `ekf`, `truth`).
    pub fn name(self) -> &'static str {
        match self {
            Filter::Kf => "kf",
            Filter::Ekf => "ekf",
            Filter::Truth => "truth",
        }
    }

    /// The code of `auv/estimate`'s `filter` field: 0 truth, 1 KF, 2 EKF.
    pub fn code(self) -> u32 {
        match self {
            Filter::Truth => 0,
            Filter::Kf => 1,
            Filter::Ekf => 2,
        }
    }
}

impl From<Filter> for FilterChoice {
    fn from(filter: Filter) -> Self {
        match filter {
            Filter::Kf => FilterChoice::Kf,
            Filter::Ekf => FilterChoice::Ekf,
            Filter::Truth => FilterChoice::Truth,
        }
    }
}

/// The default √diag(Q_d) (N, N, N·m per interval): a random walk of 0.1 N (0.01 N·m) per
/// interval, chosen from closed-loop runs under a current (the README's offset-free section).
pub const DEFAULT_DISTURBANCE_NOISE_STD: [f64; 3] = [0.1, 0.1, 0.01];
/// The default √diag of P_d(0|−1) (N, N, N·m): the current and moment are unknown at start.
pub const DEFAULT_DISTURBANCE_INITIAL_STD: [f64; 3] = [5.0, 5.0, 0.5];

/// `[estimator]`: the KF/EKF.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorConfig {
    /// `auto` | `kf` | `ekf` | `truth`.
    pub filter: FilterChoice,
    /// Process noise Q_c: `tuned` (the chapter's × 1e6) or `seed` (the chapter's).
    pub profile: NoiseProfile,
    /// If set, √diag(Q_c) per interval (m, m, rad, m/s, m/s, rad/s), replacing the profile;
    /// each ≥ 0 and ≤ (1000, 1000, π, 10, 10, π).
    pub process_noise_std: Option<[f64; 6]>,
    /// If set, √diag(R_c) (m, m, rad), bounded as the sensor's σ; by default the sensor's σ.
    pub measurement_noise_std: Option<[f64; 3]>,
    /// Φ in the covariance prediction: `exact` (∂ of the filter's own transition; consistent in
    /// Monte Carlo NEES tests), `euler` (I + Ts·A_c, the chapter's; with the EKF's RK4 mean it
    /// makes P conservative) or `zoh`.
    pub jacobian: TransitionJacobian,
    /// P(0|−1) = value·I (state units²), in (0, 10⁶].
    pub initial_covariance: f64,
    /// RK4 substeps per interval in the EKF prediction, 1 ≤ n ≤ 100.
    pub substeps: usize,
    /// `none` | `input`: augment the KF/EKF with three integrating input disturbances
    /// (earth-frame X/Y force, body N moment) that every controller predicts with; needs a
    /// filter (not `truth`) and a set-point at rest (`scenario.setpoint_velocity` = 0).
    pub disturbance: DisturbanceModel,
    /// √diag(Q_d): σ of the disturbance's random walk per interval (N, N, N·m), each ≥ 0 and
    /// ≤ 10× the channel's actuator limit.
    pub disturbance_noise_std: [f64; 3],
    /// √diag of the disturbance block of P(0|−1) (N, N, N·m), bounded as
    /// `disturbance_noise_std`; d̂(0) = 0.
    pub disturbance_initial_std: [f64; 3],
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            filter: FilterChoice::Auto,
            profile: NoiseProfile::Tuned,
            process_noise_std: None,
            measurement_noise_std: None,
            jacobian: TransitionJacobian::Exact,
            initial_covariance: 1e-4,
            substeps: 1,
            disturbance: DisturbanceModel::None,
            disturbance_noise_std: DEFAULT_DISTURBANCE_NOISE_STD,
            disturbance_initial_std: DEFAULT_DISTURBANCE_INITIAL_STD,
        }
    }
}

/// `[model]`: the controllers' model ([`crate::model::control_model`]), also the KF's and the
/// EKF's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    /// `coupled` (ours, the default): the plant's full M, C(ν) and D, taken from `plant.mass`
    /// and `plant.damping` as written — not scaled by `plant.mass_scale`/`damping_scale`,
    /// which stay the plant/model mismatch knob; `mass` and `damping` below are then unused.
    /// `diagonal` (the chapter's readings, and experiment 2's files): eq. 3.19 with `mass`
    /// and `damping` below, without the sway–yaw coupling.
    pub structure: ModelStructure,
    /// The diagonal model's (m_u kg, m_v kg, m_r kg·m²), each > 0.
    pub mass: [f64; 3],
    /// The diagonal model's (d_u N·s/m, d_v N·s/m, d_r N·m·s), each ≥ 0.
    pub damping: [f64; 3],
    /// Linearization: `euler` (A_d = I + Ts·A_c, the chapter's) or `zoh`.
    pub discretization: Discretization,
    /// RK4 substeps per interval in the predictions, 1 ≤ n ≤ 100.
    pub substeps: usize,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            structure: ModelStructure::Diagonal,
            mass: [25.8, 33.8, 2.76],
            damping: [2.0, 7.0, 0.5],
            discretization: Discretization::Euler,
            substeps: 1,
        }
    }
}

/// `[mpc]`: horizons and weights of J = Σ‖x − x_ref‖²_Q + Σ‖Δu‖²_R.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MpcConfig {
    /// Prediction horizon N (intervals), 1 ≤ N ≤ 200 ([`crate::config::validate::MAX_HORIZON`]).
    pub horizon: usize,
    /// Control horizon Nu (free moves), 1 ≤ Nu ≤ N (Nu = N: no move blocking).
    pub control_horizon: usize,
    /// The prediction after the last move ([`Prestabilize`]): `feedback` (pre-stabilized by
    /// u_i = w_i − K(x_i − x̂), [`crate::predict::feedback`]; the default), `none` (inputs held,
    /// the chapter's) or `auto` (the chapter's rule: `feedback` for N > 11, else `none`).
    pub prestabilize: Prestabilize,
    /// `none` (the default and the chapter's) or `dare`: add the cost-to-go beyond N, ‖z_N‖²_{P − diag(Q, 0)}
    /// with z_N = (x_N − x_s, u_{N−1} − u_s) and P (9×9, units of Q and R) the DARE's solution
    /// for the velocity-form linearization at the set-point at rest
    /// ([`crate::control::terminal`]); in every scheme, at ticks whose reference is at rest (a
    /// line or circle gets none). Needs Q > 0 on x, y and ψ (detectability).
    pub terminal_cost: crate::control::TerminalCostKind,
    /// Where Q and R come from ([`Tuning`]): `chapter` (`state_weight` and `input_rate_weight`
    /// as given; the default) or `bryson` (Bryson's rule from `state_range` and the actuator
    /// range, resolved into `state_weight` and `input_rate_weight` when the configuration is
    /// loaded, so that the run's config.toml and plan.toml show the Q and R it used).
    pub tuning: Tuning,
    /// x_i,max for Bryson's rule: the acceptable error of each state (x m, y m, ψ rad, u m/s,
    /// v m/s, r rad/s), each in [10⁻⁶, 10⁶] ([`RANGE_BOUNDS`]); used only
    /// with `tuning = "bryson"`. Defaults (see [`DEFAULT_STATE_RANGE`]):
    /// 0.2 m, 0.2 m and 0.1 rad, the experiments' success tolerances; 0.5 m/s surge and sway,
    /// the moving references' speed; π/6 rad/s yaw rate, Table 3.1's limit.
    pub state_range: [f64; 6],
    /// diag(Q) on (x, y, ψ, u, v, r) errors, each in [0, 10¹²]. With `tuning = "bryson"` it is
    /// computed, Q_ii = 1/state_range_i²: leave it out (or give exactly those values).
    pub state_weight: [f64; 6],
    /// diag(R) on (Δτ_X, Δτ_Y, Δτ_N), each in (0, 10¹²]. R weighs the input *change* Δu in
    /// our cost; with `tuning = "bryson"` it is computed, R_jj = 1/Δu_j,max² with Δu_j,max =
    /// max(|tau_min_j|, |tau_max_j|), the actuator range: leave it out (or give those values).
    pub input_rate_weight: [f64; 3],
    /// Yaw-rate limit r_max (rad/s), > 0 (Table 3.1: π/6).
    pub yaw_rate_max: f64,
    /// `soft` (exact penalty: slacks costing ρ₁·excess + ρ₂·excess²) or `hard` (rows that
    /// make the problem infeasible when the model cannot hold the limit; the fallback chain
    /// then acts).
    pub yaw_rate_constraint: YawRateKind,
    /// ρ₁, the linear (ℓ1) weight of the yaw-rate excess (per rad/s), in (0, 10¹²]: above the largest
    /// multiplier of the hard-constrained problem, so the limit holds exactly whenever the
    /// prediction model can hold it.
    pub yaw_rate_l1_penalty: f64,
    /// ρ₂, the quadratic weight of the yaw-rate excess (per (rad/s)²), in (0, 10¹²].
    pub yaw_rate_penalty: f64,
    /// Correct the limit's predicted yaw rates by the model's last one-step yaw-rate error
    /// (DMC's output-disturbance estimate): the diagonal model misses the plant's sway–yaw
    /// coupling, and without it the plant exceeds a limit the model holds by that error.
    pub yaw_rate_bias_correction: bool,
    /// T_b (s), > 0: the braking fallback τ = −(D + M/T_b)ν̂ (the controller model's D and M)
    /// decays every velocity at least with this time constant.
    pub brake_time_constant: f64,
    /// ρ, > 0 and finite: the shifted-plan fallback uses a plan only while its predicted state
    /// for the tick is within ‖x̂(k) − x_p(k)‖_Q = √(Σ Q_ii e_i²) ≤ ρ of the estimate (the
    /// Q = `state_weight` norm, so ρ² is a stage cost; at the chapter's Q = 10⁴·I the default
    /// 10 is a Euclidean deviation of 0.1 in m, rad, m/s, rad/s). See
    /// [`crate::control::fallback`].
    pub plan_trust_radius: f64,
    /// M, ≥ 1: a controller whose commands the plant has applied from a fallback for this many
    /// consecutive ticks is failed over to the first standby (pipeline runs).
    pub failover_after_fallbacks: u64,
}

/// `mpc.prestabilize`: how every scheme predicts after the last free move.
///
/// Values in files: `none` (the chapter's: inputs held after the last move), `feedback`
/// (pre-stabilized, u_i = w_i − K(x_i − x̂), K the LQR of the linearization at rest,
/// [`crate::predict::feedback`]) and `auto` — only the chapter's rule, N > 11 → `feedback`,
/// else `none`, that config/exp2.toml and config/exp2_long.toml pin so that experiment 2
/// stays what it was. `never` and `always` are read as `none` and `feedback`. The default (our
/// reading) is `feedback`, never switched by N; the chapter readings run `auto`. Every run
/// prints the formulation it resolved to ([`Prediction`]) in `summary.json` and its reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Prestabilize {
    /// Inputs held after the last move at every N (the chapter's formulation).
    #[serde(alias = "never")]
    None,
    /// The pre-stabilizing feedback at every N.
    #[serde(alias = "always")]
    Feedback,
    /// The chapter's rule: `feedback` for N > [`Prestabilize::CHAPTER_HORIZON`], `none` up to it
    /// — still the default: `feedback` at N = 9 was measured to make the first move harder and
    /// the plant's peak |r| 4–24× the limit in experiment 3's `yaw005` cell (README). Every
    /// summary.json and report prints what it resolved to ([`Prediction`]).
    #[default]
    Auto,
}

/// The prediction a run resolved [`Prestabilize`] to: what `summary.json`'s `prediction` and
/// the reports print.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Prediction {
    /// Inputs held after the last move (`mpc.prestabilize = "none"`, or `auto` at N ≤ 11).
    Held,
    /// Pre-stabilized by u = w − K(x − x̂) (`feedback`, or `auto` at N > 11).
    Prestabilized,
}

impl Prediction {
    /// The name used in files (`held`, `prestabilized`).
    pub fn name(self) -> &'static str {
        match self {
            Prediction::Held => "held",
            Prediction::Prestabilized => "prestabilized",
        }
    }
}

impl std::fmt::Display for Prediction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Prestabilize {
    /// The longest horizon of the chapter's experiments (N = 8…11), up to which `auto` keeps
    /// the held-input prediction: there G stays small (cond H < 1e9 measured at N = 9) and
    /// the chapter's results stay what they were.
    pub const CHAPTER_HORIZON: usize = 11;

    /// The name used in files (`none`, `feedback`, `auto`).
    pub fn name(self) -> &'static str {
        match self {
            Prestabilize::None => "none",
            Prestabilize::Feedback => "feedback",
            Prestabilize::Auto => "auto",
        }
    }

    /// The prediction horizon `n` runs with.
    pub fn resolve(self, n: usize) -> Prediction {
        match self {
            Prestabilize::Auto if n > Self::CHAPTER_HORIZON => Prediction::Prestabilized,
            Prestabilize::Auto | Prestabilize::None => Prediction::Held,
            Prestabilize::Feedback => Prediction::Prestabilized,
        }
    }

    /// Whether horizon `n` predicts with the feedback.
    pub fn enabled(self, n: usize) -> bool {
        self.resolve(n) == Prediction::Prestabilized
    }
}

/// `nmpc.initial_damping`: τ in LM's μ₀ = τ·max diag(JᵀJ) — a number, or `auto`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InitialDamping {
    /// `auto`: [`InitialDamping::CHAPTER`] for the chapter's held prediction,
    /// [`InitialDamping::PRESTABILIZED`] for the pre-stabilized one.
    Auto,
    /// τ itself.
    Value(f64),
}

impl Serialize for InitialDamping {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            InitialDamping::Auto => serializer.serialize_str("auto"),
            InitialDamping::Value(tau) => serializer.serialize_f64(*tau),
        }
    }
}

impl<'de> Deserialize<'de> for InitialDamping {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = InitialDamping;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a positive number or \"auto\"")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Self::Value, E> {
                Ok(InitialDamping::Value(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Self::Value, E> {
                Ok(InitialDamping::Value(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Self::Value, E> {
                Ok(InitialDamping::Value(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Self::Value, E> {
                match v {
                    "auto" => Ok(InitialDamping::Auto),
                    other => Err(E::invalid_value(serde::de::Unexpected::Str(other), &self)),
                }
            }
        }
        deserializer.deserialize_any(Visitor)
    }
}

impl InitialDamping {
    /// τ with the chapter's held prediction (the value experiments 1 and 2 were run with).
    pub const CHAPTER: f64 = 1e-5;
    /// τ with the pre-stabilized prediction, whose warm start is good: Madsen, Nielsen &
    /// Tingleff (2004, §3.2) advise τ = 1e-6 "if x₀ is believed to be a good approximation".
    /// Measured at N = 100, Nu = 3 (seed 1): 3.4 LM iterations a tick on average against
    /// 4.2 with 1e-5, the same final error to 1e-8 m.
    pub const PRESTABILIZED: f64 = 1e-6;

    /// τ for a prediction that is pre-stabilized or not.
    pub fn value(self, prestabilized: bool) -> f64 {
        match self {
            InitialDamping::Auto if prestabilized => Self::PRESTABILIZED,
            InitialDamping::Auto => Self::CHAPTER,
            InitialDamping::Value(tau) => tau,
        }
    }
}

/// The default `mpc.state_range` (x m, y m, ψ rad, u m/s, v m/s, r rad/s): 0.2 m and 0.1 rad
/// are the errors at which an experiment counts a run as arrived (`experiment.success_position`,
/// `success_heading`); 0.5 m/s is the speed of the moving references (`scenario.reference_speed`),
/// a speed error as large as the speed the vehicle is asked to hold; π/6 rad/s is the yaw-rate
/// limit of the chapter's Table 3.1. With them Q = diag(25, 25, 100, 4, 4, 3.65).
pub const DEFAULT_STATE_RANGE: [f64; 6] = [0.2, 0.2, 0.1, 0.5, 0.5, PI / 6.0];

/// Each `mpc.state_range` entry and each actuator range is in [10⁻⁶, 10⁶], so that Bryson's
/// weights 1/range² stay within [10⁻¹², 10¹²] ([`crate::config::validate::MAX_WEIGHT`]).
pub const RANGE_BOUNDS: [f64; 2] = [1e-6, 1e6];

/// `mpc.tuning`: where the weights Q and R of the cost come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Tuning {
    /// `mpc.state_weight` and `mpc.input_rate_weight` as given (by default the chapter's
    /// Q = 1e4·I₆, R = I₃).
    #[default]
    Chapter,
    /// Bryson's rule (Bryson & Ho 1975, §5.4; Franklin, Powell & Emami-Naeini, *Feedback
    /// Control of Dynamic Systems*): Q_ii = 1/x_i,max² from `mpc.state_range`, R_jj =
    /// 1/Δu_j,max² from the actuator range (`src/config/tuning.rs`).
    Bryson,
}

impl Tuning {
    /// The name used in files (`chapter`, `bryson`).
    pub fn name(self) -> &'static str {
        match self {
            Tuning::Chapter => "chapter",
            Tuning::Bryson => "bryson",
        }
    }
}

/// How the yaw-rate limit enters the optimizers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum YawRateKind {
    /// Exact penalty with slacks.
    #[default]
    Soft,
    /// Hard rows.
    Hard,
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            horizon: 9,
            control_horizon: 1,
            prestabilize: Prestabilize::Auto,
            tuning: Tuning::Chapter,
            state_range: DEFAULT_STATE_RANGE,
            terminal_cost: crate::control::TerminalCostKind::None,
            state_weight: [1e4; 6],
            input_rate_weight: [1.0; 3],
            yaw_rate_max: PI / 6.0,
            yaw_rate_constraint: YawRateKind::Soft,
            yaw_rate_l1_penalty: 1e7,
            yaw_rate_penalty: 1e4,
            yaw_rate_bias_correction: false,
            brake_time_constant: 1.0,
            plan_trust_radius: 10.0,
            failover_after_fallbacks: 5,
        }
    }
}

/// `lmpc.model`: which linear model linear MPC predicts with and its KF filters with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LinearModelChoice {
    /// Relinearized at (x̂(k), u(k−1)) every tick, the affine Taylor model (ours); the KF
    /// relinearizes at (x̂, τ) too, which makes it an Euler EKF in all but name.
    #[default]
    Successive,
    /// Linearized once at `lmpc.operating_point` for the whole run: X_free and G from that
    /// one linear model, and a linear KF (constant Φ, Γ) on the same model — the chapter's
    /// "linear MPC using KF".
    Fixed,
}

/// `lmpc.operating_point`: where the `fixed` model is linearized (with zero input).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum OperatingPoint {
    /// The initial estimate x̂(0|−1) = (η₀, ν₀): the only state known before the run starts
    /// (the chapter's "valid operating point (x̂(k), û(k))" at k = 0; an equilibrium when ν₀ = 0).
    #[default]
    Initial,
    /// The set-point (η_d, ν_d): right at the end of the manoeuvre, wrong at its start.
    Setpoint,
}

/// `[lmpc]`: linear MPC's prediction model, shared with its KF (`estimator.filter = "kf"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct LmpcConfig {
    /// `successive` (relinearized every tick) or `fixed` (one linear model).
    pub model: LinearModelChoice,
    /// `initial` or `setpoint`: the operating point of the `fixed` model (input zero).
    pub operating_point: OperatingPoint,
}

/// `[nmpc]`: the NMPC's solver — SQP (ours) or Levenberg–Marquardt (the chapter's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NmpcConfig {
    /// `lm` (Levenberg–Marquardt, the chapter's and still the default: see the README's SQP
    /// section for where SQP is not yet as good), `sqp` (SQP to a KKT residual ≤
    /// `kkt_tolerance`, with the cold-start safeguard), `sqp_rti` (one SQP step per tick, the
    /// real-time iteration, linearized at the tick), `sqp_rti_split` (the same step prepared
    /// at the predicted tick after each command is out; at the tick one QP) or
    /// `sqp_advanced_step` (SQP to convergence at the predicted tick after each command is
    /// out; at the tick the same one-QP feedback).
    pub method: crate::control::nmpc::NmpcMethod,
    /// ε_KKT of SQP: `solved` when the scaled KKT residual (stationarity, complementarity, the
    /// next step relative to the actuator range) is at most this, in [1e-14, 1e-2].
    pub kkt_tolerance: f64,
    /// SQP's iteration cap (subproblems per tick, or per preparation for
    /// `sqp_advanced_step`), 1 ≤ n ≤ 10⁴ (`sqp_rti` and `sqp_rti_split` take one).
    pub sqp_max_iterations: u32,
    /// SQP's Hessian: `newton` (the Lagrangian's: exact with `jacobian = "analytic"`, by
    /// differences of its analytic gradient with `forward_difference`) or
    /// `gauss_newton` (2JᵀJ: converges only linearly far from the set-point).
    pub hessian: crate::control::nmpc::Hessian,
    /// `sqp_rti_split` and `sqp_advanced_step`: the feedback phase runs only where the
    /// prepared model predicts the tick's residuals within this relative error (one rollout at
    /// the tick checks it); else the tick is solved whole. In (0, 1e3].
    pub feedback_tolerance: f64,
    /// LM's iteration cap, 1 ≤ n ≤ 10⁴.
    pub max_iterations: u32,
    /// ε_g: stop when ‖x − P(x − ∇F)‖∞ ≤ ε_g·max(1, F), > 0.
    pub gradient_tolerance: f64,
    /// ε_F: stop when an accepted step reduced F (actual and predicted) by ≤ ε_F·F, > 0.
    pub cost_tolerance: f64,
    /// ε_x: stop when an accepted step is ≤ ε_x(‖U‖ + ε_x), > 0.
    pub step_tolerance: f64,
    /// τ in μ₀ = τ·max diag(JᵀJ), > 0, or `auto`.
    pub initial_damping: InitialDamping,
    /// `analytic` (exact RK4 sensitivities) or `forward_difference`.
    pub jacobian: JacobianMethod,
    /// Start from the previous solution shifted by one move.
    pub warm_start: bool,
}

impl Default for NmpcConfig {
    fn default() -> Self {
        let lm = crate::control::nmpc::LmSettings::default();
        Self {
            method: crate::control::nmpc::NmpcMethod::Lm,
            kkt_tolerance: crate::control::nmpc::SqpSettings::default().kkt_tolerance,
            sqp_max_iterations: crate::control::nmpc::SqpSettings::default().max_iterations,
            hessian: crate::control::nmpc::Hessian::Newton,
            feedback_tolerance: crate::control::nmpc::SqpSettings::default().feedback_tolerance,
            max_iterations: lm.max_iterations,
            gradient_tolerance: lm.gradient_tolerance,
            cost_tolerance: lm.cost_tolerance,
            step_tolerance: lm.step_tolerance,
            initial_damping: InitialDamping::Auto,
            jacobian: JacobianMethod::Analytic,
            warm_start: true,
        }
    }
}

/// `[rnn]`: the QP and the recurrent network that solves it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RnnConfig {
    /// α = h/ε, the Euler step of the network on the row-scaled QP, in (0, 2).
    pub step: f64,
    /// Stop when ‖Δu‖∞ ≤ tolerance·max(1, ‖u‖∞) (u: the network state), > 0.
    pub tolerance: f64,
    /// Iteration cap, 1 ≤ n ≤ 10⁵.
    pub max_iterations: u32,
    /// `control_horizon` (3·Nu rows) or `prediction_horizon` (3·N rows, the chapter's "N·m neurons").
    pub amplitude_rows: AmplitudeRows,
    /// Predicted steps carrying a soft yaw-rate row, 0 ≤ n ≤ N; absent means all N.
    pub yaw_rate_rows: Option<usize>,
    /// If set, hard |Δu| limits per move (N, N, N·m), each > 0.
    pub rate_limit: Option<[f64; 3]>,
    /// Start from the previous tick's multipliers.
    pub warm_start: bool,
    /// G of the QP: `free_trajectory` (sensitivities along the nonlinear free response,
    /// MPC-NPLT) or `current_point` (linearization at (x̂, u(k−1)), MPC-NPL; diverges for
    /// Nu > 1 in experiment 2).
    pub linearization: crate::control::condensed::PredictionModel,
}

impl Default for RnnConfig {
    fn default() -> Self {
        let n = crate::control::rnn::NetworkSettings::default();
        Self {
            step: n.step,
            tolerance: n.tolerance,
            max_iterations: n.max_iterations,
            amplitude_rows: AmplitudeRows::ControlHorizon,
            yaw_rate_rows: None,
            rate_limit: None,
            warm_start: true,
            linearization: crate::control::condensed::PredictionModel::PlannedTrajectory,
        }
    }
}

/// `[qp]`: the dual active-set solver of MPC-RNN's QP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QpConfig {
    /// ε: a row counts as satisfied within ε·‖z‖_W (W-norm distance), > 0.
    pub tolerance: f64,
    /// Iteration cap (rows added or removed), ≥ 1.
    pub max_iterations: u32,
    /// Start from the previous tick's working set.
    pub warm_start: bool,
    /// A warm start that ends at the cap is solved once more cold (the chapter readings run
    /// without: their runs stay as they were).
    pub cold_retry: bool,
}

impl Default for QpConfig {
    fn default() -> Self {
        let s = crate::control::qp::ActiveSetSettings::default();
        Self {
            tolerance: s.tolerance,
            max_iterations: s.max_iterations,
            warm_start: s.warm_start,
            cold_retry: s.cold_retry,
        }
    }
}

/// Which report an experiment writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ReportKind {
    /// The chapter's experiment 1: Tables 3.2–3.6 and Figures 3.3–3.11.
    #[default]
    Tracking,
    /// The chapter's experiment 2: Table 3.7, runtime against N and Nu.
    Horizons,
    /// Experiment 3: the controllers across a grid of hard scenarios (`experiment.cells`),
    /// with and without offset-free estimation: success rates, errors, constraint
    /// violations, effort, fallbacks and compute per cell.
    Stress,
    /// The envelope: success rate per (N, Nu) for every set-point distance, yaw-rate limit
    /// and current of `experiment.grid`, where each scheme stops working, and cost and
    /// compute beside it ([`crate::report`]'s `envelope`).
    Envelope,
}

impl ReportKind {
    /// The name used in files (`tracking`, `horizons`, `stress`, `envelope`).
    pub fn name(self) -> &'static str {
        match self {
            ReportKind::Tracking => "tracking",
            ReportKind::Horizons => "horizons",
            ReportKind::Stress => "stress",
            ReportKind::Envelope => "envelope",
        }
    }
}

/// A reading of the chapter: the settings an experiment's loops run with. A chapter reading
/// overrides four keys of the configuration (`lmpc.model`, `rnn.linearization`,
/// `estimator.profile`, `mpc.prestabilize = "auto"`); `ours` leaves the configuration as it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reading {
    /// The chapter's own: linear MPC on one fixed linear model with a linear KF on it
    /// (`lmpc.model = "fixed"`), MPC-RNN as MPC-NPL at the current point
    /// (`rnn.linearization = "current_point"`), the chapter's Q_c (`estimator.profile =
    /// "seed"`), and held inputs after the last move at the chapter's horizons
    /// (`mpc.prestabilize = "auto"`).
    Chapter,
    /// The chapter's controllers and filters as in `chapter`, with the tuned Q_c
    /// (`estimator.profile = "tuned"`).
    ChapterTuned,
    /// The configuration as given (by default: successive linearization, the tuned Q_c,
    /// MPC-RNN on the planned trajectory, pre-stabilized predictions).
    Ours,
}

impl Reading {
    /// Every reading, in report order.
    pub const ALL: [Reading; 3] = [Reading::Chapter, Reading::ChapterTuned, Reading::Ours];

    /// The name used in files (`chapter`, `chapter_tuned`, `ours`).
    pub fn name(self) -> &'static str {
        match self {
            Reading::Chapter => "chapter",
            Reading::ChapterTuned => "chapter_tuned",
            Reading::Ours => "ours",
        }
    }
}

impl std::fmt::Display for Reading {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// `[experiment]`: the closed loops `auvctl exp` runs — every reading × scheme × N × Nu × seed
/// — and the report it writes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Name: the runs go to `<out>/<name>/<timestamp>/` (1–32 of a-z, 0-9, -, _).
    pub name: String,
    /// `tracking` (Tables 3.2–3.6) or `horizons` (Table 3.7).
    pub report: ReportKind,
    /// Schemes to run, each with its filter (`estimator.filter = "auto"`: KF for lmpc, EKF
    /// otherwise).
    pub schemes: Vec<crate::control::Scheme>,
    /// Readings to run every scheme under (each at most once): `chapter`, `chapter_tuned`,
    /// `ours` ([`Reading`]).
    pub readings: Vec<Reading>,
    /// Seeds per cell, 1 ≤ n ≤ 10⁴; readings × schemes × N × Nu × seeds ≤ 10⁴ runs.
    pub seeds: u64,
    /// The first seed: seeds are first_seed … first_seed + seeds − 1.
    pub first_seed: u64,
    /// Prediction horizons N to sweep, each ≤ 200; empty means `[mpc.horizon]`.
    pub horizons: Vec<usize>,
    /// Control horizons Nu to sweep, each ≤ 200; empty means `[mpc.control_horizon]`; each ≤
    /// every N.
    pub control_horizons: Vec<usize>,
    /// Estimator disturbance models to run every cell with (each at most once); empty means
    /// `[estimator.disturbance]`.
    pub disturbance_models: Vec<DisturbanceModel>,
    /// Scenario cells: each is this configuration with a few keys changed (at most 64 cells);
    /// empty means the configuration itself, as one cell.
    pub cells: Vec<CellConfig>,
    /// Scenario cells as the product of three axes ([`GridConfig`]), instead of `cells`.
    pub grid: Option<GridConfig>,
    /// A loop arrives when its position error ‖(x, y) − (x_ref, y_ref)‖ stays below this (m,
    /// > 0) over the last `success_hold` seconds it recorded …
    pub success_position: f64,
    /// … and its heading error |ψ − ψ_ref| below this (rad, > 0), and it did not diverge
    /// ([`crate::record::summary::Outcome`]).
    pub success_heading: f64,
    /// The arrival must hold over the last this many seconds of the recording (s, > 0;
    /// round(value / Ts) ticks, at least one).
    pub success_hold: f64,
    /// How `auvctl exp` runs each loop: `pipeline` (three processes over iceoryx2, the
    /// default) or `in_process` (`auvctl sim`'s loop, the same trajectory bit for bit).
    pub runner: Runner,
}

/// How an experiment runs its loops (`experiment.runner`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Runner {
    /// Plant, estimator and controller processes over iceoryx2, in lockstep.
    #[default]
    Pipeline,
    /// The loop of `auvctl sim` in the experiment's own process: the same trajectory bit for
    /// bit, no process or transport latency.
    InProcess,
}

impl Runner {
    /// The name used in files (`pipeline`, `in_process`).
    pub fn name(self) -> &'static str {
        match self {
            Runner::Pipeline => "pipeline",
            Runner::InProcess => "in_process",
        }
    }
}

/// `[experiment.grid]`: scenario cells as every combination of a set-point distance, a
/// yaw-rate limit and a current (distance slowest, current fastest), instead of listing
/// `[[experiment.cells]]`. Cell `d3-r0p05-c0p2` is 3× the distance, r_max = 0.05 rad/s and a
/// 0.2 m/s current.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridConfig {
    /// Set-point distances as multiples of the configured one: the cell's set-point position
    /// is η₀ + s·(η_d − η₀) in x and y (the heading ψ_d kept); each > 0.
    pub setpoint_scale: Vec<f64>,
    /// Yaw-rate limits r_max (rad/s, each > 0); `inf` is no limit (the cell then sets
    /// `mpc.yaw_rate_max` to [`UNLIMITED_YAW_RATE`], which no finite run reaches).
    pub yaw_rate_max: Vec<f64>,
    /// Current speeds (m/s, each ≥ 0), `disturbance.current.speed`.
    pub current_speed: Vec<f64>,
    /// The direction every current flows toward (rad from north, clockwise seen from above:
    /// NED), `disturbance.current.direction`.
    pub current_direction: f64,
}

/// The `mpc.yaw_rate_max` (rad/s) of a grid cell without a yaw-rate limit: far beyond what
/// the vehicle turns at before it counts as diverged
/// ([`crate::record::summary::RUNAWAY_YAW_RATE`]).
pub const UNLIMITED_YAW_RATE: f64 = 1e3;

impl ExperimentConfig {
    /// The disturbance models a cell runs with: `disturbance_models`, or, when it is empty, the
    /// cell's own `estimator.disturbance` (`default`).
    pub fn models_or(&self, default: DisturbanceModel) -> Vec<DisturbanceModel> {
        if self.disturbance_models.is_empty() { vec![default] } else { self.disturbance_models.clone() }
    }
}

/// One scenario cell of an experiment (`[[experiment.cells]]`): a name and the keys it changes,
/// written as `--set` would take them, e.g. `set = { "scenario.ticks" = 150 }`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellConfig {
    /// Its name in run directories and the report (1–24 of a-z, 0-9, -, _).
    pub name: String,
    /// What to say about it in the report (why it is in the grid).
    #[serde(default)]
    pub about: String,
    /// Dotted key → value, applied over the configuration (each key once; not `experiment.*`).
    #[serde(default)]
    pub set: toml::Table,
}

impl Default for ExperimentConfig {
    /// The chapter's experiment 1: its three schemes and MPC-QP (the exact baseline of
    /// MPC-RNN's QP) under the three readings, 20 seeds, N = 9, Nu = 1 (from `[mpc]`).
    fn default() -> Self {
        use crate::control::Scheme;
        Self {
            name: "exp1".into(),
            report: ReportKind::Tracking,
            schemes: vec![Scheme::Lmpc, Scheme::Nmpc, Scheme::Rnn, Scheme::Qp],
            readings: Reading::ALL.to_vec(),
            seeds: 20,
            first_seed: 1,
            horizons: Vec::new(),
            control_horizons: Vec::new(),
            disturbance_models: Vec::new(),
            cells: Vec::new(),
            grid: None,
            success_position: 0.2,
            success_heading: 0.1,
            success_hold: 5.0,
            runner: Runner::Pipeline,
        }
    }
}
