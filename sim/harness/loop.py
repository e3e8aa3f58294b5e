"""The closed loop: physics -> navigation -> camera -> site selection -> guidance -> physics.

`fly` is the control diagram of a run; everything it calls is a small part with one
job. Simulation time is the only clock: the selector's wall time becomes a simulated
latency (or the scenario fixes it), and the lander keeps flying while it elapses.

Timeline: during the imaging window the lander holds its approach (upright, thrust
balancing its weight, so it glides along the line of sight and the camera stays on the
ILS) while frames are taken. When the window closes, the selector gets the frames that
arrived; guidance flies towards the ILS until the selection is applied (after the
latency), then diverts to the site, descends vertically from the terminal gate, cuts
the engine at the first footpad contact and lets the lander settle.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from guidance.attitude import AttitudeController, quat_to_matrix
from guidance.controller import Controller
from guidance.types import Command, NavState
from hda.types import Frame
from sim.harness.judge import Touchdown
from sim.harness.navigation import Navigation
from sim.harness.selectors import Selection
from sim.scenario import ScenarioSpec
from sim.world.camera import Camera, CameraPose
from sim.world.labels import TruthLabeller
from sim.world.physics import Physics

_UP = np.array([0.0, 0.0, 1.0])
# Above this height over the ground nothing can touch it within one control step, so
# the physics steps a whole control period in one call.
_BLOCK_STEP_HEIGHT_M = 3.0


@dataclass
class FlightResult:
    """What happened in one flight (the judge and the summary read it)."""

    touchdown: Touchdown | None = None
    selection: Selection | None = None
    site_W: np.ndarray | None = None  # the site flown to (None: kept the ILS)
    selection_applied_s: float | None = None
    latency_s: float | None = None
    latency_source: str = ""
    frames_taken: int = 0
    frames_delivered: int = 0
    events: list[dict] = field(default_factory=list)
    timed_out: bool = False
    timings_s: dict = field(default_factory=dict)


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


def imaging_hold(nav: NavState, attitude: AttitudeController, gravity_mps2: float) -> Command:
    """Upright, thrust balancing the weight: the lander glides along its line of sight."""
    R_WB = quat_to_matrix(nav.q_WB)
    cos_tilt = max(R_WB[2, 2], 0.5)
    thrust_N = nav.mass_kg * gravity_mps2 / cos_tilt
    return Command(thrust_N, _UP.copy(), attitude.torque_B(nav.q_WB, nav.omega_B, _UP), "imaging")


class _Timer:
    """Wall-time accumulator per stage (for `lander bench loop`)."""

    def __init__(self):
        self.totals: dict[str, float] = {}

    def add(self, key: str, t0: float) -> None:
        self.totals[key] = self.totals.get(key, 0.0) + time.perf_counter() - t0


def fly(
    spec: ScenarioSpec,
    physics: Physics,
    navigation: Navigation,
    camera: Camera | None,
    labeller: TruthLabeller | None,
    selector,
    controller: Controller,
    recorder,
    rock_geom_to_rock: dict[int, int],
) -> FlightResult:
    """Fly one approach to touchdown and settling. The control diagram of the testbed."""
    res = FlightResult()
    timer = _Timer()
    dt = physics.model.opt.timestep
    substeps = max(1, round(1.0 / (spec.guidance.control_hz * dt)))
    shots = frame_times_s(spec)
    window_end_s = shots[-1]
    dropped = set(spec.faults.drop_frames)
    com_up_m = np.array([0.0, 0.0, spec.lander.com_height_m])
    R_BC, r_BC = camera_mount(physics, camera) if camera is not None else (None, None)
    frames: list[Frame] = []
    selection_at_s = None
    controller.set_target(com_up_m.copy())  # towards the ILS until a site arrives
    touch_t = None
    step = 0
    # Legs reach below the COM by com_height; tilted, a little more: keep a metre spare.
    clearance = GroundClearance(physics.world.terrain, spec.lander.com_height_m + 1.0)
    while True:
        t = physics.time_s
        nav = navigation.estimate(physics)

        # Sensors: camera frames in the imaging window.
        while shots and t >= shots[0] - 1e-9:
            shots.pop(0)
            index = res.frames_taken
            res.frames_taken += 1
            if index in dropped:
                res.events.append({"t_s": t, "event": "frame_dropped", "frame": index})
                continue
            if camera is None:  # nobody needs the pixels (blind or oracle selector, no recording)
                continue
            t0 = time.perf_counter()
            rendered = camera.render(physics.data, t)
            timer.add("render_s", t0)
            t0 = time.perf_counter()
            label = labeller.label(rendered, rock_geom_to_rock) if labeller else None
            timer.add("labels_s", t0)
            pose = nav_camera_pose(nav, R_BC, r_BC)
            frames.append(Frame(rendered.rgb, rendered.K, pose.R_WC, pose.r_W, t, label))
            res.frames_delivered += 1
            recorder.log_frame(t, rendered, label, pose)

        # Site selection: when the window closes, on the frames that arrived.
        if res.selection is None and t >= window_end_s - 1e-9:
            t0 = time.perf_counter()
            res.selection = selector.select(frames, controller.planner.reachability_fn(nav))
            timer.add("selection_s", t0)
            res.latency_s, res.latency_source = selection_latency_s(spec, res.selection)
            selection_at_s = t + res.latency_s
            recorder.log_selection(t, res.selection)
        if selection_at_s is not None and res.selection_applied_s is None and t >= selection_at_s:
            res.selection_applied_s = t
            apply_selection(spec, res, controller, com_up_m, t)

        # Guidance and control.
        t0 = time.perf_counter()
        if touch_t is not None:
            cmd = Command(0.0, _UP.copy(), np.zeros(3), "landed")  # engine and RCS off
        elif t < window_end_s - 1e-9:
            cmd = imaging_hold(nav, controller.attitude, controller.vehicle.gravity_mps2)
        else:
            cmd = controller.step(nav)
        timer.add("guidance_s", t0)

        # Physics: in one block high up; step by step near the ground, so that first
        # contact is caught at the physics rate.
        t0 = time.perf_counter()
        if touch_t is not None:  # landed: contacts are tracked per control step
            physics.enable_contacts(True)
            physics.step(cmd.thrust_N, cmd.torque_B_Nm, substeps)
            track_contacts(physics, res)
        elif clearance.height_m(physics.r_W) > _BLOCK_STEP_HEIGHT_M:
            # Nothing can touch the ground: skip collision detection too (most of a step).
            physics.enable_contacts(False)
            physics.step(cmd.thrust_N, cmd.torque_B_Nm, substeps)
        else:
            physics.enable_contacts(True)
            for _ in range(substeps):
                physics.step(cmd.thrust_N, cmd.torque_B_Nm)
                if touch_t is None and physics.data.ncon and _touching(physics):
                    touch_t = physics.time_s
                    res.touchdown = first_contact(physics)
                    controller.step(navigation.estimate(physics), touchdown=True)
                    res.events.append({"t_s": touch_t, "event": "touchdown"})
                    break
            if touch_t is not None:
                track_contacts(physics, res)
        timer.add("physics_s", t0)

        t0 = time.perf_counter()
        recorder.log_state(physics.time_s, step, physics, cmd, controller)
        timer.add("recording_s", t0)
        step += 1
        if touch_t is not None and physics.time_s >= touch_t + spec.success.settle_s:
            break
        if physics.time_s >= spec.sim.max_time_s:
            res.timed_out = True
            break
    if res.touchdown is not None:
        res.touchdown = settled(physics, res.touchdown)
    res.timings_s = timer.totals
    return res


class GroundClearance:
    """Cheap lower bound of the lander's height over the ground (truth, for stepping).

    The top surface's maximum over 10 m blocks (dilated by one block) bounds the ground
    under anything within a block of the lander; outside the fine grid, the whole
    terrain's maximum does.
    """

    _BLOCK_M = 10.0

    def __init__(self, terrain, com_height_m: float):
        g = terrain.fine
        n = max(1, round(self._BLOCK_M / g.posting_m))
        z = np.asarray(terrain.surface_m)
        ny, nx = (z.shape[0] + n - 1) // n, (z.shape[1] + n - 1) // n
        pad = np.full((ny * n, nx * n), -np.inf)
        pad[: z.shape[0], : z.shape[1]] = z
        block = pad.reshape(ny, n, nx, n).max(axis=(1, 3))
        grown = np.pad(block, 1, mode="edge")
        self._max = np.max(
            [grown[i : i + ny, j : j + nx] for i in range(3) for j in range(3)], axis=0
        )
        self._g, self._n = g, n
        self._global_max = max(float(np.max(z)), float(np.max(terrain.coarse.z_m)))
        self._com_height_m = com_height_m

    def height_m(self, r_W: np.ndarray) -> float:
        """A lower bound of the footpads' height over the ground below the lander."""
        g, n = self._g, self._n
        j = int((r_W[0] - g.x0_m) // (g.posting_m * n))
        i = int((r_W[1] - g.y0_m) // (g.posting_m * n))
        inside = 0 <= i < self._max.shape[0] and 0 <= j < self._max.shape[1]
        top = self._max[i, j] if inside else self._global_max
        return float(r_W[2] - self._com_height_m - top)


def _touching(physics: Physics) -> bool:
    c = physics.contacts()
    return bool(c.pads_touching or c.other_parts)


def camera_mount(physics: Physics, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """The camera's rotation and position in B, from the model's true poses."""
    from sim.world.camera import camera_pose

    pose = camera_pose(camera.world, physics.data)
    R_WB = physics.R_WB
    return R_WB.T @ pose.R_WC, R_WB.T @ (pose.r_W - physics.r_W)


def selection_latency_s(spec: ScenarioSpec, selection: Selection) -> tuple[float, str]:
    """Simulated latency of a selection: fixed by the scenario, or the measured wall time."""
    extra = spec.faults.hda_extra_latency_s
    if spec.hda.latency_s is not None:
        return spec.hda.latency_s + extra, "scenario"
    return selection.compute_s + extra, "measured"


def apply_selection(
    spec: ScenarioSpec, res: FlightResult, controller: Controller, com_up_m, t: float
) -> None:
    """Hand the selected site to guidance, or keep the ILS (late or no selection)."""
    sel = res.selection
    if res.latency_s > spec.hda.budget_s:
        res.events.append(
            {"t_s": t, "event": "selection_late", "latency_s": res.latency_s, "kept": "ils"}
        )
        return
    if sel.site_W is None:
        res.events.append({"t_s": t, "event": "no_site", "reason": sel.reason, "kept": "ils"})
        return
    res.site_W = np.asarray(sel.site_W, float)
    controller.set_target(res.site_W + com_up_m)
    res.events.append({"t_s": t, "event": "site_applied", "site_m": res.site_W.tolist()})


def first_contact(physics: Physics) -> Touchdown:
    """The state at first contact (speeds judged here, settling filled in later)."""
    v = physics.v_W
    c = physics.contacts()
    return Touchdown(
        time_s=physics.time_s,
        position_m=physics.r_W,
        vertical_speed_mps=float(-v[2]),
        horizontal_speed_mps=float(math.hypot(v[0], v[1])),
        final_position_m=physics.r_W,
        final_tilt_deg=physics.tilt_deg,
        pads_touching=c.pads_touching,
        other_parts_touched=c.other_parts,
        rocks_touched=c.rocks_touched,
    )


def track_contacts(physics: Physics, res: FlightResult) -> None:
    """Accumulate every non-pad part and rock touched after first contact."""
    c = physics.contacts()
    td = res.touchdown
    others = tuple(sorted(set(td.other_parts_touched) | set(c.other_parts)))
    rocks = tuple(sorted(set(td.rocks_touched) | set(c.rocks_touched)))
    if others != td.other_parts_touched or rocks != td.rocks_touched:
        res.touchdown = Touchdown(
            **{**td.__dict__, "other_parts_touched": others, "rocks_touched": rocks}
        )


def settled(physics: Physics, td: Touchdown) -> Touchdown:
    """The touchdown record completed with the state after settling."""
    c = physics.contacts()
    return Touchdown(
        **{
            **td.__dict__,
            "final_position_m": physics.r_W,
            "final_tilt_deg": physics.tilt_deg,
            "pads_touching": c.pads_touching,
        }
    )
