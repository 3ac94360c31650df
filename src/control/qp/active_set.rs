//! A dense dual active-set solver for strictly convex QPs with two-sided rows,
//!   min ½ zᵀ W z + cᵀ z  subject to  l ≤ E z ≤ h,
//! after Goldfarb & Idnani, "A numerically stable dual method for solving strictly convex
//! quadratic programs" (Math. Prog. 27, 1983), in the form of DAQP (Arnström, Bemporad &
//! Axehill, "A dual active-set solver for embedded quadratic programming using recursive
//! LDLᵀ updates", IEEE TAC 67(8), 2022).
//!
//! **Least-distance form.** With W = L Lᵀ, v = L⁻¹c and w = Lᵀz + v the objective is
//! ½‖w‖² − ½‖v‖², and row i reads l_i − E_i z₀ ≤ m_iᵀ w ≤ h_i − E_i z₀ with m_i = L⁻¹E_iᵀ and
//! z₀ = −W⁻¹c, the unconstrained minimizer. Rows are normalized, m̂_i = m_i/‖m_i‖, so that a
//! violation of the normalized row is the W-norm distance z must move to satisfy it.
//!
//! **Iteration** (DAQP, Algorithm 1). The iterate is a working set A (each row with the side
//! it holds: lower, upper, or both for an equality) and dual-feasible multipliers λ_A
//! (λ ≥ 0 on a lower side, ≤ 0 on an upper side, free on an equality). Each step solves the
//! equality-constrained problem of A, K λ* = b̂_A with K = M̂_A M̂_Aᵀ kept as an LDLᵀ factor
//! updated when a row enters (one forward solve) or leaves (a rank-one update of the trailing
//! block, Gill, Golub, Murray & Saunders 1974, method C1):
//! - λ* dual feasible: λ = λ*, w = M̂_Aᵀλ. If no row is violated by more than the tolerance,
//!   z = z₀ + L⁻ᵀw is optimal; else the most violated row joins A with λ = 0.
//! - λ* not dual feasible: λ moves toward λ* until the first multiplier reaches 0, and that
//!   row leaves A (the dual objective does not decrease).
//! - The joining row is linearly dependent on A (K singular, m̂_j = M̂_Aᵀp): λ moves along
//!   (−s p, s), which leaves w unchanged and increases the dual objective, until a multiplier
//!   of A reaches 0 and leaves. If none ever does, the dual is unbounded: the QP is
//!   **infeasible** (the Goldfarb–Idnani test).
//!
//! **Warm start**: the working set of the previous solve (rows that are no longer valid or
//! independent are skipped), with λ = 0, which is always dual feasible.
//!
//! **Solved** means: every row within ε·‖z‖_W + 1e-14·(1 + ‖z₀‖_W) of its bounds in W-norm
//! distance (ε = `tolerance`), λ dual feasible (wrong-signed by at most ε relative), and the rows
//! of A hold with equality (by construction): z is then the exact optimum of the QP up to
//! rounding and that tolerance.
//!
//! Everything runs in buffers allocated by [`ActiveSetSolver::new`]; a solve allocates nothing.

use super::DenseQp;
use super::factor::{QpFactor, SparseRows};
use crate::control::SolveStatus;
use nalgebra::{DMatrix, DVector};

/// Stopping rules of [`ActiveSetSolver`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActiveSetSettings {
    /// ε: relative primal tolerance (W-norm distance of a violated row, relative to
    /// max(‖z‖_W, ‖z₀‖_W)) and relative dual-sign tolerance.
    pub tolerance: f64,
    /// Iteration cap (one iteration adds or removes one row).
    pub max_iterations: u32,
    /// Start from the previous solve's working set.
    pub warm_start: bool,
}

impl Default for ActiveSetSettings {
    fn default() -> Self {
        Self { tolerance: 1e-10, max_iterations: 500, warm_start: true }
    }
}

/// The outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActiveSetReport {
    /// How it ended.
    pub status: SolveStatus,
    /// Rows added or removed.
    pub iterations: u32,
    /// Rows in the final working set.
    pub active: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Inactive,
    Lower,
    Upper,
    Equality,
}

impl Side {
    /// +1 where λ ≥ 0 is dual feasible, −1 where λ ≤ 0 is, 0 for a free multiplier.
    fn sign(self) -> f64 {
        match self {
            Side::Lower => 1.0,
            Side::Upper => -1.0,
            _ => 0.0,
        }
    }
}

/// The solver's workspace for QPs of n variables and m rows, s of them soft.
///
/// A QP with soft rows is solved in its slack form ([`DenseQp::with_slacks`]: n + s variables,
/// m + 2s rows); solution and multipliers are reported for the QP as given (a soft row's
/// multiplier is the sum of its two slack-form rows').
#[derive(Debug, Clone)]
pub struct ActiveSetSolver {
    core: Core,
    expanded: DenseQp,
    soft: usize,
    solution: DVector<f64>,
    multipliers: DVector<f64>,
}

impl ActiveSetSolver {
    /// A workspace for n variables and m hard rows.
    pub fn new(settings: ActiveSetSettings, n: usize, m: usize) -> Self {
        Self::with_soft_rows(settings, n, m, 0)
    }

    /// A workspace for n variables and m rows of which `soft` are soft.
    pub fn with_soft_rows(settings: ActiveSetSettings, n: usize, m: usize, soft: usize) -> Self {
        let (n2, m2) = (n + soft, m + 2 * soft);
        Self {
            core: Core::new(settings, n2, m2),
            expanded: DenseQp::zeros(if soft > 0 { n2 } else { 0 }, if soft > 0 { m2 } else { 0 }),
            soft,
            solution: DVector::zeros(n),
            multipliers: DVector::zeros(m),
        }
    }

    /// The settings.
    pub fn settings(&self) -> &ActiveSetSettings {
        &self.core.settings
    }

    /// The solution z of the last solve (the unconstrained minimizer, or zero, when it failed).
    pub fn solution(&self) -> &DVector<f64> {
        &self.solution
    }

    /// The multipliers u of the last solve (W z + c = Eᵀ u at a hard optimum; u_i > 0 on an
    /// active lower bound, < 0 on an active upper one, 0 on inactive rows; for a soft row, its
    /// penalty's subgradient, ρ₁ + 2ρ₂·excess when it is exceeded).
    pub fn multipliers(&self) -> &DVector<f64> {
        &self.multipliers
    }

    /// Forgets the working set: the next solve starts cold.
    pub fn reset(&mut self) {
        self.core.reset();
    }

    /// Solves `qp` (sized as at construction, with as many soft rows; otherwise
    /// `numerical_error`).
    pub fn solve(&mut self, qp: &DenseQp) -> ActiveSetReport {
        let (n, m) = (self.solution.len(), self.multipliers.len());
        if qp.variables() != n || qp.rows() != m || qp.soft.len() != m || qp.soft_rows() != self.soft {
            self.solution.fill(0.0);
            self.multipliers.fill(0.0);
            return ActiveSetReport { status: SolveStatus::NumericalError, iterations: 0, active: 0 };
        }
        let report = if self.soft == 0 {
            self.core.solve(qp)
        } else {
            qp.with_slacks(&mut self.expanded);
            self.core.solve(&self.expanded)
        };
        self.solution.copy_from(&self.core.primal.rows(0, n));
        // Soft row i became rows `row` (upper side) and `row + 1` (lower side).
        let mut row = 0;
        for i in 0..m {
            if qp.soft[i].is_some() {
                self.multipliers[i] = self.core.multipliers[row] + self.core.multipliers[row + 1];
                row += 2;
            } else {
                self.multipliers[i] = self.core.multipliers[row];
                row += 1;
            }
        }
        report
    }
}

/// The dual active-set iteration on a QP with hard rows.
#[derive(Debug, Clone)]
struct Core {
    settings: ActiveSetSettings,
    factor: QpFactor,
    rows: SparseRows,
    /// Column i: m̂_i = L⁻¹E_iᵀ / ‖L⁻¹E_iᵀ‖.
    normalized: DMatrix<f64>,
    norms: Vec<f64>,
    side: Vec<Side>,
    /// Rows of the working set in factor order.
    active: Vec<usize>,
    /// λ̂ of the working set (normalized rows), by position.
    lambda: Vec<f64>,
    target: Vec<f64>,
    /// LDLᵀ of K: unit lower factor below the diagonal, D on it.
    ldl: DMatrix<f64>,
    column: Vec<f64>,
    direction: Vec<f64>,
    unconstrained: Vec<f64>,
    scaled_linear: Vec<f64>,
    w: Vec<f64>,
    primal: DVector<f64>,
    values: Vec<f64>,
    multipliers: DVector<f64>,
    warm_rows: Vec<(usize, Side)>,
}

/// A pivot below this (relative to the unit diagonal of K) means the joining row is linearly
/// dependent on the working set.
const SINGULAR: f64 = 1e-11;

impl Core {
    fn new(settings: ActiveSetSettings, n: usize, m: usize) -> Self {
        let cap = n + 1;
        Self {
            settings,
            factor: QpFactor::new(n),
            rows: SparseRows::new(m, n),
            normalized: DMatrix::zeros(n, m),
            norms: vec![0.0; m],
            side: vec![Side::Inactive; m],
            active: Vec::with_capacity(cap),
            lambda: Vec::with_capacity(cap),
            target: vec![0.0; cap],
            ldl: DMatrix::zeros(cap, cap),
            column: vec![0.0; cap],
            direction: vec![0.0; cap],
            unconstrained: vec![0.0; n],
            scaled_linear: vec![0.0; n],
            w: vec![0.0; n],
            primal: DVector::zeros(n),
            values: vec![0.0; m],
            multipliers: DVector::zeros(m),
            warm_rows: Vec::with_capacity(m),
        }
    }

    fn reset(&mut self) {
        self.active.clear();
        self.lambda.clear();
        self.side.fill(Side::Inactive);
    }

    fn solve(&mut self, qp: &DenseQp) -> ActiveSetReport {
        // Remember the working set before the buffers are reused.
        self.warm_rows.clear();
        if self.settings.warm_start {
            for &i in &self.active {
                self.warm_rows.push((i, self.side[i]));
            }
        }
        self.active.clear();
        self.lambda.clear();
        self.side.fill(Side::Inactive);
        self.multipliers.fill(0.0);
        let failed = |s: &mut Self, status| {
            s.primal.fill(0.0);
            ActiveSetReport { status, iterations: 0, active: 0 }
        };
        if !qp.is_well_formed() {
            return failed(self, SolveStatus::NumericalError);
        }
        if !self.factor.factor(&qp.w) {
            return failed(self, SolveStatus::NumericalError);
        }
        self.set_up(qp);
        self.primal.copy_from_slice(&self.unconstrained);
        if (0..qp.rows()).any(|i| qp.lower[i] > qp.upper[i]) || self.has_infeasible_zero_row(qp) {
            return ActiveSetReport { status: SolveStatus::Infeasible, iterations: 0, active: 0 };
        }
        self.warm_start(qp);
        let report = self.iterate(qp);
        for (p, &i) in self.active.iter().enumerate() {
            self.multipliers[i] = self.lambda[p] / self.norms[i];
        }
        report
    }

    /// z₀ = −W⁻¹c, v = L⁻¹c, the normalized rows m̂_i and their norms.
    fn set_up(&mut self, qp: &DenseQp) {
        let n = qp.variables();
        self.rows.fill(&qp.e);
        self.scaled_linear.copy_from_slice(qp.c.as_slice());
        self.factor.forward(&mut self.scaled_linear);
        for j in 0..n {
            self.unconstrained[j] = -self.scaled_linear[j];
        }
        self.factor.backward(&mut self.unconstrained);
        for i in 0..qp.rows() {
            let mut col = self.normalized.column_mut(i);
            col.fill(0.0);
            let (cols, vals) = self.rows.row(i);
            for (&j, &v) in cols.iter().zip(vals) {
                col[j] = v;
            }
            self.factor.forward(col.as_mut_slice());
            let norm = col.norm();
            self.norms[i] = norm;
            if norm > 0.0 {
                col /= norm;
            }
        }
    }

    /// A zero row is feasible only if 0 lies within its bounds.
    fn has_infeasible_zero_row(&self, qp: &DenseQp) -> bool {
        (0..qp.rows()).any(|i| self.norms[i] == 0.0 && (qp.lower[i] > 0.0 || qp.upper[i] < 0.0))
    }

    /// b̂_i: the bound of `side` in the normalized least-distance form.
    fn shifted_bound(&self, qp: &DenseQp, i: usize, side: Side) -> f64 {
        let bound = if side == Side::Upper { qp.upper[i] } else { qp.lower[i] };
        (bound - self.rows.dot(i, &self.unconstrained)) / self.norms[i]
    }

    fn warm_start(&mut self, qp: &DenseQp) {
        for k in 0..self.warm_rows.len() {
            let (i, side) = self.warm_rows[k];
            let valid = self.norms[i] > 0.0
                && match side {
                    Side::Lower => qp.lower[i].is_finite() && qp.lower[i] < qp.upper[i],
                    Side::Upper => qp.upper[i].is_finite() && qp.lower[i] < qp.upper[i],
                    Side::Equality => qp.lower[i] == qp.upper[i],
                    Side::Inactive => false,
                };
            if valid && self.active.len() < self.factor.size() && self.append_row(i) {
                self.side[i] = side;
                self.lambda.push(0.0);
            }
        }
    }

    fn iterate(&mut self, qp: &DenseQp) -> ActiveSetReport {
        let tol = self.settings.tolerance;
        let mut iterations = 0;
        // A row that is joining while linearly dependent on the working set: (row, side, λ̂).
        let mut dependent: Option<(usize, Side, f64, f64)> = None;
        while iterations < self.settings.max_iterations {
            iterations += 1;
            if let Some((j, side, s, multiplier)) = dependent {
                let Some(multiplier) = self.dependent_step(s, multiplier) else {
                    return ActiveSetReport { status: SolveStatus::Infeasible, iterations, active: self.active.len() };
                };
                dependent = Some((j, side, s, multiplier));
                if self.append_row(j) {
                    self.side[j] = side;
                    self.lambda.push(multiplier);
                    dependent = None;
                }
                continue;
            }
            self.equality_multipliers(qp);
            let blocking = self.blocking_step();
            if let Some(position) = blocking {
                self.remove_position(position);
                continue;
            }
            let (norm, unconstrained_norm) = self.primal_point();
            let Some((j, side, s)) = self.most_violated(qp, tol * norm + 1e-14 * (1.0 + unconstrained_norm)) else {
                return ActiveSetReport { status: SolveStatus::Solved, iterations, active: self.active.len() };
            };
            if self.append_row(j) {
                self.side[j] = side;
                self.lambda.push(0.0);
            } else {
                dependent = Some((j, side, s, 0.0));
            }
        }
        ActiveSetReport { status: SolveStatus::MaxIterations, iterations, active: self.active.len() }
    }

    /// λ* of the working set: K λ* = b̂_A.
    fn equality_multipliers(&mut self, qp: &DenseQp) {
        let k = self.active.len();
        for p in 0..k {
            let i = self.active[p];
            self.target[p] = self.shifted_bound(qp, i, self.side[i]);
        }
        // L y = b, y ← D⁻¹ y, Lᵀ x = y.
        for p in 0..k {
            let mut s = self.target[p];
            for q in 0..p {
                s -= self.ldl[(p, q)] * self.target[q];
            }
            self.target[p] = s;
        }
        for p in 0..k {
            self.target[p] /= self.ldl[(p, p)];
        }
        for p in (0..k).rev() {
            let mut s = self.target[p];
            for q in p + 1..k {
                s -= self.ldl[(q, p)] * self.target[q];
            }
            self.target[p] = s;
        }
    }

    /// If λ* is dual feasible, λ ← λ* and `None`; else λ moves toward λ* until the first
    /// multiplier reaches 0 and its position is returned.
    fn blocking_step(&mut self) -> Option<usize> {
        let k = self.active.len();
        let scale = self.target[..k].iter().fold(1.0f64, |a, v| a.max(v.abs()));
        let slack = self.settings.tolerance * scale;
        let mut step = 1.0;
        let mut blocking = None;
        for p in 0..k {
            let sign = self.side[self.active[p]].sign();
            if sign != 0.0 && sign * self.target[p] < -slack {
                // λ_p ≥ 0 in the signed sense; the segment λ + t(λ* − λ) leaves at t_p.
                let current = sign * self.lambda[p];
                let t = current / (current - sign * self.target[p]);
                if t < step {
                    step = t;
                    blocking = Some(p);
                }
            }
        }
        for p in 0..k {
            self.lambda[p] += step * (self.target[p] - self.lambda[p]);
        }
        if let Some(p) = blocking {
            self.lambda[p] = 0.0;
        }
        blocking
    }

    /// w = M̂_Aᵀλ, z = z₀ + L⁻ᵀw and E z; returns (‖z‖_W, ‖z₀‖_W).
    fn primal_point(&mut self) -> (f64, f64) {
        self.w.fill(0.0);
        for (p, &i) in self.active.iter().enumerate() {
            let l = self.lambda[p];
            for (wj, mj) in self.w.iter_mut().zip(self.normalized.column(i).iter()) {
                *wj += l * mj;
            }
        }
        // ‖z‖_W = ‖Lᵀz‖ = ‖w − v‖, ‖z₀‖_W = ‖v‖.
        let (mut zw, mut z0w) = (0.0, 0.0);
        for (wj, vj) in self.w.iter().zip(&self.scaled_linear) {
            zw += (wj - vj) * (wj - vj);
            z0w += vj * vj;
        }
        // z = z₀ + L⁻ᵀw (w is rebuilt at the next call, so it is overwritten in place).
        self.factor.backward(&mut self.w);
        for (z, (z0, d)) in self.primal.iter_mut().zip(self.unconstrained.iter().zip(&self.w)) {
            *z = z0 + d;
        }
        for i in 0..self.values.len() {
            self.values[i] = self.rows.dot(i, self.primal.as_slice());
        }
        (zw.sqrt(), z0w.sqrt())
    }

    /// The inactive row violated most (in W-norm distance) beyond `tolerance`, with the side to
    /// hold and the sign its multiplier takes (+1 below the lower bound, −1 above the upper).
    fn most_violated(&self, qp: &DenseQp, tolerance: f64) -> Option<(usize, Side, f64)> {
        let mut worst = tolerance;
        let mut found = None;
        for i in 0..qp.rows() {
            if self.side[i] != Side::Inactive || self.norms[i] == 0.0 {
                continue;
            }
            let y = self.values[i];
            let (below, above) = ((qp.lower[i] - y) / self.norms[i], (y - qp.upper[i]) / self.norms[i]);
            let equality = qp.lower[i] == qp.upper[i];
            if below > worst {
                worst = below;
                found = Some((i, if equality { Side::Equality } else { Side::Lower }, 1.0));
            }
            if above > worst {
                worst = above;
                found = Some((i, if equality { Side::Equality } else { Side::Upper }, -1.0));
            }
        }
        found
    }

    /// Appends row `j` to the LDLᵀ factor of K. Returns false (factor unchanged, `direction`
    /// holding p with K p = M̂_A m̂_j) if m̂_j is linearly dependent on the working set.
    fn append_row(&mut self, j: usize) -> bool {
        let k = self.active.len();
        for p in 0..k {
            let i = self.active[p];
            self.column[p] = self.normalized.column(i).dot(&self.normalized.column(j));
        }
        // Forward solve with the unit lower factor: l' = L⁻¹ k_j.
        for p in 0..k {
            let mut s = self.column[p];
            for q in 0..p {
                s -= self.ldl[(p, q)] * self.column[q];
            }
            self.column[p] = s;
        }
        let mut pivot = 1.0;
        for p in 0..k {
            pivot -= self.column[p] * self.column[p] / self.ldl[(p, p)];
        }
        if pivot <= SINGULAR {
            // p = L⁻ᵀ D⁻¹ l'.
            for p in 0..k {
                self.direction[p] = self.column[p] / self.ldl[(p, p)];
            }
            for p in (0..k).rev() {
                let mut s = self.direction[p];
                for q in p + 1..k {
                    s -= self.ldl[(q, p)] * self.direction[q];
                }
                self.direction[p] = s;
            }
            return false;
        }
        for p in 0..k {
            self.ldl[(k, p)] = self.column[p] / self.ldl[(p, p)];
        }
        self.ldl[(k, k)] = pivot;
        self.active.push(j);
        true
    }

    /// The step for a dependent joining row (its multiplier λ̂_j so far, growing with sign s):
    /// λ_A ← λ_A − t s p, λ̂_j ← λ̂_j + t s, up to the first multiplier of A that reaches 0,
    /// which leaves. Returns the new λ̂_j, or `None` if no multiplier blocks (the QP is
    /// infeasible).
    fn dependent_step(&mut self, s: f64, multiplier: f64) -> Option<f64> {
        let k = self.active.len();
        let mut step = f64::INFINITY;
        let mut blocking = None;
        for p in 0..k {
            let sign = self.side[self.active[p]].sign();
            let change = -s * self.direction[p];
            if sign != 0.0 && sign * change < 0.0 {
                let t = (sign * self.lambda[p]).max(0.0) / (-sign * change);
                if t < step {
                    step = t;
                    blocking = Some(p);
                }
            }
        }
        let p = blocking?;
        for q in 0..k {
            self.lambda[q] -= step * s * self.direction[q];
        }
        self.lambda[p] = 0.0;
        self.remove_position(p);
        Some(multiplier + step * s)
    }

    /// Removes the row at `position` from the working set and the factor.
    fn remove_position(&mut self, position: usize) {
        let k = self.active.len();
        let row = self.active[position];
        self.side[row] = Side::Inactive;
        // Rank-one update of the trailing block: L₂₂D₂L₂₂ᵀ + d_q l lᵀ (method C1).
        let mut alpha = self.ldl[(position, position)];
        for r in position + 1..k {
            self.column[r] = self.ldl[(r, position)];
        }
        for c in position + 1..k {
            let p = self.column[c];
            let d = self.ldl[(c, c)];
            let d_new = d + alpha * p * p;
            let beta = p * alpha / d_new;
            alpha *= d / d_new;
            self.ldl[(c, c)] = d_new;
            for r in c + 1..k {
                self.column[r] -= p * self.ldl[(r, c)];
                self.ldl[(r, c)] += beta * self.column[r];
            }
        }
        // Close the gap: shift rows and columns after `position` up and left.
        for r in position..k - 1 {
            for c in 0..=r {
                let (sr, sc) = (r + 1, if c >= position { c + 1 } else { c });
                self.ldl[(r, c)] = self.ldl[(sr, sc)];
            }
        }
        self.active.remove(position);
        self.lambda.remove(position);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn qp(w: &[f64], c: &[f64], e: &[f64], lower: &[f64], upper: &[f64]) -> DenseQp {
        let n = c.len();
        let m = lower.len();
        DenseQp::hard(
            DMatrix::from_row_slice(n, n, w),
            DVector::from_column_slice(c),
            DMatrix::from_row_slice(m, n, e),
            DVector::from_column_slice(lower),
            DVector::from_column_slice(upper),
        )
    }

    #[test]
    fn a_box_constrained_qp_is_solved_exactly() {
        // min ½‖z‖² − (3, −3)ᵀz with |z_i| ≤ 1: z = (1, −1), multipliers (−2, 2).
        let problem = qp(&[1.0, 0.0, 0.0, 1.0], &[-3.0, 3.0], &[1.0, 0.0, 0.0, 1.0], &[-1.0, -1.0], &[1.0, 1.0]);
        let mut solver = ActiveSetSolver::new(ActiveSetSettings::default(), 2, 2);
        let report = solver.solve(&problem);
        assert_eq!(report.status, SolveStatus::Solved);
        assert!((solver.solution()[0] - 1.0).abs() < 1e-14 && (solver.solution()[1] + 1.0).abs() < 1e-14);
        assert!((solver.multipliers()[0] + 2.0).abs() < 1e-13 && (solver.multipliers()[1] - 2.0).abs() < 1e-13);
        // Warm: the same QP again needs one iteration (verify the working set).
        let warm = solver.solve(&problem);
        assert_eq!((warm.status, warm.iterations), (SolveStatus::Solved, 1));
    }

    #[test]
    fn duplicated_rows_and_equalities_are_handled() {
        // z₁ + z₂ = 1 twice (dependent equalities) and z₁ ≥ 0.8: z = (0.8, 0.2).
        let problem = qp(
            &[1.0, 0.0, 0.0, 1.0],
            &[0.0, 0.0],
            &[1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
            &[1.0, 1.0, 0.8],
            &[1.0, 1.0, f64::INFINITY],
        );
        let mut solver = ActiveSetSolver::new(ActiveSetSettings::default(), 2, 3);
        let report = solver.solve(&problem);
        assert_eq!(report.status, SolveStatus::Solved, "{report:?}");
        assert!((solver.solution()[0] - 0.8).abs() < 1e-12 && (solver.solution()[1] - 0.2).abs() < 1e-12);
    }

    #[test]
    fn a_soft_row_holds_exactly_above_its_multiplier_and_yields_below() {
        // min ½(z − 3)² with z ≤ 1: the hard multiplier is −2.
        let mut problem = qp(&[1.0], &[-3.0], &[1.0], &[f64::NEG_INFINITY], &[1.0]);
        problem.soft[0] = Some(crate::control::qp::SoftPenalty { l1: 5.0, quadratic: 0.5 });
        let mut solver = ActiveSetSolver::with_soft_rows(ActiveSetSettings::default(), 1, 1, 1);
        assert_eq!(solver.solve(&problem).status, SolveStatus::Solved);
        assert!((solver.solution()[0] - 1.0).abs() < 1e-14, "ρ₁ = 5 > 2: exact");
        assert!((solver.multipliers()[0] + 2.0).abs() < 1e-12);
        // ρ₁ = 1 < 2: ½(z − 3)² + (z − 1) + ½(z − 1)² is least at z = 1.5.
        problem.soft[0] = Some(crate::control::qp::SoftPenalty { l1: 1.0, quadratic: 0.5 });
        assert_eq!(solver.solve(&problem).status, SolveStatus::Solved);
        assert!((solver.solution()[0] - 1.5).abs() < 1e-14, "{}", solver.solution()[0]);
        assert!((solver.multipliers()[0] + 1.5).abs() < 1e-12, "ρ₁ + 2ρ₂·0.5");
    }

    #[test]
    fn disjoint_intervals_on_one_row_are_infeasible() {
        let problem = qp(&[1.0, 0.0, 0.0, 1.0], &[1.0, -1.0], &[1.0, 1.0, 1.0, 1.0], &[0.0, 2.0], &[1.0, 3.0]);
        let mut solver = ActiveSetSolver::new(ActiveSetSettings::default(), 2, 2);
        assert_eq!(solver.solve(&problem).status, SolveStatus::Infeasible);
    }
}
