"""Household items of the LiberoLong scenes: mugs, moka pots, a book, a desk caddy, a pan.

Built like the groceries, bottom up with ``stacked``; mugs and pots carry their handle on
local +y, so a body grasp (across local x) never closes on it.
"""

from __future__ import annotations

from robosuite.models.objects import MujocoObject

from flowvla_bench.sim.objects.primitives import ObjectInfo, box, cyl, stacked

WHITE, BLACK = (0.95, 0.95, 0.93, 1), (0.05, 0.05, 0.06, 1)
STEEL, DARK_STEEL = (0.72, 0.73, 0.75, 1), (0.45, 0.46, 0.48, 1)


def _mug(name: str, body_rgba, band_rgba) -> MujocoObject:
    """A 6.4 cm mug, 8.5 cm tall, dark inside, a coloured band, a handle on local +y."""
    r, h = 0.032, 0.085
    return stacked(name, [
        cyl("body", r, 0.0, h, body_rgba),
        cyl("band", r + 0.0008, 0.035, 0.03, band_rgba),
        cyl("inside", r - 0.004, h, 0.0008, (0.25, 0.2, 0.15, 1)),
        box("handle_top", (0.005, 0.012, 0.004), 0.066, body_rgba, xy=(0, r + 0.01)),
        box("handle_bottom", (0.005, 0.012, 0.004), 0.02, body_rgba, xy=(0, r + 0.01)),
        box("handle_side", (0.005, 0.004, 0.027), 0.02, body_rgba, xy=(0, r + 0.022)),
    ], density=600, round_=False)


def porcelain_mug(name: str) -> MujocoObject:
    """LIBERO's white mug."""
    return _mug(name, WHITE, (0.85, 0.87, 0.9, 1))


def white_yellow_mug(name: str) -> MujocoObject:
    """LIBERO's yellow and white mug: a wide yellow band on white."""
    return _mug(name, WHITE, (0.95, 0.78, 0.1, 1))


def red_coffee_mug(name: str) -> MujocoObject:
    return _mug(name, (0.7, 0.08, 0.08, 1), (0.95, 0.95, 0.93, 1))


def moka_pot(name: str) -> MujocoObject:
    """An aluminium moka pot, 13 cm tall: boiler, waist, jug with a lid and knob, a black
    handle on local +y and a spout on -y."""
    return stacked(name, [
        cyl("boiler", 0.031, 0.0, 0.055, STEEL),
        cyl("waist", 0.024, 0.055, 0.01, DARK_STEEL),
        cyl("jug", 0.029, 0.065, 0.05, STEEL),
        cyl("lid", 0.027, 0.115, 0.007, DARK_STEEL),
        cyl("knob", 0.008, 0.122, 0.008, BLACK),
        box("handle", (0.006, 0.018, 0.02), 0.075, BLACK, xy=(0, 0.045)),
        box("spout", (0.006, 0.008, 0.006), 0.1, DARK_STEEL, xy=(0, -0.033)),
    ], density=500, round_=False)


def black_book(name: str) -> MujocoObject:
    """A closed black hardback lying flat: 6 cm across (local x, the grasp), 10 cm long."""
    half = (0.03, 0.05, 0.011)
    return stacked(name, [
        box("cover", half, 0.0, BLACK),
        box("pages", (half[0] - 0.002, half[1] + 0.0008, half[2] - 0.0025), 0.0025, WHITE,
            xy=(0.0015, 0.0)),
        box("title", (0.012, 0.03, 0.0005), 2 * half[2], (0.8, 0.65, 0.2, 1)),
    ], density=500, round_=False)


CADDY_INNER = (0.06, 0.09)  # half extents (x, y) of each compartment
CADDY_WALL_H, CADDY_WALL_T = 0.03, 0.006  # low walls: the palm passes over them


def desk_caddy(name: str) -> MujocoObject:
    """A wooden desk caddy with two compartments, front (local -x) and back (local +x), split
    by a divider; ``front_contain_region`` and ``back_contain_region`` lie on their floors."""
    ix, iy = CADDY_INNER
    t, wh = CADDY_WALL_T, CADDY_WALL_H
    wood, dark = (0.6, 0.45, 0.3, 1), (0.45, 0.32, 0.2, 1)
    ox, oy = 2 * ix + 1.5 * t, iy + t
    geoms = [box("floor", (ox, oy, 0.004), 0.0, wood)]
    for sign, side in ((1, "back"), (-1, "front")):
        geoms.append(box(f"wall_{side}", (t / 2, oy, wh / 2), 0.008, wood,
                         xy=(sign * (ox - t / 2), 0.0)))
    for sign, side in ((1, "left"), (-1, "right")):
        geoms.append(box(f"wall_{side}", (ox, t / 2, wh / 2), 0.008, dark,
                         xy=(0.0, sign * (oy - t / 2))))
    geoms.append(box("divider", (t / 2, iy, wh / 2 - 0.01), 0.008, dark))
    sites = [dict(name=f"{side}_contain_region", type="box", rgba="0 0 0 0",
                  pos=(sign * (ix + t / 2), 0.0, 0.008), size=(ix - 0.01, iy - 0.01, 0.001))
             for sign, side in ((1, "back"), (-1, "front"))]
    return stacked(name, geoms, density=500, round_=False, sites=sites)


def chefmate_8_frypan(name: str) -> MujocoObject:
    """An 8-inch non-stick frying pan with a long handle on local +y."""
    return stacked(name, [
        cyl("base", 0.09, 0.0, 0.006, BLACK),
        cyl("inside", 0.084, 0.006, 0.0008, (0.15, 0.15, 0.16, 1)),
        *[box(f"wall{k}", (0.004, 0.02, 0.015), 0.0, BLACK, xy=xy) for k, xy in enumerate(
            [(0.087, 0.0), (-0.087, 0.0)])],
        box("wall_back", (0.05, 0.004, 0.015), 0.0, BLACK, xy=(0.0, -0.087)),
        box("handle", (0.01, 0.07, 0.006), 0.02, BLACK, xy=(0.0, 0.15)),
    ], density=700, round_=False)


MUG_GRASP_HEIGHT = 0.062  # the palm (2.8 cm above the grip) clears the 8.6 cm rim
# the fingers on the jug's top half, the palm just over the lid's knob (13 cm): lower, the
# palm presses the knob and the pot tips in the hand
MOKA_GRASP_HEIGHT = 0.104

CATEGORIES = {
    "porcelain_mug": ObjectInfo(porcelain_mug, grasp="body", grasp_height=MUG_GRASP_HEIGHT),
    "white_yellow_mug": ObjectInfo(white_yellow_mug, grasp="body",
                                   grasp_height=MUG_GRASP_HEIGHT),
    "red_coffee_mug": ObjectInfo(red_coffee_mug, grasp="body", grasp_height=MUG_GRASP_HEIGHT),
    "moka_pot": ObjectInfo(moka_pot, grasp="body", grasp_height=MOKA_GRASP_HEIGHT),
    "black_book": ObjectInfo(black_book, grasp="body", grasp_height=0.016),
    "desk_caddy": ObjectInfo(desk_caddy, regions=("back_contain_region", "front_contain_region")),
    "chefmate_8_frypan": ObjectInfo(chefmate_8_frypan, grasp="rim", grasp_offset=0.087,
                                    grasp_height=0.012),
}
ALIASES = {"white_cabinet": "wooden_cabinet"}
