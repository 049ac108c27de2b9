"""Gymnasium ids: one per suite (``FlowVLA/LiberoSpatial-v0``) and one per task."""

from __future__ import annotations

import gymnasium as gym

from flowvla_bench.envs.suites import SUITES

ENTRY_POINT = "flowvla_bench.envs.task_env:TaskSuiteEnv"


def task_id(id_stem: str, index: int) -> str:
    return f"FlowVLA/{id_stem}-T{index:02d}-v0"


def register_envs() -> list[str]:
    """Register every suite that has task files; returns the ids (idempotent)."""
    ids = []
    for suite in SUITES.values():
        if not suite.task_files:
            continue
        entries = [(f"FlowVLA/{suite.id_stem}-v0", {"suite": suite.name})]
        entries += [(task_id(suite.id_stem, i), {"suite": suite.name, "task": i})
                    for i in range(len(suite.task_files))]
        for env_id, kwargs in entries:
            if env_id not in gym.registry:
                gym.register(env_id, entry_point=ENTRY_POINT, kwargs=kwargs,
                             max_episode_steps=suite.max_episode_steps)
            ids.append(env_id)
    return ids
