"""The cameras an ``rgb`` observation can hold, each as ``<camera>_rgb``."""

from __future__ import annotations

CAMERA_NAMES = ("agentview", "eye_in_hand")


def check_cameras(cameras) -> tuple[str, ...]:
    """``cameras`` as a tuple of distinct names from ``CAMERA_NAMES``, or ``ValueError``."""
    names = (cameras,) if isinstance(cameras, str) else tuple(cameras)
    if not names or len(set(names)) != len(names) or not set(names) <= set(CAMERA_NAMES):
        raise ValueError(f"cameras must be one or more distinct names from {CAMERA_NAMES}, "
                         f"got {cameras!r}")
    return names
