"""`lander ship-model`: one command makes the shipped model's operating point, card and
test floors, and they agree with each other."""

import json
import shutil
from pathlib import Path

import pytest

from hda.network import NetworkDetector
from sim.cli import main
from sim.ship_model import ship
from tests.hda.test_network import _tiny_dataset, tiny_training


def test_missing_run_folder_is_a_one_line_input_error(tmp_path, capsys):
    rc = main(["ship-model", "--run", str(tmp_path / "nope"), "--data", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "--run" in err and "model_card.json" in err
    assert "Traceback" not in err


def _trained_run(tmp_path):
    """A `lander train --card` folder from a 2-step training on a tiny dataset (``ds``)."""
    _tiny_dataset(tmp_path / "ds", n_test=1)
    run = tmp_path / "run"
    run.mkdir()
    rec = tiny_training(tmp_path / "ds", run / "hazard_mnv2.onnx", steps=2)
    (run / "model_card.json").write_text(json.dumps({"training": rec}))
    return run


def test_ship_writes_model_card_and_floors_that_agree(tmp_path):
    run = _trained_run(tmp_path)
    dest = tmp_path / "models"

    out = ship(run, tmp_path / "ds", dest=dest, log=lambda *a: None)

    cal = out["training"]["safe_bias_calibration"]
    det = NetworkDetector(dest / "hazard_mnv2.onnx", intra_op_threads=1)
    assert float(det.metadata["safe_logit_bias"]) == pytest.approx(cal["bias"])
    card = json.loads((dest / "model_card.json").read_text())
    assert card["training"]["safe_bias_calibration"] == cal
    assert card["metrics"]["split"] == "test" and card["metrics"]["images"] == 1
    assert "lander ship-model --run" in (dest / "MODEL_CARD.md").read_text()
    floors = json.loads((dest / "quality_floors.json").read_text())
    net = floors["measured"]["network"]
    assert floors["safe_precision"] == pytest.approx(net["safe_precision"] - 0.005, abs=1e-4)
    assert set(floors["iou"]) == {"safe", "rock", "crater", "shadow", "slope"}


def test_fixed_operating_point_is_stored_with_the_rules_choice(tmp_path):
    run = _trained_run(tmp_path)
    dest = tmp_path / "models"

    out = ship(run, tmp_path / "ds", dest=dest, log=lambda *a: None, safe_bias=1.75)

    cal = out["training"]["safe_bias_calibration"]
    det = NetworkDetector(dest / "hazard_mnv2.onnx", intra_op_threads=1)
    assert float(det.metadata["safe_logit_bias"]) == 1.75 == cal["bias"]
    row = next(
        r
        for r in cal["curve_dilation_bias_precision_recall_siteprecision_siterecall"]
        if r[:2] == [0, 1.75]
    )
    assert (cal["site_precision"], cal["site_recall"]) == (row[4], row[5])
    assert "bias" in cal["rule_choice"] and cal["fixed_by"] == "lander ship-model --safe-bias"
    text = (dest / "MODEL_CARD.md").read_text()
    assert (
        "--safe-bias 1.75" in text and "that rule chose" in text and "Fixed by the shipper" in text
    )


def test_a_bias_off_the_calibration_curve_is_refused_before_anything_is_written(tmp_path, capsys):
    _tiny_dataset(tmp_path / "ds", n_test=1)
    run = tmp_path / "run"
    run.mkdir()
    (run / "model_card.json").write_text("{}")
    (run / "hazard_mnv2.onnx").write_bytes(b"")
    dest = tmp_path / "models"
    argv = ["ship-model", "--run", str(run), "--data", str(tmp_path / "ds"), "--dest", str(dest)]
    assert main(argv + ["--safe-bias", "0.3"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--safe-bias" in err and "0.3" in err
    assert not dest.exists()


def test_loop_figures_count_top_sites_and_the_card_shows_them(tmp_path):
    from hda.train.evaluate import loop_section
    from sim.top_site import loop_figures, top_site_truly_safe

    run = _trained_run(tmp_path)
    model = run / "hazard_mnv2.onnx"
    small = ("camera.width_px=320", "camera.height_px=240")
    loop = loop_figures(model, 1, scenarios=("scenarios/hazardous.yaml",), overrides=small)

    counts = loop["scenarios"]["scenarios/hazardous.yaml"]
    assert loop["seeds"] == "0-0" and counts["of"] == 1
    # The truth labels' count is the truth's verdict on their top site for seed 0.
    labels = top_site_truly_safe(0, "labels", scenario="scenarios/hazardous.yaml", overrides=small)
    assert counts["labels"] == int(labels["labels"])
    assert counts["network"] in (0, 1)
    text = loop_section(loop)  # what write_card adds to MODEL_CARD.md
    assert "## In the loop" in text
    row = f"| `scenarios/hazardous.yaml` | {counts['network']}/1 | {counts['labels']}/1 |"
    assert row in text


def test_negative_loop_seeds_are_refused_in_one_line(tmp_path, capsys):
    _tiny_dataset(tmp_path / "ds", n_test=1)
    run = tmp_path / "run"
    run.mkdir()
    (run / "model_card.json").write_text("{}")
    (run / "hazard_mnv2.onnx").write_bytes(b"")
    dest = tmp_path / "models"
    argv = ["ship-model", "--run", str(run), "--data", str(tmp_path / "ds"), "--dest", str(dest)]
    assert main(argv + ["--loop-seeds", "-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--loop-seeds" in err
    assert not dest.exists()


def test_loop_only_rewrites_the_shipped_card_with_its_loop_table_and_keeps_the_rest(tmp_path):
    from hda.train.evaluate import loop_section
    from sim.ship_model import write_loop_figures

    shipped = Path(__file__).resolve().parents[2] / "hda" / "models"
    dest = tmp_path / "models"
    dest.mkdir()
    for name in ("hazard_mnv2.onnx", "model_card.json", "MODEL_CARD.md"):
        shutil.copy(shipped / name, dest / name)
    before = (dest / "MODEL_CARD.md").read_text()
    shipped_loop = json.loads((dest / "model_card.json").read_text())["training"].get("loop")
    if shipped_loop:  # the table the card has now goes, the new one comes
        before = before.replace(loop_section(shipped_loop), "")
    assert "## In the loop" not in before
    small = ("camera.width_px=320", "camera.height_px=240")
    loop = write_loop_figures(
        dest, 1, log=lambda _: None, scenarios=("scenarios/hazardous.yaml",), overrides=small
    )
    card = (dest / "MODEL_CARD.md").read_text()
    table = loop_section(loop)
    assert table in card
    assert card.replace(table, "") == before  # everything else as it was
    counts = loop["scenarios"]["scenarios/hazardous.yaml"]
    assert f"| `scenarios/hazardous.yaml` | {counts['network']}/1 | {counts['labels']}/1 |" in table
    assert "`lander ship-model --loop-only --loop-seeds 1`" in table
    blob = json.loads((dest / "model_card.json").read_text())
    assert blob["training"]["loop"] == loop
    assert blob["metrics"] == json.loads((shipped / "model_card.json").read_text())["metrics"]


def test_loop_only_refuses_no_seeds_and_a_folder_without_a_card_in_one_line(tmp_path, capsys):
    assert main(["ship-model", "--loop-only"]) == 2  # --loop-seeds defaults to 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--loop-seeds" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["ship-model", "--loop-only", "--loop-seeds", "1", "--dest", str(empty)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--dest" in err and "hazard_mnv2.onnx" in err
    assert list(empty.iterdir()) == []


def _shipped_copy(dest):
    """The shipped model and its card, copied into ``dest``."""
    shipped = Path(__file__).resolve().parents[2] / "hda" / "models"
    dest.mkdir()
    for name in ("hazard_mnv2.onnx", "model_card.json", "MODEL_CARD.md"):
        shutil.copy(shipped / name, dest / name)
    return json.loads((dest / "model_card.json").read_text())


def test_metrics_only_rewrites_the_test_split_figures_and_keeps_the_rest(tmp_path):
    from hda.train.evaluate import evaluate, loop_section

    before = _shipped_copy(tmp_path / "models")
    _tiny_dataset(tmp_path / "ds", n_test=1)
    dest = ["--dest", str(tmp_path / "models")]
    assert main(["ship-model", "--metrics-only", "--data", str(tmp_path / "ds"), *dest]) == 0
    blob = json.loads((tmp_path / "models" / "model_card.json").read_text())
    assert blob["training"] == before["training"]  # the record and loop table as they were
    m = blob["metrics"]
    assert m["images"] == 1 and m["split"] == "test" and m["terrain_seeds"] == [9]
    assert m["measured_by"] == f"lander ship-model --metrics-only --data {tmp_path / 'ds'}"
    direct = evaluate(tmp_path / "ds", tmp_path / "models" / "hazard_mnv2.onnx", "test")
    assert m["network"]["iou"] == direct["network"]["iou"]
    assert m["classical"]["iou"] == direct["classical"]["iou"]
    card = (tmp_path / "models" / "MODEL_CARD.md").read_text()
    assert "## Quality on the test split (1 images, terrain seeds [9])" in card
    assert f"Re-measured for the shipped model by `{m['measured_by']}`." in card
    if "loop" in before["training"]:
        assert loop_section(before["training"]["loop"]) in card


def test_metrics_only_refuses_no_data_and_a_folder_without_a_test_split_in_one_line(
    tmp_path, capsys
):
    before = _shipped_copy(tmp_path / "models")
    dest = ["--dest", str(tmp_path / "models")]
    assert main(["ship-model", "--metrics-only", *dest]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--data" in err
    _tiny_dataset(tmp_path / "ds")  # no test images
    assert main(["ship-model", "--metrics-only", "--data", str(tmp_path / "ds"), *dest]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--data" in err and "test split" in err
    assert "Traceback" not in err
    assert json.loads((tmp_path / "models" / "model_card.json").read_text()) == before


def test_a_model_is_measured_at_its_own_camera():
    """The 1024 px model flies every top-site scenario (it resizes the paper's frames);
    the model of the paper's camera only the scenario with that camera; a model of a
    size no scenario has, none."""
    from hda.network import DEFAULT_MODEL
    from sim.ship_model import loop_scenarios, model_frame_px
    from sim.top_site import TOP_SITE_SCENARIOS

    full_res = DEFAULT_MODEL.parent / "full_res" / DEFAULT_MODEL.name
    assert model_frame_px(DEFAULT_MODEL) == (1024, 768)
    assert loop_scenarios(DEFAULT_MODEL) == TOP_SITE_SCENARIOS
    assert model_frame_px(full_res) == (2592, 1944)
    assert loop_scenarios(full_res) == ("scenarios/paper.yaml",)


def test_the_card_states_the_input_policy_of_the_training_size(tmp_path):
    from sim.ship_model import loop_scenarios, model_frame_px

    run = _trained_run(tmp_path)  # 128 x 96 training images
    assert model_frame_px(run / "hazard_mnv2.onnx") == (128, 96)
    assert loop_scenarios(run / "hazard_mnv2.onnx") == ()
    dest = tmp_path / "models"
    ship(run, tmp_path / "ds", dest=dest, log=lambda *a: None)
    text = (dest / "MODEL_CARD.md").read_text()
    assert "resized to a 128 px long side" in text and "rendered at 128 x 96" in text
    assert f"--dest {dest}" in text  # the command that made it ships it here again
    floors = json.loads((dest / "quality_floors.json").read_text())
    assert "at 128 x 96" in floors["measured_on"]
