"""`lander run`, `validate`, `schema`, `render` and `replay`: the commands of one scenario
or one run."""

from __future__ import annotations

import json
from pathlib import Path

from sim.cli.common import EXIT_OK, SEED_HELP, add_scenario_args, check_out_dir, load_spec, one_line
from sim.errors import InputError


def cmd_validate(args) -> int:
    """`lander validate SCENARIO`: load and check a scenario, its dispersions included."""
    from sim.campaign.dispersions import check_dispersion_ranges

    spec = load_spec(args)
    try:  # only `lander mc` draws the dispersions (`lander run` ignores them): check here
        check_dispersion_ranges(spec)
    except InputError as e:
        raise InputError(args.scenario, e.key, e.message) from None
    name = one_line(spec.name)
    print(f"{one_line(args.scenario)}: valid scenario '{name}' (sha256 {spec.sha256()[:12]})")
    return EXIT_OK


def cmd_schema(args) -> int:
    """`lander schema`: print the JSON Schema of scenario files."""
    from sim.scenario import json_schema

    print(json.dumps(json_schema(), indent=2))
    return EXIT_OK


def cmd_render(args) -> int:
    """`lander render SCENARIO --out DIR`: the first camera frame with its truth."""
    spec = load_spec(args)  # the input first: bad input costs no heavy import
    out_dir = check_out_dir(args.out)
    from sim.harness.render import render_first_frame

    out = render_first_frame(spec, out_dir)
    print(f"wrote {out}")
    return EXIT_OK


def cmd_run(args) -> int:
    """`lander run SCENARIO`: fly one run, write summary.json and run.rrd."""
    spec = load_spec(args)  # the input first: bad input costs no heavy import
    out_dir = check_out_dir(args.out)
    from sim.harness.runner import outcome_line, run_cli

    summary = run_cli(spec, out_dir, scenario_file=args.scenario)
    print(outcome_line(summary))
    return EXIT_OK


def cmd_replay(args) -> int:
    """`lander replay RUN.rrd`: open a recording in the rerun viewer."""
    from sim.harness.replay import replay

    return replay(
        Path(args.rrd),
        web=args.web,
        web_port=args.web_port,
        grpc_port=args.grpc_port,
        bind=args.bind,
    )


def add_parsers(sub) -> None:
    """Register `run`, `validate`, `schema`, `render` and `replay` on `lander`'s subparsers."""
    s = sub.add_parser("run", help="fly one scenario to touchdown")
    add_scenario_args(s)
    s.add_argument("--seed", type=int, default=None, help=SEED_HELP)
    s.add_argument("--out", default="out/run", help="output folder (summary.json, run.rrd)")
    s.set_defaults(func=cmd_run, quick_exit=True)  # everything it writes is closed

    s = sub.add_parser("validate", help="check a scenario file")
    add_scenario_args(s)
    s.set_defaults(func=cmd_validate)

    s = sub.add_parser("schema", help="print the JSON Schema of scenario files")
    s.set_defaults(func=cmd_schema)

    s = sub.add_parser("render", help="render the first camera frame with its truth")
    add_scenario_args(s)
    s.add_argument("--seed", type=int, default=None, help=SEED_HELP)
    s.add_argument("--out", required=True, help="output folder")
    s.set_defaults(func=cmd_render)

    s = sub.add_parser("replay", help="open a run's recording in the rerun viewer")
    s.add_argument("rrd", help="a run.rrd file")
    s.add_argument(
        "--web", action="store_true", help="serve rerun's web viewer instead of opening one"
    )
    s.add_argument("--web-port", type=int, default=9090, help="web viewer page port (--web)")
    s.add_argument(
        "--grpc-port", type=int, default=9876, help="port the viewer's data comes from (--web)"
    )
    s.add_argument("--bind", default="127.0.0.1", help="address the web viewer listens on (--web)")
    s.set_defaults(func=cmd_replay)
