"""`lander bench render|guidance|hda|loop|mc`: the numbers that go into README.md.

Each benchmark prints what it measured and the target it is held against. Wall times
on a shared machine vary; run them on an otherwise idle machine.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from sim.scenario import load_scenario, updated

DEFAULT_SCENARIO = "scenarios/nominal.yaml"


def _spec(scenario: str | None, overrides=()):
    return load_scenario(scenario or DEFAULT_SCENARIO, list(overrides))


def _ok(value: float, target: float) -> str:
    return "ok" if value <= target else "OVER TARGET"


def bench_render(scenario: str | None = None, repeats: int | None = None) -> int:
    """World build time and frame times at 1024 x 768 and 2592 x 1944."""
    from sim.world import shadows
    from sim.world.build import build
    from sim.world.camera import Camera
    from sim.world.physics import Physics

    repeats = repeats or 5
    print(f"render bench: {scenario or DEFAULT_SCENARIO}, median of {repeats} frames")
    for w, h in ((1024, 768), (2592, 1944)):
        spec = _spec(scenario, [f"camera.width_px={w}", f"camera.height_px={h}"])
        t0 = time.perf_counter()
        built = build(spec)
        build_s = time.perf_counter() - t0
        physics = Physics(built.world)
        t0 = time.perf_counter()
        cam = Camera(built.world)
        cam.wait_ready()  # the heightfield upload runs on the camera's thread
        renderer_s = time.perf_counter() - t0
        times = {"rgb": [], "rgb+depth+seg": []}
        for _ in range(repeats):
            t0 = time.perf_counter()
            cam.render(physics.data, 0.0, truth=False)
            times["rgb"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            cam.render(physics.data, 0.0)
            times["rgb+depth+seg"].append(time.perf_counter() - t0)
        cam.close()
        target = 0.5 if w == 1024 else 1.5
        rgb = statistics.median(times["rgb"])
        full = statistics.median(times["rgb+depth+seg"])
        fine = built.terrain.fine.z_m.shape
        print(
            f"  {w}x{h}: world build {build_s:.2f} s (terrain {built.terrain_s:.2f} s, model "
            f"{built.world_s:.2f} s; target <= 10 s {_ok(build_s, 10)}), renderer {renderer_s:.2f} s; "
            f"fine hfield {fine[1]}x{fine[0]}, {len(built.world.rock_geom_to_rock)} rock geoms"
        )
        print(
            f"    frame RGB {rgb * 1000:.0f} ms (target <= {target} s {_ok(rgb, target)}), RGB+depth+seg {full * 1000:.0f} ms"
        )
    # Cast shadows (sim.world.shadows; part of the world build and of the truth labels) at the
    # scenario's sun and at a low oblique sun, the costly case (the march's length grows
    # as 1 / tan(elevation); a sun along the grid's axes is cheaper). Their accuracy:
    # lander shadows --validate.
    light = built.spec.lighting
    cost = []
    for elev, az in ((light.sun_elevation_deg, light.sun_azimuth_deg), (5.0, 37.0)):
        runs = []
        for _ in range(3):
            t0 = time.perf_counter()
            # The shadows module itself: Terrain.shadow_mask keeps its first answer.
            shadows.shadow_mask(built.terrain.surface_m, built.terrain.fine.posting_m, elev, az)
            runs.append(time.perf_counter() - t0)
        cost.append(statistics.median(runs))
    print(
        f"  cast shadows on the fine hfield {fine[1]}x{fine[0]}: {cost[0]:.2f} s at the "
        f"scenario's sun ({light.sun_elevation_deg:g} deg up, azimuth "
        f"{light.sun_azimuth_deg:g} deg), {cost[1]:.2f} s at 5 deg up, azimuth 37 deg"
    )
    return 0


def bench_guidance(scenario: str | None = None, repeats: int | None = None) -> int:
    """Cold and warm solve times and propellant against the convex reference."""
    from guidance.bench import bench_guidance as run
    from guidance.bench import format_report

    print(format_report(run(repeats=repeats or 5)))
    return 0


_PAPER_ORB_FEATURES = 4000


def bench_hda(scenario: str | None = None, repeats: int | None = None) -> int:
    """Per-stage HDA timings in the form of the paper's Table 1, on rendered frames."""
    from hda.bench import bench_hda as run
    from hda.bench import format_table
    from hda.config import HdaConfig
    from sim.harness.window import render_imaging_window

    n_runs = repeats or 100
    spec = _spec(scenario)
    frames, built, nav_offset_W = render_imaging_window(spec)
    print(f"HDA bench on {len(frames)} rendered frames of {spec.name} (imaging window)")
    _bench_hda_as_flown(spec, frames, built.terrain, n_runs, nav_offset_W)
    mask_quadtree_ms = None
    for finder in ("quadtree", "distance"):
        # The paper's scale of features (4000), and what the scenario flies.
        for n_features in sorted({_PAPER_ORB_FEATURES, spec.hda.sfm_features}):
            cfg = HdaConfig(detector="labels", site_finder=finder, n_orb_features=n_features)
            print(f"-- site finder {finder}, {n_features} ORB features")
            d = run(n_runs=n_runs, frames=frames, config=cfg)
            print(format_table(d))
            if finder == "quadtree" and mask_quadtree_ms is None:
                st = d["stages"]
                mask_quadtree_ms = 1e3 * (st["mask"]["mean_s"] + st["site_finding"]["mean_s"])
    from hda.bench import bench_quadtree_shifts

    rows, hazard = bench_quadtree_shifts(frames)
    print(f"-- quadtree alone on the reference frame's mask ({100 * hazard:.0f} % hazard)")
    for k, grids, mean_s, n in rows:
        print(f"   {grids:>2} grid(s) ({k} per axis): {1e3 * mean_s:6.1f} ms, {n} candidates")
    from hda.network import ModelError
    from hda.train.latency import bench_network

    try:
        net = bench_network(None, width=1024, height=768, threads=2, log=print)
    except ModelError as e:
        print(f"network bench skipped: {e}")
        return 0
    from hda.bench import format_paper_table1

    print("-- the paper's Table 1 beside ours (network: 1024 x 768, 2 threads, per frame)")
    print(
        format_paper_table1(net["network_detect_ms"], mask_quadtree_ms, net.get("int8_detect_ms"))
    )
    return 0


HDA_TARGET_S = 0.30  # the whole HDA on the imaging window, network included (issue 20)
LOOP_TARGET_S = 5.0  # one nominal.yaml run, wall (issue 20)


def _bench_hda_as_flown(spec, frames, terrain, n_runs: int, nav_offset_W) -> None:
    """The scenario's own pipeline (its detector, site finder, features), end to end, with
    the accuracy of what it measures against the terrain's truth: the median vertical
    distance of the triangulated points to the DEM, and each ranked site's slope against
    the slope of the truth's footprint under it (the judge's). Beside it the reference:
    the same pipeline with the earlier, checked tracking (sfm_matcher 'guided_checked').
    Points and sites are held against the truth where they lie: less the frames'
    navigation error ``nav_offset_W`` (`sim.harness.judge.true_site_W`)."""
    from dataclasses import replace

    from hda.bench import bench_hda as run
    from hda.bench import format_table
    from sim.selectors import HdaSelector

    cfg = HdaSelector.pipeline_config(spec)
    print(
        f"-- as {spec.name} flies it: detector {cfg.detector}, site finder {cfg.site_finder}, "
        f"{cfg.n_orb_features} ORB features, matcher {cfg.sfm_matcher} ({n_runs} runs)"
    )
    d = run(n_runs=n_runs, frames=frames, config=cfg)
    print(format_table(d))
    total_s = d["stages"]["total"]["mean_s"]
    print(
        f"   HDA end to end {1e3 * total_s:.0f} ms (target <= {1e3 * HDA_TARGET_S:.0f} ms "
        f"{_ok(total_s, HDA_TARGET_S)})"
    )
    ref = replace(cfg, sfm_matcher="guided_checked")
    d_ref = run(n_runs=max(3, n_runs // 10), frames=frames, config=ref)
    print(f"   accuracy against the truth, {cfg.sfm_matcher} and the reference {ref.sfm_matcher}:")
    for name, c, dd in ((cfg.sfm_matcher, cfg, d), (ref.sfm_matcher, ref, d_ref)):
        print(
            f"   {name:<15} SfM {1e3 * dd['stages']['sfm']['mean_s']:6.1f} ms; "
            + _accuracy(c, frames, terrain, nav_offset_W)
        )


def _accuracy(cfg, frames, terrain, nav_offset_W) -> str:
    """Points to the DEM and site slopes to the truth, of one pipeline run, as a line."""
    import numpy as np

    from hda.pipeline import HdaPipeline
    from sim.harness.judge import true_site_W

    result = HdaPipeline(cfg).run(frames)
    P = result.diagnostics.points_W
    text = "no points"
    if P is not None and len(P):
        P = P - nav_offset_W
        dz = np.abs(P[:, 2] - terrain.elevation(P[:, 0], P[:, 1]))
        text = (
            f"{len(P)} points, to the DEM median {np.median(dz):.3f} m, "
            f"p90 {np.percentile(dz, 90):.3f} m"
        )
    errors = []
    for s in result.sites[:3]:
        x, y = (float(v) for v in true_site_W(s.centre_W, nav_offset_W, True)[:2])
        truth = terrain.footprint(x, y, radius_m=cfg.vfde_m / 2)
        errors.append(f"({x:.0f}, {y:.0f}) {abs(s.slope_deg - truth.slope_deg):.2f}")
    sites = ", ".join(errors) if errors else f"none: {result.reason}"
    return f"{text}; top-3 sites' slope error [deg]: {sites}"


def bench_loop(scenario: str | None = None, repeats: int | None = None) -> int:
    """Wall time of one run split into its stages, recorded (as `lander run`) and not
    (as campaigns with ``--record none``: no truth labels, RGB frames only); physics
    real-time factor. With ``repeats`` > 1 each flies that many times, in turns, and the
    table is the run of median total (the machine's speed drifts between runs). Then
    ``lander run`` itself, as many times, each in a fresh process (the issue's figure:
    what a user waits, the interpreter's start-up and the imports included)."""
    from sim.harness.runner import run_one

    spec = _spec(scenario)
    n = max(1, repeats or 1)
    runs: dict[str, list] = {"recorded": [], "unrecorded": []}
    unrecorded = updated(spec, {"sim": {"record": False}}, "lander bench loop")
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(n):
            for name, run_spec, out in (
                ("recorded", spec, Path(tmp)),
                ("unrecorded", unrecorded, None),
            ):
                t0 = time.perf_counter()
                summary = run_one(run_spec, 0, out)
                runs[name].append((time.perf_counter() - t0, summary))
    median = {k: sorted(v, key=lambda r: r[0])[(len(v) - 1) // 2] for k, v in runs.items()}
    summary = median["recorded"][1]
    sim_s = summary["sim_time_s"]
    print(f"loop bench: {spec.name}, {sim_s:.1f} s of simulated flight, {n} run(s) each")
    print(f"  {'phase':<20} {'recorded':>9} {'unrecorded':>11}")
    keys = list(summary["wall_timings_s"])
    at = [k for k in keys if k.endswith("_at_s")]  # milestones: the critical path
    for k in [k for k in keys if k not in at] + at:
        if at and k == at[0]:
            print("  milestones (time since the run started):")
        row = [median[name][1]["wall_timings_s"].get(k, 0.0) for name in runs]
        print(f"  {k:<20} {row[0]:7.2f} s {row[1]:9.2f} s")
    walls = [median[name][0] for name in runs]
    print(
        f"  {'total' + (' (median)' if n > 1 else ''):<20} {walls[0]:7.2f} s {walls[1]:9.2f} s"
        f"   (target <= {LOOP_TARGET_S:g} s: "
        f"{_ok(walls[0], LOOP_TARGET_S)}, {_ok(walls[1], LOOP_TARGET_S)})"
    )
    if n > 1:
        for name in runs:
            totals = ", ".join(f"{w:.2f}" for w, _ in runs[name])
            print(f"  {name} totals in order: {totals} s")
    rtf = sim_s / max(summary["wall_timings_s"].get("physics_s", 1e-9), 1e-9)
    print(
        f"  physics alone: {rtf:.0f} x real time (target >= 100 x {'ok' if rtf >= 100 else 'UNDER TARGET'})"
    )
    outcomes = ["landed" if s["success"] else s["failure_modes"] for _, s in median.values()]
    print(f"  outcomes: {outcomes[0]}, {outcomes[1]}")
    walls, cpus = _command_times(scenario or DEFAULT_SCENARIO, n)
    med = statistics.median(walls)
    print(
        f"  `lander run` as a command (a fresh process: start-up, imports and writing "
        f"included; after one untimed run, the byte-code cache warm): median {med:.2f} s "
        f"(target <= 5 s: {'ok' if med <= 5.0 else 'OVER'}), in order "
        + ", ".join(f"{w:.2f}" for w in walls)
        + " s"
    )
    # The same work costs more CPU seconds when the machine runs slower (a shared host):
    # this says which hour a reading came from (README, Benchmarks).
    print(
        f"  its CPU time (user + system, both cores): median {statistics.median(cpus):.2f} s,"
        " in order " + ", ".join(f"{c:.2f}" for c in cpus) + " s"
    )
    return 0


def _command_times(scenario: str, n: int) -> tuple[list[float], list[float]]:
    """Wall and CPU times of ``lander run SCENARIO`` in n fresh processes (what a user
    waits, and what the processes ran on the cores).

    One untimed run first, so that Python's byte-code cache is warm as it is on a user's
    machine after the first command. The cache goes to a temporary folder
    (``PYTHONPYCACHEPREFIX``: nothing is written into the source tree) and is written even
    where ``PYTHONDONTWRITEBYTECODE`` is set (as in the project's sandbox, where every
    command would otherwise compile the testbed's modules again, 0.1 s or more)."""
    import os
    import resource
    import subprocess
    import sys

    def cpu_s() -> float:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)  # of the children waited for
        return r.ru_utime + r.ru_stime

    walls, cpus = [], []
    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env["PYTHONPYCACHEPREFIX"] = f"{tmp}/pycache"
        for i in range(n + 1):
            cmd = [sys.executable, "-m", "sim.cli", "run", scenario, "--out", f"{tmp}/{i}"]
            t0, c0 = time.perf_counter(), cpu_s()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env)
            if i:  # the first run warms the cache
                walls.append(time.perf_counter() - t0)
                cpus.append(cpu_s() - c0)
    return walls, cpus


def bench_mc(scenario: str | None = None, repeats: int | None = None) -> int:
    """Runs per minute with 1 and 2 local workers and a 2-worker Dask LocalCluster."""
    from sim.campaign.bench import bench_mc as run

    spec = _spec(scenario, ["camera.width_px=1024", "camera.height_px=768"])
    n = repeats or 4
    d = run(spec, n_runs=n)
    print(f"mc bench: {spec.name}, {n} runs per configuration")
    rates = {k: r["runs_per_min"] for k, r in d["configs"].items() if "skipped" not in r}
    for name, r in d["configs"].items():
        if "skipped" in r:
            print(f"  {name:<17} skipped: {r['skipped']}")
            continue
        ratios = [
            f"{r['runs_per_min'] / rates[b]:.2f} x {label}"
            for b, label in (("local-1", "local-1"), ("local-1-one-core", "one core"))
            if b in rates and b != name
        ]
        print(
            f"  {name:<17} {r['runs_per_min']:6.2f} runs/min  ({r['wall_s']:.0f} s; "
            f"{', '.join(ratios) or 'reference'})  -> 100 runs in {100 / r['runs_per_min']:.0f} min"
        )
    return 0


BENCHES = {
    "render": bench_render,
    "guidance": bench_guidance,
    "hda": bench_hda,
    "loop": bench_loop,
    "mc": bench_mc,
}  # `lander bench WHAT`: each takes the scenario (None: the default) and the repetitions


def run_bench(what: str, scenario: str | None = None, repeats: int | None = None) -> int:
    """Run the benchmark ``what`` (a key of `BENCHES`); its exit status."""
    return BENCHES[what](scenario, repeats)
