"""Precision paths: how one padded network step is executed.

Every backend maps a padded fp32 voxel tensor (N, B, H_pad, W_pad) and its own
opaque recurrent state to an fp32 log-depth tensor (N, 1, H_pad, W_pad) on the
CPU plus the new state.  ``fp32`` is the reference (equal to the official code);
the others trade a bounded accuracy loss for speed and are measured against it
by ``e2depth bench``.
"""

from __future__ import annotations

import copy
import logging
import os
from collections.abc import Callable
from pathlib import Path

import torch
from torch import Tensor

from e2depth_ros.errors import ConfigError
from e2depth_ros.model.calibration import calibrate_input_ranges, calibration_windows, quantize_convs, set_input_ranges
from e2depth_ros.model.fast import FastE2DepthNet, int8_available, quantize_gates
from e2depth_ros.model.network import E2DepthNet

__all__ = ["BACKENDS", "Backend", "CompiledBackend", "EagerBackend", "cache_dir", "make_backend"]

log = logging.getLogger(__name__)


class Backend:
    """One way of running the network; subclasses set up weights once in ``__init__``."""

    name = "base"

    def __call__(self, x: Tensor, states: list | None) -> tuple[Tensor, list]:
        raise NotImplementedError

    def prepare(self, shape: tuple[int, int, int, int]) -> None:
        """Do shape-dependent one-off work (compilation, export) for (N, B, H_pad, W_pad)."""

    def calibrate(self, windows: Tensor) -> None:
        """Fit data-dependent settings (int8 scales) to padded windows (T, N, B, H_pad, W_pad); most paths have none."""


class EagerBackend(Backend):
    """PyTorch eager: the fp32 reference network, or bf16/fp16 weights, channels-last, fp32 prediction layer."""

    def __init__(self, model: E2DepthNet, *, device: torch.device, dtype: torch.dtype, channels_last: bool) -> None:
        self.name = {torch.float32: "fp32", torch.bfloat16: "bf16", torch.float16: "fp16"}[dtype]
        self.device = device
        self.dtype = dtype
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        if dtype == torch.float32:
            net = copy.deepcopy(model).eval().to(device=device)
            self.model = net.to(memory_format=self.memory_format)
        else:
            self.model = FastE2DepthNet(model, fp32_cell=False).eval().cast(dtype, device)

    def __call__(self, x: Tensor, states: list | None) -> tuple[Tensor, list]:
        x = x.to(device=self.device, dtype=self.dtype).contiguous(memory_format=self.memory_format)
        with torch.inference_mode():
            out, new_states = self.model(x, states)
        return out.float().cpu(), new_states


class CompiledBackend(Backend):
    """``torch.compile`` (inductor) of :class:`FastE2DepthNet` with bf16 (or fp32) weights, channels-last.

    Inductor fuses every elementwise op (gate nonlinearities, cell update, ReLU,
    skip sums, bilinear upsampling) into a few C++ loops around the oneDNN (AMX-BF16)
    convolutions.  Compiled code is cached on disk by inductor's FX-graph cache
    under :func:`cache_dir` (keyed by graph and shapes, not by weight values,
    so a new checkpoint reuses it); :meth:`prepare` compiles, ``warmup`` calls
    it.  Zero states are passed explicitly so the first window uses the same
    graph as the others.  If compilation fails (e.g. no C++ compiler) it logs a
    warning and runs the eager path of its dtype instead.  ``dtype=torch.float32``
    (``fp32-compile``) is for CPUs without native bf16: the same fusions around fp32
    oneDNN convolutions, equal to ``fp32`` up to float reassociation.  With ``int8="gates"`` the
    ConvLSTM gate convs run in int8 (:func:`~e2depth_ros.model.fast.quantize_gates`,
    dynamic scales); with ``int8="all"`` the other convs too, except the head,
    the last decoder and the prediction, with static scales calibrated in the first :meth:`prepare`
    on synthetic windows unless :meth:`calibrate` was given real ones
    (:mod:`~e2depth_ros.model.calibration`).  If that static quantisation fails
    it logs a warning and those convs stay bf16.
    """

    _NAMES = {"none": "bf16-compile", "gates": "int8-compile", "all": "int8-all-compile"}

    def __init__(
        self, model: E2DepthNet, *, device: torch.device, int8: str = "none", dtype: torch.dtype = torch.bfloat16
    ) -> None:
        if int8 != "none" and dtype != torch.bfloat16:
            msg = "the int8 paths compute around bf16 convolutions"
            raise ConfigError(msg)
        self.name = "fp32-compile" if dtype == torch.float32 else self._NAMES[int8]
        self.device = device
        self.dtype = dtype
        self.model = FastE2DepthNet(model).eval().cast(self.dtype, device)
        if int8 in ("gates", "all"):
            quantize_gates(self.model)
        self._int8 = int8
        self._quantized = False
        os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(cache_dir() / "inductor"))
        self._compiled = torch.compile(self.model, dynamic=False)
        self._zeros: dict[tuple[int, ...], list] = {}
        self._fallback: EagerBackend | None = None
        self._source = model

    def calibrate(self, windows: Tensor) -> None:
        if self._int8 != "all" or self._fallback is not None:
            return
        ranges = calibrate_input_ranges(self.model, windows)
        if self._quantized:  # already compiled: the scales are graph inputs, so update them in place
            set_input_ranges(self.model, ranges)
            return
        self._quantized = True
        try:
            quantize_convs(self.model, ranges)
        except Exception as err:  # oneDNN raises RuntimeError on unsupported CPUs/shapes; others are bugs too
            log.warning("static int8 quantisation failed (%s: %s); those convs stay bf16", type(err).__name__, err)

    def prepare(self, shape: tuple[int, int, int, int]) -> None:
        if self._fallback is not None:
            return
        if self._int8 == "all" and not self._quantized:
            self.calibrate(calibration_windows(shape))
        x = torch.zeros(shape, device=self.device, dtype=self.dtype).contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            _, template = self.model(x, None)
            zeros = [_zeros_like_state(s) for s in template]
            try:
                self._compiled(x, zeros)
            except Exception as err:  # inductor raises many types (missing compiler, codegen bugs)
                log.warning(
                    "torch.compile failed (%s: %s); using the %s eager path", type(err).__name__, err, self.dtype
                )
                self._fallback = EagerBackend(
                    self._source, device=self.device, dtype=self.dtype, channels_last=self.dtype != torch.float32
                )
                return
        self._zeros[tuple(shape)] = zeros

    def __call__(self, x: Tensor, states: list | None) -> tuple[Tensor, list]:
        if self._fallback is not None:
            return self._fallback(x, states)
        x = x.to(device=self.device, dtype=self.dtype).contiguous(memory_format=torch.channels_last)
        if states is None:
            states = self._zeros[tuple(x.shape)]
        with torch.inference_mode():
            out, new_states = self._compiled(x, states)
        return out.float().cpu(), new_states


def cache_dir() -> Path:
    """On-disk cache for compiled code: ``$E2DEPTH_CACHE_DIR`` or ``~/.cache/e2depth_ros``."""
    return Path(os.environ.get("E2DEPTH_CACHE_DIR", Path.home() / ".cache" / "e2depth_ros"))


def _zeros_like_state(state: object) -> object:
    if isinstance(state, tuple):
        return tuple(torch.zeros_like(t) for t in state)
    return torch.zeros_like(state)


def _eager(dtype: torch.dtype, channels_last: bool) -> Callable[[E2DepthNet, torch.device], Backend]:
    def build(model: E2DepthNet, device: torch.device) -> Backend:
        return EagerBackend(model, device=device, dtype=dtype, channels_last=channels_last)

    return build


#: precision name -> builder(model, device); CPU-only / CUDA-only paths check the device.
BACKENDS: dict[str, Callable[[E2DepthNet, torch.device], Backend]] = {
    "fp32": _eager(torch.float32, channels_last=False),
    "bf16": _eager(torch.bfloat16, channels_last=True),
    "fp16": _eager(torch.float16, channels_last=True),
    "fp32-compile": lambda model, device: CompiledBackend(model, device=device, dtype=torch.float32),
    "bf16-compile": lambda model, device: CompiledBackend(model, device=device),
    "int8-compile": lambda model, device: CompiledBackend(model, device=device, int8="gates"),
    "int8-all-compile": lambda model, device: CompiledBackend(model, device=device, int8="all"),
}


def make_backend(precision: str, model: E2DepthNet, device: torch.device) -> Backend:
    """Build the backend for ``precision`` on ``device``; unknown or unavailable combinations raise ConfigError."""
    if precision not in BACKENDS:
        msg = f"unknown precision {precision!r}; choose one of {sorted(BACKENDS)}"
        raise ConfigError(msg)
    if precision == "fp16" and device.type != "cuda":
        msg = f"precision 'fp16' needs a CUDA device, got {device}"
        raise ConfigError(msg)
    if precision.startswith("int8") and (device.type != "cpu" or not int8_available()):
        msg = f"precision {precision!r} needs a CPU with oneDNN int8 support, got {device}"
        raise ConfigError(msg)
    return BACKENDS[precision](model, device)
