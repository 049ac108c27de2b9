"""Optical flow <-> RGB flow maps, VideoJAM style, so one image tokenizer reads both.

Forward (``flow_to_rgb``):

- hue = ``atan2(v, u)`` (0 deg = motion to the right, u > 0; 90 deg = motion down, v > 0,
  since ``v`` points down the upright image), mapped to [0, 360);
- ``m_norm = min(1, |f| / (sigma * sqrt(H^2 + W^2)))`` with ``sigma = 0.15`` (the paper's);
- ``mapping="value"`` (default, DESIGN.md): saturation 1, value ``m_norm``, so static pixels
  are black; ``mapping="saturation"``: saturation ``m_norm``, value 1, static pixels white
  (the Middlebury/RAFT look);
- HSV -> RGB in float, rounded to uint8.

Inverse (``rgb_to_flow``): ``m_norm`` is the value (or saturation) channel, the hue gives the
direction. It is exact up to uint8 quantisation where ``m_norm < 1``; saturated pixels only
say "at least ``sigma * diag``". With ``mapping="value"`` one level of the brightest channel
is ``sigma * diag / 255`` px (0.106 px at 128x128), and the direction is resolved by the
middle channel, so it gets coarser as motion gets smaller.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MAPPINGS = ("value", "saturation")


@dataclass(frozen=True)
class FlowMapConfig:
    sigma: float = 0.15  # VideoJAM / FlowVLA scaling coefficient
    mapping: str = "value"  # how m_norm is shown: "value" (S=1, V=m) or "saturation" (S=m, V=1)

    def __post_init__(self):
        if not self.sigma > 0:
            raise ValueError(f"sigma must be > 0, got {self.sigma}")
        if self.mapping not in MAPPINGS:
            raise ValueError(f"mapping must be one of {MAPPINGS}, got {self.mapping!r}")

    def scale(self, height: int, width: int) -> float:
        """Flow magnitude (px) that maps to m_norm = 1."""
        return self.sigma * float(np.hypot(height, width))


def _check_flow(flow: np.ndarray) -> None:
    if flow.ndim < 3 or flow.shape[-1] != 2:
        raise ValueError(f"flow must have shape (..., H, W, 2), got {flow.shape}")


def magnitude_norm(flow: np.ndarray, config: FlowMapConfig = FlowMapConfig()) -> np.ndarray:
    """``m_norm`` in [0, 1] for a flow of shape (..., H, W, 2)."""
    _check_flow(flow)
    h, w = flow.shape[-3:-1]
    m = np.hypot(flow[..., 0].astype(np.float64), flow[..., 1].astype(np.float64))
    return np.minimum(1.0, m / config.scale(h, w))


def flow_to_rgb(flow: np.ndarray, config: FlowMapConfig = FlowMapConfig()) -> np.ndarray:
    """(..., H, W, 2) float flow in pixels -> (..., H, W, 3) uint8 flow map."""
    _check_flow(flow)
    f = flow.astype(np.float64)
    hue = np.rad2deg(np.arctan2(f[..., 1], f[..., 0])) % 360.0
    m = magnitude_norm(f, config)
    ones = np.ones_like(m)
    sat, val = (ones, m) if config.mapping == "value" else (m, ones)
    rgb = _hsv_to_rgb(hue, sat, val)
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def rgb_to_flow(rgb: np.ndarray, config: FlowMapConfig = FlowMapConfig()) -> np.ndarray:
    """(..., H, W, 3) uint8 flow map -> (..., H, W, 2) float32 flow in pixels."""
    if rgb.ndim < 3 or rgb.shape[-1] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"flow map must be uint8 of shape (..., H, W, 3), got {rgb.dtype} "
                         f"{rgb.shape}")
    h, w = rgb.shape[-3:-1]
    c = rgb.astype(np.float64) / 255.0
    hi, lo = c.max(-1), c.min(-1)
    chroma = hi - lo
    if config.mapping == "value":
        m = hi
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            m = np.where(hi > 0, chroma / hi, 0.0)
    hue = _hue(c, hi, chroma)
    mag = m * config.scale(h, w)
    angle = np.deg2rad(hue)
    return np.stack([mag * np.cos(angle), mag * np.sin(angle)], -1).astype(np.float32)


def _hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Float HSV (h in degrees) -> float RGB in [0, 1], the standard hexcone formula."""
    hsv = np.stack([h, s, v], -1).astype(np.float32)
    flat = hsv.reshape(-1, 1, 3)
    # OpenCV takes float32 HSV with H in [0, 360) and S, V in [0, 1] without quantising.
    rgb = cv2.cvtColor(flat, cv2.COLOR_HSV2RGB)
    return rgb.reshape(hsv.shape).astype(np.float64)


def _hue(c: np.ndarray, hi: np.ndarray, chroma: np.ndarray) -> np.ndarray:
    """Hue in degrees from float RGB; 0 where the colour is grey (no direction)."""
    r, g, b = c[..., 0], c[..., 1], c[..., 2]
    safe = np.where(chroma > 0, chroma, 1.0)
    hue = np.where(hi == r, ((g - b) / safe) % 6.0,
                   np.where(hi == g, (b - r) / safe + 2.0, (r - g) / safe + 4.0))
    return np.where(chroma > 0, hue * 60.0, 0.0)


def resize_flow(flow: np.ndarray, size: int) -> np.ndarray:
    """(N, H, W, 2) flow in pixels -> (N, size, size, 2) in pixels of the new grid."""
    import cv2

    h = flow.shape[1]
    interp = cv2.INTER_AREA if size < h else cv2.INTER_LINEAR
    return np.stack([cv2.resize(f, (size, size), interpolation=interp) for f in flow]) * (size / h)


def endpoint_error(est: np.ndarray, exact: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """Mean end-point error (px) on the valid pixels, and on those that move (> 0.5 px)."""
    err = np.hypot(*(est - exact).transpose(3, 0, 1, 2))
    moving = mask & (np.hypot(exact[..., 0], exact[..., 1]) > 0.5)
    return {"epe_valid_px": float(err[mask].mean()),
            "epe_moving_px": float(err[moving].mean()) if moving.any() else 0.0}

