"""The FlowVLA backbone (HF ``LlamaForCausalLM``, random init), its loss and checkpoints.

A checkpoint is a directory::

    model.safetensors   the Llama weights
    config.json         FlowVLAConfig + stage, step, vocabulary size
    vocab.json          the shared vocabulary (text tokenizer included)
    meta.json           tokenizer references (VQ/FAST directories and their hashes),
                        data hash, proprio quantiles, the log so far
    optimizer.safetensors + trainer.json   (training checkpoints only: resume state)
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from transformers import LlamaConfig, LlamaForCausalLM

from flowvla_bench.models.flowvla.config import FlowVLAConfig
from flowvla_bench.models.flowvla.sequence import KINDS
from flowvla_bench.models.flowvla.vocab import Vocabulary

WEIGHTS, CONFIG, VOCAB, META = "model.safetensors", "config.json", "vocab.json", "meta.json"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: names the file and what does not match."""


def llama_config(cfg: FlowVLAConfig, vocab_size: int) -> LlamaConfig:
    return LlamaConfig(vocab_size=vocab_size, hidden_size=cfg.d_model,
                       intermediate_size=cfg.d_ff, num_hidden_layers=cfg.n_layers,
                       num_attention_heads=cfg.n_heads, num_key_value_heads=cfg.n_heads,
                       max_position_embeddings=cfg.max_positions, rope_theta=cfg.rope_theta,
                       attention_dropout=cfg.dropout, pad_token_id=0, bos_token_id=1,
                       eos_token_id=2, tie_word_embeddings=False, attn_implementation="sdpa")


def build_model(cfg: FlowVLAConfig, vocab_size: int, seed: int = 0) -> LlamaForCausalLM:
    torch.manual_seed(seed)
    return LlamaForCausalLM(llama_config(cfg, vocab_size))


def n_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def sequence_loss(logits: torch.Tensor, ids: torch.Tensor, weights: torch.Tensor,
                  kinds: torch.Tensor) -> tuple[torch.Tensor, dict[str, tuple[float, int]]]:
    """Weighted next-token CE: position i predicts ids[i + 1] with weight weights[i + 1].

    Returns the loss (weighted sum / number of supervised tokens) and, per token kind,
    (sum of unweighted CE, count) for logging.
    """
    ce = F.cross_entropy(logits[:, :-1].flatten(0, 1).float(), ids[:, 1:].flatten(),
                         reduction="none")
    w, k = weights[:, 1:].flatten(), kinds[:, 1:].flatten()
    supervised = w > 0
    loss = (ce * w).sum() / supervised.sum().clamp(min=1)
    per_kind, ce = {}, ce.detach()
    for i, name in enumerate(KINDS):
        sel = supervised & (k == i)
        if sel.any():
            per_kind[name] = (float(ce[sel].sum()), int(sel.sum()))
    return loss, per_kind


# ----------------------------------------------------------------------------- checkpoints
def save_checkpoint(path: Path, model: torch.nn.Module, cfg: FlowVLAConfig, vocab: Vocabulary,
                    stage: int, step: int, meta: dict[str, Any]) -> None:
    path.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(path / WEIGHTS))
    (path / CONFIG).write_text(json.dumps({"flowvla": json.loads(cfg.to_json()),
                                           "stage": stage, "step": step,
                                           "vocab_size": vocab.size}, indent=2))
    vocab.save(path / VOCAB)
    (path / META).write_text(json.dumps(meta, indent=2))


def read_checkpoint_config(path: Path) -> dict[str, Any]:
    for name in (WEIGHTS, CONFIG, VOCAB, META):
        if not (path / name).is_file():
            raise CheckpointError(f"{path}: missing {name} (a FlowVLA checkpoint holds "
                                  f"{WEIGHTS}, {CONFIG}, {VOCAB} and {META})")
    data = json.loads((path / CONFIG).read_text())
    data["flowvla"] = FlowVLAConfig.from_dict(data["flowvla"])
    data["meta"] = json.loads((path / META).read_text())
    return data


def load_checkpoint(path: str | Path, vocab: Vocabulary | None = None,
                    ) -> tuple[LlamaForCausalLM, FlowVLAConfig, Vocabulary, dict[str, Any]]:
    """(model, config, vocabulary, checkpoint config dict). With ``vocab``, the checkpoint's
    vocabulary must match it exactly (stage 2 initialised from stage 1)."""
    path = Path(path)
    data = read_checkpoint_config(path)
    cfg = data["flowvla"]
    ck_vocab = Vocabulary.load(path / VOCAB)
    if vocab is not None and ck_vocab.to_dict() != vocab.to_dict():
        diff = [k for k, v in vocab.to_dict().items() if ck_vocab.to_dict().get(k) != v]
        raise CheckpointError(f"{path}: its vocabulary does not match this run's ({diff} "
                              "differ); train both stages with the same tokenizers and suite")
    if ck_vocab.size != data["vocab_size"]:
        raise CheckpointError(f"{path / CONFIG}: vocab_size {data['vocab_size']} but "
                              f"{VOCAB} has {ck_vocab.size}")
    model = load_weights(LlamaForCausalLM(llama_config(cfg, ck_vocab.size)), path)
    return model, cfg, ck_vocab, data


def load_weights(model: torch.nn.Module, path: Path) -> torch.nn.Module:
    """``path/model.safetensors`` into ``model`` (built from ``path/config.json``), in eval
    mode; a corrupt file or a shape that the config does not give is a ``CheckpointError``."""
    try:
        state = load_file(str(path / WEIGHTS))
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"{path / WEIGHTS}: not a readable safetensors file ({exc})"
                              ) from exc
    want = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    have = {k: tuple(v.shape) for k, v in state.items()}
    if want != have:
        bad = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))[:4]
        raise CheckpointError(f"{path / WEIGHTS} does not match {CONFIG}: "
                              + ", ".join(f"{k} {have.get(k)} vs config {want.get(k)}"
                                          for k in bad))
    model.load_state_dict(state)
    model.eval()
    return model


def load_tokenizer(checkpoint: Path, meta: dict[str, Any], name: str):
    """The ``vq`` or ``fast`` tokenizer a checkpoint references, checked against its hash."""
    from flowvla_bench.models.fast import FASTTokenizer
    from flowvla_bench.models.vq import VQTokenizer
    from flowvla_bench.provenance import checkpoint_hash

    path = Path(meta[name])
    if not path.exists():
        raise CheckpointError(f"{checkpoint}: its {name.upper()} tokenizer {path} is missing "
                              "(the checkpoint references it by path)")
    if checkpoint_hash(path) != meta[f"{name}_hash"]:
        raise CheckpointError(f"{checkpoint}: the {name.upper()} tokenizer at {path} changed "
                              "since training (hash mismatch)")
    return (VQTokenizer if name == "vq" else FASTTokenizer).load(path)

