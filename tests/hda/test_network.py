"""The hazard network: the shipped model, model-file errors, a smoke training run with
its export round trip, and the shipped model's quality on terrains in no training split."""

import json

import cv2
import numpy as np
import pytest

from hda import labels as L
from hda.network import DEFAULT_MODEL, ModelError, ModelNotFoundError, NetworkDetector
from hda.types import Frame


def _frame(img):
    return Frame(img, np.eye(3), np.eye(3), np.zeros(3))


@pytest.fixture(scope="module")
def detector():
    return NetworkDetector(intra_op_threads=1)


def test_shipped_model_runs_at_1024x768(detector):
    assert DEFAULT_MODEL.is_file() and DEFAULT_MODEL.stat().st_size < 20e6
    img = np.random.default_rng(0).integers(0, 255, (768, 1024, 3), dtype=np.uint8)
    cls = detector.detect(_frame(img))
    assert cls.shape == (768, 1024) and cls.dtype == np.uint8
    assert set(np.unique(cls)) <= set(L.NAMES)
    # Other resolutions come back at their own size.
    cls2 = detector.detect(_frame(cv2.resize(img, (1296, 972))))
    assert cls2.shape == (972, 1296)
    assert detector.metadata["classes"] == "safe,rock,crater,shadow,slope"


def test_flip_averaging_is_mirror_symmetric_on_a_mirror_symmetric_frame(detector):
    # A frame equal to its left-right mirror, with structure the network calls hazard; at
    # the network's input size, so that no resize breaks the symmetry.
    rng = np.random.default_rng(3)
    half = cv2.GaussianBlur(rng.integers(0, 255, (768, 512, 3), dtype=np.uint8), (0, 0), 6)
    half[200:290, 120:240] = 20  # a dark patch
    img = np.ascontiguousarray(np.concatenate([half, cv2.flip(half, 1)], axis=1))
    one = detector.detect(_frame(img))
    # One view: the network is not exactly mirror-equivariant (its stride-2 sampling).
    assert not np.array_equal(one, cv2.flip(one, 1))
    # The mean of the view and its mirror's flipped-back logits is, exactly.
    two = NetworkDetector(intra_op_threads=1, flips=2).detect(_frame(img))
    assert np.array_equal(two, cv2.flip(two, 1))
    assert (two != L.SAFE).sum() > 100 and not np.array_equal(two, one)
    assert np.array_equal(NetworkDetector(intra_op_threads=1, flips=1).detect(_frame(img)), one)
    with pytest.raises(ValueError, match="flips"):
        NetworkDetector(intra_op_threads=1, flips=3)


def test_boxes_from_class_map():
    from hda.network import class_boxes

    m = np.zeros((50, 60), np.uint8)
    m[5:10, 5:12] = L.ROCK
    m[30:40, 30:45] = L.CRATER
    boxes = class_boxes(m)
    assert {(b["category_id"], tuple(b["bbox"])) for b in boxes} == {
        (L.ROCK, (5, 5, 7, 5)),
        (L.CRATER, (30, 30, 15, 10)),
    }


def test_missing_model_error(tmp_path):
    p = tmp_path / "nope.onnx"
    with pytest.raises(ModelNotFoundError) as e:
        NetworkDetector(p)
    msg = str(e.value)
    assert str(p) in msg and "lander train" in msg and "\n" not in msg
    assert isinstance(e.value, FileNotFoundError) and isinstance(e.value, ValueError)


def test_corrupt_model_error(tmp_path):
    p = tmp_path / "bad.onnx"
    p.write_bytes(b"not an onnx model at all")
    with pytest.raises(ModelError) as e:
        NetworkDetector(p)
    assert str(p) in str(e.value) and "lander train" in str(e.value) and "\n" not in str(e.value)


def test_wrong_classes_error(tmp_path):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    # A 1x1 conv from 3 channels to 3 "classes": loads, but violates the 5-class contract.
    w = helper.make_tensor("w", TensorProto.FLOAT, [3, 3, 1, 1], np.eye(3).ravel().tolist())
    node = helper.make_node("Conv", ["image", "w"], ["logits"])
    g = helper.make_graph(
        [node],
        "g",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "h", "w"])],
        [helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, 3, "h", "w"])],
        [w],
    )
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    p = tmp_path / "three.onnx"
    onnx.save(m, str(p))
    with pytest.raises(ModelError, match="lander train"):
        NetworkDetector(p)


# A nadir camera 50 m up with a 100 px focal length: a 10 m VFDE disc is 20 px across.
NADIR_META = {
    "K": [[100.0, 0.0, 63.5], [0.0, 100.0, 47.5], [0.0, 0.0, 1.0]],
    "R_WC": [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
    "r_W_m": [0.0, 0.0, 50.0],
    "width_px": 128,
    "height_px": 96,
}


def test_clear_vfde_sites_of_a_nadir_view():
    from hda.train.evaluate import clear_sites, vfde_kernel

    ker = vfde_kernel(NADIR_META)
    assert ker.shape == (21, 21)  # 10 m * 100 px / 50 m = 20 px, odd
    assert abs(int(ker.sum()) - np.pi * 10.5**2) < 0.05 * np.pi * 10.5**2
    safe = np.ones((96, 128), bool)
    safe[48, 64] = False  # one hazard pixel
    clear = clear_sites(safe, ker)
    # Clear: a disc's radius from the hazard and from the image border (outside is unknown).
    assert not clear[48, 64] and not clear[48, 64 + 10] and clear[48, 64 + 11]
    assert not clear[0, 0] and not clear[48, 9] and clear[48, 10]
    inner = np.zeros_like(safe)
    inner[10:86, 10:118] = True
    assert clear.sum() == inner.sum() - ker.sum()


def test_false_safe_pixels_split_into_boundary_errors_and_missed_hazards():
    from hda.train.evaluate import _Acc

    truth = np.zeros((96, 128), np.uint8)
    pred = truth.copy()
    truth[20:30, 20:30] = L.ROCK
    pred[21:29, 21:29] = L.ROCK  # the rock's outline 1 px too small: 36 false-safe pixels
    truth[60:64, 100:104] = L.CRATER  # a crater missed whole, far from any predicted hazard
    acc = _Acc()
    acc.add(pred, truth, NADIR_META)
    fs = acc.result()["false_safe"]
    n_pred_safe = truth.size - 64
    assert fs["by_truth_class"]["rock"] == pytest.approx(36 / n_pred_safe)
    assert fs["by_truth_class"]["crater"] == pytest.approx(16 / n_pred_safe)
    assert fs["by_truth_class"]["shadow"] == 0.0
    assert fs["within_2px_of_predicted_hazard"] == pytest.approx(36 / 52)


def test_false_safe_outline_band_and_the_truths_own_ceilings():
    from hda.train.evaluate import _Acc

    truth = np.zeros((96, 128), np.uint8)
    pred = truth.copy()
    truth[20:30, 20:30] = L.ROCK
    pred[21:29, 21:29] = L.ROCK  # 36 false-safe pixels: exactly the rock's outline ring
    truth[60:64, 100:104] = L.CRATER  # missed whole: 12 outline + 4 inner false-safe pixels
    truth[80, 10:12] = L.ROCK  # a 2 px rock, missed: both pixels on its outline
    acc = _Acc()
    acc.add(pred, truth, NADIR_META)
    m = acc.result()
    n_fs, n_pred_safe = 36 + 16 + 2, truth.size - 64
    assert m["false_safe"]["on_truth_outline"] == pytest.approx((36 + 12 + 2) / n_fs)
    n_truth_safe = truth.size - 100 - 16 - 2
    assert m["safe_precision"] == pytest.approx(n_truth_safe / n_pred_safe)
    assert m["safe_precision_outline_void"] == pytest.approx(
        n_truth_safe / (n_pred_safe - 36 - 12 - 2)
    )
    ceil = m["truth_ceilings"]
    # Outlines one pixel in (4-neighbour erosion): the rock keeps 8 x 8, the crater 2 x 2,
    # the 2 px rock nothing.
    assert ceil["safe_precision_outlines_1px_in"] == pytest.approx(
        n_truth_safe / (truth.size - 64 - 4)
    )
    # Regions under 5 px missed: only the 2 px rock.
    assert ceil["safe_precision_regions_under_5px_missed"] == pytest.approx(
        n_truth_safe / (n_truth_safe + 2)
    )


def test_clear_site_ceilings_of_the_truth_missing_small_regions():
    """The site ceilings against a count of the hazard pixels in each disc (filter2D)."""
    from hda.train.evaluate import _Acc, vfde_kernel

    truth = np.zeros((96, 128), np.uint8)
    truth[10:16, 90:96] = L.CRATER  # 36 px: never missed
    truth[48, 40:42] = L.ROCK  # 2 px: missed by the 3 and 5 px ceilings
    truth[70:72, 70:72] = L.ROCK  # 4 px: missed by the 5 px ceiling only
    acc = _Acc()
    acc.add(truth, truth, NADIR_META)
    ceil = acc.result()["truth_ceilings"]
    ker = vfde_kernel(NADIR_META).astype(np.float32)
    r = ker.shape[0] // 2

    def clear(hazard):  # no hazard pixel in the disc, and the disc inside the image
        padded = np.pad(hazard.astype(np.float32), r, constant_values=1.0)
        count = cv2.filter2D(padded, -1, ker, borderType=cv2.BORDER_CONSTANT)[r:-r, r:-r]
        return count < 0.5

    truly = clear(truth != L.SAFE)
    big_rock = np.zeros_like(truth, bool)
    big_rock[70:72, 70:72] = True
    kept_by_k = {  # the hazards each ceiling's oracle still marks
        2: truth != L.SAFE,
        3: (truth == L.CRATER) | big_rock,
        5: truth == L.CRATER,
    }
    for k, kept in kept_by_k.items():
        called = clear(kept)
        want = (called & truly).sum() / called.sum()
        assert ceil[f"site_precision_regions_under_{k}px_missed"] == pytest.approx(want), k
    assert ceil["site_precision_regions_under_2px_missed"] == 1.0  # no 1 px region
    assert 1.0 > ceil["site_precision_regions_under_3px_missed"]
    assert (
        ceil["site_precision_regions_under_3px_missed"]
        > ceil["site_precision_regions_under_5px_missed"]
    )


def test_crater_recall_by_diameter():
    from hda.train.evaluate import _Acc

    truth = np.zeros((96, 128), np.uint8)
    pred = truth.copy()
    truth[10:30, 10:30] = L.CRATER  # a 6 m crater, found
    pred[15:25, 15:25] = L.CRATER
    truth[50:80, 60:90] = L.CRATER  # a 15 m crater, missed
    meta = dict(NADIR_META)
    meta["craters"] = [
        {"u": 19.5, "v": 19.5, "diameter_m": 6.0, "diameter_px": 20.0},
        {"u": 74.5, "v": 64.5, "diameter_m": 15.0, "diameter_px": 30.0},
    ]
    acc = _Acc()
    acc.add(pred, truth, meta)
    r = acc.result()
    assert r["crater_recall"]["over_5m"] == 0.5
    assert r["crater_recall"]["5-8m"] == 1.0 and r["crater_recall"]["12-20m"] == 0.0
    assert r["crater_recall"]["8-12m"] is None and r["crater_counts"]["over_20m"] == 0


def test_class_weights_rarer_weighs_more_and_scale_multiplies():
    from hda.train.train import class_weights, parse_class_scale

    lab = np.zeros((10, 10), np.uint8)
    lab[:4] = L.ROCK  # 40 % rock
    lab[4:5] = L.CRATER  # 10 % crater; shadow and slope absent
    w = class_weights([lab])
    assert w[L.CRATER] > w[L.ROCK] > w[L.SAFE] == 1.0
    ws = class_weights([lab], scale=parse_class_scale(["crater=1.5", "rock=2"]))
    np.testing.assert_allclose(ws / w, [1, 2, 1.5, 1, 1])
    for bad in ("crater", "rocks=2", "crater=0", "crater=x"):
        with pytest.raises(ValueError, match="--class-scale"):
            parse_class_scale([bad])


@pytest.mark.parametrize(
    "bad, says",
    [
        (["--class-scale", "boulder=2"], "error: --class-scale 'boulder=2'"),
        (["--upsample", "3"], "error: --upsample 3"),  # 3 does not divide the 256 px crop
    ],
    ids=["class_scale", "upsample"],
)
def test_train_cli_rejects_bad_options_in_one_line(tmp_path, capsys, bad, says):
    from sim.cli import main

    _tiny_dataset(tmp_path / "ds")
    argv = ["train", "--data", str(tmp_path / "ds"), "--out", str(tmp_path / "m.onnx")]
    assert main(argv + bad) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(says) and "\n" not in err
    assert not (tmp_path / "m.onnx").exists()


def _tiny_dataset(root, n_train=3, n_val=1, size=(128, 96), n_test=0):
    """Synthetic images with bright discs as 'rocks' (no rendering)."""
    rng = np.random.default_rng(1)
    for sub in ("images", "labels", "meta"):
        (root / sub).mkdir(parents=True)
    splits = {
        "train": {"terrain_seeds": [1], "images": []},
        "val": {"terrain_seeds": [8], "images": []},
        "test": {"terrain_seeds": [9] if n_test else [], "images": []},
    }
    for k in range(n_train + n_val + n_test):
        split = "train" if k < n_train else "val" if k < n_train + n_val else "test"
        img = rng.integers(60, 120, (size[1], size[0], 3), dtype=np.uint8)
        lab = np.zeros((size[1], size[0]), np.uint8)
        for _ in range(6):
            c = (int(rng.integers(8, size[0] - 8)), int(rng.integers(8, size[1] - 8)))
            cv2.circle(img, c, 4, (230, 230, 230), -1)
            cv2.circle(lab, c, 4, L.ROCK, -1)
        cv2.imwrite(str(root / "images" / f"i{k}.png"), img)
        cv2.imwrite(str(root / "labels" / f"i{k}.png"), lab)
        meta = {"id": f"i{k}", "split": split, **NADIR_META}
        (root / "meta" / f"i{k}.json").write_text(json.dumps(meta))
        splits[split]["images"].append(f"i{k}")
    (root / "splits.json").write_text(json.dumps(splits))


def tiny_training(data_dir, out, steps: int) -> dict:
    """A few training steps on a `_tiny_dataset` (64 px crops, 1 thread): the record."""
    pytest.importorskip("torch", reason="training needs the train extra: pip install -e '.[train]'")
    pytest.importorskip("onnx")
    from hda.train.train import train

    return train(
        data_dir,
        out,
        steps=steps,
        minutes=None,
        batch=2,
        crop=(64, 64),
        threads=1,
        log=lambda *a: None,
    )


def test_smoke_training_and_export_round_trip(tmp_path):
    torch = pytest.importorskip("torch", reason="training needs the train extra")
    from hda.train.model import HazardNet

    _tiny_dataset(tmp_path / "ds")
    out = tmp_path / "m.onnx"
    rec = tiny_training(tmp_path / "ds", out, steps=3)
    assert rec["steps"] == 3 and rec["onnx_max_abs_diff"] < 1e-4
    # Round trip by hand: the saved torch weights against onnxruntime.
    m = HazardNet()
    m.load_state_dict(torch.load(out.with_suffix(".pt"), weights_only=True))
    m.eval()
    x = torch.rand(1, 3, 96, 128)
    det = NetworkDetector(out, intra_op_threads=1)
    got = det.session.run(None, {det.input_name: x.numpy()})[0]
    with torch.no_grad():
        ref = m(x).numpy()
    assert got.shape == (1, 5, 48, 64)
    np.testing.assert_allclose(got, ref, atol=1e-4)
    assert "safe_logit_bias" in det.metadata
    # The input policy is the size the model was trained at (the tiny set's 128 x 96).
    assert det.metadata["long_side_px"] == "128" and det.long_side_px == 128


def test_an_upsampling_sampler_cuts_what_the_detector_feeds_an_enlarged_frame():
    """`--upsample 2`: each crop is the detector's preprocessing of the frame at twice its
    long side, cut at the same place (so a model trained on it sees what it will run on)."""
    from hda.train.train import CropSampler

    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (96, 128, 3), dtype=np.uint8)
    lab = rng.integers(0, 5, (96, 128), dtype=np.uint8)
    det = NetworkDetector(DEFAULT_MODEL, long_side_px=256, intra_op_threads=1)
    enlarged, size = det.preprocess(img)
    assert size == (256, 192)
    crops = CropSampler([img], [lab], crop=(64, 64), seed=5, upsample=2)
    # The sampler's photometric draws move the pixel values; its crop position and the
    # flips are the same draws as a sampler with no augmentation would make, so compare
    # the geometry on a label crop and the image's structure by correlation.
    r = np.random.default_rng(5)
    r.integers(1)  # the sampler's draw of the image
    y0, x0 = int(r.integers(96 - 32 + 1)), int(r.integers(128 - 32 + 1))
    want_lab = cv2.resize(
        lab[y0 : y0 + 32, x0 : x0 + 32], (64, 64), interpolation=cv2.INTER_NEAREST
    )
    want_img = enlarged[0, :, 2 * y0 : 2 * y0 + 64, 2 * x0 : 2 * x0 + 64].mean(axis=0)
    xs, ys = crops.sample(1)
    flips = [lambda a: a, lambda a: a[:, ::-1], lambda a: a[::-1], lambda a: a[::-1, ::-1]]
    rots = [np.rot90(f(want_lab), k) for f in flips for k in range(4)]
    match = [k for k, w in enumerate(rots) if np.array_equal(w, ys[0])]
    assert match, "the label crop is not the enlarged label at the drawn place"
    f, k = divmod(match[0], 4)
    got = xs[0].mean(axis=0)
    want = np.rot90(flips[f](want_img), k)
    # Inside the crop the enlargement is the detector's (INTER_AREA at 2x is local): only
    # the photometric augmentation (monotone gain and gamma, blur, noise) differs.
    inner = (slice(2, -2), slice(2, -2))
    assert np.corrcoef(got[inner].ravel(), want[inner].ravel())[0, 1] > 0.9
    with pytest.raises(ValueError, match="divide the crop"):
        CropSampler([img], [lab], crop=(64, 64), upsample=3)


def test_a_model_trained_upsampled_has_the_enlarged_input_policy(tmp_path):
    pytest.importorskip("torch", reason="training needs the train extra")
    pytest.importorskip("onnx")
    from hda.train.train import train

    _tiny_dataset(tmp_path / "ds")
    out = tmp_path / "m.onnx"
    rec = train(
        tmp_path / "ds",
        out,
        steps=2,
        minutes=None,
        batch=2,
        crop=(64, 64),
        threads=1,
        log=lambda *a: None,
        upsample=2,
    )
    assert rec["upsample"] == 2
    det = NetworkDetector(out, intra_op_threads=1)
    assert det.metadata["long_side_px"] == "256" and det.long_side_px == 256
    from hda.train.evaluate import _policy

    assert _policy(rec).startswith("the frame is enlarged 2 x to a 256 px long side")


def test_training_refuses_images_of_several_sizes(tmp_path):
    """One model, one input policy: a training split of two sizes is refused up front."""
    _tiny_dataset(tmp_path / "ds")
    img = cv2.imread(str(tmp_path / "ds" / "images" / "i1.png"))
    cv2.imwrite(str(tmp_path / "ds" / "images" / "i1.png"), cv2.resize(img, (256, 192)))
    with pytest.raises(ValueError, match="2 sizes"):
        tiny_training(tmp_path / "ds", tmp_path / "m.onnx", steps=1)


# Quality floors for the shipped models, just below what each measured on the fixed
# evaluation set (its quality_floors.json, written by `lander ship-model`); the set is
# rendered at the model's camera from seeds in no training split. The 1024 px model, and
# the model of the paper's 2592 x 1944 camera (hda/models/full_res).
SHIPPED_MODELS = (DEFAULT_MODEL, DEFAULT_MODEL.parent / "full_res" / DEFAULT_MODEL.name)


@pytest.mark.parametrize("model", SHIPPED_MODELS, ids=["1024px", "full_res"])
def test_shipped_model_quality(tmp_path, model):
    pytest.importorskip("mujoco")
    from hda.detectors import ClassicalDetector
    from hda.train.evaluate import evaluate_detectors
    from sim.dataset import split_of_seed
    from sim.ship_model import EVAL_SEEDS, evaluation_set, model_frame_px

    floors_file = model.parent / "quality_floors.json"
    assert model.is_file() and floors_file.is_file(), "ship it with `lander ship-model`"
    f = json.loads(floors_file.read_text())
    assert all(split_of_seed(s) == "test" for s in EVAL_SEEDS)
    size = model_frame_px(model)
    assert f"at {size[0]} x {size[1]}" in f["measured_on"] or size == (1024, 768)
    res = evaluate_detectors(
        evaluation_set(tmp_path, size),
        {
            "network": NetworkDetector(model, intra_op_threads=1),
            "classical": ClassicalDetector(),
        },
    )
    net, cla = res["network"], res["classical"]
    assert net["safe_precision"] >= f["safe_precision"], net["safe_precision"]
    # The operating point is chosen for clear VFDE-sized sites: keep both sides of it.
    for key in ("site_precision", "site_recall"):
        assert f[key] is not None and net[key] >= f[key], (key, net[key])
    for name, floor in f["iou"].items():
        assert net["iou"][name] >= floor, (name, net["iou"][name])
    r = net["rock_recall"]["over_1.0m"]
    assert r is None or r >= f["rock_recall_over_1m"], r
    # Better than the classical baseline on the classes where it measured better.
    for name in f.get("beats_classical", []):
        assert net["iou"][name] > cla["iou"][name], (name, net["iou"][name], cla["iou"][name])


def test_scenario_network_options_reach_the_detector():
    from sim.scenario import load_scenario
    from sim.selectors import HdaSelector

    spec = load_scenario(
        "scenarios/hazardous.yaml",
        [
            "hda.detector=network",
            "hda.network_safe_bias=-1.5",
            "hda.network_full_resolution=true",
            "hda.network_flips=4",
        ],
    )
    det = HdaSelector(spec).pipeline.detector
    assert isinstance(det, NetworkDetector)
    assert det.safe_logit_bias == -1.5 and det.full_resolution
    assert det.flips == (None, 1, 0, -1)
    # Unset, the model's calibrated operating point and the 1024 px input policy hold.
    det = HdaSelector(load_scenario("scenarios/hazardous.yaml", ["hda.detector=network"]))
    det = det.pipeline.detector
    assert det.safe_logit_bias == float(det.metadata["safe_logit_bias"])
    assert not det.full_resolution
    assert det.long_side_px == int(det.metadata["long_side_px"]) == 1024


def test_an_enlarged_input_runs_the_network_on_the_upsampled_frame():
    """`hda.network_long_side_px: 1536` on a 1024 x 768 frame: the network's input is
    the frame at 1536 x 1152 (what `preprocess` makes), the class map is the frame's."""
    from hda.types import Frame
    from sim.errors import InputError
    from sim.scenario import load_scenario
    from sim.selectors import HdaSelector

    spec = load_scenario("scenarios/hazardous.yaml", ["hda.network_long_side_px=1536"])
    det = HdaSelector(spec).pipeline.detector
    assert det.long_side_px == 1536
    image = np.random.default_rng(0).integers(0, 256, (768, 1024, 3), dtype=np.uint8)
    x, size = det.preprocess(image)
    assert size == (1536, 1152) and x.shape == (1, 3, 1152, 1536)
    frame = Frame(image, np.eye(3), np.eye(3), np.zeros(3))
    assert det.detect(frame).shape == (768, 1024)
    with pytest.raises(InputError, match="hda.network_long_side_px: Input should be greater"):
        load_scenario("scenarios/hazardous.yaml", ["hda.network_long_side_px=16"])


def test_evaluate_at_another_operating_point(tmp_path):
    from hda.train.evaluate import evaluate

    _tiny_dataset(tmp_path / "ds")
    never = evaluate(tmp_path / "ds", None, "val", classical=False, safe_bias=100.0)
    always = evaluate(tmp_path / "ds", None, "val", classical=False, safe_bias=-100.0)
    assert never["network"]["safe_recall"] == 0.0 and never["network"]["site_precision"] is None
    assert always["network"]["safe_recall"] == 1.0


def test_evaluate_at_another_input_size(tmp_path, capsys):
    """`lander evaluate --long-side-px`: the network runs on the enlarged image, the
    metrics stay at the image's size; a size out of range is a one-line input error."""
    from hda.train.evaluate import evaluate
    from sim.cli import main

    _tiny_dataset(tmp_path / "ds")
    base = evaluate(tmp_path / "ds", None, "val", classical=False)["network"]
    big = evaluate(tmp_path / "ds", None, "val", classical=False, long_side_px=256)["network"]
    assert big["iou"].keys() == base["iou"].keys() and big["iou"] != base["iou"]
    argv = ["evaluate", "--data", str(tmp_path / "ds"), "--split", "val", "--no-classical"]
    assert main(argv + ["--long-side-px", "16"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --long-side-px 16") and "\n" not in err


def test_calibration_curve_agrees_with_evaluate_where_ground_is_unknown(tmp_path):
    """The operating point's curve counts sites as the evaluation does: unknown ground
    (a third of the val label here) is void in both, at every bias."""
    from hda.train.evaluate import evaluate
    from hda.train.train import choose_safe_bias

    _tiny_dataset(tmp_path / "ds", size=(256, 192))
    lab_path = tmp_path / "ds" / "labels" / "i3.png"  # the val image
    lab = cv2.imread(str(lab_path), cv2.IMREAD_UNCHANGED)
    lab[:64] = L.UNKNOWN
    cv2.imwrite(str(lab_path), lab)
    meta_path = tmp_path / "ds" / "meta" / "i3.json"
    meta = json.loads(meta_path.read_text()) | {"width_px": 256, "height_px": 192}
    meta_path.write_text(json.dumps(meta))
    curve = choose_safe_bias(DEFAULT_MODEL, tmp_path / "ds", "val")
    rows = {
        b: row
        for _, b, *row in curve["curve_dilation_bias_precision_recall_siteprecision_siterecall"]
    }
    compared = 0
    for b in (-2.0, 0.0, 0.25, 1.0):
        ev = evaluate(tmp_path / "ds", None, "val", classical=False, safe_bias=b)["network"]
        prec, rec, s_prec, s_rec = rows[b]
        assert prec == pytest.approx(ev["safe_precision"], abs=1e-9)
        assert rec == pytest.approx(ev["safe_recall"], abs=1e-9)
        if ev["site_precision"] is not None:
            assert s_prec == pytest.approx(ev["site_precision"], abs=1e-9)
            assert s_rec == pytest.approx(ev["site_recall"], abs=1e-9)
            compared += 1
    assert compared  # the permissive biases call some site clear


def test_training_resumes_from_its_checkpoint_as_if_never_stopped(tmp_path):
    """4 steps in one go, and a run SIGTERMed after step 1 then resumed, give the same
    weights: the checkpoint holds weights, optimiser, step and the crop sampler's state."""
    import signal

    torch = pytest.importorskip("torch", reason="training needs the train extra")
    from hda.train.train import TrainingInterrupted, _load_checkpoint, checkpoint_path, train

    _tiny_dataset(tmp_path / "ds")
    kw = dict(steps=4, minutes=None, batch=2, crop=(64, 64), threads=1)
    whole = train(tmp_path / "ds", tmp_path / "a.onnx", log=lambda *a: None, **kw)

    def term_after_step_1(msg):
        if msg.startswith("step 1 "):
            signal.raise_signal(signal.SIGTERM)  # the handler only sets a flag

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(TrainingInterrupted) as stopped:
        train(tmp_path / "ds", tmp_path / "b.onnx", log=term_after_step_1, **kw)
    assert stopped.value.step == 1 and not (tmp_path / "b.onnx").exists()
    assert signal.getsignal(signal.SIGTERM) is before  # the old handler is back
    resumed = train(tmp_path / "ds", tmp_path / "b.onnx", resume=True, log=lambda *a: None, **kw)
    assert whole["steps"] == resumed["steps"] == 4 and resumed["resumed"] == 1
    a = torch.load(tmp_path / "a.pt", weights_only=True)
    b = torch.load(tmp_path / "b.pt", weights_only=True)
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6)
    assert checkpoint_path(tmp_path / "b.onnx") == tmp_path / "b.ckpt.pt"
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        _load_checkpoint(torch, tmp_path / "none.ckpt.pt", None, None, None)


def test_warm_start_from_the_shipped_onnx_model_is_exact():
    """The exporter folds BatchNorms into the convolutions; loading them back gives a torch
    model that computes what onnxruntime computes on the shipped model."""
    torch = pytest.importorskip("torch", reason="training needs the train extra")
    pytest.importorskip("onnx")
    from hda.train.model import HazardNet
    from hda.train.warmstart import load_onnx_weights

    model = HazardNet()
    assert load_onnx_weights(torch, model, DEFAULT_MODEL) < 1e-4
    with pytest.raises(ValueError, match="convolutions"):
        load_onnx_weights(torch, torch.nn.Sequential(torch.nn.Conv2d(3, 5, 1)), DEFAULT_MODEL)
    with pytest.raises(ValueError, match="Conv"):
        load_onnx_weights(torch, HazardNet(width=0.75), DEFAULT_MODEL)
