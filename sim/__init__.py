"""The testbed around the flight software: `sim.world` (terrain, MuJoCo, camera, truth),
`sim.harness` (the closed loop, one run, the judge, recording), `sim.campaign` (Monte
Carlo), the scenario files (`sim.scenario`) and the `lander` command line (`sim.cli`).

Importing ``sim`` sets ``MUJOCO_GL=egl`` when it is unset or empty, so off-screen
rendering works on headless machines (Mesa's llvmpipe), and ``LP_NUM_THREADS=1`` when it
is unset: the camera already renders on a thread of its own beside the loop, and
llvmpipe's extra raster threads only competed with the loop (`lander bench loop`,
2026-12-18: 5.19 -> 5.03 s and 4.89 -> 4.70 s recorded, in two pairs of 5-run medians).
A frame is vertex-bound at 1024 x 768 (262 against 277 ms); at 2592 x 1944 it is slower
(557 against 448 ms). Set it to render with more threads.
"""

import os

if not os.environ.get("MUJOCO_GL"):  # unset or empty: EGL (set but empty fails in MuJoCo)
    os.environ["MUJOCO_GL"] = "egl"
os.environ.setdefault("LP_NUM_THREADS", "1")
