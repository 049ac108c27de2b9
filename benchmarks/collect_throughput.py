"""Collection throughput, side by side in one run (a benchmark, not a test).

Collects the same episodes of one suite three ways: images re-rendered from saved states at
keyframes only (every ``k`` steps, the default), re-rendered at every step (``--all-frames``),
and rendered live at every step while stepping (what an env with cameras would do). Prints
demos per minute, per core, and the ratios. Times are end to end (worker start-up, scene
construction, expert, rendering, HDF5 writing and the merge), each case in a fresh folder.

    python benchmarks/collect_throughput.py [--suite libero_spatial] [--tasks 0,1]
        [--demos-per-task 2] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from flowvla_bench.data.collect import CollectConfig, collect
from flowvla_bench.provenance import git_sha

CASES = {
    "keyframes (k=10), re-rendered from states": {},
    "every step, re-rendered from states": {"all_frames": True},
    "every step, rendered live while stepping": {"live_render": True},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="libero_spatial")
    parser.add_argument("--tasks", default="0,1")
    parser.add_argument("--demos-per-task", type=int, default=2)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--camera-size", type=int, default=128)
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    tasks = tuple(int(t) for t in args.tasks.split(","))
    rows = {}
    for case, extra in CASES.items():
        with tempfile.TemporaryDirectory() as out:
            config = CollectConfig(suite=args.suite, demos_per_task=args.demos_per_task,
                                   out=out, workers=args.workers, tasks=tasks,
                                   camera_size=args.camera_size, **extra)
            start = time.perf_counter()
            summaries = collect(config, progress=False)
            wall = time.perf_counter() - start
            demos = sum(s["kept"] for s in summaries)
            size = sum(Path(s["file"]).stat().st_size for s in summaries)
        rows[case] = {"demos": demos, "wall_s": wall, "demos_per_min": 60 * demos / wall,
                      "demos_per_min_per_core": 60 * demos / wall / args.workers,
                      "mb_per_demo": size / max(demos, 1) / 1e6}
    base = rows["every step, rendered live while stepping"]["demos_per_min"]
    print(f"\ncollection throughput, {args.suite} tasks {args.tasks}, {args.demos_per_task} "
          f"demos per task, {args.workers} workers, {args.camera_size}x{args.camera_size} "
          f"cameras, git {git_sha()}\n")
    print("| images | demos | wall s | demos/min | demos/min/core | MB/demo | vs live |")
    print("|---|---|---|---|---|---|---|")
    for case, r in rows.items():
        print(f"| {case} | {r['demos']} | {r['wall_s']:.1f} | {r['demos_per_min']:.2f} | "
              f"{r['demos_per_min_per_core']:.2f} | {r['mb_per_demo']:.2f} | "
              f"{r['demos_per_min'] / base:.2f}x |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
