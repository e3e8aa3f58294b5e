"""Divert planner: constraints, propellant against the convex reference, open loop,
out-of-envelope targets, reachability."""

import numpy as np
import pytest

from guidance.divert import constraint_violations, integrate_plan, plan_is_valid
from tests.guidance.conftest import ILS_COM_W, make_state

# 0 to 150 m cross-range, up to 150 m up- or downrange of the ILS.
DIVERTS_M = [(dx, dy) for dx in (-150.0, 0.0, 150.0) for dy in (0.0, 75.0, 150.0)]


def _mid_approach_state(planner):
    """The state 12 s into the nominal plan to the ILS."""
    planner.reset_warm_start()
    plan = planner.solve(make_state(), ILS_COM_W)
    k = int(np.searchsorted(plan.t_s, 12.0))
    return make_state(plan.r_W[k], plan.v_W[k], plan.mass_kg[k], t_s=plan.t_s[k])


def check_against_reference(planner, reference, vehicle, state, target_W):
    planner.reset_warm_start()
    plan = planner.solve(state, target_W)
    assert plan.status == "optimal", plan.message
    viol = constraint_violations(plan, vehicle)
    viol.pop("glide_slope_rel")
    assert max(viol.values()) <= 1e-6, viol
    ref = reference.solve(state.r_W, state.v_W, state.mass_kg, target_W, plan.tf_s)
    assert ref["status"] == "optimal"
    assert abs(plan.propellant_kg / ref["propellant_kg"] - 1.0) <= 0.005
    return plan


@pytest.mark.parametrize("divert_m", DIVERTS_M)
def test_diverts_from_start_meet_constraints_and_reference(planner, reference, vehicle, divert_m):
    target_W = ILS_COM_W + np.array([divert_m[0], divert_m[1], 0.0])
    check_against_reference(planner, reference, vehicle, make_state(), target_W)


@pytest.mark.parametrize("divert_m", [(0.0, 0.0), (60.0, 100.0), (-100.0, -50.0), (120.0, 0.0)])
def test_diverts_from_mid_approach_meet_constraints_and_reference(
    planner, reference, vehicle, divert_m
):
    state = _mid_approach_state(planner)
    target_W = ILS_COM_W + np.array([divert_m[0], divert_m[1], 0.0])
    check_against_reference(planner, reference, vehicle, state, target_W)


@pytest.mark.parametrize("divert_m", [(0.0, 0.0), (150.0, 150.0), (-150.0, 0.0)])
def test_open_loop_integration_reaches_gate(planner, vehicle, divert_m):
    planner.reset_warm_start()
    target_W = ILS_COM_W + np.array([divert_m[0], divert_m[1], 0.0])
    plan = planner.solve(make_state(), target_W)
    r_W, v_W, _ = integrate_plan(plan, vehicle, substeps=50)
    gate_W = target_W + np.array([0.0, 0.0, vehicle.h_term_m])
    assert np.linalg.norm(r_W - gate_W) <= 0.5
    assert np.linalg.norm(v_W - np.array([0.0, 0.0, -vehicle.v_td_mps])) <= 0.1


def test_warm_start_gives_same_optimum(planner):
    planner.reset_warm_start()
    state = make_state()
    cold = planner.solve(state, ILS_COM_W)
    warm = planner.solve(state, ILS_COM_W)
    assert warm.status == "optimal"
    assert warm.propellant_kg == pytest.approx(cold.propellant_kg, rel=1e-5)


def test_far_target_is_min_error_or_infeasible_never_optimal(planner, vehicle):
    planner.reset_warm_start()
    target_W = ILS_COM_W + np.array([3000.0, 0.0, 0.0])
    plan = planner.solve(make_state(), target_W)
    assert plan.status in ("min_error", "infeasible")
    if plan.status == "min_error":
        assert plan_is_valid(plan, vehicle)
        assert plan.landing_error_m > 100.0
        landing = plan.r_W[-1, 0:2]
        assert np.linalg.norm(landing - target_W[0:2]) == pytest.approx(plan.landing_error_m)


def test_min_error_lands_nearer_than_a_reachable_point(planner, vehicle):
    """G-FOLD step 1 lands no farther from the target than a point known to be reachable."""
    planner.reset_warm_start()
    target_W = ILS_COM_W + np.array([3000.0, 0.0, 0.0])
    plan = planner.solve(make_state(), target_W)
    assert plan.status == "min_error"
    reachable_W = ILS_COM_W + np.array([1500.0, 0.0, 0.0])
    assert planner.reachable(make_state(), reachable_W)[0]
    assert plan.landing_error_m <= np.linalg.norm(target_W - reachable_W) + 1e-3
    landing_W = np.array([plan.r_W[-1, 0], plan.r_W[-1, 1], target_W[2]])
    feasible, propellant_kg = planner.reachable(make_state(), landing_W)
    assert feasible  # step 2 plans to a reachable point
    assert plan.propellant_kg == pytest.approx(propellant_kg, rel=5e-3)


def test_not_enough_propellant_is_infeasible(planner):
    planner.reset_warm_start()
    plan = planner.solve(make_state(mass_kg=705.0), ILS_COM_W)
    assert plan.status == "infeasible"
    assert not plan.ok


def test_nonfinite_state_fails_cleanly(planner):
    plan = planner.solve(make_state(r_W=(np.nan, 0.0, 400.0)), ILS_COM_W)
    assert plan.status == "failed"


def test_reachable_method_and_callable(planner):
    state = make_state()
    feasible, propellant_kg = planner.reachable(state, ILS_COM_W)
    assert feasible and 10.0 < propellant_kg < 60.0
    fn = planner.reachability_fn(state)
    far = fn(ILS_COM_W + np.array([3000.0, 0.0, 0.0]))
    assert far == (False, float("inf"))
    near = fn(ILS_COM_W + np.array([50.0, 50.0, 0.0]))
    assert near[0] and np.isfinite(near[1])
