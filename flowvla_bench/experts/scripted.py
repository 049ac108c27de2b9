"""Privileged scripted experts: they read object poses from the simulator.

A task's goal facts become a queue of skills (``PickPlace`` for ``On``/``In``). A skill is
a list of phases; each phase moves the end effector to a waypoint under a P-controller
that emits OSC_POSE delta actions, with the gripper held open or closed, and ends when the
waypoint is reached (or after a step budget, so a stuck expert still terminates).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from flowvla_bench.sim.scene import BDDLScene

OPEN, CLOSE = -1.0, 1.0
# Gripper pointing down, fingers closing along world y (the eef's x axis) at yaw 0.
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FINGER_HALF_OPEN = 0.04  # m, pad centre to gripper centre when open
FINGERTIP_BELOW_SITE = 0.012  # m, fingertip bottom below the grip site
KP_POS, KP_ROT = 12.0, 2.0
OSC_ROT_MAX = 0.5  # rad per unit action (robosuite's OSC_POSE default)


def _gripper_yaw(direction: float) -> float:
    """Yaw that closes the fingers along ``direction``; the gripper is symmetric under pi."""
    return float((direction - np.pi / 2 + np.pi / 2) % np.pi - np.pi / 2)


@dataclass
class Phase:
    name: str
    target: Callable[[], np.ndarray]  # eef waypoint, evaluated every step
    gripper: float
    tol: float = 0.006
    min_steps: int = 0
    max_steps: int = 80


class PickPlace:
    """Grasp ``obj`` (rim or body grasp from its ``ObjectInfo``) and set it on ``target``."""

    def __init__(self, scene: BDDLScene, obj: str, target: str):
        self.scene, self.obj, self.target = scene, obj, target
        ent = scene.entity(obj)
        self.info, self.half_h = ent.info, -float(ent.model.bottom_offset[2])
        centre = scene.body_pos(obj)
        self.yaw, self.grip_xy = self._plan_grasp(centre)
        grip_z = centre[2] - self.half_h + self.info.grasp_height
        self.grip = np.array([*self.grip_xy, grip_z])
        self.offset = None  # object centre minus eef, measured once grasped
        eef = self.eef()
        self.travel_z = max(eef[2], grip_z + 0.10, self._support_top() + 2 * self.half_h + 0.12)
        self.phases = [
            Phase("rise", lambda: np.array([*eef[:2], self.travel_z]), OPEN, tol=0.02),
            Phase("approach", lambda: np.array([*self.grip[:2], self.travel_z]), OPEN, tol=0.01),
            Phase("descend", lambda: self.grip, OPEN, tol=0.004),
            Phase("close", lambda: self.grip, CLOSE, tol=1.0, min_steps=10, max_steps=10),
            Phase("lift", self._lift_target, CLOSE, tol=0.02),
            Phase("carry", lambda: self._place_target(above=True), CLOSE, tol=0.008),
            Phase("lower", lambda: self._place_target(above=False), CLOSE, tol=0.005),
            Phase("release", lambda: self._place_target(above=False), OPEN, tol=1.0,
                  min_steps=8, max_steps=8),
            Phase("retreat", self._retreat_target, OPEN, tol=0.02, max_steps=30),
        ]

    # --------------------------------------------------------------- geometry
    def eef(self) -> np.ndarray:
        robot = self.scene.robots[0]
        return self.scene.mj_data.site_xpos[robot.eef_site_id["right"]].copy()

    def _plan_grasp(self, centre: np.ndarray) -> tuple[float, np.ndarray]:
        """Pick the grasp direction whose finger footprints are free, nearest the robot side."""
        if self.info.grasp != "rim":
            return 0.0, centre[:2].copy()
        base = self.scene.robots[0].base_pos[:2]
        toward_robot = np.arctan2(*(base - centre[:2])[::-1])
        angles = toward_robot + np.deg2rad(np.arange(0, 360, 30))
        angles = sorted(angles, key=lambda a: abs(np.angle(np.exp(1j * (a - toward_robot)))))
        r = self.info.grasp_offset
        tip_z = centre[2] - self.half_h + self.info.grasp_height - FINGERTIP_BELOW_SITE
        for a in angles:
            u = np.array([np.cos(a), np.sin(a)])
            t = np.array([-u[1], u[0]])
            outer = [centre[:2] + (r + FINGER_HALF_OPEN + 0.008) * u + s * 0.012 * t
                     for s in (-1, 0, 1)]
            if all(self._free_above(p, tip_z) for p in outer):
                return _gripper_yaw(a), centre[:2] + r * u
        a = toward_robot
        return _gripper_yaw(a), centre[:2] + r * np.array([np.cos(a), np.sin(a)])

    def _free_above(self, xy: np.ndarray, z: float) -> bool:
        """No geom other than the robot's between ``z`` and 15 cm above it at ``xy``."""
        m, d = self.scene.mj_model, self.scene.mj_data
        start = np.array([xy[0], xy[1], z + 0.15])
        geom = np.array([-1], dtype=np.int32)
        group = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)  # collision geoms only
        dist = mujoco.mj_ray(m, d, start, np.array([0.0, 0.0, -1.0]), group, 1, -1, geom)
        return dist < 0 or dist > 0.15 or self.scene.geom_owner[geom[0]] == -2

    def _support_top(self) -> float:
        if self.target in self.scene.entities:
            ent = self.scene.entity(self.target)
            return float(self.scene.body_pos(self.target)[2] + ent.model.top_offset[2])
        return float(self.scene.region(self.target).pos[2])

    def _target_xy(self) -> np.ndarray:
        if self.target in self.scene.entities:
            return self.scene.body_pos(self.target)[:2]
        return self.scene.region(self.target).pos[:2]

    def _lift_target(self) -> np.ndarray:
        if self.offset is None:
            self.offset = self.scene.body_pos(self.obj) - self.eef()
        return np.array([*self.grip[:2], self.travel_z])

    def _place_target(self, above: bool) -> np.ndarray:
        obj_z = self.travel_z if above else self._support_top() + self.half_h + 0.008
        eef = np.array([*(self._target_xy() - self.offset[:2]), obj_z - self.offset[2]])
        if above:
            eef[2] = self.travel_z
        return eef

    def _retreat_target(self) -> np.ndarray:
        target = self._place_target(above=False)
        target[2] += 0.10
        return target


class ScriptedExpert:
    """Solves a task's goal by running one skill per goal fact, in order."""

    def __init__(self, scene: BDDLScene):
        self.scene = scene
        self.reset()

    def reset(self) -> None:
        for fact in self.scene.task.goal:
            if fact.predicate not in ("On", "In"):
                raise ValueError(
                    f"the scripted expert has no skill for {fact.predicate} yet; "
                    "supported goal predicates: On, In")
        self._facts = list(self.scene.task.goal)
        self._skill: PickPlace | None = None
        self._phase, self._steps = 0, 0

    @property
    def done(self) -> bool:
        return self._skill is None and not self._facts

    def act(self) -> np.ndarray:
        if self._skill is None:
            if not self._facts:
                return np.array([0, 0, 0, 0, 0, 0, OPEN])
            fact = self._facts.pop(0)
            self._skill = PickPlace(self.scene, *fact.args)
            self._phase, self._steps = 0, 0
        skill = self._skill
        phase = skill.phases[self._phase]
        eef = skill.eef()
        target = phase.target()
        action = np.zeros(7)
        action[:3] = np.clip(KP_POS * (target - eef), -1, 1)
        action[3:6] = np.clip(KP_ROT * self._rot_error(skill.yaw) / OSC_ROT_MAX, -1, 1)
        action[6] = phase.gripper
        self._steps += 1
        reached = np.linalg.norm(target - eef) < phase.tol and self._steps >= phase.min_steps
        if reached or self._steps >= phase.max_steps:
            self._phase, self._steps = self._phase + 1, 0
            if self._phase == len(skill.phases):
                self._skill = None
        return action

    def _rot_error(self, yaw: float) -> np.ndarray:
        robot = self.scene.robots[0]
        current = self.scene.mj_data.site_xmat[robot.eef_site_id["right"]].reshape(3, 3)
        desired = Rotation.from_euler("z", yaw).as_matrix() @ R_DOWN
        return Rotation.from_matrix(desired @ current.T).as_rotvec()

