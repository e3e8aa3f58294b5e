"""Guidance benchmark: solve times and propellant against the convex reference.

For the default lander on the 400 m / 400 m approach, to the ILS and a few diverts:
cold solves (no warm start), warm re-plans from perturbed states along the plan (as
the loop's 1 Hz re-planning sees them, `REPLAN_PERIOD_S`), and the propellant against
the cvxpy/Clarabel LCvx reference on the same grid at the planner's final time. The
reference is timed on the same re-plan states (every REFERENCE_EVERY-th), so the two
solve times stand side by side.

The HDA's reachability check (`DivertPlanner.reachable`) per site, cold against warm
(from the current plan or the previous site's solution), on sites up to 150 m from the
ILS checked from states of nominal.yaml's approach (`bench_reachability`).

Then a published case far from the lander's own: the Mars powered descent of Acikmese
and Ploen (2007), free final time, N = 75, tf in 60 to 100 s, solved cold, with the
reference's golden-section search over tf beside it.
"""

from __future__ import annotations

import math
import time

import numpy as np

from guidance.divert import DivertPlanner, PlannerConfig
from guidance.types import NavState
from guidance.vehicle import VehicleParams

START_R_W = np.array([-400.0, 0.0, 400.0])
START_V_W = np.array([7.0, 0.0, -7.0])
# Touchdown points of the centre of mass (1.3 m above the pads): the ILS and diverts.
BENCH_TARGETS_W = (
    (0.0, 0.0, 1.3),
    (100.0, 50.0, 1.3),
    (-100.0, -80.0, 1.3),
    (0.0, 150.0, 1.3),
)


# The loop's re-plan period (the scenarios' default `guidance.replan_hz`, 1 Hz): the warm
# re-plans are this far apart, so each starts from the plan of a period before.
REPLAN_PERIOD_S = 1.0

# Every how many warm re-plans the convex reference solves the same state (it is slower).
REFERENCE_EVERY = 4

# Acikmese & Ploen (2007), section V: 1905 kg wet, 1505 kg dry, Isp 225 s, six 3100 N
# engines canted 27 deg, throttle 0.3 to 0.8, Mars gravity; from 2 km downrange and 1.5
# km up, flying away from the target at 100 m/s and descending at 75 m/s, to rest at the
# target. Glide slope 4 deg above the horizon; no pointing limit (a 90 deg tilt cone);
# the speed limit above the initial speed. N = 75 intervals, tf free in [60, 100] s.
_MARS_ENGINES_N = 6 * 3100.0 * math.cos(math.radians(27.0))
MARS_VEHICLE = VehicleParams(
    dry_mass_kg=1505.0,
    propellant_kg=400.0,
    thrust_max_N=0.8 * _MARS_ENGINES_N,
    throttle_min=0.3 / 0.8,
    isp_s=225.0,
    gravity_mps2=3.7114,
    max_tilt_deg=90.0,
    glide_slope_deg=4.0,
    max_speed_mps=150.0,
    h_term_m=0.0,
    v_td_mps=0.0,
)
MARS_CONFIG = PlannerConfig(n_nodes=75, tf_min_s=60.0, tf_max_s=100.0)
MARS_START_R_W = np.array([2000.0, 0.0, 1500.0])
MARS_START_V_W = np.array([100.0, 0.0, -75.0])
MARS_TARGET_W = np.zeros(3)


def mars_start_state() -> NavState:
    """The Mars case's initial state (Acikmese & Ploen 2007)."""
    return NavState(
        0.0,
        MARS_START_R_W,
        MARS_START_V_W,
        np.array([1.0, 0, 0, 0]),
        np.zeros(3),
        MARS_VEHICLE.wet_mass_kg,
    )


def bench_mars(repeats: int = 3, reference: bool = True) -> dict:
    """Cold solves of the Mars case (no warm start) and the reference's tf search.

    Returns:
        dict with status, tf_s, propellant_kg, iterations, ipopt_runs, message,
        solve_median_ms, solve_max_ms, max_solve_s, first_stage_max_iter and, with
        reference, reference_tf_s, reference_kg, reference_s.
    """
    planner = DivertPlanner(MARS_VEHICLE, MARS_CONFIG)
    start = mars_start_state()
    times_ms = []
    for _ in range(repeats):
        planner.reset_warm_start()
        plan = planner.solve(start, MARS_TARGET_W)
        times_ms.append(plan.solve_s * 1e3)
    out = {
        "status": plan.status,
        "tf_s": plan.tf_s,
        "propellant_kg": plan.propellant_kg,
        "iterations": planner.iterations,
        "ipopt_runs": planner.ipopt_runs,
        "message": plan.message,
        "solve_median_ms": float(np.median(times_ms)),
        "solve_max_ms": float(np.max(times_ms)),
        "max_solve_s": MARS_CONFIG.max_solve_s,
        "first_stage_max_iter": MARS_CONFIG.first_stage_max_iter,
    }
    if reference:
        from guidance.reference import ConvexReference

        ref = ConvexReference(MARS_VEHICLE, MARS_CONFIG.n_nodes)
        t0 = time.perf_counter()
        r = ref.solve_free_tf(
            start.r_W, start.v_W, start.mass_kg, MARS_TARGET_W, 60.0, 100.0, tol_s=0.1
        )
        out.update(
            reference_tf_s=r["tf_s"],
            reference_kg=r["propellant_kg"],
            reference_s=time.perf_counter() - t0,
        )
    return out


# The reachability sites: offsets from the ILS [m], up to 150 m, then two 400 m away
# (reachable this high up); checked from nominal.yaml's approach ((7, 4, -7) m/s) at
# the end of its imaging window (5 s) and mid-approach (15 s).
REACH_SITES_M = (
    (0.0, 0.0),
    (20.0, 0.0),
    (0.0, -30.0),
    (50.0, 50.0),
    (-80.0, 40.0),
    (75.5, 5.6),
    (100.0, -100.0),
    (150.0, 0.0),
    (0.0, 150.0),
    (-150.0, 0.0),
    (-100.0, -110.0),
    (111.3, 19.5),
    (400.0, 0.0),
    (0.0, 400.0),
)
REACH_START_V_W = np.array([7.0, 4.0, -7.0])
REACH_TIMES_S = (5.0, 15.0)


def _reach_states(planner: DivertPlanner, vehicle: VehicleParams) -> list:
    """(state, planner memory) 0.2 s after the re-plans at REACH_TIMES_S, re-planning to
    the ILS every REPLAN_PERIOD_S from perturbed states (the HDA checks between two
    re-plans)."""
    rng = np.random.default_rng(0)
    ils_W = np.array(BENCH_TARGETS_W[0])
    start = _start_state(vehicle)
    planner.reset_warm_start()
    plan = planner.solve(
        NavState(0.0, START_R_W, REACH_START_V_W, start.q_WB, start.omega_B, start.mass_kg),
        ils_W,
    )
    out = []
    for t_s in np.arange(REPLAN_PERIOD_S, max(REACH_TIMES_S) + 0.01, REPLAN_PERIOD_S):
        plan = planner.solve(_perturbed(plan, t_s, start, rng), ils_W)
        if any(abs(t_s - c) < 1e-9 for c in REACH_TIMES_S):
            r, v, m = plan_state_at(plan, t_s + 0.2)
            check = NavState(float(t_s) + 0.2, r, v, start.q_WB, start.omega_B, m)
            out.append((check, planner._last))
    return out


def plan_state_at(plan, t_s: float):
    """(r_W, v_W, mass_kg) of a plan at time t_s, interpolated between its nodes."""
    r = np.array([np.interp(t_s, plan.t_s, plan.r_W[:, j]) for j in range(3)])
    v = np.array([np.interp(t_s, plan.t_s, plan.v_W[:, j]) for j in range(3)])
    return r, v, float(np.interp(t_s, plan.t_s, plan.mass_kg))


def bench_reachability(
    repeats: int = 3, vehicle: VehicleParams | None = None, planner: DivertPlanner | None = None
) -> dict:
    """The reachability check per site, cold and warm, alternating, `repeats` passes.

    Returns:
        dict with sites, states, cold/warm median_ms and iterations_mean per site,
        warm_fallbacks (checks the cold solve answered), feasible, mismatches
        (feasibility differs) and max_rel_diff (propellant, warm against cold).
    """
    vehicle = vehicle or VehicleParams()
    planner = planner or DivertPlanner(vehicle)
    ils_W = np.array(BENCH_TARGETS_W[0])
    sites = [ils_W + np.array([dx, dy, 0.0]) for dx, dy in REACH_SITES_M]
    states = _reach_states(planner, vehicle)
    ms = {False: [], True: []}
    iters = {False: [], True: []}
    answers = {}
    fallbacks = 0
    for _ in range(repeats):
        for warm in (False, True):
            for i, (state, memory) in enumerate(states):
                planner._last = memory
                planner._reach_memory = None
                for j, site_W in enumerate(sites):
                    t0 = time.perf_counter()
                    answers[warm, i, j] = planner.reachable(state, site_W, warm_start=warm)
                    ms[warm].append((time.perf_counter() - t0) * 1e3)
                    iters[warm].append(planner.iterations)
                    fallbacks += warm and planner.ipopt_runs > 1
    feasible = mismatches = 0
    max_rel = 0.0
    for i in range(len(states)):
        for j in range(len(sites)):
            (cf, ckg), (wf, wkg) = answers[False, i, j], answers[True, i, j]
            feasible += cf
            mismatches += cf != wf
            if cf and wf:
                max_rel = max(max_rel, abs(wkg / ckg - 1.0))
    return {
        "sites": len(sites),
        "states": len(states),
        "cold_median_ms": float(np.median(ms[False])),
        "warm_median_ms": float(np.median(ms[True])),
        "cold_iterations_mean": float(np.mean(iters[False])),
        "warm_iterations_mean": float(np.mean(iters[True])),
        "warm_fallbacks": int(fallbacks) // repeats,
        "feasible": feasible,
        "mismatches": mismatches,
        "max_rel_diff": max_rel,
    }


def _perturbed(plan, t_s: float, start: NavState, rng) -> NavState:
    """The plan's state at t_s with navigation-like errors (0.3 m, 0.05 m/s), as a
    re-plan sees it; attitude and rates of ``start``."""
    r, v, m = plan_state_at(plan, t_s)
    r, v = r + rng.normal(0, 0.3, 3), v + rng.normal(0, 0.05, 3)
    return NavState(float(t_s), r, v, start.q_WB, start.omega_B, m)


def _start_state(vehicle: VehicleParams) -> NavState:
    return NavState(
        0.0, START_R_W, START_V_W, np.array([1.0, 0, 0, 0]), np.zeros(3), vehicle.wet_mass_kg
    )


def _warm_replans(planner, reference, nominal, target_W, start, rng, acc) -> int:
    """Re-plans every REPLAN_PERIOD_S along the nominal plan, from perturbed states,
    warm-started, the convex reference on every REFERENCE_EVERY-th; appends to acc = (warm_ms,
    warm_iters, ref_ms, clarabel_ms, warm_ref_diff) and returns the failures."""
    warm_ms, warm_iters, ref_ms, clarabel_ms, warm_ref_diff = acc
    failures = 0
    for i, t_s in enumerate(np.arange(REPLAN_PERIOD_S, 0.6 * nominal.tf_s, REPLAN_PERIOD_S)):
        state = _perturbed(nominal, t_s, start, rng)
        p = planner.solve(state, target_W)
        warm_ms.append(p.solve_s * 1e3)
        warm_iters.append(planner.iterations)
        failures += p.status != "optimal"
        if i % REFERENCE_EVERY == 0 and p.status == "optimal":
            t0 = time.perf_counter()
            rp = reference.solve(state.r_W, state.v_W, state.mass_kg, target_W, p.tf_s)
            ref_ms.append((time.perf_counter() - t0) * 1e3)
            clarabel_ms.append(reference.last_solver_s * 1e3)
            warm_ref_diff.append(100.0 * (p.propellant_kg / rp["propellant_kg"] - 1.0))
    return failures


def bench_guidance(
    repeats: int = 5,
    vehicle: VehicleParams | None = None,
    config: PlannerConfig | None = None,
    seed: int = 0,
    mars: bool = True,
    reach: bool = True,
) -> dict:
    """Measure the divert planner.

    Args:
        repeats: cold solves per target.
        vehicle: vehicle parameters (default VehicleParams()).
        config: planner settings (default PlannerConfig()).
        seed: seed of the state perturbations of the warm re-plans.
        mars: also run the Mars case (`bench_mars`).
        reach: also time the reachability check (`bench_reachability`).

    Returns:
        dict with n_nodes, build_s, cold_median_ms, warm_median_ms, warm_p90_ms,
        warm_failures, warm_iterations_mean/max, reference_median_ms (cvxpy + Clarabel
        on the same re-plan states), reference_solver_median_ms (Clarabel alone),
        warm_worst_rel_diff_pct (re-plan propellant against the reference there),
        per-target rows (tf_s, propellant_kg, reference_kg, rel_diff_pct, status),
        reachability (`bench_reachability`, or None) and mars (`bench_mars`, or None).
    """
    from guidance.reference import ConvexReference  # test/bench extra (cvxpy, clarabel)

    vehicle = vehicle or VehicleParams()
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    planner = DivertPlanner(vehicle, config)
    build_s = time.perf_counter() - t0
    reference = ConvexReference(vehicle, planner.n_nodes)
    start = _start_state(vehicle)
    cold_ms, warm_ms, rows, warm_failures = [], [], [], 0
    warm_iters, ref_ms, clarabel_ms, warm_ref_diff = [], [], [], []
    for target in BENCH_TARGETS_W:
        target_W = np.array(target)
        for _ in range(repeats):
            planner.reset_warm_start()
            plan = planner.solve(start, target_W)
            cold_ms.append(plan.solve_s * 1e3)
        ref = reference.solve(start.r_W, start.v_W, start.mass_kg, target_W, plan.tf_s)
        rows.append(
            {
                "target_W": list(target),
                "status": plan.status,
                "tf_s": plan.tf_s,
                "propellant_kg": plan.propellant_kg,
                "reference_kg": ref["propellant_kg"],
                "rel_diff_pct": 100.0 * (plan.propellant_kg / ref["propellant_kg"] - 1.0),
            }
        )
        acc = (warm_ms, warm_iters, ref_ms, clarabel_ms, warm_ref_diff)
        warm_failures += _warm_replans(planner, reference, plan, target_W, start, rng, acc)
    return {
        "n_nodes": planner.n_nodes,
        "build_s": build_s,
        "cold_median_ms": float(np.median(cold_ms)),
        "cold_max_ms": float(np.max(cold_ms)),
        "warm_median_ms": float(np.median(warm_ms)),
        "warm_p90_ms": float(np.percentile(warm_ms, 90)),
        "warm_replans": len(warm_ms),
        "warm_failures": int(warm_failures),
        "warm_iterations_mean": float(np.mean(warm_iters)),
        "warm_iterations_max": int(np.max(warm_iters)),
        "reference_median_ms": float(np.median(ref_ms)),
        "reference_p90_ms": float(np.percentile(ref_ms, 90)),
        "reference_solver_median_ms": float(np.median(clarabel_ms)),
        "reference_solves": len(ref_ms),
        "warm_worst_rel_diff_pct": float(np.max(np.abs(warm_ref_diff))),
        "targets": rows,
        "reachability": bench_reachability(vehicle=vehicle, planner=planner) if reach else None,
        "mars": bench_mars() if mars else None,
    }


def format_report(d: dict) -> str:
    """Human-readable report of bench_guidance() with the targets checked."""
    ok = lambda flag: "ok" if flag else "MISS"  # noqa: E731
    worst = max(abs(r["rel_diff_pct"]) for r in d["targets"])
    warm_ok = d["warm_median_ms"] <= 10 and d["warm_p90_ms"] <= 15
    lines = [
        f"guidance bench: N = {d['n_nodes']} intervals, solver build {d['build_s'] * 1e3:.0f} ms",
        f"  cold solve   median {d['cold_median_ms']:7.1f} ms (max {d['cold_max_ms']:.1f})"
        f"   target <= 200 ms  {ok(d['cold_median_ms'] <= 200)}",
        f"  warm re-plan median {d['warm_median_ms']:7.1f} ms (p90 {d['warm_p90_ms']:.1f}, "
        f"{d['warm_replans']} re-plans, {d['warm_failures']} not optimal, IPOPT iterations "
        f"mean {d['warm_iterations_mean']:.1f}, max {d['warm_iterations_max']})"
        f"   target median <= 10 ms, p90 <= 15 ms  {ok(warm_ok)}",
        f"  convex reference on {d['reference_solves']} of those states (cvxpy + Clarabel, "
        f"tf fixed at the re-plan's): median {d['reference_median_ms']:.1f} ms "
        f"(p90 {d['reference_p90_ms']:.1f}; Clarabel alone {d['reference_solver_median_ms']:.1f}"
        f" ms); warm re-plan / reference {d['warm_median_ms'] / d['reference_median_ms']:.2f}"
        f"; re-plan propellant within {d['warm_worst_rel_diff_pct']:.3f} % of it",
        "  propellant vs cvxpy/Clarabel LCvx reference (same grid, same tf):",
    ]
    for r in d["targets"]:
        x, y, z = r["target_W"]
        lines.append(
            f"    target ({x:6.1f}, {y:6.1f}, {z:4.1f}) m  {r['status']:8s} tf {r['tf_s']:6.2f} s  "
            f"{r['propellant_kg']:8.3f} kg  ref {r['reference_kg']:8.3f} kg  {r['rel_diff_pct']:+.3f} %"
        )
    worst = max(worst, d["warm_worst_rel_diff_pct"])
    lines.append(f"  worst |difference| {worst:.3f} %   target <= 0.5 %  {ok(worst <= 0.5)}")
    if d.get("reachability"):
        lines.append(format_reachability(d["reachability"]))
    if d.get("mars"):
        lines.extend(format_mars(d["mars"]))
    return "\n".join(lines)


def format_reachability(r: dict) -> str:
    """Report line of bench_reachability()."""
    return (
        f"  reachability check per site ({r['sites']} sites up to 400 m from the ILS, "
        f"{r['states']} approach states): cold median {r['cold_median_ms']:.1f} ms, "
        f"{r['cold_iterations_mean']:.1f} IPOPT iterations; warm median "
        f"{r['warm_median_ms']:.1f} ms, {r['warm_iterations_mean']:.1f} iterations "
        f"({r['warm_fallbacks']} cold fallbacks); {r['feasible']} feasible, "
        f"{r['mismatches']} feasibility mismatches, propellant within "
        f"{r['max_rel_diff']:.1e} relative"
    )


def format_mars(m: dict) -> list[str]:
    """Report lines of bench_mars()."""
    ok = lambda flag: "ok" if flag else "MISS"  # noqa: E731
    converged = m["status"] == "optimal"
    within = m["solve_max_ms"] <= 1e3 * m["max_solve_s"]
    lines = [
        "  Mars case (Acikmese & Ploen 2007; N = 75, tf free in 60 to 100 s), cold:",
        f"    {m['status']}, tf {m['tf_s']:.2f} s, {m['propellant_kg']:.2f} kg, "
        f"{m['iterations']} IPOPT iterations in {m['ipopt_runs']} runs (first stage capped at "
        f"{m['first_stage_max_iter']}), {m['solve_median_ms']:.0f} ms (max "
        f"{m['solve_max_ms']:.0f}; budget {m['max_solve_s']:g} s)"
        f"   target converged within the cap  {ok(converged and within)}",
        f"    ({m['message']})",
    ]
    if "reference_kg" in m:
        diff = 100.0 * (m["propellant_kg"] / m["reference_kg"] - 1.0)
        lines.append(
            f"    reference golden-section search over tf: tf {m['reference_tf_s']:.2f} s, "
            f"{m['reference_kg']:.2f} kg ({diff:+.2f} %), {m['reference_s']:.1f} s"
        )
    return lines


if __name__ == "__main__":
    print(format_report(bench_guidance()))
