"""Observation/action-chunk samples for BC and Diffusion Policy from LIBERO-layout HDF5.

The same demos and keyframes as FlowVLA stage 2 (``models/flowvla/dataset.py``): a sample
is taken at every keyframe ``t`` that has ``require`` steps of actions after it (the
executed part of a chunk, 10 = FlowVLA's FAST chunk), holding the keyframe's images
(``obs/agentview_rgb``, and ``obs/eye_in_hand_rgb`` with ``wrist``), its proprio
(``obs/ee_pos``, ``ee_ori``, ``gripper_states``), the instruction and the actions
``actions[kf[t] : kf[t] + chunk]``.
A chunk longer than what is left of the demo (Diffusion Policy's 16 steps) repeats the last
action, as FAST's ``action_chunks`` does (the robot holds still after success).

The proprio goes in as ``proprio_features`` (``models/proprio.py``).
A sample's draw weight is raised near changes of the gripper command (``draw_weights``).

Actions and proprio are scaled per dimension to [-1, 1] over the training samples
(``Normaliser``): by their range (``normalise = "minmax"``, as Diffusion Policy and LeRobot
do), or by their 1st and 99th quantiles, clipping the rest (``"quantile"``, FAST's rule).
Clipping loses the rare large commands: on LiberoSpatial a third of the expert's roll
commands in an episode's first 8 steps (its initial turn to point down) lie beyond the
quantiles, so a quantile-trained policy turns 5x too slowly there. The statistics travel
with the checkpoint. Demo selection (``data_fraction``, ``holdout_every``) is FlowVLA's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from flowvla_bench.data.layout import DatasetError, check_finite, demo_names, open_dataset, read
from flowvla_bench.models.flowvla.dataset import data_hash
from flowvla_bench.models.normalise import Normaliser
from flowvla_bench.models.proprio import PROPRIO_KEYS, proprio_features

__all__ = ["Samples", "Normaliser", "load_samples", "data_hash", "resize", "draw_weights"]


def draw_weights(gripper: np.ndarray, steps: np.ndarray, boost: float, window: int
                 ) -> np.ndarray:
    """1 + ``boost`` for the sample steps within ``window`` steps of a change of sign of a
    demo's gripper command ``gripper`` (one value per step), else 1."""
    closed = gripper > 0
    changes = np.flatnonzero(closed[1:] != closed[:-1]) + 1
    if not len(changes) or not boost:
        return np.ones(len(steps))
    near = np.abs(steps[:, None] - changes[None]).min(1) <= window
    return 1.0 + boost * near


def resize(images: np.ndarray, size: int) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, size, size, 3) uint8 (area interpolation)."""
    if images.shape[1:3] == (size, size):
        return images
    return np.stack([cv2.resize(im, (size, size), interpolation=cv2.INTER_AREA)
                     for im in images])


@dataclass
class Samples:
    agentview: np.ndarray  # (N, S, S, 3) uint8
    wrist: np.ndarray | None  # (N, S, S, 3) uint8
    proprio: np.ndarray  # (N, P) proprio_features
    actions: np.ndarray  # (N, chunk, 7) raw
    instruction: np.ndarray  # (N,) index into ``instructions``
    instructions: list[str]
    episodes: int
    weights: np.ndarray  # (N,) relative draw weights (draw_weights)

    def __len__(self) -> int:
        return len(self.actions)

    def batch(self, idx: np.ndarray, actions: Normaliser, proprio: Normaliser
              ) -> dict[str, torch.Tensor]:
        """Tensors for the networks: images in [0, 1] (B, 3, S, S), normalised vectors."""
        def images(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(a[idx]).permute(0, 3, 1, 2).float() / 255.0

        out = {"agentview": images(self.agentview),
               "proprio": torch.from_numpy(proprio.normalise(self.proprio[idx])).float(),
               "actions": torch.from_numpy(actions.normalise(self.actions[idx])).float(),
               "instruction": torch.from_numpy(self.instruction[idx])}
        if self.wrist is not None:
            out["wrist"] = images(self.wrist)
        return out


def _chunk(actions: np.ndarray, start: int, length: int) -> np.ndarray:
    window = actions[start:start + length]
    if len(window) < length:
        window = np.concatenate([window, np.repeat(window[-1:], length - len(window), 0)])
    return window


def load_samples(files: list[Path], image_size: int, chunk: int, require: int = 10,
                 wrist: bool = False, data_fraction: float = 1.0, holdout_every: int = 0,
                 split: str = "train", proprio_rep: str = "axis_angle",
                 gripper_boost: float = 0.0, gripper_window: int = 10) -> Samples:
    """Samples of the selected demos of every file (see the module docstring)."""
    if not 0 < data_fraction <= 1:
        raise ValueError(f"data_fraction must be in (0, 1], got {data_fraction}")
    if split not in ("train", "val"):
        raise ValueError(f"split must be 'train' or 'val', got {split!r}")
    agent, wrist_imgs, prop, acts, instr, weights = [], [], [], [], [], []
    instructions: list[str] = []
    episodes = 0
    for path in tqdm(files, desc="read demos", leave=False):
        f = open_dataset(path)
        try:
            text = str(f["data"].attrs["language_instruction"])
            if text not in instructions:
                instructions.append(text)
            names = demo_names(f)
            held = [n for i, n in enumerate(names)
                    if holdout_every and i % holdout_every == holdout_every - 1]
            rest = [n for n in names if n not in held]
            chosen = held if split == "val" else rest[:math.ceil(data_fraction * len(rest))]
            check_finite(f, chosen)
            for name in chosen:
                base = f"data/{name}"
                kf = read(f, f"{base}/obs/keyframe_index")
                actions = read(f, f"{base}/actions")
                keep = [i for i, s in enumerate(kf) if s + require <= len(actions)]
                if not keep:
                    continue
                episodes += 1
                agent.append(resize(read(f, f"{base}/obs/agentview_rgb")[keep], image_size))
                if wrist:
                    wrist_imgs.append(resize(read(f, f"{base}/obs/eye_in_hand_rgb")[keep],
                                             image_size))
                proprio = np.concatenate([read(f, f"{base}/obs/{k}") for k in PROPRIO_KEYS], 1)
                prop.append(proprio_features(proprio[kf[keep]], proprio_rep))
                acts.append(np.stack([_chunk(actions, int(kf[i]), chunk) for i in keep]))
                weights.append(draw_weights(actions[:, 6], kf[keep], gripper_boost,
                                            gripper_window))
                instr.append(np.full(len(keep), instructions.index(text), np.int64))
        finally:
            f.close()
    if not acts:
        raise DatasetError(f"no samples from {len(files)} files ({split} split, data_fraction "
                           f"{data_fraction}): no demo has a keyframe with {require} "
                           "steps of actions after it")
    return Samples(np.concatenate(agent), np.concatenate(wrist_imgs) if wrist else None,
                   np.concatenate(prop), np.concatenate(acts), np.concatenate(instr),
                   instructions, episodes, np.concatenate(weights))
