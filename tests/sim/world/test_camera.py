"""The camera model against the renderer, and the label image against the truth."""

import mujoco
import numpy as np
import pytest

from hda import labels as L
from sim.world.build import build
from sim.world.camera import Camera
from sim.world.labels import TruthLabeller
from sim.world.model import TERRAIN_GEOM_GROUP
from sim.world.physics import Physics
from tests.sim.conftest import small_spec

# A world that the default camera sees: nominal geometry, sparse hazards, 1024 x 768.
_SPEC = [
    "terrain.fine_extent_m=200",
    "terrain.rms_slope_deg=3",
    "terrain.rocks.abundance_k=0.03",
    "terrain.craters.density_scale=1.0",
    "terrain.rocks.geom_min_diameter_m=0.8",
    "camera.width_px=1024",
    "camera.height_px=768",
]


@pytest.fixture(scope="module")
def scene():
    spec = small_spec(*_SPEC)
    built = build(spec)
    physics = Physics(built.world)
    cam = Camera(built.world)
    frame = cam.render(physics.data, 0.0)
    cam.close()
    lab = TruthLabeller(built.terrain, 30.0, 90.0, shadows=True)
    return built, frame, lab.label(frame, built.world.rock_geom_to_rock)


def test_terrain_grid_points_project_onto_their_rendered_pixels(scene):
    built, frame, _ = scene
    t = built.terrain
    xs, ys = np.meshgrid(np.arange(-60, 61, 10.0), np.arange(-60, 61, 10.0))
    p_W = np.column_stack([xs.ravel(), ys.ravel(), t.top_elevation(xs.ravel(), ys.ravel())])
    uv, z_c = frame.pose.project(frame.K, p_W)
    h, w = frame.depth_m.shape
    inside = (uv[:, 0] > 2) & (uv[:, 0] < w - 3) & (uv[:, 1] > 2) & (uv[:, 1] < h - 3)
    assert inside.sum() > 50
    uv, z_c = uv[inside], z_c[inside]
    # Depth along the image's v axis changes by dz_dv per pixel; a projection error of
    # e pixels shows as a depth error of about e * dz_dv. Require e <= 1 px.
    cols, rows = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    rendered = frame.depth_m[rows, cols]
    dz_dv = np.abs(frame.depth_m[rows + 1, cols] - frame.depth_m[rows - 1, cols]) / 2
    px_err = np.abs(rendered - z_c) / np.maximum(dz_dv, 1e-6)
    assert np.median(px_err) <= 1.0
    assert np.percentile(px_err, 90) <= 1.5


def test_rendered_depth_back_projects_onto_the_dem(scene):
    built, frame, _ = scene
    p_W = frame.pose.back_project(frame.K, frame.depth_m)[::4, ::4].reshape(-1, 3)
    fine = built.terrain.fine
    inside = fine.contains(p_W[:, 0], p_W[:, 1])
    p_W = p_W[inside]
    err = np.abs(p_W[:, 2] - built.terrain.top_elevation(p_W[:, 0], p_W[:, 1]))
    rng = np.linalg.norm(p_W - frame.pose.r_W, axis=1)
    assert np.median(err / rng) <= 0.01
    assert np.median(err) < 0.3


def test_camera_is_canted_45_deg_and_looks_at_the_ils(scene):
    built, frame, _ = scene
    axis_W = frame.pose.R_WC[:, 2]
    nadir_angle = np.degrees(np.arccos(-axis_W[2]))
    assert nadir_angle == pytest.approx(45.0, abs=0.5)
    uv, _ = frame.pose.project(frame.K, np.zeros((1, 3)))
    assert abs(uv[0, 0] - 511.5) < 25 and abs(uv[0, 1] - 383.5) < 25


def test_rock_label_pixels_cover_the_projected_rock(scene):
    built, frame, label = scene
    t = built.terrain
    hits, total = 0, 0
    for i in built.world.rock_geom_to_rock.values():
        rk = t.rocks[i]
        # Points on the rock's upper cap, half its radius out.
        a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        r = rk.diameter_m / 6
        cap = np.column_stack(
            [
                rk.x_m + r * np.cos(a),
                rk.y_m + r * np.sin(a),
                np.full(12, rk.z_base_m + 0.85 * rk.height_m),
            ]
        )
        uv, z_c = frame.pose.project(frame.K, cap)
        diameter_px = rk.diameter_m * frame.K[0, 0] / z_c.mean()
        if rk.height_m < 0.3 or diameter_px < 4.0:  # too small to resolve at this resolution
            continue
        uv = np.rint(uv).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < 1024) & (uv[:, 1] >= 0) & (uv[:, 1] < 768)
        uv, z_c = uv[ok], z_c[ok]
        visible = np.abs(frame.depth_m[uv[:, 1], uv[:, 0]] - z_c) < 0.5  # not hidden
        total += visible.sum()
        hits += (label[uv[visible, 1], uv[visible, 0]] == L.ROCK).sum()
    assert total > 30
    assert hits / total >= 0.95


def test_crater_label_pixels_back_project_inside_craters(scene):
    built, frame, label = scene
    rows, cols = np.nonzero(label == L.CRATER)
    assert rows.size > 100
    p_W = frame.pose.back_project(frame.K, frame.depth_m)[rows, cols]
    inside = built.terrain.crater_at(p_W[:, 0], p_W[:, 1]) >= 0
    assert inside.mean() >= 0.98


def test_same_seed_gives_identical_terrain_and_image_different_seed_differs():
    def render(seed):
        spec = small_spec(
            "terrain.rocks.abundance_k=0.05", "terrain.craters.density_scale=1", f"seed={seed}"
        )
        built = build(spec)
        cam = Camera(built.world)
        img = cam.render(Physics(built.world).data, 0.0, truth=False).rgb
        cam.close()
        return built.terrain, img

    t1, a = render(3)
    t2, b = render(3)
    t3, c = render(4)
    assert np.array_equal(t1.fine.z_m, t2.fine.z_m) and np.array_equal(t1.rock_xy_m, t2.rock_xy_m)
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(t1.fine.z_m, t3.fine.z_m)
    assert a.tobytes() != c.tobytes()


def _renderer_passes(built, data):
    """RGB, depth and geom ids from mujoco.Renderer's own three passes (the reference),
    the terrain's ids set to -1, and how many pixels of the segmentation of the scene
    without its terrain the terrain hides."""
    cam = built.world.spec.camera
    r = mujoco.Renderer(built.world.model, cam.height_px, cam.width_px)
    no_terrain = mujoco.MjvOption()
    no_terrain.geomgroup[TERRAIN_GEOM_GROUP] = 0
    try:
        r.update_scene(data, camera=built.world.camera_id)
        rgb = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(data, camera=built.world.camera_id)
        depth = r.render().copy()
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        r.update_scene(data, camera=built.world.camera_id)
        s = r.render().copy()
        r.update_scene(data, camera=built.world.camera_id, scene_option=no_terrain)
        s_geoms = r.render().copy()
    finally:
        r.close()

    def ids(s):
        return np.where(s[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), s[..., 0], -1)

    terrain = np.isin(ids(s), [built.world.model.geom(n).id for n in ("coarse", "fine")])
    hidden = int((terrain & (ids(s_geoms) >= 0)).sum())
    return rgb, depth, np.where(terrain, -1, ids(s)), hidden


def test_camera_thread_gives_mujoco_renderers_pixels_from_its_two_passes():
    """The render thread's context made with 2 x 2 heightfields and 1 x 1 textures, the
    real ones uploaded after (by build(camera=True) after painting, or at once on a
    painted world), depth read from the RGB pass and geom ids from a segmentation pass
    without the terrain, kept where the terrain hides nothing: bit for bit what
    mujoco.Renderer gives with three passes on a plain build, rocks hidden behind the
    terrain included."""
    spec = small_spec(
        *_SPEC[:2], "terrain.rocks.abundance_k=0.1", *_SPEC[3:5],
        "camera.width_px=640", "camera.height_px=480",
    )  # fmt: skip
    ref_built = build(spec)
    rgb, depth, seg, hidden = _renderer_passes(ref_built, Physics(ref_built.world).data)
    built = build(spec, camera=True)
    painted = Camera(ref_built.world)
    try:
        frames = [
            built.camera.render(Physics(built.world).data, 0.0),
            painted.render(Physics(ref_built.world).data, 0.0),
        ]
    finally:
        built.camera.close()
        painted.close()
    # A textured scene with rocks, some behind the terrain (the depth test matters).
    assert rgb.std() > 5 and (seg >= 0).sum() > 1000 and hidden > 100
    for frame in frames:
        np.testing.assert_array_equal(frame.rgb, rgb)
        np.testing.assert_array_equal(frame.depth_m, depth)
        np.testing.assert_array_equal(frame.seg_geom, seg)


def test_camera_shoots_while_the_caller_steps_on_and_holds_truth_until_released():
    """A shot keeps the state it was taken at; held truth passes wait for release; an
    error on the render thread reaches whoever waits for its result."""
    spec = small_spec("camera.width_px=320", "camera.height_px=240")
    built = build(spec)
    physics = Physics(built.world)
    cam = Camera(built.world)
    try:
        still = cam.render(physics.data, 0.0)
        cam.hold_truth()
        shot = cam.shoot(physics.data, 0.0, truth=True, then=lambda f: f.depth_m.mean())
        for _ in range(200):  # the lander moves on; the shot must not see it
            physics.data.qvel[:3] = [5.0, 0.0, -30.0]
            mujoco.mj_step(built.world.model, physics.data)
        np.testing.assert_array_equal(shot.rgb(), still.rgb)
        assert not np.array_equal(cam.render(physics.data, 2.0, truth=False).rgb, still.rgb)
        assert not shot.done()  # the truth pass is held
        cam.release_truth()
        assert shot.result() == pytest.approx(float(still.depth_m.mean()))
        np.testing.assert_array_equal(shot.frame().seg_geom, still.seg_geom)
        failing = cam.shoot(physics.data, 2.0, truth=False, then=lambda f: 1 / 0)
        with pytest.raises(ZeroDivisionError):
            failing.result()
        cam.hold_truth()
        cam.shoot(physics.data, 2.0, truth=True)  # still held at close: close runs it
    finally:
        cam.close()


def test_a_closed_camera_refuses_shots_and_closes_once():
    built = build(small_spec("camera.width_px=320", "camera.height_px=240"))
    cam = Camera(built.world)
    cam.close()
    cam.close()  # a second close returns at once (its thread is gone)
    with pytest.raises(RuntimeError, match="closed"):
        cam.shoot(Physics(built.world).data, 0.0)
