"""Where a camera frame's cost goes: draw calls against pixels (a benchmark, not a test).

For each camera of our LIBERO-style env (low-poly robot, culling on), at several image
sizes: the geoms drawn and the CPU time of one render; then, at one size, the same render
with whole objects hidden one after another (most-drawn first), and a least-squares line
through (geoms drawn, ms): its slope is the cost of one draw call, its intercept the cost
of a frame with nothing in it. llvmpipe transforms and rasterises on the CPU, so if the
time barely moves with the pixel count but falls with the geom count, the frame is bound
by per-draw overhead and fewer, merged geoms are the lever. Each size runs in a fresh
process (one ``SceneRenderer`` per model).

    python benchmarks/render_cost.py [--sizes 32 64 128 256] [--sweep-size 128] [--frames 60]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
from collections import Counter
from concurrent.futures import ProcessPoolExecutor

import numpy as np

CAMERAS = ("agentview", "robot0_eye_in_hand")


def _drawn_roots(env, camera: str) -> Counter:
    """Drawn geoms of ``camera``'s scene, counted by the root body they hang from."""
    import mujoco

    m, r = env.scene.mj_model, env.renderer
    r._update(camera)
    scene = r._renderer.scene
    roots: Counter = Counter()
    for i in range(scene.ngeom):
        g = scene.geoms[i]
        if g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
            roots[int(m.body_rootid[m.geom_bodyid[g.objid]])] += 1
    return roots


def measure(size: int, frames: int, sweep: bool) -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from _common import quiet_logs, timed

    quiet_logs()
    import mujoco

    from flowvla_bench.envs.task_env import TaskSuiteEnv
    from flowvla_bench.sim.rendering import HIDDEN_GROUP

    env = TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=size, obs_mode="rgb")
    env.reset(seed=0, options={"init_state": 0})
    m = env.scene.mj_model
    out: dict = {"size": size, "cameras": {}}
    for cam in CAMERAS:
        roots = _drawn_roots(env, cam)
        _, cpu = timed(lambda cam=cam: env.renderer.render(cam), frames, warmup=3)
        row = {"geoms_drawn": sum(roots.values()), "cpu_ms": cpu * 1e3,
               "by_object": {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or "world": n
                             for b, n in roots.most_common()}}
        if sweep:  # hide whole objects, most-drawn first, and time each scene
            points, groups = [], m.geom_group.copy()
            try:
                for k in range(len(roots) + 1):
                    hidden = [b for b, _ in roots.most_common()[:k]]
                    m.geom_group[:] = groups
                    m.geom_group[np.isin(m.body_rootid[m.geom_bodyid], hidden)] = HIDDEN_GROUP
                    drawn = sum(_drawn_roots(env, cam).values())
                    _, c = timed(lambda cam=cam: env.renderer.render(cam), frames, warmup=2)
                    points.append((drawn, c * 1e3))
            finally:
                m.geom_group[:] = groups
            x, y = np.array(points).T
            slope, intercept = np.polyfit(x, y, 1)
            row.update(sweep=points, us_per_draw=slope * 1e3, empty_frame_ms=intercept)
        out["cameras"][cam] = row
    env.close()
    return out


def main() -> None:
    from _common import machine, write

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[32, 64, 128, 256])
    p.add_argument("--sweep-size", type=int, default=128)
    p.add_argument("--frames", type=int, default=60)
    args = p.parse_args()
    if min(args.sizes + [args.sweep_size]) < 1 or args.frames < 1:
        p.error(f"--sizes, --sweep-size and --frames must be >= 1, got sizes {args.sizes}, "
                f"sweep size {args.sweep_size}, frames {args.frames}")
    info = machine()
    ctx = multiprocessing.get_context("spawn")
    runs = []
    for size in sorted(set(args.sizes) | {args.sweep_size}):
        with ProcessPoolExecutor(1, mp_context=ctx) as pool:
            runs.append(pool.submit(measure, size, args.frames, size == args.sweep_size).result())
    path = write("render_cost", {"machine": info, "sweep_size": args.sweep_size,
                                 "frames": args.frames, "runs": runs})
    print(f"\nrender cost, git {info['git_sha']}, load {info['load_avg_start'][0]:.1f}\n")
    smallest = runs[0]["cameras"]  # the ratio to the smallest size: what pixels cost
    print("| size | " + " | ".join(f"{c} geoms | {c} CPU ms | vs smallest" for c in CAMERAS)
          + " |")
    for r in runs:
        print(f"| {r['size']} | " + " | ".join(
            f"{r['cameras'][c]['geoms_drawn']} | {r['cameras'][c]['cpu_ms']:.2f} | "
            f"{r['cameras'][c]['cpu_ms'] / smallest[c]['cpu_ms']:.2f}x" for c in CAMERAS) + " |")
    sweep = next(r for r in runs if r["size"] == args.sweep_size)
    for c in CAMERAS:
        row = sweep["cameras"][c]
        share = row["us_per_draw"] * row["geoms_drawn"] / 1e3 / row["cpu_ms"]
        print(f"{c}: {row['us_per_draw']:.0f} us per draw call ({share:.0%} of the frame), "
              f"{row['empty_frame_ms']:.2f} ms for an empty frame; most drawn: "
              f"{list(row['by_object'].items())[:4]}")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
