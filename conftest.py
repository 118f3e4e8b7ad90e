"""Root pytest configuration: single-threaded numerics and headless rendering.

These must be set before numpy, torch or mujoco are imported: on two shared cores, torch and the
GP code run several times faster single-threaded, and MuJoCo must render offscreen.
"""

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("MPLBACKEND", "Agg")
