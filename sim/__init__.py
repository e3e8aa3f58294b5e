"""The world and the harness: terrain, lander, camera, closed loop, outcome judging, CLI.

Importing ``sim`` sets ``MUJOCO_GL=egl`` when it is unset, so off-screen rendering works
on headless machines (Mesa's llvmpipe).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
