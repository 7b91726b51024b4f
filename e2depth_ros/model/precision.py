"""``precision: auto``: the fastest precision path that keeps real time *and* stays faithful.

Why a rule and not a fixed default: on the 2-core development CPU the fp32
reference step of even the small shipped network (~2.6 GMAC) takes 40-100 ms,
so with decoding, voxelization and a publisher on the same cores the node falls
behind 50 ms windows; the ``bf16-compile`` path is 3-5x faster with a median
depth difference to fp32 of about 0.02 % (``docs/model.md``).  Which path is
best depends on the machine, so ``auto`` decides at startup:

- CUDA device: ``fp32`` (the reference; a GPU runs it far inside the budget);
- CPU with native bf16 (oneDNN reports AMX-BF16 / AVX512-BF16): ``bf16-compile``
  (its own fallback to bf16 eager applies when no C++ compiler is found);
- any other CPU: ``fp32`` (emulated bf16 would be slower than fp32).

The int8 paths are never chosen automatically: ``int8-compile``'s accuracy was only
checked on random weights (see the caveat in ``docs/model.md``), and calibrated int8
paths need data the node does not have, so they stay opt-in.
The parameter default stays ``fp32`` so that the node and ``e2depth replay``
give the same depth unless a deployment opts in (``params/*.yaml`` do).
"""

from __future__ import annotations

import torch

from e2depth_ros.errors import ConfigError
from e2depth_ros.model.backends import BACKENDS

__all__ = ["AUTO", "PRECISION_CHOICES", "cpu_has_native_bf16", "resolve_precision"]

AUTO = "auto"
#: values of the ``precision`` parameter: ``auto`` and every backend name
PRECISION_CHOICES: tuple[str, ...] = (AUTO, *BACKENDS)


def cpu_has_native_bf16() -> bool:
    """True where oneDNN runs bf16 convolutions in hardware (AVX512-BF16 or AMX-BF16)."""
    if not torch.backends.mkldnn.is_available():
        return False
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def resolve_precision(precision: str, device: str) -> str:
    """The backend name to run: ``precision`` itself, or the rule above for ``auto``."""
    if precision != AUTO:
        if precision not in BACKENDS:
            msg = f"precision {precision!r} is not one of {', '.join(PRECISION_CHOICES)}"
            raise ConfigError(msg)
        return precision
    if device.startswith("cuda"):
        return "fp32"
    return "bf16-compile" if cpu_has_native_bf16() else "fp32"
