//! The exact curvature of the tracking problem's Lagrangian L(U) = ‖ρ(U)‖² − yᵀg(U), by the
//! second-order adjoint.
//!
//! Every residual and limited output is affine in the predicted states and inputs (the
//! tracking rows √Q(x_i − x_ref), the yaw rates g_i = r_{i+1} + bias, the rate rows, the
//! terminal rows L z_N), and the inputs are affine in U and the states (held, or
//! sat(U − K(x − x̂)), piecewise affine). So the only curvature is that of the stage equations
//! k_q = f(s_q, u) of the RK4 rollout, and
//!
//!   ∇²L = 2JᵀJ + S,   S = Σ_q Ṡ_qᵀ ∇²ₛ(k̄_qᵀ f)(s_q) Ṡ_q,
//!
//! with Ṡ_q = ∂s_q/∂U the forward-mode tangents of stage q and k̄_q = ∂L/∂k_q its reverse-mode
//! adjoint (Griewank & Walther, *Evaluating Derivatives*, 2nd ed., 2008, §5.3 and ch. 10: the
//! Hessian of a composite function is the Jacobians' Gauss–Newton part plus the adjoint-
//! weighted curvature of each elemental function, here each stage of each step). Saturated
//! channels have zero derivative and no curvature (almost everywhere), as in the first-order
//! sweep. ∇²ₛ(λᵀf) is the model's own ([`ControlModel::weighted_hessian`]): f is affine in
//! (x, y) and τ, so only its (ψ, u, v, r) block is nonzero.
//!
//! Why: SQP's Newton Hessian by forward differences of ∇L costs n + 1 rollouts and sweeps
//! and carries the differences' error (√ε relative); this costs one rollout with tangents,
//! one sweep and a 4×4 product per stage, and is exact to rounding.
//!
//! [`ControlModel::weighted_hessian`]: crate::model::control_model::ControlModel::weighted_hessian

use super::TrackingResiduals;
use crate::model::control_model::CURVED;
use crate::model::state::PSI;
use nalgebra::{DMatrix, DVector, Matrix3, SMatrix};

/// The (ψ, u, v, r) rows of a 6×3 tangent block.
type CurvedRows = SMatrix<f64, 4, 3>;

// The curved components are the contiguous rows PSI…PSI+3 of the state.
const _: () = assert!(CURVED[0] == PSI && CURVED[1] == PSI + 1 && CURVED[2] == PSI + 2 && CURVED[3] == PSI + 3);

impl TrackingResiduals {
    /// ρ(U) into `r`, g(U) into `g` and S (module docs) into `curvature` (n×n). A rollout past
    /// the divergence bound gives NaN residuals and a NaN S.
    pub(super) fn exact_curvature(
        &mut self,
        u: &DVector<f64>,
        y: &DVector<f64>,
        r: &mut DVector<f64>,
        g: &mut DVector<f64>,
        curvature: &mut DMatrix<f64>,
    ) {
        if !self.record_rollout(u, r, g, true) {
            curvature.fill(f64::NAN);
            return;
        }
        // The sweep's gradient is not needed, only its stage adjoints; `perturbed` is scratch.
        let mut scratch = std::mem::take(&mut self.perturbed);
        self.sweep_back(r, y, &mut scratch);
        self.perturbed = scratch;
        self.accumulate_curvature(curvature);
    }

    /// S = Σ_q Ṡ_qᵀ W_q Ṡ_q over the stages, block by block (blocks l ≤ block(i) of step i;
    /// the others' tangents are zero), upper triangle then mirrored.
    fn accumulate_curvature(&mut self, curvature: &mut DMatrix<f64>) {
        let s = self.settings;
        let (steps, nu, substeps) = (s.horizon.prediction, s.horizon.control, s.substeps);
        curvature.fill(0.0);
        let adjoint = &mut self.adjoint;
        for i in 0..steps {
            let block = i.min(nu - 1);
            for stage in 4 * i * substeps..4 * (i + 1) * substeps {
                let w = self.model.weighted_hessian(&adjoint.stage_states[stage], &adjoint.stage_adjoints[stage]);
                let tangents = &adjoint.stage_tangents[stage * nu..][..nu];
                let rows = |l: usize| -> CurvedRows { tangents[l].fixed_rows::<4>(PSI).into() };
                for m in 0..=block {
                    adjoint.weighted[m] = w * rows(m);
                }
                for l in 0..=block {
                    let tl = rows(l);
                    for m in l..=block {
                        let product: Matrix3<f64> = tl.tr_mul(&adjoint.weighted[m]);
                        let mut view = curvature.fixed_view_mut::<3, 3>(3 * l, 3 * m);
                        view += product;
                    }
                }
            }
        }
        for a in 0..curvature.nrows() {
            for b in 0..a {
                curvature[(a, b)] = curvature[(b, a)];
            }
        }
    }
}
