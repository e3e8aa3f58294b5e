"""The world and the harness: terrain, lander, camera, closed loop, outcome judging, CLI.

Importing ``sim`` sets ``MUJOCO_GL=egl`` when it is unset or empty, so off-screen
rendering works on headless machines (Mesa's llvmpipe).
"""

import os

if not os.environ.get("MUJOCO_GL"):  # unset or empty: EGL (set but empty fails in MuJoCo)
    os.environ["MUJOCO_GL"] = "egl"
