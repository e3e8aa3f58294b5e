"""`lander dataset`: rendered training images for the hazard network, with their truth.

Each terrain seed gets one world (terrain, rocks, craters, sun: the shadows are baked
into the texture, so a sun change is a rebuild) and several viewpoints on the approach
geometry (altitude 300 to 500 m, downrange equal to it so the camera looks at the ILS
on a 45 deg line of sight, a small yaw with the track turned to match). Per image:

- ``images/<id>.png``: RGB.
- ``labels/<id>.png``: per-pixel class ids (hda.labels: safe, rock, crater, shadow, slope).
- ``meta/<id>.json``: pose (R_WC, r_W), K, sun, seeds, variation, split, and the truth
  rocks and craters projected into the image (centre px, diameter m and px, visible).
- ``annotations_<split>.json``: COCO boxes of the connected components of the rock and
  crater labels (categories 1 rock, 2 crater).
- ``splits.json``: split -> terrain seeds and image ids. A seed's split is a function
  of the seed alone (`split_of_seed`), so no terrain is in two splits, whatever n is.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import json
import math
import os
import time
from pathlib import Path

import cv2
import numpy as np

from hda import labels as L
from hda.network import class_boxes

IMAGE_W, IMAGE_H = 1024, 768
CATEGORIES = [{"id": L.ROCK, "name": "rock"}, {"id": L.CRATER, "name": "crater"}]
# A rock's truth is listed when it stands at least this high (sim.world.labels' threshold).
MIN_ROCK_HEIGHT_M = 0.2
MIN_ROCK_DIAMETER_M = 0.3


def split_of_seed(seed: int) -> str:
    """The split of a terrain seed: last digit 8 -> val, 9 -> test, else train."""
    d = int(seed) % 10
    return "val" if d == 8 else "test" if d == 9 else "train"


ROCK_ABUNDANCE_K = (0.02, 0.2)  # uniform per terrain
CRATER_DENSITY_SCALE = (0.5, 2.0)  # log-uniform per terrain


def _variation(seed: int) -> dict:
    """World-level variation drawn from the terrain seed (sun, rocks, craters)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xDA7A]))
    lo, hi = CRATER_DENSITY_SCALE
    return {
        "sun_elevation_deg": float(rng.uniform(5.0, 60.0)),
        "sun_azimuth_deg": float(rng.uniform(-180.0, 180.0)),
        "rock_abundance_k": float(rng.uniform(*ROCK_ABUNDANCE_K)),
        "crater_density_scale": float(np.exp(rng.uniform(np.log(lo), np.log(hi)))),
    }


def check_arguments(
    n: int,
    scenario=None,
    views_per_world: int = 4,
    base_seed: int = 1000,
    size=(IMAGE_W, IMAGE_H),
    workers: int = 1,
) -> None:
    """Refuse bad `generate` arguments before anything is written.

    The counts must be positive and the seed non-negative; the base scenario must load
    and, with the image size and the densest variation, pass the run budgets
    (`sim.scenario.check_budgets`).

    Raises:
        InputError: naming the option (``-n``, ``--size``, ...) or the scenario file.
    """
    from sim.errors import InputError
    from sim.scenario import check_budgets, load_scenario

    counts = (
        ("-n", n, 1),
        ("--views-per-world", views_per_world, 1),
        ("--base-seed", base_seed, 0),
        ("--workers", workers, 1),
    )
    for option, value, low in counts:
        if value < low:
            raise InputError(option, "", f"{value} is below {low}")
    base = load_scenario(scenario, ())
    densest = {
        "sun_elevation_deg": 30.0,
        "sun_azimuth_deg": 0.0,
        "rock_abundance_k": ROCK_ABUNDANCE_K[1],
        "crater_density_scale": CRATER_DENSITY_SCALE[1],
    }
    try:
        spec = _spec_for(base, base_seed, densest, size=size)
    except InputError as e:
        raise InputError("--size", e.key, e.message) from None
    check_budgets(spec, "lander dataset")


def _viewpoints(seed: int, n: int) -> list[dict]:
    """n viewpoints on the 45 deg line of sight to the ILS."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E11]))
    out = []
    for _ in range(n):
        alt = float(rng.uniform(300.0, 500.0))
        yaw = float(rng.uniform(-15.0, 15.0))
        out.append({"altitude_m": alt, "downrange_m": alt, "yaw_deg": yaw})
    return out


def _spec_for(base, seed: int, var: dict, vp: dict | None = None, size=(IMAGE_W, IMAGE_H)):
    """The scenario spec of one world (and viewpoint), validated (`sim.scenario.updated`)."""
    from sim.scenario import updated

    update = {
        "seed": int(seed),
        "name": f"dataset-{seed}",
        "terrain": {
            "rocks": {"abundance_k": var["rock_abundance_k"]},
            "craters": {"density_scale": var["crater_density_scale"]},
        },
        "lighting": {
            "sun_elevation_deg": var["sun_elevation_deg"],
            "sun_azimuth_deg": var["sun_azimuth_deg"],
        },
        "camera": {"width_px": int(size[0]), "height_px": int(size[1])},
    }
    if vp is not None:
        yaw = math.radians(vp["yaw_deg"])
        d = vp["downrange_m"]
        pos = (-d * math.cos(yaw), -d * math.sin(yaw), vp["altitude_m"])
        update["approach"] = {"position_m": pos, "yaw_deg": vp["yaw_deg"]}
    return updated(base, update, f"lander dataset (terrain seed {seed})")


def _project_truth(terrain, frame, label: np.ndarray) -> tuple[list, list]:
    """Truth rocks (tall, >= 0.3 m) and hazardous craters in view, with pixel centre and
    size."""
    from sim.world.labels import hazardous_craters

    h, w = label.shape
    K = frame.K
    f = float(K[0, 0])
    rocks = []
    sel = np.flatnonzero(
        (terrain.rock_h_m >= MIN_ROCK_HEIGHT_M) & (terrain.rock_d_m >= MIN_ROCK_DIAMETER_M)
    )
    if sel.size:
        p = np.column_stack(
            [terrain.rock_xy_m[sel], terrain.rock_z_base_m[sel] + 0.5 * terrain.rock_h_m[sel]]
        )
        uv, z = frame.pose.project(K, p)
        ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        for j in np.flatnonzero(ok):
            u, v = uv[j]
            iu, iv = int(round(u)), int(round(v))
            zr = float(frame.depth_m[iv, iu])
            d = float(terrain.rock_d_m[sel[j]])
            # Visible: the rendered surface at its pixel is not much nearer than the rock.
            visible = zr > z[j] - max(1.0, d)
            rocks.append(
                {
                    "index": int(sel[j]),
                    "u": float(u),
                    "v": float(v),
                    "diameter_m": d,
                    "height_m": float(terrain.rock_h_m[sel[j]]),
                    "diameter_px": d * f / float(z[j]),
                    "visible": bool(visible),
                }
            )
    craters = []
    if len(terrain.crater_d_m):
        sel = np.flatnonzero(hazardous_craters(terrain))
        if sel.size:
            xy = terrain.crater_xy_m[sel]
            zc = terrain.elevation(xy[:, 0], xy[:, 1])
            uv, z = frame.pose.project(K, np.column_stack([xy, zc]))
            ok = (
                (z > 0)
                & (uv[:, 0] >= 0)
                & (uv[:, 0] <= w - 1)
                & (uv[:, 1] >= 0)
                & (uv[:, 1] <= h - 1)
            )
            for j in np.flatnonzero(ok):
                d = float(terrain.crater_d_m[sel[j]])
                craters.append(
                    {
                        "index": int(sel[j]),
                        "u": float(uv[j, 0]),
                        "v": float(uv[j, 1]),
                        "diameter_m": d,
                        "diameter_px": d * f / float(z[j]),
                    }
                )
    return rocks, craters


def component_boxes(label: np.ndarray, classes=(L.ROCK, L.CRATER), min_px: int = 1) -> list:
    """COCO-style boxes (``category_id``, ``bbox`` [x, y, w, h], ``area``) of the connected
    components of the given classes of a class map (`hda.network.class_boxes`)."""
    return class_boxes(label, classes, min_px)


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _write_png(path: Path, img: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError(f"cannot encode {path}")
    _atomic_write(path, buf.tobytes())


def generate(
    out_dir,
    n: int,
    scenario=None,
    views_per_world: int = 4,
    base_seed: int = 1000,
    log=print,
    size=(IMAGE_W, IMAGE_H),
    workers: int = 1,
) -> dict:
    """Render n images (ceil(n / views_per_world) terrains) into out_dir.

    size: (width, height) of the images; the intrinsics scale with it (the paper's
    camera is 2592 x 1944; the default 1024 x 768 is the paper's network input).
    workers: processes rendering terrains side by side (`sim.campaign.executors`'
    local workers); the same images and labels whatever the count (the metadata's
    projected truth agrees to 1e-9 px: the workers' one-thread BLAS sums differently).

    Terrain seeds are base_seed, base_seed + 1, ...; each seed's split is
    `split_of_seed(seed)`. Resumable: images whose files all exist are not re-rendered.

    Returns the splits mapping written to splits.json.

    Raises:
        InputError: bad arguments (`check_arguments`), before anything is written.
    """
    from sim.scenario import load_scenario

    check_arguments(n, scenario, views_per_world, base_seed, size, workers)
    base = load_scenario(scenario, ())
    out = Path(out_dir)
    for sub in ("images", "labels", "meta"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    n_worlds = math.ceil(n / views_per_world)
    pending = []  # (seed, ids) of the terrains still to render
    for wi in range(n_worlds):
        nv = min(views_per_world, n - wi * views_per_world)
        ids = [f"s{base_seed + wi:06d}_v{k}" for k in range(nv)]
        if not all((out / "meta" / f"{i}.json").is_file() for i in ids):
            pending.append((base_seed + wi, ids))
    t0 = time.perf_counter()
    done = n_worlds - len(pending)

    def progress(seeds, images):
        log(
            f"worlds {done}/{n_worlds} (seed {', '.join(map(str, seeds))}: "
            f"{', '.join(split_of_seed(s) for s in seeds)}): {images} images, "
            f"{time.perf_counter() - t0:.0f} s"
        )

    if workers <= 1:
        for seed, ids in pending:
            _render_world(out, base, seed, ids, scenario, size)
            done += 1
            progress([seed], len(ids))
        return write_index(out)
    from sim.campaign.executors import LocalProcesses

    # A few terrains a task: a worker's start (spawn, imports, the GL context) costs
    # about a second, a terrain some six.
    chunk = max(1, min(4, math.ceil(len(pending) / (4 * workers))))
    tasks = [pending[i : i + chunk] for i in range(0, len(pending), chunk)]
    with LocalProcesses(workers=workers).open() as pool:
        futures = {pool.submit(_render_worlds, out, base, t, scenario, size): t for t in tasks}
        for future in cf.as_completed(futures):
            task = futures[future]
            future.result()
            done += len(task)
            progress([seed for seed, _ in task], sum(len(ids) for _, ids in task))
    return write_index(out)


def _render_worlds(out: Path, base, worlds, scenario, size) -> None:
    """`_render_world` for each (seed, ids) of ``worlds`` (one worker's task)."""
    for seed, ids in worlds:
        _render_world(out, base, seed, ids, scenario, size)


def _render_world(out: Path, base, seed: int, ids: list[str], scenario, size) -> None:
    """Build the world of a terrain seed and write its images, labels and metas, one
    viewpoint per id."""
    from sim.world.build import build
    from sim.world.camera import Camera
    from sim.world.labels import TruthLabeller
    from sim.world.physics import Physics

    vps = _viewpoints(seed, len(ids))
    var = _variation(seed)
    spec = _spec_for(base, seed, var, size=size)
    built = build(spec)
    labeller = TruthLabeller.for_scenario(built.terrain, spec)
    camera = Camera(built.world)
    try:
        for img_id, vp in zip(ids, vps, strict=False):
            vspec = _spec_for(base, seed, var, vp, size)
            world = dataclasses.replace(built.world, spec=vspec)
            physics = Physics(world)
            frame = camera.render(physics.data, 0.0)
            label = labeller.label(frame, built.world.rock_geom_to_rock)
            rocks, craters = _project_truth(built.terrain, frame, label)
            meta = {
                "id": img_id,
                "split": split_of_seed(seed),
                "terrain_seed": seed,
                "scenario": str(scenario) if scenario else "<defaults>",
                "width_px": int(label.shape[1]),
                "height_px": int(label.shape[0]),
                "K": frame.K.tolist(),
                "R_WC": frame.pose.R_WC.tolist(),
                "r_W_m": frame.pose.r_W.tolist(),
                "lander_r_W_m": physics.r_W.tolist(),
                "q_WB_wxyz": physics.q_WB.tolist(),
                **var,
                **vp,
                "label_ids": {v: k for k, v in L.LABEL_NAMES.items()},
                "class_pixels": np.bincount(label.ravel(), minlength=5).tolist(),
                "rocks": rocks,
                "craters": craters,
            }
            _write_png(out / "images" / f"{img_id}.png", frame.rgb[..., ::-1])
            _write_png(out / "labels" / f"{img_id}.png", label)
            _atomic_write(out / "meta" / f"{img_id}.json", json.dumps(meta).encode())
    finally:
        camera.close()


def write_index(out_dir) -> dict:
    """(Re)write splits.json and the per-split COCO annotation files from meta/ and labels/."""
    out = Path(out_dir)
    metas = sorted(
        (json.loads(p.read_text()) for p in (out / "meta").glob("*.json")), key=lambda m: m["id"]
    )
    splits: dict = {s: {"terrain_seeds": [], "images": []} for s in ("train", "val", "test")}
    coco = {s: {"images": [], "annotations": [], "categories": CATEGORIES} for s in splits}
    ann_id = 1
    for k, m in enumerate(metas):
        s = m["split"]
        if m["terrain_seed"] not in splits[s]["terrain_seeds"]:
            splits[s]["terrain_seeds"].append(m["terrain_seed"])
        splits[s]["images"].append(m["id"])
        coco[s]["images"].append(
            {
                "id": k + 1,
                "file_name": f"images/{m['id']}.png",
                "width": m["width_px"],
                "height": m["height_px"],
                "terrain_seed": m["terrain_seed"],
            }
        )
        label = cv2.imread(str(out / "labels" / f"{m['id']}.png"), cv2.IMREAD_UNCHANGED)
        for b in component_boxes(label):
            coco[s]["annotations"].append({"id": ann_id, "image_id": k + 1, "iscrowd": 0, **b})
            ann_id += 1
    for s in splits:
        _atomic_write(out / f"annotations_{s}.json", json.dumps(coco[s]).encode())
    _atomic_write(out / "splits.json", json.dumps(splits, indent=1).encode())
    return splits
