"""The physical robustness factors: ``robot_init`` turns the arm's joints away from the start
pose, ``layout`` shifts the objects that stand on table regions, ``object_yaw`` turns them
where they stand (the suites place every object at one yaw, as LIBERO does). They act on top
of the fixed initial state (and its distractors), drawn per episode by
``variants.episode_rng``.

A draw is kept only if it is a valid start in ``sim/init_states``'s sense, checked with its
helpers: the arm touches neither the table nor an object, the objects settle and are then at
rest (``_stable``), every init fact holds, with each shifted object's table region widened
by the level's shift (the regions are 2-3 cm across, a shift is more), and the goal does not
hold yet. Otherwise the next try of the same seeded stream is drawn; ``MAX_TRIES`` rejected
draws are an error that says why they were rejected.

The arm's new pose also becomes its start pose for the controller (robosuite's
``init_qpos``, which OSC's nullspace term pulls towards), as in LIBERO-Plus's robot
variants: otherwise the elbow would drift back to the default pose during the episode.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from flowvla_bench.sim.bddl import TABLE

if TYPE_CHECKING:
    from flowvla_bench.envs.variants import Level
    from flowvla_bench.sim.scene import BDDLScene

logger = logging.getLogger(__name__)
MAX_TRIES = 50
JOINT_LIMIT_MARGIN = 0.05  # rad kept clear of each joint limit
MAX_ARM_SPEED = 1e-3  # rad/s: the arm's fastest joint at the end of the rest check
MAX_ARM_DRIFT = 2e-3  # rad any joint may move during the rest check
ROBOT_BODY_PREFIXES = ("robot0_", "gripper0_")  # the arm and its gripper, not the mount


@dataclass(frozen=True)
class ArmOffset:
    """``robot_init``: every arm joint turned by ``max_rad / 2`` to ``max_rad``, random sign."""

    max_rad: float

    def draw(self, scene: BDDLScene, qpos: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        size = rng.uniform(self.max_rad / 2, self.max_rad, qpos.shape)
        target = qpos + rng.choice([-1.0, 1.0], qpos.shape) * size
        m, robot = scene.mj_model, scene.robots[0]
        limits = np.array([m.jnt_range[m.joint(j).id] for j in robot.robot_joints])
        return np.clip(target, limits[:, 0] + JOINT_LIMIT_MARGIN,
                       limits[:, 1] - JOINT_LIMIT_MARGIN)


@dataclass(frozen=True)
class LayoutShift:
    """``layout``: every movable object on a table region moved ``max_m / 2`` to ``max_m``
    in a random direction; whatever stands on it or lies in it moves along."""

    max_m: float

    def draw(self, scene: BDDLScene, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Each moved object's xy offset (m)."""
        supports = _supports(scene)
        own = {}
        for obj in supports:  # init-fact order, so the draws do not depend on dict order
            if supports[obj] == TABLE:
                angle = rng.uniform(-np.pi, np.pi)
                own[obj] = rng.uniform(self.max_m / 2, self.max_m) * np.array(
                    [np.cos(angle), np.sin(angle)])

        return {obj: own[root] for obj in supports
                if (root := _table_root(supports, obj)) in own}


@dataclass(frozen=True)
class ObjectTurn:
    """``object_yaw``: every movable object on a table region turned about its centre by
    ``min_rad`` to ``max_rad``, random sign (``max_rad = pi``, ``min_rad = 0``: any yaw);
    whatever stands on it or lies in it turns along, about the same centre."""

    max_rad: float
    min_rad: float = 0.0

    def draw(self, scene: BDDLScene, rng: np.random.Generator
             ) -> dict[str, tuple[float, np.ndarray]]:
        """Each turned object's (yaw, xy centre it turns about)."""
        supports = _supports(scene)
        own = {obj: float(rng.choice([-1.0, 1.0]) * rng.uniform(self.min_rad, self.max_rad))
               for obj in supports if supports[obj] == TABLE}
        return {obj: (own[root], scene.body_pos(root)[:2]) for obj in supports
                if (root := _table_root(supports, obj)) in own}


def _table_root(supports: dict[str, str | None], obj: str) -> str | None:
    """The object on a table region that ``obj`` rests on, through any stack (itself if it
    stands on the table; None if a fixture holds it)."""
    for _ in range(len(supports) + 1):
        below = supports.get(obj)
        if below == TABLE:
            return obj
        if below is None:
            return None
        obj = below
    return None


def _supports(scene: BDDLScene) -> dict[str, str | None]:
    """Each movable object with an On/In init fact: the table (``TABLE``), the movable
    object it rests on or in, or None (a fixture holds it)."""
    out: dict[str, str | None] = {}
    for fact in scene.task.init:
        obj = fact.args[0]
        if (fact.predicate not in ("On", "In") or obj not in scene.entities
                or scene.entities[obj].info.fixture):
            continue
        target = fact.args[1]
        owner = target if target in scene.entities or target == TABLE else (
            scene.region(target).owner)
        movable = owner in scene.entities and not scene.entities[owner].info.fixture
        out[obj] = owner if owner == TABLE or movable else None
    return out


# --------------------------------------------------------------------------- the start state
@contextlib.contextmanager
def arm_start_pose(scene: BDDLScene, qpos: np.ndarray | None) -> Iterator[None]:
    """Within: ``scene.reset()`` puts the arm at ``qpos`` and makes its controllers with it
    as their start pose (None: the default one). The default is restored on leaving."""
    robot = scene.robots[0]
    default = robot.init_qpos
    if qpos is not None:
        robot.init_qpos = np.array(qpos)
    try:
        yield
    finally:
        robot.init_qpos = default


def _load(scene: BDDLScene, state: np.ndarray, arm: np.ndarray | None) -> None:
    """A fresh episode from ``state`` (qacc warm start and controllers cleared by the reset),
    with the arm at ``arm`` and still."""
    import mujoco

    with arm_start_pose(scene, arm):
        scene.reset()
    scene.sim.set_state_from_flattened(state)
    if arm is not None:
        robot = scene.robots[0]
        scene.mj_data.qpos[robot._ref_joint_pos_indexes] = arm
        scene.mj_data.qvel[robot._ref_joint_vel_indexes] = 0.0
    mujoco.mj_forward(scene.mj_model, scene.mj_data)


def _move(scene: BDDLScene, offsets: dict[str, np.ndarray],
          turns: dict[str, tuple[float, np.ndarray]]) -> None:
    """Turn each object of ``turns`` about its centre, then shift each of ``offsets``."""
    import mujoco

    data = scene.sim.data
    for obj in {**turns, **offsets}:
        joint = scene.entity(obj).model.joints[0]
        pose = np.array(data.get_joint_qpos(joint))
        if obj in turns:
            yaw, centre = turns[obj]
            c, s = np.cos(yaw), np.sin(yaw)
            pose[:2] = centre + np.array([[c, -s], [s, c]]) @ (pose[:2] - centre)
            mujoco.mju_mulQuat(pose[3:], np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]),
                               pose[3:].copy())
        pose[:2] += offsets.get(obj, 0.0)
        data.set_joint_qpos(joint, pose)
    mujoco.mj_forward(scene.mj_model, scene.mj_data)


def _robot_contact(scene: BDDLScene) -> str | None:
    """What the arm or gripper touches among the objects and the table, if anything."""
    m, d = scene.mj_model, scene.mj_data
    robot = np.array([m.body(b).name.startswith(ROBOT_BODY_PREFIXES) for b in range(m.nbody)])
    for k in range(d.ncon):
        g1, g2 = int(d.contact.geom1[k]), int(d.contact.geom2[k])
        for mine, other in ((g1, g2), (g2, g1)):
            owner = int(scene.geom_owner[other])
            if robot[m.geom_bodyid[mine]] and owner >= -1:
                return f"the arm touches {scene.names[owner] if owner >= 0 else 'the table'}"
    return None


@contextlib.contextmanager
def _widened_regions(scene: BDDLScene, margin: float) -> Iterator[None]:
    """Within: the task's table regions are ``margin`` larger on every side, so init facts
    accept an object shifted by up to ``margin``."""
    task = scene.task
    if margin > 0:
        grown = {name: dataclasses.replace(r, ranges=tuple(
                     (x0 - margin, y0 - margin, x1 + margin, y1 + margin)
                     for x0, y0, x1, y1 in r.ranges)) if r.target == TABLE else r
                 for name, r in task.regions.items()}
        scene.task = dataclasses.replace(task, regions=grown)
    try:
        yield
    finally:
        scene.task = task


def _why_invalid(scene: BDDLScene, arm: np.ndarray | None, margin: float,
                 check_init_facts: bool) -> str | None:
    """None if the loaded, settled start is valid (this steps the scene); else why not."""
    from flowvla_bench.sim.init_states import _stable
    from flowvla_bench.sim.predicates import goal_satisfied

    if goal_satisfied(scene):
        return "the goal already holds"
    robot = scene.robots[0]
    before = scene.mj_data.qpos[robot._ref_joint_pos_indexes].copy()
    with _widened_regions(scene, margin):
        why = _stable(scene, check_init_facts)
    if why is not None:
        return why
    joints = scene.mj_data.qpos[robot._ref_joint_pos_indexes]
    drift = np.abs(joints - before).max()
    speed = np.abs(scene.mj_data.qvel[robot._ref_joint_vel_indexes]).max()
    if arm is not None and (drift > MAX_ARM_DRIFT or speed > MAX_ARM_SPEED):
        return f"the arm is not at rest (moved {drift:.4f} rad, {speed:.4f} rad/s)"
    return None


def perturb_start(scene: BDDLScene, levels: list[tuple[str, str, Level]],
                  episode: tuple[int, int], check_init_facts: bool = True) -> None:
    """Turn the loaded fixed state into the start state the ``robot_init``, ``layout`` and
    ``object_yaw`` ``levels`` make for ``episode`` (task index, init state), and load it.

    ``check_init_facts=False`` for grid suites, whose init facts describe a grid.
    """
    from flowvla_bench.envs.variants import episode_rng
    from flowvla_bench.sim.init_states import HOLD, MAX_PENETRATION, SETTLE_STEPS

    fixed = scene.sim.get_state().flatten()
    robot = scene.robots[0]
    home = fixed[1:1 + scene.mj_model.nq][robot._ref_joint_pos_indexes]
    margin = max((lv.start.max_m for _, _, lv in levels if isinstance(lv.start, LayoutShift)),
                 default=0.0)
    reasons: Counter[str] = Counter()
    for attempt in range(MAX_TRIES):
        arm, offsets, turns = None, {}, {}
        for factor, name, level in levels:
            rng = episode_rng(episode, factor, name, attempt)
            if isinstance(level.start, ArmOffset):
                arm = level.start.draw(scene, home, rng)
            elif isinstance(level.start, ObjectTurn):
                turns = level.start.draw(scene, rng)
            else:
                offsets = level.start.draw(scene, rng)
        _load(scene, fixed, arm)
        _move(scene, offsets, turns)
        d = scene.mj_data
        depth = -min(d.contact.dist[:d.ncon].min() if d.ncon else 0.0, 0.0)
        why = _robot_contact(scene) or (
            f"objects overlap by {depth * 1000:.0f} mm" if depth > MAX_PENETRATION else None)
        if why is None:
            if offsets or turns:  # moved objects settle where they were put, as fixed states did
                for _ in range(SETTLE_STEPS):
                    scene.step(HOLD)
            start = scene.sim.get_state().flatten()
            why = _why_invalid(scene, arm, margin, check_init_facts)
        if why is None:
            start[0] = 0.0  # as the fixed states
            _load(scene, start, arm)
            return
        reasons[why] += 1
        logger.info("%s: start for init state %d, try %d rejected: %s", scene.task.path,
                    episode[1], attempt, why)
    seen = "; ".join(f"{k}x {why}" for why, k in reasons.most_common(3))
    spec = ",".join(f"{f}={lv}" for f, lv, _ in levels)
    raise RuntimeError(f"{scene.task.path}: no valid start for {spec} from init state "
                       f"{episode[1]} in {MAX_TRIES} tries (rejected: {seen})")
