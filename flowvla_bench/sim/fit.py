"""Stand-in objects fitted to a task's table layout.

LIBERO's own files pack their table regions for LIBERO's scanned objects, several of them
smaller than our stand-ins (LIBERO's plate is about 15 cm across, ours 18 cm): in its
libero_spatial files our plate cannot lie between the bowl's and the ramekin's regions, in
libero_goal it leans on the cabinet. ``fit_scales`` shrinks exactly the objects that do not
fit, uniformly and just enough. A layout where everything fits (every task under ``tasks/``)
gets no scale at all, so its model and its init-state digest are what they were.

Only objects placed ``On`` a table region of one range are fitted (a region of several ranges
is a grid of spots, ``episode_grid``), against two rules:

* two of them: their footprints (robosuite's ``horizontal_radius``) must fit between their
  regions' centres, as robosuite's sampler keeps them apart (it then finds spots for both);
* one and a fixture: its footprint must clear the fixture's (closed drawers and handles
  included) from anywhere in its region, as nothing keeps sampled spots off a fixture.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from flowvla_bench.sim.bddl import TABLE, Region, TaskSpec

MIN_SCALE = 0.5  # below this a stand-in no longer looks like its object: placement fails instead
SCALE_STEP = 0.01  # scales are rounded down to this, so they read well and keep their margin
FIXTURE_CLEARANCE = 0.005  # m between an object's footprint and a fixture's


def fixture_pose(region: Region) -> tuple[np.ndarray, float]:
    """Where ``BDDLScene`` puts a fixture: its region's first range's centre, its mean yaw."""
    x0, y0, x1, y1 = region.ranges[0]
    yaw = float(np.mean(region.yaw_rotation[0])) if region.yaw_rotation else 0.0
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2]), yaw


@cache
def _local_footprint(xml: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """(lo, hi) xy corners, in the fixture's own frame, of its colliding geoms at rest."""
    import mujoco

    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    points = []
    for g in range(m.ngeom):
        if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
            continue  # a visual copy
        centre, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
        points.append(d.geom_xpos[g] + (centre + signs * half) @ d.geom_xmat[g].reshape(3, 3).T)
    xy = np.concatenate(points)[:, :2]
    return tuple(xy.min(0)), tuple(xy.max(0))


def _fixture_corners(model, region: Region) -> np.ndarray:
    """The fixture's footprint as 4 xy corners in the table's frame."""
    (x0, y0), (x1, y1) = _local_footprint(model.get_xml())
    centre, yaw = fixture_pose(region)
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    return centre + np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]) @ rot.T


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = np.clip(np.dot(p - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def _inside(p: np.ndarray, poly: np.ndarray) -> bool:
    """Is ``p`` inside the convex polygon ``poly`` (corners in order)?"""
    cross = [np.cross(poly[(i + 1) % 4] - poly[i], p - poly[i]) for i in range(4)]
    return all(c >= 0 for c in cross) or all(c <= 0 for c in cross)


def polygon_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Distance between two convex quadrilaterals (4 xy corners each, in order); 0 if they
    overlap."""
    if any(_inside(p, b) for p in a) or any(_inside(p, a) for p in b):
        return 0.0
    gaps = [_segment_distance(p, q[i], q[(i + 1) % 4])
            for corners, q in ((a, b), (b, a)) for p in corners for i in range(4)]
    return min(gaps)


def _region_corners(region: Region) -> np.ndarray:
    x0, y0, x1, y1 = region.ranges[0]
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def fit_scales(task: TaskSpec, models: dict, fixtures: set[str]) -> dict[str, float]:
    """Per object, the uniform scale (< 1) that fits it into the table layout; objects that
    fit are absent. ``models``: every entity's robosuite model at full size; ``fixtures``:
    which of them are fixtures."""
    spots, fixed = {}, {}
    for fact in task.init:
        region = task.regions.get(fact.args[1]) if fact.predicate == "On" else None
        if region is None or region.target != TABLE or len(region.ranges) != 1:
            continue
        if fact.args[0] in fixtures:
            fixed[fact.args[0]] = _fixture_corners(models[fact.args[0]], region)
        elif fact.args[0] in models:
            spots[fact.args[0]] = region
    radius = {n: float(models[n].horizontal_radius) for n in spots}
    scale = dict.fromkeys(spots, 1.0)
    for name, region in spots.items():
        for corners in fixed.values():
            room = polygon_gap(_region_corners(region), corners) - FIXTURE_CLEARANCE
            scale[name] = min(scale[name], max(room, 0.0) / radius[name])
    pairs = [(a, b) for i, a in enumerate(spots) for b in list(spots)[i + 1:]]
    for _ in range(len(pairs) + 1):  # shrinking one pair can only free room for the others
        tight = False
        for a, b in pairs:
            centres = [np.mean(_region_corners(spots[n]), axis=0) for n in (a, b)]
            room = float(np.linalg.norm(centres[0] - centres[1]))
            need = scale[a] * radius[a] + scale[b] * radius[b]
            if need > room * (1 + 1e-9):
                scale[a], scale[b] = scale[a] * room / need, scale[b] * room / need
                tight = True
        if not tight:
            break
    fitted = {}
    for name, s in scale.items():
        if s < 1.0:  # rounded down: the fit keeps its margin
            fitted[name] = max(math.floor(s / SCALE_STEP + 1e-9) * SCALE_STEP, MIN_SCALE)
    return {n: round(s, 2) for n, s in fitted.items()}
