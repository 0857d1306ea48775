"""The teleoperation worker: vectorized MuJoCo slots, rendering and encoding, the tick loop.

A worker renders headless, and MuJoCo picks its GL platform (and EGL device) once, when it is first
imported: set them here, so every entry point gets them. MUJOCO_GL defaults to COBALT_RENDER, else
EGL (Mesa's llvmpipe on a CPU node, the driver's EGL on a GPU node); MUJOCO_EGL_DEVICE_ID to the
pool's COBALT_GPU_INDEX. Explicit MUJOCO_* values win (`worker.backends.gl_env`).
"""

import os

from worker.backends import gl_env

for _name, _value in gl_env(os.environ).items():
    os.environ.setdefault(_name, _value)
