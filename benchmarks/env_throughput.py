"""Environment throughput, side by side in one run (a benchmark, not a test).

Compares stock robosuite ``Lift`` with two 128x128 cameras against our LIBERO-style env
with cameras (observations rendered every step), with full robot meshes, and without
cameras. Prints steps/s and ratios to stock.

    python benchmarks/env_throughput.py [--steps 200] [--size 128]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import time

import numpy as np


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


def measure(make, steps: int) -> float:
    env, step, close = make()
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
    cases = {
        "stock robosuite Lift, 2 cameras": lambda: stock_lift(args.size),
        "ours, 2 cameras (low-poly robot)": lambda: ours(args.size, "rgb"),
        "ours, 2 cameras (full robot meshes)": lambda: ours(args.size, "rgb", "full"),
        "ours, no cameras": lambda: ours(args.size, "proprio"),
    }
    rates = {name: measure(make, args.steps) for name, make in cases.items()}
    stock = rates["stock robosuite Lift, 2 cameras"]
    sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True).stdout.strip()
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
