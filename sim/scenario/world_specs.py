"""The world around the vehicle and the vehicle: lighting, lander, camera, approach."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, model_validator

from sim.scenario.fields import NonNegFloat, PosFloat, StrictSpec, Vec3


class LightingSpec(StrictSpec):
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
class LanderSpec(StrictSpec):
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


class CameraSpec(StrictSpec):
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
class ApproachSpec(StrictSpec):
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
