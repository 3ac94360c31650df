//! The simulated vehicle ("truth"): the 3-DOF Fossen model with the seed's M, C(ν), D.
//!
//! η̇ = R(ψ) ν,  M ν̇ + C(ν) ν + D ν = sat(τ) + Rᵀ(ψ) b + w   (seed eq. 2.3 with g(η) = 0)
//!
//! with M = M_RB + M_A (CyberShip II, Skjetne et al. 2004), C(ν) the matching skew-symmetric
//! Coriolis/centripetal matrix built from M, D constant linear damping, b the earth-frame
//! drift force on X/Y (see [`super::disturbance`]) and w a small body-frame random force.
//! τ, b and w are held over each sampling interval; the interval is integrated with RK4
//! substeps.
//!
//! **Frames (NED).** η = (x, y, ψ): x north, y east (m), ψ the heading from north, positive
//! clockwise seen from above (rad); ν = (u, v, r) in the body frame: u forward (surge), v to
//! starboard (sway), r the yaw rate (positive turning to starboard). R(ψ) rotates body into
//! earth: ẋ = u cos ψ − v sin ψ, ẏ = u sin ψ + v cos ψ.
//!
//! **Current as a velocity** (`disturbance.current`): with the water moving at V_c = (V_N, V_E)
//! in the earth frame, its body-frame velocity is ν_c = Rᵀ(ψ)(V_N, V_E, 0) and the vehicle's
//! velocity through the water ν_r = ν − ν_c. The kinetics act on ν_r (Fossen, *Handbook of
//! Marine Craft Hydrodynamics and Motion Control*, 2011, §10.3, eq. 10.8 for an irrotational
//! constant current): M ν̇_r + C(ν_r) ν_r + D ν_r = sat(τ) + Rᵀ(ψ) b + w, with
//! ν̇ = ν̇_r + ν̇_c and ν̇_c = d/dt Rᵀ(ψ) V_c = r (v_c, −u_c, 0). Fossen's form takes the
//! rigid-body Coriolis term in ν_r too, exact when it is parametrized independently of the
//! linear velocity (his Property 8.1); the seed's lumped M does not separate M_RB from M_A,
//! so the whole of C is taken in ν_r, which makes the unforced vehicle come to rest relative to
//! the water (drift with the current: tested) — the physics the seed's force-form drift b
//! cannot give. With V_c = 0 the equations are the chapter's, evaluated bit for bit as before.

use super::rk4::rk4_integrate;
use super::state::{InputVector, PSI, R, StateVector, U, V, rotation, wrap_angle};
use nalgebra::{Matrix3, Vector2, Vector3};

/// Physical parameters of the simulated vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantParameters {
    /// Inertia matrix M = M_RB + M_A (kg, kg·m, kg·m²), symmetric positive definite.
    pub mass: Matrix3<f64>,
    /// Linear damping matrix D (N·s/m, N·s, N·m·s); its symmetric part must be positive
    /// definite, which makes the unforced vehicle lose kinetic energy.
    pub damping: Matrix3<f64>,
    /// Actuator limits on τ = (τ_X, τ_Y, τ_N) (N, N, N·m).
    pub limits: InputLimits,
    /// RK4 substeps per sampling interval.
    pub substeps: usize,
    /// The water's velocity V_c = (V_N, V_E) in the earth frame (m/s); zero: no current.
    pub current: Vector2<f64>,
}

impl Default for PlantParameters {
    /// The seed's values (chapter §3.4).
    fn default() -> Self {
        Self {
            mass: Matrix3::new(25.8, 0.0, 0.0, 0.0, 33.8, 1.0115, 0.0, 1.0115, 2.76),
            damping: Matrix3::new(2.0, 0.0, 0.0, 0.0, 7.0, 0.1, 0.0, 0.1, 0.5),
            limits: InputLimits::symmetric(InputVector::new(400.0, 400.0, 100.0)),
            substeps: 10,
            current: Vector2::zeros(),
        }
    }
}

/// Forces other than the vehicle's own dynamics, held over one sampling interval.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantForces {
    /// Thruster command τ (N, N, N·m, body frame); saturated again before use.
    pub thrust: InputVector,
    /// Drift force b = (b_X, b_Y) in the earth frame (N).
    pub drift_earth: Vector2<f64>,
    /// Random force w (N, N, N·m, body frame).
    pub random_body: Vector3<f64>,
}

/// The simulated vehicle.
#[derive(Debug, Clone)]
pub struct Plant {
    params: PlantParameters,
    mass_inverse: Matrix3<f64>,
}

impl Plant {
    /// Builds the plant; `None` if M is singular (validated configs never are).
    pub fn new(params: PlantParameters) -> Option<Self> {
        let mass_inverse = params.mass.try_inverse()?;
        Some(Self { params, mass_inverse })
    }

    /// The parameters this plant was built from.
    pub fn parameters(&self) -> &PlantParameters {
        &self.params
    }

    /// Componentwise actuator saturation: clamps each τ_i to [−τ_max,i, τ_max,i]. Values
    /// inside the limits are returned bit for bit.
    pub fn saturate(&self, tau: &InputVector) -> InputVector {
        self.params.limits.saturate(tau)
    }

    /// C(ν) (seed §3.4), skew-symmetric for every ν, so it does no work.
    pub fn coriolis(&self, nu: &Vector3<f64>) -> Matrix3<f64> {
        let m = &self.params.mass;
        let a = m[(1, 1)] * nu[1] + m[(1, 2)] * nu[2];
        let b = m[(0, 0)] * nu[0];
        Matrix3::new(0.0, 0.0, -a, 0.0, 0.0, b, a, -b, 0.0)
    }

    /// ẋ of the truth model for the given (already saturated) forces.
    pub fn derivative(&self, x: &StateVector, forces: &PlantForces) -> StateVector {
        let nu = Vector3::new(x[U], x[V], x[R]);
        let rot = rotation(x[PSI]);
        let eta_dot = rot * nu;
        let drift = Vector3::new(forces.drift_earth[0], forces.drift_earth[1], 0.0);
        let drift_body = rot.transpose() * drift;
        let applied = forces.thrust + drift_body + forces.random_body;
        if self.params.current == Vector2::zeros() {
            // The chapter's plant, exactly as it always was evaluated.
            let nu_dot = self.mass_inverse * (applied - self.coriolis(&nu) * nu - self.params.damping * nu);
            return StateVector::from_column_slice(&[
                eta_dot[0], eta_dot[1], eta_dot[2], nu_dot[0], nu_dot[1], nu_dot[2],
            ]);
        }
        let nu_c = rot.transpose() * Vector3::new(self.params.current[0], self.params.current[1], 0.0);
        let nu_r = nu - nu_c;
        let nu_r_dot = self.mass_inverse * (applied - self.coriolis(&nu_r) * nu_r - self.params.damping * nu_r);
        let nu_dot = nu_r_dot + Vector3::new(x[R] * nu_c[1], -x[R] * nu_c[0], 0.0);
        StateVector::from_column_slice(&[eta_dot[0], eta_dot[1], eta_dot[2], nu_dot[0], nu_dot[1], nu_dot[2]])
    }

    /// Advances the vehicle over one interval of `ts` seconds with the forces held: the
    /// thrust is saturated, the interval integrated with RK4 substeps, and the heading of
    /// the result wrapped to (−π, π].
    pub fn step(&self, x: &StateVector, forces: &PlantForces, ts: f64) -> StateVector {
        let held = PlantForces { thrust: self.saturate(&forces.thrust), ..*forces };
        let mut next = rk4_integrate(|s| self.derivative(s, &held), x, ts, self.params.substeps.max(1));
        next[PSI] = wrap_angle(next[PSI]);
        next
    }

    /// Kinetic energy ½ νᵀ M ν (J).
    pub fn kinetic_energy(&self, x: &StateVector) -> f64 {
        let nu = Vector3::new(x[U], x[V], x[R]);
        0.5 * nu.dot(&(self.params.mass * nu))
    }
}

/// Actuator limits: lower ≤ τ ≤ upper componentwise (N, N, N·m), lower < upper.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputLimits {
    /// Lower limits.
    pub lower: InputVector,
    /// Upper limits.
    pub upper: InputVector,
}

impl InputLimits {
    /// −limit ≤ τ ≤ limit.
    pub fn symmetric(limit: InputVector) -> Self {
        Self { lower: -limit, upper: limit }
    }

    /// Clamps each τ_i to [lower_i, upper_i]; values inside are returned bit for bit.
    pub fn saturate(&self, tau: &InputVector) -> InputVector {
        InputVector::new(
            tau[0].clamp(self.lower[0], self.upper[0]),
            tau[1].clamp(self.lower[1], self.upper[1]),
            tau[2].clamp(self.lower[2], self.upper[2]),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::state::state_from_parts;

    fn plant() -> Plant {
        Plant::new(PlantParameters::default()).expect("seed M is invertible")
    }

    #[test]
    fn coriolis_is_skew_symmetric() {
        let c = plant().coriolis(&Vector3::new(0.7, -0.3, 0.4));
        assert!((c + c.transpose()).norm() == 0.0);
    }

    #[test]
    fn saturation_is_exact() {
        let p = plant();
        let inside = InputVector::new(399.999_999_9, -0.1, 1e-300);
        assert_eq!(p.saturate(&inside), inside);
        let outside = InputVector::new(1e6, -400.000_000_001, -1e9);
        assert_eq!(p.saturate(&outside), InputVector::new(400.0, -400.0, -100.0));
    }

    #[test]
    fn unforced_kinetic_energy_never_increases() {
        // d/dt ½νᵀMν = −νᵀDν < 0 because C is skew; RK4 at h = 0.02 s must keep that
        // sign at every step (a per-step slack of 1e-12 J covers rounding only).
        let p = plant();
        let forces = PlantForces::default();
        let mut x = state_from_parts([0.0, 0.0, 0.3], [1.5, -0.8, 0.9]);
        let mut energy = p.kinetic_energy(&x);
        for step in 0..2000 {
            x = p.step(&x, &forces, 0.2);
            let next = p.kinetic_energy(&x);
            assert!(next <= energy + 1e-12, "energy rose at step {step}: {energy} -> {next}");
            energy = next;
        }
        assert!(energy < 1e-6, "energy should decay, got {energy}");
    }

    #[test]
    fn rk4_converges_at_fourth_order() {
        // Integrate one 0.2 s interval of a forced, turning manoeuvre with n and 2n
        // substeps against a 4096-substep reference: the error ratio of a 4th-order method
        // tends to 2⁴ = 16; at 16–64 substeps this aggressive manoeuvre is within ±1 of it
        // (at 1–4 substeps it is not yet asymptotic).
        let with_substeps =
            |n: usize| Plant::new(PlantParameters { substeps: n, ..PlantParameters::default() }).unwrap();
        let forces = PlantForces {
            thrust: InputVector::new(350.0, -200.0, 60.0),
            drift_earth: Vector2::new(5.0, -3.0),
            random_body: Vector3::new(0.01, 0.02, 0.03),
        };
        let x0 = state_from_parts([0.0, 0.0, 0.2], [1.5, 0.4, 0.6]);
        let reference = with_substeps(4096).step(&x0, &forces, 0.2);
        let error = |n| (with_substeps(n).step(&x0, &forces, 0.2) - reference).amax();
        for n in [16, 32, 64] {
            let ratio = error(n) / error(2 * n);
            assert!((ratio - 16.0).abs() < 1.0, "n = {n}: ratio {ratio}");
        }
    }
}
