"""A controller of one's own for an auvmpc loop: a PD law on the pose error in the body frame.

    scripts/py_controller.py --run DIR --id 3 --scheme custom --controller scripts/pd_controller.py:PdController

py_controller.py does the rest: it joins the loop as a standby, answers every estimate with
step()'s τ (saturated), heartbeats, and records compute and solve latency into
DIR/latency/controller-3.{compute,solve}.hlog for `auvctl report`.
"""

import math

import numpy as np


class PdController:
    """τ = K_p R(ψ)ᵀ (η_ref − η) − K_d ν: each axis a mass-spring-damper (ζ ≈ 0.5–0.9 with the
    controller model's masses and dampings, settling in ~6 s at Ts = 0.2 s)."""

    def __init__(self, config: dict):
        # config: the run's resolved configuration (DIR/config.toml as a dict), for gains
        # that depend on the model; these are fixed.
        self.kp = np.array([20.0, 20.0, 5.0])  # N/m, N/m, N·m/rad
        self.kd = np.array([30.0, 40.0, 3.0])  # N·s/m, N·s/m, N·m·s/rad

    def step(self, estimate, reference, applied_previous, disturbance):
        """τ(k) from x̂(k) = (x, y, ψ, u, v, r), x_ref, u(k−1) and d̂(k) (numpy arrays)."""
        x, y, psi = estimate[:3]
        c, s = math.cos(psi), math.sin(psi)
        ex, ey = reference[0] - x, reference[1] - y
        heading = math.remainder(reference[2] - psi, 2.0 * math.pi)  # wrapped to [−π, π]
        error = np.array([c * ex + s * ey, -s * ex + c * ey, heading])  # body frame
        return self.kp * error - self.kd * estimate[3:]
