"""BDDL predicates evaluated on the simulator state, with LIBERO's semantics.

- ``On(a, b)``: ``a`` is not below ``b``, they touch, and their xy distance is under
  ``ON_XY_TOL``; or, when ``b`` is a region, ``a``'s centre lies in the region's xy box
  and ``a`` touches the region's owner.
- ``In(a, r)``: ``a``'s centre lies inside region ``r``'s box (xy, and up to
  ``IN_HEIGHT`` above it) and ``a`` touches ``r``'s owner.
- ``Open``/``Close``: the region's joint against thresholds; ``TurnOn``/``TurnOff``: the
  switch joint against a threshold.
- ``Up(a)``: ``a`` is at least ``UP_HEIGHT`` above the table top.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from flowvla_bench.sim.bddl import Fact
from flowvla_bench.sim.scene import TABLE

if TYPE_CHECKING:
    from flowvla_bench.sim.scene import BDDLScene

ON_XY_TOL = 0.03
IN_HEIGHT = 0.12
UP_HEIGHT = 0.10
OPEN_ABOVE, CLOSED_BELOW = 0.06, 0.01  # drawer slide (m), door hinge (rad)
SWITCH_ON_ABOVE = 0.5  # knob (rad)


def _in_box(scene: BDDLScene, obj: str, region: str, height: float) -> bool:
    frame = scene.region(region)
    local = frame.rot.T @ (scene.body_pos(obj) - frame.pos)
    return bool(np.all(np.abs(local[:2]) <= frame.half) and -0.02 <= local[2] <= height)


def _is_region(scene: BDDLScene, name: str) -> bool:
    return name not in scene.entities and name != TABLE


def on(scene: BDDLScene, a: str, b: str) -> bool:
    if _is_region(scene, b):
        return _in_box(scene, a, b, height=0.2) and scene.in_contact(a, scene.region(b).owner)
    pa, pb = scene.body_pos(a), scene.body_pos(b)
    return bool(pa[2] >= pb[2] and scene.in_contact(a, b)
                and np.linalg.norm(pa[:2] - pb[:2]) < ON_XY_TOL)


def inside(scene: BDDLScene, a: str, region: str) -> bool:
    return _in_box(scene, a, region, IN_HEIGHT) and scene.in_contact(a, scene.region(region).owner)


def _region_joint(scene: BDDLScene, region: str) -> float:
    return scene.joint_qpos(*scene.articulation(region))


def up(scene: BDDLScene, a: str) -> bool:
    return bool(scene.body_pos(a)[2] >= scene.table_top_z + UP_HEIGHT)


PREDICATE_FUNCS = {
    "On": on,
    "In": inside,
    "Open": lambda s, r: _region_joint(s, r) > OPEN_ABOVE,
    "Close": lambda s, r: _region_joint(s, r) < CLOSED_BELOW,
    "TurnOn": lambda s, r: _region_joint(s, r) > SWITCH_ON_ABOVE,
    "TurnOff": lambda s, r: _region_joint(s, r) <= SWITCH_ON_ABOVE,
    "Up": up,
}


def holds(scene: BDDLScene, fact: Fact) -> bool:
    return PREDICATE_FUNCS[fact.predicate](scene, *fact.args)


def goal_satisfied(scene: BDDLScene) -> bool:
    """Success is the AND of the goal facts."""
    return all(holds(scene, f) for f in scene.task.goal)
