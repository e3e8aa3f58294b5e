"""Every registered method runs, and a new one is one registered class.

The registries: hazard detectors (`hda.detectors.DETECTORS`), site finders
(`hda.sites.SITE_FINDERS`) and site selectors (`sim.selectors.SELECTORS`). The
test-only methods below (a detector, a site finder and a selector) are registered only
while a test that asks for `extra_methods` runs: nothing else was written for them, yet
the scenario schema, scenario loading, the CLI and the parametrized test take them.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hda import labels as L
from hda.config import HdaConfig
from hda.detectors import DETECTORS, make_detector
from hda.labels import hazard_mask
from hda.pipeline import HdaPipeline
from hda.sites import SITE_FINDERS, make_finder
from hda.types import Candidate
from sim.cli import main
from sim.errors import InputError
from sim.scenario import ScenarioSpec, json_schema, load_scenario
from sim.selectors import SELECTORS, Selection, make_selector
from sim.world.terrain import build_terrain
from tests.hda.synthetic import approach_frames


class AllSafeDetector:
    """Test only: sees no hazard anywhere."""

    name = "all_safe"

    @classmethod
    def from_config(cls, config):
        return cls()

    def detect(self, frame):
        return np.full(frame.image.shape[:2], L.SAFE, np.uint8)


class CentreFinder:
    """Test only: one disk at the image centre, as large as the prefilter asks."""

    name = "centre"

    @classmethod
    def from_config(cls, config):
        return cls()

    def find(self, mask, min_size_px, cells_out=None):
        h, w = mask.shape
        u, v, r = (w - 1) / 2, (h - 1) / 2, float(min_size_px) / 2
        return [Candidate((u, v), 2 * r, "disk", (int(u - r), int(v - r), int(2 * r), int(2 * r)))]


class CentreSelector:
    """Test only: always 2 m downrange of the ILS, on the ground."""

    name = "centre"
    needs_frames = False
    needs_labels = False

    def __init__(self, terrain):
        self.terrain = terrain

    @classmethod
    def from_scenario(cls, spec, terrain):
        return cls(terrain)

    def select(self, frames, reachable):
        site = np.array([2.0, 0.0, float(self.terrain.elevation(2.0, 0.0))])
        return Selection(site, None, [{"rank": 1, "centre_m": site.tolist()}])


TEST_METHODS = {DETECTORS: AllSafeDetector, SITE_FINDERS: CentreFinder, SELECTORS: CentreSelector}


@pytest.fixture
def extra_methods():
    """The test-only methods registered for one test, and unregistered after it."""
    for registry, cls in TEST_METHODS.items():
        registry.register(cls)
    yield
    for registry, cls in TEST_METHODS.items():
        registry.unregister(cls.name)


def _params(registry):
    """Every registered name, and the test-only one (registered by `extra_methods`)."""
    return [*registry.names(), TEST_METHODS[registry].name]


SMALL = [
    "terrain.extent_m=200",
    "terrain.fine_extent_m=40",
    "terrain.rocks.abundance_k=0.1",
    "terrain.craters.density_scale=0",
]


@pytest.fixture(scope="module")
def window():
    """Three small (320 x 240) synthetic approach frames."""
    frames, _ = approach_frames(seed=3, n_frames=3, dt_s=1.5, width_px=320)
    return frames


@pytest.fixture(scope="module")
def small_terrain():
    """A small sim terrain (the oracle's truth) and its scenario."""
    spec = load_scenario(None, SMALL)
    return spec, build_terrain(spec.terrain, np.random.default_rng(0))


@pytest.mark.parametrize("name", _params(DETECTORS))
def test_every_detector_makes_a_class_map(window, extra_methods, name):
    ref = window[-1]
    class_map = make_detector(HdaConfig(detector=name)).detect(ref)
    assert class_map.shape == ref.image.shape[:2] and class_map.dtype == np.uint8
    assert set(np.unique(class_map)) <= {L.SAFE, L.ROCK, L.SHADOW, L.CRATER, L.SLOPE}


@pytest.mark.parametrize("name", _params(SITE_FINDERS))
def test_every_site_finder_finds_free_regions(window, extra_methods, name):
    mask = hazard_mask(window[-1].labels)
    h, w = mask.shape
    cands = make_finder(HdaConfig(site_finder=name)).find(mask, 12.0, [])
    # At least the size asked for, less the half pixel a disk keeps inside its peak.
    assert cands and all(isinstance(c, Candidate) and c.size_px >= 11.0 for c in cands)
    assert all(0 <= c.centre_px[0] < w and 0 <= c.centre_px[1] < h for c in cands)


@pytest.mark.parametrize("name", _params(SELECTORS))
def test_every_selector_selects(window, small_terrain, extra_methods, name):
    spec, terrain = small_terrain
    spec = ScenarioSpec.model_validate({**spec.model_dump(), "hda": {"selector": name}})
    selector = make_selector(spec, terrain)
    assert selector.name == name and isinstance(type(selector).needs_frames, bool)
    assert isinstance(selector.needs_labels, bool) and (
        selector.needs_frames or not selector.needs_labels
    )
    sel = selector.select(window if selector.needs_frames else [], lambda site_W: (True, 1.0))
    assert isinstance(sel, Selection)
    assert (sel.site_W is None) != (sel.reason is None)  # a site, or why there is none
    if sel.site_W is not None:
        assert np.shape(sel.site_W) == (3,) and np.all(np.isfinite(sel.site_W))


def test_the_pipeline_flies_test_only_methods(window, extra_methods):
    res = HdaPipeline(HdaConfig(detector="all_safe", site_finder="centre")).run(window)
    assert not res.diagnostics.mask.any()  # nothing detected, nothing dilated
    assert len(res.diagnostics.candidates) == 1


def test_a_registered_method_is_a_scenario_choice(extra_methods, capsys):
    names = ["hda.selector=centre", "hda.detector=all_safe", "hda.site_finder=centre"]
    spec = load_scenario("scenarios/nominal.yaml", names)
    assert (spec.hda.selector, spec.hda.detector, spec.hda.site_finder) == (
        "centre",
        "all_safe",
        "centre",
    )
    assert spec.hda.pipeline_config().detector == "all_safe"
    hda = json_schema()["$defs"]["HdaSpec"]["properties"]
    assert "all_safe" in hda["detector"]["enum"] and "centre" in hda["selector"]["enum"]
    assert main(["schema"]) == 0
    printed = json.loads(capsys.readouterr().out)["$defs"]["HdaSpec"]["properties"]
    assert printed["site_finder"]["enum"] == [*SITE_FINDERS.names()]
    assert "centre" in printed["site_finder"]["enum"]


def test_lander_run_flies_a_registered_selector(extra_methods, tmp_path, capsys):
    sets = [x for o in [*SMALL, "hda.selector=centre", "sim.record=false"] for x in ("--set", o)]
    out = tmp_path / "out"
    assert main(["run", "scenarios/nominal.yaml", "--out", str(out), *sets]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["site"]["selector"] == "centre"
    assert summary["site"]["selected_m"][:2] == [2.0, 0.0]
    assert "selector centre" in capsys.readouterr().out


def test_an_unregistered_name_is_a_scenario_error(tmp_path, capsys):
    assert "all_safe" not in DETECTORS and "centre" not in SELECTORS  # nothing leaked
    with pytest.raises(InputError, match="hda.detector: unknown detector 'all_safe'"):
        load_scenario(None, ["hda.detector=all_safe"])
    path = tmp_path / "bad.yaml"
    path.write_text("name: t\nhda:\n  selector: centre\n")
    code = main(["run", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and not (tmp_path / "out").exists()
    assert len(err.splitlines()) == 1
    assert f"{path}:3: hda.selector: unknown selector 'centre' (one of ils, oracle, hda" in err


@pytest.mark.parametrize(
    "registry, lookup",
    [(DETECTORS, "detector"), (SITE_FINDERS, "site_finder")],
)
def test_factories_refuse_an_unknown_name_naming_the_choices(registry, lookup):
    with pytest.raises(ValueError, match=f"one of {', '.join(registry)}"):
        HdaPipeline(HdaConfig(**{lookup: "nope"}))


def test_a_name_registers_once():
    with pytest.raises(ValueError, match="registered twice"):
        DETECTORS.register(type("Again", (), {"name": "labels"}))
    assert DETECTORS.lookup("labels").name == "labels"
