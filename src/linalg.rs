//! Small dense kernels that work in place on preallocated nalgebra matrices, so that the
//! per-tick solvers allocate nothing.

use nalgebra::{DMatrix, DVector};

/// Overwrites the lower triangle of the symmetric positive definite `a` with its Cholesky
/// factor L (a = L Lᵀ); the strict upper triangle is left untouched. Returns `false` (and
/// leaves `a` partly overwritten) if a pivot is not positive, i.e. `a` is not positive
/// definite to working precision.
pub fn cholesky_in_place(a: &mut DMatrix<f64>) -> bool {
    let n = a.nrows();
    cholesky_leading_in_place(a, n)
}

/// [`cholesky_in_place`] of the leading n×n block of `a` only.
pub fn cholesky_leading_in_place(a: &mut DMatrix<f64>, n: usize) -> bool {
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        if d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        a[(j, j)] = d;
        for i in j + 1..n {
            let mut s = a[(i, j)];
            for k in 0..j {
                s -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = s / d;
        }
    }
    true
}

/// xᵀy over the common length, summed in four interleaved partial sums (element k into sum
/// k mod 4, then (s₀ + s₂) + (s₁ + s₃)): four independent add chains instead of one, which is
/// what makes a long dot product run at the machine's multiply–add rate rather than its
/// add latency. The rounding differs from a left-to-right sum by the usual O(n·ε·Σ|xᵢyᵢ|).
#[inline]
pub fn dot(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len());
    let (x, y) = (&x[..n], &y[..n]);
    let mut sums = [0.0; 4];
    let (xs, ys) = (x.chunks_exact(4), y.chunks_exact(4));
    let (x_tail, y_tail) = (xs.remainder(), ys.remainder());
    for (a, b) in xs.zip(ys) {
        for k in 0..4 {
            sums[k] += a[k] * b[k];
        }
    }
    for (k, (a, b)) in x_tail.iter().zip(y_tail).enumerate() {
        sums[k] += a * b;
    }
    (sums[0] + sums[2]) + (sums[1] + sums[3])
}

/// Solves L y = b in place (b ← L⁻¹ b) with L the lower triangle of `l`.
pub fn forward_substitute(l: &DMatrix<f64>, b: &mut [f64]) {
    let n = b.len();
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[(i, k)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
}

/// Solves Lᵀ x = y in place (y ← L⁻ᵀ y) with L the lower triangle of `l`.
pub fn backward_substitute(l: &DMatrix<f64>, y: &mut [f64]) {
    let n = y.len();
    for i in (0..n).rev() {
        let mut s = y[i];
        for k in i + 1..n {
            s -= l[(k, i)] * y[k];
        }
        y[i] = s / l[(i, i)];
    }
}

/// Solves (L Lᵀ) x = b in place with the factor from [`cholesky_in_place`].
pub fn cholesky_solve(l: &DMatrix<f64>, b: &mut DVector<f64>) {
    forward_substitute(l, b.as_mut_slice());
    backward_substitute(l, b.as_mut_slice());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_place_cholesky_agrees_with_nalgebra() {
        let n = 7;
        let b = DMatrix::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 11) as f64 - 5.0);
        let spd = &b * b.transpose() + DMatrix::identity(n, n);
        let mut ours = spd.clone();
        assert!(cholesky_in_place(&mut ours));
        let theirs = spd.clone().cholesky().expect("SPD").l();
        for i in 0..n {
            for j in 0..=i {
                assert!((ours[(i, j)] - theirs[(i, j)]).abs() < 1e-12);
            }
        }
        let rhs = DVector::from_fn(n, |i, _| i as f64 - 2.0);
        let mut x = rhs.clone();
        cholesky_solve(&ours, &mut x);
        assert!((&spd * x - rhs).amax() < 1e-10);
    }

    #[test]
    fn dot_agrees_with_a_left_to_right_sum() {
        for n in [0, 1, 3, 4, 5, 8, 13, 600] {
            let x: Vec<f64> = (0..n).map(|i| ((i * 7 + 3) % 11) as f64 - 4.5).collect();
            let y: Vec<f64> = (0..n).map(|i| ((i * 5 + 1) % 13) as f64 * 0.25 - 1.0).collect();
            let plain: f64 = x.iter().zip(&y).map(|(a, b)| a * b).sum();
            // Every product and partial sum here is a multiple of 1/8 below 2⁵³/8: exact.
            assert_eq!(dot(&x, &y), plain, "n = {n}");
        }
        assert_eq!(dot(&[1.0, 2.0, 3.0], &[1.0, 1.0]), 3.0, "the common length");
    }

    #[test]
    fn indefinite_matrix_is_refused() {
        let mut a = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(!cholesky_in_place(&mut a));
    }
}
