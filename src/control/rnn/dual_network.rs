//! The one-layer recurrent network that solves the QP: the simplified dual network of
//! Liu & Wang (IEEE TNN 17(6), 2006), as used for MPC by Yan & Wang (IEEE TII 8(4), 2012).
//!
//! For min ½zᵀWz + cᵀz s.t. l ≤ Ez ≤ h, one neuron per row of E:
//!   state equation   ε du/dt = −E z + g(E z − u)
//!   output equation  z = W⁻¹(Eᵀ u − c)
//! with g the componentwise clamp onto [l, h]. An equilibrium satisfies E z = g(E z − u),
//! which with the output equation is the KKT system of the QP with multiplier u (u_i > 0: lower
//! bound active, u_i < 0: upper).
//!
//! **Soft rows.** A soft row ([`crate::control::qp::SoftPenalty`], cost ρ₁v + ρ₂v² on its
//! excess v) is the slack form with the slack eliminated; its neuron's activation is the prox
//! of that penalty instead of the clamp: g(x) = x inside [l, h], and beyond h
//! g(x) = h + max(0, x − h − ρ₁)/(1 + 2ρ₂) (symmetrically below l) — a clamp with a dead band
//! ρ₁ wide and a damped slope after it. Its multiplier is then the hard row's while that is
//! below ρ₁ (the row holds exactly), else ρ₁ + 2ρ₂v. Everything below holds with g the prox
//! of the row's penalty (the indicator of [l, h] for a hard row), so a soft row costs one
//! neuron, like a hard one.
//!
//! **Convergent by construction.** Forward Euler with step α = h/ε gives
//!   u ← u + α (g(Ez − u) − Ez).
//! At α = 1 this is exactly the proximal-gradient (forward–backward) step with step size 1 on
//! the dual problem min_u ½uᵀMu − uᵀq + σ_B(−u), M = EW⁻¹Eᵀ, q = EW⁻¹c, B = [l, h]: the
//! forward step u − (Mu − q) = u − Ez, the backward step the prox of σ_B(−·), which by
//! Moreau's identity is v ↦ v + g(−v). ∇ of the smooth part is M-Lipschitz, so by
//! Baillon–Haddad it is 1/λ_max(M)-cocoercive and I − ∇ is λ_max(M)/2-averaged when
//! λ_max(M) < 2; the prox is firmly nonexpansive (½-averaged); their composition is averaged
//! (Combettes & Yamada 2015), and the iteration converges to a fixed point — a dual optimum,
//! so z → z*, the unique primal optimum — whenever the QP is feasible (Krasnosel'skii–Mann;
//! Combettes & Wajs 2005, Thm. 3.4). So the rows are scaled to make λ_max(M) ≤ 1 *certified*:
//! first each row to unit W⁻¹-norm (diag M = 1), then all rows by 1/√λ̄ with λ̄ ≥ λ_max(M) an
//! upper bound that cannot be too low (see [`certified_bound`]); α = 1 then sits inside the
//! convergent range with a factor-2 margin. Scaling rows changes neither the feasible set nor
//! z*. (The chapter's λ_RNN = 1/ε = 100 only rescales network time.) `step` < 1 is a
//! Krasnosel'skii–Mann relaxation of the same averaged map and converges too, more slowly.
//!
//! **Stopping on optimality, not on the step.** The output equation makes z stationary for
//! the current u exactly. Each pass evaluates, in the scaled rows, y = Ez and
//! - primal residual: max_i dist(y_i, [l_i, h_i]);
//! - projection residual: max_i |y_i − g_i(y_i − u_i)| — zero exactly when y is feasible, u
//!   has the sign of its active side and u_i = 0 on inactive rows (complementarity in the
//!   min-function form); it equals the network's own step at α = 1;
//! - complementarity gap: Σ_i |u_i|·(distance of y_i to the bound u_i's sign makes active),
//!   the duality gap, which bounds ‖z − z*‖²_W (up to the primal residual's term).
//!
//! Divided by κ = 1/√λ̄ (the W⁻¹-norm of every scaled row) the first two are W-norm distances
//! of z; `solved` requires both ≤ δ = ε·ς + 1e-14·(1 + ‖z₀‖_W) and the gap ≤ ε·ς² + δ², with
//! ς = ‖z‖_W, z₀ = −W⁻¹c and ε = [`NetworkSettings::tolerance`] (the floor is rounding level
//! for ς → 0). Anything else is `max_iterations` (the cap), `max_time` (realtime budget),
//! `infeasible` or `numerical_error`.
//!
//! **Infeasibility.** An infeasible QP has no equilibrium; the dual then drifts, its increment
//! d tending to a Farkas certificate: Eᵀd → 0 while min_{y∈B} dᵀy > 0. The network reports
//! `infeasible` when the last increment proves that no point with ‖z‖_W ≤ 10⁶·ς is feasible
//! (dᵀEz = (Eᵀd)ᵀz ≤ ‖Eᵀd‖_{W⁻¹}‖z‖_W must reach min_{y∈B} dᵀy), or at once for a row with
//! l_i > h_i.
//!
//! **Cost.** Each pass is the output equation and E z: 2·nnz(E) plus two triangular solves with
//! the block-aware factor of W (see [`crate::control::qp::factor`]); the m×m matrix EW⁻¹Eᵀ is
//! never formed. The bound λ̄ comes from the n×n matrix Σ_i ŷ_iŷ_iᵀ (ŷ_i = L⁻¹E_iᵀ normalized),
//! which has the same nonzero eigenvalues.

use crate::clock::Stopwatch;
use crate::control::SolveStatus;
use crate::control::qp::DenseQp;
use crate::control::qp::factor::{QpFactor, SparseRows};
use crate::linalg;
use nalgebra::{DMatrix, DVector};

/// Stopping rules of the network.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkSettings {
    /// α, the Euler step in units of ε on the certified-scaled QP, in (0, 1]: 1 is the
    /// forward–backward step; smaller values relax it (slower, still convergent).
    pub step: f64,
    /// ε, the relative tolerance of the KKT residuals (see the module docs).
    pub tolerance: f64,
    /// Iteration cap.
    pub max_iterations: u32,
    /// Wall-time budget (ns): realtime use only, since it makes results depend on the clock.
    pub time_budget_ns: Option<u64>,
}

impl Default for NetworkSettings {
    fn default() -> Self {
        Self { step: 1.0, tolerance: 1e-8, max_iterations: 5000, time_budget_ns: None }
    }
}

/// The KKT residuals of the returned point, relative as in the module docs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KktResiduals {
    /// Primal residual / ς (W-norm distance to feasibility, relative).
    pub primal: f64,
    /// Projection residual / ς.
    pub projection: f64,
    /// Complementarity gap / ς².
    pub gap: f64,
}

/// The outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkReport {
    /// How it ended.
    pub status: SolveStatus,
    /// Network passes (evaluations of the output equation; the last one met the tolerance
    /// when `solved`).
    pub iterations: u32,
    /// The residuals at the returned point.
    pub residuals: KktResiduals,
    /// λ̄, the certified bound on λ_max of the unit-diagonal EW⁻¹Eᵀ the rows were scaled by.
    pub eigenvalue_bound: f64,
}

/// The network's workspace for QPs of n variables and m rows.
#[derive(Debug, Clone)]
pub struct DualNetwork {
    settings: NetworkSettings,
    factor: QpFactor,
    rows: SparseRows,
    /// Column i: the leading-block part of L⁻¹E_iᵀ.
    lead: DMatrix<f64>,
    gram: DMatrix<f64>,
    scale: Vec<f64>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// Soft rows in scaled units: the dead band ρ₁/d_i (+∞ for a hard row) and 2ρ₂/d_i².
    band: Vec<f64>,
    damping: Vec<f64>,
    dual: Vec<f64>,
    previous_dual: Vec<f64>,
    /// y = Ẽz of the last pass.
    activation: Vec<f64>,
    /// Eᵀu − c of the current and the previous pass.
    rhs: Vec<f64>,
    previous_rhs: Vec<f64>,
    primal: DVector<f64>,
    previous_primal: Vec<f64>,
    scaled_linear: Vec<f64>,
    power: Vec<f64>,
    power_next: Vec<f64>,
}

impl DualNetwork {
    /// A workspace for n variables and m rows.
    pub fn new(settings: NetworkSettings, n: usize, m: usize) -> Self {
        Self {
            settings,
            factor: QpFactor::new(n),
            rows: SparseRows::new(m, n),
            lead: DMatrix::zeros(n, m),
            gram: DMatrix::zeros(n, n),
            scale: vec![0.0; m],
            lower: vec![0.0; m],
            upper: vec![0.0; m],
            band: vec![f64::INFINITY; m],
            damping: vec![0.0; m],
            dual: vec![0.0; m],
            previous_dual: vec![0.0; m],
            activation: vec![0.0; m],
            rhs: vec![0.0; n],
            previous_rhs: vec![0.0; n],
            primal: DVector::zeros(n),
            previous_primal: vec![0.0; n],
            scaled_linear: vec![0.0; n],
            power: vec![0.0; n],
            power_next: vec![0.0; n],
        }
    }

    /// The settings.
    pub fn settings(&self) -> &NetworkSettings {
        &self.settings
    }

    /// Changes the settings (e.g. a realtime budget); sizes stay.
    pub fn set_settings(&mut self, settings: NetworkSettings) {
        self.settings = settings;
    }

    /// The primal solution z of the last solve.
    pub fn solution(&self) -> &DVector<f64> {
        &self.primal
    }

    /// Solves `qp` starting from the unscaled multipliers `warm` (zeros for a cold start);
    /// on return `warm` holds the final multipliers (zeros after `infeasible` or
    /// `numerical_error`). On `infeasible` or `numerical_error` the solution is the
    /// unconstrained minimizer −W⁻¹c (finite whenever W is factorizable), or zero.
    pub fn solve(&mut self, qp: &DenseQp, warm: &mut DVector<f64>) -> NetworkReport {
        let clock = self.settings.time_budget_ns.map(|_| Stopwatch::start());
        let fail = |s: &mut Self, status, warm: &mut DVector<f64>| {
            s.primal.fill(0.0);
            warm.fill(0.0);
            NetworkReport { status, iterations: 0, residuals: KktResiduals::default(), eigenvalue_bound: 0.0 }
        };
        if !qp.is_well_formed() || !self.factor.factor(&qp.w) {
            return fail(self, SolveStatus::NumericalError, warm);
        }
        self.rows.fill(&qp.e);
        let bound = self.scale_rows(qp);
        // v = L⁻¹c: ‖z₀‖_W = ‖v‖; the unconstrained minimizer is the fallback answer.
        self.scaled_linear.copy_from_slice(qp.c.as_slice());
        self.factor.forward(&mut self.scaled_linear);
        let unconstrained_norm = self.scaled_linear.iter().map(|v| v * v).sum::<f64>().sqrt();
        let infeasible_row = (0..qp.rows()).any(|i| {
            qp.soft[i].is_none()
                && (qp.lower[i] > qp.upper[i] || (self.scale[i] == 0.0 && (qp.lower[i] > 0.0 || qp.upper[i] < 0.0)))
        });
        if infeasible_row {
            self.unconstrained_answer(warm);
            return NetworkReport {
                status: SolveStatus::Infeasible,
                iterations: 0,
                residuals: KktResiduals::default(),
                eigenvalue_bound: bound,
            };
        }
        for i in 0..qp.rows() {
            self.dual[i] = if self.scale[i] > 0.0 { warm[i] / self.scale[i] } else { 0.0 };
        }
        let kappa = 1.0 / bound.sqrt();
        let mut report = NetworkReport {
            status: SolveStatus::MaxIterations,
            iterations: 0,
            residuals: KktResiduals::default(),
            eigenvalue_bound: bound,
        };
        while report.iterations < self.settings.max_iterations {
            report.iterations += 1;
            let (absolute, norm) = self.pass(qp, kappa);
            let scale = norm.max(f64::MIN_POSITIVE);
            report.residuals = KktResiduals {
                primal: absolute.primal / scale,
                projection: absolute.projection / scale,
                gap: absolute.gap / (scale * scale),
            };
            if !absolute.projection.is_finite() || !norm.is_finite() {
                report.status = SolveStatus::NumericalError;
                break;
            }
            // ε relative to ς = ‖z‖_W, with a floor at rounding level of the data's scale.
            let distance = self.settings.tolerance * norm + 1e-14 * (1.0 + unconstrained_norm);
            if absolute.primal <= distance
                && absolute.projection <= distance
                && absolute.gap <= self.settings.tolerance * norm * norm + distance * distance
            {
                report.status = SolveStatus::Solved;
                break;
            }
            if report.iterations > 1 && self.certifies_infeasibility(qp, norm) {
                report.status = SolveStatus::Infeasible;
                break;
            }
            self.update(qp);
            if let (Some(budget), Some(clock)) = (self.settings.time_budget_ns, clock)
                && report.iterations.is_multiple_of(16)
                && clock.elapsed_ns() >= budget
            {
                report.status = SolveStatus::MaxTime;
                break;
            }
        }
        match report.status {
            SolveStatus::Infeasible | SolveStatus::NumericalError => self.unconstrained_answer(warm),
            _ => {
                for i in 0..qp.rows() {
                    warm[i] = self.dual[i] * self.scale[i];
                }
            }
        }
        report
    }

    /// Row scales d_i = 1/(‖L⁻¹E_iᵀ‖·√λ̄) (0 for a zero row) and the scaled bounds; returns λ̄.
    fn scale_rows(&mut self, qp: &DenseQp) -> f64 {
        let n = qp.variables();
        let k = self.factor.dense_block();
        let l = self.factor.matrix();
        self.gram.as_mut_slice().fill(0.0);
        for i in 0..qp.rows() {
            let (cols, vals) = self.rows.row(i);
            // Leading part: L₁⁻¹ E_i[..k]; tail entries: E_ij / √D_j.
            let mut col = self.lead.column_mut(i);
            col.fill(0.0);
            let mut has_lead = false;
            for (&j, &v) in cols.iter().zip(vals) {
                if j < k {
                    col[j] = v;
                    has_lead = true;
                }
            }
            if has_lead {
                linalg::forward_substitute(l, &mut col.as_mut_slice()[..k]);
            }
            let mut norm2 = if has_lead { col.rows(0, k).norm_squared() } else { 0.0 };
            for (&j, &v) in cols.iter().zip(vals) {
                if j >= k {
                    norm2 += (v / l[(j, j)]).powi(2);
                }
            }
            let norm = norm2.sqrt();
            self.scale[i] = if norm > 0.0 { 1.0 / norm } else { 0.0 };
            if norm == 0.0 {
                continue;
            }
            // Σ ŷ_i ŷ_iᵀ with ŷ_i = L⁻¹E_iᵀ/‖·‖, over its nonzero pattern.
            let inv2 = 1.0 / norm2;
            if has_lead {
                for a in 0..k {
                    for b in 0..=a {
                        self.gram[(a, b)] += col[a] * col[b] * inv2;
                    }
                }
            }
            for (&j, &v) in cols.iter().zip(vals) {
                if j < k {
                    continue;
                }
                let t = v / l[(j, j)];
                if has_lead {
                    for a in 0..k {
                        self.gram[(j, a)] += t * col[a] * inv2;
                    }
                }
                for (&j2, &v2) in cols.iter().zip(vals) {
                    if j2 >= k && j2 <= j {
                        self.gram[(j, j2)] += t * (v2 / l[(j2, j2)]) * inv2;
                    }
                }
            }
        }
        for a in 0..n {
            for b in 0..a {
                self.gram[(b, a)] = self.gram[(a, b)];
            }
        }
        let bound = certified_bound(&self.gram, &mut self.power, &mut self.power_next).max(f64::MIN_POSITIVE);
        let root = bound.sqrt();
        for i in 0..qp.rows() {
            self.scale[i] /= root;
            let d = self.scale[i];
            self.lower[i] = qp.lower[i] * d;
            self.upper[i] = qp.upper[i] * d;
            // A soft zero row contributes a constant; with d = 0 its neuron stays at u = 0.
            (self.band[i], self.damping[i]) = match qp.soft[i] {
                Some(p) if d > 0.0 => (p.l1 / d, 2.0 * p.quadratic / (d * d)),
                Some(_) => (0.0, 0.0),
                None => (f64::INFINITY, 0.0),
            };
        }
        bound
    }

    /// One evaluation of the output equation and the residuals at the current u. Returns the
    /// absolute residuals (W-norm distances, and the gap) and ς.
    fn pass(&mut self, qp: &DenseQp, kappa: f64) -> (KktResiduals, f64) {
        std::mem::swap(&mut self.rhs, &mut self.previous_rhs);
        self.previous_primal.copy_from_slice(self.primal.as_slice());
        // z = W⁻¹(Ẽᵀu − c), Ẽ = diag(d) E.
        for (r, c) in self.rhs.iter_mut().zip(qp.c.iter()) {
            *r = -c;
        }
        for i in 0..qp.rows() {
            let a = self.dual[i] * self.scale[i];
            if a != 0.0 {
                self.rows.add_transposed(i, a, &mut self.rhs);
            }
        }
        self.primal.copy_from_slice(&self.rhs);
        self.factor.solve(self.primal.as_mut_slice());
        // ‖z‖²_W = zᵀWz = zᵀ(Ẽᵀu − c).
        let norm = self.primal.iter().zip(&self.rhs).map(|(z, r)| z * r).sum::<f64>().max(0.0).sqrt();
        let (mut primal, mut projection, mut gap) = (0.0f64, 0.0f64, 0.0f64);
        for i in 0..qp.rows() {
            let y = self.scale[i] * self.rows.dot(i, self.primal.as_slice());
            self.activation[i] = y;
            let (lo, hi, u) = (self.lower[i], self.upper[i], self.dual[i]);
            let excess = (lo - y).max(y - hi).max(0.0);
            let (band, damping) = (self.band[i], self.damping[i]);
            projection = projection.max((y - self.activation_of(i, y - u)).abs());
            // Fenchel–Young gap h(y) + h*(−u) + u·y ≥ 0 of the row's penalty h.
            let support = if u > 0.0 {
                -u * lo
            } else if u < 0.0 {
                -u * hi
            } else {
                0.0
            };
            if !support.is_finite() {
                continue; // the projection residual measures a multiplier on an infinite bound
            }
            if band.is_infinite() {
                primal = primal.max(excess);
                gap += (support + u * y).max(0.0);
            } else {
                let beyond = (u.abs() - band).max(0.0);
                let conjugate = if damping > 0.0 { beyond * beyond / (2.0 * damping) } else { 0.0 };
                gap += (band * excess + 0.5 * damping * excess * excess + support + conjugate + u * y).max(0.0);
            }
        }
        (KktResiduals { primal: primal / kappa, projection: projection / kappa, gap }, norm)
    }

    /// The Euler step u ← u + α(g(y − u) − y) with y = Ẽz of the last pass.
    fn update(&mut self, qp: &DenseQp) {
        let alpha = self.settings.step;
        self.previous_dual.copy_from_slice(&self.dual);
        for i in 0..qp.rows() {
            let y = self.activation[i];
            let projected = self.activation_of(i, y - self.dual[i]);
            self.dual[i] += alpha * (projected - y);
        }
    }

    /// g_i(x): the clamp onto [l_i, h_i] for a hard row, the prox of the penalty for a soft one.
    #[inline]
    fn activation_of(&self, i: usize, x: f64) -> f64 {
        let (lo, hi, band) = (self.lower[i], self.upper[i], self.band[i]);
        if x > hi {
            hi + if band.is_finite() { (x - hi - band).max(0.0) / (1.0 + self.damping[i]) } else { 0.0 }
        } else if x < lo {
            lo - if band.is_finite() { (lo - x - band).max(0.0) / (1.0 + self.damping[i]) } else { 0.0 }
        } else {
            x
        }
    }

    /// The last increment d = u_k − u_{k−1} as a Farkas certificate: min_{y∈B} dᵀy > 0 while
    /// Ẽᵀd is so small that no point with ‖z‖_W ≤ 10⁶·ς can be feasible.
    fn certifies_infeasibility(&self, qp: &DenseQp, norm: f64) -> bool {
        let mut support = 0.0;
        for i in 0..qp.rows() {
            let d = self.dual[i] - self.previous_dual[i];
            if self.band[i].is_finite() {
                continue; // a soft row is always satisfiable: its multiplier does not drift
            }
            support += if d > 0.0 {
                d * self.lower[i]
            } else if d < 0.0 {
                d * self.upper[i]
            } else {
                0.0
            };
        }
        if !support.is_finite() || support <= 0.0 {
            return false;
        }
        // ‖Ẽᵀd‖²_{W⁻¹} = (Ẽᵀd)ᵀ W⁻¹ (Ẽᵀd) = (rhs_k − rhs_{k−1})ᵀ (z_k − z_{k−1}).
        let leak: f64 = self
            .rhs
            .iter()
            .zip(&self.previous_rhs)
            .zip(self.primal.iter().zip(&self.previous_primal))
            .map(|((r, pr), (z, pz))| (r - pr) * (z - pz))
            .sum::<f64>()
            .max(0.0)
            .sqrt();
        support > leak * 1e6 * norm.max(f64::MIN_POSITIVE)
    }

    fn unconstrained_answer(&mut self, warm: &mut DVector<f64>) {
        // −W⁻¹c = −L⁻ᵀ(L⁻¹c).
        for (z, v) in self.primal.iter_mut().zip(&self.scaled_linear) {
            *z = -v;
        }
        self.factor.backward(self.primal.as_mut_slice());
        warm.fill(0.0);
    }
}

/// A certified upper bound on λ_max of the symmetric positive semidefinite `a` (n×n): the
/// smallest of ‖a‖_F and the Collatz–Wielandt bounds max_i (|a| x)_i / x_i for x = 1
/// (Gershgorin) and for x after three power iterations of |a|. Each is ≥ λ_max(a): ‖a‖_F ≥
/// ‖a‖₂; and λ_max(a) ≤ ρ(|a|) ≤ max_i (|a|x)_i/x_i for every x > 0 (Perron–Frobenius,
/// Collatz–Wielandt). The power iterations make the last one tight when the rows are strongly
/// and positively correlated (consecutive yaw-rate rows), where Gershgorin is loose.
pub fn certified_bound(a: &DMatrix<f64>, x: &mut [f64], next: &mut [f64]) -> f64 {
    let n = a.nrows();
    if n == 0 {
        return 0.0;
    }
    let frobenius = a.norm();
    x.fill(1.0);
    let mut best = frobenius;
    for round in 0..4 {
        let mut ratio = 0.0f64;
        let mut largest = 0.0f64;
        for i in 0..n {
            let s: f64 = (0..n).map(|j| a[(i, j)].abs() * x[j]).sum();
            next[i] = s;
            ratio = ratio.max(s / x[i]);
            largest = largest.max(s);
        }
        best = best.min(ratio);
        if round == 3 || largest.is_nan() || largest <= 0.0 {
            break;
        }
        // Next x: |a|x normalized, kept strictly positive.
        for i in 0..n {
            x[i] = (next[i] / largest).max(1e-12);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_soft_neuron_holds_exactly_above_its_multiplier_and_yields_below() {
        use crate::control::qp::SoftPenalty;
        let mut qp = DenseQp::hard(
            DMatrix::from_element(1, 1, 1.0),
            DVector::from_element(1, -3.0),
            DMatrix::from_element(1, 1, 1.0),
            DVector::from_element(1, f64::NEG_INFINITY),
            DVector::from_element(1, 1.0),
        );
        let mut network = DualNetwork::new(NetworkSettings::default(), 1, 1);
        for (l1, expected) in [(5.0, 1.0), (1.0, 1.5)] {
            qp.soft[0] = Some(SoftPenalty { l1, quadratic: 0.5 });
            let mut dual = DVector::zeros(1);
            let report = network.solve(&qp, &mut dual);
            assert_eq!(report.status, SolveStatus::Solved, "{report:?}");
            assert!((network.solution()[0] - expected).abs() < 1e-8, "ρ₁ = {l1}: {}", network.solution()[0]);
        }
    }

    #[test]
    fn the_bound_is_never_below_the_largest_eigenvalue() {
        let mut x = vec![0.0; 4];
        let mut y = vec![0.0; 4];
        for seed in 0..50u64 {
            let b =
                DMatrix::from_fn(4, 6, |i, j| (((seed * 31 + i as u64 * 7 + j as u64 * 13) % 17) as f64 - 8.0) / 3.0);
            let a = &b * b.transpose();
            let exact = a.clone().symmetric_eigen().eigenvalues.max();
            let bound = certified_bound(&a, &mut x, &mut y);
            assert!(bound >= exact * (1.0 - 1e-12), "seed {seed}: {bound} < {exact}");
        }
        // Strongly correlated unit rows: ones(4)·ones(4)ᵀ has λ_max = 4 = the bound.
        let a = DMatrix::from_element(4, 4, 1.0);
        assert!((certified_bound(&a, &mut x, &mut y) - 4.0).abs() < 1e-12);
    }
}
