"""Plain data crossing the guidance interface: navigation state, plan, command.

Vectors carry their frame in the name (W: world/ILS frame, z up; B: body, z_B along the
thrust axis). Quaternions are (w, x, y, z), as in MuJoCo; q_WB rotates body vectors
into W.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NavState:
    """Navigation estimate handed to guidance.

    Attributes:
        t_s: simulation time.
        r_W: centre-of-mass position in W [m], shape (3,).
        v_W: velocity in W [m/s], shape (3,).
        q_WB: attitude quaternion (w, x, y, z), body to world.
        omega_B: angular velocity in B [rad/s], shape (3,).
        mass_kg: estimated mass.
    """

    t_s: float
    r_W: np.ndarray
    v_W: np.ndarray
    q_WB: np.ndarray
    omega_B: np.ndarray
    mass_kg: float


@dataclass(frozen=True)
class Plan:
    """A powered-descent plan from a navigation state to the terminal gate.

    Thrust is held constant over each of the N intervals (zero-order hold, newtons).

    Attributes:
        status: 'optimal' (min propellant to the target), 'min_error' (target out of
            reach: the plan lands as near as possible, at min propellant for that
            point), 'infeasible' (not even that) or 'failed' (solver failure).
        t_s: node times [s], shape (N+1,).
        r_W: node positions [m], shape (N+1, 3).
        v_W: node velocities [m/s], shape (N+1, 3).
        thrust_W: thrust per interval [N], shape (N, 3).
        mass_kg: node masses, shape (N+1,).
        tf_s: duration of the plan.
        propellant_kg: propellant the plan burns.
        target_W: the requested touchdown point of the centre of mass.
        landing_error_m: horizontal distance between the plan's touchdown point and
            target_W (0 for 'optimal').
        solve_s: wall-clock solve time.
        message: solver status text.
    """

    status: str
    t_s: np.ndarray
    r_W: np.ndarray
    v_W: np.ndarray
    thrust_W: np.ndarray
    mass_kg: np.ndarray
    tf_s: float
    propellant_kg: float
    target_W: np.ndarray
    landing_error_m: float
    solve_s: float
    message: str

    @property
    def ok(self) -> bool:
        """True when the plan can be flown ('optimal' or 'min_error')."""
        return self.status in ("optimal", "min_error")

    @property
    def n_nodes(self) -> int:
        """Number of intervals N."""
        return int(self.thrust_W.shape[0])


@dataclass(frozen=True)
class Command:
    """What guidance asks of the vehicle for the next control step.

    Attributes:
        thrust_N: main-engine thrust along the current z_B; within
            [throttle_min * thrust_max, thrust_max], or 0 at cutoff.
        thrust_dir_W: desired thrust direction in W (unit vector), the attitude target.
        torque_B_Nm: attitude-control torque in B, each axis within +-torque_max.
        mode: 'powered_descent', 'terminal' or 'cutoff'.
        fallback: name of the fallback policy that produced this command, or None.
        reason: why the fallback ran, or None.
    """

    thrust_N: float
    thrust_dir_W: np.ndarray
    torque_B_Nm: np.ndarray
    mode: str
    fallback: str | None = None
    reason: str | None = None
