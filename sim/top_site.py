"""Top site truly safe: the HDA's first-ranked site held against the footprint truth.

The site-level figure of the paper-default targets: for each run the imaging window is
rendered once, the pipeline runs on it with the scenario's HDA settings (second looks
included) under each variant (a detector, or a set of `HdaConfig` changes), and the
centre of its top site, where it lies in the truth (less the window's navigation error,
`sim.harness.judge.true_site_W`, as a flown run's judge takes it), is judged by
`Terrain.footprint` (a VFDE disc within the slope and hazard tolerances). The runs are
a scenario's seeds as `lander run --seed` flies them, or the first runs of a campaign
with their dispersions as `lander mc` draws them; every variant sees the same frames, so
two variants compare run by run (`lander sites`). Used by the slow tests of
tests/loop/test_hda_loop.py and by `lander ship-model --loop-seeds N`, which writes the
counts into the model card.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, fields, replace

import numpy as np

from hda.pipeline import HdaPipeline
from sim.harness.judge import true_site_W
from sim.harness.window import render_imaging_window
from sim.scenario import ScenarioSpec, load_scenario
from sim.selectors import HdaSelector

# The scenarios whose top sites the targets count (README, "the paper's system").
TOP_SITE_SCENARIOS = ("scenarios/hazardous.yaml", "scenarios/low_sun.yaml", "scenarios/paper.yaml")


@dataclass(frozen=True)
class StudyRun:
    """One run of a top-site study: its name, spec, index, terrain seed and truth
    dispersions (`sim.campaign.dispersions.truth_of`; None: none)."""

    label: str
    spec: ScenarioSpec
    run_index: int = 0
    terrain_seed: int | None = None
    truth: dict | None = None


def seed_runs(scenario: str, seeds, overrides=()) -> Iterator[StudyRun]:
    """The scenario at each seed, undispersed, as `lander run --seed S` flies it."""
    for seed in seeds:
        yield StudyRun(f"seed {seed}", load_scenario(scenario, [f"seed={seed}", *overrides]))


def campaign_runs(spec: ScenarioSpec, n: int, campaign_seed: int = 0) -> Iterator[StudyRun]:
    """Runs 0 to n - 1 of `lander mc SCENARIO --seed campaign_seed` with their dispersions."""
    from sim.campaign.dispersions import sample_run, truth_of

    for i in range(n):
        run_spec, values, terrain_seed = sample_run(spec, campaign_seed, i)
        yield StudyRun(f"run {i}", run_spec, i, terrain_seed, truth_of(spec, values))


def config_changes(base: ScenarioSpec, variant: ScenarioSpec) -> dict:
    """The `HdaConfig` fields in which ``variant``'s pipeline differs from ``base``'s."""
    a, b = HdaSelector.pipeline_config(base), HdaSelector.pipeline_config(variant)
    return {
        f.name: getattr(b, f.name) for f in fields(b) if getattr(a, f.name) != getattr(b, f.name)
    }


def judge_top_sites(run: StudyRun, *variants) -> dict[str, dict]:
    """Per variant, the pipeline's top site on the run's frames and the truth's verdict.

    Args:
        run: the run (its imaging window is rendered once for all variants).
        variants: a detector name, or (name, dict of `HdaConfig` changes).

    Returns:
        name -> {"truly_safe": bool (False when no site), "site_m": [x, y] or None (in
        the frames' navigation world, as guidance gets it), "true_m": where that lies in
        the truth (the truth judges every site there), "second_look": the look that
        found it (None: the strict pass), "reason": why no site, "truth": the site's disc
        in the truth (slope, hazard height: the larger of the relief off its plane and
        the tallest rock in it) or None, "ranked_m": every ranked site's [x, y] in rank
        order (navigation world), "first_safe_rank": the rank of the best-ranked
        truly safe site (None: none is), which tells a loss of finding (no safe site
        ranked) from a loss of ranking (one ranked below an unsafe one)}.
    """
    frames, built, nav_offset_W = render_imaging_window(
        run.spec, run.run_index, run.terrain_seed, run.truth
    )
    out = {}
    for variant in variants:
        name, changes = (variant, {"detector": variant}) if isinstance(variant, str) else variant
        config = replace(HdaSelector.pipeline_config(run.spec), **changes)
        res = HdaPipeline(config).run(frames)
        # Each site is judged where it lies in the truth: less the window's navigation
        # error, as the flown run's judge does (`sim.harness.judge.true_site_W`).
        true_xy = [true_site_W(s.centre_W, nav_offset_W, True)[:2] for s in res.sites]
        truths = [built.terrain.footprint(*xy, config.vfde_m / 2) for xy in true_xy]
        truth = truths[0] if truths else None
        first_safe = next((rank for rank, t in enumerate(truths, 1) if t.is_safe()), None)
        c = res.sites[0].centre_W if res.sites else None
        out[name] = {
            "truly_safe": truth is not None and bool(truth.is_safe()),
            "site_m": None if c is None else [round(float(c[0]), 2), round(float(c[1]), 2)],
            "true_m": None if c is None else [round(float(v), 2) for v in true_xy[0]],
            "second_look": res.second_look if c is not None else None,
            "reason": None if c is not None else (res.reason or "no site"),
            "truth": None
            if truth is None
            else {
                "slope_deg": round(float(truth.slope_deg), 3),
                "hazard_height_m": round(float(truth.max_hazard_height_m), 3),
                "relief_m": round(float(truth.relief_m), 3),
                "rock_height_m": round(float(truth.rock_max_height_m), 3),
            },
            "ranked_m": [[round(float(v), 2) for v in s.centre_W[:2]] for s in res.sites],
            "first_safe_rank": first_safe,
        }
    return out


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
    (run,) = seed_runs(scenario, [seed], overrides)
    return {k: v["truly_safe"] for k, v in judge_top_sites(run, *variants).items()}


def paired_p_value(better: int, worse: int) -> float:
    """Two-sided exact sign test (McNemar's) of ``better`` against ``worse`` discordant runs:
    how often chance alone splits ``better + worse`` runs at least this unevenly."""
    n = better + worse
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(better, worse) + 1)) / 2**n
    return min(1.0, 2 * tail)


def count_truly_safe(scenario: str, seeds, *variants, overrides=(), log=None) -> dict[str, int]:
    """`top_site_truly_safe` summed over ``seeds``: variant name -> runs whose top site is
    truly safe. ``log`` (if given) gets a line per seed."""
    total: dict[str, int] = {}
    for run in seed_runs(scenario, seeds, overrides):
        r = {k: v["truly_safe"] for k, v in judge_top_sites(run, *variants).items()}
        for name, ok in r.items():
            total[name] = total.get(name, 0) + int(ok)
        if log:
            log(f"{scenario} {run.label}: top site truly safe {r}")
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


def study(runs, *variants, log=None, save=None, done=None) -> dict:
    """`judge_top_sites` over ``runs``, with the totals (`study_totals`).

    Returns {"runs": [{"run": label, "terrain_seed", <variant>: judge row}, ...],
    "totals": ..., "complete": True}; ``log`` (if given) gets a line per run; ``save``
    (if given) gets the result so far after every run, with "complete": False until the
    last, so an interrupted study keeps the runs it has judged; ``done`` (run label ->
    row of an earlier study of the same runs and variants) gives the rows kept instead of
    judged again, where the terrain seed and every variant match.
    """
    names = [v if isinstance(v, str) else v[0] for v in variants]
    rows = []
    for run in runs:
        row = (done or {}).get(run.label)
        kept = (
            row is not None
            and row.get("terrain_seed") == run.terrain_seed
            and all(isinstance(row.get(n), dict) and _ROW_KEYS <= row[n].keys() for n in names)
        )
        judged = {n: row[n] for n in names} if kept else judge_top_sites(run, *variants)
        rows.append({"run": run.label, "terrain_seed": run.terrain_seed, **judged})
        if log:
            marks = ", ".join(f"{k} {_verdict(v)}" for k, v in judged.items())
            log(f"{run.label}: top site {marks}" + (" (kept from sites.json)" if kept else ""))
        if save:
            save({"runs": rows, "totals": study_totals(rows, names), "complete": False})
    return {"runs": rows, "totals": study_totals(rows, names), "complete": True}


# What `judge_top_sites` gives per variant: a kept row of an earlier study must hold it all.
_ROW_KEYS = frozenset(
    ("truly_safe", "site_m", "true_m", "second_look", "reason", "truth", "ranked_m",
     "first_safe_rank")
)  # fmt: skip


def _verdict(row: dict) -> str:
    """'safe', 'NOT safe' or 'no site', with the truth's hazard height and slope (and,
    when not safe, the best-ranked truly safe site's rank, if any)."""
    t = row["truth"]
    if t is None:
        return "no site"
    word = "safe" if row["truly_safe"] else "NOT safe"
    seen = f"{t['hazard_height_m']:.2f} m, {t['slope_deg']:.1f} deg"
    if not row["truly_safe"]:
        k, n = row["first_safe_rank"], len(row["ranked_m"])
        seen += f"; none of {n} ranked safe" if k is None else f"; rank {k} of {n} safe"
    return f"{word} ({seen})"


def study_totals(rows: list[dict], names: list[str]) -> list[dict]:
    """Per variant: runs whose top site is truly safe (95 % Wilson interval), runs with no
    site, runs with a truly safe site anywhere in the ranking (what a perfect ranking of
    the same sites would score), runs whose site a second look found, the median and 90th
    percentile of the truth's hazard height at the top sites (how near the tolerance they
    lie; NaN with no site), and, against the first variant, the runs where only this one is safe
    (``better``), only the first (``worse``) and the sign test's p-value of that split
    (`paired_p_value`)."""
    from sim.campaign.stats import wilson_interval

    n = len(rows)
    out = []
    for name in names:
        safe = [r[name]["truly_safe"] for r in rows]
        first = [r[names[0]]["truly_safe"] for r in rows]
        k = sum(safe)
        low, high = wilson_interval(k, n)
        heights = [r[name]["truth"]["hazard_height_m"] for r in rows if r[name].get("truth")]
        h50, h90 = np.percentile(heights, (50, 90)) if heights else (math.nan, math.nan)
        better = sum(s and not f for s, f in zip(safe, first, strict=True))
        worse = sum(f and not s for s, f in zip(safe, first, strict=True))
        out.append(
            {
                "variant": name,
                "n": n,
                "truly_safe": k,
                "low": low,
                "high": high,
                "no_site": sum(r[name]["site_m"] is None for r in rows),
                "safe_ranked": sum(r[name]["first_safe_rank"] is not None for r in rows),
                "second_look": sum(r[name]["second_look"] is not None for r in rows),
                "hazard_height_p50_m": float(h50),
                "hazard_height_p90_m": float(h90),
                "better": better,
                "worse": worse,
                "p_value": paired_p_value(better, worse),
            }
        )
    return out


def totals_table(totals: list[dict]) -> str:
    """The totals as a plain-text table (what `lander sites` prints)."""
    lines = [
        f"{'variant':<22} {'truly safe':>10} {'95 % Wilson':>16} {'no site':>8} "
        f"{'any safe':>8} {'2nd look':>8} {'height p50/p90 m':>16}  against "
        f"{totals[0]['variant']}"
    ]
    for i, t in enumerate(totals):
        paired = (
            "-"
            if i == 0
            else f"+{t['better']} / -{t['worse']} runs (sign test p = {t['p_value']:.2f})"
        )
        lines.append(
            f"{t['variant']:<22} {t['truly_safe']:>4} of {t['n']:<3} "
            f"[{100 * t['low']:5.1f}, {100 * t['high']:5.1f} %] {t['no_site']:>8} "
            f"{t['safe_ranked']:>8} {t['second_look']:>8} "
            f"{t['hazard_height_p50_m']:>9.2f} /{t['hazard_height_p90_m']:>5.2f}  {paired}"
        )
    return "\n".join(lines)
