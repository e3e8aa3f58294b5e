"""`lander relief-dataset` (sim.relief_data): patches of the flown frames with the truth of
their discs, checked against the terrain and the frames rebuilt here; an interrupted
command goes on from its finished runs to the same file."""

import json
import shutil

import numpy as np
import pytest

import sim.relief_data
from hda.relief import ortho_patches
from sim.cli import main
from sim.harness.window import render_imaging_window
from sim.scenario import load_scenario
from sim.selectors import HdaSelector
from sim.top_site import campaign_runs

SCENARIO = "scenarios/hazardous.yaml"


ARGS = [SCENARIO, "-n", "2", "--first", "3"]  # campaign runs 3 and 4


def _load(path):
    with np.load(path, allow_pickle=False) as d:
        return {k: d[k] for k in d.files}


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory):
    """The folder of one uninterrupted `lander relief-dataset`."""
    out = tmp_path_factory.mktemp("relief")
    assert main(["relief-dataset", *ARGS, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def dataset(out_dir):
    return _load(out_dir / "patches.npz")


def test_every_patch_is_the_frame_at_its_centre_and_its_truth_the_terrains(dataset):
    assert set(dataset["run"]) == {3, 4}
    d = {k: v[dataset["run"] == 3] for k, v in dataset.items()}  # run 3 is rebuilt below
    n = len(d["safe"])
    assert d["patch"].shape == (n, 48, 48, 3) and d["patch"].dtype == np.uint8
    assert 100 <= (~d["ranked"]).sum() <= 250 and d["ranked"].any()  # drawn points and sites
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
    cut = tmp_path / "cut.npz"
    cut.write_bytes(b"PK\x03\x04" + bytes(40))  # a zip cut short
    assert main(["train-relief", "--data", str(cut), "--out", str(tmp_path / "m.onnx")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a relief dataset" in err
    assert not (tmp_path / "m.onnx").exists()


def test_an_interrupted_command_goes_on_from_its_finished_runs_to_the_same_file(
    out_dir, dataset, tmp_path, monkeypatch, capsys
):
    real = sim.relief_data._run_patches
    calls = []
    run3 = _load(out_dir / "runs" / "run-00003.npz")

    def interrupted_after_one(run, rng):
        calls.append(run.run_index)
        if len(calls) > 1:
            raise KeyboardInterrupt  # Ctrl-C while run 4 renders
        # Run 3 as the uninterrupted command rendered it (the fixture's): its patches, and
        # the generator where its draws left it (saves rendering it again here).
        rng.bit_generator.state = json.loads(str(run3["rng_state"]))
        return {k: v for k, v in run3.items() if k != "rng_state"}

    monkeypatch.setattr(sim.relief_data, "_run_patches", interrupted_after_one)
    out = tmp_path / "out"
    assert main(["relief-dataset", *ARGS, "--out", str(out)]) == 130
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["dataset.json", "run-00003.npz"]
    assert not (out / "patches.npz").exists()  # nothing half-written
    monkeypatch.setattr(sim.relief_data, "_run_patches", real)
    capsys.readouterr()
    assert main(["relief-dataset", *ARGS, "--out", str(out)]) == 0
    assert "run 3: kept" in capsys.readouterr().out
    resumed = _load(out / "patches.npz")
    assert resumed.keys() == dataset.keys()
    for k in dataset:  # bit for bit the uninterrupted command's
        assert np.array_equal(resumed[k], dataset[k]), k
    # Each kept run is the uninterrupted command's too, generator state included.
    for name in ("run-00003.npz", "run-00004.npz"):
        a, b = _load(out / "runs" / name), _load(out_dir / "runs" / name)
        assert all(np.array_equal(a[k], b[k]) for k in b)


def test_a_folder_of_another_dataset_or_a_bad_run_file_is_one_line_and_exit_2(
    out_dir, tmp_path, capsys
):
    other = tmp_path / "other"
    shutil.copytree(out_dir / "runs", other / "runs")
    argv = ["relief-dataset", *ARGS, "--campaign-seed", "8", "--out", str(other)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "dataset.json: campaign_seed" in err
    meta = json.loads((other / "runs" / "dataset.json").read_text())
    assert meta["campaign_seed"] == 7  # left as it was
    (other / "runs" / "run-00003.npz").write_bytes(b"not an npz")
    assert main(["relief-dataset", *ARGS, "--out", str(other)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "run-00003.npz" in err and "not an npz" in err
    assert not (other / "patches.npz").exists()
