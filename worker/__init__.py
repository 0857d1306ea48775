"""The teleoperation worker: vectorized MuJoCo slots, rendering and encoding, the tick loop.

A worker renders headless, and MuJoCo picks its GL backend once, when it is first imported: default
it to EGL here (Mesa's llvmpipe on a CPU node, the driver's EGL on a GPU node) so every entry point
gets it. An explicit MUJOCO_GL (e.g. osmesa) wins.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
