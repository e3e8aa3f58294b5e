"""What every `lander` command shares: exit statuses, one-line errors, the parser class,
the scenario arguments and the output folder check."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from sim.errors import InputError

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT = 0, 1, 2
EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143  # 128 + SIGINT, 128 + SIGTERM

SEED_HELP = "scenario seed (replaces the file's seed; default: the file's)"


def one_line(text: str) -> str:
    """``text`` with control characters (newlines, tabs) escaped: it prints as one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


def print_error(text: str) -> None:
    """Print ``lander: TEXT`` on stderr, as one line."""
    print(f"lander: {one_line(text)}", file=sys.stderr)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: X)`` after each option's help, except where there is none to show."""

    def _get_help_string(self, action):
        default = action.default
        if default is None or default is False or default == argparse.SUPPRESS:
            return action.help
        if not action.option_strings or "%(default)" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line with exit status 2.

    Every option's help shows its default.
    """

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        print_error(message)
        raise SystemExit(EXIT_INPUT)


def int_at_least(low: int, high: int | None = None):
    """An argparse type: an integer >= ``low`` (and <= ``high``), else a one-line usage
    error (exit 2)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"want an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be at most {high}, got {value}")
        return value

    return parse


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    """The ``scenario`` positional and the repeatable ``--set KEY=VALUE``."""
    p.add_argument("scenario", help="scenario YAML file")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key (dotted path; value parsed as YAML)",
    )


def load_spec(args: argparse.Namespace):
    """The scenario of ``args`` (``scenario``, ``overrides`` and, if present, ``seed``)."""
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
