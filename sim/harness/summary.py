"""The run summary (DESIGN.md section 6) as typed records, written as `summary.json`.

`summarise` judges a flown run and fills a `RunSummary`; `RunSummary.to_dict` is the
JSON document (field order is the file's key order). A run that raised gets an
`ErrorSummary` (`sim_error` with its traceback) instead.
"""

from __future__ import annotations

import math
import traceback
from dataclasses import asdict, dataclass, field

import numpy as np

from sim.harness.judge import FailureMode, judge, true_site_W
from sim.harness.loop import FlightResult
from sim.scenario import ScenarioSpec
from sim.selectors import SELECTORS

SCHEMA_VERSION = 1
# Keys whose values come from the wall clock (excluded from determinism comparisons);
# ``latency_s`` is one when the scenario lets the selector's wall time set it.
WALL_CLOCK_KEYS = ("wall_s", "wall_timings_s", "max_solve_s", "compute_s", "latency_s")


@dataclass
class ScenarioRef:
    """Which scenario flew: its name, the hash of its resolved spec, the file (CLI only)."""

    name: str
    sha256: str
    file: str | None = None


@dataclass
class TouchdownSummary:
    """The state at first contact and after settling, with the ground's truth under it."""

    time_s: float
    position_m: list[float]
    final_position_m: list[float]
    vertical_speed_mps: float
    horizontal_speed_mps: float
    tilt_deg: float
    terrain_slope_deg: float | None
    max_hazard_height_m: float | None
    pads_touching: list[int]
    other_parts_touched: list[str]
    rocks_touched: list[int]


@dataclass
class SiteSummary:
    """The site flown to and what the truth says of it."""

    selector: str
    selected_m: list[float] | None
    flown_to: str  # "site" or "ils"
    miss_distance_m: float | None
    distance_from_ils_m: float | None
    truly_safe: bool | None
    # Where the selected site lies in the truth (`sim.harness.judge.true_site_W`): the
    # HDA's site less the window's navigation error; the truth judges it there.
    true_m: list[float] | None = None


@dataclass
class FramesSummary:
    taken: int
    delivered: int


@dataclass
class HdaSummary:
    """The selection: its latency against the budget, frames, and the ranked sites."""

    latency_s: float | None
    latency_source: str
    budget_s: float
    within_budget: bool | None
    compute_s: float | None
    frames: FramesSummary
    reason: str | None
    sites: list[dict]
    # Which second look of the pipeline found the sites (None: the strict pass, or no HDA).
    second_look: str | None = None


@dataclass
class GuidanceSummary:
    fuel_used_kg: float
    fuel_left_kg: float
    replans: int
    max_solve_s: float
    fallbacks: list[dict]


@dataclass
class FaultsSummary:
    drop_frames: list[int]
    nav_bias_step_applied: bool
    thrust_scale: float
    hda_extra_latency_s: float


@dataclass
class RunSummary:
    """Everything `summary.json` says of a flown run."""

    scenario: ScenarioRef
    seed: int
    run_index: int
    terrain_seed: int
    success: bool
    failure_modes: list[FailureMode]
    touchdown: TouchdownSummary | None
    site: SiteSummary
    hda: HdaSummary
    guidance: GuidanceSummary
    faults: FaultsSummary
    events: list[dict]
    sim_time_s: float
    schema_version: int = SCHEMA_VERSION
    wall_timings_s: dict[str, float] | None = None
    wall_s: float | None = None

    def to_dict(self) -> dict:
        """The JSON document (the key order of DESIGN.md section 6)."""
        d = asdict(self)
        out = {"schema_version": d.pop("schema_version")}
        out.update(d)
        if out["scenario"]["file"] is None:
            del out["scenario"]["file"]
        for key in ("wall_timings_s", "wall_s"):
            if out[key] is None:
                del out[key]
        return plain(out)


@dataclass
class ErrorSummary:
    """The summary of a run that raised: `sim_error`, the error and its traceback."""

    scenario: ScenarioRef
    seed: int
    run_index: int
    error: str
    traceback: str
    success: bool = False
    failure_modes: list[FailureMode] = field(default_factory=lambda: [FailureMode.SIM_ERROR])
    schema_version: int = SCHEMA_VERSION

    @classmethod
    def of(cls, spec: ScenarioSpec, run_index: int, exc: BaseException) -> ErrorSummary:
        return cls(
            ScenarioRef(spec.name, spec.sha256()),
            spec.seed,
            run_index,
            f"{type(exc).__name__}: {exc}",
            "".join(traceback.format_exception(exc)),
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        if d["scenario"]["file"] is None:
            del d["scenario"]["file"]
        keys = ("schema_version", "scenario", "seed", "run_index", "success", "failure_modes")
        return plain({**{k: d[k] for k in keys}, "error": d["error"], "traceback": d["traceback"]})


def summarise(
    spec: ScenarioSpec,
    run_index,
    terrain_seed,
    built,
    physics,
    controller,
    result: FlightResult,
    navigation,
) -> RunSummary:
    """Judge a flown run and summarise it."""
    g = controller.summary()
    sel = result.selection
    from_frames = SELECTORS.lookup(spec.hda.selector).needs_frames
    site_true = true_site_W(result.site_W, result.nav_offset_W, from_frames)
    verdict = judge(
        spec,
        built.terrain,
        result.touchdown,
        site_true,
        fuel_exhausted=physics.fuel_exhausted,
        guidance_failed=bool(result.touchdown is None and g["fallbacks"]),
        no_safe_site=(sel is None or sel.site_W is None) and spec.hda.selector != "ils",
        timed_out=result.timed_out,
    )
    return RunSummary(
        scenario=ScenarioRef(spec.name, spec.sha256()),
        seed=spec.seed,
        run_index=run_index,
        terrain_seed=spec.seed if terrain_seed is None else terrain_seed,
        success=verdict.success,
        failure_modes=list(verdict.failure_modes),
        touchdown=_touchdown(result.touchdown, verdict),
        site=_site(spec, result.site_W, site_true, verdict),
        hda=_hda(spec, result),
        guidance=GuidanceSummary(
            physics.propellant_used_kg,
            physics.propellant_kg,
            g["replans"],
            g["max_solve_s"],
            g["fallbacks"],
        ),
        faults=FaultsSummary(
            list(spec.faults.drop_frames),
            navigation.bias_step_applied,
            spec.faults.thrust_scale,
            spec.faults.hda_extra_latency_s,
        ),
        events=result.events,
        sim_time_s=physics.time_s,
    )


def _touchdown(td, verdict) -> TouchdownSummary | None:
    if td is None:
        return None
    return TouchdownSummary(
        time_s=td.time_s,
        position_m=_list(td.position_m),
        final_position_m=_list(td.final_position_m),
        vertical_speed_mps=td.vertical_speed_mps,
        horizontal_speed_mps=td.horizontal_speed_mps,
        tilt_deg=td.final_tilt_deg,
        terrain_slope_deg=verdict.terrain_slope_deg,
        max_hazard_height_m=verdict.max_hazard_height_m,
        pads_touching=list(td.pads_touching),
        other_parts_touched=list(td.other_parts_touched),
        rocks_touched=list(td.rocks_touched),
    )


def _site(spec: ScenarioSpec, site, site_true, verdict) -> SiteSummary:
    return SiteSummary(
        selector=spec.hda.selector,
        selected_m=None if site is None else _list(site),
        flown_to="site" if site is not None else "ils",
        miss_distance_m=verdict.miss_distance_m,
        distance_from_ils_m=None if site is None else float(math.hypot(site[0], site[1])),
        truly_safe=verdict.site_truly_safe,
        true_m=None if site_true is None else _list(site_true),
    )


def _hda(spec: ScenarioSpec, result: FlightResult) -> HdaSummary:
    sel = result.selection
    return HdaSummary(
        latency_s=result.latency_s,
        latency_source=result.latency_source,
        budget_s=spec.hda.budget_s,
        within_budget=None
        if result.latency_s is None
        else bool(result.latency_s <= spec.hda.budget_s),
        compute_s=None if sel is None else sel.compute_s,
        frames=FramesSummary(result.frames_taken, result.frames_delivered),
        reason=None if sel is None else sel.reason,
        sites=[] if sel is None else sel.sites,
        second_look=None if sel is None or sel.hda_result is None else sel.hda_result.second_look,
    )


def _list(v) -> list[float]:
    return [float(x) for x in np.asarray(v).ravel()]


def plain(obj):
    """Numpy scalars and arrays to JSON-ready Python values (non-finite floats: None)."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj
