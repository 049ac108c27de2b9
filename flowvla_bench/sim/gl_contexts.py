"""The process's OpenGL contexts (``mujoco.Renderer``): made and freed here, so that none
outlives its use.

- At interpreter exit the live ones are freed before EGL's own exit hook terminates the
  display; freed after it (an env that was never closed), each prints an EGL traceback.
- When the last one is freed, the EGL display is terminated too (mujoco shares one display
  per process; this package makes every context here). A forked child inherits an
  initialised display whose driver threads did not survive the fork, and its first context
  would hang forever (gymnasium's ``AsyncVectorEnv`` forks by default).
- A child forked while a context is live, or after any under OSMesa (whose driver state
  cannot be torn down), cannot render: making a context there raises, naming the fix.
"""

from __future__ import annotations

import atexit
import os
import sys
from collections.abc import Iterable

import mujoco

from flowvla_bench.sim.gl_backend import GL_PACKAGES

FORKED_AFTER_RENDERING = (
    "this process was forked from one that had rendered, and OpenGL does not survive a fork "
    "(rendering here would hang): close the parent's envs before it forks (enough with EGL, "
    "the default; not with OSMesa), or start the workers with 'forkserver' or 'spawn': "
    "gym.make_vec(..., vectorization_mode='async', vector_kwargs={'context': 'forkserver'}), "
    "SubprocVecEnv(..., start_method='forkserver')")

_live: set[mujoco.Renderer] = set()
_made_any = False  # in this process or the one it was forked from
_forked_after_rendering = False


def new_context(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A ``mujoco.Renderer``; failures name the GL package to install."""
    global _made_any
    if _forked_after_rendering:
        raise RuntimeError(FORKED_AFTER_RENDERING)
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as exc:  # GL context creation fails in many ways; name the fix
        backend = os.environ.get("MUJOCO_GL", "?")
        raise RuntimeError(
            f"could not create a {backend} OpenGL context ({exc}). Install "
            f"{GL_PACKAGES.get(backend, 'a headless GL library')} or set "
            f"MUJOCO_GL=osmesa with {GL_PACKAGES['osmesa']} installed"
        ) from exc
    _live.add(renderer)
    _made_any = True
    # EGL registers its exit hook with the display's first context: ours must come after
    # it, since atexit runs the last registered first
    atexit.unregister(free_all)
    atexit.register(free_all)
    return renderer


def free(renderers: Iterable[mujoco.Renderer]) -> None:
    """Free those of ``renderers`` that are live; the last one terminates the EGL display.
    A forked child never frees what it inherited (its driver state is gone)."""
    for renderer in renderers:
        if renderer in _live:
            _live.discard(renderer)
            renderer.close()
    egl = sys.modules.get("mujoco.egl")
    if not _live and not _forked_after_rendering and egl is not None and \
            egl.EGL_DISPLAY is not None:
        egl.EGL.eglTerminate(egl.EGL_DISPLAY)
        egl.EGL_DISPLAY = None  # the next context initialises a new display


def free_all() -> None:
    free(list(_live))


def _after_fork_in_child() -> None:
    global _forked_after_rendering
    egl = sys.modules.get("mujoco.egl")
    held = egl.EGL_DISPLAY is not None if egl is not None else _made_any
    _forked_after_rendering = _forked_after_rendering or bool(_live) or held
    _live.clear()


os.register_at_fork(after_in_child=_after_fork_in_child)
