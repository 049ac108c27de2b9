"""Training and evaluating the shared VQ tokenizer on LIBERO-layout datasets.

Data: every stored keyframe image (``obs/agentview_rgb``, ``obs/eye_in_hand_rgb``) and every
VideoJAM flow map (``flow_rgb/<camera>``), resized to the config's ``image_size``. Demos are
split by index: every ``holdout_every``-th demo of each file is held out for evaluation.
Each training batch is a fixed mixture of frames and flow maps (``flow_fraction``).

Determinism: the batch of step ``s`` is drawn from ``default_rng([seed, s])`` and the torch
RNG state is checkpointed, so a run resumed from its last checkpoint takes the same steps
as one that never stopped.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from safetensors.torch import load_file, save_file
from tqdm import tqdm

from flowvla_bench.data.flowmap import (
    FlowMapConfig,
    endpoint_error,
    flow_to_rgb,
    resize_flow,
    rgb_to_flow,
)
from flowvla_bench.data.layout import (
    IMAGE_OBS,
    demo_names,
    open_dataset,
    read,
)
from flowvla_bench.models.vq import (
    VQConfig,
    VQTokenizer,
    codebook_usage,
    psnr,
    reconstruction_loss,
    resize_images,
)

log = logging.getLogger(__name__)

STATE_FILE = "train_state.safetensors"
STATE_JSON = "train_state.json"


@dataclass
class ImageData:
    """Frames and flow maps at one size, plus the exact flow for the EPE round trip."""

    frames: np.ndarray  # (N, S, S, 3) uint8
    flow_maps: np.ndarray  # (M, S, S, 3) uint8
    flows: np.ndarray | None = None  # (M, H, W, 2) float32, native size (eval only)
    flow_masks: np.ndarray | None = None  # (M, H, W) bool
    flowmap: FlowMapConfig = FlowMapConfig()


def load_images(files: list[Path], size: int, split: str, holdout_every: int = 5,
                with_flow: bool = False) -> ImageData:
    """All images of the ``split`` ("train" or "eval") demos, resized to ``size``."""
    if split not in ("train", "eval"):
        raise ValueError(f"split must be 'train' or 'eval', got {split!r}")
    frames, maps, flows, masks = [], [], [], []
    flowmap = None
    for path in tqdm(files, desc=f"load {split}", leave=False):
        with open_dataset(path) as f:
            for i, name in enumerate(demo_names(f)):
                if (i % holdout_every == holdout_every - 1) != (split == "eval"):
                    continue
                base = f"data/{name}"
                for key in IMAGE_OBS:
                    frames.append(resize_images(read(f, f"{base}/obs/{key}"), size))
                if f"{base}/flow_rgb" not in f:
                    raise ValueError(f"{path}: '{base}/flow_rgb' is missing; add flow maps "
                                     f"first: flowvla-bench flow {path.parent}")
                if flowmap is None:
                    flowmap = FlowMapConfig(**json.loads(f[f"{base}/flow"].attrs["flowmap"]))
                for cam in IMAGE_OBS.values():
                    maps.append(resize_images(read(f, f"{base}/flow_rgb/{cam}"), size))
                    if with_flow:
                        flows.append(read(f, f"{base}/flow/{cam}").astype(np.float32))
                        masks.append(read(f, f"{base}/flow_mask/{cam}").astype(bool))
    if not frames:
        raise ValueError(f"no {split} demos in {len(files)} files (holdout_every="
                         f"{holdout_every}: {split} needs more demos per file)")
    return ImageData(np.concatenate(frames), np.concatenate(maps),
                     np.concatenate(flows) if with_flow else None,
                     np.concatenate(masks) if with_flow else None,
                     flowmap or FlowMapConfig())


@dataclass
class TrainConfig:
    """The VQ tokenizer's training schedule (``flowvla-bench train-vq``)."""

    steps: int = 600
    batch_size: int = 16
    lr: float = 1e-3
    warmup: int = 30
    weight_decay: float = 0.0
    flow_fraction: float = 0.5  # share of each batch that is flow maps
    eval_every: int = 100
    seed: int = 0
    holdout_every: int = 5  # every n-th demo of each file is held out


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warmup, then cosine decay to 10% of the peak."""
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    t = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(1.0, t))))


def sample_batch(data: ImageData, step: int, cfg: TrainConfig) -> np.ndarray:
    rng = np.random.default_rng([cfg.seed, step])
    n_flow = int(round(cfg.batch_size * cfg.flow_fraction))
    f = data.frames[rng.integers(0, len(data.frames), cfg.batch_size - n_flow)]
    m = data.flow_maps[rng.integers(0, len(data.flow_maps), n_flow)]
    return np.concatenate([f, m])


def _save_state(out: Path, model: VQTokenizer, opt: torch.optim.Optimizer, step: int,
                cfg: TrainConfig, history: list[dict], wall: float) -> None:
    """Weights (the tokenizer checkpoint) plus optimizer and RNG state to resume from."""
    meta = {"train": asdict(cfg), "step": step, "wall_time_s": wall, "history": history}
    model.save(out, extra=meta)
    sd = opt.state_dict()
    tensors = {f"state.{i}.{k}": v.detach().clone().contiguous()
               for i, s in sd["state"].items() for k, v in s.items()}
    tensors["torch_rng"] = torch.get_rng_state()
    save_file(tensors, str(out / STATE_FILE))
    (out / STATE_JSON).write_text(json.dumps({**meta, "param_groups": sd["param_groups"]}))


def _load_state(out: Path, model: VQTokenizer, opt: torch.optim.Optimizer
                ) -> tuple[int, list[dict], float]:
    meta = json.loads((out / STATE_JSON).read_text())
    resumed = VQTokenizer.load(out)
    if asdict(resumed.config) != asdict(model.config):
        raise ValueError(f"{out}: checkpoint config {resumed.config} differs from the requested "
                         f"{model.config}; use another --out or --fresh")
    model.load_state_dict(resumed.state_dict())
    tensors = load_file(str(out / STATE_FILE))
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, v in tensors.items():
        if key.startswith("state."):
            _, i, k = key.split(".", 2)
            state.setdefault(int(i), {})[k] = v
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    torch.set_rng_state(tensors["torch_rng"])
    return int(meta["step"]), list(meta["history"]), float(meta.get("wall_time_s", 0.0))


@torch.no_grad()
def quick_eval(model: VQTokenizer, data: ImageData, limit: int = 128) -> dict[str, float]:
    """PSNR and codebook usage on (up to ``limit`` of) the held-out frames and flow maps."""
    out: dict[str, float] = {}
    for kind, images in (("frames", data.frames), ("flow_maps", data.flow_maps)):
        idx = np.linspace(0, len(images) - 1, min(limit, len(images))).astype(int)
        codes = torch.cat([model.encode(images[idx[i:i + 64]]) for i in range(0, len(idx), 64)])
        recon = np.concatenate([model.decode(codes[i:i + 64]) for i in range(0, len(codes), 64)])
        out[f"psnr_{kind}"] = psnr(recon, images[idx])
        usage = codebook_usage(codes.numpy(), model.codebook_size)
        out[f"perplexity_{kind}"] = usage["perplexity"]
        out[f"used_codes_{kind}"] = usage["used_codes"]
    return out


def train_vq(config: VQConfig, train: ImageData, held_out: ImageData, out: str | Path,
             cfg: TrainConfig, fresh: bool = False, progress: bool = True,
             stop_at: int | None = None) -> dict:
    """Train (or resume) a tokenizer into ``out``; returns the last eval and timing.

    ``stop_at`` ends this run early at that step (with a checkpoint) without changing the
    learning-rate schedule, which always spans ``cfg.steps``; run again to resume.
    """
    out = Path(out)
    torch.manual_seed(cfg.seed)
    model = VQTokenizer(config)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay,
                            betas=(0.5, 0.9))  # the VQ-GAN betas
    step, history, wall = 0, [], 0.0
    if (out / STATE_JSON).is_file() and not fresh:
        step, history, wall = _load_state(out, model, opt)
        log.info("resumed %s at step %d", out, step)
    model.train()
    bar = tqdm(total=cfg.steps, initial=step, desc=f"train-vq {config.name}", disable=not progress)
    last_loss, losses = float("nan"), []
    end = cfg.steps if stop_at is None else min(stop_at, cfg.steps)
    while step < end:
        t0 = time.perf_counter()
        for group in opt.param_groups:
            group["lr"] = lr_at(step, cfg)
        x = model.to_tensor(sample_batch(train, step, cfg))
        recon, _, commit = model(x)
        rec = reconstruction_loss(recon, x)
        loss = rec + commit
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        wall += time.perf_counter() - t0
        last_loss = loss.item()
        losses.append(last_loss)
        bar.update(1)
        bar.set_postfix(loss=f"{last_loss:.4f}", rec=f"{rec.item():.4f}")
        if step % cfg.eval_every == 0 or step == end:
            row = {"step": step, "loss": last_loss, "rec": rec.item(), "commit": commit.item(),
                   "wall_time_s": round(wall, 1), **quick_eval(model, held_out)}
            history.append(row)
            model.train()
            tqdm.write(json.dumps(row))
            _save_state(out, model, opt, step, cfg, history, wall)
    bar.close()
    return {"step": step, "wall_time_s": wall, "history": history, "losses": losses}


# -- full evaluation -----------------------------------------------------------------------

@torch.no_grad()
def evaluate_vq(model: VQTokenizer, data: ImageData, batch: int = 64) -> dict:
    """Reconstruction PSNR, codebook usage, and flow EPE through the VQ round trip.

    The EPE round trip is the path FlowVLA takes: exact flow (native size) -> VideoJAM RGB
    -> resized to the tokenizer -> tokens -> RGB -> ``rgb_to_flow`` -> back to native size,
    against the exact flow on the valid (``flow_mask``) pixels. The same path without the
    VQ step gives the floor that resizing and uint8 flow maps alone cost.
    """
    s = model.config.image_size

    def roundtrip(images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        codes = torch.cat([model.encode(images[i:i + batch])
                           for i in range(0, len(images), batch)])
        recon = np.concatenate([model.decode(codes[i:i + batch])
                                for i in range(0, len(codes), batch)])
        return codes.numpy(), recon

    report: dict = {}
    all_codes = []
    for kind, images in (("frames", data.frames), ("flow_maps", data.flow_maps)):
        codes, recon = roundtrip(images)
        all_codes.append(codes)
        report[kind] = {"count": len(images), "psnr_db": psnr(recon, images),
                        **codebook_usage(codes, model.codebook_size)}
    report["all"] = codebook_usage(np.concatenate(all_codes), model.codebook_size)
    if data.flows is not None:
        exact = data.flows
        h = exact.shape[1]
        maps = resize_images(flow_to_rgb(exact, data.flowmap), s)
        _, recon = roundtrip(maps)
        cfg_s = data.flowmap

        def back(rgb: np.ndarray) -> np.ndarray:
            return resize_flow(rgb_to_flow(rgb, cfg_s), h)

        mask = data.flow_masks
        moving = mask & (np.hypot(exact[..., 0], exact[..., 1]) > 0.5)
        epe = {name: endpoint_error(est, exact, mask)
               for name, est in (("vq", back(recon)), ("no_vq_floor", back(maps)),
                                 ("zero_flow", np.zeros_like(exact)))}
        report["flow_epe"] = {"native_size": h, "moving_fraction": float(moving.mean()), **epe}
    return report


def side_by_side(model: VQTokenizer, data: ImageData, out: str | Path, n: int = 6,
                 scale: int = 2) -> Path:
    """PNG: columns frame | reconstruction | flow map | reconstruction, ``n`` rows."""
    fi = np.linspace(0, len(data.frames) - 1, n).astype(int)
    # flow maps with the most motion show what the tokenizer does to motion
    energy = data.flow_maps.reshape(len(data.flow_maps), -1).mean(1)
    mi = np.sort(np.argsort(energy)[-n:])
    f, m = data.frames[fi], data.flow_maps[mi]
    fr, mr = model.decode(model.encode(f)), model.decode(model.encode(m))
    rows = [np.concatenate([f[i], fr[i], m[i], mr[i]], 1) for i in range(n)]
    sheet = np.concatenate(rows, 0)
    sheet = cv2.resize(sheet, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return out
