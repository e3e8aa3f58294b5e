"""`lander sites`: how often the HDA's top site is truly safe, variants side by side on
the same frames (`sim.top_site`)."""

from __future__ import annotations

import argparse
import json

from sim.cli.common import EXIT_OK, add_scenario_args, check_out_dir, int_at_least
from sim.errors import InputError

_MAX_RUNS = 10_000
_RESERVED = ("run", "terrain_seed")  # the other keys of a sites.json row


def variant_arg(text: str) -> tuple[str, list[str]]:
    """``NAME:KEY=VALUE[,KEY=VALUE...]`` -> (NAME, ["hda.KEY=VALUE", ...]); KEY is a key of
    the scenario's ``hda`` section, VALUE parsed as YAML (as `--set`)."""
    name, sep, rest = text.partition(":")
    if not sep or not name.strip() or not rest.strip():
        raise argparse.ArgumentTypeError(f"want NAME:KEY=VALUE[,KEY=VALUE...], got {text!r}")
    sets = []
    for item in _top_level_split(rest):
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise argparse.ArgumentTypeError(f"want KEY=VALUE in {text!r}, got {item!r}")
        sets.append(f"hda.{key.strip()}={value}")
    return name.strip(), sets


def _top_level_split(text: str) -> list[str]:
    """``text`` split at the commas outside brackets and braces (a YAML list stays whole:
    ``second_looks=[shadow_verified,least_bad]``)."""
    parts, depth, start = [], 0, 0
    for i, c in enumerate(text):
        depth += (c in "[{") - (c in "]}")
        if c == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    return [*parts, text[start:]]


def add_parser(sub) -> None:
    """Register `sites` on `lander`'s subparsers."""
    s = sub.add_parser(
        "sites",
        help="count the runs whose top-ranked site is truly safe, HDA variants side by side",
        description="Render each run's imaging window once, run the HDA on it as the "
        "scenario configures it ('hda'), with perfect perception ('perfect_perception': "
        "the truth labels) and with each --variant, and hold each one's top site against "
        "the terrain's truth (a whole VFDE within the slope and hazard tolerances). The "
        "runs are the first N of `lander mc SCENARIO --seed S`, dispersions drawn as the "
        "campaign draws them, or with --nominal the scenario at seeds S to S + N - 1 as "
        "`lander run --seed` flies them. Nothing is flown after the imaging window, so a "
        "run takes seconds, and every variant sees the same frames: the table gives, "
        "against the first variant, the runs only one of the two gets right and a sign "
        "test of that split, and per variant the runs with a truly safe site anywhere in "
        "its ranking ('any safe': a lost run there was lost by the ranking, not the "
        "finding).",
    )
    add_scenario_args(s)
    s.add_argument("-n", "--runs", type=int_at_least(1, _MAX_RUNS), default=20, help="runs")
    s.add_argument(
        "--seed",
        type=int_at_least(0),
        default=0,
        help="campaign seed (with --nominal: the first scenario seed)",
    )
    s.add_argument(
        "--nominal",
        action="store_true",
        help="the scenario at seeds S.. undispersed (the slow tests' and the model card's "
        "figure) instead of a campaign's dispersed runs",
    )
    s.add_argument(
        "--variant",
        dest="variants",
        action="append",
        type=variant_arg,
        default=[],
        metavar="NAME:KEY=VALUE[,KEY=VALUE]",
        help="one more HDA to compare: the scenario's with these hda keys changed "
        "(e.g. b0:network_safe_bias=0); repeatable",
    )
    s.add_argument(
        "--no-perfect-perception",
        action="store_true",
        help="leave out the truth-label baseline",
    )
    s.add_argument("--out", default=None, help="folder for sites.json (per run and totals)")
    s.set_defaults(func=cmd_sites)


def cmd_sites(args) -> int:
    """`lander sites SCENARIO`: top sites truly safe per variant, with the paired counts."""
    from sim.scenario import load_scenario

    spec = load_scenario(args.scenario, args.overrides)  # the input first: no heavy import
    variants = [("hda", {})]
    if not args.no_perfect_perception:
        variants.append(("perfect_perception", {"detector": "labels"}))
    variant_specs = []
    for name, sets in args.variants:
        if name in [n for n, _ in variants] + [n for n, _ in variant_specs]:
            raise InputError("--variant", name, "names a variant twice")
        if name in _RESERVED:
            raise InputError(
                "--variant", name, f"is a column of sites.json: not one of {_RESERVED}"
            )
        try:
            variant_specs.append((name, load_scenario(args.scenario, args.overrides + sets)))
        except InputError as e:
            raise InputError("--variant", f"{name}: {e.key}", e.message) from None
    from sim.atomic import atomic_write_json
    from sim.top_site import campaign_runs, config_changes, seed_runs, study, totals_table

    for name, v in variant_specs:
        changes = config_changes(spec, v)
        if not changes:
            raise InputError("--variant", name, "changes nothing in the HDA pipeline")
        variants.append((name, changes))
    if not args.nominal:  # as `lander mc` does: a range end no run could fly is bad input
        from sim.campaign.dispersions import check_dispersion_ranges

        try:
            check_dispersion_ranges(spec)
        except InputError as e:
            raise InputError(args.scenario, e.key, e.message) from None
    out_dir = check_out_dir(args.out) if args.out else None
    if args.nominal:
        seeds = range(args.seed, args.seed + args.runs)
        runs = seed_runs(args.scenario, seeds, args.overrides)
    else:
        runs = campaign_runs(spec, args.runs, args.seed)
    how = {
        "scenario": args.scenario,
        "scenario_sha256": spec.sha256(),
        "overrides": args.overrides,
        "runs": args.runs,
        "seed": args.seed,
        "nominal": args.nominal,
    }
    described = {name: {k: repr(v) for k, v in ch.items()} for name, ch in variants}
    done = _earlier_rows(out_dir / "sites.json", how, described) if out_dir else {}

    def save(result):  # after every run: an interrupted study keeps what it has judged
        atomic_write_json(out_dir / "sites.json", {**result, "how": how, "variants": described})

    def log(line):
        print(line, flush=True)

    result = study(runs, *variants, log=log, save=save if out_dir is not None else None, done=done)
    print(totals_table(result["totals"]))
    if out_dir is not None:
        save(result)
        print(f"wrote {out_dir / 'sites.json'}")
    return EXIT_OK


def _earlier_rows(path, how: dict, described: dict) -> dict[str, dict]:
    """The judged runs of an earlier study in ``path`` of the same runs and variants (one
    interrupted, or one with fewer runs), by run label: kept, not judged again.

    Raises:
        InputError: ``path`` holds something else, or a study of other runs or variants.
    """
    if not path.exists():
        return {}
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise InputError(str(path), "", f"not a sites.json of `lander sites`: {e}") from None
    if not isinstance(old, dict) or not isinstance(old.get("runs"), list):
        raise InputError(str(path), "", "not a sites.json of `lander sites`")
    old_how = old.get("how") if isinstance(old.get("how"), dict) else {}
    for key in ("scenario_sha256", "overrides", "seed", "nominal"):  # the runs' count may grow
        if old_how.get(key) != how[key]:
            got, want = (
                (str(old_how.get(key))[:12], how[key][:12])
                if key == "scenario_sha256"
                else (repr(old_how.get(key)), repr(how[key]))
            )
            raise InputError(
                str(path), f"how.{key}", f"this folder holds a study with {key} {got}, not "
                f"{want}; use another --out folder",
            )  # fmt: skip
    if isinstance(old_how.get("runs"), int) and old_how["runs"] > how["runs"]:
        raise InputError(
            str(path), "how.runs", f"this folder holds a study of {old_how['runs']} runs, "
            f"which -n {how['runs']} would cut; give -n {old_how['runs']} or more, or use "
            "another --out folder",
        )  # fmt: skip
    if old.get("variants") != described:
        raise InputError(
            str(path), "variants", f"this folder holds a study of the variants "
            f"{sorted(old.get('variants') or {})} with other settings or names; use another "
            "--out folder",
        )  # fmt: skip
    return {
        r["run"]: r for r in old["runs"] if isinstance(r, dict) and isinstance(r.get("run"), str)
    }
