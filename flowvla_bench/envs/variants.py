"""Domain-shift variants: factors with named levels, applied to a scene at reset.

A variant is a set of ``factor=level`` choices, e.g. ``"lighting=darker,camera=alt1"``
(the empty string is the base scene). ``lighting``, ``table``, ``background``, ``camera``
and ``robot_color`` are looks (``envs/looks.py``): they edit only fields of the compiled
model that physics never reads, so the physical state is the same as in the base scene.
``distractors`` adds objects that are not in the goal (``envs/distractors.py``): the task
spec gains them before the scene is built, and they are placed, at rest and clear of
everything else, on top of the base scene's fixed initial state.

The robustness factors (LIBERO-Plus / LIBERO-PRO style) are drawn per episode, from the
task index, the init state and the level (``episode_rng``), never from global state:
``robot_init``, ``layout`` and ``object_yaw`` change the start state
(``envs/perturbations.py``),
``language`` the instruction (``envs/instructions.py``), ``sensor_noise`` the camera poses
and the pixels (``envs/sensor_noise.py``). The evaluation protocols are in
``envs/protocols.py``.
"""

from __future__ import annotations

import contextlib
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from flowvla_bench.envs import looks
from flowvla_bench.envs.instructions import Rewording
from flowvla_bench.envs.looks import BaseLooks, Look
from flowvla_bench.envs.perturbations import ArmOffset, LayoutShift, ObjectTurn
from flowvla_bench.envs.sensor_noise import SensorNoise

if TYPE_CHECKING:
    from flowvla_bench.sim.scene import BDDLScene


@dataclass(frozen=True)
class Level:
    """One level of a factor; the field it sets says how it acts (at most one is set)."""

    description: str
    look: Look | None = None  # a fixed edit of what physics never reads
    count: int = 0  # distractors: objects added to the task
    start: ArmOffset | LayoutShift | ObjectTurn | None = None  # the start state
    reword: Rewording | None = None  # language: the instruction
    sensor: SensorNoise | None = None  # sensor_noise: camera jitter and pixel noise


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
    # The robustness factors; magnitudes are written down in docs/robustness.md.
    "robot_init": {
        "small": Level("each arm joint turned 0.025-0.05 rad from the start pose",
                       start=ArmOffset(0.05)),
        "large": Level("each arm joint turned 0.05-0.1 rad from the start pose",
                       start=ArmOffset(0.1)),
    },
    "layout": {
        "small": Level("each object on a table region shifted 1.5-3 cm", start=LayoutShift(0.03)),
        "large": Level("each object on a table region shifted 3-6 cm", start=LayoutShift(0.06)),
    },
    "object_yaw": {
        "small": Level("each object on a table region turned 15-30 deg",
                       start=ObjectTurn(np.radians(30), np.radians(15))),
        "large": Level("each object on a table region at any yaw (the suites' placement "
                       "before 06c19eb)", start=ObjectTurn(np.pi)),
    },
    "language": {
        "paraphrase1": Level("the task's first hand-written paraphrase", reword=Rewording(0)),
        "paraphrase2": Level("the task's second hand-written paraphrase", reword=Rewording(1)),
        "paraphrase3": Level("the task's third hand-written paraphrase", reword=Rewording(2)),
        "synonym": Level("word-level synonyms (pick up -> grab, plate -> dish, ...)",
                         reword=Rewording(None)),
    },
    "sensor_noise": {
        "low": Level("pixel noise sigma 4/255; cameras jittered 3 mm, 0.5 deg (sigma)",
                     sensor=SensorNoise(4.0, 0.003, 0.5)),
        "high": Level("pixel noise sigma 10/255; cameras jittered 6 mm, 1 deg (sigma)",
                      sensor=SensorNoise(10.0, 0.006, 1.0)),
    },
}
# Not SimplerEnv's factors: envs/protocols.py evaluates them as the robustness protocol.
ROBUSTNESS_FACTORS = ("robot_init", "layout", "object_yaw", "language", "sensor_noise")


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

    def levels(self, kind: str) -> list[tuple[str, str, Level]]:
        """``(factor, level, Level)`` of the chosen levels that set field ``kind``
        (``"start"``, ``"reword"``, ``"sensor"``)."""
        return [(f, lv, FACTORS[f][lv]) for f, lv in self.choices
                if getattr(FACTORS[f][lv], kind) is not None]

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


def episode_rng(episode: tuple[int, int], factor: str, level: str,
                *stream: int | str) -> np.random.Generator:
    """One level's random numbers for one episode: seeded by ``episode`` (task index, init
    state), the level and ``stream`` (what they are for, a try number), never by global
    state, so the same episode always gets the same draw."""
    words = ":".join(map(str, (factor, level, *stream)))
    return np.random.default_rng([*episode, zlib.crc32(words.encode())])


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
        self.episode: tuple[int, int] = (0, 0)

    def apply(self, variant: Variant, episode: tuple[int, int] = (0, 0)) -> None:
        """``episode`` (task index, init state) seeds the per-episode camera jitter."""
        m = self.scene.mj_model
        if variant.is_base and self.variant.is_base:
            return  # the base scene is never written to
        import mujoco

        self.base.restore(m)
        for level in variant.looks:
            level.look(m, self.base, self.scene)
        for factor, name, level in variant.levels("sensor"):
            level.sensor.jitter(m, self.base, episode_rng(episode, factor, name, "jitter"))
        self.variant, self.episode = variant, episode
        mujoco.mj_camlight(m, self.scene.mj_data)  # camera and light poses from the model

    @contextlib.contextmanager
    def unapplied(self) -> Iterator[None]:
        variant, episode = self.variant, self.episode
        self.apply(Variant())
        try:
            yield
        finally:
            self.base = BaseLooks.capture(self.scene.mj_model)
            self.apply(variant, episode)
