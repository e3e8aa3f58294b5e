"""Closed-loop guidance and control: re-planning, plan following, terminal phase, cutoff.

Phases: 'powered_descent' (follow the divert plan, re-planned at replan_hz from the
navigation state, warm-started) -> 'terminal' (from the gate h_term above the target:
hold the horizontal position over the target, regulate the vertical speed to -v_td)
-> 'cutoff' (engine off once touchdown is signalled; latched).

Between re-plans the controller flies the plan's zero-order-hold thrust, scaled by the
ratio of estimated to planned mass, plus a PD correction on the position and velocity
error to the plan (the plan's state at time t is propagated in closed form inside the
interval). The engine pushes only along +z_B, so the commanded magnitude is the desired
thrust vector projected on the current z_B, clipped to the throttle range; the attitude
controller turns z_B toward the desired direction.

step() never raises: a failed or infeasible re-plan, a non-finite or out-of-envelope
state keep the last valid plan while it is still valid ('last_plan'), else fly a named
safe policy ('vertical_descent': null the horizontal velocity and descend where it is;
'hover_hold': upright, thrust for the weight, when the state itself is unusable). Each
event is recorded in `fallbacks` as (t_s, name, reason).

Re-planning is bounded: after ``max_infeasible_replans`` infeasible re-plans in a row
(until a new target), or once the re-plans of the run have taken ``replan_budget_s`` of
solver wall time, no more re-plans are made and the controller flies the last plan
while it is valid, then the vertical descent (each solve is itself capped by
``PlannerConfig.max_solve_s``). A vehicle that cannot follow any plan (a thrust fault)
so ends in a named outcome within seconds, not hundreds of re-plans of up to seconds
each. Normal runs never reach either bound (nominal.yaml: about 30 re-plans, 0.4 s in
all).
"""

from __future__ import annotations

import math

import numpy as np

from guidance.attitude import AttitudeController, rotation_rows
from guidance.divert import DivertPlanner, PlannerConfig
from guidance.types import Command, NavState, Plan
from guidance.vehicle import VehicleParams

_E_Z = np.array([0.0, 0.0, 1.0])


def approach_hold(nav: NavState, attitude: AttitudeController, gravity_mps2: float) -> Command:
    """Upright, thrust balancing the weight: the lander glides along its line of sight
    (the imaging window, while the camera looks at the ILS)."""
    rows = rotation_rows(nav.q_WB)
    cos_tilt = max(rows[2][2], 0.5)
    thrust_N = nav.mass_kg * gravity_mps2 / cos_tilt
    torque_B = np.array(attitude.torque_B_from_rows(rows, nav.omega_B, _E_Z))
    return Command(thrust_N, _E_Z.copy(), torque_B, "imaging")


class Controller:
    """Re-planning divert guidance plus thrust and attitude control.

    Args:
        vehicle: vehicle parameters.
        planner_config: DivertPlanner settings (ignored when planner is given).
        replan_hz: re-planning rate during the powered descent.
        planner: an existing DivertPlanner to reuse (its solvers are built once).
        kp_pos_per_s2: position gain of the plan-following correction.
        kd_vel_per_s: velocity gain of the plan-following correction.
        min_replan_tf_s: no re-plan when less than this remains of the plan (the
            problem degenerates as tf -> 0; the feedback finishes the approach).
        plan_tolerance_m: a plan is no longer valid to follow when the state is
            farther than this from it.
        descent_rate_mps: vertical speed of the 'vertical_descent' fallback above the
            gate height (v_td below it).
        max_infeasible_replans: infeasible re-plans in a row after which re-planning
            stops until the next target.
        replan_budget_s: solver wall time of all re-plans of the run after which
            re-planning stops for good, s.
    """

    def __init__(
        self,
        vehicle: VehicleParams | None = None,
        planner_config: PlannerConfig | None = None,
        replan_hz: float = 1.0,
        planner: DivertPlanner | None = None,
        kp_pos_per_s2: float = 0.12,
        kd_vel_per_s: float = 0.7,
        min_replan_tf_s: float = 4.0,
        plan_tolerance_m: float = 25.0,
        descent_rate_mps: float = 2.0,
        max_infeasible_replans: int = 5,
        replan_budget_s: float = 8.0,
    ):
        self.vehicle = vehicle or (planner.vehicle if planner else VehicleParams())
        self.planner = planner or DivertPlanner(self.vehicle, planner_config)
        self.attitude = AttitudeController(self.vehicle)
        self.replan_period_s = 1.0 / replan_hz
        self.kp_pos_per_s2 = kp_pos_per_s2
        self.kd_vel_per_s = kd_vel_per_s
        self.min_replan_tf_s = min_replan_tf_s
        self.plan_tolerance_m = plan_tolerance_m
        self.descent_rate_mps = descent_rate_mps
        self.max_infeasible_replans = max_infeasible_replans
        self.replan_budget_s = replan_budget_s
        self.target_W: np.ndarray | None = None
        self.plan: Plan | None = None
        self.mode = "powered_descent"
        self.replans = 0
        self.fallbacks: list[tuple[float, str, str]] = []
        self.max_solve_s = 0.0
        self.solve_times_s: list[float] = []
        self._t_last_replan_s = -math.inf
        self._last_mass_kg = self.vehicle.wet_mass_kg
        self._t_terminal_s: float | None = None  # last terminal-phase step time
        self._vz_integral = 0.0
        self._force_failure = False  # test hook: make every re-plan fail
        self._infeasible_in_a_row = 0
        self._replan_wall_s = 0.0  # solver wall time of the run's re-plans
        self._replan_stopped: str | None = None  # why re-planning stopped, if it did
        self._reference = None  # (plan, t_s, _plan_reference's result) of the last call

    # ------------------------------------------------------------------ public API
    def set_target(self, target_W) -> None:
        """Set the touchdown point of the centre of mass in W; re-plans at the next step."""
        self.target_W = np.asarray(target_W, float).reshape(3)
        self._t_last_replan_s = -math.inf
        if self._infeasible_in_a_row >= self.max_infeasible_replans:
            self._replan_stopped = None  # a new target is a new problem (not a new budget)
        self._infeasible_in_a_row = 0
        if self.mode == "terminal":
            self.mode = "powered_descent"

    def reachability(self, nav: NavState):
        """A callable site_W -> (feasible, propellant_kg) from this state: what the HDA
        ranks its sites with."""
        return self.planner.reachability_fn(nav)

    def hold(self, nav: NavState) -> Command:
        """The approach hold (`approach_hold`) with this controller's attitude loop."""
        return approach_hold(nav, self.attitude, self.vehicle.gravity_mps2)

    def summary(self) -> dict:
        """Counters for the run summary (replans, max_solve_s, fallbacks)."""
        return {
            "replans": self.replans,
            "max_solve_s": self.max_solve_s,
            "fallbacks": [{"t_s": t, "name": n, "reason": r} for t, n, r in self.fallbacks],
        }

    def step(self, nav: NavState, touchdown: bool = False) -> Command:
        """One control step from the navigation state.

        Args:
            nav: current navigation state.
            touchdown: True once the touchdown signal is seen (the engine cuts).

        Returns:
            The Command; never raises.
        """
        try:
            return self._step(nav, touchdown)
        except Exception as exc:  # the loop must keep flying whatever went wrong here
            return self._hover_hold(nav, f"internal error: {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ internals
    def _record(self, t_s: float, name: str, reason: str) -> None:
        self.fallbacks.append((float(t_s), name, reason))

    def _step(self, nav: NavState, touchdown: bool) -> Command:
        if touchdown or self.mode == "cutoff":
            self.mode = "cutoff"
            return Command(0.0, _E_Z.copy(), np.zeros(3), "cutoff")
        finite = bool(
            np.isfinite(
                np.hstack([nav.t_s, nav.r_W, nav.v_W, nav.q_WB, nav.omega_B, nav.mass_kg])
            ).all()
        )
        if not finite:
            return self._nonfinite_state(nav)
        self._last_mass_kg = float(nav.mass_kg)
        if self.target_W is None:
            return self._fallback_cmd(nav, "vertical_descent", "no target set")

        height_m = nav.r_W[2] - self.target_W[2]
        if self.mode == "powered_descent":
            plan_over = self.plan is not None and nav.t_s >= self.plan.t_s[-1]
            if height_m <= self.vehicle.h_term_m + 0.05 or plan_over:
                self.mode = "terminal"
        if self.mode == "terminal":
            return self._terminal(nav)

        reason = self._maybe_replan(nav)
        if self._plan_valid_at(nav):
            thrust_W = self._follow_plan(nav)
            if reason is not None:
                return self._command(nav, thrust_W, "powered_descent", "last_plan", reason)
            if self.plan.status == "min_error":
                return self._command(
                    nav, thrust_W, "powered_descent", "min_error", "target out of reach"
                )
            return self._command(nav, thrust_W, "powered_descent")
        if reason is None:
            reason = "the last plan no longer fits the state"
        return self._fallback_cmd(nav, "vertical_descent", reason)

    def _maybe_replan(self, nav: NavState) -> str | None:
        """Re-plan when due; returns why the re-plan could not be used (or why
        re-planning has stopped), or None."""
        if self._replan_stopped is not None:
            return self._replan_stopped
        if nav.t_s - self._t_last_replan_s < self.replan_period_s - 1e-9:
            return None
        if self.plan is not None and self.plan.ok:
            remaining_s = self.plan.t_s[-1] - nav.t_s
            if remaining_s < self.min_replan_tf_s:
                return None
        self._t_last_replan_s = nav.t_s
        if self._force_failure:
            plan = None
            why = "solver failure (forced)"
        else:
            plan = self.planner.solve(nav, self.target_W)
            self.replans += 1
            self.solve_times_s.append(plan.solve_s)
            self.max_solve_s = max(self.max_solve_s, plan.solve_s)
            self._replan_wall_s += plan.solve_s
            why = f"re-plan {plan.status}: {plan.message}"
        if plan is not None and plan.ok:
            self._infeasible_in_a_row = 0
            if plan.status == "min_error" and (
                self.plan is None or self.plan.status != "min_error"
            ):
                self._record(
                    nav.t_s,
                    "min_error",
                    f"target out of reach, lands {plan.landing_error_m:.1f} m from it",
                )
            self.plan = plan
            self._check_replan_budget(nav)
            return None
        self._infeasible_in_a_row += 1
        fallback = "last_plan" if self._plan_valid_at(nav) else "vertical_descent"
        self._record(nav.t_s, fallback, why)
        if self._check_replan_budget(nav):
            return self._replan_stopped
        return why

    def _check_replan_budget(self, nav: NavState) -> bool:
        """Stop re-planning when a bound is reached (recorded as a fallback); True if so."""
        if self._infeasible_in_a_row >= self.max_infeasible_replans:
            self._replan_stopped = (
                f"re-planning stopped after {self._infeasible_in_a_row} infeasible re-plans "
                "in a row"
            )
        elif self._replan_wall_s > self.replan_budget_s:
            self._replan_stopped = (
                f"re-planning stopped: the re-plans took {self._replan_wall_s:.1f} s of solver "
                f"wall time (budget {self.replan_budget_s:g} s)"
            )
        else:
            return False
        fallback = "last_plan" if self._plan_valid_at(nav) else "vertical_descent"
        self._record(nav.t_s, fallback, self._replan_stopped)
        return True

    def _plan_reference(self, t_s: float):
        """Plan state (r, v, m) and thrust at time t (closed form inside the interval);
        kept for the step that asks twice (is the plan valid, then follow it)."""
        plan = self.plan
        cached = self._reference
        if cached is not None and cached[0] is plan and cached[1] == t_s:
            return cached[2]
        n = plan.n_nodes
        dt = plan.tf_s / n
        # Plain min/max on scalars: np.clip costs more than the rest of the step.
        k = min(max(math.floor((t_s - plan.t_s[0]) / dt), 0), n - 1)
        tau = min(max(float(t_s - plan.t_s[k]), 0.0), dt)
        thrust_W = plan.thrust_W[k]
        acc_W = thrust_W / plan.mass_kg[k] - np.array([0.0, 0.0, self.vehicle.gravity_mps2])
        r = plan.r_W[k] + plan.v_W[k] * tau + 0.5 * acc_W * tau**2
        v = plan.v_W[k] + acc_W * tau
        m = plan.mass_kg[k] - math.sqrt(thrust_W @ thrust_W) * self.vehicle.mdot_per_N * tau
        self._reference = (plan, t_s, (r, v, m, thrust_W))
        return r, v, m, thrust_W

    def _plan_valid_at(self, nav: NavState) -> bool:
        if self.plan is None or not self.plan.ok:
            return False
        if not (self.plan.t_s[0] - 1e-6 <= nav.t_s <= self.plan.t_s[-1]):
            return False
        r, _, _, _ = self._plan_reference(nav.t_s)
        return bool(np.linalg.norm(np.asarray(nav.r_W) - r) <= self.plan_tolerance_m)

    def _follow_plan(self, nav: NavState) -> np.ndarray:
        r_ref, v_ref, m_ref, thrust_W = self._plan_reference(nav.t_s)
        correction = self.kp_pos_per_s2 * (r_ref - nav.r_W) + self.kd_vel_per_s * (v_ref - nav.v_W)
        return thrust_W * (nav.mass_kg / m_ref) + nav.mass_kg * correction

    def _terminal(self, nav: NavState) -> Command:
        veh = self.vehicle
        acc_W = np.zeros(3)
        acc_W[0:2] = 0.3 * (self.target_W[0:2] - nav.r_W[0:2]) - 1.0 * nav.v_W[0:2]
        err_mps = -veh.v_td_mps - nav.v_W[2]
        # Integral action: a thrust or mass error would otherwise leave a speed offset.
        if self._t_terminal_s is not None:
            self._vz_integral += err_mps * float(np.clip(nav.t_s - self._t_terminal_s, 0.0, 0.1))
        self._t_terminal_s = nav.t_s
        acc_W[2] = 1.5 * err_mps + 0.6 * self._vz_integral
        thrust_W = nav.mass_kg * (acc_W + np.array([0.0, 0.0, veh.gravity_mps2]))
        return self._command(nav, thrust_W, "terminal")

    def _vertical_descent_thrust(self, nav: NavState) -> np.ndarray:
        veh = self.vehicle
        ground_m = nav.r_W[2] - (self.target_W[2] if self.target_W is not None else 0.0)
        rate = self.descent_rate_mps if ground_m > 2.0 * veh.h_term_m else veh.v_td_mps
        acc_W = np.zeros(3)
        acc_W[0:2] = -0.5 * nav.v_W[0:2]
        acc_W[2] = 1.0 * (-rate - nav.v_W[2])
        return nav.mass_kg * (acc_W + np.array([0.0, 0.0, veh.gravity_mps2]))

    def _fallback_cmd(self, nav: NavState, name: str, reason: str) -> Command:
        if not self.fallbacks or self.fallbacks[-1][1:] != (name, reason):
            self._record(nav.t_s, name, reason)
        thrust_W = self._vertical_descent_thrust(nav)
        return self._command(nav, thrust_W, self.mode, name, reason)

    def _nonfinite_state(self, nav: NavState) -> Command:
        reason = "non-finite navigation state"
        t_ok = np.isfinite(nav.t_s)
        if (
            t_ok
            and self.plan is not None
            and self.plan.ok
            and self.plan.t_s[0] <= nav.t_s <= self.plan.t_s[-1]
        ):
            # Open loop on the last plan: its thrust, no feedback (the state is unknown).
            _, _, _, thrust_W = self._plan_reference(nav.t_s)
            if not self.fallbacks or self.fallbacks[-1][1:] != ("last_plan", reason):
                self._record(nav.t_s, "last_plan", reason)
            return self._command(nav, thrust_W, self.mode, "last_plan", reason)
        return self._hover_hold(nav, reason)

    def _hover_hold(self, nav: NavState, reason: str) -> Command:
        """Upright, thrust for the last known weight; rates damped when they are known."""
        veh = self.vehicle
        t_s = float(nav.t_s) if np.isfinite(nav.t_s) else float("nan")
        if not self.fallbacks or self.fallbacks[-1][1:] != ("hover_hold", reason):
            self._record(t_s, "hover_hold", reason)
        thrust_N = float(
            np.clip(self._last_mass_kg * veh.gravity_mps2, veh.thrust_min_N, veh.thrust_max_N)
        )
        torque = np.zeros(3)
        if np.all(np.isfinite(nav.q_WB)) and np.all(np.isfinite(nav.omega_B)):
            torque = self.attitude.torque_B(nav.q_WB, nav.omega_B, _E_Z)
        return Command(thrust_N, _E_Z.copy(), torque, self.mode, "hover_hold", reason)

    def _command(self, nav, thrust_W, mode, fallback=None, reason=None) -> Command:
        """Limit the desired thrust vector to the cone and throttle range, then command.

        On floats: a step's few 3-vector operations cost several times more in numpy."""
        veh = self.vehicle
        tx, ty, tz = (float(v) for v in thrust_W)
        horizontal = math.sqrt(tx * tx + ty * ty)
        vertical = max(tz, veh.thrust_min_N * math.cos(veh.max_tilt_rad))
        max_horizontal = vertical * math.tan(veh.max_tilt_rad)
        if horizontal > max_horizontal:
            tx, ty = tx * max_horizontal / horizontal, ty * max_horizontal / horizontal
        norm = math.sqrt(tx * tx + ty * ty + vertical * vertical)
        dir_W = (tx / norm, ty / norm, vertical / norm)
        rows = rotation_rows(nav.q_WB)
        along_N = tx * rows[0][2] + ty * rows[1][2] + vertical * rows[2][2]  # on z_B
        thrust_N = min(max(along_N, veh.thrust_min_N), veh.thrust_max_N)
        torque = self.attitude.torque_B_from_rows(rows, nav.omega_B, dir_W)
        return Command(thrust_N, np.array(dir_W), np.array(torque), mode, fallback, reason)
