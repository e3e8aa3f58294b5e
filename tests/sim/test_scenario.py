"""Scenario loading and the CLI's handling of bad input: exit 2, one line, nothing written."""

import json
from pathlib import Path

import numpy as np
import pytest
from pydantic import BaseModel, ValidationError

from sim.cli import main
from sim.errors import InputError
from sim.scenario import ScenarioSpec, json_schema, load_scenario, updated

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
SCHEMA_FILE = SCENARIOS / "scenario.schema.json"
SCHEMA_LINE = "# yaml-language-server: $schema=./scenario.schema.json\n"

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
    with open(path) as f:
        assert [f.readline(), f.readline()[: len(name) + 8]] == [SCHEMA_LINE, f"# {name}.yaml:"]


def test_every_scenario_file_points_editors_at_the_schema():
    files = sorted(SCENARIOS.glob("*.yaml"))
    assert len(files) >= 4
    for path in files:
        with open(path) as f:
            first = f.readline()
        assert first == SCHEMA_LINE, f"{path.name}: the first line must be {SCHEMA_LINE!r}"


def test_schema_file_is_what_lander_schema_prints(capsys):
    assert main(["schema"]) == 0
    printed = capsys.readouterr().out
    assert printed == json.dumps(json_schema(), indent=2) + "\n"
    assert SCHEMA_FILE.read_text() == printed, (
        "scenarios/scenario.schema.json is stale: regenerate it with "
        "`lander schema > scenarios/scenario.schema.json`"
    )


def _schema_objects(schema: dict):
    """(where, object schema) for the root and every definition."""
    yield "root", schema
    yield from schema.get("$defs", {}).items()


def test_every_schema_property_has_a_title_and_a_description():
    schema = json_schema()
    missing = []
    n = 0
    for where, obj in _schema_objects(schema):
        if not obj.get("description", "").strip():
            missing.append(f"{where} (section docstring)")
        for key, prop in obj.get("properties", {}).items():
            n += 1
            for attr in ("title", "description"):
                if not str(prop.get(attr, "")).strip():
                    missing.append(f"{where}.{key}: {attr}")
    assert n > 100 and not missing, missing


def test_every_field_sets_its_own_title_and_description():
    """Titles are written, not pydantic's from the field name (the schema drops a
    section's title when it equals its model's, so the models are checked too)."""
    seen, todo, missing = set(), [ScenarioSpec], []
    while todo:
        model = todo.pop()
        if model in seen:
            continue
        seen.add(model)
        for key, field in model.model_fields.items():
            if not (field.title or "").strip() or not (field.description or "").strip():
                missing.append(f"{model.__name__}.{key}")
            todo += [t for t in _model_types(field.annotation) if t not in seen]
    assert len(seen) == 20 and not missing, missing


def _model_types(annotation) -> list[type]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [t for a in getattr(annotation, "__args__", ()) for t in _model_types(a)]


def test_sun_azimuth_is_documented_as_the_code_uses_it():
    from sim.world.model import sun_direction_W

    desc = json_schema()["$defs"]["LightingSpec"]["properties"]["sun_azimuth_deg"]["description"]
    assert "towards the sun" in desc and "0 along +x" in desc and "90 = sun on the +y side" in desc
    spec = load_scenario(None, ["lighting.sun_azimuth_deg=90", "lighting.sun_elevation_deg=30"])
    d = sun_direction_W(spec)
    assert d[1] > 0.8 and abs(d[0]) < 1e-9 and d[2] == pytest.approx(0.5)


def test_seed_replaces_the_files_and_is_validated(tmp_path):
    spec = load_scenario("scenarios/nominal.yaml", seed=7)
    assert spec.seed == 7 and spec == load_scenario("scenarios/nominal.yaml", ["seed=7"])
    assert load_scenario("scenarios/nominal.yaml", ["seed=3"], seed=7).seed == 7
    bad_file = tmp_path / "s.yaml"
    bad_file.write_text("seed: -4\n")
    assert load_scenario(bad_file, seed=2).seed == 2  # the given seed replaces the file's
    with pytest.raises(InputError) as e:
        load_scenario("scenarios/nominal.yaml", seed=-1)
    assert (e.value.file, e.value.key) == ("--seed", "seed")
    assert str(e.value) == "--seed: seed: Input should be greater than or equal to 0"


def test_updated_validates_and_matches_an_override():
    base = load_scenario("scenarios/nominal.yaml")
    new = updated(base, {"lighting": {"sun_azimuth_deg": 45.0}, "seed": 5}, "test")
    same = load_scenario("scenarios/nominal.yaml", ["lighting.sun_azimuth_deg=45", "seed=5"])
    assert new == same and new.sha256() == same.sha256()
    assert new.lighting.sun_elevation_deg == base.lighting.sun_elevation_deg  # deep merge
    assert updated(base, {}, "test") == base
    zone = updated(base, {"terrain": {"zone": {"radius_m": 12.0}}}, "test").terrain.zone
    assert zone is not None and zone.radius_m == 12.0 and zone.rock_abundance_k == 0.15
    with pytest.raises(InputError) as e:
        updated(base, {"lighting": {"sun_elevation_deg": 0.0}}, "a campaign")
    assert (e.value.file, e.value.key) == ("a campaign", "lighting.sun_elevation_deg")
    assert str(e.value).startswith("a campaign: lighting.sun_elevation_deg: Input should be")
    with pytest.raises(InputError, match="lighting.sun_elevatio: unknown key"):
        updated(base, {"lighting": {"sun_elevatio": 10.0}}, "test")
    with pytest.raises(InputError, match="^test: camera: Input should be a valid dictionary"):
        updated(base, {"camera": "throttle"}, "test")


def test_relative_dem_path_is_relative_to_the_scenario_folder(tmp_path):
    np.save(tmp_path / "dem.npy", np.zeros((128, 128)))  # 256 m: covers the 240 m fine grid
    (tmp_path / "dem.yaml").write_text(
        "terrain:\n  source: dem\n  dem:\n    path: dem.npy\n    posting_m: 2.0\n"
    )
    spec = load_scenario(tmp_path / "dem.yaml")
    assert spec.terrain.dem.path == str(tmp_path / "dem.npy")
    assert spec.terrain.dem.posting_m == 2.0


def test_missing_network_model_is_bad_input_and_nothing_is_written(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["run", "scenarios/benign.yaml", "--out", str(out)]
    for o in ("hda.selector=hda", "hda.detector=network", f"hda.model_path={tmp_path}/nope.onnx"):
        args += ["--set", o]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "hda.model_path" in err and "lander train" in err
    assert not out.exists()


def test_the_hda_section_reaches_every_pipeline_setting_with_its_defaults():
    from dataclasses import fields

    from hda.config import HdaConfig
    from sim.scenario import HdaSpec

    # One set of defaults: a section that sets nothing configures HdaConfig().
    assert HdaSpec().pipeline_config() == HdaConfig()
    # What the scenarios flew before the defaults were one set.
    assert (HdaConfig.site_finder, HdaConfig.n_orb_features) == ("distance", 12000)
    renamed = {
        "max_hazard_height_m": "max_roughness_m",
        "sfm_features": "n_orb_features",
        "model_path": "network_model",
    }
    harness = {"selector", "imaging_window_s", "n_frames", "latency_s", "budget_s"}
    keys = {renamed.get(k, k) for k in HdaSpec.model_fields if k not in harness}
    assert keys == {f.name for f in fields(HdaConfig)}
    sets = ["hda.plane_fit=paper", "hda.roughness_measure=max", "hda.quadtree_shifts=4"]
    sets += ["hda.orb_grid=[4, 3]", "hda.sfm_features=3000", "hda.max_hazard_height_m=0.2"]
    config = load_scenario(None, sets).hda.pipeline_config()
    assert (config.plane_fit, config.roughness_measure, config.quadtree_shifts) == (
        "paper",
        "max",
        4,
    )
    assert (config.orb_grid, config.n_orb_features, config.max_roughness_m) == ((4, 3), 3000, 0.2)
    with pytest.raises(InputError, match="hda.plane_fit: Input should be 'tls' or 'paper'"):
        load_scenario(None, ["hda.plane_fit=svd"])


def test_shipped_scenarios_fly_the_network_and_perfect_perception_is_a_named_baseline():
    """The README's main command measures the paper's system, not perfect perception."""
    from sim.selectors import SELECTORS

    for path in sorted(Path("scenarios").glob("*.yaml")):
        spec = load_scenario(path)
        if spec.hda.selector == "hda":
            assert spec.hda.detector == "network", path
    nominal = load_scenario("scenarios/nominal.yaml")
    assert (nominal.hda.selector, nominal.hda.detector) == ("hda", "network")
    perfect = SELECTORS.lookup("perfect_perception")
    assert perfect.needs_frames and perfect.pipeline_config(nominal).detector == "labels"
    assert (
        "perfect-perception baseline"
        in ScenarioSpec.model_json_schema()["$defs"]["HdaSpec"]["properties"]["detector"][
            "description"
        ]
    )


def test_the_hda_diverts_only_as_far_as_the_terrain_has_truth():
    """Null (the default): the fine terrain's half width less the VFDE's radius, so a site's
    footprint never leaves the ground the judge knows; an explicit range is kept."""
    from sim.selectors import SELECTORS

    nominal = load_scenario("scenarios/nominal.yaml")
    assert nominal.divert_range_m() == 240.0 / 2 - 10.0 / 2
    for name in ("hda", "perfect_perception"):
        config = SELECTORS.lookup(name).pipeline_config(nominal)
        assert config.max_divert_m == 115.0, name
    small = load_scenario(None, ["terrain.fine_extent_m=100", "hda.vfde_m=8"])
    assert SELECTORS.lookup("hda").pipeline_config(small).max_divert_m == 46.0
    own = load_scenario(None, ["hda.max_divert_m=60"])
    assert SELECTORS.lookup("hda").pipeline_config(own).max_divert_m == 60.0
    with pytest.raises(InputError, match="hda.max_divert_m: 116 m plus"):
        load_scenario(None, ["hda.max_divert_m=116"])


def test_guidance_defaults_agree_with_the_controller_and_its_bench():
    # One re-plan rate for the scenarios, the controller's default and the guidance
    # bench's re-plan spacing (its warm re-plans are timed as the loop makes them).
    import inspect

    from guidance.bench import REPLAN_PERIOD_S
    from guidance.controller import Controller

    spec_hz = ScenarioSpec().guidance.replan_hz
    controller_hz = inspect.signature(Controller).parameters["replan_hz"].default
    assert spec_hz == controller_hz == 1.0 / REPLAN_PERIOD_S
