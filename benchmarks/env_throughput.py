"""Environment throughput, side by side in one run (a benchmark, not a test).

Stock robosuite ``Lift`` (Panda, OSC_POSE, 20 Hz, ``hard_reset=False``) with two 128x128
cameras against our LIBERO-style env with both cameras rendered every step: the default
(the robot drawn as its collision hulls, coarse tessellation), its collision meshes, MuJoCo's
own tessellation, and the full robot meshes (with MuJoCo's tessellation, the render path of
before); then physics alone: ours,
ours through robosuite's own controller and observable path, stock ``Lift``, and raw
``mujoco.mj_step`` on our model (25 substeps per step: the limit). Each case runs in a fresh process
(robosuite's EGL context and ``mujoco.Renderer``'s do not mix), ``--rounds`` times
interleaved; the best round counts (contention only ever slows a round down). Then the
headline pair again, stock and the default alive side by side in two processes and timed in
alternating segments of about a second (``--pairs``): the median ratio of a pair of
segments, which see the same spell of the shared host.

    python benchmarks/env_throughput.py [--steps 150] [--rounds 2] [--size 128] [--pairs 30]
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


def _make(case: str, size: int):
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
    return env


def measure(case: str, size: int, steps: int) -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from _common import quiet_logs, timed

    quiet_logs()
    import mujoco

    env = _make(case, size)
    replay = iter(actions(steps))
    wall, cpu = timed(lambda: env.step(next(replay)), steps, warmup=10)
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


PAIRED = {"stock_cams": 8, "ours_hull": 150}  # steps per segment: about 1 and 1.5 s


def actions(steps: int) -> np.ndarray:
    """The random actions every timed run replays from its reset, so that rounds and
    paired segments time the same states (a fresh draw would time other ones: contacts
    and arm poses change a step's cost)."""
    return np.random.default_rng(0).uniform(-0.3, 0.3, (steps + 20, 7))


def paired_worker(case: str, size: int, conn) -> None:
    """Keeps one env alive and, for each ``n`` received, resets it and times steps 10 to
    ``10 + n`` of ``actions``: the states ``measure`` times."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from _common import quiet_logs, timed

    quiet_logs()
    env = _make(case, size)
    conn.send("ready")
    while (n := conn.recv()) is not None:
        if case.startswith("stock"):
            env.reset()
        else:
            env.reset(seed=0, options={"init_state": 0})
        replay = iter(actions(n))
        conn.send(timed(lambda replay=replay: env.step(next(replay)), n, warmup=10))
    env.close()


def paired(size: int, pairs: int) -> dict:
    """Stock and ours (the default) alive side by side in two processes, timed in
    alternating segments of about a second: each pair of segments sees the same spell of
    the shared host, so the ratio of a pair is robust where a whole case's time is not."""
    import statistics

    ctx = multiprocessing.get_context("spawn")
    sides = {}
    for case in PAIRED:
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=paired_worker, args=(case, size, child))
        proc.start()
        sides[case] = (proc, parent)
    for _, conn in sides.values():
        conn.recv()
    segments = []
    for i in range(pairs):
        seg = {}
        for case in (list(PAIRED) if i % 2 == 0 else list(PAIRED)[::-1]):
            sides[case][1].send(PAIRED[case])
            wall, cpu = sides[case][1].recv()
            seg[case] = {"ms_per_step": wall * 1e3, "cpu_ms_per_step": cpu * 1e3}
        segments.append(seg)
    for proc, conn in sides.values():
        conn.send(None)
        proc.join()
    out = {"pairs": pairs, "steps_per_segment": PAIRED, "segments": segments}
    for key in ("ms_per_step", "cpu_ms_per_step"):
        ratios = [s["stock_cams"][key] / s["ours_hull"][key] for s in segments]
        q1, _, q3 = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else ratios * 3
        out[key] = {"median": statistics.median(ratios), "quartiles": [q1, q3]}
    return out


def main() -> None:
    from _common import machine, write

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--pairs", type=int, default=30,
                        help="paired segments of stock and ours side by side (0: none)")
    args = parser.parse_args()
    if args.steps < 1 or args.rounds < 1 or args.size < 1 or args.pairs < 0:
        parser.error(f"--steps, --rounds and --size must be >= 1 and --pairs >= 0, got steps "
                     f"{args.steps}, rounds {args.rounds}, size {args.size}, pairs {args.pairs}")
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
    if args.pairs:
        record["paired"] = paired(args.size, args.pairs)
    path = write("env_throughput", record)
    print(f"\nenv throughput, {args.size}x{args.size} cameras, git {info['git_sha']}, "
          f"load {info['load_avg_start'][0]:.1f}\n")
    print("| env | steps/s | ms/step (wall) | ms/step (CPU) | vs stock (wall) | vs stock (CPU) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['env']} | {r['steps_per_s']:.1f} | {r['ms_per_step']:.2f} | "
              f"{r['cpu_ms_per_step']:.2f} | {r['vs_stock']:.2f}x | {r['vs_stock_cpu']:.2f}x |")
    if args.pairs:
        p = record["paired"]["ms_per_step"]
        print(f"\npaired segments: stock / ours median {p['median']:.2f}x wall "
              f"(quartiles {p['quartiles'][0]:.2f}-{p['quartiles'][1]:.2f}x)")
    print(f"\nwrote {path} ({time.strftime('%H:%M:%S')})")


if __name__ == "__main__":
    main()
