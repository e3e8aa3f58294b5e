"""Quality of a hazard detector on a dataset split (no torch needed).

    lander evaluate --data DIR [--model MODEL.onnx] [--split test] [--no-classical]

Metrics, for the network and, evaluated the same way, the `ClassicalDetector`:
- per-class IoU over all pixels of the split (confusion matrix);
- precision of the pixels predicted safe (how often "safe" is really safe);
- rock object recall by diameter bin (0.3-0.5 m, 0.5-1 m, > 1 m): a truth rock (from the
  truth rock list projected into the image, `meta.rocks`, visible and labelled ROCK in the
  truth image near its centre) is found when a predicted ROCK pixel lies within its
  projected radius + 2 px of its centre; also with any hazard class (``rock_recall_any``);
- crater recall (all labelled craters and those over 5 m): a crater is found when at
  least 10 % of the pixels of a disc of 0.35 x its projected diameter around its centre
  are predicted CRATER (the crater must have >= 30 % truth CRATER pixels in that disc);
  those over 5 m also by diameter (5-8, 8-12, 12-20, over 20 m);
- clear VFDE sites, the question the HDA asks of the mask: a pixel is a clear site when a
  VFDE disc (10 m) centred there holds only safe pixels (the safe mask eroded by the
  disc's image at the image centre, `vfde_kernel`); site precision is how often a site
  the detector calls clear is clear in the truth, site recall how many of the truth's
  clear sites it finds;
- where the false-safe pixels lie: near a predicted hazard (an outline a little off), on
  the truth hazard's outline (a hazard pixel with a safe 8-neighbour: the band where a
  pixel-centre label and a mixed pixel disagree), and the safe-pixel precision with that
  band not counted (the void band of PASCAL VOC's evaluation, one pixel wide here);
- the truth's own ceilings for the pixel metric, detector-free: the safe-pixel precision of
  the truth labels with every hazard outline one pixel in (4-neighbour erosion), and with
  every hazard region under `SMALL_REGION_PX` pixels missed. A target above them asks for
  outlines right to under a pixel, or for every such region found. And the same for clear
  sites: the site precision of the truth labels with every hazard region under k pixels
  missed (k in `SITE_CEILING_PX`), since one small rock missed inside a disc of some
  thousand pixels is enough to call a site clear that is not.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np

from hda import labels as L
from hda.config import HdaConfig
from hda.types import Frame

N = 5
ROCK_BINS = ((0.3, 0.5), (0.5, 1.0), (1.0, float("inf")))
# Crater recall over 5 m, split by diameter (which sizes the detector misses).
CRATER_BINS = ((5.0, 8.0), (8.0, 12.0), (12.0, 20.0), (20.0, float("inf")))


def _bin_key(lo: float, hi: float) -> str:
    return f"{lo:g}-{hi:g}m" if np.isfinite(hi) else f"over_{lo:g}m"


VFDE_M = HdaConfig.vfde_m  # the site size the metrics ask about: the pipeline's default
BOUNDARY_PX = 2.0  # a false-safe pixel this near a predicted hazard is a boundary error
NEAR_KEY = f"within_{BOUNDARY_PX:g}px_of_predicted_hazard"
SMALL_REGION_PX = 5  # the small-region ceiling: hazard regions under this many pixels missed
SITE_CEILING_PX = (2, 3, 5)  # the clear-site ceilings: hazard regions under k px missed
_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
_SQUARE = np.ones((3, 3), np.uint8)


def vfde_kernel(meta: dict, vfde_m: float = VFDE_M) -> np.ndarray:
    """Elliptic structuring element of a VFDE disc's image at the centre of a frame
    (flat ground, the frame's K and pose from its metadata)."""
    from hda import footprint as fp

    w, h = meta["width_px"], meta["height_px"]
    ew, eh = fp.vfde_extent_px(
        (w - 1) / 2,
        (h - 1) / 2,
        vfde_m,
        np.array(meta["K"]),
        np.array(meta["R_WC"]),
        np.array(meta["r_W_m"]),
    )
    if not (np.isfinite(ew) and np.isfinite(eh)):
        raise ValueError("the image centre does not see the ground")
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (int(ew) | 1, int(eh) | 1))


def clear_sites(safe: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Pixels where a VFDE disc (kernel) holds only safe pixels."""
    return cv2.erode(safe.astype(np.uint8), kernel, borderValue=0) > 0


def _disc(shape, u, v, r):
    h, w = shape
    r = max(1.0, r)
    x0, x1 = max(0, int(u - r)), min(w, int(u + r) + 1)
    y0, y1 = max(0, int(v - r)), min(h, int(v + r) + 1)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    m = (xx - u) ** 2 + (yy - v) ** 2 <= r * r
    return (slice(y0, y1), slice(x0, x1)), m


def truth_terms_of(truth: np.ndarray, meta: dict) -> dict:
    """What `_Acc.add` needs of the truth alone, whatever the detector: the valid mask,
    the hazard outline band, the truth's clear sites and its own ceilings' counts."""
    # Unknown ground (hda.labels.UNKNOWN: a DEM's nodata, beyond the modelled terrain)
    # is void, as in segmentation benchmarks: no metric counts a prediction there.
    valid = truth != L.UNKNOWN
    truth_safe = truth == L.SAFE
    hazard = (~truth_safe & valid).astype(np.uint8)
    outline = (hazard > 0) & (cv2.dilate(truth_safe.astype(np.uint8), _SQUARE) > 0)
    n_safe = int(truth_safe.sum())
    _, comp, stats, _ = cv2.connectedComponentsWithStats(hazard, connectivity=8)
    area = stats[:, cv2.CC_STAT_AREA]
    small = area < SMALL_REGION_PX
    small[0] = False  # component 0 is the safe background
    ker = vfde_kernel(meta)
    ts = clear_sites(truth_safe, ker)
    oracle_sites = {}
    for k in SITE_CEILING_PX:
        missed = area < k
        missed[0] = False
        oracle = clear_sites(truth_safe | missed[comp], ker)
        oracle_sites[k] = (int(oracle.sum()), int((oracle & ts).sum()))
    return {
        "valid": valid,
        "outline": outline,
        "kernel": ker,
        "truth_sites": ts,
        "oracle_outline": (int(((cv2.erode(hazard, _CROSS) == 0) & valid).sum()), n_safe),
        "oracle_small": (n_safe + int(small[comp].sum()), n_safe),
        "oracle_sites": oracle_sites,
    }


class _Acc:
    def __init__(self):
        self.conf = np.zeros((N, N), np.int64)
        self.rock = {b: [0, 0, 0] for b in ROCK_BINS}  # found rock class, found any, total
        self.crater = {"all": [0, 0], "over_5m": [0, 0]} | {
            _bin_key(*b): [0, 0] for b in CRATER_BINS
        }
        self.sites = [0, 0, 0]  # predicted clear, of those truly clear, truly clear
        self.false_safe_near = 0  # false-safe pixels within BOUNDARY_PX of a predicted hazard
        self.false_safe_outline = 0  # false-safe pixels on a truth hazard's outline
        # Detector-free ceilings: [safe, truth-safe] pixels of the two label oracles.
        self.oracle_outline = [0, 0]
        self.oracle_small = [0, 0]
        self.oracle_sites = {k: [0, 0] for k in SITE_CEILING_PX}  # [called clear, truly clear]
        self.times = []

    def add(self, pred, truth, meta, truth_terms: dict | None = None):
        """Count one image; ``truth_terms`` (`truth_terms_of(truth, meta)`) when the caller
        scores several detectors on the same truth, so that it is computed once."""
        t = truth_terms if truth_terms is not None else truth_terms_of(truth, meta)
        valid = t["valid"]
        self.conf += np.bincount(
            truth[valid].astype(np.int64) * N + pred[valid], minlength=N * N
        ).reshape(N, N)
        pred_safe = (pred == L.SAFE) & valid
        # Distance of each predicted-safe pixel to the nearest predicted hazard pixel.
        to_hazard = cv2.distanceTransform(pred_safe.astype(np.uint8), cv2.DIST_L2, 5)
        self.false_safe_near += int(
            ((truth != L.SAFE) & pred_safe & (to_hazard <= BOUNDARY_PX)).sum()
        )
        self.false_safe_outline += int((t["outline"] & pred_safe).sum())
        for mine, got in (
            (self.oracle_outline, t["oracle_outline"]),
            (self.oracle_small, t["oracle_small"]),
        ):
            mine[0] += got[0]
            mine[1] += got[1]
        for k, got in t["oracle_sites"].items():
            self.oracle_sites[k][0] += got[0]
            self.oracle_sites[k][1] += got[1]
        ps, ts = clear_sites(pred_safe, t["kernel"]), t["truth_sites"]
        self.sites[0] += int(ps.sum())
        self.sites[1] += int((ps & ts).sum())
        self.sites[2] += int(ts.sum())
        for r in meta.get("rocks", []):
            if not r["visible"]:
                continue
            rad = 0.5 * r["diameter_px"]
            sl, m = _disc(truth.shape, r["u"], r["v"], rad + 1.0)
            if not (truth[sl][m] == L.ROCK).any():
                continue
            sl2, m2 = _disc(truth.shape, r["u"], r["v"], rad + 2.0)
            p = pred[sl2][m2]
            for b in ROCK_BINS:
                if b[0] <= r["diameter_m"] < b[1]:
                    self.rock[b][0] += int((p == L.ROCK).any())
                    self.rock[b][1] += int((p != L.SAFE).any())
                    self.rock[b][2] += 1
        for c in meta.get("craters", []):
            sl, m = _disc(truth.shape, c["u"], c["v"], 0.35 * c["diameter_px"])
            if m.sum() < 4 or (truth[sl][m] == L.CRATER).mean() < 0.3:
                continue
            found = int((pred[sl][m] == L.CRATER).mean() >= 0.1)
            d = c["diameter_m"]
            bins = tuple(_bin_key(lo, hi) for lo, hi in CRATER_BINS if lo < d <= hi)
            for k in ("all",) + (("over_5m",) if d > 5.0 else ()) + bins:
                self.crater[k][0] += found
                self.crater[k][1] += 1

    def result(self) -> dict:
        c = self.conf
        tp = np.diag(c).astype(float)
        iou = tp / np.maximum(c.sum(0) + c.sum(1) - tp, 1)
        safe_prec = tp[L.SAFE] / max(c[:, L.SAFE].sum(), 1)
        hazard_truth = c[1:, :].sum()
        out = {
            "iou": {L.NAMES[i]: float(iou[i]) for i in range(N)},
            "mean_iou": float(iou.mean()),
            "safe_precision": float(safe_prec),
            "safe_recall": float(tp[L.SAFE] / max(c[L.SAFE].sum(), 1)),
            "hazard_recall_pixels": float(c[1:, 1:].sum() / max(hazard_truth, 1)),
            "site_precision": self.sites[1] / self.sites[0] if self.sites[0] else None,
            "site_recall": self.sites[1] / self.sites[2] if self.sites[2] else None,
            "shadow_iou": float(iou[L.SHADOW]),
            "rock_recall": {},
            "rock_recall_any_hazard": {},
            "rock_counts": {},
            "crater_recall": {k: (v[0] / v[1] if v[1] else None) for k, v in self.crater.items()},
            "crater_counts": {k: v[1] for k, v in self.crater.items()},
            "false_safe": {
                "by_truth_class": {
                    L.NAMES[i]: float(c[i, L.SAFE] / max(c[:, L.SAFE].sum(), 1))
                    for i in L.HAZARD_CLASSES
                },
                NEAR_KEY: float(self.false_safe_near / max(c[1:, L.SAFE].sum(), 1)),
                "on_truth_outline": float(self.false_safe_outline / max(c[1:, L.SAFE].sum(), 1)),
            },
            "safe_precision_outline_void": float(
                tp[L.SAFE] / max(c[:, L.SAFE].sum() - self.false_safe_outline, 1)
            ),
            "truth_ceilings": {
                "safe_precision_outlines_1px_in": self.oracle_outline[1]
                / max(self.oracle_outline[0], 1),
                f"safe_precision_regions_under_{SMALL_REGION_PX}px_missed": self.oracle_small[1]
                / max(self.oracle_small[0], 1),
            }
            | {
                f"site_precision_regions_under_{k}px_missed": (v[1] / v[0] if v[0] else None)
                for k, v in self.oracle_sites.items()
            },
            "confusion_truth_rows": c.tolist(),
        }
        for b, (f, a, n) in self.rock.items():
            key = f"{b[0]}-{b[1]}m" if np.isfinite(b[1]) else f"over_{b[0]}m"
            out["rock_recall"][key] = f / n if n else None
            out["rock_recall_any_hazard"][key] = a / n if n else None
            out["rock_counts"][key] = n
        if self.times:
            out["median_detect_s"] = float(np.median(self.times))
        return out


def evaluate_detectors(items, detectors: dict) -> dict:
    """Metrics per detector over items (image, labels, meta)."""
    accs = {k: _Acc() for k in detectors}
    for img, lab, meta in items:
        frame = Frame(img, np.array(meta["K"]), np.array(meta["R_WC"]), np.array(meta["r_W_m"]))
        terms = truth_terms_of(lab, meta)  # once per image, not per detector
        for k, det in detectors.items():
            t0 = time.perf_counter()
            pred = det.detect(frame)
            accs[k].times.append(time.perf_counter() - t0)
            accs[k].add(pred, lab, meta, terms)
    return {k: a.result() for k, a in accs.items()}


def load_items(data_dir, split: str):
    data = Path(data_dir)
    splits = json.loads((data / "splits.json").read_text())
    for i in splits[split]["images"]:
        img = cv2.imread(str(data / "images" / f"{i}.png"))[..., ::-1].copy()
        lab = cv2.imread(str(data / "labels" / f"{i}.png"), cv2.IMREAD_UNCHANGED)
        yield img, lab, json.loads((data / "meta" / f"{i}.json").read_text())


def evaluate(
    data_dir, model_path=None, split="test", classical=True, safe_bias=None, long_side_px=None
) -> dict:
    """Network (and classical baseline) metrics on a split; adds image and seed counts.

    safe_bias: an operating point other than the model's calibrated one; long_side_px: an
    input size other than the model's policy (the metrics stay at the images' size)."""
    from hda.detectors import ClassicalDetector
    from hda.network import NetworkDetector

    dets = {
        "network": NetworkDetector(model_path, long_side_px=long_side_px, safe_logit_bias=safe_bias)
    }
    if classical:
        dets["classical"] = ClassicalDetector()
    res = evaluate_detectors(load_items(data_dir, split), dets)
    splits = json.loads((Path(data_dir) / "splits.json").read_text())
    res["split"] = split
    res["images"] = len(splits[split]["images"])
    res["terrain_seeds"] = splits[split]["terrain_seeds"]
    return res


def _cal(record) -> str:
    c = record.get("safe_bias_calibration") or {}
    if not c:
        return "not calibrated"
    if "site_precision" not in c:  # a record from before the site rule
        return f"val pixel precision {c['safe_precision']:.3f} at recall {c['safe_recall']:.3f}"
    fixed = ""
    if c.get("rule_choice"):
        r = c["rule_choice"]
        fixed = (
            f"that rule chose {r['bias']} (val clear-site precision {r['site_precision']:.3f}, "
            f"recall {r['site_recall']:.3f}, F {r['site_f_beta']:.3f}; at the fixed bias "
            f"F {c['site_f_beta']:.3f}); "
        )
    return fixed + (
        f"on val: clear-site precision {c['site_precision']:.3f}, recall {c['site_recall']:.3f}; "
        f"safe-pixel precision {c['safe_precision']:.3f} at recall {c['safe_recall']:.3f}. "
        f"The pixel target (precision >= {c['pixel_target']} at recall >= "
        f"{c['pixel_target_min_recall']}) is {'reached' if c['reached_target'] else 'not reached'}"
        f" at any bias: the best precision with that recall is "
        f"{c['best_pixel_precision_at_min_recall']:.3f}"
    )


def _chosen(record) -> str:
    c = record.get("safe_bias_calibration") or {}
    if c.get("rule_choice"):
        return f"Fixed by the shipper (`{c['fixed_by']}`; the notes say why), not by the rule"
    return "Chosen"


def _resumed(record) -> str:
    n = int(record.get("resumed") or 0)
    return f" (resumed {n} time{'s' if n != 1 else ''} from its checkpoint)" if n else ""


def _init(record) -> str:
    if not record.get("init"):
        return "from random initialisation, "
    return (
        f"starting from the weights `{record['init']}` ({record.get('init_note', 'fine-tuned')}"
        + ("; BatchNorms folded by the export and frozen" if record.get("frozen_batchnorm") else "")
        + "), "
    )


def _shipped(record) -> str:
    cmd = record.get("shipped_by")
    return f"; every number below comes from `{cmd}`" if cmd else ""


def _false_safe(m: dict) -> str:
    fs = m.get("false_safe")
    if not fs:
        return ""
    share = ", ".join(f"{k} {v:.3f}" for k, v in fs["by_truth_class"].items())
    near = fs[NEAR_KEY]
    ceil = m["truth_ceilings"]
    small = ceil[f"safe_precision_regions_under_{SMALL_REGION_PX}px_missed"]
    return (
        f"False-safe pixels of the network, as shares of its predicted-safe pixels, by truth "
        f"class: {share}; {near:.2f} of them lie within {BOUNDARY_PX:g} px of a predicted "
        "hazard (outlines a little off), the rest in hazards missed whole.\n"
        f"{fs['on_truth_outline']:.2f} of them are on a truth hazard's outline (a hazard "
        "pixel next to a safe one); with that one-pixel band not counted, the safe-pixel "
        f"precision is {m['safe_precision_outline_void']:.3f}.\n"
        "The truth's own ceilings for the pixel metric (no detector): the truth labels "
        "with every hazard outline one pixel in have a safe-pixel precision of "
        f"{ceil['safe_precision_outlines_1px_in']:.3f}; with every hazard region under "
        f"{SMALL_REGION_PX} px missed, {small:.3f}.\n" + _site_ceilings(ceil)
    )


def _site_ceilings(ceil: dict) -> str:
    got = [(k, ceil.get(f"site_precision_regions_under_{k}px_missed")) for k in SITE_CEILING_PX]
    got = [(k, v) for k, v in got if v is not None]
    if not got:
        return ""
    parts = ", ".join(f"under {k} px {v:.3f}" for k, v in got)
    return (
        "The same for clear 10 m sites: the site precision of the truth labels with every "
        f"hazard region under k px missed: {parts} (one small rock missed inside a disc of "
        "some thousand pixels calls a site clear that is not).\n"
    )


def _fmt(v):
    return "n/a" if v is None else f"{v:.3f}"


def write_card(card_dir, model_path, record: dict, metrics: dict) -> Path:
    """Write MODEL_CARD.md and model_card.json (training record + metrics) to card_dir."""
    card_dir = Path(card_dir)
    card_dir.mkdir(parents=True, exist_ok=True)
    blob = {"model": Path(model_path).name, "training": record, "metrics": metrics}
    (card_dir / "model_card.json").write_text(json.dumps(blob, indent=1))
    n, c = metrics["network"], metrics.get("classical")
    rows = [
        ("IoU " + L.NAMES[i], n["iou"][L.NAMES[i]], c and c["iou"][L.NAMES[i]]) for i in range(N)
    ]
    rows += [
        ("safe-pixel precision", n["safe_precision"], c and c["safe_precision"]),
        ("safe-pixel recall", n["safe_recall"], c and c["safe_recall"]),
        ("clear 10 m site precision", n.get("site_precision"), c and c.get("site_precision")),
        ("clear 10 m site recall", n.get("site_recall"), c and c.get("site_recall")),
    ]
    rows += [
        (f"rock recall {k}", v, c and c["rock_recall"][k]) for k, v in n["rock_recall"].items()
    ]
    rows += [
        (f"rock recall (any hazard) {k}", v, c and c["rock_recall_any_hazard"][k])
        for k, v in n["rock_recall_any_hazard"].items()
    ]
    rows += [
        (f"crater recall {k}", v, c and c["crater_recall"][k])
        for k, v in n["crater_recall"].items()
    ]
    table = "\n".join(f"| {a} | {_fmt(b)} | {_fmt(x) if c else 'n/a'} |" for a, b, x in rows)
    rc = ", ".join(f"{k}: {v}" for k, v in n["rock_counts"].items())
    cc = ", ".join(f"{k}: {v}" for k, v in n["crater_counts"].items())
    md = f"""# Hazard network model card (`{Path(model_path).name}`)

Written by `hda.train.evaluate.write_card` (numbers from `model_card.json`){_shipped(record)}.

## Model
{record.get("architecture", "")}MobileNetV2 (width {record.get("width_multiplier")}, hand-written,
trained from scratch: no pretrained weights) + FPN-lite top-down decoder (strides 32 to 4,
{record.get("fpn_channels")} channels, plus a stride-2 lateral), per-pixel logits for the 5
hda.labels classes (safe, rock, crater, shadow, slope) at stride 2. {record.get("params")}
parameters. Input (N, 3, H, W) float32 RGB in [0, 1], H and W multiples of 32 (dynamic).
Input policy: {_policy(record)}.

Operating point: safe-logit bias {record.get("safe_bias_calibration", {}).get("bias")},
hazard dilation {record.get("safe_bias_calibration", {}).get("hazard_dilate_px", 0)} px, stored
in the ONNX metadata `safe_logit_bias`, `hazard_dilate_px` (a scenario can override the bias:
`hda.network_safe_bias`). {_chosen(record)} on the validation split by `hda.train.train.calibrate` for
what the HDA asks of the mask: the highest F0.5 (precision weighted) of clear sites, the
pixels where a 10 m VFDE disc holds only safe pixels, against the truth's clear sites;
{_cal(record)}.

## Data
`lander dataset` renders (MuJoCo, {_size(record)}, K scaled from the paper's camera), altitude
300 to 500 m on the 45 deg line of sight to the ILS, yaw +-15 deg, sun elevation 5 to 60
deg and any azimuth, rock abundance k 0.02 to 0.2, crater density scale 0.5 to 2, {_views(record)}
viewpoints per terrain. Splits by terrain seed (last digit 8 val, 9 test).
Terrain seeds: {json.dumps(record.get("terrain_seeds"))}. Training images: {record.get("train_images")}.

## Training
`{record.get("command")}`: {record.get("steps")} steps{_resumed(record)}, batch {record.get("batch")}, random crops
{record.get("crop")}, AdamW lr {record.get("lr")} (warm-up + cosine over the time budget),
{_init(record)}{record.get("loss", "class-weighted cross-entropy + 0.5 soft Dice over the hazard classes")}
(class weights {[round(w, 2) for w in record.get("class_weights", [])]}),
augmentation: {record.get("augmentation", "flips / gain / gamma / blur / noise")},
torch {record.get("torch_version", "")} CPU, {record.get("threads")} thread(s):
{record.get("train_s", 0) / 60:.1f} min. Final loss {record.get("final_loss")}. ONNX opset 17,
onnxruntime vs torch max |diff| {record.get("onnx_max_abs_diff")}.

## Quality on the test split ({metrics["images"]} images, terrain seeds {metrics["terrain_seeds"]})
Evaluate: `lander evaluate --data DIR --model {Path(model_path).name}`.{_remeasured(metrics)}
Object counts: rocks {rc}; craters {cc}.

| metric | network | classical baseline |
| --- | --- | --- |
{table}

{_false_safe(n)}
Targets (issue 6): safe-pixel precision >= 0.99, rock recall over 1 m >= 0.95, crater
recall over 5 m >= 0.9, better than the classical detector on every class.
Clear-site metrics: a pixel is a clear site when the 10 m VFDE disc centred there (its image
at the frame centre) holds only safe pixels; precision is how often a site the detector
calls clear is clear in the truth labels.
"""
    if "loop" in record:
        md += loop_section(record["loop"])
    for key, title in (
        ("input_policy", "Input policy"),
        ("latency", "Latency"),
        ("notes", "Notes"),
    ):
        if key in record:
            v = record[key]
            body = v if isinstance(v, str) else "```json\n" + json.dumps(v, indent=1) + "\n```"
            md += f"\n## {title}\n{body}\n"
    (card_dir / "MODEL_CARD.md").write_text(md)
    return card_dir / "MODEL_CARD.md"


def _remeasured(metrics: dict) -> str:
    """The card's line on a re-measured test split (`lander ship-model --metrics-only`)."""
    by = metrics.get("measured_by")
    return f"\nRe-measured for the shipped model by `{by}`." if by else ""


def _views(record: dict) -> int:
    """Viewpoints per training terrain (4 for the 1024 px set)."""
    seeds = (record.get("terrain_seeds") or {}).get("train") or []
    return round(record["train_images"] / len(seeds)) if seeds and "train_images" in record else 4


def _size(record: dict) -> str:
    w, h = record.get("image_size_px", (1024, 768))  # records before the key: 1024 x 768
    return f"{w} x {h}"


def _policy(record: dict) -> str:
    """The input policy in words: the model's long side is its training images', times
    the training's upsampling (`lander train --upsample`)."""
    up = int(record.get("upsample", 1))
    long_side = max(record.get("image_size_px", (1024, 768))) * up
    if up > 1:
        how = f"enlarged {up} x to a {long_side} px long side"
    elif long_side == 1024:
        how = "resized to a 1024 px long side (the paper's policy)"
    else:
        how = f"resized to a {long_side} px long side (the full frame of a {long_side} px camera)"
    return f"the frame is {how}, like the\ntraining images (rendered at {_size(record)})"


def loop_section(loop: dict) -> str:
    """The card's table of top sites truly safe in the loop (`sim.top_site.loop_figures`)."""
    rows = "\n".join(
        f"| `{name}` | {v['network']}/{v['of']} | {v['labels']}/{v['of']} |"
        for name, v in loop["scenarios"].items()
    )
    by = f" Measured by `{loop['command']}`." if loop.get("command") else ""
    return (
        f"\n## In the loop\nSeeds {loop['seeds']}; {loop['what']}.{by}\n\n"
        f"| scenario | this model | truth labels |\n| --- | --- | --- |\n{rows}\n"
    )


def card_figures(m: dict) -> dict:
    """The figures of the model card's quality table, by row name, from one detector's
    `evaluate` metrics."""
    out = {f"IoU {L.NAMES[i]}": m["iou"][L.NAMES[i]] for i in range(N)}
    out["safe-pixel precision"] = m["safe_precision"]
    out["safe-pixel recall"] = m["safe_recall"]
    out["clear 10 m site precision"] = m.get("site_precision")
    out["clear 10 m site recall"] = m.get("site_recall")
    out.update({f"rock recall {k}": v for k, v in m["rock_recall"].items()})
    out.update({f"rock recall (any hazard) {k}": v for k, v in m["rock_recall_any_hazard"].items()})
    out.update({f"crater recall {k}": v for k, v in m["crater_recall"].items()})
    return out


def compare_figures(float_m: dict, int8_m: dict, tolerance: float = 0.01) -> dict:
    """Row by row: float, int8, difference; the largest |difference| and whether every
    figure lies within ``tolerance`` (1 point) of the float model's."""
    a, b = card_figures(float_m), card_figures(int8_m)
    rows, worst = [], (0.0, None)
    for k, v in a.items():
        d = None if v is None or b[k] is None else b[k] - v
        rows.append({"metric": k, "float": v, "int8": b[k], "diff": d})
        if d is not None and abs(d) > worst[0]:
            worst = (abs(d), k)
    return {
        "rows": rows,
        "max_abs_diff": worst[0],
        "worst_metric": worst[1],
        "tolerance": tolerance,
        "within_tolerance": worst[0] <= tolerance,
    }


def write_quantized_card(card_dir, model_path, record: dict, metrics: dict) -> Path:
    """Write MODEL_CARD_int8.md and model_card_int8.json for a quantized model: how it was
    made (`hda.train.quantize.quantize_model`'s record) and the card's figures on a test
    split beside the float model's (metrics: {'float': ..., 'int8': ..., 'images',
    'terrain_seeds', 'data'}), with an optional latency record (``record['latency']``)."""
    card_dir = Path(card_dir)
    card_dir.mkdir(parents=True, exist_ok=True)
    cmp = compare_figures(metrics["float"], metrics["int8"])
    blob = {"model": Path(model_path).name, "quantization": record, "metrics": metrics}
    blob["comparison"] = cmp
    (card_dir / "model_card_int8.json").write_text(json.dumps(blob, indent=1, default=str))
    table = "\n".join(
        f"| {r['metric']} | {_fmt(r['float'])} | {_fmt(r['int8'])} | "
        + ("n/a" if r["diff"] is None else f"{r['diff']:+.3f}")
        + " |"
        for r in cmp["rows"]
    )
    meta = record.get("metadata", {})
    lat = record.get("latency")
    lat_md = ""
    if lat:
        lat_md = (
            f"\n## Latency\n{lat['width']} x {lat['height']} frame, {lat['threads']} "
            "onnxruntime threads, median ms, float and INT8 timed in turns "
            "(`lander bench hda` prints the same table; the machine was shared, so rerun it):\n\n"
            "| model | onnxruntime | with pre/post-processing |\n| --- | --- | --- |\n"
            f"| float | {lat['network_ort_ms']:.1f} | {lat['network_detect_ms']:.1f} |\n"
            f"| INT8 | {lat['int8_ort_ms']:.1f} | {lat['int8_detect_ms']:.1f} |\n"
        )
        if "ssd_total_ms" in lat:
            lat_md += (
                f"| paper SSD-MobileNetV2-FPNlite (float, untrained) | {lat['ssd_ort_ms']:.1f} "
                f"| {lat['ssd_total_ms']:.1f} (with NMS) |\n"
            )
    md = f"""# Hazard network INT8 model card (`{Path(model_path).name}`)

Written by `hda.train.evaluate.write_quantized_card` (numbers from `model_card_int8.json`);
made by `{record.get("command", "lander quantize")}`.

## Model
{meta.get("quantization", "")}.
Float model: `{Path(record.get("model", "")).name}` (`MODEL_CARD.md`); the metadata
(operating point `safe_logit_bias` {meta.get("safe_logit_bias")}, `hazard_dilate_px`
{meta.get("hazard_dilate_px")}, classes, input policy) is the float model's, with
`precision` = `int8`. Size {record.get("int8_mb", 0):.2f} MB (float {record.get("float_mb", 0):.2f} MB).
Run it with `hda.network_precision: int8` in a scenario (`HdaConfig.network_precision`).

## Quality on the test split beside the float model
{metrics["images"]} images of `{metrics.get("data", "")}`, terrain seeds {metrics["terrain_seeds"]};
`lander evaluate --data DIR --model {Path(model_path).name}` (and the float model). Every
figure within {cmp["tolerance"]} of the float model's: **{"yes" if cmp["within_tolerance"] else "no"}**
(largest difference {cmp["max_abs_diff"]:.4f}, {cmp["worst_metric"]}).

| metric | float | INT8 | INT8 - float |
| --- | --- | --- | --- |
{table}
{lat_md}"""
    if record.get("notes"):
        md += f"\n## Notes\n{record['notes']}\n"
    (card_dir / "MODEL_CARD_int8.md").write_text(md)
    return card_dir / "MODEL_CARD_int8.md"
