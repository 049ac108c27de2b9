"""``flowvla-bench train``: FlowVLA stage 1 (world model) and stage 2 (policy)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from flowvla_bench.commands.options import given
from flowvla_bench.models.flowvla.config import AGENT_OF_MODE
from flowvla_bench.models.proprio import PROPRIO_REPS


def _success_hook(args):
    """``--eval-every`` in stage 2: success rate of the checkpoint through the harness."""
    from flowvla_bench.envs.suites import get_suite
    from flowvla_bench.harness.agent import load_spec
    from flowvla_bench.harness.runner import RunConfig, run

    def hook(ckpt: Path, step: int) -> dict:
        spec = load_spec(AGENT_OF_MODE[args.train.mode], checkpoint=str(ckpt))
        n = len(get_suite(args.suite).task_files)
        records = run(RunConfig(spec=spec, suite=args.suite, tasks=list(range(n)),
                                trials=args.eval_trials, workers=args.eval_workers,
                                out=ckpt.parent / f"eval_{ckpt.name}.jsonl",
                                command=f"train --eval-every {step}"))
        return {"success": sum(r["success"] for r in records) / len(records),
                "episodes": len(records)}

    return hook


@dataclass
class FlowVLAOverrides:
    """FlowVLAConfig fields that ``train`` overrides (None: the named config's)."""

    lr: float | None = None
    frame_loss_weight: float | None = None  # lambda (default 1.0)
    # stage 1: keyframes per sample
    keyframes_per_sample: int | None = field(default=None, metadata={"alias": ["keyframes"]})
    history: int | None = None  # stage 2: (v, a) pairs per sample
    # stage 2: keyframe grids per demo (10: a sample at every step; needs demos collected with
    # --all-frames; default 1)
    phases: int | None = None
    # with --proprio: the eef orientation as rot6d (default) or axis_angle
    proprio_rep: str | None = field(default=None, metadata={"choices": PROPRIO_REPS})


def cmd_train(args) -> None:
    from flowvla_bench.models.flowvla.train import train
    from flowvla_bench.models.trainer import read_log

    run_dir = Path("runs/flowvla") / args.suite / args.train.mode
    out = Path(args.out) if args.out else run_dir / f"stage{args.train.stage}"
    init = args.init
    if args.train.stage == 2 and init is None and not args.from_scratch:
        init = run_dir / "stage1" / "last"
        if not init.exists():
            raise ValueError(f"stage 2 starts from a stage-1 checkpoint: {init} does not exist"
                             "; give --init DIR, or --from-scratch for a random init")
    targs = replace(args.train, data=[Path(d) for d in args.data or [f"data/{args.suite}"]],
                    vq=Path(args.vq), fast=Path(args.fast or f"ckpt/fast-{args.suite}"),
                    out=out, init=Path(init) if init else None,
                    overrides=given(args.overrides))
    for name in ("vq", "fast"):
        if not getattr(targs, name).exists():
            raise ValueError(f"--{name} {getattr(targs, name)} does not exist (train it with "
                             f"flowvla-bench {'train-vq' if name == 'vq' else 'fit-fast'})")
    hook = _success_hook(args) if targs.eval_every and targs.stage == 2 else None
    last = train(targs, hook)
    rows = [r for r in read_log(out) if r["kind"] == "train"]
    tail = rows[-min(10, len(rows)):]
    summary = {k: round(sum(r[k] for r in tail) / len(tail), 4)
               for k in tail[0] if k.startswith("loss")}
    print(json.dumps({"checkpoint": str(last), "steps": rows[-1]["step"],
                      "final_loss_mean_last10": summary}, indent=1))


def _demo_files(data: str, task: str | None) -> list[Path]:
    from flowvla_bench.data.layout import demo_files

    files = demo_files(data)
    if task is None:
        return files
    if task.isdigit() and int(task) < len(files):
        return [files[int(task)]]
    chosen = [f for f in files if task in f.name]
    if not chosen:
        raise ValueError(f"--task {task!r} matches none of {len(files)} files in {data}; give "
                         f"an index 0..{len(files) - 1} or part of a file name")
    return chosen[:1]


def cmd_imagine(args) -> None:
    import cv2
    import imageio.v3 as iio

    from flowvla_bench.models.flowvla.world_model import Imaginer, load_demos, strip

    if args.threads:
        import torch
        torch.set_num_threads(args.threads)
    imaginer = Imaginer(args.ckpt)
    demos = load_demos(_demo_files(args.data, args.task), imaginer.cfg.camera)
    demo = demos[min(args.demo, len(demos) - 1)]
    if not 0 <= args.start < len(demo.frames):
        raise ValueError(f"--start {args.start} out of range: {demo.source} has "
                         f"{len(demo.frames)} keyframes")
    sheet = strip(imaginer, demo, args.start, args.steps)
    sheet = cv2.resize(sheet, None, fx=args.scale, fy=args.scale,
                       interpolation=cv2.INTER_NEAREST)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".mp4":  # one video frame per keyframe: the strip's column
        width = sheet.shape[1] // (args.steps + 1)
        iio.imwrite(out, np.stack([sheet[:, i * width:(i + 1) * width]
                                   for i in range(args.steps + 1)]), fps=2)
    else:
        iio.imwrite(out, sheet)
    print(f"{out}: rows real frames | predicted frames | real flow | predicted flow; "
          f"{demo.source} from keyframe {args.start}, {args.steps} steps")


def cmd_eval_world_model(args) -> None:
    from flowvla_bench.data.layout import demo_files
    from flowvla_bench.harness.results import RecordWriter, read_records
    from flowvla_bench.models.flowvla.dataset import data_hash
    from flowvla_bench.models.flowvla.world_model import (
        METRICS,
        Imaginer,
        drift_plot,
        evaluate,
        load_demos,
    )
    from flowvla_bench.provenance import checkpoint_hash, provenance

    if args.threads:
        import torch
        torch.set_num_threads(args.threads)
    imaginers = {}
    for ckpt in args.ckpt:
        im = Imaginer(ckpt)
        name = AGENT_OF_MODE[im.cfg.mode]
        if name in imaginers:
            raise ValueError(f"two checkpoints of mode {im.cfg.mode!r}: compare one per mode")
        imaginers[name] = im
    files = demo_files(args.data)
    trained_on = {Path(p).resolve() for im in imaginers.values() for p in im.meta["data"]}
    overlap = [f for f in files if f.resolve() in trained_on]
    if overlap:
        raise ValueError(f"--data {args.data} holds files the models were trained on "
                         f"({overlap[0].name}, ...): evaluate on held-out demos")
    demos = load_demos(files, next(iter(imaginers.values())).cfg.camera)
    if args.max_demos:
        demos = demos[:args.max_demos]
    results = evaluate(imaginers, demos, args.horizon, args.starts)
    command = "flowvla-bench " + " ".join(sys.argv[1:])
    prov, dhash = provenance(), data_hash(files)
    records = []
    for name, r in results.items():
        im = imaginers.get(name)
        for m in METRICS:
            for h, v in enumerate(r[m], start=1):
                records.append({
                    "kind": "world_model", "agent": name, "suite": args.suite, "metric": m,
                    "horizon": h, "value": round(float(v), 5), "n": r["n"],
                    "flow_source": r["flow_source"],
                    "train_seed": im.meta["seed"] if im else None,
                    "checkpoint": str(im.checkpoint) if im else None,
                    "checkpoint_hash": checkpoint_hash(im.checkpoint) if im else None,
                    "vq_hash": next(iter(imaginers.values())).meta["vq_hash"],
                    "data": args.data, "data_hash": dhash, "command": command, **prov})
    if args.out:
        out = Path(args.out)
        # a rerun replaces this comparison's records instead of adding to them
        keep = [r for r in (read_records(out).records if out.is_file() else [])
                if (r["agent"], r["suite"], r.get("checkpoint_hash"), r.get("train_seed"))
                not in {(x["agent"], x["suite"], x["checkpoint_hash"], x["train_seed"])
                        for x in records}]
        tmp = out.with_name(out.name + ".tmp")
        with RecordWriter(tmp) as w:
            for r in keep + records:
                w.write(r)
        os.replace(tmp, out)
    if args.plot:
        drift_plot(results, args.plot, f"{args.suite}: {len(demos)} held-out demos, "
                                       f"{args.starts} starts each")
    print(json.dumps(results, indent=1))


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train FlowVLA: --stage 1 (world model) or 2 (policy)")
    p.add_config("flowvla_bench.models.flowvla.train:TrainArgs", "train")
    p.add_config(FlowVLAOverrides, "overrides")
    p.add_argument("--suite", required=True)
    p.add_argument("--out", help="run folder (default runs/flowvla/<suite>/<mode>/stage<N>)")
    p.add_argument("--data", nargs="+", help="HDF5 folders, several for joint training "
                   "(default data/<suite>)")
    p.add_argument("--vq", default="ckpt/vq-mini", help="VQ tokenizer directory")
    p.add_argument("--fast", help="FAST tokenizer directory (default ckpt/fast-<suite>)")
    p.add_argument("--init", help="stage 2: the stage-1 checkpoint (default: the same mode's "
                                  "runs/flowvla/<suite>/<mode>/stage1/last)")
    p.add_argument("--from-scratch", action="store_true", help="stage 2 without stage 1")
    p.add_argument("--eval-trials", type=int, default=2, help="trials per task per eval")
    p.add_argument("--eval-workers", type=int, default=1, help="worker processes per eval")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("imagine", help="world-model rollout of a stage-1 checkpoint next to "
                                       "the real frames and flows (PNG or MP4)")
    p.add_argument("--ckpt", required=True, help="stage-1 checkpoint directory")
    p.add_argument("--data", required=True, help="HDF5 file or folder with flow (held out)")
    p.add_argument("--task", help="file index or part of its name (default: the first)")
    p.add_argument("--demo", type=int, default=0)
    p.add_argument("--start", type=int, default=0, help="first keyframe (the real v_0)")
    p.add_argument("--steps", type=int, default=6, help="keyframes to imagine")
    p.add_argument("--scale", type=int, default=2)
    p.add_argument("--out", default="imagine.png", help=".png strip or .mp4")
    p.add_argument("--threads", type=int)
    p.set_defaults(func=cmd_imagine)

    p = sub.add_parser("eval-world-model", help="flow EPE, PSNR and SSIM of imagined "
                                                "rollouts over the horizon, full vs no_cot")
    p.add_argument("--ckpt", required=True, nargs="+", help="stage-1 checkpoints, one per mode")
    p.add_argument("--data", required=True, help="held-out demos (HDF5 folder with flow)")
    p.add_argument("--suite", required=True, help="the suite the demos come from")
    p.add_argument("--horizon", type=int, default=5, help="keyframes rolled out")
    p.add_argument("--starts", type=int, default=2, help="rollout starts per demo")
    p.add_argument("--max-demos", type=int)
    p.add_argument("--out", help="JSONL records (e.g. leaderboards/results/world_model_<suite>"
                                 ".jsonl); a rerun replaces its own records")
    p.add_argument("--plot", help="PNG of each metric against the horizon")
    p.add_argument("--threads", type=int)
    p.set_defaults(func=cmd_eval_world_model)
