//! Dense strictly convex QPs with hard and soft rows, and their two solvers.
//!
//! min ½ zᵀ W z + cᵀ z + Σ_{i soft} φ_i(dist(E_i z, [l_i, h_i]))  subject to  l_i ≤ E_i z ≤ h_i
//! for the hard rows, W ≻ 0,
//!
//! with two-sided rows (l_i = −∞ or h_i = +∞ for one-sided ones, l_i = h_i for equalities) and
//! φ_i(v) = ρ₁ v + ρ₂ v² the exact penalty of a soft row ([`SoftPenalty`]). A soft row is the
//! standard slack form s_i ≥ 0, l_i − s_i ≤ E_i z ≤ h_i + s_i with cost ρ₁ s_i + ρ₂ s_i²
//! ([`DenseQp::with_slacks`]) with the slack eliminated: the recurrent network handles it as a
//! neuron whose activation is the prox of φ (one neuron per row, as for a hard row), the
//! active-set solver natively (a soft row in its working set at its kink or elastic, no slack
//! variables; see [`active_set`]); the slack form is what `--dump-qp` writes.
//! [`active_set`] solves it exactly by a dual active-set method (Goldfarb & Idnani 1983;
//! Arnström, Bemporad & Axehill 2022); [`crate::control::rnn::dual_network`] by the chapter's
//! recurrent network. Both share [`factor`]: the Cholesky factor of W (exploiting
//! W = blockdiag(W₁, D), the shape of every MPC QP with slack variables) and E by rows with
//! its nonzeros, so that a tick costs O(nnz(E)) per pass over the rows rather than O(mn).
//!
//! Multipliers follow the network's convention throughout: W z + c = Eᵀ u, u_i > 0 when the
//! lower bound of row i is active, u_i < 0 when the upper one is.

pub mod active_set;
pub mod factor;

pub use active_set::{ActiveSetReport, ActiveSetSettings, ActiveSetSolver};

use nalgebra::{DMatrix, DVector};

/// A dense QP min ½zᵀWz + cᵀz s.t. l ≤ Ez ≤ h (bounds may be ±∞).
#[derive(Debug, Clone, PartialEq)]
pub struct DenseQp {
    /// W, n×n, symmetric positive definite (only its lower triangle is read).
    pub w: DMatrix<f64>,
    /// c, n.
    pub c: DVector<f64>,
    /// E, m×n.
    pub e: DMatrix<f64>,
    /// l, m (may hold −∞).
    pub lower: DVector<f64>,
    /// h, m (may hold +∞).
    pub upper: DVector<f64>,
    /// Per row: `None` for a hard row, the penalty of a soft one.
    pub soft: Vec<Option<SoftPenalty>>,
}

/// The exact penalty φ(v) = ρ₁ v + ρ₂ v² of a soft row's excess v ≥ 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoftPenalty {
    /// ρ₁ > 0, the linear weight: the row holds exactly when its hard multiplier is below it.
    pub l1: f64,
    /// ρ₂ > 0, the quadratic weight.
    pub quadratic: f64,
}

impl SoftPenalty {
    /// φ(v).
    pub fn cost(&self, excess: f64) -> f64 {
        self.l1 * excess + self.quadratic * excess * excess
    }
}

impl DenseQp {
    /// An all-zero QP with n variables and m hard rows.
    pub fn zeros(n: usize, m: usize) -> Self {
        Self {
            w: DMatrix::zeros(n, n),
            c: DVector::zeros(n),
            e: DMatrix::zeros(m, n),
            lower: DVector::zeros(m),
            upper: DVector::zeros(m),
            soft: vec![None; m],
        }
    }

    /// A QP with hard rows only.
    pub fn hard(w: DMatrix<f64>, c: DVector<f64>, e: DMatrix<f64>, lower: DVector<f64>, upper: DVector<f64>) -> Self {
        let m = lower.len();
        Self { w, c, e, lower, upper, soft: vec![None; m] }
    }

    /// Number of soft rows.
    pub fn soft_rows(&self) -> usize {
        self.soft.iter().filter(|s| s.is_some()).count()
    }

    /// The standard QP with one slack per soft row: variables (z, s), soft row i becomes
    /// E_i z − s_i ≤ h_i and E_i z + s_i ≥ l_i, and the rows s_i ≥ 0 follow the others;
    /// W_ss = 2ρ₂, c_s = ρ₁. Its z part has the same optimum as `self`, s_i the excess.
    /// `out` must be sized (n + s, m + 2s) for s soft rows.
    pub fn with_slacks(&self, out: &mut DenseQp) {
        let (n, m) = (self.variables(), self.rows());
        let slacks = self.soft_rows();
        debug_assert_eq!((out.variables(), out.rows()), (n + slacks, m + 2 * slacks));
        out.w.as_mut_slice().fill(0.0);
        out.e.as_mut_slice().fill(0.0);
        out.w.view_mut((0, 0), (n, n)).copy_from(&self.w);
        out.c.rows_mut(0, n).copy_from(&self.c);
        out.soft.fill(None);
        let mut row = 0;
        let mut slack = n;
        for i in 0..m {
            match self.soft[i] {
                None => {
                    out.e.view_mut((row, 0), (1, n)).copy_from(&self.e.row(i));
                    out.lower[row] = self.lower[i];
                    out.upper[row] = self.upper[i];
                    row += 1;
                }
                Some(p) => {
                    out.w[(slack, slack)] = 2.0 * p.quadratic;
                    out.c[slack] = p.l1;
                    for (k, sign) in [(0, -1.0), (1, 1.0)] {
                        out.e.view_mut((row + k, 0), (1, n)).copy_from(&self.e.row(i));
                        out.e[(row + k, slack)] = sign;
                    }
                    out.lower[row] = f64::NEG_INFINITY;
                    out.upper[row] = self.upper[i];
                    out.lower[row + 1] = self.lower[i];
                    out.upper[row + 1] = f64::INFINITY;
                    row += 2;
                    slack += 1;
                }
            }
        }
        for s in n..n + slacks {
            out.e[(row, s)] = 1.0;
            out.lower[row] = 0.0;
            out.upper[row] = f64::INFINITY;
            row += 1;
        }
    }

    /// The slack form's solution (z, s) for a solution z of `self` (s_i = the excess of row i).
    pub fn slack_solution(&self, z: &DVector<f64>) -> DVector<f64> {
        let n = self.variables();
        let ez = &self.e * z;
        let excess = (0..self.rows())
            .filter(|&i| self.soft[i].is_some())
            .map(|i| (self.lower[i] - ez[i]).max(ez[i] - self.upper[i]).max(0.0));
        DVector::from_iterator(n + self.soft_rows(), z.iter().copied().chain(excess))
    }

    /// n, the number of variables.
    pub fn variables(&self) -> usize {
        self.c.len()
    }

    /// m, the number of constraint rows (= neurons of the dual network).
    pub fn rows(&self) -> usize {
        self.lower.len()
    }

    /// ½zᵀWz + cᵀz plus the soft rows' penalties.
    pub fn objective(&self, z: &DVector<f64>) -> f64 {
        let ez = &self.e * z;
        let penalty: f64 = (0..self.rows())
            .filter_map(|i| self.soft[i].map(|p| p.cost((self.lower[i] - ez[i]).max(ez[i] - self.upper[i]).max(0.0))))
            .sum();
        0.5 * z.dot(&(&self.w * z)) + self.c.dot(z) + penalty
    }

    /// The largest violation max(l − Ez, Ez − h, 0) over the hard rows.
    pub fn max_violation(&self, z: &DVector<f64>) -> f64 {
        let ez = &self.e * z;
        (0..self.rows())
            .filter(|&i| self.soft[i].is_none())
            .map(|i| (self.lower[i] - ez[i]).max(ez[i] - self.upper[i]).max(0.0))
            .fold(0.0, f64::max)
    }

    /// True if W, c and E are finite, no bound is NaN (bounds may be infinite), and every soft
    /// row has positive finite weights.
    pub fn is_well_formed(&self) -> bool {
        let finite = |v: &f64| v.is_finite();
        let good_penalty =
            |p: &SoftPenalty| p.l1 > 0.0 && p.quadratic > 0.0 && p.l1.is_finite() && p.quadratic.is_finite();
        self.soft.len() == self.rows()
            && self.w.iter().all(finite)
            && self.c.iter().all(finite)
            && self.e.iter().all(finite)
            && !self.lower.iter().chain(self.upper.iter()).any(|v| v.is_nan())
            && self.soft.iter().flatten().all(good_penalty)
    }
}
