"""Training of the BC and Diffusion Policy baselines, by FlowVLA's rules.

As ``models/flowvla/train.py``: HF Accelerate (one CPU or many GPUs unchanged), AdamW
with linear warmup and cosine decay, gradient clipping, ``threads``; step ``s`` draws its
batch indices from ``default_rng([seed, s])`` and its noise and augmentation from a torch
generator seeded by ``(seed, s)``, so a killed run resumed from ``<out>/last`` continues
exactly. Each step appends one JSON line to ``<out>/log.jsonl``; ``<out>/last`` is the
resumable checkpoint (written atomically), ``<out>/step_<N>`` one every ``keep_every`` steps
when asked (for learning curves), and ``<out>/run.json`` the run's metadata.

With ``ema_decay`` > 0 a checkpoint's ``model.safetensors`` holds the exponential moving
average of the weights (``torch.optim.swa_utils.AveragedModel``), what the policy runs;
the raw training weights go beside it in ``raw.safetensors`` for resuming. Batches draw
samples by their ``weights`` (more often near gripper changes). ``epochs`` > 0 sets the
step count to that many passes over the training samples.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from accelerate import Accelerator
from accelerate.utils import set_seed
from safetensors.torch import load_file, save_file
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from tqdm import tqdm

from flowvla_bench.data.layout import dataset_suites, demo_files, render_settings
from flowvla_bench.models.baselines import dataset as D
from flowvla_bench.models.baselines.checkpoint import (
    CheckpointError,
    load_checkpoint,
    parameter_count,
    save_checkpoint,
)
from flowvla_bench.models.baselines.config import BaselineConfig
from flowvla_bench.models.baselines.networks import BaselineNet, build_network
from flowvla_bench.models.flowvla.train import (
    TRAINER,
    _checkpoint,
    _load_optimizer,
    _save_optimizer,
    optimizer_and_schedule,
    read_log,
)
from flowvla_bench.provenance import provenance

logger = logging.getLogger(__name__)
__all__ = ["BaselineTrainArgs", "train", "read_log", "evaluation_loss", "initial_network",
           "training_samples"]
# config fields a resumed run must share with its checkpoint (the rest may not change either,
# but these decide the network and its data)
RAW = "raw.safetensors"  # the raw weights beside an EMA checkpoint's averaged ones
ARCHITECTURE = ("kind", "image_size", "wrist", "proprio", "proprio_rep", "width", "norm",
                "pool", "keypoints",
                "language", "pad_chunks",
                "conditioning", "chunk", "hidden", "down_dims", "step_embed_dim",
                "kernel_size", "n_groups", "train_timesteps")


@dataclass
class BaselineTrainArgs:
    agent: str  # "bc" or "diffusion"
    data: Path | list[Path]  # HDF5 demos: files, or suite folders (several: joint)
    out: Path
    config: str = "mini"
    seed: int = 0
    data_fraction: float = 1.0
    steps: int | None = None
    batch_size: int | None = None
    save_every: int = 200
    holdout_every: int = 0
    val_every: int = 100
    keep_every: int = 0  # > 0: also keep <out>/step_<N> every N steps (learning curves)
    threads: int | None = None
    overrides: dict[str, Any] | None = None  # any other BaselineConfig field


def make_config(args: BaselineTrainArgs) -> BaselineConfig:
    over = {k: v for k, v in (("steps", args.steps), ("batch_size", args.batch_size))
            if v is not None}
    return BaselineConfig.named(args.agent, args.config, **over, **(args.overrides or {}))


def _generator(seed: int, step: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed * 1_000_003 + step)


@torch.no_grad()
def evaluation_loss(net: BaselineNet, samples: D.Samples, norms: tuple[D.Normaliser, ...],
                    seed: int = 0, batch_size: int = 64, limit: int = 256) -> float:
    """Mean loss over (up to ``limit`` of) ``samples`` with fixed noise and no augmentation:
    comparable across steps (the held-out loss, and the tests' before/after)."""
    was_training = net.training
    net.eval()
    device = next(net.parameters()).device
    total, count = 0.0, 0
    n = min(len(samples), limit)
    for i, start in enumerate(range(0, n, batch_size)):
        idx = np.arange(start, min(start + batch_size, n))
        batch = {k: v.to(device) for k, v in samples.batch(idx, *norms).items()}
        total += float(net(batch, _generator(seed, i))) * len(idx)
        count += len(idx)
    net.train(was_training)
    return total / max(count, 1)


def training_samples(cfg: BaselineConfig, files: list[Path], **selection: Any) -> D.Samples:
    """The samples ``cfg`` trains on (``selection``: data_fraction, holdout_every, split)."""
    return D.load_samples(files, cfg.image_size, cfg.chunk,
                          require=1 if cfg.pad_chunks else cfg.execute, wrist=cfg.wrist,
                          proprio_rep=cfg.proprio_rep, gripper_boost=cfg.gripper_boost,
                          gripper_window=cfg.gripper_window, **selection)


def initial_network(cfg: BaselineConfig, instructions: list[str], seed: int) -> BaselineNet:
    """The network before step 1: random init, and the frozen MiniLM table filled in."""
    net = build_network(cfg, len(instructions), seed)
    if cfg.language.startswith("minilm"):
        from flowvla_bench.models.baselines.language import centre, embed

        table = embed(instructions)
        if cfg.language == "minilm-centred":
            mean = table.mean(0)
            net.language_mean.copy_(torch.from_numpy(mean))
            table = centre(table, mean)
        net.instruction_table.copy_(torch.from_numpy(table))
    return net


def train(args: BaselineTrainArgs) -> Path:
    """Train one baseline; returns the final checkpoint directory (``<out>/last``)."""
    threads = torch.get_num_threads()
    try:
        return _train(args)
    finally:
        torch.set_num_threads(threads)


def _check_resume(last: Path, cfg: BaselineConfig, meta: dict[str, Any]) -> None:
    _, data, ck_meta = load_checkpoint(last)
    ck = BaselineConfig.from_dict(data["baseline"])
    bad = [f"{k}: checkpoint {getattr(ck, k)}, now {getattr(cfg, k)}" for k in ARCHITECTURE
           if getattr(ck, k) != getattr(cfg, k)]
    if ck_meta.get("data_hash") != meta["data_hash"]:
        bad.append(f"data_hash: checkpoint {ck_meta.get('data_hash')}, now {meta['data_hash']}")
    if bad:
        raise CheckpointError(f"{last}: cannot resume, the run's config differs ("
                              + "; ".join(bad) + "); use a new --out or delete it")


def _train(args: BaselineTrainArgs) -> Path:
    cfg = make_config(args)
    if args.threads:  # on a shared 2-core box 1 thread is far faster than 2 (docs/flowvla.md)
        torch.set_num_threads(args.threads)
    acc = Accelerator()
    set_seed(args.seed)
    files = demo_files(args.data)
    load = dict(data_fraction=args.data_fraction, holdout_every=args.holdout_every)
    samples = training_samples(cfg, files, split="train", **load)
    val = training_samples(cfg, files, split="val", **load) if args.holdout_every else None
    if cfg.epochs:
        cfg = replace(cfg, steps=math.ceil(cfg.epochs * len(samples) / cfg.batch_size))
    draw = samples.weights / samples.weights.sum()
    norms = (D.Normaliser.fit(samples.actions), D.Normaliser.fit(samples.proprio))
    net = initial_network(cfg, samples.instructions, args.seed)
    meta = {"kind": cfg.kind, "instructions": samples.instructions,
            "action_stats": norms[0].to_dict(), "proprio_stats": norms[1].to_dict(),
            "data": [str(f) for f in files], "data_hash": D.data_hash(files),
            "suites": dataset_suites(files), "render": render_settings(files),
            "data_fraction": args.data_fraction,
            "episodes": samples.episodes,
            "samples": len(samples), "val_samples": len(val) if val else 0,
            "seed": args.seed, "config_name": args.config, "params": parameter_count(net),
            "args": {k: str(v) for k, v in asdict(args).items()}, **provenance()}

    opt, sched = optimizer_and_schedule(net, cfg, no_decay=("instruction_table",))
    out, last = Path(args.out), Path(args.out) / "last"
    start = 0
    ema = AveragedModel(net, multi_avg_fn=get_ema_multi_avg_fn(cfg.ema_decay),
                        use_buffers=True) if cfg.ema_decay else None
    if (last / TRAINER).is_file():
        _check_resume(last, cfg, meta)
        resumed, _, _ = load_checkpoint(last)
        if ema is not None:
            ema.module.load_state_dict(resumed.state_dict())
            ema.n_averaged.fill_(1)
            net.load_state_dict(load_file(str(last / RAW)))
        else:
            net.load_state_dict(resumed.state_dict())
        start = _load_optimizer(last, opt, sched)
        logger.info("resumed %s at step %d", last, start)
    model, opt = acc.prepare(net, opt)
    model.train()

    def save(dest: Path, step: int) -> None:
        def write(tmp: Path) -> None:
            raw = acc.unwrap_model(model)
            save_checkpoint(tmp, raw if ema is None else ema.module, step, meta)
            if ema is not None:
                save_file({k: v.detach().cpu().contiguous() for k, v in
                           raw.state_dict().items()}, str(tmp / RAW))
            _save_optimizer(tmp, opt, sched, step, [args.seed + step])
        _checkpoint(dest, write)

    log_file = out / "log.jsonl"
    if acc.is_main_process:
        out.mkdir(parents=True, exist_ok=True)
        (out / "run.json").write_text(json.dumps({**meta, "config": cfg.to_dict()}, indent=2))
        if start == 0:
            log_file.unlink(missing_ok=True)
        elif log_file.is_file():  # drop rows logged after the checkpoint we resume from
            rows = [r for r in read_log(out) if r["step"] <= start]
            log_file.write_text("".join(json.dumps(r) + "\n" for r in rows))
    world, rank = acc.num_processes, acc.process_index
    unwrapped = acc.unwrap_model(model)
    bar = tqdm(range(start, cfg.steps), initial=start, total=cfg.steps,
               desc=f"train {cfg.kind}", disable=not acc.is_main_process)
    for step in bar:
        t0 = time.perf_counter()
        rng = np.random.default_rng([args.seed, step])
        idx = rng.choice(len(samples), cfg.batch_size * world, p=draw)[rank::world]
        batch = {k: v.to(acc.device) for k, v in samples.batch(idx, *norms).items()}
        loss = model(batch, _generator(args.seed, step))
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
               "grad_norm": grad_norm, "seconds": dt,
               "samples_per_s": len(idx) * world / dt}
        if acc.is_main_process:
            with open(log_file, "a") as f:
                f.write(json.dumps(row) + "\n")
            bar.set_postfix(loss=f"{row['loss']:.4f}")
            if done % args.save_every == 0 or done == cfg.steps:
                save(last, done)
            if args.keep_every and done % args.keep_every == 0:
                save(out / f"step_{done}", done)
            if val is not None and (done % args.val_every == 0 or done == cfg.steps):
                with open(log_file, "a") as f:
                    f.write(json.dumps({"kind": "val", "step": done, "loss": evaluation_loss(
                        unwrapped if ema is None else ema.module, val, norms,
                        seed=args.seed)}) + "\n")
        acc.wait_for_everyone()
    return last
