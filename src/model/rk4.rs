//! The classical fourth-order Runge–Kutta step, shared by the plant, the controller model
//! and the filters so that every integration in the system is the same formula.

use super::state::StateVector;

/// One RK4 step of ẋ = f(x) over `h` seconds (Butcher 2016, eq. 235a: weights 1/6, 1/3,
/// 1/3, 1/6).
#[inline]
pub fn rk4_step(f: impl Fn(&StateVector) -> StateVector, x: &StateVector, h: f64) -> StateVector {
    let k1 = f(x);
    let k2 = f(&(x + k1 * (0.5 * h)));
    let k3 = f(&(x + k2 * (0.5 * h)));
    let k4 = f(&(x + k3 * h));
    x + (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0)
}

/// `substeps` RK4 steps of ẋ = f(x) covering `duration` seconds.
#[inline]
pub fn rk4_integrate(
    f: impl Fn(&StateVector) -> StateVector,
    x: &StateVector,
    duration: f64,
    substeps: usize,
) -> StateVector {
    let h = duration / substeps as f64;
    let mut state = *x;
    for _ in 0..substeps {
        state = rk4_step(&f, &state, h);
    }
    state
}
