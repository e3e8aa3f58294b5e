"""The testbed around the flight software: `sim.world` (terrain, MuJoCo, camera, truth),
`sim.harness` (the closed loop, one run, the judge, recording), `sim.campaign` (Monte
Carlo), the scenario files (`sim.scenario`) and the `lander` command line (`sim.cli`).

Importing ``sim`` sets ``MUJOCO_GL=egl`` when it is unset or empty, so off-screen
rendering works on headless machines (Mesa's llvmpipe).
"""

import os

if not os.environ.get("MUJOCO_GL"):  # unset or empty: EGL (set but empty fails in MuJoCo)
    os.environ["MUJOCO_GL"] = "egl"
