"""Pre-flight checks of a resolved spec: the budgets, the DEM and the network model."""

from __future__ import annotations

from sim.errors import InputError
from sim.scenario.budgets import check_budgets
from sim.scenario.spec import ScenarioSpec


def check_files(spec: ScenarioSpec, file: str, lines: dict | None = None) -> None:
    """Pre-flight checks of a resolved spec, before any work starts or anything is written.

    The work it asks for fits the budgets (`check_budgets`), and the files it names exist
    and are what they claim to be: the DEM (``sim.world.dem_terrain.check_dem``) and, for the
    network detector, the ONNX model with its metadata (``hda.network.check_model``; null =
    the shipped model).

    Args:
        spec: the resolved spec (paths as the run will open them).
        file: the scenario file (or pseudo-source) named in errors.
        lines: key path -> line in ``file`` (from the YAML), for the error's line.

    Raises:
        InputError: naming ``file``, the key and, where known, its line.
    """
    lines = lines or {}
    check_budgets(spec, file, lines)
    check_divert_range(spec, file, lines)
    if spec.hda.selector == "hda" and spec.hda.detector == "network":
        from hda.network import ModelError, check_model  # local: network scenarios only

        try:
            check_model(spec.hda.model_path)
        except ModelError as e:
            line = lines.get(("hda", "model_path"))
            raise InputError(file, "hda.model_path", str(e), line) from None
    if spec.terrain.source != "dem" or spec.terrain.dem is None:
        return
    from sim.world.dem_terrain import check_dem  # local: only DEM scenarios need it

    key = ("terrain", "dem", "path")
    try:
        check_dem(spec.terrain)
    except (OSError, ValueError) as e:
        raise InputError(file, ".".join(key), str(e), lines.get(key)) from None


def check_divert_range(spec: ScenarioSpec, file: str, lines: dict | None = None) -> None:
    """Refuse an HDA divert range whose sites could lie beyond the fine terrain: the judge
    has no truth there, so such a landing could not be scored.

    Raises:
        InputError: naming ``hda.max_divert_m``, its reach and the fine terrain's.
    """
    h, t = spec.hda, spec.terrain
    if h.max_divert_m is None:  # null: the terrain's own reach (`ScenarioSpec.truth_reach_m`)
        return
    if h.max_divert_m > spec.truth_reach_m():
        raise InputError(
            file,
            "hda.max_divert_m",
            f"{h.max_divert_m:g} m plus the VFDE's radius ({h.vfde_m / 2.0:g} m) reaches "
            f"beyond the fine terrain's half width ({t.fine_extent_m / 2.0:g} m, "
            "terrain.fine_extent_m), where a landing has no truth to judge it",
            (lines or {}).get(("hda", "max_divert_m")),
        )
