"""`lander dataset`: files, COCO JSON and splits without terrain overlap."""

import json

import cv2
import numpy as np

from hda import labels as L
from sim.cli import main
from sim.dataset import split_of_seed


def test_dataset_two_images(tmp_path):
    out = tmp_path / "ds"
    # Seeds 1008 (val) and 1009 (test): one image each, so two splits are populated.
    # Two worker processes, one terrain each (the files are checked against a render in
    # this process at the end).
    args = ["dataset", "--out", str(out), "-n", "2", "--views-per-world", "1"]
    rc = main([*args, "--base-seed", "1008", "--workers", "2"])
    assert rc == 0
    splits = json.loads((out / "splits.json").read_text())
    assert set(splits) == {"train", "val", "test"}
    seeds = [set(v["terrain_seeds"]) for v in splits.values()]
    for i in range(3):
        for j in range(i + 1, 3):
            assert not seeds[i] & seeds[j], "a terrain is in two splits"
    assert splits["val"]["terrain_seeds"] == [1008] and splits["test"]["terrain_seeds"] == [1009]
    ids = [i for v in splits.values() for i in v["images"]]
    assert len(ids) == 2
    for i in ids:
        img = cv2.imread(str(out / "images" / f"{i}.png"))
        lab = cv2.imread(str(out / "labels" / f"{i}.png"), cv2.IMREAD_UNCHANGED)
        assert img.shape == (768, 1024, 3) and lab.shape == (768, 1024) and lab.dtype == np.uint8
        assert set(np.unique(lab)) <= set(L.LABEL_NAMES)  # the classes, or UNKNOWN
        meta = json.loads((out / "meta" / f"{i}.json").read_text())
        assert meta["split"] == split_of_seed(meta["terrain_seed"])
        assert np.array(meta["K"]).shape == (3, 3) and np.array(meta["R_WC"]).shape == (3, 3)
        assert 300 <= meta["altitude_m"] <= 500 and 5 <= meta["sun_elevation_deg"] <= 60
        # The camera looks at the ILS (W origin) on a 45 deg line of sight.
        r, R, K = (np.array(meta[k]) for k in ("r_W_m", "R_WC", "K"))
        uvw = K @ (R.T @ (-r))
        assert np.hypot(*(uvw[:2] / uvw[2] - K[:2, 2])) < 40.0
        assert abs(np.hypot(r[0], r[1]) - r[2]) < 15.0
        assert all(r["diameter_m"] >= 0.3 for r in meta["rocks"])
    for s in ("train", "val", "test"):
        coco = json.loads((out / f"annotations_{s}.json").read_text())
        assert {c["name"] for c in coco["categories"]} == {"rock", "crater"}
        assert len(coco["images"]) == len(splits[s]["images"])
        img_ids = {im["id"] for im in coco["images"]}
        for a in coco["annotations"]:
            x, y, w, h = a["bbox"]
            assert a["image_id"] in img_ids and a["category_id"] in (L.ROCK, L.CRATER)
            assert w > 0 and h > 0 and x >= 0 and y >= 0 and x + w <= 1024 and y + h <= 768
    test_coco = json.loads((out / "annotations_test.json").read_text())
    assert any(a["category_id"] == L.ROCK for a in test_coco["annotations"])

    # The same terrain rendered in this process: the same image and labels, the same meta
    # (the projected truth to 1e-9 px: the workers' one-thread BLAS sums differently).
    one = tmp_path / "one"
    assert (
        main(
            [
                "dataset",
                "--out",
                str(one),
                "-n",
                "1",
                "--views-per-world",
                "1",
                "--base-seed",
                "1009",
            ]
        )
        == 0
    )
    for sub in ("images", "labels"):
        assert (one / sub / "s001009_v0.png").read_bytes() == (
            out / sub / "s001009_v0.png"
        ).read_bytes()
    a, b = (json.loads((d / "meta" / "s001009_v0.json").read_text()) for d in (out, one))
    assert a.keys() == b.keys()
    for key in a:
        if key in ("rocks", "craters"):
            assert len(a[key]) == len(b[key]) > 0
            for x, y in zip(a[key], b[key], strict=True):
                assert x.keys() == y.keys()
                assert all(np.isclose(x[k], y[k], rtol=0, atol=1e-9) for k in x), (x, y)
        else:
            assert a[key] == b[key], key
