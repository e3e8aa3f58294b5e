"""`lander mc SCENARIO ...` and `lander mc report DIR`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim.errors import InputError


def add_parser(sub, scenario_args, func) -> None:
    """Register `lander mc` on the CLI's subparsers."""
    s = sub.add_parser(
        "mc",
        help="Monte Carlo campaign (resumable); `lander mc report DIR` rewrites the report",
        description="Run a campaign: lander mc SCENARIO [-n RUNS] ...; or: lander mc report DIR",
    )
    scenario_args(s)
    s.add_argument("extra", nargs="?", help=argparse.SUPPRESS)
    s.add_argument("-n", "--runs", type=int, default=20, help="runs per selector")
    s.add_argument("--seed", type=int, default=0, help="campaign seed")
    s.add_argument("--workers", type=int, default=2, help="local worker processes (0: in-process)")
    s.add_argument("--scheduler", default=None, help="dask scheduler address tcp://HOST:PORT")
    s.add_argument(
        "--dask-local",
        type=int,
        default=None,
        metavar="K",
        help="start a K-worker dask LocalCluster on loopback",
    )
    s.add_argument(
        "--selectors",
        default=None,
        help="comma list, e.g. ils,oracle,hda (default: the scenario's)",
    )
    s.add_argument("--out", default=None, help="campaign folder (default out/mc-<scenario>)")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=func)


def main(args) -> int:
    """Run or resume a campaign, or rewrite a campaign's report."""
    if args.scenario == "report":
        from sim.report import write_report

        if not args.extra:
            raise InputError("lander mc report", "DIR", "give the campaign folder")
        d = Path(args.extra)
        if not (d / "campaign.json").is_file():
            raise InputError(str(d), "", "not a campaign folder (no campaign.json)")
        print(f"wrote {write_report(d)}")
        return 0
    if args.extra:
        raise InputError("lander mc", args.extra, "unexpected argument")
    if args.runs < 1:
        raise InputError("-n", "runs", "must be at least 1")
    from sim.montecarlo import format_summary, run_campaign
    from sim.scenario import load_scenario

    spec = load_scenario(args.scenario, args.overrides)
    selectors = [s.strip() for s in args.selectors.split(",")] if args.selectors else None
    for s in selectors or []:
        if s not in ("ils", "oracle", "hda"):
            raise InputError("--selectors", s, "unknown selector (ils, oracle, hda)")
    out = Path(args.out) if args.out else Path("out") / f"mc-{spec.name}"
    result = run_campaign(
        spec,
        n_runs=args.runs,
        seed=args.seed,
        out_dir=out,
        workers=args.workers,
        scheduler=args.scheduler,
        dask_local=args.dask_local,
        selectors=selectors,
        progress=not args.no_progress and sys.stderr.isatty(),
    )
    print(format_summary(result))
    print(f"results: {out / 'results.parquet'}, report: {out / 'report.html'}")
    return 0
