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

The thread count follows the path (:func:`resolve_threads`, ``num_threads: 0``): fp32
on a CPU is compute-bound, so it takes every core (2-core AVX2 EPYC, shipped model at
the DAVIS346 geometry: real time at 1 M events/s with 2 threads, 27 of 200 windows
dropped with 1); the compiled bf16/int8 paths keep real time on one thread, and a
second only worsened the p99 latency, competing with the executor thread and the
event publisher (2-core AVX-512 machine: 79 / 119 ms against 40 / 70 ms).
"""

from __future__ import annotations

import torch

from e2depth_ros.errors import ConfigError
from e2depth_ros.model.backends import BACKENDS

__all__ = [
    "AUTO",
    "ONE_THREAD_PATHS",
    "PRECISION_CHOICES",
    "cpu_has_native_bf16",
    "resolve_precision",
    "resolve_threads",
]

AUTO = "auto"
#: values of the ``precision`` parameter: ``auto`` and every backend name
PRECISION_CHOICES: tuple[str, ...] = (AUTO, *BACKENDS)
#: resolved CPU paths that ``num_threads: 0`` runs on one thread (fast enough; see the module docstring)
ONE_THREAD_PATHS = frozenset({"bf16-compile", "int8-compile", "int8-all-compile"})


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


def resolve_threads(num_threads: int, precision: str, device: str) -> int | None:
    """Torch CPU threads for a resolved ``precision``: ``num_threads`` if > 0, else the rule above.

    None keeps torch's default (one thread per core).
    """
    if num_threads > 0:
        return num_threads
    if not device.startswith("cuda") and precision in ONE_THREAD_PATHS:
        return 1
    return None
