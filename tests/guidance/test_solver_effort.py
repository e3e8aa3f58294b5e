"""How much work the divert planner does, counted in IPOPT runs and iterations (never in
wall time, which moves with the machine's load): warm re-plans, the shifted warm start,
the first stage's iteration cap and the final-time search on the Mars case of Acikmese
and Ploen (2007)."""

from dataclasses import replace

import numpy as np
import pytest

from guidance.bench import plan_state_at as _along
from guidance.divert import DivertPlanner, PlannerConfig, _rk4, plan_is_valid
from guidance.vehicle import VehicleParams
from tests.guidance.conftest import ILS_COM_W, make_state

# Measured on the bench's 159 re-plans: 3 to 10 iterations, mean 4.8 (15 before the
# warm solver started at mu = 1e-8 from a shifted, impulse-preserving guess).
MAX_WARM_ITERATIONS = 12


def test_warm_re_plans_take_one_ipopt_run_of_few_iterations_to_the_cold_optimum(planner):
    rng = np.random.default_rng(0)
    target_W = ILS_COM_W + np.array([100.0, 50.0, 0.0])
    planner.reset_warm_start()
    nominal = planner.solve(make_state(), target_W)
    assert nominal.status == "optimal"
    for t_s in np.arange(0.5, 8.01, 0.5):
        r, v, m = _along(nominal, t_s)
        state = make_state(r + rng.normal(0, 0.3, 3), v + rng.normal(0, 0.05, 3), m, t_s)
        plan = planner.solve(state, target_W)
        assert plan.status == "optimal", plan.message
        assert planner.ipopt_runs == 1, plan.message  # no cold retry
        assert planner.iterations <= MAX_WARM_ITERATIONS
    saved = planner._last
    cold = planner.solve(state, target_W, warm_start=False)
    planner._last = saved
    assert plan.propellant_kg == pytest.approx(cold.propellant_kg, rel=1e-5)


def test_shifted_guess_nearly_fits_the_dynamics(planner, vehicle):
    """Each new interval takes the old thrust's average over it: the guess's velocity
    defects stay below 0.05 m/s (picking the old interval's thrust: up to 0.7 m/s)."""
    target_W = ILS_COM_W + np.array([100.0, 50.0, 0.0])
    planner.reset_warm_start()
    nominal = planner.solve(make_state(), target_W)
    g_W = np.array([0.0, 0.0, -vehicle.gravity_mps2])

    def f(x, u):  # the planner's dynamics: mass flow follows Gamma
        return np.concatenate([x[3:6], u[0:3] / x[6] + g_W, [-u[3] / vehicle.exhaust_speed_mps]])

    for t_s in (0.5, 2.0, 5.0):
        r, v, m = _along(nominal, t_s)
        w, lam_x, lam_g = planner._shifted_guess(np.concatenate([r, v, [m]]), t_s)
        assert lam_x.shape == planner._last["lam_x"].shape
        assert lam_g.shape == planner._last["lam_g"].shape
        X, U, tf_s = planner._unpack(w)
        assert tf_s == pytest.approx(nominal.tf_s - t_s)
        dt = tf_s / planner.n_nodes
        ends = np.array([_rk4(f, X[k], U[k], dt) for k in range(planner.n_nodes)])
        assert np.max(np.abs(ends[:, 3:6] - X[1:, 3:6])) < 0.05
        assert np.all(U[:, 3] >= np.linalg.norm(U[:, 0:3], axis=1))  # |T| <= Gamma


def test_first_stage_cap_is_an_iteration_count_and_the_tf_search_takes_over(vehicle):
    """With the first stage capped at 5 iterations every cold solve goes through the
    final-time search, and finds the same optimum as the default planner."""
    capped = DivertPlanner(vehicle, PlannerConfig(first_stage_max_iter=5))
    default = DivertPlanner(vehicle)
    for divert_m in ((0.0, 0.0), (150.0, 75.0)):
        target_W = ILS_COM_W + np.array([divert_m[0], divert_m[1], 0.0])
        plan = capped.solve(make_state(), target_W, warm_start=False)
        assert plan.status == "optimal" and "tf search" in plan.message, plan.message
        assert plan_is_valid(plan, vehicle)
        assert capped.ipopt_runs == 4  # capped first stage, fixed tf, free tf, exact
        ref = default.solve(make_state(), target_W, warm_start=False)
        assert "tf search" not in ref.message
        assert plan.propellant_kg == pytest.approx(ref.propellant_kg, rel=1e-6)
        assert plan.tf_s == pytest.approx(ref.tf_s, rel=1e-4)


@pytest.fixture(scope="module")
def mars():
    from guidance.bench import MARS_CONFIG, MARS_VEHICLE, mars_start_state

    return DivertPlanner(MARS_VEHICLE, MARS_CONFIG), mars_start_state()


def test_mars_case_converges_through_the_tf_search_in_bounded_iterations(mars):
    """Acikmese & Ploen (2007), free tf in [60, 100] s, N = 75: the straight-line guess
    does not suit it (300 iterations without converging, then the wall cap under load);
    the first stage stops at its cap and the search converges, the same way each time."""
    from guidance.bench import MARS_TARGET_W, MARS_VEHICLE

    planner, start = mars
    counts = []
    for _ in range(2):
        planner.reset_warm_start()
        plan = planner.solve(start, MARS_TARGET_W, allow_min_error=False)
        assert plan.status == "optimal", plan.message
        assert "tf search" in plan.message
        counts.append((planner.ipopt_runs, planner.iterations, plan.tf_s))
    assert counts[0] == counts[1]  # deterministic: iteration caps, not the wall clock
    runs, iterations, tf_s = counts[0]
    assert runs <= 2 + planner.config.tf_search_tries + 1
    assert iterations <= planner.config.first_stage_max_iter + 150  # measured 163 in all
    assert 70.0 < tf_s < 90.0  # the reference's search: 78.7 s
    assert plan_is_valid(plan, MARS_VEHICLE)
    assert 340.0 < plan.propellant_kg < MARS_VEHICLE.propellant_kg


def test_mars_case_propellant_matches_the_convex_reference(mars):
    pytest.importorskip("cvxpy", reason="pip install -e '.[test]'")
    from guidance.bench import MARS_CONFIG, MARS_TARGET_W, MARS_VEHICLE
    from guidance.reference import ConvexReference

    planner, start = mars
    planner.reset_warm_start()
    plan = planner.solve(start, MARS_TARGET_W)
    reference = ConvexReference(MARS_VEHICLE, MARS_CONFIG.n_nodes)
    ref = reference.solve(start.r_W, start.v_W, start.mass_kg, MARS_TARGET_W, plan.tf_s)
    assert ref["status"] == "optimal"
    assert abs(plan.propellant_kg / ref["propellant_kg"] - 1.0) <= 0.005


# Two states half a second apart from a nominal.yaml flight (the closed loop near t = 27 s;
# the planning vehicle: 85 % of the thrust, so the minimum throttle is 0.3 / 0.85, and a
# 25 deg tilt limit). The plan from the first coasts at minimum throttle, then burns at
# full thrust; a deviation of 0.13 m/s at the second moves the optimum to full-min-full
# thrust, 1.3 s longer.
_JUMP_STATES = (
    (26.64, (-88.30692405361027, 39.25818006551566, 185.96785500799317),
     (16.76491720701244, -2.5979005301139892, -12.004640022053866), 987.1237182867626),
    (27.14, (-79.96325047755455, 37.929280845285994, 179.9291317721168),
     (16.594903505151134, -2.7129638926312043, -12.149782389116748), 986.914097053682),
)  # fmt: skip
_JUMP_TARGET_W = np.array([75.47941086764166, 5.612046220227214, 1.3104318555327723])


def _jump_planner(**config) -> DivertPlanner:
    v = VehicleParams()
    v = replace(
        v, thrust_max_N=0.85 * v.thrust_max_N, throttle_min=v.throttle_min / 0.85, max_tilt_deg=25.0
    )
    planner = DivertPlanner(v, PlannerConfig(**config))
    t, r, vel, m = _JUMP_STATES[0]
    assert planner.solve(make_state(np.array(r), np.array(vel), m, t), _JUMP_TARGET_W).ok
    return planner


def test_a_warm_re_plan_whose_optimum_moves_is_capped_and_solved_again_at_a_higher_barrier():
    """Uncapped, the warm solve crawls to the new optimum at mu = 1e-8 (86 iterations);
    capped at `warm_max_iter` it is solved again from the same start at mu = 1e-4 (20
    more), to the cold solve's plan."""
    t, r, vel, m = _JUMP_STATES[1]
    state = make_state(np.array(r), np.array(vel), m, t)
    uncapped = _jump_planner(warm_max_iter=300)
    slow = uncapped.solve(state, _JUMP_TARGET_W)
    assert slow.status == "optimal" and uncapped.ipopt_runs == 1
    assert uncapped.iterations > 50  # the case does exercise the cap

    planner = _jump_planner()
    cap = planner.config.warm_max_iter
    plan = planner.solve(state, _JUMP_TARGET_W)
    assert plan.status == "optimal", plan.message
    assert planner.ipopt_runs == 2  # the capped warm run, then the higher barrier's
    assert cap < planner.iterations <= cap + planner.config.reach_max_iter
    assert planner.iterations < uncapped.iterations
    print(f"warm re-plan: {uncapped.iterations} iterations uncapped, {planner.iterations} capped")
    cold = planner.solve(state, _JUMP_TARGET_W, warm_start=False)
    assert plan.propellant_kg == pytest.approx(cold.propellant_kg, abs=1e-6)
    assert plan.tf_s == pytest.approx(cold.tf_s, abs=1e-3)
    assert plan.propellant_kg == pytest.approx(slow.propellant_kg, abs=1e-6)
