"""The closed loop end to end: landings judged by physics and truth, recordings, faults."""

import json

import numpy as np
import pytest

from sim.cli import main
from sim.harness import runner
from sim.harness.replay import check_recording, pinhole_resolution
from tests.loop.conftest import SMALL_CAMERA, fly, strip_wall_clock


def test_benign_blind_landing_succeeds(benign_recorded):
    s, _ = benign_recorded
    assert s["success"], s["failure_modes"]
    td = s["touchdown"]
    assert td["tilt_deg"] < 5.0
    assert td["vertical_speed_mps"] <= 1.5
    assert s["site"]["miss_distance_m"] <= 2.0
    assert td["pads_touching"] and not td["other_parts_touched"]


def test_the_run_times_its_critical_path_in_order(benign_recorded):
    """`lander bench loop`'s milestones: the world built, then the heightfields uploaded,
    the frames in the selector's hands, the selection made, the flight over."""
    s, _ = benign_recorded
    w = s["wall_timings_s"]
    names = ["world", "heightfields", "frames", "selection", "flight"]
    at = [w[f"{n}_at_s"] for n in names]
    assert at == sorted(at) and 0 < at[0] and at[-1] <= s["wall_s"]


def test_recording_holds_the_contracted_entities(benign_recorded):
    s, out = benign_recorded
    rrd = out / "run.rrd"
    assert rrd.is_file() and not list(out.glob("*.partial"))
    assert check_recording(rrd) == []
    assert pinhole_resolution(rrd) == (320, 240)
    assert json.loads((out / "summary.json").read_text())["success"] == s["success"]


def _points(rrd, entity: str) -> list:
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(str(rrd)).stream().filter(content=entity):
        rb = chunk.to_record_batch()
        for name in rb.schema.names:
            if name.endswith(":positions") or name.endswith(":vertex_positions"):
                out += [np.array(v, float) for v in rb.column(name).to_pylist() if v]
    return out


def _columns(rrd, entity: str, component: str) -> tuple[np.ndarray, list]:
    """(sim_time [s], values) of an entity's non-static rows, in time order."""
    from rerun.chunk import RrdReader

    t, v = [], []
    for chunk in RrdReader(str(rrd)).stream().filter(content=entity, is_static=False):
        rb = chunk.to_record_batch()
        t += [x.total_seconds() for x in rb.column("sim_time").to_pylist()]
        v += rb.column(component).to_pylist()
    order = np.argsort(t, kind="stable")
    return np.array(t)[order], [v[i] for i in order]


def test_recorded_state_is_the_flight_at_the_recording_rate(benign_recorded):
    """The lander's pose and the plots (sent as columns when the recording closes) cover
    the flight at 10 Hz and end where the summary says it ended."""
    s, out = benign_recorded
    rrd = out / "run.rrd"
    t, xyz = _columns(rrd, "/world/lander", "Transform3D:translation")
    assert len(t) == pytest.approx(s["sim_time_s"] * 10, abs=2)
    assert np.all(np.diff(t) > 0) and t[0] < 0.1 and t[-1] <= s["sim_time_s"]
    start, end = np.array(xyz[0]).ravel(), np.array(xyz[-1]).ravel()
    assert start[0] == pytest.approx(-400.0, abs=1.0) and start[2] > 350.0
    # The last sample is at most one period (0.1 s) before the end of the settled run.
    assert np.linalg.norm(end - s["touchdown"]["final_position_m"]) < 0.5
    tf, fuel = _columns(rrd, "/plots/fuel", "Scalars:scalars")
    assert np.array_equal(tf, t)
    fuel = np.array(fuel, float).ravel()
    assert np.all(np.diff(fuel) <= 0) and fuel[-1] == pytest.approx(
        s["guidance"]["fuel_left_kg"], abs=0.5
    )
    _, alt = _columns(rrd, "/plots/altitude", "Scalars:scalars")
    assert float(np.ravel(alt[0])[0]) > 350.0 and abs(float(np.ravel(alt[-1])[0])) < 0.5


def test_recorded_trajectories_grow_with_the_flight_and_show_each_new_plan(benign_recorded):
    """The flown strip (sent as columns at close, every 5th state) is at each time the
    track so far, ending with the whole of it; each plan strip starts where the lander
    was when it was made and ends on the ground at the target."""
    s, out = benign_recorded
    rrd = out / "run.rrd"
    t, xyz = _columns(rrd, "/world/lander", "Transform3D:translation")
    track = np.array([np.ravel(v) for v in xyz])
    ts, strips = _columns(rrd, "/world/trajectory/actual", "LineStrips3D:strips")
    assert len(strips) == pytest.approx(len(t) / 5, abs=2) and ts[-1] == t[-1]
    for when, rows in zip(ts, strips, strict=True):
        strip = np.array(rows[0])
        n = int(np.searchsorted(t, when, side="right"))
        np.testing.assert_allclose(strip, track[:n], atol=1e-4)  # float32 in the file
    tp, plans = _columns(rrd, "/world/trajectory/plan", "LineStrips3D:strips")
    assert len(plans) >= 5 and np.all(np.diff(tp) > 0)
    for when, rows in zip(tp, plans, strict=True):
        plan = np.array(rows[0])
        # Made one control step (0.02 s) before its row, at the lander (10 Hz track).
        was = [np.interp(when - 0.02, t, track[:, axis]) for axis in range(3)]
        assert np.linalg.norm(plan[0] - was) < 0.1
        assert np.linalg.norm(plan[-1][:2] - np.array(s["site"]["selected_m"])[:2]) < 1e-3


def test_recorded_depth_cloud_lies_on_the_terrain_where_it_was_taken(benign_recorded):
    """Each shot's depth cloud is fixed in W (not riding on the lander): on the terrain mesh."""
    _, out = benign_recorded
    rrd = out / "run.rrd"
    clouds = _points(rrd, "/world/depth/points")
    mesh = _points(rrd, "/world/terrain")[0]  # the static terrain mesh, 1 m posting
    assert len(clouds) >= 2
    # The terrain's heights on its regular grid, looked up at each cloud point.
    xs, ys = np.unique(mesh[:, 0]), np.unique(mesh[:, 1])
    z = mesh[:, 2].reshape(len(ys), len(xs))
    for cloud in clouds:
        inside = (cloud[:, 0] > xs[0]) & (cloud[:, 0] < xs[-1])
        inside &= (cloud[:, 1] > ys[0]) & (cloud[:, 1] < ys[-1])
        p = cloud[inside]
        assert len(p) > 0.5 * len(cloud)  # the camera looks at the fine terrain
        j = np.clip(np.searchsorted(xs, p[:, 0]), 1, len(xs) - 1)
        i = np.clip(np.searchsorted(ys, p[:, 1]), 1, len(ys) - 1)
        dz = p[:, 2] - 0.25 * (z[i, j] + z[i - 1, j] + z[i, j - 1] + z[i - 1, j - 1])
        assert np.median(np.abs(dz)) < 0.3, np.median(np.abs(dz))


def test_same_seed_same_summary_different_seed_differs(benign_recorded):
    recorded, _ = benign_recorded
    a = fly("scenarios/benign.yaml", *SMALL_CAMERA)
    b = fly("scenarios/benign.yaml", *SMALL_CAMERA)
    assert json.dumps(strip_wall_clock(a)) == json.dumps(strip_wall_clock(b))
    # Recording renders frames but never changes the flight.
    assert a["touchdown"] == recorded["touchdown"]
    other = fly("scenarios/benign.yaml", *SMALL_CAMERA, "seed=2")
    assert other["touchdown"] != a["touchdown"]


def test_landing_on_a_big_rock_fails_from_contacts_and_truth():
    s = fly(
        "scenarios/benign.yaml",
        *SMALL_CAMERA,
        "terrain.placed_rocks=[{x_m: 0.0, y_m: 0.0, diameter_m: 1.5}]",
    )
    assert not s["success"]
    assert "hazard_under_footprint" in s["failure_modes"]
    assert s["touchdown"]["max_hazard_height_m"] > 0.3


def test_faults_run_to_the_end_and_are_recorded(tmp_path):
    s = fly(
        "scenarios/benign.yaml",
        *SMALL_CAMERA,
        "faults.thrust_scale=0.9",
        "faults.drop_frames=[1]",
        "faults.nav_bias_step={t_s: 20.0, delta_m: [1.0, 0.0, 0.0]}",
        out=tmp_path,
    )
    assert s["touchdown"] is not None and "sim_error" not in s["failure_modes"]
    assert s["faults"]["thrust_scale"] == 0.9 and s["faults"]["nav_bias_step_applied"]
    assert s["hda"]["frames"] == {"taken": 3, "delivered": 2}
    assert any(e["event"] == "frame_dropped" and e["frame"] == 1 for e in s["events"])
    # Navigation believed 1 m too far downrange: the lander lands about 1 m short.
    assert 0.5 < s["site"]["miss_distance_m"] < 1.5


def test_a_site_is_judged_where_it_lies_in_the_truth():
    # Under a navigation bias the HDA's site, placed from the frames' navigation poses,
    # lies off by the bias in the truth, and guidance, flying on the same navigation,
    # lands right on it; the oracle's site is placed in the truth, and the lander lands
    # off it by the bias.
    bias = [2.0, -1.5, 0.0]
    fault = f"navigation.position_bias_m={bias}"
    hda = fly("scenarios/benign.yaml", *SMALL_CAMERA, "hda.selector=perfect_perception", fault)
    site = hda["site"]
    np.testing.assert_allclose(site["true_m"], np.subtract(site["selected_m"], bias), atol=1e-6)
    final = np.array(hda["touchdown"]["position_m"][:2])
    assert np.hypot(*(final - site["true_m"][:2])) == pytest.approx(site["miss_distance_m"])
    assert site["miss_distance_m"] < 0.3
    assert np.hypot(*(final - site["selected_m"][:2])) > 2.0
    oracle = fly("scenarios/benign.yaml", *SMALL_CAMERA, "hda.selector=oracle", fault)
    assert oracle["site"]["true_m"] == oracle["site"]["selected_m"]
    assert oracle["site"]["miss_distance_m"] == pytest.approx(np.hypot(*bias[:2]), abs=0.3)


def test_the_recording_draws_the_hdas_products_where_they_lie_in_the_truth(tmp_path):
    # Under a navigation bias the HDA's site, its SfM points and guidance's plans are in
    # the navigation world; the recording draws them back in the truth, on the recorded
    # terrain: the site at the judge's true site, the points on the ground, each plan
    # starting at the lander and ending where it landed.
    bias = np.array([2.0, -1.5, 1.0])
    out = tmp_path / "run"
    s = fly(
        "scenarios/benign.yaml",
        *SMALL_CAMERA,
        "hda.selector=perfect_perception",
        f"navigation.position_bias_m={bias.tolist()}",
        out=out,
    )
    rrd = out / "run.rrd"
    site = s["site"]
    (sites,) = _points(rrd, "/world/sites")
    np.testing.assert_allclose(sites[0][:2], site["true_m"][:2], atol=1e-3)
    assert np.hypot(*(sites[0][:2] - np.array(site["selected_m"][:2]))) > 2.0
    mesh = _points(rrd, "/world/terrain")[0]
    xs, ys = np.unique(mesh[:, 0]), np.unique(mesh[:, 1])
    z = mesh[:, 2].reshape(len(ys), len(xs))
    (points,) = _points(rrd, "/world/sfm/points")
    j = np.clip(np.searchsorted(xs, points[:, 0]), 1, len(xs) - 1)
    i = np.clip(np.searchsorted(ys, points[:, 1]), 1, len(ys) - 1)
    dz = points[:, 2] - 0.25 * (z[i, j] + z[i - 1, j] + z[i, j - 1] + z[i - 1, j - 1])
    assert abs(np.median(dz)) < 0.25, np.median(dz)  # 1 m above the ground as placed
    t, xyz = _columns(rrd, "/world/lander", "Transform3D:translation")
    track = np.array([np.ravel(v) for v in xyz])
    tp, plans = _columns(rrd, "/world/trajectory/plan", "LineStrips3D:strips")
    assert len(plans) >= 5
    # Before the site is applied the plans aim at the ILS (the origin of the navigation
    # world), after it at the site; both are drawn where they lie in the truth.
    targets = [-bias[:2], np.array(site["true_m"][:2])]
    ends = []
    for when, rows in zip(tp, plans, strict=True):
        plan = np.array(rows[0])
        # Made one control step (0.02 s) before its row: where the lander was then.
        was = [np.interp(when - 0.02, t, track[:, axis]) for axis in range(3)]
        assert np.linalg.norm(plan[0] - was) < 0.1  # 10 Hz track, interpolated
        ends.append(min(range(2), key=lambda k: np.linalg.norm(plan[-1][:2] - targets[k])))
        assert np.linalg.norm(plan[-1][:2] - targets[ends[-1]]) < 1e-3
    assert ends == sorted(ends) and ends[0] == 0 and ends[-1] == 1


def test_selection_later_than_the_budget_keeps_the_ils():
    s = fly(
        "scenarios/benign.yaml",
        *SMALL_CAMERA,
        "hda.selector=oracle",
        "faults.hda_extra_latency_s=12",
    )
    assert s["hda"]["within_budget"] is False
    assert any(e["event"] == "selection_late" and e["kept"] == "ils" for e in s["events"])
    assert s["site"]["flown_to"] == "ils"


def test_internal_error_exits_1_with_a_sim_error_summary(tmp_path, monkeypatch, capsys):
    def boom(*a, **k):
        raise RuntimeError("injected")

    monkeypatch.setattr(runner, "fly", boom)
    out = tmp_path / "run"
    code = main(
        [
            "run",
            "scenarios/benign.yaml",
            "--out",
            str(out),
            *sum((["--set", o] for o in SMALL_CAMERA), []),
        ]
    )
    assert code == 1
    assert "internal error" in capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["failure_modes"] == ["sim_error"] and "injected" in s["traceback"]
    assert not list(out.glob("*.partial"))


def test_oracle_diverts_off_the_boulder_on_hazardous():
    s = fly("scenarios/hazardous.yaml", *SMALL_CAMERA, "hda.selector=oracle")
    assert s["site"]["truly_safe"] and s["site"]["distance_from_ils_m"] > 1.0
    assert s["success"], s["failure_modes"]


@pytest.mark.slow
def test_oracle_lands_safely_on_hazardous_for_9_of_10_seeds():
    ok = [
        fly("scenarios/hazardous.yaml", *SMALL_CAMERA, "hda.selector=oracle", f"seed={k}")[
            "success"
        ]
        for k in range(10)
    ]
    print(f"oracle on hazardous.yaml: {sum(ok)}/10 landed")
    assert sum(ok) >= 9


def test_truth_labels_are_made_only_where_something_reads_them(monkeypatch):
    """The network flies without truth labels (labelling costs about a third of
    rendering) and without the depth and segmentation pass they need; perfect
    perception and recordings get both."""
    from sim.world.camera import Camera
    from sim.world.labels import TruthLabeller

    calls, passes = [], []
    real, rgb, truth = TruthLabeller.label, Camera._render_rgb, Camera._render_truth
    monkeypatch.setattr(TruthLabeller, "label", lambda self, *a: calls.append(1) or real(self, *a))
    monkeypatch.setattr(
        Camera, "_render_rgb", lambda self, *a: passes.append("rgb") or rgb(self, *a)
    )
    monkeypatch.setattr(
        Camera, "_render_truth", lambda self, *a: passes.append("truth") or truth(self, *a)
    )
    net = fly("scenarios/benign.yaml", *SMALL_CAMERA, "hda.selector=hda", "hda.detector=network")
    assert not calls and net["hda"]["frames"]["delivered"] == 3
    assert passes == ["rgb"] * 3
    passes.clear()
    fly("scenarios/benign.yaml", *SMALL_CAMERA, "hda.selector=perfect_perception")
    # Every RGB pass runs before any truth pass: the HDA waits for the pixels only.
    assert len(calls) == 3 and passes == ["rgb"] * 3 + ["truth"] * 3
