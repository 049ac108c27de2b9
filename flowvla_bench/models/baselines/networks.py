"""The two baseline networks over one observation encoder.

Both take a batch of tensors (``agentview``/``wrist`` images in [0, 1] as (B, 3, H, W),
``proprio`` (B, P) features (``models/proprio.py``) and ``actions`` (B, chunk, 7)
normalised to [-1, 1], and the language as
``instruction`` (B,) indices into the table below or ``lang`` (B, 384) vectors). Calling
the network gives the training loss (so DDP sees a forward); ``predict`` gives a chunk in
the normalised action space.

- ``BCNet``: ResNet-18 features -> MLP -> the whole chunk at once, L1 loss.
- ``DiffusionNet``: Diffusion Policy (Chi et al., 2023): a 1D temporal U-Net over the
  action chunk, FiLM-conditioned on the diffusion step and the observation features; DDPM
  noise (``diffusers.DDPMScheduler``) and an epsilon-prediction MSE loss for training,
  ``diffusers.DDIMScheduler`` with ``inference_steps`` steps for sampling.

Each network holds ``instruction_table``: the language vectors of the training
instructions (a frozen buffer of MiniLM embeddings, or a learned ``nn.Parameter``); a
centred MiniLM network also holds ``language_mean``, the mean it subtracts.
"""

from __future__ import annotations

import abc
import math

import torch
import torch.nn.functional as F
from torch import nn

from flowvla_bench.models.baselines.config import LANGUAGE_DIM, BaselineConfig
from flowvla_bench.models.baselines.encoders import ObservationEncoder, random_shift
from flowvla_bench.models.proprio import PROPRIO_DIMS

ACTION_DIM = 7


class BaselineNet(nn.Module, abc.ABC):
    """The shared encoder and language table; ``BCNet`` and ``DiffusionNet`` add a head."""

    def __init__(self, cfg: BaselineConfig, n_instructions: int):
        super().__init__()
        self.cfg = cfg
        table = torch.zeros(n_instructions, LANGUAGE_DIM)
        if cfg.language == "learned":
            self.instruction_table = nn.Parameter(torch.randn(n_instructions, LANGUAGE_DIM)
                                                  / math.sqrt(LANGUAGE_DIM))
        else:
            self.register_buffer("instruction_table", table)
        if cfg.language == "minilm-centred":
            self.register_buffer("language_mean", torch.zeros(LANGUAGE_DIM))
        self.encoder = ObservationEncoder(cfg.width, cfg.norm, cfg.wrist,
                                          PROPRIO_DIMS[cfg.proprio_rep] if cfg.proprio else 0,
                                          LANGUAGE_DIM, cfg.conditioning == "film",
                                          cfg.keypoints if cfg.pool == "spatial-softmax" else 0)

    def features(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None,
                 augment: bool = False) -> torch.Tensor:
        images = [batch["agentview"], batch.get("wrist")]
        if augment:
            pad = max(1, self.cfg.image_size // 16)
            images = [None if x is None else random_shift(x, pad, generator) for x in images]
        # channels-last: oneDNN's CPU convolutions run ~1.4x faster on it (same values)
        images = [None if x is None else x.contiguous(memory_format=torch.channels_last)
                  for x in images]
        lang = batch["lang"] if "lang" in batch else self.instruction_table[batch["instruction"]]
        return self.encoder(images[0], images[1], batch.get("proprio"), lang)

    @abc.abstractmethod
    def forward(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None
                ) -> torch.Tensor:
        """The training loss of the batch (noise and augmentation drawn from ``generator``)."""

    @abc.abstractmethod
    def predict(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None
                ) -> torch.Tensor:
        """A chunk (B, chunk, 7) in the normalised action space."""


class BCNet(BaselineNet):
    def __init__(self, cfg: BaselineConfig, n_instructions: int):
        super().__init__(cfg, n_instructions)
        h = cfg.hidden
        self.head = nn.Sequential(nn.Linear(self.encoder.out_dim, h), nn.ReLU(),
                                  nn.Linear(h, h), nn.ReLU(),
                                  nn.Linear(h, cfg.chunk * ACTION_DIM))

    def chunk(self, batch: dict[str, torch.Tensor], generator=None, augment=False):
        out = self.head(self.features(batch, generator, augment))
        return out.view(-1, self.cfg.chunk, ACTION_DIM)

    def forward(self, batch, generator=None):
        augment = self.cfg.augment and self.training
        return F.l1_loss(self.chunk(batch, generator, augment), batch["actions"])

    @torch.no_grad()
    def predict(self, batch, generator=None):
        return self.chunk(batch).clamp(-1.0, 1.0)


# ---------------------------------------------------------------- Diffusion Policy U-Net
class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device) * -(math.log(10000) / (half - 1)))
        args = t.float()[:, None] * freqs[None]
        return torch.cat([args.sin(), args.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    def __init__(self, cin: int, cout: int, kernel: int, groups: int):
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(cin, cout, kernel, padding=kernel // 2),
                                   nn.GroupNorm(groups, cout), nn.Mish())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks; the condition FiLMs (scale, bias) the first one's output."""

    def __init__(self, cin: int, cout: int, cond_dim: int, kernel: int, groups: int):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(cin, cout, kernel, groups),
                                     Conv1dBlock(cout, cout, kernel, groups)])
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * cout))
        self.residual_conv = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()
        self.cout = cout

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.blocks[0](x)
        scale, bias = self.cond_encoder(cond).unsqueeze(-1).chunk(2, dim=1)
        out = self.blocks[1](scale * out + bias)
        return out + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    """Chi et al.'s ``ConditionalUnet1D``: x (B, T, C), timestep (B,), cond (B, G)."""

    def __init__(self, input_dim: int, cond_dim: int, step_embed_dim: int,
                 down_dims: tuple[int, ...], kernel: int, groups: int):
        super().__init__()
        self.step_encoder = nn.Sequential(SinusoidalPosEmb(step_embed_dim),
                                          nn.Linear(step_embed_dim, 4 * step_embed_dim),
                                          nn.Mish(), nn.Linear(4 * step_embed_dim, step_embed_dim))
        cdim = step_embed_dim + cond_dim
        dims = [input_dim, *down_dims]
        in_out = list(zip(dims[:-1], dims[1:], strict=True))

        def res(a: int, b: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(a, b, cdim, kernel, groups)

        self.down = nn.ModuleList(
            nn.ModuleList([res(a, b), res(b, b),
                           nn.Conv1d(b, b, 3, 2, 1) if i < len(in_out) - 1 else nn.Identity()])
            for i, (a, b) in enumerate(in_out))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([res(mid, mid), res(mid, mid)])
        self.up = nn.ModuleList(
            nn.ModuleList([res(2 * b, a), res(a, a), nn.ConvTranspose1d(a, a, 4, 2, 1)])
            for a, b in reversed(in_out[1:]))
        self.final = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], kernel, groups),
                                   nn.Conv1d(down_dims[0], input_dim, 1))

    def forward(self, x: torch.Tensor, timestep: torch.Tensor, cond: torch.Tensor
                ) -> torch.Tensor:
        x = x.moveaxis(-1, -2)
        c = torch.cat([self.step_encoder(timestep), cond], dim=-1)
        skips = []
        for r1, r2, down in self.down:
            x = r2(r1(x, c), c)
            skips.append(x)
            x = down(x)
        for m in self.mid:
            x = m(x, c)
        for r1, r2, up in self.up:
            x = r2(r1(torch.cat([x, skips.pop()], dim=1), c), c)
            x = up(x)
        return self.final(x).moveaxis(-1, -2)


def noise_schedulers(cfg: BaselineConfig):
    """(DDPM for training, DDIM for sampling) over the same beta schedule."""
    from diffusers import DDIMScheduler, DDPMScheduler

    common = {"num_train_timesteps": cfg.train_timesteps, "beta_schedule": "squaredcos_cap_v2",
              "clip_sample": True, "prediction_type": "epsilon"}
    return DDPMScheduler(**common), DDIMScheduler(set_alpha_to_one=True, steps_offset=0,
                                                  **common)


class DiffusionNet(BaselineNet):
    def __init__(self, cfg: BaselineConfig, n_instructions: int):
        super().__init__(cfg, n_instructions)
        self.unet = ConditionalUnet1D(ACTION_DIM, self.encoder.out_dim, cfg.step_embed_dim,
                                      cfg.down_dims, cfg.kernel_size, cfg.n_groups)
        self.train_scheduler, self.sample_scheduler = noise_schedulers(cfg)

    def forward(self, batch, generator=None):
        actions = batch["actions"]
        cond = self.features(batch, generator, augment=self.cfg.augment and self.training)
        noise = torch.randn(actions.shape, generator=generator).to(actions.device)
        t = torch.randint(0, self.cfg.train_timesteps, (len(actions),),
                          generator=generator).to(actions.device)
        noisy = self.train_scheduler.add_noise(actions, noise, t)
        return F.mse_loss(self.unet(noisy, t, cond), noise)

    @torch.no_grad()
    def predict(self, batch, generator=None, steps: int | None = None):
        cond = self.features(batch)
        x = torch.randn((len(cond), self.cfg.chunk, ACTION_DIM), generator=generator
                        ).to(cond.device)
        sched = self.sample_scheduler
        sched.set_timesteps(steps or self.cfg.inference_steps)
        for t in sched.timesteps:
            eps = self.unet(x, t.expand(len(x)), cond)
            x = sched.step(eps, t, x).prev_sample
        return x.clamp(-1.0, 1.0)


NETWORKS: dict[str, type[BaselineNet]] = {"bc": BCNet, "diffusion": DiffusionNet}


def build_network(cfg: BaselineConfig, n_instructions: int, seed: int = 0) -> BaselineNet:
    torch.manual_seed(seed)
    return NETWORKS[cfg.kind](cfg, n_instructions).to(memory_format=torch.channels_last)
