"""Built-in agents: ``random``, ``scripted`` (the privileged oracle) and ``sb3``.

``task_info`` (given to ``reset``) holds ``suite``, ``task``, ``task_index``, ``variant``,
``trial``, ``init_state``, ``seed``, ``max_steps``, ``action_space`` and
``observation_space`` (of what ``act`` receives), and ``env``: the unwrapped environment.
``env`` is **privileged** (it exposes the simulator); only the scripted oracle may read it.
"""

from __future__ import annotations

import json
import logging
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from flowvla_bench.harness.agent import ACTION_DIM, IncompatibleAgent

logger = logging.getLogger(__name__)


class RandomAgent:
    """Uniform random actions in [-1, 1]^7, ``chunk`` at a time, seeded per episode."""

    observation = "none"

    def __init__(self, checkpoint: Path | None = None, chunk: int = 1):
        if chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {chunk}")
        self.chunk = chunk
        self.rng = np.random.default_rng(0)

    def reset(self, instruction: str, task_info: dict[str, Any]) -> None:
        self.rng = np.random.default_rng([task_info["seed"], task_info["task_index"]])

    def act(self, obs: Any) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, (self.chunk, 7))


class ScriptedAgent:
    """The privileged scripted expert (the upper bound): it reads object poses from the
    simulator through ``task_info["env"].scene``. One action per call: it is closed-loop
    on the true state, so it never plans a chunk open-loop. ``version`` picks the expert
    (``--set version=4``; ``experts/scripted.py`` says how they differ)."""

    observation = "none"

    def __init__(self, checkpoint: Path | None = None, version: int | None = None):
        from flowvla_bench.experts.skills import EXPERT_VERSION, check_version

        self.expert = None
        self.version = check_version(EXPERT_VERSION if version is None else int(version))

    def reset(self, instruction: str, task_info: dict[str, Any]) -> None:
        from flowvla_bench.experts.scripted import ScriptedExpert

        scene = getattr(task_info.get("env"), "scene", None)
        if scene is None:
            raise ValueError("the scripted agent needs task_info['env'] with a .scene "
                             "(a TaskSuiteEnv)")
        self.expert = ScriptedExpert(scene, version=self.version)

    def act(self, obs: Any) -> np.ndarray:
        return np.asarray(self.expert.act(), dtype=np.float64)[None]


# Entries of an SB3 ``data`` file that are cloudpickled but not needed to act, and what
# replaces them on load, so that nothing from the file is unpickled. Schedules become
# constants (they only matter for training); buffers and last observations become None.
SB3_TRAINING_ONLY: dict[str, Any] = {
    "lr_schedule": 0.0, "clip_range": 0.0, "clip_range_vf": None, "learning_rate": 0.0,
    "exploration_schedule": 0.0, "rollout_buffer_class": None, "replay_buffer_class": None,
    "_last_obs": None, "_last_original_obs": None, "_last_episode_starts": None,
    "ep_info_buffer": None, "ep_success_buffer": None, "action_noise": None,
}


class SB3Agent:
    """Any stable-baselines3 ``model.zip`` (``algo`` names the family: PPO, SAC, ...),
    acting on ``StateObservation`` vectors through ``model.predict``.

    Loading never unpickles the file: the spaces are built from the shapes its JSON records,
    the policy class comes from ``policy`` (an alias such as ``MlpPolicy``), and
    training-only schedules are replaced. Weights are read by torch with
    ``weights_only=True``. A model whose ``data`` holds other pickled entries (e.g. custom
    ``policy_kwargs``) is refused unless ``trust_pickle`` is set. A corrupt or incompatible
    file fails here, when the agent is built; a model of another task's observations stops
    the run at its first episode (``IncompatibleAgent``).
    """

    observation = "state"

    def __init__(self, checkpoint: Path | None = None, algo: str = "PPO",
                 policy: str = "MlpPolicy", deterministic: bool = True,
                 trust_pickle: bool = False):
        import stable_baselines3

        if checkpoint is None:
            raise ValueError("the sb3 agent needs a checkpoint (a model.zip)")
        if not hasattr(stable_baselines3, algo):
            raise ValueError(f"unknown stable-baselines3 algo {algo!r}; valid: A2C, DDPG, "
                             "DQN, PPO, SAC, TD3")
        self.algo_cls = getattr(stable_baselines3, algo)
        if policy not in self.algo_cls.policy_aliases:
            raise ValueError(f"unknown policy {policy!r} for {algo}; valid: "
                             f"{', '.join(self.algo_cls.policy_aliases)}")
        self.checkpoint, self.policy, self.deterministic = Path(checkpoint), policy, deterministic
        self.trust_pickle = trust_pickle
        custom = self._custom_objects()
        try:
            self.model = self.algo_cls.load(self.checkpoint, device="cpu", custom_objects=custom)
        except Exception as exc:
            raise ValueError(f"{self.checkpoint}: cannot be loaded as a {algo} {policy} model "
                             f"({type(exc).__name__}: {exc})") from exc

    def _custom_objects(self) -> dict[str, Any]:
        from gymnasium import spaces

        try:
            with zipfile.ZipFile(self.checkpoint) as z:
                data = json.loads(z.read("data"))
            obs, act = (tuple(data[k]["_shape"] or ()) for k in ("observation_space",
                                                                 "action_space"))
        except (OSError, zipfile.BadZipFile, KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{self.checkpoint}: not a stable-baselines3 model.zip "
                             f"({type(exc).__name__}: {exc})") from exc
        if len(obs) != 1 or act != (ACTION_DIM,):
            raise ValueError(f"{self.checkpoint}: a model of observations {obs} and actions "
                             f"{act}; the sb3 agent needs flat state vectors and actions "
                             f"({ACTION_DIM},)")
        policy = self.algo_cls.policy_aliases[self.policy]
        made_by = (data.get("policy_class") or {}).get("__module__", policy.__module__)
        if made_by != policy.__module__:
            raise ValueError(f"{self.checkpoint}: its policy comes from {made_by}, not from "
                             f"{policy.__module__} as {self.algo_cls.__name__}'s: set algo to "
                             "the family the model was trained with")
        pickled = {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v}
        custom: dict[str, Any] = {
            "policy_class": policy,
            "observation_space": spaces.Box(-np.inf, np.inf, obs, np.float32),
            "action_space": spaces.Box(-1.0, 1.0, act, np.float32),
        }
        custom.update({k: v for k, v in SB3_TRAINING_ONLY.items() if k in pickled})
        left = sorted(pickled - set(custom))
        if left and not self.trust_pickle:
            raise ValueError(f"{self.checkpoint}: entries {left} can only be loaded by "
                             "unpickling; set trust_pickle = true in the agent spec if you "
                             "trust this file")
        return custom

    def reset(self, instruction: str, task_info: dict[str, Any]) -> None:
        want, got = self.model.observation_space.shape, task_info["observation_space"].shape
        if got != want:
            raise IncompatibleAgent(f"{self.checkpoint} observes vectors of shape {want}, "
                                    f"task {task_info.get('task')} gives {got} (a model of "
                                    "another task?)")

    def act(self, obs: Any) -> np.ndarray:
        action, _ = self.model.predict(obs, deterministic=self.deterministic)
        return np.asarray(action, dtype=np.float64).reshape(1, -1)
