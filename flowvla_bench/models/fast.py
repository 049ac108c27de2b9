"""FAST action tokenizer (Pertsch et al., 2025): scale to [-1, 1] -> DCT -> round -> BPE.

Encoding one chunk of ``T`` steps by ``D`` action dimensions (DESIGN.md, "FAST"):

1. normalise each dimension to [-1, 1] and clip, from ``low``/``high`` fit on the training
   chunks: their range (``normalise="minmax"``, the default) or their 1st and 99th
   quantiles (``"quantile"``, FAST's and DESIGN.md's rule). On LiberoSpatial the quantiles
   clip the expert's initial turn (roll up to -0.35 against a 1st quantile of -0.074); the
   range keeps it, at fewer tokens per chunk (docs/tokenizers.md measures both);
2. DCT-II over time for each dimension (``scipy.fft.dct``, ``norm="ortho"``);
3. ``round(scale * coeff)`` with ``scale = 10``;
4. flatten low frequencies first with the dimensions interleaved: the (T, D) coefficient
   matrix in row-major order, ``c[0, 0..D-1], c[1, 0..D-1], ...``;
5. map each integer ``q`` to the character ``chr(q - min_coeff)``, where ``min_coeff`` is
   the smallest coefficient seen in ``fit``: FAST's own mapping. With the default scale the
   coefficients span about [-32, 32], so every coefficient is one code point below U+0080,
   i.e. exactly one UTF-8 byte; values outside the fitted range are clipped into it;
6. byte-level BPE from HF ``tokenizers`` over that string (vocab 1024 by default, the 256
   byte symbols included). Unlike FAST's ``ByteLevelBPETokenizer`` we turn the GPT-2
   pre-tokenisation regex off (``ByteLevel(use_regex=False)``): the characters are numbers,
   not text, and the regex would split a chunk wherever a coefficient happens to map to a
   space, digit or letter, which blocks merges at arbitrary places.

Decoding inverts every step. A malformed sequence (ids outside the vocabulary, bytes that
are not valid UTF-8, characters outside the fitted range, or a length other than T*D) is
repaired, never raised: bad ids are dropped, bad characters become coefficient 0, and the
coefficients are truncated or zero-padded to T*D. Each repaired chunk counts as one fallback.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import scipy.fft
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers

from flowvla_bench.models.normalise import Normaliser

log = logging.getLogger(__name__)

TOKENIZER_FILE = "tokenizer.json"
STATS_FILE = "fast_stats.json"
FORMAT_VERSION = 2  # 1 named low/high q01/q99 and was always quantile-normalised


@dataclass
class FASTStats:
    """Everything besides the BPE that decoding needs (saved as ``fast_stats.json``)."""

    chunk: int
    dims: int
    scale: float
    low: list[float]
    high: list[float]
    min_coeff: int
    max_coeff: int
    normalise: str = "quantile"
    format_version: int = FORMAT_VERSION

    @classmethod
    def from_json(cls, raw: dict) -> FASTStats:
        if raw.get("format_version") == 1:
            raw = dict(raw, format_version=FORMAT_VERSION)
            raw["low"], raw["high"] = raw.pop("q01", None), raw.pop("q99", None)
        if raw.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"format_version {raw.get('format_version')}, this code reads "
                             f"1 and {FORMAT_VERSION}")
        return cls(**raw)


def action_chunks(actions: np.ndarray, chunk: int, stride: int = 1) -> np.ndarray:
    """(T, D) actions -> (N, chunk, D) windows starting every ``stride`` steps.

    Windows that run past the end repeat the last action (the robot holds still), so every
    step starts a window when ``stride == 1``.
    """
    actions = np.asarray(actions, dtype=np.float64)
    if actions.ndim != 2 or len(actions) == 0:
        raise ValueError(f"actions must have shape (T, D) with T > 0, got {actions.shape}")
    if chunk < 1 or stride < 1:
        raise ValueError(f"chunk and stride must be >= 1, got {chunk}, {stride}")
    padded = np.concatenate([actions, np.repeat(actions[-1:], chunk - 1, axis=0)])
    starts = np.arange(0, len(actions), stride)
    return np.stack([padded[s:s + chunk] for s in starts])


def _check_chunks(chunks: np.ndarray, chunk: int | None = None, dims: int | None = None
                  ) -> np.ndarray:
    chunks = np.asarray(chunks, dtype=np.float64)
    if chunks.ndim != 3:
        raise ValueError(f"action chunks must have shape (N, T, D), got {chunks.shape}")
    if chunk is not None and chunks.shape[1:] != (chunk, dims):
        raise ValueError(f"action chunks must have shape (N, {chunk}, {dims}) for this "
                         f"tokenizer, got {chunks.shape}")
    if not np.isfinite(chunks).all():
        raise ValueError("action chunks contain NaN or inf")
    return chunks


def _new_bpe() -> Tokenizer:
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False)
    tok.decoder = decoders.ByteLevel()
    return tok


class FASTTokenizer:
    """Action chunks (N, T, D) <-> lists of token ids in ``[0, vocab_size)``."""

    def __init__(self, bpe: Tokenizer, stats: FASTStats):
        self.bpe = bpe
        self.stats = stats
        self._low = np.asarray(stats.low, dtype=np.float64)
        self._high = np.asarray(stats.high, dtype=np.float64)
        if self._low.shape != (stats.dims,) or self._high.shape != (stats.dims,):
            raise ValueError(f"stats low/high must have {stats.dims} entries")
        self._span = self._high - self._low
        self._constant = self._span < 1e-8  # a dimension that never moves normalises to 0

    # -- properties the model reads -------------------------------------------------------
    @property
    def vocab_size(self) -> int:
        return self.bpe.get_vocab_size()

    @property
    def chunk(self) -> int:
        return self.stats.chunk

    @property
    def dims(self) -> int:
        return self.stats.dims

    # -- the pipeline, step by step -------------------------------------------------------
    def normalize(self, chunks: np.ndarray) -> np.ndarray:
        span = np.where(self._constant, 1.0, self._span)
        x = 2.0 * (chunks - self._low) / span - 1.0
        return np.where(self._constant, 0.0, np.clip(x, -1.0, 1.0))

    def denormalize(self, x: np.ndarray) -> np.ndarray:
        x = np.clip(x, -1.0, 1.0)
        out = (x + 1.0) / 2.0 * self._span + self._low
        return np.where(self._constant, (self._low + self._high) / 2.0, out)

    def coefficients(self, chunks: np.ndarray) -> np.ndarray:
        """(N, T, D) raw actions -> (N, T*D) integer DCT coefficients, low frequency first."""
        chunks = _check_chunks(chunks, self.chunk, self.dims)
        dct = scipy.fft.dct(self.normalize(chunks), axis=1, norm="ortho")
        return np.rint(self.stats.scale * dct).astype(np.int64).reshape(len(chunks), -1)

    def from_coefficients(self, coeffs: np.ndarray) -> np.ndarray:
        """(N, T*D) integer coefficients -> (N, T, D) raw actions."""
        c = np.asarray(coeffs, dtype=np.float64).reshape(-1, self.chunk, self.dims)
        x = scipy.fft.idct(c / self.stats.scale, axis=1, norm="ortho")
        return self.denormalize(x)

    def _to_string(self, coeffs: np.ndarray) -> str:
        q = np.clip(coeffs, self.stats.min_coeff, self.stats.max_coeff) - self.stats.min_coeff
        return "".join(map(chr, q.tolist()))

    # -- public API -----------------------------------------------------------------------
    def encode(self, chunks: np.ndarray) -> list[list[int]]:
        """Float (N, T, D) raw actions -> one list of token ids per chunk."""
        strings = [self._to_string(c) for c in self.coefficients(chunks)]
        return [e.ids for e in self.bpe.encode_batch(strings)]

    def decode(self, tokens: Iterable[Iterable[int]]) -> tuple[np.ndarray, int]:
        """Token id lists -> ((N, T, D) raw actions, number of chunks that needed fallback)."""
        n_coeff = self.chunk * self.dims
        vocab = self.vocab_size
        lo, hi = self.stats.min_coeff, self.stats.max_coeff
        rows, fallbacks = [], 0
        for ids in tokens:
            ids = [int(i) for i in ids]
            good = [i for i in ids if 0 <= i < vocab]
            bad = len(good) != len(ids)
            text = self.bpe.decode(good, skip_special_tokens=False)
            q = np.array([ord(ch) + lo for ch in text], dtype=np.int64)
            valid = (q >= lo) & (q <= hi)  # U+FFFD (invalid UTF-8) lands outside the range
            bad |= not valid.all() or len(q) != n_coeff
            q = np.where(valid, q, 0)[:n_coeff]
            row = np.zeros(n_coeff, dtype=np.int64)
            row[:len(q)] = q
            rows.append(row)
            fallbacks += int(bad)
        if not rows:
            return np.zeros((0, self.chunk, self.dims)), 0
        if fallbacks:
            log.debug("FAST decode: %d of %d chunks needed the fallback", fallbacks, len(rows))
        return self.from_coefficients(np.stack(rows)), fallbacks

    # -- fitting and files ----------------------------------------------------------------
    @classmethod
    def fit(cls, chunks: np.ndarray, vocab_size: int = 1024, scale: float = 10.0,
            normalise: str = "minmax") -> FASTTokenizer:
        """Normalisation stats and a BPE fit on raw (N, T, D) training chunks."""
        chunks = _check_chunks(chunks)
        if len(chunks) < 2:
            raise ValueError(f"need at least 2 action chunks to fit FAST, got {len(chunks)}")
        if not scale > 0:
            raise ValueError(f"scale must be > 0, got {scale}")
        if vocab_size < 257:
            raise ValueError(f"vocab_size must exceed the 256 byte symbols, got {vocab_size}")
        _, t, d = chunks.shape
        flat = chunks.reshape(-1, d)
        bounds = Normaliser.fit(flat, normalise)
        # Provisional stats give the coefficients; their range fixes the character offset.
        stats = FASTStats(chunk=t, dims=d, scale=float(scale), low=bounds.low.tolist(),
                          high=bounds.high.tolist(), min_coeff=0, max_coeff=0, normalise=normalise)
        coeffs = cls(_new_bpe(), stats).coefficients(chunks)
        stats.min_coeff, stats.max_coeff = int(coeffs.min()), int(coeffs.max())
        tok = cls(_new_bpe(), stats)
        trainer = trainers.BpeTrainer(vocab_size=vocab_size, min_frequency=2,
                                      initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
                                      special_tokens=[], show_progress=False,
                                      max_token_length=10_000)
        tok.bpe.train_from_iterator((tok._to_string(c) for c in coeffs), trainer=trainer,
                                    length=len(coeffs))
        if tok.vocab_size < vocab_size:
            log.info("FAST BPE stopped at %d tokens (asked for %d): no pair left that occurs "
                     "twice", tok.vocab_size, vocab_size)
        return tok

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self.bpe.save(str(path / TOKENIZER_FILE))
        (path / STATS_FILE).write_text(json.dumps(asdict(self.stats), indent=1))

    @classmethod
    def load(cls, path: str | Path) -> FASTTokenizer:
        path = Path(path)
        for name in (TOKENIZER_FILE, STATS_FILE):
            if not (path / name).is_file():
                raise FileNotFoundError(f"{path}: missing {name} (a FAST tokenizer directory "
                                        f"holds {TOKENIZER_FILE} and {STATS_FILE})")
        try:
            stats = FASTStats.from_json(json.loads((path / STATS_FILE).read_text()))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path / STATS_FILE}: bad stats ({exc})") from exc
        return cls(Tokenizer.from_file(str(path / TOKENIZER_FILE)), stats)
