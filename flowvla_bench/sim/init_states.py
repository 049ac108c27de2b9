"""Fixed initial states: sampled from the BDDL init facts, settled, checked, stored as .npz.

Each state is robosuite's flattened ``[time, qpos, qvel]`` with time zeroed. A state is kept
only if, after settling, nothing moves, nothing interpenetrates, and every init fact holds.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

from flowvla_bench.sim.predicates import holds
from flowvla_bench.sim.scene import BDDLScene, PlacementError

logger = logging.getLogger(__name__)
SETTLE_STEPS, CHECK_STEPS = 20, 10
MAX_DRIFT = 1e-3  # m an object may move during the check steps
MAX_PENETRATION = 3e-3  # m
MAX_TRIES = 20  # candidates per state before giving up
HOLD = np.array([0, 0, 0, 0, 0, 0, -1.0])  # keep the arm still, gripper open


def task_digest(scene: BDDLScene) -> str:
    """Ties stored states to the task text, to the compiled model's physical layout and to
    the scales that fitted objects to it (only where some object was fitted, so a layout
    that needs none keeps the digest it always had)."""
    m = scene.mj_model
    h = hashlib.sha256(scene.task.text.encode())
    for array in (m.body_pos, m.body_quat, m.body_mass, m.geom_size, m.geom_pos, m.geom_quat,
                  m.jnt_range, m.geom_friction):
        h.update(np.ascontiguousarray(array).round(9).tobytes())
    h.update(f"{m.nq},{m.nv},{m.opt.enableflags}".encode())
    if scene.scales:
        h.update(f"scales {sorted(scene.scales.items())}".encode())
    return h.hexdigest()[:16]


def _owner_name(scene: BDDLScene, geom: int) -> str:
    owner = int(scene.geom_owner[geom])
    return scene.names[owner] if owner >= 0 else ("the table" if owner == -1 else "the robot")


def _stable(scene: BDDLScene, check_init_facts: bool = True) -> str | None:
    """None if the settled scene is a valid start; else why not. Grid tasks
    (``episode_grid``) pass ``check_init_facts=False``: their init facts describe a grid."""
    movable = [n for n, e in scene.entities.items() if not e.info.fixture]
    before = {n: scene.body_pos(n) for n in movable}
    for _ in range(CHECK_STEPS):
        scene.step(HOLD)
    drift, name = max((np.linalg.norm(scene.body_pos(n) - before[n]), n) for n in movable)
    if drift > MAX_DRIFT:
        return f"objects still moving ({name}: {drift * 1000:.1f} mm)"
    d = scene.mj_data
    if d.ncon and (depth := -d.contact.dist[:d.ncon].min()) > MAX_PENETRATION:
        k = int(np.argmin(d.contact.dist[:d.ncon]))
        pair = sorted(_owner_name(scene, int(g)) for g in (d.contact.geom1[k], d.contact.geom2[k]))
        return f"interpenetration {depth * 1000:.1f} mm ({' and '.join(pair)})"
    for fact in scene.task.init if check_init_facts else ():
        if fact.args[0] in scene.entities and not scene.entities[fact.args[0]].info.fixture:
            if not holds(scene, fact):
                return f"init fact {fact.predicate}{fact.args} does not hold"
    return None


def generate_init_states(scene: BDDLScene, n: int, seed: int) -> tuple[np.ndarray, int]:
    """Sample ``n`` valid states deterministically from ``seed``; returns (states, rejected)."""
    states, rejected = [], 0
    for i in range(n):
        reasons: Counter[str] = Counter()
        for attempt in range(MAX_TRIES):
            scene.reset()
            try:
                scene.sample_placement(np.random.default_rng([seed, i, attempt]))
            except PlacementError as exc:
                why = str(exc)
            else:
                for _ in range(SETTLE_STEPS):
                    scene.step(HOLD)
                state = scene.sim.get_state().flatten()
                why = _stable(scene)
            if why is None:
                state[0] = 0.0
                states.append(state)
                break
            rejected += 1
            reasons[why] += 1
            logger.info("state %d attempt %d rejected: %s", i, attempt, why)
        else:
            seen = "; ".join(f"{k}x {why}" for why, k in reasons.most_common(3))
            raise RuntimeError(f"{scene.task.path}: no valid state {i} in {MAX_TRIES} tries "
                               f"(rejected: {seen})")
    return np.stack(states), rejected


def save_init_states(path: Path, states: np.ndarray, scene: BDDLScene, seed: int) -> None:
    """Write atomically: a temporary file in the same folder, then rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
    os.close(fd)
    np.savez_compressed(tmp, states=states, digest=task_digest(scene), seed=seed)
    os.replace(tmp, path)


def load_init_states(path: Path, scene: BDDLScene, fix: str | None = None) -> np.ndarray:
    """Load a task's states; a missing or stale file says how to regenerate it: ``fix``
    (``Suite.init_states_fix``), else the command for the suite folder the file lies in."""
    path = Path(path)
    hint = fix or f"regenerate with: flowvla-bench init-states --suite {path.parent.name}"
    if not path.exists():
        raise FileNotFoundError(f"no initial states at {path}; {hint}")
    with np.load(path, allow_pickle=False) as f:
        states, digest = f["states"], str(f["digest"])
    if digest != task_digest(scene):
        raise ValueError(f"{path} was made for a different task file or model; {hint}")
    expected = 1 + scene.mj_model.nq + scene.mj_model.nv
    if states.ndim != 2 or states.shape[1] != expected:
        raise ValueError(f"{path}: states have shape {states.shape}, expected (N, {expected})")
    return states
