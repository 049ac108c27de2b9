"""VQ tokenizer shared by frames and flow maps: shapes, determinism, save/load, training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flowvla_bench.data.flowmap import flow_to_rgb
from flowvla_bench.models.vq import CONFIGS, VQConfig, VQTokenizer, codebook_usage, psnr
from flowvla_bench.models.vq_train import ImageData, TrainConfig, quick_eval, train_vq

# Smaller than "tiny" so the tests stay fast; the same code path.
TEST_CONFIG = dict(name="test", image_size=16, downsample=4, codebook_size=32,
                   channels=(8, 16, 16), latent_dim=16, codebook_dim=4, norm_groups=4,
                   mid_attention=False)


def synthetic_frames(n: int, size: int, seed: int) -> np.ndarray:
    """Flat-coloured backgrounds with one coloured rectangle: easy to learn, not trivial."""
    rng = np.random.default_rng(seed)
    img = np.empty((n, size, size, 3), np.uint8)
    img[:] = rng.integers(40, 200, (n, 1, 1, 3))
    for i in range(n):
        x0, y0 = rng.integers(0, size // 2, 2)
        w, h = rng.integers(size // 4, size // 2, 2)
        img[i, y0:y0 + h, x0:x0 + w] = rng.integers(0, 255, 3)
    return img


def synthetic_flow_maps(n: int, size: int, seed: int) -> np.ndarray:
    """VideoJAM maps of a moving square on a static background."""
    rng = np.random.default_rng(seed)
    flow = np.zeros((n, size, size, 2), np.float32)
    for i in range(n):
        x0, y0 = rng.integers(0, size // 2, 2)
        flow[i, y0:y0 + size // 3, x0:x0 + size // 3] = rng.uniform(-3, 3, 2)
    return flow_to_rgb(flow)


def make(seed: int = 0) -> VQTokenizer:
    torch.manual_seed(seed)
    return VQTokenizer(VQConfig(**TEST_CONFIG))


def test_encode_decode_shapes_and_resizing():
    model = make()
    images = synthetic_frames(3, 40, 0)  # not the tokenizer size: encode resizes
    codes = model.encode(images)
    assert codes.dtype == torch.long and codes.shape == (3, model.tokens_per_image)
    assert model.tokens_per_image == (16 // 4) ** 2
    assert 0 <= int(codes.min()) and int(codes.max()) < model.codebook_size
    out = model.decode(codes)
    assert out.dtype == np.uint8 and out.shape == (3, 16, 16, 3)


def test_encode_is_deterministic_and_leaves_the_model_unchanged():
    model = make()
    model.train()  # encode must not update the EMA codebook even in train mode
    images = synthetic_frames(4, 16, 1)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    a, b = model.encode(images), model.encode(torch.from_numpy(images))
    assert torch.equal(a, b)
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k]), f"encode changed {k}"
    assert model.training, "encode must restore the training flag"


def test_save_load_round_trip_gives_the_same_codes(tmp_path):
    model = make()
    images = synthetic_flow_maps(4, 16, 2)
    model.save(tmp_path / "vq")
    back = VQTokenizer.load(tmp_path / "vq")
    assert back.config == model.config
    assert torch.equal(back.encode(images), model.encode(images))


def test_decode_of_encode_matches_the_training_forward(tmp_path):
    train, held = _data(0), _data(10)
    cfg = TrainConfig(steps=4, batch_size=8, warmup=1, eval_every=4)
    train_vq(VQConfig(**TEST_CONFIG), train, held, tmp_path / "vq", cfg, progress=False)
    model = VQTokenizer.load(tmp_path / "vq")
    images = held.frames[:4]
    with torch.no_grad():
        recon, _, _ = model(model.to_tensor(images))
    np.testing.assert_array_equal(model.decode(model.encode(images)), model.to_images(recon))


def test_decode_rejects_bad_codes():
    model = make()
    with pytest.raises(ValueError, match="code ids must be in"):
        model.decode(torch.full((1, model.tokens_per_image), model.codebook_size))
    with pytest.raises(ValueError, match="shape"):
        model.decode(torch.zeros((1, 3), dtype=torch.long))


def test_config_checks_downsample_against_channel_levels():
    with pytest.raises(ValueError, match="needs 4 channel levels"):
        VQConfig(downsample=8, channels=(16, 32))
    assert CONFIGS["mini"].tokens_per_image == 64


def test_codebook_usage_counts_codes():
    u = codebook_usage(np.array([0, 0, 1, 1]), 8)
    assert u["used_codes"] == 2 and u["perplexity"] == pytest.approx(2.0)


def _data(seed: int) -> ImageData:
    return ImageData(synthetic_frames(64, 16, seed), synthetic_flow_maps(64, 16, seed + 1))


def test_tiny_training_lowers_loss_and_raises_psnr(tmp_path):
    train, held = _data(0), _data(10)
    cfg = TrainConfig(steps=30, batch_size=8, lr=3e-3, warmup=3, eval_every=30, seed=0)
    before = quick_eval(make(0), held)
    result = train_vq(VQConfig(**TEST_CONFIG), train, held, tmp_path / "vq", cfg,
                      progress=False)
    losses = result["losses"]
    assert len(losses) == 30
    first, last = np.mean(losses[:3]), np.mean(losses[-5:])
    assert last < 0.6 * first, f"loss went from {first:.3f} to {last:.3f}"
    after = result["history"][-1]
    assert after["psnr_flow_maps"] > before["psnr_flow_maps"] + 3, (before, after)
    assert after["used_codes_frames"] > 1, "the codebook collapsed to one code"
    # the checkpoint is a loadable tokenizer
    assert VQTokenizer.load(tmp_path / "vq").encode(held.frames[:2]).shape == (2, 16)


def test_resumed_training_matches_an_uninterrupted_run(tmp_path):
    train, held = _data(0), _data(10)
    cfg = TrainConfig(steps=8, batch_size=8, lr=3e-3, warmup=2, eval_every=4, seed=3)
    train_vq(VQConfig(**TEST_CONFIG), train, held, tmp_path / "a", cfg, progress=False)
    train_vq(VQConfig(**TEST_CONFIG), train, held, tmp_path / "b", cfg, progress=False,
             stop_at=4)  # interrupted at the first checkpoint
    train_vq(VQConfig(**TEST_CONFIG), train, held, tmp_path / "b", cfg, progress=False)
    a, b = VQTokenizer.load(tmp_path / "a"), VQTokenizer.load(tmp_path / "b")
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.allclose(va, vb, atol=1e-6), f"resumed run differs at {k}"


def test_psnr_of_identical_images_is_infinite():
    x = synthetic_frames(2, 8, 0)
    assert psnr(x, x) == float("inf")
