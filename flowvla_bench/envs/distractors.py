"""The ``distractors`` variant factor: extra objects that are not in the goal, added to
the task spec before the scene is built and placed at rest, clear of everything else, on
top of the base scene's fixed initial state (seeded per task and state).
"""

from __future__ import annotations

import dataclasses
import zlib
from typing import TYPE_CHECKING

import numpy as np

from flowvla_bench.envs.variants import FACTORS

if TYPE_CHECKING:
    from flowvla_bench.sim.bddl import TaskSpec
    from flowvla_bench.sim.scene import BDDLScene

DISTRACTOR_PREFIX = "distractor"
DISTRACTOR_MAX_RADIUS = 0.09  # m: only objects that fit between the task's objects
DISTRACTOR_AREA = ((-0.30, 0.22), (-0.38, 0.38))  # x, y ranges about the table centre (m)
DISTRACTOR_CLEARANCE = 0.01  # m between footprints
PLACEMENT_TRIES = 400


def _goal_categories(task: TaskSpec) -> set[str]:
    names = {a for fact in task.goal for a in fact.args} | set(task.obj_of_interest)
    cats = {**task.fixtures, **task.objects}
    return {cats[n] for n in names if n in cats}


def distractor_categories(task: TaskSpec, count: int) -> list[str]:
    """``count`` small movable categories, none of them a goal object's category.

    Categories absent from the task come first, then other non-goal ones; the order is a
    fixed shuffle per task, so every run gets the same distractors.
    """
    from flowvla_bench.sim.objects import CATEGORIES

    goal = _goal_categories(task)
    present = set(task.objects.values())
    small = []
    for cat in sorted(CATEGORIES):
        info = CATEGORIES[cat]
        if info.fixture or cat in goal:
            continue
        try:
            radius = float(info.build(f"probe_{cat}").horizontal_radius)
        except (AttributeError, TypeError, ValueError):
            continue  # no footprint to place it by
        if radius <= DISTRACTOR_MAX_RADIUS:
            small.append(cat)
    if not small:
        raise ValueError(f"{task.path}: no object category can serve as a distractor "
                         f"(goal categories: {sorted(goal)})")
    rng = np.random.default_rng(zlib.crc32(task.language.encode()))
    absent = [c for c in small if c not in present]
    other = [c for c in small if c in present]
    order = list(rng.permutation(absent)) + list(rng.permutation(other))
    return [str(order[i % len(order)]) for i in range(count)]


def with_distractors(task: TaskSpec, level: str) -> TaskSpec:
    """The task with the level's distractor objects added (not in init facts or goal)."""
    count = FACTORS["distractors"][level].count
    extra = {f"{DISTRACTOR_PREFIX}{i}_{cat}": cat
             for i, cat in enumerate(distractor_categories(task, count))}
    return dataclasses.replace(task, objects={**task.objects, **extra})


def distractor_names(scene: BDDLScene) -> list[str]:
    return [n for n in scene.entities if n.startswith(DISTRACTOR_PREFIX)]


def set_base_state(scene: BDDLScene, state: np.ndarray) -> None:
    """Load a base-scene flattened state (time, qpos, qvel) into a scene with distractors.

    Distractors are the last objects, so their free joints (7 qpos, 6 qvel each) come last
    and the base state fills the front of qpos and qvel.
    """
    m, d = scene.mj_model, scene.mj_data
    n = len(distractor_names(scene))
    nq, nv = m.nq - 7 * n, m.nv - 6 * n
    if len(state) != 1 + nq + nv:
        raise ValueError(f"state has {len(state)} values, expected {1 + nq + nv} for the "
                         f"base scene of {scene.task.path}")
    first = min(m.jnt_qposadr[m.joint(scene.entity(x).model.joints[0]).id]
                for x in distractor_names(scene)) if n else nq
    if first != nq:
        raise RuntimeError("distractor joints are not the last joints of the model")
    d.time = state[0]
    d.qpos[:nq], d.qvel[:nv] = state[1:1 + nq], state[1 + nq:]
    d.qvel[nv:] = 0.0


def _footprints(scene: BDDLScene, skip: set[int], top: float) -> np.ndarray:
    """World xy boxes (x0, y0, x1, y1) of every geom reaching below height ``top`` (m),
    except the table, planes and owners in ``skip``; from each geom's bounding box."""
    m, d = scene.mj_model, scene.mj_data
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    boxes = []
    for g in range(m.ngeom):
        owner = int(scene.geom_owner[g])
        if owner == -1 or owner in skip or m.geom_type[g] == 0:
            continue
        centre, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
        corners = d.geom_xpos[g] + (centre + signs * half) @ d.geom_xmat[g].reshape(3, 3).T
        if corners[:, 2].min() < top:
            boxes.append([*corners[:, :2].min(0), *corners[:, :2].max(0)])
    return np.array(boxes).reshape(-1, 4)


def _clear(xy: np.ndarray, radius: float, boxes: np.ndarray) -> bool:
    gap = np.maximum(np.maximum(boxes[:, :2] - xy, xy - boxes[:, 2:]), 0.0)
    return bool(np.all(np.hypot(gap[:, 0], gap[:, 1]) > radius + DISTRACTOR_CLEARANCE))


def place_distractors(scene: BDDLScene, rng: np.random.Generator) -> None:
    """Put each distractor at rest on the table, clear of every other object and of the
    robot, at a random yaw; raises ``RuntimeError`` if one finds no free spot."""
    import mujoco

    names = distractor_names(scene)
    if not names:
        return
    mujoco.mj_forward(scene.mj_model, scene.mj_data)
    skip = {scene.names.index(n) for n in names}
    centre = scene.mj_data.xpos[scene.mj_model.body("table").id][:2]
    (x0, x1), (y0, y1) = DISTRACTOR_AREA
    for name in names:
        obj = scene.entity(name).model
        radius = float(obj.horizontal_radius)
        height = float(obj.top_offset[2] - obj.bottom_offset[2])
        boxes = _footprints(scene, skip, scene.table_top_z + height + 0.02)
        for _ in range(PLACEMENT_TRIES):
            xy = centre + rng.uniform((x0, y0), (x1, y1))
            if _clear(xy, radius, boxes):
                break
        else:
            raise RuntimeError(f"{scene.task.path}: no free spot on the table for {name}")
        yaw = rng.uniform(-np.pi, np.pi)
        pos = [xy[0], xy[1], scene.table_top_z - obj.bottom_offset[2]]
        quat = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        scene.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([pos, quat]))
        skip.discard(scene.names.index(name))  # placed: later ones keep clear of it
        mujoco.mj_forward(scene.mj_model, scene.mj_data)


def place_distractors_on(scene: BDDLScene, state: np.ndarray, key: tuple[int, ...]) -> None:
    """Load a base-scene fixed state and place the distractors on it. ``key`` (task index,
    init state) seeds the placement, so a fixed state always gets the same distractors."""
    set_base_state(scene, state)
    names = ",".join(distractor_names(scene))
    place_distractors(scene, np.random.default_rng([*key, zlib.crc32(names.encode())]))
