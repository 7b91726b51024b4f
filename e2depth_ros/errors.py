"""Narrow error types: callers catch these, log, count; CLIs print one line and exit non-zero."""

from __future__ import annotations

__all__ = [
    "BagError",
    "CheckpointError",
    "ConfigError",
    "DecodeError",
    "E2DepthError",
    "SetupError",
]


class E2DepthError(Exception):
    """Base of every error this project raises on purpose."""


class DecodeError(E2DepthError, ValueError):
    """A message or buffer cannot be decoded (truncated, lying counts, unknown encoding)."""


class CheckpointError(E2DepthError):
    """A checkpoint is missing, corrupted, truncated or does not match the model."""


class ConfigError(E2DepthError, ValueError):
    """A parameter or configuration value is out of range or inconsistent."""


class BagError(E2DepthError):
    """A bag cannot be read or lacks the topics a job needs."""


class SetupError(E2DepthError):
    """An installation step failed."""
