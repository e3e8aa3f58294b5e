"""Commands the vehicle cannot fly end in a named outcome within seconds (issue 19).

A thrust fault the planner does not know of makes every plan unflyable: the re-plans
turn infeasible or slow, and without bounds a run spent 441 s of wall time on 291 of
them. Re-planning stops after `Controller.max_infeasible_replans` infeasible re-plans in
a row or `Controller.replan_budget_s` of solver wall time, and each solve has its own
budget (`PlannerConfig.max_solve_s`).

The tests check behaviour, not wall time (the machine may be loaded): how many IPOPT
runs a solve made, how many re-plans a run made, and why re-planning stopped.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from guidance.controller import Controller
from guidance.divert import DivertPlanner, PlannerConfig
from tests.guidance.conftest import ILS_COM_W, make_state

ROOT = Path(__file__).resolve().parents[2]
NAMED_OUTCOMES = {
    "tipped_over", "hard_landing", "lateral_speed", "hazard_under_footprint",
    "slope_exceeded", "missed_site", "fuel_exhausted", "guidance_failed", "no_safe_site",
    "timeout", "unknown_terrain",
}  # fmt: skip
# Re-plans a faulted run may make: re-planning stops after 5 infeasible re-plans in a row
# or 8 s of solver wall time, whichever comes first (unbounded, a run made 291). The
# solver-time budget makes the count depend on the machine's speed (17 to 41 seen,
# loaded and idle), so the bound sits between those and the unbounded case.
MAX_REPLANS = 100


def _controller(planner, **kw) -> Controller:
    planner.reset_warm_start()
    controller = Controller(planner=planner, **kw)
    controller.set_target(ILS_COM_W)
    assert controller.step(make_state()).fallback is None  # a first, good plan
    return controller


def _step_at(controller, t_s):
    plan = controller.plan
    k = int(np.searchsorted(plan.t_s, t_s))
    return controller.step(make_state(r_W=plan.r_W[k], v_W=plan.v_W[k], t_s=t_s))


def test_re_planning_stops_after_infeasible_re_plans_in_a_row_until_a_new_target(planner):
    controller = _controller(planner, max_infeasible_replans=3)
    controller._force_failure = True
    period = controller.replan_period_s
    for i in range(1, 4):
        cmd = _step_at(controller, i * period)
    assert cmd.fallback == "last_plan" and "stopped after 3 infeasible" in cmd.reason
    controller._force_failure = False
    replans = controller.replans
    cmd = _step_at(controller, 4 * period)  # due, but re-planning has stopped
    assert controller.replans == replans and "stopped" in cmd.reason
    controller.set_target(ILS_COM_W + np.array([5.0, 0.0, 0.0]))  # a new problem
    cmd = _step_at(controller, 5 * period)
    assert controller.replans == replans + 1 and cmd.fallback is None


def test_re_planning_stops_once_its_wall_time_budget_is_spent(planner):
    controller = _controller(planner, replan_budget_s=0.0)
    assert "solver wall time" in controller.fallbacks[-1][2]
    replans = controller.replans
    cmd = _step_at(controller, 5 * controller.replan_period_s)
    assert controller.replans == replans  # no more solves
    assert cmd.fallback == "last_plan" and "budget" in cmd.reason
    controller.set_target(ILS_COM_W + np.array([5.0, 0.0, 0.0]))  # not a new budget
    _step_at(controller, 6 * controller.replan_period_s)
    assert controller.replans == replans


def test_a_solve_stops_when_its_wall_time_budget_is_spent(vehicle):
    planner = DivertPlanner(vehicle, PlannerConfig(max_solve_s=0.0))
    plan = planner.solve(make_state(), ILS_COM_W)
    assert plan.status == "infeasible" and "solve time budget" in plan.message
    assert planner.ipopt_runs == 0  # no IPOPT run starts once the budget is spent


@pytest.mark.parametrize("thrust_scale", [2.0, 1e-9], ids=["most", "least"])
def test_thrust_scale_at_its_limits_ends_in_a_named_outcome_with_bounded_re_planning(
    tmp_path, thrust_scale
):
    """The issue's command at both ends of faults.thrust_scale's range (0, 2], with a
    smaller camera and no recording: most thrust climbs to the time limit, least falls.
    Re-planning stops (by count or by its solver-time budget, whichever comes first on
    this machine) and the run makes a bounded number of re-plans."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sim.cli", "run", "scenarios/hazardous.yaml",
           "--set", "hda.latency_s=1", "--set", f"faults.thrust_scale={thrust_scale}",
           "--set", "camera.width_px=512", "--set", "camera.height_px=384",
           "--set", "sim.record=false", "--out", str(out)]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    modes = set(summary["failure_modes"])
    assert modes and modes <= NAMED_OUTCOMES, modes
    assert proc.stdout.startswith("FAILED (")
    guidance = summary["guidance"]
    assert guidance["replans"] <= MAX_REPLANS, guidance
    reasons = [f["reason"] for f in guidance["fallbacks"]]
    assert any(r.startswith("re-planning stopped") for r in reasons), reasons
