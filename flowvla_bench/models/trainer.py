"""One resumable training loop for every policy: BC, Diffusion Policy and FlowVLA's stages.

A policy hands ``fit`` a ``TrainingJob``: its model, how a batch is built and its loss
computed, how a checkpoint is written and read back, and an optional validation. The loop
owns the rest, the same for all:

- HF Accelerate, so it runs unchanged on one CPU or under ``accelerate launch`` on many
  GPUs: step ``s`` draws ``batch_size * world`` indices from ``default_rng([seed, s])``
  (by the job's draw weights, if any) and each process takes its slice;
- AdamW with linear warm-up and cosine decay (``optimizer_and_schedule``), gradient
  clipping, and an optional EMA of the weights (``torch.optim.swa_utils.AveragedModel``):
  the checkpoint's weights are then the average, the raw ones go beside them in
  ``raw.safetensors`` for resuming;
- ``<out>/log.jsonl``, one JSON line per step (and per validation or evaluation), and
  ``<out>/run.json``, the run's metadata;
- checkpoints written atomically: ``<out>/last`` (resumable) every ``save_every`` steps, and
  ``<out>/step_<N>`` (weights only, N zero-padded to 6 digits) every ``keep_every``, each
  handed to ``eval_hook`` if one is given. A run killed at any point and started again
  with the same arguments continues from ``last`` exactly.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from accelerate import Accelerator
from safetensors.torch import load_file, save_file
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from tqdm import tqdm
from transformers import get_cosine_with_min_lr_schedule_with_warmup

logger = logging.getLogger(__name__)
__all__ = ["TrainingJob", "fit", "read_log", "optimizer_and_schedule", "step_generator",
           "torch_threads", "TRAINER"]
OPTIM, TRAINER = "optimizer.safetensors", "trainer.json"
RAW = "raw.safetensors"  # the raw weights beside an EMA checkpoint's averaged ones
Batch = dict[str, torch.Tensor]


@dataclass
class TrainingJob:
    model: torch.nn.Module
    # lr, weight_decay, betas, warmup_steps, steps, min_lr_ratio, grad_clip, batch_size
    optim: Any
    n_samples: int
    batch: Callable[[np.ndarray], Batch]  # sample indices -> tensors
    # (model, batch, generator) -> (loss, extra log fields: e.g. the loss per token kind, or
    # "tokens", this process's count, which the log sums over processes and rates per second)
    loss: Callable[[torch.nn.Module, Batch, torch.Generator], tuple[torch.Tensor, dict]]
    save: Callable[[Path, torch.nn.Module, int], None]  # write the policy's checkpoint files
    # a checkpoint's weights, for resuming; raises if the run's config no longer matches it
    load: Callable[[Path], dict[str, torch.Tensor]]
    out: Path
    seed: int
    meta: dict[str, Any]  # written to run.json
    desc: str = "train"
    draw_weights: np.ndarray | None = None  # relative draw weight per sample (None: uniform)
    validate: Callable[[torch.nn.Module], dict[str, float]] | None = None
    ema_decay: float = 0.0
    no_decay: tuple[str, ...] = ()  # parameter names kept out of weight decay
    save_every: int = 200
    keep_every: int = 0
    val_every: int = 100
    eval_hook: Callable[[Path, int], dict] | None = None


def step_generator(seed: int, step: int) -> torch.Generator:
    """The torch generator of step ``step``: its noise and augmentation."""
    return torch.Generator().manual_seed(seed * 1_000_003 + step)


def spread_indices(n: int, limit: int) -> np.ndarray:
    """Up to ``limit`` indices spread evenly over ``range(n)``. Samples are stored file by
    file, so the first ``limit`` would measure one task's held-out loss, not the suite's."""
    return np.linspace(0, n - 1, min(n, limit)).round().astype(int)


def optimizer_and_schedule(model: torch.nn.Module, cfg, no_decay: tuple[str, ...] = ()):
    """AdamW (weight decay on matrices only, never on the ``no_decay`` parameters) with
    linear warm-up and cosine decay to ``lr * min_lr_ratio``; ``cfg`` has those fields."""
    named = list(model.named_parameters())
    decay = [p for n, p in named if p.ndim >= 2 and n not in no_decay]
    rest = [p for n, p in named if p.ndim < 2 or n in no_decay]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": cfg.weight_decay},
                             {"params": rest, "weight_decay": 0.0}],
                            lr=cfg.lr, betas=cfg.betas)
    sched = get_cosine_with_min_lr_schedule_with_warmup(
        opt, cfg.warmup_steps, cfg.steps, min_lr_rate=cfg.min_lr_ratio)
    return opt, sched


def read_log(out: str | Path) -> list[dict[str, Any]]:
    path = Path(out) / "log.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def train_seconds(out: str | Path) -> dict[int, float]:
    """Training wall time up to each step, summed from the log's train rows."""
    total, upto = 0.0, {}
    for row in read_log(out):
        if row["kind"] == "train":
            total += row["seconds"]
            upto[row["step"]] = total
    return upto


def _state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}


def _save_optimizer(path: Path, opt: torch.optim.Optimizer, sched, step: int,
                    torch_seed: int) -> None:
    state = opt.state_dict()
    tensors = {f"{i}.{k}": v.contiguous() for i, s in state["state"].items()
               for k, v in s.items() if torch.is_tensor(v)}
    save_file(tensors, str(path / OPTIM))
    (path / TRAINER).write_text(json.dumps({"step": step, "param_groups": state["param_groups"],
                                            "scheduler": sched.state_dict(),
                                            "torch_rng": [torch_seed]}))


def _load_optimizer(path: Path, opt: torch.optim.Optimizer, sched) -> int:
    trainer = json.loads((path / TRAINER).read_text())
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, v in load_file(str(path / OPTIM)).items():
        i, name = key.split(".", 1)
        state.setdefault(int(i), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": trainer["param_groups"]})
    sched.load_state_dict(trainer["scheduler"])
    torch.manual_seed(trainer["torch_rng"][0])
    return int(trainer["step"])


def atomic_write(dest: Path, write: Callable[[Path], None]) -> None:
    """Write into ``dest.tmp`` and swap it in, so a kill never leaves half a checkpoint."""
    tmp = dest.with_name(dest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    write(tmp)
    old = dest.with_name(dest.name + ".old")
    if dest.exists():
        dest.rename(old)
    tmp.rename(dest)
    shutil.rmtree(old, ignore_errors=True)


@contextmanager
def torch_threads(threads: int | None):
    """torch's CPU threads set to ``threads`` (None: unchanged) for the block: on a shared
    2-core box, 1 thread per job is far faster than 2 (docs/flowvla.md)."""
    before = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def fit(job: TrainingJob) -> Path:
    """Train ``job`` to ``job.optim.steps``; returns the final checkpoint (``<out>/last``)."""
    cfg, net = job.optim, job.model
    acc = Accelerator()
    opt, sched = optimizer_and_schedule(net, cfg, job.no_decay)
    out, last = Path(job.out), Path(job.out) / "last"
    ema = AveragedModel(net, multi_avg_fn=get_ema_multi_avg_fn(job.ema_decay),
                        use_buffers=True) if job.ema_decay else None
    start = 0
    if (last / TRAINER).is_file():
        saved = job.load(last)
        if ema is not None:
            ema.module.load_state_dict(saved)
            ema.n_averaged.fill_(1)
            net.load_state_dict(load_file(str(last / RAW)))
        else:
            net.load_state_dict(saved)
        start = _load_optimizer(last, opt, sched)
        logger.info("resumed %s at step %d", last, start)
    model, opt = acc.prepare(net, opt)
    model.train()
    unwrapped = acc.unwrap_model(model)
    averaged = unwrapped if ema is None else ema.module  # what checkpoints hold

    def save(dest: Path, step: int, resumable: bool) -> None:
        def write(tmp: Path) -> None:
            job.save(tmp, averaged, step)
            if resumable:
                if ema is not None:
                    save_file(_state(unwrapped), str(tmp / RAW))
                _save_optimizer(tmp, opt, sched, step, job.seed + step)
        atomic_write(dest, write)

    log_file = out / "log.jsonl"

    def log(row: dict[str, Any]) -> None:
        with open(log_file, "a") as f:
            f.write(json.dumps(row) + "\n")

    if acc.is_main_process:
        out.mkdir(parents=True, exist_ok=True)
        (out / "run.json").write_text(json.dumps(job.meta, indent=2))
        if start == 0:
            log_file.unlink(missing_ok=True)
        elif log_file.is_file():  # drop rows logged after the checkpoint we resume from
            rows = [r for r in read_log(out) if r["step"] <= start]
            log_file.write_text("".join(json.dumps(r) + "\n" for r in rows))
    world, rank = acc.num_processes, acc.process_index
    draw = None if job.draw_weights is None else job.draw_weights / job.draw_weights.sum()
    bar = tqdm(range(start, cfg.steps), initial=start, total=cfg.steps, desc=job.desc,
               disable=not acc.is_main_process)
    for step in bar:
        t0 = time.perf_counter()
        rng = np.random.default_rng([job.seed, step])
        n = cfg.batch_size * world
        idx = (rng.integers(0, job.n_samples, n) if draw is None
               else rng.choice(job.n_samples, n, p=draw))[rank::world]
        batch = {k: v.to(acc.device) for k, v in job.batch(idx).items()}
        loss, extra = job.loss(model, batch, step_generator(job.seed, step))
        opt.zero_grad(set_to_none=True)
        acc.backward(loss)
        grad_norm = float(acc.clip_grad_norm_(model.parameters(), cfg.grad_clip))
        opt.step()
        sched.step()
        if ema is not None:
            ema.update_parameters(unwrapped)
        dt = time.perf_counter() - t0
        done = step + 1
        row = {"kind": "train", "step": done, "loss": loss.item(), "lr": sched.get_last_lr()[0],
               "grad_norm": grad_norm, "seconds": dt, "samples_per_s": n / dt, **extra}
        if "tokens" in row:
            row["tokens"] *= world
            row["tokens_per_s"] = row["tokens"] / dt
        if acc.is_main_process:
            log(row)
            shown = {k[5:]: f"{v:.3f}" for k, v in row.items() if k.startswith("loss_")}
            bar.set_postfix(shown or {"loss": f"{row['loss']:.4f}"})
            if job.validate is not None and (done % job.val_every == 0 or done == cfg.steps):
                log({"kind": "val", "step": done, **job.validate(averaged)})
            # step_N (and its evaluation) before last: a kill between the two resumes from
            # an earlier last and writes step_N again, never skips it
            if job.keep_every and done % job.keep_every == 0:
                kept = out / f"step_{done:06d}"
                save(kept, done, resumable=False)
                if job.eval_hook is not None:
                    log({"kind": "eval", "step": done, **job.eval_hook(kept, done)})
            if done % job.save_every == 0 or done == cfg.steps:
                save(last, done, resumable=True)
        acc.wait_for_everyone()
    return last
