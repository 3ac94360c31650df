//! The terminal cost: the unconstrained infinite-horizon cost-to-go of the linearization at
//! the set-point, from the discrete algebraic Riccati equation (`mpc.terminal_cost = "dare"`).
//!
//! **The cost beyond N.** Every scheme weighs Δu, not u, so the state of the cost-to-go is
//! the velocity-form (augmented) state z = (x − x_s, u − u_s) ∈ ℝ⁹ with
//!   z⁺ = Ã z + B̃ Δu,   Ã = [A B; 0 I],   B̃ = [B; I],
//! stage cost ℓ(z, Δu) = zᵀ Q̃ z + Δuᵀ R Δu, Q̃ = diag(Q, 0), about the steady target
//! ([`super::SteadyTarget`]: x_s = (η_ref, 0), u_s = −Γ(ψ_ref) d̂). (A, B) are the controller
//! model's discretization (`model.discretization`) at rest, at the heading of the tick's own
//! linearization — ψ̂ for the successive linear MPC, the QP schemes and NMPC, the `fixed`
//! model's ψ̄ for the fixed linear MPC — so that V_f is the cost-to-go of the linear model the
//! prediction itself uses (at rest the heading enters A only through the rotation R(ψ) of the
//! kinematics, and, disturbed, ∂Γ(ψ)d̂/∂ψ). Near the set-point ψ̂ → ψ_ref and this is the
//! linearization at (x_s, u_s). Measured at a set-point 3× the chapter's distance (N = 9,
//! Nu = 3, seeds 1–3), linearizing at ψ_ref instead made linear MPC diverge on 2 of 3 seeds
//! (the earth-frame position error is converted into body thrust as if the vehicle already
//! pointed at ψ_ref); at ψ̂ it arrived on all three. Its optimal cost from z is
//! V(z) = zᵀ P z, P the stabilizing solution of
//!   P = Q̃ + ÃᵀPÃ − ÃᵀPB̃ (R + B̃ᵀPB̃)⁻¹ B̃ᵀPÃ,                              (DARE)
//! and the LQR move is Δu = −K z, K = (R + B̃ᵀPB̃)⁻¹B̃ᵀPÃ.
//!
//! **What is added to J.** J sums the state errors of x_1 … x_N and the moves Δu_0 … Δu_{N−1}
//! (zero after Nu). The infinite-horizon cost from tick k is J plus Σ_{j ≥ N} ℓ(z_{j+1}, Δu_j)
//! without z_N's own stage term, i.e. V(z_N) − z_Nᵀ Q̃ z_N. So the schemes add
//!   V_f(z_N) = ‖z_N‖²_{P_f},   P_f = P − Q̃ (positive definite, since Ã is invertible),
//!   z_N = (x_N − x_s, u_{N−1} − u_s),
//! which makes the weight of the last predicted state P instead of diag(Q, 0). With Nu = N
//! and no constraint active the finite-horizon problem on the linearization is then the
//! infinite-horizon one, and its first move is the LQR's −K z_0 (tested).
//!
//! **Why.** With the terminal cost the unconstrained infinite-horizon cost-to-go, the optimal
//! MPC cost is a Lyapunov function of the closed loop: V_N⁰(z⁺) ≤ V_N⁰(z) − ℓ(z, κ_N(z))
//! (Rawlings, Mayne & Diehl, *Model Predictive Control: Theory, Computation, and Design*,
//! 2nd ed., 2017, §2.5, Assumptions 2.14 and Theorem 2.19; the linear-quadratic case §2.5.3.1,
//! where V_f = ½ zᵀPz with P from the DARE satisfies the basic stability assumption with
//! equality). That holds exactly for the linear schemes on the linearization, where the
//! constraints are inactive; NMPC uses the same P, a local terminal cost in the sense of
//! Rawlings et al. §2.5.5 (valid in a neighbourhood of the set-point where the linearization
//! dominates). It is not a proof for the saturated, mismatched closed loop; it removes the
//! short horizon's myopia (N = 9 sees 1.8 s of a manoeuvre that takes 10 s).
//!
//! **Solution.** The structure-preserving doubling algorithm (SDA; Chu, Fan & Lin, "A
//! structure-preserving doubling algorithm for continuous-time algebraic Riccati equations",
//! Linear Algebra Appl. 396, 2005, and for the DARE Lin & Xu, "Convergence analysis of
//! structure-preserving doubling algorithms for Riccati-type matrix equations", SIAM J.
//! Matrix Anal. Appl. 28(1), 2006, Theorem 3.1): with A₀ = Ã, G₀ = B̃R⁻¹B̃ᵀ, H₀ = Q̃,
//!   W_k = I + G_k H_k,  A_{k+1} = A_k W_k⁻¹ A_k,  G_{k+1} = G_k + A_k W_k⁻¹ G_k A_kᵀ,
//!   H_{k+1} = H_k + A_kᵀ H_k W_k⁻¹ A_k,
//! H_k → P quadratically, limsup ‖H_k − P‖^{1/2^k} ≤ ρ(Ã − B̃K)², whenever (Ã, B̃) is
//! stabilizable and (Q̃^{1/2}, Ã) detectable. Both hold for this model when Q weighs x, y and
//! ψ (validated): [A − I, B] has full row rank (the ν rows carry M⁻¹ through B, the η rows
//! R(ψ) through A), so the augmented pair is stabilizable whenever (A, B) is, and (A, B) is
//! controllable (τ drives ν, ν drives η); an unobservable mode would need η ≡ 0, hence ν = 0,
//! hence Bw = 0, w = 0. A_k → 0 at the same rate, which the stop requires; the solution is
//! accepted only if the DARE's residual is below [`RESIDUAL_TOLERANCE`] relative to ‖P‖.
//!
//! **When it applies.** At a tick whose reference is at rest (ν_ref = 0: every set-point with
//! `scenario.setpoint_velocity` = 0). A line or circle (and a set-point with a velocity) is
//! not an equilibrium at rest, its Δu-form cost-to-go is not a function of z_N alone, and
//! those ticks carry no terminal cost (the problem is the chapter's). P depends on the
//! linearization's heading and on d̂: it is recomputed only when either changes (for the
//! `fixed` model once; otherwise at every tick whose heading estimate moved), on the stack
//! (no allocation).

use super::MpcSettings;
use crate::model::control_model::ControlModel;
use crate::model::discretize::{Discretization, discretize};
use crate::model::process::ProcessModel;
use crate::model::state::{InputMatrix, InputVector, PSI, StateMatrix, StateVector, U};
use nalgebra::{Matrix3, SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// A 9×9 matrix on the augmented state z = (x − x_s, u − u_s).
pub type AugmentedMatrix = SMatrix<f64, 9, 9>;
/// B̃ (9×3).
pub type AugmentedInput = SMatrix<f64, 9, 3>;
/// K (3×9).
pub type AugmentedGain = SMatrix<f64, 3, 9>;
/// z (9).
pub type AugmentedVector = SVector<f64, 9>;

/// The DARE's residual ‖P − (Q̃ + ÃᵀPÃ − ÃᵀPB̃(R + B̃ᵀPB̃)⁻¹B̃ᵀPÃ)‖_max / ‖P‖_max above which a
/// solution is rejected.
pub const RESIDUAL_TOLERANCE: f64 = 1e-10;
/// The doubling iterations' cap: the error after k iterations is O(ρ^{2^k}), so 64 would
/// resolve even ρ = 1 − 1e-15.
pub const MAX_DOUBLINGS: u32 = 64;

/// `mpc.terminal_cost`: what is added to J for the cost beyond the horizon.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TerminalCostKind {
    /// Nothing (the chapter's).
    None,
    /// ‖z_N‖²_{P − Q̃} with P from the DARE of the linearization at the set-point.
    #[default]
    Dare,
}

impl TerminalCostKind {
    /// The name used in files.
    pub fn name(self) -> &'static str {
        match self {
            TerminalCostKind::None => "none",
            TerminalCostKind::Dare => "dare",
        }
    }
}

/// The stabilizing solution of the DARE and its LQR gain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Riccati {
    /// P (9×9, symmetric positive definite).
    pub p: AugmentedMatrix,
    /// K = (R + B̃ᵀPB̃)⁻¹B̃ᵀPÃ.
    pub gain: AugmentedGain,
    /// Doubling iterations taken.
    pub iterations: u32,
    /// The relative residual of P.
    pub residual: f64,
}

/// (Ã, B̃) = ([A B; 0 I], [B; I]) of the velocity-form model.
pub fn augmented(a: &StateMatrix, b: &InputMatrix) -> (AugmentedMatrix, AugmentedInput) {
    let mut at = AugmentedMatrix::zeros();
    at.fixed_view_mut::<6, 6>(0, 0).copy_from(a);
    at.fixed_view_mut::<6, 3>(0, 6).copy_from(b);
    at.fixed_view_mut::<3, 3>(6, 6).copy_from(&Matrix3::identity());
    let mut bt = AugmentedInput::zeros();
    bt.fixed_view_mut::<6, 3>(0, 0).copy_from(b);
    bt.fixed_view_mut::<3, 3>(6, 0).copy_from(&Matrix3::identity());
    (at, bt)
}

/// The right-hand side of the DARE at P: Q + AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA, and the gain K.
pub fn riccati_map(
    a: &AugmentedMatrix,
    b: &AugmentedInput,
    q: &AugmentedMatrix,
    r: &Matrix3<f64>,
    p: &AugmentedMatrix,
) -> Option<(AugmentedMatrix, AugmentedGain)> {
    let pb = p * b;
    let s = r + b.transpose() * pb;
    let gain: AugmentedGain = s.cholesky()?.solve(&(pb.transpose() * a));
    let next = q + a.transpose() * p * a - a.transpose() * pb * gain;
    Some(((next + next.transpose()) * 0.5, gain))
}

/// Solves the DARE of (a, b) with weights q (PSD) and r (PD) by the doubling algorithm (see
/// the module docs). `None` if an iteration meets a singular W_k or a non-finite number, if
/// A_k does not vanish within [`MAX_DOUBLINGS`] (no stabilizing solution), or if the residual
/// of the result is above [`RESIDUAL_TOLERANCE`].
pub fn solve_dare(a: &AugmentedMatrix, b: &AugmentedInput, q: &AugmentedMatrix, r: &Matrix3<f64>) -> Option<Riccati> {
    let identity = AugmentedMatrix::identity();
    let r_inverse = r.cholesky()?.inverse();
    let mut ak = *a;
    let mut gk = b * r_inverse * b.transpose();
    let mut hk = *q;
    let scale = a.amax().max(1.0);
    let mut iterations = 0;
    loop {
        if iterations == MAX_DOUBLINGS {
            return None;
        }
        iterations += 1;
        let lu = (identity + gk * hk).lu();
        let w_a = lu.solve(&ak)?;
        let w_g = lu.solve(&gk)?;
        let next_a = ak * w_a;
        let next_g = gk + ak * w_g * ak.transpose();
        let next_h = hk + ak.transpose() * hk * w_a;
        let change = (next_h - hk).amax();
        ak = next_a;
        gk = (next_g + next_g.transpose()) * 0.5;
        hk = (next_h + next_h.transpose()) * 0.5;
        if !(ak.iter().chain(gk.iter()).chain(hk.iter()).all(|v| v.is_finite())) {
            return None;
        }
        // ‖A_k‖ = O(ρ^{2^k}) and ‖H_k − P‖ = O(ρ^{2^{k+1}}): A_k at 1e-9 leaves H_k at rounding.
        if ak.amax() <= 1e-9 * scale && change <= 1e-13 * hk.amax() {
            break;
        }
    }
    let (mapped, gain) = riccati_map(a, b, q, r, &hk)?;
    let residual = (hk - mapped).amax() / hk.amax();
    (residual <= RESIDUAL_TOLERANCE).then_some(Riccati { p: hk, gain, iterations, residual })
}

/// diag(Q, 0) of the augmented state.
fn augmented_weight(q: &[f64; 6]) -> AugmentedMatrix {
    let mut w = AugmentedMatrix::zeros();
    for (i, &v) in q.iter().enumerate() {
        w[(i, i)] = v;
    }
    w
}

/// The terminal cost of one controller: P_f = P − Q̃ and its square-root factor for the steady
/// target of the current reference and disturbance, cached (see the module docs).
#[derive(Debug, Clone)]
pub struct TerminalCost {
    model: ControlModel,
    q: AugmentedMatrix,
    r: Matrix3<f64>,
    ts: f64,
    discretization: Discretization,
    /// (heading, d̂) the weight was computed for.
    key: Option<(f64, InputVector)>,
    /// Whether the DARE at `key` was solved.
    solved: bool,
    riccati: Option<Riccati>,
    weight: AugmentedMatrix,
    factor: AugmentedMatrix,
    steady_input: InputVector,
}

impl TerminalCost {
    /// The terminal cost of `settings` for `model` (`None` with `mpc.terminal_cost = "none"`).
    pub fn new(settings: &MpcSettings, model: &ControlModel) -> Option<Self> {
        (settings.terminal_cost == TerminalCostKind::Dare).then(|| Self {
            model: model.with_disturbance(&InputVector::zeros()),
            q: augmented_weight(&settings.state_weight),
            r: Matrix3::from_diagonal(&InputVector::from(settings.input_rate_weight)),
            ts: settings.ts,
            discretization: settings.discretization,
            key: None,
            solved: false,
            riccati: None,
            weight: AugmentedMatrix::zeros(),
            factor: AugmentedMatrix::zeros(),
            steady_input: InputVector::zeros(),
        })
    }

    /// Prepares the weight for a tick with x_ref = `reference`, the linearization at rest at
    /// `heading` (rad) and d̂ = `disturbance`; true if this tick carries the terminal cost (the
    /// reference is at rest and the DARE is solved). Solves the DARE only when `heading` or d̂
    /// changed since the last call.
    pub fn update(&mut self, reference: &StateVector, heading: f64, disturbance: &InputVector) -> bool {
        if reference.fixed_rows::<3>(U).iter().any(|&v| v != 0.0) {
            return false;
        }
        let key = (heading, *disturbance);
        if self.key != Some(key) {
            self.key = Some(key);
            self.solve(reference, heading, disturbance);
        }
        self.steady_input = super::SteadyTarget::new(reference, disturbance).input;
        self.solved
    }

    fn solve(&mut self, reference: &StateVector, heading: f64, disturbance: &InputVector) {
        // The equilibrium at rest at `heading` under d̂ (ν = 0, τ = −Γ(heading) d̂).
        let mut at = *reference;
        at[PSI] = heading;
        let rest = super::SteadyTarget::new(&at, disturbance);
        let model = self.model.with_disturbance(disturbance);
        let (f0, a_c) = model.derivative_and_jacobian(&rest.state, &rest.input);
        let d = discretize(&a_c, &model.input_jacobian(), &f0, self.ts, self.discretization);
        let (a, b) = augmented(&d.a, &d.b);
        self.riccati = solve_dare(&a, &b, &self.q, &self.r);
        self.solved = false;
        let Some(riccati) = self.riccati else { return };
        self.weight = riccati.p - self.q;
        self.weight = (self.weight + self.weight.transpose()) * 0.5;
        let Some(chol) = self.weight.cholesky() else { return };
        self.factor = chol.l().transpose();
        self.solved = true;
    }

    /// P_f = P − diag(Q, 0) of the last [`Self::update`].
    pub fn weight(&self) -> &AugmentedMatrix {
        &self.weight
    }

    /// L, upper triangular, with LᵀL = P_f: the terminal residual rows are L z_N.
    pub fn factor(&self) -> &AugmentedMatrix {
        &self.factor
    }

    /// u_s = −Γ(ψ_ref) d̂ (N, N, N·m).
    pub fn steady_input(&self) -> &InputVector {
        &self.steady_input
    }

    /// The DARE's solution of the last [`Self::update`] (`None` if it failed).
    pub fn riccati(&self) -> Option<&Riccati> {
        self.riccati.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn double_integrators_are_stabilized() {
        // Decoupled double integrators, (x, v)⁺ = (x + 0.1 v, v + 0.1 u) per channel, in
        // velocity form: the solution satisfies its own equation and stabilizes the loop.
        let a = StateMatrix::identity();
        let mut b = InputMatrix::zeros();
        let mut a = a;
        for i in 0..3 {
            a[(i, i + 3)] = 0.1;
            b[(i + 3, i)] = 0.1;
        }
        let (at, bt) = augmented(&a, &b);
        let q = augmented_weight(&[1.0; 6]);
        let r = Matrix3::identity();
        let sol = solve_dare(&at, &bt, &q, &r).expect("solvable");
        assert!(sol.residual <= 1e-12, "{}", sol.residual);
        // ρ(A − BK)^k ≤ ‖(A − BK)^k‖: a power below 1 in norm proves ρ < 1.
        let closed = at - bt * sol.gain;
        let power = (0..200).fold(AugmentedMatrix::identity(), |m, _| m * closed);
        assert!(power.norm() < 1e-3, "{}", power.norm());
    }

    #[test]
    fn an_undetectable_pair_has_no_stabilizing_solution() {
        // Q = 0: the integrators are unobservable on the unit circle, A_k never vanishes.
        let a = StateMatrix::identity();
        let b = InputMatrix::identity() * 0.1;
        let (at, bt) = augmented(&a, &b);
        assert!(solve_dare(&at, &bt, &AugmentedMatrix::zeros(), &Matrix3::identity()).is_none());
    }
}
