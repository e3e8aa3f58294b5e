"""Scenario files: YAML in, frozen and validated spec out.

A scenario is a YAML mapping whose sections mirror `ScenarioSpec`. Every model rejects
unknown keys and is frozen after construction, so a typo fails loudly instead of being
silently ignored. Angles are degrees only in keys ending in ``_deg``; everything else is
SI. Load with `load_scenario`, which also applies ``--set dotted.key=value`` overrides
and reports bad input as `sim.errors.InputError` (file, key path, line).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from sim.errors import InputError

PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Vec3 = tuple[float, float, float]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------- terrain
class CraterSpec(_Spec):
    """Crater size-frequency distribution N(>D) = a_per_km2 * D^-b per km^2 (D in m).

    The default is the VIPER environmental specification, valid for D <= 80 m.
    """

    a_per_km2: NonNegFloat = 29174.0
    b: PosFloat = 1.92
    density_scale: NonNegFloat = Field(1.0, description="multiplies the SFD")
    d_min_m: PosFloat = 2.0
    d_max_m: PosFloat = 80.0
    fresh_fraction: Annotated[float, Field(ge=0, le=1)] = 0.3
    depth_ratio_fresh: PosFloat = Field(0.196, description="depth / D of fresh craters (Pike)")
    rim_ratio_fresh: NonNegFloat = Field(0.036, description="rim height / D of fresh craters")

    @model_validator(mode="after")
    def _check_range(self):
        if self.d_min_m >= self.d_max_m:
            raise ValueError("d_min_m must be below d_max_m")
        return self


class RockSpec(_Spec):
    """Golombek-Rapp rocks: cumulative fractional area F(D) = k exp(-q D), q = 1.79 + 0.152/k."""

    abundance_k: Annotated[float, Field(ge=0, le=0.5)] = 0.05
    d_min_m: PosFloat = 0.1
    d_max_m: PosFloat = 3.0
    height_ratio: Annotated[float, Field(gt=0, le=1)] = Field(
        0.5, description="exposed height / diameter"
    )
    geom_min_diameter_m: PosFloat = Field(
        0.5, description="rocks at least this wide are MuJoCo geoms; smaller ones are stamped"
    )
    ejecta_factor: NonNegFloat = Field(
        3.0, description="rock density multiplier on fresh craters' ejecta (1-2 radii)"
    )

    @model_validator(mode="after")
    def _check_range(self):
        if self.d_min_m >= self.d_max_m:
            raise ValueError("d_min_m must be below d_max_m")
        return self


class PlacedRock(_Spec):
    """A rock put at a given place, e.g. one at the ILS for a forced-hazard test."""

    x_m: float
    y_m: float
    diameter_m: PosFloat
    height_m: PosFloat | None = None


class PlacedCrater(_Spec):
    """A crater put at a given place (fresh shape unless ``fresh`` is false)."""

    x_m: float
    y_m: float
    diameter_m: PosFloat
    fresh: bool = True


class HazardZone(_Spec):
    """A disk with its own rock abundance and crater density (e.g. a rock field at the ILS)."""

    centre_m: tuple[float, float] = (0.0, 0.0)
    radius_m: PosFloat = 40.0
    rock_abundance_k: Annotated[float, Field(ge=0, le=0.5)] = 0.15
    crater_density_scale: NonNegFloat = 3.0


class DemSpec(_Spec):
    """An imported DEM: GeoTIFF (posting read from its tags unless given) or .npy."""

    path: str
    posting_m: PosFloat | None = Field(None, description="metres per pixel; required for .npy")
    ils_pixel: tuple[int, int] | None = Field(None, description="(row, col); default centre")
    add_rocks: bool = True


class TerrainSpec(_Spec):
    """The terrain: procedural (fBm relief, craters, rocks) or an imported DEM.

    Two nested heightfields: a fine one of ``fine_extent_m`` at ``fine_posting_m`` centred
    where the camera looks (the ILS), and a coarse one of ``extent_m`` around it.
    """

    source: Literal["procedural", "dem"] = "procedural"
    extent_m: PosFloat = 1200.0
    coarse_posting_m: PosFloat = 4.0
    fine_extent_m: PosFloat = 240.0
    fine_posting_m: Annotated[float, Field(gt=0, le=1.0)] = 0.25
    rms_slope_deg: Annotated[float, Field(ge=0, lt=45)] = 4.0
    hurst: Annotated[float, Field(gt=0, lt=1)] = 0.8
    craters: CraterSpec = CraterSpec()
    rocks: RockSpec = RockSpec()
    placed_rocks: tuple[PlacedRock, ...] = ()
    placed_craters: tuple[PlacedCrater, ...] = ()
    clear_radius_m: NonNegFloat = Field(
        0.0, description="no procedural rocks/craters within this radius of the ILS"
    )
    zone: HazardZone | None = Field(None, description="a hazard zone with its own densities")
    dem: DemSpec | None = None

    @model_validator(mode="after")
    def _check(self):
        if self.fine_extent_m > self.extent_m:
            raise ValueError("fine_extent_m must not exceed extent_m")
        if self.source == "dem" and self.dem is None:
            raise ValueError("source 'dem' needs a 'dem' section")
        return self


# --------------------------------------------------------------------------- lighting
class LightingSpec(_Spec):
    """The sun. Azimuth is measured in W from +x towards +y; direction is *towards* the sun."""

    sun_elevation_deg: Annotated[float, Field(gt=0, le=90)] = 30.0
    sun_azimuth_deg: Annotated[float, Field(ge=-360, le=360)] = 180.0
    shadows: bool = True


# --------------------------------------------------------------------------- lander
class LanderSpec(_Spec):
    """The vehicle (DESIGN.md section 4a defaults)."""

    dry_mass_kg: PosFloat = 700.0
    propellant_kg: NonNegFloat = 300.0
    thrust_max_N: PosFloat = 4500.0
    throttle_min: Annotated[float, Field(ge=0, le=1)] = 0.3
    throttle_max: Annotated[float, Field(gt=0, le=1)] = 1.0
    isp_s: PosFloat = 320.0
    torque_max_Nm: PosFloat = 500.0
    leg_radius_m: PosFloat = Field(2.0, description="horizontal distance COM axis to footpad")
    com_height_m: PosFloat = Field(1.3, description="COM height above the footpads")
    footpad_radius_m: PosFloat = 0.15
    body_radius_m: PosFloat = 0.8
    body_height_m: PosFloat = 1.4

    @model_validator(mode="after")
    def _check(self):
        if self.throttle_min > self.throttle_max:
            raise ValueError("throttle_min must not exceed throttle_max")
        return self


# --------------------------------------------------------------------------- camera
_PAPER_W, _PAPER_H, _PAPER_F = 2592, 1944, 7363.60


class CameraSpec(_Spec):
    """The descent camera, canted from the lander's nadir axis towards +x_B.

    Intrinsics default to the paper's (2592 x 1944, f = 7363.6 px) scaled to the
    resolution; give ``fx_px`` etc. to override. Principal point in OpenCV pixel
    coordinates (integer pixel centres).
    """

    width_px: Annotated[int, Field(gt=0, le=8192)] = _PAPER_W
    height_px: Annotated[int, Field(gt=0, le=8192)] = _PAPER_H
    fx_px: PosFloat | None = None
    fy_px: PosFloat | None = None
    cx_px: float | None = None
    cy_px: float | None = None
    cant_deg: Annotated[float, Field(ge=0, le=90)] = 45.0
    mount_B_m: Vec3 = Field((0.9, 0.0, 0.3), description="camera position in B")

    def K(self):  # noqa: N802 - K is the standard name of the intrinsic matrix
        """OpenCV intrinsic matrix for this resolution (3 x 3 nested lists)."""
        sx, sy = self.width_px / _PAPER_W, self.height_px / _PAPER_H
        fx = self.fx_px if self.fx_px is not None else _PAPER_F * sx
        fy = self.fy_px if self.fy_px is not None else _PAPER_F * sy
        cx = self.cx_px if self.cx_px is not None else (self.width_px - 1) / 2.0
        cy = self.cy_px if self.cy_px is not None else (self.height_px - 1) / 2.0
        return [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]


# --------------------------------------------------------------------------- approach
class ApproachSpec(_Spec):
    """Initial state in W (DESIGN.md section 4a).

    The default velocity adds 4 m/s cross-track to DESIGN's (7, 0, -7) m/s along the
    line of sight. Flying straight down the line of sight puts the ILS at the focus of
    expansion, where structure from motion sees no parallax: on nominal.yaml the
    triangulated points were 1.0 m (median) off the DEM; with the cross-track component,
    0.21 m (`tests/loop/test_hda_loop.py`, which prints both).
    """

    position_m: Vec3 = (-400.0, 0.0, 400.0)
    velocity_mps: Vec3 = (7.0, 4.0, -7.0)
    yaw_deg: float = 0.0
    angular_velocity_radps: Vec3 = (0.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _check(self):
        if self.position_m[2] <= 0:
            raise ValueError("position_m must start above the terrain (z > 0)")
        return self


# --------------------------------------------------------------------------- navigation
class NavigationSpec(_Spec):
    """Navigation errors: navigation = truth + bias + white noise (1-sigma)."""

    position_bias_m: Vec3 = (0.0, 0.0, 0.0)
    velocity_bias_mps: Vec3 = (0.0, 0.0, 0.0)
    position_noise_m: NonNegFloat = 0.0
    velocity_noise_mps: NonNegFloat = 0.0
    attitude_noise_deg: NonNegFloat = 0.0


# --------------------------------------------------------------------------- hda
class HdaSpec(_Spec):
    """Site selection: which selector, and the HDA pipeline's settings."""

    selector: Literal["ils", "oracle", "hda"] = "ils"
    detector: Literal["labels", "classical", "network"] = "labels"
    site_finder: Literal["quadtree", "distance"] = "distance"
    imaging_window_s: PosFloat = 5.0
    n_frames: Annotated[int, Field(ge=1, le=50)] = 3
    latency_s: NonNegFloat | None = Field(
        None, description="fixed selection latency; null = the pipeline's measured wall time"
    )
    budget_s: PosFloat = Field(10.0, description="the paper's HDA compute budget")
    vfde_m: PosFloat = 10.0
    safety_margin_m: NonNegFloat = 0.5
    max_slope_deg: Annotated[float, Field(gt=0, lt=90)] = 10.0
    max_hazard_height_m: PosFloat = 0.3
    max_sites: Annotated[int, Field(ge=1)] = 10
    sfm_features: Annotated[int, Field(ge=100, le=50000)] = Field(
        12000, description="ORB features of the reference frame (more: better slopes, slower)"
    )
    model_path: str | None = Field(None, description="ONNX model; null = the shipped one")
    network_safe_bias: float | None = Field(
        None,
        ge=-10.0,
        le=10.0,
        description="network operating point (safe-logit bias); null = the model's calibrated one",
    )
    network_full_resolution: bool = Field(
        False,
        description="run the network on the full frame, not resized to its 1024 px long side",
    )


# --------------------------------------------------------------------------- guidance
class GuidanceSpec(_Spec):
    """Divert guidance and control settings."""

    n_nodes: Annotated[int, Field(ge=5, le=200)] = 30
    replan_hz: PosFloat = 2.0
    control_hz: PosFloat = 50.0
    max_tilt_deg: Annotated[float, Field(gt=0, lt=90)] = 30.0
    glide_slope_deg: Annotated[float, Field(ge=0, lt=90)] = 10.0
    max_speed_mps: PosFloat = 30.0
    h_term_m: PosFloat = Field(12.0, description="terminal gate height above the site")
    v_td_mps: PosFloat = Field(0.9, description="terminal vertical descent speed")
    plan_thrust_margin: Annotated[float, Field(ge=0, lt=0.5)] = Field(
        0.15, description="fraction of max thrust the plan leaves to the feedback"
    )
    freeze_replan_s: NonNegFloat = Field(
        12.0, description="no re-plans in the plan's last seconds; the feedback finishes it"
    )
    plan_tilt_margin_deg: Annotated[float, Field(ge=0, lt=30)] = Field(
        5.0, description="how much narrower the plan's pointing cone is than the vehicle's"
    )


# --------------------------------------------------------------------------- success
class SuccessSpec(_Spec):
    """Landing success criteria (DESIGN.md section 5)."""

    max_tilt_deg: Annotated[float, Field(gt=0, le=90)] = 15.0
    max_vertical_speed_mps: PosFloat = 2.0
    max_horizontal_speed_mps: PosFloat = 1.0
    max_slope_deg: Annotated[float, Field(gt=0, lt=90)] = 10.0
    max_hazard_height_m: PosFloat = 0.3
    max_miss_m: PosFloat = 5.0
    settle_s: NonNegFloat = 3.0


# --------------------------------------------------------------------------- dispersions
Range = tuple[float, float]


class DispersionSpec(_Spec):
    """Monte Carlo dispersions (all off by default). Sigmas are 1-sigma, ranges uniform."""

    position_sigma_m: Vec3 = (0.0, 0.0, 0.0)
    velocity_sigma_mps: Vec3 = (0.0, 0.0, 0.0)
    nav_position_bias_sigma_m: NonNegFloat = 0.0
    nav_position_noise_m: NonNegFloat | None = None
    sun_elevation_deg: Range | None = None
    sun_azimuth_deg: Range | None = None
    terrain_seed: Literal["per_run", "fixed"] = "fixed"
    rock_abundance_k: Range | None = None
    crater_density_scale: Range | None = None
    thrust_error_sigma: NonNegFloat = 0.0
    isp_error_sigma: NonNegFloat = 0.0
    mass_error_sigma_kg: NonNegFloat = 0.0
    hda_latency_s: Range | None = None


# --------------------------------------------------------------------------- faults
class NavBiasStep(_Spec):
    """A navigation position bias that appears at ``t_s``."""

    t_s: NonNegFloat
    delta_m: Vec3


class FaultSpec(_Spec):
    """Injected faults (none by default)."""

    drop_frames: tuple[Annotated[int, Field(ge=0)], ...] = ()
    nav_bias_step: NavBiasStep | None = None
    thrust_scale: Annotated[float, Field(gt=0, le=2)] = 1.0
    hda_extra_latency_s: NonNegFloat = 0.0


# --------------------------------------------------------------------------- sim
class SimSpec(_Spec):
    """Simulation settings."""

    physics_dt_s: Annotated[float, Field(gt=0, le=0.02)] = 0.002
    max_time_s: PosFloat = 150.0
    record: bool = True
    record_hz: PosFloat = 10.0


class ScenarioSpec(_Spec):
    """A whole scenario. Build with `load_scenario` (or `ScenarioSpec.model_validate`)."""

    name: str = "unnamed"
    description: str = ""
    seed: Annotated[int, Field(ge=0)] = 0
    terrain: TerrainSpec = TerrainSpec()
    lighting: LightingSpec = LightingSpec()
    lander: LanderSpec = LanderSpec()
    camera: CameraSpec = CameraSpec()
    approach: ApproachSpec = ApproachSpec()
    navigation: NavigationSpec = NavigationSpec()
    hda: HdaSpec = HdaSpec()
    guidance: GuidanceSpec = GuidanceSpec()
    success: SuccessSpec = SuccessSpec()
    dispersions: DispersionSpec = DispersionSpec()
    faults: FaultSpec = FaultSpec()
    sim: SimSpec = SimSpec()

    def sha256(self) -> str:
        """Hash of the resolved spec (canonical JSON), to tie results to their scenario."""
        blob = json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()


# --------------------------------------------------------------------------- loading
def _line_index(text: str) -> dict[tuple, int]:
    """Map key paths to 1-based line numbers, from the YAML node tree."""
    index: dict[tuple, int] = {}

    def walk(node, path):
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                p = (*path, k.value)
                index[p] = k.start_mark.line + 1
                walk(v, p)
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                p = (*path, i)
                index[p] = v.start_mark.line + 1
                walk(v, p)

    try:
        walk(yaml.compose(text, Loader=yaml.SafeLoader), ())
    except yaml.YAMLError:
        pass
    return index


def _parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise InputError("--set", item, "expected dotted.key=value")
    key, raw = item.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise InputError("--set", key, "empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else raw
    except yaml.YAMLError as e:
        raise InputError("--set", key, f"bad value: {e}") from None
    return parts, value


def apply_overrides(data: dict, overrides: list[str] | tuple[str, ...]) -> tuple[dict, dict]:
    """Apply ``dotted.key=value`` overrides to a raw scenario mapping (values parsed as YAML).

    Returns the new mapping and a map from key path to the override string, so that a
    validation error on an overridden key can name ``--set`` as its source.
    """
    data = json.loads(json.dumps(data))  # deep copy of plain data
    sources = {}
    for item in overrides:
        parts, value = _parse_override(item)
        node = data
        for i, p in enumerate(parts[:-1]):
            nxt = node.get(p) if isinstance(node, dict) else None
            if nxt is None:
                nxt = {}
                node[p] = nxt
            elif not isinstance(nxt, dict):
                raise InputError("--set", ".".join(parts[: i + 1]), "is not a section")
            node = nxt
        node[parts[-1]] = value
        sources[tuple(parts)] = item
    return data, sources


def _validation_error(e: ValidationError, file: str, lines: dict, sources: dict) -> InputError:
    err = e.errors()[0]
    loc = tuple(x for x in err["loc"] if not (isinstance(x, str) and x.startswith("function-")))
    key = ".".join(str(x) for x in loc)
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    for n in range(len(loc), 0, -1):
        if loc[:n] in sources:
            return InputError("--set", key, msg)
    line = None
    for n in range(len(loc), 0, -1):
        if loc[:n] in lines:
            line = lines[loc[:n]]
            break
    return InputError(file, key, msg, line)


def load_scenario(path: str | Path | None, overrides=()) -> ScenarioSpec:
    """Load, override and validate a scenario file.

    Args:
        path: the YAML file, or None for the embedded defaults.
        overrides: ``dotted.key=value`` strings (values parsed as YAML scalars/lists).

    Raises:
        InputError: with file, key path and line, for any bad input.
    """
    file = str(path) if path is not None else "<defaults>"
    text = ""
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise InputError(file, "", "no such file")
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(file, "", f"cannot read: {e}") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            line = mark.line + 1 if mark is not None else None
            problem = getattr(e, "problem", None) or str(e)
            raise InputError(file, "", f"YAML syntax error: {problem}", line) from None
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise InputError(file, "", "the scenario must be a YAML mapping")
    else:
        data = {}
    data, sources = apply_overrides(data, list(overrides))
    try:
        spec = ScenarioSpec.model_validate(data)
    except ValidationError as e:
        raise _validation_error(e, file, _line_index(text), sources) from None
    if spec.terrain.dem is not None and path is not None:
        # Relative DEM paths are relative to the scenario file's folder.
        dem_path = Path(spec.terrain.dem.path)
        if not dem_path.is_absolute():
            dem = spec.terrain.dem.model_copy(update={"path": str(Path(path).parent / dem_path)})
            spec = spec.model_copy(update={"terrain": spec.terrain.model_copy(update={"dem": dem})})
    check_files(spec, file, _line_index(text))
    return spec


def check_files(spec: ScenarioSpec, file: str, lines: dict | None = None) -> None:
    """Check that the files a scenario names exist and are what they claim to be."""
    if spec.terrain.source != "dem" or spec.terrain.dem is None:
        return
    from sim.dem import read_dem_header  # local: only DEM scenarios need it

    key = ("terrain", "dem", "path")
    line = (lines or {}).get(key)
    try:
        read_dem_header(Path(spec.terrain.dem.path), spec.terrain.dem.posting_m)
    except (OSError, ValueError) as e:
        raise InputError(file, ".".join(key), str(e), line) from None


def json_schema() -> dict:
    """JSON Schema of the scenario file (for editors)."""
    schema = ScenarioSpec.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "Lander scenario"
    return schema
