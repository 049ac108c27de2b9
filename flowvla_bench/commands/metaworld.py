"""Meta-World's scripted policies as experts: ``flowvla-bench metaworld-experts``."""

from __future__ import annotations

import os
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from flowvla_bench.envs.metaworld_env import INIT_STATES_PER_TASK, MAX_EPISODE_STEPS, TASK_SETS


def expert_policy(task: str):
    """Meta-World's scripted policy for a task (``metaworld.policies``)."""
    from metaworld.policies import ENV_POLICY_MAP

    return ENV_POLICY_MAP[f"{task}-v3"]()


def run_metaworld_expert(task: str, init_states: list[int]) -> list[dict]:
    """The scripted policy from each listed init state of one task, without rendering."""
    from flowvla_bench.envs.metaworld_env import TASKS, MetaWorldEnv

    env = MetaWorldEnv(tasks="mt50", task=task, obs_mode="proprio")
    policy = expert_policy(task)
    results = []
    try:
        for state in init_states:
            start = time.perf_counter()
            _, info = env.reset(options={"init_state": state})
            steps, done = 0, False
            with warnings.catch_warnings():  # the policies warn when their gains saturate
                warnings.simplefilter("ignore")
                while not done and steps < MAX_EPISODE_STEPS:
                    _, _, terminated, truncated, info = env.step(
                        policy.get_action(env.state_obs))
                    steps += 1
                    done = terminated or truncated
            results.append({"kind": "episode", "agent": "metaworld-scripted", "suite": "metaworld",
                            "task_index": list(TASKS).index(task),
                            "task": task, "init_state": state, "success": bool(info["success"]),
                            "steps": steps, "wall_s": time.perf_counter() - start,
                            "failure_reason": info.get("failure_reason")})
    finally:
        env.close()
    return results


def evaluate_metaworld_experts(tasks: list[str], episodes: int, workers: int) -> list[dict]:
    """Init states ``0..episodes-1`` of every task, one task per worker job, with a bar."""
    if not 1 <= episodes <= INIT_STATES_PER_TASK:
        raise ValueError(f"episodes must be in 1..{INIT_STATES_PER_TASK}, got {episodes}")
    results: list[dict] = []
    bar = tqdm(total=len(tasks) * episodes, desc="metaworld experts", unit="ep")
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for batch in pool.map(run_metaworld_expert, tasks, [list(range(episodes))] * len(tasks)):
            results.extend(batch)
            bar.update(len(batch))
            bar.set_postfix(success=f"{np.mean([r['success'] for r in results]):.1%}")
    bar.close()
    return results


def _tasks(arg: str) -> list[str]:
    from flowvla_bench.envs.metaworld_env import _task_name

    if arg in TASK_SETS:
        return list(TASK_SETS[arg])
    return [_task_name(t.strip()) for t in arg.split(",")]


def cmd_metaworld_experts(args) -> None:
    import json

    from flowvla_bench.commands.harness import command_line
    from flowvla_bench.harness.tables import success_table, to_markdown
    from flowvla_bench.provenance import provenance

    results = evaluate_metaworld_experts(_tasks(args.tasks), args.episodes, args.workers)
    prov = provenance()
    for r in results:
        r.update(prov, command=command_line())
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text("".join(json.dumps(r) + "\n" for r in results))
    print(f"\nMeta-World scripted policies, init states 0..{args.episodes - 1} per task "
          f"(`{command_line()}`, flowvla-bench {prov['version']}, git {prov['git_sha']})\n")
    for by in (["agent", "suite"], ["agent", "suite", "task"]):
        print(to_markdown(success_table(results, by=by)[0], by) + "\n")


def add_commands(subparsers) -> None:
    p = subparsers.add_parser("metaworld-experts",
                              help="measure Meta-World's scripted policies per task")
    p.add_argument("--tasks", default="mt10",
                   help="mt10, mt50 or comma-separated task names (default: mt10)")
    p.add_argument("--episodes", type=int, default=10, help="init states per task (max 50)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--out", help="write one JSON record per episode here")
    p.set_defaults(func=cmd_metaworld_experts)
