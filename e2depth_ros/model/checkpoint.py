"""Checkpoint I/O: official ``.pth.tar`` layouts and our own, without executing anything from the pickle.

Layouts read (all ``torch.save`` pickles, loaded with ``weights_only=True``):

* ``official_full``: the official trainer's ``{arch, epoch, logger, state_dict,
  optimizer, monitor_best, config}``; hyper-parameters in ``config['model']``.
* ``official_compressed``: ``scripts/compress_model.py``'s ``{arch, state_dict, model}``.
* ``e2depth_ros``: ours, ``{format, format_version, arch, model, state_dict,
  depth_encoding, meta}`` and, optionally, ``camera`` (the training camera:
  ``{canonical_focal_px, sensor: [w, h]}``).  It is a superset of the compressed layout, so the
  official ``load_model`` reads it too.

The official loader does ``eval(arch)``; here ``arch`` is only compared with the
one supported name, and the hyper-parameters go through :class:`ModelConfig`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import re
import secrets
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from e2depth_ros.camera.intrinsics import OFFICIAL_CAMERA, ModelCamera
from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.errors import CheckpointError, ConfigError
from e2depth_ros.model.config import ModelConfig
from e2depth_ros.model.network import E2DepthNet

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "OFFICIAL_ARCH",
    "LoadedCheckpoint",
    "atomic_torch_save",
    "check_state_dict",
    "load_checkpoint",
    "official_payload",
    "save_checkpoint",
    "state_dict_sha256",
]

log = logging.getLogger(__name__)

FORMAT_NAME = "e2depth_ros"
FORMAT_VERSION = 1
OFFICIAL_ARCH = "E2VIDRecurrent"

Layout = Literal["official_full", "official_compressed", "e2depth_ros"]

#: numpy types an old checkpoint may pickle in its metadata (e.g. ``monitor_best``);
#: allowed for ``weights_only`` loading, nothing else is.
_SAFE_NUMPY_GLOBALS: list[Any] = [np.dtype, *{type(np.dtype(c)) for c in "?bhilqBHILQefdg"}]
for _mod in ("numpy._core.multiarray", "numpy.core.multiarray"):
    try:
        _SAFE_NUMPY_GLOBALS.append(__import__(_mod, fromlist=["scalar"]).scalar)
        break
    except (ImportError, AttributeError):
        continue


@dataclass(frozen=True, slots=True)
class LoadedCheckpoint:
    """A network ready for ``eval()``, with everything the file said about it.

    ``camera`` is the training camera: from the file's ``camera`` entry, the documented
    :data:`~e2depth_ros.camera.OFFICIAL_CAMERA` for official layouts, None for our files
    written before cameras were recorded (no canonical transform for those).
    """

    model: E2DepthNet
    config: ModelConfig
    encoding: DepthEncoding
    meta: dict = field(default_factory=dict)
    layout: Layout = "e2depth_ros"
    path: str = ""
    sha256: str = ""
    camera: ModelCamera | None = None


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> LoadedCheckpoint:
    """Read any supported layout and return the model with its weights (strict key/shape check).

    Raises:
        CheckpointError: missing, unreadable, truncated or corrupted file, unknown
            arch, bad hyper-parameters, or weights that do not match the
            architecture (the message lists missing/unexpected keys and shape diffs).
    """
    path = Path(path)
    raw = _torch_load(path, map_location)
    if not isinstance(raw, dict) or "state_dict" not in raw:
        keys = sorted(raw)[:10] if isinstance(raw, dict) else type(raw).__name__
        msg = f"{path}: not an E2Depth checkpoint (no 'state_dict'; top level: {keys})"
        raise CheckpointError(msg)
    arch = raw.get("arch", OFFICIAL_ARCH)
    if arch != OFFICIAL_ARCH:
        msg = f"{path}: unsupported arch {arch!r}, only {OFFICIAL_ARCH!r} (the E2Depth recurrent UNet) is supported"
        raise CheckpointError(msg)

    layout, model_cfg = _layout_and_config(path, raw)
    try:
        config = ModelConfig.from_official(model_cfg)
    except ConfigError as err:
        msg = f"{path}: bad model hyper-parameters: {err}"
        raise CheckpointError(msg) from err
    state_dict = raw["state_dict"]
    if not isinstance(state_dict, dict) or not all(isinstance(v, torch.Tensor) for v in state_dict.values()):
        msg = f"{path}: 'state_dict' is not a mapping of names to tensors"
        raise CheckpointError(msg)

    model = E2DepthNet(config)
    check_state_dict(model, state_dict, source=str(path))
    model.load_state_dict(state_dict, strict=True)
    model.eval()

    encoding = DepthEncoding()
    meta: dict = {}
    camera: ModelCamera | None = OFFICIAL_CAMERA
    if layout == "e2depth_ros":
        try:
            encoding = DepthEncoding(**raw.get("depth_encoding", {}))
        except (TypeError, ConfigError) as err:
            msg = f"{path}: bad depth_encoding {raw.get('depth_encoding')!r}: {err}"
            raise CheckpointError(msg) from err
        meta = dict(raw.get("meta") or {})
        try:
            camera = ModelCamera.from_dict(raw["camera"]) if raw.get("camera") is not None else None
        except ConfigError as err:
            msg = f"{path}: {err}"
            raise CheckpointError(msg) from err
    else:
        meta = {k: raw[k] for k in ("epoch", "monitor_best") if k in raw}
    sha = state_dict_sha256(state_dict)
    log.info("loaded %s checkpoint %s (%s, weights sha256 %s)", layout, path, config, sha[:12])
    return LoadedCheckpoint(model, config, encoding, meta, layout, str(path), sha, camera)


def check_state_dict(model: torch.nn.Module, state_dict: dict[str, torch.Tensor], *, source: str) -> None:
    """Raise :class:`CheckpointError` naming every missing/unexpected key and shape diff, and non-finite weights."""
    expected = model.state_dict()
    missing = [k for k in expected if k not in state_dict]
    unexpected = [k for k in state_dict if k not in expected]
    shapes = [
        f"{k}: file {tuple(state_dict[k].shape)} vs model {tuple(v.shape)}"
        for k, v in expected.items()
        if k in state_dict and state_dict[k].shape != v.shape
    ]
    problems = []
    if missing:
        problems.append(f"missing keys {_head(missing)}")
    if unexpected:
        problems.append(f"unexpected keys {_head(unexpected)}")
    if shapes:
        problems.append(f"shape mismatches {_head(shapes)}")
    if problems:
        msg = f"{source}: weights do not match the architecture: " + "; ".join(problems)
        raise CheckpointError(msg)
    bad = [k for k, v in state_dict.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        msg = f"{source}: non-finite values in weights {_head(bad)}"
        raise CheckpointError(msg)


def official_payload(model: E2DepthNet, layout: Layout = "official_compressed") -> dict[str, Any]:
    """The dict the official code would save for ``model`` (``official_full`` or ``official_compressed``).

    Useful to hand our weights to the official implementation and in tests.
    """
    state_dict = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    if layout == "official_compressed":
        return {"arch": OFFICIAL_ARCH, "state_dict": state_dict, "model": model.config.to_official()}
    if layout == "official_full":
        return {
            "arch": OFFICIAL_ARCH,
            "epoch": 0,
            "logger": None,
            "state_dict": state_dict,
            "optimizer": {},
            "monitor_best": math.inf,
            "config": {"arch": OFFICIAL_ARCH, "model": model.config.to_official()},
        }
    msg = f"unknown official layout {layout!r}"
    raise ConfigError(msg)


def save_checkpoint(
    path: str | os.PathLike,
    model: E2DepthNet,
    *,
    encoding: DepthEncoding | None = None,
    meta: dict | None = None,
    camera: ModelCamera | None = None,
) -> str:
    """Write our layout atomically; returns the weights' sha256.

    ``meta`` is provenance (e.g. ``data``, ``steps``, ``metrics``) and must be
    JSON-serialisable so that ``weights_only`` loading accepts it; ``git_sha``,
    ``torch_version`` and ``weights_sha256`` are added when absent.  ``camera`` is
    the training camera (canonical focal length), written as the ``camera`` entry.
    """
    encoding = encoding or DepthEncoding()
    try:
        meta = json.loads(json.dumps(meta or {}))  # plain types only, so weights_only loading accepts them
    except (TypeError, ValueError) as err:
        msg = f"checkpoint meta must be JSON-serialisable: {err}"
        raise ConfigError(msg) from err
    state_dict = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    sha = state_dict_sha256(state_dict)
    meta.setdefault("git_sha", _git_sha())
    meta.setdefault("torch_version", str(torch.__version__))
    meta["weights_sha256"] = sha
    payload = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "arch": OFFICIAL_ARCH,
        "model": model.config.to_official(),
        "state_dict": state_dict,
        "depth_encoding": {"max_depth": encoding.max_depth, "alpha": encoding.alpha},
        "meta": meta,
    }
    if camera is not None:
        payload["camera"] = camera.to_dict()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_torch_save(payload, path)
    log.info("saved checkpoint %s (weights sha256 %s)", path, sha[:12])
    return sha


def atomic_torch_save(obj: object, path: Path) -> None:
    """``torch.save`` that never leaves a half-written ``path``: a killed run keeps the previous file.

    A unique name opened exclusively is atomic like mkstemp, but keeps the umask's mode (checkpoints get shipped).
    """
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    try:
        with open(tmp, "xb") as fh:
            torch.save(obj, fh)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def state_dict_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    """Hash of names, dtypes, shapes and bytes: identifies weights independently of the file layout."""
    digest = hashlib.sha256()
    for name in sorted(state_dict):
        tensor = state_dict[name].detach().cpu().contiguous()
        digest.update(f"{name}:{tensor.dtype}:{tuple(tensor.shape)};".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def _torch_load(path: Path, map_location: str | torch.device) -> Any:
    if not path.is_file():
        msg = f"{path}: checkpoint file not found"
        raise CheckpointError(msg)
    try:
        with torch.serialization.safe_globals(_SAFE_NUMPY_GLOBALS):
            return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises many types for a bad file
        text = str(err).strip()
        if "Weights only load failed" in text:
            # torch's text advises retrying with weights_only=False, i.e. running the file's code: never
            found = re.search(r"Unsupported global: GLOBAL (\S+)", text)
            if found:
                msg = f"{path}: refusing to load a checkpoint that needs code to unpickle (it pickles {found.group(1)})"
                raise CheckpointError(msg) from None
            detail = re.search(r"WeightsUnpickler error: ([^\n]*)", text)
            reason = detail.group(1).strip() if detail else "not a weights-only pickle"
            msg = f"{path}: cannot read checkpoint (corrupted, truncated or unsafe pickle): {reason}"
            raise CheckpointError(msg) from None
        first = text.splitlines()[0] if text else type(err).__name__
        msg = f"{path}: cannot read checkpoint (corrupted, truncated or unsafe pickle): {first}"
        raise CheckpointError(msg) from err


def _layout_and_config(path: Path, raw: dict) -> tuple[Layout, dict]:
    """Which layout, and its ``config['model']`` dict (official precedence: ``model`` first)."""
    if raw.get("format") == FORMAT_NAME:
        version = raw.get("format_version")
        if version != FORMAT_VERSION:
            msg = f"{path}: {FORMAT_NAME} format_version {version!r} is not supported (expected {FORMAT_VERSION})"
            raise CheckpointError(msg)
        layout: Layout = "e2depth_ros"
    elif "model" in raw:
        layout = "official_compressed"
    elif isinstance(raw.get("config"), dict):
        layout = "official_full"
    else:
        msg = f"{path}: no model hyper-parameters (neither 'model' nor 'config'['model'])"
        raise CheckpointError(msg)
    cfg = raw["model"] if "model" in raw else raw["config"].get("model")
    if not isinstance(cfg, dict):
        msg = f"{path}: model hyper-parameters are not a dict: {cfg!r}"
        raise CheckpointError(msg)
    return layout, cfg


def _git_sha() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def _head(items: list[str], n: int = 8) -> str:
    shown = ", ".join(items[:n])
    return f"[{shown}{', ...' if len(items) > n else ''}] ({len(items)})"
