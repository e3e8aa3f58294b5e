"""The lander's physics: the only place that steps MuJoCo.

`Physics.advance(command, dt_s)` is what the closed loop calls: one control period with
the command held, collision detection only where something could touch the ground
(`GroundClearance`), stopping at the first contact while it watches for touchdown.

`Physics.step(thrust_N, torque_B_Nm)` applies the engine (along +z_B, within its
throttle range) and the attitude torques, advances one timestep, and burns propellant
(mdot = -T / (Isp g0)), updating the body's mass and inertia. Named accessors give the
true state in W, like dm_control's Physics.

Where nothing can touch the ground (`enable_contacts(False)`), the state moves to the
world's flight model, the lander alone, and moves back when contacts are enabled again:
the full world spends most of a step placing its hundreds of static rock geoms. The
lander's dynamics are the same in both, so a run is bit for bit the one the full model
alone would fly (tests/sim/test_physics.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from sim.world.model import World

G0_MPS2 = 9.80665
# The dynamics' mass is refreshed when it is this far from the burn's (0.005 % of the lander).
_MASS_UPDATE_KG = 0.05
# The integration state (time, qpos, qvel, act, warm start, controls, applied forces): the
# same size in the full world and the flight model (same body, joint and actuators).
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
# Above this height over the ground nothing can touch it within one control step, so
# `advance` steps a whole control period in one call, without collision detection.
_BLOCK_STEP_HEIGHT_M = 3.0
# Legs reach below the COM by com_height; tilted, a little more: a metre spare.
_CLEARANCE_SPARE_M = 1.0


@dataclass(frozen=True)
class ContactSummary:
    """Contacts between the lander and the ground at one instant."""

    pads_touching: tuple[int, ...]  # indices 0..3 of footpads in contact
    other_parts: tuple[str, ...]  # names of non-pad lander geoms touching the ground
    rocks_touched: tuple[int, ...]  # terrain rock indices touched by any lander geom


class Physics:
    """The simulated vehicle over its world.

    Args:
        world: the compiled world.
        thrust_scale: true thrust / commanded thrust (a fault or a dispersion).
        isp_s: true specific impulse (default: the scenario's).
        mass_offset_kg: true minus nominal initial mass (dispersion).
    """

    def __init__(
        self,
        world: World,
        thrust_scale: float = 1.0,
        isp_s: float | None = None,
        mass_offset_kg: float = 0.0,
    ):
        self.world = world
        self.model = world.model
        self._full = mujoco.MjData(self.model)
        self._flight_model = world.flight_model
        self._flight = mujoco.MjData(world.flight_model) if world.flight_model else None
        self._live = self._full  # the MjData that holds the state now
        self._live_model = self.model
        self._full_stale = False  # the flight model has moved on since the last sync
        self._models = [self.model] + ([world.flight_model] if world.flight_model else [])
        # mj_setConst uses an MjData of its model as workspace: a spare per model.
        self._spare = {id(m): mujoco.MjData(m) for m in self._models}
        n_state = mujoco.mj_stateSize(self.model, _STATE)
        if world.flight_model and mujoco.mj_stateSize(world.flight_model, _STATE) != n_state:
            raise RuntimeError("the flight model's state does not match the world's")
        self._before_last = np.empty(n_state)
        self._now = np.empty_like(self._before_last)
        lan = world.spec.lander
        self.thrust_scale = float(thrust_scale)
        self.isp_s = float(isp_s if isp_s is not None else lan.isp_s)
        self.dry_mass_kg = lan.dry_mass_kg + mass_offset_kg
        self.propellant_kg = lan.propellant_kg
        self.thrust_min_N = lan.throttle_min * lan.thrust_max_N
        self.thrust_max_N = lan.throttle_max * lan.thrust_max_N
        self.torque_max_Nm = lan.torque_max_Nm
        self.thrust_N = 0.0  # actual thrust of the last step
        self.propellant_used_kg = 0.0
        self.fuel_exhausted = False
        self._body = world.lander_body
        self._engine = world.engine_actuator
        self._torque_idx = np.array(world.torque_actuators)
        self._inertia_per_kg = world.inertia_per_kg.copy()
        ap = world.spec.approach
        yaw = math.radians(ap.yaw_deg)
        d = self._full
        d.qpos[0:3] = ap.position_m
        d.qpos[3:7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        d.qvel[0:3] = ap.velocity_mps
        d.qvel[3:6] = ap.angular_velocity_radps
        self._set_mass(self.dry_mass_kg + self.propellant_kg)
        mujoco.mj_forward(self.model, d)
        self._ground: GroundClearance | None = None

    @property
    def data(self) -> mujoco.MjData:
        """The full world's MjData (ground, rocks, contacts; what the camera renders),
        brought up to date with the state."""
        if self._full_stale:
            self._sync_full()
        return self._full

    def _sync_full(self) -> None:
        """The full world as if it had flown: derived quantities (frames, positions) of
        the state before the last step, as mj_step leaves them, and the current state."""
        full = self._full
        mujoco.mj_setState(self.model, full, self._before_last, _STATE)
        mujoco.mj_forward(self.model, full)
        mujoco.mj_getState(self._flight_model, self._flight, self._now, _STATE)
        mujoco.mj_setState(self.model, full, self._now, _STATE)
        self._full_stale = False

    # ---------------------------------------------------------------- stepping
    def advance(self, command, dt_s: float, watch_touchdown: bool = True) -> bool:
        """Fly one control period of dt_s (whole timesteps) holding ``command`` (anything
        with ``thrust_N`` and ``torque_B_Nm``); returns whether the lander first touched
        the ground in it.

        watch_touchdown: high up (`GroundClearance` says over 3 m), the period runs in one
        call without collision detection; near the ground it runs step by step and stops
        right after the step of first contact. False (landed): contacts on, one call.
        """
        n_steps = max(1, round(dt_s / self.model.opt.timestep))
        thrust_N, torque_B_Nm = command.thrust_N, command.torque_B_Nm
        if not watch_touchdown:
            self.enable_contacts(True)
            self.step(thrust_N, torque_B_Nm, n_steps)
            return False
        if self._clearance().height_m(self.r_W) > _BLOCK_STEP_HEIGHT_M:
            self.enable_contacts(False)  # nothing can touch: skip most of a step's work
            self.step(thrust_N, torque_B_Nm, n_steps)
            return False
        self.enable_contacts(True)
        for _ in range(n_steps):
            self.step(thrust_N, torque_B_Nm)
            if self.data.ncon and self.touching():
                return True
        return False

    def touching(self) -> bool:
        """Whether any lander part touches the ground now."""
        c = self.contacts()
        return bool(c.pads_touching or c.other_parts)

    def _clearance(self) -> GroundClearance:
        if self._ground is None:  # built on first use: `step` alone does not need it
            com_m = self.world.spec.lander.com_height_m
            self._ground = GroundClearance(self.world.terrain, com_m + _CLEARANCE_SPARE_M)
        return self._ground

    def step(self, thrust_N: float, torque_B_Nm: np.ndarray, n_steps: int = 1) -> None:
        """Advance ``n_steps`` timesteps with a thrust command [N] and body torques [N m].

        The command is held over the steps (a zero-order hold, as a flight computer
        would). The mass follows the burn at least every 0.05 kg.
        """
        cmd = float(thrust_N) if math.isfinite(thrust_N) else 0.0
        # The engine is either off or within its throttle range.
        if cmd < 0.5 * self.thrust_min_N or self.fuel_exhausted:
            cmd = 0.0
        else:
            cmd = min(max(cmd, self.thrust_min_N), self.thrust_max_N)
        actual = cmd * self.thrust_scale
        duration_s = self.model.opt.timestep * n_steps
        burn = actual * duration_s / (self.isp_s * G0_MPS2)
        if burn > self.propellant_kg:  # the last drops: thrust for the part of the time left
            actual *= self.propellant_kg / burn
            burn = self.propellant_kg
            self.fuel_exhausted = True
        # NaN -> 0, then within the limits (on floats: numpy costs more on three values)
        limit = self.torque_max_Nm
        tau = [0.0 if t != t else min(max(t, -limit), limit) for t in map(float, torque_B_Nm)]
        d = self._live
        d.ctrl[self._engine] = actual
        d.ctrl[self._torque_idx] = tau
        if d is self._full:
            mujoco.mj_step(self.model, d, n_steps)
        else:
            if n_steps > 1:
                mujoco.mj_step(self._flight_model, d, n_steps - 1)
            # MuJoCo leaves positions, frames and contacts of the state *before* the last
            # step in MjData; the full world, synced later, must show that one too.
            mujoco.mj_getState(self._flight_model, d, self._before_last, _STATE)
            mujoco.mj_step(self._flight_model, d, 1)
            self._full_stale = True
        self.thrust_N = actual
        self.propellant_kg -= burn
        self.propellant_used_kg += burn
        mass_kg = self.dry_mass_kg + self.propellant_kg
        if abs(mass_kg - self.mass_kg) >= _MASS_UPDATE_KG or self.fuel_exhausted:
            self._set_mass(mass_kg)

    def enable_contacts(self, enabled: bool) -> None:
        """Switch collision detection on or off (off only where nothing can touch).

        Off, the state moves to the flight model (when the world has one); on, back."""
        flag = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        if enabled:
            self.model.opt.disableflags &= ~flag
            if self._live is not self._full:
                if self._full_stale:
                    self._sync_full()
                self._switch(self.model, self._full)
        else:
            self.model.opt.disableflags |= flag
            if self._flight is not None and self._live is self._full:
                full, flight = self._full, self._flight
                mujoco.mj_getState(self.model, full, self._now, _STATE)
                mujoco.mj_setState(self._flight_model, flight, self._now, _STATE)
                # Until its first step the flight model shows the frames the full world
                # shows (the accessors read them): those of the state before the last step.
                flight.xipos[:], flight.xmat[:] = full.xipos, full.xmat
                self._switch(self._flight_model, flight)

    def _switch(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Fly ``model`` from now on, its mass constants brought up to date first (the
        model that flies gets them at each mass update; the other one here, once)."""
        mujoco.mj_setConst(model, self._spare[id(model)])
        self._live_model, self._live = model, data
        self._full_stale = False

    def _set_mass(self, mass_kg: float) -> None:
        # Without mj_setConst a free body keeps its old mass matrix (FIELD-NOTES section 1).
        # mj_setConst costs ~70 us with the full world, so it runs only when the mass
        # moved, and only for the model that flies (the other's runs at the switch).
        for m in self._models:
            m.body_mass[self._body] = mass_kg
            m.body_inertia[self._body] = self._inertia_per_kg * mass_kg
        mujoco.mj_setConst(self._live_model, self._spare[id(self._live_model)])

    @property
    def propellant_model_kg(self) -> float:
        """Propellant as the dynamics see it now (lags the burn by under 0.05 kg)."""
        return self.mass_kg - self.dry_mass_kg

    # ---------------------------------------------------------------- accessors
    # The lander's state comes from the model that flies (its body and joint have the same
    # ids in both); pads and contacts need the full world.
    @property
    def time_s(self) -> float:
        """Simulation time [s]."""
        return float(self._live.time)

    @property
    def r_W(self) -> np.ndarray:
        """Centre of mass position in W [m]."""
        return self._live.xipos[self._body].copy()

    @property
    def v_W(self) -> np.ndarray:
        """COM velocity in W [m/s] (free joint: linear velocity is in the world frame)."""
        return self._live.qvel[0:3].copy()

    @property
    def q_WB(self) -> np.ndarray:
        """Attitude quaternion (w, x, y, z), body to world."""
        return self._live.qpos[3:7].copy()

    @property
    def R_WB(self) -> np.ndarray:
        """Body-to-world rotation matrix."""
        return self._live.xmat[self._body].reshape(3, 3).copy()

    @property
    def omega_B(self) -> np.ndarray:
        """Angular velocity in B [rad/s] (free joint: angular velocity is in the body frame)."""
        return self._live.qvel[3:6].copy()

    @property
    def mass_kg(self) -> float:
        """Current total mass [kg]."""
        return float(self.model.body_mass[self._body])

    @property
    def tilt_deg(self) -> float:
        """Angle between z_B and W's +z [deg]."""
        return math.degrees(math.acos(max(-1.0, min(1.0, self.R_WB[2, 2]))))

    def pad_positions_W(self) -> np.ndarray:
        """Footpad centres in W (4, 3)."""
        return self.data.geom_xpos[list(self.world.pad_geoms)].copy()

    def contacts(self) -> ContactSummary:
        """Which lander parts touch the ground now."""
        w = self.world
        lander = set(w.lander_geoms)
        pads = {g: i for i, g in enumerate(w.pad_geoms)}
        touching, others, rocks = set(), set(), set()
        for c in self.data.contact[: self.data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in lander and g2 not in lander:
                mine, ground = g1, g2
            elif g2 in lander and g1 not in lander:
                mine, ground = g2, g1
            else:
                continue
            if mine in pads:
                touching.add(pads[mine])
            else:
                others.add(mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, mine))
            if ground in w.rock_geom_to_rock:
                rocks.add(w.rock_geom_to_rock[ground])
        return ContactSummary(tuple(sorted(touching)), tuple(sorted(others)), tuple(sorted(rocks)))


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
