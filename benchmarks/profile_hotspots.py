"""Where the time goes, by pyinstrument: one env step with both cameras and one FlowVLA-mini
chunk (lean decoder), each as the share of samples per function (self time, aggregated over
call sites). Dev tool: ``pip install pyinstrument``.

    python benchmarks/profile_hotspots.py [--steps 100] [--checkpoint DIR]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

MINI = "runs/flowvla/mini/libero_spatial/full/stage2/last"


def _top(session, n: int) -> list[tuple[str, float]]:
    self_time: dict[str, float] = defaultdict(float)

    def walk(frame, parent: str):
        # pyinstrument keeps a frame's own time in a synthetic "[self]" child
        name = (parent if frame.function.startswith("[")
                else f"{frame.function} ({Path(frame.file_path_short or '?').name})")
        self_time[name] += frame.time - sum(c.time for c in frame.children)
        for child in frame.children:
            walk(child, name)

    walk(session.root_frame(), "?")
    total = sum(self_time.values()) or 1.0
    return [(k, v / total) for k, v in sorted(self_time.items(), key=lambda kv: -kv[1])[:n]]


def _profile(fn, calls: int, n: int) -> dict:
    from pyinstrument import Profiler

    fn()
    profiler = Profiler(interval=0.0005)
    start = time.perf_counter()
    profiler.start()
    for _ in range(calls):
        fn()
    profiler.stop()
    return {"calls": calls, "ms_per_call": (time.perf_counter() - start) / calls * 1e3,
            "top": _top(profiler.last_session, n)}


def env_case(steps: int, n: int) -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from flowvla_bench.envs.task_env import TaskSuiteEnv

    env = TaskSuiteEnv(suite="libero_spatial", task=0)
    env.reset(seed=0, options={"init_state": 0})
    actions = iter(np.random.default_rng(0).uniform(-0.3, 0.3, (steps + 1, 7)))
    out = _profile(lambda: env.step(next(actions)), steps, n)
    env.close()
    return out


def policy_case(checkpoint: str, chunks: int, n: int) -> dict:
    from flowvla_bench.models.flowvla.policy import FlowVLAPolicy

    agent = FlowVLAPolicy(checkpoint=Path(checkpoint), threads=1)
    agent.min_action_tokens = agent.max_action_tokens = 13  # no <eoa>: 13 tokens
    frame = np.random.default_rng(0).integers(0, 255, (128, 128, 3), dtype=np.uint8)
    obs = {"agentview_rgb": frame, "eye_in_hand_rgb": frame, "proprio": np.zeros(8)}
    agent.reset("pick up the black bowl next to the plate and place it on the plate", {})
    agent.act(obs)
    return _profile(lambda: agent.act(obs), chunks, n)


def main() -> None:
    from _common import machine, write

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--chunks", type=int, default=20)
    p.add_argument("--top", type=int, default=12)
    p.add_argument("--checkpoint", default=MINI, help="FlowVLA-mini stage-2 checkpoint")
    a = p.parse_args()
    info = machine()
    ctx = multiprocessing.get_context("spawn")
    profiles = {}
    with ProcessPoolExecutor(1, mp_context=ctx) as pool:
        profiles["env step, 2 cameras 128², the default render path"] = pool.submit(
            env_case, a.steps, a.top).result()
    if Path(a.checkpoint).is_dir():
        with ProcessPoolExecutor(1, mp_context=ctx) as pool:
            profiles["FlowVLA-mini chunk (13 tokens, lean decoder, 1 thread)"] = pool.submit(
                policy_case, a.checkpoint, a.chunks, a.top).result()
    for name, prof in profiles.items():
        print(f"\n{name}: {prof['ms_per_call']:.1f} ms per call")
        for f, s in prof["top"]:
            print(f"  {s:5.1%}  {f}")
    print(f"wrote {write('profile_hotspots', {'machine': info, 'profiles': profiles})}")


if __name__ == "__main__":
    main()
