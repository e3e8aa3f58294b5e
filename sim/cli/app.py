"""The `lander` parser and its entry point: dispatch, signals and exit statuses.

Exit status: 0 when the command did its job, 2 for bad input (one line naming the file
and the key), 1 for an internal error, 130 on Ctrl-C and 143 on SIGTERM (both stop the
command as an exception would, so a run's partial recording is removed). Every error is
one line on stderr: control characters in it (a newline in a file name) are escaped.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import traceback
from typing import NoReturn

from sim.cli import bench, mc, relief, runs, ship, sites, train
from sim.cli.common import (
    EXIT_INPUT,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    Parser,
    print_error,
)
from sim.errors import InputError


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread: cleanup runs as for Ctrl-C."""


def _on_sigterm(signum, frame):
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # one is enough: let the cleanup finish
    raise Terminated


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `lander`."""
    p = Parser(prog="lander", description="Closed-loop lunar landing HDA testbed")
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    runs.add_parsers(sub)  # run, validate, schema, render, replay
    bench.add_parsers(sub)  # bench, shadows
    train.add_parsers(sub)  # dataset, train, evaluate, quantize
    ship.add_parsers(sub)  # ship-model
    mc.add_parser(sub)  # mc run, mc report
    sites.add_parser(sub)  # sites
    relief.add_parsers(sub)  # relief-dataset, train-relief
    return p


def console_main() -> NoReturn:
    """The `lander` console script (and ``python -m sim.cli``): `main`, then exit.

    A command that has closed everything it wrote (``quick_exit`` in its defaults:
    `lander run`) and left no thread running ends the process without the
    interpreter's teardown, which only frees memory: the world, the network, the GL
    and solver libraries, about 0.1 s of the main job's wall time. Not under a tracer or
    a profiler (coverage, cProfile), which write their data at exit."""
    global _quick_exit
    _quick_exit = False
    code = main()
    watched = sys.gettrace() is not None or sys.getprofile() is not None
    if _quick_exit and not watched and threading.active_count() == 1:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


_quick_exit = False  # set by `main` when its command asks for it and succeeded


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default: the command line), run the command; its exit status."""
    global _quick_exit
    parser = build_parser()
    # `lander mc SCENARIO` = `lander mc run SCENARIO`
    args = parser.parse_args(mc.expand_shorthand(sys.argv[1:] if argv is None else argv))
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread (an embedding caller): leave signals alone
        previous = None
    try:
        code = int(args.func(args) or 0)
        _quick_exit = code == 0 and getattr(args, "quick_exit", False)
        return code
    except InputError as e:
        print_error(str(e))
        return EXIT_INPUT
    except Terminated:
        print_error("terminated (SIGTERM)")
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print_error("interrupted")
        return EXIT_INTERRUPTED
    except ImportError as e:
        if "pip install" in str(e):  # an optional extra is not installed: say which
            print_error(str(e))
            return EXIT_INTERNAL
        return _internal_error(e)
    except Exception as e:  # noqa: BLE001 - the boundary: report, never a raw traceback dump
        return _internal_error(e)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _internal_error(e: BaseException) -> int:
    print_error(f"internal error: {type(e).__name__}: {e}")
    if _debug():
        traceback.print_exception(e)
    return EXIT_INTERNAL


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("lunar-hda-testbed")
    except PackageNotFoundError:  # pragma: no cover - running from a tree, not installed
        return "unknown (not installed)"


def _debug() -> bool:
    return os.environ.get("LANDER_DEBUG", "") not in ("", "0")
