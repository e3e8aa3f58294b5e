"""The whole scenario: `ScenarioSpec`, its sections, and its JSON Schema."""

from __future__ import annotations

import hashlib
import json
from typing import Annotated

from pydantic import Field

from sim.scenario.fields import StrictSpec
from sim.scenario.hda_spec import HdaSpec
from sim.scenario.run_specs import (
    DispersionSpec,
    FaultSpec,
    GuidanceSpec,
    NavigationSpec,
    SimSpec,
    SuccessSpec,
)
from sim.scenario.terrain_specs import TerrainSpec
from sim.scenario.world_specs import ApproachSpec, CameraSpec, LanderSpec, LightingSpec


class ScenarioSpec(StrictSpec):
    """A whole scenario. Build with `load_scenario` (or `ScenarioSpec.model_validate`).

    Frames: W is the ILS frame, origin at the intended landing site on the surface, z up,
    x along the approach ground track, y completing a right-handed frame (left of the
    track looking downrange). B is the body frame, origin at the centre of mass, z_B along
    the thrust. C is the OpenCV camera frame (x right, y down, z along the optical axis).
    SI units; angles in degrees only in keys ending in _deg; quaternions (w, x, y, z).
    """

    name: str = Field(
        "unnamed",
        title="Scenario name",
        description="Name in summary.json, the recording id and campaign messages.",
    )
    description: str = Field(
        "",
        title="Scenario description",
        description="Free text; the simulation does not read it (it enters the spec's hash).",
    )
    seed: Annotated[int, Field(ge=0)] = Field(
        0,
        title="Random seed",
        description="Seed of the run's random streams (terrain, its texture, noise), an "
        "integer >= 0; lander run --seed replaces it, lander mc uses its campaign seed.",
    )
    terrain: TerrainSpec = Field(
        TerrainSpec(),
        title="Terrain",
        description="The terrain: procedural relief, craters and rocks, or an imported DEM.",
    )
    lighting: LightingSpec = Field(
        LightingSpec(), title="Lighting", description="The sun, fixed for the run."
    )
    lander: LanderSpec = Field(
        LanderSpec(), title="Lander", description="The vehicle: masses, engine, legs, hull."
    )
    camera: CameraSpec = Field(
        CameraSpec(),
        title="Camera",
        description="The descent camera: resolution, intrinsics and mounting in B.",
    )
    approach: ApproachSpec = Field(
        ApproachSpec(), title="Approach", description="The initial state in W at t = 0."
    )
    navigation: NavigationSpec = Field(
        NavigationSpec(),
        title="Navigation errors",
        description="Bias and noise of what the flight software knows of the state.",
    )
    hda: HdaSpec = Field(
        HdaSpec(),
        title="Site selection (HDA)",
        description="The selector, the imaging window and the HDA pipeline's settings.",
    )
    guidance: GuidanceSpec = Field(
        GuidanceSpec(),
        title="Guidance and control",
        description="Divert guidance and the controller.",
    )
    success: SuccessSpec = Field(
        SuccessSpec(),
        title="Landing success criteria",
        description="The limits the judge holds the touchdown against.",
    )
    dispersions: DispersionSpec = Field(
        DispersionSpec(),
        title="Monte Carlo dispersions",
        description="What lander mc draws per run (lander run ignores it).",
    )
    faults: FaultSpec = Field(
        FaultSpec(), title="Injected faults", description="Faults injected into the run."
    )
    sim: SimSpec = Field(
        SimSpec(), title="Simulation", description="Time step, time limit and recording."
    )

    def truth_reach_m(self) -> float:
        """The fine terrain's half width less the VFDE's radius: the farthest site centre
        from the ILS whose footprint the world has truth for (beyond it a landing cannot
        be judged)."""
        return self.terrain.fine_extent_m / 2.0 - self.hda.vfde_m / 2.0

    def divert_range_m(self) -> float:
        """The HDA's divert range: ``hda.max_divert_m``, or, when null, `truth_reach_m`."""
        return self.truth_reach_m() if self.hda.max_divert_m is None else self.hda.max_divert_m

    def sha256(self) -> str:
        """Hash of the resolved spec (canonical JSON), to tie results to their scenario."""
        blob = json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()


def json_schema() -> dict:
    """JSON Schema of the scenario file (for editors)."""
    schema = ScenarioSpec.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "Lander scenario"
    return schema
