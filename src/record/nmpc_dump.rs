//! `--dump-nmpc`: one JSON object per tick with everything needed to rebuild that tick's NMPC
//! problem without auvmpc's code — so that another solver (`scripts/nmpc_reference.py`:
//! CasADi + IPOPT) can re-solve it and compare its cost with ours. The problem
//! ([`crate::control::nmpc::problem`]) it describes:
//!
//! ```text
//! min_U  Φ(U) = Σ_{i=1..N} ‖√Q (x_i − x_ref,i)‖² + Σ_{j=0..Nu−1} ‖√R (u_j − u_{j−1})‖²
//!               + Σ_{i=1..N} (ρ₁ v_i + ρ₂ v_i²) + T(x_N, u_{N−1})
//! s.t.   lower ≤ U_j ≤ upper                      (each block U_j ∈ ℝ³, j < Nu)
//!        x_0 = x̂(k),  x_{i+1} = RK4^substeps(x_i, u_i) over Ts
//!        M ν̇ + C(ν)ν + Dν = u + Γ(ψ) d̂,  η̇ = R(ψ)ν
//!        u_i = U_{min(i, Nu−1)}                    (held), or
//!        u_i = sat(U_{min(i, Nu−1)} − K (x_i − x̂(k)))   (pre-stabilized; ψ difference not wrapped)
//!        v_i = max(0, |r_i + b| − r_max)           (b the yaw-rate bias; hard: v_i = 0 required)
//! ```
//!
//! with u_{−1} = u(k−1), C(ν) = [[0, 0, −(m₂₂v + m₂₃r)], [0, 0, m₁₁u], [m₂₂v + m₂₃r, −m₁₁u, 0]]
//! (eq. 3.19 for a diagonal M), Γ(ψ) = diag(Rᵀ₂(ψ), 1) (d̂ = (d_X, d_Y) earth-frame force and
//! d_N body moment, [`crate::model::control_model`]), x_ref,i as the solver used them (ψ on the
//! branch it compared with, no wrapping), and T the terminal cost ‖(x_N − x_s, u_{N−1} − u_s)‖²_P
//! when `terminal` is present. The README's *Running a closed loop* lists the keys.
//!
//! A debug dump: the record is built per tick with allocations, outside the controller.

use crate::control::SolveStatus;
use crate::control::nmpc::Nmpc;
use crate::model::state::InputVector;
use serde::{Deserialize, Serialize};
use std::io::{self, Write};

/// The pre-stabilizing feedback of the rollout: u_i = sat(U_block − K(x_i − x̂)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DumpedFeedback {
    /// K(ψ̂(k)), 3×6 rows (N per m, N per rad, N per m/s, N·m per rad/s …).
    pub gain: [[f64; 6]; 3],
    /// The saturation's lower limits (N, N, N·m).
    pub saturation_lower: [f64; 3],
    /// The saturation's upper limits (N, N, N·m).
    pub saturation_upper: [f64; 3],
}

/// A terminal cost ‖(x_N − x_s, u_{N−1} − u_s)‖²_P (9 stacked errors, ψ not wrapped: x_s is on
/// the branch the solver compared with).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DumpedTerminal {
    /// P, 9×9 rows, symmetric positive semidefinite.
    pub weight: Vec<Vec<f64>>,
    /// x_s (m, m, rad, m/s, m/s, rad/s).
    pub state: [f64; 6],
    /// u_s (N, N, N·m).
    pub input: [f64; 3],
}

/// One tick's NMPC problem, the point the solver started from, and where it ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NmpcProblemRecord {
    /// k.
    pub tick: u64,
    /// Which solver (`nmpc.method`).
    pub method: String,
    /// Ts (s).
    pub ts: f64,
    /// RK4 substeps per Ts of the rollout.
    pub substeps: usize,
    /// N.
    pub horizon: usize,
    /// Nu.
    pub control_horizon: usize,
    /// diag(Q) on (x, y, ψ, u, v, r) errors.
    pub state_weight: [f64; 6],
    /// diag(R) on (Δτ_X, Δτ_Y, Δτ_N).
    pub input_rate_weight: [f64; 3],
    /// M (kg, kg·m, kg·m²), 3×3 rows.
    pub mass: [[f64; 3]; 3],
    /// D (N·s/m …), 3×3 rows.
    pub damping: [[f64; 3]; 3],
    /// d̂(k) = (d_X N, d_Y N earth frame, d_N N·m body frame), acting through Γ(ψ).
    pub disturbance: [f64; 3],
    /// x̂(k) = x_0.
    pub estimate: [f64; 6],
    /// x_ref,1 … x_ref,N as the tracking rows used them.
    pub references: Vec<[f64; 6]>,
    /// u(k−1), the applied input (N, N, N·m).
    pub applied_previous: [f64; 3],
    /// b, added to each predicted yaw rate of the limit (rad/s).
    pub yaw_rate_bias: f64,
    /// r_max (rad/s).
    pub yaw_rate_max: f64,
    /// ρ₁ (per rad/s).
    pub yaw_rate_l1_penalty: f64,
    /// ρ₂ (per (rad/s)²).
    pub yaw_rate_penalty: f64,
    /// Hard limits |r_i + b| ≤ r_max instead of the penalty (Φ still carries the penalty).
    pub yaw_rate_hard: bool,
    /// The box's lower limits of every block U_j (N, N, N·m).
    pub lower: [f64; 3],
    /// The box's upper limits.
    pub upper: [f64; 3],
    /// The pre-stabilizing feedback, `null` when the inputs are held.
    pub prestabilized: Option<DumpedFeedback>,
    /// The terminal cost, `null` without one.
    pub terminal: Option<DumpedTerminal>,
    /// U⁰ (3·Nu values), as the solver began (before clamping into the box).
    pub warm_start: Vec<f64>,
    /// U where the solver ended (its result also when the solve failed and a fallback acted).
    pub solution: Vec<f64>,
    /// Φ(solution) as the solver computes it ([`crate::control::nmpc::TrackingResiduals::merit`]).
    pub merit: f64,
    /// How the solve ended.
    pub status: String,
    /// Its iterations.
    pub iterations: u32,
    /// Whether a global safeguard replaced the warm-started solution this tick; `null` when
    /// the method has none.
    pub safeguard: Option<bool>,
    /// τ(k), the command the controller answered (a fallback's after a failed solve).
    pub command: [f64; 3],
}

fn vector3(v: &InputVector) -> [f64; 3] {
    [v[0], v[1], v[2]]
}

/// The record of the tick `nmpc` solved last, which ended with `status` after `iterations` and
/// answered `command`.
pub fn nmpc_record(
    tick: u64,
    nmpc: &Nmpc,
    status: SolveStatus,
    iterations: u32,
    command: &InputVector,
) -> NmpcProblemRecord {
    let problem = nmpc.problem();
    let settings = problem.settings();
    let model = problem.model();
    // The controllers' M and D as full matrices (diag(m), diag(d) for the diagonal model).
    let matrix3 = |m: &nalgebra::Matrix3<f64>| std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]));
    let weights = settings.yaw_rate.weights;
    let mut evaluated = problem.clone();
    let merit = evaluated.merit(nmpc.decision(), weights);
    NmpcProblemRecord {
        tick,
        method: nmpc.method().to_owned(),
        ts: settings.ts,
        substeps: settings.substeps,
        horizon: settings.horizon.prediction,
        control_horizon: settings.horizon.control,
        state_weight: settings.state_weight,
        input_rate_weight: settings.input_rate_weight,
        mass: matrix3(&model.mass_matrix()),
        damping: matrix3(&model.damping_matrix()),
        disturbance: vector3(model.disturbance()),
        estimate: std::array::from_fn(|i| problem.estimate()[i]),
        references: (1..=settings.horizon.prediction)
            .map(|i| std::array::from_fn(|j| problem.reference_for(i)[j]))
            .collect(),
        applied_previous: vector3(problem.applied_previous()),
        yaw_rate_bias: problem.yaw_bias(),
        yaw_rate_max: settings.yaw_rate_max,
        yaw_rate_l1_penalty: weights.l1,
        yaw_rate_penalty: weights.quadratic,
        yaw_rate_hard: settings.yaw_rate.hard,
        lower: vector3(&settings.limits.lower),
        upper: vector3(&settings.limits.upper),
        prestabilized: problem.gain().map(|k| DumpedFeedback {
            gain: std::array::from_fn(|r| std::array::from_fn(|c| k[(r, c)])),
            saturation_lower: vector3(&settings.limits.lower),
            saturation_upper: vector3(&settings.limits.upper),
        }),
        terminal: None,
        warm_start: nmpc.warm_start().iter().copied().collect(),
        solution: nmpc.decision().iter().copied().collect(),
        merit,
        status: status.name().to_owned(),
        iterations,
        safeguard: nmpc.has_safeguard().then(|| nmpc.safeguard_acted()),
        command: vector3(command),
    }
}

/// Writes records as JSON lines.
#[derive(Debug)]
pub struct NmpcDumpWriter<W: Write> {
    out: W,
}

impl<W: Write> NmpcDumpWriter<W> {
    /// A writer over `out`.
    pub fn new(out: W) -> Self {
        Self { out }
    }

    /// Appends one record and flushes.
    pub fn write(&mut self, record: &NmpcProblemRecord) -> io::Result<()> {
        serde_json::to_writer(&mut self.out, record)?;
        writeln!(self.out)?;
        self.out.flush()
    }
}
