"""Checkpoints and the training camera; unsafe pickles; CLIs with the shipped model and ``precision auto``."""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import pytest
import torch

from e2depth_ros.camera import OFFICIAL_CAMERA, ModelCamera
from e2depth_ros.errors import CheckpointError
from e2depth_ros.model import DepthEstimator, E2DepthNet, ModelConfig, load_checkpoint, save_checkpoint
from e2depth_ros.model.checkpoint import official_payload
from e2depth_ros.model.precision import resolve_precision
from e2depth_ros.model.shipped import require_checkpoint, shipped_checkpoint

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "official_fixture"


def _net() -> E2DepthNet:
    torch.manual_seed(0)
    return E2DepthNet(ModelConfig(base_num_channels=4))


def test_camera_round_trip_and_defaults(tmp_path) -> None:
    save_checkpoint(tmp_path / "cam.pth", _net(), camera=ModelCamera(100.0, (160, 120)))
    loaded = load_checkpoint(tmp_path / "cam.pth")
    assert loaded.camera == ModelCamera(100.0, (160, 120), "checkpoint")
    assert DepthEstimator.from_checkpoint(tmp_path / "cam.pth").camera == loaded.camera
    save_checkpoint(tmp_path / "old.pth", _net())  # written as before cameras were recorded
    assert load_checkpoint(tmp_path / "old.pth").camera is None
    torch.save(official_payload(_net(), "official_full"), tmp_path / "official.pth.tar")
    assert load_checkpoint(tmp_path / "official.pth.tar").camera == OFFICIAL_CAMERA
    assert OFFICIAL_CAMERA.canonical_focal_px == 226.0 and "MVSEC" in OFFICIAL_CAMERA.source


def test_a_bad_camera_entry_is_a_checkpoint_error(tmp_path) -> None:
    save_checkpoint(tmp_path / "c.pth", _net(), camera=ModelCamera(100.0))
    raw = torch.load(tmp_path / "c.pth", weights_only=True)
    raw["camera"] = {"canonical_focal_px": -5.0}
    torch.save(raw, tmp_path / "bad.pth")
    with pytest.raises(CheckpointError, match="canonical_focal_px must be a positive"):
        load_checkpoint(tmp_path / "bad.pth")


class _Payload:
    """Stands for anything a malicious or careless pickle could carry."""


def test_a_pickle_with_code_gets_one_line_without_advice_to_trust_it(tmp_path) -> None:
    path = tmp_path / "evil.pth"
    torch.save({"state_dict": {}, "extra": collections.OrderedDict(a=_Payload())}, path)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    text = str(info.value)
    assert "refusing to load a checkpoint that needs code to unpickle" in text and "_Payload" in text
    assert "weights_only" not in text and "\n" not in text and "allowlist" not in text
    assert info.value.__cause__ is None


def test_precision_auto_resolves_by_cpu_features_everywhere() -> None:
    est = DepthEstimator(_net(), precision="auto")
    assert est.precision == resolve_precision("auto", "cpu") and est.precision != "auto"
    voxel = np.zeros((5, 24, 32), np.float32)
    assert est.step(voxel)[1].shape == (24, 32)


def test_clis_fall_back_to_the_shipped_model() -> None:
    assert require_checkpoint(Path("x.pth")) == Path("x.pth")
    shipped = shipped_checkpoint()
    assert shipped is not None and require_checkpoint(None) == shipped
