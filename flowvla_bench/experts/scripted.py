"""Privileged scripted experts: they read object poses from the simulator.

A task's goal facts become a queue of skills (``PickPlace`` for ``On``/``In``). A skill is
a list of phases; each phase moves the end effector to a waypoint under a P-controller
that emits OSC_POSE delta actions, with the gripper held open or closed, and ends when the
waypoint is reached, when a move into contact stalls, or after a step budget.

Grasps are planned with ray casts: a rim grasp takes the direction whose finger and palm
footprints are free, travel heights clear every obstacle under the path, and a grasp that
fails to lift (or drops) the object is retried from another direction.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from flowvla_bench.sim.bddl import Fact
from flowvla_bench.sim.scene import BDDLScene

OPEN, CLOSE = -1.0, 1.0
# Gripper pointing down, fingers closing along world y (the eef's x axis) at yaw 0.
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FINGER_HALF_OPEN = 0.04  # m, pad centre to gripper centre when open
FINGER_HALF_WIDTH = 0.014  # m, across the finger
FINGERTIP_BELOW_SITE = 0.012  # m, fingertip bottom below the grip site
# The hand (palm) footprint: long along the finger axis, its bottom above the grip site.
HAND_HALF_LENGTH, HAND_HALF_WIDTH, HAND_ABOVE_SITE = 0.10, 0.03, 0.03
KP_POS, KP_ROT = 12.0, 2.0
OSC_ROT_MAX = 0.5  # rad per unit action (robosuite's OSC_POSE default)
# A phase whose error has not shrunk by STALL_PROGRESS in STALL_STEPS steps is blocked
# (e.g. the held object already rests on its support): move on.
STALL_PROGRESS, STALL_STEPS = 0.001, 10
ROT_TOL = 0.06  # rad; a waypoint is reached only with the gripper yaw aligned
CONTACT_ZONE, CONTACT_SPEED = 0.04, 0.4
RAY_TOP = 2.0  # m, rays for obstacle heights start here
PLACE_CLEARANCE = 0.004  # m between the held object's bottom and its support at release
MAX_GRASPS = 4  # grasp attempts per object
Q7_SAFE = 2.3  # rad; the Panda's wrist joint limit is 2.9
COMFORT_REACH = 0.55  # m from the robot base, in the horizontal plane
logger = logging.getLogger(__name__)


@dataclass
class Phase:
    name: str
    target: Callable[[], np.ndarray]  # eef waypoint, evaluated every step
    gripper: float
    tol: float = 0.006
    speed: float = 1.0  # largest position action norm
    ends_on_stall: bool = False  # for moves into contact: blocked means done; these also
    # slow to CONTACT_SPEED for their last CONTACT_ZONE metres
    align: bool = True  # also wait for the gripper yaw to be within ROT_TOL
    min_steps: int = 0
    max_steps: int = 80


class PickPlace:
    """Grasp ``obj`` (rim or body grasp from its ``ObjectInfo``) and set it on ``target``."""

    def __init__(self, scene: BDDLScene, obj: str, target: str):
        self.scene, self.obj, self.target = scene, obj, target
        ent = scene.entity(obj)
        self.info, self.half_h = ent.info, -float(ent.model.bottom_offset[2])
        self.tried: list[float] = []  # grasp directions already tried
        self._plan()
        self.phases = [
            Phase("rise", lambda: np.array([*self.rise_xy, self.approach_z]), OPEN, tol=0.02,
                  align=False),
            Phase("approach", lambda: np.array([*self.grip[:2], self.approach_z]), OPEN,
                  tol=0.01),
            Phase("descend", lambda: self.grip, OPEN, tol=0.004, ends_on_stall=True),
            Phase("close", lambda: self.grip, CLOSE, tol=1.0, min_steps=10, max_steps=10),
            Phase("lift", lambda: np.array([*self.grip[:2], self.travel_z]), CLOSE, tol=0.008),
            # lowering also corrects xy, so carrying may end a few cm short
            Phase("carry", lambda: self._place_target(above=True), CLOSE, tol=0.03),
            Phase("lower", lambda: self._place_target(above=False), CLOSE, tol=0.005,
                  ends_on_stall=True),
            Phase("release", lambda: self.hold, OPEN, tol=1.0, min_steps=8, max_steps=8),
            Phase("retreat", lambda: self.hold + [0, 0, 0.10], OPEN, tol=0.02, max_steps=30),
        ]

    def _plan(self) -> None:
        centre = self.scene.body_pos(self.obj)
        self.start_z = centre[2]
        self.rise_xy = self.eef()[:2]
        self.yaw, grip_xy = self._plan_grasp(centre)
        grip_z = centre[2] - self.half_h + self.info.grasp_height
        self.grip = np.array([*grip_xy, grip_z])
        # Travel heights clear every obstacle under the path: the open fingertips on the way
        # to the grasp, the held object's bottom on the way to the target.
        self.approach_z = max(self.grip[2] + 0.05, self._path_height(self.rise_xy, self.grip[:2])
                              + FINGERTIP_BELOW_SITE + 0.03)
        self.travel_z = max(self.grip[2] + 0.06, self._path_height(self.grip[:2],
                            self._target_xy()) + self.info.grasp_height + 0.03)

    def after(self, phase: str) -> str | None:
        """Called when a phase ends; returns the phase to jump to, if not the next."""
        if phase == "lower":
            self.hold = self.eef()  # release and retreat from where the object was set down
        held = self.scene.is_grasped(self.obj)
        lifted = self.scene.body_pos(self.obj)[2] - self.start_z > 0.02
        missed = phase == "lift" and not (held and lifted)
        dropped = phase in ("carry", "lower") and not held
        if (missed or dropped) and len(self.tried) < MAX_GRASPS:
            logger.debug("%s: grasp lost after %s; retrying from another side", self.obj, phase)
            self._plan()
            return "rise"
        return None

    # --------------------------------------------------------------- geometry
    def eef(self) -> np.ndarray:
        robot = self.scene.robots[0]
        return self.scene.mj_data.site_xpos[robot.eef_site_id["right"]].copy()

    def _plan_grasp(self, centre: np.ndarray) -> tuple[float, np.ndarray]:
        """Pick a grasp direction whose finger footprints are free, preferring grip points at
        a comfortable reach from the robot base (the Panda tracks poorly when folded)."""
        if self.info.grasp == "body":  # close across the object's local x axis
            x_axis = self.scene.body_mat(self.obj)[:, 0]
            direction = float(np.arctan2(x_axis[1], x_axis[0]))
            self.tried.append(direction)
            return self._gripper_yaw(direction, centre), centre[:2].copy()
        base = self.scene.robots[0].base_pos[:2]
        r = self.info.grasp_offset

        def reach_cost(a: float) -> float:
            grip = centre[:2] + r * np.array([np.cos(a), np.sin(a)])
            return abs(np.linalg.norm(grip - base) - COMFORT_REACH)

        angles = sorted(np.deg2rad(np.arange(0, 360, 30)), key=reach_cost)
        tip_z = centre[2] - self.half_h + self.info.grasp_height - FINGERTIP_BELOW_SITE
        angles = [a for a in angles if not any(abs(np.angle(np.exp(1j * (a - b)))) < 0.1
                                                for b in self.tried)] or angles
        for a in angles:
            u = np.array([np.cos(a), np.sin(a)])
            t = np.array([-u[1], u[0]])
            grip = centre[:2] + r * u
            fingers = [grip + (FINGER_HALF_OPEN + d) * u + w * FINGER_HALF_WIDTH * t
                       for d in (-0.005, 0.008, 0.02) for w in (-1, 0, 1)]
            hand = [grip + s * HAND_HALF_LENGTH * u + w * HAND_HALF_WIDTH * t
                    for s in (-1, -0.5, 0.5, 1) for w in (-1, 1)]
            if all(self._free_above(p, tip_z) for p in fingers) and all(
                    self._free_above(p, tip_z + FINGERTIP_BELOW_SITE + HAND_ABOVE_SITE)
                    for p in hand):
                self.tried.append(a)
                return self._gripper_yaw(a, centre), centre[:2] + r * u
        a = angles[0]
        self.tried.append(a)
        return self._gripper_yaw(a, centre), centre[:2] + r * np.array([np.cos(a), np.sin(a)])

    def _gripper_yaw(self, direction: float, centre: np.ndarray) -> float:
        """Yaw that closes the fingers along ``direction``. The gripper is symmetric under pi,
        so of the equivalent yaws take the one that keeps the wrist joint (q7) mid-range:
        pointing down, q7 moves by roughly (change of base yaw q1) - (change of eef yaw)."""
        robot, data = self.scene.robots[0], self.scene.mj_data
        q = data.qpos[robot._ref_joint_pos_indexes]
        finger_axis = data.site_xmat[robot.eef_site_id["right"]].reshape(3, 3)[:, 0]
        yaw_now = np.arctan2(-finger_axis[0], finger_axis[1])
        base = robot.base_pos[:2]
        q1_change = np.arctan2(centre[1] - base[1], centre[0] - base[0]) - q[0]
        yaw0 = direction - np.pi / 2

        def cost(yaw: float) -> float:  # least rotation, unless it drives q7 to its limit
            q7 = q[6] + q1_change - (yaw - yaw_now)
            return abs(yaw - yaw_now) + 3.0 * max(0.0, abs(q7) - Q7_SAFE)

        return float(min((yaw0 + k * np.pi for k in range(-3, 4)), key=cost))

    def _surface_z(self, xy: np.ndarray) -> float:
        """Height of the highest geom at ``xy``, ignoring the robot and the held object."""
        m, d = self.scene.mj_model, self.scene.mj_data
        ignore = {-2, self.scene.owner_index(self.obj)}
        geom = np.array([-1], dtype=np.int32)
        group = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)  # collision geoms only
        z = RAY_TOP
        for _ in range(64):  # step past ignored geoms (each crossed geom: entry, exit)
            dist = mujoco.mj_ray(m, d, np.array([xy[0], xy[1], z]), np.array([0.0, 0.0, -1.0]),
                                 group, 1, -1, geom)
            if dist < 0:
                return self.scene.table_top_z
            z -= dist
            if self.scene.geom_owner[geom[0]] not in ignore:
                return z
            z -= 1e-4
        return z

    def _free_above(self, xy: np.ndarray, z: float) -> bool:
        return self._surface_z(xy) < z

    def _path_height(self, a: np.ndarray, b: np.ndarray) -> float:
        """Highest obstacle under a 10 cm wide corridor from ``a`` to ``b``."""
        u = (b - a) / max(np.linalg.norm(b - a), 1e-9)
        side = np.array([-u[1], u[0]]) * 0.05
        n = max(2, int(np.linalg.norm(b - a) / 0.02))
        return max(self._surface_z(a + (b - a) * k / n + w * side)
                   for k in range(n + 1) for w in (-1, 0, 1))

    def _support_top(self) -> float:
        if self.target in self.scene.entities:
            ent = self.scene.entity(self.target)
            return float(self.scene.body_pos(self.target)[2] + ent.model.top_offset[2])
        return float(self.scene.region(self.target).pos[2])

    def _target_xy(self) -> np.ndarray:
        if self.target in self.scene.entities:
            return self.scene.body_pos(self.target)[:2]
        return self.scene.region(self.target).pos[:2]


    def _place_target(self, above: bool) -> np.ndarray:
        """Where the eef must be for the held object to sit on the target; the grip offset
        is re-measured every step, so slip in the grasp is corrected."""
        offset = self.scene.body_pos(self.obj) - self.eef()
        obj_z = self._support_top() + self.half_h + PLACE_CLEARANCE
        z = self.travel_z if above else obj_z - offset[2]
        return np.array([*(self._target_xy() - offset[:2]), z])



class ScriptedExpert:
    """Solves a task's goal by running one skill per goal fact, in order."""

    def __init__(self, scene: BDDLScene, goal: list[Fact] | None = None):
        """``goal`` defaults to the task's goal facts."""
        self.scene = scene
        self.goal = list(scene.task.goal if goal is None else goal)
        self.reset()

    def reset(self) -> None:
        for fact in self.goal:
            if fact.predicate not in ("On", "In"):
                raise ValueError(
                    f"the scripted expert has no skill for {fact.predicate} yet; "
                    "supported goal predicates: On, In")
        self._facts = list(self.goal)
        self._skill: PickPlace | None = None
        self._phase, self._steps = 0, 0

    def act(self) -> np.ndarray:
        if self._skill is None:
            if not self._facts:
                return np.array([0, 0, 0, 0, 0, 0, OPEN])
            fact = self._facts.pop(0)
            self._skill = PickPlace(self.scene, *fact.args)
            self._phase, self._steps, self._best, self._best_step = 0, 0, np.inf, 0
        skill = self._skill
        phase = skill.phases[self._phase]
        eef = skill.eef()
        target = phase.target()
        action = np.zeros(7)
        move = KP_POS * (target - eef)
        speed = phase.speed
        if phase.ends_on_stall and np.linalg.norm(target - eef) < CONTACT_ZONE:
            speed = min(speed, CONTACT_SPEED)
        action[:3] = move * min(1.0, speed / max(np.linalg.norm(move), 1e-9))
        rot_error = self._rot_error(skill.yaw)
        action[3:6] = np.clip(KP_ROT * rot_error / OSC_ROT_MAX, -1, 1)
        action[6] = phase.gripper
        self._steps += 1
        error = float(np.linalg.norm(target - eef))
        if error < self._best - STALL_PROGRESS:
            self._best, self._best_step = error, self._steps
        stalled = phase.ends_on_stall and self._steps - self._best_step >= STALL_STEPS
        aligned = not phase.align or np.linalg.norm(rot_error) < ROT_TOL
        reached = error < phase.tol and aligned and self._steps >= phase.min_steps
        dropped = phase.name in ("carry", "lower") and not self.scene.is_grasped(skill.obj)
        if reached or stalled or dropped or self._steps >= phase.max_steps:
            logger.debug("%s: %s ended after %d steps (error %.4f, stalled %s)",
                         skill.obj, phase.name, self._steps, error, stalled)
            jump = skill.after(phase.name)
            names = [p.name for p in skill.phases]
            self._phase = names.index(jump) if jump else self._phase + 1
            self._steps, self._best, self._best_step = 0, np.inf, 0
            if self._phase == len(skill.phases):
                self._skill = None
        return action

    def _rot_error(self, yaw: float) -> np.ndarray:
        robot = self.scene.robots[0]
        current = self.scene.mj_data.site_xmat[robot.eef_site_id["right"]].reshape(3, 3)
        desired = Rotation.from_euler("z", yaw).as_matrix() @ R_DOWN
        return Rotation.from_matrix(desired @ current.T).as_rotvec()

