"""Exact optical flow from the simulator: depth, per-pixel bodies and rigid body motion.

For a keyframe pair ``(v_t, v_{t+1})`` each pixel of ``v_t`` is back-projected to the 3D
point its depth gives, moved with the rigid motion of the body drawn there, and projected
with the same camera at its pose at ``t+1`` (a wrist camera moves with the hand). The
displacement is the flow. Static bodies seen by a static camera get exactly zero.

Conventions (the ones the images use):

- images are upright (row 0 at the top), as ``mujoco.Renderer`` returns them;
- flow is ``(u, v)`` in pixels, ``u`` to the right (columns), ``v`` down (rows), as in
  OpenCV and RAFT, so ``v_t[r, c]`` moves to ``v_{t+1}[r + v, c + u]``;
- a MuJoCo camera looks down its ``-z`` axis with ``x`` right and ``y`` up; ``fovy`` is
  the vertical field of view in degrees and pixels are square, so
  ``f = (H / 2) / tan(fovy / 2)`` for both axes and pixel ``(r, c)`` has its centre at
  ``c = W/2 - 1/2 + f x/z``, ``r = H/2 - 1/2 - f y/z`` (``z`` the depth along the view axis).

The mask (uint8 flags) says where the flow can be trusted: ``VALID`` where geometry is
drawn and the moved point lands inside the image in front of the camera, and ``VISIBLE``
where, in addition, the moved point is not hidden at ``t+1`` (its depth matches what the
camera sees there). ``mask == VALID | VISIBLE`` is the usual evaluation region.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

VALID, VISIBLE = 1, 2
# A moved point is visible at t+1 if the nearest pixel there sees its body at a depth this
# close to it (m): 1 cm plus 1% of the depth covers slanted surfaces at 128x128.
VISIBLE_TOL_ABS, VISIBLE_TOL_REL = 0.01, 0.01


@dataclass
class CameraFrame:
    """What one camera saw at one instant, and where every body was."""

    depth: np.ndarray  # (H, W) float32, m along the view axis; inf where nothing is drawn
    body: np.ndarray  # (H, W) int32 body id; -1 background
    cam_pos: np.ndarray  # (3,) camera position, world
    cam_mat: np.ndarray  # (3, 3) camera axes (columns x right, y up, z backward), world
    fovy: float  # degrees
    body_pos: np.ndarray  # (nbody, 3)
    body_mat: np.ndarray  # (nbody, 3, 3)

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape


def camera_id(model: mujoco.MjModel, camera: str) -> int:
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam < 0:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
        raise ValueError(f"unknown camera {camera!r}; the model has: {', '.join(map(str, names))}")
    if np.any(model.cam_sensorsize[cam] > 0):
        raise ValueError(f"camera {camera!r} uses sensor-size intrinsics; only fovy cameras "
                         "are supported")
    return cam


def capture(renderer, camera: str) -> CameraFrame:
    """Depth, bodies, camera pose and body poses from a ``SceneRenderer`` at the current state.

    The caller has run ``mj_forward`` (or restored a state and called ``sim.forward()``).
    """
    model, data = renderer.model, renderer.data
    cam = camera_id(model, camera)
    depth, body = renderer.render_depth_and_bodies(camera)
    return CameraFrame(depth, body, data.cam_xpos[cam].copy(),
                       data.cam_xmat[cam].reshape(3, 3).copy(), float(model.cam_fovy[cam]),
                       data.xpos.copy(), data.xmat.reshape(-1, 3, 3).copy())


def focal(fovy: float, height: int) -> float:
    return 0.5 * height / np.tan(np.deg2rad(fovy) / 2)


def backproject(frame: CameraFrame) -> np.ndarray:
    """World point (H, W, 3) of every pixel; inf where nothing is drawn."""
    h, w = frame.shape
    f = focal(frame.fovy, h)
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    drawn = np.isfinite(frame.depth)
    z = np.where(drawn, frame.depth, 0.0).astype(np.float64)
    local = np.stack([(cols - (w / 2 - 0.5)) / f * z, -(rows - (h / 2 - 0.5)) / f * z, -z], -1)
    points = local @ frame.cam_mat.T + frame.cam_pos
    points[~drawn] = np.inf
    return points


def project(points: np.ndarray, cam_pos: np.ndarray, cam_mat: np.ndarray, fovy: float,
            height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(..., 2)`` as (column, row) and depth along the view axis."""
    local = (points - cam_pos) @ cam_mat
    z = -local[..., 2]
    f = focal(fovy, height)
    with np.errstate(divide="ignore", invalid="ignore"):
        cols = width / 2 - 0.5 + f * local[..., 0] / z
        rows = height / 2 - 0.5 - f * local[..., 1] / z
    return np.stack([cols, rows], -1), z


def move_with_bodies(points: np.ndarray, body: np.ndarray, f0: CameraFrame,
                     f1: CameraFrame) -> np.ndarray:
    """Carry each point rigidly with its body from the poses of ``f0`` to those of ``f1``."""
    moved = points.copy()
    drawn = body >= 0
    ids = np.unique(body[drawn])
    for b in ids:
        p0, r0, p1, r1 = f0.body_pos[b], f0.body_mat[b], f1.body_pos[b], f1.body_mat[b]
        if np.array_equal(p0, p1) and np.array_equal(r0, r1):
            continue  # static: keep the point bit for bit, so its flow is exactly zero
        sel = body == b
        # X' = R1 R0^T (X - p0) + p1; rows are points, so multiply by the transposes
        moved[sel] = (points[sel] - p0) @ r0 @ r1.T + p1
    return moved


def exact_flow(f0: CameraFrame, f1: CameraFrame) -> tuple[np.ndarray, np.ndarray]:
    """Forward flow ``(H, W, 2)`` float32 from ``f0`` to ``f1`` and its uint8 mask."""
    if f0.shape != f1.shape:
        raise ValueError(f"frames differ in size: {f0.shape} vs {f1.shape}")
    h, w = f0.shape
    drawn = f0.body >= 0
    points = backproject(f0)
    points[~drawn] = 0.0  # background has no 3D point; its flow is masked invalid below
    moved = move_with_bodies(points, f0.body, f0, f1)
    px0, _ = project(points, f0.cam_pos, f0.cam_mat, f0.fovy, h, w)
    px1, z1 = project(moved, f1.cam_pos, f1.cam_mat, f1.fovy, h, w)
    flow = px1 - px0
    inside = ((px1[..., 0] > -0.5) & (px1[..., 0] < w - 0.5) & (px1[..., 1] > -0.5)
              & (px1[..., 1] < h - 0.5) & (z1 > 0))
    valid = drawn & inside & np.all(np.isfinite(flow), axis=-1)
    flow[~valid] = 0.0
    mask = valid.astype(np.uint8) * VALID
    mask[valid & _visible(px1, z1, f0.body, f1, valid)] |= VISIBLE
    return flow.astype(np.float32), mask


def _visible(px: np.ndarray, z: np.ndarray, body: np.ndarray, f1: CameraFrame,
             valid: np.ndarray) -> np.ndarray:
    """True where the pixel nearest ``px`` sees, at t+1, the point's own body at the point's
    depth ``z``. Another body in front (occlusion) or a farther surface of the same body
    both fail; so do silhouette edges, which keeps the mask conservative."""
    h, w = f1.shape
    tol = VISIBLE_TOL_ABS + VISIBLE_TOL_REL * np.where(valid, z, 0.0)
    c = np.clip(np.rint(np.where(valid, px[..., 0], 0.0)).astype(np.int64), 0, w - 1)
    r = np.clip(np.rint(np.where(valid, px[..., 1], 0.0)).astype(np.int64), 0, h - 1)
    return (f1.body[r, c] == body) & (np.abs(f1.depth[r, c] - z) <= tol)


def end_point_error(estimate: np.ndarray, reference: np.ndarray, where: np.ndarray) -> float:
    """Mean Euclidean distance between two flows over a boolean region (nan if empty)."""
    if not where.any():
        return float("nan")
    return float(np.linalg.norm(estimate[where] - reference[where], axis=-1).mean())
