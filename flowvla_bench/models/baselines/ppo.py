"""PPO (stable-baselines3) on one task's state observations with the shaped reward.

The training env is the evaluation env's twin: the per-task env without cameras
(``obs_mode="proprio"``), ``StateObservation`` (proprio + object poses, what the ``sb3``
agent sees), the harness's 10 no-op settle steps after each reset, the suite's step limit,
and ``ShapedReward`` in place of the sparse one. Each reset draws one of the task's 50 fixed
initial states. The policy is SB3's default ``MlpPolicy`` (no ``policy_kwargs``), so
``SB3Agent`` loads ``model.zip`` without unpickling anything. ``monitor.csv`` logs every
training episode (return, length, success), ``progress.csv`` every PPO update, and
``train.json`` the budget, the wall time and provenance. PPO runs are short and are not
resumed: rerun with ``fresh`` to replace one.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from flowvla_bench.envs.shaped_reward import ShapedReward
from flowvla_bench.envs.suites import NOOP_ACTION, NOOP_WAIT_STEPS
from flowvla_bench.envs.wrappers import StateObservation
from flowvla_bench.provenance import provenance

logger = logging.getLogger(__name__)


@dataclass
class PPOArgs:
    suite: str
    task: int
    out: Path
    steps: int = 30_000  # env steps (the budget)
    seed: int = 0
    n_steps: int = 1024  # rollout length per update
    batch_size: int = 64
    n_epochs: int = 10
    lr: float = 3e-4
    gamma: float = 0.99
    max_steps: int | None = None  # None: the suite's step limit
    threads: int = 1
    fresh: bool = False
    progress_bar: bool = True


class SettleOnReset(gym.Wrapper):
    """After each reset, the harness's no-op steps (zero motion, gripper open)."""

    def __init__(self, env: gym.Env, steps: int = NOOP_WAIT_STEPS):
        super().__init__(env)
        self.steps = steps

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        for _ in range(self.steps):
            obs, _, terminated, truncated, info = self.env.step(NOOP_ACTION)
            if terminated or truncated:
                obs, info = self.env.reset()
        return obs, info


def make_train_env(suite_name: str, task: int, max_steps: int | None = None) -> gym.Env:
    from flowvla_bench.envs.suites import get_suite

    suite = get_suite(suite_name)
    if not 0 <= task < len(suite.task_files):
        raise ValueError(f"--task must be in 0..{len(suite.task_files) - 1} for {suite.name}, "
                         f"got {task}")
    limit = max_steps or suite.step_limit()
    wait = suite.noop_wait_steps
    # as in the harness: the settle steps do not count toward the step limit
    env = gym.make(suite.env_id, task=task, obs_mode="proprio",
                   max_episode_steps=limit + wait, disable_env_checker=True)
    return StateObservation(SettleOnReset(ShapedReward(env), wait))


def train_ppo(args: PPOArgs) -> Path:
    """Train; returns ``<out>/model.zip``."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.monitor import Monitor

    out = Path(args.out)
    model_file = out / "model.zip"
    if model_file.exists() and not args.fresh:
        raise ValueError(f"{model_file} exists; PPO runs are not resumed: pass --fresh to "
                         "replace it, or give another --out")
    if args.steps < args.n_steps:
        raise ValueError(f"--steps {args.steps} is less than one rollout (--n-steps "
                         f"{args.n_steps})")
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.threads)
    env = Monitor(make_train_env(args.suite, args.task, args.max_steps),
                  str(out / "monitor.csv"), info_keywords=("is_success",))
    env.reset(seed=args.seed)
    model = PPO("MlpPolicy", env, n_steps=args.n_steps, batch_size=args.batch_size,
                n_epochs=args.n_epochs, learning_rate=args.lr, gamma=args.gamma,
                seed=args.seed, device="cpu", verbose=0)
    model.set_logger(configure(str(out), ["csv"]))
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps, progress_bar=args.progress_bar)
    wall = time.perf_counter() - start
    model.save(model_file)
    episodes = _monitor_rows(out / "monitor.csv")
    tail = episodes[-20:]
    summary = {"env_steps": int(model.num_timesteps), "wall_s": round(wall, 1),
               "episodes": len(episodes),
               "success_last20": (float(np.mean([e["is_success"] for e in tail]))
                                  if tail else None),
               "return_last20": float(np.mean([e["r"] for e in tail])) if tail else None,
               "args": {k: str(v) for k, v in asdict(args).items()},
               "reward": "ShapedReward (flowvla_bench/envs/shaped_reward.py), default weights",
               **provenance()}
    (out / "train.json").write_text(json.dumps(summary, indent=2))
    env.close()
    return model_file


def _monitor_rows(path: Path) -> list[dict[str, float]]:
    import csv

    if not path.is_file():
        return []
    lines = path.read_text().splitlines()[1:]  # the first line is SB3's JSON header
    rows = []
    for row in csv.DictReader(lines):
        rows.append({"r": float(row["r"]), "l": float(row["l"]),
                     "is_success": float(row["is_success"] in ("True", "1", "1.0"))})
    return rows
