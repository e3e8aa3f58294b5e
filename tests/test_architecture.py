"""The layout rules of the code (issue 17), checked on the source itself.

- no module in `sim/` over 500 lines;
- no function over 80 lines outside the training code (`hda/train/`);
- argparse only in the command-line modules (`sim/cli/`): library functions take typed
  arguments, not Namespaces;
- the closed loop's body (`sim.harness.loop.fly`) under 15 lines;
- every test asserts something (or expects an exception, or calls a checker).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "hda", "guidance")
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
MAX_LOOP_BODY_LINES = 15


def _modules(*roots: str):
    for root in roots:
        yield from sorted((ROOT / root).rglob("*.py"))


def _functions(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield node


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def test_no_module_in_sim_over_500_lines():
    long = {
        _rel(p): n
        for p in _modules("sim")
        if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert not long, f"modules over {MAX_MODULE_LINES} lines: {long}"


def test_no_function_over_80_lines_outside_training():
    long = {}
    for p in _modules(*PACKAGES):
        if "hda/train/" in _rel(p):
            continue
        for f in _functions(ast.parse(p.read_text())):
            n = f.end_lineno - f.lineno + 1
            if n > MAX_FUNCTION_LINES:
                long[f"{_rel(p)}:{f.lineno} {f.name}"] = n
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines: {long}"


def test_argparse_only_in_the_command_line_modules():
    users = []
    for p in _modules(*PACKAGES):
        if _rel(p).startswith("sim/cli/"):
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            if any(n == "argparse" or n.startswith("argparse.") for n in names):
                users.append(_rel(p))
    assert not users, f"argparse outside sim/cli/: {sorted(set(users))}"


def test_the_closed_loop_body_reads_in_under_15_lines():
    tree = ast.parse((ROOT / "sim/harness/loop.py").read_text())
    (fly,) = [f for f in _functions(tree) if f.name == "fly"]
    loops = [n for n in ast.walk(fly) if isinstance(n, ast.While | ast.For)]
    assert loops, "fly has no loop"
    body = max(loops, key=lambda n: n.end_lineno - n.lineno)
    n = body.end_lineno - body.lineno  # the lines under the loop statement
    assert n < MAX_LOOP_BODY_LINES, f"the loop body is {n} lines"


_CHECKS = ("assert", "check", "compare", "expect", "require")


def _asserts(fn: ast.FunctionDef) -> bool:
    for node in ast.walk(fn):
        if isinstance(node, ast.Assert):
            return True
        if isinstance(node, ast.Call):
            f = node.func
            name = (
                f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            )
            if name in ("raises", "fail", "warns") or name.startswith(_CHECKS):
                return True
    return False


def test_every_test_asserts():
    silent = []
    for p in _modules("tests"):
        for f in _functions(ast.parse(p.read_text())):
            if f.name.startswith("test_") and not _asserts(f):
                silent.append(f"{_rel(p)}:{f.lineno} {f.name}")
    assert not silent, f"tests that assert nothing: {silent}"


if __name__ == "__main__":
    pytest.main([__file__, "-q"])
