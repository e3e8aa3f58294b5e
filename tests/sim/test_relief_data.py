"""`lander relief-dataset` (sim.relief_data): patches of the flown frames with the truth of
their discs, checked against the terrain and the frames rebuilt here."""

import numpy as np
import pytest

from hda.relief import ortho_patches
from sim.cli import main
from sim.harness.window import render_imaging_window
from sim.scenario import load_scenario
from sim.selectors import HdaSelector
from sim.top_site import campaign_runs

SCENARIO = "scenarios/hazardous.yaml"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("relief")
    argv = ["relief-dataset", SCENARIO, "-n", "1", "--first", "3", "--out", str(out)]
    assert main(argv) == 0
    with np.load(out / "patches.npz", allow_pickle=False) as d:
        return {k: d[k] for k in d.files}


def test_every_patch_is_the_frame_at_its_centre_and_its_truth_the_terrains(dataset):
    d = dataset
    n = len(d["safe"])
    assert d["patch"].shape == (n, 48, 48, 3) and d["patch"].dtype == np.uint8
    assert 100 <= (~d["ranked"]).sum() <= 250 and d["ranked"].any()  # drawn points and sites
    assert (d["run"] == 3).all()
    # The same run rebuilt here: its frames, terrain and navigation error.
    run = list(campaign_runs(load_scenario(SCENARIO), 4, 7))[3]
    frames, built, offset_W = render_imaging_window(
        run.spec, run.run_index, run.terrain_seed, run.truth
    )
    np.testing.assert_allclose(d["true_xy_m"], d["centre_W"][:, :2] - offset_W[:2], atol=1e-9)
    ref = frames[HdaSelector.pipeline_config(run.spec).ref_frame % len(frames)]
    rng = np.random.default_rng(0)
    for k in rng.choice(n, 12, replace=False):
        patch, whole = ortho_patches(ref.image, [d["centre_W"][k]], ref.K, ref.R_WC, ref.r_W)
        assert whole[0] and np.array_equal(patch[0], d["patch"][k])
        t = built.terrain.footprint(*d["true_xy_m"][k], 5.0)
        assert d["hazard_height_m"][k] == pytest.approx(t.max_hazard_height_m, abs=1e-6)
        assert d["safe"][k] == t.is_safe()
    # Drawn points lie on the ground: the terrain's height there, through the offset.
    drawn = np.flatnonzero(~d["ranked"])
    x, y = d["true_xy_m"][drawn].T
    z_true = built.terrain.top_elevation(x, y) + offset_W[2]
    assert np.median(np.abs(d["centre_W"][drawn, 2] - z_true)) < 0.05
    # Most drawn discs hold at most 0.5 m of hazard, as the HDA's candidates do.
    assert (d["hazard_height_m"][drawn] > 0.5).sum() <= 40


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["relief-dataset", "no/such.yaml", "-n", "1", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert not (tmp_path / "o").exists()
    missing = str(tmp_path / "none.npz")
    assert main(["train-relief", "--data", missing, "--out", str(tmp_path / "m.onnx")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--data" in err and "none.npz" in err
    bad = tmp_path / "bad.npz"
    np.savez(bad, something=np.zeros(3))
    assert main(["train-relief", "--data", str(bad), "--out", str(tmp_path / "m.onnx")]) == 2
    assert "not a relief dataset" in capsys.readouterr().err
    assert not (tmp_path / "m.onnx").exists()
