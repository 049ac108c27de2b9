"""Privileged scripted experts: they read object poses and joint states from the simulator.

A task's goal facts become a queue of skills (``skills.py``: ``PickPlace`` for ``On``/``In``,
``Drawer`` and ``Door`` for ``Open``/``Close``, ``TurnKnob`` for ``TurnOn``/``TurnOff``). The
expert follows each skill's phases: a P-controller moves the end effector to the phase's
waypoint with OSC_POSE delta actions, the gripper held open or closed, until the waypoint is
reached, a move into contact stalls, the phase's own end test holds, or its step budget runs
out.

Expert version 2 (the default) makes the demos easier to learn from: closing the gripper
ends at the first step the fingers are still, instead of after a fixed 10 steps (the
fingers were still moving then), so a still, closed hand is always followed by the lift;
and the phase after it (lift, pull, turn) ramps its speed up over ``RAMP_STEPS`` steps
instead of jumping from rest to full speed. To keep within the step limits it saves steps
elsewhere: after opening a drawer it rises still pointing at the cabinet, where v1 turned
down on the way and drifted for 20 steps. ``version=1`` is the expert every dataset
collected before it used.

Expert version 3 is version 2 with the gripper's turn to a pick's grasp yaw put off until
the hand is above the object (``LATE_TURN_RADIUS``): v2 turns from the first step, when the
turn's direction depends on the object's yaw, a few pixels in the agent view, and a policy
learns to turn only once it already is turning; above the object the wrist camera shows it.

Expert version 4 is version 2 with ``Push`` for a task whose instruction says "push": the
closed fingers slide the object over the table into the goal region, where v2 picks it up
by its rim (a plate's rim is a 1.2 cm target the policies never learned to hit).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial.transform import Rotation

from flowvla_bench.experts.skills import (
    CONTACT_SPEED,
    CONTACT_ZONE,
    EXPERT_VERSION,
    OPEN,
    Q7_LIMIT,
    ROT_TOL,
    Door,
    Drawer,
    PickPlace,
    Push,
    Skill,
    TurnKnob,
    check_version,
)
from flowvla_bench.sim.bddl import TABLE, Fact
from flowvla_bench.sim.scene import BDDLScene

KP_POS, KP_ROT = 20.0, 2.0
OSC_ROT_MAX = 0.5  # rad per unit action (robosuite's OSC_POSE default)
# A phase whose error has not shrunk by STALL_PROGRESS in STALL_STEPS steps is blocked
# (e.g. the held object already rests on its support): move on.
STALL_PROGRESS, STALL_STEPS = 0.001, 10
KNOB_ON, KNOB_OFF = 0.9, 0.0  # rad the knob is turned to (TurnOn reads above 0.5)
# Skills run in this order, whatever the order of the goal facts: open and switch first,
# then place, then close (a drawer closes over what was put inside it).
SKILL_ORDER = {"Open": 0, "TurnOn": 0, "TurnOff": 0, "On": 1, "In": 1, "Close": 2}
RAMP_STEPS = 4  # v2: after a close, the speed limit grows linearly to full over these
# v2: a close ends at the first step the fingers moved less than FINGERS_STILL (m), after
# at least SETTLE_MIN_STEPS steps, and by SETTLE_BUDGET times its v1 count at the latest
FINGERS_STILL, SETTLE_MIN_STEPS, SETTLE_BUDGET = 5e-4, 3, 2
logger = logging.getLogger(__name__)


class ScriptedExpert:
    """Solves a task's goal by running one skill per goal fact, in order."""

    def __init__(self, scene: BDDLScene, goal: list[Fact] | None = None,
                 version: int = EXPERT_VERSION):
        """``goal`` defaults to the task's goal facts; ``version`` picks the expert (above)."""
        self.scene = scene
        self.version = check_version(version)
        self.goal = list(scene.task.goal if goal is None else goal)
        self.reset()

    def reset(self) -> None:
        for fact in self.goal:
            if fact.predicate not in SKILL_ORDER:
                raise ValueError(
                    f"the scripted expert has no skill for {fact.predicate}; "
                    f"supported goal predicates: {', '.join(SKILL_ORDER)}")
        self._facts = sorted(self.goal, key=lambda f: SKILL_ORDER[f.predicate])
        self._skill: Skill | None = None
        self._phase, self._steps, self._flipped = 0, 0, False
        self._fingers = None

    def _skill_for(self, fact: Fact) -> Skill | None:
        """The skill that makes ``fact`` hold, or None when it already holds."""
        from flowvla_bench.sim.predicates import holds

        if fact.predicate == "On" and self._pushes(fact):
            return Push(self.scene, *fact.args, version=self.version)
        if fact.predicate == "In" and self._closed_drawer(fact.args[1]):
            # LIBERO's "open the top drawer and put the bowl inside" states only the In
            self._facts.insert(0, fact)
            return self._skill_for(Fact("Open", (fact.args[1],), fact.line))
        if fact.predicate in ("On", "In"):
            return PickPlace(self.scene, *fact.args, version=self.version)
        if holds(self.scene, fact):
            return None
        owner, joint = self.scene.articulation(fact.args[0])
        if fact.predicate in ("TurnOn", "TurnOff"):
            return TurnKnob(self.scene, owner, joint, KNOB_ON if fact.predicate == "TurnOn"
                            else KNOB_OFF, version=self.version)
        info = self.scene.entity(owner).info
        if joint in info.handles:
            return Drawer(self.scene, owner, joint, open_it=fact.predicate == "Open",
                          version=self.version)
        if joint in info.doors and fact.predicate == "Close":
            return Door(self.scene, owner, joint, version=self.version)
        raise ValueError(f"the scripted expert cannot {fact.predicate} {fact.args[0]}: "
                         f"{owner}'s joint {joint!r} has no handle")

    def _closed_drawer(self, region: str) -> bool:
        """``region`` is inside a drawer that is shut (a place the held object cannot reach)."""
        from flowvla_bench.sim.predicates import holds

        if region in self.scene.entities:
            return False
        try:
            owner, joint = self.scene.articulation(region)
        except ValueError:  # a region of something without joints: a table, a basket
            return False
        return (joint in self.scene.entity(owner).info.handles
                and not holds(self.scene, Fact("Open", (region,), 0)))

    def _pushes(self, fact: Fact) -> bool:
        """v4: the instruction says push and the goal is a table region (slide, not carry)."""
        spec = self.scene.task.regions.get(fact.args[1])
        return (self.version == 4 and self.scene.task.language.split()[0].lower() == "push"
                and spec is not None and spec.target == TABLE)

    def act(self) -> np.ndarray:
        while self._skill is None:
            if not self._facts:
                return np.array([0, 0, 0, 0, 0, 0, OPEN])
            self._skill = self._skill_for(self._facts.pop(0))
            self._phase, self._steps, self._best, self._best_step = 0, 0, np.inf, 0
            self._fingers = None
            self._flipped = False
        skill = self._skill
        phase = skill.phases[self._phase]
        eef = skill.eef()
        target = phase.target()
        action = np.zeros(7)
        move = KP_POS * (target - eef)
        speed, rot_speed = phase.speed, phase.rot_speed
        if self.version >= 2 and self._phase and skill.phases[self._phase - 1].settle:
            ramp = min(1.0, (self._steps + 1) / RAMP_STEPS)
            speed, rot_speed = speed * ramp, rot_speed * ramp
        if phase.ends_on_stall and np.linalg.norm(target - eef) < CONTACT_ZONE:
            speed = min(speed, CONTACT_SPEED)
        action[:3] = move * min(1.0, speed / max(np.linalg.norm(move), 1e-9))
        held = None if phase.rot else skill.deferred_yaw(phase.name)
        rot_error = self._rot_error(phase.rot() if phase.rot else
                                    skill.down(skill.yaw if held is None else held))
        flippable = phase.rot is None and held is None
        if flippable and self._wrist_blocked(rot_error) and not self._flipped:
            # the gripper is symmetric: the same grasp half a turn round frees the wrist
            skill.yaw += np.pi * np.sign(self._q7())
            self._flipped = True
            rot_error = self._rot_error(skill.down(skill.yaw))
        turn = np.clip(KP_ROT * rot_error / OSC_ROT_MAX, -1, 1)
        action[3:6] = turn * min(1.0, rot_speed / max(np.linalg.norm(turn), 1e-9))
        action[6] = phase.gripper
        self._steps += 1
        error = float(np.linalg.norm(target - eef))
        if error < self._best - STALL_PROGRESS:
            self._best, self._best_step = error, self._steps
        stalled = phase.ends_on_stall and self._steps - self._best_step >= STALL_STEPS
        aligned = not phase.align or np.linalg.norm(rot_error) < ROT_TOL
        reached = error < phase.tol and aligned and self._steps >= phase.min_steps
        dropped = phase.holding and skill.dropped()
        finished = phase.done is not None and phase.done()
        budget = phase.max_steps
        if phase.settle and self.version >= 2:  # the fingers, not the count, end the wait
            reached, budget = self._fingers_settled(), budget * SETTLE_BUDGET
        if reached or stalled or dropped or finished or self._steps >= budget:
            logger.debug("%s: %s ended after %d steps (error %.4f, stalled %s)",
                         type(skill).__name__, phase.name, self._steps, error, stalled)
            jump = skill.after(phase.name)
            names = [p.name for p in skill.phases]
            self._phase = names.index(jump) if jump else self._phase + 1
            self._steps, self._best, self._best_step = 0, np.inf, 0
            self._fingers = None
            if self._phase == len(skill.phases):
                self._skill = None
        return action

    def _fingers_settled(self) -> bool:
        """The fingers moved less than FINGERS_STILL since the last step (called once per
        step), after SETTLE_MIN_STEPS steps."""
        robot = self.scene.robots[0]
        q = self.scene.mj_data.qpos[robot._ref_gripper_joint_pos_indexes["right"]].copy()
        moved = np.inf if self._fingers is None else float(np.abs(q - self._fingers).max())
        self._fingers = q
        return self._steps >= SETTLE_MIN_STEPS and moved < FINGERS_STILL

    def _q7(self) -> float:
        robot = self.scene.robots[0]
        return float(self.scene.mj_data.qpos[robot._ref_joint_pos_indexes[6]])

    def _wrist_blocked(self, rot_error: np.ndarray) -> bool:
        """The wrist joint (q7) is at its limit and the yaw still to go drives it further
        (pointing down, a positive world yaw moves q7 negative)."""
        q7 = self._q7()
        return (abs(q7) > Q7_LIMIT - 0.1 and q7 * rot_error[2] < 0
                and np.linalg.norm(rot_error) > ROT_TOL)

    def _rot_error(self, desired: np.ndarray) -> np.ndarray:
        robot = self.scene.robots[0]
        current = self.scene.mj_data.site_xmat[robot.eef_site_id["right"]].reshape(3, 3)
        return Rotation.from_matrix(desired @ current.T).as_rotvec()
