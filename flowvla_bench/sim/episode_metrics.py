"""Episode metrics read from the simulator beside the goal predicates: the grasp (partial
success) flag, and SimplerEnv's success rule.

- **Source object**: the first argument of the first goal fact that names a movable object
  (``On(bowl, plate)`` -> the bowl), else the first movable ``obj_of_interest``, else none
  (a goal of only ``Open``/``TurnOn`` facts on fixtures has no source object).
- **Grasp**: the source object was grasped (both fingers touch it, robosuite's criterion) at
  some step of the episode. Without a source object it stays false.
- **SimplerEnv success** (SimplerEnv ``PutOnInScene.evaluate``), on the first goal fact
  ``On(src, tgt)`` or ``In(src, region of tgt)``:
  - on: ``src``'s centre is within ``tgt``'s world bounding box half-diagonal (xy) plus
    3 mm of ``tgt``'s centre, above it, and the gap between the two boxes is at most 2 cm;
  - in: LIBERO's ``In`` (the centre inside the region box, touching the region's owner), as
    a basket is deeper than SimplerEnv's bounding-box rule allows;
  - and ``src`` touches nothing but ``tgt`` and the robot, unless its category is exempt
    (SimplerEnv exempts the spoon, which may overhang the towel onto the table).
"""

from __future__ import annotations

import numpy as np

from flowvla_bench.sim.objects import ALIASES
from flowvla_bench.sim.predicates import goal_satisfied, inside
from flowvla_bench.sim.scene import BDDLScene

XY_MARGIN = 0.003  # m, SimplerEnv's slack on the target's xy half-diagonal
Z_GAP = 0.02  # m, SimplerEnv's largest gap between the object's and the target's boxes


def _movable(scene: BDDLScene, name: str) -> bool:
    return name in scene.entities and not scene.entities[name].info.fixture


def source_object(scene: BDDLScene) -> str | None:
    """The object a task is about (see the module docstring); None if there is none."""
    for fact in scene.task.goal:
        for arg in fact.args:
            if _movable(scene, arg):
                return arg
    return next((n for n in scene.task.obj_of_interest if _movable(scene, n)), None)


def robot_geoms(scene: BDDLScene) -> np.ndarray:
    """Boolean mask over geoms: those of the robot arm and gripper (one kinematic tree)."""
    m = scene.mj_model
    root = m.body_rootid[m.body(scene.robots[0].robot_model.root_body).id]
    return m.body_rootid[m.geom_bodyid] == root


def bbox_half(scene: BDDLScene, name: str) -> np.ndarray:
    """World axis-aligned half extents of an object's bounding box in its current pose."""
    half = np.asarray(scene.entity(name).model.get_bounding_box_half_size(), dtype=float)
    return np.abs(scene.body_mat(name)) @ half


def on_target_bbox(scene: BDDLScene, src: str, tgt: str) -> bool:
    """SimplerEnv's geometric 'on': xy within the target's box, resting just above it."""
    offset = scene.body_pos(src) - scene.body_pos(tgt)
    h_src, h_tgt = bbox_half(scene, src), bbox_half(scene, tgt)
    xy_ok = np.linalg.norm(offset[:2]) <= np.linalg.norm(h_tgt[:2]) + XY_MARGIN
    z_ok = offset[2] > 0 and offset[2] - h_tgt[2] - h_src[2] <= Z_GAP
    return bool(xy_ok and z_ok)


def touches_only(scene: BDDLScene, src: str, allowed: str, robot: np.ndarray) -> bool:
    """``src`` is in contact with nothing but ``allowed`` and the robot's geoms."""
    d = scene.mj_data
    idx, ok = scene.owner_index(src), scene.owner_index(allowed)
    for k in range(d.ncon):
        g1, g2 = int(d.contact.geom1[k]), int(d.contact.geom2[k])
        for mine, other in ((g1, g2), (g2, g1)):
            if scene.geom_owner[mine] == idx and scene.geom_owner[other] not in (idx, ok) \
                    and not robot[other]:
                return False
    return True


class EpisodeMetrics:
    """Tracks one episode's grasp flag and judges success by the suite's rule."""

    def __init__(self, scene: BDDLScene, simpler_rule: bool = False,
                 contact_exempt: tuple[str, ...] = ()):
        self.scene, self.simpler_rule = scene, simpler_rule
        self.source = source_object(scene)
        self.grasped = False
        if simpler_rule:
            fact = scene.task.goal[0]
            if fact.predicate not in ("On", "In") or not _movable(scene, fact.args[0]):
                raise ValueError(f"{scene.task.path}: SimplerEnv's success rule needs a first "
                                 f"goal fact On(object, target) or In(object, region), got "
                                 f"{fact.predicate}{fact.args}")
            self.fact = fact
            target = fact.args[1]
            self.target = target if target in scene.entities else scene.region(target).owner
            category = scene.entities[fact.args[0]].category
            self.exempt = ALIASES.get(category, category) in contact_exempt or (
                category in contact_exempt)
            self.robot = robot_geoms(scene)

    def reset(self) -> None:
        self.grasped = False

    def update(self) -> None:
        """Call after every physics step."""
        if self.source is not None and not self.grasped:
            self.grasped = self.scene.is_grasped(self.source)

    def success(self) -> bool:
        if not self.simpler_rule:
            return goal_satisfied(self.scene)
        src, tgt = self.fact.args
        if self.fact.predicate == "In":
            placed = inside(self.scene, src, tgt)
        else:
            placed = on_target_bbox(self.scene, src, tgt)
        return placed and (self.exempt or touches_only(self.scene, src, self.target, self.robot))
