"""Baseline configuration: one dataclass for BC and Diffusion Policy, in named sizes.

``BaselineConfig.named("bc", "mini")`` gives a named size; any field can be overridden.
The JSON form travels with each checkpoint (``config.json``), so a policy rebuilds exactly
the network it was trained with.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from flowvla_bench.models.proprio import PROPRIO_REPS

KINDS = ("bc", "diffusion")
# frozen all-MiniLM-L6-v2 sentence embeddings (as they are, or centred on the training
# instructions' mean and renormalised), or a learned table
LANGUAGES = ("minilm-centred", "minilm", "learned")
# values that checkpoints written before a field existed were trained with
LEGACY = {"proprio_rep": "axis_angle", "ema_decay": 0.0, "gripper_boost": 0.0,
          "pad_chunks": False, "epochs": 0.0, "pool": "avg", "normalise": "quantile"}
CONDITIONING = ("film", "concat")
NORMS = ("group", "batch")
POOLS = ("avg", "spatial-softmax")  # of the last ResNet stage (encoders.py)
# actions and proprio to [-1, 1] by their range, or by their 1st/99th quantiles (dataset.py)
NORMALISE = ("minmax", "quantile")
LANGUAGE_DIM = 384  # all-MiniLM-L6-v2's embedding size (the learned table uses it too)


@dataclass(frozen=True)
class BaselineConfig:
    kind: str = "bc"
    # --- observation
    image_size: int = 64  # the 128x128 camera images are resized (area) to this
    wrist: bool = False  # also encode the eye-in-hand view (its own ResNet)
    proprio: bool = True  # eef pos, orientation and finger qpos, scaled by ``normalise``
    # rot6d: the first two columns of the eef rotation matrix (continuous, Zhou et al.
    # 2019); the env's axis-angle sits near pi and wraps by 2 pi within a demo
    proprio_rep: str = "rot6d"
    normalise: str = "minmax"  # "quantile" clips the rare large commands (dataset.py)
    augment: bool = True  # random shift of up to image_size / 16 px (DrQ / Chi et al.)
    # --- encoder: torchvision's ResNet-18 layout; width 64 is torchvision's
    width: int = 64
    norm: str = "group"  # GroupNorm as in Diffusion Policy (batch statistics are poor here)
    pool: str = "avg"  # or "spatial-softmax": ``keypoints`` (x, y) pairs, which keep where
    keypoints: int = 32  # as robomimic and Diffusion Policy
    # --- language
    language: str = "minilm-centred"  # MiniLM's Spatial instructions differ by cos < 0.005
    conditioning: str = "film"  # FiLM on every ResNet stage (and the head), or head only
    # --- action chunk
    chunk: int = 10  # steps predicted per observation (the keyframe spacing k)
    execute: int = 10  # steps of it run open loop
    # a sample at every stored frame with at least one action after it, its chunk padded
    # with the last action (the robot holds still after success); False: only frames with
    # ``execute`` actions after them
    pad_chunks: bool = True
    # --- BC head
    hidden: int = 256
    # --- Diffusion Policy
    down_dims: tuple[int, ...] = (64, 128, 256)
    step_embed_dim: int = 64
    kernel_size: int = 5
    n_groups: int = 8
    train_timesteps: int = 100  # DDPM (squaredcos_cap_v2, epsilon prediction)
    inference_steps: int = 10  # DDIM at evaluation
    # --- sampling: frames within ``gripper_window`` steps of a change of the gripper
    # command are drawn (1 + gripper_boost) times as often (grasp and release are rare)
    gripper_boost: float = 2.0
    gripper_window: int = 10
    # --- optimisation (AdamW, linear warmup, cosine to lr * min_lr_ratio)
    epochs: float = 0.0  # > 0: train this many passes over the samples (sets ``steps``)
    ema_decay: float = 0.999  # the checkpoint holds an EMA of the weights (0: raw weights)
    lr: float = 3e-4
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 50
    steps: int = 1000
    batch_size: int = 32
    grad_clip: float = 1.0
    min_lr_ratio: float = 0.1

    def __post_init__(self) -> None:
        checks = (("kind", KINDS), ("language", LANGUAGES), ("conditioning", CONDITIONING),
                  ("norm", NORMS), ("proprio_rep", PROPRIO_REPS), ("pool", POOLS),
                  ("normalise", NORMALISE))
        for name, valid in checks:
            if getattr(self, name) not in valid:
                raise ValueError(f"unknown {name} {getattr(self, name)!r}; valid: "
                                 f"{', '.join(valid)}")
        if not 1 <= self.execute <= self.chunk:
            raise ValueError(f"execute must be in 1..chunk ({self.chunk}), got {self.execute}")
        if self.kind == "diffusion":
            factor = 2 ** (len(self.down_dims) - 1)
            if self.chunk % factor:
                raise ValueError(f"the U-Net halves the chunk {len(self.down_dims) - 1} times: "
                                 f"chunk must be a multiple of {factor}, got {self.chunk}")
            if not 1 <= self.inference_steps <= self.train_timesteps:
                raise ValueError(f"inference_steps must be in 1..{self.train_timesteps}, "
                                 f"got {self.inference_steps}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), got {self.ema_decay}")
        if self.gripper_boost < 0 or self.gripper_window < 0 or self.epochs < 0:
            raise ValueError("gripper_boost, gripper_window and epochs must be >= 0, got "
                             f"{self.gripper_boost}, {self.gripper_window}, {self.epochs}")
        if self.keypoints < 1:
            raise ValueError(f"keypoints must be >= 1, got {self.keypoints}")
        if self.width % 8 or self.width < 8:
            raise ValueError(f"width must be a positive multiple of 8, got {self.width}")
        if self.image_size < 32:
            raise ValueError(f"image_size must be >= 32 (ResNet-18 downsamples 32x), "
                             f"got {self.image_size}")

    @staticmethod
    def named(kind: str, size: str, **overrides: Any) -> BaselineConfig:
        if kind not in KINDS:
            raise ValueError(f"unknown baseline {kind!r}; valid: {', '.join(KINDS)}")
        if size not in SIZES[kind]:
            raise ValueError(f"unknown config {size!r} for {kind}; valid: "
                             f"{', '.join(SIZES[kind])}")
        return replace(SIZES[kind][size], **overrides)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> BaselineConfig:
        known = {f.name for f in fields(BaselineConfig)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown baseline config keys {sorted(unknown)}; valid: "
                             f"{sorted(known)}")
        data = {**LEGACY, **data}
        for key in ("betas", "down_dims"):
            if key in data:
                data[key] = tuple(data[key])
        return BaselineConfig(**data)


# BC mini is sized for ~25 minutes at 1 thread on the 2-core box (docs/baselines.md);
# base is the published scale (ResNet-18 at width 64 on 128 px, Chi et al.'s U-Net widths).
_BC = BaselineConfig(kind="bc")
_DP = BaselineConfig(kind="diffusion", chunk=16, execute=10)
SIZES: dict[str, dict[str, BaselineConfig]] = {
    "bc": {
        "tiny": replace(_BC, image_size=32, width=8, hidden=32, steps=40, batch_size=8,
                        lr=1e-3, warmup_steps=4, ema_decay=0.9),
        # the LiberoSpatial recipe of docs/baselines.md: 12 passes over every-step samples
        "mini": replace(_BC, image_size=64, width=16, hidden=256, epochs=12.0, batch_size=64),
        "base": replace(_BC, image_size=128, width=64, hidden=512, steps=20000,
                        batch_size=64, lr=1e-4, warmup_steps=500),
    },
    "diffusion": {
        "tiny": replace(_DP, image_size=32, width=8, down_dims=(32, 64), step_embed_dim=32,
                        steps=40, batch_size=8, lr=3e-3, warmup_steps=4, inference_steps=4,
                        ema_decay=0.9),
        "mini": replace(_DP, image_size=64, width=32, steps=2000, batch_size=32),
        "base": replace(_DP, image_size=128, width=64, down_dims=(256, 512, 1024),
                        step_embed_dim=128, steps=20000, batch_size=64, lr=1e-4,
                        warmup_steps=500),
    },
}
