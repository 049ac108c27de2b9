"""Training of the BC and Diffusion Policy baselines: their data, network and checkpoint
as a ``TrainingJob`` for the shared loop (``models/trainer.py``: Accelerate, AdamW with
cosine decay, EMA weights, ``log.jsonl``, exact resume from ``<out>/last``, ``step_<N>``
every ``keep_every`` steps for learning curves).

With ``ema_decay`` > 0 a checkpoint's ``model.safetensors`` holds the exponential moving
average of the weights, what the policy runs. Batches draw samples by their ``weights``
(more often near gripper changes); the step's noise and augmentation come from its
``step_generator``. ``epochs`` > 0 sets the step count to that many passes over the
training samples.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from accelerate.utils import set_seed

from flowvla_bench.data.layout import dataset_suites, demo_files, render_settings
from flowvla_bench.models.baselines import dataset as D
from flowvla_bench.models.baselines.checkpoint import (
    CheckpointError,
    load_checkpoint,
    parameter_count,
    save_checkpoint,
)
from flowvla_bench.models.baselines.config import KINDS, SIZES, BaselineConfig
from flowvla_bench.models.baselines.networks import BaselineNet, build_network
from flowvla_bench.models.trainer import (
    TrainingJob,
    fit,
    spread_indices,
    step_generator,
    torch_threads,
)
from flowvla_bench.provenance import provenance

logger = logging.getLogger(__name__)
__all__ = ["BaselineTrainArgs", "train", "evaluation_loss", "initial_network",
           "training_samples"]
# config fields a resumed run must share with its checkpoint (the rest may not change either,
# but these decide the network and its data)
ARCHITECTURE = ("kind", "image_size", "wrist", "proprio", "proprio_rep", "width", "norm",
                "pool", "keypoints", "normalise",
                "language", "pad_chunks",
                "conditioning", "chunk", "hidden", "down_dims", "step_embed_dim",
                "kernel_size", "n_groups", "train_timesteps")


@dataclass
class BaselineTrainArgs:
    """One baseline training run (``flowvla-bench train-baseline``, which places the files it
    reads and writes by --suite)."""

    agent: str = field(metadata={"choices": KINDS})
    # HDF5 demos: files, or suite folders (several: joint)
    data: Path | list[Path] = field(metadata={"cmd": False})
    out: Path = field(metadata={"cmd": False})
    # a named size (models/baselines/config.py)
    config: str = field(default="mini", metadata={"choices": tuple(SIZES["bc"])})
    seed: int = 0
    data_fraction: float = 1.0  # the first ceil(F * n) demos of every task
    steps: int | None = None  # default: the config's
    batch_size: int | None = None  # default: the config's
    save_every: int = 200
    holdout_every: int = 0  # hold out every n-th demo of each task for a validation loss (0: none)
    val_every: int = 100  # validation loss every N steps
    keep_every: int = 0  # also keep the checkpoint of every N-th step as <out>/step_<N>
    threads: int | None = None  # torch CPU threads (on a busy 2-core box 1 is much faster than 2)
    # any other BaselineConfig field
    overrides: dict[str, Any] | None = field(default=None, metadata={"cmd": False})


def make_config(args: BaselineTrainArgs) -> BaselineConfig:
    over = {k: v for k, v in (("steps", args.steps), ("batch_size", args.batch_size))
            if v is not None}
    return BaselineConfig.named(args.agent, args.config, **over, **(args.overrides or {}))


@torch.no_grad()
def evaluation_loss(net: BaselineNet, samples: D.Samples, norms: tuple[D.Normaliser, ...],
                    seed: int = 0, batch_size: int = 64, limit: int = 256) -> float:
    """Mean loss over (up to ``limit`` of) ``samples``, spread over all of them, with fixed
    noise and no augmentation: comparable across steps (the held-out loss, and the tests'
    before/after)."""
    was_training = net.training
    net.eval()
    device = next(net.parameters()).device
    total, count = 0.0, 0
    chosen = spread_indices(len(samples), limit)
    for i, start in enumerate(range(0, len(chosen), batch_size)):
        idx = chosen[start:start + batch_size]
        batch = {k: v.to(device) for k, v in samples.batch(idx, *norms).items()}
        total += float(net(batch, step_generator(seed, i))) * len(idx)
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


def train(args: BaselineTrainArgs) -> Path:
    """Train one baseline; returns the final checkpoint directory (``<out>/last``)."""
    with torch_threads(args.threads):
        return _train(args)


def _train(args: BaselineTrainArgs) -> Path:
    cfg = make_config(args)
    set_seed(args.seed)
    files = demo_files(args.data)
    load = dict(data_fraction=args.data_fraction, holdout_every=args.holdout_every)
    samples = training_samples(cfg, files, split="train", **load)
    val = training_samples(cfg, files, split="val", **load) if args.holdout_every else None
    if cfg.epochs:
        cfg = replace(cfg, steps=math.ceil(cfg.epochs * len(samples) / cfg.batch_size))
    norms = (D.Normaliser.fit(samples.actions, cfg.normalise),
             D.Normaliser.fit(samples.proprio, cfg.normalise))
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

    def resume(last: Path) -> dict[str, torch.Tensor]:
        _check_resume(last, cfg, meta)
        return load_checkpoint(last)[0].state_dict()

    return fit(TrainingJob(
        model=net, optim=cfg, n_samples=len(samples), draw_weights=samples.weights,
        batch=lambda idx: samples.batch(idx, *norms),
        loss=lambda model, batch, gen: (model(batch, gen), {}),
        save=lambda dest, module, step: save_checkpoint(dest, module, step, meta),
        load=resume, out=Path(args.out), seed=args.seed,
        meta={**meta, "config": cfg.to_dict()}, desc=f"train {cfg.kind}",
        validate=None if val is None else (
            lambda module: {"loss": evaluation_loss(module, val, norms, seed=args.seed)}),
        ema_decay=cfg.ema_decay, no_decay=("instruction_table",), save_every=args.save_every,
        keep_every=args.keep_every, val_every=args.val_every))
