"""Attitude control: point the thrust axis z_B along a commanded direction in W.

A cascade, chosen over a plain PD so the torque limit cannot wind the body up into an
overshoot: the tilt error (rotation vector taking z_B onto the commanded direction,
expressed in B) sets a rate command, limited to what the torque limit can stop; a
rate loop turns the rate error into a torque, saturated per axis at torque_max by
scaling the whole vector (so the torque direction is kept). Yaw is held by damping the
yaw rate (the thrust direction does not define yaw).
"""

from __future__ import annotations

import math

import numpy as np

from guidance.vehicle import VehicleParams


def quat_to_matrix(q_WB) -> np.ndarray:
    """Rotation matrix R_WB (body to world) from a (w, x, y, z) quaternion."""
    return np.array(rotation_rows(q_WB))


def rotation_rows(q_WB) -> tuple[tuple[float, float, float], ...]:
    """The rows of R_WB as floats (the control law runs on 3-vectors, where Python
    floats are several times quicker than numpy)."""
    w, x, y, z = (float(v) for v in q_WB)
    n = _nonzero(math.sqrt(w * w + x * x + y * y + z * z))
    w, x, y, z = w / n, x / n, y / n, z / n
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )


def _nonzero(norm: float) -> float:
    """A norm to divide by: NaN for 0, so that a zero vector gives NaN as numpy's
    arithmetic does, where a float division would raise (the controller never raises)."""
    return norm if norm != 0.0 else math.nan


def thrust_axis_W(q_WB) -> np.ndarray:
    """The body thrust axis z_B expressed in W."""
    r0, r1, r2 = rotation_rows(q_WB)
    return np.array([r0[2], r1[2], r2[2]])


def tilt_error_B(q_WB, dir_W) -> np.ndarray:
    """Rotation vector (in B, rad) that takes z_B onto the unit vector dir_W."""
    return np.array(_tilt_error_B(rotation_rows(q_WB), dir_W))


def _tilt_error_B(rows, dir_W) -> tuple[float, float, float]:
    """`tilt_error_B` from the rows of R_WB, as floats."""
    (a, b, c), (d, e, f), (g, h, i) = rows
    u, v, w = (float(x) for x in dir_W)
    # d_B = R_WB^T dir_W, normalised
    x, y, z = a * u + d * v + g * w, b * u + e * v + h * w, c * u + f * v + i * w
    n = _nonzero(math.sqrt(x * x + y * y + z * z))
    x, y, z = x / n, y / n, z / n
    s = math.sqrt(y * y + x * x)  # |z_B x d_B|; the axis is (-y, x, 0)
    if s < 1e-12:
        # Aligned, or exactly opposite (then any horizontal axis will do).
        return (0.0, 0.0, 0.0) if z > 0 else (math.pi, 0.0, 0.0)
    angle = math.atan2(s, z)
    return (-y / s * angle, x / s * angle, 0.0 / s * angle)  # as numpy: NaN in, NaN out


class AttitudeController:
    """Turns a commanded thrust direction into body torques within the actuator limits.

    Args:
        vehicle: inertia and torque limit.
        k_angle_per_s: rate command per radian of tilt error.
        k_rate_per_s: rate-loop bandwidth.
        rate_max_radps: rate command limit; by default the rate that the torque limit
            stops within a quarter of the tilt it still has to cover at k_angle.
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        k_angle_per_s: float = 1.2,
        k_rate_per_s: float = 4.0,
        rate_max_radps: float = 0.4,
    ):
        self.vehicle = vehicle
        self.inertia_kgm2 = np.asarray(vehicle.inertia_kgm2, float)
        self._inertia = tuple(float(v) for v in self.inertia_kgm2)
        self.k_angle_per_s = k_angle_per_s
        self.k_rate_per_s = k_rate_per_s
        self.rate_max_radps = rate_max_radps

    def torque_B(self, q_WB, omega_B, dir_W) -> np.ndarray:
        """Body torque [N m] that turns z_B toward dir_W and damps the rates.

        Args:
            q_WB: attitude (w, x, y, z).
            omega_B: body rates [rad/s].
            dir_W: commanded thrust direction in W (need not be unit length).

        Returns:
            Torque in B, each component within +-torque_max.
        """
        return np.array(self.torque_B_from_rows(rotation_rows(q_WB), omega_B, dir_W))

    def torque_B_from_rows(self, rows, omega_B, dir_W) -> tuple[float, float, float]:
        """`torque_B` with R_WB given by its rows (`rotation_rows`), as floats."""
        ex, ey, _ = _tilt_error_B(rows, dir_W)
        k = self.k_angle_per_s
        rx, ry = k * ex, k * ey  # the yaw rate command is 0: yaw held, its rate damped
        norm = math.sqrt(rx * rx + ry * ry)
        if norm > self.rate_max_radps:
            scale = self.rate_max_radps / norm
            rx, ry = rx * scale, ry * scale
        wx, wy, wz = (float(v) for v in omega_B)
        ix, iy, iz = self._inertia
        c = self.k_rate_per_s
        # Gyroscopic feed-forward (w x I w) keeps the rate loop linear when spinning.
        hx, hy, hz = ix * wx, iy * wy, iz * wz
        tx = ix * c * (rx - wx) + (wy * hz - wz * hy)
        ty = iy * c * (ry - wy) + (wz * hx - wx * hz)
        tz = iz * c * (0.0 - wz) + (wx * hy - wy * hx)
        peak = max(abs(tx), abs(ty), abs(tz))
        limit = self.vehicle.torque_max_Nm
        if peak > limit:
            scale = limit / peak
            tx, ty, tz = tx * scale, ty * scale, tz * scale
        return tx, ty, tz
