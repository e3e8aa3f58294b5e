"""From a scenario spec to a built world: seeded streams, terrain, MuJoCo model."""

from __future__ import annotations

import time
from dataclasses import dataclass

from sim.scenario import ScenarioSpec
from sim.seeding import Streams, run_streams
from sim.world.camera import Camera
from sim.world.model import World, compile_world, paint_world
from sim.world.terrain import Terrain, build_terrain


@dataclass
class Built:
    """Everything a run needs before its first step."""

    spec: ScenarioSpec
    streams: Streams
    terrain: Terrain
    world: World
    terrain_s: float
    world_s: float
    camera: Camera | None = None  # made by `build(..., camera=True)`; its owner closes it
    renderer_s: float = 0.0  # the camera's creation on the caller's thread


def build(
    spec: ScenarioSpec, run_index: int = 0, terrain_seed: int | None = None, camera: bool = False
) -> Built:
    """Build the terrain and the MuJoCo world of one run.

    Args:
        spec: the (resolved) scenario.
        run_index: the run's index in a campaign (0 for a single run).
        terrain_seed: terrain seed (default: the scenario seed; see `sim.seeding`).
        camera: also make the off-screen camera (`Built.camera`; the caller closes it).
            It is made before the textures are painted, so its heightfield upload, most
            of its creation, runs on its thread while they are.
    """
    streams = run_streams(spec.seed, run_index, terrain_seed)
    t0 = time.perf_counter()
    terrain = build_terrain(spec.terrain, streams.terrain)
    t1 = time.perf_counter()
    world = compile_world(spec, terrain)
    t2 = time.perf_counter()
    cam = Camera(world, textures=False) if camera else None
    t3 = time.perf_counter()
    try:
        # The texture is part of the terrain's look: it draws from the terrain stream
        # too, after the terrain, so the same terrain seed gives the same images.
        paint_world(world, streams.terrain)
        if cam is not None:
            cam.upload_textures()
    except BaseException:
        if cam is not None:
            cam.close()
        raise
    world_s = (t2 - t1) + (time.perf_counter() - t3)
    return Built(spec, streams, terrain, world, t1 - t0, world_s, cam, t3 - t2)
