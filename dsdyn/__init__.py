"""dsdyn: robot manipulation of moving objects (DSDyn-VLA and the DynBench benchmark)."""

import os

# Headless offscreen rendering by default; a user's own MUJOCO_GL (osmesa, glfw) wins.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
