//! The per-QP data both solvers share, computed once per solve into preallocated buffers.
//!
//! [`QpFactor`]: W = L Lᵀ. Every MPC QP with slacks has W = blockdiag(W₁, D) — the moves'
//! dense Hessian and a diagonal slack weight — so the factor detects the smallest leading
//! block that holds every off-diagonal entry (k = n for a general QP) and factors only that
//! block; the tail is √D. A forward or backward solve then costs k²/2 + (n − k).
//!
//! [`SparseRows`]: E by rows, nonzeros only (the MPC's rows are short: an amplitude row has
//! Nu entries, a slack bound one).

use nalgebra::DMatrix;

use crate::linalg;

/// Cholesky factor of W, block-aware.
#[derive(Debug, Clone)]
pub struct QpFactor {
    dense: usize,
    l: DMatrix<f64>,
}

impl QpFactor {
    /// A workspace for n×n matrices.
    pub fn new(n: usize) -> Self {
        Self { dense: n, l: DMatrix::zeros(n, n) }
    }

    /// n.
    pub fn size(&self) -> usize {
        self.l.nrows()
    }

    /// k, the size of the dense leading block of the last factored W.
    pub fn dense_block(&self) -> usize {
        self.dense
    }

    /// The factor L (lower triangle of the leading block, √D on the tail's diagonal).
    pub fn matrix(&self) -> &DMatrix<f64> {
        &self.l
    }

    /// Factors W (its lower triangle). Returns false if W is not positive definite to working
    /// precision (a non-positive or non-finite pivot).
    pub fn factor(&mut self, w: &DMatrix<f64>) -> bool {
        let n = self.size();
        let mut k = 0;
        for c in 0..n {
            for r in 0..n {
                if r != c && w[(r, c)] != 0.0 {
                    k = k.max(r.max(c) + 1);
                }
            }
        }
        self.dense = k;
        let l = &mut self.l;
        for j in 0..k {
            for i in j..k {
                l[(i, j)] = w[(i, j)];
            }
        }
        if !linalg::cholesky_leading_in_place(l, k) {
            return false;
        }
        for i in k..n {
            let d = w[(i, i)];
            if !(d > 0.0 && d.is_finite()) {
                return false;
            }
            l[(i, i)] = d.sqrt();
        }
        true
    }

    /// x ← L⁻¹ x.
    pub fn forward(&self, x: &mut [f64]) {
        let (dense, diagonal) = x.split_at_mut(self.dense);
        linalg::forward_substitute(&self.l, dense);
        for (i, v) in diagonal.iter_mut().enumerate() {
            *v /= self.l[(self.dense + i, self.dense + i)];
        }
    }

    /// x ← L⁻ᵀ x.
    pub fn backward(&self, x: &mut [f64]) {
        let (dense, diagonal) = x.split_at_mut(self.dense);
        for (i, v) in diagonal.iter_mut().enumerate() {
            *v /= self.l[(self.dense + i, self.dense + i)];
        }
        linalg::backward_substitute(&self.l, dense);
    }

    /// x ← W⁻¹ x.
    pub fn solve(&self, x: &mut [f64]) {
        self.forward(x);
        self.backward(x);
    }
}

/// E by rows, nonzeros only.
#[derive(Debug, Clone)]
pub struct SparseRows {
    start: Vec<usize>,
    col: Vec<usize>,
    val: Vec<f64>,
}

impl SparseRows {
    /// A workspace for m×n matrices (capacity for a dense one, so refilling never allocates).
    pub fn new(m: usize, n: usize) -> Self {
        Self { start: Vec::with_capacity(m + 1), col: Vec::with_capacity(m * n), val: Vec::with_capacity(m * n) }
    }

    /// Copies the nonzeros of `e`.
    pub fn fill(&mut self, e: &DMatrix<f64>) {
        self.start.clear();
        self.col.clear();
        self.val.clear();
        for i in 0..e.nrows() {
            self.start.push(self.col.len());
            for j in 0..e.ncols() {
                let v = e[(i, j)];
                if v != 0.0 {
                    self.col.push(j);
                    self.val.push(v);
                }
            }
        }
        self.start.push(self.col.len());
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.start.len().saturating_sub(1)
    }

    /// Number of nonzeros.
    pub fn nonzeros(&self) -> usize {
        self.col.len()
    }

    /// Column indices and values of row i.
    #[inline]
    pub fn row(&self, i: usize) -> (&[usize], &[f64]) {
        let (a, b) = (self.start[i], self.start[i + 1]);
        (&self.col[a..b], &self.val[a..b])
    }

    /// E_i · x.
    #[inline]
    pub fn dot(&self, i: usize, x: &[f64]) -> f64 {
        let (cols, vals) = self.row(i);
        cols.iter().zip(vals).map(|(&j, &v)| v * x[j]).sum()
    }

    /// out += α E_iᵀ.
    #[inline]
    pub fn add_transposed(&self, i: usize, alpha: f64, out: &mut [f64]) {
        let (cols, vals) = self.row(i);
        for (&j, &v) in cols.iter().zip(vals) {
            out[j] += alpha * v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn block_factor_solves_like_a_dense_one() {
        // W = blockdiag(dense 3×3, diag(2, 5)).
        let b = DMatrix::from_row_slice(3, 3, &[2.0, 1.0, 0.0, 0.5, 3.0, 1.0, 0.0, -1.0, 1.5]);
        let lead = &b * b.transpose() + DMatrix::identity(3, 3);
        let mut w = DMatrix::zeros(5, 5);
        w.view_mut((0, 0), (3, 3)).copy_from(&lead);
        w[(3, 3)] = 2.0;
        w[(4, 4)] = 5.0;
        let mut f = QpFactor::new(5);
        assert!(f.factor(&w));
        assert_eq!(f.dense_block(), 3);
        let rhs = [1.0, -2.0, 0.5, 4.0, -1.0];
        let mut x = rhs;
        f.solve(&mut x);
        let back = &w * nalgebra::DVector::from_column_slice(&x);
        for i in 0..5 {
            assert!((back[i] - rhs[i]).abs() < 1e-12, "{back}");
        }
        let mut indefinite = w.clone();
        indefinite[(4, 4)] = -1.0;
        assert!(!f.factor(&indefinite));
    }

    #[test]
    fn sparse_rows_multiply_like_the_dense_matrix() {
        let e = DMatrix::from_row_slice(2, 3, &[0.0, 2.0, 0.0, 1.0, 0.0, -3.0]);
        let mut rows = SparseRows::new(2, 3);
        rows.fill(&e);
        assert_eq!(rows.nonzeros(), 3);
        let x = [1.0, 2.0, 3.0];
        assert_eq!(rows.dot(0, &x), 4.0);
        assert_eq!(rows.dot(1, &x), -8.0);
        let mut out = [0.0; 3];
        rows.add_transposed(1, 2.0, &mut out);
        assert_eq!(out, [2.0, 0.0, -6.0]);
    }
}
