"""``flowvla-bench train-baseline`` (BC, Diffusion Policy) and ``train-ppo-state`` (PPO)."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from flowvla_bench.commands.options import given
from flowvla_bench.models.baselines.config import CONDITIONING, LANGUAGES, BaselineConfig


def parse_overrides(pairs: list[str]) -> dict[str, object]:
    """``KEY=VALUE`` strings -> BaselineConfig overrides, each value parsed as its field's
    type (a tuple as comma-separated numbers)."""
    types = {f.name: f.type for f in fields(BaselineConfig)}
    out: dict[str, object] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or key not in types:
            raise ValueError(f"--set {pair!r}: expected KEY=VALUE with KEY one of "
                             f"{', '.join(sorted(types))}")
        kind = str(types[key])
        try:
            if kind == "bool":
                if value.lower() not in ("true", "false", "1", "0"):
                    raise ValueError("not true or false")
                out[key] = value.lower() in ("true", "1")
            elif kind.startswith("tuple"):
                cast = float if "float" in kind else int
                out[key] = tuple(cast(v) for v in value.split(","))
            else:
                out[key] = {"int": int, "float": float}.get(kind, str)(value)
        except ValueError as exc:
            raise ValueError(f"--set {pair!r}: {key} is a {kind} ({exc})") from exc
    return out


@dataclass
class BaselineOverrides:
    """BaselineConfig fields that ``train-baseline`` overrides (None: the named config's)."""

    lr: float | None = None
    # minilm-centred (frozen all-MiniLM-L6-v2, centred on the training instructions;
    # default), minilm (as it is) or learned (a table)
    language: str | None = field(default=None, metadata={"choices": LANGUAGES})
    # film (default: FiLM on every ResNet stage) or concat (head only)
    conditioning: str | None = field(default=None, metadata={"choices": CONDITIONING})
    inference_steps: int | None = None  # diffusion: DDIM steps (default 10)


def cmd_train_baseline(args) -> None:
    from flowvla_bench.models.baselines.train import train
    from flowvla_bench.models.trainer import read_log

    targs = args.train
    out = Path(args.out) if args.out else (
        Path("runs/baselines") / targs.agent / args.suite / targs.config / f"seed{targs.seed}")
    overrides = given(args.overrides)
    if args.wrist:
        overrides["wrist"] = True
    if args.no_proprio:
        overrides["proprio"] = False
    overrides.update(parse_overrides(args.set or []))
    data = [Path(d) for d in args.data or [f"data/{args.suite}"]]
    targs = replace(targs, data=data, out=out, overrides=overrides)
    last = train(targs)
    rows = [r for r in read_log(out) if r["kind"] == "train"]
    tail = rows[-min(10, len(rows)):]
    val = [r for r in read_log(out) if r["kind"] == "val"]
    print(json.dumps({"checkpoint": str(last), "steps": rows[-1]["step"],
                      "loss_first": round(rows[0]["loss"], 4),
                      "loss_mean_last10": round(sum(r["loss"] for r in tail) / len(tail), 4),
                      "val_loss_last": round(val[-1]["loss"], 4) if val else None,
                      "train_seconds": round(sum(r["seconds"] for r in rows), 1)}, indent=1))


def cmd_train_ppo_state(args) -> None:
    from flowvla_bench.models.baselines.ppo import PPOArgs, train_ppo

    out = Path(args.out) if args.out else (
        Path("runs/ppo-state") / args.suite / f"T{args.task:02d}" / f"seed{args.seed}")
    model = train_ppo(PPOArgs(suite=args.suite, task=args.task, out=out, steps=args.steps,
                              seed=args.seed, n_steps=args.n_steps, batch_size=args.batch_size,
                              n_epochs=args.n_epochs, lr=args.lr, max_steps=args.max_steps,
                              threads=args.threads, fresh=args.fresh,
                              progress_bar=not args.no_progress))
    print((out / "train.json").read_text())
    print(f"\nevaluate: flowvla-bench run --agent ppo-state --checkpoint {model} "
          f"--suite {args.suite} --tasks {args.task} --trials 10")


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-baseline", help="train a BC or Diffusion Policy baseline")
    p.add_config("flowvla_bench.models.baselines.train:BaselineTrainArgs", "train")
    p.add_config(BaselineOverrides, "overrides")
    p.add_argument("--suite", required=True)
    p.add_argument("--out", help="run folder (default runs/baselines/<agent>/<suite>/"
                                 "<config>/seed<S>); rerun the same command to resume")
    p.add_argument("--data", nargs="+", help="HDF5 folders, several for joint training "
                   "(default data/<suite>)")
    p.add_argument("--wrist", action="store_true", help="add the eye-in-hand view")
    p.add_argument("--no-proprio", action="store_true", help="images and language only")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="any other config field, e.g. --set epochs=30 --set ema_decay=0 "
                        "(repeatable; docs/baselines.md lists them)")
    p.set_defaults(func=cmd_train_baseline)

    p = sub.add_parser("train-ppo-state",
                       help="train PPO on one task's state observations with the shaped reward")
    p.add_argument("--suite", required=True)
    p.add_argument("--task", type=int, required=True, help="task index (one policy per task)")
    p.add_argument("--steps", type=int, default=30_000, help="env steps (the budget)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="default runs/ppo-state/<suite>/T<task>/seed<S>")
    p.add_argument("--n-steps", type=int, default=1024, help="rollout steps per PPO update")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--n-epochs", type=int, default=10)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--max-steps", type=int, help="episode step limit (default: the suite's)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--fresh", action="store_true", help="replace an existing model.zip")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train_ppo_state)
