//! The fallback chain every scheme shares, for a tick whose solve failed — any status but
//! `solved`, or a non-finite number anywhere in the answer or the input. The whole chain:
//!
//! | level | `status` suffix | who | command | taken when |
//! |---|---|---|---|---|
//! | 0 | (none) | every scheme | its own solution's first move | the solve ended `solved`, finite |
//! | 1 | `+qp` | MPC-RNN only | the exact active-set solution of the same QP ([`crate::control::qp::ActiveSetSolver`]); recorded as the new plan | the network failed and the exact QP is solved |
//! | 2 | `+shifted_plan` | every scheme | U_a, the input the last recorded plan (made at tick k₀, a = k − k₀ ticks ago) has for this tick | **all of** (a) the plan was recorded after the last interruption: no brake since, and the input applied last tick, u(k−1), is the plan's U_{a−1} (to 1e-9 relative), so every command since k₀ came from it; (b) a < Nu: U_a is a move the plan made, not its last input held on (at Nu = 1 there is no shifted plan: the level is skipped); (c) trust region: the plan's own prediction for this tick, x_p(k) — the controller model (with the d̂ of k₀) rolled from x̂(k₀) under U_0 … U_{a−1} — is within ρ = `mpc.plan_trust_radius` of the estimate in the Q-weighted norm, ‖x̂(k) − x_p(k)‖_Q = √(Σ Q_ii e_i²) ≤ ρ (heading error wrapped): the state the plan was linearized along is still where the vehicle is; (d) every remaining input within the rate limits (if any) of the one before; (e) the controller model rolled out from x̂(k) under the rest of the plan keeps \|r\| ≤ r_max to the end of its horizon |
//! | 3 | `+brake` | every scheme | the braking command below | otherwise; it ends the plan (none is re-applied after a brake) |
//!
//! **The brake.** The constant τ that, held over the tick as the plant holds it (ZOH), takes
//! the velocity of the controller model's linear part M ν̇ = τ − Dν from ν̂ to
//! e^{−Ts(2A + I/T_b)} ν̂, A = M⁻¹D, T_b = [`MpcSettings::brake_time_constant`]: with
//! Φ = e^{−A Ts} and Γ = ∫₀^Ts e^{−A s} ds (ν(Ts) = Φν̂ + Γ M⁻¹ τ),
//!   τ = K ν̂,   K = M Γ⁻¹ Φ (e^{−Ts/T_b} Φ − I),
//! clipped to the actuator limits (τ = 0 where ν̂ is not finite). For the diagonal model
//! (M = diag(m_u, m_v, m_r), D = diag(d_u, d_v, d_r)) K is diagonal, per axis
//! τ = m e^{−aTs}·(e^{−Ts(a + 1/T_b)} − 1) / (Ts φ) · ν̂, a = d/m, φ = (1 − e^{−aTs})/(aTs),
//! and each component is clipped; for the coupled model ([`crate::model::control_model`]) K
//! is computed once, by the Van Loan exponential ([`crate::model::discretize::expm`]), and τ
//! is scaled down as a whole into the limits, which keeps its direction. For Ts ≪ T_b it is
//! the continuous brake τ = −(D + M/T_b)ν̂ (M ν̇ = −(2D + M/T_b)ν: twice the vehicle's own
//! damping plus the decay e^{−t/T_b}); unlike that, it never reverses or speeds up a
//! velocity for any T_b and Ts (the eigenvalues of e^{−Ts(2A + I/T_b)} lie in (0, e^{−λTs}) for
//! each eigenvalue λ > 0 of A), where the continuous form held over a tick reverses it once
//! Ts > T_b and amplifies it once Ts > 2T_b. τ = −Dν̂ alone only doubles the vehicle's own
//! damping (time constants 6.5 s in surge, 2.8 s in yaw): too weak to stop a vehicle that a
//! failed solve left spinning, which the Munk moment keeps feeding from surge and sway.
//!
//! With a disturbance estimate d̂ (`estimator.disturbance = "input"`) the plan's rollouts
//! predict with it and the brake adds the feed-forward −Γ(ψ̂) d̂ that holds the vehicle
//! against it ([`SafetyNet::brake`]); the brake's dissipativity argument below then holds for
//! the forces beyond the estimated disturbance.
//!
//! u(k−1) is never held on: a plan is used for at most Nu − 1 ticks and only for moves it
//! made, and the brake does not depend on the last command. The brake is dissipative for the
//! true vehicle too: its kinetic energy T = ½νᵀMν obeys Ṫ = νᵀτ − νᵀDν (C(ν) does no work),
//! and νᵀKν < 0: for the diagonal model each component of the brake has the sign opposite to
//! its velocity (also after clipping); for the coupled one with D symmetric (the seed's),
//! K = M^{1/2} g(S) M^{1/2} with S = M^{−1/2} D M^{−1/2} and g(s) = s·e^{−sTs}(e^{−Ts(s + 1/T_b)} − 1)
//! /(1 − e^{−sTs}) < 0, so K is symmetric negative definite, and scaling keeps νᵀτ ≤ 0 — so
//! νᵀτ ≤ 0 whenever ν̂ is close enough to ν.
//!
//! The level of each tick is reported beside the solver's status ([`ControlOutput::fallback`],
//! `trajectory.csv`'s `status` column as `<status>+<level>`, e.g. `max_iterations+qp`, and
//! [`status_code`] on the wire).

use super::{ControlInput, ControlOutput, MpcSettings, SolveStatus};
use crate::model::control_model::{ControlModel, ModelStructure};
use crate::model::discretize::{Block12, expm};
use crate::model::process::ProcessModel;
use crate::model::state::{InputVector, R, StateVector, U, state_difference};
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};
use std::fmt;

/// Which fallback produced a tick's command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord, Default)]
#[serde(rename_all = "snake_case")]
pub enum Fallback {
    /// None: the scheme's own solve succeeded.
    #[default]
    None,
    /// (1) The exact active-set solution of the same QP.
    Qp,
    /// (2) The last solved plan, shifted.
    ShiftedPlan,
    /// (3) The braking command.
    Brake,
}

impl Fallback {
    /// Every level, in order.
    pub const ALL: [Fallback; 4] = [Fallback::None, Fallback::Qp, Fallback::ShiftedPlan, Fallback::Brake];

    /// 0 (none) … 3 (brake).
    pub fn code(self) -> u32 {
        self as u32
    }

    /// The level of [`Self::code`] `code`.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.code() == code)
    }

    /// `none`, `qp`, `shifted_plan`, `brake`.
    pub fn name(self) -> &'static str {
        match self {
            Fallback::None => "none",
            Fallback::Qp => "qp",
            Fallback::ShiftedPlan => "shifted_plan",
            Fallback::Brake => "brake",
        }
    }

    /// Parses [`Self::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }
}

impl fmt::Display for Fallback {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The wire code of a tick's outcome: `status + 10·fallback` (0–5 without a fallback, as
/// before; e.g. 11 = `max_iterations` then the exact QP, 34 = `numerical_error` then braking).
pub fn status_code(status: SolveStatus, fallback: Fallback) -> u32 {
    status.code() + 10 * fallback.code()
}

/// The (status, fallback) of [`status_code`].
pub fn decode_status(code: u32) -> Option<(SolveStatus, Fallback)> {
    Some((SolveStatus::from_code(code % 10)?, Fallback::from_code(code / 10)?))
}

/// `trajectory.csv`'s `status` value: the status's name, followed by `+<level>` after a
/// fallback (`solved`, `held`, `max_iterations+qp`, `numerical_error+brake`, …).
pub fn status_name(status: SolveStatus, fallback: Fallback) -> String {
    match fallback {
        Fallback::None => status.name().to_owned(),
        f => format!("{}+{}", status.name(), f.name()),
    }
}

/// Parses [`status_name`].
pub fn parse_status(name: &str) -> Option<(SolveStatus, Fallback)> {
    match name.split_once('+') {
        None => Some((SolveStatus::from_name(name)?, Fallback::None)),
        Some((status, level)) => {
            let fallback = Fallback::from_name(level).filter(|f| *f != Fallback::None)?;
            Some((SolveStatus::from_name(status)?, fallback))
        }
    }
}

/// The plan a net holds: made at `tick` from the estimate x̂ and disturbance d̂ of that tick.
#[derive(Debug, Clone, Copy)]
struct Recorded {
    tick: u64,
    estimate: StateVector,
    disturbance: InputVector,
}

/// Levels 2 and 3 of the chain, and the plan they need: each controller records its solved
/// plan here and asks for a command when its own solve (and level 1, where it has one) failed.
#[derive(Debug, Clone)]
pub struct SafetyNet {
    settings: MpcSettings,
    model: ControlModel,
    rate_limit: Option<[f64; 3]>,
    /// U_0 … U_{Nu−1}, absolute inputs (N, N, N·m) of the last solved plan.
    plan: Vec<InputVector>,
    /// When and from what the plan was made; `None` without a (usable) plan.
    recorded: Option<Recorded>,
    /// The coupled model's brake gain K (module docs); `None` for the diagonal model, whose
    /// brake is computed per axis.
    brake_gain: Option<Matrix3<f64>>,
}

impl SafetyNet {
    /// A net for the settings' horizon; `rate_limit` as in the scheme's QP (if any).
    pub fn new(settings: MpcSettings, model: ControlModel, rate_limit: Option<[f64; 3]>) -> Self {
        let brake_gain = match model.structure() {
            ModelStructure::Diagonal => None,
            ModelStructure::Coupled => Some(brake_gain(
                &model.mass_matrix(),
                &model.damping_matrix(),
                settings.ts,
                settings.brake_time_constant,
            )),
        };
        Self {
            settings,
            model,
            rate_limit,
            plan: vec![InputVector::zeros(); settings.horizon.control],
            recorded: None,
            brake_gain,
        }
    }

    /// Records the plan solved this tick from its moves ΔU (3·Nu values, relative to the applied
    /// u(k−1)).
    pub fn record_moves(&mut self, input: &ControlInput, moves: &[f64]) {
        let mut u = input.applied_previous;
        for (j, slot) in self.plan.iter_mut().enumerate() {
            u += InputVector::new(moves[3 * j], moves[3 * j + 1], moves[3 * j + 2]);
            *slot = self.settings.limits.saturate(&u);
        }
        self.remember(input);
    }

    /// Records the plan solved this tick as absolute inputs U (3·Nu values).
    pub fn record_inputs(&mut self, input: &ControlInput, inputs: &[f64]) {
        for (j, slot) in self.plan.iter_mut().enumerate() {
            *slot =
                self.settings.limits.saturate(&InputVector::new(inputs[3 * j], inputs[3 * j + 1], inputs[3 * j + 2]));
        }
        self.remember(input);
    }

    /// Keeps the plan just written if it is finite.
    fn remember(&mut self, input: &ControlInput) {
        let finite = self.plan.iter().all(|u| u.iter().all(|v| v.is_finite()));
        self.recorded =
            finite.then_some(Recorded { tick: input.tick, estimate: input.estimate, disturbance: input.disturbance });
    }

    /// Forgets the plan (a reset).
    pub fn forget(&mut self) {
        self.recorded = None;
    }

    /// The output after a failed solve with `status`: the shifted plan if valid, else the
    /// brake, which ends the plan. `iterations` and `solve_ns` are the failed solver's.
    pub fn fallback(
        &mut self,
        input: &ControlInput,
        status: SolveStatus,
        iterations: u32,
        solve_ns: u64,
    ) -> ControlOutput {
        let (command, fallback) = match self.shifted_plan(input) {
            Some(u) => (u, Fallback::ShiftedPlan),
            None => {
                self.recorded = None;
                (self.brake(input), Fallback::Brake)
            }
        };
        ControlOutput { command, iterations, status, fallback, solve_ns }
    }

    /// Level 2: the plan's input for this tick, if the plan passes (a)–(e) of the module docs.
    fn shifted_plan(&self, input: &ControlInput) -> Option<InputVector> {
        let recorded = self.recorded?;
        let (n, nu) = (self.settings.horizon.prediction, self.settings.horizon.control);
        // (b) a move the plan made, not its last input held (none at Nu = 1).
        let age = usize::try_from(input.tick.checked_sub(recorded.tick)?).ok()?;
        if age == 0 || age >= nu {
            return None;
        }
        // (a) every command since k₀ came from the plan: the one applied last tick is U_{a−1}.
        let last = self.plan[age - 1];
        let applied = &input.applied_previous;
        if (0..3).any(|c| (applied[c] - last[c]).abs() > 1e-9 * (1.0 + last[c].abs())) {
            return None;
        }
        // (c) trust region: the plan's prediction for this tick against x̂(k).
        let planned = self.model.with_disturbance(&recorded.disturbance);
        let mut predicted = recorded.estimate;
        for u in &self.plan[..age] {
            predicted = planned.step(&predicted, u, self.settings.ts, self.settings.substeps);
        }
        let e = state_difference(&input.estimate, &predicted);
        let distance = (0..6).map(|i| self.settings.state_weight[i] * e[i] * e[i]).sum::<f64>().sqrt();
        if distance.is_nan() || distance > self.settings.plan_trust_radius {
            return None;
        }
        // (d) rate limits; amplitudes hold by construction (every plan entry was saturated).
        let mut previous = *applied;
        for u in &self.plan[age..] {
            let gentle = self.rate_limit.is_none_or(|r| (0..3).all(|c| (u[c] - previous[c]).abs() <= r[c]));
            if !gentle {
                return None;
            }
            previous = *u;
        }
        // (e) the yaw-rate limit over what is left of the horizon, from x̂(k).
        let mut x = input.estimate;
        let model = self.model.with_disturbance(&input.disturbance);
        for i in age..n {
            let u = self.plan[i.min(nu - 1)];
            x = model.step(&x, &u, self.settings.ts, self.settings.substeps);
            if x[R].is_nan() || x[R].abs() > self.settings.yaw_rate_max {
                return None;
            }
        }
        Some(self.plan[age])
    }

    /// Level 3: the braking command of the module docs (0 where ν̂ is not finite), plus,
    /// with a disturbance estimate d̂ ≠ 0, the feed-forward −Γ(ψ̂) d̂ that cancels it (the
    /// input u_s of the steady-state target at the current heading, [`super::SteadyTarget`]):
    /// without it a vehicle braked in a current drifts with it.
    pub fn brake(&self, input: &ControlInput) -> InputVector {
        let tau = match (&self.brake_gain, self.model.parameters()) {
            (Some(gain), _) => {
                let nu = InputVector::from_fn(|c, _| {
                    let v = input.estimate[U + c];
                    if v.is_finite() { v } else { 0.0 }
                });
                self.within_limits(gain * nu)
            }
            (None, Some(p)) => {
                let (ts, t_b) = (self.settings.ts, self.settings.brake_time_constant);
                InputVector::from_fn(|c, _| {
                    let v = input.estimate[U + c];
                    let (m, a) = (p.mass[c], p.damping[c] / p.mass[c]);
                    let x = a * ts;
                    // φ = (1 − e^{−x})/x, → 1 as the damping vanishes.
                    let phi = if x > 1e-12 { -(-x).exp_m1() / x } else { 1.0 };
                    let gain = m * (-x).exp() * (-ts * (a + 1.0 / t_b)).exp_m1() / (ts * phi);
                    if v.is_finite() { gain * v } else { 0.0 }
                })
            }
            (None, None) => InputVector::zeros(),
        };
        if input.disturbance.iter().all(|&d| d == 0.0) {
            return self.settings.limits.saturate(&tau);
        }
        let hold = super::SteadyTarget::new(&input.estimate, &input.disturbance).input;
        self.settings.limits.saturate(&(tau + hold))
    }

    /// τ scaled by the largest α ∈ [0, 1] that puts it within the actuator limits (which
    /// contain 0), keeping its direction.
    fn within_limits(&self, tau: InputVector) -> InputVector {
        let l = &self.settings.limits;
        let mut alpha = 1.0f64;
        for c in 0..3 {
            if tau[c] > l.upper[c] {
                alpha = alpha.min(l.upper[c] / tau[c]);
            } else if tau[c] < l.lower[c] {
                alpha = alpha.min(l.lower[c] / tau[c]);
            }
        }
        tau * alpha.max(0.0)
    }
}

/// The brake gain K = M Γ⁻¹ Φ (e^{−Ts/T_b} Φ − I) of the module docs for M ν̇ = τ − Dν, with
/// Φ = e^{−A Ts}, Γ = ∫₀^Ts e^{−A s} ds, A = M⁻¹D, from one Van Loan exponential
/// exp([[−A Ts, I Ts], [0, 0]]) = [[Φ, Γ], [0, I]] (Van Loan 1978, Thm. 1), embedded in the
/// 12 × 12 block [`expm`] takes. Zero if M or Γ is singular (validated models never are).
pub fn brake_gain(mass: &Matrix3<f64>, damping: &Matrix3<f64>, ts: f64, brake_time_constant: f64) -> Matrix3<f64> {
    let Some(mass_inverse) = mass.try_inverse() else { return Matrix3::zeros() };
    let a = mass_inverse * damping;
    let mut block = Block12::zeros();
    block.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-a * ts));
    block.fixed_view_mut::<3, 3>(0, 6).copy_from(&(Matrix3::identity() * ts));
    let e = expm(&block);
    let phi: Matrix3<f64> = e.fixed_view::<3, 3>(0, 0).into_owned();
    let gamma: Matrix3<f64> = e.fixed_view::<3, 3>(0, 6).into_owned();
    let Some(gamma_inverse) = gamma.try_inverse() else { return Matrix3::zeros() };
    let decay = (-ts / brake_time_constant).exp();
    mass * gamma_inverse * phi * (phi * decay - Matrix3::identity())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::YawRateConstraint;
    use crate::control::qp::SoftPenalty;
    use crate::model::state::state_from_parts;
    use crate::model::{ControlModelParameters, CoupledParameters, InputLimits, PlantParameters};
    use crate::predict::Horizon;

    /// The chapter's settings (Ts = 0.2 s, Q = 10⁴·I, ±400 N, ±100 N·m) with horizon N, Nu.
    fn settings(n: usize, nu: usize) -> MpcSettings {
        MpcSettings {
            horizon: Horizon { prediction: n, control: nu },
            ts: 0.2,
            state_weight: [1e4; 6],
            input_rate_weight: [1.0; 3],
            limits: InputLimits::symmetric(InputVector::new(400.0, 400.0, 100.0)),
            yaw_rate_max: std::f64::consts::FRAC_PI_6,
            yaw_rate: YawRateConstraint { weights: SoftPenalty { l1: 1e7, quadratic: 1e4 }, hard: false },
            yaw_rate_bias: false,
            brake_time_constant: 1.0,
            plan_trust_radius: 10.0,
            discretization: Default::default(),
            substeps: 1,
            moving_reference: false,
            prestabilize: false,
            terminal_cost: crate::control::TerminalCostKind::None,
        }
    }

    fn models() -> [ControlModel; 2] {
        let p = PlantParameters::default();
        [
            ControlModel::new(ControlModelParameters::default()),
            ControlModel::coupled(CoupledParameters { mass: p.mass, damping: p.damping }).unwrap(),
        ]
    }

    fn input_at(tick: u64, estimate: StateVector, applied_previous: InputVector) -> ControlInput {
        ControlInput {
            tick,
            estimate,
            reference: state_from_parts([2.4, 2.0, 0.785], [0.0; 3]),
            applied_previous,
            disturbance: InputVector::zeros(),
        }
    }

    /// A net holding a gentle 3-move plan made at tick 0 from x̂₀, and where the model says the
    /// vehicle is at tick 1 after the plan's first move.
    fn planned(model: ControlModel, nu: usize) -> (SafetyNet, ControlInput, StateVector) {
        let mut net = SafetyNet::new(settings(9, nu), model, None);
        let x0 = state_from_parts([0.0, 0.0, 0.2], [0.1, 0.0, 0.0]);
        let start = input_at(0, x0, InputVector::zeros());
        let moves = [10.0, 5.0, 0.5, 2.0, 1.0, 0.1, -1.0, 0.0, 0.0];
        net.record_moves(&start, &moves[..3 * nu]);
        let first = net.plan[0];
        let x1 = model.step(&x0, &first, 0.2, 1);
        (net, input_at(1, x1, first), x1)
    }

    #[test]
    fn a_fresh_plan_at_its_predicted_state_is_taken_for_its_next_move() {
        for model in models() {
            let (mut net, input, _) = planned(model, 3);
            let out = net.fallback(&input, SolveStatus::MaxIterations, 5, 0);
            assert_eq!(out.fallback, Fallback::ShiftedPlan, "{:?}", model.structure());
            assert_eq!(out.command, InputVector::new(12.0, 6.0, 0.6));
        }
    }

    #[test]
    fn at_nu_1_the_shifted_plan_level_is_never_taken() {
        // A one-move plan shifted is its move held: u(k−1) again. The old chain took it.
        for model in models() {
            let (mut net, input, _) = planned(model, 1);
            let out = net.fallback(&input, SolveStatus::MaxIterations, 5, 0);
            assert_eq!(out.fallback, Fallback::Brake, "{:?}", model.structure());
            assert_ne!(out.command, input.applied_previous);
        }
    }

    #[test]
    fn after_a_brake_no_old_plan_is_re_applied() {
        for model in models() {
            let (mut net, input, x1) = planned(model, 3);
            // Tick 1: a NaN velocity estimate, no plan can be checked → brake.
            let mut broken = input;
            broken.estimate[U] = f64::NAN;
            assert_eq!(net.fallback(&broken, SolveStatus::NumericalError, 0, 0).fallback, Fallback::Brake);
            // Tick 2: the estimate is fine again and even sits where the plan said, with the
            // plan's second input as if applied: the plan was interrupted, it is not re-applied
            // (the old chain applied its third move).
            let second = net.plan[1];
            let x2 = model.step(&x1, &second, 0.2, 1);
            let later = input_at(2, x2, second);
            let out = net.fallback(&later, SolveStatus::MaxIterations, 5, 0);
            assert_eq!(out.fallback, Fallback::Brake, "{:?}", model.structure());
        }
    }

    #[test]
    fn a_plan_whose_command_was_not_applied_is_not_continued() {
        // The plan's first move was not what the plant applied (a standby, a deadline miss):
        // the vehicle is not on the plan.
        let (mut net, mut input, _) = planned(models()[1], 3);
        input.applied_previous[1] += 1.0;
        assert_eq!(net.fallback(&input, SolveStatus::MaxIterations, 5, 0).fallback, Fallback::Brake);
    }

    #[test]
    fn a_plan_from_a_state_far_from_the_estimate_is_refused() {
        // ρ = 10 in the Q = 10⁴·I norm: a deviation of 0.1 (m, rad, m/s, rad/s) Euclidean.
        // Just inside it the plan is taken; 0.5 m off in x (‖e‖_Q = 50) it is refused.
        for model in models() {
            for (offset, expected) in [(0.099, Fallback::ShiftedPlan), (0.101, Fallback::Brake), (0.5, Fallback::Brake)]
            {
                let (mut net, mut input, _) = planned(model, 3);
                input.estimate[0] += offset;
                let out = net.fallback(&input, SolveStatus::MaxIterations, 5, 0);
                assert_eq!(out.fallback, expected, "{:?}, offset {offset}", model.structure());
            }
        }
    }

    #[test]
    fn a_plan_is_used_for_its_moves_only_never_past_nu_minus_1_ticks() {
        let model = models()[1];
        let (mut net, input, x1) = planned(model, 3);
        assert_eq!(net.fallback(&input, SolveStatus::MaxIterations, 5, 0).fallback, Fallback::ShiftedPlan);
        let second = net.plan[1];
        let x2 = model.step(&x1, &second, 0.2, 1);
        let out = net.fallback(&input_at(2, x2, second), SolveStatus::MaxIterations, 5, 0);
        assert_eq!((out.fallback, out.command), (Fallback::ShiftedPlan, net.plan[2]));
        // Tick 3: the plan has no move left, only its last input held → brake.
        let third = net.plan[2];
        let x3 = model.step(&x2, &third, 0.2, 1);
        assert_eq!(net.fallback(&input_at(3, x3, third), SolveStatus::MaxIterations, 5, 0).fallback, Fallback::Brake);
    }

    #[test]
    fn the_coupled_brake_takes_the_velocity_to_its_target_and_is_dissipative() {
        // τ = Kν̂ held over Ts on M ν̇ = τ − Dν must give ν(Ts) = e^{−Ts(2A + I/T_b)} ν̂,
        // A = M⁻¹D: both sides integrated by RK4 with 20 000 steps (error ~1e-16 per step on
        // rates ≤ 1/T_b + 2ρ(A) ≈ 1.5 /s), independent of the Van Loan exponential behind K;
        // 1e-10 relative. And K is symmetric negative definite (D is symmetric here).
        use nalgebra::Vector3;
        let p = PlantParameters::default();
        for (ts, t_b) in [(0.2, 1.0), (5.0, 1.0), (0.2, 100.0)] {
            let k = brake_gain(&p.mass, &p.damping, ts, t_b);
            let a = p.mass.try_inverse().unwrap() * p.damping;
            let nu0 = Vector3::new(0.5, -0.3, 0.2);
            let tau = k * nu0;
            let rk4 = |f: &dyn Fn(&Vector3<f64>) -> Vector3<f64>| {
                let steps = 20_000;
                let h = ts / steps as f64;
                let mut v = nu0;
                for _ in 0..steps {
                    let k1 = f(&v);
                    let k2 = f(&(v + k1 * (0.5 * h)));
                    let k3 = f(&(v + k2 * (0.5 * h)));
                    let k4 = f(&(v + k3 * h));
                    v += (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
                }
                v
            };
            let minv = p.mass.try_inverse().unwrap();
            let braked = rk4(&|v| minv * (tau - p.damping * v));
            let target = rk4(&|v| -(a * 2.0 + Matrix3::identity() / t_b) * v);
            assert!((braked - target).amax() <= 1e-10 * nu0.amax(), "Ts {ts}, T_b {t_b}: {braked} vs {target}");
            assert!((k - k.transpose()).amax() <= 1e-9 * k.amax(), "K symmetric: {k}");
            let eigen = nalgebra::SymmetricEigen::new((k + k.transpose()) * 0.5);
            assert!(eigen.eigenvalues.max() < 0.0, "K negative definite: {:?}", eigen.eigenvalues);
        }
        // In the net: the coupled brake opposes the velocity (νᵀτ < 0), also when scaled into
        // the limits, and keeps the direction of Kν̂.
        let net = SafetyNet::new(settings(9, 1), models()[1], None);
        for nu in [[0.5, -0.3, 0.2], [3.0, 2.0, -1.5]] {
            let x = state_from_parts([0.0; 3], nu);
            let tau = net.brake(&input_at(0, x, InputVector::zeros()));
            let v = InputVector::from(nu);
            assert!(v.dot(&tau) < 0.0, "{tau}");
            let raw = brake_gain(&p.mass, &p.damping, 0.2, 1.0) * v;
            assert!((tau.normalize() - raw.normalize()).amax() < 1e-12, "{tau} vs {raw}");
            assert!(tau[0].abs() <= 400.0 && tau[1].abs() <= 400.0 && tau[2].abs() <= 100.0);
        }
    }

    #[test]
    fn codes_and_names_round_trip() {
        for status in SolveStatus::ALL {
            for fallback in Fallback::ALL {
                assert_eq!(decode_status(status_code(status, fallback)), Some((status, fallback)));
                assert_eq!(parse_status(&status_name(status, fallback)), Some((status, fallback)));
            }
            assert_eq!(status_code(status, Fallback::None), status.code(), "old codes keep their meaning");
            assert_eq!(status_name(status, Fallback::None), status.name());
        }
        assert_eq!(status_name(SolveStatus::MaxIterations, Fallback::Qp), "max_iterations+qp");
        assert_eq!(parse_status("solved+none"), None);
        assert_eq!(decode_status(45), None);
    }
}
