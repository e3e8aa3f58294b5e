"""Site selectors behind one interface (`Selector`): `ils` (blind), `oracle` (truth), `hda`.

`ils` and `oracle` are the baselines any HDA is judged against: blind landing at the
intended site, and perfect knowledge of the terrain (the upper bound). `hda` runs the
flight software's pipeline on the frames of the imaging window with navigation poses.
Only the oracle reads the truth; it is a baseline, not flight software.

Each selector registers in `SELECTORS` under its name, which a scenario's
``hda.selector`` (and ``lander mc --selectors``) names; `make_selector` builds it. The
scenario validates the name against `SELECTORS`, so this module sits beside the
scenario, below the world and the harness (which the world never imports): at run time
it imports only the flight software; the scenario and the terrain are handed in.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, ClassVar, Protocol

import cv2
import numpy as np

from hda.config import HdaConfig
from hda.network import ModelError
from hda.pipeline import HdaPipeline
from hda.registry import Registry
from hda.types import Frame, HdaResult
from sim.errors import InputError

if TYPE_CHECKING:  # annotations only: both import the scenario, which imports this
    from sim.scenario import ScenarioSpec
    from sim.world.terrain import Terrain

Reachable = Callable[[np.ndarray], tuple[bool, float]]

# The oracle keeps this far inside the safe region so that guidance's landing error
# (about a metre) cannot carry the footprint into a hazard.
_ORACLE_MARGIN_M = 1.5
# The oracle asks guidance about at most this many of the nearest safe sites.
_ORACLE_MAX_QUERIES = 40


@dataclass(frozen=True)
class Selection:
    """A selector's answer.

    Attributes:
        site_W: selected touchdown point on the ground in W, or None (no safe site).
        reason: why there is no site (None when there is one).
        sites: ranked candidate sites as plain dicts (for summary.json and the recording).
        compute_s: wall-clock compute time of the selection [s].
        hda_result: the HDA pipeline's result (hda selector only).
        reference_image: the frame the HDA's mask and sites refer to (hda selector only).
    """

    site_W: np.ndarray | None
    reason: str | None
    sites: list[dict] = field(default_factory=list)
    compute_s: float = 0.0
    hda_result: HdaResult | None = None
    reference_image: np.ndarray | None = None


class Selector(Protocol):
    """Chooses the landing site from the imaging window's frames.

    Attributes:
        name: the name it registers under (a scenario's ``hda.selector``).
        needs_frames: whether it looks at the frames (the camera renders only for those
            that do, or for a recording).
        needs_labels: whether its frames must carry the truth labels (labelling a frame
            costs about a third of rendering it; only perfect perception reads them).
    """

    name: ClassVar[str]
    needs_frames: ClassVar[bool]
    needs_labels: bool

    @classmethod
    def from_scenario(cls, spec: ScenarioSpec, terrain: Terrain) -> Selector:
        """The selector for a scenario flown over a terrain (the truth)."""
        ...

    def select(self, frames: list[Frame], reachable: Reachable) -> Selection:
        """The site, from the frames delivered and guidance's reachability."""
        ...


SELECTORS: Registry = Registry("selector")


@SELECTORS.register
class IlsSelector:
    """Blind: always the intended landing site."""

    name = "ils"
    needs_frames = False
    needs_labels = False

    @classmethod
    def from_scenario(cls, spec: ScenarioSpec, terrain: Terrain) -> IlsSelector:
        """The ILS selector has no settings."""
        return cls()

    def select(self, frames: list[Frame], reachable: Reachable) -> Selection:
        """The ILS, whatever the frames show."""
        site = np.zeros(3)
        return Selection(site, None, [{"rank": 1, "centre_m": site.tolist()}])


@SELECTORS.register
class OracleSelector:
    """Perfect knowledge: the truly safe site nearest the ILS that guidance can reach.

    Args:
        terrain: the truth.
        spec: the scenario (VFDE and tolerances).
    """

    name = "oracle"
    needs_frames = False  # it reads the truth
    needs_labels = False

    def __init__(self, terrain: Terrain, spec: ScenarioSpec):
        self.terrain = terrain
        self.spec = spec
        h = spec.hda
        self.safety = terrain.safety_map(
            spacing_m=0.5,
            vfde_m=h.vfde_m,
            max_slope_deg=min(h.max_slope_deg, spec.success.max_slope_deg),
            max_relief_m=min(h.max_hazard_height_m, spec.success.max_hazard_height_m),
        )

    @classmethod
    def from_scenario(cls, spec: ScenarioSpec, terrain: Terrain) -> OracleSelector:
        """The oracle of the scenario's tolerances over the true terrain."""
        return cls(terrain, spec)

    def select(self, frames: list[Frame], reachable: Reachable) -> Selection:
        """The nearest reachable safe cell, kept a margin inside the safe region."""
        t0 = time.perf_counter()
        sm = self.safety
        safe = sm.safe.astype(np.uint8)
        # Distance (m) from each safe cell to the nearest unsafe one.
        depth_m = cv2.distanceTransform(safe, cv2.DIST_L2, 5) * sm.spacing_m
        ok = depth_m >= _ORACLE_MARGIN_M
        rows, cols = np.nonzero(ok)
        if rows.size == 0:
            return Selection(
                None, "no truly safe site in the map", compute_s=time.perf_counter() - t0
            )
        x = sm.x0_m + cols * sm.spacing_m
        y = sm.y0_m + rows * sm.spacing_m
        order = np.argsort(np.hypot(x, y), kind="stable")
        for rank, i in enumerate(order[:_ORACLE_MAX_QUERIES]):
            site = np.array([x[i], y[i], float(self.terrain.elevation(x[i], y[i]))])
            feasible, propellant_kg = reachable(site)
            if feasible:
                entry = {
                    "rank": 1,
                    "centre_m": site.tolist(),
                    "propellant_kg": float(propellant_kg),
                    "queries": rank + 1,
                }
                return Selection(site, None, [entry], compute_s=time.perf_counter() - t0)
        return Selection(None, "no reachable safe site", compute_s=time.perf_counter() - t0)


@SELECTORS.register
class HdaSelector:
    """The HDA pipeline (flight software) on the imaging window's frames.

    Args:
        spec: the scenario; its ``hda`` section is the pipeline's configuration
            (`sim.scenario.HdaSpec.pipeline_config`).

    Raises:
        InputError: the network model is missing or unusable.
    """

    name = "hda"
    needs_frames = True

    def __init__(self, spec: ScenarioSpec):
        h = spec.hda
        self.config = self.pipeline_config(spec)
        self.needs_labels = self.config.detector == "labels"
        try:
            self.pipeline = HdaPipeline(self.config)
        except ModelError as e:  # a missing or unusable model file is bad input
            raise InputError(
                str(h.model_path or "hda.model_path"), "hda.model_path", str(e)
            ) from None

    @classmethod
    def from_scenario(cls, spec: ScenarioSpec, terrain: Terrain) -> HdaSelector:
        """The pipeline the scenario configures (the terrain is not flight software's)."""
        return cls(spec)

    @staticmethod
    def pipeline_config(spec: ScenarioSpec) -> HdaConfig:
        """The pipeline's configuration: the scenario's ``hda`` section, with its divert
        range (`ScenarioSpec.divert_range_m`: null is as far as the terrain has truth)."""
        return replace(spec.hda.pipeline_config(), max_divert_m=spec.divert_range_m())

    def select(self, frames: list[Frame], reachable: Reachable) -> Selection:
        """Run the pipeline; the best-ranked site, or why there is none."""
        t0 = time.perf_counter()
        result = self.pipeline.run(frames, reachable=reachable)
        compute_s = time.perf_counter() - t0
        sites = [site_to_dict(s) for s in result.sites]
        ref = result.diagnostics.ref_index
        image = frames[ref].image if 0 <= ref < len(frames) else None
        if not result.sites:
            return Selection(None, result.reason or "no site", sites, compute_s, result, image)
        site_W = np.asarray(result.sites[0].centre_W, float)
        return Selection(site_W, None, sites, compute_s, result, image)


@SELECTORS.register
class PerfectPerceptionSelector(HdaSelector):
    """The HDA pipeline on perfect perception: the frames' truth labels as its hazard map,
    whatever the scenario's detector (the rest of its ``hda`` section applies). The
    baseline that separates what perception loses from what site finding loses: in a
    campaign, ``--selectors ils,oracle,perfect_perception,hda`` flies blind, the truth's
    best, perfect perception and the scenario's detector side by side."""

    name = "perfect_perception"
    needs_frames = True

    @staticmethod
    def pipeline_config(spec: ScenarioSpec) -> HdaConfig:
        return replace(HdaSelector.pipeline_config(spec), detector="labels")


def site_to_dict(s) -> dict:
    """A `hda.types.Site` as plain JSON-ready data."""
    return {
        "rank": int(s.rank),
        "centre_m": [float(v) for v in s.centre_W],
        "area_m2": float(s.area_m2),
        "radius_m": float(s.radius_m),
        "slope_deg": float(s.slope_deg),
        "roughness_m": float(s.roughness_m),
        "roughness_rms_m": float(s.roughness_rms_m),
        "J": float(s.cost_J),
        "n_points": int(s.n_points),
        "cost_terms": {k: float(v) for k, v in s.cost_terms.items()},
        "propellant_kg": None if s.propellant_kg is None else float(s.propellant_kg),
    }


def make_selector(spec: ScenarioSpec, terrain: Terrain) -> Selector:
    """The selector the scenario asks for (``hda.selector``, validated against
    `SELECTORS` when the scenario loads)."""
    return SELECTORS.lookup(spec.hda.selector).from_scenario(spec, terrain)
