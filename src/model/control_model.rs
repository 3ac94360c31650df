//! The controllers' internal model, of one of two structures (`model.structure`,
//! [`ModelStructure`]).
//!
//! **`diagonal`** (the chapter's): the diagonal 3-DOF model of seed eq. 3.19 with the sway
//! sign fixed,
//!
//! ẋ = u cos ψ − v sin ψ,  ẏ = u sin ψ + v cos ψ,  ψ̇ = r                     (3.19a–c)
//! m_u u̇ − m_v v r + d_u u = τ_u                                              (3.19d)
//! m_v v̇ + m_u u r + d_v v = τ_v                                              (3.19e)
//! m_r ṙ + (m_v − m_u) u v + d_r r = τ_r                                      (3.19f)
//!
//! The chapter prints "−m_u u r" in (3.19e), but its own A_k and its C(ν) both say "+"; we
//! follow A_k. The off-diagonal terms of the plant's M and D are dropped on purpose: the
//! plant/model mismatch is part of the study.
//!
//! **`coupled`** (our reading's default): the plant's own rigid-body-plus-added-mass model
//! (seed eq. 2.3 with g(η) = 0, [`super::plant`]), with the full M, the C(ν) built from it and
//! the full D,
//!
//! η̇ = R(ψ) ν,   ν̇ = M⁻¹ (τ + Γ(ψ) d̂ − C(ν) ν − D ν),
//! C(ν) = [[0, 0, −a], [0, 0, b], [a, −b, 0]],  a = m₂₂ v + m₂₃ r,  b = m₁₁ u,
//!
//! so it keeps the sway–yaw coupling (M₂₃ = 1.0115, D₂₃ = D₃₂ = 0.1, the m₂₃ r u Coriolis
//! term) that the diagonal model drops: with it, a prediction with zero noise and current is
//! the plant's RK4 step. Its M and D are `plant.mass` and `plant.damping` as configured —
//! not scaled by `plant.mass_scale`/`damping_scale`, which stay the plant/model mismatch knob.
//! Its state Jacobian has the diagonal model's sparsity (kinematic rows x, y: ψ, u, v; ψ: r;
//! velocity rows u, v, r: columns u, v, r, plus ψ when disturbed), its velocity block now full:
//!   ∂ν̇/∂ν = −M⁻¹ (N(ν) + D),  N(ν) = ∂(C(ν)ν)/∂ν =
//!     [[0, −m₂₂ r, −(a + m₂₃ r)], [m₁₁ r, 0, m₁₁ u], [a − m₁₁ v, (m₂₂ − m₁₁) u, m₂₃ u]],
//! and B_c = [0; M⁻¹].
//!
//! With `estimator.disturbance = "input"` the model carries the estimate d̂ = (d_X, d_Y, d_N)
//! of three integrating input disturbances ([`ControlModel::with_disturbance`]): τ in
//! (3.19d–f) becomes τ + Γ(ψ) d̂ with Γ(ψ) = diag(Rᵀ₂(ψ), 1) ([`disturbance_force`]), so d_X,
//! d_Y are an earth-frame force, as the plant's current Rᵀ(ψ) b is (see
//! [`super::plant`]), and d_N a body-frame moment. The offset-free design built on it is in
//! [`crate::estimate::augmented`].

use super::process::ProcessModel;
use super::state::{InputMatrix, InputVector, PSI, R, StateMatrix, StateVector, U, V, X, Y};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// `model.structure`: which model the controllers (and their KF/EKF) predict with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ModelStructure {
    /// The diagonal model of eq. 3.19 (`model.mass`, `model.damping`): the chapter's.
    Diagonal,
    /// The plant's full M, C(ν) and D (`plant.mass`, `plant.damping`): ours.
    #[default]
    Coupled,
}

impl ModelStructure {
    /// `diagonal` or `coupled`.
    pub fn name(self) -> &'static str {
        match self {
            ModelStructure::Diagonal => "diagonal",
            ModelStructure::Coupled => "coupled",
        }
    }
}

/// The coupled model's coefficients: the plant's M (symmetric positive definite) and D (its
/// symmetric part positive definite), as in [`super::PlantParameters`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoupledParameters {
    /// M = M_RB + M_A (kg, kg·m, kg·m²).
    pub mass: Matrix3<f64>,
    /// D (N·s/m, N·s, N·m·s).
    pub damping: Matrix3<f64>,
}

/// The coupled model's matrices and what is derived from them once.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Coupled {
    mass: Matrix3<f64>,
    mass_inverse: Matrix3<f64>,
    damping: Matrix3<f64>,
    /// γ = λ_min(D_s, M), the smallest eigenvalue of the pencil D_s v = γ M v (1/s).
    decay: f64,
}

/// Γ(ψ) d = (cos ψ d_X + sin ψ d_Y, −sin ψ d_X + cos ψ d_Y, d_N): the body-frame force and
/// moment of the earth-frame force (d_X, d_Y) and the body moment d_N, given sin ψ and cos ψ.
#[inline]
pub fn disturbance_force(d: &InputVector, s: f64, c: f64) -> InputVector {
    InputVector::new(c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2])
}

/// ∂(Γ(ψ) d)/∂ψ, given sin ψ and cos ψ (the moment does not turn).
#[inline]
fn disturbance_force_turn(d: &InputVector, s: f64, c: f64) -> InputVector {
    InputVector::new(-s * d[0] + c * d[1], -c * d[0] - s * d[1], 0.0)
}

/// Coefficients of the diagonal model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlModelParameters {
    /// (m_u, m_v, m_r): surge and sway mass (kg), yaw inertia (kg·m²), added mass included.
    pub mass: [f64; 3],
    /// (d_u, d_v, d_r): linear damping (N·s/m, N·s/m, N·m·s).
    pub damping: [f64; 3],
}

impl Default for ControlModelParameters {
    /// The diagonal of the seed's M and D.
    fn default() -> Self {
        Self { mass: [25.8, 33.8, 2.76], damping: [2.0, 7.0, 0.5] }
    }
}

/// The controllers' model ẋ = f(x, τ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlModel {
    p: ControlModelParameters,
    /// `Some` for the coupled model (then `p` is unused).
    coupled: Option<Coupled>,
    /// d̂, and whether it is non-zero: an undisturbed model evaluates exactly the
    /// expressions it did before the disturbance existed (so `disturbance = "none"` runs are
    /// bit for bit what they were).
    disturbance: InputVector,
    disturbed: bool,
}

impl ControlModel {
    /// A model with the given coefficients (masses must be positive; configs validate it).
    pub fn new(p: ControlModelParameters) -> Self {
        Self { p, coupled: None, disturbance: InputVector::zeros(), disturbed: false }
    }

    /// The coupled model (module docs) with the plant's M and D; `None` unless M is symmetric
    /// positive definite and D's symmetric part positive definite (validated configs are).
    pub fn coupled(c: CoupledParameters) -> Option<Self> {
        let finite = c.mass.iter().chain(c.damping.iter()).all(|v| v.is_finite());
        if !finite || (c.mass - c.mass.transpose()).amax() != 0.0 {
            return None;
        }
        let cholesky = c.mass.cholesky()?;
        let mass_inverse = cholesky.inverse();
        // γ = λ_min(L⁻¹ D_s L⁻ᵀ), M = L Lᵀ: the Rayleigh quotient νᵀD_sν / νᵀMν of the
        // symmetric-definite pencil is bounded below by it (Golub & Van Loan 2013, §8.7.1).
        let l_inverse = cholesky.l().try_inverse()?;
        let symmetric = (c.damping + c.damping.transpose()) * 0.5;
        let reduced = l_inverse * symmetric * l_inverse.transpose();
        let reduced = (reduced + reduced.transpose()) * 0.5;
        let eigen = nalgebra::SymmetricEigen::try_new(reduced, f64::EPSILON, 1_000)?;
        let decay = eigen.eigenvalues.min();
        if decay.is_nan() || decay <= 0.0 {
            return None;
        }
        let diagonal = ControlModelParameters {
            mass: [c.mass[(0, 0)], c.mass[(1, 1)], c.mass[(2, 2)]],
            damping: [c.damping[(0, 0)], c.damping[(1, 1)], c.damping[(2, 2)]],
        };
        Some(Self {
            p: diagonal,
            coupled: Some(Coupled { mass: c.mass, mass_inverse, damping: c.damping, decay }),
            disturbance: InputVector::zeros(),
            disturbed: false,
        })
    }

    /// Which structure this model has.
    pub fn structure(&self) -> ModelStructure {
        if self.coupled.is_some() { ModelStructure::Coupled } else { ModelStructure::Diagonal }
    }

    /// M: diag(m_u, m_v, m_r) for the diagonal model, the plant's M for the coupled one.
    pub fn mass_matrix(&self) -> Matrix3<f64> {
        match &self.coupled {
            Some(c) => c.mass,
            None => Matrix3::from_diagonal(&Vector3::from(self.p.mass)),
        }
    }

    /// D: diag(d_u, d_v, d_r) for the diagonal model, the plant's D for the coupled one.
    pub fn damping_matrix(&self) -> Matrix3<f64> {
        match &self.coupled {
            Some(c) => c.damping,
            None => Matrix3::from_diagonal(&Vector3::from(self.p.damping)),
        }
    }

    /// This model with the input disturbance d̂ = (d_X N, d_Y N earth frame, d_N N·m body
    /// frame) acting through Γ(ψ) (see the module docs).
    pub fn with_disturbance(mut self, d: &InputVector) -> Self {
        self.disturbance = *d;
        self.disturbed = d.iter().any(|&v| v != 0.0);
        self
    }

    /// d̂ (zero for an undisturbed model).
    pub fn disturbance(&self) -> &InputVector {
        &self.disturbance
    }

    /// The diagonal model's coefficients; `None` for the coupled model (its matrices are
    /// [`Self::mass_matrix`] and [`Self::damping_matrix`]).
    pub fn parameters(&self) -> Option<&ControlModelParameters> {
        self.coupled.is_none().then_some(&self.p)
    }

    /// ‖ν‖_M = √(νᵀMν) of the velocity part of x (√(2·kinetic energy)).
    pub fn kinetic_norm(&self, x: &StateVector) -> f64 {
        if let Some(c) = &self.coupled {
            let nu = Vector3::new(x[U], x[V], x[R]);
            return nu.dot(&(c.mass * nu)).sqrt();
        }
        (0..3).map(|i| self.p.mass[i] * x[U + i] * x[U + i]).sum::<f64>().sqrt()
    }

    /// The largest ‖ν‖_M the model can reach from ‖ν₀‖_M = `from` with |τ_i| ≤ `tau_max_i`:
    /// max(from, max_τ ‖τ‖_{M⁻¹}/γ) with ‖τ‖_{M⁻¹} = √(τᵀM⁻¹τ) and γ = λ_min(D_s, M), the
    /// smallest generalized eigenvalue of D_s v = γ M v (D_s = (D + Dᵀ)/2; for the diagonal
    /// model γ = min_i d_i/m_i and ‖τ‖²_{M⁻¹} = Σ τ_i²/m_i). Along the model
    /// d/dt ½‖ν‖²_M = νᵀτ − νᵀD_sν (C(ν) is skew, so the Coriolis and Munk terms do no work),
    /// νᵀτ ≤ ‖ν‖_M ‖τ‖_{M⁻¹} (Cauchy–Schwarz in the M inner product) and νᵀD_sν ≥ γ‖ν‖²_M
    /// (the pencil's Rayleigh quotient, Golub & Van Loan 2013, §8.7.1), so
    /// d‖ν‖_M/dt ≤ ‖τ‖_{M⁻¹} − γ‖ν‖_M and the comparison lemma (Khalil 2002, Lemma 3.4) gives
    /// the bound. τᵀM⁻¹τ is convex, so its maximum over the box |τ_i| ≤ τ̄_i is at a vertex
    /// (Rockafellar 1970, Cor. 32.3.2): four sign patterns up to ±. Infinite if γ ≤ 0 (some
    /// d_i = 0). A rollout beyond it has diverged numerically, not physically.
    pub fn kinetic_bound(&self, from: f64, tau_max: &InputVector) -> f64 {
        // |Γ(ψ) d̂|_i ≤ ‖(d_X, d_Y)‖ on the force axes and |d_N| on the moment, for any ψ.
        let d = &self.disturbance;
        let reach = [d[0].hypot(d[1]), d[0].hypot(d[1]), d[2].abs()];
        let tau_max = InputVector::from_fn(|i, _| if self.disturbed { tau_max[i] + reach[i] } else { tau_max[i] });
        if let Some(c) = &self.coupled {
            let mut force2 = 0.0f64;
            for (s1, s2) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                let vertex = InputVector::new(tau_max[0], s1 * tau_max[1], s2 * tau_max[2]);
                force2 = force2.max(vertex.dot(&(c.mass_inverse * vertex)));
            }
            return from.max(force2.sqrt() / c.decay);
        }
        let gamma = (0..3).map(|i| self.p.damping[i] / self.p.mass[i]).fold(f64::INFINITY, f64::min);
        let force = (0..3).map(|i| tau_max[i] * tau_max[i] / self.p.mass[i]).sum::<f64>().sqrt();
        if gamma > 0.0 { from.max(force / gamma) } else { f64::INFINITY }
    }

    /// The bound a rollout from `x` must stay within under the limits (lower, upper): 1.5× the
    /// [`Self::kinetic_bound`] from x's ‖ν‖_M with τ̄_i = max(|lower_i|, |upper_i|). A rollout
    /// beyond it is a diverging integration, never a problem to solve.
    pub fn rollout_bound(&self, x: &StateVector, lower: &InputVector, upper: &InputVector) -> f64 {
        let tau_max = InputVector::from_fn(|i, _| lower[i].abs().max(upper[i].abs()));
        1.5 * self.kinetic_bound(self.kinetic_norm(x), &tau_max)
    }

    /// f(x, τ) given sin ψ and cos ψ.
    #[inline]
    fn derivative_at(&self, x: &StateVector, tau: &InputVector, s: f64, c: f64) -> StateVector {
        if let Some(coupled) = &self.coupled {
            return self.coupled_derivative_at(coupled, x, tau, s, c);
        }
        let [mu, mv, mr] = self.p.mass;
        let [du, dv, dr] = self.p.damping;
        let (u, v, r) = (x[U], x[V], x[R]);
        let forced;
        let tau = if self.disturbed {
            forced = tau + disturbance_force(&self.disturbance, s, c);
            &forced
        } else {
            tau
        };
        StateVector::from_column_slice(&[
            u * c - v * s,
            u * s + v * c,
            r,
            (tau[0] + mv * v * r - du * u) / mu,
            (tau[1] - mu * u * r - dv * v) / mv,
            (tau[2] - (mv - mu) * u * v - dr * r) / mr,
        ])
    }

    /// The coupled model's f(x, τ) (module docs), given sin ψ and cos ψ.
    #[inline]
    fn coupled_derivative_at(
        &self,
        coupled: &Coupled,
        x: &StateVector,
        tau: &InputVector,
        s: f64,
        c: f64,
    ) -> StateVector {
        let m = &coupled.mass;
        let (u, v, r) = (x[U], x[V], x[R]);
        let nu = Vector3::new(u, v, r);
        let a = m[(1, 1)] * v + m[(1, 2)] * r;
        let b = m[(0, 0)] * u;
        // C(ν) ν = (−a r, b r, a u − b v).
        let coriolis = Vector3::new(-a * r, b * r, a * u - b * v);
        let mut force = tau - coriolis - coupled.damping * nu;
        if self.disturbed {
            force += disturbance_force(&self.disturbance, s, c);
        }
        let nu_dot = coupled.mass_inverse * force;
        StateVector::from_column_slice(&[u * c - v * s, u * s + v * c, r, nu_dot[0], nu_dot[1], nu_dot[2]])
    }

    /// The coupled model's A_c(x) (module docs), given sin ψ and cos ψ.
    #[inline]
    fn coupled_jacobian_at(&self, coupled: &Coupled, x: &StateVector, s: f64, c: f64) -> StateMatrix {
        let m = &coupled.mass;
        let (m11, m22, m23) = (m[(0, 0)], m[(1, 1)], m[(1, 2)]);
        let (u, v, r) = (x[U], x[V], x[R]);
        let a = m22 * v + m23 * r;
        let n =
            Matrix3::new(0.0, -m22 * r, -(a + m23 * r), m11 * r, 0.0, m11 * u, a - m11 * v, (m22 - m11) * u, m23 * u);
        let velocity = -(coupled.mass_inverse * (n + coupled.damping));
        let mut j = StateMatrix::zeros();
        j[(X, PSI)] = -u * s - v * c;
        j[(X, U)] = c;
        j[(X, V)] = -s;
        j[(Y, PSI)] = u * c - v * s;
        j[(Y, U)] = s;
        j[(Y, V)] = c;
        j[(PSI, R)] = 1.0;
        j.fixed_view_mut::<3, 3>(U, U).copy_from(&velocity);
        if self.disturbed {
            let turn = coupled.mass_inverse * disturbance_force_turn(&self.disturbance, s, c);
            j.fixed_view_mut::<3, 1>(U, PSI).copy_from(&turn);
        }
        j
    }

    /// A_c(x) given sin ψ and cos ψ.
    #[inline]
    fn jacobian_at(&self, x: &StateVector, s: f64, c: f64) -> StateMatrix {
        if let Some(coupled) = &self.coupled {
            return self.coupled_jacobian_at(coupled, x, s, c);
        }
        let [mu, mv, mr] = self.p.mass;
        let [du, dv, dr] = self.p.damping;
        let (u, v, r) = (x[U], x[V], x[R]);
        let mut a = StateMatrix::zeros();
        a[(X, PSI)] = -u * s - v * c;
        a[(X, U)] = c;
        a[(X, V)] = -s;
        a[(Y, PSI)] = u * c - v * s;
        a[(Y, U)] = s;
        a[(Y, V)] = c;
        a[(PSI, R)] = 1.0;
        a[(U, U)] = -du / mu;
        a[(U, V)] = mv * r / mu;
        a[(U, R)] = mv * v / mu;
        a[(V, U)] = -mu * r / mv;
        a[(V, V)] = -dv / mv;
        a[(V, R)] = -mu * u / mv;
        a[(R, U)] = -(mv - mu) * v / mr;
        a[(R, V)] = -(mv - mu) * u / mr;
        a[(R, R)] = -dr / mr;
        if self.disturbed {
            let turn = disturbance_force_turn(&self.disturbance, s, c);
            a[(U, PSI)] = turn[0] / mu;
            a[(V, PSI)] = turn[1] / mv;
        }
        a
    }
}

/// Indices (ψ, u, v, r) of the state: the only components f depends on nonlinearly, so the
/// rows and columns of the weighted Hessian [`ControlModel::weighted_hessian`] covers.
pub const CURVED: [usize; 4] = [PSI, U, V, R];

impl ControlModel {
    /// ∇²ₓ(λᵀf(x, τ)) over the components [`CURVED`] (ψ, u, v, r): the curvature of f weighted
    /// by λ (6 entries, one per state equation), exact. f is affine in τ and in (x, y), so
    /// this is all of ∇²(λᵀf) and it does not depend on τ. With p = M⁻ᵀλ_ν:
    /// - kinematics, λ_x (u cos ψ − v sin ψ) + λ_y (u sin ψ + v cos ψ): the (ψ, ψ), (ψ, u) and
    ///   (ψ, v) entries;
    /// - −pᵀC(ν)ν: constant in ν, from C(ν)ν = (−a r, b r, a u − b v) (module docs), whose
    ///   pᵀ-weighted second derivatives are ∂²/∂u∂v = p_r(m₂₂ − m₁₁), ∂²/∂u∂r = p_v m₁₁ +
    ///   p_r m₂₃, ∂²/∂v∂r = −p_u m₂₂, ∂²/∂r² = −2 p_u m₂₃ (the diagonal model: m₂₂ = m_v,
    ///   m₁₁ = m_u, m₂₃ = 0, the same terms of eq. 3.19d–f);
    /// - pᵀΓ(ψ)d̂: ∂²/∂ψ² = −p_u (cos ψ d_X + sin ψ d_Y) − p_v (−sin ψ d_X + cos ψ d_Y).
    ///
    /// −pᵀDν is linear and adds nothing. Used by the NMPC's exact Newton Hessian
    /// (`control::nmpc::problem`).
    pub fn weighted_hessian(&self, x: &StateVector, lambda: &StateVector) -> nalgebra::Matrix4<f64> {
        let (s, c) = x[PSI].sin_cos();
        let (u, v) = (x[U], x[V]);
        let (lx, ly) = (lambda[X], lambda[Y]);
        let velocity = Vector3::new(lambda[U], lambda[V], lambda[R]);
        let (p, m11, m22, m23) = match &self.coupled {
            Some(coupled) => {
                let m = &coupled.mass;
                (coupled.mass_inverse.transpose() * velocity, m[(0, 0)], m[(1, 1)], m[(1, 2)])
            }
            None => {
                let [mu, mv, mr] = self.p.mass;
                (Vector3::new(velocity[0] / mu, velocity[1] / mv, velocity[2] / mr), mu, mv, 0.0)
            }
        };
        let mut psi_psi = lx * (-u * c + v * s) + ly * (-u * s - v * c);
        if self.disturbed {
            let d = &self.disturbance;
            psi_psi -= p[0] * (c * d[0] + s * d[1]) + p[1] * (-s * d[0] + c * d[1]);
        }
        let psi_u = -lx * s + ly * c;
        let psi_v = -lx * c - ly * s;
        // −pᵀC(ν)ν.
        let u_v = -p[2] * (m22 - m11);
        let u_r = -(p[1] * m11 + p[2] * m23);
        let v_r = p[0] * m22;
        let r_r = 2.0 * p[0] * m23;
        nalgebra::Matrix4::new(
            psi_psi, psi_u, psi_v, 0.0, //
            psi_u, 0.0, u_v, u_r, //
            psi_v, u_v, 0.0, v_r, //
            0.0, u_r, v_r, r_r,
        )
    }
}

impl ProcessModel for ControlModel {
    /// f(x, τ) of eq. 3.19 (diagonal) or of the plant's M, C(ν), D (coupled).
    #[inline]
    fn derivative(&self, x: &StateVector, tau: &InputVector) -> StateVector {
        let (sn, cs) = x[PSI].sin_cos();
        self.derivative_at(x, tau, sn, cs)
    }

    /// A_c = ∂f/∂x (the seed's A_k, continuous time). It does not depend on τ, which
    /// enters f linearly.
    #[inline]
    fn state_jacobian(&self, x: &StateVector) -> StateMatrix {
        let (sn, cs) = x[PSI].sin_cos();
        self.jacobian_at(x, sn, cs)
    }

    /// B_c·D over B_c's nonzero rows: rows u, v, r of D scaled by 1/m (diagonal), or M⁻¹ D
    /// (coupled); rows x, y, ψ zero.
    #[inline]
    fn input_product(&self, d: &nalgebra::Matrix3<f64>) -> InputMatrix {
        let mut out = InputMatrix::zeros();
        if let Some(c) = &self.coupled {
            out.fixed_view_mut::<3, 3>(U, 0).copy_from(&(c.mass_inverse * d));
            return out;
        }
        for i in 0..3 {
            let scale = 1.0 / self.p.mass[i];
            for c in 0..3 {
                out[(U + i, c)] = scale * d[(i, c)];
            }
        }
        out
    }

    /// A T over the 16 entries A_c can have (rows x, y: ψ, u, v; ψ: r; u, v, r: u, v, r — for
    /// either structure), summed in the dense product's order, so the result equals `a * t`. A
    /// disturbed model's velocity rows also depend on ψ: it takes the dense product.
    #[inline(always)]
    fn jacobian_product(&self, a: &StateMatrix, t: &InputMatrix) -> InputMatrix {
        if self.disturbed {
            return a * t;
        }
        let mut out = InputMatrix::zeros();
        for c in 0..3 {
            let (tp, tu, tv, tr) = (t[(PSI, c)], t[(U, c)], t[(V, c)], t[(R, c)]);
            out[(X, c)] = a[(X, PSI)] * tp + a[(X, U)] * tu + a[(X, V)] * tv;
            out[(Y, c)] = a[(Y, PSI)] * tp + a[(Y, U)] * tu + a[(Y, V)] * tv;
            out[(PSI, c)] = a[(PSI, R)] * tr;
            for row in [U, V, R] {
                out[(row, c)] = a[(row, U)] * tu + a[(row, V)] * tv + a[(row, R)] * tr;
            }
        }
        out
    }

    /// Both, with one sin/cos.
    #[inline]
    fn derivative_and_jacobian(&self, x: &StateVector, tau: &InputVector) -> (StateVector, StateMatrix) {
        let (sn, cs) = x[PSI].sin_cos();
        (self.derivative_at(x, tau, sn, cs), self.jacobian_at(x, sn, cs))
    }

    /// B_c = ∂f/∂τ = [0; diag(1/m_u, 1/m_v, 1/m_r)] (the seed's B_k), or [0; M⁻¹] (coupled).
    #[inline]
    fn input_jacobian(&self) -> InputMatrix {
        let mut b = InputMatrix::zeros();
        if let Some(c) = &self.coupled {
            b.fixed_view_mut::<3, 3>(U, 0).copy_from(&c.mass_inverse);
            return b;
        }
        for i in 0..3 {
            b[(U + i, i)] = 1.0 / self.p.mass[i];
        }
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::state::state_from_parts;

    /// Central differences with step 1e-6 have truncation error O(h²·f''') ≈ 1e-12 and
    /// rounding error O(ε/h) ≈ 1e-10 on these O(1) quantities; 1e-7 leaves margin for both.
    const FD_TOL: f64 = 1e-7;

    /// The diagonal model and the coupled one of the seed's plant.
    fn models() -> [ControlModel; 2] {
        let plant = crate::model::PlantParameters::default();
        let coupled = ControlModel::coupled(CoupledParameters { mass: plant.mass, damping: plant.damping })
            .expect("the seed's M and D are admissible");
        [ControlModel::new(ControlModelParameters::default()), coupled]
    }

    fn sample_states() -> Vec<StateVector> {
        vec![
            state_from_parts([0.0, 0.0, 0.2], [0.0, 0.0, 0.0]),
            state_from_parts([1.2, -0.7, 2.9], [1.4, -0.6, 0.5]),
            state_from_parts([-3.0, 4.0, -1.7], [-0.3, 0.9, -0.8]),
        ]
    }

    /// Column j of the central-difference Jacobian of `f` at `at` with step `h`.
    fn central<const N: usize>(
        f: impl Fn(&nalgebra::SVector<f64, N>) -> StateVector,
        at: &nalgebra::SVector<f64, N>,
        j: usize,
        h: f64,
    ) -> StateVector {
        let (mut plus, mut minus) = (*at, *at);
        plus[j] += h;
        minus[j] -= h;
        (f(&plus) - f(&minus)) / (2.0 * h)
    }

    fn assert_close<const C: usize>(analytic: &nalgebra::SMatrix<f64, 6, C>, j: usize, fd: &StateVector, tol: f64) {
        for i in 0..6 {
            assert!((analytic[(i, j)] - fd[i]).abs() < tol, "[{i},{j}]: {} vs fd {}", analytic[(i, j)], fd[i]);
        }
    }

    #[test]
    fn state_jacobian_matches_central_differences() {
        let tau = InputVector::new(120.0, -40.0, 7.0);
        for m in models() {
            for x in sample_states() {
                let a = m.state_jacobian(&x);
                for j in 0..6 {
                    assert_close(&a, j, &central(|s| m.derivative(s, &tau), &x, j, 1e-6), FD_TOL);
                }
            }
        }
    }

    #[test]
    fn the_disturbed_model_and_its_jacobian_match_central_differences() {
        // f_d(x, τ) = f(x, τ + Γ(ψ) d): the ψ column gains ∂(Γ(ψ)d)/∂ψ; the sensitivities and
        // the (dense) tangent product follow.
        let d = InputVector::new(3.0, -2.0, 0.4);
        let tau = InputVector::new(120.0, -40.0, 7.0);
        let t = InputMatrix::from_fn(|i, j| (i as f64 - 2.5) * 0.7 + j as f64 * 0.3);
        for plain in models() {
            let m = plain.with_disturbance(&d);
            for x in sample_states() {
                let (s, c) = x[PSI].sin_cos();
                let forced = plain.derivative(&x, &(tau + disturbance_force(&d, s, c)));
                // The same sum in another order for the coupled model: rounding only.
                assert!((m.derivative(&x, &tau) - forced).amax() <= 1e-12 * forced.amax().max(1.0));
                let a = m.state_jacobian(&x);
                for j in 0..6 {
                    assert_close(&a, j, &central(|s| m.derivative(s, &tau), &x, j, 1e-6), FD_TOL);
                }
                assert!((m.jacobian_product(&a, &t) - a * t).amax() < 1e-15);
                let (_, phi_x, _) = m.step_with_sensitivities(&x, &tau, 0.2, 2);
                for j in 0..6 {
                    assert_close(&phi_x, j, &central(|s| m.step(s, &tau, 0.2, 2), &x, j, 1e-6), FD_TOL);
                }
            }
            // A zero disturbance is no disturbance: the same model, bit for bit.
            assert_eq!(plain.with_disturbance(&InputVector::zeros()), plain);
        }
    }

    #[test]
    fn input_jacobian_matches_central_differences() {
        for m in models() {
            let x = sample_states()[1];
            let b = m.input_jacobian();
            let tau = InputVector::new(10.0, 20.0, 3.0);
            for j in 0..3 {
                // f is affine in τ: any step is exact up to rounding.
                assert_close(&b, j, &central(|t| m.derivative(&x, t), &tau, j, 1e-3), 1e-12);
            }
        }
        // The coupled B_c is [0; M⁻¹]: sway thrust turns the vehicle, by −M₂₃/det ≈ −0.011
        // rad/s² per N (the coupling the diagonal model lacks).
        let coupled = models()[1].input_jacobian();
        assert!((coupled[(R, 1)] - (-1.0115 / (33.8 * 2.76 - 1.0115 * 1.0115))).abs() < 1e-15);
        assert_eq!(models()[0].input_jacobian()[(R, 1)], 0.0);
    }

    #[test]
    fn rk4_sensitivities_match_central_differences() {
        let tau = InputVector::new(300.0, -150.0, 40.0);
        for (m, x) in models().into_iter().flat_map(|m| sample_states().into_iter().map(move |x| (m, x))) {
            let (_, phi_x, phi_u) = m.step_with_sensitivities(&x, &tau, 0.2, 2);
            for j in 0..6 {
                assert_close(&phi_x, j, &central(|s| m.step(s, &tau, 0.2, 2), &x, j, 1e-6), FD_TOL);
            }
            for j in 0..3 {
                // τ is O(100): step 1e-4 is relative 1e-6.
                assert_close(&phi_u, j, &central(|t| m.step(&x, t, 0.2, 2), &tau, j, 1e-4), 1e-9);
            }
        }
    }

    #[test]
    fn the_sparse_product_equals_the_dense_one() {
        let t = InputMatrix::from_fn(|i, j| (i as f64 - 2.5) * 0.7 + j as f64 * 0.3);
        for (m, x) in models().into_iter().flat_map(|m| sample_states().into_iter().map(move |x| (m, x))) {
            let a = m.state_jacobian(&x);
            assert!((m.jacobian_product(&a, &t) - a * t).amax() < 1e-15);
        }
    }

    #[test]
    fn the_sparse_input_product_equals_the_dense_one() {
        let d = nalgebra::Matrix3::from_fn(|i, j| (i as f64 - 1.5) * 0.9 + j as f64 * 0.4);
        for m in models() {
            assert!((m.input_product(&d) - m.input_jacobian() * d).amax() <= 1e-15);
        }
    }

    #[test]
    fn the_joint_evaluation_equals_the_separate_ones() {
        let tau = InputVector::new(120.0, -40.0, 7.0);
        for (m, x) in models().into_iter().flat_map(|m| sample_states().into_iter().map(move |x| (m, x))) {
            assert_eq!(m.derivative_and_jacobian(&x, &tau), (m.derivative(&x, &tau), m.state_jacobian(&x)));
        }
    }

    #[test]
    fn forward_mode_tangents_equal_the_sensitivities() {
        let tau = InputVector::new(300.0, -150.0, 40.0);
        for (m, x) in models().into_iter().flat_map(|m| sample_states().into_iter().map(move |x| (m, x))) {
            let (next, phi_x, phi_u) = m.step_with_sensitivities(&x, &tau, 0.2, 2);
            // Block 0: driven, starting at zero → Φ_u. Block 1: not driven, starting at a
            // tangent T → Φ_x T.
            let t = InputMatrix::from_fn(|i, j| (i as f64 - 2.0) * 0.1 + j as f64 * 0.3);
            let mut tangents = [InputMatrix::zeros(), t];
            let after = m.step_with_tangents(&x, &tau, 0.2, 2, &mut tangents, &[true, false]);
            assert_eq!(after, next);
            assert!((tangents[0] - phi_u).amax() < 1e-12 * phi_u.amax().max(1.0));
            assert!((tangents[1] - phi_x * t).amax() < 1e-12 * (phi_x * t).amax().max(1.0));
        }
    }

    #[test]
    fn no_rollout_under_bounded_thrust_leaves_the_kinetic_bound() {
        let tau_max = InputVector::new(400.0, 400.0, 100.0);
        let x0 = state_from_parts([0.0; 3], [1.0, -0.5, 0.3]);
        for m in models() {
            let bound = m.kinetic_bound(m.kinetic_norm(&x0), &tau_max);
            let corners = [
                tau_max,
                -tau_max,
                InputVector::new(400.0, -400.0, 100.0),
                InputVector::new(400.0, 400.0, -100.0),
                InputVector::new(-400.0, 400.0, 100.0),
            ];
            let mut reached = 0.0f64;
            for tau in corners {
                let mut x = x0;
                for _ in 0..2000 {
                    // Fine steps: the continuous model's bound, up to RK4's error.
                    x = m.step(&x, &tau, 0.2, 20);
                    let norm = m.kinetic_norm(&x);
                    assert!(norm <= bound * (1.0 + 1e-6), "{:?}: {norm} > {bound}", m.structure());
                    reached = reached.max(norm);
                }
            }
            // Not vacuous: the corner thrusts reach a good part of it.
            assert!(reached > 0.05 * bound, "{:?}: reached {reached} of {bound}", m.structure());
        }
    }

    #[test]
    fn the_coupled_bound_is_the_pencils_and_reduces_to_the_diagonal_formula() {
        // γ = λ_min(D_s, M) against the Rayleigh quotient on a grid of directions (never
        // below γ, and within 1e-3 of it at the best direction of a 2°-ish grid), and
        // max ‖τ‖_{M⁻¹} over the box against a dense sampling of the box's surface.
        let coupled = models()[1];
        let (mass, damping) = (coupled.mass_matrix(), coupled.damping_matrix());
        let symmetric = (damping + damping.transpose()) * 0.5;
        let gamma = coupled.coupled.map(|c| c.decay).expect("coupled");
        let mut best = f64::INFINITY;
        for i in 0..=90 {
            for j in 0..180 {
                let (t, p) = (i as f64 * std::f64::consts::PI / 90.0, j as f64 * std::f64::consts::PI / 90.0);
                let v = Vector3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos());
                let q = v.dot(&(symmetric * v)) / v.dot(&(mass * v));
                assert!(q >= gamma * (1.0 - 1e-12), "{q} < γ = {gamma}");
                best = best.min(q);
            }
        }
        assert!(best - gamma < 1e-3 * gamma, "grid best {best} vs γ {gamma}");
        let tau_max = InputVector::new(400.0, 400.0, 100.0);
        let bound = coupled.kinetic_bound(0.0, &tau_max);
        let inverse = mass.try_inverse().unwrap();
        let mut sampled = 0.0f64;
        for a in 0..=20 {
            for b in 0..=20 {
                for c in 0..=20 {
                    let tau = InputVector::new(
                        tau_max[0] * (a as f64 / 10.0 - 1.0),
                        tau_max[1] * (b as f64 / 10.0 - 1.0),
                        tau_max[2] * (c as f64 / 10.0 - 1.0),
                    );
                    sampled = sampled.max(tau.dot(&(inverse * tau)).sqrt());
                }
            }
        }
        assert!((bound * gamma - sampled).abs() <= 1e-12 * sampled, "{} vs {sampled}", bound * gamma);
        // The diagonal model's bound is its old closed form, bit for bit.
        let diagonal = models()[0];
        let p = ControlModelParameters::default();
        let g = (0..3).map(|i| p.damping[i] / p.mass[i]).fold(f64::INFINITY, f64::min);
        let f = (0..3).map(|i| tau_max[i] * tau_max[i] / p.mass[i]).sum::<f64>().sqrt();
        assert_eq!(diagonal.kinetic_bound(0.3, &tau_max), 0.3f64.max(f / g));
    }

    #[test]
    fn the_coupled_one_step_prediction_is_the_plants_rk4_step_and_the_diagonal_one_is_not() {
        // With zero noise, current and random force the coupled model is the plant's own
        // M ν̇ + C(ν)ν + Dν = τ; the same RK4 substeps give the same step up to rounding of
        // the same sums in another order (1e-10 on O(1) states; the plant wraps ψ). The
        // diagonal model misses M₂₃, D₂₃ and the m₂₃ r u Coriolis term: under 400 N of sway
        // thrust for 0.2 s from rest the plant turns at ≈ 0.011 rad/s² per N · 400 N · 0.2 s
        // ≈ 0.9 rad/s, which the diagonal model does not predict at all.
        use crate::model::plant::{Plant, PlantForces};
        use crate::model::state::wrap_angle;
        let [diagonal, coupled] = models();
        let substeps = 10;
        let plant = Plant::new(crate::model::PlantParameters { substeps, ..Default::default() }).unwrap();
        let inputs = [
            InputVector::new(0.0, 400.0, 0.0),
            InputVector::new(350.0, -200.0, 60.0),
            InputVector::new(-120.0, 40.0, -7.0),
            InputVector::zeros(),
        ];
        let mut sway_gap = 0.0;
        for x in sample_states().into_iter().chain([state_from_parts([0.0, 0.0, 3.1], [0.8, 0.3, 0.4])]) {
            for tau in inputs {
                let truth = plant.step(&x, &PlantForces { thrust: tau, ..Default::default() }, 0.2);
                let mut predicted = coupled.step(&x, &tau, 0.2, substeps);
                predicted[PSI] = wrap_angle(predicted[PSI]);
                let error = state_difference_abs(&predicted, &truth);
                assert!(error < 1e-10, "coupled vs plant from {x:?} under {tau:?}: {error:e}");
                let mut chapter = diagonal.step(&x, &tau, 0.2, substeps);
                chapter[PSI] = wrap_angle(chapter[PSI]);
                let gap = (chapter[R] - truth[R]).abs();
                if tau == inputs[0] && x == sample_states()[0] {
                    sway_gap = gap;
                }
            }
        }
        eprintln!("sway thrust 400 N for 0.2 s from rest: the diagonal model misses Δr = {sway_gap:.4} rad/s");
        assert!(sway_gap > 0.5, "the coupling term: Δr = {sway_gap}");
    }

    /// ‖a − b‖∞ with the heading difference wrapped.
    fn state_difference_abs(a: &StateVector, b: &StateVector) -> f64 {
        crate::model::state::state_difference(a, b).amax()
    }

    #[test]
    fn the_weighted_hessian_is_the_central_difference_of_the_weighted_jacobian() {
        // ∇²(λᵀf) = ∂(A_cᵀλ)/∂x; f is quadratic in ν and trigonometric in ψ, so the central
        // difference of the analytic Jacobian is exact to FD_TOL (its docs).
        let lambda = StateVector::from_column_slice(&[0.7, -1.3, 0.4, 2.1, -0.9, 1.6]);
        for model in models() {
            for disturbed in [false, true] {
                let model = if disturbed { model.with_disturbance(&InputVector::new(4.0, -6.0, 0.8)) } else { model };
                for x in sample_states() {
                    let h = model.weighted_hessian(&x, &lambda);
                    assert_eq!(h, h.transpose());
                    for (a, &i) in CURVED.iter().enumerate() {
                        let column = central(|x| model.state_jacobian(x).transpose() * lambda, &x, i, 1e-6);
                        for (b, &j) in CURVED.iter().enumerate() {
                            assert!(
                                (h[(b, a)] - column[j]).abs() < FD_TOL,
                                "({j}, {i}): {} vs {}",
                                h[(b, a)],
                                column[j]
                            );
                        }
                        for j in [X, Y] {
                            assert!(column[j].abs() < FD_TOL, "x and y enter f linearly");
                        }
                    }
                    // The x and y columns of ∂(A_cᵀλ)/∂x are zero: f does not depend on them.
                    for i in [X, Y] {
                        let column = central(|x| model.state_jacobian(x).transpose() * lambda, &x, i, 1e-6);
                        assert!(column.amax() < FD_TOL);
                    }
                }
            }
        }
    }

    #[test]
    fn sway_equation_has_the_corrected_sign() {
        // With u, r > 0 and no thrust, the Munk/Coriolis term −m_u u r must push v negative.
        let m = ControlModel::new(ControlModelParameters::default());
        let x = state_from_parts([0.0; 3], [1.0, 0.0, 0.5]);
        let f = m.derivative(&x, &InputVector::zeros());
        assert!((f[V] - (-25.8 * 0.5 / 33.8)).abs() < 1e-15);
    }
}
