"""Controller: closed loop on a rigid-body simulator, attitude control, fallbacks, cutoff."""

import math

import numpy as np
import pytest
from guidance_sim import RigidBodyLander

from guidance.attitude import AttitudeController, quat_to_matrix, thrust_axis_W, tilt_error_B
from guidance.controller import Controller
from guidance.types import NavState
from guidance.vehicle import VehicleParams
from tests.guidance.conftest import ILS_COM_W, make_state


def _assert_within_limits(cmd, vehicle):
    assert (
        cmd.thrust_N == 0.0
        or vehicle.thrust_min_N - 1e-9 <= cmd.thrust_N <= vehicle.thrust_max_N + 1e-9
    )
    assert np.all(np.abs(cmd.torque_B_Nm) <= vehicle.torque_max_Nm + 1e-9)
    assert np.linalg.norm(cmd.thrust_dir_W) == pytest.approx(1.0)
    tilt = math.degrees(math.acos(np.clip(cmd.thrust_dir_W[2], -1, 1)))
    assert tilt <= vehicle.max_tilt_deg + 1e-6


def _fly(controller, sim, target_W, rng, dt_s=0.02, t_max_s=120.0, sigma_r_m=0.1, sigma_v_mps=0.01):
    """Closed loop; nav mass integrates the commanded (not the true) thrust."""
    veh = controller.vehicle
    mass_est_kg = sim.mass_kg
    controller.set_target(target_W)
    for _ in range(int(t_max_s / dt_s)):
        touchdown = sim.r_W[2] <= target_W[2]
        cmd = controller.step(
            sim.nav(rng, sigma_r_m, sigma_v_mps, mass_est_kg), touchdown=touchdown
        )
        _assert_within_limits(cmd, veh)
        if touchdown:
            assert cmd.mode == "cutoff" and cmd.thrust_N == 0.0
            return sim
        mass_est_kg -= cmd.thrust_N * veh.mdot_per_N * dt_s
        sim.step(cmd.thrust_N, cmd.torque_B_Nm, dt_s)
    raise AssertionError("no touchdown")


# The acceptance asks for under 1 m/s vertical at touchdown: the default terminal
# descent speed is 0.9 m/s, which the loop holds to about +-0.01 m/s.
# At the default 1 Hz re-planning and at 2 Hz (the default before 2026-12-24).
@pytest.mark.parametrize(
    "thrust_scale,seed,replan_hz", [(1.05, 1, 1.0), (0.95, 2, 1.0), (0.95, 2, 2.0)]
)
def test_closed_loop_lands_on_target_with_thrust_error_and_nav_noise(thrust_scale, seed, replan_hz):
    vehicle = VehicleParams()
    controller = Controller(vehicle, replan_hz=replan_hz)
    rng = np.random.default_rng(seed)
    target_W = ILS_COM_W + np.array([60.0, -40.0, 0.0])
    sim = RigidBodyLander(vehicle, (-400, 0, 400), (7, 0, -7), 1000.0, thrust_scale=thrust_scale)
    _fly(controller, sim, target_W, rng)
    assert np.linalg.norm(sim.r_W[0:2] - target_W[0:2]) < 1.0
    assert abs(sim.v_W[2]) < 1.0
    assert np.linalg.norm(sim.v_W[0:2]) < 0.2
    assert controller.replans >= 20 * replan_hz
    assert controller.fallbacks == []


def test_attitude_controller_turns_thrust_axis_within_torque_limits(vehicle):
    attitude = AttitudeController(vehicle)
    sim = RigidBodyLander(vehicle, (0, 0, 100), (0, 0, 0), 1000.0)
    tilt = math.radians(25.0)
    dir_W = np.array(
        [math.sin(tilt) * math.cos(0.7), math.sin(tilt) * math.sin(0.7), math.cos(tilt)]
    )
    max_torque = 0.0
    for _ in range(int(8.0 / 0.01)):
        torque = attitude.torque_B(sim.q_WB, sim.omega_B, dir_W)
        max_torque = max(max_torque, np.max(np.abs(torque)))
        sim.step(0.0, torque, 0.01)
    err_deg = math.degrees(math.acos(np.clip(thrust_axis_W(sim.q_WB) @ dir_W, -1, 1)))
    assert err_deg < 0.5
    assert max_torque <= vehicle.torque_max_Nm + 1e-9
    assert (
        max_torque > 0.9 * vehicle.torque_max_Nm
    )  # a 25 deg turn saturates: the limit was exercised
    assert np.linalg.norm(sim.omega_B) < 1e-2


def _controller_with_plan(planner):
    planner.reset_warm_start()
    controller = Controller(planner=planner)
    controller.set_target(ILS_COM_W)
    cmd = controller.step(make_state())
    assert cmd.fallback is None and controller.plan.status == "optimal"
    return controller


def test_forced_solver_failure_keeps_last_plan(planner, vehicle):
    controller = _controller_with_plan(planner)
    controller._force_failure = True
    state = make_state(
        r_W=controller.plan.r_W[1], v_W=controller.plan.v_W[1], t_s=controller.plan.t_s[1]
    )
    cmd = controller.step(state)
    assert cmd.fallback == "last_plan" and "solver failure" in cmd.reason
    _assert_within_limits(cmd, vehicle)
    assert controller.fallbacks[-1][1] == "last_plan"


def test_forced_solver_failure_without_plan_descends_vertically(planner, vehicle):
    controller = Controller(planner=planner)
    controller._force_failure = True
    controller.set_target(ILS_COM_W)
    cmd = controller.step(make_state())
    assert cmd.fallback == "vertical_descent"
    _assert_within_limits(cmd, vehicle)
    assert cmd.thrust_dir_W[0] < 0.0  # brakes the +x velocity


def test_nan_state_produces_named_fallback(planner, vehicle):
    controller = _controller_with_plan(planner)
    nav = make_state(r_W=(np.nan, 0.0, 400.0), t_s=1.0)
    cmd = controller.step(nav)
    assert cmd.fallback == "last_plan" and "non-finite" in cmd.reason
    _assert_within_limits(cmd, vehicle)
    fresh = Controller(planner=planner)
    fresh.set_target(ILS_COM_W)
    bad = NavState(
        float("nan"), np.full(3, np.nan), np.zeros(3), np.full(4, np.nan), np.zeros(3), np.nan
    )
    cmd = fresh.step(bad)
    assert cmd.fallback == "hover_hold"
    _assert_within_limits(cmd, vehicle)


def test_infeasible_target_produces_named_fallback(vehicle):
    # Too little propellant left for any landing: the planner says infeasible.
    controller = Controller(vehicle)
    controller.set_target(ILS_COM_W)
    cmd = controller.step(make_state(mass_kg=vehicle.dry_mass_kg + 2.0))
    assert cmd.fallback == "vertical_descent" and "infeasible" in cmd.reason
    _assert_within_limits(cmd, vehicle)


def test_out_of_reach_target_flies_min_error_plan(planner, vehicle):
    planner.reset_warm_start()
    controller = Controller(planner=planner)
    controller.set_target(ILS_COM_W + np.array([3000.0, 0.0, 0.0]))
    cmd = controller.step(make_state())
    assert cmd.fallback == "min_error"
    assert controller.plan.status == "min_error"
    _assert_within_limits(cmd, vehicle)


def test_cutoff_on_touchdown_is_latched(planner):
    controller = _controller_with_plan(planner)
    cmd = controller.step(make_state(t_s=0.1), touchdown=True)
    assert cmd.mode == "cutoff" and cmd.thrust_N == 0.0
    cmd = controller.step(make_state(t_s=0.2), touchdown=False)
    assert cmd.mode == "cutoff" and cmd.thrust_N == 0.0


def test_step_never_raises(planner, vehicle):
    controller = _controller_with_plan(planner)
    bad = NavState(1.0, np.zeros(2), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), 900.0)
    cmd = controller.step(bad)  # wrong shape: handled, not raised
    assert cmd.fallback is not None
    _assert_within_limits(cmd, vehicle)


def test_the_float_control_law_gives_nan_not_an_error_on_zero_vectors():
    """The attitude loop on floats keeps numpy's answer to a zero quaternion or a zero
    direction (NaN), and a controller fed one still commands without raising (NaN
    thrust, as with numpy: the engine model takes it for off)."""
    att = AttitudeController(VehicleParams())
    q0, up = np.zeros(4), np.array([0.0, 0.0, 1.0])
    assert np.isnan(quat_to_matrix(q0)).all()
    assert np.isnan(tilt_error_B([1.0, 0.0, 0.0, 0.0], np.zeros(3))).all()
    assert np.isnan(att.torque_B(q0, np.zeros(3), up)[:2]).all()  # yaw: rate damping only
    ctl = Controller(VehicleParams())
    ctl.set_target(ILS_COM_W)
    nav = make_state()
    cmd = ctl.step(NavState(nav.t_s, nav.r_W, nav.v_W, q0, nav.omega_B, nav.mass_kg))
    assert math.isnan(cmd.thrust_N) and np.isfinite(cmd.thrust_dir_W).all()
