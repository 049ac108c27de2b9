"""FlowVLA training throughput: tokens/s of stage 1 and stage 2 at tiny and mini, the
projected wall time of one mini stage 1 + stage 2 on one suite, and the peak RSS of mini
training (a benchmark, not a test).

Each (config, stage, threads, precision) trains ``--steps`` steps with the real trainer in
a fresh process (the precisions of one case back to back, so that they share the load), on
the real data and tokenizers (the VQ and FAST the existing mini checkpoint was trained
with, unless given). Tokens/s and seconds per step are medians over the logged
steps after the first (``log.jsonl``: non-padding tokens); wall and CPU time come from the
same steps. The projection is the mini config's steps x the measured seconds per step for
each stage, plus the measured start-up (data load, model build), for each precision
(``bf16``: the training forward autocast to bfloat16, which this CPU runs on AMX units).
Stage 2 starts from random init here (its step cost does not depend on the weights).

    python benchmarks/train_throughput.py [--steps 12] [--threads 1,2] [--precisions fp32,bf16]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

MINI_CKPT = Path("runs/flowvla/mini/libero_spatial/full/stage2/last")


def train_case(config: str, stage: int, threads: int, precision: str, steps: int, data: str,
               vq: str, fast: str) -> dict:
    from _common import peak_rss_mb

    from flowvla_bench.models.flowvla.train import TrainArgs, train
    from flowvla_bench.models.trainer import read_log

    with tempfile.TemporaryDirectory() as out:
        start, cpu0 = time.perf_counter(), time.process_time()
        train(TrainArgs(stage=stage, data=Path(data), vq=Path(vq), fast=Path(fast),
                        out=Path(out), config=config, steps=steps, threads=threads,
                        precision=precision, save_every=10**9))
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
        rows = [r for r in read_log(out) if r["kind"] == "train"][1:]  # first step: warm-up
    step_s = statistics.median(r["seconds"] for r in rows)
    return {"config": config, "stage": stage, "threads": threads, "precision": precision,
            "steps": steps,
            "tokens_per_step": statistics.median(r["tokens"] for r in rows),
            "tokens_per_s": statistics.median(r["tokens_per_s"] for r in rows),
            "s_per_step": step_s, "startup_s": wall - sum(r["seconds"] for r in rows) - step_s,
            "wall_s": wall, "cpu_s": cpu, "peak_rss_mb": peak_rss_mb()}


def main() -> None:
    from _common import machine, write

    from flowvla_bench.models.flowvla.config import FlowVLAConfig

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/libero_spatial")
    p.add_argument("--vq", help="VQ directory (default: the mini checkpoint's)")
    p.add_argument("--fast", help="FAST directory (default: the mini checkpoint's)")
    p.add_argument("--steps", type=int, default=12)
    p.add_argument("--configs", default="tiny,mini")
    p.add_argument("--threads", default="1,2", help="thread counts tried for mini")
    p.add_argument("--precisions", default="fp32,bf16")
    a = p.parse_args()
    info = machine()
    meta = json.loads((MINI_CKPT / "meta.json").read_text()) if MINI_CKPT.is_dir() else {}
    vq, fast = a.vq or meta.get("vq"), a.fast or meta.get("fast")
    if not (vq and fast and Path(vq).is_dir() and Path(fast).is_dir()):
        raise SystemExit(f"need a VQ and a FAST tokenizer: pass --vq and --fast (none found "
                         f"through {MINI_CKPT}/meta.json); flowvla-bench train-vq / fit-fast "
                         "make them")
    if not Path(a.data).exists():
        raise SystemExit(f"no demos at {a.data}: flowvla-bench collect --suite libero_spatial")
    ctx = multiprocessing.get_context("spawn")
    rows = []
    for config in a.configs.split(","):
        threads = [int(t) for t in a.threads.split(",")] if config == "mini" else [1]
        for stage in (1, 2):
            for t in threads:
                for precision in a.precisions.split(","):
                    with ProcessPoolExecutor(1, mp_context=ctx) as pool:
                        rows.append(pool.submit(train_case, config, stage, t, precision,
                                                a.steps, a.data, vq, fast).result())
                    r = rows[-1]
                    print(f"{config} stage {stage}, {t} thread(s), {precision}: "
                          f"{r['tokens_per_s']:.0f} tokens/s, {r['s_per_step']:.2f} s/step, "
                          f"peak RSS {r['peak_rss_mb']:.0f} MiB", flush=True)
    projection = None
    mini = [r for r in rows if r["config"] == "mini"]
    if mini:
        cfg = FlowVLAConfig.named("mini")
        projection = {"steps_per_stage": cfg.steps, "goal_min": 30.0, "rss_goal_mb": 8192,
                      "peak_rss_mb": max(r["peak_rss_mb"] for r in mini), "by_precision": {}}
        for precision in a.precisions.split(","):
            best = {s: min((r for r in mini if r["stage"] == s and r["precision"] == precision),
                           key=lambda r: r["s_per_step"]) for s in (1, 2)}
            total = sum(cfg.steps * b["s_per_step"] + b["startup_s"] for b in best.values())
            busy = (sum(b["cpu_s"] for b in best.values())
                    / sum(b["wall_s"] for b in best.values()))
            projection["by_precision"][precision] = {
                "minutes": total / 60, "minutes_idle_core": total / 60 * min(busy, 1.0),
                "threads": {s: b["threads"] for s, b in best.items()}}
    record = {"machine": info, "data": a.data, "vq": vq, "fast": fast, "rows": rows,
              "mini_projection": projection}
    print("\n| config | stage | threads | precision | tokens / step | tokens / s | s / step | "
          "peak RSS |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['config']} | {r['stage']} | {r['threads']} | {r['precision']} | "
              f"{r['tokens_per_step']:.0f} | {r['tokens_per_s']:.0f} | {r['s_per_step']:.2f} | "
              f"{r['peak_rss_mb']:.0f} MiB |")
    for precision, p in (projection or {}).get("by_precision", {}).items():
        print(f"projected mini stage 1 + stage 2 ({projection['steps_per_stage']} steps each, "
              f"{precision}): {p['minutes']:.0f} min here, {p['minutes_idle_core']:.0f} min "
              "on an idle core")
    print(f"wrote {write('train_throughput', record)}")


if __name__ == "__main__":
    main()
