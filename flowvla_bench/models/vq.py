"""The VQ image tokenizer shared by RGB frames and VideoJAM flow maps (one model, as in the paper).

A VQ-GAN-style autoencoder: image -> conv encoder -> ``(H/d) x (W/d)`` latent grid ->
nearest codebook entry per cell -> conv decoder -> image. The token of a cell is its code
index; tokens are read row-major.

Why these libraries:

- **Encoder / decoder:** diffusers' ``Encoder`` and ``Decoder`` (``diffusers.models.
  autoencoders.vae``), the ResNet + mid-attention stacks of its ``VQModel`` (the taming
  VQ-GAN layout). Well kept, and pure Python on torch.
- **Quantiser:** ``vector-quantize-pytorch``'s ``VectorQuantize``, not ``VQModel``'s own
  ``VectorQuantizer``. Ours trains on a few thousand images on a CPU, where a plain
  gradient-updated codebook collapses to a few codes; this one gives EMA codebook updates,
  k-means initialisation and dead-code restarts, plus a low-dimensional (factorised) code
  lookup, which together keep most of the codebook in use.

Nothing here is written by hand except the glue: config, resizing, save/load.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from diffusers.models.autoencoders.vae import Decoder, Encoder
from safetensors.torch import load_file, save_file
from vector_quantize_pytorch import VectorQuantize

WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"


@dataclass
class VQConfig:
    """Sizes of the tokenizer. ``downsample`` must be ``2 ** (len(channels) - 1)``."""

    name: str = "custom"
    image_size: int = 64
    downsample: int = 8
    codebook_size: int = 512
    channels: tuple[int, ...] = (16, 32, 64, 64)  # one entry per resolution level
    layers_per_block: int = 1
    latent_dim: int = 32  # encoder output channels per cell
    codebook_dim: int = 8  # factorised lookup: codes live in this smaller space
    norm_groups: int = 8
    mid_attention: bool = True
    commitment_weight: float = 0.25
    ema_decay: float = 0.9
    # codes whose EMA cluster size falls below this share of the mean are restarted from
    # encoder outputs of the current batch
    dead_code_ratio: float = 0.1
    kmeans_init: bool = True

    def __post_init__(self):
        self.channels = tuple(int(c) for c in self.channels)
        if self.downsample < 1 or self.downsample & (self.downsample - 1):
            raise ValueError(f"downsample must be a power of 2, got {self.downsample}")
        want = int(math.log2(self.downsample)) + 1
        if len(self.channels) != want:
            raise ValueError(f"downsample {self.downsample} needs {want} channel levels "
                             f"(one per resolution), got channels={self.channels}")
        if self.image_size % self.downsample:
            raise ValueError(f"image_size {self.image_size} is not a multiple of downsample "
                             f"{self.downsample}")
        bad = [c for c in self.channels if c % self.norm_groups]
        if bad:
            raise ValueError(f"channels {bad} are not multiples of norm_groups "
                             f"{self.norm_groups}")
        if self.codebook_size < 2:
            raise ValueError(f"codebook_size must be >= 2, got {self.codebook_size}")

    @property
    def grid(self) -> int:
        return self.image_size // self.downsample

    @property
    def tokens_per_image(self) -> int:
        return self.grid ** 2


# tiny: CI (a couple of minutes); mini: the CPU benchmark (64 tokens per image, see
# docs/tokenizers.md for the measurements behind it); base: GPU-sized, LIBERO's 128x128
# cameras at 16x16 = 256 tokens with an 8192-entry codebook.
CONFIGS: dict[str, VQConfig] = {
    "tiny": VQConfig(name="tiny", image_size=32, downsample=4, codebook_size=128,
                     channels=(16, 32, 32), latent_dim=32, codebook_dim=8, norm_groups=8,
                     mid_attention=False),
    "mini": VQConfig(name="mini"),
    "base": VQConfig(name="base", image_size=128, downsample=8, codebook_size=8192,
                     channels=(128, 128, 256, 512), layers_per_block=2, latent_dim=256,
                     codebook_dim=32, norm_groups=32),
}


def get_config(name: str) -> VQConfig:
    if name not in CONFIGS:
        raise ValueError(f"unknown VQ config {name!r}; valid: {', '.join(CONFIGS)}")
    return VQConfig(**asdict(CONFIGS[name]))


def resize_images(images: np.ndarray, size: int) -> np.ndarray:
    """uint8 (N, H, W, 3) -> (N, size, size, 3); area filter when shrinking."""
    if images.shape[1:3] == (size, size):
        return images
    interp = cv2.INTER_AREA if images.shape[1] > size else cv2.INTER_LINEAR
    return np.stack([cv2.resize(im, (size, size), interpolation=interp) for im in images])


class VQTokenizer(torch.nn.Module):
    """uint8 images (frames or flow maps) <-> code grids, one shared codebook."""

    def __init__(self, config: VQConfig):
        super().__init__()
        self.config = config
        c = config
        n = len(c.channels)
        self.encoder = Encoder(in_channels=3, out_channels=c.latent_dim,
                               down_block_types=("DownEncoderBlock2D",) * n,
                               block_out_channels=c.channels, layers_per_block=c.layers_per_block,
                               norm_num_groups=c.norm_groups, double_z=False,
                               mid_block_add_attention=c.mid_attention)
        self.quantizer = VectorQuantize(dim=c.latent_dim, codebook_size=c.codebook_size,
                                        codebook_dim=c.codebook_dim, decay=c.ema_decay,
                                        commitment_weight=c.commitment_weight,
                                        kmeans_init=c.kmeans_init, kmeans_iters=10,
                                        dead_code_threshold_ratio=c.dead_code_ratio,
                                        accept_image_fmap=True)
        self.decoder = Decoder(in_channels=c.latent_dim, out_channels=3,
                               up_block_types=("UpDecoderBlock2D",) * n,
                               block_out_channels=c.channels, layers_per_block=c.layers_per_block,
                               norm_num_groups=c.norm_groups,
                               mid_block_add_attention=c.mid_attention)

    @property
    def codebook_size(self) -> int:
        return self.config.codebook_size

    @property
    def tokens_per_image(self) -> int:
        return self.config.tokens_per_image

    # -- tensors in [-1, 1], (N, 3, S, S) -------------------------------------------------
    def to_tensor(self, images: np.ndarray | torch.Tensor) -> torch.Tensor:
        """uint8 (N, H, W, 3) -> float (N, 3, S, S) in [-1, 1], resized to ``image_size``."""
        if isinstance(images, torch.Tensor):
            images = images.detach().cpu().numpy()
        images = np.asarray(images)
        if images.ndim == 3:
            images = images[None]
        if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
            raise ValueError(f"images must be uint8 of shape (N, H, W, 3), got {images.dtype} "
                             f"{images.shape}")
        images = resize_images(images, self.config.image_size)
        x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float()
        dev = next(self.parameters()).device
        return (x / 127.5 - 1.0).to(dev)

    @staticmethod
    def to_images(x: torch.Tensor) -> np.ndarray:
        """float (N, 3, S, S) in [-1, 1] -> uint8 (N, S, S, 3)."""
        x = ((x.clamp(-1, 1) + 1.0) * 127.5).round().to(torch.uint8)
        return x.permute(0, 2, 3, 1).cpu().numpy()

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """x (N, 3, S, S) -> (reconstruction, codes (N, g, g), commitment loss)."""
        z = self.encoder(x)
        q, codes, commit = self.quantizer(z)
        return self.decoder(q), codes, commit.sum()

    def codes_to_latent(self, codes: torch.Tensor) -> torch.Tensor:
        g = self.config.grid
        # with accept_image_fmap, (N, g, g) ids give the (N, C, g, g) map forward() quantises to
        return self.quantizer.get_output_from_indices(codes.reshape(len(codes), g, g))

    # -- public API -----------------------------------------------------------------------
    @torch.no_grad()
    def encode(self, images: np.ndarray | torch.Tensor) -> torch.LongTensor:
        """uint8 (N, H, W, 3) -> (N, tokens_per_image) code ids, row-major."""
        was = self.training
        # eval: no EMA update or code restarts; and an untrained codebook must not k-means
        # initialise itself from whatever is being encoded, so encode is a pure function
        codebook = self.quantizer._codebook
        initted = codebook.initted.clone()
        if was:  # walking the module tree costs about as much as a small image's encoding
            self.eval()
        try:
            codebook.initted.fill_(True)
            z = self.encoder(self.to_tensor(images))
            _, codes, _ = self.quantizer(z)
        finally:
            codebook.initted.copy_(initted)
            if was:
                self.train()
        return codes.reshape(len(codes), -1).long()

    @torch.no_grad()
    def decode(self, codes: torch.LongTensor) -> np.ndarray:
        """(N, tokens_per_image) code ids -> uint8 (N, S, S, 3)."""
        codes = torch.as_tensor(codes, dtype=torch.long, device=next(self.parameters()).device)
        if codes.ndim != 2 or codes.shape[1] != self.tokens_per_image:
            raise ValueError(f"codes must have shape (N, {self.tokens_per_image}), got "
                             f"{tuple(codes.shape)}")
        if len(codes) and (codes.min() < 0 or codes.max() >= self.codebook_size):
            raise ValueError(f"code ids must be in [0, {self.codebook_size}), got "
                             f"[{int(codes.min())}, {int(codes.max())}]")
        was = self.training
        self.eval()
        try:
            x = self.decoder(self.codes_to_latent(codes))
        finally:
            self.train(was)
        return self.to_images(x)

    def save(self, path: str | Path, extra: dict | None = None) -> None:
        """A directory holding ``model.safetensors`` and ``config.json`` (+ ``extra`` keys)."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        save_file(state, str(path / WEIGHTS_FILE))
        meta = {"config": asdict(self.config), **(extra or {})}
        (path / CONFIG_FILE).write_text(json.dumps(meta, indent=1))

    @classmethod
    def load(cls, path: str | Path) -> VQTokenizer:
        path = Path(path)
        for name in (WEIGHTS_FILE, CONFIG_FILE):
            if not (path / name).is_file():
                raise FileNotFoundError(f"{path}: missing {name} (a VQ checkpoint directory "
                                        f"holds {WEIGHTS_FILE} and {CONFIG_FILE})")
        raw = json.loads((path / CONFIG_FILE).read_text()).get("config")
        known = {f.name for f in fields(VQConfig)}
        if not isinstance(raw, dict) or set(raw) - known:
            raise ValueError(f"{path / CONFIG_FILE}: 'config' must be a dict of VQConfig "
                             f"fields ({', '.join(sorted(known))})")
        model = cls(VQConfig(**raw))
        state = load_file(str(path / WEIGHTS_FILE))
        missing, unexpected = model.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise ValueError(f"{path / WEIGHTS_FILE} does not match its config: missing "
                             f"{missing[:5]}, unexpected {unexpected[:5]}")
        model.eval()
        return model


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio (dB) of two uint8 image stacks, over all pixels."""
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0 ** 2 / mse))


def codebook_usage(codes: torch.Tensor | np.ndarray, codebook_size: int) -> dict[str, float]:
    """Perplexity (exp of the code entropy) and the number of distinct codes used."""
    counts = np.bincount(np.asarray(codes).ravel(), minlength=codebook_size).astype(np.float64)
    p = counts[counts > 0] / counts.sum()
    return {"perplexity": float(np.exp(-(p * np.log(p)).sum())), "used_codes": int(len(p)),
            "usage_fraction": float(len(p) / codebook_size)}


def reconstruction_loss(recon: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """L1 + MSE in [-1, 1] space: L1 keeps edges sharp, MSE is what PSNR measures."""
    return F.l1_loss(recon, x) + F.mse_loss(recon, x)
