"""A small rigid-body lander simulator for the guidance tests (not MuJoCo).

Translational point-mass dynamics with mass depletion and lunar gravity, plus rigid-body
attitude dynamics driven by the commanded torques; thrust acts along the simulated z_B.
"""

from __future__ import annotations

import numpy as np

from guidance.attitude import quat_to_matrix
from guidance.types import NavState
from guidance.vehicle import VehicleParams


def quat_multiply(a, b):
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


class RigidBodyLander:
    """Semi-implicit Euler integration of a thrusting rigid body (z_B thrust axis).

    Args:
        vehicle: vehicle parameters (inertia, Isp, gravity).
        r_W, v_W: initial position and velocity.
        mass_kg: initial mass.
        q_WB: initial attitude (w, x, y, z).
        thrust_scale: true thrust / commanded thrust (thrust error).
    """

    def __init__(
        self, vehicle: VehicleParams, r_W, v_W, mass_kg, q_WB=(1, 0, 0, 0), thrust_scale=1.0
    ):
        self.vehicle = vehicle
        self.r_W = np.array(r_W, float)
        self.v_W = np.array(v_W, float)
        self.mass_kg = float(mass_kg)
        self.q_WB = np.array(q_WB, float)
        self.omega_B = np.zeros(3)
        self.t_s = 0.0
        self.thrust_scale = thrust_scale
        self.inertia = np.asarray(vehicle.inertia_kgm2, float)

    def step(self, thrust_N: float, torque_B_Nm, dt_s: float) -> None:
        veh = self.vehicle
        thrust_true = thrust_N * self.thrust_scale
        z_B_W = quat_to_matrix(self.q_WB)[:, 2]
        acc = thrust_true * z_B_W / self.mass_kg + np.array([0.0, 0.0, -veh.gravity_mps2])
        self.v_W = self.v_W + acc * dt_s
        self.r_W = self.r_W + self.v_W * dt_s
        self.mass_kg -= thrust_true * veh.mdot_per_N * dt_s
        tau = np.asarray(torque_B_Nm, float)
        omega_dot = (tau - np.cross(self.omega_B, self.inertia * self.omega_B)) / self.inertia
        self.omega_B = self.omega_B + omega_dot * dt_s
        dq = quat_multiply(self.q_WB, np.concatenate([[0.0], self.omega_B])) * 0.5 * dt_s
        self.q_WB = self.q_WB + dq
        self.q_WB /= np.linalg.norm(self.q_WB)
        self.t_s += dt_s

    def nav(self, rng=None, sigma_r_m=0.0, sigma_v_mps=0.0, mass_kg=None) -> NavState:
        r, v = self.r_W.copy(), self.v_W.copy()
        if rng is not None:
            r += rng.normal(0.0, sigma_r_m, 3)
            v += rng.normal(0.0, sigma_v_mps, 3)
        return NavState(
            self.t_s,
            r,
            v,
            self.q_WB.copy(),
            self.omega_B.copy(),
            self.mass_kg if mass_kg is None else mass_kg,
        )
