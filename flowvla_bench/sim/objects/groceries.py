"""Groceries of the LiberoObject scenes, and the basket they go into.

Each item is a stack of primitives built from its bottom up (``primitives.stacked``), so its body
frame sits at the centre of its bounding box as the engine expects. Items differ in colour,
in proportions (a can, a jar, three bottles, two cartons, three boxes) and in label pattern:
labels are thin bands or patches standing 0.5-1 mm proud of the body. Every item is at most
6.2 cm across its local x axis, the axis a body grasp closes across (the Panda's fingers
open to about 8 cm).
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import MujocoObject

from flowvla_bench.sim.objects.primitives import ObjectInfo, box, cyl, stacked

WHITE = (0.95, 0.95, 0.93, 1)
LABEL = 0.0008  # m a label stands proud of the surface under it
# The basket: inner floor (x, y) half extents, wall height and thickness, floor thickness.
BASKET_INNER = (0.09, 0.068)
BASKET_WALL_H, BASKET_WALL_T, BASKET_FLOOR_T = 0.06, 0.006, 0.008
# The rim is a flat lip 2.2 cm wide: wide enough that the expert's obstacle rays (2 cm
# apart along its path) always see the basket's edge.
BASKET_LIP = 0.022
# The contain region stops this far short of the walls: an item "in" the basket has its
# centre over the floor, not over a wall.
BASKET_REGION_MARGIN = 0.01


def alphabet_soup(name: str) -> MujocoObject:
    """A tall soup can, 5.6 cm across and 10 cm tall: red upper label, white lower label,
    a thin gold stripe between them, tin rims."""
    r, h = 0.028, 0.10
    tin, red, gold = (0.7, 0.7, 0.72, 1), (0.78, 0.1, 0.1, 1), (0.85, 0.7, 0.2, 1)
    return stacked(name, [
        cyl("body", r, 0.0, h, tin),
        cyl("label_white", r + LABEL, 0.006, 0.04, WHITE),
        cyl("label_gold", r + LABEL, 0.046, 0.006, gold),
        cyl("label_red", r + LABEL, 0.052, 0.042, red),
    ], density=450, round_=True)


def tomato_sauce(name: str) -> MujocoObject:
    """A squat glass jar, 6 cm across and 8.5 cm tall with its lid: dark red sauce, a cream
    label band with a green stripe, a green metal lid."""
    r, h = 0.030, 0.072
    sauce, cream, green = (0.55, 0.07, 0.04, 1), (0.95, 0.88, 0.66, 1), (0.12, 0.45, 0.18, 1)
    return stacked(name, [
        cyl("body", r, 0.0, h, sauce),
        cyl("label", r + LABEL, 0.018, 0.032, cream),
        cyl("label_stripe", r + 2 * LABEL, 0.03, 0.006, green),
        cyl("neck", 0.025, h, 0.004, sauce),
        cyl("lid", 0.027, h + 0.004, 0.01, green),
    ], density=500, round_=True)


# ----------------------------------------------------------------------- bottles
def ketchup(name: str) -> MujocoObject:
    """A red bottle, 5.2 cm across and 13.4 cm tall: a white label with a green keystone
    stripe, a short shoulder and a white cap."""
    r, h = 0.026, 0.11
    red, green = (0.8, 0.06, 0.04, 1), (0.2, 0.55, 0.25, 1)
    return stacked(name, [
        cyl("body", r, 0.0, h, red),
        cyl("label", r + LABEL, 0.035, 0.04, WHITE),
        cyl("label_stripe", r + 2 * LABEL, 0.05, 0.008, green),
        cyl("shoulder", 0.018, h, 0.012, red),
        cyl("cap", 0.012, h + 0.012, 0.012, WHITE),
    ], density=400, round_=True)


def bbq_sauce(name: str) -> MujocoObject:
    """A squat dark-brown bottle, 6 cm across and 11.9 cm tall: an orange label band with a
    black stripe, a short neck and a black cap."""
    r, h = 0.030, 0.095
    brown, orange, black = (0.28, 0.12, 0.05, 1), (0.95, 0.5, 0.1, 1), (0.05, 0.05, 0.05, 1)
    return stacked(name, [
        cyl("body", r, 0.0, h, brown),
        cyl("label", r + LABEL, 0.02, 0.045, orange),
        cyl("label_stripe", r + 2 * LABEL, 0.036, 0.01, black),
        cyl("neck", 0.015, h, 0.012, brown),
        cyl("cap", 0.017, h + 0.012, 0.012, black),
    ], density=400, round_=True)


def salad_dressing(name: str) -> MujocoObject:
    """A tall slim bottle, 4.8 cm across and 15.2 cm tall: pale-yellow dressing, a white
    label with two green stripes, a short neck and a green cap."""
    r, h = 0.024, 0.13
    dressing, green = (0.93, 0.85, 0.5, 1), (0.15, 0.5, 0.2, 1)
    return stacked(name, [
        cyl("body", r, 0.0, h, dressing),
        cyl("label", r + LABEL, 0.03, 0.05, WHITE),
        cyl("label_stripe_low", r + 2 * LABEL, 0.038, 0.005, green),
        cyl("label_stripe_high", r + 2 * LABEL, 0.067, 0.005, green),
        cyl("neck", 0.014, h, 0.01, dressing),
        cyl("cap", 0.015, h + 0.01, 0.012, green),
    ], density=400, round_=True)


# ----------------------------------------------------------------------- cartons
def milk(name: str) -> MujocoObject:
    """A gable-top milk carton, 5.6 cm square and 14.4 cm tall: white, with a blue band and a
    blue stripe on the gable. The gable's ridge runs along x, so a grasp across x also
    bears on its upright triangular ends."""
    a, h = 0.028, 0.11
    blue = (0.15, 0.35, 0.8, 1)
    gable = np.sqrt(0.5) * a  # a square rotated 45 deg about x whose diagonal spans the top
    q = (np.cos(np.pi / 8), np.sin(np.pi / 8), 0.0, 0.0)
    return stacked(name, [
        box("body", (a, a, h / 2), 0.0, WHITE),
        box("label", (a + LABEL, a + LABEL, 0.018), 0.04, blue),
        box("gable", (a, gable, gable), h - gable, WHITE, quat=q),
        box("gable_stripe", (0.008, gable + LABEL, gable + LABEL), h - gable, blue, quat=q),
        box("fin", (a, 0.002, 0.005), h + a - 0.004, WHITE),
    ], density=350, round_=False)


def orange_juice(name: str) -> MujocoObject:
    """A tall flat-topped carton, 5.4 cm square and 15.5 cm tall: orange, with a green
    stripe, a white band near the top and a white screw cap."""
    a, h = 0.027, 0.145
    orange, green = (0.98, 0.55, 0.05, 1), (0.2, 0.6, 0.15, 1)
    return stacked(name, [
        box("body", (a, a, h / 2), 0.0, orange),
        box("label_stripe", (a + LABEL, a + LABEL, 0.005), 0.05, green),
        box("label_band", (a + LABEL, a + LABEL, 0.008), 0.115, WHITE),
        cyl("cap", 0.011, h, 0.012, WHITE),
    ], density=300, round_=False)


# ----------------------------------------------------------------------- boxes
def cream_cheese(name: str) -> MujocoObject:
    """A flat foil-wrapped block lying down, 5.4 x 8 x 3.6 cm: silver, with a blue band
    wrapped across its middle and a white stripe on the band."""
    half = (0.027, 0.04, 0.018)
    silver, blue = (0.78, 0.8, 0.84, 1), (0.1, 0.25, 0.65, 1)
    return stacked(name, [
        box("body", half, 0.0, silver),
        box("label", (half[0] + LABEL, 0.018, half[2] + LABEL), -LABEL, blue),
        box("label_stripe", (0.012, 0.006, 0.0005), 2 * half[2] + LABEL, WHITE),
    ], density=350, round_=False)


def butter(name: str) -> MujocoObject:
    """A long pack lying down, 5 x 12 x 3.6 cm: pale yellow, with red end bands and a white
    central panel on top."""
    half = (0.025, 0.06, 0.018)
    yellow, red = (0.98, 0.88, 0.45, 1), (0.75, 0.12, 0.1, 1)
    band = (half[0] + LABEL, 0.006, half[2] + LABEL)
    return stacked(name, [
        box("body", half, 0.0, yellow),
        box("label_end_a", band, -LABEL, red, xy=(0.0, 0.045)),
        box("label_end_b", band, -LABEL, red, xy=(0.0, -0.045)),
        box("label_panel", (0.015, 0.025, 0.0005), 2 * half[2], WHITE),
    ], density=350, round_=False)


def chocolate_pudding(name: str) -> MujocoObject:
    """A small upright box, 4.6 x 7 x 8.5 cm: chocolate brown, with a cream top band and a
    white stripe across its faces."""
    half = (0.023, 0.035, 0.0425)
    brown, cream = (0.33, 0.18, 0.08, 1), (0.95, 0.85, 0.65, 1)
    return stacked(name, [
        box("body", half, 0.0, brown),
        box("label_band", (half[0] + LABEL, half[1] + LABEL, 0.012), 0.06, cream),
        box("label_stripe", (half[0] + LABEL, half[1] + LABEL, 0.003), 0.025, WHITE),
    ], density=350, round_=False)


# ----------------------------------------------------------------------- basket
def basket(name: str) -> MujocoObject:
    """An open wicker basket, 22 x 18 cm outside: a flat floor, 6 cm walls with darker woven
    bands outside, a flat lip round the top. Its ``contain_region`` site lies on the floor's
    top surface."""
    ix, iy = BASKET_INNER
    t, wh, ft, lip = BASKET_WALL_T, BASKET_WALL_H, BASKET_FLOOR_T, BASKET_LIP
    wicker, weave, rim = (0.74, 0.56, 0.33, 1), (0.52, 0.36, 0.2, 1), (0.6, 0.43, 0.25, 1)
    ox, oy = ix + t, iy + t
    geoms = [box("floor", (ox, oy, ft / 2), 0.0, wicker)]
    walls = {"x": ((t / 2, oy, wh / 2), (ix + t / 2, 0.0)),
             "y": ((ix, t / 2, wh / 2), (0.0, iy + t / 2))}
    for axis, (half, (px, py)) in walls.items():
        for sign, side in ((1, "pos"), (-1, "neg")):
            xy = (sign * px, sign * py)
            geoms.append(box(f"wall_{axis}_{side}", half, ft, wicker, xy=xy))
            # a band standing proud on the outside face only, so the inside stays smooth
            out = np.array([sign * (t / 2 + LABEL / 2), 0.0] if axis == "x"
                           else [0.0, sign * (t / 2 + LABEL / 2)])
            band = ((LABEL / 2, oy, 0.006) if axis == "x" else (ix, LABEL / 2, 0.006))
            for k, z in enumerate((0.012, 0.032)):
                geoms.append(box(f"weave_{axis}_{side}{k}", band, ft + z, weave,
                                  xy=tuple(np.array(xy) + out)))
            # the lip runs from the inner face outwards
            lip_xy = ((sign * (ix + lip / 2), 0.0) if axis == "x" else (0.0, sign * (iy + lip / 2)))
            lip_half = ((lip / 2, iy + lip, 0.003) if axis == "x" else (ix + lip, lip / 2, 0.003))
            geoms.append(box(f"rim_{axis}_{side}", lip_half, ft + wh - 0.006, rim, xy=lip_xy))
    site = dict(name="contain_region", type="box", rgba="0 0 0 0",
                pos=(0.0, 0.0, ft),
                size=(ix - BASKET_REGION_MARGIN, iy - BASKET_REGION_MARGIN, 0.001))
    return stacked(name, geoms, density=900, round_=False, sites=[site])


# Body grasps close 3.5 cm below an item's top: the palm is 3 cm above the grip point, so
# it stays clear of the top, and the fingers bear on the item's upper body.
PALM_CLEARANCE = 0.035


def _grasped_below_top(build) -> ObjectInfo:
    height = 2 * float(build("probe").total_size[2])
    return ObjectInfo(build, grasp="body", grasp_height=round(height - PALM_CLEARANCE, 4))


CATEGORIES = {
    **{b.__name__: _grasped_below_top(b) for b in (
        alphabet_soup, tomato_sauce, ketchup, bbq_sauce, salad_dressing, milk, orange_juice,
        chocolate_pudding)},
    # flat boxes lying down: the fingertips (1.2 cm below the grip point) clear the table
    "cream_cheese": ObjectInfo(cream_cheese, grasp="body", grasp_height=0.024),
    "butter": ObjectInfo(butter, grasp="body", grasp_height=0.024),
    "basket": ObjectInfo(basket, regions=("contain_region",)),
}
# LIBERO's libero_object files use these same category names; its other suites call the
# cream cheese a box in their language only.
ALIASES: dict[str, str] = {}
