//! A dense dual active-set solver for strictly convex QPs with two-sided hard and soft rows,
//!   min ½ zᵀ W z + cᵀ z + Σ_soft φ_i(dist(E_i z, [l_i, h_i]))  s.t.  l_i ≤ E_i z ≤ h_i (hard),
//! after Goldfarb & Idnani, "A numerically stable dual method for solving strictly convex
//! quadratic programs" (Math. Prog. 27, 1983), in the form of DAQP (Arnström, Bemporad &
//! Axehill, "A dual active-set solver for embedded quadratic programming using recursive
//! LDLᵀ updates", IEEE TAC 67(8), 2022).
//!
//! **Least-distance form.** With W = L Lᵀ, v = L⁻¹c and w = Lᵀz + v the objective is
//! ½‖w‖² − ½‖v‖², and row i reads l_i − E_i z₀ ≤ m_iᵀ w ≤ h_i − E_i z₀ with m_i = L⁻¹E_iᵀ and
//! z₀ = −W⁻¹c, the unconstrained minimizer. Rows are normalized, m̂_i = m_i/‖m_i‖, so that a
//! violation of the normalized row is the W-norm distance z must move to satisfy it; a soft
//! row's penalty ρ₁v + ρ₂v² becomes â v̂ + ĉ v̂² with â = ρ₁‖m_i‖, ĉ = ρ₂‖m_i‖².
//!
//! **Iteration** (DAQP, Algorithm 1). The iterate is a working set A — each row with its
//! mode — and dual-feasible multipliers λ_A in the network's convention (w = M̂_Aᵀλ; λ ≥ 0 on
//! a lower side, ≤ 0 on an upper side, free on an equality). Each step solves the
//! equality-constrained problem of A, (K + Δ) λ* = t_A with K = M̂_A M̂_Aᵀ, kept as an LDLᵀ
//! factor updated when a row enters (one forward solve) or leaves (a rank-one update of the
//! trailing block, Gill, Golub, Murray & Saunders 1974, method C1):
//! - λ* dual feasible: λ = λ*, w = M̂_Aᵀλ. If no row is violated by more than the tolerance,
//!   z = z₀ + L⁻ᵀw is optimal; else the most violated row joins A with λ = 0.
//! - λ* not dual feasible: λ moves toward λ* until the first multiplier reaches the end of its
//!   interval; that row leaves A (at 0) or changes mode (a soft row at ±â); the dual objective
//!   does not decrease.
//! - The joining row is linearly dependent on A (K singular, m̂_j = M̂_Aᵀp): λ moves along
//!   (−s p, s), which leaves w unchanged and increases the dual objective, until a multiplier
//!   of A reaches the end of its interval. If none ever does, the dual is unbounded: the QP is
//!   **infeasible** (the Goldfarb–Idnani test).
//!
//! **Soft rows natively.** A soft row at its bound ("kink" mode) holds exactly with
//! λ ∈ [0, â] (lower side); its penalty is then exact. When λ would pass â the row turns
//! *elastic*: it may be exceeded, y = b̂ − (λ − â)/(2ĉ), which adds 1/(2ĉ) to its pivot
//! (Δ) and shifts its target by â/(2ĉ) — the slack eliminated, so a soft row costs what a hard
//! one does, and the working set holds only the rows that bind (no s ≥ 0 rows, no slack
//! variables). An elastic row whose λ falls back to â returns to the kink.
//!
//! **Warm start**: the working set of the previous solve (rows that are no longer valid or
//! independent are skipped), with λ = 0 (or ±â for an elastic row), which is dual feasible.
//!
//! **Solved** means: every inactive row within ε·‖z‖_W + 1e-14·(1 + ‖z₀‖_W) of its bounds in
//! W-norm distance (ε = `tolerance`), λ dual feasible (out of its interval by at most ε
//! relative), and the rows of A hold their equations (by construction): z is then the exact
//! optimum up to rounding and that tolerance.
//!
//! Everything runs in buffers allocated by [`ActiveSetSolver::new`]; a solve allocates nothing.

use super::DenseQp;
use super::factor::{QpFactor, SparseRows};
use crate::control::SolveStatus;
use nalgebra::{DMatrix, DVector};

/// Stopping rules of [`ActiveSetSolver`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActiveSetSettings {
    /// ε: relative primal tolerance (W-norm distance of a violated row, relative to ‖z‖_W)
    /// and relative dual tolerance.
    pub tolerance: f64,
    /// Iteration cap (one iteration adds, removes or switches one row).
    pub max_iterations: u32,
    /// Start from the previous solve's working set.
    pub warm_start: bool,
    /// Should a warm start end at the cap, solve once more cold (the report's iterations then
    /// count both). Off only where a reading must stay bit for bit as it was (the chapter's).
    pub cold_retry: bool,
}

impl Default for ActiveSetSettings {
    fn default() -> Self {
        Self { tolerance: 1e-10, max_iterations: 500, warm_start: true, cold_retry: true }
    }
}

/// The outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActiveSetReport {
    /// How it ended.
    pub status: SolveStatus,
    /// Rows added, removed or switched.
    pub iterations: u32,
    /// Rows in the final working set.
    pub active: usize,
}

/// What a row of the working set holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Inactive,
    /// At its lower bound (a soft row: at the kink, λ ≤ â).
    Lower,
    /// At its upper bound.
    Upper,
    /// A hard equality (or a soft one at its value).
    Equality,
    /// A soft row beyond its lower bound, λ ≥ â.
    ElasticLower,
    /// A soft row beyond its upper bound, λ ≤ −â.
    ElasticUpper,
}

/// The solver's workspace for QPs of n variables and m rows.
#[derive(Debug, Clone)]
pub struct ActiveSetSolver {
    settings: ActiveSetSettings,
    factor: QpFactor,
    rows: SparseRows,
    /// Column i: m̂_i = L⁻¹E_iᵀ / ‖L⁻¹E_iᵀ‖ (with the other per-row data below, valid where
    /// `prepared`).
    normalized: DMatrix<f64>,
    prepared: Vec<bool>,
    norms: Vec<f64>,
    /// â and ĉ of a soft row (â = +∞ for a hard row).
    band: Vec<f64>,
    curvature: Vec<f64>,
    /// b̂ of each row: (lower, upper) in the normalized least-distance form.
    shifted: Vec<(f64, f64)>,
    mode: Vec<Mode>,
    /// Rows of the working set in factor order.
    active: Vec<usize>,
    /// λ̂ of the working set (normalized rows), by position.
    lambda: Vec<f64>,
    target: Vec<f64>,
    /// LDLᵀ of K + Δ: unit lower factor below the diagonal, D on it.
    ldl: DMatrix<f64>,
    column: Vec<f64>,
    direction: Vec<f64>,
    unconstrained: Vec<f64>,
    scaled_linear: Vec<f64>,
    w: Vec<f64>,
    primal: DVector<f64>,
    values: Vec<f64>,
    multipliers: DVector<f64>,
    warm_rows: Vec<(usize, Mode)>,
}

/// A pivot below this (relative to the unit diagonal of K) means the joining row is linearly
/// dependent on the working set.
const SINGULAR: f64 = 1e-11;

/// What [`ActiveSetSolver::most_violated`] found.
enum Violation {
    None,
    Row(usize, Mode, f64),
    ZeroRow,
}

/// A row joining (or returning to its kink) while linearly dependent on the working set.
#[derive(Debug, Clone, Copy)]
struct Dependent {
    row: usize,
    /// The mode it joins in.
    mode: Mode,
    /// The direction its multiplier moves: ±1.
    sign: f64,
    /// Its λ̂ so far.
    multiplier: f64,
    /// True when it joins (|λ̂| grows from 0), false when it returns to the kink (|λ̂| → 0).
    growing: bool,
}

impl ActiveSetSolver {
    /// A workspace for n variables and m rows (hard or soft).
    pub fn new(settings: ActiveSetSettings, n: usize, m: usize) -> Self {
        let cap = n + m + 1;
        Self {
            settings,
            factor: QpFactor::new(n),
            rows: SparseRows::new(m, n),
            normalized: DMatrix::zeros(n, m),
            prepared: vec![false; m],
            norms: vec![0.0; m],
            band: vec![f64::INFINITY; m],
            curvature: vec![0.0; m],
            shifted: vec![(0.0, 0.0); m],
            mode: vec![Mode::Inactive; m],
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

    /// The settings.
    pub fn settings(&self) -> &ActiveSetSettings {
        &self.settings
    }

    /// The solution z of the last solve (the unconstrained minimizer, or zero, when it failed).
    pub fn solution(&self) -> &DVector<f64> {
        &self.primal
    }

    /// The multipliers u of the last solve (W z + c = Eᵀ u; u_i > 0 on an active lower bound,
    /// < 0 on an active upper one, 0 on inactive rows; for an exceeded soft row ±(ρ₁ + 2ρ₂·excess)).
    pub fn multipliers(&self) -> &DVector<f64> {
        &self.multipliers
    }

    /// Forgets the working set: the next solve starts cold.
    pub fn reset(&mut self) {
        self.active.clear();
        self.lambda.clear();
        self.mode.fill(Mode::Inactive);
    }

    /// Solves `qp` (sized as at construction; otherwise `numerical_error`).
    pub fn solve(&mut self, qp: &DenseQp) -> ActiveSetReport {
        // Remember the working set before the buffers are reused.
        self.warm_rows.clear();
        if self.settings.warm_start {
            for &i in &self.active {
                self.warm_rows.push((i, self.mode[i]));
            }
        }
        self.active.clear();
        self.lambda.clear();
        self.mode.fill(Mode::Inactive);
        self.multipliers.fill(0.0);
        let failed = |s: &mut Self, status| {
            s.primal.fill(0.0);
            ActiveSetReport { status, iterations: 0, active: 0 }
        };
        let sized = qp.variables() == self.factor.size() && qp.rows() == self.norms.len();
        if !sized || !qp.is_well_formed() || !self.factor.factor(&qp.w) {
            return failed(self, SolveStatus::NumericalError);
        }
        self.set_up(qp);
        self.primal.copy_from_slice(&self.unconstrained);
        if (0..qp.rows()).any(|i| qp.soft[i].is_none() && qp.lower[i] > qp.upper[i]) {
            return ActiveSetReport { status: SolveStatus::Infeasible, iterations: 0, active: 0 };
        }
        self.warm_start(qp);
        let mut report = self.iterate(qp);
        if report.status == SolveStatus::MaxIterations && self.settings.cold_retry && !self.warm_rows.is_empty() {
            // The last working set is only a guess for this QP, and from it the method can need
            // more changes than the cap (measured: SQP's subproblem after a rejected step at
            // N100/Nu10, 500 changes without an end, where a cold start took 31). Cold, it
            // starts from the unconstrained minimizer, as the method is defined.
            let warm = report.iterations;
            self.active.clear();
            self.lambda.clear();
            self.mode.fill(Mode::Inactive);
            self.primal.copy_from_slice(&self.unconstrained);
            report = self.iterate(qp);
            report.iterations += warm;
        }
        for (p, &i) in self.active.iter().enumerate() {
            self.multipliers[i] = self.lambda[p] / self.norms[i];
        }
        report
    }

    /// z₀ = −W⁻¹c, v = L⁻¹c and E by rows; each row's normalized form is made when it is first
    /// needed ([`Self::prepare_row`]): most rows of an MPC QP are never violated.
    fn set_up(&mut self, qp: &DenseQp) {
        let n = qp.variables();
        self.rows.fill(&qp.e);
        self.scaled_linear.copy_from_slice(qp.c.as_slice());
        self.factor.forward(&mut self.scaled_linear);
        for j in 0..n {
            self.unconstrained[j] = -self.scaled_linear[j];
        }
        self.factor.backward(&mut self.unconstrained);
        self.prepared.fill(false);
    }

    /// m̂_i, ‖m_i‖, the shifted bounds and soft weights of row i (once per solve).
    fn prepare_row(&mut self, qp: &DenseQp, i: usize) {
        if self.prepared[i] {
            return;
        }
        self.prepared[i] = true;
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
        let offset = self.rows.dot(i, &self.unconstrained);
        let scale = if norm > 0.0 { norm } else { 1.0 };
        self.shifted[i] = ((qp.lower[i] - offset) / scale, (qp.upper[i] - offset) / scale);
        (self.band[i], self.curvature[i]) = match qp.soft[i] {
            Some(p) if norm > 0.0 => (p.l1 * norm, p.quadratic * norm * norm),
            // A soft zero row is a constant: never violated in a way z could change.
            Some(_) => (0.0, f64::INFINITY),
            None => (f64::INFINITY, 0.0),
        };
    }

    /// The interval λ̂ of a row in `mode` must lie in.
    fn interval(&self, i: usize, mode: Mode) -> (f64, f64) {
        let a = self.band[i];
        match mode {
            Mode::Lower => (0.0, a),
            Mode::Upper => (-a, 0.0),
            Mode::Equality => (-a, a),
            Mode::ElasticLower => (a, f64::INFINITY),
            Mode::ElasticUpper => (f64::NEG_INFINITY, -a),
            Mode::Inactive => (0.0, 0.0),
        }
    }

    /// The right-hand side t_i of a row of the working set.
    fn row_target(&self, i: usize) -> f64 {
        let (lower, upper) = self.shifted[i];
        match self.mode[i] {
            Mode::Upper => upper,
            Mode::ElasticLower => lower + self.band[i] / (2.0 * self.curvature[i]),
            Mode::ElasticUpper => upper - self.band[i] / (2.0 * self.curvature[i]),
            _ => lower,
        }
    }

    /// Δ_ii of a row in `mode`: 1/(2ĉ) when elastic.
    fn elasticity(&self, i: usize, mode: Mode) -> f64 {
        match mode {
            Mode::ElasticLower | Mode::ElasticUpper => 1.0 / (2.0 * self.curvature[i]),
            _ => 0.0,
        }
    }

    fn warm_start(&mut self, qp: &DenseQp) {
        for k in 0..self.warm_rows.len() {
            let (i, mode) = self.warm_rows[k];
            self.prepare_row(qp, i);
            let soft = qp.soft[i].is_some();
            let two_sided = qp.lower[i] < qp.upper[i];
            let valid = self.norms[i] > 0.0
                && match mode {
                    Mode::Lower => qp.lower[i].is_finite() && two_sided,
                    Mode::Upper => qp.upper[i].is_finite() && two_sided,
                    Mode::Equality => qp.lower[i] == qp.upper[i],
                    Mode::ElasticLower => soft && qp.lower[i].is_finite() && self.curvature[i].is_finite(),
                    Mode::ElasticUpper => soft && qp.upper[i].is_finite() && self.curvature[i].is_finite(),
                    Mode::Inactive => false,
                };
            if valid && self.active.len() < self.factor.size() && self.append_row(i, mode) {
                // The interval's end nearest 0 is dual feasible.
                let (lo, hi) = self.interval(i, mode);
                self.lambda.push(if lo > 0.0 {
                    lo
                } else if hi < 0.0 {
                    hi
                } else {
                    0.0
                });
            }
        }
    }

    fn iterate(&mut self, qp: &DenseQp) -> ActiveSetReport {
        let tol = self.settings.tolerance;
        let mut iterations = 0;
        // A row that is joining while linearly dependent on the working set.
        let mut dependent: Option<Dependent> = None;
        while iterations < self.settings.max_iterations {
            iterations += 1;
            if let Some(d) = dependent {
                let Some((multiplier, reached_end)) = self.dependent_step(d) else {
                    return ActiveSetReport { status: SolveStatus::Infeasible, iterations, active: self.active.len() };
                };
                dependent = match (reached_end, d.growing) {
                    // Its multiplier went back to 0: the row leaves.
                    (true, false) => None,
                    // A soft row's multiplier reached ±â: it joins elastic (never singular).
                    (true, true) => {
                        let mode = if multiplier > 0.0 { Mode::ElasticLower } else { Mode::ElasticUpper };
                        self.append_row(d.row, mode);
                        self.lambda.push(multiplier);
                        None
                    }
                    (false, _) if self.append_row(d.row, d.mode) => {
                        self.lambda.push(multiplier);
                        None
                    }
                    (false, _) => Some(Dependent { multiplier, ..d }),
                };
                continue;
            }
            self.equality_multipliers();
            if let Some(position) = self.blocking_step() {
                dependent = self.leave_or_switch(position);
                continue;
            }
            let (norm, unconstrained_norm) = self.primal_point();
            let (j, mode, s) = match self.most_violated(qp, tol * norm + 1e-14 * (1.0 + unconstrained_norm)) {
                Violation::None => {
                    return ActiveSetReport { status: SolveStatus::Solved, iterations, active: self.active.len() };
                }
                Violation::ZeroRow => {
                    return ActiveSetReport { status: SolveStatus::Infeasible, iterations, active: self.active.len() };
                }
                Violation::Row(j, mode, s) => (j, mode, s),
            };
            if self.append_row(j, mode) {
                self.lambda.push(0.0);
            } else {
                dependent = Some(Dependent { row: j, mode, sign: s, multiplier: 0.0, growing: true });
            }
        }
        ActiveSetReport { status: SolveStatus::MaxIterations, iterations, active: self.active.len() }
    }

    /// The blocking row at `position` reached the end of its interval: it leaves A (at 0) or,
    /// a soft row at ±â, changes between kink and elastic. A row back at the kink that is
    /// linearly dependent on the others is returned, to hand its multiplier over to them.
    fn leave_or_switch(&mut self, position: usize) -> Option<Dependent> {
        let i = self.active[position];
        let value = self.lambda[position];
        let next = match self.mode[i] {
            Mode::Lower | Mode::Upper | Mode::Equality if value != 0.0 => {
                if value > 0.0 {
                    Mode::ElasticLower
                } else {
                    Mode::ElasticUpper
                }
            }
            Mode::ElasticLower => Mode::Lower,
            Mode::ElasticUpper => Mode::Upper,
            _ => Mode::Inactive,
        };
        self.remove_position(position);
        if next == Mode::Inactive {
            return None;
        }
        if self.append_row(i, next) {
            self.lambda.push(value);
            return None;
        }
        // At the kink and implied by the others: its multiplier shrinks to 0 along a direction
        // that keeps w (and the dual objective) unchanged, or until another row blocks.
        Some(Dependent { row: i, mode: next, sign: -value.signum(), multiplier: value, growing: false })
    }

    /// λ* of the working set: (K + Δ) λ* = t_A.
    fn equality_multipliers(&mut self) {
        let k = self.active.len();
        for p in 0..k {
            self.target[p] = self.row_target(self.active[p]);
        }
        // L y = t, y ← D⁻¹ y, Lᵀ x = y.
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
    /// multiplier reaches the end of its interval, and its position is returned (λ there set
    /// exactly to that end).
    fn blocking_step(&mut self) -> Option<usize> {
        let k = self.active.len();
        let scale = self.target[..k].iter().fold(1.0f64, |a, v| a.max(v.abs()));
        let slack = self.settings.tolerance * scale;
        let mut step = 1.0;
        let mut blocking = None;
        for p in 0..k {
            let i = self.active[p];
            let (lo, hi) = self.interval(i, self.mode[i]);
            let (now, goal) = (self.lambda[p], self.target[p]);
            let (t, end) = if goal < lo - slack {
                ((now - lo).max(0.0) / (now - goal), lo)
            } else if goal > hi + slack {
                ((hi - now).max(0.0) / (goal - now), hi)
            } else {
                continue;
            };
            if t < step {
                step = t;
                blocking = Some((p, end));
            }
        }
        for p in 0..k {
            self.lambda[p] += step * (self.target[p] - self.lambda[p]);
        }
        let (p, end) = blocking?;
        self.lambda[p] = end;
        Some(p)
    }

    /// w = M̂_Aᵀλ, z = z₀ + L⁻ᵀw and E z; returns (‖z‖_W, ‖z₀‖_W).
    fn primal_point(&mut self) -> (f64, f64) {
        self.w.as_mut_slice().fill(0.0);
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

    /// The inactive row violated most (in W-norm distance) beyond `tolerance`, with the mode it
    /// joins in and the sign its multiplier takes (+1 below the lower bound, −1 above the upper);
    /// or a violated hard zero row, which nothing can satisfy.
    fn most_violated(&mut self, qp: &DenseQp, tolerance: f64) -> Violation {
        let mut worst = tolerance;
        let mut found = Violation::None;
        for i in 0..qp.rows() {
            let y = self.values[i];
            if self.mode[i] != Mode::Inactive || (y >= qp.lower[i] && y <= qp.upper[i]) {
                continue;
            }
            self.prepare_row(qp, i);
            if self.norms[i] == 0.0 {
                if qp.soft[i].is_none() {
                    return Violation::ZeroRow;
                }
                continue;
            }
            let (below, above) = ((qp.lower[i] - y) / self.norms[i], (y - qp.upper[i]) / self.norms[i]);
            let equality = qp.lower[i] == qp.upper[i];
            if below > worst {
                worst = below;
                found = Violation::Row(i, if equality { Mode::Equality } else { Mode::Lower }, 1.0);
            }
            if above > worst {
                worst = above;
                found = Violation::Row(i, if equality { Mode::Equality } else { Mode::Upper }, -1.0);
            }
        }
        found
    }

    /// Appends row `j` in `mode` to the LDLᵀ factor of K + Δ. Returns false (factor unchanged,
    /// `direction` holding p with K p = M̂_A m̂_j) if m̂_j is linearly dependent on the working
    /// set (only possible when not elastic). The caller pushes its λ̂.
    fn append_row(&mut self, j: usize, mode: Mode) -> bool {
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
        let elasticity = self.elasticity(j, mode);
        let mut pivot = 1.0 + elasticity;
        for p in 0..k {
            pivot -= self.column[p] * self.column[p] / self.ldl[(p, p)];
        }
        if elasticity == 0.0 && pivot <= SINGULAR {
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
        self.ldl[(k, k)] = pivot.max(f64::MIN_POSITIVE);
        self.active.push(j);
        self.mode[j] = mode;
        true
    }

    /// The step for a dependent row j (`direction` holding p with m̂_j = M̂_Aᵀp): λ_A ← λ_A − t s p,
    /// λ̂_j ← λ̂_j + t s, which leaves w unchanged, up to the first multiplier of A that reaches
    /// the end of its interval (it leaves or switches) or λ̂_j reaching its own end: ±â for a
    /// growing soft row, 0 for a shrinking one. Returns (λ̂_j, whether it reached its end), or
    /// `None` if nothing ever blocks a growing hard row: the dual is unbounded, the QP infeasible.
    fn dependent_step(&mut self, d: Dependent) -> Option<(f64, bool)> {
        let k = self.active.len();
        let s = d.sign;
        let own = if d.growing { (self.band[d.row] - d.multiplier.abs()).max(0.0) } else { d.multiplier.abs() };
        let mut step = own;
        let mut blocking = None;
        for p in 0..k {
            let i = self.active[p];
            let (lo, hi) = self.interval(i, self.mode[i]);
            let change = -s * self.direction[p];
            let t = if change < 0.0 && lo.is_finite() {
                (self.lambda[p] - lo).max(0.0) / -change
            } else if change > 0.0 && hi.is_finite() {
                (hi - self.lambda[p]).max(0.0) / change
            } else {
                continue;
            };
            if t < step {
                step = t;
                blocking = Some((p, if change < 0.0 { lo } else { hi }));
            }
        }
        if !step.is_finite() {
            return None;
        }
        for q in 0..k {
            self.lambda[q] -= step * s * self.direction[q];
        }
        let Some((p, end)) = blocking else {
            let end = if d.growing { d.multiplier + s * own } else { 0.0 };
            return Some((end, true));
        };
        self.lambda[p] = end;
        // The blocking row changes mode or leaves; one that cannot rejoin at its kink (dependent
        // itself) stays out, and a later iteration re-adds it if it is violated.
        let _ = self.leave_or_switch(p);
        Some((d.multiplier + step * s, false))
    }

    /// Removes the row at `position` from the working set and the factor.
    fn remove_position(&mut self, position: usize) {
        let k = self.active.len();
        let row = self.active[position];
        self.mode[row] = Mode::Inactive;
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
    use crate::control::qp::SoftPenalty;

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
    fn a_warm_start_that_runs_into_the_cap_is_solved_again_cold() {
        // QP1: min ½‖z‖² − 5·1ᵀz, z_i ≤ 1 (6 rows): all six active. QP2: c = +0.5·1 and the
        // seventh row z₀ ≥ 0: from QP1's working set it takes six removals and one addition,
        // cold one addition. With the cap between the two, the warm solve alone would end at
        // `max_iterations`; the solver must end `solved` at QP2's solution.
        let n = 6;
        let mut e = vec![0.0; 7 * n];
        for i in 0..n {
            e[i * n + i] = 1.0;
        }
        e[6 * n] = 1.0;
        let identity: Vec<f64> = (0..n * n).map(|k| if k % (n + 1) == 0 { 1.0 } else { 0.0 }).collect();
        let (mut lower, mut upper) = (vec![f64::NEG_INFINITY; 7], vec![1.0; 7]);
        (lower[6], upper[6]) = (0.0, f64::INFINITY);
        let first = qp(&identity, &[-5.0; 6], &e, &lower, &upper);
        let second = qp(&identity, &[0.5; 6], &e, &lower, &upper);
        let iterations = |warm: bool, qps: &[&DenseQp]| {
            let settings = ActiveSetSettings { warm_start: warm, ..ActiveSetSettings::default() };
            let mut solver = ActiveSetSolver::new(settings, n, 7);
            qps.iter().map(|q| solver.solve(q).iterations).last().unwrap_or(0)
        };
        let (first_cold, second_cold) = (iterations(false, &[&first]), iterations(false, &[&second]));
        let cap = first_cold.max(second_cold);
        let second_warm = iterations(true, &[&first, &second]);
        assert!(second_warm > cap, "warm {second_warm} ≤ cap {cap}: the test would not reach the cap");
        let settings = ActiveSetSettings { max_iterations: cap, ..ActiveSetSettings::default() };
        let mut solver = ActiveSetSolver::new(settings, n, 7);
        assert_eq!(solver.solve(&first).status, SolveStatus::Solved);
        let report = solver.solve(&second);
        assert_eq!(report.status, SolveStatus::Solved, "{report:?}");
        assert_eq!(report.iterations, cap + second_cold, "the cap's warm changes, then the cold ones");
        let z = solver.solution();
        assert!(z[0].abs() < 1e-14 && (1..n).all(|i| (z[i] + 0.5).abs() < 1e-14), "{z:?}");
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
        problem.soft[0] = Some(SoftPenalty { l1: 5.0, quadratic: 0.5 });
        let mut solver = ActiveSetSolver::new(ActiveSetSettings::default(), 1, 1);
        assert_eq!(solver.solve(&problem).status, SolveStatus::Solved);
        assert!((solver.solution()[0] - 1.0).abs() < 1e-14, "ρ₁ = 5 > 2: exact");
        assert!((solver.multipliers()[0] + 2.0).abs() < 1e-12);
        // ρ₁ = 1 < 2: ½(z − 3)² + (z − 1) + ½(z − 1)² is least at z = 1.5.
        problem.soft[0] = Some(SoftPenalty { l1: 1.0, quadratic: 0.5 });
        for _ in 0..2 {
            // cold (the working set changes mode) and warm
            assert_eq!(solver.solve(&problem).status, SolveStatus::Solved);
            assert!((solver.solution()[0] - 1.5).abs() < 1e-14, "{}", solver.solution()[0]);
            assert!((solver.multipliers()[0] + 1.5).abs() < 1e-12, "ρ₁ + 2ρ₂·0.5");
        }
        // Back to a weight above the multiplier: the elastic row returns to the kink.
        problem.soft[0] = Some(SoftPenalty { l1: 5.0, quadratic: 0.5 });
        assert_eq!(solver.solve(&problem).status, SolveStatus::Solved);
        assert!((solver.solution()[0] - 1.0).abs() < 1e-14);
    }

    #[test]
    fn disjoint_intervals_on_one_row_are_infeasible() {
        let problem = qp(&[1.0, 0.0, 0.0, 1.0], &[1.0, -1.0], &[1.0, 1.0, 1.0, 1.0], &[0.0, 2.0], &[1.0, 3.0]);
        let mut solver = ActiveSetSolver::new(ActiveSetSettings::default(), 2, 2);
        assert_eq!(solver.solve(&problem).status, SolveStatus::Infeasible);
        // Soft, they are feasible: the excess is split at the least penalty.
        let mut soft = problem.clone();
        soft.soft[1] = Some(SoftPenalty { l1: 1.0, quadratic: 1.0 });
        assert_eq!(solver.solve(&soft).status, SolveStatus::Solved);
    }
}
