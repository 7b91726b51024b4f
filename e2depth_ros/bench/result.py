"""Benchmark result record and a robust timer."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

__all__ = ["Result", "best_of"]


@dataclass(slots=True)
class Result:
    """One measured line of ``e2depth bench``.

    ``value`` is in ``unit`` (e.g. ``Mev/s`` or ``ms``); ``baseline`` is the
    reference measured in the same run on the same data, and ``ratio`` is the
    speed-up of ``value`` over it (>1 means faster than the baseline).
    """

    section: str
    name: str
    value: float
    unit: str
    baseline: float | None = None
    baseline_name: str = ""
    ratio: float | None = None
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)

    def line(self) -> str:
        text = f"[{self.section}] {self.name}: {self.value:.4g} {self.unit}"
        if self.baseline is not None:
            text += f"  (baseline {self.baseline_name}: {self.baseline:.4g} {self.unit}"
            if self.ratio is not None:
                text += f", ratio {self.ratio:.3g}x"
            text += ")"
        if self.extra:
            parts = (f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.extra.items())
            text += "  " + ", ".join(parts)
        return text


def best_of(fn: Callable[[], object], repeat: int = 5, min_time_s: float = 0.2) -> float:
    """Best wall time in seconds of ``fn()`` over ``repeat`` rounds (each at least one call).

    The minimum is the least noisy estimate of the achievable time on a shared machine.
    """
    best = float("inf")
    for _ in range(repeat):
        n = 0
        start = time.perf_counter()
        while True:
            fn()
            n += 1
            elapsed = time.perf_counter() - start
            if elapsed >= min_time_s or n >= 1000:
                break
        best = min(best, elapsed / n)
    return best
