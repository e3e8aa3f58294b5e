"""The `lander` command line: version, help text, seeds, and the rendering environment."""

import argparse
import os
import subprocess
import sys
from importlib.metadata import version

import pytest

from sim.cli import build_parser, main


def _subparsers(parser: argparse.ArgumentParser, prefix=("lander",)):
    yield prefix, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _subparsers(sub, (*prefix, name))


def test_version_names_the_installed_package(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"lander {version('lunar-hda-testbed')}"


def test_every_option_has_help_and_shows_its_default():
    seen = 0
    for path, parser in _subparsers(build_parser()):
        text = " ".join(parser.format_help().split())
        for a in parser._actions:
            if not a.option_strings or a.help == argparse.SUPPRESS:
                continue
            if isinstance(a, argparse._HelpAction | argparse._VersionAction):
                continue
            seen += 1
            name = " ".join(path) + " " + a.option_strings[-1]
            assert a.help, f"{name} has no help text"
            if not (a.default is None or a.default is False or a.default == argparse.SUPPRESS):
                assert f"(default: {a.default})" in text, f"{name}: default not shown"
    assert seen > 40  # every command's options were walked


def test_a_negative_seed_is_bad_input_with_one_line_and_nothing_written(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "scenarios/benign.yaml", "--seed", "-1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--seed" in err and "seed" in err, err
    assert not out.exists()


def test_mc_shorthand_and_mc_run_refuse_a_negative_seed_alike(capsys):
    for argv in (["mc", "scenarios/benign.yaml", "--seed", "-1"],
                 ["mc", "run", "scenarios/benign.yaml", "--seed", "-1"]):  # fmt: skip
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--seed" in err, err


def test_an_empty_mujoco_gl_renders_as_if_unset(tmp_path):
    env = {**os.environ, "MUJOCO_GL": ""}
    cmd = [sys.executable, "-m", "sim.cli", "render", "scenarios/benign.yaml",
           "--set", "camera.width_px=160", "--set", "camera.height_px=120",
           "--out", str(tmp_path / "r")]  # fmt: skip
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert (tmp_path / "r" / "rgb.png").is_file()


def test_bench_names_are_the_benchmarks_and_reach_them_with_typed_arguments(monkeypatch):
    from sim import bench
    from sim.cli.bench import BENCH_NAMES

    assert BENCH_NAMES == tuple(bench.BENCHES)
    calls = []
    monkeypatch.setitem(
        bench.BENCHES, "loop", lambda scenario, repeats: calls.append((scenario, repeats)) or 0
    )
    assert main(["bench", "loop", "--scenario", "scenarios/benign.yaml", "--repeats", "3"]) == 0
    assert calls == [("scenarios/benign.yaml", 3)]


def test_shadows_validate_runs_the_validation_and_without_it_prints_help(monkeypatch, capsys):
    from sim.world import shadows

    calls = []
    monkeypatch.setattr(
        shadows, "validate", lambda scenario, azimuths_deg: calls.append((scenario, azimuths_deg))
    )
    assert main(["shadows", "--validate", "--azimuth", "90", "37"]) == 0
    assert calls == [("scenarios/nominal.yaml", [90.0, 37.0])]
    assert main(["shadows"]) == 0
    assert capsys.readouterr().out.startswith("usage: lander shadows") and len(calls) == 1


def test_evaluate_prints_the_metrics_and_refuses_a_folder_without_a_dataset(tmp_path, capsys):
    import json

    from tests.hda.test_network import _tiny_dataset

    assert main(["evaluate", "--data", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "splits.json" in err and "\n" not in err
    _tiny_dataset(tmp_path / "ds")
    assert (
        main(["evaluate", "--data", str(tmp_path / "ds"), "--split", "val", "--no-classical"]) == 0
    )
    res = json.loads(capsys.readouterr().out)
    assert res["split"] == "val" and res["images"] == 1 and set(res) >= {"network", "terrain_seeds"}
    assert "classical" not in res


def test_an_interrupted_training_exits_128_plus_the_signal_and_says_resume(
    tmp_path, monkeypatch, capsys
):
    from hda.train import train as training
    from tests.hda.test_network import _tiny_dataset

    def stopped(*args, **kwargs):
        assert kwargs["resume"] is True and kwargs["steps"] == 4
        raise training.TrainingInterrupted(15, 2, tmp_path / "m.ckpt.pt")

    monkeypatch.setattr(training, "train", stopped)
    _tiny_dataset(tmp_path / "ds")
    argv = ["train", "--data", str(tmp_path / "ds"), "--out", str(tmp_path / "m.onnx")]
    assert main(argv + ["--steps", "4", "--resume"]) == 143
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "interrupted at step 2" in err and "--resume" in err


def test_the_console_script_ends_a_run_at_once_with_its_output_and_files_complete(tmp_path):
    """`lander run` skips the interpreter's teardown (`console_main`; an atexit hook shows
    whether it ran): its outcome line still reaches a pipe and its summary and recording
    are whole. Bad input ends the usual way, exit 2, nothing written."""
    import json

    from sim.harness.replay import check_recording

    def console(marker, *argv):
        script = (
            "import atexit, pathlib, sys\n"
            f"atexit.register(lambda: pathlib.Path({str(marker)!r}).touch())\n"
            f"sys.argv = ['lander', *{list(argv)!r}]\n"
            "from sim.cli.app import console_main\n"
            "console_main()\n"
        )
        return subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, timeout=300
        )

    small = ["--set", "camera.width_px=320", "--set", "camera.height_px=240"]
    p = console(
        tmp_path / "a", "run", "scenarios/benign.yaml", *small, "--out", str(tmp_path / "r")
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert not (tmp_path / "a").exists()  # the teardown (atexit included) was skipped
    assert p.stdout.startswith("LANDED") and p.stdout.endswith("\n")
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["success"] and summary["touchdown"]["time_s"] > 0
    assert check_recording(tmp_path / "r" / "run.rrd") == []
    bad = console(tmp_path / "b", "run", "scenarios/benign.yaml", "--set", "camera.width_px=-1",
                  "--out", str(tmp_path / "bad"))  # fmt: skip
    assert bad.returncode == 2 and "camera.width_px" in bad.stderr
    assert (tmp_path / "b").exists() and not (tmp_path / "bad").exists()
    # Under a profiler (or coverage's tracer) the teardown runs: it writes their data.
    prof = tmp_path / "run.prof"
    cmd = [sys.executable, "-m", "cProfile", "-o", str(prof), "-m", "sim.cli", "run",
           "scenarios/benign.yaml", *small, "--out", str(tmp_path / "p")]  # fmt: skip
    assert subprocess.run(cmd, capture_output=True, timeout=300).returncode == 0
    assert prof.stat().st_size > 0


def test_the_loop_bench_times_the_command_after_a_warm_up_with_a_byte_code_cache(monkeypatch):
    """`lander bench loop` times n commands after one untimed run, each with Python's
    byte-code cache in a temporary folder (written even under PYTHONDONTWRITEBYTECODE)."""
    import subprocess

    from sim import bench

    calls = []
    monkeypatch.setenv("PYTHONDONTWRITEBYTECODE", "1")

    def run(cmd, **kw):  # as a child Python would: the cache written under the prefix
        os.makedirs(kw["env"]["PYTHONPYCACHEPREFIX"], exist_ok=True)
        calls.append((cmd, kw["env"]))

    monkeypatch.setattr(subprocess, "run", run)
    walls, cpus = bench._command_times("scenarios/benign.yaml", 3)
    assert len(walls) == len(cpus) == 3 and len(calls) == 4
    prefixes = {env["PYTHONPYCACHEPREFIX"] for _, env in calls}
    assert len(prefixes) == 1 and not os.path.exists(prefixes.pop())  # removed after
    assert all("PYTHONDONTWRITEBYTECODE" not in env for _, env in calls)
    assert [cmd[3:5] for cmd, _ in calls] == [["run", "scenarios/benign.yaml"]] * 4


def test_the_loop_bench_reads_each_commands_cpu_time(monkeypatch):
    """The CPU seconds `lander bench loop` prints beside each command's wall time are the
    child's own: here each child spins 0.3 s of CPU and sleeps 0.3 s."""
    import subprocess

    from sim import bench

    real_run = subprocess.run
    burn = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.3: pass\n"
    burn += "time.sleep(0.3)"

    def run(cmd, **kw):
        return real_run([sys.executable, "-c", burn], check=True)

    monkeypatch.setattr(subprocess, "run", run)
    walls, cpus = bench._command_times("scenarios/benign.yaml", 2)
    assert all(c >= 0.29 for c in cpus), cpus  # the spin, and not the parent's
    # One thread: the wall time holds the CPU time and the sleep.
    assert all(w >= c + 0.29 for w, c in zip(walls, cpus, strict=True)), (walls, cpus)
