"""What one run asks of the machine (`estimate_run`) and the limits it must keep
(`check_budgets`), from the spec alone, before any work starts."""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel

from sim.errors import InputError
from sim.scenario.hda_spec import method_registry
from sim.scenario.spec import ScenarioSpec
from sim.scenario.terrain_specs import TerrainSpec

# What one run may ask of the machine. `check_budgets` estimates it from the spec alone
# and refuses, before any work starts, what would pass a limit (`lander validate` and
# every command that loads a scenario). The limits are sized for the reference machine
# (24 GB, 2 cores) running a campaign's two workers side by side with room to spare: a
# run of the shipped scenarios is estimated at about 0.9 GiB and 75000 physics steps.
MEMORY_BUDGET_BYTES = 4 * 2**30  # estimated peak memory of one run
MAX_PHYSICS_STEPS = 20_000_000  # about 1 min in blocks (2 us), 7 min near the ground (22 us)
MAX_CONTROL_STEPS = 1_000_000  # navigation + guidance + control in Python: about 5 min
MAX_RECORDED_STATES = 100_000  # state records in run.rrd (10 Hz for 150 s: 1500)
MAX_ROCKS = 2_000_000  # expected procedural plus placed (nominal.yaml: about 70000)
MAX_CRATERS = 1_000_000  # expected procedural plus placed (nominal.yaml: about 11000)

# The memory model, fitted to the peak RSS of `lander run` (/usr/bin/time) and rounded
# up: nominal.yaml 0.92 GB (estimated 0.96); blind and unrecorded 0.52 GB (0.61); a
# 0.0625 m fine posting 1.71 GB (1.98) blind, 4.55 GB (4.67) with the camera; a 4800 m
# coarse extent 1.18 GB (1.28); a 2048 x 1536 camera 1.31 GB (1.49).
_BASE_BYTES = 450e6  # interpreter, MuJoCo, casadi, rerun, the vehicle and the planner
_FINE_NODE_BYTES = 90.0  # a fine heightfield node: relief, truth, shadows, texture
_COARSE_NODE_BYTES = 55.0  # a coarse heightfield node
_RENDER_NODE_BYTES = 170.0  # a heightfield node the renderer draws (camera on)
_PIXEL_BYTES = 190.0  # a pixel of the camera: renderer, depth, labels, HDA working set
_FRAME_PIXEL_BYTES = 12.0  # a pixel of each imaging-window frame kept for the selector
_ROCK_BYTES = 100.0  # a rock's truth record (0.02 m rocks: 880000, +130 MB measured)
_ROCK_NODE_BYTES = 24.0  # a fine node under a rock's disc (stamping, sim.world.rocks.rock_caps)
_CRATER_BYTES = 100.0  # a crater's truth record


def _side_nodes(extent_m: float, posting_m: float) -> float:
    """Nodes along one side of `sim.world.grid.centred_grid` (a float: it may be huge)."""
    half = extent_m / (2.0 * posting_m)
    half = max(1.0, float(round(half))) if half < 1e15 else half
    return 2.0 * half + 1.0


def _power(x: float, y: float) -> float:
    """x ** y for x > 0, inf where it overflows."""
    e = y * math.log(x)
    return math.inf if e > 700 else math.exp(e)


def _rock_estimate(t: TerrainSpec, fine_side_m: float) -> tuple[float, float]:
    """Expected rocks (procedural and placed) and fine nodes under their discs.

    The procedural count is the Golombek-Rapp number density (`sim.world.rocks.rock_table`)
    over the fine area, the zone's abundance over its disc, plus fresh craters' ejecta.
    """
    from sim.world.rocks import rock_table  # local: sim.world.rocks imports this package

    p = t.fine_posting_m

    def stamp_nodes(d_m):
        return (2.0 * np.ceil(np.asarray(d_m, float) / (2.0 * p) + 0.5) + 1.0) ** 2

    n_rocks = float(len(t.placed_rocks))
    nodes = float(np.sum(stamp_nodes([r.diameter_m for r in t.placed_rocks])))
    if not (t.source == "procedural" or (t.dem is not None and t.dem.add_rocks)):
        return n_rocks, nodes
    area_m2 = fine_side_m * fine_side_m
    layers = [(t.rocks.abundance_k, area_m2)]
    if t.zone is not None:
        zone_m2 = math.pi * t.zone.radius_m * t.zone.radius_m
        layers.append((t.zone.rock_abundance_k, min(zone_m2, area_m2)))
    cs = t.craters
    ejecta = 1.0
    if t.rocks.ejecta_factor > 1 and cs.fresh_fraction * cs.density_scale * cs.a_per_km2 > 0:
        # Fresh craters' ejecta rings (1 to 2 radii: 3 pi r^2) per m^2 of ground.
        d_c = np.geomspace(cs.d_min_m, cs.d_max_m, 257)
        ring = 3.0 * np.pi * (d_c / 2) ** 2 * cs.b * d_c ** (-cs.b - 1.0)
        ring_m2 = float(np.sum(0.5 * (ring[1:] + ring[:-1]) * np.diff(d_c)))
        ring_m2 *= cs.fresh_fraction * cs.density_scale * cs.a_per_km2 / 1e6
        ejecta += (t.rocks.ejecta_factor - 1.0) * ring_m2
    for k, area in layers:
        if k <= 0:
            continue
        d, cum = rock_table(k, t.rocks.d_min_m, t.rocks.d_max_m)
        count = np.diff(cum) * area * ejecta
        n_rocks += float(np.sum(count))
        nodes += float(np.sum(count * stamp_nodes(0.5 * (d[1:] + d[:-1]))))
    return n_rocks, nodes


def _crater_estimate(t: TerrainSpec) -> float:
    """Expected craters: the SFD over the coarse extent (and the zone's extra), plus placed."""
    n = float(len(t.placed_craters))
    cs = t.craters
    if t.source != "procedural" or cs.a_per_km2 == 0:
        return n
    per_km2 = cs.a_per_km2 * (_power(cs.d_min_m, -cs.b) - _power(cs.d_max_m, -cs.b))
    side_m = (_side_nodes(t.extent_m, t.coarse_posting_m) - 1.0) * t.coarse_posting_m
    if cs.density_scale > 0:
        n += side_m * side_m / 1e6 * cs.density_scale * per_km2
    zone = t.zone
    if zone is not None and zone.crater_density_scale > cs.density_scale:
        zone_km2 = math.pi * zone.radius_m * zone.radius_m / 1e6
        n += zone_km2 * (zone.crater_density_scale - cs.density_scale) * per_km2
    return n


def estimate_run(spec: ScenarioSpec) -> dict:
    """What one run of the spec asks of the machine, estimated from the spec alone.

    Returns:
        ``memory_bytes`` (estimated peak), ``memory_terms`` (name -> bytes),
        ``fine_nodes``, ``coarse_nodes``, ``rocks``, ``craters``, ``pixels``,
        ``physics_steps``, ``control_steps`` and ``recorded_states`` (floats: a count
        may be far beyond anything a run could hold, even inf).
    """
    t, s = spec.terrain, spec.sim
    fine_side = _side_nodes(t.fine_extent_m, t.fine_posting_m)
    coarse_side = _side_nodes(t.extent_m, t.coarse_posting_m)
    fine_nodes, coarse_nodes = fine_side * fine_side, coarse_side * coarse_side
    with np.errstate(all="ignore"):
        rocks, rock_nodes = _rock_estimate(t, (fine_side - 1.0) * t.fine_posting_m)
    craters = _crater_estimate(t)
    camera = method_registry("selector").lookup(spec.hda.selector).needs_frames or s.record
    pixels = float(spec.camera.width_px * spec.camera.height_px)
    render = _RENDER_NODE_BYTES if camera else 0.0
    terms = {
        "fine grid": fine_nodes * (_FINE_NODE_BYTES + render),
        "coarse grid": coarse_nodes * (_COARSE_NODE_BYTES + render),
        "rocks": rocks * _ROCK_BYTES + rock_nodes * _ROCK_NODE_BYTES,
        "craters": craters * _CRATER_BYTES,
        "camera": pixels * (_PIXEL_BYTES + _FRAME_PIXEL_BYTES * spec.hda.n_frames)
        if camera
        else 0.0,
    }
    dt = s.physics_dt_s
    control_dt = spec.guidance.control_hz * dt  # control period in physics steps, inverted
    per_control = 1.0 / control_dt if control_dt > 0 else math.inf
    substeps = max(1.0, float(round(per_control))) if per_control < 1e15 else per_control
    control_steps = s.max_time_s / (substeps * dt)
    return {
        "memory_bytes": _BASE_BYTES + sum(terms.values()),
        "memory_terms": terms,
        "fine_nodes": fine_nodes,
        "coarse_nodes": coarse_nodes,
        "rocks": rocks,
        "craters": craters,
        "pixels": pixels,
        "physics_steps": s.max_time_s / dt,
        "control_steps": control_steps,
        "recorded_states": min(control_steps, s.max_time_s * s.record_hz) if s.record else 0.0,
    }


# Per estimate: the keys that drive it (`_culprit` names one of them).
_MEMORY_KEYS = {
    "fine grid": ("terrain.fine_posting_m", "terrain.fine_extent_m"),
    "coarse grid": ("terrain.coarse_posting_m", "terrain.extent_m"),
    "rocks": (
        "terrain.rocks.d_min_m",
        "terrain.rocks.d_max_m",
        "terrain.rocks.abundance_k",
        "terrain.rocks.ejecta_factor",
        "terrain.zone.rock_abundance_k",
        "terrain.zone.radius_m",
        "terrain.placed_rocks",
        "terrain.fine_posting_m",
        "terrain.fine_extent_m",
    ),
    "craters": (
        "terrain.craters.d_min_m",
        "terrain.craters.density_scale",
        "terrain.craters.a_per_km2",
        "terrain.craters.b",
        "terrain.zone.crater_density_scale",
        "terrain.zone.radius_m",
        "terrain.placed_craters",
        "terrain.extent_m",
        "terrain.coarse_posting_m",
    ),
    "camera": ("camera.width_px", "camera.height_px", "hda.n_frames"),
}
_STEP_KEYS = {
    "physics_steps": ("sim.physics_dt_s", "sim.max_time_s"),
    "control_steps": ("guidance.control_hz", "sim.physics_dt_s", "sim.max_time_s"),
    "recorded_states": ("sim.record_hz", "guidance.control_hz", "sim.max_time_s"),
}


def _with_default(spec: BaseModel, parts: tuple[str, ...]) -> BaseModel | None:
    """``spec`` with the key at ``parts`` back at its default (unvalidated, for estimates);
    None when the scenario does not set it."""
    if parts[0] not in spec.model_fields_set:
        return None
    if len(parts) == 1:
        default = type(spec).model_fields[parts[0]].get_default(call_default_factory=True)
        return spec.model_copy(update={parts[0]: default})
    child = getattr(spec, parts[0])
    if not isinstance(child, BaseModel):
        return None
    new_child = _with_default(child, parts[1:])
    return None if new_child is None else spec.model_copy(update={parts[0]: new_child})


def _culprit(spec: ScenarioSpec, keys: tuple[str, ...], measure) -> str:
    """The key among ``keys`` whose default would bring ``measure(spec)`` down the most
    (of those the scenario sets; else the first key)."""
    best, best_value = keys[0], measure(spec)
    for key in keys:
        other = _with_default(spec, tuple(key.split(".")))
        if other is None:
            continue
        with np.errstate(all="ignore"):
            value = measure(other)
        if value < best_value:
            best, best_value = key, value
    return best


def _bytes_text(n: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n / 2**20:.3g} MiB"


def _count_text(n: float) -> str:
    return f"{n:,.0f}" if n < 1e7 else f"{n:.3g}"


def check_budgets(spec: ScenarioSpec, file: str, lines: dict | None = None) -> None:
    """Refuse a spec whose estimated run (`estimate_run`) passes a limit above.

    Raises:
        InputError: one line naming the key that drives the estimate (the one whose
            default would lower it most), the estimate and the limit.
    """
    lines = lines or {}
    est = estimate_run(spec)

    def refuse(keys, name, what):
        key = _culprit(spec, keys, lambda s: estimate_run(s)[name])
        raise InputError(file, key, what, lines.get(tuple(key.split("."))))

    counts = (
        ("rocks", MAX_ROCKS, "expected rocks", _MEMORY_KEYS["rocks"]),
        ("craters", MAX_CRATERS, "expected craters", _MEMORY_KEYS["craters"]),
        ("physics_steps", MAX_PHYSICS_STEPS, "physics steps", _STEP_KEYS["physics_steps"]),
        ("control_steps", MAX_CONTROL_STEPS, "control steps", _STEP_KEYS["control_steps"]),
        ("recorded_states", MAX_RECORDED_STATES, "recorded states", _STEP_KEYS["recorded_states"]),
    )
    for name, limit, what, keys in counts:
        if not est[name] <= limit:  # nan too
            refuse(keys, name, f"{_count_text(est[name])} {what} is over the limit of {limit:,}")
    if not est["memory_bytes"] <= MEMORY_BUDGET_BYTES:
        terms = est["memory_terms"]
        worst = max(terms, key=terms.get)
        refuse(
            _MEMORY_KEYS[worst],
            "memory_bytes",
            f"estimated memory {_bytes_text(est['memory_bytes'])} ({worst} "
            f"{_bytes_text(terms[worst])}) is over the limit of "
            f"{_bytes_text(MEMORY_BUDGET_BYTES)}",
        )
