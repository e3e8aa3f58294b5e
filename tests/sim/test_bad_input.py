"""Bad input never becomes work or a success (project issue 19, the input half).

Each case of the corpus is a scenario text or command-line arguments, run as its own
`python -m sim.cli` process: it must exit 2 with exactly one line on stderr, within
5 s and 500 MB (peak RSS, `os.wait4`), and write nothing in ``--out``. An address-space
limit of 4 GB guards the machine should a case ever try to build what it asks for
(importing rerun alone reserves 1.75 GB of address space, so 500 MB cannot be that
limit). Then the good-input side: what the limits must still accept, paths relative to
the scenario's folder, and SIGTERM during a run.
"""

import glob
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from sim.campaign.dispersions import check_dispersion_ranges
from sim.scenario import MAX_YAML_ALIASES, check_budgets, estimate_run, load_scenario

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"
MODEL = ROOT / "hda" / "models" / "hazard_mnv2.onnx"
ADDRESS_SPACE_LIMIT_BYTES = 4 << 30
MAX_RSS_BYTES = 500 << 20
# "Quickly" is checked as the child's CPU time (user + system), which load on a shared
# machine does not inflate the way it does wall time.
MAX_CPU_S = 5.0


def _billion_laughs() -> str:
    text = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    prev = "a"
    for name in "bcdefghi":
        text += f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]\n"
        prev = name
    return text  # 342 bytes, 9^9 = 387 million strings once expanded


ROCK = "    - {x_m: 1, y_m: 2, diameter_m: 0.5}\n"
NETWORK = "hda:\n  selector: hda\n  detector: network\n  model_path: {model}\n"

# (id, scenario text, words the one line must hold). Run with `validate` and with `run`.
SCENARIO_CASES = [
    ("billion_laughs", _billion_laughs(), ["aliases"]),
    (
        "one_alias_too_many",
        "r: &r 1\nseed: [" + ", ".join(["*r"] * (MAX_YAML_ALIASES + 1)) + "]\n",
        ["aliases"],
    ),
    # Refused by our depth limit, or first by PyYAML's own where it has one (6.0.5 does).
    ("deep_nesting", "a: " + "[" * 100_000 + "]" * 100_000 + "\n", ["nest"]),
    ("file_too_big", "terrain:\n  placed_rocks:\n" + ROCK * 200_000, ["bytes"]),
    ("too_many_placed_rocks", "terrain:\n  placed_rocks:\n" + ROCK * 10_001, ["placed_rocks"]),
    ("terrain_1e7_m", "terrain:\n  extent_m: 1.0e7\n", ["terrain.extent_m", "limit"]),
    ("fine_posting_1e-4", "terrain:\n  fine_posting_m: 1.0e-4\n", ["terrain.fine_posting_m"]),
    ("fine_posting_0.03", "terrain:\n  fine_posting_m: 0.03\n", ["terrain.fine_posting_m", "GiB"]),
    ("tiny_rocks", "terrain:\n  rocks: {d_min_m: 1.0e-4}\n", ["terrain.rocks.d_min_m", "rocks"]),
    ("tiny_craters", "terrain:\n  craters: {d_min_m: 1.0e-3}\n", ["terrain.craters.d_min_m"]),
    (
        "huge_placed_rock",
        "terrain:\n  placed_rocks:\n    - {x_m: 0, y_m: 0, diameter_m: 1.0e5}\n",
        ["terrain.placed_rocks", "memory"],
    ),
    (
        "camera_8192_50_frames",
        "camera: {width_px: 8192, height_px: 8192}\nhda: {n_frames: 50}\n",
        ["camera", "memory"],
    ),
    ("physics_dt_1e-9", "sim:\n  physics_dt_s: 1.0e-9\n", ["sim.physics_dt_s", "physics steps"]),
    ("max_time_1e9", "sim:\n  max_time_s: 1.0e9\n", ["sim.max_time_s", "physics steps"]),
    (
        "control_steps",
        "sim: {max_time_s: 1000, physics_dt_s: 0.0005}\nguidance: {control_hz: 2000}\n",
        ["guidance.control_hz", "control steps"],
    ),
    (
        "missing_model",
        NETWORK.format(model="no_such_model.onnx"),
        ["hda.model_path", "not found"],
    ),
    ("model_not_onnx", NETWORK.format(model="junk.onnx"), ["hda.model_path", "cannot load"]),
    ("model_input_multiple_0", NETWORK.format(model="multiple0.onnx"), ["input_multiple"]),
    ("model_dilate_abc", NETWORK.format(model="dilate_abc.onnx"), ["hazard_dilate_px"]),
    ("date_as_name", "name: 2024-01-01\n", ["name"]),
    # Sites out to 118 m, footprints to 123 m: past the 120 m of the fine terrain's truth.
    ("divert_past_truth", "hda:\n  max_divert_m: 118\n", ["hda.max_divert_m", "120 m"]),
]
# Only `lander validate` looks at the dispersions (`lander run` flies the nominal).
VALIDATE_CASES = [
    (
        "dispersion_out_of_range",
        "dispersions:\n  sun_elevation_deg: [50.0, 120.0]\n",
        ["dispersions.sun_elevation_deg", "120"],
    ),
    (
        "dispersion_reversed",
        "dispersions:\n  rock_abundance_k: [0.2, 0.1]\n",
        ["dispersions.rock_abundance_k"],
    ),
]


# Runs the command as its own child and reports that child's peak RSS. Linux carries a
# process's peak RSS across fork and exec (ru_maxrss keeps the forked image's high-water
# mark), so a child forked straight from pytest, grown by the suite to over 1 GB, would
# report pytest's peak, not its own. This probe is small when it forks.
_PROBE = """
import os, resource, sys
limit, report = int(sys.argv[1]), sys.argv[2]
pid = os.fork()
if pid == 0:
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    os.execv(sys.executable, [sys.executable, *sys.argv[3:]])
_, status, usage = os.wait4(pid, 0)
open(report, "w").write(f"{usage.ru_maxrss * 1024} {usage.ru_utime + usage.ru_stime}")
sys.exit(os.waitstatus_to_exitcode(status))
"""


def lander(args, cwd=ROOT, timeout_s=60.0):
    """Run `python -m sim.cli ARGS`; (exit status, stdout, stderr, peak RSS bytes, CPU s)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with (
        tempfile.TemporaryFile("w+") as out,
        tempfile.TemporaryFile("w+") as err,
        tempfile.TemporaryDirectory() as tmp,
    ):
        report = Path(tmp) / "rss"
        cmd = [sys.executable, "-c", _PROBE, str(ADDRESS_SPACE_LIMIT_BYTES), str(report),
               "-m", "sim.cli", *map(str, args)]  # fmt: skip
        proc = subprocess.Popen(
            cmd, cwd=cwd, env=env, stdout=out, stderr=err, start_new_session=True
        )
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)  # the probe and the command it runs
            proc.wait()
            raise
        rss, cpu_s = report.read_text().split()
        out.seek(0)
        err.seek(0)
        return proc.returncode, out.read(), err.read(), int(rss), float(cpu_s)


def assert_refused(result, words, out: Path | None = None):
    code, stdout, stderr, rss, cpu_s = result
    assert code == 2, (code, stderr[-2000:])
    assert stderr.endswith("\n") and stderr.count("\n") == 1, stderr
    assert stderr.startswith("lander: ") and "Traceback" not in stderr
    for word in words:
        assert word in stderr, (word, stderr)
    assert cpu_s < MAX_CPU_S, (cpu_s, stderr)
    assert rss < MAX_RSS_BYTES, (rss / 2**20, stderr)
    if out is not None:
        assert not out.exists(), f"{out} was written"


# Cases whose model file needs the onnx package to be made.
METADATA_MODELS = {
    "model_input_multiple_0": ("multiple0.onnx", "input_multiple", "0"),
    "model_dilate_abc": ("dilate_abc.onnx", "hazard_dilate_px", "abc"),
}


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """A folder of broken hazard models: one that is no ONNX and, with onnx installed,
    the shipped one with bad metadata (`METADATA_MODELS`)."""
    folder = tmp_path_factory.mktemp("models")
    (folder / "junk.onnx").write_bytes(b"not an onnx model\n")
    try:
        import onnx
    except ImportError:
        return folder
    for name, key, value in METADATA_MODELS.values():
        model = onnx.load(str(MODEL))
        (prop,) = (p for p in model.metadata_props if p.key == key)
        prop.value = value
        onnx.save(model, str(folder / name))
    return folder


def _write_case(folder: Path, text: str, name="bad.yaml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("command", ["validate", "run"])
@pytest.mark.parametrize("case,text,words", SCENARIO_CASES, ids=[c[0] for c in SCENARIO_CASES])
def test_bad_scenario_is_refused_in_one_line_fast_small_and_writes_nothing(
    tmp_path, models, command, case, text, words
):
    if case in METADATA_MODELS and not (models / METADATA_MODELS[case][0]).exists():
        pytest.skip("making the model needs onnx (pip install -e '.[train]')")
    folder = tmp_path / "case"
    shutil.copytree(models, folder)  # model paths are relative to the scenario's folder
    scenario = _write_case(folder, text)
    out = tmp_path / "out"
    args = [command, scenario] + (["--out", out] if command == "run" else [])
    assert_refused(lander(args), [str(scenario), *words], out)


@pytest.mark.parametrize("case,text,words", VALIDATE_CASES, ids=[c[0] for c in VALIDATE_CASES])
def test_validate_refuses_impossible_dispersions(tmp_path, case, text, words):
    scenario = _write_case(tmp_path, text)
    assert_refused(lander(["validate", scenario]), words)


def test_a_newline_in_the_file_name_stays_on_one_line(tmp_path):
    scenario = _write_case(tmp_path, "terrain:\n  rockz: {}\n", name="two\nlines.yaml")
    out = tmp_path / "out"
    for args in (["validate", scenario], ["run", scenario, "--out", out]):
        assert_refused(lander(args), ["two\\nlines.yaml", "terrain.rockz"], out)


def test_a_newline_in_the_scenario_name_stays_on_one_line(tmp_path):
    text = 'name: "two\\nlines"\ndispersions:\n  rock_abundance_k: [0.2, 0.1]\n'
    out = tmp_path / "mc"
    result = lander(["mc", "run", _write_case(tmp_path, text), "-n", "1", "--out", out])
    assert_refused(result, ["two\\nlines", "dispersions.rock_abundance_k"], out)


def test_an_override_of_nested_aliases_is_refused(tmp_path):
    levels = ["&a [1,1,1,1,1,1,1,1,1]"]
    for prev, name in zip("abcde", "bcdef", strict=True):
        levels.append(f"&{name} [" + ",".join([f"*{prev}"] * 9) + "]")
    out = tmp_path / "out"
    args = ["run", SCENARIOS / "benign.yaml", "--set", f"x=[{', '.join(levels)}]", "--out", out]
    assert_refused(lander(args), ["--set", "x:", "aliases"], out)


def test_out_at_a_file_or_an_unwritable_folder_is_bad_input(tmp_path):
    existing = tmp_path / "a_file"
    existing.write_text("keep me\n")
    assert_refused(lander(["run", SCENARIOS / "benign.yaml", "--out", existing]), ["--out"])
    assert existing.read_text() == "keep me\n"
    # /proc holds no new folders, whoever asks (root included).
    assert_refused(lander(["run", SCENARIOS / "benign.yaml", "--out", "/proc/self/out"]), ["--out"])
    if os.geteuid() != 0:  # root writes into read-only folders
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(stat.S_IRUSR | stat.S_IXUSR)
        try:
            result = lander(["run", SCENARIOS / "benign.yaml", "--out", locked / "run"])
            assert_refused(result, ["--out", "locked"])
        finally:
            locked.chmod(stat.S_IRWXU)


@pytest.mark.parametrize(
    "args,words",
    [
        (["-n", "1", "--size", "0", "0"], ["--size", "camera.width_px"]),
        (["-n", "1", "--size", "9000", "100"], ["--size", "camera.width_px"]),
        (["-n", "-5"], ["-n", "-5"]),
        (["-n", "4", "--views-per-world", "0"], ["--views-per-world"]),
        (["-n", "4", "--workers", "0"], ["--workers", "0"]),
    ],
    ids=["size_0_0", "size_9000", "n_negative", "views_0", "workers_0"],
)
def test_dataset_arguments_are_checked_before_anything_is_written(tmp_path, args, words):
    out = tmp_path / "dataset"
    assert_refused(lander(["dataset", "--out", out, *args]), words, out)


# --------------------------------------------------------------------------- good input
@pytest.mark.parametrize("name", ["nominal", "benign", "hazardous", "low_sun"])
def test_shipped_scenarios_pass_the_budgets_and_their_dispersions(name):
    path = SCENARIOS / f"{name}.yaml"
    spec = load_scenario(path)
    check_budgets(spec, str(path))
    check_dispersion_ranges(spec)
    est = estimate_run(spec)
    assert est["memory_bytes"] < 1.5e9 and est["physics_steps"] == 75_000


def test_the_limits_still_take_full_placed_lists_and_a_few_aliases(tmp_path):
    text = (
        "name: &name full\ndescription: *name\nterrain:\n  placed_rocks:\n"
        "    - &pad {x_m: 0, y_m: 0, diameter_m: 0.5}\n"
        + ROCK * 9_989
        + "    - *pad\n" * 10
        + "  placed_craters:\n"
        + "    - {x_m: 1, y_m: 2, diameter_m: 5}\n" * 10_000
    )
    code, out, err, _, _ = lander(["validate", _write_case(tmp_path, text)])
    assert code == 0 and "valid scenario 'full'" in out, err


def test_relative_model_paths_are_relative_to_the_scenario_folder(tmp_path):
    folder = tmp_path / "scenarios"
    folder.mkdir()
    shutil.copy(MODEL, folder / "model.onnx")
    scenario = _write_case(folder, NETWORK.format(model="model.onnx"), name="net.yaml")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    code, out, err, _, _ = lander(["validate", scenario], cwd=elsewhere)
    assert code == 0 and "valid scenario" in out, err
    spec = load_scenario(scenario)
    assert spec.hda.model_path == str(folder / "model.onnx")
    # Given on the command line, a path is the working directory's, as any argument.
    code, _, err, _, _ = lander(
        ["validate", scenario, "--set", "hda.model_path=model.onnx"], cwd=elsewhere
    )
    assert code == 2 and "hda.model_path" in err and "not found" in err
    # The shipped model stays the default.
    assert load_scenario(None, ["hda.selector=hda", "hda.detector=network"]).hda.model_path is None


def test_sigterm_stops_a_run_without_leaving_a_partial_recording(tmp_path):
    out = tmp_path / "run"
    args = ["run", SCENARIOS / "benign.yaml", "--out", out,
            "--set", "camera.width_px=320", "--set", "camera.height_px=240"]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim.cli", *map(str, args)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not glob.glob(str(out / "*.partial")) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.02)
    assert glob.glob(str(out / "*.partial")), "the run never started its recording"
    time.sleep(0.5)  # into the flight
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err == "lander: terminated (SIGTERM)\n"
    assert os.listdir(out) == []  # no partial recording, no summary
