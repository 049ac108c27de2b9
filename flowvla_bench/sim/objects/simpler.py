"""Objects of the Simpler-style tasks (SimplerEnv's WidowX scenes): spoon, towel, carrot,
eggplant, two blocks and a yellow basket. The plate comes from ``kitchen``.

Long objects lie along their local y axis, so the expert's body grasp (fingers closing
across local x at the body origin) closes across them; the origin is the bounding box
centre, which for the spoon lies on the handle and for the carrot and eggplant on the
thick part. The towel is a thin rigid cloth-like slab (MuJoCo has no cloth here); its
stripes are visual only.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from robosuite.models.objects import MujocoObject

from flowvla_bench.sim.objects.primitives import ObjectInfo, composite

_ALONG_Y = (np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0)  # cylinder axis z -> y


def spoon(name: str) -> MujocoObject:
    """A steel spoon, 15 cm long: a 1.4 cm wide handle (the grasp point) and an oval bowl."""
    steel, dark = (0.78, 0.79, 0.82, 1), (0.45, 0.47, 0.52, 1)
    half = (0.02, 0.075, 0.006)
    geoms = [
        dict(type="box", size=(0.007, 0.0525, 0.005), pos=(0, -0.0225, -0.001), rgba=dark,
             name="handle"),
        dict(type="ellipsoid", size=(0.02, 0.027, 0.006), pos=(0, 0.048, 0), rgba=steel,
             name="bowl"),
    ]
    return composite(name, half, geoms, density=1200, round=False)


def towel(name: str) -> MujocoObject:
    """A blue kitchen towel folded flat, 16 x 13 cm and 6 mm thick, with white stripes."""
    half = (0.08, 0.065, 0.003)
    geoms = [dict(type="box", size=half, pos=(0, 0, 0), rgba=(0.16, 0.3, 0.62, 1), name="cloth")]
    geoms += [dict(type="box", size=(0.0795, 0.005, 0.0002), pos=(0, y, half[2]),
                   rgba=(0.93, 0.93, 0.9, 1), name=f"stripe{i}", visual=True)
              for i, y in enumerate((-0.04, 0.04))]
    return composite(name, half, geoms, density=300, round=False)


def carrot(name: str) -> MujocoObject:
    """An orange carrot, 16 cm with its leaves, tapering to the tip; slightly flat so it
    rests without rolling."""
    orange, green = (0.95, 0.45, 0.08, 1), (0.2, 0.6, 0.15, 1)
    half_h = 0.015
    geoms = [
        dict(type="ellipsoid", size=(0.017, 0.055, half_h), pos=(0, 0.0, 0), rgba=orange,
             name="root"),
        dict(type="ellipsoid", size=(0.009, 0.03, 0.008), pos=(0, -0.05, -half_h + 0.008),
             rgba=orange, name="tip"),
        dict(type="box", size=(0.012, 0.014, 0.004), pos=(0, 0.068, -0.002), rgba=green,
             name="leaves"),
    ]
    return composite(name, (0.018, 0.082, half_h), geoms, density=500, round=False)


def eggplant(name: str) -> MujocoObject:
    """A dark purple eggplant, 14 cm long and 5.6 cm thick, with a green calyx and stem."""
    purple, green = (0.32, 0.08, 0.36, 1), (0.25, 0.5, 0.15, 1)
    half_h, dy = 0.026, -0.0275  # shift so the bounding box is centred on the origin
    geoms = [
        dict(type="ellipsoid", size=(0.028, 0.055, half_h), pos=(0, dy, 0), rgba=purple,
             name="body"),
        dict(type="ellipsoid", size=(0.018, 0.03, 0.017), pos=(0, 0.05 + dy, -half_h + 0.017),
             rgba=purple, name="neck"),
        dict(type="cylinder", size=(0.012, 0.008), pos=(0, 0.08 + dy, -half_h + 0.016),
             quat=_ALONG_Y, rgba=green, name="calyx"),
        dict(type="cylinder", size=(0.004, 0.012), pos=(0, 0.098 + dy, -half_h + 0.016),
             quat=_ALONG_Y, rgba=green, name="stem"),
    ]
    return composite(name, (0.028, 0.083, half_h), geoms, density=350, round=False)


def _block(half: float, rgba) -> Callable[[str], MujocoObject]:
    def build(name: str) -> MujocoObject:
        return composite(name, (half, half, half),
                         [dict(type="box", size=(half, half, half), pos=(0, 0, 0), rgba=rgba,
                               name="body")], density=300, round=False)
    return build


green_block = _block(0.02, (0.15, 0.62, 0.22, 1))  # 4 cm cube
yellow_block = _block(0.025, (0.95, 0.8, 0.12, 1))  # 5 cm cube

BASKET_HALF = (0.13, 0.11, 0.025)  # 26 x 22 x 5 cm outside
BASKET_WALL, BASKET_FLOOR = 0.008, 0.006


def yellow_basket(name: str) -> MujocoObject:
    """An open yellow plastic basket, 26 x 22 x 5 cm; region ``contain_region`` is its floor."""
    hx, hy, hz = BASKET_HALF
    yellow, rim = (0.96, 0.78, 0.1, 1), (0.85, 0.65, 0.05, 1)
    w, f = BASKET_WALL / 2, BASKET_FLOOR / 2
    wall_h, wall_z = hz - f, f
    geoms = [dict(type="box", size=(hx, hy, f), pos=(0, 0, -hz + f), rgba=rim, name="floor")]
    geoms += [dict(type="box", size=(w, hy, wall_h), pos=(s * (hx - w), 0, wall_z), rgba=yellow,
                   name=f"wall_x{i}") for i, s in enumerate((-1, 1))]
    geoms += [dict(type="box", size=(hx - 2 * w, w, wall_h), pos=(0, s * (hy - w), wall_z),
                   rgba=yellow, name=f"wall_y{i}") for i, s in enumerate((-1, 1))]
    inner = (hx - 2 * w - 0.005, hy - 2 * w - 0.005)
    sites = [dict(name="contain_region", type="box", pos=f"0 0 {-hz + BASKET_FLOOR}",
                  size=f"{inner[0]} {inner[1]} 0.001", rgba="0 0 0 0")]
    return composite(name, BASKET_HALF, geoms, density=400, sites=sites, round=False)


CATEGORIES = {
    "spoon": ObjectInfo(spoon, grasp="body", grasp_height=0.013),
    "towel": ObjectInfo(towel, grasp="body", grasp_height=0.004),
    "carrot": ObjectInfo(carrot, grasp="body", grasp_height=0.016),
    "eggplant": ObjectInfo(eggplant, grasp="body", grasp_height=0.027),
    "green_block": ObjectInfo(green_block, grasp="body", grasp_height=0.022),
    "yellow_block": ObjectInfo(yellow_block, grasp="body", grasp_height=0.027),
    "yellow_basket": ObjectInfo(yellow_basket, grasp="rim", grasp_offset=0.126,
                                grasp_height=0.04, regions=("contain_region",)),
}
# SimplerEnv's model ids for the objects ours stand in for
ALIASES = {"bridge_spoon_generated_modified": "spoon", "table_cloth_generated_shorter": "towel",
           "bridge_carrot_generated_modified": "carrot"}
