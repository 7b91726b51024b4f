"""Hyper-parameters of the network, spelled with the official ``config['model']`` key names."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from e2depth_ros.errors import ConfigError

__all__ = ["ModelConfig"]

_RECURRENT = ("convlstm", "convgru")
_SKIPS = ("sum", "concat")
_NORMS = ("none", "BN", "IN")


@dataclass(frozen=True, slots=True)
class ModelConfig:
    """Architecture of :class:`~e2depth_ros.model.network.E2DepthNet`.

    Defaults are the official E2Depth "mixed" configuration
    (``train_e2depth_si_grad_loss_mixed.json``): 5 input bins, 3 recurrent
    encoders with 32 -> 64 -> 128 -> 256 channels, 2 residual blocks, sum skips,
    bilinear-upsample decoders, no normalisation.
    """

    num_bins: int = 5
    base_num_channels: int = 32
    num_encoders: int = 3
    num_residual_blocks: int = 2
    recurrent_block_type: str = "convlstm"
    skip_type: str = "sum"
    use_upsample_conv: bool = True
    norm: str = "none"

    def __post_init__(self) -> None:
        for name in ("num_bins", "base_num_channels", "num_encoders"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                msg = f"model config {name} must be a positive integer, got {value!r}"
                raise ConfigError(msg)
        if not isinstance(self.num_residual_blocks, int) or self.num_residual_blocks < 0:
            msg = f"model config num_residual_blocks must be a non-negative integer, got {self.num_residual_blocks!r}"
            raise ConfigError(msg)
        if self.recurrent_block_type not in _RECURRENT:
            msg = f"model config recurrent_block_type must be one of {_RECURRENT}, got {self.recurrent_block_type!r}"
            raise ConfigError(msg)
        if self.skip_type not in _SKIPS:
            msg = f"model config skip_type must be one of {_SKIPS}, got {self.skip_type!r}"
            raise ConfigError(msg)
        if self.norm not in _NORMS:
            msg = f"model config norm must be one of {_NORMS}, got {self.norm!r}"
            raise ConfigError(msg)

    @property
    def pad_multiple(self) -> int:
        """Inputs must be padded to a multiple of this (2^num_encoders) so that skip sums line up."""
        return 2**self.num_encoders

    @classmethod
    def from_official(cls, model_cfg: dict[str, Any]) -> ModelConfig:
        """Build from an official ``config['model']`` dict, with the official defaults.

        Like ``BaseE2VID``, missing keys fall back to ``num_encoders=4``, sum skips,
        base 32, 2 residual blocks, upsample-conv, no norm; ``num_bins`` is required.
        Unknown keys are rejected so that a different architecture is not loaded
        silently.  Official ``norm`` is ``str(config['norm'])``: anything other than
        "BN"/"IN" (e.g. "none", None) means no normalisation.
        """
        if not isinstance(model_cfg, dict):
            msg = f"official model config must be a dict, got {type(model_cfg).__name__}"
            raise ConfigError(msg)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(model_cfg) - known)
        if unknown:
            msg = f"official model config has unknown keys {unknown}"
            raise ConfigError(msg)
        if "num_bins" not in model_cfg:
            msg = "official model config lacks the required key 'num_bins'"
            raise ConfigError(msg)
        norm = str(model_cfg.get("norm", "none"))
        return cls(
            num_bins=_as_int(model_cfg, "num_bins", 5),
            base_num_channels=_as_int(model_cfg, "base_num_channels", 32),
            num_encoders=_as_int(model_cfg, "num_encoders", 4),
            num_residual_blocks=_as_int(model_cfg, "num_residual_blocks", 2),
            recurrent_block_type=str(model_cfg.get("recurrent_block_type", "convlstm")),
            skip_type=str(model_cfg.get("skip_type", "sum")),
            use_upsample_conv=bool(model_cfg.get("use_upsample_conv", True)),
            norm=norm if norm in ("BN", "IN") else "none",
        )

    def to_official(self) -> dict[str, Any]:
        """The official ``config['model']`` dict (same keys, same values)."""
        return asdict(self)


def _as_int(cfg: dict[str, Any], key: str, default: int) -> int:
    value = cfg.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float) or int(value) != value:
        msg = f"official model config {key} must be an integer, got {value!r}"
        raise ConfigError(msg)
    return int(value)
