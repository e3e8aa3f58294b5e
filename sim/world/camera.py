"""The descent camera: pose conversion, projection and off-screen rendering.

MuJoCo cameras look along their -z with y up; OpenCV (and rerun's RDF pinhole) look
along +z with y down. `R_WC_from_mujoco` is the one place that converts.

`Camera` renders on a thread of its own, which owns the GL context: MuJoCo's render
calls release the GIL, so a frame renders while the loop flies on (`Camera.shoot`),
and the heightfield upload, most of the renderer's creation, overlaps the run's set-up.
"""

from __future__ import annotations

import itertools
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass

import mujoco  # MUJOCO_GL is set before this, by importing the `sim` package
import numpy as np

from sim.world.model import TERRAIN_GEOM_GROUP, World

# MuJoCo camera axes -> OpenCV camera axes: x stays, y and z flip.
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


def R_WC_from_mujoco(cam_xmat: np.ndarray) -> np.ndarray:  # noqa: N802 - frame names
    """Camera-to-world rotation in OpenCV axes from MuJoCo's ``cam_xmat`` (row-major 9)."""
    return np.asarray(cam_xmat, float).reshape(3, 3) @ _MJ_TO_CV


@dataclass(frozen=True)
class CameraPose:
    """Camera pose in W: centre ``r_W`` and camera-to-world rotation ``R_WC`` (OpenCV)."""

    r_W: np.ndarray
    R_WC: np.ndarray

    def project(self, K: np.ndarray, p_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (u, v) and depth z_C of world points (N, 3)."""
        p_C = (np.atleast_2d(p_W) - self.r_W) @ self.R_WC
        uvw = p_C @ np.asarray(K).T
        return uvw[:, :2] / uvw[:, 2:3], p_C[:, 2]

    def back_project(self, K: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """World points (H, W, 3) of a planar z-depth image."""
        h, w = depth_m.shape
        K = np.asarray(K)
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        x = (u - K[0, 2]) / K[0, 0] * depth_m
        y = (v - K[1, 2]) / K[1, 1] * depth_m
        p_C = np.stack([x, y, depth_m.astype(np.float64)], axis=-1)
        return p_C @ self.R_WC.T + self.r_W


def camera_pose(world: World, data: mujoco.MjData) -> CameraPose:
    """The true camera pose of the current state (call after mj_forward / mj_step)."""
    cid = world.camera_id
    return CameraPose(r_W=data.cam_xpos[cid].copy(), R_WC=R_WC_from_mujoco(data.cam_xmat[cid]))


def intrinsics(world: World) -> np.ndarray:
    """OpenCV K of the scenario camera (3 x 3)."""
    return np.array(world.spec.camera.K(), dtype=np.float64)


@dataclass(frozen=True)
class RenderedFrame:
    """One camera frame with its truth."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32 planar z-depth; sky/no hit ~ zfar
    seg_geom: np.ndarray  # (H, W) int32 id of the geom seen, -1: terrain or background
    pose: CameraPose
    K: np.ndarray
    t_s: float


_NO_DEPTH = np.zeros((0, 0), np.float32)
_NO_SEG = np.zeros((0, 0), np.int32)
_MAX_GEOM = 10000  # mujoco.Renderer's default


@dataclass(frozen=True)
class Shot:
    """A frame being rendered: its pose and time now, its pixels when the thread is done.

    ``then`` (given to `Camera.shoot`) ran on the render thread on the finished frame;
    `result` is what it returned.
    """

    pose: CameraPose
    K: np.ndarray
    t_s: float
    _rgb: Future
    _truth: Future | None
    _then: Future | None

    def rgb(self) -> np.ndarray:
        """The (H, W, 3) uint8 image (waits for the RGB pass)."""
        return self._rgb.result()[0]

    def frame(self) -> RenderedFrame:
        """The frame with its truth passes, if any were asked for (waits for them)."""
        depth_m, seg_geom = (
            self._truth.result() if self._truth is not None else (_NO_DEPTH, _NO_SEG)
        )
        return RenderedFrame(self.rgb(), depth_m, seg_geom, self.pose, self.K, self.t_s)

    def done(self) -> bool:
        """Whether every pass (and ``then``) has finished."""
        return all(f is None or f.done() for f in (self._rgb, self._truth, self._then))

    def result(self):
        """What ``then`` returned (None without one); waits for it."""
        return self._then.result() if self._then is not None else None


class Camera:
    """Off-screen renderer of the lander's camera: one GL context on one render thread.

    Each shot is two passes at most: RGB (the lit scene, shadows baked into the
    texture), whose depth buffer is the depth image, and, for the truth, a segmentation
    pass of every geom but the terrain's heightfields: the rocks and the lander, a few
    thousand triangles against the heightfield's 1.8 M, so it costs next to nothing. A
    geom id counts where that pass's depth is the RGB pass's (nothing nearer hides it);
    the rest is terrain or sky (-1). Depth and ids are bit for bit mujoco.Renderer's
    depth and segmentation passes, the terrain's ids set to -1 (tested).

    Args:
        world: the compiled world.
        textures: upload the model's textures now; False when they are not painted yet
            (the caller paints them, then calls `upload_textures` before any frame).
    """

    def __init__(self, world: World, textures: bool = True):
        self.world = world
        cam = world.spec.camera
        self.width_px, self.height_px = cam.width_px, cam.height_px
        self.K = intrinsics(world)
        self._option = mujoco.MjvOption()
        self._truth_option = mujoco.MjvOption()
        self._truth_option.geomgroup[TERRAIN_GEOM_GROUP] = 0
        self._mjv_camera = mujoco.MjvCamera()
        self._mjv_camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._mjv_camera.fixedcamid = world.camera_id
        self._rect = mujoco.MjrRect(0, 0, self.width_px, self.height_px)
        self._gl_context = self._mjr_context = None
        self._closed = False
        self.busy_s = {"upload_s": 0.0, "render_s": 0.0}  # the render thread's wall time
        self.uploaded_wall: float | None = None  # perf_counter when the heightfields were up
        self._thread = _RenderThread()
        try:
            self._thread.submit(_FIRST, self._make_context).result()
        except BaseException:
            self._thread.stop()
            raise
        # Most of the creation is this upload; it releases the GIL, so it runs while the
        # caller goes on, and every render queues behind it.
        self._thread.submit(_FIRST, self._upload_heightfields)
        if textures:
            self.upload_textures()

    def shoot(
        self, data: mujoco.MjData, t_s: float, truth: bool = True, then: Callable | None = None
    ) -> Shot:
        """Start rendering the current state of ``data``; return at once.

        The scene is taken from ``data`` now, so the caller may step on. ``truth`` adds
        the depth and segmentation pass; ``then(frame)`` runs on the render thread
        after it (e.g. the truth labels), its result in `Shot.result`.
        """
        if self._closed:
            raise RuntimeError("the camera is closed")
        pose = camera_pose(self.world, data)
        # Every RGB pass goes before any truth pass: the HDA waits for the pixels only.
        rgb = self._thread.submit(_FIRST, self._render_rgb, self._scene(data), truth)
        passes = None
        if truth:  # reads the RGB pass's depth, which it runs after
            scene = self._scene(data, self._truth_option)
            passes = self._thread.submit(_AFTER, self._render_truth, scene, rgb)
        shot = Shot(pose, self.K, t_s, rgb, passes, None)
        if then is not None:
            # Jobs of one priority run in order, so the frame is complete when it runs.
            done = self._thread.submit(_AFTER, lambda: then(shot.frame()))
            shot = Shot(pose, self.K, t_s, rgb, passes, done)
        return shot

    def render(self, data: mujoco.MjData, t_s: float, truth: bool = True) -> RenderedFrame:
        """Render RGB and, with ``truth``, depth and segmentation; wait for them."""
        return self.shoot(data, t_s, truth).frame()

    def _scene(self, data: mujoco.MjData, option: mujoco.MjvOption | None = None):
        """The scene of ``data``'s state now, as ``option`` shows it (default: all)."""
        scene = mujoco.MjvScene(self.world.model, maxgeom=_MAX_GEOM)
        mujoco.mjv_updateScene(
            self.world.model, data, option or self._option, None, self._mjv_camera,
            mujoco.mjtCatBit.mjCAT_ALL.value, scene,
        )  # fmt: skip
        return scene

    def wait_ready(self) -> None:
        """Wait until the uploads queued so far are done (the first frame can render)."""
        self._thread.submit(_FIRST, lambda: None).result()

    def hold_truth(self) -> None:
        """Keep the truth passes (and their ``then``) queued until `release_truth`:
        while the HDA runs, the render thread would only slow it down."""
        self._thread.hold(_AFTER)

    def release_truth(self) -> None:
        """Let the held truth passes run."""
        self._thread.release(_AFTER)

    def upload_textures(self) -> None:
        """Upload the model's textures (after painting them), before any frame."""
        self._thread.submit(_FIRST, self._upload_textures)

    def close(self) -> None:
        """Finish what is queued and free the GL context (again: nothing)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.release_truth()
            self._thread.submit(_LAST, self._free).result()
        finally:
            self._thread.stop()

    # --- on the render thread ---------------------------------------------------------

    def _make_context(self) -> None:
        model = self.world.model
        self._gl_context = mujoco.GLContext(self.width_px, self.height_px)
        self._gl_context.make_current()
        # MjrContext holds the GIL while it uploads: create it with every heightfield
        # cut to 2 x 2 and every texture to 1 x 1 (the caller waits, so nothing else
        # reads the model meanwhile) and upload the real ones after, the heightfields in
        # `_upload_heightfields`, which releases the GIL, the textures in
        # `_upload_textures` (0.11 to 0.13 s of the creation was the textures' upload,
        # against about 0.02 s for mjr_uploadTexture, whose pixels the frames have always
        # used where the camera was made before the painting).
        nrow, ncol = model.hfield_nrow.copy(), model.hfield_ncol.copy()
        width, height = model.tex_width.copy(), model.tex_height.copy()
        model.hfield_nrow[:], model.hfield_ncol[:] = 2, 2
        model.tex_width[:], model.tex_height[:] = 1, 1
        try:
            self._mjr_context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        finally:
            model.hfield_nrow[:], model.hfield_ncol[:] = nrow, ncol
            model.tex_width[:], model.tex_height[:] = width, height
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr_context)
        self._mjr_context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR

    def _upload_heightfields(self) -> None:
        t0 = time.perf_counter()
        for hid in range(self.world.model.nhfield):
            mujoco.mjr_uploadHField(self.world.model, self._mjr_context, hid)
        self.uploaded_wall = time.perf_counter()  # a milestone of `lander bench loop`
        self.busy_s["upload_s"] += self.uploaded_wall - t0

    def _upload_textures(self) -> None:
        for tid in range(self.world.model.ntex):
            mujoco.mjr_uploadTexture(self.world.model, self._mjr_context, tid)

    def _render_rgb(
        self, scene: mujoco.MjvScene, depth: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The RGB image and, with ``depth``, the raw depth buffer (GL rows, bottom-up)."""
        t0 = time.perf_counter()
        mujoco.mjr_render(self._rect, scene, self._mjr_context)
        rgb = np.empty((self.height_px, self.width_px, 3), np.uint8)
        z = np.empty((self.height_px, self.width_px), np.float32) if depth else None
        mujoco.mjr_readPixels(rgb, z, self._rect, self._mjr_context)
        self.busy_s["render_s"] += time.perf_counter() - t0
        return np.flipud(rgb).copy(), z  # GL rows run bottom-up

    def _render_truth(
        self, scene: mujoco.MjvScene, rgb_pass: Future
    ) -> tuple[np.ndarray, np.ndarray]:
        """Depth (m) from the RGB pass's depth buffer, and geom ids from a flat-colour
        pass of the scene without the terrain (segment ids as colours): a geom is seen
        where nothing in the full scene is nearer than it."""
        t0 = time.perf_counter()
        z_all = rgb_pass.result()[1]  # done: the same thread ran it first
        scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        mujoco.mjr_render(self._rect, scene, self._mjr_context)
        ids = np.empty((self.height_px, self.width_px, 3), np.uint8)
        z_geoms = np.empty((self.height_px, self.width_px), np.float32)
        mujoco.mjr_readPixels(ids, z_geoms, self._rect, self._mjr_context)
        # The depth buffer is reversed (mjDEPTH_ZEROFAR: 0 far, 1 near), as the depth
        # test compares it: a geom's fragment is the one seen where it is not farther.
        # Geoms cover a few per cent of the frame: only their pixels are decoded.
        drawn = np.flatnonzero(z_geoms > 0.0)
        drawn = drawn[z_geoms.ravel()[drawn] >= z_all.ravel()[drawn]]
        seg = np.full(self.height_px * self.width_px, -1, np.int32)
        seg[drawn] = _geom_ids(ids.reshape(-1, 3)[drawn], scene)
        depth_m = np.flipud(self._metric_depth(z_all)).copy()
        self.busy_s["render_s"] += time.perf_counter() - t0
        return depth_m, np.flipud(seg.reshape(self.height_px, self.width_px)).copy()

    def _metric_depth(self, z: np.ndarray) -> np.ndarray:
        """Planar depth (m) from the reversed-Z depth buffer, as mujoco.Renderer does."""
        model = self.world.model
        extent = model.stat.extent
        zfar = np.float32(model.vis.map.zfar * extent)
        znear = np.float32(model.vis.map.znear * extent)
        c_coef = -(zfar + znear) / (zfar - znear)
        d_coef = -(np.float32(2) * zfar * znear) / (zfar - znear)
        c_coef = np.float32(-0.5) * c_coef - np.float32(0.5)
        d_coef = np.float32(-0.5) * d_coef
        return (d_coef / (z.astype(np.float64) + c_coef)).astype(np.float32)

    def _free(self) -> None:
        if self._mjr_context is not None:
            self._mjr_context.free()
        if self._gl_context is not None:
            self._gl_context.free()
        self._gl_context = self._mjr_context = None


_FIRST, _AFTER, _LAST = 0, 1, 2  # render-thread priorities


class _RenderThread:
    """One worker thread running jobs by priority, in submission order within one;
    the jobs of a held priority wait until it is released."""

    def __init__(self):
        self._jobs: queue.PriorityQueue = queue.PriorityQueue()
        self._order = itertools.count()
        self._lock = threading.Lock()
        self._held: set[int] = set()
        self._parked: list[tuple] = []
        self._thread = threading.Thread(target=self._serve, name="camera-gl", daemon=True)
        self._thread.start()

    def hold(self, priority: int) -> None:
        """Park the jobs of ``priority`` from now on."""
        with self._lock:
            self._held.add(priority)

    def release(self, priority: int) -> None:
        """Queue the parked jobs of ``priority`` again, and run its jobs from now on."""
        with self._lock:
            self._held.discard(priority)
            back = [j for j in self._parked if j[0] == priority]
            self._parked = [j for j in self._parked if j[0] != priority]
        for job in back:
            self._jobs.put(job)

    def submit(self, priority: int, fn: Callable, *args) -> Future:
        """Queue ``fn(*args)``; its future."""
        future: Future = Future()
        self._jobs.put((priority, next(self._order), future, fn, args))
        return future

    def stop(self) -> None:
        """Run what is queued, then end the thread."""
        self._jobs.put((_LAST + 1, next(self._order), None, None, ()))
        self._thread.join()

    def _serve(self) -> None:
        while True:
            job = self._jobs.get()
            _, _, future, fn, args = job
            if future is None:
                return
            with self._lock:
                if job[0] in self._held:
                    self._parked.append(job)
                    continue
            try:
                future.set_result(fn(*args))
            except BaseException as exc:  # handed to whoever waits on the future
                future.set_exception(exc)


def _geom_ids(ids_rgb: np.ndarray, scene: mujoco.MjvScene) -> np.ndarray:
    """Geom id per pixel (-1: background or another object type) from segment colours."""
    seg = ids_rgb.astype(np.int64)
    segid = seg[..., 0] + seg[..., 1] * 256 + seg[..., 2] * 65536  # 0: background
    lut = np.full(scene.ngeom + 1, -1, np.int32)
    for g in scene.geoms[: scene.ngeom]:
        if g.segid != -1 and g.objtype == int(mujoco.mjtObj.mjOBJ_GEOM):
            lut[g.segid + 1] = g.objid
    return lut[segid]
