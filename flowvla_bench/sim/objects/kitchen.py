"""Kitchen ware: bowls, plates, ramekins, a cookie box, a wine bottle."""

from __future__ import annotations

from robosuite.models.objects import MujocoObject

from flowvla_bench.sim.objects.primitives import ObjectInfo, composite, ring


def akita_black_bowl(name: str) -> MujocoObject:
    """A black bowl, 10 cm across and 4 cm tall, with a 6 mm wall the gripper straddles."""
    r_out, half_h, base = 0.05, 0.02, 0.004
    black, inner = (0.06, 0.06, 0.07, 1), (0.16, 0.16, 0.18, 1)
    geoms = [dict(type="cylinder", size=(r_out - 0.004, base / 2), pos=(0, 0, -half_h + base / 2),
                  rgba=inner, name="base")]
    geoms += ring(16, r_out - 0.006, r_out, half_h - base / 2, base / 2, black, "wall")
    return composite(name, (r_out, r_out, half_h), geoms)


def plate(name: str) -> MujocoObject:
    """A white plate, 18 cm across, with a low rim."""
    r, half_h = 0.09, 0.007
    geoms = [dict(type="cylinder", size=(r - 0.01, 0.003), pos=(0, 0, -half_h + 0.003),
                  rgba=(0.92, 0.92, 0.9, 1), name="base")]
    # the rim stops 1 mm above the table so only the base touches it (fewer contacts)
    geoms += ring(20, r - 0.012, r, half_h - 0.0005, 0.0005, (0.8, 0.82, 0.85, 1), "rim")
    return composite(name, (r, r, half_h), geoms, density=600)


def ramekin(name: str) -> MujocoObject:
    """A small white porcelain cup with a blue glazed rim."""
    r, half_h = 0.045, 0.025
    white, blue = (0.95, 0.95, 0.93, 1), (0.15, 0.3, 0.75, 1)
    geoms = [dict(type="cylinder", size=(r - 0.005, 0.003), pos=(0, 0, -half_h + 0.003),
                  rgba=white, name="base")]
    geoms += ring(14, r - 0.008, r, half_h - 0.0055, -0.0045, white, "wall")
    geoms += ring(14, r - 0.008, r, 0.005, half_h - 0.005, blue, "rim")
    return composite(name, (r, r, half_h), geoms, density=800)


def cookie_box(name: str) -> MujocoObject:
    """A flat red cookie box lying down, with a yellow label band on top; 7 cm across its
    short side (local x), so the gripper can close across it."""
    half = (0.035, 0.08, 0.025)
    geoms = [
        dict(type="box", size=half, pos=(0, 0, 0), rgba=(0.75, 0.12, 0.1, 1), name="body"),
        dict(type="box", size=(half[0] + 0.001, 0.03, 0.0015), pos=(0, 0.02, half[2]),
             rgba=(0.95, 0.8, 0.2, 1), name="label"),
    ]
    return composite(name, (half[0] + 0.001, half[1], half[2] + 0.0015), geoms, density=150,
                      round=False)


def wine_bottle(name: str) -> MujocoObject:
    """A dark green wine bottle, 17 cm tall, with a long neck the gripper closes on (a grasp
    lower down would put the palm on the shoulder) and a red foil cap."""
    green, label, foil = (0.08, 0.25, 0.12, 1), (0.92, 0.88, 0.75, 1), (0.6, 0.08, 0.1, 1)
    half_h = 0.085
    geoms = [
        dict(type="cylinder", size=(0.03, 0.055), pos=(0, 0, -0.03), rgba=green, name="body"),
        dict(type="cylinder", size=(0.0305, 0.02), pos=(0, 0, -0.025), rgba=label,
             name="label"),
        dict(type="cylinder", size=(0.02, 0.0075), pos=(0, 0, 0.0325), rgba=green,
             name="shoulder"),
        dict(type="cylinder", size=(0.012, 0.0225), pos=(0, 0, 0.0625), rgba=green, name="neck"),
        dict(type="cylinder", size=(0.0125, 0.005), pos=(0, 0, half_h - 0.005), rgba=foil,
             name="cap"),
    ]
    return composite(name, (0.0305, 0.0305, half_h), geoms, density=500)


CATEGORIES = {
    "akita_black_bowl": ObjectInfo(akita_black_bowl, grasp="rim", grasp_offset=0.047,
                                   grasp_height=0.033),
    "plate": ObjectInfo(plate, grasp="rim", grasp_offset=0.084, grasp_height=0.01),
    "ramekin": ObjectInfo(ramekin, grasp="rim", grasp_offset=0.041, grasp_height=0.035),
    "cookie_box": ObjectInfo(cookie_box, grasp="body", grasp_height=0.035),
    "wine_bottle": ObjectInfo(wine_bottle, grasp="body", grasp_height=0.15),
}
ALIASES = {"cookies": "cookie_box", "glazed_rim_porcelain_ramekin": "ramekin"}
