"""Environment throughput, side by side in one run (a benchmark, not a test).

Stock robosuite ``Lift`` (Panda, OSC_POSE, 20 Hz, ``hard_reset=False``) with two 128x128
cameras against our LIBERO-style env with both cameras rendered every step: the default
(the robot drawn as its collision hulls, coarse tessellation), its collision meshes, MuJoCo's
own tessellation, and the full robot meshes (with MuJoCo's tessellation, the render path of
before); then physics alone: ours,
ours through robosuite's own controller and observable path, stock ``Lift``, and raw
``mujoco.mj_step`` on our model (25 substeps per step: the limit). Each case runs in a fresh process
(robosuite's EGL context and ``mujoco.Renderer``'s do not mix), ``--rounds`` times
interleaved; the best round counts (contention only ever slows a round down).

    python benchmarks/env_throughput.py [--steps 150] [--rounds 2] [--size 128]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

STOCK = "stock robosuite Lift, 2 cameras"
CASES = {
    STOCK: "stock_cams",
    "ours, 2 cameras (robot as its collision hulls, coarse tessellation: default)": "ours_hull",
    "ours, 2 cameras (robot as its collision meshes, coarse tessellation)": "ours_lowpoly",
    "ours, 2 cameras (robot as its collision meshes, MuJoCo's tessellation)": "ours_fine",
    "ours, 2 cameras (full robot meshes, MuJoCo's tessellation)": "ours_full",
    "stock robosuite Lift, no cameras": "stock_physics",
    "ours, no cameras, robosuite's control path": "ours_physics_robosuite",
    "ours, no cameras": "ours_physics",
}


def _stock(size: int, cameras: bool):
    import robosuite

    env = robosuite.make(
        "Lift", robots="Panda", has_renderer=False, has_offscreen_renderer=cameras,
        use_camera_obs=cameras, camera_names=["agentview", "robot0_eye_in_hand"],
        camera_heights=size, camera_widths=size, control_freq=20, hard_reset=False)
    env.reset()
    return env


def _ours(size: int, obs_mode: str, robot_mesh: str = "hull", robosuite_path=False,
          tessellation: str = "coarse"):
    from flowvla_bench.envs.task_env import TaskSuiteEnv

    env = TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=size, obs_mode=obs_mode,
                       robot_mesh=robot_mesh, tessellation=tessellation)
    env.reset(seed=0, options={"init_state": 0})
    env.scene.robosuite_observables = robosuite_path
    return env


def measure(case: str, size: int, steps: int) -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from _common import quiet_logs, timed

    quiet_logs()
    import mujoco

    if case == "stock_cams":
        env = _stock(size, True)
    elif case == "stock_physics":
        env = _stock(size, False)
    elif case == "ours_hull":
        env = _ours(size, "rgb")
    elif case == "ours_lowpoly":
        env = _ours(size, "rgb", "lowpoly")
    elif case == "ours_fine":
        env = _ours(size, "rgb", "lowpoly", tessellation="full")
    elif case == "ours_full":
        env = _ours(size, "rgb", "full", tessellation="full")
    else:
        env = _ours(size, "proprio", robosuite_path=case == "ours_physics_robosuite")
    actions = iter(np.random.default_rng(0).uniform(-0.3, 0.3, (steps + 20, 7)))
    wall, cpu = timed(lambda: env.step(next(actions)), steps, warmup=10)
    out = {"steps": steps, "ms_per_step": wall * 1e3, "cpu_ms_per_step": cpu * 1e3}
    if case == "ours_hull":  # what each camera costs alone, and both drawn together
        cams = ["agentview", "robot0_eye_in_hand"]
        for cam in cams:
            w, c = timed(lambda cam=cam: env.renderer.render(cam), 40, warmup=3)
            out[f"render_{cam}_ms"], out[f"render_{cam}_cpu_ms"] = w * 1e3, c * 1e3
        w, c = timed(lambda: env.renderer.render_many(cams), 40, warmup=3)
        out["render_both_ms"], out["render_both_cpu_ms"] = w * 1e3, c * 1e3
    if case == "ours_physics":  # the limit: raw mj_step on the same model, same substeps
        m, d = env.scene.mj_model, env.scene.mj_data
        substeps = int(round(env.scene.control_timestep / env.scene.model_timestep))

        def raw():
            for _ in range(substeps):
                mujoco.mj_step(m, d)
        w, c = timed(raw, steps, warmup=5)
        out.update(raw_mj_step_ms=w * 1e3, raw_mj_step_cpu_ms=c * 1e3, substeps=substeps,
                   ngeom=int(m.ngeom), nv=int(m.nv))
    env.close()
    return out


def main() -> None:
    from _common import machine, write

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--size", type=int, default=128)
    args = parser.parse_args()
    info = machine()
    ctx = multiprocessing.get_context("spawn")
    runs: dict[str, list[dict]] = {c: [] for c in CASES.values()}
    for _ in range(args.rounds):
        for case in CASES.values():
            # stock Lift with cameras is ~10x slower: fewer steps keep the run short
            steps = max(30, args.steps // 4) if case == "stock_cams" else args.steps
            with ProcessPoolExecutor(1, mp_context=ctx) as pool:
                runs[case].append(pool.submit(measure, case, args.size, steps).result())
    best = {c: min(r, key=lambda x: x["ms_per_step"]) for c, r in runs.items()}
    for c, r in runs.items():  # the best CPU time may come from another round
        best[c]["cpu_ms_per_step"] = min(x["cpu_ms_per_step"] for x in r)
    stock, stock_cpu = best["stock_cams"]["ms_per_step"], best["stock_cams"]["cpu_ms_per_step"]
    rows = []
    for name, case in CASES.items():
        b = best[case]
        rows.append({"env": name, "case": case, "steps_per_s": 1e3 / b["ms_per_step"],
                     "ms_per_step": b["ms_per_step"], "cpu_ms_per_step": b["cpu_ms_per_step"],
                     "vs_stock": stock / b["ms_per_step"],
                     "vs_stock_cpu": stock_cpu / b["cpu_ms_per_step"]})
    phys = best["ours_physics"]
    rows.append({"env": f"raw mujoco.mj_step x{phys['substeps']} on our model (the limit)",
                 "case": "raw_mj_step", "steps_per_s": 1e3 / phys["raw_mj_step_ms"],
                 "ms_per_step": phys["raw_mj_step_ms"],
                 "cpu_ms_per_step": phys["raw_mj_step_cpu_ms"],
                 "vs_stock": stock / phys["raw_mj_step_ms"],
                 "vs_stock_cpu": stock_cpu / phys["raw_mj_step_cpu_ms"]})
    low = best["ours_hull"]
    record = {"machine": info, "size": args.size, "rounds": args.rounds, "rows": rows,
              "runs": runs,
              "render_ms": {k: v for k, v in low.items() if k.startswith("render_")},
              "target": {"what": "ours, 2 cameras (default) >= 10x stock Lift, 2 cameras",
                         "ratio": stock / low["ms_per_step"],
                         "ratio_cpu": stock_cpu / low["cpu_ms_per_step"], "goal": 10.0},
              "physics_vs_raw_mj_step": phys["ms_per_step"] / phys["raw_mj_step_ms"]}
    path = write("env_throughput", record)
    print(f"\nenv throughput, {args.size}x{args.size} cameras, git {info['git_sha']}, "
          f"load {info['load_avg_start'][0]:.1f}\n")
    print("| env | steps/s | ms/step (wall) | ms/step (CPU) | vs stock (wall) | vs stock (CPU) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['env']} | {r['steps_per_s']:.1f} | {r['ms_per_step']:.2f} | "
              f"{r['cpu_ms_per_step']:.2f} | {r['vs_stock']:.2f}x | {r['vs_stock_cpu']:.2f}x |")
    print(f"\nwrote {path} ({time.strftime('%H:%M:%S')})")


if __name__ == "__main__":
    main()
