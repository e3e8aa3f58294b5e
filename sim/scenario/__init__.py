"""Scenario files: YAML in, frozen and validated spec out.

A scenario is a YAML mapping whose sections mirror `ScenarioSpec`. Every model rejects
unknown keys and is frozen after construction, so a typo fails loudly instead of being
silently ignored. Angles are degrees only in keys ending in ``_deg``; everything else is
SI. Load with `load_scenario`, which also applies ``--set dotted.key=value`` overrides
and a ``--seed``, and reports bad input as `sim.errors.InputError` (file, key path,
line); derive a spec from another with `updated`, which validates too.

Bad input is refused before any work starts: YAML past the parser limits (size, aliases,
nesting: `MAX_SCENARIO_BYTES` and the rest, in `sim.scenario.loading`), and, in
`check_files`, a run whose estimated cost (`estimate_run`: memory, physics and control
steps, rocks, craters) passes the budgets (`MEMORY_BUDGET_BYTES` and the rest, in
`sim.scenario.budgets`), a bad DEM or a bad network model.

Every field has a title and a description (unit and convention) for the JSON Schema
that editors read (`json_schema`, ``lander schema``, kept in
``scenarios/scenario.schema.json``); the model docstrings describe the sections.

Modules: `fields` (the strict base model, bounded numbers), `terrain_specs`,
`world_specs` (lighting, lander, camera, approach), `hda_spec` (site selection and the
HDA pipeline), `run_specs` (navigation, guidance, success, dispersions, faults, sim),
`spec` (`ScenarioSpec`, `json_schema`), `budgets`, `files` (`check_files`) and `loading`
(YAML, overrides, `load_scenario`, `updated`). Import from the package.
"""

from sim.scenario.budgets import (
    MAX_CONTROL_STEPS,
    MAX_CRATERS,
    MAX_PHYSICS_STEPS,
    MAX_RECORDED_STATES,
    MAX_ROCKS,
    MEMORY_BUDGET_BYTES,
    check_budgets,
    estimate_run,
)
from sim.scenario.files import check_files
from sim.scenario.hda_spec import HdaSpec
from sim.scenario.loading import (
    MAX_SCENARIO_BYTES,
    MAX_YAML_ALIASES,
    MAX_YAML_DEPTH,
    MAX_YAML_NODES,
    PATH_KEYS,
    apply_overrides,
    load_scenario,
    updated,
)
from sim.scenario.run_specs import (
    DispersionSpec,
    FaultSpec,
    GuidanceSpec,
    NavBiasStep,
    NavigationSpec,
    SimSpec,
    SuccessSpec,
)
from sim.scenario.spec import ScenarioSpec, json_schema
from sim.scenario.terrain_specs import (
    CraterSpec,
    DemSpec,
    HazardZone,
    PlacedCrater,
    PlacedRock,
    RockSpec,
    TerrainSpec,
)
from sim.scenario.world_specs import ApproachSpec, CameraSpec, LanderSpec, LightingSpec

__all__ = [
    "MAX_CONTROL_STEPS",
    "MAX_CRATERS",
    "MAX_PHYSICS_STEPS",
    "MAX_RECORDED_STATES",
    "MAX_ROCKS",
    "MAX_SCENARIO_BYTES",
    "MAX_YAML_ALIASES",
    "MAX_YAML_DEPTH",
    "MAX_YAML_NODES",
    "MEMORY_BUDGET_BYTES",
    "PATH_KEYS",
    "ApproachSpec",
    "CameraSpec",
    "CraterSpec",
    "DemSpec",
    "DispersionSpec",
    "FaultSpec",
    "GuidanceSpec",
    "HazardZone",
    "HdaSpec",
    "LanderSpec",
    "LightingSpec",
    "NavBiasStep",
    "NavigationSpec",
    "PlacedCrater",
    "PlacedRock",
    "RockSpec",
    "ScenarioSpec",
    "SimSpec",
    "SuccessSpec",
    "TerrainSpec",
    "apply_overrides",
    "check_budgets",
    "check_files",
    "estimate_run",
    "json_schema",
    "load_scenario",
    "updated",
]
