"""Training patches for the site relief network (`hda.relief`), with the footprint truth.

    lander relief-dataset SCENARIO -n RUNS --out DIR [--campaign-seed S] [--first I]

Each run is a campaign run of the scenario (its dispersions and terrain; `lander mc
SCENARIO --seed S` run I and on), its imaging window flown as the loop flies it
(`sim.harness.window`). On the reference frame it cuts ortho patches (`hda.relief.ortho_patches`)
at random ground points, most of them where the disc holds at most 0.5 m of hazard (the
population the HDA's candidates come from: a site on a boulder is easy), and at every site
the network and the truth-label HDA rank, and stores each with the footprint truth of its
10 m disc at the true place (the point less the window's navigation error).

Nothing finished is lost: each run is written to ``DIR/runs/run-IIIII.npz`` as soon as it is
done, with the state of the random generator after it (the points of all runs come from one
generator), so the same command after an interruption, or with a larger ``-n``, goes on from
the runs already there and gives the file one uninterrupted command gives.
``DIR/runs/dataset.json`` names the dataset (scenario, campaign seed, first run); a folder
holding another one is refused. ``DIR/patches.npz``, written atomically once every run is
done, holds plain arrays only (loaded without pickle): ``patch`` (N, 48, 48, 3) uint8,
``centre_W`` (the patch's centre as the HDA places it, m), ``true_xy_m`` (where the truth was
taken), ``hazard_height_m``, ``slope_deg``, ``safe``, ``run`` (the campaign run index) and
``ranked`` (a site an HDA ranked, not a drawn point).
"""

from __future__ import annotations

import io
import json
import time
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from hda.footprint import backproject_to_plane
from hda.relief import PATCH_PX, ortho_patches
from sim.atomic import atomic_write_bytes, atomic_write_json
from sim.errors import InputError

POINTS_PER_RUN = 250  # random ground points kept per run
HIGH_POINTS_PER_RUN = 40  # of which at most this many with hazard height over 0.5 m
_HIGH_M = 0.5
_TRIES_PER_RUN = 4000
_RAY_STEPS = 6
_EDGE = 0.08  # ground points are drawn from the frame less this share at each edge


def _random_points(frame, terrain, offset_W, radius_m, rng):
    """Ground points on the frame (W, navigation frame) and the truth at each."""
    h, w = frame.image.shape[:2]
    points, truths = [], []
    n_high = 0
    for _ in range(_TRIES_PER_RUN):
        if len(points) >= POINTS_PER_RUN:
            break
        uv = [[rng.uniform(_EDGE * w, (1 - _EDGE) * w), rng.uniform(_EDGE * h, (1 - _EDGE) * h)]]
        X = backproject_to_plane(uv, frame.K, frame.R_WC, frame.r_W)[0]
        if not np.isfinite(X).all():
            continue
        # Where the pixel's ray meets the terrain: the plane at the ground's height under
        # the last point, a few times (each step shrinks the height error by the slope).
        for _ in range(_RAY_STEPS):
            xt, yt = np.array([X[0] - offset_W[0]]), np.array([X[1] - offset_W[1]])
            z = float(terrain.top_elevation(xt, yt)[0]) + offset_W[2]
            X = backproject_to_plane(uv, frame.K, frame.R_WC, frame.r_W, d_m=z)[0]
        xt, yt = X[0] - offset_W[0], X[1] - offset_W[1]
        if not terrain.fine.contains(np.array([xt]), np.array([yt]))[0]:
            continue
        truth = terrain.footprint(float(xt), float(yt), radius_m)
        if truth.max_hazard_height_m > _HIGH_M:
            if n_high >= HIGH_POINTS_PER_RUN:
                continue
            n_high += 1
        points.append((X[0], X[1], z))
        truths.append(truth)
    return points, truths


def _ranked_sites(spec, frames, terrain, offset_W, radius_m):
    """Every site the network and the truth-label HDA rank on the frames, with its truth."""
    from hda.pipeline import HdaPipeline
    from sim.selectors import HdaSelector

    points, truths = [], []
    for detector in ("network", "labels"):
        config = replace(HdaSelector.pipeline_config(spec), detector=detector)
        for site in HdaPipeline(config).run(frames).sites:
            c = np.asarray(site.centre_W, float)
            points.append(tuple(c))
            truths.append(terrain.footprint(c[0] - offset_W[0], c[1] - offset_W[1], radius_m))
    return points, truths


def relief_dataset(
    scenario: str, n_runs: int, out_dir: Path, campaign_seed: int = 7, first: int = 0, log=print
) -> dict:
    """Render the runs not yet in ``out_dir/runs``, cut and judge their patches, then write
    ``out_dir/patches.npz`` (module docstring); returns counts.

    Raises:
        InputError: ``out_dir/runs`` holds another dataset, or a run file that is not one.
    """
    from sim.scenario import load_scenario
    from sim.top_site import campaign_runs

    spec = load_scenario(scenario)
    runs_dir = Path(out_dir) / "runs"
    _claim(runs_dir, {"scenario_sha256": spec.sha256(), "campaign_seed": campaign_seed,
                      "first": first, "scenario": str(scenario)})  # fmt: skip
    rng = np.random.default_rng([campaign_seed, first, 0x2E11EF])
    parts = []
    t0 = time.perf_counter()
    for run in list(campaign_runs(spec, first + n_runs, campaign_seed))[first:]:
        path = runs_dir / f"run-{run.run_index:05d}.npz"
        if path.exists():
            arrays, state = _load_run(path)
            rng.bit_generator.state = state  # as it was after this run
            how = "kept"
        else:
            arrays = _run_patches(run, rng)
            _write_npz(path, {**arrays, "rng_state": np.array(json.dumps(rng.bit_generator.state))})
            how = "rendered"
        parts.append(arrays)
        n = sum(len(p["safe"]) for p in parts)
        log(f"{run.label}: {how}, {n} patches ({time.perf_counter() - t0:.0f} s)")
    merged = {k: np.concatenate([p[k] for p in parts]) for k in _COLUMNS}
    _write_npz(Path(out_dir) / "patches.npz", merged)
    return {"patches": len(merged["safe"]), "safe": int(merged["safe"].sum())}


# Each column's dtype and the shape of one row.
_COLUMNS = {
    "patch": (np.uint8, (PATCH_PX, PATCH_PX, 3)),
    "centre_W": (np.float64, (3,)),
    "true_xy_m": (np.float64, (2,)),
    "hazard_height_m": (np.float32, ()),
    "slope_deg": (np.float32, ()),
    "safe": (np.bool_, ()),
    "run": (np.int64, ()),
    "ranked": (np.bool_, ()),
}


def _run_patches(run, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """One run's patches and their truth (the columns of `_COLUMNS`)."""
    from sim.harness.window import render_imaging_window
    from sim.selectors import HdaSelector

    config = HdaSelector.pipeline_config(run.spec)
    radius_m = config.vfde_m / 2
    frames, built, offset_W = render_imaging_window(
        run.spec, run.run_index, run.terrain_seed, run.truth
    )
    ref = frames[config.ref_frame % len(frames)]
    drawn = _random_points(ref, built.terrain, offset_W, radius_m, rng)
    ranked = _ranked_sites(run.spec, frames, built.terrain, offset_W, radius_m)
    cols = {k: [] for k in _COLUMNS}
    for (points, truths), is_ranked in ((drawn, False), (ranked, True)):
        if not points:
            continue
        patches, whole = ortho_patches(ref.image, points, ref.K, ref.R_WC, ref.r_W)
        for patch, ok, c, t in zip(patches, whole, points, truths, strict=True):
            if not ok:
                continue
            cols["patch"].append(patch)
            cols["centre_W"].append(c)
            cols["true_xy_m"].append((c[0] - offset_W[0], c[1] - offset_W[1]))
            cols["hazard_height_m"].append(t.max_hazard_height_m)
            cols["slope_deg"].append(t.slope_deg)
            cols["safe"].append(t.is_safe())
            cols["run"].append(run.run_index)
            cols["ranked"].append(is_ranked)
    return {
        k: np.asarray(cols[k], dtype).reshape(-1, *shape) for k, (dtype, shape) in _COLUMNS.items()
    }


def _claim(runs_dir: Path, meta: dict) -> None:
    """Make ``runs_dir`` this dataset's, or refuse it when it holds another one."""
    path = runs_dir / "dataset.json"
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise InputError(str(path), "", f"not a relief dataset's runs: {e}") from None
        for key in ("scenario_sha256", "campaign_seed", "first"):
            got = old.get(key) if isinstance(old, dict) else None
            if got != meta[key]:
                what = (
                    f"of {old.get('scenario')!r} (sha256 {str(got)[:12]}, not {meta[key][:12]})"
                    if key == "scenario_sha256" and isinstance(old, dict)
                    else f"with {key} {got!r}, not {meta[key]!r}"
                )
                raise InputError(
                    str(path), key, f"this folder holds the runs of another dataset {what}; "
                    "use another --out folder",
                )  # fmt: skip
        return
    runs_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, meta)


def _load_run(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """A finished run's columns and the generator's state after it."""
    try:
        with np.load(path, allow_pickle=False) as d:
            arrays = {k: d[k] for k in d.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:  # pickle: refused too
        first = str(e).split(". ")[0]
        raise InputError(str(path), "", f"not an npz of plain arrays: {first}") from None
    safe = arrays.get("safe")
    n = len(safe) if safe is not None and safe.ndim else 0
    for k, (dtype, shape) in {**_COLUMNS, "rng_state": (np.str_, ())}.items():
        a = arrays.get(k)
        row = shape if k == "rng_state" else (n, *shape)
        if a is None or a.dtype.type is not np.dtype(dtype).type or a.shape != row:
            got = "missing" if a is None else f"{a.dtype} {a.shape}"
            raise InputError(str(path), k, f"not a run of a relief dataset ({got})")
    try:
        state = json.loads(str(arrays.pop("rng_state")))
        np.random.PCG64().state = state  # numpy checks it
    except (ValueError, TypeError, KeyError) as e:
        raise InputError(str(path), "rng_state", f"not a generator state: {e}") from None
    return arrays, state


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
