"""Building blocks shared by the object families: ``ObjectInfo``, composites, fixtures."""

from __future__ import annotations

from collections.abc import Callable
from contextvars import ContextVar
from dataclasses import dataclass, field, replace
from importlib import resources

import numpy as np
from robosuite.models.objects import CompositeObject, MujocoObject, MujocoXMLObject
from scipy.spatial.transform import Rotation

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
    handles: dict[str, str] = field(default_factory=dict)  # drawer joint -> its handle site
    doors: tuple[str, ...] = ()  # hinged door joints, closed by pushing the door


# The uniform scale ``scaled`` builds at: set only while its builder runs, so every family's
# builders take no scale argument and a full-size build is exactly what it always was.
_SCALE: ContextVar[float] = ContextVar("object_scale", default=1.0)


def scaled(info: ObjectInfo, scale: float) -> ObjectInfo:
    """``info`` whose object is ``scale`` times its size about its centre (every geom, site
    and grasp dimension; its density, not its mass, stays): a stand-in fitted to a task's
    layout (``sim/fit.py``). Fixtures (MJCF files) are not scalable."""
    if info.fixture:
        raise ValueError("fixtures are MJCF files and cannot be scaled")

    def build(name: str) -> MujocoObject:
        token = _SCALE.set(scale)
        try:
            return info.build(name)
        finally:
            _SCALE.reset(token)
    return replace(info, build=build, grasp_offset=info.grasp_offset * scale,
                   grasp_height=info.grasp_height * scale)


def _scale_site(site: dict, scale: float) -> dict:
    """A site's pos and size (numbers or robosuite's "x y z" strings) times ``scale``."""
    out = dict(site)
    for key in ("pos", "size"):
        if key in site:
            values = np.asarray(site[key].split() if isinstance(site[key], str) else site[key],
                                dtype=float) * scale
            out[key] = " ".join(f"{v:.6g}" for v in values)
    return out


def ring(n: int, r_in: float, r_out: float, half_h: float, z: float, rgba,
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


def composite(name: str, half_size, geoms: list[dict], density: float = 400.0,
               round: bool = True, sites: list[dict] | None = None) -> CompositeObject:
    """A free-jointed rigid object from a list of geom dicts (positions relative to centre);
    ``sites`` are named sites (regions), and a geom dict with ``visual=True`` does not
    collide. Inside ``scaled``'s builder every length is scaled."""
    if (scale := _SCALE.get()) != 1.0:
        half_size = tuple(np.asarray(half_size, dtype=float) * scale)
        geoms = [dict(g, size=tuple(np.asarray(g["size"], dtype=float) * scale),
                      pos=tuple(np.asarray(g["pos"], dtype=float) * scale)) for g in geoms]
        sites = None if sites is None else [_scale_site(s, scale) for s in sites]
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
        sites=sites,
        obj_types=["visual" if g.get("visual") else "all" for g in geoms],
    )
    obj.round = round
    return obj


def xml_fixture(category: str) -> Callable[[str], MujocoObject]:
    """A builder for the MJCF fixture ``assets/<category>.xml``."""

    def build(name: str) -> MujocoObject:
        fname = str(ASSETS / f"{category}.xml")
        return MujocoXMLObject(fname, name=name, joints=None, obj_type="all",
                               duplicate_collision_geoms=True)
    return build


def half_extents(g: dict) -> np.ndarray:
    """Axis-aligned half extents of a geom about its own centre."""
    if g["type"] == "cylinder":  # always upright here
        r, h = g["size"]
        return np.array([r, r, h])
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    corners = corners * np.asarray(g["size"])
    if g.get("quat") is not None:
        w, x, y, z = g["quat"]
        corners = Rotation.from_quat([x, y, z, w]).apply(corners)
    return np.abs(corners).max(axis=0)


def stacked(name: str, geoms: list[dict], density: float, round_: bool,
             sites: list[dict] | None = None) -> MujocoObject:
    """A free-jointed composite from geoms whose ``pos`` is measured from the bottom centre.

    The geoms are shifted so the body frame is the bounding box centre; ``sites`` (also
    from the bottom centre) shift with them.
    """
    lo = np.min([np.asarray(g["pos"]) - half_extents(g) for g in geoms], axis=0)
    hi = np.max([np.asarray(g["pos"]) + half_extents(g) for g in geoms], axis=0)
    half = np.maximum(np.abs(lo), np.abs(hi))
    half[2] = (hi[2] - lo[2]) / 2
    shift = np.array([0.0, 0.0, lo[2] + half[2]])
    site_specs = []
    for s in sites or []:
        spec = dict(s)
        spec["pos"] = " ".join(f"{v:.6g}" for v in np.asarray(s["pos"]) - shift)
        spec["size"] = " ".join(f"{v:.6g}" for v in s["size"])
        site_specs.append(spec)
    located = [dict(g, pos=tuple(np.asarray(g["pos"]) - shift)) for g in geoms]
    return composite(name, tuple(half), located, density, round=round_, sites=site_specs)


def cyl(name: str, r: float, z0: float, h: float, rgba) -> dict:
    """An upright cylinder from height ``z0`` to ``z0 + h`` above the bottom."""
    return dict(type="cylinder", size=(r, h / 2), pos=(0, 0, z0 + h / 2), rgba=rgba, name=name)


def box(name: str, half, z0: float, rgba, xy=(0.0, 0.0), quat=None) -> dict:
    """A box whose bottom is at height ``z0`` (for an unrotated box)."""
    g = dict(type="box", size=tuple(half), pos=(xy[0], xy[1], z0 + half[2]), rgba=rgba,
             name=name)
    if quat is not None:
        g["quat"] = quat
    return g


# ----------------------------------------------------------------------- cans and jars
