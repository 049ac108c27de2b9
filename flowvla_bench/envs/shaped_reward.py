"""A dense, staged reward for pick-and-place goals, as a Gymnasium wrapper (for RL).

The env's own reward is sparse (1 when the goal holds). ``ShapedReward`` replaces it with
robosuite's staged scheme (``PickPlace.staged_rewards``), on the task's first goal fact
``On(src, tgt)`` or ``In(src, region)``; ``src`` is the task's source object
(``sim/episode_metrics.source_object``), the target point is ``tgt``'s body position or the
region's centre:

- reach: ``w_reach * (1 - tanh(10 * |eef - src|))``;
- grasp: ``w_grasp`` while both fingers touch ``src`` (robosuite's criterion);
- lift: while grasped, ``w_grasp + (w_lift - w_grasp) * min(1, rise / lift_height)``, where
  ``rise`` is how far ``src`` is above its height at reset;
- place: while grasped and lifted past half of ``lift_height``,
  ``w_lift + (w_place - w_lift) * (1 - tanh(10 * |src_xy - target_xy|))``;
- success: ``1.0`` (the env terminates on success).

The step's reward is the largest stage reached, so it lies in [0, 1] and only success
gets 1. ``info["reward_components"]`` holds every term and ``info["sparse_reward"]`` the
env's own. The wrapper reads the simulator, so it is privileged, like
``StateObservation``: it is for training RL baselines, never for evaluation (the harness
scores success only).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from flowvla_bench.sim.episode_metrics import source_object


@dataclass(frozen=True)
class RewardWeights:
    reach: float = 0.1
    grasp: float = 0.35
    lift: float = 0.5
    place: float = 0.7
    lift_height: float = 0.06  # m above the object's height at reset
    distance_scale: float = 10.0  # the 10 in tanh(10 * d)


class ShapedReward(gym.Wrapper):
    """Dense staged reward for ``On``/``In`` goals (see the module docstring)."""

    def __init__(self, env: gym.Env, weights: RewardWeights | None = None):
        super().__init__(env)
        self.weights = weights or RewardWeights()
        w = self.weights
        if not 0 <= w.reach <= w.grasp <= w.lift <= w.place < 1:
            raise ValueError(f"reward weights must satisfy 0 <= reach <= grasp <= lift <= place "
                             f"< 1 (success is 1), got {asdict(w)}")
        self.start_height = 0.0

    def _task(self) -> tuple[Any, str, str]:
        scene = self.env.unwrapped.scene
        if scene is None:
            raise RuntimeError("call reset() before step()")
        src = source_object(scene)
        fact = next((f for f in scene.task.goal if f.predicate in ("On", "In")), None)
        if src is None or fact is None:
            raise ValueError(f"ShapedReward needs a goal fact On(object, target) or "
                             f"In(object, region); {scene.task.path} has "
                             f"{[(f.predicate, *f.args) for f in scene.task.goal]}")
        return scene, src, fact.args[1]

    def _target(self, scene, target: str) -> np.ndarray:
        if target in scene.entities:
            return scene.body_pos(target)
        return scene.region(target).pos

    def components(self) -> dict[str, float]:
        scene, src, target = self._task()
        w = self.weights
        eef = self.env.unwrapped.proprio()[:3].astype(np.float64)
        obj = scene.body_pos(src)
        reach = w.reach * (1 - np.tanh(w.distance_scale * np.linalg.norm(eef - obj)))
        grasped = scene.is_grasped(src)
        rise = float(obj[2] - self.start_height)
        lift = place = 0.0
        if grasped:
            lift = w.grasp + (w.lift - w.grasp) * float(np.clip(rise / w.lift_height, 0, 1))
            if rise > w.lift_height / 2:
                gap = np.linalg.norm(obj[:2] - self._target(scene, target)[:2])
                place = w.lift + (w.place - w.lift) * (1 - np.tanh(w.distance_scale * gap))
        return {"reach": float(reach), "grasp": w.grasp if grasped else 0.0, "lift": lift,
                "place": float(place), "rise": rise}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        scene, src, _ = self._task()
        self.start_height = float(scene.body_pos(src)[2])
        return obs, info

    def step(self, action):
        obs, sparse, terminated, truncated, info = self.env.step(action)
        parts = self.components()
        success = bool(info.get("success", sparse > 0))
        reward = 1.0 if success else max(parts["reach"], parts["grasp"], parts["lift"],
                                         parts["place"])
        info = {**info, "reward_components": parts, "sparse_reward": float(sparse)}
        return obs, float(reward), terminated, truncated, info
