//! The fallback chain every scheme shares, for a tick whose solve failed — any status but
//! `solved`, or a non-finite number anywhere in the answer or the input:
//!
//! 1. **`qp`** — the exact active-set solution of the same QP (MPC-RNN only: the network's QP
//!    solved by [`crate::control::qp::ActiveSetSolver`]);
//! 2. **`shifted_plan`** — the last solved plan (its inputs clipped to the actuator limits)
//!    shifted by the ticks since it was made, if it is still valid: made at most N − 1 ticks
//!    ago, every remaining input within the rate limits (if any) of the one before, and the
//!    controller model, rolled out from x̂(k) under it, keeps |r| ≤ r_max over what is left of
//!    its horizon;
//! 3. **`brake`** — the constant τ that, held over the tick as the plant holds it (ZOH),
//!    takes each velocity of the controller model (m ν̇ = τ − dν per axis, mass
//!    M = diag(m_u, m_v, m_r), damping D = diag(d_u, d_v, d_r)) from ν̂ to β ν̂ with
//!    β = e^{−Ts(2d/m + 1/T_b)}, T_b = [`MpcSettings::brake_time_constant`]:
//!    τ = m e^{−aTs}·(e^{−Ts(a + 1/T_b)} − 1) / (Ts φ) · ν̂, a = d/m, φ = (1 − e^{−aTs})/(aTs),
//!    clipped to the actuator limits (τ = 0 where ν̂ is not finite). For Ts ≪ T_b it is the
//!    continuous brake τ = −(D + M/T_b)ν̂ (m ν̇ = −(2d + m/T_b)ν: twice the vehicle's own
//!    damping plus the decay e^{−t/T_b}); unlike that, it never reverses or speeds up a
//!    velocity for any T_b and Ts (0 < β < e^{−aTs}), where the continuous form held over a
//!    tick reverses it once Ts > T_b and amplifies it once Ts > 2T_b. τ = −Dν̂ alone only
//!    doubles the vehicle's own damping (time constants 6.5 s in surge, 2.8 s in yaw): too
//!    weak to stop a vehicle that a failed solve left spinning, which the Munk moment
//!    (m_v − m_u)uv keeps feeding from surge and sway.
//!
//! With a disturbance estimate d̂ (`estimator.disturbance = "input"`) the plan's rollout
//! predicts with it and the brake adds the feed-forward −Γ(ψ̂) d̂ that holds the vehicle
//! against it ([`SafetyNet::brake`]); the brake's dissipativity argument below then holds for
//! the forces beyond the estimated disturbance.
//!
//! u(k−1) is never held on: a plan expires after N − 1 ticks, and the brake does not depend
//! on the last command. The brake is dissipative for the true vehicle too: its kinetic energy
//! T = ½νᵀMν obeys Ṫ = νᵀτ − νᵀDν (C(ν) does no work), and each component of the brake has
//! the sign opposite to its velocity, so νᵀτ ≤ 0 whenever ν̂ has ν's signs.
//!
//! The level of each tick is reported beside the solver's status ([`ControlOutput::fallback`],
//! `trajectory.csv`'s `status` column as `<status>+<level>`, e.g. `max_iterations+qp`, and
//! [`status_code`] on the wire).

use super::{ControlInput, ControlOutput, MpcSettings, SolveStatus};
use crate::model::control_model::ControlModel;
use crate::model::process::ProcessModel;
use crate::model::state::{InputVector, R, U};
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

/// Levels 2 and 3 of the chain, and the plan they need: each controller records its solved
/// plan here and asks for a command when its own solve (and level 1, where it has one) failed.
#[derive(Debug, Clone)]
pub struct SafetyNet {
    settings: MpcSettings,
    model: ControlModel,
    rate_limit: Option<[f64; 3]>,
    /// U_0 … U_{Nu−1}, absolute inputs (N, N, N·m) of the last solved plan.
    plan: Vec<InputVector>,
    /// Ticks since the plan was made (0: this tick's); `None` without a plan.
    age: Option<usize>,
}

impl SafetyNet {
    /// A net for the settings' horizon; `rate_limit` as in the scheme's QP (if any).
    pub fn new(settings: MpcSettings, model: ControlModel, rate_limit: Option<[f64; 3]>) -> Self {
        Self { settings, model, rate_limit, plan: vec![InputVector::zeros(); settings.horizon.control], age: None }
    }

    /// Records the plan solved this tick from its moves ΔU (3·Nu values, relative to the applied
    /// u(k−1)).
    pub fn record_moves(&mut self, applied_previous: &InputVector, moves: &[f64]) {
        let mut u = *applied_previous;
        for (j, slot) in self.plan.iter_mut().enumerate() {
            u += InputVector::new(moves[3 * j], moves[3 * j + 1], moves[3 * j + 2]);
            *slot = self.settings.limits.saturate(&u);
        }
        self.age = self.plan.iter().all(|u| u.iter().all(|v| v.is_finite())).then_some(0);
    }

    /// Records the plan solved this tick as absolute inputs U (3·Nu values).
    pub fn record_inputs(&mut self, inputs: &[f64]) {
        for (j, slot) in self.plan.iter_mut().enumerate() {
            *slot =
                self.settings.limits.saturate(&InputVector::new(inputs[3 * j], inputs[3 * j + 1], inputs[3 * j + 2]));
        }
        self.age = self.plan.iter().all(|u| u.iter().all(|v| v.is_finite())).then_some(0);
    }

    /// Forgets the plan (a reset).
    pub fn forget(&mut self) {
        self.age = None;
    }

    /// The output after a failed solve with `status`: the shifted plan if valid, else the
    /// brake. `iterations` and `solve_ns` are the failed solver's.
    pub fn fallback(
        &mut self,
        input: &ControlInput,
        status: SolveStatus,
        iterations: u32,
        solve_ns: u64,
    ) -> ControlOutput {
        let (command, fallback) = match self.shifted_plan(input) {
            Some(u) => (u, Fallback::ShiftedPlan),
            None => (self.brake(input), Fallback::Brake),
        };
        ControlOutput { command, iterations, status, fallback, solve_ns }
    }

    /// Level 2: the plan's input for this tick, if the plan is still valid (module docs).
    fn shifted_plan(&mut self, input: &ControlInput) -> Option<InputVector> {
        let age = self.age? + 1;
        let (n, nu) = (self.settings.horizon.prediction, self.settings.horizon.control);
        if age >= n {
            self.age = None;
            return None;
        }
        self.age = Some(age);
        let current = self.plan[age.min(nu - 1)];
        let mut previous = input.applied_previous;
        for j in age..nu.max(age + 1) {
            let u = self.plan[j.min(nu - 1)];
            // Within the amplitude limits by construction: every plan entry was saturated.
            let gentle = self.rate_limit.is_none_or(|r| (0..3).all(|c| (u[c] - previous[c]).abs() <= r[c]));
            if !gentle {
                return None;
            }
            previous = u;
        }
        let mut x = input.estimate;
        let model = self.model.with_disturbance(&input.disturbance);
        for i in age..n {
            let u = self.plan[i.min(nu - 1)];
            x = model.step(&x, &u, self.settings.ts, self.settings.substeps);
            if x[R].is_nan() || x[R].abs() > self.settings.yaw_rate_max {
                return None;
            }
        }
        Some(current)
    }

    /// Level 3: the braking command of the module's point 3 (0 where ν̂ is not finite), plus,
    /// with a disturbance estimate d̂ ≠ 0, the feed-forward −Γ(ψ̂) d̂ that cancels it (the
    /// input u_s of the steady-state target at the current heading, [`super::SteadyTarget`]):
    /// without it a vehicle braked in a current drifts with it.
    pub fn brake(&self, input: &ControlInput) -> InputVector {
        let p = self.model.parameters();
        let (ts, t_b) = (self.settings.ts, self.settings.brake_time_constant);
        let tau = InputVector::from_fn(|c, _| {
            let v = input.estimate[U + c];
            let (m, a) = (p.mass[c], p.damping[c] / p.mass[c]);
            let x = a * ts;
            // φ = (1 − e^{−x})/x, → 1 as the damping vanishes.
            let phi = if x > 1e-12 { -(-x).exp_m1() / x } else { 1.0 };
            let gain = m * (-x).exp() * (-ts * (a + 1.0 / t_b)).exp_m1() / (ts * phi);
            if v.is_finite() { gain * v } else { 0.0 }
        });
        if input.disturbance.iter().all(|&d| d == 0.0) {
            return self.settings.limits.saturate(&tau);
        }
        let hold = super::SteadyTarget::new(&input.estimate, &input.disturbance).input;
        self.settings.limits.saturate(&(tau + hold))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
