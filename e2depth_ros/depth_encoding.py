"""The paper's normalised log-depth encoding, in one place.

The network predicts ``d`` in (0, 1); metric depth is ``D = D_max * exp(-alpha * (1 - d))``
(official ``evaluation.prepare_depth_data``).  With D_max = 80 m and alpha = 3.70378
(= ln 40.6) the representable range is about 1.97 m .. 80 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from e2depth_ros.errors import ConfigError

__all__ = ["DEFAULT_ALPHA", "DEFAULT_MAX_DEPTH_M", "DepthEncoding"]

DEFAULT_MAX_DEPTH_M = 80.0
DEFAULT_ALPHA = 3.70378

ArrayT = TypeVar("ArrayT")


def _exp(a):
    return a.exp() if hasattr(a, "exp") else np.exp(a)


def _log(a):
    return a.log() if hasattr(a, "log") else np.log(a)


@dataclass(frozen=True, slots=True)
class DepthEncoding:
    """Log-depth <-> metres conversion; works on numpy arrays and torch tensors."""

    max_depth: float = DEFAULT_MAX_DEPTH_M
    alpha: float = DEFAULT_ALPHA

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_depth) and self.max_depth > 0):
            msg = f"max_depth must be a positive finite number of metres, got {self.max_depth!r}"
            raise ConfigError(msg)
        if not (math.isfinite(self.alpha) and self.alpha > 0):
            msg = f"alpha must be positive and finite, got {self.alpha!r}"
            raise ConfigError(msg)

    @property
    def min_depth(self) -> float:
        """Depth that log depth 0 maps to (about 1.97 m with the defaults)."""
        return self.max_depth * math.exp(-self.alpha)

    def to_metric(self, log_depth: ArrayT) -> ArrayT:
        """Normalised log depth in [0, 1] -> metres."""
        return self.max_depth * _exp(self.alpha * (log_depth - 1.0))

    def to_log(self, depth_m: ArrayT) -> ArrayT:
        """Metres -> normalised log depth clipped to [0, 1]; NaN stays NaN.

        Unlike the official dataset code this divides by the fixed ``max_depth``
        rather than the per-frame maximum, so the target stays metric.
        """
        if hasattr(depth_m, "clamp"):
            d = depth_m.clamp(min=1e-6, max=self.max_depth)
            return (1.0 + _log(d / self.max_depth) / self.alpha).clamp(0.0, 1.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            d = np.clip(depth_m, 1e-6, self.max_depth)
            return np.clip(1.0 + np.log(d / self.max_depth) / self.alpha, 0.0, 1.0)
