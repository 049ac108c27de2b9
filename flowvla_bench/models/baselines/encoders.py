"""Image encoder (ResNet-18, random init) with optional FiLM language conditioning.

The layout is torchvision's ``resnet18``: the same module names and, at ``width = 64``, the
same parameter shapes, so a torchvision state dict loads into it. torchvision itself cannot
be used on this project's machines: its compiled ops need the CUDA build of torch, and the
CPU build of torch 2.13 that the project installs makes ``import torchvision`` fail
(``operator torchvision::nms does not exist``). ``tests/test_baselines.py`` checks the
layout against torchvision where it imports.

The image features are the last stage's global average, or, with ``pool="spatial-softmax"``,
the expected image coordinates of ``keypoints`` learned keypoints over the last stage
(Levine et al. 2016; robomimic's and Diffusion Policy's ResNet encoder). An average keeps
what is in view but not where: on LiberoSpatial, where the instruction names a bowl by its
place, that is the information the policy needs.

FiLM (Perez et al.) scales and shifts every channel after each of the four stages,
``x * (1 + gamma(l)) + beta(l)``, from the language vector ``l``; the projections start
at zero, so an untrained FiLM is the identity.
"""

from __future__ import annotations

import torch
from torch import nn


def norm_layer(kind: str, channels: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    return nn.GroupNorm(max(1, channels // 16), channels)  # 16 channels per group


class BasicBlock(nn.Module):
    def __init__(self, inplanes: int, planes: int, stride: int, norm: str):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = norm_layer(norm, planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = norm_layer(norm, planes)
        self.downsample = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride, bias=False),
                                            norm_layer(norm, planes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + identity)


class SpatialSoftmax(nn.Module):
    """(B, C, H, W) -> (B, 2K): per keypoint, the softmax-weighted mean (x, y) in [-1, 1]
    of a 1x1-conv heat map, with a learned temperature (robomimic's ``SpatialSoftmax``)."""

    def __init__(self, channels: int, keypoints: int):
        super().__init__()
        self.heat = nn.Conv2d(channels, keypoints, 1)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, h, w = x.shape
        heat = self.heat(x).flatten(2) / self.log_temperature.exp()  # (B, K, HW)
        attention = torch.softmax(heat, dim=-1)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h, device=x.device),
                                torch.linspace(-1, 1, w, device=x.device), indexing="ij")
        grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)  # (HW, 2)
        return (attention @ grid).flatten(1)


class ResNet18(nn.Module):
    """torchvision's ResNet-18 without the classifier: (B, 3, H, W) in [0, 1] -> (B, D), with
    D = 8 * width (average pool) or 2 * keypoints (spatial softmax)."""

    def __init__(self, width: int = 64, norm: str = "group", film_dim: int = 0,
                 keypoints: int = 0):
        super().__init__()
        self.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
        self.bn1 = norm_layer(norm, width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        planes = [width, 2 * width, 4 * width, 8 * width]
        inplanes = width
        for i, p in enumerate(planes):
            stride = 1 if i == 0 else 2
            layer = nn.Sequential(BasicBlock(inplanes, p, stride, norm), BasicBlock(p, p, 1, norm))
            setattr(self, f"layer{i + 1}", layer)
            inplanes = p
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.keypoints = SpatialSoftmax(planes[-1], keypoints) if keypoints else None
        self.out_dim = 2 * keypoints if keypoints else planes[-1]
        self.film = None
        if film_dim:
            self.film = nn.ModuleList(nn.Linear(film_dim, 2 * p) for p in planes)
            for lin in self.film:
                nn.init.zeros_(lin.weight)
                nn.init.zeros_(lin.bias)
        # ImageNet statistics, as torchvision's transforms use (kept as buffers)
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1))

    def forward(self, x: torch.Tensor, lang: torch.Tensor | None = None) -> torch.Tensor:
        x = (x - self.mean) / self.std
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        for i in range(4):
            x = getattr(self, f"layer{i + 1}")(x)
            if self.film is not None:
                gamma, beta = self.film[i](lang).chunk(2, dim=-1)
                x = x * (1 + gamma[..., None, None]) + beta[..., None, None]
        if self.keypoints is not None:
            return self.keypoints(x)
        return torch.flatten(self.avgpool(x), 1)


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator | None
                 ) -> torch.Tensor:
    """DrQ's augmentation: replicate-pad by ``pad`` px and crop back at a random offset."""
    if pad <= 0:
        return images
    b, _, h, w = images.shape
    padded = nn.functional.pad(images, (pad, pad, pad, pad), mode="replicate")
    dx = torch.randint(0, 2 * pad + 1, (b,), generator=generator)
    dy = torch.randint(0, 2 * pad + 1, (b,), generator=generator)
    return torch.stack([padded[i, :, dy[i]:dy[i] + h, dx[i]:dx[i] + w] for i in range(b)])


class ObservationEncoder(nn.Module):
    """Agent-view (and wrist) ResNet-18 features, the language vector and proprio, as one
    conditioning vector."""

    def __init__(self, width: int, norm: str, wrist: bool, proprio_dim: int, lang_dim: int,
                 film: bool, keypoints: int = 0):
        super().__init__()
        film_dim = lang_dim if film else 0
        self.agentview = ResNet18(width, norm, film_dim, keypoints)
        self.wrist = ResNet18(width, norm, film_dim, keypoints) if wrist else None
        self.lang = nn.Sequential(nn.Linear(lang_dim, 128), nn.ReLU())
        self.proprio_dim = proprio_dim
        self.out_dim = self.agentview.out_dim * (2 if wrist else 1) + 128 + self.proprio_dim

    def forward(self, agentview: torch.Tensor, wrist: torch.Tensor | None,
                proprio: torch.Tensor | None, lang: torch.Tensor) -> torch.Tensor:
        parts = [self.agentview(agentview, lang)]
        if self.wrist is not None:
            parts.append(self.wrist(wrist, lang))
        parts.append(self.lang(lang))
        if self.proprio_dim:
            parts.append(proprio)
        return torch.cat(parts, dim=-1)
