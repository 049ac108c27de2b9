"""Per-dimension scaling to [-1, 1] from training data: by the range or by the 1st/99th
quantiles (clipping the rest). BC and Diffusion Policy scale actions and proprio with it, and
FAST fits its action bounds with the same rules. ``executable`` turns a predicted chunk into
the steps an agent runs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# the quantile each rule scales from (and 1 - it to): 0 is the range
NORMALISE_QUANTILES = {"minmax": 0.0, "quantile": 0.01}


@dataclass
class Normaliser:
    """Per-dimension scaling of [low, high] to [-1, 1], clipping beyond (a constant dimension
    maps to -1 and back to its value)."""

    low: np.ndarray
    high: np.ndarray

    @staticmethod
    def fit(values: np.ndarray, rule: str = "quantile") -> Normaliser:
        if rule not in NORMALISE_QUANTILES:
            raise ValueError(f"unknown normalise rule {rule!r}; valid: "
                             f"{', '.join(NORMALISE_QUANTILES)}")
        q = NORMALISE_QUANTILES[rule]
        flat = values.reshape(-1, values.shape[-1])
        return Normaliser(np.quantile(flat, q, axis=0), np.quantile(flat, 1.0 - q, axis=0))

    def _span(self) -> np.ndarray:
        span = self.high - self.low
        return np.where(span > 1e-8, span, 1.0)

    def normalise(self, x: np.ndarray) -> np.ndarray:
        return np.clip(2.0 * (x - self.low) / self._span() - 1.0, -1.0, 1.0)

    def denormalise(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x) + 1.0) / 2.0 * self._span() + self.low

    def to_dict(self) -> dict[str, list[float]]:
        return {"low": self.low.tolist(), "high": self.high.tolist()}

    @staticmethod
    def from_dict(d: dict[str, list[float]]) -> Normaliser:
        low, high = (d["low"], d["high"]) if "low" in d else (d["q01"], d["q99"])  # older
        return Normaliser(np.asarray(low, np.float64), np.asarray(high, np.float64))


def gripper_flag(value) -> bool:
    """The ``binarize_gripper`` setting, refused unless it is true or false (a spec's
    ``--set binarize_gripper=no`` would otherwise read as a true string)."""
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"binarize_gripper must be true or false, got {value!r}")
    return bool(value)


def executable(chunk: np.ndarray, steps: int, binarize_gripper: bool) -> np.ndarray:
    """The first ``steps`` actions of ``chunk``, clipped to the action box; with
    ``binarize_gripper`` the gripper (last dimension) is -1 or +1 by its sign, as in the
    demos (a blended command half-closes the fingers)."""
    out = np.clip(np.array(chunk[:steps], dtype=np.float64), -1.0, 1.0)
    if binarize_gripper:
        out[:, -1] = np.where(out[:, -1] >= 0.0, 1.0, -1.0)
    return out
