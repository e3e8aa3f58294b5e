"""Rerun recording of a run (DESIGN.md section 6 entity paths), and replay.

One recording per run, application id ``lander``, timelines ``sim_time`` (duration)
and ``step`` (sequence). The file is written under a temporary name and renamed when
complete, so a killed run never leaves a half file under the final name.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from hda import labels as L
from sim.render import LABEL_COLORS

APP_ID = "lander"
# Entity paths: a contract with viewers and tests (DESIGN.md section 6).
TERRAIN, ROCKS, LANDER = "world/terrain", "world/rocks", "world/lander"
CAMERA = "world/lander/camera"
TRAJ_ACTUAL, TRAJ_PLAN = "world/trajectory/actual", "world/trajectory/plan"
SITES, SFM_POINTS = "world/sites", "world/sfm/points"
HDA_MASK, HDA_QUADTREE, HDA_DETECTIONS = "hda/mask", "hda/quadtree", "hda/detections"
PLOTS = ("altitude", "speed", "fuel", "throttle", "tilt")
_TERRAIN_MESH_POSTING_M = 1.0  # decimated for the 3D view
_ROCK_LOG_MIN_D_M = 0.3
_ROCK_LOG_MAX = 5000
_TRACK_EVERY = 5  # state records per re-log of the flown trajectory


def blueprint() -> rrb.Blueprint:
    """3D view, camera view with overlays, and the plots."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="3D"),
            rrb.Vertical(
                rrb.Spatial2DView(origin=f"/{CAMERA}", name="camera"),
                rrb.Spatial2DView(origin="/hda", name="HDA"),
                rrb.TimeSeriesView(origin="/plots", name="plots"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class NullRecorder:
    """Records nothing (recording disabled)."""

    def log_static(self, *a, **k):
        """No-op."""

    def log_frame(self, *a, **k):
        """No-op."""

    def log_selection(self, *a, **k):
        """No-op."""

    def log_state(self, *a, **k):
        """No-op."""

    def close(self) -> Path | None:
        """No-op."""
        return None


class Recorder:
    """Writes one run's recording to ``path`` (atomically, at `close`).

    Args:
        path: final ``run.rrd`` path.
        recording_id: rerun recording id (deterministic: scenario and seed).
        record_hz: rate of state logging (sim time).
    """

    def __init__(self, path: Path, recording_id: str, record_hz: float = 10.0):
        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".partial")
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        self.rec.save(self.tmp, default_blueprint=blueprint())
        self.period_s = 1.0 / record_hz
        self._next_s = 0.0
        self._track: list[np.ndarray] = []
        self._last_plan = None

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
        ctx = rr.AnnotationContext([(k, L.NAMES[k], LABEL_COLORS[k]) for k in L.NAMES])
        rec.log(f"{CAMERA}/labels", ctx, static=True)
        rec.log(
            HDA_MASK,
            rr.AnnotationContext([(0, "free", (0, 0, 0)), (1, "hazard", (255, 0, 0))]),
            static=True,
        )
        rec.log(
            SITES,
            rr.Points3D([[0.0, 0.0, 0.0]], radii=0.5, colors=[(255, 255, 0)], labels=["ILS"]),
            static=True,
        )
        for name in PLOTS:
            rec.log(f"plots/{name}", rr.SeriesLines(names=name), static=True)

    def log_frame(self, t_s: float, frame, label: np.ndarray | None, pose) -> None:
        """A camera frame: RGB, depth, truth labels."""
        self._time(t_s)
        rec = self.rec
        rec.log(f"{CAMERA}/rgb", rr.Image(frame.rgb, color_model="RGB").compress(jpeg_quality=85))
        if frame.depth_m.size:
            rec.log(f"{CAMERA}/depth", rr.DepthImage(frame.depth_m, meter=1.0))
        if label is not None:
            rec.log(f"{CAMERA}/labels", rr.SegmentationImage(label))

    def log_selection(self, t_s: float, selection) -> None:
        """Selected and candidate sites, and the HDA's products when there are any."""
        self._time(t_s)
        rec = self.rec
        pts = [s["centre_m"] for s in selection.sites if "centre_m" in s]
        if pts:
            colors = [(0, 255, 0)] + [(0, 140, 255)] * (len(pts) - 1)
            labels = [f"#{s['rank']}" for s in selection.sites]
            rec.log(
                SITES,
                rr.Points3D(
                    pts, radii=[1.0] + [0.6] * (len(pts) - 1), colors=colors, labels=labels
                ),
            )
        r = selection.hda_result
        if r is None:
            return
        d = r.diagnostics
        if d.mask is not None:
            rec.log(HDA_MASK, rr.SegmentationImage(d.mask.astype(np.uint8)))
        if d.quadtree_cells:
            cells = np.array([c[:4] for c in d.quadtree_cells], float)
            free = np.array([bool(c[4]) for c in d.quadtree_cells])
            colors = np.where(free[:, None], [[0, 200, 0]], [[200, 0, 0]])
            rec.log(HDA_QUADTREE, rr.Boxes2D(mins=cells[:, :2], sizes=cells[:, 2:4], colors=colors))
        elif d.candidates:
            # Another site finder: its candidate regions take the quadtree's place.
            boxes = np.array([c.box_px for c in d.candidates], float)
            rec.log(
                HDA_QUADTREE,
                rr.Boxes2D(mins=boxes[:, :2], sizes=boxes[:, 2:4], colors=[(0, 200, 0)]),
            )
        if d.class_map is not None:
            boxes = component_boxes(d.class_map)
            if len(boxes):
                rec.log(
                    HDA_DETECTIONS,
                    rr.Boxes2D(
                        mins=boxes[:, :2], sizes=boxes[:, 2:4], class_ids=boxes[:, 4].astype(int)
                    ),
                )
        if len(d.points_W):
            rec.log(SFM_POINTS, rr.Points3D(d.points_W, radii=0.1, colors=[(0, 200, 255)]))

    def log_state(self, t_s: float, step: int, physics, cmd, controller) -> None:
        """Lander pose, trajectories and plots, at the recording rate."""
        if t_s + 1e-9 < self._next_s:
            return
        self._next_s = t_s + self.period_s
        self._time(t_s, step)
        rec = self.rec
        q = physics.q_WB
        r = physics.r_W
        rec.log(
            LANDER,
            rr.Transform3D(translation=r, quaternion=rr.Quaternion(xyzw=[q[1], q[2], q[3], q[0]])),
        )
        self._track.append(r)
        if len(self._track) % _TRACK_EVERY == 1:  # the whole strip: log it now and then
            rec.log(TRAJ_ACTUAL, rr.LineStrips3D([np.array(self._track)], colors=[(255, 200, 0)]))
        plan = getattr(controller, "plan", None)
        if plan is not None and plan is not self._last_plan and plan.ok:
            self._last_plan = plan
            rec.log(TRAJ_PLAN, rr.LineStrips3D([plan.r_W], colors=[(0, 200, 255)]))
        v = physics.v_W
        lander = physics.world.spec.lander
        terrain_z = float(physics.world.terrain.elevation(r[0], r[1]))
        rec.log("plots/altitude", rr.Scalars(float(r[2] - terrain_z - lander.com_height_m)))
        rec.log("plots/speed", rr.Scalars(float(np.linalg.norm(v))))
        rec.log("plots/fuel", rr.Scalars(float(physics.propellant_kg)))
        rec.log("plots/throttle", rr.Scalars(float(physics.thrust_N / lander.thrust_max_N)))
        rec.log("plots/tilt", rr.Scalars(float(physics.tilt_deg)))

    def close(self) -> Path:
        """Flush, close and move the file to its final name."""
        if self._track:
            rec = self.rec
            rec.log(TRAJ_ACTUAL, rr.LineStrips3D([np.array(self._track)], colors=[(255, 200, 0)]))
        self.rec.flush()
        self.rec.disconnect()
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Drop the partial file (the run failed before it could finish)."""
        try:
            self.rec.disconnect()
        finally:
            self.tmp.unlink(missing_ok=True)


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
            if s[4] >= 4:  # ignore specks
                out.append([s[0], s[1], s[2], s[3], cls])
    return np.array(out, float).reshape(-1, 5)


def replay(path: Path, web: bool = False, port: int = 9090) -> int:
    """Open a recording in the rerun viewer (``web``: serve the web viewer on localhost)."""
    from sim.errors import InputError

    if not path.is_file():
        raise InputError(str(path), "", "no such recording")
    if web:
        # Serve the web viewer on loopback only (a headless machine: open the printed
        # address from a browser through an SSH tunnel).
        cmd = [
            sys.executable, "-m", "rerun", "--serve-web", "--bind", "127.0.0.1",
            "--web-viewer-port", str(port), "--port", "0", str(path),
        ]  # fmt: skip
        print(f"serving {path} at http://127.0.0.1:{port} (Ctrl-C to stop)", flush=True)
    else:
        cmd = [sys.executable, "-m", "rerun", str(path)]
    return subprocess.call(cmd)


REQUIRED_ENTITIES = (
    TERRAIN,
    ROCKS,
    LANDER,
    CAMERA,
    f"{CAMERA}/rgb",
    f"{CAMERA}/depth",
    f"{CAMERA}/labels",
    TRAJ_ACTUAL,
    TRAJ_PLAN,
    SITES,
    *(f"plots/{p}" for p in PLOTS),
)
HDA_ENTITIES = (SFM_POINTS, HDA_MASK, HDA_QUADTREE, HDA_DETECTIONS)


def read_entities(path: Path) -> dict[str, dict]:
    """What a recording holds per entity path, read back with rerun's own reader.

    Returns ``{path: {"components": set, "timelines": set, "rows": int}}`` with paths
    without the leading slash.
    """
    from rerun.chunk import RrdReader

    out: dict[str, dict] = {}
    for chunk in RrdReader(str(path)).stream():
        e = out.setdefault(
            chunk.entity_path.lstrip("/"), {"components": set(), "timelines": set(), "rows": 0}
        )
        e["components"].update(chunk.to_record_batch().schema.names)
        e["timelines"].update(chunk.timeline_names)
        e["rows"] += chunk.num_rows
    return out


def check_recording(path: Path, hda: bool = False) -> list[str]:
    """Problems with a run's recording (empty when it has every contracted entity).

    Time-varying entities must hold data on the ``sim_time`` timeline.
    """
    ents = read_entities(path)
    problems = []
    static = {TERRAIN, ROCKS, CAMERA}
    for name in REQUIRED_ENTITIES + (HDA_ENTITIES if hda else ()):
        e = ents.get(name)
        if e is None or e["rows"] == 0:
            problems.append(f"{name}: missing")
        elif name not in static and "sim_time" not in e["timelines"]:
            problems.append(f"{name}: no data on sim_time")
    cam = ents.get(CAMERA, {"components": set()})
    if "Pinhole:resolution" not in cam["components"]:
        problems.append(f"{CAMERA}: no Pinhole")
    return problems


def pinhole_resolution(path: Path) -> tuple[int, int] | None:
    """(width, height) of the camera's Pinhole in a recording, or None."""
    from rerun.chunk import RrdReader

    for chunk in RrdReader(str(path)).stream().filter(content=f"/{CAMERA}"):
        rb = chunk.to_record_batch()
        if "Pinhole:resolution" in rb.schema.names:
            w, h = rb.column("Pinhole:resolution").to_pylist()[0][0]
            return int(w), int(h)
    return None
