"""The scripted expert's skills: pick-and-place, knob turning, drawers, doors.

A skill is a list of phases; each phase names an eef waypoint (evaluated every step), the
gripper command and when it ends. ``scripted.ScriptedExpert`` follows the phases. Geometry
comes from the simulator (privileged): ray casts for obstacle heights and free footprints,
body and site poses, joint positions.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from flowvla_bench.sim.scene import BDDLScene

OPEN, CLOSE = -1.0, 1.0
EXPERT_VERSIONS, EXPERT_VERSION = (1, 2, 3, 4), 2  # scripted.py says how they differ


def check_version(version: int) -> int:
    """``version`` if it is an expert version, else a clear error naming the valid ones."""
    if version not in EXPERT_VERSIONS:
        raise ValueError(f"unknown expert version {version!r}; valid: "
                         f"{', '.join(map(str, EXPERT_VERSIONS))}")
    return version


# Gripper pointing down, fingers closing along world y (the eef's x axis) at yaw 0.
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FINGER_HALF_OPEN = 0.04  # m, pad centre to gripper centre when open
FINGER_HALF_WIDTH = 0.014  # m, across the finger
FINGERTIP_BELOW_SITE = 0.012  # m, fingertip bottom below the grip site
# The hand (palm) footprint: long along the finger axis, its bottom above the grip site.
HAND_HALF_LENGTH, HAND_HALF_WIDTH, HAND_ABOVE_SITE = 0.10, 0.03, 0.03
ROT_TOL = 0.06  # rad; a waypoint is reached only with the gripper yaw aligned
CONTACT_ZONE, CONTACT_SPEED = 0.04, 0.4
RAY_TOP = 2.0  # m, rays for obstacle heights start here
PLACE_CLEARANCE = 0.004  # m between the held object's bottom and its support at release
INSERT_CLEARANCE = 0.015  # m above the support while carrying into an enclosure
FREE_SPOT_HEADROOM = 0.15  # m above a region within which an item blocks a spot
FOOTPRINT_MARGIN = 0.005  # m kept clear round a placed object's footprint
ENTRY_MARGIN = 0.12  # m in front of an enclosure's opening where the level carry starts
MAX_GRASPS = 4  # grasp attempts per object
SLIP_TOL = 0.015  # m the held object may move in the hand before it counts as dropped
Q7_LIMIT = 2.8973  # rad, the Panda's wrist joint (q7) range is +-Q7_LIMIT
Q7_SAFE = 2.3  # rad; grasp yaws are chosen to keep q7 within this
COMFORT_REACH = 0.55  # m from the robot base, in the horizontal plane
KNOB_GRIP_ABOVE = 0.025  # m, grip site above a knob's origin: fingertips just clear its base
DRAWER_OPEN = 0.15  # m a drawer is pulled out (Open reads above 0.06)
DRAWER_STANDOFF = 0.10  # m in front of a handle, where the gripper lines up
DRAWER_TILT = np.deg2rad(30)  # below level, for the gripper opening a drawer
DRAWER_SWING_Z = 1.1  # m, lowest height at which the gripper turns to point at a cabinet
DOOR_PUSH_BELOW_TOP = 0.08  # m: fingertips this far below the door's top; the palm pushes
DOOR_STANDOFF = 0.04  # m off the door's face where the fingertips come down
DOOR_LEAD = 0.25  # rad the push target runs ahead of the door
DOOR_PUSH_SPEED = 0.8  # action norm while pushing: faster and the door outruns the hand
KNOB_TURN_SPEED = 0.3  # rotation action norm while turning: faster and the fingers slip
# v3: a pick keeps its start yaw until the hand is this near (m, in xy) above the grasp, where
# the wrist camera sees the object and which way to turn to it
LATE_TURN_RADIUS = 0.04
# v4: pushing slides an object over the table with the closed fingers, the grip site
# PUSH_SITE_Z above it (the closed pads' bottom is 5.4 mm below the site; higher, the fingers
# press a plate's rim down onto the table and stall), from PUSH_STANDOFF behind the object's
# edge; the hand is aimed PUSH_LEAD past the contact, towards the goal, until the object's
# centre is within PUSH_TOL of the goal
PUSH_SITE_Z, PUSH_STANDOFF, PUSH_LEAD, PUSH_TOL = 0.014, 0.03, 0.03, 0.015
PUSH_OVER_EDGE = 0.005  # m inside the object's edge: the fingers have ridden up over it
PUSH_SPEED = 0.6  # position action norm while pushing: faster and the object slides off aim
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
    align: bool = True  # also wait for the gripper orientation to be within ROT_TOL
    min_steps: int = 0
    max_steps: int = 80
    rot: Callable[[], np.ndarray] | None = None  # eef orientation; None: down at the skill's yaw
    holding: bool = False  # the skill's object must stay grasped: a drop ends the phase
    done: Callable[[], bool] | None = None  # ends the phase early (e.g. a joint reached its goal)
    rot_speed: float = 1.0  # largest rotation action norm
    # closing the gripper: expert v2 ends it once the fingers are still (not at min_steps)
    settle: bool = False


class Skill:
    """A list of phases plus the geometry queries they share (ray casts, gripper yaw)."""

    obj: str | None = None  # the object held or worked on (its contacts are ignored)
    yaw: float = 0.0  # gripper yaw while pointing down
    phases: list[Phase]

    def __init__(self, scene: BDDLScene, version: int = EXPERT_VERSION):
        self.scene = scene
        self.version = version  # the expert's (scripted.py), where a skill's phases differ

    def after(self, phase: str) -> str | None:
        """Called when a phase ends; returns the phase to jump to, if not the next."""
        return None

    def deferred_yaw(self, phase: str) -> float | None:
        """A yaw to hold in ``phase`` instead of the skill's own, or None (turn to it)."""
        return None

    def eef(self) -> np.ndarray:
        robot = self.scene.robots[0]
        return self.scene.mj_data.site_xpos[robot.eef_site_id["right"]].copy()

    def current_yaw(self) -> float:
        robot = self.scene.robots[0]
        finger_axis = self.scene.mj_data.site_xmat[robot.eef_site_id["right"]].reshape(3, 3)[:, 0]
        return float(np.arctan2(-finger_axis[0], finger_axis[1]))

    def _gripper_yaw(self, direction: float, centre: np.ndarray, turn: float = 0.0) -> float:
        """Yaw that closes the fingers along ``direction``. The gripper is symmetric under pi,
        so of the equivalent yaws take the one that keeps the wrist joint (q7) mid-range:
        pointing down, q7 moves by roughly (change of base yaw q1) - (change of eef yaw).
        ``turn`` is a further yaw the skill will apply after grasping (turning a knob)."""
        robot, data = self.scene.robots[0], self.scene.mj_data
        q = data.qpos[robot._ref_joint_pos_indexes]
        yaw_now = self.current_yaw()
        base = robot.base_pos[:2]
        q1_change = np.arctan2(centre[1] - base[1], centre[0] - base[0]) - q[0]
        yaw0 = direction - np.pi / 2

        def cost(yaw: float) -> float:  # least rotation, unless it drives q7 to its limit
            q7 = q[6] + q1_change - (yaw - yaw_now)
            after_turn = 3.0 * max(0.0, abs(q7 - turn) - Q7_SAFE) if turn else 0.0
            return abs(yaw - yaw_now) + 3.0 * max(0.0, abs(q7) - Q7_SAFE) + after_turn

        return float(min((yaw0 + k * np.pi for k in range(-3, 4)), key=cost))

    def _surface_z(self, xy: np.ndarray, top: float = RAY_TOP) -> float:
        """Height of the highest geom at ``xy`` below ``top``, ignoring the robot and the
        skill's object."""
        m, d = self.scene.mj_model, self.scene.mj_data
        ignore = {-2} if self.obj is None else {-2, self.scene.owner_index(self.obj)}
        geom = np.array([-1], dtype=np.int32)
        group = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)  # collision geoms only
        z = top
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

    def _path_height(self, a: np.ndarray, b: np.ndarray, half_width: float = 0.05,
                     past_start: float = 0.0) -> float:
        """Highest obstacle under a corridor (10 cm wide by default) from ``a`` to ``b``,
        sampled finely enough along it to catch a drawer's 6 mm wall, and across it at most
        2.5 cm apart (a moka pot is 6 cm across). ``past_start`` extends it behind ``a``."""
        u = (b - a) / max(np.linalg.norm(b - a), 1e-9)
        a = a - past_start * u
        side = np.array([-u[1], u[0]]) * half_width
        n = max(2, int(np.linalg.norm(b - a) / 0.005))
        across = np.linspace(-1, 1, max(3, int(np.ceil(2 * half_width / 0.025)) + 1))
        return max(self._surface_z(a + (b - a) * k / n + w * side)
                   for k in range(n + 1) for w in across)

    def down(self, yaw: float) -> np.ndarray:
        return Rotation.from_euler("z", yaw).as_matrix() @ R_DOWN


class PickPlace(Skill):
    """Grasp ``obj`` (rim or body grasp from its ``ObjectInfo``) and set it on ``target``."""

    def __init__(self, scene: BDDLScene, obj: str, target: str,
                 version: int = EXPERT_VERSION):
        super().__init__(scene, version)
        self.obj, self.target = obj, target
        ent = scene.entity(obj)
        self.info, self.half_h = ent.info, -float(ent.model.bottom_offset[2])
        self.tried: list[float] = []  # grasp directions already tried
        self.spot: np.ndarray | None = None  # where in a target region, chosen once
        self.held_offset = np.zeros(3)  # object minus eef position once lifted
        self._plan()
        self.phases = [
            Phase("rise", lambda: np.array([*self.rise_xy, self.approach_z]), OPEN, tol=0.02,
                  align=False),
            Phase("approach", lambda: np.array([*self.grip[:2], self.approach_z]), OPEN,
                  tol=0.01),
            Phase("descend", lambda: self.grip, OPEN, tol=0.004, ends_on_stall=True),
            Phase("close", lambda: self.grip, CLOSE, tol=1.0, min_steps=10, max_steps=10,
                  settle=True),
            Phase("lift", lambda: np.array([*self.grip[:2], self.travel_z]), CLOSE, tol=0.008),
            # lowering also corrects xy, so carrying may end a few cm short
            Phase("carry", lambda: self._place_target("above"), CLOSE, tol=0.03, holding=True),
        ]
        if self.entry is not None:  # under a roof: in through the front, out the same way
            self.phases += [
                Phase("down", lambda: self._place_target("entry"), CLOSE, tol=0.01,
                      holding=True),
                Phase("insert", lambda: self._place_target("inside"), CLOSE, tol=0.01,
                      holding=True),
            ]
        self.phases += [
            Phase("lower", lambda: self._place_target("down"), CLOSE, tol=0.005,
                  ends_on_stall=True, holding=True),
            Phase("release", lambda: self.hold, OPEN, tol=1.0, min_steps=8, max_steps=8),
        ]
        if self.entry is not None:
            self.phases.append(Phase("out", lambda: np.array([*self.entry, self.hold[2]]),
                                     OPEN, tol=0.02, max_steps=40))
        self.phases.append(Phase("retreat", lambda: np.array(
            [*self.eef()[:2], self.hold[2] + 0.10]) if self.entry is not None
            else self.hold + [0, 0, 0.10], OPEN, tol=0.02, max_steps=30))

    def deferred_yaw(self, phase: str) -> float | None:
        if self.version != 3 or self.turning or phase not in ("rise", "approach"):
            return None
        # once begun, the turn goes on (turning moves the hand, which may leave the radius)
        self.turning = bool(np.linalg.norm(self.eef()[:2] - self.grip[:2]) <= LATE_TURN_RADIUS)
        return None if self.turning else self.start_yaw

    def _plan(self) -> None:
        centre = self.scene.body_pos(self.obj)
        self.start_z = centre[2]
        self.start_yaw, self.turning = self.current_yaw(), False
        self.rise_xy = self.eef()[:2]
        self.yaw, grip_xy = self._plan_grasp(centre)
        grip_z = centre[2] - self.half_h + self.info.grasp_height
        self.grip = np.array([*grip_xy, grip_z])
        # Travel heights clear every obstacle under the path: the open fingertips on the way
        # to the grasp, the held object's bottom on the way to the target.
        top = centre[2] + self.half_h  # the object's own top: the path rays ignore it
        self.approach_z = max(self.grip[2] + 0.05, top + FINGERTIP_BELOW_SITE + 0.02,
                              self._path_height(self.rise_xy, self.grip[:2])
                              + FINGERTIP_BELOW_SITE + 0.03)
        self.entry = self._entry_point()
        carried = max(0.05, float(self.scene.entity(self.obj).model.horizontal_radius) + 0.01)
        goal_xy = self._target_xy() if self.entry is None else self.entry
        self.travel_z = max(self.grip[2] + 0.06, self._path_height(
            self.grip[:2], goal_xy, carried) + self.info.grasp_height + 0.03)

    def _entry_point(self) -> np.ndarray | None:
        """For a target under a roof (a microwave's cavity), the point in front of its opening
        from which the held object goes in level; None when the target is open above."""
        if self.target in self.scene.entities:
            return None
        xy, floor = self._target_xy(), self._support_top() + 0.02
        if self._surface_z(xy) <= floor:
            return None
        front = self.scene.body_mat(self.scene.region(self.target).owner)[:2, 0]
        front = front / np.linalg.norm(front)
        for d in np.arange(0.02, 0.6, 0.01):
            if self._surface_z(xy + d * front) <= floor:
                return xy + (d + ENTRY_MARGIN) * front
        raise ValueError(f"the scripted expert finds no opening to reach {self.target}")

    def after(self, phase: str) -> str | None:
        if phase == "lower":
            self.hold = self.eef()  # release and retreat from where the object was set down
        held = self.scene.is_grasped(self.obj)
        lifted = self.scene.body_pos(self.obj)[2] - self.start_z > 0.02
        missed = phase == "lift" and not (held and lifted)
        if phase == "lift" and not missed:
            self.held_offset = self.scene.body_pos(self.obj) - self.eef()
        dropped = phase in ("carry", "down", "insert", "lower") and self.dropped()
        if (missed or dropped) and len(self.tried) < MAX_GRASPS:
            logger.debug("%s: grasp lost after %s; retrying from another side", self.obj, phase)
            self._plan()
            return "rise"
        return None

    def dropped(self) -> bool:
        """The held object has left the hand: not between both fingers and no longer where
        it was held. A finger losing contact for a moment while the object still rides in
        the hand (a moka pot leaning on the palm) is not a drop."""
        if self.scene.is_grasped(self.obj):
            return False
        offset = self.scene.body_pos(self.obj) - self.eef()
        return float(np.linalg.norm(offset - self.held_offset)) > SLIP_TOL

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
        # the hand must also clear what surrounds the target when the object is set down
        # there (a drawer's handles above it, a basket's walls)
        place_xy = self._target_xy()
        place_hand_z = self._support_top() + self.info.grasp_height + HAND_ABOVE_SITE

        def hand(at: np.ndarray, a: float) -> list[np.ndarray]:
            u = np.array([np.cos(a), np.sin(a)])
            t = np.array([-u[1], u[0]])
            return [at + r * u + s * HAND_HALF_LENGTH * u + w * HAND_HALF_WIDTH * t
                    for s in (-1, -0.5, 0.5, 1) for w in (-1, 1)]

        def pick_free(a: float) -> bool:
            u = np.array([np.cos(a), np.sin(a)])
            t = np.array([-u[1], u[0]])
            grip = centre[:2] + r * u
            fingers = [grip + (FINGER_HALF_OPEN + d) * u + w * FINGER_HALF_WIDTH * t
                       for d in (-0.005, 0.008, 0.02) for w in (-1, 0, 1)]
            return all(self._free_above(p, tip_z) for p in fingers) and all(
                self._free_above(p, tip_z + FINGERTIP_BELOW_SITE + HAND_ABOVE_SITE)
                for p in hand(centre[:2], a))

        def place_free(a: float) -> bool:
            return all(self._free_above(p, place_hand_z) for p in hand(place_xy, a))

        free = [a for a in angles if pick_free(a)]
        a = next((a for a in free if place_free(a)), free[0] if free else angles[0])
        self.tried.append(a)
        return self._gripper_yaw(a, centre), centre[:2] + r * np.array([np.cos(a), np.sin(a)])

    def _support_top(self) -> float:
        if self.target in self.scene.entities:
            ent = self.scene.entity(self.target)
            return float(self.scene.body_pos(self.target)[2] + ent.model.top_offset[2])
        return float(self.scene.region(self.target).pos[2])

    def _target_xy(self) -> np.ndarray:
        if self.target in self.scene.entities:
            return self.scene.body_pos(self.target)[:2]
        frame = self.scene.region(self.target)
        if self.spot is None:
            self.spot = self._free_spot(frame)
        return (frame.pos + frame.rot @ np.array([*self.spot, 0.0]))[:2]

    def _free_spot(self, frame) -> np.ndarray:
        """Where in the region (its local xy) the held object is clear: a second item goes
        beside the first, not on it. Clear means nothing stands above the region's floor
        under the object's footprint as it is turned now (a moka pot's handle included), nor
        above the fingertips where the open fingers of a body grasp reach at release (a
        basket's wall)."""
        fingers, tip_z = self._open_fingers()
        # tiers, strictest first: the footprint and the open fingers, the footprint alone,
        # then a disc as wide as the object's narrow side (a long box may fit only across)
        model = self.scene.entity(self.obj).model
        radius = float(min(model.total_size[:2]) if hasattr(model, "total_size")
                       else model.horizontal_radius) + FOOTPRINT_MARGIN
        steps = np.linspace(0.0, radius, max(2, int(np.ceil(radius / 0.004)) + 1))
        disc = np.array([d * np.array([np.cos(a), np.sin(a)]) for d in steps
                         for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)])
        footprint = self._footprint(FOOTPRINT_MARGIN)
        tiers = [(footprint, fingers), (footprint, fingers[:0]), (disc, fingers[:0])]
        # a margin for placement error: 1 cm, or a quarter of a small region
        inner = np.maximum(frame.half - 0.01, 0.75 * frame.half)
        grid = [np.array([x, y]) for x in np.linspace(-inner[0], inner[0], 7)
                for y in np.linspace(-inner[1], inner[1], 7)]
        floor = frame.pos[2] + 0.01
        top = frame.pos[2] + FREE_SPOT_HEADROOM  # rays start below a roof over the region

        def clear(p: np.ndarray, body: np.ndarray, tips: np.ndarray) -> bool:
            at = (frame.pos + frame.rot @ np.array([*p, 0.0]))[:2]
            return all(self._surface_z(at + q, top=top) < floor for q in body) and all(
                self._surface_z(at + q, top=top) < tip_z for q in tips)

        # under a roof the hand needs the middle of the enclosure; in the open, items pack
        # against the region's edge (room is left for a second one), nearest where the
        # object comes from among spots as far out
        covered = self._surface_z(frame.pos[:2]) > frame.pos[2] + FREE_SPOT_HEADROOM
        start = np.zeros(2) if covered else (
            frame.rot.T @ (self.scene.body_pos(self.obj) - frame.pos))[:2]
        for body, tips in tiers:
            free = [p for p in grid if clear(p, body, tips)]
            if free and covered:
                return min(free, key=lambda p: np.linalg.norm(p))
            if free:
                return min(free, key=lambda p: (-round(float(np.linalg.norm(p)) / 0.01),
                                                np.linalg.norm(p - start)))
        return np.zeros(2)

    def _footprint(self, margin: float) -> np.ndarray:
        """Points (xy offsets from the object's body) covering its collision geoms seen from
        above, grown by ``margin``, on a 4 mm lattice: a drawer's 6 mm wall cannot slip
        between them."""
        m, d = self.scene.mj_model, self.scene.mj_data
        centre = self.scene.body_pos(self.obj)[:2]
        owner = self.scene.owner_index(self.obj)
        points = []
        for g in np.flatnonzero((self.scene.geom_owner == owner) & (m.geom_group == 0)):
            offset, rot = d.geom_xpos[g][:2] - centre, d.geom_xmat[g].reshape(3, 3)[:2, :2]
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                hx, hy = m.geom_size[g][:2] + margin
                local = np.stack(np.meshgrid(np.linspace(-hx, hx, int(hx / 0.002) + 2),
                                             np.linspace(-hy, hy, int(hy / 0.002) + 2)), -1)
                local = local.reshape(-1, 2)
            else:  # spheres, cylinders, capsules: their radius; anything else its bound
                r = (m.geom_size[g][0] if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH
                     else m.geom_rbound[g]) + margin
                axis = np.linspace(-r, r, int(r / 0.002) + 2)
                local = np.stack(np.meshgrid(axis, axis), -1).reshape(-1, 2)
                local = local[np.linalg.norm(local, axis=1) <= r + 1e-9]
            points.append(offset + local @ rot.T)
        return np.unique(np.round(np.concatenate(points) / 0.004) * 0.004, axis=0)

    def _open_fingers(self) -> tuple[np.ndarray, float]:
        """Where a body grasp's fingers reach once opened at release (offsets from the
        object's body, along the axis they close on) and their tips' height there; none for
        rim grasps, whose hand ``_plan_grasp`` checks."""
        if self.info.grasp != "body":
            return np.zeros((0, 2)), np.inf
        x_axis = self.scene.body_mat(self.obj)[:2, 0]
        u = x_axis / np.linalg.norm(x_axis)
        t = np.array([-u[1], u[0]])
        points = np.array([s * (FINGER_HALF_OPEN + d) * u + w * FINGER_HALF_WIDTH * t
                           for s in (-1, 1) for d in (-0.006, 0.0, 0.006) for w in (-1, 0, 1)])
        tip_z = (self._support_top() + PLACE_CLEARANCE + self.info.grasp_height
                 - FINGERTIP_BELOW_SITE)
        return points, tip_z

    def _place_target(self, stage: str) -> np.ndarray:
        """Where the eef must be for the held object to be at ``stage``: ``above`` the target
        (or its entry) at travel height, at the ``entry`` or ``inside`` at insertion height, or
        set ``down`` on it. The grip offset is re-measured every step, so slip is corrected."""
        offset = self.scene.body_pos(self.obj) - self.eef()
        support = self._support_top() + self.half_h
        xy = self.entry if stage in ("above", "entry") and self.entry is not None else \
            self._target_xy()
        z = {"above": self.travel_z, "entry": support + INSERT_CLEARANCE - offset[2],
             "inside": support + INSERT_CLEARANCE - offset[2],
             "down": support + PLACE_CLEARANCE - offset[2]}[stage]
        return np.array([*(xy - offset[:2]), z])


class Push(Skill):
    """Slide ``obj`` over the table into ``target`` (a table region) with the closed fingers:
    lower them behind the object, on the line from the goal through its centre, and push
    along that line, re-aimed every step at the object's centre now. Fingers that ride up
    over the object's edge go back up and start again from where it is then."""

    def __init__(self, scene: BDDLScene, obj: str, target: str,
                 version: int = EXPERT_VERSION):
        super().__init__(scene, version)
        self.obj = obj
        self.goal = scene.region(target).pos[:2].copy()
        self.radius = float(scene.entity(obj).model.horizontal_radius)
        self.push_z = scene.table_top_z + PUSH_SITE_Z
        self.tries = 0
        self._plan()
        self.phases = [
            Phase("rise", lambda: np.array([*self.rise_xy, self.approach_z]), CLOSE,
                  tol=0.02, align=False),
            Phase("approach", lambda: np.array([*self.start[:2], self.approach_z]), CLOSE,
                  tol=0.01),
            Phase("descend", lambda: self.start, CLOSE, tol=0.01, ends_on_stall=True),
            # the target runs ahead of the object, so its error never shrinks: no stall test
            Phase("push", lambda: self.behind(-PUSH_LEAD), CLOSE, tol=0.0, speed=PUSH_SPEED,
                  done=lambda: self.arrived() or self.over_edge(), max_steps=160),
            Phase("retreat", lambda: self.eef() + [0, 0, 0.08], OPEN, tol=0.02,
                  max_steps=30),
        ]

    def _plan(self) -> None:
        centre = self.scene.body_pos(self.obj)
        d = self.direction()
        # the hand's long side along the push: it stays clear of what stands beside the line
        self.yaw = self._gripper_yaw(float(np.arctan2(d[1], d[0])), centre)
        self.rise_xy = self.eef()[:2]
        self.start = self.behind(PUSH_STANDOFF)
        self.approach_z = max(self.push_z + 0.05, self._path_height(
            self.rise_xy, self.start[:2], HAND_HALF_WIDTH) + FINGERTIP_BELOW_SITE + 0.03)

    def after(self, phase: str) -> str | None:
        if phase == "push" and self.over_edge() and self.tries < MAX_GRASPS:
            self.tries += 1
            self._plan()
            return "rise"
        return None

    def direction(self) -> np.ndarray:
        """Unit vector (xy) from the object's centre to the goal."""
        to_goal = self.goal - self.scene.body_pos(self.obj)[:2]
        return to_goal / max(float(np.linalg.norm(to_goal)), 1e-9)

    def behind(self, standoff: float) -> np.ndarray:
        """The fingertips' centre ``standoff`` behind the object's edge, at push height."""
        d = self.direction()
        xy = self.scene.body_pos(self.obj)[:2] - d * (self.radius + FINGER_HALF_WIDTH
                                                      + standoff)
        return np.array([*xy, self.push_z])

    def arrived(self) -> bool:
        return float(np.linalg.norm(self.goal - self.scene.body_pos(self.obj)[:2])) < PUSH_TOL

    def over_edge(self) -> bool:
        """The fingertips are above the object, inside its edge (they rode up over it)."""
        inside = np.linalg.norm(self.eef()[:2] - self.scene.body_pos(self.obj)[:2])
        return bool(inside < self.radius - PUSH_OVER_EDGE)


class TurnKnob(Skill):
    """Close the fingers on a knob's fin and yaw the wrist until the knob reaches ``goal``."""

    def __init__(self, scene: BDDLScene, owner: str, joint: str, goal: float,
                 version: int = EXPERT_VERSION):
        super().__init__(scene, version)
        m = scene.mj_model
        self.joint = f"{owner}_{joint}"
        self.body = int(m.jnt_bodyid[m.joint(self.joint).id])
        self.goal = goal
        d = scene.mj_data
        centre = d.xpos[self.body].copy()
        fin_across = d.xmat[self.body].reshape(3, 3)[:, 0]  # the fin is thin along local x
        sign = float(np.sign(d.xmat[self.body].reshape(3, 3)[:, 2] @ m.jnt_axis[
            m.joint(self.joint).id] or 1.0))  # world-up rotation turns the knob positively
        self.turn = sign * (goal - self.angle())
        self.yaw = self._gripper_yaw(float(np.arctan2(fin_across[1], fin_across[0])), centre,
                                     turn=self.turn)
        self.grip = centre + [0, 0, KNOB_GRIP_ABOVE]
        # the corridor is the hand's length wide and starts behind the eef: the wrist turns
        # to the knob's yaw on the way, sweeping the hand over what stands near (a moka pot)
        self.approach_z = max(self.grip[2] + 0.05, self._path_height(
            self.eef()[:2], self.grip[:2], HAND_HALF_LENGTH, HAND_HALF_LENGTH)
            + FINGERTIP_BELOW_SITE + 0.03)
        rise_xy = self.eef()[:2]
        reached = (lambda: self.angle() >= goal - 0.05) if goal > self.angle() else (
            lambda: self.angle() <= goal + 0.05)
        self.phases = [
            Phase("rise", lambda: np.array([*rise_xy, self.approach_z]), OPEN, tol=0.02,
                  align=False),
            Phase("approach", lambda: np.array([*self.grip[:2], self.approach_z]), OPEN,
                  tol=0.008),
            Phase("descend", lambda: self.grip, OPEN, tol=0.004, ends_on_stall=True),
            Phase("close", lambda: self.grip, CLOSE, tol=1.0, min_steps=10, max_steps=10,
                  settle=True),
            Phase("turn", lambda: self.grip, CLOSE, tol=1.0, rot=lambda: self.down(
                self.yaw + self.turn), done=reached, max_steps=60, rot_speed=KNOB_TURN_SPEED),
            Phase("release", lambda: self.grip, OPEN, tol=1.0, min_steps=8, max_steps=8,
                  rot=lambda: self.down(self.yaw + self.turn)),
            Phase("retreat", lambda: self.grip + [0, 0, 0.08], OPEN, tol=0.02, max_steps=30,
                  rot=lambda: self.down(self.yaw + self.turn)),
        ]

    def angle(self) -> float:
        return float(self.scene.mj_data.joint(self.joint).qpos[0])


class Drawer(Skill):
    """Open a drawer by closing the fingers around its handle and pulling, or close it by
    pushing the handle; the gripper points at the cabinet front for both."""

    def __init__(self, scene: BDDLScene, owner: str, joint: str, open_it: bool,
                 version: int = EXPERT_VERSION):
        super().__init__(scene, version)
        self.owner, self.open_it = owner, open_it
        self.joint = f"{owner}_{joint}"
        self.site = scene.mj_model.site(f"{owner}_{scene.entity(owner).info.handles[joint]}").id
        front = scene.body_mat(owner)[:, 0]  # fixtures face local +x
        self.n = np.array([front[0], front[1], 0.0]) / np.linalg.norm(front[:2])
        # opening tilts the gripper down a little (level, the Panda's wrist joint 6 sits at its
        # limit after the pull); pushing a drawer shut works best level
        self.rot_fwd = self._pointing(-self.n, DRAWER_TILT if open_it else 0.0)
        # turn first while still pointing down, so that the swing to point at the cabinet
        # is a plain pitch about the finger axis (a compound turn makes the arm flail)
        across = self.rot_fwd[:, 0]
        self.yaw = float(np.arctan2(-across[0], across[1]))
        handle = self.handle()
        start = self.eef()
        # the swing to point at the cabinet happens high: the wrist ends up behind the hand
        self.travel_z = max(start[2], handle[2] + 0.1, DRAWER_SWING_Z,
                            self._path_height(start[:2], (handle + DRAWER_STANDOFF * self.n)[:2])
                            + 0.08)
        fwd = lambda: self.rot_fwd  # noqa: E731
        # closing pushes a drawer that sticks out towards the robot: stand off less
        standoff = DRAWER_STANDOFF if open_it else DRAWER_STANDOFF / 2
        pre = lambda: self.handle() + standoff * self.n  # noqa: E731
        if open_it:
            grip = OPEN
            work = [
                Phase("reach", self.handle, OPEN, tol=0.004, ends_on_stall=True, rot=fwd),
                Phase("close", self.handle, CLOSE, tol=1.0, min_steps=10, max_steps=10, settle=True,
                      rot=fwd),
                Phase("pull", lambda: self.handle() + self.n * (DRAWER_OPEN - self.qpos()),
                      CLOSE, tol=0.004, ends_on_stall=True, rot=fwd,
                      done=lambda: self.qpos() >= DRAWER_OPEN - 0.005, max_steps=60),
                Phase("release", self.eef, OPEN, tol=1.0, min_steps=8, max_steps=8, rot=fwd),
            ]
        else:
            grip = CLOSE
            # fingertips on the handle's face, pushed a little past where it sits when closed
            work = [Phase("push", lambda: self.handle() - self.n * (self.qpos() + 0.01)
                          + self.n * (FINGERTIP_BELOW_SITE + 0.006), CLOSE, tol=0.004,
                          ends_on_stall=True, rot=fwd, done=lambda: self.qpos() < 0.002,
                          max_steps=60)]
        self.phases = [
            Phase("rise", lambda: np.array([*start[:2], self.travel_z]), grip, tol=0.05),
            Phase("swing", lambda: np.array([*pre()[:2], self.travel_z]), grip, tol=0.02,
                  rot=fwd),
            Phase("lower", pre, grip, tol=0.006, rot=fwd),
            *work,
            Phase("back", lambda: np.array([*pre()[:2], self.handle()[2]]), OPEN, tol=0.03,
                  rot=fwd, max_steps=30),
            # v1 turns back down here (the arm drifts while it turns, so this runs its whole
            # budget) and the next skill finishes it; v2 rises still pointing at the cabinet
            # and leaves the whole turn to the next skill
            Phase("lift", lambda: np.array([*pre()[:2], self.handle()[2] + 0.08]), OPEN,
                  tol=0.03, max_steps=20, rot=fwd if self.version >= 2 else None),
        ]

    def handle(self) -> np.ndarray:
        return self.scene.mj_data.site_xpos[self.site].copy()

    def qpos(self) -> float:
        return float(self.scene.mj_data.joint(self.joint).qpos[0])

    def _pointing(self, d: np.ndarray, tilt: float) -> np.ndarray:
        """Gripper pointing along horizontal ``d`` tilted ``tilt`` rad down, fingers closing
        horizontally: of the two such rolls, the one nearer the current finger axis."""
        robot = self.scene.robots[0]
        current = self.scene.mj_data.site_xmat[robot.eef_site_id["right"]].reshape(3, 3)
        across = np.array([-d[1], d[0], 0.0])
        if across @ current[:, 0] < 0:
            across = -across
        approach = np.cos(tilt) * d + np.sin(tilt) * np.array([0.0, 0.0, -1.0])
        return np.column_stack([across, np.cross(approach, across), approach])


class Door(Skill):
    """Close a hinged door by pushing its outer face with the side of the hand (fingers
    closed, the hand's long side along the door), following the door round."""

    def __init__(self, scene: BDDLScene, owner: str, joint: str,
                 version: int = EXPERT_VERSION):
        super().__init__(scene, version)
        m, d = scene.mj_model, scene.mj_data
        self.joint = f"{owner}_{joint}"
        jid = m.joint(self.joint).id
        self.body = int(m.jnt_bodyid[jid])
        self.axis_local = m.jnt_axis[jid].copy()
        panel = m.geom(f"{owner}_{joint}_frame")  # the door slab, along its local +y
        self.width = 2 * float(panel.size[1])
        self.face_x = float(panel.pos[0] + panel.size[0])
        top = float((d.xpos[self.body] + d.xmat[self.body].reshape(3, 3) @ (
            panel.pos + [0, 0, panel.size[2]]))[2])
        self.push_z = top - DOOR_PUSH_BELOW_TOP + FINGERTIP_BELOW_SITE
        # the hand's long side lies along the door and turns with it, so the palm pushes flat
        self.yaw = self._gripper_yaw(self._door_direction(), d.xpos[self.body])
        self._turned = self.yaw - (self._door_direction() - np.pi / 2)
        start = self.eef()
        self.travel_z = max(start[2], top + 0.08, self._path_height(
            start[:2], self.contact(0.0, DOOR_STANDOFF)[:2]) + 0.08)
        self.phases = [
            Phase("rise", lambda: np.array([*start[:2], self.travel_z]), CLOSE, tol=0.03,
                  align=False),
            Phase("approach", lambda: np.array([*self.contact(0.0, DOOR_STANDOFF)[:2],
                                                self.travel_z]), CLOSE, tol=0.01),
            Phase("descend", lambda: self.contact(0.0, DOOR_STANDOFF + HAND_HALF_WIDTH), CLOSE,
                  tol=0.006, rot=self.along_door),
            # the target runs ahead of the door, so its error never shrinks: no stall test
            Phase("push", lambda: self.contact(DOOR_LEAD, HAND_HALF_WIDTH - 0.01), CLOSE,
                  tol=0.004, rot=self.along_door,
                  speed=DOOR_PUSH_SPEED, done=lambda: self.angle() < 0.003, max_steps=160),
            Phase("retreat", lambda: self.eef() + [0, 0, 0.06], OPEN, tol=0.02, max_steps=20),
        ]

    def angle(self) -> float:
        return float(self.scene.mj_data.joint(self.joint).qpos[0])

    def _door_direction(self) -> float:
        """Heading of the door slab (its local +y) in the world, now."""
        along = self.scene.mj_data.xmat[self.body].reshape(3, 3)[:, 1]
        return float(np.arctan2(along[1], along[0]))

    def along_door(self) -> np.ndarray:
        return self.down(self._door_direction() - np.pi / 2 + self._turned)

    def contact(self, lead: float, standoff: float) -> np.ndarray:
        """Eef target: ``standoff`` off the door's outer face, 70% of the way to its free
        edge, with the door turned a further ``lead`` rad towards closed."""
        d = self.scene.mj_data
        rot = d.xmat[self.body].reshape(3, 3)
        axis = rot @ self.axis_local
        ahead = Rotation.from_rotvec(-min(lead, self.angle() + 0.02) * axis).as_matrix()
        local = np.array([self.face_x + standoff, 0.7 * self.width, 0.0])
        point = d.xpos[self.body] + ahead @ rot @ local
        return np.array([point[0], point[1], self.push_z])


