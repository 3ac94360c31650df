//! The Lagrangian's gradient ∇L(U) = 2Jᵀρ − Gᵀy of the tracking problem in reverse mode: one
//! rollout that keeps every RK4 stage's A_c = ∂f/∂x, then one backward sweep of the discrete
//! adjoint (the chain rule through k₄…k₁ of every step, transposed; Griewank & Walther,
//! *Evaluating Derivatives*, 2nd ed., 2008, §3.2 — the reverse mode of the same map whose
//! forward mode [`ProcessModel::step_with_tangents`] is).
//!
//! Why: the real-time iteration's preparation differences ∇L in each component of x̂
//! ([`super::rebase`]), and the sweep's stage adjoints k̄ are what SQP's exact Hessian weights
//! the model's curvature by ([`super::hessian`]). From the Jacobian each ∇L costs the forward
//! tangents of all Nu blocks (O(N·Nu) 6×6·6×3 products); in reverse mode it costs one rollout
//! and O(N) 6×6 matrix–vector products, whatever Nu is.
//! The result is the same derivative of the same discrete predictor, to rounding.

use super::TrackingResiduals;
use crate::model::process::ProcessModel;
use crate::model::state::{InputMatrix, InputVector, R, StateMatrix, StateVector};
use nalgebra::{DVector, Matrix3};

/// The rollout's record for the backward sweep, sized once for the horizon.
#[derive(Debug, Clone)]
pub(super) struct AdjointWorkspace {
    /// A_c at the four RK4 stages of every substep of every step, in rollout order.
    stage_jacobians: Vec<StateMatrix>,
    /// u_i, i < N, as applied (pre-stabilized: fed back and saturated).
    inputs: Vec<InputVector>,
    /// Pre-stabilized: the channels of u_i that saturated (their derivative is zero).
    saturated: Vec<[bool; 3]>,
    /// ∂L/∂u_i through the rate and terminal rows (pre-stabilized u_j, j < Nu; u_{N−1}).
    input_adjoints: Vec<InputVector>,
    /// k̄ = ∂L/∂k at every stage, in rollout order (written by every backward sweep).
    pub(super) stage_adjoints: Vec<StateVector>,
    /// With tangents ([`TrackingResiduals::record_rollout`]): every stage's state s and its
    /// tangents ∂s/∂U_l (stage-major, then block l), for the exact Hessian ([`super::hessian`]).
    pub(super) stage_states: Vec<StateVector>,
    pub(super) stage_tangents: Vec<InputMatrix>,
    /// The running ∂x_i/∂U_l and this step's ∂u_i/∂U_l, per block.
    tangents: Vec<InputMatrix>,
    input_tangents: Vec<Matrix3<f64>>,
    /// W_q Ṡ_q's (ψ, u, v, r) rows per block: the exact Hessian's scratch.
    pub(super) weighted: Vec<nalgebra::SMatrix<f64, 4, 3>>,
}

impl AdjointWorkspace {
    pub(super) fn new(prediction: usize, substeps: usize, control: usize) -> Self {
        let stages = 4 * prediction * substeps.max(1);
        Self {
            stage_jacobians: vec![StateMatrix::zeros(); stages],
            inputs: vec![InputVector::zeros(); prediction],
            saturated: vec![[false; 3]; prediction],
            input_adjoints: vec![InputVector::zeros(); prediction],
            stage_adjoints: vec![StateVector::zeros(); stages],
            stage_states: vec![StateVector::zeros(); stages],
            stage_tangents: vec![InputMatrix::zeros(); stages * control],
            tangents: vec![InputMatrix::zeros(); control],
            input_tangents: vec![Matrix3::zeros(); control],
            weighted: vec![nalgebra::SMatrix::zeros(); control],
        }
    }
}

impl TrackingResiduals {
    /// ρ(U) into `r`, g(U) into `g` and ∇L = 2J(U)ᵀρ(U) − G(U)ᵀy into `gradient` (see the
    /// module docs). A rollout past the divergence bound gives NaN residuals and a NaN
    /// gradient, as [`Self::residual`] gives NaN residuals.
    pub(super) fn adjoint_gradient(
        &mut self,
        u: &DVector<f64>,
        y: &DVector<f64>,
        r: &mut DVector<f64>,
        g: &mut DVector<f64>,
        gradient: &mut DVector<f64>,
    ) {
        if !self.record_rollout(u, r, g, false) {
            gradient.fill(f64::NAN);
            return;
        }
        self.sweep_back(r, y, gradient);
    }

    /// The forward pass: the rollout of [`Self::residual`] (the same formula, stage by stage),
    /// keeping what the sweep needs; `with_tangents` also keeps every stage's state and its
    /// forward-mode tangents ∂s/∂U_l (the chain rule of [`ProcessModel::step_with_tangents`]
    /// and, pre-stabilized, of `step_with_input_tangents`, stage by stage). False if it diverged.
    pub(super) fn record_rollout(
        &mut self,
        u: &DVector<f64>,
        r: &mut DVector<f64>,
        g: &mut DVector<f64>,
        with_tangents: bool,
    ) -> bool {
        let s = self.settings;
        let (steps, nu, substeps) = (s.horizon.prediction, s.horizon.control, s.substeps);
        let h = s.ts / substeps as f64;
        let mut x = self.estimate;
        if with_tangents {
            self.adjoint.tangents.fill(InputMatrix::zeros());
        }
        for i in 0..steps {
            let (ui, saturated) =
                if self.feedback.is_some() { self.fed_back(u, i, &x) } else { (self.input(u, i), [false; 3]) };
            if self.feedback.is_some() && i < nu {
                self.planned[i] = ui;
            }
            self.adjoint.inputs[i] = ui;
            self.adjoint.saturated[i] = saturated;
            if with_tangents {
                self.input_tangents(i, &saturated);
            }
            for sub in 0..substeps {
                let base = 4 * (i * substeps + sub);
                let s1 = x;
                let (k1, a1) = self.model.derivative_and_jacobian(&s1, &ui);
                let s2 = x + k1 * (0.5 * h);
                let (k2, a2) = self.model.derivative_and_jacobian(&s2, &ui);
                let s3 = x + k2 * (0.5 * h);
                let (k3, a3) = self.model.derivative_and_jacobian(&s3, &ui);
                let s4 = x + k3 * h;
                let (k4, a4) = self.model.derivative_and_jacobian(&s4, &ui);
                self.adjoint.stage_jacobians[base..][..4].copy_from_slice(&[a1, a2, a3, a4]);
                if with_tangents {
                    self.adjoint.stage_states[base..][..4].copy_from_slice(&[s1, s2, s3, s4]);
                    self.stage_tangents(base, i.min(nu - 1), h);
                }
                x += (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
            }
            if self.diverged(&x) {
                r.fill(f64::NAN);
                return false;
            }
            self.write_state_rows(i + 1, &x, r);
            g[i] = x[R] + self.yaw_bias;
        }
        self.write_rate_rows(u, r);
        let last = self.adjoint.inputs[steps - 1];
        self.write_terminal_rows(&x, &last, r);
        true
    }

    /// ∂u_i/∂U_l for the blocks l ≤ block(i) that can have acted by step i (the others are
    /// zero): held, [l = block(i)] I; pre-stabilized, that minus K ∂x_i/∂U_l, with the
    /// saturated channels' rows zero.
    fn input_tangents(&mut self, i: usize, saturated: &[bool; 3]) {
        let block = i.min(self.settings.horizon.control - 1);
        for l in 0..=block {
            let mut d =
                if self.feedback.is_some() { -(self.gain * self.adjoint.tangents[l]) } else { Matrix3::zeros() };
            if l == block {
                d += Matrix3::identity();
            }
            for (c, &sat) in saturated.iter().enumerate() {
                if sat {
                    d.row_mut(c).fill(0.0);
                }
            }
            self.adjoint.input_tangents[l] = d;
        }
    }

    /// The stage tangents of one RK4 substep (stages `base`…`base + 3`, their Jacobians
    /// recorded) for the blocks l ≤ `block`, and the state tangents moved across it:
    /// ṡ₁ = ẋ, ṡ_q = ẋ + c_q k̇_{q−1}, k̇_q = A_q ṡ_q + B u̇, ẋ⁺ = ẋ + h/6 (k̇₁ + 2k̇₂ + 2k̇₃ + k̇₄).
    fn stage_tangents(&mut self, base: usize, block: usize, h: f64) {
        let nu = self.settings.horizon.control;
        let a = &self.adjoint.stage_jacobians[base..][..4];
        for l in 0..=block {
            let t = self.adjoint.tangents[l];
            let input = self.model.input_product(&self.adjoint.input_tangents[l]);
            let t1 = t;
            let d1 = self.model.jacobian_product(&a[0], &t1) + input;
            let t2 = t + d1 * (0.5 * h);
            let d2 = self.model.jacobian_product(&a[1], &t2) + input;
            let t3 = t + d2 * (0.5 * h);
            let d3 = self.model.jacobian_product(&a[2], &t3) + input;
            let t4 = t + d3 * h;
            let d4 = self.model.jacobian_product(&a[3], &t4) + input;
            for (q, tq) in [t1, t2, t3, t4].into_iter().enumerate() {
                self.adjoint.stage_tangents[(base + q) * nu + l] = tq;
            }
            self.adjoint.tangents[l] = t + (d1 + (d2 + d3) * 2.0 + d4) * (h / 6.0);
        }
    }

    /// The backward sweep: x̄_i = ∂L/∂x_i from x_N back to x_0, each step's ū_i into the
    /// gradient of the block that drives it (through the mask and −K when pre-stabilized).
    pub(super) fn sweep_back(&mut self, r: &DVector<f64>, y: &DVector<f64>, gradient: &mut DVector<f64>) {
        let s = self.settings;
        let (steps, substeps) = (s.horizon.prediction, s.substeps);
        let h = s.ts / substeps as f64;
        let b = self.model.input_jacobian();
        gradient.fill(0.0);
        self.seed_input_adjoints(r, gradient);
        let mut xbar = self.terminal_state_adjoint(r);
        for i in (0..steps).rev() {
            // Rows at x_{i+1}: its tracking rows and its limited output g_i = r_{i+1} + bias.
            for j in 0..6 {
                xbar[j] += 2.0 * r[6 * i + j] * self.sqrt_state_weight[j];
            }
            xbar[R] -= y[i];
            let mut ubar = self.adjoint.input_adjoints[i];
            for sub in (0..substeps).rev() {
                let stages = &self.adjoint.stage_jacobians[4 * (i * substeps + sub)..][..4];
                // x⁺ = x + h/6·(k₁ + 2k₂ + 2k₃ + k₄).
                let kbar4 = xbar * (h / 6.0);
                let mut kbar1 = kbar4;
                let mut kbar3 = xbar * (h / 3.0);
                let mut kbar2 = kbar3;
                // k_q = f(s_q, u): s̄_q = A_qᵀ k̄_q, ū += Bᵀ k̄_q, and s_q = x + c·k_{q−1}.
                let s4 = stages[3].tr_mul(&kbar4);
                ubar += b.tr_mul(&kbar4);
                kbar3 += s4 * h;
                let s3 = stages[2].tr_mul(&kbar3);
                ubar += b.tr_mul(&kbar3);
                kbar2 += s3 * (0.5 * h);
                let s2 = stages[1].tr_mul(&kbar2);
                ubar += b.tr_mul(&kbar2);
                kbar1 += s2 * (0.5 * h);
                let s1 = stages[0].tr_mul(&kbar1);
                ubar += b.tr_mul(&kbar1);
                xbar += s1 + s2 + s3 + s4;
                let base = 4 * (i * substeps + sub);
                self.adjoint.stage_adjoints[base..][..4].copy_from_slice(&[kbar1, kbar2, kbar3, kbar4]);
            }
            let block = i.min(s.horizon.control - 1);
            if self.feedback.is_some() {
                // u_i = sat(U_block − K(x_i − x̂)): a saturated channel passes nothing back.
                for (c, &sat) in self.adjoint.saturated[i].iter().enumerate() {
                    if sat {
                        ubar[c] = 0.0;
                    }
                }
                xbar -= self.gain.tr_mul(&ubar);
            }
            for c in 0..3 {
                gradient[3 * block + c] += ubar[c];
            }
        }
    }

    /// ∂L/∂u through the rate rows √R(u_j − u_{j−1}) (u_{−1} = u(k−1), fixed) and the terminal
    /// rows' input part: held inputs are U's blocks, straight into the gradient; pre-stabilized
    /// ones are the rollout's u_j, into `input_adjoints` for the sweep.
    fn seed_input_adjoints(&mut self, r: &DVector<f64>, gradient: &mut DVector<f64>) {
        let s = self.settings;
        let base = 6 * s.horizon.prediction;
        let fed_back = self.feedback.is_some();
        self.adjoint.input_adjoints.fill(InputVector::zeros());
        for j in 0..s.horizon.control {
            for c in 0..3 {
                let v = 2.0 * r[base + 3 * j + c] * self.sqrt_rate_weight[c];
                if fed_back {
                    self.adjoint.input_adjoints[j][c] += v;
                    if j > 0 {
                        self.adjoint.input_adjoints[j - 1][c] -= v;
                    }
                } else {
                    gradient[3 * j + c] += v;
                    if j > 0 {
                        gradient[3 * (j - 1) + c] -= v;
                    }
                }
            }
        }
        if let Some(zbar) = self.terminal_adjoint(r) {
            let last = s.horizon.prediction - 1;
            for c in 0..3 {
                self.adjoint.input_adjoints[last][c] += zbar[6 + c];
            }
        }
    }

    /// x̄_N from the terminal rows (zero without them).
    fn terminal_state_adjoint(&self, r: &DVector<f64>) -> StateVector {
        let mut xbar = StateVector::zeros();
        if let Some(zbar) = self.terminal_adjoint(r) {
            for j in 0..6 {
                xbar[j] = zbar[j];
            }
        }
        xbar
    }

    /// z̄ = Lᵀ(2ρ_terminal) for the terminal rows ρ = L z_N, L upper triangular; `None` when
    /// the tick carries no terminal cost.
    fn terminal_adjoint(&self, r: &DVector<f64>) -> Option<[f64; 9]> {
        let terminal = self.terminal.as_ref().filter(|_| self.terminal_active)?;
        let base = self.terminal_base();
        let l = terminal.factor();
        let mut zbar = [0.0; 9];
        for (k, slot) in zbar.iter_mut().enumerate() {
            *slot = (0..=k).map(|i| l[(i, k)] * 2.0 * r[base + i]).sum();
        }
        Some(zbar)
    }
}
