"""Exact simulator flow: analytic displacements, camera conventions, static and occluded pixels."""

import mujoco
import numpy as np
import pytest

from flowvla_bench.sim.flow import (
    VALID,
    VISIBLE,
    capture,
    exact_flow,
    focal,
    project,
)
from flowvla_bench.sim.rendering import SceneRenderer

H = W = 128
CAM_Z = 1.2  # the top-down camera's height
BOX_HALF = 0.05
BOX_TOP = 2 * BOX_HALF
# Top-down camera: camera x = world x, camera y = world y, looking down world -z.
XML = f"""
<mujoco>
  <visual><global offwidth="{W}" offheight="{H}"/></visual>
  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="1 1 0.1" rgba="0.6 0.6 0.6 1" group="1"/>
    <camera name="top" pos="0 0 {CAM_Z}" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <camera name="oblique" pos="0.7 -0.5 0.8" xyaxes="0.58 0.81 0 -0.45 0.32 0.83" fovy="50"/>
    <body name="box" pos="0.03 -0.02 {BOX_HALF}">
      <freejoint name="box_free"/>
      <geom name="box_geom" type="box" size="{BOX_HALF} {BOX_HALF} {BOX_HALF}"
            rgba="0.8 0.2 0.2 1" group="1"/>
    </body>
    <body name="marker" pos="0.12 0.09 0.3" mocap="true">
      <geom name="marker_geom" type="sphere" size="0.012" rgba="0 0 1 1" group="1"
            contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def sim():
    model = mujoco.MjModel.from_xml_string(XML)
    data = mujoco.MjData(model)
    renderer = SceneRenderer(model, data, H, W, robot_mesh="full")
    yield model, data, renderer
    renderer.close()


def _pair(sim, camera, move):
    """Capture, move the box (qpos edit + forward), capture again, restore."""
    model, data, renderer = sim
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    f0 = capture(renderer, camera)
    qpos0 = data.qpos.copy()
    move(data.qpos)
    mujoco.mj_forward(model, data)
    f1 = capture(renderer, camera)
    data.qpos[:] = qpos0
    return f0, f1, model.body("box").id


def _top_face(f0, box):
    """Pixels of the box's top face: the box drawn at the top face's analytic depth."""
    return (f0.body == box) & (np.abs(f0.depth - (CAM_Z - BOX_TOP)) < 1e-4)


@pytest.mark.parametrize("delta", [(0.02, 0.0, 0.0), (0.0, -0.015, 0.0), (0.01, 0.012, 0.03)])
def test_translated_box_flow_equals_analytic_displacement(sim, delta):
    def move(qpos):
        qpos[:3] += delta

    f0, f1, box = _pair(sim, "top", move)
    flow, mask = exact_flow(f0, f1)
    top = _top_face(f0, box)
    assert top.sum() > 100, "the box's top face should cover many pixels"
    f, d = focal(45, H), CAM_Z - BOX_TOP
    rows, cols = np.mgrid[0:H, 0:W]
    cx = cy = H / 2 - 0.5
    dx, dy, dz = delta
    # top face pixel -> world x = (c - cx) d / f, y = -(r - cy) d / f; after the move the
    # point is at (x + dx, y + dy) and its depth is d - dz
    expected_u = ((cols - cx) * d + f * dx) / (d - dz) - (cols - cx)
    expected_v = ((rows - cy) * d - f * dy) / (d - dz) - (rows - cy)
    err = np.hypot(flow[..., 0] - expected_u, flow[..., 1] - expected_v)[top]
    assert err.max() < 0.1, f"exact flow off the analytic displacement by {err.max():.3f} px"
    assert np.all(mask[top] & VALID)


def test_rotated_box_flow_equals_analytic_rotation(sim):
    angle = np.deg2rad(10)

    def move(qpos):
        qpos[3:7] = [np.cos(angle / 2), 0, 0, np.sin(angle / 2)]

    f0, f1, box = _pair(sim, "top", move)
    flow, _ = exact_flow(f0, f1)
    top = _top_face(f0, box)
    f, d = focal(45, H), CAM_Z - BOX_TOP
    rows, cols = np.mgrid[0:H, 0:W]
    c = H / 2 - 0.5
    x, y = (cols - c) * d / f - 0.03, -(rows - c) * d / f + 0.02  # relative to the box centre
    x1 = np.cos(angle) * x - np.sin(angle) * y + 0.03
    y1 = np.sin(angle) * x + np.cos(angle) * y - 0.02
    expected = np.stack([x1 * f / d + c - cols, -y1 * f / d + c - rows], -1)
    err = np.linalg.norm(flow - expected, axis=-1)[top]
    assert err.max() < 0.1, f"rotation flow off by {err.max():.3f} px"


def test_moving_right_in_the_world_moves_right_in_the_upright_image(sim):
    f0, f1, box = _pair(sim, "top", lambda q: q.__setitem__(0, q[0] + 0.02))  # +x = image right
    flow, _ = exact_flow(f0, f1)
    top = _top_face(f0, box)
    assert flow[top][:, 0].mean() > 1.0 and abs(flow[top][:, 1].mean()) < 0.05
    f0, f1, box = _pair(sim, "top", lambda q: q.__setitem__(1, q[1] + 0.02))  # +y = image up
    flow, _ = exact_flow(f0, f1)
    assert flow[_top_face(f0, box)][:, 1].mean() < -1.0


def test_static_bodies_get_exactly_zero_flow(sim):
    f0, f1, box = _pair(sim, "oblique", lambda q: q.__setitem__(0, q[0] + 0.03))
    flow, mask = exact_flow(f0, f1)
    floor = f0.body == 0
    assert floor.sum() > 1000
    assert np.all(flow[floor] == 0.0), "the floor does not move: its flow must be exactly 0"
    assert np.all(mask[f0.body < 0] == 0), "background pixels have no flow"
    moving = f0.body == box
    assert np.abs(flow[moving]).max() > 1.0


def test_projection_matches_where_mujoco_draws_a_point(sim):
    model, data, renderer = sim
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    marker = model.body("marker").id
    for camera in ("top", "oblique"):
        frame = capture(renderer, camera)
        drawn = np.argwhere(frame.body == marker)
        assert len(drawn) >= 3, f"the marker should be visible from {camera}"
        centroid = drawn.mean(axis=0)[::-1]  # (col, row)
        px, _ = project(data.xpos[marker], frame.cam_pos, frame.cam_mat, frame.fovy, H, W)
        assert np.linalg.norm(px - centroid) < 0.35, (
            f"{camera}: projected {px}, drawn at {centroid}: fovy, axes or pixel centres wrong")


def test_flow_warps_the_box_onto_itself_and_marks_disocclusion(sim):
    f0, f1, box = _pair(sim, "oblique", lambda q: q.__setitem__(slice(0, 2), q[:2] + 0.04))
    flow, mask = exact_flow(f0, f1)
    sel = (f0.body == box) & (mask == VALID | VISIBLE)
    r, c = np.nonzero(sel)
    r1 = np.rint(r + flow[sel][:, 1]).astype(int).clip(0, H - 1)
    c1 = np.rint(c + flow[sel][:, 0]).astype(int).clip(0, W - 1)
    assert (f1.body[r1, c1] == box).mean() > 0.97, "visible box pixels must land on the box"
    # Floor pixels the box covers at t+1 are hidden: valid but not visible.
    covered = (f0.body == 0) & (f1.body == box)
    assert covered.sum() > 20
    assert np.all(mask[covered] == VALID)
