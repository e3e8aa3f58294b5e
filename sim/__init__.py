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

On an x86-64 CPU with AVX2 and FMA it also sets ``OPENBLAS_CORETYPE=Haswell`` when unset,
so numpy's and scipy's OpenBLAS run the same kernels on every such machine: left to choose,
OpenBLAS takes its AVX-512 kernels where the CPU has them, and their last-bit differences
grow, through the guidance and the contacts of a touchdown on a boulder, into touchdown
points 0.7 mm and tilts 0.004 deg apart between an AVX2 and an AVX-512 machine (seen
2026-12-21 in the golden test, `tests/loop/test_golden.py`). It must be set before numpy
is imported: importing ``sim`` first does that (the ``lander`` command, the tests).
"""

import os
import platform


def _same_blas_kernels_on_every_x86() -> None:
    if "OPENBLAS_CORETYPE" in os.environ or platform.machine().lower() not in ("x86_64", "amd64"):
        return
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "").split()
    except OSError:  # not Linux: OpenBLAS chooses
        return
    if "avx2" in flags and "fma" in flags:  # Haswell's kernels need both
        os.environ["OPENBLAS_CORETYPE"] = "Haswell"


if not os.environ.get("MUJOCO_GL"):  # unset or empty: EGL (set but empty fails in MuJoCo)
    os.environ["MUJOCO_GL"] = "egl"
os.environ.setdefault("LP_NUM_THREADS", "1")
_same_blas_kernels_on_every_x86()
