"""Mixed-precision training: bf16 autocast (CPU, CUDA), fp16 autocast + GradScaler (CUDA).

``--amp auto`` picks by hardware, reusing the inference rule's detection
(:func:`e2depth_ros.model.precision.cpu_has_native_bf16`):

- CUDA: bf16 where the GPU supports it, else fp16 with a gradient scaler;
- CPU with AMX-BF16 / AVX512-BF16: bf16;
- any other CPU: fp32 (bf16 is emulated there and slower than fp32).

The default stays ``off`` (fp32, the reference) so that a run's numbers do not depend
on the machine unless asked.  The loss is always computed in fp32 from the network's
output (``pred.float()``); weights and optimiser state stay fp32.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch

from e2depth_ros.errors import ConfigError

__all__ = ["AMP_CHOICES", "AmpPolicy", "resolve_amp"]

AMP_CHOICES = ("off", "auto", "bf16", "fp16")


def resolve_amp(choice: str, device: torch.device) -> str:
    """``off`` | ``bf16`` | ``fp16`` for this device (``auto`` decided as in the module docstring)."""
    if choice not in AMP_CHOICES:
        msg = f"--amp must be one of {AMP_CHOICES}, got {choice!r}"
        raise ConfigError(msg)
    if choice == "auto":
        if device.type == "cuda":
            return "bf16" if torch.cuda.is_bf16_supported() else "fp16"
        from e2depth_ros.model.precision import cpu_has_native_bf16

        return "bf16" if cpu_has_native_bf16() else "off"
    if choice == "fp16" and device.type != "cuda":
        msg = "--amp fp16 needs a CUDA device (fp16 autocast on CPU has no speed benefit); use bf16 or off"
        raise ConfigError(msg)
    return choice


@dataclass
class AmpPolicy:
    """Autocast context and loss scaling for one resolved mode on one device."""

    mode: str
    device: torch.device

    def __post_init__(self) -> None:
        self.scaler = torch.amp.GradScaler("cuda") if self.mode == "fp16" else None

    @property
    def dtype(self) -> torch.dtype | None:
        return {"bf16": torch.bfloat16, "fp16": torch.float16}.get(self.mode)

    def autocast(self) -> contextlib.AbstractContextManager:
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=self.dtype)

    def backward(self, loss: torch.Tensor) -> None:
        (self.scaler.scale(loss) if self.scaler is not None else loss).backward()

    def step(self, optimizer: torch.optim.Optimizer, clip: float, params) -> None:
        """Unscale (fp16), clip the gradient norm if ``clip > 0``, step, update the scale."""
        if self.scaler is not None:
            self.scaler.unscale_(optimizer)
        if clip > 0:
            torch.nn.utils.clip_grad_norm_(params, clip)
        if self.scaler is not None:
            self.scaler.step(optimizer)
            self.scaler.update()
        else:
            optimizer.step()

    def state_dict(self) -> dict | None:
        return self.scaler.state_dict() if self.scaler is not None else None

    def load_state_dict(self, state: dict | None) -> None:
        if self.scaler is not None and state:
            self.scaler.load_state_dict(state)
