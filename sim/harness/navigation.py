"""Navigation: the truth plus the scenario's bias and white noise.

Flight software sees only what this produces (a `guidance.types.NavState`), never the
physics state itself.
"""

from __future__ import annotations

import math

import numpy as np

from guidance.types import NavState
from sim.scenario import FaultSpec, NavigationSpec
from sim.world.physics import Physics


def _small_rotation_quat(rotvec: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = rotvec / angle
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (w, x, y, z) quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


class Navigation:
    """Navigation estimate from truth: r + bias (+ a bias step fault) + noise.

    Args:
        spec: the scenario's navigation errors.
        faults: the scenario's faults (a bias step).
        rng: the run's navigation generator.
        mass_bias_kg: what guidance believes minus the true mass (mass dispersion).
    """

    def __init__(
        self,
        spec: NavigationSpec,
        faults: FaultSpec,
        rng: np.random.Generator,
        mass_bias_kg: float = 0.0,
    ):
        self.spec = spec
        self.faults = faults
        self.rng = rng
        self.mass_bias_kg = mass_bias_kg
        self.bias_step_applied = False
        # The last estimate's position minus the truth then [m]: what guidance's plans,
        # made in the navigation world, are off by in the truth (the recording draws them
        # there).
        self.error_W = np.zeros(3)

    def position_bias_W(self, t_s: float) -> np.ndarray:
        """The position bias in force at time t."""
        bias = np.array(self.spec.position_bias_m, float)
        step = self.faults.nav_bias_step
        if step is not None and t_s >= step.t_s:
            bias = bias + np.array(step.delta_m, float)
            self.bias_step_applied = True
        return bias

    def estimate(self, physics: Physics) -> NavState:
        """The navigation state now."""
        s = self.spec
        t = physics.time_s
        r = physics.r_W + self.position_bias_W(t)
        v = physics.v_W + np.array(s.velocity_bias_mps, float)
        q = physics.q_WB
        if s.position_noise_m > 0:
            r = r + self.rng.normal(0.0, s.position_noise_m, 3)
        self.error_W = r - physics.r_W
        if s.velocity_noise_mps > 0:
            v = v + self.rng.normal(0.0, s.velocity_noise_mps, 3)
        if s.attitude_noise_deg > 0:
            dq = _small_rotation_quat(self.rng.normal(0.0, math.radians(s.attitude_noise_deg), 3))
            q = quat_multiply(q, dq)
        return NavState(
            t_s=t,
            r_W=r,
            v_W=v,
            q_WB=q,
            omega_B=physics.omega_B,
            mass_kg=physics.mass_kg + self.mass_bias_kg,
        )
