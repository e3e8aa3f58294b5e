"""A campaign's dispersions: what varies from run to run, drawn from the seed and run index.

Each run's dispersions come from the campaign seed and the run index alone (the
``dispersion`` stream of `sim.seeding.run_streams`), so the same run index gets the same
dispersed world under every selector, alone or inside a campaign, on any executor.
Sigmas are 1-sigma Gaussian, ranges uniform; vehicle errors go to the run as its truth
(`truth_of`), not into the spec that guidance flies.
"""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from sim.errors import InputError
from sim.scenario import ScenarioSpec
from sim.seeding import run_streams

# Seeds drawn for per-run terrains stay below 2**32 so they read well in tables.
_TERRAIN_SEED_LIMIT = 2**32

# Where each dispersion lands in the run spec, to name the dispersion key when a
# dispersed value is out of the spec's range.
_DISPERSION_TARGETS = {
    ("approach", "position_m"): "dispersions.position_sigma_m",
    ("approach", "velocity_mps"): "dispersions.velocity_sigma_mps",
    ("navigation", "position_bias_m"): "dispersions.nav_position_bias_sigma_m",
    ("navigation", "position_noise_m"): "dispersions.nav_position_noise_m",
    ("lighting", "sun_elevation_deg"): "dispersions.sun_elevation_deg",
    ("lighting", "sun_azimuth_deg"): "dispersions.sun_azimuth_deg",
    ("terrain", "rocks"): "dispersions.rock_abundance_k",
    ("terrain", "craters"): "dispersions.crater_density_scale",
    ("lander", "thrust_max_N"): "dispersions.thrust_error_sigma",
    ("lander", "isp_s"): "dispersions.isp_error_sigma",
    ("lander", "dry_mass_kg"): "dispersions.mass_error_sigma_kg",
    ("hda", "latency_s"): "dispersions.hda_latency_s",
}
# The uniform dispersions: (dispersions key, value key).
_UNIFORM = (
    "sun_elevation_deg",
    "sun_azimuth_deg",
    "rock_abundance_k",
    "crater_density_scale",
    "hda_latency_s",
)


def _uniform(u: float, bounds: tuple[float, float]) -> float:
    low, high = bounds
    return float(low + u * (high - low))


def check_dispersions(spec: ScenarioSpec) -> None:
    """Reject dispersion ranges that are reversed (low above high).

    Raises:
        InputError: naming the dispersion key.
    """
    d = spec.dispersions
    for key in _UNIFORM:
        bounds = getattr(d, key)
        if bounds is not None and bounds[0] > bounds[1]:
            raise InputError(
                spec.name, f"dispersions.{key}", f"range low {bounds[0]} is above high {bounds[1]}"
            )


def dispersion_values(
    spec: ScenarioSpec, campaign_seed: int, index: int
) -> tuple[dict[str, Any], int | None]:
    """The dispersed values of run ``index`` and its terrain seed (cheap: no spec built).

    Sigmas are 1-sigma Gaussian, ranges uniform. Offsets (``*_offset_*``, ``*_bias_*``,
    ``mass_error_kg``) add to the scenario's nominal values; thrust and Isp errors are
    relative.

    Returns:
        (values, terrain_seed): the values flat, only the dispersions that are on; the
        terrain seed (None: the terrain of ``campaign_seed``, shared by all runs of a
        'fixed'-terrain campaign).
    """
    d = spec.dispersions
    rng = run_streams(campaign_seed, index).dispersion
    # Every variate is drawn, in a fixed order, whether or not its dispersion is on, so
    # switching one dispersion on or off never changes the values of another.
    z_position = rng.standard_normal(3)
    z_velocity = rng.standard_normal(3)
    z_nav_bias = rng.standard_normal(3)
    u_sun_elevation, u_sun_azimuth, u_rocks, u_craters, u_latency = rng.random(5)
    z_thrust, z_isp, z_mass = rng.standard_normal(3)
    terrain_draw = int(rng.integers(0, _TERRAIN_SEED_LIMIT))

    values: dict[str, Any] = {}
    axes = ("x", "y", "z")
    if any(s > 0 for s in d.position_sigma_m):
        for a, s, z in zip(axes, d.position_sigma_m, z_position, strict=True):
            values[f"position_offset_{a}_m"] = float(s * z)
    if any(s > 0 for s in d.velocity_sigma_mps):
        for a, s, z in zip(axes, d.velocity_sigma_mps, z_velocity, strict=True):
            values[f"velocity_offset_{a}_mps"] = float(s * z)
    if d.nav_position_bias_sigma_m > 0:
        for a, z in zip(axes, z_nav_bias, strict=True):
            values[f"nav_position_bias_{a}_m"] = float(d.nav_position_bias_sigma_m * z)
    if d.nav_position_noise_m is not None:
        # A level, not a draw: the noise itself comes from the run's navigation stream.
        values["nav_position_noise_m"] = float(d.nav_position_noise_m)
    uniform = {
        "sun_elevation_deg": u_sun_elevation,
        "sun_azimuth_deg": u_sun_azimuth,
        "rock_abundance_k": u_rocks,
        "crater_density_scale": u_craters,
    }
    for key, u in uniform.items():
        if getattr(d, key) is not None:
            values[key] = _uniform(u, getattr(d, key))
    # Vehicle errors belong to the truth only: guidance keeps flying the nominal vehicle.
    # They reach the run function as ``truth`` (see `truth_of`), not through the spec.
    if d.thrust_error_sigma > 0:
        values["thrust_error"] = float(d.thrust_error_sigma * z_thrust)
    if d.isp_error_sigma > 0:
        values["isp_error"] = float(d.isp_error_sigma * z_isp)
    if d.mass_error_sigma_kg > 0:
        values["mass_error_kg"] = float(d.mass_error_sigma_kg * z_mass)
    if d.hda_latency_s is not None:
        values["hda_latency_s"] = _uniform(u_latency, d.hda_latency_s)
    terrain_seed = None
    if d.terrain_seed == "per_run":
        terrain_seed = terrain_draw
        values["terrain_seed"] = terrain_seed
    return values, terrain_seed


def apply_dispersion(
    spec: ScenarioSpec, campaign_seed: int, values: dict[str, Any], where: str
) -> ScenarioSpec:
    """The spec to fly with dispersed ``values`` (from `dispersion_values`).

    Args:
        where: names the values in an error (``"run 7"``).

    Raises:
        InputError: naming the dispersion key, when a value falls outside what the spec
            allows.
    """
    data = spec.model_dump()
    data["seed"] = int(campaign_seed)
    axes = ("x", "y", "z")

    def shifted(nominal, prefix, unit):
        return tuple(v + values[f"{prefix}_{a}_{unit}"] for v, a in zip(nominal, axes, strict=True))

    if "position_offset_x_m" in values:
        data["approach"]["position_m"] = shifted(spec.approach.position_m, "position_offset", "m")
    if "velocity_offset_x_mps" in values:
        data["approach"]["velocity_mps"] = shifted(
            spec.approach.velocity_mps, "velocity_offset", "mps"
        )
    if "nav_position_bias_x_m" in values:
        data["navigation"]["position_bias_m"] = shifted(
            spec.navigation.position_bias_m, "nav_position_bias", "m"
        )
    if "nav_position_noise_m" in values:
        data["navigation"]["position_noise_m"] = values["nav_position_noise_m"]
    if "sun_elevation_deg" in values:
        data["lighting"]["sun_elevation_deg"] = values["sun_elevation_deg"]
    if "sun_azimuth_deg" in values:
        data["lighting"]["sun_azimuth_deg"] = values["sun_azimuth_deg"]
    if "rock_abundance_k" in values:
        data["terrain"]["rocks"]["abundance_k"] = values["rock_abundance_k"]
    if "crater_density_scale" in values:
        data["terrain"]["craters"]["density_scale"] = values["crater_density_scale"]
    if "hda_latency_s" in values:
        data["hda"]["latency_s"] = values["hda_latency_s"]
    try:
        return ScenarioSpec.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        loc = tuple(str(x) for x in err["loc"])
        key = next(
            (k for target, k in _DISPERSION_TARGETS.items() if loc[: len(target)] == target),
            "dispersions",
        )
        raise InputError(
            spec.name, key, f"{where}: dispersed {'.'.join(loc)}: {err['msg']}"
        ) from None


def check_dispersion_ranges(spec: ScenarioSpec) -> None:
    """Check that each uniform dispersion range is flyable at both of its ends.

    Raises:
        InputError: naming the dispersion key whose range end the spec does not allow.
    """
    check_dispersions(spec)
    for key in _UNIFORM:
        bounds = getattr(spec.dispersions, key)
        for end in bounds or ():
            apply_dispersion(spec, spec.seed, {key: float(end)}, f"range end {end}")


def sample_run(
    spec: ScenarioSpec, campaign_seed: int, index: int
) -> tuple[ScenarioSpec, dict[str, Any], int | None]:
    """The dispersed spec of run ``index`` of a campaign seeded with ``campaign_seed``.

    Errors are applied to the world's vehicle (the spec's ``lander`` section stays the
    nominal one, the errors go to the run as its truth, `truth_of`).

    Returns:
        (run_spec, values, terrain_seed): the spec to fly (``run_fn(run_spec, index,
        terrain_seed=terrain_seed)``), the dispersed values (`dispersion_values`), and the
        run's terrain seed.

    Raises:
        InputError: when a dispersed value falls outside what the spec allows.
    """
    values, terrain_seed = dispersion_values(spec, campaign_seed, index)
    return apply_dispersion(spec, campaign_seed, values, f"run {index}"), values, terrain_seed


def truth_of(spec: ScenarioSpec, values: dict) -> dict:
    """The run's truth/belief differences (``sim.harness.runner.run_one``'s ``truth``)."""
    truth = {}
    if "thrust_error" in values:
        truth["thrust_scale"] = 1.0 + values["thrust_error"]
    if "isp_error" in values:
        truth["isp_s"] = spec.lander.isp_s * (1.0 + values["isp_error"])
    if "mass_error_kg" in values:
        truth["mass_offset_kg"] = values["mass_error_kg"]
    return truth
