"""Train the site relief network (`hda.relief`) on `lander relief-dataset` files.

    lander train-relief --data A.npz B.npz ... --out hda/models/site_relief.onnx

A small CNN (about 0.1 M parameters) reads a site's 48 x 48 ortho patch (`hda.relief`) and
gives two outputs: the logit of "not truly safe" (the 10 m disc's footprint truth: slope
over 10 deg or hazard height over 0.3 m) and the disc's hazard height (m, clipped at 1 m).
Binary cross-entropy plus a smooth-L1 height loss, AdamW with a one-cycle schedule, flips
across the sun's line (x -> -x: the shipped scenarios' sun is from +y) and brightness
jitter. Runs are split by terrain: every tenth run of each file is validation. A checkpoint
is written after every epoch; ``--resume`` continues from it. The ONNX export takes
(N, 1, 48, 48) ``patch`` and gives ``p_unsafe`` (the sigmoid applied) and
``hazard_height_m``; the card (JSON and Markdown beside the model) states the data, the
steps and the validation figures.
"""

from __future__ import annotations

import json
import time
import zipfile
from pathlib import Path

import numpy as np

from hda.relief import PATCH_PX, network_input
from hda.train import require_torch

HEIGHT_CLIP_M = 1.0
HEIGHT_LOSS_WEIGHT = 4.0
VAL_EVERY = 10  # run index % VAL_EVERY == VAL_EVERY - 1 is validation


RELIEF_DATA_KEYS = ("patch", "safe", "hazard_height_m", "run")


def check_relief_data(files) -> None:
    """Raise ValueError naming the file when one is not a `lander relief-dataset` file
    (not an npz, a pickled array, a missing key, a patch of the wrong shape)."""
    for f in files:
        try:
            with np.load(f, allow_pickle=False) as d:
                missing = [k for k in RELIEF_DATA_KEYS if k not in d.files]
                shape = d["patch"].shape if "patch" in d.files else None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise ValueError(f"{f}: not an npz of plain arrays ({e})") from None
        if missing:
            raise ValueError(f"{f}: no {', '.join(missing)}")
        if shape is None or shape[1:] != (PATCH_PX, PATCH_PX, 3):
            raise ValueError(f"{f}: patch is {shape}, not (N, {PATCH_PX}, {PATCH_PX}, 3)")


def load_relief_data(files) -> dict:
    """Inputs, targets and a validation flag from `lander relief-dataset` files (plain
    arrays: loaded without pickle)."""
    xs, unsafe, height, val = [], [], [], []
    for f in files:
        with np.load(f, allow_pickle=False) as d:
            xs.append(network_input(d["patch"]))
            unsafe.append(~d["safe"].astype(bool))
            height.append(d["hazard_height_m"].astype(np.float32))
            val.append(d["run"] % VAL_EVERY == VAL_EVERY - 1)
    return {
        "x": np.concatenate(xs),
        "unsafe": np.concatenate(unsafe).astype(np.float32),
        "height_m": np.concatenate(height),
        "val": np.concatenate(val),
    }


def make_relief_net(torch, width: int = 16):
    """The CNN: four 3 x 3 conv stages (16-16, 32, 64, 64 channels, three max-pools), mean
    and max pooled, one linear layer to [unsafe logit, hazard height m]."""
    nn = torch.nn

    def block(cin, cout):
        return [nn.Conv2d(cin, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU()]

    c = width

    class ReliefNet(nn.Module):
        def __init__(self):
            super().__init__()
            self.body = nn.Sequential(
                *block(1, c), *block(c, c), nn.MaxPool2d(2),
                *block(c, 2 * c), nn.MaxPool2d(2),
                *block(2 * c, 4 * c), nn.MaxPool2d(2),
                *block(4 * c, 4 * c),
            )  # fmt: skip
            self.head = nn.Linear(8 * c, 2)

        def forward(self, x):
            f = self.body(x)
            return self.head(torch.cat([f.mean((2, 3)), f.amax((2, 3))], 1))

    return ReliefNet()


def _with_sigmoid(torch, net):
    """The network with the sigmoid on its first output: what is exported."""

    class Exported(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.net = net

        def forward(self, x):
            o = self.net(x)
            return torch.sigmoid(o[:, 0]), o[:, 1]

    return Exported()


def auc(score, positive) -> float:
    """Area under the ROC curve, positives scored high (tied scores share their mean rank)."""
    _, tie, counts = np.unique(np.asarray(score), return_inverse=True, return_counts=True)
    ranks = (np.cumsum(counts) - (counts + 1) / 2)[tie.reshape(-1)]  # 0-based mid-ranks
    p = np.asarray(positive) > 0.5
    if p.all() or not p.any():
        return float("nan")
    return float((ranks[p].mean() - (p.sum() - 1) / 2) / (~p).sum())


def _evaluate(torch, net, x, unsafe, height_m) -> dict:
    net.eval()
    with torch.no_grad():
        o = torch.cat([net(torch.from_numpy(x[i : i + 2048])) for i in range(0, len(x), 2048)])
    o = o.numpy()
    return {
        "auc_unsafe": auc(o[:, 0], unsafe),
        "auc_height": auc(o[:, 1], unsafe),
        "height_corr": float(np.corrcoef(o[:, 1], np.minimum(height_m, HEIGHT_CLIP_M))[0, 1]),
        "n": int(len(x)),
        "unsafe_share": float(unsafe.mean()),
    }


def train_relief(
    files,
    out_path,
    epochs: int = 10,
    batch: int = 128,
    lr: float = 3e-3,
    threads: int = 2,
    seed: int = 0,
    resume: bool = False,
    log=print,
) -> dict:
    """Train, export and card the relief network; returns the card (also written as
    ``<out>.json`` and ``<out>.md``, the Markdown by `write_relief_card`)."""
    torch = require_torch()
    torch.set_num_threads(int(threads))
    torch.manual_seed(seed)
    data = load_relief_data(files)
    tr, va = ~data["val"], data["val"]
    x = torch.from_numpy(data["x"][tr])
    y = torch.from_numpy(data["unsafe"][tr])
    h = torch.from_numpy(np.minimum(data["height_m"][tr], HEIGHT_CLIP_M))
    net = make_relief_net(torch)
    opt = torch.optim.AdamW(net.parameters(), lr / 1.5, weight_decay=1e-4)
    steps_per_epoch = (len(y) + batch - 1) // batch
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=epochs * steps_per_epoch)
    out_path = Path(out_path)
    ckpt = out_path.with_suffix(".ckpt.pt")
    start, history, gen = 0, [], torch.Generator().manual_seed(seed)
    if resume and ckpt.exists():
        state = torch.load(ckpt, weights_only=True)  # tensors only: nothing executed
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        sched.load_state_dict(state["sched"])
        gen.set_state(state["gen"])
        start, history = int(state["epoch"]), json.loads(state["history"])
        log(f"resumed at epoch {start} of {epochs}")
    t0 = time.perf_counter()
    for epoch in range(start, epochs):
        loss = _train_epoch(torch, net, opt, sched, gen, x, y, h, batch)
        figures = _evaluate(torch, net, data["x"][va], data["unsafe"][va], data["height_m"][va])
        history.append({"epoch": epoch + 1, "loss": loss, **figures})
        _save_checkpoint(torch, ckpt, net, opt, sched, gen, epoch + 1, history)
        log(  # after the checkpoint: an interrupt from here on loses nothing
            f"epoch {epoch + 1}/{epochs}: loss {loss:.3f}, validation AUC "
            f"{figures['auc_unsafe']:.3f}, height correlation {figures['height_corr']:.3f} "
            f"({time.perf_counter() - t0:.0f} s)"
        )
    err = export_relief(torch, net, out_path)
    card = {
        "data": [str(f) for f in files],
        "train_patches": int(tr.sum()),
        "val_patches": int(va.sum()),
        "epochs": epochs,
        "steps": epochs * steps_per_epoch,
        "batch": batch,
        "lr": lr,
        "seed": seed,
        "torch": torch.__version__,
        "onnx_max_abs_diff": err,
        "history": history,
        "validation": history[-1] if history else {},
    }
    out_path.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    write_relief_card(card, out_path.with_suffix(".md"))
    return card


def _train_epoch(torch, net, opt, sched, gen, x, y, h, batch: int) -> float:
    """One pass over the training patches in a random order; the last batch's loss."""
    import torch.nn.functional as F

    net.train()
    perm = torch.randperm(len(y), generator=gen)
    for i in range(0, len(y), batch):
        idx = perm[i : i + batch]
        xb = x[idx]
        # Mirror across the sun's line (x -> -x) and jitter the brightness.
        flip = torch.rand(len(idx), generator=gen) < 0.5
        xb = torch.where(flip[:, None, None, None], xb.flip(3), xb)
        gain = 1 + 0.1 * torch.randn(len(idx), 1, 1, 1, generator=gen)
        xb = xb * gain + 0.02 * torch.randn(xb.shape, generator=gen)
        o = net(xb)
        loss = F.binary_cross_entropy_with_logits(o[:, 0], y[idx])
        loss = loss + HEIGHT_LOSS_WEIGHT * F.smooth_l1_loss(o[:, 1], h[idx], beta=0.1)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return loss.item()


def _save_checkpoint(torch, ckpt: Path, net, opt, sched, gen, epoch: int, history) -> None:
    """Everything a resumed run needs (tensors and plain data only), written atomically."""
    state = {
        "net": net.state_dict(),
        "opt": opt.state_dict(),
        "sched": sched.state_dict(),
        "gen": gen.get_state(),
        "epoch": epoch,
        "history": json.dumps(history),
    }
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    tmp = ckpt.with_name(ckpt.name + ".tmp")
    torch.save(state, tmp)
    tmp.replace(ckpt)


def export_relief(torch, net, path) -> float:
    """Export to ONNX (opset 17, dynamic batch); returns max |onnxruntime - torch|."""
    from hda.network import make_session

    net.eval()
    wrapped = _with_sigmoid(torch, net).eval()
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    x = torch.randn(4, 1, PATCH_PX, PATCH_PX) * 0.2
    torch.onnx.export(
        wrapped,
        (x,),
        str(tmp),
        input_names=["patch"],
        output_names=["p_unsafe", "hazard_height_m"],
        dynamic_axes={"patch": {0: "n"}, "p_unsafe": {0: "n"}, "hazard_height_m": {0: "n"}},
        opset_version=17,
        dynamo=False,
    )
    with torch.no_grad():
        ref = [t.numpy() for t in wrapped(x)]
    got = make_session(tmp, 1).run(None, {"patch": x.numpy()})
    err = max(float(np.abs(g - r).max()) for g, r in zip(got, ref, strict=True))
    if err > 1e-4:
        raise RuntimeError(f"relief ONNX export does not match torch (max abs diff {err:.2e})")
    tmp.replace(path)
    return err


def write_relief_card(card: dict, path) -> None:
    """The relief network's card in Markdown, from its JSON card."""
    v = card["validation"]
    lines = [
        "# Site relief network card (`site_relief.onnx`)",
        "",
        "Written by `hda.train.relief.write_relief_card` (numbers from `site_relief.json`).",
        "",
        "Input: a site's 48 x 48 ortho patch of the reference frame (`hda.relief`: 12 m on the",
        "site's height, north up, the brightness over its median, less 1). Outputs: P(the",
        "site's 10 m disc is not truly safe) and its hazard height (m, clipped at 1 m).",
        "",
        f"Data: {', '.join(card['data'])} ({card['train_patches']} training patches, "
        f"{card['val_patches']} validation patches), made by `lander "
        'relief-dataset` (README, "Relief seen in the image", gives the commands; the '
        "validation patches are those of every tenth run, their terrains unseen in training).",
        f"Training: {card['epochs']} epochs, {card['steps']} steps, batch {card['batch']}, "
        f"AdamW one-cycle lr {card['lr']}, seed {card['seed']}, torch {card['torch']}; "
        f"ONNX against torch max |diff| {card['onnx_max_abs_diff']:.1e}.",
        "",
        "| epoch | loss | validation AUC (unsafe) | AUC of the height | height correlation |",
        "| --- | --- | --- | --- | --- |",
    ]
    for h in card["history"]:
        lines.append(
            f"| {h['epoch']} | {h['loss']:.3f} | {h['auc_unsafe']:.3f} | {h['auc_height']:.3f} "
            f"| {h['height_corr']:.3f} |"
        )
    lines += [
        "",
        f"Validation ({v.get('n', 0)} patches, {v.get('unsafe_share', 0):.0%} not truly safe): "
        f"AUC {v.get('auc_unsafe', float('nan')):.3f}.",
        "",
    ]
    Path(path).write_text("\n".join(lines))
