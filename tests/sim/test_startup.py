"""What a run imports: the start-up of every run (a campaign worker starts a process per
run) leaves out the libraries that only some runs need."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# rerun (0.4 to 0.7 s to import): only a recorded run; scipy (0.2 to 0.4 s): only DEMs.
_PROBE = """
import json, sys
from sim.harness.runner import run_one
from sim.scenario import load_scenario
before = sorted(m for m in ("rerun", "scipy") if m in sys.modules)
spec = load_scenario("scenarios/nominal.yaml", ["sim.record=false", "camera.width_px=320",
                                                "camera.height_px=240"])
summary = run_one(spec)
after = sorted(m for m in ("rerun", "scipy") if m in sys.modules)
print(json.dumps({"before": before, "after": after, "success": summary["success"]}))
"""


def test_an_unrecorded_procedural_run_imports_neither_rerun_nor_scipy():
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got == {"before": [], "after": [], "success": True}
