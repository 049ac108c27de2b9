"""Gymnasium wrappers over ``TaskSuiteEnv``: behaviour added by composition, not flags.

- ``StateObservation``: a flat ``Box`` of proprio and object poses, for RL libraries such
  as stable-baselines3 (privileged: it reads object poses from the simulator).
- ``ObserveOnDemand``: renders the camera images only on the steps whose observation is
  used (action-chunk boundaries); the others repeat the last frames, marked stale.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

POSE_DIM = 7  # position (3, m, world frame) + quaternion (w, x, y, z)


class StateObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Observation = ``proprio`` (8) followed by each movable object's pose (7 each).

    Objects are the task's non-fixture objects in the order the task file declares them
    (``state_names`` lists them). The wrapped env must have its task loaded (a per-task id
    such as ``FlowVLA/LiberoSpatial-T00-v0``, or ``task=`` at ``gym.make``), because the
    layout, and so the observation space, depends on the task.
    """

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)  # so env.spec can recreate the stack
        super().__init__(env)
        scene = getattr(env.unwrapped, "scene", None)
        if scene is None:
            raise ValueError("StateObservation needs an env with its task loaded: make a "
                             "per-task id (e.g. FlowVLA/LiberoSpatial-T00-v0) or pass task=")
        self.state_names = [n for n, e in scene.entities.items() if not e.info.fixture]
        proprio = env.observation_space["proprio"]
        n = proprio.shape[0] + POSE_DIM * len(self.state_names)
        low = np.concatenate([proprio.low, np.full(n - proprio.shape[0], -np.inf)])
        self.observation_space = spaces.Box(low.astype(np.float32), -low.astype(np.float32),
                                            dtype=np.float32)

    def observation(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        scene = self.env.unwrapped.scene
        data = scene.mj_data
        poses = [np.concatenate([data.xpos[scene.entities[n].body_id],
                                 data.xquat[scene.entities[n].body_id]])
                 for n in self.state_names]
        return np.concatenate([observation["proprio"], *poses]).astype(np.float32)


class ObserveOnDemand(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Render images only when the next observation will be used.

    Set ``observe_next = False`` before a step whose observation nobody reads (inside an
    action chunk): that step draws no image, and its observation repeats the last frames
    with ``info["images_stale"] = True``, so every observation stays inside the
    observation space. ``reset`` always observes. The wrapped env must be a
    ``TaskSuiteEnv`` with ``obs_mode="rgb"``.
    """

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)  # so env.spec can recreate the stack
        super().__init__(env)
        if getattr(env.unwrapped, "obs_mode", None) != "rgb":
            raise ValueError("ObserveOnDemand wraps an env made with obs_mode='rgb'")
        self.observe_next = True

    def step(self, action: Any):
        if not self.observe_next:
            self.env.unwrapped.skip_images_next_step()
        return self.env.step(action)
