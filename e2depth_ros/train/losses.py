"""E2Depth training losses: scale-invariant + multi-scale gradient matching.

All inputs are normalised log depth ``(N, 1, H, W)`` (network output and target in
[0, 1]); NaN in the target marks invalid pixels.  Official reference:
``e2depth/model/loss.py`` (``scale_invariant_loss``, ``MultiScaleGradient``), with the
gradient computed like ``kornia.filters.spatial_gradient`` (Sobel normalised by 8,
replicate padding) without depending on kornia.

Reductions, and why there are two:

* SI ``pooled`` (official) takes the means over all valid pixels of the whole batch;
  ``per_sample`` computes one SI value per sample and averages them, so that the
  scale term is not shared between different scenes.
* gradient ``sum`` (official) sums over batch, channel and the x/y pair, so the loss
  grows with the batch size; ``mean`` divides that by the batch size.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F  # noqa: N812 - the usual torch alias

from e2depth_ros.errors import ConfigError

__all__ = [
    "SIGradLoss",
    "multi_scale_gradient_loss",
    "scale_invariant_loss",
    "spatial_gradient",
]

SI_REDUCTIONS = ("pooled", "per_sample")
GRAD_REDUCTIONS = ("sum", "mean")


def _check(value: str, allowed: tuple[str, ...], name: str) -> None:
    if value not in allowed:
        msg = f"{name} must be one of {allowed}, got {value!r}"
        raise ConfigError(msg)


def _si(d: torch.Tensor, valid: torch.Tensor, n_lambda: float) -> torch.Tensor:
    """``mean(d^2) - lambda * mean(d)^2`` over ``valid``; 0 (still differentiable) if none."""
    n = valid.sum()
    d = torch.where(valid, d, torch.zeros_like(d))
    if int(n) == 0:
        return d.sum() * 0.0
    return (d**2).sum() / n - n_lambda * (d.sum() / n) ** 2


def scale_invariant_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    *,
    weight: float = 1.0,
    n_lambda: float = 1.0,
    reduction: str = "pooled",
) -> torch.Tensor:
    """Scale-invariant loss on log depth, NaN targets masked out.

    Args:
        pred: (N, 1, H, W) predicted log depth.
        target: (N, 1, H, W) target log depth, NaN = invalid.
        weight: overall factor (official ``weight``).
        n_lambda: weight of the squared-mean term (official ``n_lambda``; 1 = fully scale invariant).
        reduction: ``pooled`` (official) or ``per_sample``.
    """
    _check(reduction, SI_REDUCTIONS, "SI reduction")
    d = pred - target
    valid = ~torch.isnan(d)
    if reduction == "pooled":
        return weight * _si(d, valid, n_lambda)
    losses = [_si(d[i], valid[i], n_lambda) for i in range(d.shape[0]) if bool(valid[i].any())]
    if not losses:
        return d.nan_to_num(0.0).sum() * 0.0
    return weight * torch.stack(losses).mean()


def spatial_gradient(x: torch.Tensor) -> torch.Tensor:
    """Sobel gradient ``(N, C, 2, H, W)`` (x then y), kernels divided by 8, replicate padding.

    Matches ``kornia.filters.spatial_gradient(x, mode="sobel", order=1, normalized=True)``.
    """
    n, c, h, w = x.shape
    kx = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]], dtype=x.dtype, device=x.device) / 8.0
    kernels = torch.stack([kx, kx.t()]).unsqueeze(1)  # (2, 1, 3, 3)
    padded = F.pad(x.reshape(n * c, 1, h, w), (1, 1, 1, 1), mode="replicate")
    return F.conv2d(padded, kernels).reshape(n, c, 2, h, w)


def multi_scale_gradient_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    *,
    num_scales: int = 4,
    start_scale: int = 1,
    reduction: str = "sum",
) -> torch.Tensor:
    """Gradient matching on the residual ``pred - target`` at average-pooled scales 1, 2, 4, 8.

    The residual is set to 0 where the target is NaN (official), pooled with
    ``avg_pool2d(k=s, stride=s)``, and the mean absolute Sobel gradient per sample,
    channel and direction is summed (``sum``) or summed and divided by N (``mean``).
    The result is divided by ``num_scales``.  Scales larger than the image are skipped
    (the official code would crash on them).
    """
    _check(reduction, GRAD_REDUCTIONS, "gradient reduction")
    residual = pred - target
    residual = torch.where(torch.isnan(target), torch.zeros_like(residual), residual)
    total = residual.sum() * 0.0
    h, w = residual.shape[-2:]
    for i in range(num_scales):
        s = start_scale * 2**i
        if s > h or s > w:
            break
        pooled = F.avg_pool2d(residual, kernel_size=s, stride=s) if s > 1 else residual
        per_map = spatial_gradient(pooled).abs().mean(dim=(3, 4))  # (N, C, 2)
        total = total + per_map.sum()
    if reduction == "mean":
        total = total / residual.shape[0]
    return total / num_scales


@dataclass(frozen=True)
class SIGradLoss:
    """Per-step loss ``SI + grad_weight * gradient`` (official mixed config: 1.0 and 0.25)."""

    grad_weight: float = 0.25
    si_weight: float = 1.0
    si_lambda: float = 1.0
    si_reduction: str = "pooled"
    grad_reduction: str = "sum"
    num_scales: int = 4

    def __post_init__(self) -> None:
        _check(self.si_reduction, SI_REDUCTIONS, "SI reduction")
        _check(self.grad_reduction, GRAD_REDUCTIONS, "gradient reduction")

    def __call__(self, pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """Return ``(total, {"si": ..., "grad": ...})`` for one time step."""
        si = scale_invariant_loss(
            pred, target, weight=self.si_weight, n_lambda=self.si_lambda, reduction=self.si_reduction
        )
        grad = multi_scale_gradient_loss(pred, target, num_scales=self.num_scales, reduction=self.grad_reduction)
        total = si + self.grad_weight * grad
        return total, {"si": float(si.detach()), "grad": float(grad.detach())}
