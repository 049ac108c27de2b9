"""Tokenised FlowVLA samples from LIBERO-layout HDF5 demos.

Each demo's keyframe images and flow maps are VQ-encoded once, and its action chunks
FAST-encoded once; the codes are cached (safetensors) beside the data, keyed by the data
file's and tokenizers' hashes. Samples are then cut from the episodes and built with
``sequence.py``:

- stage 1: every window of ``keyframes_per_sample`` consecutive keyframes (and the flows
  between them);
- stage 2: for every keyframe ``t`` whose chunk ``actions[kf[t] : kf[t] + chunk]`` is
  complete, the ``history`` keyframes ending at ``t`` (fewer at the episode start), each
  followed by its chunk's FAST tokens.

With ``phases = p > 1`` (stage 2, demos stored at every step: ``collect --all-frames``) a
demo gives ``p`` episodes, on the keyframe grids that start at steps ``0, k/p, 2k/p, ...``
(``k`` the keyframe stride): with ``p = k`` every step is a sample's current frame, as for
BC, where one grid shows the policy only the states of every k-th step. Stage 2 reads no
flows, so its episodes carry none and its demos need none (e.g. DART demos).
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.numpy import load_file, save_file
from tqdm import tqdm

from flowvla_bench.data.layout import (
    DatasetError,
    check_finite,
    demo_names,
    open_dataset,
    read,
)
from flowvla_bench.models.flowvla import sequence as S
from flowvla_bench.models.flowvla.config import FlowVLAConfig
from flowvla_bench.models.flowvla.vocab import Vocabulary
from flowvla_bench.models.proprio import PROPRIO_KEYS, proprio_features
from flowvla_bench.provenance import checkpoint_hash

logger = logging.getLogger(__name__)
CACHE_DIR = ".flowvla_tokens"


@dataclass
class Episode:
    instruction: str
    frames: np.ndarray  # (K, n) VQ codes of the main camera at the keyframes
    flows: np.ndarray  # (K - 1, n) VQ codes of the flow maps between consecutive keyframes
    wrist: np.ndarray  # (K, n) codes of the eye-in-hand camera, or (0,) when not tokenised
    proprio: np.ndarray  # (K, 8) proprio at the keyframes
    actions: list[list[int]]  # FAST ids of the chunk at keyframe t (complete chunks only)


def data_hash(files: list[Path]) -> str:
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode() + checkpoint_hash(f).encode())
    return h.hexdigest()[:16]


def phase_offsets(every: int, phases: int) -> list[int]:
    """The first steps of the ``phases`` keyframe grids (``every`` steps apart)."""
    if not 1 <= phases <= every:
        raise ValueError(f"phases must be in 1..{every} (the keyframe stride), got {phases}")
    return sorted({round(j * every / phases) for j in range(phases)})


def _encode_demo(f, name: str, vq, fast, camera: str, wrist: bool, phases: int = 1
                 ) -> dict[str, np.ndarray]:
    """Codes of one demo; grid ``o > 0`` (``phases``) under keys prefixed ``p<o>/``."""
    base = f"data/{name}"
    stored = read(f, f"{base}/obs/keyframe_index")
    # data stored at every step (--all-frames) keeps the world model's keyframe stride
    every = int(f["data"].attrs.get("keyframe_every", 10))
    grids = {o: np.flatnonzero(stored % every == o) for o in phase_offsets(every, phases)}
    kf = stored[grids[0]]
    with_flow = fast is None  # stage 2 reads no flows: demos without them (DART) serve it
    if with_flow:
        if f"{base}/flow/pair_index" not in f:
            raise DatasetError(f"{f.filename}: '{base}/flow/pair_index' is missing; stage 1 "
                               "trains on flow: add it with flowvla-bench flow "
                               f"{Path(f.filename).parent}")
        pairs = read(f, f"{base}/flow/pair_index")
        if not np.array_equal(pairs, np.stack([kf[:-1], kf[1:]], 1)):
            raise DatasetError(f"{f.filename}: '{base}/flow/pair_index' is not the "
                               f"consecutive keyframe pairs ({every} steps apart); "
                               "recompute it with flowvla-bench flow")
    for o, rows in grids.items():
        if not np.array_equal(stored[rows], np.arange(o, stored[-1] + 1, every)):
            raise DatasetError(f"{f.filename}: demo {name} stores frames at keyframes only; "
                               f"phases={phases} needs a frame at every step (collect "
                               "--all-frames)")
    used = np.unique(np.concatenate(list(grids.values())))  # each frame is encoded once
    row = {int(r): i for i, r in enumerate(used)}

    def codes(key: str) -> np.ndarray:
        return vq.encode(read(f, f"{base}/obs/{key}")[used]).numpy()

    frames = codes(f"{camera}_rgb")
    wrists = codes("eye_in_hand_rgb") if wrist else None
    proprio = np.concatenate([read(f, f"{base}/obs/{k}") for k in PROPRIO_KEYS], 1)
    actions = read(f, f"{base}/actions") if fast is not None else None
    out = {}
    for o, rows in grids.items():
        at = [row[int(r)] for r in rows]
        tokens, lengths = [], []
        if fast is not None:
            starts = [int(s) for s in stored[rows] if s + fast.chunk <= len(actions)]
            if starts:
                ids = fast.encode(np.stack([actions[s:s + fast.chunk] for s in starts]))
                tokens, lengths = [i for chunk in ids for i in chunk], [len(c) for c in ids]
        prefix = f"p{o}/" if o else ""
        out.update({
            f"{prefix}frames": frames[at],
            f"{prefix}flows": (vq.encode(read(f, f"{base}/flow_rgb/{camera}")).numpy()
                               if with_flow and o == 0
                               else np.zeros((0, frames.shape[1]), np.int64)),
            f"{prefix}wrist": wrists[at] if wrist else np.zeros(0, np.int64),
            f"{prefix}proprio": proprio[stored[rows]],
            f"{prefix}action_tokens": np.asarray(tokens, np.int64),
            f"{prefix}action_lengths": np.asarray(lengths, np.int64)})
    return out


def load_episodes(files: list[Path], vq, fast, camera: str = "agentview", wrist: bool = False,
                  data_fraction: float = 1.0, tokenizer_key: str | None = None,
                  holdout_every: int = 0, split: str = "train", phases: int = 1
                  ) -> list[Episode]:
    """Tokenised episodes: of every file's demos, every ``holdout_every``-th is held out
    (``split="val"``); ``split="train"`` keeps the first ``ceil(data_fraction * n)`` of the
    other ``n``.

    ``tokenizer_key`` (the VQ and FAST directories' hashes) enables the code cache;
    ``fast=None`` reads no actions (stage 1 trains on videos without actions); ``phases``
    keyframe grids per demo (module docstring), each an episode."""
    if not 0 < data_fraction <= 1:
        raise ValueError(f"data_fraction must be in (0, 1], got {data_fraction}")
    episodes = []
    for path in tqdm(files, desc="tokenise demos", leave=False):
        grids = f"p{phases}" if phases > 1 else ""  # one grid keeps the older caches' keys
        key = hashlib.sha256(f"{checkpoint_hash(path)}{tokenizer_key}{camera}{wrist}{fast is None}"
                             f"{grids}".encode()).hexdigest()[:16]
        cache = path.parent / CACHE_DIR / f"{path.stem}_{key}.safetensors"
        f = open_dataset(path)
        try:
            instruction = str(f["data"].attrs["language_instruction"])
            offsets = phase_offsets(int(f["data"].attrs.get("keyframe_every", 10)), phases)
            names = demo_names(f)
            check_finite(f, names)
            if tokenizer_key and cache.is_file():
                arrays = load_file(str(cache))
            else:
                arrays = {f"{n}/{k}": v for n in names for k, v
                          in _encode_demo(f, n, vq, fast, camera, wrist, phases).items()}
                if tokenizer_key:  # atomically: trainers running side by side share it
                    cache.parent.mkdir(exist_ok=True)
                    tmp = cache.with_name(f"{cache.name}.{os.getpid()}.tmp")
                    save_file(arrays, str(tmp))
                    os.replace(tmp, cache)
        finally:
            f.close()
        held = [n for i, n in enumerate(names)
                if holdout_every and i % holdout_every == holdout_every - 1]
        rest = [n for n in names if n not in held]
        chosen = held if split == "val" else rest[:math.ceil(data_fraction * len(rest))]
        for n in chosen:
            for o in offsets:
                p = f"{n}/p{o}/" if o else f"{n}/"
                lengths = np.cumsum(arrays[f"{p}action_lengths"])
                actions = (np.split(arrays[f"{p}action_tokens"], lengths[:-1]) if len(lengths)
                           else [])
                episodes.append(Episode(instruction, arrays[f"{p}frames"], arrays[f"{p}flows"],
                                        arrays[f"{p}wrist"], arrays[f"{p}proprio"],
                                        [a.tolist() for a in actions]))
    return episodes


def proprio_stats(episodes: list[Episode], rep: str) -> tuple[np.ndarray, np.ndarray]:
    """The 1st and 99th quantiles of the episodes' proprio features (``rep``)."""
    allp = proprio_features(np.concatenate([e.proprio for e in episodes]), rep)
    return np.quantile(allp, 0.01, axis=0), np.quantile(allp, 0.99, axis=0)


def build_samples(episodes: list[Episode], vocab: Vocabulary, cfg: FlowVLAConfig, stage: int,
                  proprio_range: tuple[np.ndarray, np.ndarray] | None = None) -> list[S.Sequence]:
    samples = []
    for ep in episodes:
        text = vocab.encode_text(ep.instruction, cfg.max_text_tokens)
        wrist = ep.wrist if cfg.wrist else None
        if stage == 1:
            n = cfg.keyframes_per_sample
            for s in range(len(ep.frames) - n + 1):
                samples.append(S.stage1(vocab, cfg, text, ep.frames[s:s + n],
                                        ep.flows[s:s + n - 1],
                                        None if wrist is None else wrist[s:s + n]))
        else:
            bins = (S.bin_proprio(proprio_features(ep.proprio, cfg.proprio_rep),
                                  *proprio_range, cfg.proprio_bins) if cfg.proprio else None)
            for t in range(len(ep.actions)):
                s = max(0, t - cfg.history + 1)
                samples.append(S.stage2(vocab, text, ep.frames[s:t + 1], ep.actions[s:t + 1],
                                        None if wrist is None else wrist[s:t + 1],
                                        None if bins is None else bins[s:t + 1]))
    if not samples:
        raise DatasetError(f"no stage-{stage} samples: episodes are shorter than "
                           f"{cfg.keyframes_per_sample} keyframes or have no complete chunk")
    return samples


def collate(batch: list[S.Sequence], pad: int = 0) -> dict[str, torch.Tensor]:
    """Right-padded tensors; padding has weight 0 and attention mask 0."""
    n = max(len(s) for s in batch)
    ids = torch.full((len(batch), n), pad, dtype=torch.long)
    kinds = torch.zeros((len(batch), n), dtype=torch.long)
    weights = torch.zeros((len(batch), n))
    mask = torch.zeros((len(batch), n), dtype=torch.long)
    for i, s in enumerate(batch):
        ids[i, :len(s)] = torch.tensor(s.ids)
        kinds[i, :len(s)] = torch.tensor(s.kinds)
        weights[i, :len(s)] = torch.tensor(s.weights)
        mask[i, :len(s)] = 1
    return {"ids": ids, "kinds": kinds, "weights": weights, "attention_mask": mask}
