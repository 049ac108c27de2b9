"""Procedural stand-ins for LIBERO's scanned objects, built from MJCF primitives.

Movable objects are robosuite ``CompositeObject``s with a free joint. Articulated fixtures
(the cabinet, the stove) are MJCF files in ``assets/`` loaded as ``MujocoXMLObject``s.
Every object declares how the expert grasps it (``grasp``) and the named regions it
offers to BDDL (``regions``: site names inside the object, e.g. ``top_side``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources

import numpy as np
from robosuite.models.objects import CompositeObject, MujocoObject, MujocoXMLObject

ASSETS = resources.files("flowvla_bench.sim") / "assets"

# Friction: high sliding friction and torsional friction keep grasps from slipping.
GRIP_FRICTION = (1.5, 0.01, 0.0005)


@dataclass(frozen=True)
class ObjectInfo:
    """What the rest of the engine needs to know about a category beyond its MJCF."""

    build: Callable[[str], MujocoObject]
    fixture: bool = False
    # "rim": fingers straddle a wall at distance ``grasp_offset`` from the centre;
    # "body": fingers close across the whole object at its centre.
    grasp: str = "body"
    grasp_offset: float = 0.0
    grasp_height: float = 0.0  # above the object's bottom
    regions: tuple[str, ...] = ()
    joints: dict[str, str] = field(default_factory=dict)  # region -> joint that opens it


def _ring(n: int, r_in: float, r_out: float, half_h: float, z: float, rgba,
          name: str) -> list[dict]:
    """Box geoms approximating a cylindrical wall, as in robosuite's HollowCylinderObject."""
    half_w = r_out * np.sin(np.pi / n) * 1.05  # slight overlap, no gaps between segments
    half_t = (r_out - r_in) / 2
    r_mid = (r_out + r_in) / 2
    geoms = []
    for i in range(n):
        a = 2 * np.pi * i / n
        geoms.append(
            dict(
                type="box",
                size=(half_t, half_w, half_h),
                pos=(r_mid * np.cos(a), r_mid * np.sin(a), z),
                quat=(np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)),
                rgba=rgba,
                name=f"{name}{i}",
            )
        )
    return geoms


class RoundCompositeObject(CompositeObject):
    """A composite whose footprint is a disc, so placement spacing uses its true radius."""

    @property
    def horizontal_radius(self) -> float:
        return float(self.total_size[0]) if self.round else super().horizontal_radius


def _composite(name: str, half_size, geoms: list[dict], density: float = 400.0,
               round: bool = True) -> CompositeObject:
    """A free-jointed rigid object from a list of geom dicts (positions relative to centre)."""
    obj = RoundCompositeObject(
        name=name,
        total_size=half_size,
        geom_types=[g["type"] for g in geoms],
        geom_sizes=[g["size"] for g in geoms],
        geom_locations=[g["pos"] for g in geoms],
        geom_quats=[g.get("quat") for g in geoms],
        geom_names=[g["name"] for g in geoms],
        geom_rgbas=[g["rgba"] for g in geoms],
        geom_frictions=[GRIP_FRICTION] * len(geoms),
        geom_condims=[4] * len(geoms),
        density=density,
        solref=(0.01, 1.0),
        solimp=(0.95, 0.99, 0.001),
        locations_relative_to_center=True,
    )
    obj.round = round
    return obj


def akita_black_bowl(name: str) -> MujocoObject:
    """A black bowl, 10 cm across and 4 cm tall, with a 6 mm wall the gripper straddles."""
    r_out, half_h, base = 0.05, 0.02, 0.004
    black, inner = (0.06, 0.06, 0.07, 1), (0.16, 0.16, 0.18, 1)
    geoms = [dict(type="cylinder", size=(r_out - 0.004, base / 2), pos=(0, 0, -half_h + base / 2),
                  rgba=inner, name="base")]
    geoms += _ring(16, r_out - 0.006, r_out, half_h - base / 2, base / 2, black, "wall")
    return _composite(name, (r_out, r_out, half_h), geoms)


def plate(name: str) -> MujocoObject:
    """A white plate, 18 cm across, with a low rim."""
    r, half_h = 0.09, 0.007
    geoms = [dict(type="cylinder", size=(r - 0.01, 0.003), pos=(0, 0, -half_h + 0.003),
                  rgba=(0.92, 0.92, 0.9, 1), name="base")]
    # the rim stops 1 mm above the table so only the base touches it (fewer contacts)
    geoms += _ring(20, r - 0.012, r, half_h - 0.0005, 0.0005, (0.8, 0.82, 0.85, 1), "rim")
    return _composite(name, (r, r, half_h), geoms, density=600)


def ramekin(name: str) -> MujocoObject:
    """A small white porcelain cup with a blue glazed rim."""
    r, half_h = 0.045, 0.025
    white, blue = (0.95, 0.95, 0.93, 1), (0.15, 0.3, 0.75, 1)
    geoms = [dict(type="cylinder", size=(r - 0.005, 0.003), pos=(0, 0, -half_h + 0.003),
                  rgba=white, name="base")]
    geoms += _ring(14, r - 0.008, r, half_h - 0.0055, -0.0045, white, "wall")
    geoms += _ring(14, r - 0.008, r, 0.005, half_h - 0.005, blue, "rim")
    return _composite(name, (r, r, half_h), geoms, density=800)


def cookie_box(name: str) -> MujocoObject:
    """A flat red cookie box lying down, with a yellow label band on top; 7 cm across its
    short side (local x), so the gripper can close across it."""
    half = (0.035, 0.08, 0.025)
    geoms = [
        dict(type="box", size=half, pos=(0, 0, 0), rgba=(0.75, 0.12, 0.1, 1), name="body"),
        dict(type="box", size=(half[0] + 0.001, 0.03, 0.0015), pos=(0, 0.02, half[2]),
             rgba=(0.95, 0.8, 0.2, 1), name="label"),
    ]
    return _composite(name, (half[0] + 0.001, half[1], half[2] + 0.0015), geoms, density=150,
                      round=False)


def _fixture(category: str) -> Callable[[str], MujocoObject]:
    def build(name: str) -> MujocoObject:
        fname = str(ASSETS / f"{category}.xml")
        return MujocoXMLObject(fname, name=name, joints=None, obj_type="all",
                               duplicate_collision_geoms=True)
    return build


CATEGORIES: dict[str, ObjectInfo] = {
    "akita_black_bowl": ObjectInfo(akita_black_bowl, grasp="rim", grasp_offset=0.047,
                                   grasp_height=0.033),
    "plate": ObjectInfo(plate, grasp="rim", grasp_offset=0.084, grasp_height=0.01),
    "ramekin": ObjectInfo(ramekin, grasp="rim", grasp_offset=0.041, grasp_height=0.035),
    "cookie_box": ObjectInfo(cookie_box, grasp="body", grasp_height=0.035),
    "wooden_cabinet": ObjectInfo(
        _fixture("wooden_cabinet"), fixture=True,
        regions=("top_side", "top_region", "middle_region", "bottom_region"),
        joints={"top_region": "top_drawer", "middle_region": "middle_drawer",
                "bottom_region": "bottom_drawer"},
    ),
    "flat_stove": ObjectInfo(_fixture("flat_stove"), fixture=True, regions=("cook_region",),
                             joints={"cook_region": "knob"}),
}

# LIBERO's category names for our stand-ins.
ALIASES = {"cookies": "cookie_box", "glazed_rim_porcelain_ramekin": "ramekin"}


def object_info(category: str) -> ObjectInfo:
    """Look up a category (or a LIBERO alias of one); unknown names list the valid ones."""
    key = ALIASES.get(category, category)
    if key not in CATEGORIES:
        known = ", ".join(sorted(set(CATEGORIES) | set(ALIASES)))
        raise ValueError(f"unknown object category {category!r}; known categories: {known}")
    return CATEGORIES[key]
