"""Top site truly safe: the HDA's first-ranked site held against the footprint truth.

The site-level figure of the paper-default targets: for each seed of a scenario the
imaging window is rendered once, the pipeline runs on it with the scenario's HDA settings
(second looks included) under each variant (a detector, or a set of `HdaConfig` changes),
and the centre of its top site is judged by `Terrain.footprint` (a VFDE disc within the
slope and hazard tolerances). Used by the slow tests of tests/loop/test_hda_loop.py and by
`lander ship-model --loop-seeds N`, which writes the counts into the model card.
"""

from __future__ import annotations

from dataclasses import replace

from hda.pipeline import HdaPipeline
from sim.harness.window import render_imaging_window
from sim.scenario import load_scenario
from sim.selectors import HdaSelector

# The scenarios whose top sites the targets count (README, "the paper's system").
TOP_SITE_SCENARIOS = ("scenarios/hazardous.yaml", "scenarios/low_sun.yaml", "scenarios/paper.yaml")


def top_site_truly_safe(
    seed: int, *variants, scenario: str = "scenarios/hazardous.yaml", overrides=()
) -> dict[str, bool]:
    """Per variant: is the pipeline's top site safe in the truth? False when no site.

    Args:
        seed: the scenario seed (`--seed`).
        variants: a detector name, or (name, dict of HdaConfig changes).
        scenario: the scenario file.
        overrides: more ``key=value`` scenario overrides (like `--set`).
    """
    spec = load_scenario(scenario, [f"seed={seed}", *overrides])
    frames, built = render_imaging_window(spec)
    out = {}
    for variant in variants:
        name, changes = (variant, {"detector": variant}) if isinstance(variant, str) else variant
        config = replace(HdaSelector.pipeline_config(spec), **changes)
        res = HdaPipeline(config).run(frames)
        c = res.sites[0].centre_W if res.sites else None
        out[name] = c is not None and bool(
            built.terrain.footprint(c[0], c[1], radius_m=config.vfde_m / 2).is_safe()
        )
    return out


def count_truly_safe(scenario: str, seeds, *variants, overrides=(), log=None) -> dict[str, int]:
    """`top_site_truly_safe` summed over ``seeds``: variant name -> runs whose top site is
    truly safe. ``log`` (if given) gets a line per seed."""
    total: dict[str, int] = {}
    for seed in seeds:
        r = top_site_truly_safe(seed, *variants, scenario=scenario, overrides=overrides)
        for name, ok in r.items():
            total[name] = total.get(name, 0) + int(ok)
        if log:
            log(f"{scenario} seed {seed}: top site truly safe {r}")
    return total


def loop_figures(model, n_seeds: int, scenarios=TOP_SITE_SCENARIOS, overrides=(), log=None) -> dict:
    """The model's top-site figures for the card: per scenario, seeds 0 to n_seeds - 1,
    the network (``model``, at its own precision) beside the truth labels."""
    network = ("network", {"detector": "network", "network_model": str(model)})
    return {
        "seeds": f"0-{n_seeds - 1}",
        "what": "top site truly safe (sim.top_site: the HDA's first-ranked site held against "
        "the footprint truth; the scenario's HDA settings, second looks included)",
        "scenarios": {
            s: {
                "of": n_seeds,
                **count_truly_safe(
                    s, range(n_seeds), network, "labels", overrides=overrides, log=log
                ),
            }
            for s in scenarios
        },
    }
