"""Seeded randomness (DESIGN.md section 7).

One `numpy.random.SeedSequence` per run, made from the scenario seed and the run index;
each consumer gets its own child generator, always spawned in the same order, so adding
draws to one stream never shifts another. No global RNG anywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Order matters: a stream's position in this tuple fixes its child seed.
STREAM_NAMES = ("terrain", "dispersion", "navigation", "hda", "faults", "misc")


@dataclass(frozen=True)
class Streams:
    """The independent generators of one run."""

    terrain: np.random.Generator
    dispersion: np.random.Generator
    navigation: np.random.Generator
    hda: np.random.Generator
    faults: np.random.Generator
    misc: np.random.Generator


def run_streams(seed: int, run_index: int = 0, terrain_seed: int | None = None) -> Streams:
    """Generators for run ``run_index`` of a scenario seeded with ``seed``.

    Args:
        seed: the scenario (or campaign) seed.
        run_index: the run's index in a campaign (0 for a single run).
        terrain_seed: the terrain stream comes from this seed alone (default: ``seed``),
            so a single run and every run of a "fixed"-terrain campaign share a terrain,
            and a "per_run" campaign passes a seed drawn for each run.
    """
    children = np.random.SeedSequence([int(seed), int(run_index)]).spawn(len(STREAM_NAMES))
    gens = {
        name: np.random.Generator(np.random.PCG64(c))
        for name, c in zip(STREAM_NAMES, children, strict=True)
    }
    gens["terrain"] = terrain_generator(seed if terrain_seed is None else terrain_seed)
    return Streams(**gens)


def terrain_generator(terrain_seed: int) -> np.random.Generator:
    """The terrain generator of a fixed terrain seed (independent of any run index)."""
    child = np.random.SeedSequence([int(terrain_seed), 2**31 - 1]).spawn(1)[0]
    return np.random.Generator(np.random.PCG64(child))
