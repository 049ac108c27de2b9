"""The FlowVLA agent: at each keyframe, encode the frame, append it, generate FAST tokens.

The context is the stage-2 sequence ``BOS L [v a]*(history-1) v_t <boa>``, built with
the same span functions as training. The ``BOS L`` prefix is run once per episode and its
KV cache kept; each ``act`` crops the cache back to the prefix, runs the rest in one
forward pass and decodes greedily token by token over ``past_key_values`` (a lean loop:
``generate()`` costs ~3 ms a token in Python overhead here). ``ActionOnly`` (an HF
``LogitsProcessor``, so ``generate()`` can use it too) allows only FAST tokens and
``<eoa>`` (not ``<eoa>`` first: a chunk has at least one token). The tokens are
FAST-decoded (which de-normalises them), clipped to the action box, and the first
``execute`` steps are returned for the runner to run open loop.
"""

from __future__ import annotations

import inspect
import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch
from transformers import DynamicCache, LlamaForCausalLM, LogitsProcessor

from flowvla_bench.harness.agent import checkpoint_hash
from flowvla_bench.models.flowvla import sequence as S
from flowvla_bench.models.flowvla.model import CheckpointError, load_checkpoint

logger = logging.getLogger(__name__)
# transformers 5.x renamed ``past_key_values`` to ``cache``; 4.x knows only the old name.
CACHE_KW = ("cache" if "cache" in inspect.signature(LlamaForCausalLM.forward).parameters
            else "past_key_values")


class ActionOnly(LogitsProcessor):
    """Sets every logit outside the FAST block and ``<eoa>`` to -inf."""

    def __init__(self, allowed: list[int] | range, vocab_size: int):
        self.mask = torch.full((vocab_size,), float("-inf"))
        self.mask[list(allowed)] = 0.0

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor
                 ) -> torch.FloatTensor:
        return scores + self.mask.to(scores.device, scores.dtype)


class FlowVLAPolicy:
    """Agent interface (``reset``/``act``) over a stage-2 FlowVLA checkpoint directory."""

    observation = "rgb"

    def __init__(self, checkpoint: Path | None = None, mode: str | None = None,
                 execute: int | None = None, max_action_tokens: int = 64,
                 threads: int | None = 1):
        from flowvla_bench.models.fast import FASTTokenizer
        from flowvla_bench.models.vq import VQTokenizer

        if checkpoint is None:
            raise ValueError("the FlowVLA agent needs a checkpoint: a stage-2 checkpoint "
                             "directory (flowvla-bench train --stage 2 ... writes <out>/last)")
        if threads:
            torch.set_num_threads(threads)
        self.model, self.cfg, self.vocab, data = load_checkpoint(checkpoint)
        meta = data["meta"]
        if data["stage"] != 2:
            raise CheckpointError(f"{checkpoint}: a stage-{data['stage']} checkpoint; the "
                                  "agent needs a stage-2 (policy) checkpoint")
        trained_mode = meta.get("init_mode", self.cfg.mode)
        if mode is not None and trained_mode != mode:
            raise CheckpointError(f"{checkpoint}: pre-trained in mode {trained_mode!r}, but "
                                  f"this agent spec expects mode {mode!r}")
        for name in ("vq", "fast"):
            path = Path(meta[name])
            if not path.exists():
                raise CheckpointError(f"{checkpoint}: its {name.upper()} tokenizer {path} is "
                                      "missing (the checkpoint references it by path)")
            if checkpoint_hash(path) != meta[f"{name}_hash"]:
                raise CheckpointError(f"{checkpoint}: the {name.upper()} tokenizer at {path} "
                                      "changed since training (hash mismatch)")
        self.vq, self.fast = VQTokenizer.load(meta["vq"]), FASTTokenizer.load(meta["fast"])
        if self.vq.codebook_size != self.vocab.codebook_size or \
                self.fast.vocab_size != self.vocab.fast_vocab_size:
            raise CheckpointError(f"{checkpoint}: tokenizer sizes do not match the vocabulary")
        self.proprio_range = (np.asarray(meta["proprio_q01"]), np.asarray(meta["proprio_q99"]))
        self.execute = execute or self.fast.chunk
        if not 1 <= self.execute <= self.fast.chunk:
            raise ValueError(f"execute must be in 1..{self.fast.chunk}, got {execute}")
        self.max_action_tokens = max_action_tokens
        # The first token may not be <eoa>: a chunk has at least one FAST token.
        self.first = ActionOnly(self.vocab.action_ids(), self.vocab.size)
        self.processor = ActionOnly([*self.vocab.action_ids(), self.vocab.eoa], self.vocab.size)
        self.fallbacks = 0
        self.last_tokens: list[int] = []
        self.history: list[S.Sequence] = []

    # ---------------------------------------------------------------- episode
    def reset(self, instruction: str, task_info: dict[str, Any] | None = None) -> None:
        text = self.vocab.encode_text(instruction, self.cfg.max_text_tokens)
        self.prefix = S.prefix(self.vocab, text)
        self.cache = DynamicCache()
        with torch.inference_mode():
            self.model(input_ids=torch.tensor([self.prefix.ids]), **{CACHE_KW: self.cache},
                       use_cache=True)
        self.history = []

    def _observation(self, obs: dict[str, np.ndarray]) -> S.Sequence:
        images = [obs[f"{self.cfg.camera}_rgb"]]
        if self.cfg.wrist:
            images.append(obs["eye_in_hand_rgb"])
        codes = self.vq.encode(np.stack(images)).numpy()
        proprio = None
        if self.cfg.proprio:
            proprio = S.bin_proprio(obs["proprio"], *self.proprio_range, self.cfg.proprio_bins)
        return S.observation(self.vocab, codes[0], codes[1] if self.cfg.wrist else None,
                             proprio)

    @torch.inference_mode()
    def generate(self, context: list[int]) -> list[int]:
        """Greedy action tokens after ``prefix + context`` (which ends with ``<boa>``)."""
        extra = self.cache.get_seq_length() - len(self.prefix)
        if extra:  # negative: "remove this many" in both transformers 4.x and 5.x
            self.cache.crop(-extra)
        logits = self.model(input_ids=torch.tensor([context]), **{CACHE_KW: self.cache},
                            use_cache=True).logits[:, -1]
        out: list[int] = []
        for i in range(self.max_action_tokens):
            token = int((self.processor if i else self.first)(None, logits).argmax(-1))
            if token == self.vocab.eoa:
                break
            out.append(token)
            logits = self.model(input_ids=torch.tensor([[token]]), **{CACHE_KW: self.cache},
                                use_cache=True).logits[:, -1]
        return out

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        current = self._observation(obs)
        past = sum(self.history[-(self.cfg.history - 1):], S.Sequence()) \
            if self.cfg.history > 1 else S.Sequence()
        tokens = self.generate((past + current).ids + [self.vocab.boa])
        self.last_tokens = tokens
        chunk, fallbacks = self.fast.decode([self.vocab.to_fast(tokens)])
        self.fallbacks += fallbacks
        self.history.append(current + S.action(self.vocab, self.vocab.to_fast(tokens)))
        self.history = self.history[-max(self.cfg.history - 1, 1):]
        return np.clip(chunk[0, :self.execute], -1.0, 1.0)
