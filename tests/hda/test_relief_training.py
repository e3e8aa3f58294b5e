"""Training the site relief network (hda.train.relief) on patches whose answer is known."""

import json

import numpy as np
import pytest

from hda.relief import PATCH_PX, p_unsafe
from hda.train.relief import auc, train_relief


def synthetic_patches(path, n_runs=20, per_run=30, seed=0):
    """Even ground (safe) and the same ground with a dark band across the disc (unsafe, a
    hazard height of 0.6 m), in the file layout of `lander relief-dataset`."""
    rng = np.random.default_rng(seed)
    n = n_runs * per_run
    ground = np.clip(rng.normal(110, 8, (n, PATCH_PX, PATCH_PX)), 0, 255)
    safe = rng.random(n) < 0.5
    for k in np.flatnonzero(~safe):
        r0 = rng.integers(12, 30)
        ground[k, r0 : r0 + 8, 8:40] *= 0.2
    patch = np.repeat(ground.astype(np.uint8)[..., None], 3, axis=3)
    np.savez(
        path, patch=patch, safe=safe, hazard_height_m=np.where(safe, 0.1, 0.6),
        run=np.repeat(np.arange(n_runs), per_run),
    )  # fmt: skip
    return safe


def test_training_learns_the_hazard_exports_and_cards(tmp_path):
    data = tmp_path / "patches.npz"
    synthetic_patches(data)
    out = tmp_path / "relief.onnx"
    card = train_relief([data], out, epochs=5, threads=1, log=lambda s: None)
    assert out.exists() and card["onnx_max_abs_diff"] < 1e-4
    assert card["val_patches"] == 60 and card["train_patches"] == 540  # runs 9 and 19
    assert card["validation"]["auc_unsafe"] > 0.95
    assert json.loads(out.with_suffix(".json").read_text())["steps"] == card["steps"]
    md = out.with_suffix(".md").read_text()
    assert f"AUC {card['validation']['auc_unsafe']:.3f}" in md
    # The exported model separates new patches drawn the same way.
    check = tmp_path / "check.npz"
    truth_safe = synthetic_patches(check, n_runs=2, seed=1)
    with np.load(check) as d:
        p = p_unsafe(d["patch"], out)
    assert auc(p, ~truth_safe) > 0.95


def test_an_interrupted_training_resumes_where_it_stopped(tmp_path):
    """Stopped after its first epoch (an interrupt raised in the epoch's log line, which
    follows the checkpoint), the resumed run ends as the run that was never stopped."""
    data = tmp_path / "patches.npz"
    synthetic_patches(data)
    whole = train_relief([data], tmp_path / "a.onnx", epochs=2, threads=1, log=lambda s: None)

    def stop_after_first(line):
        if line.startswith("epoch 1/2"):
            raise KeyboardInterrupt

    part = tmp_path / "b.onnx"
    with pytest.raises(KeyboardInterrupt):
        train_relief([data], part, epochs=2, threads=1, log=stop_after_first)
    assert not part.exists()  # nothing exported from a stopped run
    lines = []
    resumed = train_relief([data], part, epochs=2, threads=1, resume=True, log=lines.append)
    assert lines[0] == "resumed at epoch 1 of 2"
    assert [h["epoch"] for h in resumed["history"]] == [1, 2]
    for a, b in zip(resumed["history"], whole["history"], strict=True):
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-5)
        assert a["auc_unsafe"] == pytest.approx(b["auc_unsafe"], abs=1e-6)


def test_auc_is_the_share_of_positive_negative_pairs_ordered_ties_half():
    rng = np.random.default_rng(2)
    score = rng.integers(0, 5, 200).astype(float)  # many ties
    positive = rng.random(200) < 0.3
    sp, sn = score[positive][:, None], score[~positive][None, :]
    pairs = ((sp > sn) + 0.5 * (sp == sn)).mean()  # the definition, pair by pair
    assert auc(score, positive) == pytest.approx(pairs, abs=1e-12)
    assert auc([1.0, 1.0], [True, False]) == 0.5
