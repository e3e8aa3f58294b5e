"""Minimum-propellant divert guidance to the terminal gate (casadi + IPOPT).

Formulation (chosen after measuring; FIELD-NOTES section 2 has the options):

- Direct multiple shooting over N intervals with free final time tf as a decision
  variable (dt = tf / N). States per node: r_W, v_W, m. Controls per interval,
  zero-order hold: the thrust vector T_W [N] and a thrust-magnitude slack Gamma [N].
- Dynamics r' = v, v' = T/m + g, m' = -Gamma / (Isp g0), one RK4 step per interval.
  With T constant over an interval RK4 is exact for r, v up to the 1/m variation
  (mass changes by < 0.2 % per interval), so a fine-step integration of the plan's
  thrust lands on the plan's nodes (tested).
- Thrust constraints: |T|^2 = Gamma^2, rho1 <= Gamma <= rho2, T_z >= Gamma cos
  theta_max. The exact (nonconvex) magnitude bound is needed: the lossless relaxation
  |T| <= Gamma of Acikmese and Ploen (2007) was measured lossy on uprange diverts
  (|T| down to 1199 N < rho1 = 1350 N). Cold solves run that relaxation first (robust
  from a straight-line guess), then the exact problem from its solution.
- Glide slope from the landing point, tan(gamma)^2 |dr_xy|^2 <= dz^2 with dz >= 0;
  speed |v| <= v_max; m >= dry mass; terminal gate r_N = target + (0, 0, h_term),
  v_N = (0, 0, -v_td).
- Everything scaled to O(1) (100 m, 10 m/s, 1000 kg, thrust_max, 50 s): IPOPT needs
  that (FIELD-NOTES: 326 iterations unscaled, 35 scaled).
- SX graph, one nlpsol per mode (cold, warm) built once in __init__ and reused.
  The objective and the terminal horizontal constraint are parametrised, so the same
  solver does the nominal minimum-propellant problem and the two steps of G-FOLD
  (Blackmore, Acikmese, Scharf 2010): step 1 minimises the horizontal landing error
  (terminal horizontal position free), step 2 minimises propellant to that point.
- Warm start: the previous solution shifted in time to the new state (thrust averaged
  over each new interval), with its multipliers shifted likewise, and IPOPT started at
  the barrier parameter where the previous solve ended (`_make_solvers`): 3 to 10
  iterations, mean 4.8, on the bench's re-plans (15 before).
- Cold solves whose first stage does not converge within its iteration cap (the Mars
  case of Acikmese and Ploen 2007) solve the relaxation at a fixed final time first,
  then free from there (`DivertPlanner._search_tf`).

Every returned plan is checked against all constraints at every node
(`constraint_violations`); a solution that does not pass is not reported as flyable.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from guidance.types import NavState, Plan
from guidance.vehicle import VehicleParams

_LENGTH_SCALE_M = 100.0
_SPEED_SCALE_MPS = 10.0
_MASS_SCALE_KG = 1000.0
_TIME_SCALE_S = 50.0

# Relative tolerance of the post-solve constraint check (the acceptance tests use 1e-6).
_CHECK_RTOL = 1e-6

_OK_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class PlannerConfig:
    """Discretisation and solver settings of a DivertPlanner.

    Attributes:
        n_nodes: number of intervals N.
        tf_min_s: lower bound on the free final time.
        tf_max_s: upper bound on the free final time.
        max_iter: IPOPT iteration cap per IPOPT run.
        max_cpu_s: IPOPT wall-time cap per IPOPT run.
        tol: IPOPT convergence tolerance.
        max_solve_s: wall-time budget of one `DivertPlanner.solve`, all its IPOPT runs
            together (warm, cold, the two G-FOLD steps, the final-time search): once it
            is spent no further run starts, so a solve ends within about this plus
            ``max_cpu_s``. A normal solve takes tens of milliseconds.
        first_stage_max_iter: iteration cap of a cold solve's first stage (the relaxed
            problem from the straight-line guess, free tf). Stopping it there, by count
            rather than by the wall clock, sends a problem that guess does not suit to
            the final-time search (`DivertPlanner._search_tf`) deterministically, load or
            not. Of 154 lunar cold solves sampled (diverts up to 300 m, from the start
            and mid-approach), 150 converged in 20 to 90 iterations; the 4 that took 110
            to 295 now go through the search, to the same optimum.
        tf_search_tries: fixed-final-time solves the search may make before it gives up.
        reach_max_iter: iteration cap of a reachability check's warm-started solve
            (`DivertPlanner.reachable`); one that stops there, or fails otherwise, is
            answered by the cold solve. On the bench's 28 checks (`guidance.bench`,
            sites up to 400 m from the ILS, two approach states) the warm solves that
            converged took 12 to 43 iterations, most 12 to 19 (cold: 36 to 69 in two
            runs); 2 of the 28 stop at the cap.
        warm_max_iter: iteration cap of a re-plan's warm solve (barrier at 1e-8). One
            that stops there is solved again from the same start at the reachability
            solver's barrier (1e-4), then cold. Most re-plans take 3 to 10 iterations,
            but where a small deviation moves the optimum to another throttle structure
            (a coast-then-full-thrust plan that must become full-min-full: `nominal.yaml`
            near t = 27 s) the warm solve took 86 to 139 iterations (0.22 to 0.25 s in
            the loop) against 20 (23 ms) from mu = 1e-4, to the same plan (propellant
            within 1e-5 kg, tf within 1 ms). G-FOLD's step 2 and a cold solve's exact
            stage go the same way (`DivertPlanner._run_warm`).
    """

    n_nodes: int = 30
    tf_min_s: float = 2.0
    tf_max_s: float = 150.0
    max_iter: int = 300
    max_cpu_s: float = 2.0
    tol: float = 1e-7
    max_solve_s: float = 3.0
    first_stage_max_iter: int = 100
    tf_search_tries: int = 3
    reach_max_iter: int = 50
    warm_max_iter: int = 25


def _rk4(f, x, u, dt):
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    k4 = f(x + dt * k3, u)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def _dynamics_np(vehicle: VehicleParams):
    g_W = np.array([0.0, 0.0, -vehicle.gravity_mps2])
    c = vehicle.exhaust_speed_mps

    def f(x, thrust_W):
        # Open-loop physical dynamics: mass flow follows the actual thrust magnitude.
        return np.concatenate([x[3:6], thrust_W / x[6] + g_W, [-np.linalg.norm(thrust_W) / c]])

    return f


def _dynamics_sx(vehicle: VehicleParams):
    """The planner's dynamics (x = [r_W, v_W, m], u = [T_W, Gamma], physical units):
    mass flow follows the slack Gamma, equal to |T| at the solution."""
    g_W = ca.DM([0.0, 0.0, -vehicle.gravity_mps2])
    c = vehicle.exhaust_speed_mps

    def f(x, u):
        return ca.vertcat(x[3:6], u[0:3] / x[6] + g_W, -u[3] / c)

    return f


class _Constraints:
    """The NLP's constraint vector, built in order: expressions, bounds, named slices."""

    def __init__(self):
        self.exprs: list = []
        self.lower: list[float] = []
        self.upper: list[float] = []
        self.slices: dict[str, slice] = {}
        self._size = 0

    def add(self, name: str, expr, lo, hi) -> None:
        """Append expr with bounds lo <= expr <= hi (scalars broadcast) under name."""
        size = int(expr.numel())
        self.exprs.append(expr)
        self.lower.extend(np.broadcast_to(lo, (size,)).tolist())
        self.upper.extend(np.broadcast_to(hi, (size,)).tolist())
        self.slices[name] = slice(self._size, self._size + size)
        self._size += size


def _make_solvers(nlp: dict, cfg: PlannerConfig):
    """The cold, the warm-start, the first-stage and the reachability IPOPT solvers of
    the same NLP.

    The warm solver starts from the previous solution with its multipliers, at the
    barrier parameter mu = 1e-8 where that solution ended (the tolerance 1e-7 ends every
    solve there), with every warm-start push and fraction at the same 1e-8, so that no
    variable or slack is pushed off the bound it sits on. From mu = 1e-4 with IPOPT's
    default slack pushes (1e-3) a re-plan took 15 iterations, 8 of them spent bringing
    mu back down; now 3 to 10, mean 4.8, on the bench's re-plans. Its constraint
    tolerance is 1e-8 (1e-6 m, 1e-7 m/s, 1e-5 kg scaled back) rather than 1e-10, which
    saves the last, purely cosmetic iteration; the plan check still applies 1e-6. The
    problem is already scaled to O(1), so IPOPT's gradient-based scaling (which found
    nothing to scale: plans bitwise unchanged without it) is off; it cost one Jacobian.
    """
    base = {
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.tol": cfg.tol,
        "ipopt.constr_viol_tol": 1e-10,
        "ipopt.max_iter": cfg.max_iter,
        "ipopt.max_wall_time": cfg.max_cpu_s,
        "ipopt.linear_solver": "mumps",
    }
    warm = dict(base)
    warm.update(
        {
            "ipopt.warm_start_init_point": "yes",
            "ipopt.mu_init": 1e-8,
            "ipopt.warm_start_bound_push": 1e-8,
            "ipopt.warm_start_bound_frac": 1e-8,
            "ipopt.warm_start_slack_bound_push": 1e-8,
            "ipopt.warm_start_slack_bound_frac": 1e-8,
            "ipopt.warm_start_mult_bound_push": 1e-8,
            "ipopt.constr_viol_tol": 1e-8,
            "ipopt.nlp_scaling_method": "none",
            "ipopt.max_iter": min(cfg.warm_max_iter, cfg.max_iter),
        }
    )
    first = dict(base)
    first["ipopt.max_iter"] = min(cfg.first_stage_max_iter, cfg.max_iter)
    # Reachability checks start from another target's solution: not the optimum, so the
    # barrier starts higher (mu = 1e-4, IPOPT's default warm-start pushes), which
    # converged where mu = 1e-8 or 1e-6 stalled; the cold constraint tolerance (1e-10)
    # keeps the answer the cold solve's (propellant within 2e-11 relative on the tests).
    reach = dict(base)
    reach.update(
        {
            "ipopt.warm_start_init_point": "yes",
            "ipopt.mu_init": 1e-4,
            "ipopt.nlp_scaling_method": "none",
            "ipopt.max_iter": min(cfg.reach_max_iter, cfg.max_iter),
        }
    )
    return (
        ca.nlpsol("divert_cold", "ipopt", nlp, base),
        ca.nlpsol("divert_warm", "ipopt", nlp, warm),
        ca.nlpsol("divert_first", "ipopt", nlp, first),
        ca.nlpsol("divert_reach", "ipopt", nlp, reach),
    )


def _interp_rows(t_new: np.ndarray, t_old: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Each column of A (sampled at t_old) linearly interpolated at t_new."""
    return np.column_stack([np.interp(t_new, t_old, A[:, j]) for j in range(A.shape[1])])


def integrate_plan(
    plan: Plan, vehicle: VehicleParams, substeps: int = 50
) -> tuple[np.ndarray, np.ndarray, float]:
    """Integrate the plan's zero-order-hold thrust open loop with a fine RK4 step.

    Args:
        plan: the plan to fly.
        vehicle: vehicle parameters (gravity, Isp).
        substeps: RK4 steps per plan interval.

    Returns:
        (r_W, v_W, mass_kg) at the end of the plan.
    """
    f = _dynamics_np(vehicle)
    x = np.concatenate([plan.r_W[0], plan.v_W[0], [plan.mass_kg[0]]])
    dt = plan.tf_s / plan.n_nodes / substeps
    for k in range(plan.n_nodes):
        for _ in range(substeps):
            x = _rk4(f, x, plan.thrust_W[k], dt)
    return x[0:3], x[3:6], float(x[6])


def constraint_violations(plan: Plan, vehicle: VehicleParams) -> dict[str, float]:
    """Largest relative violation of each constraint over the plan's nodes.

    Relative means divided by the natural scale of the constraint (thrust_max for thrust
    bounds, max_speed for speed, the distance to the landing point for the glide slope,
    100 m / 10 m/s for the terminal gate). A value <= 1e-6 counts as satisfied.

    Args:
        plan: the plan to check.
        vehicle: the vehicle whose limits apply.

    Returns:
        Mapping from constraint name to its worst relative violation (>= 0).
    """
    thrust_N = np.linalg.norm(plan.thrust_W, axis=1)
    rho1, rho2 = vehicle.thrust_min_N, vehicle.thrust_max_N
    cos_tilt = math.cos(vehicle.max_tilt_rad)
    tan_gs = math.tan(vehicle.glide_slope_rad)
    landing_W = np.array([plan.r_W[-1, 0], plan.r_W[-1, 1], plan.target_W[2]])
    dr = plan.r_W[1:] - landing_W
    dist_m = np.maximum(np.linalg.norm(dr, axis=1), 1.0)
    speed = np.linalg.norm(plan.v_W[1:], axis=1)
    gate_W = landing_W + np.array([0.0, 0.0, vehicle.h_term_m])
    v_gate_W = np.array([0.0, 0.0, -vehicle.v_td_mps])
    if plan.status == "optimal":
        gate_W = plan.target_W + np.array([0.0, 0.0, vehicle.h_term_m])
    viol = {
        "thrust_min": np.max(rho1 - thrust_N) / rho2,
        "thrust_max": np.max(thrust_N - rho2) / rho2,
        "tilt": np.max(thrust_N * cos_tilt - plan.thrust_W[:, 2]) / rho2,
        "glide_slope": np.max(tan_gs * np.linalg.norm(dr[:, :2], axis=1) - dr[:, 2]) / dist_m.max(),
        "glide_slope_rel": np.max((tan_gs * np.linalg.norm(dr[:, :2], axis=1) - dr[:, 2]) / dist_m),
        "speed": np.max(speed - vehicle.max_speed_mps) / vehicle.max_speed_mps,
        "dry_mass": np.max(vehicle.dry_mass_kg - plan.mass_kg) / vehicle.dry_mass_kg,
        "gate_position": np.max(np.abs(plan.r_W[-1] - gate_W)) / _LENGTH_SCALE_M,
        "gate_velocity": np.max(np.abs(plan.v_W[-1] - v_gate_W)) / _SPEED_SCALE_MPS,
    }
    return {k: float(max(v, 0.0)) for k, v in viol.items()}


def plan_is_valid(plan: Plan, vehicle: VehicleParams, rtol: float = _CHECK_RTOL) -> bool:
    """True when the plan is finite and satisfies every constraint within rtol."""
    arrays = (plan.r_W, plan.v_W, plan.thrust_W, plan.mass_kg)
    if not all(np.all(np.isfinite(a)) for a in arrays):
        return False
    viol = constraint_violations(plan, vehicle)
    viol.pop("glide_slope_rel")  # informative only: relative to the local distance
    return max(viol.values()) <= rtol


class DivertPlanner:
    """Minimum-propellant, free-final-time divert planner; build once, solve often.

    Args:
        vehicle: vehicle parameters.
        config: discretisation and solver settings (default PlannerConfig()).

    Example:
        planner = DivertPlanner(VehicleParams())
        plan = planner.solve(nav_state, target_W=np.array([30.0, 20.0, 1.3]))
    """

    def __init__(self, vehicle: VehicleParams | None = None, config: PlannerConfig | None = None):
        self.vehicle = vehicle or VehicleParams()
        self.config = config or PlannerConfig()
        self.n_nodes = self.config.n_nodes
        self._last: dict | None = None  # last successful solution, for warm starts
        # Solutions of the reachability checks from one state (`reachable`).
        self._reach_memory: dict | None = None
        self._solve_t0 = math.inf  # wall-clock start of the solve in progress (none yet)
        self.last_iterations = 0  # IPOPT iterations of the last IPOPT run
        self.iterations = 0  # IPOPT iterations of the last solve, all its runs together
        self.ipopt_runs = 0  # IPOPT runs of the last solve
        self._build()

    # ----------------------------------------------------------------- construction
    def _build(self) -> None:
        """Build the scaled NLP once: its variables, constraints, bounds and solvers."""
        n = self.config.n_nodes
        self._x_scale = np.array([_LENGTH_SCALE_M] * 3 + [_SPEED_SCALE_MPS] * 3 + [_MASS_SCALE_KG])
        xs = ca.SX.sym("x", 7, n + 1)  # scaled states
        us = ca.SX.sym("u", 4, n)  # scaled [T_W, Gamma]
        tfs = ca.SX.sym("tf")  # scaled final time
        # Parameters: initial state (7, physical), target (3), objective weights (2).
        p = ca.SX.sym("p", 12)
        g = _Constraints()
        objective = self._add_constraints(g, xs, us, tfs, p)
        self._g_slices = g.slices
        self._w = ca.vertcat(ca.vec(xs), ca.vec(us), tfs)
        self._n_w = int(self._w.numel())
        nlp = {"x": self._w, "p": p, "f": objective, "g": ca.vertcat(*g.exprs)}
        self._lbg = np.array(g.lower)
        self._ubg = np.array(g.upper)
        self._lbw, self._ubw = self._variable_bounds()
        (self._solver_cold, self._solver_warm, self._solver_first, self._solver_reach) = (
            _make_solvers(nlp, self.config)
        )

    def _add_constraints(self, g: _Constraints, xs, us, tfs, p):
        """Add the NLP's constraints to g, in the order IPOPT sees them; return the
        objective (weighted propellant and squared horizontal landing error, scaled)."""
        veh, n = self.vehicle, self.config.n_nodes
        x0, target, w_fuel, w_err = p[0:7], p[7:10], p[10], p[11]
        x_scale = ca.DM(self._x_scale)
        dt = tfs * _TIME_SCALE_S / n
        X = xs * ca.repmat(x_scale, 1, n + 1)
        U = us * veh.thrust_max_N

        g.add("initial", (X[:, 0] - x0) / x_scale, 0.0, 0.0)
        f = _dynamics_sx(veh)
        defects = [(X[:, k + 1] - _rk4(f, X[:, k], U[:, k], dt)) / x_scale for k in range(n)]
        g.add("dynamics", ca.vertcat(*defects), 0.0, 0.0)

        t_sq = ca.sum1(us[0:3, :] ** 2) - us[3, :] ** 2  # |T|^2 - Gamma^2, scaled
        g.add("thrust_magnitude", t_sq.T, 0.0, 0.0)
        tilt = us[2, :] - math.cos(veh.max_tilt_rad) * us[3, :]
        g.add("tilt", tilt.T, 0.0, ca.inf)

        # Glide slope from the landing point (apex under the final node, at target z).
        tan2 = math.tan(veh.glide_slope_rad) ** 2
        r_s = xs[0:3, 1:n]
        land_xy_s = xs[0:2, n]
        dz_s = r_s[2, :] - target[2] / _LENGTH_SCALE_M
        dxy2 = ca.sum1((r_s[0:2, :] - ca.repmat(land_xy_s, 1, n - 1)) ** 2)
        g.add("glide_slope", (tan2 * dxy2 - dz_s**2).T, -ca.inf, 0.0)
        g.add("above_landing_point", dz_s.T, 0.0, ca.inf)

        v_s = xs[3:6, 1:]
        g.add("speed", ca.sum1(v_s**2).T, -ca.inf, (veh.max_speed_mps / _SPEED_SCALE_MPS) ** 2)

        gate_z = target[2] + veh.h_term_m
        g.add("gate_z", (X[2, n] - gate_z) / _LENGTH_SCALE_M, 0.0, 0.0)
        err_xy_s = (X[0:2, n] - target[0:2]) / _LENGTH_SCALE_M
        g.add("gate_xy", err_xy_s, 0.0, 0.0)  # bounds replaced per mode at solve time

        fuel_s = (xs[6, 0] - xs[6, n]) * _MASS_SCALE_KG / 100.0
        return w_fuel * fuel_s + w_err * ca.sumsqr(err_xy_s)

    def _variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Scaled bounds on the decision vector: mass >= dry, Gamma in [rho1, rho2],
        the tf range, the terminal velocity fixed."""
        veh, cfg, n = self.vehicle, self.config, self.config.n_nodes
        lbw = -np.inf * np.ones(self._n_w)
        ubw = np.inf * np.ones(self._n_w)
        nx = 7 * (n + 1)
        idx_m = np.arange(6, nx, 7)
        lbw[idx_m] = veh.dry_mass_kg / _MASS_SCALE_KG
        idx_gamma = nx + np.arange(3, 4 * n, 4)
        lbw[idx_gamma] = veh.throttle_min
        ubw[idx_gamma] = 1.0
        lbw[nx - 4 : nx - 1] = ubw[nx - 4 : nx - 1] = (
            np.array([0.0, 0.0, -veh.v_td_mps]) / _SPEED_SCALE_MPS
        )
        lbw[-1] = cfg.tf_min_s / _TIME_SCALE_S
        ubw[-1] = cfg.tf_max_s / _TIME_SCALE_S
        return lbw, ubw

    # ----------------------------------------------------------------- helpers
    def _unpack(self, w: np.ndarray):
        n = self.n_nodes
        nx = 7 * (n + 1)
        X = w[:nx].reshape(n + 1, 7) * self._x_scale
        U = w[nx : nx + 4 * n].reshape(n, 4) * self.vehicle.thrust_max_N
        tf_s = float(w[-1] * _TIME_SCALE_S)
        return X, U, tf_s

    def _pack(self, X: np.ndarray, U: np.ndarray, tf_s: float) -> np.ndarray:
        return np.concatenate(
            [
                (X / self._x_scale).ravel(),
                (U / self.vehicle.thrust_max_N).ravel(),
                [tf_s / _TIME_SCALE_S],
            ]
        )

    def _cold_guess(self, x0: np.ndarray, gate_W: np.ndarray) -> np.ndarray:
        """Straight-line guess to the gate with the hover-like thrust that flies it."""
        veh, n = self.vehicle, self.n_nodes
        dist_m = float(np.linalg.norm(gate_W - x0[0:3]))
        tf_s = float(np.clip(dist_m / 10.0, 10.0, 0.8 * self.config.tf_max_s))
        v_gate = np.array([0.0, 0.0, -veh.v_td_mps])
        s = np.linspace(0.0, 1.0, n + 1)[:, None]
        r = (1 - s) * x0[0:3] + s * gate_W
        v = (1 - s) * x0[3:6] + s * v_gate
        a_W = (v_gate - x0[3:6]) / tf_s
        m_guess = x0[6] - s[:, 0] * 0.03 * x0[6]
        thrust = (m_guess[:-1, None]) * (a_W + np.array([0.0, 0.0, veh.gravity_mps2]))
        gamma = np.clip(np.linalg.norm(thrust, axis=1), veh.thrust_min_N, veh.thrust_max_N)
        X = np.column_stack([r, v, m_guess])
        U = np.column_stack([thrust, gamma])
        return self._pack(X, U, tf_s)

    def _shifted_guess(self, x0: np.ndarray, t_s: float):
        """Previous solution re-sampled from the new start time to its end, with its
        multipliers moved with it.

        Returns:
            (w, lam_x, lam_g), or None when there is no previous solution.

        The new grid has the same N over the remaining time, so its nodes fall between
        the old ones. States and node multipliers are interpolated at the new node times;
        each new interval's thrust is the old thrust's time average over it (the same
        impulse, so the interpolated states nearly fit the dynamics: picking the old
        interval's thrust left velocity defects up to 0.7 m/s where the throttle
        switches), and its path multipliers are interpolated at the interval's middle,
        scaled with the shorter interval (they weigh a constraint per interval).
        """
        last = self._last
        if last is None:
            return None
        X, U, tf_s = last["X"], last["U"], last["tf_s"]
        elapsed = t_s - last["t0_s"]
        tf_new = tf_s - elapsed
        if not (0.2 * tf_s < tf_new <= tf_s + 1e-9) or tf_new < self.config.tf_min_s:
            return last["w"], last["lam_x"], last["lam_g"]
        n = self.n_nodes
        t_old = np.linspace(0.0, tf_s, n + 1)
        t_new = elapsed + np.linspace(0.0, tf_new, n + 1)
        mid_old = 0.5 * (t_old[1:] + t_old[:-1])
        mid_new = 0.5 * (t_new[1:] + t_new[:-1])
        Xn = _interp_rows(t_new, t_old, X)
        Xn[0] = x0
        impulse = np.vstack([np.zeros((1, 4)), np.cumsum(U * (tf_s / n), axis=0)])
        Un = np.diff(_interp_rows(t_new, t_old, impulse), axis=0) / (tf_new / n)
        Un[:, 3] = np.maximum(Un[:, 3], np.linalg.norm(Un[:, 0:3], axis=1))
        lam_x, lam_g = self._shifted_multipliers(t_old, t_new, mid_old, mid_new, tf_new / tf_s)
        return self._pack(Xn, Un, tf_new), lam_x, lam_g

    def _shifted_multipliers(self, t_old, t_new, mid_old, mid_new, ratio):
        """The last solution's multipliers on the shifted grid (see _shifted_guess)."""
        n, nx = self.n_nodes, 7 * (self.n_nodes + 1)
        lam_x, lam_g = self._last["lam_x"], self._last["lam_g"].copy()
        lx_nodes = _interp_rows(t_new, t_old, lam_x[:nx].reshape(n + 1, 7))
        lx_nodes[[0, -1]] = lam_x[:nx].reshape(n + 1, 7)[[0, -1]]  # fixed ends keep theirs
        lx_controls = _interp_rows(mid_new, mid_old, lam_x[nx : nx + 4 * n].reshape(n, 4))
        lam_x = np.concatenate([lx_nodes.ravel(), ratio * lx_controls.ravel(), lam_x[-1:]])
        sl = self._g_slices
        dyn = lam_g[sl["dynamics"]].reshape(n, 7)
        lam_g[sl["dynamics"]] = _interp_rows(t_new[1:], t_old[1:], dyn).ravel()
        for name in ("thrust_magnitude", "tilt"):
            lam_g[sl[name]] = ratio * np.interp(mid_new, mid_old, lam_g[sl[name]])
        lam_g[sl["speed"]] = np.interp(t_new[1:], t_old[1:], lam_g[sl["speed"]])
        for name in ("glide_slope", "above_landing_point"):
            lam_g[sl[name]] = np.interp(t_new[1:n], t_old[1:n], lam_g[sl[name]])
        return lam_x, lam_g

    def _run_cold(self, x0, gate_W, p, lbg, ubg):
        """Cold solve: the convex relaxation |T| <= Gamma first, then the exact problem.

        The relaxation (lossless convexification) converges from a straight-line guess
        in a few tens of iterations; where it is lossless the exact problem then
        converges at once, and where it is not (|T| < Gamma at minimum throttle) the
        exact problem starts near its solution. Going straight to the exact problem
        from the guess took up to 250 iterations on uprange diverts.

        Where the guess does not suit the problem (the Mars case of Acikmese and Ploen
        2007, flying away from the target at 100 m/s: 300 iterations without
        converging), the first stage stops at ``first_stage_max_iter`` and the
        relaxation is solved by the final-time search instead (`_search_tf`).
        """
        lbg_relaxed = lbg.copy()
        lbg_relaxed[self._g_slices["thrust_magnitude"]] = -np.inf
        guess = self._cold_guess(x0, gate_W)
        sol, status = self._run(self._solver_first, guess, p, lbg_relaxed, ubg)
        note = ""
        if sol is None and status == "Maximum_Iterations_Exceeded":
            sol, note = self._search_tf(guess, p, lbg_relaxed, ubg, status)
            note += "; "
        if sol is None:
            sol, status = self._run(self._solver_cold, self._cold_guess(x0, gate_W), p, lbg, ubg)
            return sol, note + status
        w = np.array(sol["x"]).ravel()
        X, U, _ = self._unpack(w)
        lossless = np.all(np.linalg.norm(U[:, 0:3], axis=1) >= U[:, 3] * (1.0 - 1e-6))
        if lossless:
            sol, status = self._run_warm(w, p, lbg, ubg, sol["lam_x"], sol["lam_g"])
            return sol, note + status
        # Lossy: project the thrust onto |T| = Gamma and re-solve the exact problem.
        scale = U[:, 3] / np.maximum(np.linalg.norm(U[:, 0:3], axis=1), 1e-9)
        U[:, 0:3] *= scale[:, None]
        sol, status = self._run(
            self._solver_cold, self._pack(X, U, self._unpack(w)[2]), p, lbg, ubg
        )
        return sol, note + status

    def _search_tf(self, guess, p, lbg, ubg, first_status):
        """The relaxed problem at a fixed final time, then free, from that solution.

        With tf fixed the straight-line guess converged in 34 to 52 iterations at every
        feasible tf tried on the Mars case (70 to 100 s; 65 s is infeasible), and the
        free-tf problem then converged from that solution in 24 to 29 more, where from
        the guess it did not converge in 300. The fixed times tried: the guess's, then the midpoints towards
        the longest flight (a longer flight is the likelier one to be feasible), at most
        ``tf_search_tries`` of them; one that IPOPT finds infeasible moves to the next.

        Returns:
            (the relaxed free-tf solution or None, status).
        """
        cfg = self.config
        tf_s = float(np.clip(guess[-1] * _TIME_SCALE_S, cfg.tf_min_s, cfg.tf_max_s))
        status = first_status
        for _ in range(cfg.tf_search_tries):
            lbw, ubw = self._lbw.copy(), self._ubw.copy()
            lbw[-1] = ubw[-1] = tf_s / _TIME_SCALE_S
            w0 = guess.copy()
            w0[-1] = tf_s / _TIME_SCALE_S
            fixed, status = self._run(self._solver_cold, w0, p, lbg, ubg, lbx=lbw, ubx=ubw)
            if fixed is not None:
                w = np.array(fixed["x"]).ravel()
                sol, status = self._run(self._solver_cold, w, p, lbg, ubg)
                if sol is None:  # the exact stage frees tf anyway: go on from tf fixed
                    return fixed, f"tf search: {tf_s:.1f} s fixed, then free: {status}"
                return sol, f"tf search from {tf_s:.1f} s: {status}"
            tf_s = 0.5 * (tf_s + cfg.tf_max_s)
        return None, f"first stage: {first_status}; tf search: {status}"

    def _run_warm(self, w0, p, lbg, ubg, lam_x0, lam_g0):
        """The warm solver from (w0, multipliers); where it fails (mostly by stopping at
        its iteration cap: the optimum moved), the same start again at the higher barrier
        of the reachability solver (`PlannerConfig.warm_max_iter`)."""
        sol, status = self._run(self._solver_warm, w0, p, lbg, ubg, lam_x0, lam_g0)
        if sol is None:
            sol, status = self._run(self._solver_reach, w0, p, lbg, ubg, lam_x0, lam_g0)
        return sol, status

    def _run(self, solver, w0, p, lbg, ubg, lam_x0=None, lam_g0=None, lbx=None, ubx=None):
        if time.perf_counter() - self._solve_t0 > self.config.max_solve_s:
            return None, f"solve time budget ({self.config.max_solve_s:g} s) spent"
        args = {
            "x0": w0,
            "p": p,
            "lbx": self._lbw if lbx is None else lbx,
            "ubx": self._ubw if ubx is None else ubx,
            "lbg": lbg,
            "ubg": ubg,
        }
        if lam_x0 is not None:
            args["lam_x0"] = lam_x0
            args["lam_g0"] = lam_g0
        try:
            sol = solver(**args)
            stats = solver.stats()
        except Exception as exc:  # casadi raises RuntimeError on evaluation errors
            return None, f"solver exception: {exc}"
        status = stats.get("return_status", "unknown")
        self.last_iterations = int(stats.get("iter_count", -1))
        self.iterations += self.last_iterations
        self.ipopt_runs += 1
        ok = stats.get("success", False) or status in _OK_STATUSES
        return (sol if ok else None), status

    def _make_plan(self, status, w, state_t_s, target_W, t0, message) -> Plan:
        X, U, tf_s = self._unpack(w)
        n = self.n_nodes
        landing_error_m = float(np.linalg.norm(X[-1, 0:2] - target_W[0:2]))
        if status == "optimal":
            landing_error_m = 0.0
        return Plan(
            status=status,
            t_s=state_t_s + np.linspace(0.0, tf_s, n + 1),
            r_W=X[:, 0:3].copy(),
            v_W=X[:, 3:6].copy(),
            thrust_W=U[:, 0:3].copy(),
            mass_kg=X[:, 6].copy(),
            tf_s=tf_s,
            propellant_kg=float(X[0, 6] - X[-1, 6]),
            target_W=np.asarray(target_W, float).copy(),
            landing_error_m=landing_error_m,
            solve_s=time.perf_counter() - t0,
            message=message,
        )

    def _empty_plan(self, status, state, target_W, t0, message) -> Plan:
        n = self.n_nodes
        nan = np.full((n + 1, 3), np.nan)
        return Plan(
            status=status,
            t_s=np.full(n + 1, np.nan),
            r_W=nan,
            v_W=nan.copy(),
            thrust_W=np.full((n, 3), np.nan),
            mass_kg=np.full(n + 1, np.nan),
            tf_s=float("nan"),
            propellant_kg=float("nan"),
            target_W=np.asarray(target_W, float).copy(),
            landing_error_m=float("nan"),
            solve_s=time.perf_counter() - t0,
            message=message,
        )

    # ----------------------------------------------------------------- public API
    def reset_warm_start(self) -> None:
        """Forget the previous solution (the next solve is a cold one)."""
        self._last = None

    def solve(
        self, state: NavState, target_W, warm_start: bool = True, allow_min_error: bool = True
    ) -> Plan:
        """Plan from the navigation state to the terminal gate above target_W.

        Args:
            state: current navigation state (position, velocity, mass are used).
            target_W: touchdown point of the centre of mass in W [m], shape (3,). The
                plan ends at target_W + (0, 0, h_term) with velocity (0, 0, -v_td).
            warm_start: start from the previous solution when there is one.
            allow_min_error: when the target is out of reach, run the two-step G-FOLD
                (min landing error, then min propellant to that point).

        Returns:
            A Plan; never raises. status says which problem was solved; 'infeasible'
            also when the wall-time budget (``PlannerConfig.max_solve_s``) ran out.
        """
        t0 = self._solve_t0 = time.perf_counter()
        self.iterations = self.ipopt_runs = 0
        target_W = np.asarray(target_W, dtype=float).reshape(3)
        x0 = np.concatenate(
            [np.asarray(state.r_W, float), np.asarray(state.v_W, float), [float(state.mass_kg)]]
        )
        if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(target_W))):
            return self._empty_plan("failed", state, target_W, t0, "non-finite state or target")
        if x0[6] <= self.vehicle.dry_mass_kg:
            return self._empty_plan("infeasible", state, target_W, t0, "no propellant left")

        gate_W = target_W + np.array([0.0, 0.0, self.vehicle.h_term_m])
        plan, status = self._solve_nominal(state, x0, target_W, gate_W, warm_start, t0)
        if plan is not None:
            return plan
        if not allow_min_error:
            return self._empty_plan("infeasible", state, target_W, t0, f"nominal: {status}")
        return self._solve_min_error(state, x0, target_W, gate_W, t0, status)

    def _solve_nominal(self, state, x0, target_W, gate_W, warm_start, t0):
        """Minimum propellant to the target, warm-started when possible.

        Returns:
            (the checked 'optimal' plan, or None; the solver's status).
        """
        lbg, ubg = self._lbg.copy(), self._ubg.copy()
        p = np.concatenate([x0, target_W, [1.0, 0.0]])
        warm = self._shifted_guess(x0, state.t_s) if warm_start else None
        if warm is not None:
            w0, lam_x0, lam_g0 = warm
            sol, status = self._run_warm(w0, p, lbg, ubg, lam_x0, lam_g0)
            if sol is None:  # a bad warm start must not cost the plan: retry cold
                sol, status = self._run_cold(x0, gate_W, p, lbg, ubg)
        else:
            sol, status = self._run_cold(x0, gate_W, p, lbg, ubg)
        if sol is None:
            return None, status
        plan = self._make_plan(
            "optimal", np.array(sol["x"]).ravel(), state.t_s, target_W, t0, status
        )
        if plan_is_valid(plan, self.vehicle):
            self._remember(sol, x0, state.t_s, target_W)
            return plan, status
        return None, f"{status} but constraint check failed"

    def _solve_min_error(self, state, x0, target_W, gate_W, t0, nominal_status) -> Plan:
        """The two steps of G-FOLD, after the nominal problem failed with nominal_status:
        land as near the target as possible, then spend the least propellant to get there.
        """
        lbg, ubg = self._lbg.copy(), self._ubg.copy()
        sl = self._g_slices["gate_xy"]

        # G-FOLD step 1: land as near the target as possible (horizontal gate free).
        lbg1, ubg1 = lbg.copy(), ubg.copy()
        lbg1[sl], ubg1[sl] = -np.inf, np.inf
        p1 = np.concatenate([x0, target_W, [1e-3, 1.0]])
        sol1, status1 = self._run_cold(x0, gate_W, p1, lbg1, ubg1)
        if sol1 is None:
            return self._empty_plan(
                "infeasible",
                state,
                target_W,
                t0,
                f"nominal: {nominal_status}; min-error: {status1}",
            )
        X1, _, _ = self._unpack(np.array(sol1["x"]).ravel())
        landing_W = np.array([X1[-1, 0], X1[-1, 1], target_W[2]])

        # G-FOLD step 2: minimum propellant to the nearest reachable point.
        p2 = np.concatenate([x0, landing_W, [1.0, 0.0]])
        sol2, status2 = self._run_warm(
            np.array(sol1["x"]).ravel(), p2, lbg, ubg, sol1["lam_x"], sol1["lam_g"]
        )
        if sol2 is None:
            sol2, status2 = sol1, f"step 2 failed ({status2}), step-1 plan kept"
        w2 = np.array(sol2["x"]).ravel()
        plan = self._make_plan(
            "min_error", w2, state.t_s, target_W, t0, f"nominal: {nominal_status}; {status2}"
        )
        if not plan_is_valid(plan, self.vehicle):
            return self._empty_plan(
                "infeasible", state, target_W, t0, "min-error plan failed the constraint check"
            )
        if plan.landing_error_m < 1e-3:
            # The nominal solve failed numerically but the target is reachable.
            plan = self._make_plan("optimal", w2, state.t_s, target_W, t0, status2)
            self._remember(sol2, x0, state.t_s, target_W)
        return plan

    def _remember(self, sol, x0, t_s, target_W) -> None:
        w = np.array(sol["x"]).ravel()
        X, U, tf_s = self._unpack(w)
        self._last = {
            "w": w,
            "lam_x": np.array(sol["lam_x"]).ravel(),
            "lam_g": np.array(sol["lam_g"]).ravel(),
            "X": X,
            "U": U,
            "tf_s": tf_s,
            "t0_s": float(t_s),
            "target_W": np.array(target_W, float),
        }

    def reachable(self, state: NavState, site_W, warm_start: bool = True) -> tuple[bool, float]:
        """Whether the site can be reached from the state, and the propellant it takes.

        Runs the nominal problem only (no G-FOLD steps) and leaves the re-planning
        warm-start memory untouched, so it can be interleaved with re-planning. With
        warm_start, the solve starts from the nearest solution at hand for the same
        state: the current plan (the last re-plan, shifted to the state's time) or an
        earlier site's check, moved to the site (`_moved_guess`), on a solver that starts
        at mu = 1e-4 and stops at ``PlannerConfig.reach_max_iter`` iterations; when that
        fails, or its plan fails the check, the cold solve answers, as it does without
        warm_start. On the test sites (tests/guidance/test_reachability.py) both give the
        same feasibility and propellant (within 1e-6 relative; measured 8e-11) in a
        third to a half of the cold iterations. The cold solve's "infeasible" is IPOPT's
        local verdict, though: from a nearby site's solution the warm solve can find a
        plan, checked like any other, to a site the cold solve gives up on (seen low on
        the approach: 150 m aside from 26 m up, 73.6 kg, after a site 40 m from it), and
        then answers feasible. ``iterations`` and ``ipopt_runs`` count the check's IPOPT
        work, both paths together.

        Args:
            state: navigation state.
            site_W: touchdown point of the centre of mass in W [m].
            warm_start: try the warm start first (False: the cold solve only).

        Returns:
            (feasible, propellant_kg); propellant_kg is inf when not feasible.
        """
        site_W = np.asarray(site_W, dtype=float).reshape(3)
        x0 = np.concatenate(
            [np.asarray(state.r_W, float), np.asarray(state.v_W, float), [float(state.mass_kg)]]
        )
        saved = self._last
        try:
            iterations = runs = 0
            if warm_start:
                result = self._reachable_warm(state, x0, site_W)
                if result is not None:
                    return result
                iterations, runs = self.iterations, self.ipopt_runs
            self._last = None
            plan = self.solve(state, site_W, warm_start=False, allow_min_error=False)
            self.iterations += iterations
            self.ipopt_runs += runs
            if plan.status == "optimal" and warm_start:
                self._reach_remember(x0, state.t_s, site_W, self._last)
        finally:
            self._last = saved
        if plan.status == "optimal":
            return True, plan.propellant_kg
        return False, float("inf")

    def _reachable_warm(self, state, x0, site_W) -> tuple[bool, float] | None:
        """The warm-started reachability check; None when it does not give an answer."""
        t0 = self._solve_t0 = time.perf_counter()
        self.iterations = self.ipopt_runs = 0
        if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(site_W))):
            return None
        if x0[6] <= self.vehicle.dry_mass_kg:
            return None
        start = self._reach_start(x0, state.t_s, site_W)
        if start is None:
            return None
        w0, lam_x0, lam_g0 = start
        p = np.concatenate([x0, site_W, [1.0, 0.0]])
        sol, _ = self._run(self._solver_reach, w0, p, self._lbg, self._ubg, lam_x0, lam_g0)
        if sol is None:
            return None
        w = np.array(sol["x"]).ravel()
        plan = self._make_plan("optimal", w, state.t_s, site_W, t0, "")
        if not plan_is_valid(plan, self.vehicle):
            return None
        self._reach_remember(
            x0,
            state.t_s,
            site_W,
            {
                "w": w,
                "lam_x": np.array(sol["lam_x"]).ravel(),
                "lam_g": np.array(sol["lam_g"]).ravel(),
            },
        )
        return True, plan.propellant_kg

    def _reach_start(self, x0, t_s, site_W):
        """Warm start for a check of site_W: the solution at hand (this state's earlier
        checks, or the current plan shifted to t_s) whose target is nearest, moved there.

        Returns:
            (w, lam_x, lam_g), or None when there is no solution at hand.
        """
        memory = self._reach_memory
        key = (float(t_s), x0.tobytes())
        candidates = list(memory["solutions"]) if memory and memory["key"] == key else []
        if self._last is not None and "target_W" in self._last:
            shifted = self._shifted_guess(x0, t_s)
            candidates.append((self._last["target_W"], *shifted))
        if not candidates:
            return None
        target_W, w, lam_x, lam_g = min(
            candidates, key=lambda c: float(np.linalg.norm(c[0] - site_W))
        )
        return self._moved_guess(w, site_W - target_W), lam_x, lam_g

    def _reach_remember(self, x0, t_s, site_W, sol) -> None:
        """Keep a checked site's solution as a warm start for this state's next checks."""
        key = (float(t_s), x0.tobytes())
        if self._reach_memory is None or self._reach_memory["key"] != key:
            self._reach_memory = {"key": key, "solutions": []}
        self._reach_memory["solutions"].append(
            (site_W.copy(), sol["w"], sol["lam_x"], sol["lam_g"])
        )

    def _moved_guess(self, w: np.ndarray, shift_W: np.ndarray) -> np.ndarray:
        """The trajectory w with its end moved by shift_W, blended in smoothly.

        The displacement s(tau) shift_W with s = 3 tau^2 - 2 tau^3 (tau = t / tf) is
        zero at the start, whole at the end and has zero velocity at both ends, so the
        initial state and the terminal velocity stay put; the velocities get its rate
        and each interval's thrust the mass times the change of velocity over it, so
        the moved guess fits the dynamics as well as w did (to first order). Gamma is
        |T|, within the throttle range.
        """
        X, U, tf_s = self._unpack(w)
        n = self.n_nodes
        tau = np.linspace(0.0, 1.0, n + 1)
        rate = (6.0 * tau - 6.0 * tau**2) / tf_s
        X[:, 0:3] += (3.0 * tau**2 - 2.0 * tau**3)[:, None] * shift_W
        X[:, 3:6] += rate[:, None] * shift_W
        mass_mid = 0.5 * (X[1:, 6] + X[:-1, 6])
        U[:, 0:3] += (mass_mid * np.diff(rate) / (tf_s / n))[:, None] * shift_W
        veh = self.vehicle
        U[:, 3] = np.clip(np.linalg.norm(U[:, 0:3], axis=1), veh.thrust_min_N, veh.thrust_max_N)
        return self._pack(X, U, tf_s)

    def reachability_fn(self, state: NavState):
        """A plain callable site_W -> (feasible, propellant_kg) for the state (for HDA)."""

        def fn(site_W):
            return self.reachable(state, site_W)

        return fn
