"""Rerun recording of a run (DESIGN.md section 6 entity paths); replaying and reading
recordings back is `sim.harness.replay`.

One recording per run, application id ``lander``, timelines ``sim_time`` (duration)
and ``step`` (sequence). The file is written under a temporary name and renamed when
complete, so a killed run never leaves a half file under the final name.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from hda import labels as L
from sim.harness.render import LABEL_COLORS

APP_ID = "lander"
# Entity paths: a contract with viewers and tests (DESIGN.md section 6).
TERRAIN, ROCKS, LANDER = "world/terrain", "world/rocks", "world/lander"
CAMERA = "world/lander/camera"
TRAJ_ACTUAL, TRAJ_PLAN = "world/trajectory/actual", "world/trajectory/plan"
SITES, SFM_POINTS = "world/sites", "world/sfm/points"
ILS, LANDER_BODY, DEPTH_POINTS = "world/ils", "world/lander/body", "world/depth/points"
HDA_IMAGE, HDA_MASK, HDA_DETECTIONS = "hda/image", "hda/mask", "hda/detections"
HDA_QUADTREE, HDA_CANDIDATES, HDA_SITES = "hda/quadtree", "hda/candidates", "hda/sites"
# The plots: entity name -> (view title with its unit, series colour).
PLOTS = {
    "altitude": ("altitude above ground [m]", (31, 119, 180)),
    "speed": ("speed [m/s]", (255, 127, 14)),
    "fuel": ("propellant [kg]", (44, 160, 44)),
    "throttle": ("throttle [T / T_max]", (214, 39, 40)),
    "tilt": ("tilt from vertical [deg]", (148, 103, 189)),
}
_DEPTH_PER_M = 50  # depth stored as uint16 in 2 cm steps (to 1310 m; beyond: no data)
_DEPTH_CLOUD_STRIDE_PX = 4  # every 4th pixel of a frame goes into the 3D point cloud
_DETECTION_MIN_PX = 4  # smaller connected components are specks, not detections
# Ranked sites: the selected one (rank 1) green, the others yellow.
_SITE_COLORS = ((0, 255, 0), (255, 220, 0))
_TERRAIN_MESH_POSTING_M = 1.0  # decimated for the 3D view
_ROCK_LOG_MIN_D_M = 0.3
_ROCK_LOG_MAX = 5000
_TRACK_EVERY = 5  # state records per re-log of the flown trajectory


def blueprint() -> rrb.Blueprint:
    """3D view, camera view, HDA view and one plot per unit.

    The camera view shows the RGB frame; the truth labels and the depth are layers of it
    that start hidden (the eye icons in the blueprint panel turn them on). The 3D view
    draws the depth as the world-fixed point cloud of each shot, not the camera's depth
    image, which would ride along with the lander.
    """
    hidden = rrb.EntityBehavior(visible=False)
    plots = [
        rrb.TimeSeriesView(origin=f"/plots/{name}", name=title)
        for name, (title, _) in PLOTS.items()
    ]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial3DView(
                    origin="/world",
                    name="3D",
                    contents=["+ /world/**", f"- /{CAMERA}/depth", f"- /{CAMERA}/labels"],
                ),
                rrb.Vertical(
                    rrb.Spatial2DView(
                        origin=f"/{CAMERA}",
                        name="camera (RGB; labels and depth are hidden layers)",
                        overrides={f"/{CAMERA}/labels": hidden, f"/{CAMERA}/depth": hidden},
                    ),
                    rrb.Spatial2DView(
                        origin="/hda",
                        name="HDA: mask, candidates, ranked sites (detections: hidden layer)",
                        # Detections and quadtree cells are layers to turn on: over the
                        # mask they bury the candidates and the ranked sites.
                        overrides={f"/{HDA_QUADTREE}": hidden, f"/{HDA_DETECTIONS}": hidden},
                    ),
                ),
                column_shares=[3, 2],
            ),
            rrb.Horizontal(*plots),
            row_shares=[3, 1],
        ),
        collapse_panels=True,
    )


class Recorder:
    """Writes one run's recording to ``path`` (atomically, at `close`).

    Args:
        path: final ``run.rrd`` path.
        recording_id: rerun recording id (deterministic: scenario and seed).
        record_hz: rate of state logging (sim time).
    """

    def __init__(self, path: Path, recording_id: str, record_hz: float = 10.0):
        self.path = Path(path)
        # A name of its own per attempt: concurrent attempts at one run never share it.
        self.tmp = self.path.with_name(f"{self.path.name}.{uuid.uuid4().hex[:12]}.partial")
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        try:
            self.rec.save(self.tmp, default_blueprint=blueprint())
        except BaseException:  # e.g. SIGTERM while the file is being opened
            self.abort()
            raise
        self.period_s = 1.0 / record_hz
        self._next_s = 0.0
        self._steps = 0
        self._last_plan = None
        # The state at the recording rate, sent as columns at `close` (one message per
        # entity instead of one per sample: a tenth of the recording's time).
        self._states: dict[str, list] = {k: [] for k in ("t_s", "step", "r_W", "q_xyzw", *PLOTS)}
        self._track_rows: list[tuple] = []  # (t_s, step, points of the track so far)
        self._plan_rows: list[tuple] = []  # (t_s, step, the new plan's positions)
        self._flight = None  # (terrain, lander spec) of the flight, from its first state

    def _time(self, t_s: float, step: int | None = None) -> None:
        self.rec.set_time("sim_time", duration=float(t_s))
        if step is not None:
            self.rec.set_time("step", sequence=int(step))

    def log_static(self, built, camera_K: np.ndarray, R_BC: np.ndarray, r_BC_m: np.ndarray) -> None:
        """Terrain mesh, rocks, camera mount and pinhole, annotation classes."""
        rec = self.rec
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        verts, tris, colors = terrain_mesh(built.terrain)
        rec.log(
            TERRAIN,
            rr.Mesh3D(vertex_positions=verts, triangle_indices=tris, vertex_colors=colors),
            static=True,
        )
        t = built.terrain
        # The rocks that matter to a lander (D >= 0.3 m; the largest few thousand).
        big = np.flatnonzero(t.rock_d_m >= _ROCK_LOG_MIN_D_M)[:_ROCK_LOG_MAX]
        centres = np.column_stack([t.rock_xy_m[big], t.rock_z_base_m[big]])
        half = np.column_stack([t.rock_d_m[big] / 2, t.rock_d_m[big] / 2, t.rock_h_m[big]])
        rec.log(
            ROCKS,
            rr.Ellipsoids3D(
                centers=centres, half_sizes=half, colors=[(120, 110, 100)], fill_mode="solid"
            ),
            static=True,
        )
        w = built.spec.camera.width_px
        h = built.spec.camera.height_px
        rec.log(CAMERA, rr.Transform3D(translation=r_BC_m, mat3x3=R_BC), static=True)
        rec.log(
            CAMERA,
            rr.Pinhole(
                image_from_camera=camera_K,
                width=w,
                height=h,
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=20.0,
            ),
            static=True,
        )
        ctx = rr.AnnotationContext([(k, n, LABEL_COLORS[k]) for k, n in L.LABEL_NAMES.items()])
        rec.log(f"{CAMERA}/labels", ctx, static=True)
        rec.log(HDA_DETECTIONS, ctx, static=True)
        rec.log(
            HDA_MASK,
            rr.AnnotationContext(
                [(0, "free", (0, 0, 0, 0)), (1, "hazard (dilated)", (255, 0, 0, 255))]
            ),
            static=True,
        )
        rec.log(
            ILS,
            rr.Points3D(
                [[0.0, 0.0, 0.0]], radii=0.8, colors=[(255, 255, 255)], labels=["ILS"],
                show_labels=True,
            ),
            static=True,
        )  # fmt: skip
        log_lander_body(rec, built.world)
        for name, (title, color) in PLOTS.items():
            rec.log(
                f"plots/{name}", rr.SeriesLines(names=title, colors=[color], widths=2), static=True
            )

    def log_frame(self, t_s: float, frame, label: np.ndarray | None, pose) -> None:
        """A camera frame: RGB, depth, truth labels."""
        self._time(t_s)
        rec = self.rec
        rec.log(f"{CAMERA}/rgb", rr.Image(frame.rgb, color_model="RGB").compress(jpeg_quality=85))
        if frame.depth_m.size:
            depth = frame.depth_m * _DEPTH_PER_M
            depth_u16 = np.where(depth < 65535, np.rint(depth), 0).astype(np.uint16)
            rec.log(f"{CAMERA}/depth", rr.DepthImage(depth_u16, meter=float(_DEPTH_PER_M)))
            pts, colors = depth_cloud_W(frame, _DEPTH_CLOUD_STRIDE_PX)
            rec.log(DEPTH_POINTS, rr.Points3D(pts, colors=colors, radii=0.15))
        if label is not None:
            rec.log(f"{CAMERA}/labels", rr.SegmentationImage(label, opacity=0.6))

    def log_selection(self, t_s: float, selection, offset_W=None) -> None:
        """Ranked sites (3D and in the reference image) and the HDA's products, if any.

        offset_W: (3,) navigation minus truth of what the selector placed (the frames'
            navigation error, `CameraSensor.nav_offset_W`; None or zeros for a selector
            that reads the truth): the 3D sites and SfM points are drawn that much back,
            where they lie on the recorded terrain (`sim.harness.judge.true_site_W`)."""
        self._time(t_s)
        rec = self.rec
        offset_W = np.zeros(3) if offset_W is None else np.asarray(offset_W, float)
        ranked = [s for s in selection.sites if "centre_m" in s]
        if ranked:
            rec.log(
                SITES,
                rr.Points3D(
                    np.array([s["centre_m"] for s in ranked], float) - offset_W,
                    radii=[1.2] + [0.6] * (len(ranked) - 1),
                    colors=[_SITE_COLORS[0]] + [_SITE_COLORS[1]] * (len(ranked) - 1),
                    labels=[_site_label(s) for s in ranked],
                    show_labels=True,
                ),
            )
        r = selection.hda_result
        if r is None:
            return
        d = r.diagnostics
        if selection.reference_image is not None:
            rec.log(
                HDA_IMAGE,
                rr.Image(selection.reference_image, color_model="RGB").compress(jpeg_quality=85),
            )
        if d.mask is not None:
            rec.log(HDA_MASK, rr.SegmentationImage(d.mask.astype(np.uint8), opacity=0.35))
        if d.quadtree_cells:
            cells = np.array([c[:4] for c in d.quadtree_cells], float)
            free = np.array([bool(c[4]) for c in d.quadtree_cells])
            colors = np.where(free[:, None], [[0, 200, 0]], [[200, 0, 0]])
            rec.log(HDA_QUADTREE, rr.Boxes2D(mins=cells[:, :2], sizes=cells[:, 2:4], colors=colors))
        if d.candidates:
            boxes = np.array([c.box_px for c in d.candidates], float)
            rec.log(
                HDA_CANDIDATES,
                rr.Boxes2D(
                    mins=boxes[:, :2], sizes=boxes[:, 2:4], colors=[(255, 255, 255)], radii=0.5
                ),
            )
        if r.sites:
            uv = np.array([s.centre_px for s in r.sites], float)
            rec.log(
                HDA_SITES,
                rr.Points2D(
                    uv,
                    radii=[9.0] + [6.0] * (len(uv) - 1),
                    colors=[_SITE_COLORS[0]] + [_SITE_COLORS[1]] * (len(uv) - 1),
                    labels=[f"#{s.rank} J={s.cost_J:.2f}" for s in r.sites],
                    show_labels=True,
                ),
            )
        if d.class_map is not None:
            boxes = component_boxes(d.class_map)
            if len(boxes):
                rec.log(
                    HDA_DETECTIONS,
                    rr.Boxes2D(
                        mins=boxes[:, :2],
                        sizes=boxes[:, 2:4],
                        class_ids=boxes[:, 4].astype(int),
                        show_labels=False,
                    ),
                )
        if len(d.points_W):
            points_W = np.asarray(d.points_W, float) - offset_W
            rec.log(SFM_POINTS, rr.Points3D(points_W, radii=0.1, colors=[(0, 200, 255)]))

    def log_state(self, t_s: float, physics, cmd, controller, nav_error_W=None) -> None:
        """Lander pose, trajectories and plots, at the recording rate (called once per
        control step: the calls are counted as the ``step`` timeline). Everything is
        buffered and sent as columns at `close`.

        nav_error_W: (3,) the step's navigation minus true position (`Navigation.error_W`):
            a new plan, made in the navigation world, is drawn that much back, so that it
            starts at the lander and ends where it lands."""
        step, self._steps = self._steps, self._steps + 1
        # Every new plan, at the step that made it (not only at the recording rate).
        plan = getattr(controller, "plan", None)
        if plan is not None and plan is not self._last_plan and plan.ok:
            self._last_plan = plan
            r_plan_W = np.asarray(plan.r_W, float)
            if nav_error_W is not None:
                r_plan_W = r_plan_W - np.asarray(nav_error_W, float)
            self._plan_rows.append((float(t_s), step, r_plan_W))
        if t_s + 1e-9 < self._next_s:
            return
        self._next_s = t_s + self.period_s
        self._flight = self._flight or (physics.world.terrain, physics.world.spec.lander)
        q = physics.q_WB
        r = np.array(physics.r_W, float)
        st = self._states
        st["t_s"].append(float(t_s))
        st["step"].append(step)
        st["r_W"].append(r)
        st["q_xyzw"].append([q[1], q[2], q[3], q[0]])
        st["speed"].append(float(np.linalg.norm(physics.v_W)))
        st["fuel"].append(float(physics.propellant_kg))
        st["throttle"].append(float(physics.thrust_N / self._flight[1].thrust_max_N))
        st["tilt"].append(float(physics.tilt_deg))
        n = len(st["r_W"])
        if n % _TRACK_EVERY == 1:  # the whole flown strip, now and then
            self._track_rows.append((float(t_s), step, n))

    def _send_states(self) -> None:
        """The buffered states, trajectory strips and plans as columns on both timelines
        (once, at close)."""
        st = self._states
        if not st["t_s"]:
            return
        r_W = np.array(st["r_W"])
        terrain, lander = self._flight
        # The altitude over the hfields, in one call for every sample (the same numbers
        # as one at a time: elementwise arithmetic).
        ground_m = terrain.elevation(r_W[:, 0], r_W[:, 1])
        st["altitude"] = list(r_W[:, 2] - ground_m - lander.com_height_m)
        times = _time_columns(st["t_s"], st["step"])
        self.rec.send_columns(
            LANDER,
            indexes=times,
            columns=rr.Transform3D.columns(translation=r_W, quaternion=np.array(st["q_xyzw"])),
        )
        for name in PLOTS:
            self.rec.send_columns(
                f"plots/{name}", indexes=times, columns=rr.Scalars.columns(scalars=st[name])
            )
        for entity, rows, color in (
            (TRAJ_ACTUAL, [(t, k, r_W[:n]) for t, k, n in self._track_rows], (255, 200, 0)),
            (TRAJ_PLAN, self._plan_rows, (0, 200, 255)),
        ):
            if rows:
                self.rec.send_columns(
                    entity,
                    indexes=_time_columns([t for t, _, _ in rows], [k for _, k, _ in rows]),
                    columns=rr.LineStrips3D.columns(
                        strips=[strip for _, _, strip in rows], colors=[color] * len(rows)
                    ),
                )

    def close(self) -> Path:
        """Flush, close and move the file to its final name."""
        st = self._states
        last = (st["t_s"][-1], st["step"][-1], len(st["r_W"])) if st["t_s"] else None
        if last is not None and self._track_rows[-1:] != [last]:
            self._track_rows.append(last)  # the whole strip at the last state's time
        self._send_states()
        self.rec.flush()
        self.rec.disconnect()
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Drop the partial file (the run failed, or was stopped by Ctrl-C or SIGTERM,
        before it could finish). Never raises for the recording's own state."""
        try:
            self.rec.disconnect()
        except Exception:  # noqa: BLE001 - the file goes whatever the stream's state
            pass
        finally:
            self.tmp.unlink(missing_ok=True)


def _time_columns(t_s: list, steps: list) -> list:
    """Both timelines as index columns."""
    return [
        rr.TimeColumn("sim_time", duration=np.array(t_s, float)),
        rr.TimeColumn("step", sequence=np.array(steps, np.int64)),
    ]


def _site_label(site: dict) -> str:
    j = site.get("J")
    return f"#{site['rank']}" if j is None else f"#{site['rank']} J={j:.2f}"


def depth_cloud_W(frame, stride_px: int) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) and RGB colours of every ``stride_px``-th pixel of a frame.

    The points are placed with the frame's true camera pose at the shot, so the cloud
    stays where it was taken while the lander flies on. Pixels without a hit are dropped.
    """
    depth = frame.depth_m[::stride_px, ::stride_px].astype(np.float64)
    ok = ((depth > 0) & (depth * _DEPTH_PER_M < 65535)).ravel()
    # Pixel (i, j) of the sub-sampled grid is pixel (s i, s j) of the frame: K maps to it.
    S = np.diag([1.0 / stride_px, 1.0 / stride_px, 1.0])
    p_W = frame.pose.back_project(S @ np.asarray(frame.K, float), depth).reshape(-1, 3)
    colors = frame.rgb[::stride_px, ::stride_px].reshape(-1, 3)
    return p_W[ok].astype(np.float32), colors[ok]


# MuJoCo geom types drawn in the 3D view.
_GEOM_SPHERE = mujoco.mjtGeom.mjGEOM_SPHERE
_GEOM_CAPSULE = mujoco.mjtGeom.mjGEOM_CAPSULE
_GEOM_CYLINDER = mujoco.mjtGeom.mjGEOM_CYLINDER


def log_lander_body(rec, world) -> None:
    """The lander's geoms (hull, nozzle, legs, pads) in its body frame, from the MuJoCo model.

    Logged under ``world/lander/body``, a child of the lander's transform, so the body
    flies with the lander.
    """
    m = world.model
    gids = list(world.lander_geoms)
    types = m.geom_type[gids]
    size, pos = m.geom_size[gids], m.geom_pos[gids]
    quat_wxyz = m.geom_quat[gids]
    quat_xyzw = quat_wxyz[:, [1, 2, 3, 0]]
    rgb = np.clip(m.geom_rgba[gids, :3] * 255, 0, 255).astype(np.uint8)
    cyl = types == _GEOM_CYLINDER
    if cyl.any():
        rec.log(
            f"{LANDER_BODY}/hull",
            rr.Cylinders3D(
                lengths=2 * size[cyl, 1], radii=size[cyl, 0], centers=pos[cyl],
                quaternions=quat_xyzw[cyl], colors=rgb[cyl], fill_mode="solid",
            ),
            static=True,
        )  # fmt: skip
    cap = types == _GEOM_CAPSULE
    if cap.any():
        # rerun's capsule runs from its translation along +z; MuJoCo's is centred on pos.
        axis = np.array([_z_axis(q) for q in quat_wxyz[cap]])
        rec.log(
            f"{LANDER_BODY}/legs",
            rr.Capsules3D(
                lengths=2 * size[cap, 1], radii=size[cap, 0],
                translations=pos[cap] - axis * size[cap, 1:2], quaternions=quat_xyzw[cap],
                colors=rgb[cap], fill_mode="solid",
            ),
            static=True,
        )  # fmt: skip
    sph = types == _GEOM_SPHERE
    if sph.any():
        r = size[sph, 0:1]
        rec.log(
            f"{LANDER_BODY}/pads",
            rr.Ellipsoids3D(
                centers=pos[sph], half_sizes=np.hstack([r, r, r]), colors=rgb[sph],
                fill_mode="solid",
            ),
            static=True,
        )  # fmt: skip


def _z_axis(q_wxyz: np.ndarray) -> np.ndarray:
    """The z axis of a frame rotated by the quaternion (w, x, y, z)."""
    w, x, y, z = q_wxyz
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def terrain_mesh(terrain) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A decimated triangle mesh of the fine terrain (vertices, triangles, grey colours)."""
    g = terrain.fine
    step = max(1, round(_TERRAIN_MESH_POSTING_M / g.posting_m))
    z = g.z_m[::step, ::step]
    ny, nx = z.shape
    xs = g.x0_m + np.arange(nx) * step * g.posting_m
    ys = g.y0_m + np.arange(ny) * step * g.posting_m
    X, Y = np.meshgrid(xs, ys)
    verts = np.column_stack([X.ravel(), Y.ravel(), z.ravel()]).astype(np.float32)
    idx = np.arange(ny * nx).reshape(ny, nx)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tris = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])]).astype(
        np.uint32
    )
    shade = np.clip(140 + 60 * (z - z.mean()) / (z.std() + 1e-9), 60, 230).astype(np.uint8).ravel()
    colors = np.column_stack([shade, shade, shade])
    return verts, tris, colors


def component_boxes(class_map: np.ndarray) -> np.ndarray:
    """Boxes (x, y, w, h, class) of the connected components of each hazard class."""
    import cv2

    out = []
    for cls in L.HAZARD_CLASSES:
        m = (class_map == cls).astype(np.uint8)
        if not m.any():
            continue
        n, _, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        for s in stats[1:]:
            if s[4] >= _DETECTION_MIN_PX:
                out.append([s[0], s[1], s[2], s[3], cls])
    return np.array(out, float).reshape(-1, 5)
