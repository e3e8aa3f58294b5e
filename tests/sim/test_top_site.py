"""`lander sites` and `sim.top_site`: the top site's verdict against the terrain's truth,
the campaign's own runs, the paired counts and the sign test."""

import contextlib
import json
import math

import numpy as np
import pytest
from scipy.stats import binomtest

from sim.campaign.dispersions import dispersion_values
from sim.cli import main
from sim.scenario import load_scenario
from sim.top_site import campaign_runs, paired_p_value, study_totals, totals_table
from sim.world.build import build

SMALL = ["--set", "camera.width_px=320", "--set", "camera.height_px=240"]


def _disc_truth(terrain, x, y, radius_m=5.0):
    """The truth of a disc, computed here from the top surface's nodes: the orthogonal
    least-squares plane through them (SVD), its slope, the vertical heights off it and the
    height of every rock with a node in the disc: (slope_deg, hazard_height_m)."""
    g = terrain.fine.with_z(terrain.surface_m)
    xx, yy = np.meshgrid(g.x_m, g.y_m)
    inside = (xx - x) ** 2 + (yy - y) ** 2 <= radius_m**2
    p = np.column_stack([xx[inside], yy[inside], g.z_m[inside]])
    centred = p - p.mean(axis=0)
    normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
    normal = normal if normal[2] > 0 else -normal
    slope = np.degrees(np.arccos(normal[2]))
    dz = (centred @ normal) / normal[2]
    rocks = terrain.rock_id[inside]
    rock_h = terrain.rock_h_m[rocks[rocks >= 0]].max(initial=0.0)
    return slope, max(dz.max(), -dz.min(), rock_h)


def _verdict(slope_deg, height_m, tol=5e-3):
    """True (safe), False (not safe) or None (within tol of a tolerance)."""
    if abs(height_m - 0.3) < tol or abs(slope_deg - 10.0) < tol:
        return None
    return bool(slope_deg <= 10.0 and height_m <= 0.3)


def test_lander_sites_judges_the_campaigns_runs_against_the_truth(tmp_path, capsys):
    out = tmp_path / "study"
    argv = ["sites", "scenarios/hazardous.yaml", "-n", "2", "--seed", "3", *SMALL]
    argv += ["--variant", "wide:safety_margin_m=1.5", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    result = json.loads((out / "sites.json").read_text())
    assert [r["run"] for r in result["runs"]] == ["run 0", "run 1"] and result["complete"]
    assert "hda" in printed and "perfect_perception" in printed and "wide" in printed

    spec = load_scenario("scenarios/hazardous.yaml", SMALL[1::2])
    sited = ranked_safe = 0
    for i, row in enumerate(result["runs"]):
        # The run is the campaign's: its terrain seed is the one `lander mc --seed 3` draws.
        assert row["terrain_seed"] == dispersion_values(spec, 3, i)[1]
        run = list(campaign_runs(spec, i + 1, 3))[i]
        terrain = build(run.spec, i, run.terrain_seed).terrain
        # Each site is judged where it lies in the truth: off its navigation-world place by
        # the run's navigation bias, as `lander mc` draws it.
        values = dispersion_values(spec, 3, i)[0]
        bias = np.array([values[f"nav_position_bias_{a}_m"] for a in "xy"])
        for name in ("hda", "perfect_perception", "wide"):
            v = row[name]
            if v["site_m"] is None:
                assert v["truly_safe"] is False and v["reason"] and v["truth"] is None
                continue
            sited += 1
            assert v["true_m"] == pytest.approx(np.subtract(v["site_m"], bias), abs=0.011)
            slope_deg, height_m = _disc_truth(terrain, *v["true_m"])
            assert v["truth"]["slope_deg"] == pytest.approx(slope_deg, abs=0.01)
            assert v["truth"]["hazard_height_m"] == pytest.approx(height_m, abs=2e-3)
            assert v["truly_safe"] == (slope_deg <= 10.0 and height_m <= 0.3), (i, name, v)
            # The best-ranked truly safe site, each ranked site judged here independently
            # (the positions are rounded to 1 cm: a verdict within 5 mm of a tolerance may
            # go either way).
            assert v["ranked_m"][0] == v["site_m"]
            verdicts = [_verdict(*_disc_truth(terrain, *(xy - bias))) for xy in v["ranked_m"]]
            k = v["first_safe_rank"]
            before = verdicts if k is None else verdicts[: k - 1]
            assert True not in before and (k is None or verdicts[k - 1] is not False), (i, v)
            ranked_safe += v["first_safe_rank"] is not None
    assert sited >= 3
    totals = {t["variant"]: t for t in result["totals"]}
    assert sum(t["safe_ranked"] for t in totals.values()) == ranked_safe
    for name, t in totals.items():
        assert t["truly_safe"] == sum(r[name]["truly_safe"] for r in result["runs"])
        assert f"{name:<22} {t['truly_safe']:>4} of 2" in printed


def test_an_interrupted_study_keeps_the_runs_it_has_judged(tmp_path, monkeypatch, capsys):
    import sim.top_site as top_site

    judge = top_site.judge_top_sites
    calls = []

    def judge_then_stop(run, *variants):
        calls.append(run.label)
        if len(calls) == 2:
            raise KeyboardInterrupt  # Ctrl-C during the second run
        return judge(run, *variants)

    monkeypatch.setattr(top_site, "judge_top_sites", judge_then_stop)
    out = tmp_path / "study"
    argv = ["sites", "scenarios/hazardous.yaml", "-n", "2", *SMALL, "--no-perfect-perception"]
    assert main(argv + ["--out", str(out)]) == 130
    saved = json.loads((out / "sites.json").read_text())
    assert saved["complete"] is False and [r["run"] for r in saved["runs"]] == ["run 0"]
    assert saved["totals"][0]["n"] == 1 and saved["how"]["runs"] == 2
    assert [p.name for p in out.iterdir()] == ["sites.json"]  # no temporary file left

    # The same command again goes on: run 0 kept as judged, run 1 judged now.
    calls.clear()

    def judge_and_count(run, *variants):
        calls.append(run.label)
        return judge(run, *variants)

    monkeypatch.setattr(top_site, "judge_top_sites", judge_and_count)
    capsys.readouterr()
    assert main(argv + ["--out", str(out)]) == 0
    assert calls == ["run 1"] and "run 0: top site" in capsys.readouterr().out
    resumed = json.loads((out / "sites.json").read_text())
    assert resumed["complete"]
    assert [r["run"] for r in resumed["runs"]] == ["run 0", "run 1"]
    assert resumed["runs"][0] == saved["runs"][0]
    # A row is kept only whole: with every key the judge gives (else it is judged again).
    assert set(saved["runs"][0]["hda"]) == top_site._ROW_KEYS
    assert resumed["totals"][0]["n"] == 2
    assert resumed["totals"][0]["truly_safe"] == sum(
        r["hda"]["truly_safe"] for r in resumed["runs"]
    )


def test_lander_sites_refuses_a_folder_of_another_study_in_one_line(tmp_path, capsys):
    out = tmp_path / "study"
    out.mkdir()
    base = ["sites", "scenarios/hazardous.yaml", "-n", "2", *SMALL, "--no-perfect-perception"]
    spec = load_scenario("scenarios/hazardous.yaml", SMALL[1::2])
    how = {"scenario": "scenarios/hazardous.yaml", "scenario_sha256": spec.sha256(),
           "overrides": SMALL[1::2], "runs": 2, "seed": 0, "nominal": False}  # fmt: skip
    earlier = {"runs": [], "how": how, "variants": {"hda": {}}, "complete": False}
    for extra, text, words in [
        (["--seed", "1"], None, ["how.seed", "0", "1"]),
        (["--variant", "w:vfde_m=12"], None, ["variants", "hda"]),
        (["-n", "1"], None, ["how.runs", "2 runs"]),
        ([], {**earlier, "how": {**how, "scenario_sha256": "0" * 64}}, ["scenario_sha256"]),
        ([], "{not json", ["not a sites.json"]),
    ]:
        text = text if isinstance(text, str) else json.dumps(text or earlier)
        (out / "sites.json").write_text(text)
        assert main([*base, *extra, "--out", str(out)]) == 2, extra  # a later -n wins
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "sites.json" in err, err
        assert all(w in err for w in words), (words, err)
        assert (out / "sites.json").read_text() == text  # left as it was


def test_lander_sites_refuses_a_bad_variant_in_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "study"
    for variant, words in [
        ("x:no_such_key=1", ["--variant", "x", "no_such_key"]),
        ("x:latency_s=1.0", ["--variant", "x", "changes nothing"]),
        ("hda:vfde_m=12", ["--variant", "hda", "twice"]),
        ("run:vfde_m=12", ["--variant", "run", "column"]),
        ("x", ["--variant", "NAME:KEY=VALUE"]),
        ("y:vfde_m=12", ["scenarios/hazardous.yaml", "dispersions.sun_elevation_deg", "90"]),
    ]:
        argv = ["sites", "scenarios/hazardous.yaml", "--variant", variant, "--out", str(out)]
        if variant.startswith("y:"):  # a dispersion range whose end no run could fly
            argv += ["--set", "dispersions.sun_elevation_deg=[10, 95]"]
        with pytest.raises(SystemExit) if variant == "x" else contextlib.nullcontext():
            assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and all(w in err for w in words), err
        assert not out.exists()


def test_a_variant_keeps_a_yaml_list_whole():
    from sim.cli.sites import variant_arg

    name, sets = variant_arg("one:second_looks=[shadow_verified,least_bad],vfde_m=12")
    assert name == "one"
    assert sets == ["hda.second_looks=[shadow_verified,least_bad]", "hda.vfde_m=12"]


def test_the_sign_test_matches_scipys_binomial_test():
    for better, worse in [(0, 0), (3, 0), (5, 2), (1, 9), (12, 12), (30, 4)]:
        n = better + worse
        want = 1.0 if n == 0 else binomtest(better, n, 0.5).pvalue
        assert paired_p_value(better, worse) == pytest.approx(want, rel=1e-12, abs=1e-15)


def test_totals_count_the_runs_where_only_one_variant_is_right():
    heights = iter([0.1, 0.2, 0.5, 0.3, 0.4, 0.25, 0.35, 0.15, 0.2, 0.3])

    def row(a, b, a_safe_rank=None):
        site = [0.0, 0.0]
        ta, tb = ({"hazard_height_m": next(heights)} for _ in "ab")
        return {
            "a": {
                "truly_safe": a,
                "site_m": site,
                "second_look": None,
                "truth": ta,
                "first_safe_rank": 1 if a else a_safe_rank,
            },
            "b": {
                "truly_safe": b,
                "site_m": None if not b else site,
                "second_look": "least_bad",
                "truth": tb if b else None,
                "first_safe_rank": 1 if b else None,
            },
        }

    rows = [row(True, True), row(True, False), row(0, 1, 3), row(False, True), row(1, 1)]
    a, b = study_totals(rows, ["a", "b"])
    # a's heights 0.1, 0.5, 0.4, 0.35, 0.2; b's where it has a site: 0.2, 0.25, 0.15, 0.3
    assert a["hazard_height_p50_m"] == pytest.approx(0.35)
    assert a["hazard_height_p90_m"] == pytest.approx(0.46)  # 0.4 + 0.6 * (0.5 - 0.4)
    assert b["hazard_height_p50_m"] == pytest.approx(0.225)
    none = study_totals(
        [
            {
                "c": {
                    "truly_safe": False,
                    "site_m": None,
                    "second_look": None,
                    "truth": None,
                    "first_safe_rank": None,
                }
            }
        ],
        ["c"],
    )[0]
    assert math.isnan(none["hazard_height_p50_m"]) and "nan" in totals_table([none])
    assert (a["truly_safe"], b["truly_safe"]) == (3, 4)
    assert (b["better"], b["worse"]) == (2, 1) and (a["better"], a["worse"]) == (0, 0)
    assert b["no_site"] == 1 and b["second_look"] == 5 and a["second_look"] == 0
    # A safe site ranked below an unsafe one counts as ranked, not as the top site.
    assert (a["safe_ranked"], b["safe_ranked"]) == (4, 4)
    assert b["p_value"] == pytest.approx(binomtest(2, 3, 0.5).pvalue)
    assert a["low"] < 3 / 5 < a["high"]


def test_lander_sites_nominal_counts_what_the_slow_tests_count(tmp_path, capsys):
    from sim.top_site import count_truly_safe

    out = tmp_path / "study"
    argv = ["sites", "scenarios/hazardous.yaml", "--nominal", "-n", "1", "--seed", "4", *SMALL]
    assert main(argv + ["--no-perfect-perception", "--out", str(out)]) == 0
    (row,) = json.loads((out / "sites.json").read_text())["runs"]
    assert row["run"] == "seed 4" and row["terrain_seed"] is None
    assert set(row) == {"run", "terrain_seed", "hda"}
    counted = count_truly_safe("scenarios/hazardous.yaml", [4], ("hda", {}), overrides=SMALL[1::2])
    assert counted["hda"] == int(row["hda"]["truly_safe"])
    assert "seed 4: top site hda" in capsys.readouterr().out
