"""Scenario files: YAML in, frozen and validated spec out.

A scenario is a YAML mapping whose sections mirror `ScenarioSpec`. Every model rejects
unknown keys and is frozen after construction, so a typo fails loudly instead of being
silently ignored. Angles are degrees only in keys ending in ``_deg``; everything else is
SI. Load with `load_scenario`, which also applies ``--set dotted.key=value`` overrides
and a ``--seed``, and reports bad input as `sim.errors.InputError` (file, key path,
line); derive a spec from another with `updated`, which validates too.

Bad input is refused before any work starts: YAML past the parser limits (size, aliases,
nesting: `MAX_SCENARIO_BYTES` and the rest), and, in `check_files`, a run whose
estimated cost (`estimate_run`: memory, physics and control steps, rocks, craters)
passes the budgets (`MEMORY_BUDGET_BYTES` and the rest, in one place below), a bad DEM
or a bad network model.

Every field has a title and a description (unit and convention) for the JSON Schema
that editors read (`json_schema`, ``lander schema``, kept in
``scenarios/scenario.schema.json``); the model docstrings describe the sections.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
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
    Procedural craters are drawn over the whole coarse extent; an imported DEM gets
    none (only its placed craters, which take the fresh shape ratios from here).
    """

    a_per_km2: NonNegFloat = Field(
        29174.0,
        title="SFD coefficient a",
        description="Coefficient a of the cumulative size-frequency distribution "
        "N(>D) = density_scale * a * D^-b: craters per km^2 wider than D, with D in metres.",
    )
    b: PosFloat = Field(
        1.92,
        title="SFD exponent b",
        description="Exponent b of N(>D) = density_scale * a * D^-b (dimensionless).",
    )
    density_scale: NonNegFloat = Field(
        1.0,
        title="Crater density scale",
        description="Multiplies the size-frequency distribution (dimensionless; 1 = VIPER, "
        "0 = no procedural craters).",
    )
    d_min_m: PosFloat = Field(
        2.0, title="Smallest crater diameter", description="Smallest procedural crater, m."
    )
    d_max_m: PosFloat = Field(
        80.0,
        title="Largest crater diameter",
        description="Largest procedural crater, m (above d_min_m; the VIPER SFD holds to 80 m).",
    )
    fresh_fraction: Annotated[float, Field(ge=0, le=1)] = Field(
        0.3,
        title="Fresh crater fraction",
        description="Fraction of procedural craters that are fresh (0 to 1); the others are "
        "degraded, with 20-70 % of the fresh depth and 0-50 % of the fresh rim (uniform).",
    )
    depth_ratio_fresh: PosFloat = Field(
        0.196,
        title="Fresh depth / diameter",
        description="Depth from rim crest to floor over rim-crest diameter of fresh craters "
        "(Pike 1977; dimensionless); a placed degraded crater gets 0.45 of it.",
    )
    rim_ratio_fresh: NonNegFloat = Field(
        0.036,
        title="Fresh rim height / diameter",
        description="Rim crest height above the surroundings over diameter of fresh craters "
        "(dimensionless); a placed degraded crater gets 0.25 of it.",
    )

    @model_validator(mode="after")
    def _check_range(self):
        if self.d_min_m >= self.d_max_m:
            raise ValueError("d_min_m must be below d_max_m")
        return self


class RockSpec(_Spec):
    """Golombek-Rapp rocks: cumulative fractional area F(D) = k exp(-q D), q = 1.79 + 0.152/k.

    Procedural rocks exist only inside the fine heightfield. Each rock is a
    half-ellipsoid (semi-axes D/2, D/2 and its height) on the bare surface at its centre.
    """

    abundance_k: Annotated[float, Field(ge=0, le=0.5)] = Field(
        0.05,
        title="Rock abundance k",
        description="Golombek-Rapp abundance k: the fractional area covered by rocks of all "
        "sizes, F(D) = k exp(-q D) with q = 1.79 + 0.152 / k and D in m (dimensionless, 0 to "
        "0.5; 0 = no procedural rocks). Outside a hazard zone, which has its own.",
    )
    d_min_m: PosFloat = Field(
        0.1, title="Smallest rock diameter", description="Smallest procedural rock, m."
    )
    d_max_m: PosFloat = Field(
        3.0,
        title="Largest rock diameter",
        description="Largest procedural rock, m (above d_min_m).",
    )
    height_ratio: Annotated[float, Field(gt=0, le=1)] = Field(
        0.5,
        title="Rock height / diameter",
        description="Exposed height over diameter of procedural rocks and of placed rocks "
        "without height_m (dimensionless, in (0, 1]).",
    )
    geom_min_diameter_m: PosFloat = Field(
        0.5,
        title="Smallest geom rock",
        description="Rocks at least this wide (m) are MuJoCo collision geoms (at most 3000: "
        "placed rocks first, then the largest); smaller ones are stamped into the fine "
        "heightfield.",
    )
    ejecta_factor: NonNegFloat = Field(
        3.0,
        title="Ejecta rock factor",
        description="Rock density multiplier on fresh craters' ejecta, the ring 1 to 2 crater "
        "radii from the centre (dimensionless; 1 or less = no extra rocks).",
    )

    @model_validator(mode="after")
    def _check_range(self):
        if self.d_min_m >= self.d_max_m:
            raise ValueError("d_min_m must be below d_max_m")
        return self


class PlacedRock(_Spec):
    """A rock put at a given place, e.g. one at the ILS for a forced-hazard test.

    Placed rocks are kept whatever ``clear_radius_m`` and ``source`` say.
    """

    x_m: float = Field(title="Rock x", description="x of the rock's centre in W, m.")
    y_m: float = Field(title="Rock y", description="y of the rock's centre in W, m.")
    diameter_m: PosFloat = Field(title="Rock diameter", description="Rock diameter, m.")
    height_m: PosFloat | None = Field(
        None,
        title="Rock height",
        description="Exposed height above the bare surface at its centre, m; null = "
        "terrain.rocks.height_ratio x diameter_m.",
    )


class PlacedCrater(_Spec):
    """A crater put at a given place (fresh shape unless ``fresh`` is false).

    Placed craters are kept whatever ``clear_radius_m`` and ``source`` say.
    """

    x_m: float = Field(title="Crater x", description="x of the crater's centre in W, m.")
    y_m: float = Field(title="Crater y", description="y of the crater's centre in W, m.")
    diameter_m: PosFloat = Field(
        title="Crater diameter", description="Rim-crest diameter of the crater, m."
    )
    fresh: bool = Field(
        True,
        title="Fresh crater",
        description="true: the fresh shape (terrain.craters depth_ratio_fresh and "
        "rim_ratio_fresh); false: degraded, with 0.45 of the fresh depth and 0.25 of the "
        "fresh rim.",
    )


class HazardZone(_Spec):
    """A disk with its own rock abundance and crater density (e.g. a rock field at the ILS)."""

    centre_m: tuple[float, float] = Field(
        (0.0, 0.0), title="Zone centre", description="(x, y) of the zone's centre in W, m."
    )
    radius_m: PosFloat = Field(40.0, title="Zone radius", description="Radius of the zone, m.")
    rock_abundance_k: Annotated[float, Field(ge=0, le=0.5)] = Field(
        0.15,
        title="Zone rock abundance k",
        description="Golombek-Rapp rock abundance k inside the zone, replacing "
        "terrain.rocks.abundance_k there (dimensionless, 0 to 0.5).",
    )
    crater_density_scale: NonNegFloat = Field(
        3.0,
        title="Zone crater density scale",
        description="Crater SFD multiplier inside the zone (dimensionless): when above "
        "terrain.craters.density_scale, extra procedural craters centred in the zone raise "
        "its density to this; when below, the zone has the background's craters.",
    )


class DemSpec(_Spec):
    """An imported DEM: any raster GDAL reads (GeoTIFF of any compression, PDS3 IMG, PDS4,
    ISIS2/3 cube, VICAR, ...) or a .npy array (`sim.world.dem`).

    A georeferenced raster needs a projected CRS in metres, north up with square pixels;
    its posting and map coordinates come from its transform, its GDAL scale and offset
    are applied (height = raw * scale + offset) and its nodata cells are holes. A raster
    without a CRS and a .npy are plain images whose posting is posting_m. Row 0 is the
    north edge (+y in W), columns run along +x (east); the heights (metres) are shifted
    so that the surface at the ILS is z = 0. The DEM must cover the fine heightfield
    (fine_extent_m) around the ILS; beyond its edge the coarse field repeats the edge
    heights. Holes are filled from the nearest valid cell for rendering and physics and
    marked unknown on the fine grid (Terrain.unknown_fine).
    """

    path: str = Field(
        title="DEM file",
        description="A raster GDAL reads (GeoTIFF/COG, PDS3 .img/.lbl, PDS4 .xml, ISIS .cub, "
        "VICAR, ENVI, EHdr, AAIGrid, HFA) or a .npy, of heights in metres after the file's "
        "scale and offset; a relative path is relative to the scenario file's folder (to the "
        "working directory when given with --set).",
    )
    posting_m: PosFloat | None = Field(
        None,
        title="DEM posting",
        description="Metres per pixel; required for a .npy and for a raster without a CRS; "
        "for a georeferenced raster null (its transform gives it) or equal to its posting.",
    )
    ils_pixel: tuple[int, int] | None = Field(
        None,
        title="ILS pixel",
        description="(row, col) of the ILS pixel in the file, row 0 at the top (north) edge; "
        "its centre becomes W's origin. At most one of ils_pixel and ils_map_m; both null = "
        "the centre pixel (rows // 2, cols // 2).",
    )
    ils_map_m: tuple[float, float] | None = Field(
        None,
        title="ILS map position",
        description="(easting, northing) of the ILS in the raster's projected CRS, m; it "
        "becomes W's origin. Georeferenced rasters only; at most one of ils_pixel and "
        "ils_map_m.",
    )
    add_rocks: bool = Field(
        True,
        title="Add procedural rocks",
        description="Add procedural rocks (terrain.rocks, and a zone's abundance) on the "
        "DEM's fine heightfield.",
    )

    @model_validator(mode="after")
    def _check(self):
        if self.ils_pixel is not None and self.ils_map_m is not None:
            raise ValueError("give ils_pixel or ils_map_m, not both")
        return self


class TerrainSpec(_Spec):
    """The terrain: procedural (fBm relief, craters, rocks) or an imported DEM.

    Two nested square heightfields centred on the ILS: a fine one of ``fine_extent_m`` at
    ``fine_posting_m`` (procedural rocks, cast shadows and truth labels live there) and a
    coarse one of ``extent_m`` at ``coarse_posting_m`` around it.
    """

    source: Literal["procedural", "dem"] = Field(
        "procedural",
        title="Terrain source",
        description="'procedural': fractal relief, procedural craters and rocks; 'dem': "
        "heights from the file in dem (no fractal relief or procedural craters; procedural "
        "rocks when dem.add_rocks).",
    )
    extent_m: PosFloat = Field(
        1200.0,
        title="Coarse extent",
        description="Side of the coarse square heightfield centred on the ILS, m (a whole "
        "number of coarse postings, an odd number of nodes).",
    )
    coarse_posting_m: PosFloat = Field(
        4.0, title="Coarse posting", description="Node spacing of the coarse heightfield, m."
    )
    fine_extent_m: PosFloat = Field(
        240.0,
        title="Fine extent",
        description="Side of the fine square heightfield centred on the ILS, m (at most "
        "extent_m); procedural rocks, cast shadows and the truth labels' hazards exist "
        "only inside it.",
    )
    fine_posting_m: Annotated[float, Field(gt=0, le=1.0)] = Field(
        0.25,
        title="Fine posting",
        description="Node spacing of the fine heightfield, m (at most 1).",
    )
    rms_slope_deg: Annotated[float, Field(ge=0, lt=45)] = Field(
        4.0,
        title="RMS slope",
        description="RMS slope of the fractal relief at a 1 m baseline (RMS height "
        "difference at 1 m lag, over the lag, along x or y), deg; procedural terrain only.",
    )
    hurst: Annotated[float, Field(gt=0, lt=1)] = Field(
        0.8,
        title="Hurst exponent",
        description="Hurst exponent H of the fractal (fBm) relief, in (0, 1): power spectrum "
        "~ k^-(2 + 2H); the amplitude comes from rms_slope_deg. Procedural terrain only.",
    )
    craters: CraterSpec = Field(
        CraterSpec(),
        title="Craters",
        description="Procedural crater population and the fresh crater shape.",
    )
    rocks: RockSpec = Field(
        RockSpec(),
        title="Rocks",
        description="Procedural rocks inside the fine heightfield; height_ratio and "
        "geom_min_diameter_m apply to placed rocks too.",
    )
    placed_rocks: tuple[PlacedRock, ...] = Field(
        (),
        max_length=10_000,
        title="Placed rocks",
        description="Rocks at given places, added to the others (at most 10000).",
    )
    placed_craters: tuple[PlacedCrater, ...] = Field(
        (),
        max_length=10_000,
        title="Placed craters",
        description="Craters at given places, added to the others (at most 10000).",
    )
    clear_radius_m: NonNegFloat = Field(
        0.0,
        title="Clear radius",
        description="Procedural rocks whose disc, and procedural craters whose disc of 1.5 "
        "crater radii, would reach within this distance of the ILS are left out, m; 0 = "
        "none.",
    )
    zone: HazardZone | None = Field(
        None,
        title="Hazard zone",
        description="A disc with its own rock abundance and crater density; null = none.",
    )
    dem: DemSpec | None = Field(
        None,
        title="Imported DEM",
        description="The DEM file; required when source is 'dem', unused otherwise.",
    )

    @model_validator(mode="after")
    def _check(self):
        if self.fine_extent_m > self.extent_m:
            raise ValueError("fine_extent_m must not exceed extent_m")
        if self.source == "dem" and self.dem is None:
            raise ValueError("source 'dem' needs a 'dem' section")
        return self


# --------------------------------------------------------------------------- lighting
class LightingSpec(_Spec):
    """The sun, fixed for the run. Azimuth is measured in W from +x towards +y
    (counter-clockwise seen from above); the direction is *towards* the sun.

    Cast shadows are computed on the fine heightfield only; the coarse one is lit but
    casts and receives none.
    """

    sun_elevation_deg: Annotated[float, Field(gt=0, le=90)] = Field(
        30.0,
        title="Sun elevation",
        description="Sun elevation above W's horizontal x-y plane, deg, in (0, 90].",
    )
    sun_azimuth_deg: Annotated[float, Field(ge=-360, le=360)] = Field(
        180.0,
        title="Sun azimuth",
        description="Azimuth of the direction towards the sun in W, deg: 0 along +x "
        "(downrange, ahead of the lander: the camera looks towards the sun), increasing towards "
        "+y (counter-clockwise seen from above): 90 = sun on the +y side (left of the track, "
        "shadows fall towards -y), 180 = behind the lander (-x), 270 or -90 = the -y side.",
    )
    shadows: bool = Field(
        True,
        title="Cast shadows",
        description="Cast shadows of the true surface on the fine heightfield: baked into the "
        "terrain texture and the SHADOW class of the truth labels. false: neither (the "
        "surface is still shaded by the sun's direction).",
    )


# --------------------------------------------------------------------------- lander
class LanderSpec(_Spec):
    """The vehicle (DESIGN.md section 4a defaults). B: origin at the centre of mass, z_B
    along the main-engine thrust (up when upright)."""

    dry_mass_kg: PosFloat = Field(700.0, title="Dry mass", description="Mass with empty tanks, kg.")
    propellant_kg: NonNegFloat = Field(
        300.0,
        title="Propellant",
        description="Propellant on board at t = 0, kg; the engine stops when it is spent.",
    )
    thrust_max_N: PosFloat = Field(
        4500.0,
        title="Rated thrust",
        description="Rated main-engine thrust along +z_B, N: the engine is off or between "
        "throttle_min and throttle_max times this.",
    )
    throttle_min: Annotated[float, Field(ge=0, le=1)] = Field(
        0.3,
        title="Minimum throttle",
        description="Lowest running thrust as a fraction of thrust_max_N (0 to 1); a command "
        "below half of it shuts the engine off.",
    )
    throttle_max: Annotated[float, Field(gt=0, le=1)] = Field(
        1.0,
        title="Maximum throttle",
        description="Highest thrust as a fraction of thrust_max_N, in (0, 1], at least "
        "throttle_min.",
    )
    isp_s: PosFloat = Field(
        320.0,
        title="Specific impulse",
        description="Specific impulse, s: propellant flow = thrust / (isp_s x 9.80665 m/s^2).",
    )
    torque_max_Nm: PosFloat = Field(
        500.0,
        title="Attitude torque limit",
        description="Attitude-control torque limit about each body axis (x_B, y_B, z_B), N m.",
    )
    leg_radius_m: PosFloat = Field(
        2.0,
        title="Leg radius",
        description="Horizontal distance from the z_B axis to each footpad centre, m; four "
        "legs at 45, 135, 225 and 315 deg from +x_B. The judged footprint has a radius of "
        "this plus two footpad radii.",
    )
    com_height_m: PosFloat = Field(
        1.3,
        title="Centre of mass height",
        description="Height of the centre of mass above the bottom of the footpads when "
        "upright, m.",
    )
    footpad_radius_m: PosFloat = Field(
        0.15, title="Footpad radius", description="Radius of each spherical footpad, m."
    )
    body_radius_m: PosFloat = Field(
        0.8,
        title="Hull radius",
        description="Radius of the cylindrical hull, m; the inertia is that of a solid "
        "cylinder of this radius and body_height_m holding the whole mass (legs massless).",
    )
    body_height_m: PosFloat = Field(
        1.4,
        title="Hull height",
        description="Height of the cylindrical hull, centred on the centre of mass, m.",
    )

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
    coordinates (integer pixel centres). C is OpenCV's camera frame: x right, y down,
    z along the optical axis; image right is -y_B.
    """

    width_px: Annotated[int, Field(gt=0, le=8192)] = Field(
        _PAPER_W, title="Image width", description="Image width, px (1 to 8192)."
    )
    height_px: Annotated[int, Field(gt=0, le=8192)] = Field(
        _PAPER_H, title="Image height", description="Image height, px (1 to 8192)."
    )
    fx_px: PosFloat | None = Field(
        None,
        title="Focal length x",
        description="Focal length along x_C, px; null = 7363.6 x width_px / 2592.",
    )
    fy_px: PosFloat | None = Field(
        None,
        title="Focal length y",
        description="Focal length along y_C, px; null = 7363.6 x height_px / 1944.",
    )
    cx_px: float | None = Field(
        None,
        title="Principal point x",
        description="Principal point column in OpenCV pixel coordinates (pixel centres at "
        "integers, x right), px; null = (width_px - 1) / 2.",
    )
    cy_px: float | None = Field(
        None,
        title="Principal point y",
        description="Principal point row in OpenCV pixel coordinates (pixel centres at "
        "integers, y down), px; null = (height_px - 1) / 2.",
    )
    cant_deg: Annotated[float, Field(ge=0, le=90)] = Field(
        45.0,
        title="Camera cant",
        description="Angle of the optical axis z_C from the nadir (-z_B) towards +x_B, deg "
        "(0 to 90); 45 looks at the ILS from the default approach.",
    )
    mount_B_m: Vec3 = Field(
        (0.9, 0.0, 0.3),
        title="Camera position",
        description="Position of the camera centre in B (origin at the centre of mass), m.",
    )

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
    """Initial state in W (DESIGN.md section 4a): upright, at t = 0.

    The default velocity adds 4 m/s cross-track to DESIGN's (7, 0, -7) m/s along the
    line of sight. Flying straight down the line of sight puts the ILS at the focus of
    expansion, where structure from motion sees no parallax: on nominal.yaml the
    triangulated points were 1.0 m (median) off the DEM; with the cross-track component,
    0.21 m (`tests/loop/test_hda_loop.py`, which prints both).
    """

    position_m: Vec3 = Field(
        (-400.0, 0.0, 400.0),
        title="Initial position",
        description="Centre of mass position in W at t = 0, m (z > 0); the default is 400 m "
        "up and 400 m before the ILS along the track (566 m slant range).",
    )
    velocity_mps: Vec3 = Field(
        (7.0, 4.0, -7.0),
        title="Initial velocity",
        description="Centre of mass velocity in W at t = 0, m/s; the default is (7, 0, -7) "
        "along the line of sight to the ILS plus 4 m/s cross-track (+y), for parallax.",
    )
    yaw_deg: float = Field(
        0.0,
        title="Initial yaw",
        description="Heading: rotation of B about z_W from +x towards +y, deg (0: +x_B and "
        "the camera face downrange); q_WB = (cos(yaw/2), 0, 0, sin(yaw/2)) as (w, x, y, z).",
    )
    angular_velocity_radps: Vec3 = Field(
        (0.0, 0.0, 0.0),
        title="Initial angular velocity",
        description="Angular velocity in B at t = 0, rad/s.",
    )

    @model_validator(mode="after")
    def _check(self):
        if self.position_m[2] <= 0:
            raise ValueError("position_m must start above the terrain (z > 0)")
        return self


# --------------------------------------------------------------------------- navigation
class NavigationSpec(_Spec):
    """Navigation errors: navigation = truth + bias + white noise (1-sigma).

    Guidance and the HDA's camera poses see only the navigation state; the noise is drawn
    at every control step (``guidance.control_hz``).
    """

    position_bias_m: Vec3 = Field(
        (0.0, 0.0, 0.0),
        title="Position bias",
        description="Constant error of the navigation position, in W, m.",
    )
    velocity_bias_mps: Vec3 = Field(
        (0.0, 0.0, 0.0),
        title="Velocity bias",
        description="Constant error of the navigation velocity, in W, m/s.",
    )
    position_noise_m: NonNegFloat = Field(
        0.0,
        title="Position noise",
        description="1-sigma white noise on each W axis of the navigation position, m.",
    )
    velocity_noise_mps: NonNegFloat = Field(
        0.0,
        title="Velocity noise",
        description="1-sigma white noise on each W axis of the navigation velocity, m/s.",
    )
    attitude_noise_deg: NonNegFloat = Field(
        0.0,
        title="Attitude noise",
        description="1-sigma white noise of a small rotation about each body axis composed "
        "with the true attitude (q_WB x dq, in B), deg.",
    )


# --------------------------------------------------------------------------- hda
class HdaSpec(_Spec):
    """Site selection: which selector, and the HDA pipeline's settings.

    Frames are taken in the imaging window from t = 0; when it closes the selector runs,
    and its site is handed to guidance after the selection latency.
    """

    selector: Literal["ils", "oracle", "hda"] = Field(
        "ils",
        title="Site selector",
        description="'ils': land blind at the ILS; 'oracle': the truly safe site nearest the "
        "ILS that guidance can reach (from the truth: the upper bound); 'hda': the HDA "
        "pipeline on the imaging window's frames.",
    )
    detector: Literal["labels", "classical", "network"] = Field(
        "labels",
        title="Hazard detector",
        description="Detector of the 'hda' selector: 'labels' (the truth label image: "
        "perfect perception), 'classical' (image processing) or 'network' (the ONNX hazard "
        "network).",
    )
    site_finder: Literal["quadtree", "distance"] = Field(
        "distance",
        title="Site finder",
        description="How the 'hda' selector finds hazard-free regions in the mask: "
        "'distance' (distance transform) or 'quadtree' (the paper's).",
    )
    imaging_window_s: PosFloat = Field(
        5.0,
        title="Imaging window",
        description="Length of the imaging window from t = 0, s: the lander holds its "
        "approach while n_frames frames are taken evenly over it; the selector runs when it "
        "closes.",
    )
    n_frames: Annotated[int, Field(ge=1, le=50)] = Field(
        3,
        title="Frames",
        description="Frames in the imaging window (1 to 50), the first at t = 0 and the last "
        "at imaging_window_s; the 'hda' selector needs at least 2.",
    )
    latency_s: NonNegFloat | None = Field(
        None,
        title="Selection latency",
        description="Simulated selection latency, s: the site is applied this long after the "
        "window closes, the lander flying on towards the ILS meanwhile; null = the "
        "selector's measured wall time (machine-dependent).",
    )
    budget_s: PosFloat = Field(
        10.0,
        title="HDA budget",
        description="HDA time budget, s (the paper's 10 s): a selection whose latency is "
        "longer is discarded and the lander keeps the ILS.",
    )
    vfde_m: PosFloat = Field(
        10.0,
        title="VFDE diameter",
        description="Vehicle footprint plus GNC dispersion: the smallest safe diameter, m. "
        "The 'hda' sites must hold it; the oracle and the judge's truly-safe check use a "
        "disc of this diameter.",
    )
    safety_margin_m: NonNegFloat = Field(
        0.5,
        title="Safety margin",
        description="Clearance around detected hazards, m: the 'hda' hazard mask is dilated "
        "by it (converted to pixels at the image centre).",
    )
    max_slope_deg: Annotated[float, Field(gt=0, lt=90)] = Field(
        10.0,
        title="Slope tolerance",
        description="Largest slope of a site's fitted plane for the 'hda' selector, deg; the "
        "oracle uses the smaller of this and success.max_slope_deg.",
    )
    max_hazard_height_m: PosFloat = Field(
        0.3,
        title="Roughness tolerance",
        description="Roughness tolerance of the 'hda' selector, m: the RMS residual of a "
        "site's 3D points about its plane (the paper's hazard height); the oracle's relief "
        "limit is the smaller of this and success.max_hazard_height_m.",
    )
    max_sites: Annotated[int, Field(ge=1)] = Field(
        10,
        title="Most sites",
        description="Most ranked sites the 'hda' selector returns; rank 1 is flown.",
    )
    sfm_features: Annotated[int, Field(ge=100, le=50000)] = Field(
        12000,
        title="SfM features",
        description="Most ORB keypoints the 'hda' structure from motion takes in the "
        "reference frame (the last delivered), inside the candidate sites, spread over an "
        "8 x 6 grid of the image (more: better slopes, slower).",
    )
    model_path: str | None = Field(
        None,
        title="Network model",
        description="ONNX model of detector 'network'; a relative path is relative to the "
        "scenario file's folder (to the working directory when given with --set); null = "
        "the shipped hda/models/hazard_mnv2.onnx.",
    )
    network_safe_bias: float | None = Field(
        None,
        ge=-10.0,
        le=10.0,
        title="Network safe bias",
        description="Network operating point, in logits: subtracted from the safe logit "
        "before the argmax (larger: fewer, surer safe pixels); null = the model's "
        "calibrated one.",
    )
    network_full_resolution: bool = Field(
        False,
        title="Network at full resolution",
        description="Run the network on the full frame instead of resized to the long side "
        "it was trained at (1024 px for the shipped model); slower.",
    )


# --------------------------------------------------------------------------- guidance
class GuidanceSpec(_Spec):
    """Divert guidance and control settings (the controller flies the full vehicle; the
    planner plans with the margins below)."""

    n_nodes: Annotated[int, Field(ge=5, le=200)] = Field(
        30,
        title="Plan intervals",
        description="Intervals of the divert plan, each a constant thrust (5 to 200).",
    )
    replan_hz: PosFloat = Field(
        2.0, title="Re-plan rate", description="Re-planning rate in the powered descent, Hz."
    )
    control_hz: PosFloat = Field(
        50.0,
        title="Control rate",
        description="Rate of navigation, guidance and control, Hz: each command is held for "
        "round(1 / (control_hz x sim.physics_dt_s)) physics steps.",
    )
    max_tilt_deg: Annotated[float, Field(gt=0, lt=90)] = Field(
        30.0,
        title="Thrust cone",
        description="Half-angle of the thrust pointing cone about +z_W, deg.",
    )
    glide_slope_deg: Annotated[float, Field(ge=0, lt=90)] = Field(
        10.0,
        title="Glide slope",
        description="The plan keeps the lander at least this elevation above the horizon "
        "seen from the landing point, deg.",
    )
    max_speed_mps: PosFloat = Field(
        30.0, title="Speed limit", description="Speed limit of the plan, m/s."
    )
    h_term_m: PosFloat = Field(
        12.0,
        title="Terminal gate height",
        description="Height of the terminal gate above the centre of mass's touchdown point "
        "(site + com_height_m), m; below it the lander descends vertically at v_td_mps.",
    )
    v_td_mps: PosFloat = Field(
        0.9,
        title="Terminal descent speed",
        description="Vertical descent speed from the terminal gate to touchdown (positive "
        "down), m/s.",
    )
    plan_thrust_margin: Annotated[float, Field(ge=0, lt=0.5)] = Field(
        0.15,
        title="Plan thrust margin",
        description="Fraction of the maximum thrust the plan leaves to the feedback (0 to "
        "0.5): the planner plans with (1 - this) x the maximum.",
    )
    freeze_replan_s: NonNegFloat = Field(
        12.0,
        title="Re-plan freeze",
        description="No re-plans when less than this is left of the plan, s; the feedback "
        "finishes it.",
    )
    plan_tilt_margin_deg: Annotated[float, Field(ge=0, lt=30)] = Field(
        5.0,
        title="Plan tilt margin",
        description="How much narrower the plan's pointing cone is than max_tilt_deg, deg.",
    )


# --------------------------------------------------------------------------- success
class SuccessSpec(_Spec):
    """Landing success criteria (DESIGN.md section 5), judged by physics and the truth.

    The footprint is a disc of radius leg_radius_m + 2 footpad_radius_m under the
    centre of mass after settling, its slope and relief taken about a total-least-squares
    plane.
    """

    max_tilt_deg: Annotated[float, Field(gt=0, le=90)] = Field(
        15.0,
        title="Tilt limit",
        description="Largest angle of z_B from +z_W after settling, deg ('tipped_over').",
    )
    max_vertical_speed_mps: PosFloat = Field(
        2.0,
        title="Vertical speed limit",
        description="Largest downward speed of the centre of mass at first contact, m/s "
        "('hard_landing').",
    )
    max_horizontal_speed_mps: PosFloat = Field(
        1.0,
        title="Horizontal speed limit",
        description="Largest horizontal speed of the centre of mass at first contact, m/s "
        "('lateral_speed').",
    )
    max_slope_deg: Annotated[float, Field(gt=0, lt=90)] = Field(
        10.0,
        title="Slope limit",
        description="Largest true slope under the footprint, deg ('slope_exceeded'); also "
        "the truly-safe limit of the selected site and the SLOPE class of the truth labels.",
    )
    max_hazard_height_m: PosFloat = Field(
        0.3,
        title="Hazard height limit",
        description="Largest true relief (above or below the plane) or rock height under the "
        "footprint, m; a rock the lander touched counts, and so does any part but a footpad "
        "touching the ground ('hazard_under_footprint'). Also the selected site's "
        "truly-safe limit.",
    )
    max_miss_m: PosFloat = Field(
        5.0,
        title="Miss limit",
        description="Largest horizontal distance from the selected site (the ILS when there is "
        "none) to the centre of mass at first contact, m ('missed_site').",
    )
    settle_s: NonNegFloat = Field(
        3.0,
        title="Settling time",
        description="Simulated time after first contact before the landing is judged, s.",
    )


# --------------------------------------------------------------------------- dispersions
Range = tuple[float, float]


class DispersionSpec(_Spec):
    """Monte Carlo dispersions (all off by default). Sigmas are 1-sigma, ranges uniform.

    Only ``lander mc`` draws them, per run; ``lander run`` flies the nominal. Vehicle
    errors belong to the truth: guidance keeps flying the nominal vehicle.
    """

    position_sigma_m: Vec3 = Field(
        (0.0, 0.0, 0.0),
        title="Initial position sigma",
        description="1-sigma Gaussian offset per W axis of approach.position_m, m.",
    )
    velocity_sigma_mps: Vec3 = Field(
        (0.0, 0.0, 0.0),
        title="Initial velocity sigma",
        description="1-sigma Gaussian offset per W axis of approach.velocity_mps, m/s.",
    )
    nav_position_bias_sigma_m: NonNegFloat = Field(
        0.0,
        title="Navigation bias sigma",
        description="1-sigma Gaussian offset on each W axis of navigation.position_bias_m, m.",
    )
    nav_position_noise_m: NonNegFloat | None = Field(
        None,
        title="Navigation noise level",
        description="navigation.position_noise_m of every run (a level, not a draw), m; "
        "null = the scenario's.",
    )
    sun_elevation_deg: Range | None = Field(
        None,
        title="Sun elevation range",
        description="[low, high] of lighting.sun_elevation_deg, deg; null = not dispersed.",
    )
    sun_azimuth_deg: Range | None = Field(
        None,
        title="Sun azimuth range",
        description="[low, high] of lighting.sun_azimuth_deg (from +x towards +y, towards the "
        "sun), deg; null = not dispersed.",
    )
    terrain_seed: Literal["per_run", "fixed"] = Field(
        "fixed",
        title="Terrain per run",
        description="'per_run': each run draws its own terrain seed; 'fixed': every run flies "
        "the terrain of the campaign seed.",
    )
    rock_abundance_k: Range | None = Field(
        None,
        title="Rock abundance range",
        description="[low, high] of terrain.rocks.abundance_k (dimensionless); null = not "
        "dispersed.",
    )
    crater_density_scale: Range | None = Field(
        None,
        title="Crater density range",
        description="[low, high] of terrain.craters.density_scale (dimensionless); null = "
        "not dispersed.",
    )
    thrust_error_sigma: NonNegFloat = Field(
        0.0,
        title="Thrust error sigma",
        description="1-sigma relative thrust error (dimensionless): the engine delivers "
        "(1 + error) x the commanded thrust.",
    )
    isp_error_sigma: NonNegFloat = Field(
        0.0,
        title="Isp error sigma",
        description="1-sigma relative Isp error (dimensionless): true Isp = lander.isp_s x "
        "(1 + error).",
    )
    mass_error_sigma_kg: NonNegFloat = Field(
        0.0,
        title="Dry mass error sigma",
        description="1-sigma error of the true dry mass, kg.",
    )
    hda_latency_s: Range | None = Field(
        None,
        title="Selection latency range",
        description="[low, high] of hda.latency_s, s; null = not dispersed.",
    )


# --------------------------------------------------------------------------- faults
class NavBiasStep(_Spec):
    """A navigation position bias that appears at ``t_s``."""

    t_s: NonNegFloat = Field(
        title="Step time", description="Simulation time at which the bias appears, s."
    )
    delta_m: Vec3 = Field(
        title="Bias step",
        description="Position bias added from t_s on (to navigation.position_bias_m), in W, m.",
    )


class FaultSpec(_Spec):
    """Injected faults (none by default)."""

    drop_frames: tuple[Annotated[int, Field(ge=0)], ...] = Field(
        (),
        title="Dropped frames",
        description="Indices of imaging-window frames (0 = the first) that never reach the "
        "selector.",
    )
    nav_bias_step: NavBiasStep | None = Field(
        None,
        title="Navigation bias step",
        description="A navigation position bias that appears during the run; null = none.",
    )
    thrust_scale: Annotated[float, Field(gt=0, le=2)] = Field(
        1.0,
        title="Thrust scale",
        description="True over commanded thrust for the whole run (dimensionless, in (0, 2]); "
        "guidance does not know it.",
    )
    hda_extra_latency_s: NonNegFloat = Field(
        0.0,
        title="Extra selection latency",
        description="Added to the selection latency (fixed or measured), s.",
    )


# --------------------------------------------------------------------------- sim
class SimSpec(_Spec):
    """Simulation settings."""

    physics_dt_s: Annotated[float, Field(gt=0, le=0.02)] = Field(
        0.002, title="Physics time step", description="MuJoCo time step, s (at most 0.02)."
    )
    max_time_s: PosFloat = Field(
        150.0,
        title="Time limit",
        description="Simulated time at which an unfinished run stops ('timeout'), s.",
    )
    record: bool = Field(
        True,
        title="Write a recording",
        description="Write the rerun recording run.rrd into the run's output folder.",
    )
    record_hz: PosFloat = Field(
        10.0,
        title="Recording rate",
        description="Rate of the recording's state logging, in simulated time, Hz.",
    )


class ScenarioSpec(_Spec):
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

    def sha256(self) -> str:
        """Hash of the resolved spec (canonical JSON), to tie results to their scenario."""
        blob = json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()


# --------------------------------------------------------------------------- budgets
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
_ROCK_NODE_BYTES = 24.0  # a fine node under a rock's disc (stamping, sim.world.terrain._rock_caps)
_CRATER_BYTES = 100.0  # a crater's truth record


def _side_nodes(extent_m: float, posting_m: float) -> float:
    """Nodes along one side of `sim.world.terrain.centred_grid` (a float: it may be huge)."""
    half = extent_m / (2.0 * posting_m)
    half = max(1.0, float(round(half))) if half < 1e15 else half
    return 2.0 * half + 1.0


def _power(x: float, y: float) -> float:
    """x ** y for x > 0, inf where it overflows."""
    e = y * math.log(x)
    return math.inf if e > 700 else math.exp(e)


def _rock_estimate(t: TerrainSpec, fine_side_m: float) -> tuple[float, float]:
    """Expected rocks (procedural and placed) and fine nodes under their discs.

    The procedural count is the Golombek-Rapp number density (`sim.world.terrain`'s rock
    table) over the fine area, the zone's abundance over its disc, plus fresh craters'
    ejecta.
    """
    from sim.world.terrain import rock_table  # local: sim.world.terrain imports this module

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
    camera = spec.hda.selector == "hda" or s.record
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


# --------------------------------------------------------------------------- YAML limits
# A scenario is a few hundred lines. These bound what a broken or hostile file can ask of
# the YAML parser before anything is built: a "billion laughs" of nested aliases is a few
# hundred bytes that expand to billions of nodes (which the overrides' copy and the
# validation would walk), and libyaml's composer recurses (100000 nested brackets crash
# the interpreter). Checked on the parser's event stream, before any node is built.
MAX_SCENARIO_BYTES = 4 * 2**20  # 10000 placed rocks plus 10000 placed craters: about 1 MB
MAX_YAML_ALIASES = 100
MAX_YAML_NODES = 250_000  # after alias expansion; both placed lists full: about 160000
MAX_YAML_DEPTH = 32  # the schema nests 4 deep
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when there is one


def _check_yaml_size(text: str, source: str) -> None:
    """Refuse YAML past the limits above, counting on the event stream (iterative)."""
    anchors: dict[str, int] = {}  # anchor -> expanded node count
    open_at: list[tuple[str | None, int]] = []  # open collections: (anchor, count at start)
    total = aliases = 0
    for event in yaml.parse(text, Loader=_LOADER):
        line = event.start_mark.line + 1
        if isinstance(event, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_YAML_ALIASES:
                raise InputError(source, "", f"more than {MAX_YAML_ALIASES} YAML aliases", line)
            total += anchors.get(event.anchor, 1)
        elif isinstance(event, yaml.ScalarEvent):
            total += 1
            if event.anchor:
                anchors[event.anchor] = 1
        elif isinstance(event, yaml.CollectionStartEvent):
            open_at.append((event.anchor, total))
            total += 1
            if len(open_at) > MAX_YAML_DEPTH:
                raise InputError(source, "", f"YAML nested deeper than {MAX_YAML_DEPTH}", line)
        elif isinstance(event, yaml.CollectionEndEvent):
            anchor, start = open_at.pop()
            if anchor:
                anchors[anchor] = total - start
        if total > MAX_YAML_NODES:
            raise InputError(
                source, "", f"YAML expands to more than {MAX_YAML_NODES} nodes (aliases)", line
            )


def _parse_yaml(text: str, source: str) -> tuple[Any, yaml.Node | None]:
    """The data and the node tree of one YAML document, within the limits above.

    Raises:
        InputError: a syntax error (with its line) or a document past the limits.
    """
    try:
        _check_yaml_size(text, source)
        loader = _LOADER(text)
        try:
            node = loader.get_single_node()
            data = None if node is None else loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        problem = getattr(e, "problem", None) or str(e)
        raise InputError(source, "", f"YAML syntax error: {problem}", line) from None
    return data, node


def _line_index(root: yaml.Node | None) -> dict[tuple, int]:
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

    walk(root, ())
    return index


def _copy(data: Any) -> Any:
    """A deep copy of plain YAML data that shares nothing (aliases become copies)."""
    if isinstance(data, dict):
        return {k: _copy(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_copy(v) for v in data]
    return data


def _parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise InputError("--set", item, "expected dotted.key=value")
    key, raw = item.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise InputError("--set", key, "empty key")
    try:
        value = _parse_yaml(raw, "--set")[0] if raw.strip() else raw
    except InputError as e:
        raise InputError("--set", key, f"bad value: {e.message}") from None
    return parts, value


def apply_overrides(data: dict, overrides: list[str] | tuple[str, ...]) -> tuple[dict, dict]:
    """Apply ``dotted.key=value`` overrides to a raw scenario mapping (values parsed as YAML).

    Returns the new mapping and a map from key path to the override string, so that a
    validation error on an overridden key can name ``--set`` as its source.
    """
    data = _copy(data)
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
    """The first validation error as an InputError.

    ``sources`` maps key paths to the pseudo-source that set them (``--set``, ``--seed``):
    an error on such a key names that source instead of ``file``.
    """
    err = e.errors()[0]
    loc = tuple(x for x in err["loc"] if not (isinstance(x, str) and x.startswith("function-")))
    key = ".".join(str(x) for x in loc)
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    for n in range(len(loc), 0, -1):
        if loc[:n] in sources:
            return InputError(sources[loc[:n]], key, msg)
    line = None
    for n in range(len(loc), 0, -1):
        if loc[:n] in lines:
            line = lines[loc[:n]]
            break
    return InputError(file, key, msg, line)


def _merge(base: Any, updates: Any) -> Any:
    """``updates`` deep-merged into ``base`` (mappings merge key by key; anything else,
    lists included, replaces). Neither argument is modified."""
    if isinstance(updates, BaseModel):
        updates = updates.model_dump()
    if not isinstance(updates, dict):
        return updates
    out = dict(base) if isinstance(base, dict) else {}
    for k, v in updates.items():
        out[k] = _merge(out.get(k), v)
    return out


def updated(spec: ScenarioSpec, updates: dict, source: str) -> ScenarioSpec:
    """A new, validated spec: ``updates`` (a nested mapping, like a scenario file's)
    deep-merged into ``spec``.

    Unlike ``spec.model_copy(update=...)``, the result is validated, so a derived spec
    obeys the same bounds as a loaded one. ``updated(spec, {"lighting":
    {"sun_azimuth_deg": 90.0}}, "--set")`` changes one key and keeps the rest.

    Args:
        spec: the spec to start from.
        updates: nested mapping of new values (sections as mappings; a list or tuple
            replaces the old one whole; a section set to a mapping where it was null
            starts from that section's defaults).
        source: what the values came from, named in the error (``--seed``, a campaign).

    Raises:
        InputError: (source, dotted key, message) when the result is not a valid spec.
    """
    data = _merge(spec.model_dump(), updates)
    try:
        return ScenarioSpec.model_validate(data)
    except ValidationError as e:
        raise _validation_error(e, source, {}, {}) from None


def load_scenario(path: str | Path | None, overrides=(), seed: int | None = None) -> ScenarioSpec:
    """Load, override, validate and pre-flight check a scenario file.

    Relative paths in the file (``terrain.dem.path``, ``hda.model_path``) are relative
    to the file's folder; given with ``--set`` (or without a file), to the working
    directory. `check_files` runs on the result: the budgets, the DEM and the model.

    Args:
        path: the YAML file, or None for the embedded defaults.
        overrides: ``dotted.key=value`` strings (values parsed as YAML scalars/lists).
        seed: replaces the file's (and any override's) ``seed`` (``lander run --seed``);
            validated like the rest, a bad one reported with ``--seed`` as its source.

    Raises:
        InputError: with file, key path and line, for any bad input.
    """
    file = str(path) if path is not None else "<defaults>"
    data, root = {}, None
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise InputError(file, "", "no such file")
        try:
            size_bytes = p.stat().st_size
            if size_bytes > MAX_SCENARIO_BYTES:
                raise InputError(
                    file, "", f"{size_bytes} bytes: a scenario is at most {MAX_SCENARIO_BYTES}"
                )
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(file, "", f"cannot read: {e}") from None
        data, root = _parse_yaml(text, file)
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise InputError(file, "", "the scenario must be a YAML mapping")
    lines = _line_index(root)
    data, overridden = apply_overrides(data, list(overrides))
    sources = dict.fromkeys(overridden, "--set")
    if seed is not None:
        data["seed"] = seed
        sources[("seed",)] = "--seed"
    try:
        spec = ScenarioSpec.model_validate(data)
    except ValidationError as e:
        raise _validation_error(e, file, lines, sources) from None
    if path is not None:
        spec = _resolve_paths(spec, Path(path).parent, sources, file)
    # Lines of the keys whose value is the file's (not an override's).
    lines = {
        k: v for k, v in lines.items() if not any(k[: n + 1] in sources for n in range(len(k)))
    }
    check_files(spec, file, lines)
    return spec


# Keys that hold file paths (resolved by `load_scenario`).
PATH_KEYS = (("terrain", "dem", "path"), ("hda", "model_path"))


def _resolve_paths(spec: ScenarioSpec, folder: Path, sources: dict, file: str) -> ScenarioSpec:
    """Relative paths written in the scenario file joined to its folder (those given with
    ``--set`` stay relative to the working directory)."""
    updates: dict = {}
    for key in PATH_KEYS:
        if any(key[:n] in sources for n in range(1, len(key) + 1)):
            continue
        value: Any = spec
        for part in key:
            value = getattr(value, part, None)
        if value is None or Path(value).is_absolute():
            continue
        node = updates
        for part in key[:-1]:
            node = node.setdefault(part, {})
        node[key[-1]] = str(folder / value)
    return updated(spec, updates, file) if updates else spec


def check_files(spec: ScenarioSpec, file: str, lines: dict | None = None) -> None:
    """Pre-flight checks of a resolved spec, before any work starts or anything is written.

    The work it asks for fits the budgets (`check_budgets`), and the files it names exist
    and are what they claim to be: the DEM (``sim.world.dem.check_dem``) and, for the network
    detector, the ONNX model with its metadata (``hda.network.check_model``; null = the
    shipped model).

    Args:
        spec: the resolved spec (paths as the run will open them).
        file: the scenario file (or pseudo-source) named in errors.
        lines: key path -> line in ``file`` (from the YAML), for the error's line.

    Raises:
        InputError: naming ``file``, the key and, where known, its line.
    """
    lines = lines or {}
    check_budgets(spec, file, lines)
    if spec.hda.selector == "hda" and spec.hda.detector == "network":
        from hda.network import ModelError, check_model  # local: network scenarios only

        try:
            check_model(spec.hda.model_path)
        except ModelError as e:
            line = lines.get(("hda", "model_path"))
            raise InputError(file, "hda.model_path", str(e), line) from None
    if spec.terrain.source != "dem" or spec.terrain.dem is None:
        return
    from sim.world.dem import check_dem  # local: only DEM scenarios need it

    key = ("terrain", "dem", "path")
    try:
        check_dem(spec.terrain)
    except (OSError, ValueError) as e:
        raise InputError(file, ".".join(key), str(e), lines.get(key)) from None


def json_schema() -> dict:
    """JSON Schema of the scenario file (for editors)."""
    schema = ScenarioSpec.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "Lander scenario"
    return schema
