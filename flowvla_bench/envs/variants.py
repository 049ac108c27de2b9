"""Domain-shift variants: factors with named levels, applied to a scene at reset.

A variant is a set of ``factor=level`` choices, e.g. ``"lighting=darker,camera=alt1"``
(the empty string is the base scene). Every factor but ``distractors`` is a look
(``envs/looks.py``): it edits only fields of the compiled model that physics never reads,
so the physical state is the same as in the base scene. ``distractors`` adds objects that
are not in the goal (``envs/distractors.py``): the task spec gains them before the scene is
built, and they are placed, at rest and clear of everything else, on top of the base
scene's fixed initial state. The evaluation protocols are in ``envs/protocols.py``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from flowvla_bench.envs import looks
from flowvla_bench.envs.looks import BaseLooks, Look

if TYPE_CHECKING:
    from flowvla_bench.sim.scene import BDDLScene


@dataclass(frozen=True)
class Level:
    description: str
    look: Look | None = None  # None: the level changes the task (distractors)
    count: int = 0  # distractors only


FACTORS: dict[str, dict[str, Level]] = {
    "lighting": {
        "darker": Level("all lights and the headlight at 40%", looks.lighting(0.4)),
        "brighter": Level("all lights and the headlight at 160%", looks.lighting(1.6)),
        "warm": Level("warm (orange) light", looks.lighting(1.1, (1.0, 0.82, 0.6))),
        "side": Level("key light from the robot's left side, dim headlight",
                      looks.lighting(1.3, direction=(0.15, -1.0, -0.5), headlight=0.35)),
    },
    "table": {
        "wood": Level("brown table top", looks.table(tint=(0.62, 0.42, 0.24))),
        "dark": Level("dark slate table top", looks.table(tint=(0.22, 0.22, 0.25))),
        "green": Level("green felt-like table top", looks.table(tint=(0.30, 0.55, 0.32))),
        "metal": Level("brushed-steel table top", looks.table(material=looks.METAL_MATERIAL)),
    },
    "background": {
        "dark": Level("dark floor and walls", looks.background((0.3, 0.3, 0.32), (0.3, 0.3, 0.32))),
        "brown": Level("brown floor, beige walls",
                       looks.background((0.62, 0.45, 0.3), (0.9, 0.82, 0.68))),
        "blue": Level("blue floor and walls",
                      looks.background((0.45, 0.55, 0.85), (0.35, 0.45, 0.8))),
    },
    "distractors": {
        "few": Level("2 extra objects that are not in the goal", count=2),
        "more": Level("4 extra objects that are not in the goal", count=4),
    },
    "camera": {
        "alt1": Level("agentview orbited 20 deg about the table point it looks at, 10 cm lower",
                      looks.camera(20.0, (0.0, 0.0, -0.10), 0.0)),
        "alt2": Level("agentview orbited -15 deg, 8 cm back and up, rolled 4 deg",
                      looks.camera(-15.0, (0.08, 0.0, 0.08), 4.0)),
    },
    "robot_color": {
        "red": Level("red arm", looks.robot_color((0.80, 0.12, 0.10))),
        "blue": Level("blue arm", looks.robot_color((0.12, 0.28, 0.85))),
        "black": Level("black arm", looks.robot_color((0.12, 0.12, 0.13))),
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
