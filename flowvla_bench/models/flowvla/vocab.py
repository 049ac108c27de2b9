"""The shared FlowVLA vocabulary: one id space for specials, text, visual codes, FAST, proprio.

    [ specials | text words | visual codes (frames AND flow maps) | FAST tokens | proprio bins ]

Frames and flow maps use the *same* visual block (the paper's shared VQ tokenizer); only
the span markers (BOI/EOI vs BOF/EOF) tell them apart. Text is a word-level tokenizer
(HF ``tokenizers`` WordLevel, lower-cased, split on whitespace and punctuation) fitted on
the suite's instructions; unseen words map to ``[UNK]``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tokenizers import Tokenizer, normalizers, pre_tokenizers
from tokenizers.models import WordLevel
from tokenizers.trainers import WordLevelTrainer

# The order is part of the checkpoint format: never reorder, only append.
SPECIALS = ("<pad>", "<bos>", "<eos>", "<bot>", "<eot>", "<boi>", "<eoi>", "<bof>", "<eof>",
            "<boa>", "<eoa>", "<bop>", "<eop>")
UNK = "[UNK]"


def fit_text_tokenizer(instructions: list[str]) -> Tokenizer:
    """A word-level tokenizer over every word of ``instructions`` (plus ``[UNK]``).

    Repeats are dropped first (the first of each kept, in order): word ids follow word
    counts, so a task given as two demo files would otherwise renumber the words."""
    tok = Tokenizer(WordLevel(unk_token=UNK))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.train_from_iterator(list(dict.fromkeys(instructions)),
                            WordLevelTrainer(special_tokens=[UNK], min_frequency=1))
    return tok


@dataclass
class Vocabulary:
    text: Tokenizer
    codebook_size: int
    fast_vocab_size: int
    proprio_bins: int = 256

    def __post_init__(self) -> None:
        self.special = {name.strip("<>"): i for i, name in enumerate(SPECIALS)}
        self.text_offset = len(SPECIALS)
        self.visual_offset = self.text_offset + self.text.get_vocab_size()
        self.action_offset = self.visual_offset + self.codebook_size
        self.proprio_offset = self.action_offset + self.fast_vocab_size
        self.size = self.proprio_offset + self.proprio_bins

    def __getattr__(self, name: str) -> int:  # vocab.boi, vocab.eoa, ...
        special = self.__dict__.get("special", {})
        if name in special:
            return special[name]
        raise AttributeError(name)

    # --- local ids -> shared ids
    def encode_text(self, instruction: str, max_tokens: int) -> list[int]:
        ids = self.text.encode(instruction).ids[:max_tokens]
        return [self.text_offset + i for i in ids]

    def visual(self, codes) -> list[int]:
        codes = np.asarray(codes, dtype=np.int64).ravel()
        if codes.size and (codes.min() < 0 or codes.max() >= self.codebook_size):
            raise ValueError(f"visual codes must be in [0, {self.codebook_size}), got "
                             f"[{codes.min()}, {codes.max()}]")
        return (codes + self.visual_offset).tolist()

    def action(self, fast_ids) -> list[int]:
        ids = np.asarray(fast_ids, dtype=np.int64).ravel()
        if ids.size and (ids.min() < 0 or ids.max() >= self.fast_vocab_size):
            raise ValueError(f"FAST ids must be in [0, {self.fast_vocab_size}), got "
                             f"[{ids.min()}, {ids.max()}]")
        return (ids + self.action_offset).tolist()

    def proprio(self, bins) -> list[int]:
        return (np.asarray(bins, dtype=np.int64).ravel() + self.proprio_offset).tolist()

    # --- shared ids -> local ids
    def action_ids(self) -> range:
        return range(self.action_offset, self.proprio_offset)

    def to_fast(self, ids) -> list[int]:
        return [i - self.action_offset for i in ids if i in self.action_ids()]

    def to_visual(self, ids) -> np.ndarray:
        ids = np.asarray(ids, dtype=np.int64)
        return ids - self.visual_offset

    # --- files
    def to_dict(self) -> dict:
        return {"specials": list(SPECIALS), "text_tokenizer": json.loads(self.text.to_str()),
                "codebook_size": self.codebook_size, "fast_vocab_size": self.fast_vocab_size,
                "proprio_bins": self.proprio_bins, "size": self.size}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict()))

    @staticmethod
    def load(path: str | Path) -> Vocabulary:
        data = json.loads(Path(path).read_text())
        if tuple(data.get("specials", ())) != SPECIALS:
            raise ValueError(f"{path}: special tokens {data.get('specials')} do not match this "
                             f"version's {list(SPECIALS)}")
        vocab = Vocabulary(Tokenizer.from_str(json.dumps(data["text_tokenizer"])),
                           data["codebook_size"], data["fast_vocab_size"], data["proprio_bins"])
        if vocab.size != data["size"]:
            raise ValueError(f"{path}: vocabulary size {vocab.size} != stored {data['size']}")
        return vocab
