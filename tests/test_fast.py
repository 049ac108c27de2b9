"""FAST action tokenizer: round trip on smooth chunks, fallback on garbage, save -> load."""

from __future__ import annotations

import numpy as np
import pytest

from flowvla_bench.models.fast import FASTTokenizer, action_chunks

T, D = 10, 7


def smooth_chunks(n: int, seed: int) -> np.ndarray:
    """Low-frequency sinusoids per dimension plus a binary gripper, like expert actions."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)[None, :, None] / T
    freq = rng.uniform(0.1, 1.0, (n, 1, D))
    phase = rng.uniform(0, 2 * np.pi, (n, 1, D))
    amp = rng.uniform(0.2, 0.8, (n, 1, D))
    x = amp * np.sin(2 * np.pi * freq * t + phase)
    x[..., -1] = np.where(rng.random((n, 1)) < 0.5, -1.0, 1.0)  # gripper holds per chunk
    return x


@pytest.fixture(scope="module")
def tok() -> FASTTokenizer:
    return FASTTokenizer.fit(smooth_chunks(3000, 0), vocab_size=512)


def test_round_trip_error_is_within_the_dct_rounding_bound(tok):
    x = smooth_chunks(300, 1)
    ids = tok.encode(x)
    assert all(0 <= i < tok.vocab_size for row in ids for i in row)
    rec, fallbacks = tok.decode(ids)
    assert fallbacks == 0, "well-formed tokens must not need the fallback"
    assert rec.shape == x.shape
    # Target: the chunk after quantile clipping (FAST clips to the 1st/99th quantiles).
    target = tok.denormalize(tok.normalize(x))
    # Rounding moves each ortho-DCT coefficient by <= 0.5/scale, so the L2 error of one
    # dimension's T samples is <= sqrt(T) * 0.5/scale in normalised units.
    bound = np.sqrt(T) * 0.5 / tok.stats.scale * (np.array(tok.stats.high)
                                                   - np.array(tok.stats.low)) / 2
    err = np.abs(rec - target)
    assert (err.max(axis=(0, 1)) <= bound + 1e-9).all(), f"max error {err.max((0, 1))} > {bound}"
    assert err.mean() < 0.02, f"mean abs error {err.mean():.4f} too large for smooth chunks"


def test_bpe_compresses_smooth_chunks_below_one_token_per_value(tok):
    ids = tok.encode(smooth_chunks(300, 2))
    mean_tokens = np.mean([len(i) for i in ids])
    assert mean_tokens < T * D / 2, f"{mean_tokens:.1f} tokens per chunk of {T * D} values"


def test_garbage_tokens_fall_back_and_are_counted_never_raised(tok):
    good = tok.encode(smooth_chunks(1, 3))[0]
    garbage = [[tok.vocab_size + 5, -1], [], good * 3, good[:-1] + [tok.vocab_size]]
    rec, fallbacks = tok.decode([good, *garbage])
    assert rec.shape == (5, T, D)
    assert np.isfinite(rec).all()
    assert fallbacks == len(garbage), f"expected {len(garbage)} fallbacks, got {fallbacks}"
    low, high = np.array(tok.stats.low), np.array(tok.stats.high)
    assert (rec >= low - 1e-9).all() and (rec <= high + 1e-9).all()
    # empty tokens -> all coefficients zero -> the middle of each dimension's range
    np.testing.assert_allclose(rec[2], np.broadcast_to((low + high) / 2, (T, D)), atol=1e-9)


def test_random_token_strings_never_raise(tok):
    rng = np.random.default_rng(4)
    tokens = [rng.integers(-10, tok.vocab_size + 10, rng.integers(0, 40)).tolist()
              for _ in range(200)]
    rec, fallbacks = tok.decode(tokens)
    assert rec.shape == (200, T, D) and np.isfinite(rec).all()
    assert 0 < fallbacks <= 200


def test_save_load_identity(tok, tmp_path):
    tok.save(tmp_path / "fast")
    assert (tmp_path / "fast" / "tokenizer.json").is_file()
    back = FASTTokenizer.load(tmp_path / "fast")
    x = smooth_chunks(50, 5)
    assert back.stats == tok.stats
    assert back.vocab_size == tok.vocab_size and back.chunk == T and back.dims == D
    assert back.encode(x) == tok.encode(x)
    np.testing.assert_array_equal(back.decode(tok.encode(x))[0], tok.decode(tok.encode(x))[0])


def test_load_names_missing_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="tokenizer.json"):
        FASTTokenizer.load(tmp_path)


def test_constant_dimension_decodes_to_its_value():
    x = smooth_chunks(200, 6)
    x[..., 3] = 0.25
    tok = FASTTokenizer.fit(x, vocab_size=300)
    rec, fallbacks = tok.decode(tok.encode(x[:10]))
    assert fallbacks == 0
    np.testing.assert_allclose(rec[..., 3], 0.25)


def test_encode_rejects_wrong_shape(tok):
    with pytest.raises(ValueError, match=r"\(N, 10, 7\)"):
        tok.encode(np.zeros((2, 5, 7)))


def test_action_chunks_pad_the_tail_with_the_last_action():
    a = np.arange(12, dtype=float).reshape(6, 2)
    c = action_chunks(a, chunk=4, stride=2)
    assert c.shape == (3, 4, 2)
    np.testing.assert_array_equal(c[-1], [[8, 9], [10, 11], [10, 11], [10, 11]])


def test_minmax_keeps_the_rare_large_command_that_quantile_clips():
    x = smooth_chunks(500, 7) * 0.1
    x[:3, :2, 3] = 0.9  # an initial turn in 3 of 500 chunks: beyond the 99th quantile
    errs = {}
    for rule in ("quantile", "minmax"):
        tok = FASTTokenizer.fit(x, vocab_size=300, normalise=rule)
        assert tok.stats.normalise == rule
        errs[rule] = np.abs(tok.decode(tok.encode(x[:3]))[0][:, :2, 3] - 0.9).max()
    assert errs["quantile"] > 0.5, errs  # clipped to about 0.1
    assert errs["minmax"] < 0.15, errs  # only DCT rounding is left


def test_format_1_stats_load_as_quantile(tmp_path):
    import json
    tok = FASTTokenizer.fit(smooth_chunks(300, 9), vocab_size=300, normalise="quantile")
    tok.save(tmp_path / "fast")
    path = tmp_path / "fast" / "fast_stats.json"
    raw = json.loads(path.read_text())
    raw["q01"], raw["q99"] = raw.pop("low"), raw.pop("high")
    del raw["normalise"]
    raw["format_version"] = 1
    path.write_text(json.dumps(raw))
    back = FASTTokenizer.load(tmp_path / "fast")
    assert back.stats == tok.stats and back.stats.normalise == "quantile"
    raw["format_version"] = 7
    path.write_text(json.dumps(raw))
    with pytest.raises(ValueError, match="format_version 7"):
        FASTTokenizer.load(tmp_path / "fast")


def test_unknown_normalise_rule_is_named():
    with pytest.raises(ValueError, match="minmax"):
        FASTTokenizer.fit(smooth_chunks(50, 8), vocab_size=300, normalise="range")
