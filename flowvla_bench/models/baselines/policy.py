"""The baseline agent: one class for BC and Diffusion Policy checkpoints.

At each call it resizes the newest agent-view (and wrist) image as in training, normalises
the proprio with the checkpoint's quantiles, predicts a chunk in the normalised action
space (BC: one forward pass; Diffusion Policy: DDIM with ``inference_steps`` denoising
steps from seeded noise), de-normalises it with the action quantiles, clips it to the
action box, sets the gripper to -1 or +1 by its sign (``binarize_gripper``, as the demos'
gripper commands are) and returns its first ``execute`` steps for the runner to run open
loop.

The instruction's language vector is the checkpoint's table row for a training instruction;
for any other instruction, a MiniLM checkpoint embeds it, and a learned-table checkpoint
fails the episode with a clear error. ``latencies_ms`` records the time of every ``act``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flowvla_bench.models.baselines.checkpoint import CheckpointError, load_checkpoint
from flowvla_bench.models.baselines.config import KINDS
from flowvla_bench.models.baselines.dataset import Normaliser, resize
from flowvla_bench.models.normalise import executable, gripper_flag
from flowvla_bench.models.proprio import proprio_features

logger = logging.getLogger(__name__)


class BaselinePolicy:
    """Agent interface (``reset``/``act``) over a BC or Diffusion Policy checkpoint."""

    observation = "rgb"

    def __init__(self, checkpoint: Path | None = None, kind: str | None = None,
                 execute: int | None = None, inference_steps: int | None = None,
                 threads: int | None = 1, binarize_gripper: bool = True):
        if checkpoint is None:
            raise ValueError("the baseline agent needs a checkpoint: a directory written by "
                             "flowvla-bench train-baseline (<out>/last)")
        if kind is not None and kind not in KINDS:
            raise ValueError(f"unknown baseline kind {kind!r}; valid: {', '.join(KINDS)}")
        if threads:
            torch.set_num_threads(threads)
        self.net, data, self.meta = load_checkpoint(checkpoint)
        self.cfg = self.net.cfg
        if kind is not None and self.cfg.kind != kind:
            raise CheckpointError(f"{checkpoint}: a {self.cfg.kind} checkpoint, but this agent "
                                  f"spec expects {kind}")
        self.execute = execute or self.cfg.execute
        if not 1 <= self.execute <= self.cfg.chunk:
            raise ValueError(f"execute must be in 1..{self.cfg.chunk}, got {execute}")
        self.binarize_gripper = gripper_flag(binarize_gripper)
        self.inference_steps = inference_steps or self.cfg.inference_steps
        if self.cfg.kind == "diffusion" and not 1 <= self.inference_steps <= \
                self.cfg.train_timesteps:
            raise ValueError(f"inference_steps must be in 1..{self.cfg.train_timesteps}, "
                             f"got {inference_steps}")
        self.cameras = ("agentview", "eye_in_hand") if self.cfg.wrist else ("agentview",)
        self.actions = Normaliser.from_dict(self.meta["action_stats"])
        self.proprio = Normaliser.from_dict(self.meta["proprio_stats"])
        self.instructions = list(self.meta["instructions"])
        self.lang: torch.Tensor | None = None
        self.generator = torch.Generator().manual_seed(0)
        self.latencies_ms: list[float] = []

    def reset(self, instruction: str, task_info: dict[str, Any] | None = None) -> None:
        if instruction in self.instructions:
            self.lang = self.net.instruction_table[self.instructions.index(instruction)][None]
        elif self.cfg.language.startswith("minilm"):
            from flowvla_bench.models.baselines.language import centre, embed

            vector = embed([instruction])
            if self.cfg.language == "minilm-centred":
                vector = centre(vector, self.net.language_mean.numpy())
            self.lang = torch.from_numpy(vector)
        else:
            raise ValueError(f"instruction {instruction!r} was not in the training data, and "
                             "this checkpoint learned one embedding per training instruction "
                             f"(language = 'learned'); it knows: {self.instructions}")
        info = task_info or {}
        self.generator = torch.Generator().manual_seed(
            int(info.get("seed", 0)) * 1000 + int(info.get("task_index", 0)))

    def _image(self, obs: dict[str, np.ndarray], key: str) -> torch.Tensor:
        if key not in obs:
            raise ValueError(f"observation has no {key!r} (keys: {sorted(obs)}); the baseline "
                             "agents need the env's rgb observation")
        image = resize(np.asarray(obs[key], dtype=np.uint8)[None], self.cfg.image_size)
        return torch.from_numpy(image).permute(0, 3, 1, 2).float() / 255.0

    @torch.inference_mode()
    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if self.lang is None:
            raise RuntimeError("call reset(instruction, task_info) before act()")
        start = time.perf_counter()
        batch = {"agentview": self._image(obs, "agentview_rgb"), "lang": self.lang}
        if self.cfg.wrist:
            batch["wrist"] = self._image(obs, "eye_in_hand_rgb")
        if self.cfg.proprio:
            features = proprio_features(np.asarray(obs["proprio"], np.float64)[None],
                                        self.cfg.proprio_rep)
            batch["proprio"] = torch.from_numpy(self.proprio.normalise(features)).float()
        if self.cfg.kind == "diffusion":
            pred = self.net.predict(batch, self.generator, steps=self.inference_steps)
        else:
            pred = self.net.predict(batch)
        chunk = self.actions.denormalise(pred[0].numpy().astype(np.float64))
        self.latencies_ms.append(1000.0 * (time.perf_counter() - start))
        return executable(chunk, self.execute, self.binarize_gripper)
