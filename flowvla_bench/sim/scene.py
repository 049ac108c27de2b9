"""A robosuite environment built from one BDDL task: table arena, Panda, objects, fixtures.

It follows robosuite's hooks (``_load_model``, ``_setup_references``, ``_reset_internal``,
``_check_success``) and only orchestrates: objects come from ``objects``, predicates from
``predicates``, images from ``rendering``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from robosuite.controllers import load_composite_controller_config
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.errors import RandomizationError
from robosuite.utils.mjcf_utils import array_to_string
from robosuite.utils.placement_samplers import UniformRandomSampler

from flowvla_bench.sim.bddl import TABLE, TaskSpec, canonical_table
from flowvla_bench.sim.fit import fit_scales, fixture_pose
from flowvla_bench.sim.lean_control import LeanArmControl
from flowvla_bench.sim.objects import ObjectInfo, object_info
from flowvla_bench.sim.objects.primitives import scaled

TABLE_SIZE = (1.0, 1.2, 0.05)
TABLE_TOP = np.array((0.0, 0.0, 0.8))
CAMERAS = {"agentview": "agentview", "eye_in_hand": "robot0_eye_in_hand"}
# LIBERO-like front view: across the table, looking back at the robot, from above.
AGENTVIEW_POS = (0.5, 0.0, 1.8)
AGENTVIEW_TARGET = (-0.2, 0.0, 0.8)


class PlacementError(ValueError):
    """One sampled layout could not place an object: a rejected candidate, not a fatal error."""


@dataclass
class Entity:
    """An object or fixture instance of the task, with its compiled ids."""

    name: str
    category: str
    info: ObjectInfo
    model: object
    body_id: int = -1


@dataclass(frozen=True)
class RegionFrame:
    """A BDDL region resolved to a box in the world: centre, rotation, xy half-extents."""

    owner: str  # entity whose contact counts as touching the region (or TABLE)
    pos: np.ndarray
    rot: np.ndarray
    half: np.ndarray


def look_at_quat(pos, target) -> np.ndarray:
    """MuJoCo camera quaternion (w, x, y, z) looking from ``pos`` at ``target``, z up."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([right, up, -forward]).flatten())
    return quat


# An object whose region gives no :yaw_rotation is placed at this one yaw, as LIBERO's objects
# each keep one fixed rotation. It puts the object's x axis across the fingers of the home
# pose, so a body grasp needs no wrist turn. (The sampler still draws, so positions keep
# their rng stream.)
FIXED_YAW = (np.pi / 2, np.pi / 2)


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


class BDDLScene(ManipulationEnv):
    """The physical scene of one task. Observations and spaces live in ``envs``.

    Two speed-ups leave the physics bit-identical: control substeps run through
    ``LeanArmControl`` (robosuite's arithmetic without its Python glue; robosuite's own
    controllers still set each policy step's goal), and
    robosuite's own observables, which nothing here reads, are not computed
    (``robosuite_observables = True`` restores both robosuite paths).
    """

    table_top_z = float(TABLE_TOP[2])
    robosuite_observables = False

    def __init__(self, task: TaskSpec, control_freq: int = 20, **kwargs):
        self.task = canonical_table(task)  # LIBERO's room tables are our one main_table
        self.entities = {
            name: Entity(name, cat, object_info(cat), object_info(cat).build(name))
            for name, cat in {**self.task.fixtures, **self.task.objects}.items()
            if cat != "table"
        }
        # objects too large for the file's layout (LIBERO's own files), shrunk to fit; none
        # in the suites under tasks/, whose models stay as they were
        self.scales = fit_scales(self.task, {n: e.model for n, e in self.entities.items()},
                                 {n for n, e in self.entities.items() if e.info.fixture})
        for name, scale in self.scales.items():
            ent = self.entities[name]
            info = scaled(ent.info, scale)
            self.entities[name] = Entity(name, ent.category, info, info.build(name))
        super().__init__(
            robots="Panda",
            controller_configs=load_composite_controller_config(robot="Panda"),
            initialization_noise=None,
            use_camera_obs=False,
            has_renderer=False,
            has_offscreen_renderer=False,
            control_freq=control_freq,
            horizon=10**9,  # time limits belong to gymnasium's TimeLimit
            ignore_done=True,
            hard_reset=False,
            **kwargs,
        )

    # ------------------------------------------------------------------ model
    def _load_model(self):
        super()._load_model()
        robot = self.robots[0].robot_model
        robot.set_base_xpos(robot.base_xpos_offset["table"](TABLE_SIZE[0]))
        arena = TableArena(table_full_size=TABLE_SIZE, table_offset=TABLE_TOP)
        arena.set_origin([0, 0, 0])
        arena.set_camera("agentview", pos=list(AGENTVIEW_POS),
                         quat=list(look_at_quat(AGENTVIEW_POS, AGENTVIEW_TARGET)))
        for fact in self.task.init:
            ent = self.entities.get(fact.args[0])
            if fact.predicate == "On" and ent is not None and ent.info.fixture:
                self._place_fixture(ent, fact.args[1])
        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[robot],
            mujoco_objects=[e.model for e in self.entities.values()],
        )

    def _place_fixture(self, ent: Entity, region_name: str) -> None:
        """Fixtures are part of the model: placed once at their region's centre and mean yaw."""
        region = self.task.regions.get(region_name)
        if region is None or region.target != TABLE or not region.ranges:
            raise ValueError(f"{self.task.path}: fixture {ent.name} must be placed On a table "
                             f"region with :ranges, got {region_name!r}")
        (x, y), yaw = fixture_pose(region)
        pos = TABLE_TOP + np.array([x, y, -ent.model.bottom_offset[2]])
        root = ent.model.get_obj()
        root.set("pos", array_to_string(pos))
        root.set("quat", array_to_string(_yaw_quat(yaw)))

    def _initialize_sim(self, xml_string=None):
        super()._initialize_sim(xml_string)
        # Without multi-point convex collision a flat cylinder base rests on one contact
        # point, tilts and sinks 3 mm into the table.
        self.sim.model._model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_MULTICCD

    def _setup_references(self):
        super()._setup_references()
        m = self.sim.model._model
        self.mj_model, self.mj_data = m, self.sim.data._data
        self.names = list(self.entities)
        # body -> owning entity index (-1: table, -2: robot, arena, anything else)
        body_owner = np.full(m.nbody, -2, dtype=np.int64)
        for i, ent in enumerate(self.entities.values()):
            ent.body_id = m.body(ent.model.root_body).id
            body_owner[ent.body_id] = i
        body_owner[m.body("table").id] = -1
        for b in range(1, m.nbody):  # parents precede children in MuJoCo's body order
            if body_owner[b] == -2:
                body_owner[b] = body_owner[m.body_parentid[b]]
        self.geom_owner = body_owner[m.geom_bodyid]
        gripper = self.robots[0].gripper["right"]
        self.finger_geoms = {
            side: {m.geom(n).id for n in gripper.important_geoms[side]}
            for side in ("left_finger", "right_finger")
        }
        self._lean: LeanArmControl | None = None

    # ------------------------------------------------------------------ stepping
    def _pre_action(self, action, policy_step=False):
        if self.robosuite_observables:
            super()._pre_action(action, policy_step)
            return
        if policy_step:  # robosuite makes new controllers at every reset
            lean = self._lean
            if lean is None or not lean.serves(self):
                self._lean = LeanArmControl(self) if LeanArmControl.supports(self) else None
        if self._lean is None:
            super()._pre_action(action, policy_step)
        elif policy_step:
            self._lean.set_goal(action)
        else:
            self._lean.substep()

    def _update_observables(self, force=False):
        if self.robosuite_observables:
            super()._update_observables(force)

    def _get_observations(self, force_update=False):
        return super()._get_observations(force_update) if self.robosuite_observables else {}

    def reward(self, action=None) -> float:
        return float(self._check_success())

    def _check_success(self) -> bool:
        from flowvla_bench.sim.predicates import goal_satisfied

        return goal_satisfied(self)

    # ------------------------------------------------------------------ queries
    def entity(self, name: str) -> Entity:
        if name not in self.entities:
            raise ValueError(f"unknown object {name!r}; the task has: {', '.join(self.entities)}")
        return self.entities[name]

    def body_pos(self, name: str) -> np.ndarray:
        return self.mj_data.xpos[self.entity(name).body_id].copy()

    def body_mat(self, name: str) -> np.ndarray:
        return self.mj_data.xmat[self.entity(name).body_id].reshape(3, 3).copy()

    def joint_qpos(self, name: str, joint: str) -> float:
        return float(self.mj_data.joint(f"{name}_{joint}").qpos[0])

    def set_joint_qpos(self, name: str, joint: str, value: float) -> None:
        self.mj_data.joint(f"{name}_{joint}").qpos[0] = value

    def region(self, full_name: str) -> RegionFrame:
        """Resolve a region: table regions from their ranges, others from the owner's site."""
        spec = self.task.regions.get(full_name)
        if spec is not None and spec.target == TABLE:
            if not spec.ranges:
                raise ValueError(f"{self.task.path}: table region {full_name!r} needs :ranges")
            x0, y0, x1, y1 = spec.ranges[0]
            centre = TABLE_TOP + np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
            return RegionFrame(TABLE, centre, np.eye(3), np.array([(x1 - x0) / 2, (y1 - y0) / 2]))
        owner = spec.target if spec is not None else self._owner_of(full_name)
        site = self.mj_model.site(full_name)
        return RegionFrame(
            owner,
            self.mj_data.site_xpos[site.id].copy(),
            self.mj_data.site_xmat[site.id].reshape(3, 3).copy(),
            np.array(site.size[:2]),
        )

    def _owner_of(self, full_name: str) -> str:
        for name in sorted(self.entities, key=len, reverse=True):
            if full_name.startswith(name + "_"):
                return name
        raise ValueError(f"region {full_name!r} belongs to no object of the task")

    def contacts(self) -> set[tuple[int, int]]:
        """Unordered pairs of owners in contact (entity index, -1 table, -2 robot/other)."""
        n = self.mj_data.ncon
        if n == 0:
            return set()
        g1 = self.geom_owner[self.mj_data.contact.geom1[:n]]
        g2 = self.geom_owner[self.mj_data.contact.geom2[:n]]
        pairs = zip(g1.tolist(), g2.tolist(), strict=True)
        return {(min(a, b), max(a, b)) for a, b in pairs if a != b}

    def owner_index(self, name: str) -> int:
        return -1 if name == TABLE else self.names.index(name)

    def in_contact(self, a: str, b: str) -> bool:
        ia, ib = self.owner_index(a), self.owner_index(b)
        return (min(ia, ib), max(ia, ib)) in self.contacts()

    def is_grasped(self, name: str) -> bool:
        """Both fingers touch the object (robosuite's grasp criterion)."""
        idx = self.owner_index(name)
        touched = {side: False for side in self.finger_geoms}
        c = self.mj_data.contact
        for k in range(self.mj_data.ncon):
            a, b = int(c.geom1[k]), int(c.geom2[k])
            for side, geoms in self.finger_geoms.items():
                if (a in geoms and self.geom_owner[b] == idx) or (
                        b in geoms and self.geom_owner[a] == idx):
                    touched[side] = True
        return all(touched.values())

    # ------------------------------------------------------------------ placement
    def sample_placement(self, rng: np.random.Generator) -> None:
        """Place every movable object by its init facts (fixture joints first), then forward."""
        for fact in self.task.init:
            if fact.predicate in ("Open", "Close", "TurnOn", "TurnOff"):
                self._apply_joint_fact(fact.predicate, fact.args[0], rng)
        mujoco.mj_forward(self.mj_model, self.mj_data)
        placed: dict[str, tuple] = {}
        pending = [f for f in self.task.init if f.predicate in ("On", "In")
                   and f.args[0] in self.entities and not self.entities[f.args[0]].info.fixture]
        for _ in range(len(pending) + 1):  # objects on other objects wait for their support
            for fact in list(pending):
                obj, target = fact.args
                if target in self.entities and not self.entities[target].info.fixture:
                    if target not in placed:
                        continue
                    sampler = self._sampler(obj, (-0.005, 0.005), (-0.005, 0.005), rng)
                    placed.update(self._place(sampler, fact, placed, target))
                else:
                    frame = self.region(target)
                    # table regions span their ranges; object regions jitter by 5 mm
                    jitter = frame.half if frame.owner == TABLE else np.array([0.005, 0.005])
                    xr, yr = (-jitter[0], jitter[0]), (-jitter[1], jitter[1])
                    spec = self.task.regions.get(target)
                    yaw = tuple(spec.yaw_rotation[0]) if spec and spec.yaw_rotation else FIXED_YAW
                    sampler = self._sampler(obj, xr, yr, rng, yaw)
                    placed.update(self._place(sampler, fact, placed, tuple(frame.pos)))
                pending.remove(fact)
        if pending:
            raise ValueError(f"{self.task.path}: cannot resolve placement of {pending}")
        for pos, quat, model in placed.values():
            self.sim.data.set_joint_qpos(model.joints[0], np.concatenate([pos, quat]))
        mujoco.mj_forward(self.mj_model, self.mj_data)

    def _place(self, sampler: UniformRandomSampler, fact, placed: dict, reference) -> dict:
        """robosuite's placement of one object; its bare "Cannot place all objects" becomes a
        ``PlacementError`` that names the object and its region (the caller names the file)."""
        try:
            return sampler.sample(fixtures=placed, reference=reference, on_top=True)
        except RandomizationError as exc:
            obj, target = fact.args
            raise PlacementError(f"no free spot for {obj} "
                                 f"({fact.predicate} {target}) clear of {sorted(placed)}") from exc

    def _sampler(self, obj: str, x_range, y_range, rng, yaw=FIXED_YAW) -> UniformRandomSampler:
        """``yaw``: a region's ``(:yaw_rotation ((lo hi)))``; without one, ``FIXED_YAW``."""
        return UniformRandomSampler(
            name=f"{obj}_sampler", mujoco_objects=self.entity(obj).model,
            x_range=x_range, y_range=y_range, rotation=yaw,
            ensure_object_boundary_in_range=False, ensure_valid_placement=True,
            z_offset=0.002, rng=rng,  # drop from 2 mm, and clears the stacking check
        )

    def articulation(self, region_or_obj: str) -> tuple[str, str]:
        """(owner, joint) behind a region (a drawer) or an object (a stove's knob)."""
        owner = (region_or_obj if region_or_obj in self.entities
                 else self._owner_of(region_or_obj))
        joints = self.entities[owner].info.joints
        if not joints:
            raise ValueError(f"{region_or_obj!r} has no joint to open, close or switch")
        return owner, joints.get(region_or_obj[len(owner) + 1:]) or next(iter(joints.values()))

    def _apply_joint_fact(self, predicate: str, region_or_obj: str, rng: np.random.Generator):
        owner, joint = self.articulation(region_or_obj)
        lo, hi = {"Open": (0.15, 0.155), "Close": (0.0, 0.0),
                  "TurnOn": (1.0, 1.2), "TurnOff": (0.0, 0.0)}[predicate]
        if predicate == "Open" and joint in self.entity(owner).info.doors:
            lo, hi = 1.6, 1.75  # rad: a door swung well clear of its opening
        self.set_joint_qpos(owner, joint, float(rng.uniform(lo, hi)))
