"""Train the hazard network on a `lander dataset` folder, export it to ONNX, check it.

    lander train --data DIR --out MODEL.onnx [--minutes M] [--steps N]

(`sim.cli.train` parses it). CPU training on random crops with class-weighted cross-entropy
plus a soft Dice term over the hazard classes (hazards are rare), AdamW with a warm-up
and a cosine decay over the time (or step) budget. After training: export (opset 17,
dynamic H/W), compare onnxruntime with torch, choose the safe-logit bias on the
validation split (the one with the best precision-weighted F score of clear VFDE sites,
see `choose_safe_bias`), store it in the model's metadata, evaluate on the test split and write the model card.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import cv2
import numpy as np

from hda import labels as L
from hda.train import require_torch
from hda.train.evaluate import VFDE_M

N_CLASSES = 5
SAFE_PRECISION_TARGET = 0.99  # issue 6's safe-pixel precision target
SITE_F_BETA = 0.5  # the operating point's precision weight (see choose_safe_bias)
SAFE_BIASES = tuple(float(b) for b in np.arange(-2.0, 8.01, 0.25))  # the calibration curve


def load_split(data_dir, split: str):
    """Images (N, H, W, 3) uint8 RGB, labels (N, H, W) uint8 and metas of a split."""
    data = Path(data_dir)
    splits = json.loads((data / "splits.json").read_text())
    ids = splits[split]["images"]
    imgs, labs, metas = [], [], []
    for i in ids:
        imgs.append(cv2.imread(str(data / "images" / f"{i}.png"))[..., ::-1].copy())
        labs.append(cv2.imread(str(data / "labels" / f"{i}.png"), cv2.IMREAD_UNCHANGED))
        metas.append(json.loads((data / "meta" / f"{i}.json").read_text()))
    return imgs, labs, metas


def scan_new(data_dir, split: str, known: set):
    """Images of a split that are on disk (meta written last, atomically) and not in known:
    lets training pick up images that `lander dataset` is still rendering."""
    data = Path(data_dir)
    imgs, labs, ids = [], [], []
    for mp in sorted((data / "meta").glob("s*.json")):
        i = mp.stem
        if i in known:
            continue
        try:
            m = json.loads(mp.read_text())
        except (OSError, ValueError):
            continue
        if m.get("split") != split:
            known.add(i)
            continue
        img = cv2.imread(str(data / "images" / f"{i}.png"))
        lab = cv2.imread(str(data / "labels" / f"{i}.png"), cv2.IMREAD_UNCHANGED)
        if img is None or lab is None:
            continue
        known.add(i)
        imgs.append(img[..., ::-1].copy())
        labs.append(lab)
        ids.append(i)
    return imgs, labs, ids


def class_weights(labels, power=0.5, max_w=10.0, scale: dict | None = None) -> np.ndarray:
    """(freq_median / freq) ** power, clipped: rare hazard classes weigh more; then each
    class named in scale ({"crater": 1.5}) is multiplied by its factor."""
    counts = np.zeros(N_CLASSES)
    for lab in labels:
        counts += np.bincount(lab.ravel(), minlength=N_CLASSES)[:N_CLASSES]
    freq = np.maximum(counts / counts.sum(), 1e-6)
    w = (np.median(freq) / freq) ** power
    w = np.clip(w / w.min(), 1.0, max_w)
    by_name = {v: k for k, v in L.NAMES.items()}
    for name, factor in (scale or {}).items():
        w[by_name[name]] *= float(factor)
    return w


def parse_class_scale(items) -> dict:
    """["crater=1.5", ...] -> {"crater": 1.5}; ValueError naming the bad item."""
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or name not in L.NAMES.values():
            raise ValueError(
                f"--class-scale {item!r}: expected CLASS=FACTOR, CLASS one of "
                f"{', '.join(L.NAMES.values())}"
            )
        try:
            factor = float(value)
        except ValueError:
            factor = float("nan")
        if not factor > 0:
            raise ValueError(f"--class-scale {item!r}: FACTOR must be a positive number")
        out[name] = factor
    return out


class CropSampler:
    """Random crops with photometric augmentation (gain, gamma, blur, noise), flips and
    90 deg rotations (square crops; the label rotates with the image).

    upsample: each crop is cut at 1 / upsample of its size and enlarged by that integer
    factor as `hda.network.NetworkDetector.preprocess` enlarges a frame for a long side
    above its own (INTER_AREA; the label by nearest): a model for frames run upsampled.
    """

    def __init__(self, imgs, labs, crop=(256, 256), seed=0, upsample: int = 1):
        self.imgs, self.labs = imgs, labs
        self.ch, self.cw = crop[1], crop[0]
        self.rng = np.random.default_rng(seed)
        self.upsample = int(upsample)
        if self.upsample < 1 or self.ch % self.upsample or self.cw % self.upsample:
            raise ValueError(f"upsample {upsample} must be >= 1 and divide the crop {crop}")

    def add(self, imgs, labs):
        self.imgs = list(self.imgs) + list(imgs)
        self.labs = list(self.labs) + list(labs)

    def sample(self, batch: int):
        r = self.rng
        xs = np.empty((batch, 3, self.ch, self.cw), np.float32)
        ys = np.empty((batch, self.ch, self.cw), np.int64)
        for b in range(batch):
            k = int(r.integers(len(self.imgs)))
            img, lab = self.imgs[k], self.labs[k]
            h, w = lab.shape
            f, ch, cw = self.upsample, self.ch // self.upsample, self.cw // self.upsample
            y0, x0 = int(r.integers(h - ch + 1)), int(r.integers(w - cw + 1))
            im, lb = img[y0 : y0 + ch, x0 : x0 + cw], lab[y0 : y0 + ch, x0 : x0 + cw]
            if f > 1:
                im = cv2.resize(im, (self.cw, self.ch), interpolation=cv2.INTER_AREA)
                lb = cv2.resize(lb, (self.cw, self.ch), interpolation=cv2.INTER_NEAREST)
            im = im.astype(np.float32) / 255.0
            if r.random() < 0.5:
                im, lb = im[:, ::-1], lb[:, ::-1]
            if r.random() < 0.5:
                im, lb = im[::-1], lb[::-1]
            if self.ch == self.cw:
                k90 = int(r.integers(4))
                if k90:
                    im, lb = np.rot90(im, k90), np.rot90(lb, k90)
            if r.random() < 0.3:
                s = float(r.uniform(0.3, 1.0))
                im = cv2.GaussianBlur(np.ascontiguousarray(im), (0, 0), s)
            im = np.clip(im, 0, 1) ** float(r.uniform(0.8, 1.25)) * float(r.uniform(0.7, 1.3))
            im = im + r.normal(0, float(r.uniform(0, 0.02)), im.shape).astype(np.float32)
            xs[b] = np.clip(im, 0, 1).transpose(2, 0, 1)
            ys[b] = lb
        return xs, ys


def make_loss(torch, weights, safe_w=1.0, hazard_w=3.0, gamma=2.0):
    """Class-weighted CE + 0.5 soft Dice over the hazard classes + safe_w x a focal binary
    safe-vs-hazard term in which hazard pixels weigh hazard_w (calling a hazard safe is the
    costly error: it is what lowers safe-pixel precision)."""
    F = torch.nn.functional
    w = torch.tensor(weights, dtype=torch.float32)

    def loss_fn(logits, target):
        # Logits are at stride 2: downsample the target by nearest (take every 2nd pixel).
        s = target.shape[-1] // logits.shape[-1]
        t = target[:, s // 2 :: s, s // 2 :: s] if s > 1 else target
        # Unknown ground (hda.labels.UNKNOWN) is void: it weighs in no term.
        valid = t != L.UNKNOWN
        ce = F.cross_entropy(logits, t, weight=w, ignore_index=L.UNKNOWN)
        t = t.masked_fill(~valid, L.SAFE)
        v = valid[:, None].float()
        p = logits.softmax(1) * v
        oh = F.one_hot(t, N_CLASSES).permute(0, 3, 1, 2).float() * v
        inter = (p * oh).sum((0, 2, 3))
        den = p.sum((0, 2, 3)) + oh.sum((0, 2, 3))
        dice = 1 - (2 * inter + 1) / (den + 1)
        loss = ce + 0.5 * dice[1:].mean()
        if safe_w:
            lse = torch.logsumexp(logits, 1)
            log_ps = logits[:, 0] - lse
            log_ph = torch.logsumexp(logits[:, 1:], 1) - lse
            haz = (t != L.SAFE).float()
            ps = log_ps.exp()
            wpx = (haz * hazard_w + (1 - haz)) * v[:, 0]
            bce = -(haz * hazard_w * ps**gamma * log_ph + (1 - haz) * (1 - ps) ** gamma * log_ps)
            loss = loss + safe_w * (bce * v[:, 0]).sum() / wpx.sum().clamp(min=1.0)
        return loss

    return loss_fn


def export_onnx(torch, model, path, metadata: dict, opset=17) -> float:
    """Export with dynamic H/W (dynamo=False), add metadata, return max |ORT - torch|."""
    import onnx

    model.eval()
    x = torch.rand(1, 3, 256, 320)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.onnx.export(
        model,
        (x,),
        str(tmp),
        input_names=["image"],
        output_names=["logits"],
        dynamic_axes={"image": {0: "n", 2: "h", 3: "w"}, "logits": {0: "n", 2: "h2", 3: "w2"}},
        opset_version=opset,
        dynamo=False,
    )
    m = onnx.load(str(tmp))
    for k, v in metadata.items():
        p = m.metadata_props.add()
        p.key, p.value = str(k), str(v)
    onnx.save(m, str(tmp))
    from hda.network import make_session

    sess = make_session(tmp, 2)
    err = 0.0
    for shape in ((1, 3, 256, 320), (1, 3, 768, 1024)):
        xi = torch.rand(*shape)
        with torch.no_grad():
            ref = model(xi).numpy()
        got = sess.run(None, {"image": xi.numpy()})[0]
        err = max(err, float(np.abs(got - ref).max()))
    if err > 1e-3:
        raise RuntimeError(f"ONNX export does not match torch (max abs diff {err:.2e})")
    tmp.replace(path)
    return err


def site_f_beta(precision, recall, beta=SITE_F_BETA):
    """F_beta of clear sites from their precision and recall (scalars or arrays)."""
    b2 = beta * beta
    return (1 + b2) * precision * recall / np.maximum(b2 * precision + recall, 1e-12)


def choose_safe_bias(
    model_path,
    data_dir,
    split="val",
    beta=SITE_F_BETA,
    dilations=(0,),
    target=SAFE_PRECISION_TARGET,
    min_safe_recall=0.5,
) -> dict:
    """The network's operating point (safe-logit bias, hazard dilation) chosen on a split
    for what the HDA asks of the mask: clear VFDE sites (`hda.train.evaluate.clear_sites`).

    Of the bias / dilation pairs, the one with the highest F_beta of the clear sites it
    predicts against the truth's (beta 0.5 weighs precision twice: a site called clear on a
    hazard costs a landing, a missed clear site costs only a choice). Maximising pixel
    precision instead would pick a bias whose safe area is fragmented below the VFDE, so
    that no site survives. Also returns the safe-pixel precision-recall curve and whether
    any pair reaches the pixel target (precision >= target at recall >= min_safe_recall).
    """
    from hda.network import NetworkDetector
    from hda.train.evaluate import clear_sites, vfde_kernel

    det = NetworkDetector(model_path)
    imgs, labs, metas = load_split(data_dir, split)
    biases = np.asarray(SAFE_BIASES)
    dil = list(dilations)
    tp, pp = np.zeros((len(dil), len(biases))), np.zeros((len(dil), len(biases)))
    s_tp, s_pp = np.zeros_like(tp), np.zeros_like(tp)
    n_safe = n_sites = 0
    for img, lab, meta in zip(imgs, labs, metas, strict=True):
        h, w = lab.shape
        ker = vfde_kernel(meta)
        x, in_size = det.preprocess(img)
        logits = det.session.run([det.output_name], {det.input_name: x})[0][0]
        truth_safe = lab == L.SAFE
        valid = lab != L.UNKNOWN
        truth_site = clear_sites(truth_safe, ker)
        n_safe += int(truth_safe.sum())
        n_sites += int(truth_site.sum())
        up = det.upsample(logits, in_size, (x.shape[3], x.shape[2]))
        # Safe where the safe logit minus the bias wins the argmax (ties go to safe).
        margin = up[..., L.SAFE] - up[..., 1:].max(axis=2)
        if margin.shape != (h, w):
            margin = cv2.resize(margin, (w, h), interpolation=cv2.INTER_NEAREST)
        for di, d in enumerate(dil):
            m = margin
            if d > 0:  # a dilated hazard is a min filter of the margin
                k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * d + 1, 2 * d + 1))
                m = cv2.erode(margin, k)
            # Unknown ground is void, as in `hda.train.evaluate`: no safe pixel and no clear
            # site is counted there (else the far field's flat ground, which the network
            # rightly calls safe, counts as false clear sites and pushes the bias up).
            m = np.where(valid, m, np.float32(-1e9))
            # A disc is clear at bias b when its smallest margin is >= b.
            m_site = cv2.erode(m, ker, borderType=cv2.BORDER_CONSTANT, borderValue=-1e9)
            for j, b in enumerate(biases):
                safe, site = m >= b, m_site >= b
                pp[di, j] += safe.sum()
                tp[di, j] += (safe & truth_safe).sum()
                s_pp[di, j] += site.sum()
                s_tp[di, j] += (site & truth_site).sum()
    prec, rec = tp / np.maximum(pp, 1), tp / max(n_safe, 1)
    s_prec, s_rec = s_tp / np.maximum(s_pp, 1), s_tp / max(n_sites, 1)
    f = site_f_beta(s_prec, s_rec, beta)
    di, j = np.unravel_index(int(np.argmax(f)), f.shape)
    pixel_ok = (prec >= target) & (rec >= min_safe_recall)
    total = sum(int((lab != L.UNKNOWN).sum()) for lab in labs)
    return {
        "split": split,
        "rule": f"max site F{beta:g} (VFDE {VFDE_M:g} m discs)",
        "bias": float(biases[j]),
        "hazard_dilate_px": int(dil[di]),
        "site_f_beta": float(f[di, j]),
        "site_precision": float(s_prec[di, j]),
        "site_recall": float(s_rec[di, j]),
        "safe_precision": float(prec[di, j]),
        "safe_recall": float(rec[di, j]),
        "safe_fraction": float(pp[di, j] / total),
        "pixel_target": target,
        "pixel_target_min_recall": min_safe_recall,
        "reached_target": bool(pixel_ok.any()),
        "best_pixel_precision_at_min_recall": float(
            prec[rec >= min_safe_recall].max() if (rec >= min_safe_recall).any() else 0.0
        ),
        "curve_dilation_bias_precision_recall_siteprecision_siterecall": [
            [
                int(d),
                float(b),
                float(prec[a, k]),
                float(rec[a, k]),
                float(s_prec[a, k]),
                float(s_rec[a, k]),
            ]
            for a, d in enumerate(dil)
            for k, b in enumerate(biases)
        ],
    }


def calibrate(model_path, data_dir, split="val", **kw) -> dict:
    """Choose the safe-logit bias on a split and store it in the model's metadata."""
    cal = choose_safe_bias(model_path, data_dir, split, **kw)
    set_metadata(
        model_path, {"safe_logit_bias": cal["bias"], "hazard_dilate_px": cal["hazard_dilate_px"]}
    )
    return cal


def set_metadata(path, updates: dict) -> None:
    import onnx

    m = onnx.load(str(path))
    props = {p.key: p.value for p in m.metadata_props}
    props.update({k: str(v) for k, v in updates.items()})
    del m.metadata_props[:]
    for k, v in props.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    tmp = Path(path).with_name(f".{Path(path).name}.tmp")
    onnx.save(m, str(tmp))
    tmp.replace(path)


def train(
    data_dir,
    out_path,
    steps: int | None = None,
    minutes: float | None = 30.0,
    batch: int = 8,
    crop=(256, 256),
    lr: float = 2e-3,
    width: float = 0.5,
    fpn_ch: int = 64,
    threads: int = 1,
    seed: int = 0,
    card_dir=None,
    command: str = "",
    log=print,
    init=None,
    refresh_every: int = 0,
    safe_w: float = 1.0,
    hazard_w: float = 3.0,
    class_scale: dict | None = None,
    resume: bool = False,
    checkpoint_every_s: float = 300.0,
    upsample: int = 1,
) -> dict:
    """Train, export, calibrate, evaluate; returns the training record (also in the card).

    init: a state dict (.pt) or an exported model (.onnx, see `hda.train.warmstart`; its
    BatchNorms stay frozen) to start from (fine-tuning); refresh_every: every so many
    steps, add the training images that appeared in data_dir/meta since the start (a
    dataset still being rendered); safe_w, hazard_w: the binary safe-vs-hazard term;
    class_scale: factors on the computed class weights ({"crater": 1.5}); upsample: the
    model is for frames enlarged by this integer factor (`CropSampler`; its input policy,
    `long_side_px`, is the images' long side times it).
    Every checkpoint_every_s, and when SIGINT or SIGTERM stops it, the run is saved to
    `checkpoint_path(out_path)` (weights, optimiser, step, time, sampler state); resume=True
    continues from there within the same step or time budget (TrainingInterrupted is
    raised after an interrupt, once the checkpoint is written)."""
    torch = require_torch()
    torch.set_num_threads(int(threads))
    torch.manual_seed(seed)
    from hda.train.model import HazardNet

    imgs, labs, metas = load_split(data_dir, "train")
    if not imgs:
        raise ValueError(f"{data_dir}: no training images (splits.json 'train' is empty)")
    # The model's input policy is the size it was trained at: its long side goes into
    # the metadata (1024 for the paper's policy, 2592 for frames at the paper's camera).
    long_side_px = _long_side_px(imgs, data_dir) * int(upsample)
    weights = class_weights(labs, scale=class_scale)
    log(f"train images {len(imgs)}, class weights {np.round(weights, 2).tolist()}")
    known = {m["id"] for m in metas if "id" in m}
    train_ids: list = []
    sampler = CropSampler(imgs, labs, crop, seed, upsample)
    model = HazardNet(N_CLASSES, width, fpn_ch)
    frozen_bn = bool(init) and str(init).endswith(".onnx")
    if frozen_bn:
        from hda.train.warmstart import load_onnx_weights

        err = load_onnx_weights(torch, model, init)
        log(f"initialised from {init} (folded BatchNorms, frozen; max diff {err:.1e})")
    elif init:
        model.load_state_dict(torch.load(str(init), weights_only=True))  # never unpickle
        log(f"initialised from {init}")
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    loss_fn = make_loss(torch, weights, safe_w, hazard_w)
    budget_s = minutes * 60.0 if minutes else None
    ckpt = checkpoint_path(out_path)
    step, losses, prior_s, resumes = 0, [], 0.0, 0
    if resume:
        step, prior_s, losses, resumes = _load_checkpoint(torch, ckpt, model, opt, sampler)
        log(f"resumed {ckpt} at step {step} ({prior_s:.0f} s trained before)")
    t0 = time.perf_counter() - prior_s
    last_save = time.perf_counter()
    warm = 50
    stop = _StopFlag()
    while True:
        el = time.perf_counter() - t0
        if stop.signum or time.perf_counter() - last_save >= checkpoint_every_s:
            _save_checkpoint(torch, ckpt, model, opt, sampler, step, el, losses, resumes)
            last_save = time.perf_counter()
            if stop.signum:
                stop.restore()
                raise TrainingInterrupted(stop.signum, step, ckpt)
        frac = max(step / steps if steps else 0.0, el / budget_s if budget_s else 0.0)
        if frac >= 1.0:
            break
        f = min(1.0, (step + 1) / warm) * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0)))
        for g in opt.param_groups:
            g["lr"] = lr * max(f, 0.02)
        if refresh_every and step and step % refresh_every == 0:
            ni, nl, nid = scan_new(data_dir, "train", known)
            if ni and _long_side_px(ni, data_dir) * int(upsample) != long_side_px:
                raise ValueError(f"{data_dir}: new training images of another size")
            if ni:
                sampler.add(ni, nl)
                train_ids += nid
                log(f"step {step}: +{len(ni)} training images ({len(sampler.imgs)} in all)")
        model.train()
        if frozen_bn:
            from hda.train.warmstart import freeze_batchnorm

            freeze_batchnorm(torch, model)
        x, y = sampler.sample(batch)
        loss = loss_fn(model(torch.from_numpy(x)), torch.from_numpy(y))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        step += 1
        if step % 50 == 0 or step == 1:
            log(
                f"step {step} loss {np.mean(losses[-50:]):.4f} lr {opt.param_groups[0]['lr']:.2e} "
                f"{time.perf_counter() - t0:.0f} s"
            )
    stop.restore()
    train_s = time.perf_counter() - t0
    _save_checkpoint(torch, ckpt, model, opt, sampler, step, train_s, losses, resumes)
    n_seeds = {
        s: json.loads((Path(data_dir) / "splits.json").read_text())[s]["terrain_seeds"]
        for s in ("train", "val", "test")
    }
    n_seeds["train"] = (
        sorted(
            {int(m["terrain_seed"]) for m in metas if "terrain_seed" in m}
            | {int(i[1:7]) for i in train_ids if i[1:7].isdigit()}
        )
        or n_seeds["train"]
    )
    meta = {
        "classes": ",".join(L.NAMES[i] for i in range(N_CLASSES)),
        "long_side_px": long_side_px,
        "output_stride": 2,
        "input_multiple": 32,
        "architecture": f"MobileNetV2 w{width} + FPN-lite (ch {fpn_ch}) segmentation, stride 2",
        "safe_logit_bias": 0.0,
        "hazard_dilate_px": 0,
        "input": "image (N,3,H,W) float32 RGB in [0,1]",
    }
    err = export_onnx(torch, model, out_path, meta)
    log(
        f"exported {out_path} ({Path(out_path).stat().st_size / 1e6:.2f} MB), ORT vs torch max diff {err:.2e}"
    )
    record = {
        "data": str(data_dir),
        "terrain_seeds": n_seeds,
        "train_images": len(sampler.imgs),
        "image_size_px": [int(imgs[0].shape[1]), int(imgs[0].shape[0])],
        "upsample": int(upsample),
        "init": str(init) if init else None,
        "loss": (
            f"class-weighted cross-entropy + 0.5 soft Dice over the hazard classes + {safe_w} x "
            f"focal (gamma 2) binary safe-vs-hazard cross-entropy with hazard pixels weighted {hazard_w}"
        ),
        "steps": step,
        "resumed": resumes,
        "frozen_batchnorm": frozen_bn,
        "batch": batch,
        "crop": list(crop),
        "lr": lr,
        "width_multiplier": width,
        "fpn_channels": fpn_ch,
        "threads": threads,
        "train_s": train_s,
        "final_loss": float(np.mean(losses[-50:])) if losses else None,
        "class_weights": weights.tolist(),
        "class_scale": dict(class_scale or {}),
        "augmentation": "random crops, horizontal and vertical flips, 90 deg rotations, gain, gamma, blur, noise",
        "params": int(sum(p.numel() for p in model.parameters())),
        "onnx_max_abs_diff": err,
        "torch_version": torch.__version__,
        "command": command,
    }
    splits = json.loads((Path(data_dir) / "splits.json").read_text())
    if splits["val"]["images"]:
        cal = calibrate(out_path, data_dir, "val")
        record["safe_bias_calibration"] = cal
        log(
            f"safe logit bias {cal['bias']} (val: site precision {cal['site_precision']:.3f}, "
            f"recall {cal['site_recall']:.3f}; pixel precision {cal['safe_precision']:.4f})"
        )
    torch.save(model.state_dict(), Path(out_path).with_suffix(".pt"))
    if splits["test"]["images"] and card_dir is not None:
        from hda.train.evaluate import evaluate, write_card

        metrics = evaluate(data_dir, out_path, "test")
        write_card(card_dir, out_path, record, metrics)
        record["metrics"] = metrics
    return record


def _long_side_px(imgs, data_dir) -> int:
    """The long side of the training images, which must share one size."""
    sizes = sorted({im.shape[:2] for im in imgs})
    if len(sizes) > 1:
        raise ValueError(
            f"{data_dir}: training images of {len(sizes)} sizes ({sizes[0]} to {sizes[-1]}); "
            "a model has one input policy, so train on one size"
        )
    return int(max(sizes[0]))


def checkpoint_path(out_path) -> Path:
    """Where training keeps its checkpoint: next to the model, `<name>.ckpt.pt`."""
    return Path(out_path).with_suffix(".ckpt.pt")


class TrainingInterrupted(Exception):
    """SIGINT or SIGTERM stopped training after the checkpoint was written."""

    def __init__(self, signum: int, step: int, checkpoint: Path):
        super().__init__(f"interrupted at step {step}; checkpoint {checkpoint}")
        self.signum, self.step, self.checkpoint = signum, step, checkpoint


class _StopFlag:
    """Turns SIGINT / SIGTERM into a flag the training loop checks between steps (main
    thread only; elsewhere the signals keep their handlers)."""

    def __init__(self):
        import signal
        import threading

        self.signum = 0
        self._old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._set)

    def _set(self, signum, frame):
        self.signum = signum

    def restore(self):
        import signal

        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}


def _save_checkpoint(torch, path, model, opt, sampler, step, train_s, losses, resumes):
    state = {
        "model": model.state_dict(),
        "opt": opt.state_dict(),
        "step": int(step),
        "train_s": float(train_s),
        "losses": [float(v) for v in losses[-50:]],
        "resumes": int(resumes),
        # JSON text: the checkpoint holds only tensors, numbers and strings (weights_only load)
        "sampler": json.dumps(sampler.rng.bit_generator.state),
    }
    tmp = Path(path).with_name(Path(path).name + ".partial")
    torch.save(state, str(tmp))
    tmp.replace(path)


def _load_checkpoint(torch, path, model, opt, sampler):
    """Restore a checkpoint; returns (step, train_s, losses, resumes + 1)."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no checkpoint to resume (train without --resume)")
    state = torch.load(str(path), weights_only=True)  # never unpickle
    model.load_state_dict(state["model"])
    opt.load_state_dict(state["opt"])
    sampler.rng.bit_generator.state = json.loads(state["sampler"])
    return (
        int(state["step"]),
        float(state["train_s"]),
        list(state["losses"]),
        int(state["resumes"]) + 1,
    )
