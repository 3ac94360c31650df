//! The vehicle state and the conventions every module shares.
//!
//! The state is x = (x, y, ψ, u, v, r): the position η = (x, y, ψ) is in the earth
//! (north-east) frame in m, m, rad; the velocity ν = (u, v, r) is in the body frame in m/s,
//! m/s, rad/s. Inputs are τ = (τ_X, τ_Y, τ_N) in N, N, N·m, body frame.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use std::f64::consts::{PI, TAU};

/// x = (x, y, ψ, u, v, r) — see the module docs for units and frames.
pub type StateVector = SVector<f64, 6>;
/// τ = (τ_X, τ_Y, τ_N) in N, N, N·m (body frame).
pub type InputVector = Vector3<f64>;
/// A 6×6 matrix over the state (Jacobians, covariances).
pub type StateMatrix = SMatrix<f64, 6, 6>;
/// A 6×3 matrix mapping inputs to state derivatives.
pub type InputMatrix = SMatrix<f64, 6, 3>;

/// Index of the north position x in [`StateVector`].
pub const X: usize = 0;
/// Index of the east position y.
pub const Y: usize = 1;
/// Index of the heading ψ.
pub const PSI: usize = 2;
/// Index of the surge velocity u.
pub const U: usize = 3;
/// Index of the sway velocity v.
pub const V: usize = 4;
/// Index of the yaw rate r.
pub const R: usize = 5;

/// Names of the state components, in order, as used in files and reports.
pub const STATE_NAMES: [&str; 6] = ["x", "y", "psi", "u", "v", "r"];

/// Wraps an angle to (−π, π].
pub fn wrap_angle(angle: f64) -> f64 {
    let w = angle.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

/// `a − b` with the heading component wrapped to (−π, π], so that errors across the ±π
/// seam are small.
pub fn state_difference(a: &StateVector, b: &StateVector) -> StateVector {
    let mut d = a - b;
    d[PSI] = wrap_angle(d[PSI]);
    d
}

/// The reference with its heading moved to the branch nearest the current heading:
/// ψ_ref' = ψ̂ + wrap(ψ_ref − ψ̂). Predicted headings are then compared with ψ_ref' without
/// wrapping, so a prediction that turns past ±π keeps a smooth, growing error instead of one
/// that jumps by 2π (which would make the cost discontinuous in the inputs).
pub fn reference_near(reference: &StateVector, current: &StateVector) -> StateVector {
    let mut r = *reference;
    r[PSI] = current[PSI] + wrap_angle(reference[PSI] - current[PSI]);
    r
}

/// The reference `t` seconds on: the pose moved by the kinematics η̇ = R(ψ)ν with the
/// reference's own body velocity ν held — a straight line at r = 0, a circle of radius
/// √(u² + v²)/|r| otherwise, in closed form:
///   ψ(t) = ψ + r t,  x(t) = x + [u (sin ψ(t) − sin ψ) + v (cos ψ(t) − cos ψ)] / r,
///   y(t) = y − [u (cos ψ(t) − cos ψ) − v (sin ψ(t) − sin ψ)] / r.
/// The heading is not wrapped (a moving reference's heading is continuous; compare it with
/// [`reference_near`]). A reference at rest stays where it is, bit for bit.
pub fn reference_ahead(reference: &StateVector, t: f64) -> StateVector {
    let (u, v, r) = (reference[U], reference[V], reference[R]);
    if u == 0.0 && v == 0.0 && r == 0.0 {
        return *reference;
    }
    let psi = reference[PSI];
    let (s0, c0) = psi.sin_cos();
    let mut ahead = *reference;
    // r t below ~1e-9 rad: the arc is a line to within (rt)²·|ν|t, far below rounding.
    if (r * t).abs() < 1e-9 {
        ahead[X] += t * (u * c0 - v * s0);
        ahead[Y] += t * (u * s0 + v * c0);
    } else {
        let (s1, c1) = (psi + r * t).sin_cos();
        ahead[X] += (u * (s1 - s0) + v * (c1 - c0)) / r;
        ahead[Y] += (-u * (c1 - c0) + v * (s1 - s0)) / r;
    }
    ahead[PSI] = psi + r * t;
    ahead
}

/// The rotation R(ψ) from body to earth frame for the planar motion (Fossen 2011, eq. 2.59
/// restricted to yaw): η̇ = R(ψ) ν.
pub fn rotation(psi: f64) -> Matrix3<f64> {
    let (s, c) = psi.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Builds a state from its position (earth frame) and velocity (body frame) parts.
pub fn state_from_parts(eta: [f64; 3], nu: [f64; 3]) -> StateVector {
    StateVector::from_column_slice(&[eta[0], eta[1], eta[2], nu[0], nu[1], nu[2]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_angle_maps_into_half_open_interval() {
        for k in -5..=5 {
            let base = 0.3 + k as f64 * TAU;
            assert!((wrap_angle(base) - 0.3).abs() < 1e-12, "k = {k}");
        }
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert!(wrap_angle(-PI + 1e-9) < -PI + 2e-9);
    }

    #[test]
    fn heading_difference_is_wrapped() {
        let a = state_from_parts([0.0, 0.0, 3.1], [0.0; 3]);
        let b = state_from_parts([0.0, 0.0, -3.1], [0.0; 3]);
        let d = state_difference(&a, &b);
        assert!((d[PSI] - (6.2 - TAU)).abs() < 1e-12);
    }

    #[test]
    fn rotation_is_orthonormal() {
        let r = rotation(0.7);
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-15);
    }
}

/// The plant's state became non-finite at `tick` (x(tick) holds a NaN or an infinity).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error, serde::Serialize, serde::Deserialize)]
#[error("plant state diverged at tick {tick}: x({tick}) = {state:?}, from x({}) = {previous:?}", tick.saturating_sub(1))]
pub struct Diverged {
    /// The first tick whose state is not finite.
    pub tick: u64,
    /// That state: (x m, y m, ψ rad, u m/s, v m/s, r rad/s); non-finite values are `null`
    /// in JSON.
    #[serde(with = "crate::floats")]
    pub state: [f64; 6],
    /// The state one tick before (the last finite one).
    #[serde(with = "crate::floats")]
    pub previous: [f64; 6],
}
