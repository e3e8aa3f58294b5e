"""How the run goes: navigation errors, guidance, success criteria, Monte Carlo
dispersions, injected faults and the simulation settings."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from sim.scenario.fields import NonNegFloat, PosFloat, Range, StrictSpec, Vec3


# --------------------------------------------------------------------------- navigation
class NavigationSpec(StrictSpec):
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


# --------------------------------------------------------------------------- guidance
class GuidanceSpec(StrictSpec):
    """Divert guidance and control settings (the controller flies the full vehicle; the
    planner plans with the margins below)."""

    n_nodes: Annotated[int, Field(ge=5, le=200)] = Field(
        30,
        title="Plan intervals",
        description="Intervals of the divert plan, each a constant thrust (5 to 200).",
    )
    replan_hz: PosFloat = Field(
        1.0,
        title="Re-plan rate",
        description="Re-planning rate in the powered descent, Hz (1 Hz lands as 2 Hz did, "
        "with half the solver time: README, Benchmarks).",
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
class SuccessSpec(StrictSpec):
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
class DispersionSpec(StrictSpec):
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
class NavBiasStep(StrictSpec):
    """A navigation position bias that appears at ``t_s``."""

    t_s: NonNegFloat = Field(
        title="Step time", description="Simulation time at which the bias appears, s."
    )
    delta_m: Vec3 = Field(
        title="Bias step",
        description="Position bias added from t_s on (to navigation.position_bias_m), in W, m.",
    )


class FaultSpec(StrictSpec):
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
class SimSpec(StrictSpec):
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
