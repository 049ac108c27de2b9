"""Where a camera frame's cost goes, and what the coarse tessellation buys and changes
(a benchmark, not a test).

1. Cost: for each camera of our LIBERO-style env (default robot, culling on), at several
   image sizes, the CPU time of one render with MuJoCo's own tessellation (``full``) and
   with ours (``coarse``, the default), each in a fresh process (one ``SceneRenderer`` per
   model). llvmpipe transforms every vertex on the CPU: below 256² the vertex count sets
   more of the price than the pixels do (a prototype with a third of the draw calls, each
   body's primitives merged into one mesh, was no faster).
2. Parts: at one size, the same render with one part of the scene hidden at a time (the
   robot, the room, the table, the task's objects, everything): what each part costs.
3. Robot: at the parts size, coarse, the robot drawn as its collision meshes (``lowpoly``)
   against their convex hulls (``hull``, the default), each in a fresh process, ``--rounds``
   times interleaved (the cheapest round counts).
4. Fidelity: one process steps a coarse and a full env with the same scripted-expert
   actions and compares their frames: PSNR, the share of pixels whose body mask agrees,
   and, with ``--vq``, the share of VQ tokens a trained tokenizer gives both the same.

    python benchmarks/render_cost.py [--sizes 32 64 128 256] [--parts-size 128]
        [--frames 60] [--vq ckpt/vq-mini-spatial]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

CAMERAS = ("agentview", "robot0_eye_in_hand")
TESSELLATIONS = ("full", "coarse")
IMAGE_KEYS = {"agentview": "agentview_rgb", "robot0_eye_in_hand": "eye_in_hand_rgb"}


def _parts(m) -> dict[str, np.ndarray]:
    """Geom masks of the scene's parts: the robot, the room (floor and walls), the table,
    and the task's objects."""
    from flowvla_bench.sim.rendering import ROBOT_PREFIXES

    names = [m.body(b).name for b in range(m.nbody)]
    robot = np.array([n.startswith(ROBOT_PREFIXES) for n in names])[m.geom_bodyid]
    room = m.geom_bodyid == 0
    table = m.geom_bodyid == m.body("table").id
    return {"robot": robot, "room": room, "table": table, "objects": ~(robot | room | table),
            "everything": np.ones(m.ngeom, bool)}


def measure(size: int, tessellation: str, frames: int, parts: bool,
            robot_mesh: str = "hull") -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from _common import quiet_logs, timed

    quiet_logs()
    from flowvla_bench.envs.task_env import TaskSuiteEnv
    from flowvla_bench.sim.rendering import HIDDEN_GROUP

    env = TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=size,
                       tessellation=tessellation, robot_mesh=robot_mesh)
    env.reset(seed=0, options={"init_state": 0})
    m, r = env.scene.mj_model, env.renderer
    out: dict = {"size": size, "tessellation": tessellation, "robot_mesh": robot_mesh,
                 "cameras": {}}
    for cam in CAMERAS:
        _, cpu = timed(lambda cam=cam: r.render(cam), frames, warmup=3)
        row = {"cpu_ms": cpu * 1e3}
        if parts:
            groups, row["hidden_ms"] = m.geom_group.copy(), {}
            try:
                for part, mask in _parts(m).items():
                    m.geom_group[:] = groups
                    m.geom_group[mask & (groups != HIDDEN_GROUP)] = HIDDEN_GROUP
                    _, c = timed(lambda cam=cam: r.render(cam), frames, warmup=2)
                    row["hidden_ms"][part] = c * 1e3
            finally:
                m.geom_group[:] = groups
        out["cameras"][cam] = row
    env.close()
    return out


def fidelity(size: int, steps: int, every: int, vq_path: str | None) -> dict:
    """Coarse against full frames along one scripted-expert episode."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from _common import quiet_logs

    quiet_logs()
    from flowvla_bench.envs.task_env import TaskSuiteEnv
    from flowvla_bench.experts.scripted import ScriptedExpert

    vq = None
    if vq_path:
        from flowvla_bench.models.vq import VQTokenizer

        vq = VQTokenizer.load(vq_path).eval()
    envs = {t: TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=size, tessellation=t)
            for t in TESSELLATIONS}
    obs = {t: e.reset(options={"init_state": 0})[0] for t, e in envs.items()}
    expert = ScriptedExpert(envs["coarse"].scene)
    psnr, masks, tokens = ({c: [] for c in CAMERAS} for _ in range(3))
    for step in range(steps):
        if step % every == 0:
            for cam in CAMERAS:
                a, b = (obs[t][IMAGE_KEYS[cam]] for t in TESSELLATIONS)
                mse = ((a.astype(np.float64) - b) ** 2).mean()
                psnr[cam].append(10 * np.log10(255**2 / max(mse, 1e-12)))
                seg = [envs[t].renderer.render_depth_and_bodies(cam)[1] for t in TESSELLATIONS]
                masks[cam].append(float((seg[0] == seg[1]).mean()))
                if vq is not None:
                    codes = vq.encode(np.stack([a, b]))
                    tokens[cam].append(float((codes[0] == codes[1]).float().mean()))
        action = np.asarray(expert.act(), dtype=np.float64)
        obs = {t: e.step(action)[0] for t, e in envs.items()}
    for e in envs.values():
        e.close()
    return {"size": size, "frames_compared": len(psnr[CAMERAS[0]]), "vq": vq_path,
            "cameras": {c: {"psnr_db": float(np.mean(psnr[c])),
                            "psnr_min_db": float(np.min(psnr[c])),
                            "mask_agreement": float(np.mean(masks[c])),
                            "token_agreement": float(np.mean(tokens[c])) if tokens[c] else None}
                        for c in CAMERAS}}


def main() -> None:
    from _common import machine, write

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[32, 64, 128, 256])
    p.add_argument("--parts-size", type=int, default=128)
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--fidelity-steps", type=int, default=120)
    p.add_argument("--vq", default=None, help="a VQ checkpoint for the token agreement")
    p.add_argument("--rounds", type=int, default=3, help="rounds of the robot-mesh comparison")
    args = p.parse_args()
    if min(args.sizes + [args.parts_size]) < 1 or args.frames < 1 or args.fidelity_steps < 1:
        p.error(f"--sizes, --parts-size, --frames and --fidelity-steps must be >= 1, got "
                f"sizes {args.sizes}, parts size {args.parts_size}, frames {args.frames}, "
                f"fidelity steps {args.fidelity_steps}")
    if args.vq and not os.path.isdir(args.vq):
        p.error(f"--vq {args.vq}: no such checkpoint directory")
    info = machine()
    ctx = multiprocessing.get_context("spawn")
    runs = []
    for size in sorted(set(args.sizes) | {args.parts_size}):
        for tess in TESSELLATIONS:
            with ProcessPoolExecutor(1, mp_context=ctx) as pool:
                runs.append(pool.submit(measure, size, tess, args.frames,
                                        size == args.parts_size and tess == "coarse").result())
    robot: dict[str, list] = {"lowpoly": [], "hull": []}
    for _ in range(args.rounds):
        for mesh in robot:
            with ProcessPoolExecutor(1, mp_context=ctx) as pool:
                robot[mesh].append(pool.submit(measure, args.parts_size, "coarse", args.frames,
                                               False, mesh).result())
    robot_ms = {mesh: {c: min(r["cameras"][c]["cpu_ms"] for r in rs) for c in CAMERAS}
                for mesh, rs in robot.items()}
    with ProcessPoolExecutor(1, mp_context=ctx) as pool:
        fid = pool.submit(fidelity, args.parts_size, args.fidelity_steps, 10, args.vq).result()
    path = write("render_cost", {"machine": info, "parts_size": args.parts_size,
                                 "frames": args.frames, "runs": runs, "fidelity": fid,
                                 "robot_mesh_cpu_ms": robot_ms, "robot_mesh_runs": robot})
    print(f"\nrender cost, git {info['git_sha']}, load {info['load_avg_start'][0]:.1f}\n")
    by = {(r["size"], r["tessellation"]): r["cameras"] for r in runs}
    print("| size | " + " | ".join(f"{c} full / coarse CPU ms | ratio" for c in CAMERAS) + " |")
    for size in sorted({s for s, _ in by}):
        full, coarse = by[size, "full"], by[size, "coarse"]
        print(f"| {size} | " + " | ".join(
            f"{full[c]['cpu_ms']:.2f} / {coarse[c]['cpu_ms']:.2f} | "
            f"{full[c]['cpu_ms'] / coarse[c]['cpu_ms']:.2f}x" for c in CAMERAS) + " |")
    for c in CAMERAS:
        row = by[args.parts_size, "coarse"][c]
        costs = ", ".join(f"{part} {row['cpu_ms'] - ms:.2f}"
                          for part, ms in row["hidden_ms"].items() if part != "everything")
        print(f"{c} at {args.parts_size}², coarse, {row['cpu_ms']:.2f} ms: hiding a part saves "
              f"(ms) {costs}; an empty frame costs {row['hidden_ms']['everything']:.2f}")
        f = fid["cameras"][c]
        tok = ("" if f["token_agreement"] is None
               else f", VQ tokens equal {f['token_agreement']:.1%}")
        print(f"  coarse vs full over {fid['frames_compared']} frames: PSNR {f['psnr_db']:.1f} dB "
              f"(min {f['psnr_min_db']:.1f}), masks agree {f['mask_agreement']:.2%}{tok}")
        print(f"  robot as collision meshes / hulls: {robot_ms['lowpoly'][c]:.2f} / "
              f"{robot_ms['hull'][c]:.2f} ms")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
