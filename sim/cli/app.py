"""The `lander` command line (DESIGN.md section 6). A thin layer over the package.

Exit status: 0 when the command did its job, 2 for bad input (one line naming the file
and the key), 1 for an internal error, 130 on Ctrl-C and 143 on SIGTERM (both stop the
command as an exception would, so a run's partial recording is removed). Every error is
one line on stderr: control characters in it (a newline in a file name) are escaped.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import traceback
from pathlib import Path

from sim.errors import InputError

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT = 0, 1, 2
EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143  # 128 + SIGINT, 128 + SIGTERM


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread: cleanup runs as for Ctrl-C."""


def _on_sigterm(signum, frame):
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # one is enough: let the cleanup finish
    raise Terminated


def one_line(text: str) -> str:
    """``text`` with control characters (newlines, tabs) escaped: it prints as one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


def _error(text: str) -> None:
    print(f"lander: {one_line(text)}", file=sys.stderr)


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: X)`` after each option's help, except where there is none to show."""

    def _get_help_string(self, action):
        default = action.default
        if default is None or default is False or default == argparse.SUPPRESS:
            return action.help
        if not action.option_strings or "%(default)" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line with exit status 2.

    Every option's help shows its default.
    """

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        _error(message)
        raise SystemExit(EXIT_INPUT)


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario YAML file")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key (dotted path; value parsed as YAML)",
    )


def _load(args):
    from sim.scenario import load_scenario

    return load_scenario(args.scenario, args.overrides, seed=getattr(args, "seed", None))


def check_out_dir(path: str | Path, option: str = "--out") -> Path:
    """Make the output folder, or refuse it as bad input (exit 2, one line).

    Refused: an existing file, or a folder this process cannot make or write into.
    Call it after every other check of the input, just before the work starts.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(option, "", f"{out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as e:
        raise InputError(option, "", f"cannot write into {out}: {e.strerror or e}") from None
    return out


# --------------------------------------------------------------------------- commands
def cmd_validate(args) -> int:
    from sim.campaign.dispersions import check_dispersion_ranges

    spec = _load(args)
    try:  # only `lander mc` draws the dispersions (`lander run` ignores them): check here
        check_dispersion_ranges(spec)
    except InputError as e:
        raise InputError(args.scenario, e.key, e.message) from None
    name = one_line(spec.name)
    print(f"{one_line(args.scenario)}: valid scenario '{name}' (sha256 {spec.sha256()[:12]})")
    return EXIT_OK


def cmd_schema(args) -> int:
    from sim.scenario import json_schema

    print(json.dumps(json_schema(), indent=2))
    return EXIT_OK


def cmd_render(args) -> int:
    spec = _load(args)  # the input first: bad input costs no heavy import
    out_dir = check_out_dir(args.out)
    from sim.harness.render import render_first_frame

    out = render_first_frame(spec, out_dir)
    print(f"wrote {out}")
    return EXIT_OK


def cmd_run(args) -> int:
    spec = _load(args)  # the input first: bad input costs no heavy import
    out_dir = check_out_dir(args.out)
    from sim.harness.runner import outcome_line, run_cli

    summary = run_cli(spec, out_dir, scenario_file=args.scenario)
    print(outcome_line(summary))
    return EXIT_OK


def cmd_bench(args) -> int:
    from sim import bench

    return bench.main(args)


def cmd_replay(args) -> int:
    from sim.harness.recording import replay

    return replay(
        Path(args.rrd),
        web=args.web,
        web_port=args.web_port,
        grpc_port=args.grpc_port,
        bind=args.bind,
    )


def cmd_mc(args) -> int:
    from sim.mc_cli import main as mc_main

    return mc_main(args)


def cmd_dataset(args) -> int:
    from sim.dataset import check_arguments, generate

    size = tuple(args.size)
    check_arguments(args.n, args.scenario, args.views_per_world, args.base_seed, size)
    check_out_dir(args.out)
    splits = generate(
        Path(args.out),
        args.n,
        args.scenario,
        args.views_per_world,
        args.base_seed,
        size=size,
    )
    counts = ", ".join(f"{k} {len(v['images'])}" for k, v in splits.items())
    print(f"wrote {args.out}: {counts} images")
    return EXIT_OK


def cmd_train(args) -> int:
    from hda.train.train import run as train_run

    return train_run(args)


def cmd_ship_model(args) -> int:
    from sim.ship_model import run as ship_run

    return ship_run(args)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `lander`."""
    p = _Parser(prog="lander", description="Closed-loop lunar landing HDA testbed")
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("run", help="fly one scenario to touchdown")
    _scenario_args(s)
    s.add_argument("--seed", type=int, default=None, help=_SEED_HELP)
    s.add_argument("--out", default="out/run", help="output folder (summary.json, run.rrd)")
    s.set_defaults(func=cmd_run)

    s = sub.add_parser("validate", help="check a scenario file")
    _scenario_args(s)
    s.set_defaults(func=cmd_validate)

    s = sub.add_parser("schema", help="print the JSON Schema of scenario files")
    s.set_defaults(func=cmd_schema)

    s = sub.add_parser("render", help="render the first camera frame with its truth")
    _scenario_args(s)
    s.add_argument("--seed", type=int, default=None, help=_SEED_HELP)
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

    s = sub.add_parser("bench", help="benchmarks (numbers for README.md)")
    s.add_argument(
        "what", choices=["render", "guidance", "hda", "loop", "mc"], help="what to measure"
    )
    s.add_argument("--scenario", default=None, help="scenario (default scenarios/nominal.yaml)")
    s.add_argument("--repeats", type=int, default=None, help="repetitions (bench-specific)")
    s.set_defaults(func=cmd_bench)

    s = sub.add_parser("dataset", help="render hazard-network training images with truth")
    s.add_argument("--out", required=True, help="dataset folder")
    s.add_argument("-n", type=int, required=True, help="number of images")
    s.add_argument("--scenario", default=None, help="base scenario (default: embedded defaults)")
    s.add_argument("--views-per-world", type=int, default=4, help="viewpoints per terrain")
    s.add_argument("--base-seed", type=int, default=1000, help="first terrain seed")
    s.add_argument(
        "--size",
        type=int,
        nargs=2,
        default=(1024, 768),
        metavar=("W", "H"),
        help="image size (intrinsics scale with it)",
    )
    s.set_defaults(func=cmd_dataset)

    s = sub.add_parser("train", help="train the hazard network and export it to ONNX")
    from hda.train.train import add_arguments as _train_args

    _train_args(s)
    s.set_defaults(func=cmd_train)

    s = sub.add_parser(
        "ship-model", help="calibrate, evaluate and ship a trained model with its card"
    )
    from sim.ship_model import add_arguments as _ship_args

    _ship_args(s)
    s.set_defaults(func=cmd_ship_model)

    try:
        from sim.mc_cli import add_parser as add_mc
    except ImportError:  # pragma: no cover - only while the module is missing
        add_mc = None
    if add_mc is not None:
        add_mc(sub, _scenario_args, cmd_mc)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `lander` console script."""
    from sim.mc_cli import expand_shorthand  # `lander mc SCENARIO` = `lander mc run SCENARIO`

    parser = build_parser()
    args = parser.parse_args(expand_shorthand(sys.argv[1:] if argv is None else argv))
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread (an embedding caller): leave signals alone
        previous = None
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        _error(str(e))
        return EXIT_INPUT
    except Terminated:
        _error("terminated (SIGTERM)")
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        _error("interrupted")
        return EXIT_INTERRUPTED
    except ImportError as e:
        if "pip install" in str(e):  # an optional extra is not installed: say which
            _error(str(e))
            return EXIT_INTERNAL
        return _internal_error(e)
    except Exception as e:  # noqa: BLE001 - the boundary: report, never a raw traceback dump
        return _internal_error(e)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _internal_error(e: BaseException) -> int:
    _error(f"internal error: {type(e).__name__}: {e}")
    if _debug():
        traceback.print_exception(e)
    return EXIT_INTERNAL


_SEED_HELP = "scenario seed (replaces the file's seed; default: the file's)"


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("lunar-hda-testbed")
    except PackageNotFoundError:  # pragma: no cover - running from a tree, not installed
        return "unknown (not installed)"


def _debug() -> bool:
    return os.environ.get("LANDER_DEBUG", "") not in ("", "0")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
