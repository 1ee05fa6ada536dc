"""Pick a MuJoCo OpenGL backend before dm_control is imported.

dm_control chooses its backend once, at import. Left alone on a headless machine it tries GLFW
(a warning) and EGL (a segfault without a GPU). With no display and no choice made by the user,
we pick OSMesa where its library is installed and otherwise disable rendering, so physics always
works and ``render()`` fails with a message that says what to install.
"""

from __future__ import annotations

import ctypes.util
import os


def choose_gl_backend() -> str | None:
    if "MUJOCO_GL" in os.environ or os.environ.get("DISPLAY"):
        return os.environ.get("MUJOCO_GL")
    backend = "osmesa" if ctypes.util.find_library("OSMesa") else "disable"
    os.environ["MUJOCO_GL"] = backend
    if backend == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return backend
