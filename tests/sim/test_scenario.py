"""Scenario loading and the CLI's handling of bad input: exit 2, one line, nothing written."""

import json

import numpy as np
import pytest
from pydantic import ValidationError

from sim.cli import main
from sim.scenario import ScenarioSpec, json_schema, load_scenario

GOOD = "name: t\nseed: 1\n"


def _run_bad(tmp_path, capsys, text: str | None, *extra, name="bad.yaml"):
    path = tmp_path / name
    if text is not None:
        path.write_text(text)
    out = tmp_path / "out"
    code = main(["run", str(path), "--out", str(out), *extra])
    err = capsys.readouterr().err
    return code, err, out


@pytest.mark.parametrize(
    "text,key,line",
    [
        ("name: t\nterrain: {rocks: {abundance_k: 0.1}\n", "", None),  # YAML syntax error
        ("name: t\nterrain:\n  rockz: {}\n", "terrain.rockz", 3),  # unknown key
        ("name: t\nlander:\n  dry_mass_kg: heavy\n", "lander.dry_mass_kg", 3),  # wrong type
        ("name: t\nlander:\n  dry_mass_kg: -5\n", "lander.dry_mass_kg", 3),  # negative mass
        ("name: t\ncamera:\n  cant_deg: 120\n", "camera.cant_deg", 3),  # cant outside 0..90
        ("name: t\ncamera:\n  width_px: 0\n", "camera.width_px", 3),  # zero resolution
        ("lander:\n  throttle_min: 0.9\n  throttle_max: 0.5\n", "lander", 1),  # min > max
        ("- just\n- a list\n", "", None),  # not a mapping
    ],
)
def test_bad_scenario_gives_exit_2_one_line_key_and_nothing_written(
    tmp_path, capsys, text, key, line
):
    code, err, out = _run_bad(tmp_path, capsys, text)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    assert "bad.yaml" in lines[0]
    if key:
        assert f" {key}:" in lines[0]
    if line is not None:
        assert f"bad.yaml:{line}:" in lines[0]
    assert not out.exists()


def test_yaml_syntax_error_names_the_line(tmp_path, capsys):
    code, err, _ = _run_bad(tmp_path, capsys, "name: t\nseed: [1, 2\nfoo: 3\n")
    assert code == 2 and "YAML syntax error" in err and "bad.yaml:" in err


def test_missing_file(tmp_path, capsys):
    code, err, out = _run_bad(tmp_path, capsys, None, name="nope.yaml")
    assert code == 2 and "nope.yaml" in err and "no such file" in err and not out.exists()


def test_dem_file_that_is_not_a_dem(tmp_path, capsys):
    (tmp_path / "fake.tif").write_text("this is not a GeoTIFF")
    text = "terrain:\n  source: dem\n  dem:\n    path: fake.tif\n    posting_m: 1.0\n"
    code, err, out = _run_bad(tmp_path, capsys, text)
    assert code == 2 and " terrain.dem.path:" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_bad_override_names_set_and_key(tmp_path, capsys):
    (tmp_path / "ok.yaml").write_text(GOOD)
    code, err, out = _run_bad(tmp_path, capsys, GOOD, "--set", "lander.dry_mass_kg=-1")
    assert code == 2 and err.startswith("lander: --set: lander.dry_mass_kg:")
    code, err, _ = _run_bad(tmp_path, capsys, GOOD, "--set", "hda.detektor=labels")
    assert code == 2 and "hda.detektor: unknown key" in err
    assert not out.exists()


def test_overrides_are_validated_and_applied():
    spec = load_scenario(
        None, ["camera.width_px=640", "terrain.placed_rocks=[{x_m: 1, y_m: 2, diameter_m: 1}]"]
    )
    assert spec.camera.width_px == 640 and spec.terrain.placed_rocks[0].diameter_m == 1.0
    K = np.array(spec.camera.K())
    assert K[0, 0] == pytest.approx(7363.6 * 640 / 2592)


def test_spec_is_frozen_and_hash_tracks_content():
    a = load_scenario(None)
    with pytest.raises(ValidationError):
        a.seed = 3  # type: ignore[misc]
    assert a.sha256() == ScenarioSpec().sha256()
    assert a.sha256() != load_scenario(None, ["seed=3"]).sha256()


def test_validate_and_schema_commands(capsys):
    assert main(["validate", "scenarios/nominal.yaml"]) == 0
    assert "valid scenario 'nominal'" in capsys.readouterr().out
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["title"] == "Lander scenario" and "terrain" in schema["properties"]
    assert json_schema()["$schema"].startswith("https://json-schema.org")


@pytest.mark.parametrize("name", ["nominal", "benign", "hazardous", "low_sun"])
def test_shipped_scenarios_validate_and_document_themselves(name):
    path = f"scenarios/{name}.yaml"
    assert load_scenario(path).name == name
    assert open(path).readline().startswith(f"# {name}.yaml:")


def test_missing_network_model_is_bad_input_and_nothing_is_written(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["run", "scenarios/benign.yaml", "--out", str(out)]
    for o in ("hda.selector=hda", "hda.detector=network", f"hda.model_path={tmp_path}/nope.onnx"):
        args += ["--set", o]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "hda.model_path" in err and "lander train" in err
    assert not out.exists()
