"""FlowVLA training, stage 1 (world model) and stage 2 (policy), with HF Accelerate.

Runs unchanged as ``python -m``/CLI on one CPU or under ``accelerate launch`` on many GPUs:
every process draws the same seeded batch indices per step and takes its own slice, so a
resumed run continues exactly. Each step appends one JSON line to ``<out>/log.jsonl``
(loss, loss per token kind, lr, tokens/s); ``<out>/last`` is the resumable checkpoint,
``<out>/step_<N>`` (N zero-padded to 6 digits) the ``--eval-every`` ones.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from accelerate import Accelerator
from accelerate.utils import set_seed
from safetensors.torch import load_file, save_file
from tqdm import tqdm
from transformers import get_cosine_with_min_lr_schedule_with_warmup

from flowvla_bench.data.layout import dataset_suites, demo_files, render_settings
from flowvla_bench.harness.agent import checkpoint_hash
from flowvla_bench.models.flowvla import dataset as D
from flowvla_bench.models.flowvla.config import STAGES, FlowVLAConfig
from flowvla_bench.models.flowvla.model import (
    CheckpointError,
    build_model,
    load_checkpoint,
    n_params,
    save_checkpoint,
    sequence_loss,
)
from flowvla_bench.models.flowvla.vocab import Vocabulary, fit_text_tokenizer
from flowvla_bench.provenance import provenance

logger = logging.getLogger(__name__)
BACKBONE = ("d_model", "n_layers", "n_heads", "d_ff", "max_positions", "rope_theta")
OPTIM, TRAINER = "optimizer.safetensors", "trainer.json"
# bf16: the training forward autocasts matmuls to bfloat16, which this CPU runs on its AMX
# units (see benchmarks/train_throughput.py); weights, optimiser, loss and validation stay
# fp32. torch.autocast rather than Accelerate's mixed_precision, which is fixed per process.
PRECISIONS = {"fp32": None, "bf16": torch.bfloat16}


@dataclass
class TrainArgs:
    stage: int
    data: Path | list[Path]  # HDF5 demos (with flow): files, or suite folders (several: joint)
    vq: Path  # VQTokenizer directory
    fast: Path  # FASTTokenizer directory (stage 1 needs its vocab size for the layout)
    out: Path
    config: str = "tiny"
    mode: str = "full"
    seed: int = 0
    data_fraction: float = 1.0
    init: Path | None = None  # stage 2: the stage-1 checkpoint (None: random init)
    steps: int | None = None  # None: the named config's
    batch_size: int | None = None
    save_every: int = 200
    eval_every: int = 0
    holdout_every: int = 0  # every n-th demo of each file is held out for validation loss
    val_every: int = 100  # validation loss every N steps (with holdout_every)
    wrist: bool = False
    proprio: bool = False
    threads: int | None = None  # torch CPU threads (None: torch's default)
    precision: str = "fp32"  # "bf16": autocast matmuls to bfloat16 (fp32 weights and loss)
    overrides: dict[str, Any] | None = None  # any other FlowVLAConfig field


def _config(args: TrainArgs) -> FlowVLAConfig:
    over = {k: v for k, v in (("steps", args.steps), ("batch_size", args.batch_size))
            if v is not None}
    return FlowVLAConfig.named(args.config, mode=args.mode, wrist=args.wrist,
                               proprio=args.proprio, **over, **(args.overrides or {}))


def _vocabulary(files: list[Path], vq, fast, proprio_bins: int) -> Vocabulary:
    import h5py

    instructions = []
    for f in files:
        with h5py.File(f, "r") as h:
            instructions.append(str(h["data"].attrs["language_instruction"]))
    return Vocabulary(fit_text_tokenizer(instructions), vq.codebook_size, fast.vocab_size,
                      proprio_bins)


def _init_model(args: TrainArgs, cfg: FlowVLAConfig, vocab: Vocabulary):
    if args.stage == 1 or args.init is None:
        return build_model(cfg, vocab.size, args.seed), {}
    model, ck_cfg, _, data = load_checkpoint(args.init, vocab)
    bad = [f"{k}: checkpoint {getattr(ck_cfg, k)}, config {getattr(cfg, k)}" for k in BACKBONE
           if getattr(ck_cfg, k) != getattr(cfg, k)]
    if bad:
        raise CheckpointError(f"{args.init}: backbone does not match --config "
                              f"{args.config}: {'; '.join(bad)}")
    if data["stage"] != 1:
        logger.warning("%s is a stage-%s checkpoint, not stage 1", args.init, data["stage"])
    return model, {"init": str(args.init), "init_hash": checkpoint_hash(Path(args.init)),
                   "init_mode": ck_cfg.mode}


def _save_optimizer(path: Path, opt: torch.optim.Optimizer, sched, step: int,
                    rng_state: list[int]) -> None:
    state = opt.state_dict()
    tensors = {f"{i}.{k}": v.contiguous() for i, s in state["state"].items()
               for k, v in s.items() if torch.is_tensor(v)}
    save_file(tensors, str(path / OPTIM))
    (path / TRAINER).write_text(json.dumps({"step": step, "param_groups": state["param_groups"],
                                            "scheduler": sched.state_dict(),
                                            "torch_rng": rng_state}))


def _load_optimizer(path: Path, opt: torch.optim.Optimizer, sched) -> int:
    trainer = json.loads((path / TRAINER).read_text())
    flat = load_file(str(path / OPTIM))
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, v in flat.items():
        i, name = key.split(".", 1)
        state.setdefault(int(i), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": trainer["param_groups"]})
    sched.load_state_dict(trainer["scheduler"])
    torch.manual_seed(trainer["torch_rng"][0])
    return int(trainer["step"])


def _checkpoint(dest: Path, write: Callable[[Path], None]) -> None:
    """Write into ``dest.tmp`` and swap it in, so a kill never leaves half a checkpoint."""
    tmp = dest.with_name(dest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    write(tmp)
    old = dest.with_name(dest.name + ".old")
    if dest.exists():
        dest.rename(old)
    tmp.rename(dest)
    shutil.rmtree(old, ignore_errors=True)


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


def train(args: TrainArgs, eval_hook: Callable[[Path, int], dict] | None = None) -> Path:
    """Train one stage; returns the final checkpoint directory (``<out>/last``)."""
    threads = torch.get_num_threads()
    try:
        return _train(args, eval_hook)
    finally:
        torch.set_num_threads(threads)


def _train(args: TrainArgs, eval_hook: Callable[[Path, int], dict] | None) -> Path:
    from flowvla_bench.models.fast import FASTTokenizer
    from flowvla_bench.models.vq import VQTokenizer

    if args.stage not in STAGES:
        raise ValueError(f"--stage must be one of {STAGES}, got {args.stage}")
    cfg = _config(args)
    if args.threads:  # on a shared 2-core box, 1 thread is far faster than 2 (see docs)
        torch.set_num_threads(args.threads)
    if args.precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {list(PRECISIONS)}, got {args.precision!r}")
    acc = Accelerator()
    set_seed(args.seed)
    vq, fast = VQTokenizer.load(args.vq), FASTTokenizer.load(args.fast)
    files = demo_files(args.data)
    tok_key = checkpoint_hash(Path(args.vq)) + checkpoint_hash(Path(args.fast))
    episodes, val_episodes = (
        D.load_episodes(files, vq, fast if args.stage == 2 else None, cfg.camera, cfg.wrist,
                        args.data_fraction, tok_key, args.holdout_every, split)
        for split in ("train", "val"))
    vocab = _vocabulary(files, vq, fast, cfg.proprio_bins)
    prange = D.proprio_stats(episodes)
    samples = D.build_samples(episodes, vocab, cfg, args.stage, prange)
    val_samples = (D.build_samples(val_episodes, vocab, cfg, args.stage, prange)
                   if val_episodes else [])
    longest = max(len(s) for s in samples)
    if longest > cfg.max_positions:
        raise ValueError(f"samples of {longest} tokens exceed max_positions "
                         f"{cfg.max_positions}; lower keyframes_per_sample/history")
    model, init_meta = _init_model(args, cfg, vocab)
    meta = {"stage": args.stage, "vq": str(Path(args.vq).resolve()),
            "vq_hash": checkpoint_hash(Path(args.vq)), "fast": str(Path(args.fast).resolve()),
            "fast_hash": checkpoint_hash(Path(args.fast)), "data": [str(f) for f in files],
            "data_hash": D.data_hash(files), "suites": dataset_suites(files),
            "render": render_settings(files),
            "data_fraction": args.data_fraction, "episodes": len(episodes),
            "samples": len(samples), "seed": args.seed,
            "val_episodes": len(val_episodes), "val_samples": len(val_samples),
            "config_name": args.config, "params": n_params(model), "precision": args.precision,
            "proprio_q01": prange[0].tolist(), "proprio_q99": prange[1].tolist(),
            "args": {k: str(v) for k, v in asdict(args).items()}, **provenance(), **init_meta}

    opt, sched = optimizer_and_schedule(model, cfg)
    out, last = Path(args.out), Path(args.out) / "last"
    start = 0
    if (last / TRAINER).is_file():
        resumed, _, _, _ = load_checkpoint(last, vocab)
        model.load_state_dict(resumed.state_dict())
        start = _load_optimizer(last, opt, sched)
        logger.info("resumed %s at step %d", last, start)
    model, opt = acc.prepare(model, opt)
    model.train()

    def save(dest: Path, step: int, with_optimizer: bool) -> None:
        def write(tmp: Path) -> None:
            save_checkpoint(tmp, acc.unwrap_model(model), cfg, vocab, args.stage, step, meta)
            if with_optimizer:
                _save_optimizer(tmp, opt, sched, step, [args.seed + step])
        _checkpoint(dest, write)

    log_file = out / "log.jsonl"
    if acc.is_main_process:
        out.mkdir(parents=True, exist_ok=True)
        (out / "run.json").write_text(json.dumps(meta, indent=2))
        if start == 0:
            log_file.unlink(missing_ok=True)
        elif log_file.is_file():  # drop rows logged after the checkpoint we resume from
            rows = [r for r in read_log(out) if r["step"] <= start]
            log_file.write_text("".join(json.dumps(r) + "\n" for r in rows))
    world, rank = acc.num_processes, acc.process_index
    bar = tqdm(range(start, cfg.steps), initial=start, total=cfg.steps,
               desc=f"stage {args.stage} {cfg.mode}", disable=not acc.is_main_process)
    for step in bar:
        t0 = time.perf_counter()
        rng = np.random.default_rng([args.seed, step])
        idx = rng.integers(0, len(samples), cfg.batch_size * world)[rank::world]
        batch = {k: v.to(acc.device) for k, v in
                 D.collate([samples[i] for i in idx], vocab.pad).items()}
        with torch.autocast(acc.device.type, dtype=PRECISIONS[args.precision],
                            enabled=args.precision != "fp32"):
            logits = model(input_ids=batch["ids"],
                           attention_mask=batch["attention_mask"]).logits.float()
        loss, per_kind = sequence_loss(logits, batch["ids"], batch["weights"], batch["kinds"])
        opt.zero_grad(set_to_none=True)
        acc.backward(loss)
        grad_norm = float(acc.clip_grad_norm_(model.parameters(), cfg.grad_clip))
        opt.step()
        sched.step()
        dt = time.perf_counter() - t0
        row = {"kind": "train", "step": step + 1, "loss": loss.item(), "lr": sched.get_last_lr()[0],
               "grad_norm": grad_norm, "tokens": int(batch["attention_mask"].sum()) * world,
               "seconds": dt, **{f"loss_{k}": s / n for k, (s, n) in per_kind.items()}}
        row["tokens_per_s"] = row["tokens"] / dt
        if acc.is_main_process:
            with open(log_file, "a") as f:
                f.write(json.dumps(row) + "\n")
            bar.set_postfix({k[5:]: f"{v:.3f}" for k, v in row.items()
                             if k.startswith("loss_")})
            done = step + 1
            if val_samples and (done % args.val_every == 0 or done == cfg.steps):
                with open(log_file, "a") as f:
                    f.write(json.dumps({"kind": "val", "step": done,
                                        **validation_loss(model, val_samples, cfg, vocab,
                                                          acc.device)}) + "\n")
            # step_N (and its evaluation) before last: a kill between the two resumes from
            # an earlier last and writes step_N again, never skips it
            if args.eval_every and done % args.eval_every == 0:
                ckpt = out / f"step_{done:06d}"
                save(ckpt, done, with_optimizer=False)
                if eval_hook is not None:
                    result = {"kind": "eval", "step": done, **eval_hook(ckpt, done)}
                    with open(log_file, "a") as f:
                        f.write(json.dumps(result) + "\n")
            if done % args.save_every == 0 or done == cfg.steps:
                save(last, done, with_optimizer=True)
        acc.wait_for_everyone()
    return last


@torch.no_grad()
def validation_loss(model, samples, cfg: FlowVLAConfig, vocab: Vocabulary,
                    device) -> dict[str, float]:
    """Mean loss per token kind over (up to 256 of) the held-out samples."""
    model.eval()
    totals: dict[str, list[float]] = {}
    weighted, count = 0.0, 0
    for i in range(0, min(len(samples), 256), cfg.batch_size):
        batch = {k: v.to(device) for k, v in
                 D.collate(samples[i:i + cfg.batch_size], vocab.pad).items()}
        logits = model(input_ids=batch["ids"], attention_mask=batch["attention_mask"]).logits
        loss, per_kind = sequence_loss(logits, batch["ids"], batch["weights"], batch["kinds"])
        n = int((batch["weights"][:, 1:] > 0).sum())
        weighted, count = weighted + float(loss) * n, count + n
        for k, (s, c) in per_kind.items():
            t = totals.setdefault(k, [0.0, 0])
            t[0], t[1] = t[0] + s, t[1] + c
    model.train()
    return {"loss": weighted / max(count, 1),
            **{f"loss_{k}": s / c for k, (s, c) in totals.items()}}


def read_log(out: str | Path) -> list[dict[str, Any]]:
    path = Path(out) / "log.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


