"""Environment throughput, side by side in one run (a benchmark, not a test).

Compares stock robosuite ``Lift`` with two 128x128 cameras against our LIBERO-style env
with cameras (observations rendered every step), with full robot meshes, and without
cameras. Prints steps/s and ratios to stock.

    python benchmarks/env_throughput.py [--steps 200] [--size 128]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import platform
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from flowvla_bench.provenance import git_sha


def stock_lift(size: int):
    import robosuite

    env = robosuite.make(
        "Lift", robots="Panda", has_renderer=False, has_offscreen_renderer=True,
        use_camera_obs=True, camera_names=["agentview", "robot0_eye_in_hand"],
        camera_heights=size, camera_widths=size, control_freq=20, hard_reset=False)
    env.reset()
    return env, lambda a: env.step(a), env.close


def ours(size: int, obs_mode: str, robot_mesh: str = "lowpoly"):
    from flowvla_bench.envs.task_env import TaskSuiteEnv

    env = TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=size, obs_mode=obs_mode,
                       robot_mesh=robot_mesh)
    env.reset(seed=0)
    return env, lambda a: env.step(a), env.close


CASES = {
    "stock robosuite Lift, 2 cameras": lambda size: stock_lift(size),
    "ours, 2 cameras (low-poly robot)": lambda size: ours(size, "rgb"),
    "ours, 2 cameras (full robot meshes)": lambda size: ours(size, "rgb", "full"),
    "ours, no cameras": lambda size: ours(size, "proprio"),
}


def measure(case: str, size: int, steps: int) -> float:
    env, step, close = CASES[case](size)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.3, 0.3, (steps, 7))
    for a in actions[:10]:  # warm up
        step(a)
    start = time.perf_counter()
    for a in actions:
        step(a)
    rate = steps / (time.perf_counter() - start)
    close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    # Each case in a fresh process, one after another: robosuite's own EGL context and
    # mujoco.Renderer's do not mix in one process, and no case inherits another's state.
    rates = {}
    for case in CASES:
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            rates[case] = pool.submit(measure, case, args.size, args.steps).result()
    stock = rates["stock robosuite Lift, 2 cameras"]
    sha = git_sha()
    print(f"\nenv throughput, {args.size}x{args.size} cameras, {args.steps} steps, "
          f"git {sha}, {platform.processor() or platform.machine()}\n")
    print("| env | steps/s | vs stock |\n|---|---|---|")
    for name, rate in rates.items():
        print(f"| {name} | {rate:.1f} | {rate / stock:.2f}x |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"git": sha, "size": args.size, "steps": args.steps, "rates": rates}, f,
                      indent=2)


if __name__ == "__main__":
    main()
