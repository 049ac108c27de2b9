"""The FlowVLA sequence builder and its loss masks: the heart of the method.

Stage 1 (world model, action-free), by mode::

    full          BOS L v0 f0 v1 f1 ... v_T      loss: flows + frames v1..v_T
    no_cot        BOS L v0 v1 ... v_T            loss: frames v1..v_T
    no_flow_loss  BOS L v0 f0 v1 f1 ... v_T      loss: frames v1..v_T (flows are input only)
    grouped       BOS L v0 v1 ... v_T f0 ... f_T-1  loss: flows + frames v1..v_T

Stage 2 (policy), every mode::

    BOS L v0 a0 v1 a1 ...                        loss: action tokens only

Spans: ``L = <bot> words <eot>``, ``v = <boi> codes <eoi>`` (then the wrist image as a
second ``<boi> .. <eoi>`` and ``<bop> proprio <eop>`` when enabled),
``f = <bof> codes <eof>``, ``a = <boa> FAST <eoa>``. A supervised span carries loss on
its body and its end marker, not on its begin marker: the begin marker is fixed by the
layout and is fed, not predicted, at inference. ``weight[i]`` is the loss weight of
predicting ``ids[i]`` from ``ids[:i]`` (flow 1, frame lambda, action 1, else 0).
"""

from __future__ import annotations

from collections.abc import Sequence as Seq
from dataclasses import dataclass, field

import numpy as np

from flowvla_bench.models.flowvla.config import FlowVLAConfig
from flowvla_bench.models.flowvla.vocab import Vocabulary
from flowvla_bench.models.normalise import Normaliser

KINDS = ("special", "text", "frame", "flow", "action", "proprio")

# mode -> (stage-1 span order for n keyframes, whether flow spans carry loss)
LAYOUTS = {
    "interleaved": lambda n: [s for t in range(n) for s in (("frame", t), ("flow", t))][:-1],
    "frames_only": lambda n: [("frame", t) for t in range(n)],
    "grouped": lambda n: [("frame", t) for t in range(n)] + [("flow", t) for t in range(n - 1)],
}
MODES = {
    "full": ("interleaved", True),
    "no_cot": ("frames_only", False),
    "no_flow_loss": ("interleaved", False),
    "grouped": ("grouped", True),
}


@dataclass
class Sequence:
    ids: list[int] = field(default_factory=list)
    kinds: list[int] = field(default_factory=list)  # index into KINDS
    weights: list[float] = field(default_factory=list)  # loss weight of predicting ids[i]

    def __add__(self, other: Sequence) -> Sequence:
        return Sequence(self.ids + other.ids, self.kinds + other.kinds,
                        self.weights + other.weights)

    def __len__(self) -> int:
        return len(self.ids)


def span(begin: int | None, body: list[int], end: int | None, kind: str,
         weight: float = 0.0) -> Sequence:
    """``begin body end``; ``weight`` on the body and end marker, never on ``begin``."""
    head = [] if begin is None else [begin]
    tail = [] if end is None else [end]
    k = KINDS.index(kind)
    return Sequence(head + body + tail, [k] * (len(head) + len(body) + len(tail)),
                    [0.0] * len(head) + [weight] * (len(body) + len(tail)))


def prefix(vocab: Vocabulary, text: list[int]) -> Sequence:
    """``<bos> <bot> words <eot>`` (``text`` already in shared ids), never supervised."""
    return span(None, [vocab.bos], None, "special") + span(vocab.bot, text, vocab.eot, "text")


def observation(vocab: Vocabulary, frame, wrist=None, proprio=None,
                weight: float = 0.0) -> Sequence:
    """One observation v_t: its image(s) (``weight`` on them) and optional proprio bins."""
    out = span(vocab.boi, vocab.visual(frame), vocab.eoi, "frame", weight)
    if wrist is not None:
        out = out + span(vocab.boi, vocab.visual(wrist), vocab.eoi, "frame", weight)
    if proprio is not None:
        out = out + span(vocab.bop, vocab.proprio(proprio), vocab.eop, "proprio")
    return out


def flow(vocab: Vocabulary, codes, weight: float = 0.0) -> Sequence:
    return span(vocab.bof, vocab.visual(codes), vocab.eof, "flow", weight)


def action(vocab: Vocabulary, fast_ids, weight: float = 1.0) -> Sequence:
    return span(vocab.boa, vocab.action(fast_ids), vocab.eoa, "action", weight)


def stage1(vocab: Vocabulary, cfg: FlowVLAConfig, text: list[int], frames: Seq,
           flows: Seq, wrist: Seq | None = None) -> Sequence:
    """World-model sample over keyframes v_0..v_T and flows f_0..f_{T-1}."""
    if len(flows) != len(frames) - 1:
        raise ValueError(f"stage 1 needs one flow per keyframe pair: {len(frames)} frames, "
                         f"{len(flows)} flows")
    layout, flow_loss = MODES[cfg.mode]
    seq = prefix(vocab, text)
    for kind, t in LAYOUTS[layout](len(frames)):
        if kind == "frame":
            w = cfg.frame_loss_weight if t > 0 else 0.0  # v0 is the given context
            seq = seq + observation(vocab, frames[t], None if wrist is None else wrist[t],
                                    weight=w)
        else:
            seq = seq + flow(vocab, flows[t], 1.0 if flow_loss else 0.0)
    return seq


def stage2(vocab: Vocabulary, text: list[int], frames: Seq, actions: Seq,
           wrist: Seq | None = None, proprio: Seq | None = None) -> Sequence:
    """Policy sample ``L v0 a0 v1 a1 ...``: loss on the action tokens only."""
    if len(actions) != len(frames):
        raise ValueError(f"stage 2 needs one action chunk per keyframe: {len(frames)} "
                         f"frames, {len(actions)} chunks")
    seq = prefix(vocab, text)
    for t in range(len(frames)):
        seq = seq + observation(vocab, frames[t], None if wrist is None else wrist[t],
                                None if proprio is None else proprio[t])
        seq = seq + action(vocab, actions[t])
    return seq


def bin_proprio(proprio: np.ndarray, low: np.ndarray, high: np.ndarray, bins: int) -> np.ndarray:
    """Proprio scaled by its dataset 1st/99th quantiles (``low``, ``high``) into ``bins``."""
    # Normaliser keeps a dimension constant in the data at one bin (no division by ~0)
    x = (Normaliser(low, high).normalise(proprio) + 1.0) / 2.0
    return np.clip(np.round(x * (bins - 1)), 0, bins - 1).astype(np.int64)
