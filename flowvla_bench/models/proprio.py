"""The env's proprio as a model input, shared by FlowVLA and the baselines.

The env gives 8 numbers (eef position, eef axis-angle, the two finger joints). The
axis-angle of a gripper that points down is near pi, so it wraps by 2 pi many times per
demo; ``rot6d`` replaces it with the first two columns of the rotation matrix, which are
continuous there.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

PROPRIO_KEYS = ("ee_pos", "ee_ori", "gripper_states")  # the env's proprio vector, in order
# eef orientation as two rotation-matrix columns, or as the env's axis-angle
PROPRIO_DIMS = {"rot6d": 11, "axis_angle": 8}  # with eef position (3) and fingers (2)
PROPRIO_REPS = tuple(PROPRIO_DIMS)


def proprio_features(proprio: np.ndarray, rep: str) -> np.ndarray:
    """(N, 8) env proprio (eef pos, axis-angle, fingers) -> the model's (N, P) input."""
    proprio = np.asarray(proprio, np.float64)
    if rep == "axis_angle":
        return proprio
    if rep != "rot6d":
        raise ValueError(f"unknown proprio_rep {rep!r}; valid: {', '.join(PROPRIO_REPS)}")
    rot = Rotation.from_rotvec(proprio[:, 3:6]).as_matrix()  # (N, 3, 3)
    return np.concatenate([proprio[:, :3], rot[:, :, 0], rot[:, :, 1], proprio[:, 6:]], 1)
