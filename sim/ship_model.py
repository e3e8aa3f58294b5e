"""Ship a trained hazard model: every number of the model card from one command.

    lander ship-model --run RUN_DIR --data DATA_DIR [--full-res-data DIR]
        [--notes NOTES.md] [--safe-bias B] [--latency] [--loop-seeds N] [--dest hda/models]

(here in `sim`, not in `hda.train`, because it renders the fixed evaluation set.)

RUN_DIR is a `lander train --card RUN_DIR` folder (``hazard_mnv2.onnx`` and
``model_card.json`` with the training record). The command:

1. copies the model to DEST (default: the package's ``hda/models``);
2. chooses its operating point on the validation split of DATA_DIR
   (`hda.train.train.calibrate`) and stores it in the ONNX metadata; ``--safe-bias B``
   fixes the bias instead (say why in the notes: the card records both B and what the
   rule chose, with the validation figures of each);
3. evaluates it and the classical baseline on the test split (`hda.train.evaluate`);
4. with ``--full-res-data`` (a `lander dataset --size 2592 1944` folder of test
   terrains), compares the input policies: resized to the 1024 px long side (the paper's)
   against the full-resolution frame;
5. renders the small fixed evaluation set of ``tests/hda/test_network.py`` (terrain seed
   90019, in no training split) and writes ``quality_floors.json`` just below what the
   model measures there;
6. with ``--latency``, times the network against the paper's architecture
   (`hda.train.latency.bench_network`; run it on an otherwise idle machine);
7. with ``--loop-seeds N``, counts the runs whose top site is truly safe with the model
   and with the truth labels on the scenarios of `sim.top_site.TOP_SITE_SCENARIOS`, seeds
   0 to N - 1 (the issue's figure: N = 20; 7 to 15 min on 2 cores);
8. writes ``MODEL_CARD.md`` and ``model_card.json`` to DEST.

    lander ship-model --loop-only --loop-seeds N [--dest hda/models]

re-measures step 7 alone for the model already shipped in DEST and rewrites its card
(`write_loop_figures`): the training record and the test-split figures stay as they were.

    lander ship-model --metrics-only --data DATA_DIR [--full-res-data DIR] [--dest ...]

re-measures steps 3 and 4 alone for the shipped model, at its shipped operating point, on
DATA_DIR's test split (after a change to the world's rendering or truth: re-render the
test terrains) and rewrites its card (`write_test_metrics`): the training record, the
operating point's validation figures and the loop table stay as they were.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from hda.network import DEFAULT_MODEL, INT8_MODEL
from hda.train.train import set_metadata, site_f_beta

# The fixed evaluation set of the shipped-model test: EVAL_VIEWS views of each of these
# terrains (last digit 9: test-split seeds, far from the training seeds, 1000+). 90019 has
# a low sun (shadows, rocks); its views hold no truly clear VFDE site once the ground
# beyond the fine terrain is UNKNOWN (its clear sites were all on the coarse field, which
# has no hazards). 90029 (high sun) holds 27k to 32k clear-site pixels a view.
EVAL_SEEDS = (90019, 90029)
EVAL_VIEWS = 3
POLICY_KEYS = (
    "iou",
    "mean_iou",
    "safe_precision",
    "safe_recall",
    "safe_precision_outline_void",
    "truth_ceilings",
    "site_precision",
    "site_recall",
    "rock_recall",
    "crater_recall",
    "median_detect_s",
)
FLOOR_KEYS = ("iou", "safe_precision", "site_precision", "site_recall", "rock_recall")


def model_frame_px(model) -> tuple[int, int]:
    """The camera frame a model is made for: its input policy's long side (the metadata
    ``long_side_px``: the size it was trained at) at the paper's 4:3."""
    from hda.network import NetworkDetector

    long_side = NetworkDetector(model, intra_op_threads=1).long_side_px
    return long_side, long_side * 3 // 4


def loop_scenarios(model) -> tuple[str, ...]:
    """The scenarios of `sim.top_site.TOP_SITE_SCENARIOS` whose camera the model is made
    for (a 1024 px model: hazardous, low_sun and paper, whose frames it resizes; a model
    of the paper's 2592 px camera: paper only)."""
    from sim.scenario import load_scenario
    from sim.top_site import TOP_SITE_SCENARIOS

    long_side = model_frame_px(model)[0]
    if long_side == 1024:
        return TOP_SITE_SCENARIOS
    return tuple(s for s in TOP_SITE_SCENARIOS if load_scenario(s).camera.width_px == long_side)


def fix_operating_point(model, cal: dict, safe_bias: float) -> dict:
    """The calibration record with the bias fixed at ``safe_bias`` (one of the biases of
    its validation curve, dilation 0: `SAFE_BIASES`), written to the model's metadata;
    what the rule chose is kept under ``rule_choice``. ValueError for a bias off it."""
    rows = cal["curve_dilation_bias_precision_recall_siteprecision_siterecall"]
    row = next((r for r in rows if r[0] == 0 and abs(r[1] - safe_bias) < 1e-9), None)
    if row is None:
        raise ValueError(f"safe bias {safe_bias} is not on the calibration curve")
    keys = ("bias", "site_f_beta", "site_precision", "site_recall", "safe_precision")
    out = dict(cal, rule_choice={k: cal[k] for k in keys + ("safe_recall",)})
    out.update(
        bias=float(safe_bias),
        hazard_dilate_px=0,
        safe_precision=row[2],
        safe_recall=row[3],
        site_precision=row[4],
        site_recall=row[5],
        fixed_by="lander ship-model --safe-bias",
    )
    out["site_f_beta"] = float(site_f_beta(row[4], row[5]))
    set_metadata(model, {"safe_logit_bias": float(safe_bias), "hazard_dilate_px": 0})
    return out


def quality_floors(net: dict, classical: dict, size=(1024, 768)) -> dict:
    """Test thresholds just below what the network measured on the fixed set (rendered
    at ``size``)."""

    def below(v, frac=0.9, minus=0.01):
        return None if v is None else round(max(0.0, frac * v - minus), 4)

    return {
        "measured_on": (
            f"terrain seeds {', '.join(map(str, EVAL_SEEDS))}, {EVAL_VIEWS} views each at "
            f"{size[0]} x {size[1]} (tests/hda/test_network.py::test_shipped_model_quality)"
        ),
        "safe_precision": round(net["safe_precision"] - 0.005, 4),
        "site_precision": below(net["site_precision"]),
        "site_recall": below(net["site_recall"]),
        "iou": {k: below(v) for k, v in net["iou"].items()},
        "rock_recall_over_1m": round((net["rock_recall"]["over_1.0m"] or 0) - 0.05, 3),
        # Where the network measured clearly better than the baseline (2 points of IoU).
        "beats_classical": [k for k, v in net["iou"].items() if v > classical["iou"][k] + 0.02],
        "measured": {
            "network": {k: net[k] for k in FLOOR_KEYS},
            "classical": {k: classical[k] for k in FLOOR_KEYS},
        },
    }


def ship(
    run_dir,
    data_dir,
    dest=None,
    full_res_data=None,
    notes=None,
    latency=False,
    threads=1,
    log=print,
    safe_bias=None,
    loop_seeds=0,
) -> dict:
    """Copy, calibrate, evaluate and document a trained model (see the module docstring).

    Returns the card's blob ({"training": ..., "metrics": ...}).
    """
    from hda.train.evaluate import evaluate, write_card
    from hda.train.latency import bench_network
    from hda.train.train import calibrate

    run_dir = Path(run_dir)
    dest = Path(dest) if dest else DEFAULT_MODEL.parent
    dest.mkdir(parents=True, exist_ok=True)
    model = dest / DEFAULT_MODEL.name
    record = json.loads((run_dir / "model_card.json").read_text())["training"]
    shutil.copy(run_dir / DEFAULT_MODEL.name, model)

    cal = calibrate(model, data_dir, "val")
    if safe_bias is not None:
        cal = fix_operating_point(model, cal, safe_bias)
    record["safe_bias_calibration"] = cal
    log(
        f"operating point: safe-logit bias {cal['bias']} (val: site precision "
        f"{cal['site_precision']:.3f}, site recall {cal['site_recall']:.3f}, pixel precision "
        f"{cal['safe_precision']:.3f})"
    )
    metrics = evaluate(data_dir, model, "test")
    log(f"test split: {metrics['images']} images evaluated")

    if full_res_data:
        record["input_policy"] = input_policy(model, full_res_data, threads)
        log("input policy measured")

    floors = write_quality_floors(model, dest, threads, log)

    if latency:
        # INT8 beside it only where a quantization of this model is shipped with it.
        w, h, int8 = *model_frame_px(model), dest / INT8_MODEL.name
        record["latency"] = {
            f"threads_{t}": bench_network(model, w, h, threads=t, int8_path=int8) for t in (2, 1)
        }
    if loop_seeds:
        from sim.top_site import loop_figures

        record["loop"] = loop_figures(model, loop_seeds, loop_scenarios(model), log=log)
    if notes:
        record["notes"] = Path(notes).read_text()
    record["shipped_by"] = (
        "lander ship-model "
        + " ".join(
            f"--{k} {v}"
            for k, v in (
                ("run", run_dir),
                ("data", data_dir),
                ("full-res-data", full_res_data),
                ("dest", None if dest == DEFAULT_MODEL.parent else dest),
                ("notes", notes),
            )
            if v
        )
        + (f" --safe-bias {safe_bias}" if safe_bias is not None else "")
        + (" --latency" if latency else "")
        + (f" --loop-seeds {loop_seeds}" if loop_seeds else "")
    )
    write_card(dest, model, record, metrics)
    log(f"card written: {dest / 'MODEL_CARD.md'}")
    return {"training": record, "metrics": metrics, "floors": floors}


def input_policy(model: Path, full_res_data, threads: int = 1) -> dict:
    """The input policies measured on the full-resolution test renders of
    ``full_res_data``: the frame resized to the 1024 px long side (the paper's) against
    the full frame, with the classical detector beside them."""
    from hda.detectors import ClassicalDetector
    from hda.network import NetworkDetector
    from hda.train.evaluate import evaluate_detectors, load_items

    items = list(load_items(full_res_data, "test"))
    pol = evaluate_detectors(
        items,
        {
            "resize_1024_long_side": NetworkDetector(model, intra_op_threads=threads),
            "full_resolution": NetworkDetector(
                model, intra_op_threads=threads, full_resolution=True
            ),
            "classical_full_res": ClassicalDetector(),
        },
    )
    seeds = sorted({m["terrain_seed"] for _, _, m in items})
    return {
        "set": f"{len(items)} renders at full resolution of the test terrains {seeds} "
        "(`lander dataset --size 2592 1944`)",
        **{k: {kk: v[kk] for kk in POLICY_KEYS if kk in v} for k, v in pol.items()},
    }


def evaluation_set(folder: Path, size=(1024, 768)) -> list:
    """Render the fixed evaluation set into ``folder`` at ``size`` (W, H); its items
    (image, labels, meta)."""
    from hda.train.evaluate import load_items
    from sim.dataset import generate

    items = []
    for seed in EVAL_SEEDS:
        d = Path(folder) / f"eval{seed}"
        generate(
            d, EVAL_VIEWS, views_per_world=EVAL_VIEWS, base_seed=seed, log=lambda *a: None,
            size=size,
        )  # fmt: skip
        items += list(load_items(d, "test"))
    return items


def write_quality_floors(model: Path, dest: Path, threads: int = 1, log=print) -> dict:
    """Render the fixed evaluation set, measure ``model`` and the classical baseline on
    it, and write ``dest/quality_floors.json`` just below what the model measures."""
    from hda.detectors import ClassicalDetector
    from hda.network import NetworkDetector
    from hda.train.evaluate import evaluate_detectors

    size = model_frame_px(model)
    with tempfile.TemporaryDirectory() as tmp:
        res = evaluate_detectors(
            evaluation_set(Path(tmp), size),
            {
                "network": NetworkDetector(model, intra_op_threads=threads),
                "classical": ClassicalDetector(),
            },
        )
    floors = quality_floors(res["network"], res["classical"], size)
    (Path(dest) / "quality_floors.json").write_text(json.dumps(floors, indent=1))
    log(f"quality floors written ({floors['measured_on']})")
    return floors


def write_loop_figures(dest, n_seeds: int, log=print, **loop_options) -> dict:
    """Count the top sites truly safe in the loop with the model shipped in ``dest``
    (`sim.top_site.loop_figures`, seeds 0 to n_seeds - 1) and rewrite its card with them:
    ``MODEL_CARD.md`` and ``model_card.json``, the training record and the test-split
    metrics as they were. ``loop_options`` go to `loop_figures` (scenarios, overrides).

    Returns the card's ``loop`` record.
    """
    from hda.train.evaluate import write_card
    from sim.top_site import loop_figures

    dest = Path(dest)
    model = dest / DEFAULT_MODEL.name
    blob = json.loads((dest / "model_card.json").read_text())
    record = blob["training"]
    loop_options.setdefault("scenarios", loop_scenarios(model))
    record["loop"] = loop_figures(model, n_seeds, log=log, **loop_options)
    record["loop"]["command"] = f"lander ship-model --loop-only --loop-seeds {n_seeds}"
    write_card(dest, model, record, blob["metrics"])
    log(f"card rewritten with the loop figures: {dest / 'MODEL_CARD.md'}")
    return record["loop"]


def write_test_metrics(dest, data_dir, full_res_data=None, threads: int = 1, log=print) -> dict:
    """Evaluate the model shipped in ``dest`` (at its stored operating point) and the
    classical baseline on the test split of ``data_dir`` (with ``full_res_data``, the
    input policies too) and rewrite its card: ``MODEL_CARD.md`` and ``model_card.json``,
    the rest of the training record as it was. Returns the new metrics."""
    from hda.train.evaluate import evaluate, write_card

    dest = Path(dest)
    model = dest / DEFAULT_MODEL.name
    blob = json.loads((dest / "model_card.json").read_text())
    record = blob["training"]
    metrics = evaluate(data_dir, model, "test")
    log(f"test split: {metrics['images']} images evaluated")
    if full_res_data:
        record["input_policy"] = input_policy(model, full_res_data, threads)
        log("input policy measured")
    extra = f" --full-res-data {full_res_data}" if full_res_data else ""
    metrics["measured_by"] = f"lander ship-model --metrics-only --data {data_dir}{extra}"
    write_card(dest, model, record, metrics)
    log(f"card rewritten with the test-split figures: {dest / 'MODEL_CARD.md'}")
    return metrics


def remeasure_shipped(
    dest,
    floors: bool,
    loop_seeds: int | None,
    threads: int = 1,
    metrics_data=None,
    full_res_data=None,
) -> None:
    """`lander ship-model --floors-only`, `--loop-only --loop-seeds N` and/or
    `--metrics-only --data DIR` on the model already shipped in ``dest`` (default: the
    package's): its quality floors, its card's loop table over ``loop_seeds`` seeds (None:
    not asked for), its card's test-split figures on ``metrics_data`` (None: not asked
    for). Raises InputError, before anything is written, for a folder without the model,
    without the card that the figures go into, a loop table over fewer than one seed, or
    a data folder that is not a `lander dataset` folder with a test split."""
    from sim.errors import InputError

    dest = Path(dest) if dest else DEFAULT_MODEL.parent
    needed = {DEFAULT_MODEL.name: "no shipped model here"}
    if loop_seeds is not None or metrics_data is not None:
        needed["model_card.json"] = "no model card here"
    for name, what in needed.items():
        if not (dest / name).is_file():
            raise InputError(str(dest / name), "--dest", what)
    if loop_seeds is not None and loop_seeds < 1:
        raise InputError(
            "lander ship-model", "--loop-seeds", f"--loop-only needs N >= 1, got {loop_seeds}"
        )
    if metrics_data is not None:
        for opt, folder in (("--data", metrics_data), ("--full-res-data", full_res_data)):
            if folder is not None and not _has_test_images(Path(folder)):
                raise InputError(
                    str(folder), opt, "not a `lander dataset` folder with a test split"
                )
    if floors:
        write_quality_floors(dest / DEFAULT_MODEL.name, dest, threads)
    if loop_seeds is not None:
        write_loop_figures(dest, loop_seeds)
    if metrics_data is not None:
        write_test_metrics(dest, metrics_data, full_res_data, threads)


def _has_test_images(folder: Path) -> bool:
    """Whether ``folder`` is a `lander dataset` folder whose test split holds images."""
    try:
        splits = json.loads((folder / "splits.json").read_text())
        return bool(splits["test"]["images"])
    except (OSError, ValueError, KeyError, TypeError):
        return False
