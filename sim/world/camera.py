"""The descent camera: pose conversion, projection and off-screen rendering.

MuJoCo cameras look along their -z with y up; OpenCV (and rerun's RDF pinhole) look
along +z with y down. `R_WC_from_mujoco` is the one place that converts.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco  # MUJOCO_GL is set before this, by importing the `sim` package
import numpy as np

from sim.world.model import World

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
    seg_geom: np.ndarray  # (H, W) int32 geom id, -1 background
    pose: CameraPose
    K: np.ndarray
    t_s: float


class Camera:
    """Off-screen renderer of the lander's camera (one GL context, reused)."""

    def __init__(self, world: World):
        self.world = world
        cam = world.spec.camera
        self.width_px, self.height_px = cam.width_px, cam.height_px
        self.K = intrinsics(world)
        self._renderer = mujoco.Renderer(world.model, self.height_px, self.width_px)

    def render(
        self, data: mujoco.MjData, t_s: float, depth: bool = True, seg: bool = True
    ) -> RenderedFrame:
        """Render RGB (with shadows), and optionally depth and segmentation."""
        r = self._renderer
        r.update_scene(data, camera=self.world.camera_id)
        rgb = r.render().copy()
        depth_m = np.zeros((0, 0), np.float32)
        seg_geom = np.zeros((0, 0), np.int32)
        if depth:
            r.enable_depth_rendering()
            r.update_scene(data, camera=self.world.camera_id)
            depth_m = r.render().copy()
            r.disable_depth_rendering()
        if seg:
            r.enable_segmentation_rendering()
            r.update_scene(data, camera=self.world.camera_id)
            s = r.render()
            r.disable_segmentation_rendering()
            # Keep geom ids only; other object types (none expected) become -1.
            seg_geom = np.where(s[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), s[..., 0], -1)
            seg_geom = seg_geom.astype(np.int32)
        return RenderedFrame(rgb, depth_m, seg_geom, camera_pose(self.world, data), self.K, t_s)

    def close(self) -> None:
        """Free the GL context."""
        self._renderer.close()
