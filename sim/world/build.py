"""From a scenario spec to a built world: seeded streams, terrain, MuJoCo model."""

from __future__ import annotations

import time
from dataclasses import dataclass

from sim.scenario import ScenarioSpec
from sim.seeding import Streams, run_streams
from sim.world.model import World, build_world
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


def build(spec: ScenarioSpec, run_index: int = 0, terrain_seed: int | None = None) -> Built:
    """Build the terrain and the MuJoCo world of one run.

    Args:
        spec: the (resolved) scenario.
        run_index: the run's index in a campaign (0 for a single run).
        terrain_seed: terrain seed (default: the scenario seed; see `sim.seeding`).
    """
    streams = run_streams(spec.seed, run_index, terrain_seed)
    t0 = time.perf_counter()
    terrain = build_terrain(spec.terrain, streams.terrain)
    t1 = time.perf_counter()
    # The texture is part of the terrain's look: it draws from the terrain stream too,
    # after the terrain, so the same terrain seed gives the same images.
    world = build_world(spec, terrain, streams.terrain)
    t2 = time.perf_counter()
    return Built(spec, streams, terrain, world, t1 - t0, t2 - t1)
