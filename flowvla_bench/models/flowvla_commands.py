"""``flowvla-bench train``: FlowVLA stage 1 (world model) and stage 2 (policy)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from flowvla_bench.models.flowvla.config import MODES, SIZES

AGENT_OF_MODE = {"full": "flowvla", "no_cot": "flowvla-no-cot",
                 "no_flow_loss": "flowvla-no-flow-loss", "grouped": "flowvla-grouped"}


def _success_hook(args):
    """``--eval-every`` in stage 2: success rate of the checkpoint through the harness."""
    from flowvla_bench.envs.suites import get_suite
    from flowvla_bench.harness.agent import load_spec
    from flowvla_bench.harness.runner import RunConfig, run

    def hook(ckpt: Path, step: int) -> dict:
        spec = load_spec(AGENT_OF_MODE[args.mode], checkpoint=str(ckpt))
        n = len(get_suite(args.suite).task_files)
        records = run(RunConfig(spec=spec, suite=args.suite, tasks=list(range(n)),
                                trials=args.eval_trials, workers=args.eval_workers,
                                out=ckpt / "eval.jsonl", command=f"train --eval-every {step}"))
        return {"success": sum(r["success"] for r in records) / len(records),
                "episodes": len(records)}

    return hook


def cmd_train(args) -> None:
    from flowvla_bench.models.flowvla.train import TrainArgs, read_log, train

    run_dir = Path("runs/flowvla") / args.suite / args.mode
    out = Path(args.out) if args.out else run_dir / f"stage{args.stage}"
    init = args.init
    if args.stage == 2 and init is None and not args.from_scratch:
        init = run_dir / "stage1" / "last"
        if not init.exists():
            raise ValueError(f"stage 2 starts from a stage-1 checkpoint: {init} does not exist"
                             "; give --init DIR, or --from-scratch for a random init")
    overrides = {k: v for k, v in (("frame_loss_weight", args.frame_loss_weight),
                                   ("keyframes_per_sample", args.keyframes),
                                   ("history", args.history), ("lr", args.lr))
                 if v is not None}
    targs = TrainArgs(stage=args.stage, data=Path(args.data or f"data/{args.suite}"),
                      vq=Path(args.vq), fast=Path(args.fast or f"ckpt/fast-{args.suite}"),
                      out=out, config=args.config, mode=args.mode, seed=args.seed,
                      data_fraction=args.data_fraction, init=Path(init) if init else None,
                      steps=args.steps, batch_size=args.batch_size, save_every=args.save_every,
                      eval_every=args.eval_every, holdout_every=args.holdout_every,
                      val_every=args.val_every, wrist=args.wrist, proprio=args.proprio,
                      threads=args.threads, overrides=overrides)
    for name in ("vq", "fast"):
        if not getattr(targs, name).exists():
            raise ValueError(f"--{name} {getattr(targs, name)} does not exist (train it with "
                             f"flowvla-bench {'train-vq' if name == 'vq' else 'fit-fast'})")
    hook = _success_hook(args) if args.eval_every and args.stage == 2 else None
    last = train(targs, hook)
    rows = [r for r in read_log(out) if r["kind"] == "train"]
    tail = rows[-min(10, len(rows)):]
    summary = {k: round(sum(r[k] for r in tail) / len(tail), 4)
               for k in tail[0] if k.startswith("loss")}
    print(json.dumps({"checkpoint": str(last), "steps": rows[-1]["step"],
                      "final_loss_mean_last10": summary}, indent=1))


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train FlowVLA: --stage 1 (world model) or 2 (policy)")
    p.add_argument("--stage", type=int, required=True, choices=(1, 2))
    p.add_argument("--mode", default="full", choices=MODES,
                   help="stage-1 sequence: full (Visual CoT), no_cot, no_flow_loss, grouped")
    p.add_argument("--suite", required=True)
    p.add_argument("--config", default="mini", choices=tuple(SIZES))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--data-fraction", type=float, default=1.0,
                   help="the first ceil(F * n) demos of every task")
    p.add_argument("--out", help="run folder (default runs/flowvla/<suite>/<mode>/stage<N>)")
    p.add_argument("--data", help="HDF5 folder (default data/<suite>)")
    p.add_argument("--vq", default="ckpt/vq-mini", help="VQ tokenizer directory")
    p.add_argument("--fast", help="FAST tokenizer directory (default ckpt/fast-<suite>)")
    p.add_argument("--init", help="stage 2: the stage-1 checkpoint (default: the same mode's "
                                  "runs/flowvla/<suite>/<mode>/stage1/last)")
    p.add_argument("--from-scratch", action="store_true", help="stage 2 without stage 1")
    p.add_argument("--steps", type=int, help="default: the config's")
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--frame-loss-weight", type=float, help="lambda (default 1.0)")
    p.add_argument("--keyframes", type=int, help="stage 1: keyframes per sample")
    p.add_argument("--history", type=int, help="stage 2: (v, a) pairs per sample")
    p.add_argument("--wrist", action="store_true", help="add the eye-in-hand view")
    p.add_argument("--proprio", action="store_true", help="add binned proprio tokens")
    p.add_argument("--save-every", type=int, default=200)
    p.add_argument("--eval-every", type=int, default=0,
                   help="save step_N checkpoints every N steps (stage 2: and evaluate them)")
    p.add_argument("--holdout-every", type=int, default=0,
                   help="hold out every n-th demo of each task for a validation loss (0: none)")
    p.add_argument("--val-every", type=int, default=100, help="validation loss every N steps")
    p.add_argument("--eval-trials", type=int, default=2, help="trials per task per eval")
    p.add_argument("--eval-workers", type=int, default=1)
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (on a busy 2-core box 1 is much faster than 2)")
    p.set_defaults(func=cmd_train)
