"""`lander mc run SCENARIO ...` and `lander mc report DIR`.

`expand_shorthand` turns the older form ``lander mc SCENARIO ...`` into
``lander mc run SCENARIO ...``; `sim.cli.main` applies it to its arguments.

Exit status of ``mc run``: 0 when the campaign completed, 2 for bad input (one line;
nothing written) or a folder in use by another campaign, 130 / 143 when SIGINT /
SIGTERM stopped it (one line saying how to resume: the same command), 1 otherwise.
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from sim.cli.common import add_scenario_args, int_at_least
from sim.errors import InputError

# `sim.campaign.run.MAX_RUNS` and `sim.campaign.worker.DEFAULT_RUN_FN`, repeated so that
# building the parser imports nothing heavy (a test keeps them equal).
MAX_RUNS = 1_000_000
DEFAULT_RUN_FN = "sim.harness.runner:run_one"

SUBCOMMANDS = ("run", "report")


def expand_shorthand(argv: list[str]) -> list[str]:
    """``mc SCENARIO ...`` (or ``mc -n 4 SCENARIO``) -> ``mc run SCENARIO ...``.

    Anything else (other commands, ``mc run``, ``mc report``, ``mc``, ``mc -h``) is
    returned unchanged.
    """
    argv = list(argv)
    if len(argv) >= 2 and argv[0] == "mc" and argv[1] not in (*SUBCOMMANDS, "-h", "--help"):
        return ["mc", "run", *argv[1:]]
    return argv


def add_parser(sub) -> None:
    """Register `lander mc run` and `lander mc report` on `lander`'s subparsers."""
    mc = sub.add_parser(
        "mc",
        help="Monte Carlo campaigns: `lander mc run SCENARIO`, `lander mc report DIR`",
        description="Monte Carlo campaigns. `lander mc SCENARIO ...` is short for "
        "`lander mc run SCENARIO ...`.",
    )
    mc_sub = mc.add_subparsers(
        dest="mc_command", metavar="{run,report}", required=True, parser_class=type(mc)
    )

    s = mc_sub.add_parser(
        "run",
        help="run or resume a campaign",
        description="Run a campaign, or resume it: the same command on the same folder "
        "flies only the runs that are missing (and those whose record is invalid or "
        "failed with an input or infrastructure error). Writes DIR/runs/<index>.json, "
        "DIR/results.parquet and DIR/report.html. One campaign per folder at a time "
        "(DIR/.lock). Ctrl-C or SIGTERM stops it cleanly; the same command resumes.",
    )
    add_scenario_args(s)
    _add_size_and_executor_options(s)
    _add_run_options(s)
    s.set_defaults(func=cmd_mc)

    r = mc_sub.add_parser(
        "report",
        help="rewrite a campaign's report.html",
        description="Rewrite DIR/report.html from the campaign's run records.",
    )
    r.add_argument("dir", help="the campaign folder (holds campaign.json)")
    r.set_defaults(func=cmd_mc)


def _add_size_and_executor_options(s) -> None:
    """How many runs, their seed, and where they fly (local workers or Dask)."""
    s.add_argument(
        "-n",
        "--runs",
        type=int_at_least(1, MAX_RUNS),
        default=20,
        help=f"runs per selector, at most {MAX_RUNS:,}",
    )
    s.add_argument(
        "--seed",
        type=int_at_least(0),
        default=0,
        help="campaign seed: run i is seeded from (seed, i); the scenario's own seed "
        "is not used (default: %(default)s)",
    )
    s.add_argument(
        "--workers",
        type=int_at_least(0),
        default=2,
        help="local worker processes (0: in this process); at most the CPU count",
    )
    s.add_argument(
        "--scheduler",
        default=None,
        help="dask scheduler address tcp://HOST:PORT (default: local workers)",
    )
    s.add_argument(
        "--dask-local",
        type=int_at_least(1),
        default=None,
        metavar="K",
        help="start a K-worker dask LocalCluster on loopback, K at most the CPU count "
        "(default: local workers)",
    )


def _add_run_options(s) -> None:
    """What each run flies and keeps, the run function, the folder and the progress bar."""
    s.add_argument(
        "--selectors",
        default=None,
        help="comma list, e.g. ils,oracle,hda, each flying the same runs "
        "(default: the scenario's own selector)",
    )
    s.add_argument(
        "--record",
        choices=("failures", "all", "none"),
        default="failures",
        help="which runs keep their recording DIR/runs/<name>/run.rrd (about 8.6 MB each at "
        "1024 x 768)",
    )
    s.add_argument(
        "--retry-errors",
        action="store_true",
        help="also fly again the runs recorded as sim_error of class 'run' (those that "
        "raised in the run itself; input and infrastructure errors are always flown again)",
    )
    s.add_argument(
        "--run-fn",
        default=DEFAULT_RUN_FN,
        metavar="MODULE:FUNCTION",
        help="the function that flies one run (for tests and custom harnesses)",
    )
    s.add_argument(
        "--out",
        default=None,
        help="campaign folder (default: out/mc-<scenario name, as letters, digits and _.->)",
    )
    s.add_argument("--no-progress", action="store_true", help="no progress bar")


def resume_command(args, out: Path) -> str:
    """The ``lander mc run`` command that resumes the campaign of ``args`` in ``out``."""
    parts = ["lander", "mc", "run", args.scenario]
    for item in args.overrides:
        parts += ["--set", item]
    parts += ["-n", str(args.runs), "--seed", str(args.seed), "--workers", str(args.workers)]
    if args.scheduler:
        parts += ["--scheduler", args.scheduler]
    if args.dask_local:
        parts += ["--dask-local", str(args.dask_local)]
    if args.selectors:
        parts += ["--selectors", args.selectors]
    parts += ["--record", args.record]
    if args.retry_errors:
        parts.append("--retry-errors")
    if args.run_fn != DEFAULT_RUN_FN:
        parts += ["--run-fn", args.run_fn]
    if args.no_progress:
        parts.append("--no-progress")
    parts += ["--out", str(out)]
    return shlex.join(parts)


def cmd_mc(args) -> int:
    """Run or resume a campaign (``mc run``), or rewrite its report (``mc report``)."""
    if args.mc_command == "report":
        from sim.campaign.report import write_report

        d = Path(args.dir)
        if not (d / "campaign.json").is_file():
            raise InputError(str(d), "", "not a campaign folder (no campaign.json)")
        print(f"wrote {write_report(d)}")
        return 0
    from sim.campaign.run import format_summary, run_campaign
    from sim.campaign.signals import CampaignInterrupted
    from sim.campaign.store import campaign_folder_name
    from sim.scenario import load_scenario
    from sim.selectors import SELECTORS

    selectors = [s.strip() for s in args.selectors.split(",")] if args.selectors else None
    for s in selectors or []:
        if s not in SELECTORS:
            raise InputError("--selectors", s, f"unknown selector ({', '.join(SELECTORS)})")
    spec = load_scenario(args.scenario, args.overrides)
    out = Path(args.out) if args.out else Path("out") / campaign_folder_name(spec.name)
    try:
        result = run_campaign(
            spec,
            n_runs=args.runs,
            seed=args.seed,
            out_dir=out,
            workers=args.workers,
            scheduler=args.scheduler,
            dask_local=args.dask_local,
            selectors=selectors,
            run_fn=args.run_fn,
            progress=not args.no_progress and sys.stderr.isatty(),
            record=args.record,
            retry_errors=args.retry_errors,
            scenario_file=args.scenario,
        )
    except CampaignInterrupted as e:
        print(
            f"lander: {e}: {e.recorded} of {e.planned} runs recorded, nothing partial left; "
            f"resume with: {resume_command(args, out)}",
            file=sys.stderr,
        )
        return e.exit_status
    print(format_summary(result))
    print(f"results: {out / 'results.parquet'}, report: {out / 'report.html'}")
    return 0
