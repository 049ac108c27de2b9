"""Pick a headless OpenGL backend for MuJoCo before mujoco is first imported."""

from __future__ import annotations

import ctypes.util
import os

GL_PACKAGES = {"egl": "libegl1 libegl-mesa0", "osmesa": "libosmesa6"}


def select_gl_backend() -> str:
    """Set MUJOCO_GL (unless the user did): EGL, else OSMesa, else a clear error.

    MuJoCo binds its GL backend when ``mujoco`` is imported, so ``flowvla_bench/__init__``
    calls this first; a process that imported mujoco earlier must set MUJOCO_GL itself.
    """
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
    raise RuntimeError(
        "no headless OpenGL found: install EGL (apt-get install "
        f"{GL_PACKAGES['egl']}) or OSMesa (apt-get install {GL_PACKAGES['osmesa']})"
    )
