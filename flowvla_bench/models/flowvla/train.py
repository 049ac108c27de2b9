"""FlowVLA training, stage 1 (world model) and stage 2 (policy): the tokenised sequences and
the model as a ``TrainingJob`` for the shared loop (``models/trainer.py``: HF Accelerate on
one CPU or many GPUs, exact resume from ``<out>/last``). Each step's ``log.jsonl`` line adds
the loss per token kind and tokens/s; ``<out>/step_<N>`` (N zero-padded to 6 digits) are the
``--eval-every`` checkpoints, each handed to the evaluation hook.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
from accelerate.utils import set_seed

from flowvla_bench.data.layout import dataset_suites, demo_files, render_settings
from flowvla_bench.models.flowvla import dataset as D
from flowvla_bench.models.flowvla.config import MODES, SIZES, STAGES, FlowVLAConfig
from flowvla_bench.models.flowvla.model import (
    CheckpointError,
    build_model,
    load_checkpoint,
    n_params,
    save_checkpoint,
    sequence_loss,
)
from flowvla_bench.models.flowvla.vocab import Vocabulary, fit_text_tokenizer
from flowvla_bench.models.trainer import TrainingJob, fit, spread_indices, torch_threads
from flowvla_bench.provenance import checkpoint_hash, provenance

logger = logging.getLogger(__name__)
BACKBONE = ("d_model", "n_layers", "n_heads", "d_ff", "max_positions", "rope_theta")
# bf16: the training forward autocasts matmuls to bfloat16, which CPUs with AMX run on their
# matrix units (see benchmarks/train_throughput.py); weights, optimiser, loss and validation stay
# fp32. torch.autocast rather than Accelerate's mixed_precision, which is fixed per process.
PRECISIONS = {"fp32": None, "bf16": torch.bfloat16}


def cpu_runs_bf16_natively(cpuinfo: Path = Path("/proc/cpuinfo")) -> bool:
    """AMX or AVX512-BF16. Without them torch emulates bf16 matmuls: mini stage 1 took
    19.5 s a step against 1.1 s in fp32 on an AVX2-only EPYC (docs/flowvla.md)."""
    try:
        flags = cpuinfo.read_text()
    except OSError:
        return True  # not Linux: cannot tell, so do not warn
    return "amx_bf16" in flags or "avx512_bf16" in flags


@dataclass
class TrainArgs:
    """One training stage (``flowvla-bench train``, which places the files it reads and
    writes by --suite)."""

    stage: Literal[1, 2]  # 1: the world model, 2: the policy
    # HDF5 demos (with flow): files, or suite folders (several: joint)
    data: Path | list[Path] = field(metadata={"cmd": False})
    vq: Path = field(metadata={"cmd": False})  # VQTokenizer directory
    # FASTTokenizer directory (stage 1 needs its vocab size for the layout)
    fast: Path = field(metadata={"cmd": False})
    out: Path = field(metadata={"cmd": False})
    # a named size (models/flowvla/config.py)
    config: str = field(default="mini", metadata={"choices": tuple(SIZES)})
    # stage-1 sequence: full (Visual CoT), no_cot, no_flow_loss, grouped
    mode: str = field(default="full", metadata={"choices": MODES})
    seed: int = 0
    data_fraction: float = 1.0  # the first ceil(F * n) demos of every task
    # stage 2: the stage-1 checkpoint (None: random init)
    init: Path | None = field(default=None, metadata={"cmd": False})
    steps: int | None = None  # default: the config's
    batch_size: int | None = None  # default: the config's
    save_every: int = 200
    eval_every: int = 0  # save step_N checkpoints every N steps (stage 2: and evaluate them)
    holdout_every: int = 0  # hold out every n-th demo of each task for a validation loss (0: none)
    val_every: int = 100  # validation loss every N steps
    wrist: bool = False  # add the eye-in-hand view
    proprio: bool = False  # add binned proprio tokens
    threads: int | None = None  # torch CPU threads (on a busy 2-core box 1 is much faster than 2)
    # bf16: autocast matmuls to bfloat16 (weights, optimiser and loss stay fp32)
    precision: str = field(default="fp32", metadata={"choices": tuple(PRECISIONS)})
    # any other FlowVLAConfig field
    overrides: dict[str, Any] | None = field(default=None, metadata={"cmd": False})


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


def train(args: TrainArgs, eval_hook: Callable[[Path, int], dict] | None = None) -> Path:
    """Train one stage; returns the final checkpoint directory (``<out>/last``)."""
    with torch_threads(args.threads):
        return _train(args, eval_hook)


def _train(args: TrainArgs, eval_hook: Callable[[Path, int], dict] | None) -> Path:
    from flowvla_bench.models.fast import FASTTokenizer
    from flowvla_bench.models.vq import VQTokenizer

    if args.stage not in STAGES:
        raise ValueError(f"--stage must be one of {STAGES}, got {args.stage}")
    cfg = _config(args)
    if args.precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {list(PRECISIONS)}, got {args.precision!r}")
    if args.precision == "bf16" and not torch.cuda.is_available() and not cpu_runs_bf16_natively():
        logger.warning("--precision bf16 on a CPU without AMX or AVX512-BF16: torch emulates "
                       "bf16 matmuls, which is many times slower than fp32 here")
    set_seed(args.seed)
    vq, fast = VQTokenizer.load(args.vq), FASTTokenizer.load(args.fast)
    files = demo_files(args.data)
    tok_key = checkpoint_hash(Path(args.vq)) + checkpoint_hash(Path(args.fast))
    episodes, val_episodes = (
        D.load_episodes(files, vq, fast if args.stage == 2 else None, cfg.camera, cfg.wrist,
                        args.data_fraction, tok_key, args.holdout_every, split,
                        cfg.phases if args.stage == 2 else 1)
        for split in ("train", "val"))
    vocab = _vocabulary(files, vq, fast, cfg.proprio_bins)
    prange = D.proprio_stats(episodes, cfg.proprio_rep)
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

    def loss(net, batch, _generator):
        with torch.autocast(batch["ids"].device.type, dtype=PRECISIONS[args.precision],
                            enabled=args.precision != "fp32"):
            logits = net(input_ids=batch["ids"],
                         attention_mask=batch["attention_mask"]).logits.float()
        value, per_kind = sequence_loss(logits, batch["ids"], batch["weights"], batch["kinds"])
        return value, {"tokens": int(batch["attention_mask"].sum()),
                       **{f"loss_{k}": s / n for k, (s, n) in per_kind.items()}}

    return fit(TrainingJob(
        model=model, optim=cfg, n_samples=len(samples),
        batch=lambda idx: D.collate([samples[i] for i in idx], vocab.pad), loss=loss,
        save=lambda dest, net, step: save_checkpoint(dest, net, cfg, vocab, args.stage, step,
                                                     meta),
        load=lambda last: load_checkpoint(last, vocab)[0].state_dict(),
        out=Path(args.out), seed=args.seed, meta=meta, desc=f"stage {args.stage} {cfg.mode}",
        validate=None if not val_samples else (
            lambda net: validation_loss(net, val_samples, cfg, vocab,
                                        next(net.parameters()).device)),
        save_every=args.save_every, keep_every=args.eval_every, val_every=args.val_every,
        eval_hook=eval_hook))


@torch.no_grad()
def validation_loss(model, samples, cfg: FlowVLAConfig, vocab: Vocabulary,
                    device) -> dict[str, float]:
    """Mean loss per token kind over (up to 256 of) the held-out samples, spread over all
    of them (``spread_indices``)."""
    model.eval()
    totals: dict[str, list[float]] = {}
    weighted, count = 0.0, 0
    chosen = [samples[i] for i in spread_indices(len(samples), 256)]
    for i in range(0, len(chosen), cfg.batch_size):
        batch = {k: v.to(device) for k, v in
                 D.collate(chosen[i:i + cfg.batch_size], vocab.pad).items()}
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
