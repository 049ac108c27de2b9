"""Measure the scripted experts: success per task over the fixed initial states.

This is the quick expert check (no no-op wait steps, no agent interface); the canonical
evaluation is ``flowvla-bench run --agent scripted`` (``flowvla_bench/harness``), whose
Wilson interval this module shares.
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass

import numpy as np
from tqdm import tqdm

from flowvla_bench.stats import wilson_interval as wilson


@dataclass
class EpisodeResult:
    suite: str
    task_index: int
    task: str
    init_state: int
    success: bool
    steps: int
    wall_s: float
    failure_reason: str | None = None


def run_expert_episodes(suite: str, task_index: int, init_states: list[int]) -> list[dict]:
    """Run the expert from each listed init state of one task (no rendering)."""
    from flowvla_bench.envs.task_env import TaskSuiteEnv
    from flowvla_bench.experts.scripted import ScriptedExpert

    env = TaskSuiteEnv(suite=suite, task=task_index, obs_mode="proprio")
    results = []
    try:
        for state in init_states:
            start = time.perf_counter()
            _, info = env.reset(options={"init_state": state})
            expert = ScriptedExpert(env.scene)
            steps, done = 0, False
            while not done and steps < env.suite.max_episode_steps:
                _, _, terminated, _, info = env.step(expert.act())
                steps += 1
                done = terminated
            results.append(asdict(EpisodeResult(
                suite, task_index, info["task"], state, bool(info["is_success"]), steps,
                time.perf_counter() - start, info.get("failure_reason"))))
    finally:
        env.close()
    return results


def evaluate_experts(suite: str, tasks: list[int], trials: int, workers: int) -> list[dict]:
    """All (task, state) episodes, sharded by task over worker processes, with a bar."""
    chunk = 10
    jobs = [(suite, t, list(range(s, min(s + chunk, trials))))
            for t in tasks for s in range(0, trials, chunk)]
    results: list[dict] = []
    bar = tqdm(total=len(tasks) * trials, desc=f"expert {suite}", unit="ep")
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for batch in pool.map(run_expert_episodes, *zip(*jobs, strict=True)):
            results.extend(batch)
            bar.update(len(batch))
            bar.set_postfix(success=f"{np.mean([r['success'] for r in results]):.1%}")
    bar.close()
    return results


def success_table(results: list[dict]) -> str:
    """Markdown: per task success with 95% Wilson CI and episode lengths, then the mean."""
    rows = ["| task | success | 95% CI | episodes | mean steps | max steps |",
            "|---|---|---|---|---|---|"]
    by_task: dict[int, list[dict]] = {}
    for r in results:
        by_task.setdefault(r["task_index"], []).append(r)
    for t in sorted(by_task):
        rs = by_task[t]
        k, n = sum(r["success"] for r in rs), len(rs)
        lo, hi = wilson(k, n)
        ok_steps = [r["steps"] for r in rs if r["success"]] or [0]
        rows.append(f"| T{t:02d} {rs[0]['task']} | {k / n:.0%} | [{lo:.0%}, {hi:.0%}] | {n} "
                    f"| {np.mean(ok_steps):.0f} | {max(ok_steps)} |")
    k, n = sum(r["success"] for r in results), len(results)
    lo, hi = wilson(k, n)
    rows.append(f"| **all** | **{k / n:.1%}** | [{lo:.1%}, {hi:.1%}] | {n} | | |")
    return "\n".join(rows)


def report(results: list[dict], title: str, out: str | None) -> None:
    """Stamp records with provenance, write them as JSONL to ``out`` if given, and print
    ``title`` with the command, version and git sha above the success table."""
    import json
    import sys
    from pathlib import Path

    from flowvla_bench.provenance import provenance

    prov = provenance()
    for r in results:
        r.update(prov)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        with open(out, "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in results)
    command = "flowvla-bench " + " ".join(sys.argv[1:])
    print(f"\n{title} (`{command}`, flowvla-bench {prov['version']}, git {prov['git_sha']})\n")
    print(success_table(results))
