"""`lander mc run` / `lander mc report`: subcommands, help texts, bad input (exit 2)."""

from __future__ import annotations

import argparse

import pytest

from sim.campaign.run import run_campaign
from sim.cli import build_parser, main
from sim.cli.mc import expand_shorthand
from sim.scenario import load_scenario

BENIGN = "scenarios/benign.yaml"


def _exit_code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as e:  # argparse's usage errors and --help
        return e.code


def _one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return action.choices


def test_mc_run_and_report_are_subcommands_with_their_own_help(capsys):
    assert _exit_code(["mc", "report", "--help"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: lander mc report") and "campaign folder" in text
    assert "--runs" not in text and "--seed" not in text
    assert _exit_code(["mc", "run", "--help"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: lander mc run") and "--record" in text
    assert _exit_code(["mc", "--help"]) == 0
    assert "run" in capsys.readouterr().out


def test_shorthand_without_run_means_run():
    assert expand_shorthand(["mc", BENIGN, "-n", "2"]) == ["mc", "run", BENIGN, "-n", "2"]
    assert expand_shorthand(["mc", "-n", "2", BENIGN]) == ["mc", "run", "-n", "2", BENIGN]
    for unchanged in (["mc", "run", BENIGN], ["mc", "report", "d"], ["mc"], ["mc", "-h"]):
        assert expand_shorthand(unchanged) == unchanged
    assert expand_shorthand(["run", BENIGN]) == ["run", BENIGN]
    # The expanded form parses as `mc run`.
    args = build_parser().parse_args(expand_shorthand(["mc", BENIGN, "--record", "all"]))
    assert (args.mc_command, args.scenario, args.record, args.runs) == ("run", BENIGN, "all", 20)


@pytest.mark.parametrize(
    "extra, what",
    [
        (["--seed", "-1"], "--seed"),
        (["-n", "0"], "--runs"),
        (["-n", "two"], "--runs"),
        (["-n", "1000001"], "--runs"),
        (["--run-fn", "no_such_module:run"], "no_such_module:run"),
        (["--run-fn", "nocolon"], "nocolon"),
        (["--workers", "-1"], "--workers"),
        (["--dask-local", "0"], "--dask-local"),
        (["--record", "some"], "--record"),
        (["--selectors", "ils,nope"], "--selectors"),
        (["--set", "camera.width_px=-5"], "camera.width_px"),
    ],
)
def test_bad_mc_run_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, extra, what):
    out = tmp_path / "mc"
    assert _exit_code(["mc", "run", BENIGN, "--out", str(out), *extra]) == 2
    captured = capsys.readouterr()
    assert what in _one_line(captured.err) and captured.out == ""
    assert not out.exists()


def test_mc_run_of_a_missing_scenario_exits_2(tmp_path, capsys):
    out = tmp_path / "mc"
    assert _exit_code(["mc", "run", str(tmp_path / "none.yaml"), "--out", str(out)]) == 2
    assert "no such file" in _one_line(capsys.readouterr().err)
    assert not out.exists()


def test_mc_report_rewrites_a_campaigns_report(tmp_path, capsys):
    spec = load_scenario(None, ["name=cli-report"])
    run_campaign(
        spec,
        2,
        0,
        tmp_path,
        workers=0,
        run_fn="tests.sim.campaign.fake_runs:fast_run",
        progress=False,
        report=False,
    )
    assert not (tmp_path / "report.html").exists()
    assert main(["mc", "report", str(tmp_path)]) == 0
    assert "report.html" in capsys.readouterr().out
    assert "cli-report" in (tmp_path / "report.html").read_text()


def test_mc_report_of_a_folder_without_campaign_exits_2(tmp_path, capsys):
    assert main(["mc", "report", str(tmp_path)]) == 2
    assert "not a campaign folder" in _one_line(capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []
    assert _exit_code(["mc", "report"]) == 2
    assert "dir" in _one_line(capsys.readouterr().err)
