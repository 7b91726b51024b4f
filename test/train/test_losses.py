"""Losses against explicit small references written out in this file."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from e2depth_ros.errors import ConfigError
from e2depth_ros.train.losses import SIGradLoss, multi_scale_gradient_loss, scale_invariant_loss, spatial_gradient

NAN = float("nan")


def _t(a) -> torch.Tensor:
    return torch.tensor(a, dtype=torch.float64)


def test_si_pooled_by_hand() -> None:
    pred = _t([[[[0.6, 0.4], [1.0, 0.2]]]])
    target = _t([[[[0.5, 0.5], [0.7, NAN]]]])
    # d = 0.1, -0.1, 0.3 -> mean d^2 = 0.11/3, mean d = 0.1
    assert float(scale_invariant_loss(pred, target)) == pytest.approx(0.11 / 3 - 0.01)
    assert float(scale_invariant_loss(pred, target, n_lambda=0.0)) == pytest.approx(0.11 / 3)
    assert float(scale_invariant_loss(pred, target, weight=2.0, n_lambda=0.5)) == pytest.approx(2 * (0.11 / 3 - 0.005))


def test_si_is_invariant_to_a_global_log_shift() -> None:
    target = torch.rand(2, 1, 4, 4, dtype=torch.float64)
    assert float(scale_invariant_loss(target + 0.3, target)) == pytest.approx(0.0, abs=1e-12)


def test_si_per_sample_vs_pooled() -> None:
    target = torch.zeros(2, 1, 1, 2, dtype=torch.float64)
    pred = _t([[[[0.2, 0.2]]], [[[0.0, 0.4]]]])
    # sample 0: d = (0.2, 0.2) -> 0; sample 1: d = (0, 0.4) -> 0.08 - 0.04 = 0.04
    assert float(scale_invariant_loss(pred, target, reduction="per_sample")) == pytest.approx(0.02)
    # pooled: d = 0.2, 0.2, 0, 0.4 -> mean d^2 = 0.06, mean d = 0.2
    assert float(scale_invariant_loss(pred, target, reduction="pooled")) == pytest.approx(0.06 - 0.04)


def test_si_all_nan_is_zero_and_differentiable() -> None:
    pred = torch.rand(1, 1, 2, 2, requires_grad=True)
    loss = scale_invariant_loss(pred, torch.full((1, 1, 2, 2), NAN))
    loss.backward()
    assert float(loss.detach()) == 0.0
    assert torch.all(pred.grad == 0)


def _sobel_reference(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Explicit loop: Sobel/8 cross-correlation with replicate (clamped) borders."""
    h, w = img.shape
    kx = np.array([[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]]) / 8.0
    gx, gy = np.zeros_like(img), np.zeros_like(img)
    for i in range(h):
        for j in range(w):
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    v = img[min(max(i + di, 0), h - 1), min(max(j + dj, 0), w - 1)]
                    gx[i, j] += kx[di + 1, dj + 1] * v
                    gy[i, j] += kx[dj + 1, di + 1] * v
    return gx, gy


def test_spatial_gradient_matches_loop_and_ramp() -> None:
    rng = np.random.default_rng(0)
    img = rng.random((4, 5))
    g = spatial_gradient(_t(img)[None, None])
    gx, gy = _sobel_reference(img)
    np.testing.assert_allclose(g[0, 0, 0].numpy(), gx, atol=1e-12)
    np.testing.assert_allclose(g[0, 0, 1].numpy(), gy, atol=1e-12)
    ramp = np.tile(np.arange(5.0), (3, 1))  # slope 1 along x
    gr = spatial_gradient(_t(ramp)[None, None])[0, 0, 0].numpy()
    np.testing.assert_allclose(gr[:, 1:-1], 1.0)
    np.testing.assert_allclose(gr[:, [0, -1]], 0.5)  # replicate border halves the difference


def _msg_reference(pred: np.ndarray, target: np.ndarray) -> float:
    """Residual, NaN -> 0, block-mean pooling, mean |Sobel| per map, summed, / 4 scales."""
    residual = np.where(np.isnan(target), 0.0, pred - target)
    total = 0.0
    for s in (1, 2, 4, 8):
        n, c, h, w = residual.shape
        pooled = residual[:, :, : h // s * s, : w // s * s].reshape(n, c, h // s, s, w // s, s).mean(axis=(3, 5))
        for i in range(n):
            for ch in range(c):
                gx, gy = _sobel_reference(pooled[i, ch])
                total += np.abs(gx).mean() + np.abs(gy).mean()
    return total / 4


def test_multi_scale_gradient_matches_reference_and_batch_sum() -> None:
    rng = np.random.default_rng(1)
    pred = rng.random((2, 1, 16, 18))
    target = rng.random((2, 1, 16, 18))
    target[0, 0, 3:6, 2:9] = NAN
    got = float(multi_scale_gradient_loss(_t(pred), _t(target)))
    assert got == pytest.approx(_msg_reference(pred, target), rel=1e-10)
    mean = float(multi_scale_gradient_loss(_t(pred), _t(target), reduction="mean"))
    assert mean == pytest.approx(got / 2, rel=1e-12)
    single = float(multi_scale_gradient_loss(_t(pred[:1]), _t(target[:1])))
    doubled = float(multi_scale_gradient_loss(_t(pred[[0, 0]]), _t(target[[0, 0]])))
    assert doubled == pytest.approx(2 * single)  # official: loss grows with the batch size


def test_total_loss_weights_and_nan_safe_gradients() -> None:
    rng = np.random.default_rng(2)
    target = _t(rng.random((1, 1, 8, 8)))
    target[0, 0, 0, :] = NAN
    pred = _t(rng.random((1, 1, 8, 8))).requires_grad_(True)
    total, parts = SIGradLoss()(pred, target)
    assert float(total.detach()) == pytest.approx(parts["si"] + 0.25 * parts["grad"])
    total.backward()
    assert torch.isfinite(pred.grad).all()
    assert float(pred.grad.abs().sum()) > 0


def test_bad_reductions() -> None:
    x = torch.zeros(1, 1, 2, 2)
    with pytest.raises(ConfigError, match=r"SI reduction must be one of .* got 'median'"):
        scale_invariant_loss(x, x, reduction="median")
    with pytest.raises(ConfigError, match=r"gradient reduction must be one of .* got 'max'"):
        SIGradLoss(grad_reduction="max")
