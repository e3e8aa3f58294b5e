"""The camera as a sensor of the closed loop: the shot schedule, frame drops and labels.

`CameraSensor.sense` is called every control step; when a shot is due it starts the
frame's rendering (from the physics' true state), tags it with the pose that navigation
knows, and keeps it for the HDA. The camera renders and labels on its own thread while
the loop flies on; `CameraSensor.frames` waits for what the HDA reads (the RGB, and the
labels for a selector that needs them), and each frame goes to the recorder once its
truth is done. A dropped frame (a fault) is taken but never delivered. Without a camera
(a blind or oracle selector, no recording) the shots are only counted.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from guidance.attitude import quat_to_matrix
from guidance.types import NavState
from hda.types import Frame
from sim.scenario import ScenarioSpec
from sim.world.camera import Camera, CameraPose, Shot, camera_pose
from sim.world.labels import TruthLabeller
from sim.world.physics import Physics


def frame_times_s(spec: ScenarioSpec) -> list[float]:
    """Acquisition times of the imaging window's frames (first at t = 0)."""
    h = spec.hda
    if h.n_frames == 1:
        return [0.0]
    return [h.imaging_window_s * i / (h.n_frames - 1) for i in range(h.n_frames)]


def nav_camera_pose(nav: NavState, R_BC: np.ndarray, r_BC_m: np.ndarray) -> CameraPose:  # noqa: N803
    """The camera pose as navigation knows it (nav body pose composed with the mount)."""
    R_WB = quat_to_matrix(nav.q_WB)
    return CameraPose(r_W=np.asarray(nav.r_W) + R_WB @ r_BC_m, R_WC=R_WB @ R_BC)


def camera_mount(physics: Physics, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """The camera's rotation and position in B, from the model's true poses."""
    pose = camera_pose(camera.world, physics.data)
    R_WB = physics.R_WB
    return R_WB.T @ pose.R_WC, R_WB.T @ (pose.r_W - physics.r_W)


@dataclass(frozen=True)
class _Taken:
    """A delivered shot: the render in progress, the pose navigation gave it and the
    camera's true position then."""

    shot: Shot
    nav_pose: CameraPose
    true_r_W: np.ndarray


class CameraSensor:
    """The imaging window's frames, as the HDA receives them.

    Args:
        spec: the scenario (shot times, dropped frames).
        physics: the physics whose true state the camera renders.
        camera: the off-screen renderer, or None when nobody needs pixels.
        labeller: truth labels of each frame (None: no labels).
        recorder: gets every delivered frame.
        events: the run's event log (a dropped frame is an event).
        hda_labels: whether the HDA's frames carry the truth labels (a selector that
            reads them); otherwise only the recorder gets them.
    """

    def __init__(
        self,
        spec: ScenarioSpec,
        physics: Physics,
        camera: Camera | None,
        labeller: TruthLabeller | None,
        recorder,
        events: list[dict],
        hda_labels: bool = True,
    ):
        self._physics, self._camera, self._labeller = physics, camera, labeller
        self._recorder, self._events = recorder, events
        self._hda_labels = hda_labels and labeller is not None
        self._shots = frame_times_s(spec)
        self.window_end_s = self._shots[-1]
        self._dropped = set(spec.faults.drop_frames)
        self._mount = camera_mount(physics, camera) if camera is not None else None
        # Truth only for the recorder: it renders once the HDA has its frames.
        self._truth_held = camera is not None and labeller is not None and not self._hda_labels
        if self._truth_held:
            camera.hold_truth()
        self._hda_served = False
        self._taken: list[_Taken] = []
        self._logged = 0  # how many delivered frames have gone to the recorder
        self.taken = 0
        self._wall_s = {"labels_s": 0.0, "camera_wait_s": 0.0}
        self.frames_ready_wall: float | None = None  # perf_counter when the HDA had them

    @property
    def wall_s(self) -> dict[str, float]:
        """Wall times: render_s and labels_s run on the camera's thread, beside the loop;
        camera_wait_s is the loop's time waiting for it."""
        render_s = self._camera.busy_s["render_s"] if self._camera is not None else 0.0
        return {"render_s": render_s, **self._wall_s}

    @property
    def delivered(self) -> int:
        """How many frames reached the HDA (taken and not dropped)."""
        return len(self._taken)

    @property
    def nav_offset_W(self) -> np.ndarray:
        """Where the delivered frames' world lies against the truth [m]: the mean, over
        them, of the camera's navigation position minus its true one (the navigation
        error during the window; zero without frames). Whatever the HDA places from the
        frames (its SfM points, its site) is offset by this much (`sim.harness.judge.
        true_site_W`)."""
        if not self._taken:
            return np.zeros(3)
        return np.mean([k.nav_pose.r_W - k.true_r_W for k in self._taken], axis=0)

    def sense(self, nav: NavState) -> None:
        """Take every shot that is due at the physics' time."""
        t = self._physics.time_s
        while self._shots and t >= self._shots[0] - 1e-9:
            self._shots.pop(0)
            index, self.taken = self.taken, self.taken + 1
            if index in self._dropped:
                self._events.append({"t_s": t, "event": "frame_dropped", "frame": index})
            elif self._camera is not None:
                self._start(nav, t)
        if self._hda_served:
            self._release_truth()
        if self._logged < len(self._taken):
            self._log(wait=False)

    def frames(self) -> list[Frame]:
        """The delivered frames, for the HDA (waits for their renders)."""
        t0 = time.perf_counter()
        frames = [
            Frame(
                k.shot.rgb(),
                k.shot.K,
                k.nav_pose.R_WC,
                k.nav_pose.r_W,
                k.shot.t_s,
                k.shot.result() if self._hda_labels else None,
            )  # fmt: skip
            for k in self._taken
        ]
        self._wall_s["camera_wait_s"] += time.perf_counter() - t0
        self.frames_ready_wall = time.perf_counter()  # a milestone of `lander bench loop`
        self._hda_served = True  # the held truth renders from the next step, after the HDA
        return frames

    def finish(self) -> None:
        """Wait for the frames still rendering and hand them to the recorder."""
        self._release_truth()
        self._log(wait=True)

    def _release_truth(self) -> None:
        if self._truth_held:
            self._camera.release_truth()
            self._truth_held = False

    def _start(self, nav: NavState, t: float) -> None:
        # Depth and segmentation (one more render pass) only for the truth labels, which
        # exist where something reads them (perfect perception, or a recording).
        labelled = self._labeller is not None
        shot = self._camera.shoot(
            self._physics.data, t, truth=labelled, then=self._label if labelled else None
        )
        true_r_W = camera_pose(self._camera.world, self._physics.data).r_W
        self._taken.append(_Taken(shot, nav_camera_pose(nav, *self._mount), true_r_W))

    def _label(self, rendered) -> np.ndarray:
        """Truth labels of a finished frame (runs on the camera's thread)."""
        t0 = time.perf_counter()
        label = self._labeller.label(rendered, self._physics.world.rock_geom_to_rock)
        self._wall_s["labels_s"] += time.perf_counter() - t0
        return label

    def _log(self, wait: bool) -> None:
        """Record the delivered frames, in order, that are done (all of them with wait)."""
        t0 = time.perf_counter()
        while self._logged < len(self._taken):
            k = self._taken[self._logged]
            if not (wait or k.shot.done()):
                break
            self._recorder.log_frame(k.shot.t_s, k.shot.frame(), k.shot.result(), k.nav_pose)
            self._logged += 1
        if wait:
            self._wall_s["camera_wait_s"] += time.perf_counter() - t0
