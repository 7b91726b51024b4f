"""The node's model: checkpoint (or the shipped model, or opt-in random weights) -> estimator + identity.

The identity (file, weights sha256, canonical camera, precision path) goes into
``~/stats`` and ``/diagnostics`` so that a fleet can tell which model each robot runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from e2depth_ros.errors import CheckpointError, ConfigError
from e2depth_ros.model.precision import AUTO, resolve_precision, resolve_threads
from e2depth_ros.model.shipped import shipped_checkpoint

if TYPE_CHECKING:
    from rclpy.impl.rcutils_logger import RcutilsLogger

    from e2depth_ros.model import DepthEstimator
    from e2depth_ros.node.parameters import NodeConfig

__all__ = ["ModelIdentity", "load_estimator", "load_model"]


@dataclass(frozen=True, slots=True)
class ModelIdentity:
    """Which network runs, and how (``file`` empty: seeded random weights)."""

    file: str
    weights_sha256: str
    canonical_focal_px: float | None
    precision: str
    device: str

    def to_dict(self) -> dict:
        return {
            "file": self.file or "random weights",
            "weights_sha256": self.weights_sha256,
            "canonical_focal_px": self.canonical_focal_px,
            "precision": self.precision,
            "device": self.device,
        }


def load_estimator(cfg: NodeConfig, logger: RcutilsLogger) -> DepthEstimator:
    """Build the estimator from ``checkpoint`` (or the shipped model, or random weights if allowed)."""
    return load_model(cfg, logger)[0]


def load_model(cfg: NodeConfig, logger: RcutilsLogger) -> tuple[DepthEstimator, ModelIdentity]:
    """:func:`load_estimator` and the identity of what it loaded."""
    import torch

    from e2depth_ros.depth_encoding import DepthEncoding
    from e2depth_ros.model import DepthEstimator, E2DepthNet, ModelConfig, load_checkpoint
    from e2depth_ros.model.checkpoint import state_dict_sha256

    encoding = DepthEncoding(cfg.max_depth, cfg.alpha)
    path = Path(cfg.checkpoint).expanduser() if cfg.checkpoint else shipped_checkpoint()
    camera = None
    if path is None:
        if not cfg.allow_random_weights:
            msg = (
                "no checkpoint given and no shipped model in models/: "
                "pass checkpoint:=PATH (or allow_random_weights:=true for a demo)"
            )
            raise CheckpointError(msg)
        logger.warning("allow_random_weights: running RANDOM weights, the depth is meaningless (demo only)")
        torch.manual_seed(0)
        model = E2DepthNet(ModelConfig(num_bins=cfg.num_bins)).eval()
        sha256 = state_dict_sha256(model.state_dict())
    else:
        loaded = load_checkpoint(path)
        if (loaded.encoding.max_depth, loaded.encoding.alpha) != (encoding.max_depth, encoding.alpha):
            logger.warning(
                f"checkpoint {path} was trained with max_depth={loaded.encoding.max_depth}, "
                f"alpha={loaded.encoding.alpha}; using the parameters max_depth={encoding.max_depth}, "
                f"alpha={encoding.alpha}"
            )
        model, camera, sha256 = loaded.model, loaded.camera, loaded.sha256
        logger.info(f"checkpoint {path} (weights sha256 {sha256[:12]})")
        if not cfg.checkpoint:
            card = path.with_suffix(".md")
            logger.warning(
                f"no checkpoint parameter: using the shipped model {path.name}, a smoke-test model trained on "
                f"synthetic data only (see {card.name if card.exists() else 'models/README.md'}); "
                "pass checkpoint:=PATH for real use"
            )
    if model.num_bins != cfg.num_bins:
        msg = f"parameter num_bins = {cfg.num_bins} does not match the checkpoint's {model.num_bins} input bins"
        raise ConfigError(msg)
    precision = resolve_precision(cfg.precision, cfg.device)
    if cfg.precision == AUTO:
        logger.info(f"precision auto: running {precision} on {cfg.device}")
    threads = resolve_threads(cfg.num_threads, precision, cfg.device)
    if threads is not None:
        torch.set_num_threads(threads)
    if not cfg.num_threads:
        logger.info(f"num_threads 0: {threads or torch.get_num_threads()} torch thread(s) for {precision}")
    estimator = DepthEstimator(model, device=cfg.device, precision=precision, encoding=encoding, camera=camera)
    identity = ModelIdentity(
        file=str(path.resolve()) if path is not None else "",
        weights_sha256=sha256,
        canonical_focal_px=camera.canonical_focal_px if camera is not None else None,
        precision=estimator.precision,
        device=cfg.device,
    )
    return estimator, identity
