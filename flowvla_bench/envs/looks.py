"""Look factors of the domain-shift variants: edits of the compiled model that physics
never reads (lights, the headlight, material and geom colours, material choice, the
agentview camera pose). ``BaseLooks`` holds the base values they start from; each builder
returns a ``Look`` that applies one level. ``variants.FACTORS`` names the levels.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import mujoco

    from flowvla_bench.sim.scene import BDDLScene

AGENTVIEW = "agentview"
ROBOT_RECOLOUR_PREFIXES = ("robot0_", "gripper0_")  # the arm and its gripper, not the mount
TABLE_GEOM, TABLE_MATERIAL = "table_visual", "table_ceramic"
FLOOR_MATERIAL, WALLS_MATERIAL, METAL_MATERIAL = "floorplane", "walls_mat", "table_legs_metal"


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


def lighting(scale: float = 1.0, colour=(1.0, 1.0, 1.0), direction=None,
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


def table(tint=None, material: str | None = None) -> Look:
    """Tint the table top's material, or give the table top another material."""

    def look(m, base, scene):
        geom = m.geom(TABLE_GEOM).id
        if material is not None:
            m.geom_matid[geom] = _material_id(m, material)
        if tint is not None:
            mat = _material_id(m, TABLE_MATERIAL)
            m.mat_rgba[mat, :3] = base.mat_rgba[mat, :3] * np.asarray(tint)
    return look


def background(floor, walls) -> Look:
    def look(m, base, scene):
        for name, tint in ((FLOOR_MATERIAL, floor), (WALLS_MATERIAL, walls)):
            mat = _material_id(m, name)
            m.mat_rgba[mat, :3] = base.mat_rgba[mat, :3] * np.asarray(tint)
    return look


def camera(yaw_deg: float, shift, roll_deg: float) -> Look:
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


def robot_color(colour) -> Look:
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
