"""The HDA's reachability check (`DivertPlanner.reachable`): the warm-started check gives
the cold solve's answers (feasibility, and propellant within 1e-6 relative) for fewer
IPOPT iterations, counted (never timed), and leaves the re-planning memory alone."""

import numpy as np
import pytest

from guidance.bench import REACH_SITES_M
from guidance.bench import plan_state_at as _along
from guidance.divert import DivertPlanner, PlannerConfig
from tests.guidance.conftest import ILS_COM_W, make_state

# nominal.yaml's approach: 400 m up, 400 m before the ILS, (7, 4, -7) m/s, full tanks.
START_V_W = (7.0, 4.0, -7.0)
NEAR_SITES_M = REACH_SITES_M[:12]  # the bench's, up to 150 m from the ILS
# Low on the approach (t = 30 s, 26 m up, 8 m from the ILS): the near sites the cold
# solve settles in under 100 iterations, then two it finds out of reach in about 200
# (others there take it up to 1300 iterations, seconds, through the final-time search).
LATE_SITES_M = ((0.0, 0.0), (20.0, 0.0), (0.0, -30.0), (50.0, 50.0), (75.5, 5.6))
FAR_SITES_M = ((150.0, 0.0), (0.0, 400.0))


def _sites(offsets_m):
    return [ILS_COM_W + np.array([dx, dy, 0.0]) for dx, dy in offsets_m]


def _fly(planner, vehicle, check_times_s):
    """Re-plan to the ILS every 0.5 s along the approach (states perturbed as the bench
    does); yield (state 0.2 s after the re-plan, the planner's memory then) at the
    times asked for, as the HDA sees them between two re-plans."""
    rng = np.random.default_rng(0)
    planner.reset_warm_start()
    plan = planner.solve(make_state(v_W=START_V_W, mass_kg=vehicle.wet_mass_kg), ILS_COM_W)
    out = {}
    for t_s in np.arange(0.5, max(check_times_s) + 0.01, 0.5):
        r, v, m = _along(plan, t_s)
        state = make_state(r + rng.normal(0, 0.3, 3), v + rng.normal(0, 0.05, 3), m, t_s)
        plan = planner.solve(state, ILS_COM_W)
        assert plan.status == "optimal", plan.message
        if any(abs(t_s - c) < 1e-9 for c in check_times_s):
            out[float(t_s)] = (make_state(*_along(plan, t_s + 0.2), t_s + 0.2), planner._last)
    return out


@pytest.fixture(scope="module")
def approach(vehicle):
    planner = DivertPlanner(vehicle)
    # 5 s: the end of nominal.yaml's imaging window; then mid-approach and low down.
    return planner, _fly(planner, vehicle, (5.0, 15.0, 30.0))


def _compare(planner, state, memory, sites):
    """(cold answers, warm answers, cold iterations, warm iterations) over the sites,
    checked one after another from the same state as the HDA does."""
    planner._last = memory
    planner._reach_memory = None
    cold, warm, cold_it, warm_it = [], [], 0, 0
    for site_W in sites:
        cold.append(planner.reachable(state, site_W, warm_start=False))
        cold_it += planner.iterations
        assert planner._last is memory
    for site_W in sites:
        warm.append(planner.reachable(state, site_W))
        warm_it += planner.iterations
        assert planner._last is memory  # the re-planning memory is left alone
    return cold, warm, cold_it, warm_it


def _assert_same_answers(cold, warm):
    for (cf, ckg), (wf, wkg) in zip(cold, warm, strict=True):
        assert cf == wf
        if cf:
            assert wkg == pytest.approx(ckg, rel=1e-6)
        else:
            assert ckg == wkg == float("inf")


@pytest.mark.parametrize("t_s", [5.0, 15.0, 30.0])
def test_warm_checks_give_the_cold_answers_for_fewer_iterations(approach, t_s):
    planner, states = approach
    state, memory = states[t_s]
    sites = _sites(LATE_SITES_M + FAR_SITES_M if t_s == 30.0 else NEAR_SITES_M)
    cold, warm, cold_it, warm_it = _compare(planner, state, memory, sites)
    _assert_same_answers(cold, warm)
    if t_s == 30.0:
        assert [f for f, _ in cold[-len(FAR_SITES_M) :]] == [False] * len(FAR_SITES_M)
        assert warm_it < cold_it
    else:
        assert all(f for f, _ in cold)
        # Measured: 5 s: 626 cold, 204 warm over the 12 sites; 15 s: 611, 264.
        assert warm_it < 0.6 * cold_it


def test_failed_warm_checks_fall_back_to_the_cold_answer(approach, vehicle):
    """With the warm solve stopped after 2 iterations every check falls back to the
    cold solve: the same answers, the cold work plus the 2 iterations."""
    planner, states = approach
    state, memory = states[5.0]
    capped = DivertPlanner(vehicle, PlannerConfig(reach_max_iter=2))
    capped._last = memory
    for site_W in _sites(NEAR_SITES_M[:4]):
        cold = planner.reachable(state, site_W, warm_start=False)
        cold_it, cold_runs = planner.iterations, planner.ipopt_runs
        assert capped.reachable(state, site_W) == cold
        assert capped.ipopt_runs == cold_runs + 1
        assert capped.iterations == cold_it + 2
        assert capped._last is memory


def test_checks_leave_the_next_re_plan_unchanged(approach, vehicle):
    planner, states = approach
    state, memory = states[5.0]
    later = make_state(state.r_W, state.v_W, state.mass_kg, state.t_s + 0.3)
    planner._last = memory
    undisturbed = planner.solve(later, ILS_COM_W)
    planner._last = memory
    for site_W in _sites(NEAR_SITES_M[:4]):
        planner.reachable(state, site_W)
    assert planner._last is memory
    after = planner.solve(later, ILS_COM_W)
    np.testing.assert_array_equal(after.thrust_W, undisturbed.thrust_W)
    assert after.propellant_kg == undisturbed.propellant_kg


def test_without_a_plan_the_first_check_is_cold_and_the_next_start_from_it(approach):
    planner, states = approach
    state, _ = states[5.0]
    planner._last = None
    planner._reach_memory = None
    first, second = _sites(NEAR_SITES_M[1:3])
    cold_first = planner.reachable(state, first, warm_start=False)
    cold_runs = planner.ipopt_runs
    cold_second = planner.reachable(state, second, warm_start=False)
    assert planner.reachable(state, first) == cold_first
    assert planner.ipopt_runs == cold_runs  # nothing to start from: the cold solve only
    warm_second = planner.reachable(state, second)
    assert planner.ipopt_runs == 1  # from the first site's solution
    assert warm_second[0] and warm_second[1] == pytest.approx(cold_second[1], rel=1e-6)
    assert planner._last is None
