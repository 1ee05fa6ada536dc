"""Pick a MuJoCo OpenGL backend before dm_control is imported, and keep physics working without one.

dm_control chooses its backend once, at import. Left alone on a headless machine it tries GLFW
(a warning) and EGL (a segfault without a GPU). With no display and no choice made by the user,
we pick OSMesa where its library is installed and otherwise disable rendering, so physics always
works and ``render()`` fails with a message that says what to install.

Some tasks touch the renderer outside ``render()``: quadruped ``escape`` reads ``physics.contexts``
in ``initialize_episode`` to upload its new terrain to a rendering context if one can exist. With
rendering disabled (by us or by the user's ``MUJOCO_GL``), or a backend whose library is missing,
that read raises and the task cannot even reset. ``allow_headless`` makes a physics report "no
contexts" instead, and remembers why, so ``render_unavailable_error`` can say it at ``render()``.
"""

from __future__ import annotations

import ctypes.util
import os
import weakref
from typing import Any

INSTALL_HINT = (
    "offscreen rendering needs an OpenGL backend: on a headless machine install OSMesa "
    "(Debian: apt-get install libosmesa6) and set MUJOCO_GL=osmesa before importing mbrl_gym"
)

# dm_control's spellings of "no renderer" (dm_control._render.constants.NO_RENDERER).
_DISABLED = ("off", "disable", "disabled", "false", "0")


def choose_gl_backend() -> str | None:
    if "MUJOCO_GL" in os.environ or os.environ.get("DISPLAY"):
        return os.environ.get("MUJOCO_GL")
    backend = "osmesa" if ctypes.util.find_library("OSMesa") else "disable"
    os.environ["MUJOCO_GL"] = backend
    if backend == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return backend


def rendering_disabled() -> bool:
    """True when dm_control has no rendering backend (``MUJOCO_GL`` disables it, or none imported)."""
    from dm_control import _render

    return _render.BACKEND is None or str(_render.BACKEND).lower() in _DISABLED


def allow_headless(physics: Any) -> Any:
    """Let ``physics`` (a dm_control ``Physics``) work without rendering contexts; returns it.

    Where no context can be made, ``physics.contexts`` is None instead of an error (tasks that
    upload to a renderer "if there is one" then skip it) and ``physics.render`` raises the install
    hint. Where a backend works nothing changes.

    The replacements hold ``physics`` weakly and call the class's own methods: a closure over the
    physics stored on the physics is a reference cycle, and a GL context left to the cyclic garbage
    collector is freed after its render thread has been told to exit, so its ``__del__`` waits for
    that thread forever (a hang seen with OSMesa, on the next environment built in the process).
    """
    physics_class = type(physics)
    physics_ref = weakref.ref(physics)

    def make_contexts_or_none() -> None:
        physics = physics_ref()
        if physics is None or getattr(physics, "_render_error", None) is not None:
            return  # tried and failed before: retrying would leak a half-made context each time
        if rendering_disabled():
            physics._render_error = RuntimeError(f"rendering is disabled (MUJOCO_GL={os.environ.get('MUJOCO_GL')})")
            return
        try:
            physics_class._make_rendering_contexts(physics)
        except Exception as error:  # a backend named but not usable (library missing, no display, ...)
            # Kept without its traceback, whose frames hold the physics: stored on the physics, that is a cycle.
            physics._render_error = error.with_traceback(None)

    def render_or_explain(*args: Any, **kwargs: Any) -> Any:
        physics = physics_ref()
        if physics is None:
            raise RuntimeError("this physics has been freed")
        physics.contexts  # noqa: B018  (makes the contexts, or records why it cannot)
        error = render_unavailable_error(physics)
        if error is not None:
            # A raised exception held by a local of the frame it was raised in is a cycle (error -> traceback
            # -> this frame -> error) that would keep the physics for the cyclic GC: drop the local as it goes.
            try:
                raise error
            finally:
                del error
        return physics_class.render(physics, *args, **kwargs)

    physics._render_error = None
    physics._make_rendering_contexts = make_contexts_or_none
    physics.render = render_or_explain
    return physics


def render_unavailable_error(physics: Any) -> RuntimeError | None:
    """The error to raise from ``render()`` where ``physics`` could not make a rendering context, else None."""
    cause = getattr(physics, "_render_error", None)
    if cause is None:
        return None
    error = RuntimeError(f"{INSTALL_HINT} ({type(cause).__name__}: {cause})")
    error.__cause__ = cause
    return error
