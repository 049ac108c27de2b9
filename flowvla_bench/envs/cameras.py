"""The cameras an ``rgb`` observation can hold, each as ``<camera>_rgb``."""

from __future__ import annotations

from numbers import Integral

CAMERA_NAMES = ("agentview", "eye_in_hand")
MAX_CAMERA_SIZE = 480  # the scenes' offscreen framebuffer is MuJoCo's default, 640 x 480


def check_cameras(cameras) -> tuple[str, ...]:
    """``cameras`` as a tuple of distinct names from ``CAMERA_NAMES``, or ``ValueError``."""
    names = (cameras,) if isinstance(cameras, str) else tuple(cameras)
    if not names or len(set(names)) != len(names) or not set(names) <= set(CAMERA_NAMES):
        raise ValueError(f"cameras must be one or more distinct names from {CAMERA_NAMES}, "
                         f"got {cameras!r}")
    return names


def check_camera_size(size) -> None:
    """``ValueError`` unless ``size`` is an int that the offscreen framebuffer can hold."""
    if isinstance(size, bool) or not isinstance(size, Integral) or \
            not 1 <= size <= MAX_CAMERA_SIZE:
        raise ValueError(f"camera_size must be an int in 1..{MAX_CAMERA_SIZE} (the offscreen "
                         f"framebuffer's height), got {size!r}")
