"""Gymnasium ids: one per suite (``FlowVLA/LiberoSpatial-v0``), one per task, one per suite
and variant level (``FlowVLA/SimplerCarrotOnPlate-Lighting-Darker-v0``), and Meta-World's
(``FlowVLA/MetaWorld-PickPlace-v0``, ``FlowVLA/MetaWorldMT10-v0``)."""

from __future__ import annotations

import gymnasium as gym

from flowvla_bench.envs import metaworld_env
from flowvla_bench.envs.suites import SUITES
from flowvla_bench.envs.variants import FACTORS, id_suffix

ENTRY_POINT = "flowvla_bench.envs.task_env:TaskSuiteEnv"
FROM_BDDL_ENTRY_POINT = "flowvla_bench.envs.task_env:from_bddl"
FROM_BDDL_STEPS = 600  # override with gym.make(..., max_episode_steps=N)
BDDL_SUITE_ENTRY_POINT = "flowvla_bench.envs.task_env:from_bddl_folder"
METAWORLD_ENTRY_POINT = "flowvla_bench.envs.metaworld_env:MetaWorldEnv"


def task_id(id_stem: str, index: int) -> str:
    return f"FlowVLA/{id_stem}-T{index:02d}-v0"


def variant_id(id_stem: str, factor: str, level: str) -> str:
    return f"FlowVLA/{id_stem}-{id_suffix(factor, level)}-v0"


def _register(env_id: str, entry_point: str, kwargs: dict, steps: int) -> str:
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=entry_point, kwargs=kwargs, max_episode_steps=steps)
    return env_id


def register_variant_envs() -> list[str]:
    """One id per suite that has task files and per level of every variant factor."""
    return [_register(variant_id(s.id_stem, factor, level), ENTRY_POINT,
                      {"suite": s.name, "variant": f"{factor}={level}"}, s.max_episode_steps)
            for s in SUITES.values() if s.task_files
            for factor, levels in FACTORS.items() for level in levels]


def register_metaworld_envs() -> list[str]:
    """``FlowVLA/MetaWorld-<Task>-v0`` for the 50 v3 tasks and ``FlowVLA/MetaWorldMT10-v0``."""
    steps = metaworld_env.MAX_EPISODE_STEPS
    ids = [_register(metaworld_env.metaworld_id(t), METAWORLD_ENTRY_POINT,
                     {"tasks": "mt50", "task": t}, steps) for t in metaworld_env.TASKS]
    ids.append(_register("FlowVLA/MetaWorldMT10-v0", METAWORLD_ENTRY_POINT, {"tasks": "mt10"},
                         steps))
    return ids


def register_envs() -> list[str]:
    """Register every suite that has task files, and its per-task ids (idempotent).

    Variant and Meta-World ids are registered too but returned by their own functions.
    """
    ids = []
    for suite in SUITES.values():
        if not suite.task_files:
            continue
        entries = [(f"FlowVLA/{suite.id_stem}-v0", {"suite": suite.name})]
        entries += [(task_id(suite.id_stem, i), {"suite": suite.name, "task": i})
                    for i in range(len(suite.task_files))]
        ids += [_register(env_id, ENTRY_POINT, kwargs, suite.max_episode_steps)
                for env_id, kwargs in entries]
    register_variant_envs()
    register_metaworld_envs()
    # needs gym.make("FlowVLA/FromBDDL-v0", bddl_file=PATH), so it is not in the returned ids
    _register("FlowVLA/FromBDDL-v0", FROM_BDDL_ENTRY_POINT, {}, FROM_BDDL_STEPS)
    # gym.make("FlowVLA/BDDLSuite-v0", suite=FOLDER[, task=i]): a folder of BDDL files
    _register("FlowVLA/BDDLSuite-v0", BDDL_SUITE_ENTRY_POINT, {}, FROM_BDDL_STEPS)
    return ids
