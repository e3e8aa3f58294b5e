"""Guidance benchmark: solve times and propellant against the convex reference.

For the default lander on the 400 m / 400 m approach, to the ILS and a few diverts:
cold solves (no warm start), warm re-plans from perturbed states along the plan (as
the 2 Hz re-planning loop sees them), and the propellant against the cvxpy/Clarabel
LCvx reference on the same grid at the planner's final time.
"""

from __future__ import annotations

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


def _start_state(vehicle: VehicleParams) -> NavState:
    return NavState(
        0.0, START_R_W, START_V_W, np.array([1.0, 0, 0, 0]), np.zeros(3), vehicle.wet_mass_kg
    )


def bench_guidance(
    repeats: int = 5,
    vehicle: VehicleParams | None = None,
    config: PlannerConfig | None = None,
    seed: int = 0,
) -> dict:
    """Measure the divert planner.

    Args:
        repeats: cold solves per target.
        vehicle: vehicle parameters (default VehicleParams()).
        config: planner settings (default PlannerConfig()).
        seed: seed of the state perturbations of the warm re-plans.

    Returns:
        dict with n_nodes, build_s, cold_median_ms, warm_median_ms, warm_p90_ms,
        warm_failures, and per-target rows (tf_s, propellant_kg, reference_kg,
        rel_diff_pct, status).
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
        # Re-plans every 0.5 s along the plan, from perturbed states, warm-started.
        nominal = plan
        for t_s in np.arange(0.5, 0.6 * nominal.tf_s, 0.5):
            r = np.array([np.interp(t_s, nominal.t_s, nominal.r_W[:, j]) for j in range(3)])
            v = np.array([np.interp(t_s, nominal.t_s, nominal.v_W[:, j]) for j in range(3)])
            m = float(np.interp(t_s, nominal.t_s, nominal.mass_kg))
            state = NavState(
                float(t_s),
                r + rng.normal(0, 0.3, 3),
                v + rng.normal(0, 0.05, 3),
                start.q_WB,
                start.omega_B,
                m,
            )
            p = planner.solve(state, target_W)
            warm_ms.append(p.solve_s * 1e3)
            warm_failures += p.status != "optimal"
    return {
        "n_nodes": planner.n_nodes,
        "build_s": build_s,
        "cold_median_ms": float(np.median(cold_ms)),
        "cold_max_ms": float(np.max(cold_ms)),
        "warm_median_ms": float(np.median(warm_ms)),
        "warm_p90_ms": float(np.percentile(warm_ms, 90)),
        "warm_replans": len(warm_ms),
        "warm_failures": int(warm_failures),
        "targets": rows,
    }


def format_report(d: dict) -> str:
    """Human-readable report of bench_guidance() with the targets checked."""
    ok = lambda flag: "ok" if flag else "MISS"  # noqa: E731
    worst = max(abs(r["rel_diff_pct"]) for r in d["targets"])
    lines = [
        f"guidance bench: N = {d['n_nodes']} intervals, solver build {d['build_s'] * 1e3:.0f} ms",
        f"  cold solve   median {d['cold_median_ms']:7.1f} ms (max {d['cold_max_ms']:.1f})"
        f"   target <= 200 ms  {ok(d['cold_median_ms'] <= 200)}",
        f"  warm re-plan median {d['warm_median_ms']:7.1f} ms (p90 {d['warm_p90_ms']:.1f}, "
        f"{d['warm_replans']} re-plans, {d['warm_failures']} not optimal)"
        f"   target <= 20 ms  {ok(d['warm_median_ms'] <= 20)}",
        "  propellant vs cvxpy/Clarabel LCvx reference (same grid, same tf):",
    ]
    for r in d["targets"]:
        x, y, z = r["target_W"]
        lines.append(
            f"    target ({x:6.1f}, {y:6.1f}, {z:4.1f}) m  {r['status']:8s} tf {r['tf_s']:6.2f} s  "
            f"{r['propellant_kg']:8.3f} kg  ref {r['reference_kg']:8.3f} kg  {r['rel_diff_pct']:+.3f} %"
        )
    lines.append(f"  worst |difference| {worst:.3f} %   target <= 0.5 %  {ok(worst <= 0.5)}")
    return "\n".join(lines)


if __name__ == "__main__":
    print(format_report(bench_guidance()))
