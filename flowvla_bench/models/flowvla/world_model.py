"""FlowVLA as a world model: imagined rollouts ``v_t -> f_t -> v_{t+1}`` and their quality.

``Imaginer`` rolls a stage-1 checkpoint out from a real first keyframe. In the interleaved
modes (``full``, ``no_flow_loss``) each step generates ``<bof> f_t <eof> <boi> v_{t+1}
<eoi>``; in ``no_cot`` only the frame. Each image is exactly ``tokens_per_image`` codes,
decoded greedily with only visual codes allowed. A rollout longer than the training window
slides it: the context is ``BOS L`` plus the last ``keyframes_per_sample - 1`` keyframes
(and the flows between them), which is what every training sample looked like.

``evaluate`` rolls out from held-out demos and compares with the simulator, per horizon
``h = 1..H`` (the drift):

- flow end-point error against the exact flow, at the data's native size on the valid
  pixels. ``no_cot`` predicts no flow, so its flow is OpenCV DIS between its consecutive
  predicted frames (``flow_source`` says which);
- next-frame PSNR and SSIM at the tokenizer's size.

Two references bracket the models: ``copy-last-frame`` (v_{t+1} = v_t, zero flow: what a
model that predicts no motion scores) and ``vq-reconstruction`` (the tokenizer's round trip
of the real frame and flow: no model that speaks in these codes can beat it).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from transformers import DynamicCache

from flowvla_bench.data.flowmap import (
    FlowMapConfig,
    endpoint_error,
    flow_to_rgb,
    resize_flow,
    rgb_to_flow,
)
from flowvla_bench.data.layout import demo_names, open_dataset, read
from flowvla_bench.models.flowvla import sequence as S
from flowvla_bench.models.flowvla.model import CheckpointError, load_checkpoint, load_tokenizer
from flowvla_bench.models.flowvla.policy import CACHE_KW
from flowvla_bench.models.vq import psnr, resize_images

METRICS = ("flow_epe", "psnr", "ssim")
REFERENCES = ("copy-last-frame", "vq-reconstruction")


class Imaginer:
    """Autoregressive rollouts of a stage-1 (world-model) checkpoint."""

    def __init__(self, checkpoint: str | Path):
        self.checkpoint = Path(checkpoint)
        self.model, self.cfg, self.vocab, data = load_checkpoint(checkpoint)
        if data["stage"] != 1:
            raise CheckpointError(f"{checkpoint}: a stage-{data['stage']} checkpoint; "
                                  "imagined rollouts need a stage-1 (world-model) checkpoint")
        self.layout = S.MODES[self.cfg.mode][0]
        if self.layout == "grouped" or self.cfg.wrist:
            raise CheckpointError(f"{checkpoint}: rollouts support the interleaved (full, "
                                  "no_flow_loss) and frames-only (no_cot) sequences of the "
                                  f"main camera; this one is mode {self.cfg.mode!r}"
                                  f"{' with the wrist view' if self.cfg.wrist else ''}")
        self.meta = data["meta"]
        self.vq = load_tokenizer(self.checkpoint, self.meta, "vq")
        self.n = self.vq.tokens_per_image
        self.mask = torch.full((self.vocab.size,), float("-inf"))
        self.mask[self.vocab.visual_offset:self.vocab.action_offset] = 0.0

    @property
    def predicts_flow(self) -> bool:
        return self.layout == "interleaved"

    def _decode(self, cache: DynamicCache, feed: list[int]) -> list[int]:
        """Greedy ``n`` visual codes after ``feed``; the last one is not yet in ``cache``."""
        logits = self.model(input_ids=torch.tensor([feed]), **{CACHE_KW: cache},
                            use_cache=True).logits[0, -1]
        out = []
        for i in range(self.n):
            out.append(int((logits + self.mask).argmax()))
            if i + 1 < self.n:
                logits = self.model(input_ids=torch.tensor([out[-1:]]), **{CACHE_KW: cache},
                                    use_cache=True).logits[0, -1]
        return out

    @torch.inference_mode()
    def rollout(self, instruction: str, first: np.ndarray, horizon: int
                ) -> tuple[np.ndarray, np.ndarray | None]:
        """Codes of ``v_1..v_H`` (H, n) and of ``f_0..f_{H-1}`` (or None) from ``v_0``."""
        vocab = self.vocab
        prefix = S.prefix(vocab, vocab.encode_text(instruction, self.cfg.max_text_tokens)).ids
        frames, flows = [np.asarray(first)], []
        keep = self.cfg.keyframes_per_sample - 1
        for _ in range(horizon):
            lo = max(0, len(frames) - keep)
            ctx = list(prefix)
            for j in range(lo, len(frames)):
                if j > lo and self.predicts_flow:
                    ctx += S.flow(vocab, flows[j - 1]).ids
                ctx += S.observation(vocab, frames[j]).ids
            cache = DynamicCache()
            if self.predicts_flow:
                f_ids = self._decode(cache, ctx + [vocab.bof])
                flows.append(vocab.to_visual(f_ids))
                v_ids = self._decode(cache, [f_ids[-1], vocab.eof, vocab.boi])
            else:
                v_ids = self._decode(cache, ctx + [vocab.boi])
            frames.append(vocab.to_visual(v_ids))
        return np.stack(frames[1:]), (np.stack(flows) if flows else None)


# ------------------------------------------------------------------------ held-out data
@dataclass
class Demo:
    instruction: str
    frames: np.ndarray  # (K, H, W, 3) uint8 real keyframes
    flows: np.ndarray  # (K - 1, H, W, 2) float32 exact flow between consecutive keyframes
    masks: np.ndarray  # (K - 1, H, W) bool valid flow pixels
    flowmap: FlowMapConfig
    source: str


def load_demos(files: list[Path], camera: str = "agentview") -> list[Demo]:
    demos = []
    for path in files:
        with open_dataset(path) as f:
            instruction = str(f["data"].attrs["language_instruction"])
            for name in demo_names(f):
                base = f"data/{name}"
                if f"{base}/flow/{camera}" not in f:
                    raise ValueError(f"{path}: '{base}/flow/{camera}' is missing; add flow "
                                     f"first: flowvla-bench flow {path.parent}")
                flowmap = FlowMapConfig(**json.loads(f[f"{base}/flow"].attrs["flowmap"]))
                demos.append(Demo(instruction, read(f, f"{base}/obs/{camera}_rgb"),
                                  read(f, f"{base}/flow/{camera}").astype(np.float32),
                                  read(f, f"{base}/flow_mask/{camera}").astype(bool),
                                  flowmap, f"{path.name}:{name}"))
    return demos


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    from skimage.metrics import structural_similarity

    return float(structural_similarity(a, b, channel_axis=-1, data_range=255))


def _dis_flows(frames: np.ndarray, native: int) -> np.ndarray:
    """DIS flow between consecutive uint8 frames, at ``native`` size in native pixels."""
    from flowvla_bench.data.flows import Estimator

    dis = Estimator("dis")
    est = np.stack([dis(a, b) for a, b in zip(frames[:-1], frames[1:], strict=True)])
    return resize_flow(est, native)


def starts_of(n_keyframes: int, horizon: int, per_demo: int) -> list[int]:
    """Up to ``per_demo`` evenly spread start keyframes with ``horizon`` real frames after."""
    last = n_keyframes - 1 - horizon
    if last < 0:
        return []
    return sorted(set(np.linspace(0, last, per_demo).round().astype(int).tolist()))


def _score(pred_frames: np.ndarray, pred_flow: np.ndarray, demo: Demo, s: int, size: int
           ) -> dict[str, np.ndarray]:
    """Per-horizon metrics of predicted frames (H, size, size, 3) and flow (H, N, N, 2)."""
    h = len(pred_frames)
    real = resize_images(demo.frames[s + 1:s + 1 + h], size)
    epe = [endpoint_error(pred_flow[i:i + 1], demo.flows[s + i:s + i + 1],
                          demo.masks[s + i:s + i + 1])["epe_valid_px"] for i in range(h)]
    return {"flow_epe": np.array(epe),
            "psnr": np.array([psnr(pred_frames[i], real[i]) for i in range(h)]),
            "ssim": np.array([ssim(pred_frames[i], real[i]) for i in range(h)])}


def evaluate(imaginers: dict[str, Imaginer], demos: list[Demo], horizon: int,
             starts_per_demo: int = 2, progress: bool = True) -> dict[str, dict[str, Any]]:
    """Name -> {metric -> per-horizon mean list, ``n`` rollouts, ``flow_source``}.

    The references (``REFERENCES``) use the first model's tokenizer; all models of one
    comparison must share it."""
    from tqdm import tqdm

    first = next(iter(imaginers.values()))
    if len({im.meta["vq_hash"] for im in imaginers.values()}) != 1:
        raise ValueError("the compared checkpoints use different VQ tokenizers: "
                         + ", ".join(f"{k}: {im.meta['vq']}" for k, im in imaginers.items()))
    vq, size = first.vq, first.vq.config.image_size
    scores: dict[str, list[dict[str, np.ndarray]]] = {k: [] for k in [*imaginers, *REFERENCES]}
    jobs = [(d, s) for d in demos for s in starts_of(len(d.frames), horizon, starts_per_demo)]
    if not jobs:
        raise ValueError(f"no held-out demo has {horizon + 1} keyframes; lower --horizon")
    for demo, s in tqdm(jobs, desc="world-model rollouts", disable=not progress):
        native = demo.flows.shape[1]
        codes = vq.encode(demo.frames[s:s + horizon + 1]).numpy()
        recon = vq.decode(codes)
        # references
        copy = np.repeat(resize_images(demo.frames[s:s + 1], size), horizon, 0)
        scores["copy-last-frame"].append(
            _score(copy, np.zeros_like(demo.flows[s:s + horizon]), demo, s, size))
        maps = resize_images(flow_to_rgb(demo.flows[s:s + horizon], demo.flowmap), size)
        recon_flow = resize_flow(rgb_to_flow(vq.decode(vq.encode(maps)), demo.flowmap), native)
        scores["vq-reconstruction"].append(_score(recon[1:], recon_flow, demo, s, size))
        for name, im in imaginers.items():
            frame_codes, flow_codes = im.rollout(demo.instruction, codes[0], horizon)
            frames = vq.decode(frame_codes)
            if flow_codes is not None:
                flow = resize_flow(rgb_to_flow(vq.decode(flow_codes), demo.flowmap), native)
            else:
                flow = _dis_flows(np.concatenate([recon[:1], frames]), native)
            scores[name].append(_score(frames, flow, demo, s, size))
    out = {}
    for name, rows in scores.items():
        im = imaginers.get(name)
        source = ("exact flow through the tokenizer" if name == "vq-reconstruction" else
                  "zero" if name == "copy-last-frame" else
                  "predicted flow tokens" if im.predicts_flow else
                  "DIS on predicted frames")
        out[name] = {m: np.mean([r[m] for r in rows], 0).tolist() for m in METRICS}
        out[name].update(n=len(rows), flow_source=source)
    return out


# ------------------------------------------------------------------------------ figures
def strip(imaginer: Imaginer, demo: Demo, start: int, horizon: int) -> np.ndarray:
    """Rows: real frames, predicted frames, real flow maps, predicted flow maps (RGB)."""
    vq, size = imaginer.vq, imaginer.vq.config.image_size
    codes = vq.encode(demo.frames[start:start + 1]).numpy()
    frame_codes, flow_codes = imaginer.rollout(demo.instruction, codes[0], horizon)
    n_real = min(horizon, len(demo.frames) - 1 - start)
    blank = np.zeros((1, size, size, 3), np.uint8)

    def row(images: np.ndarray, lead: np.ndarray) -> np.ndarray:
        images = np.concatenate([lead, images, np.repeat(blank, horizon - len(images), 0)])
        return np.concatenate(list(images), 1)

    v0 = resize_images(demo.frames[start:start + 1], size)
    real_maps = resize_images(flow_to_rgb(demo.flows[start:start + n_real], demo.flowmap), size)
    rows = [row(resize_images(demo.frames[start + 1:start + 1 + n_real], size), v0),
            row(vq.decode(frame_codes), vq.decode(codes)), row(real_maps, blank)]
    if flow_codes is not None:
        rows.append(row(vq.decode(flow_codes), blank))
    return np.concatenate(rows, 0)


def drift_plot(results: dict[str, dict[str, Any]], out: str | Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METRICS), figsize=(4 * len(METRICS), 3.2))
    labels = {"flow_epe": "flow EPE (px) ↓", "psnr": "PSNR (dB) ↑", "ssim": "SSIM ↑"}
    for ax, m in zip(axes, METRICS, strict=True):
        for name, r in results.items():
            h = np.arange(1, len(r[m]) + 1)
            style = "--" if name in REFERENCES else "-o"
            ax.plot(h, r[m], style, label=name, markersize=3)
        ax.set_xlabel("rollout horizon (keyframes)")
        ax.set_title(labels[m])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
