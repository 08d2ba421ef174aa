"""Offscreen rendering that works headless whatever the import order.

MuJoCo picks its OpenGL backend from MUJOCO_GL once, when `mujoco` is first imported. dsdyn sets
MUJOCO_GL=egl on import, but a script that imports mujoco before dsdyn gets GLFW, which needs a
display. Without a display we switch MuJoCo's classic renderer to EGL (or OSMesa when asked) here,
in this one place, rather than make every caller mind its imports.
"""

from __future__ import annotations

import os

import mujoco
from mujoco.rendering.classic import gl_context

from dsdyn.errors import DsdynError


def _headless_context_class():
    backend = os.environ.get("MUJOCO_GL", "egl").lower()
    if backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco.egl import GLContext
    return GLContext


FAST_OFF = ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_HAZE")


def full_quality(model: mujoco.MjModel) -> None:
    """Switch a model's visual settings from the fast profile to MuJoCo's usual quality."""
    quality = model.vis.quality
    quality.numslices, quality.numstacks, quality.numquads = 28, 16, 4
    quality.shadowsize, quality.offsamples = 4096, 4


def make_renderer(model: mujoco.MjModel, height: int, width: int, fast: bool = True) -> mujoco.Renderer:
    """A `mujoco.Renderer`, on a headless OpenGL context when there is no display.

    `fast` turns off the scene effects DynBench never uses (shadows, reflections, skybox, haze).
    """
    current = getattr(gl_context, "GLContext", None)
    if not os.environ.get("DISPLAY") and (current is None or current.__module__.startswith("mujoco.glfw")):
        gl_context.GLContext = _headless_context_class()
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as exc:  # MuJoCo raises FatalError or a bare Exception from the GL layer
        raise DsdynError(
            f"cannot render offscreen ({exc}); install libegl1 libgl1-mesa-dri libegl-mesa0 "
            "(make setup does this as root) or set MUJOCO_GL=osmesa with libosmesa6"
        ) from exc
    if fast:
        for flag in FAST_OFF:
            renderer.scene.flags[getattr(mujoco.mjtRndFlag, flag)] = 0
    return renderer
