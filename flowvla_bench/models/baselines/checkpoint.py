"""Baseline checkpoints: a directory, weights in safetensors and everything else in JSON::

    model.safetensors   the network (the instruction table included)
    config.json         {"baseline": BaselineConfig, "step": N, "n_instructions": n}
    meta.json           instructions, action and proprio quantiles, data hash, provenance
    optimizer.safetensors + trainer.json   (training checkpoints only: resume state)

Nothing is unpickled on load.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file

from flowvla_bench.models.baselines.config import BaselineConfig
from flowvla_bench.models.baselines.networks import BaselineNet, build_network
from flowvla_bench.models.flowvla.model import CheckpointError, load_weights

WEIGHTS, CONFIG, META = "model.safetensors", "config.json", "meta.json"
META_KEYS = ("instructions", "action_stats", "proprio_stats")

__all__ = ["CheckpointError", "save_checkpoint", "load_checkpoint"]


def save_checkpoint(path: Path, net: BaselineNet, step: int, meta: dict[str, Any]) -> None:
    path.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    save_file(state, str(path / WEIGHTS))
    (path / CONFIG).write_text(json.dumps({"baseline": net.cfg.to_dict(), "step": step,
                                           "n_instructions": len(meta["instructions"])},
                                          indent=2))
    (path / META).write_text(json.dumps(meta, indent=2))


def load_checkpoint(path: str | Path) -> tuple[BaselineNet, dict[str, Any], dict[str, Any]]:
    """(network in eval mode, config.json dict, meta.json dict); a missing file, a bad config
    or weights that do not match the config raise ``CheckpointError`` naming it."""
    path = Path(path)
    if not path.is_dir():
        raise CheckpointError(f"{path}: not a baseline checkpoint directory (train one with "
                              "flowvla-bench train-baseline, which writes <out>/last)")
    for name in (WEIGHTS, CONFIG, META):
        if not (path / name).is_file():
            raise CheckpointError(f"{path}: missing {name} (a baseline checkpoint holds "
                                  f"{WEIGHTS}, {CONFIG} and {META})")
    try:
        data = json.loads((path / CONFIG).read_text())
        meta = json.loads((path / META).read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: {CONFIG} or {META} is not valid JSON ({exc})") from exc
    if "baseline" not in data:
        raise CheckpointError(f"{path / CONFIG}: no 'baseline' section (is this a FlowVLA "
                              "checkpoint? use --agent flowvla for those)")
    try:
        cfg = BaselineConfig.from_dict(data["baseline"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path / CONFIG}: {exc}") from exc
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise CheckpointError(f"{path / META}: missing {missing}")
    if len(meta["instructions"]) != data.get("n_instructions"):
        raise CheckpointError(f"{path}: {META} lists {len(meta['instructions'])} instructions, "
                              f"{CONFIG} says {data.get('n_instructions')}")
    net = load_weights(build_network(cfg, len(meta["instructions"])), path)
    return net, data, meta


def parameter_count(net: torch.nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())
