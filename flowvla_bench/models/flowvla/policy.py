"""The FlowVLA agent: at each keyframe, encode the frame, append it, generate FAST tokens.

The context is the stage-2 sequence ``BOS L [v a]*(history-1) v_t <boa>``, built with
the same span functions as training. The ``BOS L`` prefix is run once per episode and its
KV cache kept; each ``act`` crops the cache back to the prefix, runs the rest in one
forward pass and decodes greedily token by token. By default (``decoder="lean"``) that
runs through ``LeanLlama``: the checkpoint's own Llama weights in a static KV cache, about
35 torch calls a layer, views included (HF's module stack costs ~3 ms a token in Python
overhead here, ``generate()`` more), with a head that computes only the FAST and ``<eoa>``
logits.
``decoder="hf"`` runs the HF module over ``past_key_values``; both pick the same tokens
(``tests/test_flowvla_policy.py``). ``prefill="bf16"`` runs the context's matmuls in
bfloat16 (see ``LeanLlama``); it may pick other tokens than fp32. ``ActionOnly`` (an HF
``LogitsProcessor``, so ``generate()`` can use it too) allows only FAST tokens and
``<eoa>`` (``<eoa>`` not before ``min_action_tokens``, 1: a chunk has at least one
token). The tokens are
FAST-decoded (which de-normalises them), clipped to the action box, the gripper set to -1 or
+1 by its sign with ``binarize_gripper``, and the first ``execute`` steps are returned for
the runner to run open loop.
"""

from __future__ import annotations

import inspect
import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch
from transformers import DynamicCache, LlamaForCausalLM, LogitsProcessor

from flowvla_bench.models.flowvla import sequence as S
from flowvla_bench.models.flowvla.model import CheckpointError, load_checkpoint, load_tokenizer
from flowvla_bench.models.normalise import executable, gripper_flag
from flowvla_bench.models.proprio import proprio_features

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


PREFILL_DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


class LeanLlama:
    """Inference-only forward of a ``LlamaForCausalLM`` (RMSNorm, RoPE, SwiGLU, no biases)
    over a static KV cache: the same weights and arithmetic as HF's modules, fewer ops.

    ``forward(ids, start)`` runs ``ids`` at positions ``start..`` (attending to the cached
    ``0..start-1``), stores their keys and values, and returns the last position's logits,
    over ``logit_ids`` only if given (the head's other rows are never computed). Cropping
    the cache is just calling with a smaller ``start``.

    ``prefill="bf16"`` runs the matmuls of multi-token calls (the context after each new
    frame) on bfloat16 copies of the weights, as ``torch.autocast`` does in bf16 training:
    the residual stream, norms, RoPE, attention and the KV cache stay fp32. On CPUs with
    AMX those matmuls are faster (``benchmarks/inference_latency.py``); one-row decode
    matmuls stay fp32, where torch's bf16 kernels are slower than fp32 ones.
    """

    def __init__(self, model: LlamaForCausalLM, logit_ids: list[int] | None = None,
                 prefill: str = "fp32"):
        c = model.config
        self.n_heads, self.n_kv = c.num_attention_heads, c.num_key_value_heads
        self.head_dim = getattr(c, "head_dim", None) or c.hidden_size // self.n_heads
        rope = getattr(c, "rope_parameters", None) or getattr(c, "rope_scaling", None) or {}
        if rope.get("rope_type", "default") != "default" or c.hidden_act != "silu" or \
                c.attention_bias or c.mlp_bias or self.n_kv != self.n_heads:
            raise ValueError("LeanLlama covers default RoPE, SiLU, bias-free, full-head Llamas; "
                             "use decoder='hf' for this checkpoint")
        self.eps, self.dim = c.rms_norm_eps, c.hidden_size
        self.max_len = c.max_position_embeddings
        m = model.model
        self.embed = m.embed_tokens.weight.detach()
        self.layers = []
        for layer in m.layers:
            a, f = layer.self_attn, layer.mlp
            self.layers.append((
                layer.input_layernorm.weight.detach(),
                torch.cat([a.q_proj.weight, a.k_proj.weight, a.v_proj.weight]).detach().T
                .contiguous(),
                a.o_proj.weight.detach().T.contiguous(),
                layer.post_attention_layernorm.weight.detach(),
                torch.cat([f.gate_proj.weight, f.up_proj.weight]).detach().T.contiguous(),
                f.down_proj.weight.detach().T.contiguous(),
            ))
        self.norm = m.norm.weight.detach()
        head = model.lm_head.weight.detach()
        self.logit_ids = logit_ids
        self.head = (head if logit_ids is None else head[logit_ids]).T.contiguous()
        inv_freq = m.rotary_emb.inv_freq.detach().float()
        freqs = torch.outer(torch.arange(self.max_len, dtype=torch.float32), inv_freq)
        emb = torch.cat([freqs, freqs], dim=-1)
        scale = float(getattr(m.rotary_emb, "attention_scaling", 1.0))
        cos, sin = emb.cos() * scale, emb.sin() * scale
        # RoPE on q, k and v at once, x * cos + x.roll(half) * sin: the roll times sin is
        # HF's rotate_half(x) * sin with the sign folded into sin, and v's rows (cos 1,
        # sin 0) leave v as it was. Decoding one token is bound by the count of ops.
        self.half = self.head_dim // 2
        signed = torch.cat([-sin[:, :self.half], sin[:, self.half:]], dim=-1)
        self.cos = torch.stack([cos, cos, torch.ones_like(cos)])  # (3, max_len, head_dim)
        self.sin = torch.stack([signed, signed, torch.zeros_like(sin)])
        # a layer's keys and values side by side, so that one write stores both
        self.kv_cache = torch.zeros((len(self.layers), self.n_heads, 2, self.max_len,
                                     self.head_dim), dtype=self.embed.dtype)
        self.ff = self.layers[0][5].shape[0]
        self.scale = self.head_dim ** -0.5
        if prefill not in PREFILL_DTYPES:
            raise ValueError(f"prefill must be one of {list(PREFILL_DTYPES)}, got {prefill!r}")
        low = PREFILL_DTYPES[prefill]
        self.prefill_layers = [(w_in, w_qkv.to(low), w_o.to(low), w_post, w_gu.to(low),
                                w_down.to(low))
                               for w_in, w_qkv, w_o, w_post, w_gu, w_down in self.layers]
        self.prefill_head = self.head.to(low)

    @torch.inference_mode()
    def forward(self, ids: list[int], start: int) -> torch.Tensor:
        n = len(ids)
        end = start + n
        if end > self.max_len:
            raise ValueError(f"context of {end} tokens exceeds max_positions {self.max_len}")
        d, nh, hd, ff, rms = self.dim, self.n_heads, self.head_dim, self.ff, \
            torch.nn.functional.rms_norm
        if n == 1:
            x, layers, head = self.embed[ids[0]:ids[0] + 1], self.layers, self.head
        else:
            x, layers, head = self.embed[torch.tensor(ids)], self.prefill_layers, \
                self.prefill_head

        def project(x: torch.Tensor, y: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
            """x + y @ w, with y cast to w's dtype; a bf16 product promotes back to fp32"""
            return torch.addmm(x, y, w) if w.dtype == x.dtype else x + y.to(w.dtype) @ w

        cos, sin = self.cos[:, start:end], self.sin[:, start:end]
        # causal: the token at start + i sees the cache up to start + i
        mask = torch.full((n, end), float("-inf")).triu_(start + 1).expand(nh, n, end)
        for i, (w_in, w_qkv, w_o, w_post, w_gu, w_down) in enumerate(layers):
            y = rms(x, (d,), w_in, self.eps).to(w_qkv.dtype)
            qkv = (y @ w_qkv).view(n, 3, nh, hd).permute(2, 1, 0, 3)  # (nh, 3, n, hd)
            qkv = qkv * cos + qkv.roll(self.half, -1) * sin
            cache = self.kv_cache[i]
            cache[:, :, start:end] = qkv[:, 1:]
            scores = torch.baddbmm(mask, qkv[:, 0], cache[:, 0, :end].transpose(1, 2),
                                   alpha=self.scale)
            att = torch.softmax(scores, dim=-1) @ cache[:, 1, :end]  # (nh, n, hd)
            x = project(x, att.transpose(0, 1).reshape(n, d), w_o)
            gate_up = rms(x, (d,), w_post, self.eps).to(w_gu.dtype) @ w_gu
            x = project(x, torch.nn.functional.silu(gate_up[:, :ff]) * gate_up[:, ff:], w_down)
        y = rms(x[-1:], (d,), self.norm, self.eps)
        return (y.to(head.dtype) @ head).float()  # (1, len(logit_ids))


class FlowVLAPolicy:
    """Agent interface (``reset``/``act``) over a stage-2 FlowVLA checkpoint directory."""

    observation = "rgb"

    def __init__(self, checkpoint: Path | None = None, mode: str | None = None,
                 execute: int | None = None, max_action_tokens: int = 64,
                 threads: int | None = 1, decoder: str = "lean", prefill: str = "fp32",
                 binarize_gripper: bool = False):
        if checkpoint is None:
            raise ValueError("the FlowVLA agent needs a checkpoint: a stage-2 checkpoint "
                             "directory (flowvla-bench train --stage 2 ... writes <out>/last)")
        if decoder not in ("lean", "hf"):
            raise ValueError(f"decoder must be 'lean' or 'hf', got {decoder!r}")
        if prefill != "fp32" and decoder != "lean":
            raise ValueError(f"prefill={prefill!r} needs decoder='lean'")
        if threads:
            torch.set_num_threads(threads)
        self.model, self.cfg, self.vocab, data = load_checkpoint(checkpoint)
        # the lean head computes only the logits decoding can pick: FAST tokens and <eoa>
        self.allowed = sorted([*self.vocab.action_ids(), self.vocab.eoa])
        self.lean = LeanLlama(self.model, self.allowed, prefill) if decoder == "lean" else None
        meta = data["meta"]
        if data["stage"] != 2:
            raise CheckpointError(f"{checkpoint}: a stage-{data['stage']} checkpoint; the "
                                  "agent needs a stage-2 (policy) checkpoint")
        trained_mode = meta.get("init_mode", self.cfg.mode)
        if mode is not None and trained_mode != mode:
            raise CheckpointError(f"{checkpoint}: pre-trained in mode {trained_mode!r}, but "
                                  f"this agent spec expects mode {mode!r}")
        self.vq = load_tokenizer(checkpoint, meta, "vq")
        self.fast = load_tokenizer(checkpoint, meta, "fast")
        if self.vq.codebook_size != self.vocab.codebook_size or \
                self.fast.vocab_size != self.vocab.fast_vocab_size:
            raise CheckpointError(f"{checkpoint}: tokenizer sizes do not match the vocabulary")
        self.proprio_range = (np.asarray(meta["proprio_q01"]), np.asarray(meta["proprio_q99"]))
        self.cameras = (self.cfg.camera, *(("eye_in_hand",) if self.cfg.wrist and
                                           self.cfg.camera != "eye_in_hand" else ()))
        self.execute = execute or self.fast.chunk
        if not 1 <= self.execute <= self.fast.chunk:
            raise ValueError(f"execute must be in 1..{self.fast.chunk}, got {execute}")
        self.max_action_tokens = max_action_tokens
        self.binarize_gripper = gripper_flag(binarize_gripper)
        # <eoa> may not come before min_action_tokens: a chunk has at least one FAST token.
        self.min_action_tokens = 1
        self.no_eoa = ActionOnly(self.vocab.action_ids(), self.vocab.size)
        self.processor = ActionOnly([*self.vocab.action_ids(), self.vocab.eoa], self.vocab.size)
        self.fallbacks = 0
        self.last_tokens: list[int] = []
        self.history: list[S.Sequence] = []

    # ---------------------------------------------------------------- episode
    def reset(self, instruction: str, task_info: dict[str, Any] | None = None) -> None:
        text = self.vocab.encode_text(instruction, self.cfg.max_text_tokens)
        self.prefix = S.prefix(self.vocab, text)
        self.history = []
        if self.lean is not None:
            self.lean.forward(self.prefix.ids, 0)
            return
        self.cache = DynamicCache()
        with torch.inference_mode():
            self.model(input_ids=torch.tensor([self.prefix.ids]), **{CACHE_KW: self.cache},
                       use_cache=True)

    def _observation(self, obs: dict[str, np.ndarray]) -> S.Sequence:
        images = [obs[f"{self.cfg.camera}_rgb"]]
        if self.cfg.wrist:
            images.append(obs["eye_in_hand_rgb"])
        codes = self.vq.encode(np.stack(images)).numpy()
        proprio = None
        if self.cfg.proprio:
            features = proprio_features(np.asarray(obs["proprio"])[None], self.cfg.proprio_rep)
            proprio = S.bin_proprio(features[0], *self.proprio_range, self.cfg.proprio_bins)
        return S.observation(self.vocab, codes[0], codes[1] if self.cfg.wrist else None,
                             proprio)

    @torch.inference_mode()
    def generate(self, context: list[int]) -> list[int]:
        """Greedy action tokens after ``prefix + context`` (which ends with ``<boa>``)."""
        if self.lean is not None:
            pos = len(self.prefix)
            eoa = self.allowed.index(self.vocab.eoa)

            def step(ids: list[int]) -> torch.Tensor:
                nonlocal pos
                logits = self.lean.forward(ids, pos)
                pos += len(ids)
                return logits

            def pick(logits: torch.Tensor, eoa_allowed: bool) -> int:
                if not eoa_allowed:
                    logits[0, eoa] = float("-inf")
                return self.allowed[int(logits.argmax())]
        else:
            extra = self.cache.get_seq_length() - len(self.prefix)
            if extra:  # negative: "remove this many" in both transformers 4.x and 5.x
                self.cache.crop(-extra)

            def step(ids: list[int]) -> torch.Tensor:
                return self.model(input_ids=torch.tensor([ids]), **{CACHE_KW: self.cache},
                                  use_cache=True).logits[:, -1]

            def pick(logits: torch.Tensor, eoa_allowed: bool) -> int:
                processor = self.processor if eoa_allowed else self.no_eoa
                return int(processor(None, logits).argmax(-1))
        logits = step(context)
        out: list[int] = []
        for i in range(self.max_action_tokens):
            token = pick(logits, i >= self.min_action_tokens)
            if token == self.vocab.eoa:
                break
            out.append(token)
            if i + 1 < self.max_action_tokens:  # the last token's logits are never read
                logits = step([token])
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
        return executable(chunk[0], self.execute, self.binarize_gripper)
