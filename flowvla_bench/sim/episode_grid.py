"""Fixed episodes on a grid of positions and orientations, as in SimplerEnv.

SimplerEnv evaluates each WidowX task on 24 fixed episodes: the source and target objects
take every ordered pair of distinct corners of a square, times a few source orientations.
A grid task says the same in BDDL: each movable object has an init fact ``On(obj, region)``
on a table region whose ``:ranges`` entries are the object's candidate points (each range's
centre) and whose ``:yaw_rotation`` entries are its yaw levels (each range's mean). The
episodes are every combination of one point and one yaw per object (init-fact order, the
first object outermost, then point, then yaw), less those in which two objects' footprints
(discs of their horizontal radius, plus ``CLEARANCE``) overlap.

Init facts of a grid task describe the grid, not one state: ``On(obj, region)`` holds only
at the region's first point, so grid states are checked for rest and placement instead.

Training demos must not start from the evaluation's states, and a grid region's points are
too sparse for random placement. ``jittered_grid_states`` draws the extra states instead:
a random grid episode, each object moved up to ``JITTER_XY`` from its point and turned up
to ``JITTER_YAW`` from its yaw level (SimplerEnv's policies, likewise, were trained on
scenes that resemble its grid without sitting on it).
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from flowvla_bench.sim.bddl import TaskSpec
from flowvla_bench.sim.init_states import HOLD, SETTLE_STEPS, _stable
from flowvla_bench.sim.scene import TABLE, TABLE_TOP, BDDLScene

logger = logging.getLogger(__name__)
CLEARANCE = 0.01  # m between two objects' footprint discs
DROP = 0.002  # m above the table, as the random placement sampler
MAX_SETTLE_SHIFT = 0.01  # m an object may move from its grid point while settling
JITTER_XY = 0.03  # m, each axis, for the extra (training) states
JITTER_YAW = np.pi / 12  # rad
MAX_TRIES = 50


@dataclass(frozen=True)
class Placement:
    """One object's pose in one episode: a grid point on the table and a yaw."""

    obj: str
    xy: tuple[float, float]
    yaw: float


def _levels(task: TaskSpec, obj: str, region_name: str) -> list[tuple[tuple[float, float], float]]:
    region = task.regions.get(region_name)
    if region is None or region.target != TABLE or not region.ranges:
        raise ValueError(f"{task.path}: grid object {obj} must be placed On a table region with "
                         f":ranges (its grid points), got {region_name!r}")
    points = [((x0 + x1) / 2, (y0 + y1) / 2) for x0, y0, x1, y1 in region.ranges]
    yaws = [float(np.mean(r)) for r in region.yaw_rotation] or [0.0]
    return [(p, y) for p in points for y in yaws]


def grid_episodes(task: TaskSpec, radii: dict[str, float]) -> list[tuple[Placement, ...]]:
    """All episodes of a grid task; ``radii`` maps each movable object to its footprint radius."""
    facts = [f for f in task.init if f.predicate == "On" and f.args[0] in radii]
    missing = set(radii) - {f.args[0] for f in facts}
    if missing:
        raise ValueError(f"{task.path}: objects {sorted(missing)} have no On(obj, region) init "
                         "fact; a grid task places every movable object on a table region")
    options = [[Placement(f.args[0], p, y) for p, y in _levels(task, *f.args)] for f in facts]
    return [combo for combo in itertools.product(*options) if not _overlap(combo, radii)]


def _radii(scene: BDDLScene) -> dict[str, float]:
    return {n: float(e.model.horizontal_radius) for n, e in scene.entities.items()
            if not e.info.fixture}


def scene_episodes(scene: BDDLScene) -> list[tuple[Placement, ...]]:
    return grid_episodes(scene.task, _radii(scene))


def place(scene: BDDLScene, episode: tuple[Placement, ...]) -> None:
    """Set each object at its grid point, resting just above the table, and forward."""
    for p in episode:
        model = scene.entity(p.obj).model
        pos = [p.xy[0] + TABLE_TOP[0], p.xy[1] + TABLE_TOP[1],
               scene.table_top_z - model.bottom_offset[2] + DROP]
        quat = [np.cos(p.yaw / 2), 0.0, 0.0, np.sin(p.yaw / 2)]
        scene.sim.data.set_joint_qpos(model.joints[0], np.concatenate([pos, quat]))
    mujoco.mj_forward(scene.mj_model, scene.mj_data)


def _overlap(episode: tuple[Placement, ...], radii: dict[str, float]) -> bool:
    return any(np.hypot(a.xy[0] - b.xy[0], a.xy[1] - b.xy[1])
               < radii[a.obj] + radii[b.obj] + CLEARANCE
               for a, b in itertools.combinations(episode, 2))


def _settle(scene: BDDLScene, episode: tuple[Placement, ...]) -> tuple[np.ndarray, str | None]:
    """Place, settle and check one episode: (state at time 0, None or why it is invalid)."""
    scene.reset()
    place(scene, episode)
    for _ in range(SETTLE_STEPS):
        scene.step(HOLD)
    state = scene.sim.get_state().flatten()
    why = _stable(scene, check_init_facts=False)
    for p in episode:
        shift = np.linalg.norm(scene.body_pos(p.obj)[:2] - TABLE_TOP[:2] - p.xy)
        if why is None and shift > MAX_SETTLE_SHIFT:
            why = f"{p.obj} slid {shift * 1000:.0f} mm from its grid point"
    state[0] = 0.0
    return state, why


def jittered_grid_states(scene: BDDLScene, n: int, seed: int) -> tuple[np.ndarray, int]:
    """``n`` valid states near the grid (see the module docstring), deterministic in
    ``seed``; returns (states, rejected)."""
    radii = _radii(scene)
    episodes = grid_episodes(scene.task, radii)
    states, rejected = [], 0
    for i in range(n):
        for attempt in range(MAX_TRIES):
            rng = np.random.default_rng([seed, i, attempt])
            base = episodes[rng.integers(len(episodes))]
            episode = tuple(replace(p, xy=tuple(np.add(p.xy, rng.uniform(-JITTER_XY, JITTER_XY,
                                                                          2)).tolist()),
                                    yaw=p.yaw + float(rng.uniform(-JITTER_YAW, JITTER_YAW)))
                            for p in base)
            if _overlap(episode, radii):
                rejected += 1
                continue
            state, why = _settle(scene, episode)
            if why is None:
                states.append(state)
                break
            rejected += 1
            logger.info("jittered state %d attempt %d rejected: %s", i, attempt, why)
        else:
            raise RuntimeError(f"{scene.task.path}: no valid jittered state {i} in "
                               f"{MAX_TRIES} tries")
    return np.stack(states), rejected


def generate_grid_states(scene: BDDLScene, expected: int | None = None) -> np.ndarray:
    """Settle and check every grid episode; flattened ``[time, qpos, qvel]`` states, time 0.

    A grid is fixed, so an episode that does not come to rest where it was put is an error in
    the task file (not resampled). ``expected`` checks the episode count.
    """
    episodes = scene_episodes(scene)
    if expected is not None and len(episodes) != expected:
        raise ValueError(f"{scene.task.path}: the grid gives {len(episodes)} episodes, the suite "
                         f"expects {expected}; change the points, yaws or the suite's count")
    states = []
    for i, episode in enumerate(episodes):
        state, why = _settle(scene, episode)
        if why is not None:
            raise RuntimeError(f"{scene.task.path}: grid episode {i} {episode} is not a valid "
                               f"start: {why}")
        states.append(state)
    logger.info("%s: %d grid episodes", scene.task.path, len(states))
    return np.stack(states)
