"""World assembly: scenario spec + terrain -> a compiled MuJoCo model of lander and ground.

The world has two nested heightfields (fine where the camera looks, coarse around it),
rock geoms for the larger rocks, a directional sun (cast shadows baked into the
terrain texture from the truth shadow mask), and a 6-DOF
lander: a free body with explicit mass and inertia, four legs with footpads, a main
engine pushing along +z_B, three body-axis torque actuators and the canted camera.

A second, tiny model holds the lander alone (`World.flight_model`): with no ground geoms
to place every step it is several times cheaper, and `sim.world.physics` flies it wherever
nothing can touch the ground (the lander's dynamics are the same, bit for bit).

Only `sim.world.physics` steps the models; this module builds them and names their parts.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from sim.scenario import ScenarioSpec
from sim.world.grid import Grid
from sim.world.terrain import Terrain

CAMERA_NAME = "navcam"
_LEG_ANGLES_DEG = (45.0, 135.0, 225.0, 315.0)  # legs between the axes: the camera sees past them
_COARSE_DROP_M = 3.0  # coarse field sits this far below the fine one where they overlap
_TEXTURE_PX = 2048
# The heightfields' geom group: the camera's truth pass leaves it out (sim.world.camera).
TERRAIN_GEOM_GROUP = 2
_SHADOW_ALBEDO_FACTOR = 0.06  # shadowed regolith keeps only a little scattered light


@dataclass(frozen=True)
class LanderGeometry:
    """Where the lander's parts are in B (COM origin, z_B along thrust)."""

    pad_B_m: np.ndarray  # (4, 3) footpad centres
    pad_radius_m: float
    com_height_m: float  # COM above the bottom of the pads when upright


@dataclass
class World:
    """A compiled world and the ids of its named parts."""

    model: mujoco.MjModel
    spec: ScenarioSpec
    terrain: Terrain
    geometry: LanderGeometry
    lander_body: int
    camera_id: int
    pad_geoms: tuple[int, ...]
    lander_geoms: tuple[int, ...]  # every geom of the lander (pads included)
    ground_geoms: tuple[int, ...]  # hfields and rocks
    rock_geom_to_rock: dict[int, int]  # geom id -> index in terrain.rocks
    engine_actuator: int
    torque_actuators: tuple[int, int, int]
    inertia_per_kg: np.ndarray  # body inertia / mass at build (scaled as propellant burns)
    build_s: dict[str, float] = field(default_factory=dict)
    # The lander alone (same body, joint and actuators, no ground): flown high up. None:
    # the full model flies everywhere.
    flight_model: mujoco.MjModel | None = None


def lander_inertia_kgm2(spec: ScenarioSpec, mass_kg: float) -> np.ndarray:
    """Diagonal inertia of the lander: a solid cylinder body (legs are light)."""
    r, h = spec.lander.body_radius_m, spec.lander.body_height_m
    ixx = mass_kg * (3 * r**2 + h**2) / 12.0
    izz = mass_kg * r**2 / 2.0
    return np.array([ixx, ixx, izz])


def _hfield_placement(
    grid: Grid,
) -> tuple[np.ndarray, tuple[float, float, float], float, float, float]:
    """Normalised data, geom position and MuJoCo size terms (x and y half-sizes, z range)
    of a grid."""
    z = grid.z_m
    z_min, z_max = float(z.min()), float(z.max())
    z_range = max(z_max - z_min, 1e-3)
    ny, nx = z.shape
    rx = (nx - 1) * grid.posting_m / 2.0
    ry = (ny - 1) * grid.posting_m / 2.0
    pos = (grid.x0_m + rx, grid.y0_m + ry, z_min)
    return ((z - z_min) / z_range).astype(np.float32), pos, rx, ry, z_range


def _camera_xml(spec: ScenarioSpec) -> str:
    cam = spec.camera
    K = np.array(cam.K())
    w, h = cam.width_px, cam.height_px
    c, s = math.cos(math.radians(cam.cant_deg)), math.sin(math.radians(cam.cant_deg))
    # MuJoCo cameras look along their -z with y up. The optical axis is canted from
    # nadir (-z_B) towards +x_B; image right is -y_B. x_mj = x_C, y_mj = -y_C.
    xyaxes = f"0 -1 0 {c:.12g} 0 {s:.12g}"
    # principalpixel is the principal point's offset from the image centre; measured:
    # OpenCV cx = W/2 - px - 0.5 (integer pixel centres), cy likewise.
    px = w / 2.0 - 0.5 - K[0, 2]
    py = h / 2.0 - 0.5 - K[1, 2]
    pitch_m = 1e-6
    pos = " ".join(f"{v:.6g}" for v in cam.mount_B_m)
    return (
        f'<camera name="{CAMERA_NAME}" pos="{pos}" xyaxes="{xyaxes}" resolution="{w} {h}" '
        f'sensorsize="{w * pitch_m:.9g} {h * pitch_m:.9g}" '
        f'focalpixel="{K[0, 0]:.9g} {K[1, 1]:.9g}" principalpixel="{px:.9g} {py:.9g}"/>'
    )


def _lander_xml(spec: ScenarioSpec) -> tuple[str, LanderGeometry]:
    lan = spec.lander
    mass = lan.dry_mass_kg + lan.propellant_kg
    inertia = lander_inertia_kgm2(spec, mass)
    r_pad, rl, zc = lan.footpad_radius_m, lan.leg_radius_m, lan.com_height_m
    pads = []
    legs_xml = []
    attach_r = lan.body_radius_m * 0.9
    attach_z = -0.2 * lan.body_height_m
    for i, a_deg in enumerate(_LEG_ANGLES_DEG):
        a = math.radians(a_deg)
        pad = np.array([rl * math.cos(a), rl * math.sin(a), -zc + r_pad])
        top = np.array([attach_r * math.cos(a), attach_r * math.sin(a), attach_z])
        pads.append(pad)
        legs_xml.append(
            f'<geom name="leg{i}" type="capsule" size="0.05" fromto="{_v(top)} {_v(pad)}" '
            f'mass="0" rgba="0.8 0.7 0.3 1" contype="2" conaffinity="1"/>'
            f'<geom name="pad{i}" type="sphere" size="{r_pad}" pos="{_v(pad)}" mass="0" '
            f'rgba="0.8 0.7 0.3 1" contype="2" conaffinity="1" friction="0.8 0.02 0.001"/>'
        )
    body_h = lan.body_height_m
    xml = f"""
    <body name="lander" pos="{_v(spec.approach.position_m)}">
      <freejoint name="lander_free"/>
      <inertial pos="0 0 0" mass="{mass:.9g}" diaginertia="{_v(inertia)}"/>
      <geom name="hull" type="cylinder" size="{lan.body_radius_m} {body_h / 2}" pos="0 0 0"
            mass="0" rgba="0.75 0.75 0.78 1" contype="2" conaffinity="1"/>
      <geom name="nozzle" type="cylinder" size="0.2 0.15" pos="0 0 {-body_h / 2 - 0.15}"
            mass="0" rgba="0.3 0.3 0.3 1" contype="2" conaffinity="1"/>
      {"".join(legs_xml)}
      <site name="engine" pos="0 0 {-body_h / 2}"/>
      {_camera_xml(spec)}
    </body>"""
    geom = LanderGeometry(pad_B_m=np.array(pads), pad_radius_m=r_pad, com_height_m=zc)
    return xml, geom


def _options_xml(spec: ScenarioSpec) -> str:
    return (
        '<compiler angle="radian" autolimits="true"/>'
        f'<option timestep="{spec.sim.physics_dt_s}" gravity="0 0 -1.62" integrator="implicitfast"/>'
    )


def _actuators_xml(spec: ScenarioSpec) -> str:
    t_max, tau = spec.lander.thrust_max_N, spec.lander.torque_max_Nm
    torques = "".join(
        f'<general name="torque_{a}" site="engine" gear="0 0 0 {g}" ctrlrange="{-tau} {tau}"/>'
        for a, g in (("x", "1 0 0"), ("y", "0 1 0"), ("z", "0 0 1"))
    )
    return (
        f'<actuator><general name="engine" site="engine" gear="0 0 1 0 0 0" '
        f'ctrlrange="0 {t_max * 2}"/>{torques}</actuator>'
    )


def _flight_model(spec: ScenarioSpec, lander_xml: str) -> mujoco.MjModel:
    """The lander alone: the world's options, body and actuators, in the same order."""
    return mujoco.MjModel.from_xml_string(
        f'<mujoco model="lander_flight">{_options_xml(spec)}'
        f"<worldbody>{lander_xml}</worldbody>{_actuators_xml(spec)}</mujoco>"
    )


def _v(x) -> str:
    return " ".join(f"{float(v):.9g}" for v in x)


def sun_direction_W(spec: ScenarioSpec) -> np.ndarray:
    """Unit vector from the ground towards the sun in W (azimuth from +x towards +y)."""
    el = math.radians(spec.lighting.sun_elevation_deg)
    az = math.radians(spec.lighting.sun_azimuth_deg)
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def build_world(spec: ScenarioSpec, terrain: Terrain, texture_rng: np.random.Generator) -> World:
    """Compile the MuJoCo world for a scenario over a built terrain, textures painted.

    Args:
        spec: the scenario.
        terrain: the terrain (see `sim.world.terrain.build_terrain`).
        texture_rng: generator for the regolith albedo texture (a terrain-derived stream).
    """
    world = compile_world(spec, terrain)
    paint_world(world, texture_rng)
    return world


def compile_world(spec: ScenarioSpec, terrain: Terrain) -> World:
    """The compiled world with its heightfields filled, textures not yet painted
    (`paint_world`): enough for physics and for a renderer to start uploading."""
    t0 = time.perf_counter()
    fine = _hfield_placement(terrain.fine)
    coarse = _hfield_placement(_sunk_coarse(terrain))
    lander_xml, geometry = _lander_xml(spec)
    rock_xml, rock_index = _rocks_xml(terrain)
    xml = _world_xml(spec, fine, coarse, rock_xml, lander_xml)
    t1 = time.perf_counter()
    model = mujoco.MjModel.from_xml_string(xml)
    t2 = time.perf_counter()
    # Heights and texture go in after compiling; the renderer uploads them at creation.
    for name, data in (("fine", fine[0]), ("coarse", coarse[0])):
        hid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, name)
        adr = model.hfield_adr[hid]
        model.hfield_data[adr : adr + data.size] = data.ravel()
    world = _named_world(model, spec, terrain, geometry, rock_index)
    world.flight_model = _flight_model(spec, lander_xml)
    world.build_s = {"xml_s": t1 - t0, "compile_s": t2 - t1, "fill_s": time.perf_counter() - t2}
    return world


def paint_world(world: World, texture_rng: np.random.Generator) -> None:
    """Paint the regolith textures of a compiled world (a renderer made before this
    must upload them again: `sim.world.camera.Camera.upload_textures`)."""
    t0 = time.perf_counter()
    spec, model = world.spec, world.model
    # Cast shadows are baked into the fine texture from the truth shadow mask: the sun
    # does not move during a run, the label image uses the same mask, and MuJoCo's
    # shadow pass would draw the whole heightfield a second time every frame.
    shadow = None
    if spec.lighting.shadows:
        shadow = world.terrain.shadow_mask(
            spec.lighting.sun_elevation_deg, spec.lighting.sun_azimuth_deg
        )
    _write_texture(model, "regolith_fine", texture_rng, fine=True, shadow=shadow)
    _write_texture(model, "regolith_coarse", texture_rng, fine=False)
    world.build_s["paint_s"] = time.perf_counter() - t0


def _sunk_coarse(terrain: Terrain) -> Grid:
    """The coarse grid with the nodes well inside the fine grid sunk by `_COARSE_DROP_M`,
    so that the fine surface is the one seen and hit where both exist."""
    coarse, f = terrain.coarse, terrain.fine
    cz = coarse.z_m.copy()
    frx = (f.nx - 1) * f.posting_m / 2.0
    fry = (f.ny - 1) * f.posting_m / 2.0
    ys = coarse.y0_m + np.arange(cz.shape[0]) * coarse.posting_m
    xs = coarse.x0_m + np.arange(cz.shape[1]) * coarse.posting_m
    inside_x = (xs > f.x0_m + coarse.posting_m) & (xs < f.x0_m + 2 * frx - coarse.posting_m)
    inside_y = (ys > f.y0_m + coarse.posting_m) & (ys < f.y0_m + 2 * fry - coarse.posting_m)
    cz[np.ix_(inside_y, inside_x)] -= _COARSE_DROP_M
    return Grid(z_m=cz, x0_m=coarse.x0_m, y0_m=coarse.y0_m, posting_m=coarse.posting_m)


def _rocks_xml(terrain: Terrain) -> tuple[str, list[int]]:
    """The geoms of the geom rocks (ellipsoids) and their indices in ``terrain.rocks``."""
    rock_xml = []
    rock_index = []
    for i in terrain.geom_rock_indices:  # not every rock: there can be 1e5 stamped ones
        rk = terrain.rocks[int(i)]
        rock_xml.append(
            f'<geom name="rock{i}" type="ellipsoid" size="{rk.diameter_m / 2:.6g} '
            f'{rk.diameter_m / 2:.6g} {rk.height_m:.6g}" pos="{rk.x_m:.6g} {rk.y_m:.6g} '
            f'{rk.z_base_m:.6g}" material="rock" contype="1" conaffinity="2"/>'
        )
        rock_index.append(int(i))
    return "".join(rock_xml), rock_index


def _world_xml(
    spec: ScenarioSpec, fine: tuple, coarse: tuple, rock_xml: str, lander_xml: str
) -> str:
    """The world's MJCF: options, visual, assets, sun, ground geoms, lander, actuators.

    ``fine`` and ``coarse`` are `_hfield_placement` results (the data goes in after
    compiling: only its shape is used here)."""
    fine_data, fine_pos, frx, fry, frange = fine
    coarse_data, coarse_pos, crx, cry, crange = coarse
    sun = sun_direction_W(spec)
    sun_pos = 600.0 * sun
    cam = spec.camera
    tex_repeat_fine = 1
    return f"""
<mujoco model="lunar_lander">
  {_options_xml(spec)}
  <visual>
    <global offwidth="{max(cam.width_px, 640)}" offheight="{max(cam.height_px, 480)}"/>
    <headlight active="false" ambient="0 0 0" diffuse="0 0 0" specular="0 0 0"/>
    <map znear="0.0002" zfar="4"/>
    <quality shadowsize="0" offsamples="0"/>
  </visual>
  <asset>
    <hfield name="coarse" nrow="{coarse_data.shape[0]}" ncol="{coarse_data.shape[1]}"
            size="{crx:.9g} {cry:.9g} {crange:.9g} 1"/>
    <hfield name="fine" nrow="{fine_data.shape[0]}" ncol="{fine_data.shape[1]}"
            size="{frx:.9g} {fry:.9g} {frange:.9g} 1"/>
    <texture name="regolith_fine" type="2d" builtin="flat" width="{_TEXTURE_PX}"
             height="{_TEXTURE_PX}" rgb1="0.5 0.5 0.5" rgb2="0.5 0.5 0.5"/>
    <texture name="regolith_coarse" type="2d" builtin="flat" width="{_TEXTURE_PX // 2}"
             height="{_TEXTURE_PX // 2}" rgb1="0.5 0.5 0.5" rgb2="0.5 0.5 0.5"/>
    <material name="regolith_fine" texture="regolith_fine"
              texrepeat="{tex_repeat_fine} {tex_repeat_fine}" texuniform="false"
              specular="0" shininess="0" reflectance="0"/>
    <material name="regolith_coarse" texture="regolith_coarse" texrepeat="8 8"
              texuniform="false" specular="0" shininess="0" reflectance="0"/>
    <material name="rock" rgba="0.42 0.41 0.40 1" specular="0" shininess="0"/>
  </asset>
  <worldbody>
    <light name="sun" directional="true" castshadow="false"
           pos="{_v(sun_pos)}" dir="{_v(-sun)}" diffuse="1.1 1.1 1.1" specular="0 0 0"
           ambient="0.03 0.03 0.03"/>
    <geom name="coarse" type="hfield" hfield="coarse" pos="{_v(coarse_pos)}"
          material="regolith_coarse" contype="1" conaffinity="2" group="{TERRAIN_GEOM_GROUP}"/>
    <geom name="fine" type="hfield" hfield="fine" pos="{_v(fine_pos)}"
          material="regolith_fine" contype="1" conaffinity="2" group="{TERRAIN_GEOM_GROUP}"/>
    {rock_xml}
    {lander_xml}
  </worldbody>
  {_actuators_xml(spec)}
</mujoco>"""


def _named_world(
    model: mujoco.MjModel,
    spec: ScenarioSpec,
    terrain: Terrain,
    geometry: LanderGeometry,
    rock_index: list[int],
) -> World:
    """The `World` of a compiled model: the ids of its named parts (no flight model)."""

    def gid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

    lander_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "lander")
    lander_geoms = tuple(int(g) for g in np.flatnonzero(model.geom_bodyid == lander_body))
    rock_geom_to_rock = {gid(f"rock{i}"): i for i in rock_index}
    return World(
        model=model,
        spec=spec,
        terrain=terrain,
        geometry=geometry,
        lander_body=lander_body,
        camera_id=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME),
        pad_geoms=tuple(gid(f"pad{i}") for i in range(4)),
        lander_geoms=lander_geoms,
        ground_geoms=(gid("coarse"), gid("fine"), *rock_geom_to_rock.keys()),
        rock_geom_to_rock=rock_geom_to_rock,
        engine_actuator=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "engine"),
        inertia_per_kg=model.body_inertia[lander_body].copy() / float(model.body_mass[lander_body]),
        torque_actuators=tuple(
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"torque_{a}") for a in "xyz"
        ),
    )


def _write_texture(
    model: mujoco.MjModel,
    name: str,
    rng: np.random.Generator,
    fine: bool,
    shadow: np.ndarray | None = None,
):
    """Multi-scale albedo noise: regolith-like and rich in corners for feature tracking.

    ``shadow`` (grid rows along +y, True = shadowed) darkens the texels it covers. The
    texture spans the heightfield once; its row 0 is the +y edge (measured).
    """
    tid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, name)
    w, h = int(model.tex_width[tid]), int(model.tex_height[tid])
    nch = int(model.tex_nchannel[tid])
    albedo = np.zeros((h, w), np.float32)
    # Sum of octaves of smoothed white noise (upsampled), plus small dark/bright specks.
    import cv2  # local: only the world builder needs it

    amp = 1.0
    for cells in (8, 32, 128, 512, w):
        cells = min(cells, w)
        noise = rng.standard_normal((cells, cells)).astype(np.float32)
        albedo += amp * cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)
        amp *= 0.6 if fine else 0.5
    albedo = albedo / (albedo.std() + 1e-9)
    grey = np.clip(0.55 + 0.07 * albedo, 0.25, 0.9)
    if shadow is not None:
        shade = cv2.resize(
            np.flipud(shadow).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR
        )
        grey = grey * (1.0 - (1.0 - _SHADOW_ALBEDO_FACTOR) * shade)
    rgb = np.stack([grey * 1.0, grey * 0.98, grey * 0.95], axis=-1)
    img = (rgb * 255).astype(np.uint8)
    if nch == 4:
        img = np.concatenate([img, np.full((h, w, 1), 255, np.uint8)], axis=-1)
    adr = model.tex_adr[tid]
    model.tex_data[adr : adr + img.size] = img.ravel()
