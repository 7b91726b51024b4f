"""``e2depth average``: the weight mean of checkpoints, refused across architectures or cameras."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from e2depth_ros.camera import ModelCamera
from e2depth_ros.errors import ConfigError
from e2depth_ros.model import E2DepthNet, ModelConfig
from e2depth_ros.model.checkpoint import load_checkpoint, save_checkpoint
from e2depth_ros.train.average import average_checkpoints, main

SMALL = ModelConfig(base_num_channels=4, num_encoders=2, num_residual_blocks=1)
CAMERA = ModelCamera(100.0, (172, 129), "test")


def _saved(tmp_path: Path, seed: int, config: ModelConfig = SMALL, camera: ModelCamera | None = CAMERA) -> Path:
    torch.manual_seed(seed)
    path = tmp_path / f"c{seed}_{config.base_num_channels}_{camera is None}.pt"
    command = ["e2depth", "train", "--seed", str(seed)]
    meta = {"steps": 100 * seed, "command": command, "metrics": {"abs_rel": 0.1 * seed}}
    save_checkpoint(path, E2DepthNet(config), meta=meta, camera=camera)
    return path


def test_the_average_is_the_mean_of_every_weight_and_keeps_camera_and_provenance(tmp_path: Path) -> None:
    paths = [_saved(tmp_path, s) for s in (1, 2, 3)]
    out = tmp_path / "avg.pt"
    assert main([*map(str, paths), "--out", str(out)]) == 0
    avg = load_checkpoint(out)
    states = [load_checkpoint(p).model.state_dict() for p in paths]
    for key, value in avg.model.state_dict().items():
        expected = sum(s[key].double() for s in states) / 3
        torch.testing.assert_close(value.double(), expected, rtol=0, atol=1e-7)
    assert avg.camera == load_checkpoint(paths[0]).camera
    sources = avg.meta["averaged_from"]
    assert [s["step"] for s in sources] == [100, 200, 300]
    assert [s["weights_sha256"] for s in sources] == [load_checkpoint(p).sha256 for p in paths]
    assert [s["command"][-1] for s in sources] == ["1", "2", "3"]
    assert [s["share"] for s in sources] == pytest.approx([1 / 3] * 3)
    # the first input's own steps and validation metrics do not describe the mean
    assert "metrics" not in avg.meta and "steps" not in avg.meta


def test_weights_lean_the_mean_and_are_recorded_as_shares(tmp_path: Path) -> None:
    paths = [_saved(tmp_path, s) for s in (1, 2)]
    out = tmp_path / "weighted.pt"
    assert main([*map(str, paths), "--weights", "3", "1", "--out", str(out)]) == 0
    avg = load_checkpoint(out)
    a, b = (load_checkpoint(p).model.state_dict() for p in paths)
    for key, value in avg.model.state_dict().items():
        torch.testing.assert_close(value.double(), 0.75 * a[key].double() + 0.25 * b[key].double(), rtol=0, atol=1e-7)
    assert [s["share"] for s in avg.meta["averaged_from"]] == [0.75, 0.25]
    # equal weights are the uniform mean, bit for bit
    equal = average_checkpoints(paths, [2.0, 2.0]).model.state_dict()
    for key, value in average_checkpoints(paths).model.state_dict().items():
        assert torch.equal(value, equal[key])


@pytest.mark.parametrize(
    ("weights", "match"), [([1.0], "2 checkpoints"), ([1.0, 0.0], "positive"), ([1.0, float("nan")], "positive")]
)
def test_bad_weights_are_refused(tmp_path: Path, weights: list[float], match: str) -> None:
    paths = [_saved(tmp_path, s) for s in (1, 2)]
    with pytest.raises(ConfigError, match=match):
        average_checkpoints(paths, weights)


def test_different_models_are_not_averaged(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = _saved(tmp_path, 1)
    with pytest.raises(ConfigError, match="architecture"):
        average_checkpoints([a, _saved(tmp_path, 2, ModelConfig(base_num_channels=8))])
    with pytest.raises(ConfigError, match="camera"):
        average_checkpoints([a, _saved(tmp_path, 3, camera=None)])
    with pytest.raises(ConfigError, match="camera"):
        average_checkpoints([a, _saved(tmp_path, 4, camera=ModelCamera(64.0, CAMERA.sensor, "test"))])
    with pytest.raises(ConfigError, match="at least two"):
        average_checkpoints([a])
    out = tmp_path / "never.pt"
    assert main([str(a), str(tmp_path / "missing.pt"), "--out", str(out)]) == 1
    assert "e2depth average:" in capsys.readouterr().err
    assert not out.exists()


def test_phases_with_different_training_sensors_average_and_keep_the_first_ones(tmp_path: Path) -> None:
    """Two phases of one lineage on other data mixes record other sensor sizes, not another camera."""
    a = _saved(tmp_path, 1)
    b = _saved(tmp_path, 2, camera=ModelCamera(CAMERA.canonical_focal_px, (110, 83), "test"))
    avg = average_checkpoints([a, b])
    assert avg.camera == load_checkpoint(a).camera
    assert len(avg.meta["averaged_from"]) == 2
