"""FlowVLA configuration: named sizes and every choice the paper leaves open.

One dataclass holds the backbone size, the sequence layout (mode, keyframes per sample,
history, views) and the optimiser. ``FlowVLAConfig.named("mini")`` gives a named size;
any field can be overridden with ``dataclasses.replace``. The JSON form travels with each
checkpoint.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from flowvla_bench.envs.cameras import CAMERA_NAMES
from flowvla_bench.models.proprio import PROPRIO_REPS

MODES = ("full", "no_cot", "no_flow_loss", "grouped")
# the agent spec (agents/<name>.toml) of each mode
AGENT_OF_MODE = {"full": "flowvla", "no_cot": "flowvla-no-cot",
                 "no_flow_loss": "flowvla-no-flow-loss", "grouped": "flowvla-grouped"}
STAGES = (1, 2)


@dataclass(frozen=True)
class FlowVLAConfig:
    # --- backbone (HF LlamaConfig fields)
    d_model: int = 256
    n_layers: int = 4
    n_heads: int = 4
    d_ff: int = 688  # SwiGLU hidden width, ~8/3 d_model
    max_positions: int = 1024
    rope_theta: float = 10000.0
    dropout: float = 0.0
    # --- sequence (see sequence.py and docs/flowvla.md)
    mode: str = "full"
    frame_loss_weight: float = 1.0  # lambda in L = CE(f) + lambda * CE(v)
    keyframes_per_sample: int = 3  # stage 1: v0..v_{T}, T = keyframes_per_sample - 1
    history: int = 2  # stage 2: (v, a) pairs per sample, the current one included
    phases: int = 1  # stage 2: keyframe grids per demo (dataset.py); k: a sample every step
    camera: str = "agentview"  # the view that is tokenised as v_t (and whose flow is f_t)
    wrist: bool = False  # also put the eye-in-hand image into each observation span
    proprio: bool = False  # put binned proprio tokens after each observation (paper: off)
    proprio_rep: str = "rot6d"  # the eef orientation's form (models/proprio.py)
    proprio_bins: int = 256
    max_text_tokens: int = 24
    # --- optimisation
    lr: float = 3e-4
    weight_decay: float = 0.1
    betas: tuple[float, float] = (0.9, 0.95)
    warmup_steps: int = 50
    steps: int = 1000
    batch_size: int = 16
    grad_clip: float = 1.0
    min_lr_ratio: float = 0.1  # cosine decays to lr * min_lr_ratio

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; valid: {', '.join(MODES)}")
        if self.proprio_rep not in PROPRIO_REPS:
            raise ValueError(f"unknown proprio_rep {self.proprio_rep!r}; valid: "
                             f"{', '.join(PROPRIO_REPS)}")
        if self.camera not in CAMERA_NAMES:
            raise ValueError(f"unknown camera {self.camera!r}; valid: {', '.join(CAMERA_NAMES)}")
        if self.keyframes_per_sample < 2:
            raise ValueError("keyframes_per_sample must be >= 2 (v0 and at least one "
                             f"predicted frame), got {self.keyframes_per_sample}")
        if self.phases < 1:
            raise ValueError(f"phases must be >= 1, got {self.phases}")
        if self.history < 1:
            raise ValueError(f"history must be >= 1, got {self.history}")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model {self.d_model} is not divisible by n_heads "
                             f"{self.n_heads}")

    @staticmethod
    def named(size: str, **overrides: Any) -> FlowVLAConfig:
        if size not in SIZES:
            raise ValueError(f"unknown config {size!r}; valid: {', '.join(SIZES)}")
        return replace(SIZES[size], **overrides)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> FlowVLAConfig:
        known = {f.name for f in fields(FlowVLAConfig)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown FlowVLA config keys {sorted(unknown)}; valid: "
                             f"{sorted(known)}")
        # checkpoints written before proprio_rep binned the env's axis-angle
        data = {"proprio_rep": "axis_angle", **data}
        if "betas" in data:
            data = {**data, "betas": tuple(data["betas"])}
        return FlowVLAConfig(**data)

    @staticmethod
    def load(path: str | Path) -> FlowVLAConfig:
        return FlowVLAConfig.from_dict(json.loads(Path(path).read_text()))


# Sized from MEASUREMENTS.md (HF Llama on 2 CPU threads): d256 x 4 layers runs ~6k tokens/s,
# so mini stage 1 (3 keyframes x 64 codes + flows, ~360 tokens) at batch 8 is ~0.5 s a step.
SIZES: dict[str, FlowVLAConfig] = {
    "tiny": FlowVLAConfig(d_model=64, n_layers=2, n_heads=2, d_ff=172, max_positions=512,
                          keyframes_per_sample=2, history=1, warmup_steps=5, steps=60,
                          batch_size=8, lr=3e-3),
    "mini": FlowVLAConfig(d_model=256, n_layers=4, n_heads=4, d_ff=688, max_positions=1024,
                          keyframes_per_sample=3, history=2, warmup_steps=50, steps=1500,
                          batch_size=8, lr=5e-4),
    "base": FlowVLAConfig(d_model=1024, n_layers=24, n_heads=16, d_ff=2816,
                          max_positions=4096, keyframes_per_sample=6, history=3,
                          warmup_steps=500, steps=5000, batch_size=16, lr=2e-4),
}
