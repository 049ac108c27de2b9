"""Domain-shift variants: factors with named levels, applied to a scene at reset.

A variant is a set of ``factor=level`` choices, e.g. ``"lighting=darker,camera=alt1"``
(the empty string is the base scene). Every factor but ``distractors`` only edits fields
of the compiled model that physics never reads (lights, the headlight, material and geom
colours, material choice, the agentview camera pose), so the physical state is the same
as in the base scene. ``distractors`` adds objects that are not in the goal: the task
spec gains them before the scene is built, and they are placed, at rest and clear of
everything else, on top of the base scene's fixed initial state.

The two evaluation protocols (SimplerEnv's) are data here: ``PROTOCOLS``, and
``aggregate_success`` says how variant aggregation averages.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import mujoco

    from flowvla_bench.sim.bddl import TaskSpec
    from flowvla_bench.sim.scene import BDDLScene

logger = logging.getLogger(__name__)

AGENTVIEW = "agentview"
ROBOT_RECOLOUR_PREFIXES = ("robot0_", "gripper0_")  # the arm and its gripper, not the mount
TABLE_GEOM, TABLE_MATERIAL = "table_visual", "table_ceramic"
FLOOR_MATERIAL, WALLS_MATERIAL, METAL_MATERIAL = "floorplane", "walls_mat", "table_legs_metal"
DISTRACTOR_PREFIX = "distractor"
DISTRACTOR_MAX_RADIUS = 0.09  # m: only objects that fit between the task's objects
DISTRACTOR_AREA = ((-0.30, 0.22), (-0.38, 0.38))  # x, y ranges about the table centre (m)
DISTRACTOR_CLEARANCE = 0.01  # m between footprints
PLACEMENT_TRIES = 400


# --------------------------------------------------------------------------- looks
@dataclass
class BaseLooks:
    """The base values of every model field a look factor may edit."""

    light_pos: np.ndarray
    light_dir: np.ndarray
    light_diffuse: np.ndarray
    light_ambient: np.ndarray
    light_specular: np.ndarray
    headlight: np.ndarray  # rows: ambient, diffuse, specular
    cam_pos: np.ndarray
    cam_quat: np.ndarray
    geom_rgba: np.ndarray
    geom_matid: np.ndarray
    mat_rgba: np.ndarray

    @classmethod
    def capture(cls, m: mujoco.MjModel) -> BaseLooks:
        h = m.vis.headlight
        return cls(*(np.array(a) for a in (
            m.light_pos, m.light_dir, m.light_diffuse, m.light_ambient, m.light_specular,
            [h.ambient, h.diffuse, h.specular], m.cam_pos, m.cam_quat, m.geom_rgba,
            m.geom_matid, m.mat_rgba)))

    def restore(self, m: mujoco.MjModel) -> None:
        for name in ("light_pos", "light_dir", "light_diffuse", "light_ambient",
                     "light_specular", "cam_pos", "cam_quat", "geom_rgba", "geom_matid",
                     "mat_rgba"):
            getattr(m, name)[:] = getattr(self, name)
        m.vis.headlight.ambient, m.vis.headlight.diffuse, m.vis.headlight.specular = (
            self.headlight.copy())


Look = Callable[["mujoco.MjModel", BaseLooks, "BDDLScene"], None]


def _lighting(scale: float = 1.0, colour=(1.0, 1.0, 1.0), direction=None,
              headlight: float | None = None) -> Look:
    """Scale and tint every light and the headlight; optionally turn lights to ``direction``."""
    colour = np.asarray(colour)

    def look(m, base, scene):
        factor = scale * colour
        for name in ("light_diffuse", "light_ambient", "light_specular"):
            getattr(m, name)[:] = np.clip(getattr(base, name) * factor, 0, 1)
        head = np.clip(base.headlight * factor * (1.0 if headlight is None else headlight), 0, 1)
        m.vis.headlight.ambient, m.vis.headlight.diffuse, m.vis.headlight.specular = head
        if direction is not None:
            d = np.asarray(direction, float) / np.linalg.norm(direction)
            m.light_dir[:] = d
            m.light_pos[:] = np.array([0.0, 0.0, scene.table_top_z]) - 2.0 * d
    return look


def _material_id(m: mujoco.MjModel, name: str) -> int:
    import mujoco

    mid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, name)
    if mid < 0:
        raise ValueError(f"this scene has no material {name!r}, which the variant edits")
    return mid


def _table(tint=None, material: str | None = None) -> Look:
    """Tint the table top's material, or give the table top another material."""

    def look(m, base, scene):
        geom = m.geom(TABLE_GEOM).id
        if material is not None:
            m.geom_matid[geom] = _material_id(m, material)
        if tint is not None:
            mat = _material_id(m, TABLE_MATERIAL)
            m.mat_rgba[mat, :3] = base.mat_rgba[mat, :3] * np.asarray(tint)
    return look


def _background(floor, walls) -> Look:
    def look(m, base, scene):
        for name, tint in ((FLOOR_MATERIAL, floor), (WALLS_MATERIAL, walls)):
            mat = _material_id(m, name)
            m.mat_rgba[mat, :3] = base.mat_rgba[mat, :3] * np.asarray(tint)
    return look


def _camera(yaw_deg: float, shift, roll_deg: float) -> Look:
    """Orbit the agentview about the point it looks at on the table, shift it, roll it."""

    def look(m, base, scene):
        from scipy.spatial.transform import Rotation

        cam = m.camera(AGENTVIEW).id
        pos = base.cam_pos[cam]
        rot = Rotation.from_quat(np.roll(base.cam_quat[cam], -1))  # MuJoCo quats are w-first
        forward = -rot.as_matrix()[:, 2]  # cameras look down their -z axis
        t = (scene.table_top_z - pos[2]) / forward[2] if forward[2] < -1e-6 else 1.0
        pivot = pos + t * forward
        yaw = Rotation.from_euler("z", yaw_deg, degrees=True)
        new_pos = pivot + yaw.apply(pos - pivot) + np.asarray(shift)
        new_rot = yaw * rot * Rotation.from_euler("z", roll_deg, degrees=True)
        m.cam_pos[cam] = new_pos
        m.cam_quat[cam] = np.roll(new_rot.as_quat(), 1)
    return look


def _robot_geoms(m: mujoco.MjModel) -> np.ndarray:
    names = [m.body(b).name for b in range(m.nbody)]
    bodies = np.array([n.startswith(ROBOT_RECOLOUR_PREFIXES) for n in names])
    return np.flatnonzero(bodies[m.geom_bodyid])


def _robot_color(colour) -> Look:
    """Recolour the arm: each part keeps its brightness, hue becomes ``colour``.

    Both the visual geoms (with their materials) and the collision geoms the low-poly
    render path draws are recoloured, so whatever the renderer shows changes colour.
    """
    colour = np.asarray(colour, float)

    def tint(rgb: np.ndarray) -> np.ndarray:
        lum = rgb @ np.array([0.299, 0.587, 0.114])
        return np.clip(colour * (lum / 0.92)[..., None], 0, 1)  # the white shell -> colour

    def look(m, base, scene):
        geoms = _robot_geoms(m)
        mats = np.unique(base.geom_matid[geoms])
        mats = mats[mats >= 0]
        shared = set(np.flatnonzero(np.isin(base.geom_matid, mats))) - set(geoms)
        if shared:
            raise ValueError(f"robot materials are shared with non-robot geoms {sorted(shared)}")
        m.mat_rgba[mats, :3] = tint(base.mat_rgba[mats, :3])
        # A geom's own rgba overrides its material unless it is MuJoCo's default grey.
        own = geoms[(base.geom_matid[geoms] < 0) | np.any(
            np.abs(base.geom_rgba[geoms] - (0.5, 0.5, 0.5, 1.0)) > 1e-6, axis=1)]
        m.geom_rgba[own, :3] = tint(base.geom_rgba[own, :3])
    return look


@dataclass(frozen=True)
class Level:
    description: str
    look: Look | None = None  # None: the level changes the task (distractors)
    count: int = 0  # distractors only


FACTORS: dict[str, dict[str, Level]] = {
    "lighting": {
        "darker": Level("all lights and the headlight at 40%", _lighting(0.4)),
        "brighter": Level("all lights and the headlight at 160%", _lighting(1.6)),
        "warm": Level("warm (orange) light", _lighting(1.1, (1.0, 0.82, 0.6))),
        "side": Level("key light from the robot's left side, dim headlight",
                      _lighting(1.3, direction=(0.15, -1.0, -0.5), headlight=0.35)),
    },
    "table": {
        "wood": Level("brown table top", _table(tint=(0.62, 0.42, 0.24))),
        "dark": Level("dark slate table top", _table(tint=(0.22, 0.22, 0.25))),
        "green": Level("green felt-like table top", _table(tint=(0.30, 0.55, 0.32))),
        "metal": Level("brushed-steel table top", _table(material=METAL_MATERIAL)),
    },
    "background": {
        "dark": Level("dark floor and walls", _background((0.3, 0.3, 0.32), (0.3, 0.3, 0.32))),
        "brown": Level("brown floor, beige walls",
                       _background((0.62, 0.45, 0.3), (0.9, 0.82, 0.68))),
        "blue": Level("blue floor and walls", _background((0.45, 0.55, 0.85), (0.35, 0.45, 0.8))),
    },
    "distractors": {
        "few": Level("2 extra objects that are not in the goal", count=2),
        "more": Level("4 extra objects that are not in the goal", count=4),
    },
    "camera": {
        "alt1": Level("agentview orbited 20 deg about the table point it looks at, 10 cm lower",
                      _camera(20.0, (0.0, 0.0, -0.10), 0.0)),
        "alt2": Level("agentview orbited -15 deg, 8 cm back and up, rolled 4 deg",
                      _camera(-15.0, (0.08, 0.0, 0.08), 4.0)),
    },
    "robot_color": {
        "red": Level("red arm", _robot_color((0.80, 0.12, 0.10))),
        "blue": Level("blue arm", _robot_color((0.12, 0.28, 0.85))),
        "black": Level("black arm", _robot_color((0.12, 0.12, 0.13))),
    },
}


# --------------------------------------------------------------------------- parsing
@dataclass(frozen=True)
class Variant:
    """Chosen levels, in ``FACTORS`` order; no choices is the base scene."""

    choices: tuple[tuple[str, str], ...] = ()

    @property
    def is_base(self) -> bool:
        return not self.choices

    def level(self, factor: str) -> str | None:
        return dict(self.choices).get(factor)

    @property
    def looks(self) -> list[Level]:
        return [FACTORS[f][lv] for f, lv in self.choices if FACTORS[f][lv].look is not None]

    def __str__(self) -> str:
        return ",".join(f"{f}={lv}" for f, lv in self.choices)


def _valid() -> str:
    return "; ".join(f"{f}: {', '.join(levels)}" for f, levels in FACTORS.items())


def parse_variant(spec: str | Mapping[str, str] | Variant | None) -> Variant:
    """``"lighting=darker,camera=alt1"``, a ``{factor: level}`` mapping, or None/"" (base).

    An unknown factor or level, or a factor given twice, raises ``ValueError`` listing the
    valid factors and levels.
    """
    if spec is None or isinstance(spec, Variant):
        return spec or Variant()
    if isinstance(spec, str):
        pairs = []
        for part in filter(None, (p.strip() for p in spec.split(","))):
            factor, sep, level = (s.strip() for s in part.partition("="))
            if not sep:
                raise ValueError(f"variant part {part!r} is not factor=level; valid: {_valid()}")
            pairs.append((factor, level))
    elif isinstance(spec, Mapping):
        pairs = list(spec.items())
    else:
        raise ValueError(f"variant must be a 'factor=level,...' string or a mapping, "
                         f"got {type(spec).__name__}")
    chosen: dict[str, str] = {}
    for factor, level in pairs:
        if factor not in FACTORS:
            raise ValueError(f"unknown variant factor {factor!r}; valid factors and levels: "
                             f"{_valid()}")
        if level not in FACTORS[factor]:
            raise ValueError(f"unknown level {level!r} for variant factor {factor!r}; valid "
                             f"levels: {', '.join(FACTORS[factor])}")
        if factor in chosen:
            raise ValueError(f"variant factor {factor!r} given twice")
        chosen[factor] = level
    return Variant(tuple((f, chosen[f]) for f in FACTORS if f in chosen))


def id_suffix(factor: str, level: str) -> str:
    """``("robot_color", "red")`` -> ``"RobotColor-Red"``, as in gym ids."""
    camel = "".join(w.capitalize() for w in factor.split("_"))
    return f"{camel}-{level.capitalize()}"


# --------------------------------------------------------------------------- applying looks
class SceneLooks:
    """Applies the look factors of a variant to one scene's compiled model.

    Every ``apply`` starts from the base values captured here, so variants never compound.
    Whatever prepares the model for drawing (the renderer's low-poly robot recolouring)
    must run inside ``unapplied()``, which re-captures the base afterwards.
    """

    def __init__(self, scene: BDDLScene):
        self.scene = scene
        self.base = BaseLooks.capture(scene.mj_model)
        self.variant = Variant()

    def apply(self, variant: Variant) -> None:
        m = self.scene.mj_model
        if variant.is_base and self.variant.is_base:
            return  # the base scene is never written to
        import mujoco

        self.base.restore(m)
        for level in variant.looks:
            level.look(m, self.base, self.scene)
        self.variant = variant
        mujoco.mj_camlight(m, self.scene.mj_data)  # camera and light poses from the model

    @contextlib.contextmanager
    def unapplied(self) -> Iterator[None]:
        variant = self.variant
        self.apply(Variant())
        try:
            yield
        finally:
            self.base = BaseLooks.capture(self.scene.mj_model)
            self.apply(variant)


# --------------------------------------------------------------------------- distractors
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


# --------------------------------------------------------------------------- protocols
PROTOCOLS: dict[str, dict[str, list[str]]] = {
    # SimplerEnv's visual matching: the scene that looks like the training data.
    "visual_matching": {"base": [""]},
    # Variant aggregation: every level of every factor; averaged per factor, then over factors.
    "variant_aggregation": {f: [f"{f}={lv}" for lv in levels] for f, levels in FACTORS.items()},
}


def protocol_variants(protocol: str) -> dict[str, list[str]]:
    """The variant strings to evaluate under a protocol, grouped by factor."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")
    return PROTOCOLS[protocol]


def protocols_variants(protocols: Iterable[str]) -> list[str | None]:
    """Every variant string the protocols evaluate, in order and once each; None is the
    default scene."""
    return list(dict.fromkeys(v or None for protocol in protocols
                              for levels in protocol_variants(protocol).values()
                              for v in levels))


def aggregate_success(success: Mapping[str, float]) -> dict[str, float]:
    """Variant aggregation from success rates keyed by variant string: the mean over each
    factor's levels, and ``"all"``, the mean of the factor means. Every level is needed."""
    out = {}
    for factor, variants in PROTOCOLS["variant_aggregation"].items():
        missing = [v for v in variants if v not in success]
        if missing:
            raise ValueError(f"variant aggregation needs results for {missing}")
        out[factor] = float(np.mean([success[v] for v in variants]))
    out["all"] = float(np.mean(list(out.values())))
    return out
