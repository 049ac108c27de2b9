"""Evaluation throughput: episodes per hour through the real harness, and the projected time
of the full 40-task x 50-trial protocol (a benchmark, not a test).

For each agent (``scripted``, ``random``, ``flowvla`` = FlowVLA-mini) and each worker count,
``flowvla-bench run``'s own runner plays ``--episodes`` trials of one task (workers stay on
a task, as in the protocol). Rgb agents get their camera images only at chunk boundaries
(``ObserveOnDemand``): with open-loop chunks of ``k`` steps, one render per ``k`` steps.

Rates: *run* = episodes / wall time of the whole run (worker start, agent load and env
build included); *steady* = workers x episodes / sum of per-episode wall times (each
episode timed while the other workers ran). The projection takes the steady seconds per
env step (agent included) times the protocol's steps: 10 tasks x 50 trials per suite, each
episode ``10 + f x limit`` steps, with ``f`` the measured mean fraction of the step limit
used (1.0 for an agent that never succeeds) and the suites' limits (220, 280, 300, 520).
Wall times on a shared box mostly measure the other jobs, so each agent also plays
``--cpu-episodes`` episodes in a fresh process that builds a worker exactly as the runner
does, timing that process's CPU per env step (the cheapest episode counts: a slow spell of
the shared host only ever adds; all are recorded); the *CPU projection* is the protocol's
steps x that cost / 2 workers (an idle 2-core machine, perfect scaling). The same process
gives the peak RSS of one eval worker (for FlowVLA-mini: the memory target).

    python benchmarks/eval_throughput.py [--episodes 2] [--workers 1,2]
        [--checkpoint runs/flowvla/mini/libero_spatial/full/stage2/last]
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

PROTOCOL_LIMITS = {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300,
                   "libero_long": 520}
TASKS, TRIALS, NOOP = 10, 50, 10
DEFAULT_CKPT = "runs/flowvla/mini/libero_spatial/full/stage2/last"


def run_agent(agent: str, checkpoint: str | None, suite: str, episodes: int, workers: int,
              max_steps: int | None) -> dict:
    from flowvla_bench.harness.agent import load_spec
    from flowvla_bench.harness.runner import RunConfig, run

    spec = load_spec(agent, checkpoint=checkpoint)
    with tempfile.TemporaryDirectory() as out:
        cfg = RunConfig(spec=spec, suite=suite, tasks=[0], trials=episodes, workers=workers,
                        out=Path(out), max_steps=max_steps, command="eval_throughput")
        start = time.perf_counter()
        records = run(cfg)
        wall = time.perf_counter() - start
    steps = np.array([r["steps"] for r in records], dtype=float)
    ep_wall = np.array([r["wall_s"] for r in records])
    limit = records[0]["max_steps"]
    steady_ep_per_h = workers * 3600 * len(records) / ep_wall.sum()
    sec_per_step = ep_wall.sum() / (steps + NOOP).sum() / workers  # per env step, all workers
    fraction = float(steps.mean() / limit)
    protocol_steps = sum(TASKS * TRIALS * (NOOP + fraction * lim)
                         for lim in PROTOCOL_LIMITS.values())
    return {"agent": agent, "workers": workers, "episodes": len(records),
            "success": float(np.mean([r["success"] for r in records])),
            "mean_steps": float(steps.mean()), "max_steps": limit,
            "step_fraction": fraction, "run_wall_s": wall,
            "run_ep_per_h": 3600 * len(records) / wall, "steady_ep_per_h": steady_ep_per_h,
            "mean_episode_s": float(ep_wall.mean()), "ms_per_env_step": sec_per_step * 1e3,
            "projected_protocol_min": protocol_steps * sec_per_step / 60,
            "failure_reasons": sorted({str(r["failure_reason"]) for r in records})}


def worker_cpu(agent: str, checkpoint: str | None, suite: str, episodes: int) -> dict:
    """One eval worker as the runner builds it (agent, env, GL context), ``episodes``
    timed episodes: CPU seconds per env step (agent included; the cheapest episode) and
    peak RSS."""
    from _common import peak_rss_mb

    from flowvla_bench.envs.suites import get_suite
    from flowvla_bench.harness.agent import load_spec
    from flowvla_bench.harness.episode import EpisodeJob, step_limit
    from flowvla_bench.harness.runner import EpisodeWorker

    worker = EpisodeWorker(load_spec(agent, checkpoint=checkpoint), threads=1)
    after_load = peak_rss_mb()
    job = EpisodeJob(suite, 0, 0, None, 0, step_limit(get_suite(suite)))
    worker.run(job)  # builds the env (and warms up) outside the timed episode
    cpu_ms, wall_ms = [], []
    for trial in range(1, episodes + 1):
        job = EpisodeJob(suite, 0, trial, None, trial, job.max_steps)
        cpu, wall = time.process_time(), time.perf_counter()
        outcome = worker.run(job)
        steps = outcome.steps + NOOP
        cpu_ms.append((time.process_time() - cpu) / steps * 1e3)
        wall_ms.append((time.perf_counter() - wall) / steps * 1e3)
    worker.close()
    best = int(np.argmin(cpu_ms))
    return {"agent": agent, "cpu_ms_per_env_step": cpu_ms[best],
            "wall_ms_per_env_step": wall_ms[best], "episodes_cpu_ms_per_env_step": cpu_ms,
            "peak_rss_mb": peak_rss_mb(), "rss_after_agent_load_mb": after_load}


def main() -> None:
    from _common import machine, quiet_logs, write

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", default="libero_spatial")
    p.add_argument("--episodes", type=int, default=2, help="episodes per worker")
    p.add_argument("--workers", default="1,2")
    p.add_argument("--agents", default="scripted,random,flowvla")
    p.add_argument("--checkpoint", default=DEFAULT_CKPT,
                   help="FlowVLA stage-2 checkpoint (flowvla-bench train --stage 2 writes "
                        "<out>/last; its VQ and FAST are found through its meta.json)")
    p.add_argument("--max-steps", type=int, help="cap episodes (default: the suite's limit)")
    p.add_argument("--cpu-episodes", type=int, default=3,
                   help="timed episodes of the CPU measurement (the cheapest counts)")
    a = p.parse_args()
    if a.episodes < 1 or a.cpu_episodes < 1:
        p.error(f"--episodes and --cpu-episodes must be >= 1, got {a.episodes} and "
                f"{a.cpu_episodes}")
    os.environ.setdefault("MUJOCO_GL", "egl")
    quiet_logs()
    logging.getLogger("flowvla_bench").setLevel(logging.ERROR)
    info = machine()
    agents = a.agents.split(",")
    if "flowvla" in agents and not Path(a.checkpoint).is_dir():
        raise SystemExit(f"FlowVLA-mini needs a stage-2 checkpoint: {a.checkpoint} does not "
                         "exist. Train one (flowvla-bench train --stage 1/2 --config mini "
                         "--suite libero_spatial) or pass --checkpoint, or drop it from --agents")
    rows = []
    for agent in agents:
        for w in (int(x) for x in a.workers.split(",")):
            ckpt = a.checkpoint if agent.startswith("flowvla") else None
            rows.append(run_agent(agent, ckpt, a.suite, a.episodes * w, w, a.max_steps))
            r = rows[-1]
            print(f"{agent} x{w}: {r['episodes']} episodes, {r['mean_steps']:.0f} steps each, "
                  f"{r['steady_ep_per_h']:.0f} ep/h steady, {r['ms_per_env_step']:.1f} ms/step, "
                  f"protocol {r['projected_protocol_min']:.0f} min", flush=True)
    cpu = {}
    for agent in agents:
        ckpt = a.checkpoint if agent.startswith("flowvla") else None
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            cpu[agent] = pool.submit(worker_cpu, agent, ckpt, a.suite, a.cpu_episodes).result()
    for r in rows:
        c = cpu[r["agent"]]
        r["cpu_ms_per_env_step"] = c["cpu_ms_per_env_step"]
        r["cpu_projected_protocol_min"] = (r["projected_protocol_min"] / r["ms_per_env_step"]
                                           * c["cpu_ms_per_env_step"] / 2)
    rss = cpu.get("flowvla")
    best = min((r for r in rows if r["agent"] == "flowvla"),
               key=lambda r: r["projected_protocol_min"], default=None)
    # the CPU projection is per agent (2 workers on 2 idle cores), the same in every row
    record = {"machine": info, "suite": a.suite, "checkpoint": a.checkpoint,
              "protocol": {"tasks_per_suite": TASKS, "trials": TRIALS, "noop_steps": NOOP,
                           "limits": PROTOCOL_LIMITS},
              "rows": rows, "flowvla_worker": rss}
    if best is not None:
        record["target"] = {"what": "full 40 x 50 protocol, FlowVLA-mini, <= 60 min",
                            "projected_min": best["projected_protocol_min"],
                            "workers": best["workers"], "goal": 60.0,
                            "cpu_projected_min": best["cpu_projected_protocol_min"]}
    print("\n| agent | workers | episodes | mean steps | success | ep/h (run) | ep/h (steady) "
          "| ms / env step | CPU ms / env step | 40x50 protocol (wall) | (CPU, 2 idle cores) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['agent']} | {r['workers']} | {r['episodes']} | {r['mean_steps']:.0f} | "
              f"{r['success']:.2f} | {r['run_ep_per_h']:.0f} | {r['steady_ep_per_h']:.0f} | "
              f"{r['ms_per_env_step']:.1f} | {r['cpu_ms_per_env_step']:.1f} | "
              f"{r['projected_protocol_min']:.0f} min | "
              f"{r['cpu_projected_protocol_min']:.0f} min |")
    if rss:
        print(f"\nFlowVLA-mini eval worker peak RSS: {rss['peak_rss_mb']:.0f} MiB")
    print(f"wrote {write('eval_throughput', record)}")


if __name__ == "__main__":
    main()
