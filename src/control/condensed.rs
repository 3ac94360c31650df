//! The condensed tracking cost shared by linear MPC and MPC-RNN.
//!
//! With X = X_free + G ΔU (see [`crate::predict`]) and e = X_ref − X_free (the reference
//! heading on the branch nearest ψ̂, see [`reference_near`]),
//!   J(ΔU) = ‖X − X_ref‖²_Q̄ + ‖ΔU‖²_R̄ = ΔUᵀ H ΔU − 2 gᵀ ΔU + eᵀ Q̄ e,
//!   H = Gᵀ Q̄ G + R̄,  g = Gᵀ Q̄ e,  Q̄ = I_N ⊗ Q,  R̄ = I_Nu ⊗ R          (chapter eq. 2.34)
//! so the unconstrained optimum is ΔU* = H⁻¹ g (eq. 3.20) and the QP of MPC-RNN has
//! W = 2H and c = −2g.
//!
//! **Pre-stabilized** (`mpc.prestabilize`, [`crate::predict::feedback`]): the prediction runs
//! with u_i = w_i − K(x_i − x̂), the decision ΔU being the moves of w; X_free and G are those of
//! the closed loop (A − BK), and the input moves the cost weighs are the predicted ones,
//! Δu_j = u_j − u_{j−1} = D_free,j + G_Δ,j ΔU for j < Nu, so
//!   H = GᵀQ̄G + G_ΔᵀR̄G_Δ,  g = GᵀQ̄e − G_ΔᵀR̄ D_free.
//! With Nu = N this is the same problem as the held one in other coordinates (ΔU ↔ ΔW is a
//! bijection, and u₀ = u(k−1) + Δw₀ since x₀ = x̂), so the applied move agrees to rounding;
//! with Nu < N the tail after the last move follows the feedback instead of a held input —
//! dual-mode prediction (Rossiter 2003, §6.5; Mayne et al. 2000), not the chapter's blocking.
//!
//! **Terminal cost** (`mpc.terminal_cost = "dare"`, [`super::terminal`]): at a tick whose
//! reference is at rest, J gains ‖z_N‖²_{P_f} with z_N = (x_N − x_s, u_{N−1} − u_s) affine in
//! ΔU, z_N = G_z ΔU − e_z (G_z: the last block row of G over the rows of u_{N−1}, which are
//! [I … I] held or the last block of ∂u/∂ΔU pre-stabilized; e_z = (x_s − x_free,N,
//! u_s − u_free,N−1)), so
//!   H += G_zᵀ P_f G_z,  g += G_zᵀ P_f e_z.

use super::terminal::{AugmentedVector, TerminalCost};
use super::{ControlInput, MpcSettings};
use crate::model::control_model::ControlModel;
use crate::model::discretize::{DiscreteModel, LinearModel, discretize};
use crate::model::process::ProcessModel;
use crate::model::state::StateVector;
use crate::model::state::{InputMatrix, InputVector, PSI};
use crate::predict::{FeedbackMatrix, PrestabilizingGain, StepResponse, affine_free_response, nonlinear_free_response};
use nalgebra::{DMatrix, DVector};

/// Which models produce X_free and G.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PredictionModel {
    /// X_free and G from the affine Taylor model at (x̂, u(k−1)) (linear MPC).
    Affine,
    /// X_free by RK4 on the nonlinear model, G from the linearization at (x̂, u(k−1)) —
    /// the MPC-NPL of Ławryńczuk (2014) that DESIGN §3 names.
    CurrentPoint,
    /// X_free by RK4 on the nonlinear model and G from the exact sensitivities of that same
    /// rollout (MPC-NPLT, Ławryńczuk 2014, §2.4): the QP is then one Gauss–Newton step of the
    /// NMPC problem from U = u(k−1). With Nu > 1 the moves are large, the held-input free
    /// trajectory leaves the region where the current-point linearization holds, and
    /// MPC-NPL diverges.
    FreeTrajectory,
    /// Like `FreeTrajectory`, but the rollout and its sensitivities follow the previous
    /// tick's plan shifted by one move (the nominal moves ΔU⁰) instead of the held input;
    /// X_free is then the linear extrapolation X(ΔU⁰) − G ΔU⁰, so the QP keeps its form in
    /// ΔU. For Nu = 1 the shifted plan is the held input and this equals `FreeTrajectory`.
    PlannedTrajectory,
}

/// The condensed problem of one tick, rebuilt in place.
#[derive(Debug, Clone)]
pub struct CondensedProblem {
    settings: MpcSettings,
    model: ControlModel,
    linearization: DiscreteModel,
    step_response: StepResponse,
    free_response: Vec<StateVector>,
    tangents: Vec<InputMatrix>,
    driven: Vec<bool>,
    tracking_error: DVector<f64>,
    hessian: DMatrix<f64>,
    gradient: DVector<f64>,
    /// False if the rollout of the last build left the model's kinetic bound (see
    /// [`Self::is_valid`]).
    valid: bool,
    /// The pre-stabilized prediction's workspace (`None`: inputs held, the chapter's).
    feedback: Option<Prestabilized>,
    /// The terminal cost (`None`: `mpc.terminal_cost = "none"`), whether the last build
    /// carried it, and its workspace: G_z (9 × 3Nu), P_f G_z, e_z.
    terminal: Option<TerminalCost>,
    terminal_active: bool,
    /// The heading the terminal cost is linearized at: ψ̂ (the heading of this tick's
    /// linearization), or the `fixed` model's own ψ̄.
    terminal_heading: f64,
    terminal_rows: DMatrix<f64>,
    terminal_weighted: DMatrix<f64>,
    terminal_error: AugmentedVector,
}

/// The buffers of the pre-stabilized prediction (see the module docs).
#[derive(Debug, Clone)]
struct Prestabilized {
    gain: PrestabilizingGain,
    /// K(ψ̂) of this tick.
    k: FeedbackMatrix,
    /// ∂x_i/∂ΔU (6 × 3Nu) along the rollout, and the next one.
    tangent: DMatrix<f64>,
    next: DMatrix<f64>,
    /// ∂u_i/∂ΔU (3N × 3Nu) and u_i at ΔU = 0, i < N.
    input_response: DMatrix<f64>,
    input_free: Vec<InputVector>,
    /// G_Δ (3Nu × 3Nu) and D_free (3Nu): the predicted moves Δu_j, j < Nu.
    move_response: DMatrix<f64>,
    move_free: DVector<f64>,
    /// [√Q̄ G; √R̄ G_Δ] ((6N + 3Nu) × 3Nu) and [√Q̄ e; −√R̄ D_free].
    scaled: DMatrix<f64>,
    target: DVector<f64>,
}

/// How one prediction step is taken: x⁺, Φ_x and Φ_u from (x, u).
#[derive(Clone, Copy)]
enum Stepper<'a> {
    /// The affine Taylor model at (x̂, ū).
    Affine(&'a DiscreteModel, StateVector, InputVector),
    /// The `fixed` linear model, with the disturbance input added to u.
    Fixed(&'a LinearModel, InputVector),
    /// RK4 of the nonlinear model, Φ from the linearization at the current point.
    CurrentPoint(&'a DiscreteModel),
    /// RK4 of the nonlinear model with its exact sensitivities.
    Exact,
}

impl Stepper<'_> {
    /// True if Φ_x and Φ_u are the same at every step (a linear model, or the current point's
    /// linearization), so the tangent recursion is time-invariant.
    fn is_time_invariant(&self) -> bool {
        !matches!(self, Stepper::Exact)
    }
}

impl Prestabilized {
    /// `None` if the Riccati iteration fails (never for the controller model with positive
    /// weights: (A, B) at rest is controllable); the prediction then holds its inputs.
    fn new(settings: &MpcSettings, model: &ControlModel) -> Option<Self> {
        let (n, nu) = (settings.horizon.prediction, settings.horizon.control);
        let gain = PrestabilizingGain::lqr(
            model,
            &settings.state_weight,
            &settings.input_rate_weight,
            settings.ts,
            settings.discretization,
        )?;
        Some(Self {
            gain,
            k: FeedbackMatrix::zeros(),
            tangent: DMatrix::zeros(6, 3 * nu),
            next: DMatrix::zeros(6, 3 * nu),
            input_response: DMatrix::zeros(3 * n, 3 * nu),
            input_free: vec![InputVector::zeros(); n],
            move_response: DMatrix::zeros(3 * nu, 3 * nu),
            move_free: DVector::zeros(3 * nu),
            scaled: DMatrix::zeros(6 * n + 3 * nu, 3 * nu),
            target: DVector::zeros(6 * n + 3 * nu),
        })
    }
}

impl CondensedProblem {
    /// Allocates every buffer for the settings' horizon.
    pub fn new(settings: MpcSettings, model: ControlModel) -> Self {
        let n = settings.horizon.prediction;
        let nu = settings.horizon.control;
        Self {
            settings,
            model,
            linearization: DiscreteModel { a: Default::default(), b: Default::default(), offset: Default::default() },
            step_response: StepResponse::new(settings.horizon),
            free_response: vec![StateVector::zeros(); n],
            tangents: vec![InputMatrix::zeros(); nu],
            driven: vec![false; nu],
            tracking_error: DVector::zeros(6 * n),
            hessian: DMatrix::zeros(3 * nu, 3 * nu),
            gradient: DVector::zeros(3 * nu),
            valid: true,
            feedback: if settings.prestabilize { Prestabilized::new(&settings, &model) } else { None },
            terminal: TerminalCost::new(&settings, &model),
            terminal_active: false,
            terminal_heading: 0.0,
            terminal_rows: DMatrix::zeros(9, 3 * nu),
            terminal_weighted: DMatrix::zeros(9, 3 * nu),
            terminal_error: AugmentedVector::zeros(),
        }
    }

    /// The terminal cost, if configured ([`Self::has_terminal_cost`] says whether the last
    /// build carried it).
    pub fn terminal_cost(&self) -> Option<&TerminalCost> {
        self.terminal.as_ref()
    }

    /// True if the last build added the terminal cost to H and g.
    pub fn has_terminal_cost(&self) -> bool {
        self.terminal_active
    }

    /// True if the prediction is pre-stabilized.
    pub fn is_prestabilized(&self) -> bool {
        self.feedback.is_some()
    }

    /// K(ψ̂) of the last build (zero when the inputs are held).
    pub fn feedback_gain(&self) -> FeedbackMatrix {
        self.feedback.as_ref().map_or_else(FeedbackMatrix::zeros, |f| f.k)
    }

    /// The predicted inputs u_j = u_free,j + (∂u_j/∂ΔU) ΔU for j < Nu (3·Nu values, N, N, N·m)
    /// under `moves`, into `out`: the plan a fallback replays. Held inputs: u(k−1) plus the
    /// cumulative moves.
    pub fn planned_inputs(&self, applied_previous: &InputVector, moves: &[f64], out: &mut [f64]) {
        let nu = self.settings.horizon.control;
        match &self.feedback {
            None => {
                let mut u = *applied_previous;
                for j in 0..nu {
                    for c in 0..3 {
                        u[c] += moves[3 * j + c];
                        out[3 * j + c] = u[c];
                    }
                }
            }
            Some(f) => {
                for j in 0..nu {
                    for c in 0..3 {
                        let row = 3 * j + c;
                        let mut u = f.input_free[j][c];
                        for (col, m) in moves.iter().enumerate() {
                            u += f.input_response[(row, col)] * m;
                        }
                        out[row] = u;
                    }
                }
            }
        }
    }

    /// With pre-stabilization, (∂u_i/∂ΔU, u_free,i for i < N): the rows and offsets of the
    /// predicted inputs, which the QP's amplitude rows bound.
    pub fn input_rows(&self) -> Option<(&DMatrix<f64>, &[InputVector])> {
        self.feedback.as_ref().map(|f| (&f.input_response, f.input_free.as_slice()))
    }

    /// With pre-stabilization, (G_Δ, D_free): the predicted moves Δu_j, j < Nu, which the
    /// QP's rate rows bound.
    pub fn move_rows(&self) -> Option<(&DMatrix<f64>, &DVector<f64>)> {
        self.feedback.as_ref().map(|f| (&f.move_response, &f.move_free))
    }

    /// The settings.
    pub fn settings(&self) -> &MpcSettings {
        &self.settings
    }

    /// Predicts X_free, forms G with `prediction`, and builds H and g. `nominal` holds the
    /// nominal moves ΔU⁰ (3·Nu values) for `PlannedTrajectory` and is ignored otherwise.
    pub fn build(&mut self, input: &ControlInput, prediction: PredictionModel, nominal: &[f64]) {
        self.model = self.model.with_disturbance(&input.disturbance);
        self.terminal_heading = input.estimate[PSI];
        let s = &self.settings;
        let ubar = input.applied_previous;
        if matches!(prediction, PredictionModel::Affine | PredictionModel::CurrentPoint) {
            let (f0, a_c) = self.model.derivative_and_jacobian(&input.estimate, &ubar);
            let b_c = self.model.input_jacobian();
            self.linearization = discretize(&a_c, &b_c, &f0, s.ts, s.discretization);
        }
        if let Some(mut feedback) = self.feedback.take() {
            let linearization = self.linearization;
            let stepper = match prediction {
                PredictionModel::Affine => Stepper::Affine(&linearization, input.estimate, ubar),
                PredictionModel::CurrentPoint => Stepper::CurrentPoint(&linearization),
                PredictionModel::FreeTrajectory | PredictionModel::PlannedTrajectory => Stepper::Exact,
            };
            let planned = prediction == PredictionModel::PlannedTrajectory;
            feedback.k = feedback.gain.at_heading(input.estimate[PSI]);
            self.rollout(&mut feedback, stepper, input, planned.then_some(nominal));
            if prediction == PredictionModel::Affine {
                self.restabilize(&mut feedback, stepper, input, &linearization);
            }
            self.feedback = Some(feedback);
            self.assemble(input);
            return;
        }
        match prediction {
            PredictionModel::Affine => {
                self.step_response.fill(&self.linearization.a, &self.linearization.b);
                affine_free_response(&self.linearization, &input.estimate, &mut self.free_response)
            }
            PredictionModel::CurrentPoint => {
                self.step_response.fill(&self.linearization.a, &self.linearization.b);
                nonlinear_free_response(&self.model, &input.estimate, &ubar, s.ts, s.substeps, &mut self.free_response)
            }
            PredictionModel::FreeTrajectory | PredictionModel::PlannedTrajectory => {
                // G block (i, l) = ∂x_{i+1}/∂ΔU_l by forward-mode RK4 tangents: move l drives the
                // input of every step i ≥ l.
                let planned = prediction == PredictionModel::PlannedTrajectory;
                let mut x = input.estimate;
                let mut u = ubar;
                for t in self.tangents.iter_mut() {
                    t.fill(0.0);
                }
                for i in 0..s.horizon.prediction {
                    if planned && i < s.horizon.control {
                        u += InputVector::new(nominal[3 * i], nominal[3 * i + 1], nominal[3 * i + 2]);
                    }
                    for (l, d) in self.driven.iter_mut().enumerate() {
                        *d = l <= i;
                    }
                    x = self.model.step_with_tangents(&x, &u, s.ts, s.substeps, &mut self.tangents, &self.driven);
                    self.free_response[i] = x;
                    for (l, t) in self.tangents.iter().enumerate() {
                        self.step_response.set_block(i, l, t);
                    }
                }
                if planned {
                    // X_free = X(ΔU⁰) − G ΔU⁰
                    let g = self.step_response.matrix();
                    for (i, x) in self.free_response.iter_mut().enumerate() {
                        for j in 0..6 {
                            let mut shift = 0.0;
                            for c in 0..g.ncols() {
                                shift += g[(6 * i + j, c)] * nominal[c];
                            }
                            x[j] -= shift;
                        }
                    }
                }
            }
        }
        self.assemble(input);
    }

    /// Like [`Self::build`] for the `fixed` linear MPC: X_free and G from the one linear
    /// model `linear` (x_{i+1} = `linear.step`(x_i, u(k−1)) from x₀ = x̂, and the step
    /// response of its constant (A_d, B_d)), nothing linearized at x̂. The rollout runs on
    /// the heading branch of the operating point and is shifted back to x̂'s by the same
    /// multiple of 2π, so that X_free stays continuous and comparable with the reference near
    /// ψ̂.
    pub fn build_fixed(&mut self, input: &ControlInput, linear: &LinearModel) {
        self.linearization = linear.discrete;
        self.model = self.model.with_disturbance(&input.disturbance);
        self.terminal_heading = linear.state[PSI];
        if let Some(mut feedback) = self.feedback.take() {
            let disturbance = if input.disturbance.iter().all(|&d| d == 0.0) {
                InputVector::zeros()
            } else {
                linear.disturbance_input(&input.disturbance)
            };
            // The fixed model's kinematics are those of its own heading ψ̄, and K(ψ̄) is its
            // exact LQR gain (it is linearized at rest).
            feedback.k = feedback.gain.at_heading(linear.state[PSI]);
            self.rollout(&mut feedback, Stepper::Fixed(linear, disturbance), input, None);
            self.feedback = Some(feedback);
            self.assemble(input);
            return;
        }
        self.step_response.fill(&linear.discrete.a, &linear.discrete.b);
        let mut x = linear.near(&input.estimate);
        let branch = input.estimate - x;
        // The held input plus Γ(ψ̄) d̂, the disturbance as the fixed model takes it.
        let held = if input.disturbance.iter().all(|&d| d == 0.0) {
            input.applied_previous
        } else {
            input.applied_previous + linear.disturbance_input(&input.disturbance)
        };
        for slot in self.free_response.iter_mut() {
            x = linear.step(&x, &held);
            *slot = x + branch;
        }
        self.assemble(input);
    }

    /// The pre-stabilized prediction: x₀ = x̂, u_i = w_i − K(ψ̂)(x_i − x̂) with
    /// w_i = u(k−1) + Σ_{l ≤ min(i, Nu−1)} (ΔU⁰_l if planned), stepped by `stepper`; the tangents
    /// T_i = ∂x_i/∂ΔU follow T_{i+1} = Φ_x T_i + Φ_u (C_i − K T_i), C_i the moves' sum of
    /// step i. Fills X_free, G, the input rows and the move rows (linearly extrapolated to
    /// ΔU = 0 from a planned rollout, as in `PlannedTrajectory`).
    fn rollout(&mut self, f: &mut Prestabilized, stepper: Stepper<'_>, input: &ControlInput, nominal: Option<&[f64]>) {
        let s = self.settings;
        let (n, nu) = (s.horizon.prediction, s.horizon.control);
        let cols = 3 * nu;
        let k = f.k;
        let (origin, branch) = match stepper {
            Stepper::Fixed(linear, _) => {
                let near = linear.near(&input.estimate);
                (near, input.estimate - near)
            }
            _ => (input.estimate, StateVector::zeros()),
        };
        // With a constant (Φ_x, Φ_u) and K the tangent recursion is time-invariant, and move l
        // is move 0's step delayed by l steps: only move 0's three columns are propagated and
        // the others are shifted copies (G is block Toeplitz, as in the held prediction).
        let invariant = stepper.is_time_invariant();
        let propagated = if invariant { 3 } else { cols };
        f.tangent.as_mut_slice().fill(0.0);
        let mut x = origin;
        let mut w = input.applied_previous;
        for i in 0..n {
            if let Some(nominal) = nominal
                && i < nu
            {
                w += InputVector::new(nominal[3 * i], nominal[3 * i + 1], nominal[3 * i + 2]);
            }
            let u = w - k * (x - origin);
            f.input_free[i] = u;
            // ∂u_i/∂ΔU = C_i − K T_i, column by column (static 3×6 · 6 products)
            for c in 0..propagated {
                let t = StateVector::from_column_slice(&f.tangent.as_slice()[6 * c..6 * c + 6]);
                let mut v = -(k * t);
                if c / 3 <= i.min(nu - 1) {
                    v[c % 3] += 1.0;
                }
                f.input_response.fixed_view_mut::<3, 1>(3 * i, c).copy_from(&v);
            }
            let (next, phi_x, phi_u) = match stepper {
                Stepper::Affine(d, estimate, ubar) => {
                    (estimate + d.a * (x - estimate) + d.offset + d.b * (u - ubar), d.a, d.b)
                }
                Stepper::Fixed(linear, disturbance) => {
                    (linear.step(&x, &(u + disturbance)), linear.discrete.a, linear.discrete.b)
                }
                Stepper::CurrentPoint(d) => (self.model.step(&x, &u, s.ts, s.substeps), d.a, d.b),
                Stepper::Exact => self.model.step_with_sensitivities(&x, &u, s.ts, s.substeps),
            };
            // T_{i+1} = Φ_x T_i + Φ_u (∂u_i/∂ΔU)
            for c in 0..propagated {
                let t = StateVector::from_column_slice(&f.tangent.as_slice()[6 * c..6 * c + 6]);
                let v: InputVector = f.input_response.fixed_view::<3, 1>(3 * i, c).into_owned();
                f.next.fixed_view_mut::<6, 1>(0, c).copy_from(&(phi_x * t + phi_u * v));
            }
            std::mem::swap(&mut f.tangent, &mut f.next);
            self.step_response.set_rows(i, &f.tangent);
            x = next;
            self.free_response[i] = next + branch;
        }
        if invariant {
            self.delay_moves(f);
        }
        if let Some(nominal) = nominal {
            // X_free = X(ΔU⁰) − G ΔU⁰, u_free = u(ΔU⁰) − (∂u/∂ΔU) ΔU⁰
            let g = self.step_response.matrix();
            for (i, x) in self.free_response.iter_mut().enumerate() {
                for j in 0..6 {
                    x[j] -= (0..cols).map(|c| g[(6 * i + j, c)] * nominal[c]).sum::<f64>();
                }
            }
            for (i, u) in f.input_free.iter_mut().enumerate() {
                for ch in 0..3 {
                    u[ch] -= (0..cols).map(|c| f.input_response[(3 * i + ch, c)] * nominal[c]).sum::<f64>();
                }
            }
        }
        // Δu_j = u_j − u_{j−1}, u_{−1} = u(k−1), for j < Nu.
        for j in 0..nu {
            for ch in 0..3 {
                let row = 3 * j + ch;
                let before = if j == 0 { input.applied_previous[ch] } else { f.input_free[j - 1][ch] };
                f.move_free[row] = f.input_free[j][ch] - before;
                for c in 0..cols {
                    let previous = if j == 0 { 0.0 } else { f.input_response[(row - 3, c)] };
                    f.move_response[(row, c)] = f.input_response[(row, c)] - previous;
                }
            }
        }
    }

    /// Fills the columns of moves 1…Nu−1 of G and of ∂u/∂ΔU from move 0's: block (i, l) is
    /// block (i − l, 0) for i ≥ l and zero before (the move has not acted yet).
    fn delay_moves(&mut self, f: &mut Prestabilized) {
        let s = self.settings;
        let (n, nu) = (s.horizon.prediction, s.horizon.control);
        for l in 1..nu {
            for i in 0..n {
                let (g, u) = if i >= l {
                    let g: InputMatrix = self.step_response.matrix().fixed_view::<6, 3>(6 * (i - l), 0).into_owned();
                    (g, f.input_response.fixed_view::<3, 3>(3 * (i - l), 0).into_owned())
                } else {
                    (InputMatrix::zeros(), nalgebra::Matrix3::zeros())
                };
                self.step_response.set_block(i, l, &g);
                f.input_response.fixed_view_mut::<3, 3>(3 * i, 3 * l).copy_from(&u);
            }
        }
    }

    /// The affine model at speed may be unstable under K(ψ̂), the gain at rest: then its
    /// closed-loop X_free leaves the kinetic bound although the linear model is what it is. The
    /// prediction is then redone with the LQR gain of this tick's own (A_d, B_d) (one Riccati
    /// solve, on such ticks only: 1 tick in 100 at N = 100 measured).
    fn restabilize(
        &mut self,
        f: &mut Prestabilized,
        stepper: Stepper<'_>,
        input: &ControlInput,
        linearization: &DiscreteModel,
    ) {
        let l = &self.settings.limits;
        let bound = self.model.rollout_bound(&input.estimate, &l.lower, &l.upper);
        if self.free_response.iter().all(|x| self.model.kinetic_norm(x) <= bound) {
            return;
        }
        let s = &self.settings;
        if let Some(k) = crate::predict::feedback::lqr_gain(
            &linearization.a,
            &linearization.b,
            &s.state_weight,
            &s.input_rate_weight,
        ) {
            f.k = k;
            self.rollout(f, stepper, input, None);
        }
    }

    /// Whether X_free stays within 1.5× the model's kinetic bound (a rollout past it is a
    /// diverging integration, never a problem to solve), the tracking error e = X_ref − X_free,
    /// H and g from X_free and G.
    fn assemble(&mut self, input: &ControlInput) {
        let l = &self.settings.limits;
        let bound = self.model.rollout_bound(&input.estimate, &l.lower, &l.upper);
        self.valid = self.free_response.iter().all(|x| self.model.kinetic_norm(x) <= bound);
        for (i, x) in self.free_response.iter().enumerate() {
            let reference = self.settings.reference_for_step(&input.reference, &input.estimate, i + 1);
            for j in 0..6 {
                self.tracking_error[6 * i + j] = reference[j] - x[j];
            }
        }
        self.weigh();
        self.add_terminal(input);
    }

    /// H += G_zᵀ P_f G_z and g += G_zᵀ P_f e_z (see the module docs), when the terminal cost
    /// applies to this tick.
    fn add_terminal(&mut self, input: &ControlInput) {
        self.terminal_active = false;
        let Some(terminal) = self.terminal.as_mut() else { return };
        if !terminal.update(&input.reference, self.terminal_heading, &input.disturbance) {
            return;
        }
        self.terminal_active = true;
        let (n, nu) = (self.settings.horizon.prediction, self.settings.horizon.control);
        let cols = 3 * nu;
        let g = self.step_response.matrix();
        let last = 6 * (n - 1);
        for c in 0..cols {
            for j in 0..6 {
                self.terminal_rows[(j, c)] = g[(last + j, c)];
            }
        }
        // x part: the reference is at rest, so x_s − x_free,N is the last tracking error.
        for j in 0..6 {
            self.terminal_error[j] = self.tracking_error[last + j];
        }
        let steady = *terminal.steady_input();
        match &self.feedback {
            None => {
                for c in 0..cols {
                    for ch in 0..3 {
                        self.terminal_rows[(6 + ch, c)] = if c % 3 == ch { 1.0 } else { 0.0 };
                    }
                }
                for ch in 0..3 {
                    self.terminal_error[6 + ch] = steady[ch] - input.applied_previous[ch];
                }
            }
            Some(f) => {
                for c in 0..cols {
                    for ch in 0..3 {
                        self.terminal_rows[(6 + ch, c)] = f.input_response[(3 * (n - 1) + ch, c)];
                    }
                }
                for ch in 0..3 {
                    self.terminal_error[6 + ch] = steady[ch] - f.input_free[n - 1][ch];
                }
            }
        }
        let weight = terminal.weight();
        for c in 0..cols {
            for r in 0..9 {
                let mut sum = 0.0;
                for k in 0..9 {
                    sum += weight[(r, k)] * self.terminal_rows[(k, c)];
                }
                self.terminal_weighted[(r, c)] = sum;
            }
        }
        for a in 0..cols {
            for b in a..cols {
                let mut sum = 0.0;
                for r in 0..9 {
                    sum += self.terminal_rows[(r, a)] * self.terminal_weighted[(r, b)];
                }
                self.hessian[(a, b)] += sum;
                if b != a {
                    self.hessian[(b, a)] += sum;
                }
            }
            let mut sum = 0.0;
            for r in 0..9 {
                sum += self.terminal_weighted[(r, a)] * self.terminal_error[r];
            }
            self.gradient[a] += sum;
        }
    }

    /// H = GᵀQ̄G + R̄ and g = GᵀQ̄e, summed over the rows of G that can be nonzero: block (i, l)
    /// of G is zero for l > i (move l acts from step l on), so the blocks of moves a ≤ b meet
    /// only on steps i ≥ b.
    fn weigh(&mut self) {
        if self.feedback.is_some() {
            self.weigh_scaled();
            return;
        }
        let s = &self.settings;
        let (n, nu) = (s.horizon.prediction, s.horizon.control);
        let g = self.step_response.matrix();
        let q = s.state_weight;
        self.hessian.as_mut_slice().fill(0.0);
        for a in 0..3 * nu {
            for b in a..3 * nu {
                let first = b / 3;
                let mut sum = 0.0;
                for i in first..n {
                    for (j, &qj) in q.iter().enumerate() {
                        let r = 6 * i + j;
                        sum += qj * g[(r, a)] * g[(r, b)];
                    }
                }
                self.hessian[(a, b)] = sum;
                self.hessian[(b, a)] = sum;
            }
            let mut sum = 0.0;
            for i in a / 3..n {
                for (j, &qj) in q.iter().enumerate() {
                    let r = 6 * i + j;
                    sum += qj * g[(r, a)] * self.tracking_error[r];
                }
            }
            self.gradient[a] = sum;
        }
        for l in 0..nu {
            for j in 0..3 {
                self.hessian[(3 * l + j, 3 * l + j)] += s.input_rate_weight[j];
            }
        }
    }

    /// The pre-stabilized H = GᵀQ̄G + G_ΔᵀR̄G_Δ and g = GᵀQ̄e − G_ΔᵀR̄D_free as dot products
    /// of the columns of the row-scaled [√Q̄ G; √R̄ G_Δ], each from the first row where both
    /// can be nonzero (G and G_Δ are block lower triangular): the same sums as
    /// [`Self::weigh`], over contiguous slices.
    fn weigh_scaled(&mut self) {
        let s = self.settings;
        let (n, nu) = (s.horizon.prediction, s.horizon.control);
        #[expect(clippy::expect_used, reason = "called only on the pre-stabilized path, which has the feedback")]
        let f = self.feedback.as_mut().expect("pre-stabilized");
        let (states, moves) = (6 * n, 3 * nu);
        let (sq, sr) = (s.state_weight.map(f64::sqrt), s.input_rate_weight.map(f64::sqrt));
        let g = self.step_response.matrix().as_slice();
        let d = f.move_response.as_slice();
        let height = states + moves;
        let scaled = f.scaled.as_mut_slice();
        for c in 0..moves {
            let column = &mut scaled[c * height..(c + 1) * height];
            for (r, (out, v)) in column[..states].iter_mut().zip(&g[c * states..(c + 1) * states]).enumerate() {
                *out = sq[r % 6] * v;
            }
            for (r, (out, v)) in column[states..].iter_mut().zip(&d[c * moves..(c + 1) * moves]).enumerate() {
                *out = sr[r % 3] * v;
            }
        }
        for r in 0..states {
            f.target[r] = sq[r % 6] * self.tracking_error[r];
        }
        for r in 0..moves {
            f.target[states + r] = -sr[r % 3] * f.move_free[r];
        }
        let dot = crate::linalg::dot;
        let target = f.target.as_slice();
        for a in 0..moves {
            let column_a = &scaled[a * height..(a + 1) * height];
            for b in a..moves {
                let column_b = &scaled[b * height..(b + 1) * height];
                let (first, first_move) = (6 * (b / 3), 3 * (b / 3));
                let h = dot(&column_a[first..states], &column_b[first..states])
                    + dot(&column_a[states + first_move..], &column_b[states + first_move..]);
                self.hessian[(a, b)] = h;
                self.hessian[(b, a)] = h;
            }
            let (first, first_move) = (6 * (a / 3), 3 * (a / 3));
            self.gradient[a] = dot(&column_a[first..states], &target[first..states])
                + dot(&column_a[states + first_move..], &target[states + first_move..]);
        }
    }

    /// False if the last build's free response left 1.5× the model's kinetic bound from x̂
    /// ([`ControlModel::kinetic_bound`]): the explicit RK4 rollout diverged numerically (a fast,
    /// spinning vehicle at Ts = 0.2 s), and H, g would be garbage of finite size.
    pub fn is_valid(&self) -> bool {
        self.valid
    }

    /// H = GᵀQ̄G + R̄ (+ G_zᵀP_fG_z with the terminal cost).
    pub fn hessian(&self) -> &DMatrix<f64> {
        &self.hessian
    }

    /// g = GᵀQ̄e.
    pub fn gradient(&self) -> &DVector<f64> {
        &self.gradient
    }

    /// G, the step-response matrix.
    pub fn step_response(&self) -> &DMatrix<f64> {
        self.step_response.matrix()
    }

    /// X_free: x(k+1) … x(k+N) with τ held.
    pub fn free_response(&self) -> &[StateVector] {
        &self.free_response
    }

    /// e = X_ref − X_free.
    pub fn tracking_error(&self) -> &DVector<f64> {
        &self.tracking_error
    }

    /// The discrete linearization (A_d, B_d, d) of this tick.
    pub fn linearization(&self) -> &DiscreteModel {
        &self.linearization
    }
}
