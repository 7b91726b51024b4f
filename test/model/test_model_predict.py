"""``e2depth predict`` end to end: official event files -> voxels -> depth equal to the official outputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from e2depth_ros.cli import main as e2depth

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "official_fixture"
EVENTS = [str(p) for p in sorted(FIXTURE.glob("events_0*.npy"))]


@pytest.mark.parametrize(
    "camera",
    [[], ["--canonical-camera", "off", "--focal-px", "113"], ["--focal-px", "226"], ["--focal-px", "224"]],
    ids=["no-focal", "transform-off", "scale-1", "within-2-percent"],
)
def test_events_reproduce_the_official_outputs(tmp_path, camera):
    out = tmp_path / "out.npz"
    argv = ["predict", "--events", *EVENTS, "--height", "100", "--width", "140", *camera]
    argv += ["--checkpoint", str(FIXTURE / "official_full.pth.tar"), "--output", str(out)]
    assert e2depth(argv) == 0
    result = np.load(out)
    assert set(result.files) == {"log_depth", "depth_m", "voxels"}
    assert result["log_depth"].dtype == result["depth_m"].dtype == np.float32
    np.testing.assert_allclose(result["voxels"], np.load(FIXTURE / "voxels.npy"), rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(result["log_depth"], np.load(FIXTURE / "pred_log_depth.npy"), rtol=0, atol=1e-5)
    np.testing.assert_allclose(result["depth_m"], np.load(FIXTURE / "pred_depth_m.npy"), rtol=5e-5, atol=1e-4)


def test_a_real_focal_change_maps_the_events_and_returns_sensor_sized_depth(tmp_path):
    out = tmp_path / "out.npz"
    argv = ["predict", "--events", *EVENTS, "--height", "100", "--width", "140", "--focal-px", "452"]
    argv += ["--checkpoint", str(FIXTURE / "official_full.pth.tar"), "--output", str(out)]
    assert e2depth(argv) == 0  # the official camera is 226 px: scale 0.5
    result = np.load(out)
    assert result["voxels"].shape == (4, 5, 50, 70) and result["log_depth"].shape == (4, 100, 140)
    assert np.abs(result["log_depth"] - np.load(FIXTURE / "pred_log_depth.npy")).max() > 1e-3
    voxels = ["predict", "--voxels", str(FIXTURE / "voxels.npy"), "--focal-px", "452", "--output", str(out)]
    assert e2depth([*voxels, "--checkpoint", str(FIXTURE / "official_full.pth.tar")]) == 1  # needs events


def test_voxels_input(tmp_path):
    out = tmp_path / "out.npz"
    argv = ["predict", "--voxels", str(FIXTURE / "voxels.npy"), "--output", str(out)]
    argv += ["--checkpoint", str(FIXTURE / "official_compressed.pth.tar")]
    assert e2depth(argv) == 0
    result = np.load(out)
    assert set(result.files) == {"log_depth", "depth_m"}
    np.testing.assert_allclose(result["log_depth"], np.load(FIXTURE / "pred_log_depth.npy"), rtol=0, atol=1e-5)


def test_bad_inputs_exit_non_zero_with_one_line(tmp_path, capsys):
    bad_voxels = tmp_path / "v.npy"
    np.save(bad_voxels, np.zeros((5, 10, 10), np.float32))
    ckpt = str(FIXTURE / "official_full.pth.tar")
    out = str(tmp_path / "o.npz")
    assert e2depth(["predict", "--voxels", str(bad_voxels), "--checkpoint", ckpt, "--output", out]) == 1
    assert "must be (T, B, H, W)" in capsys.readouterr().err
    bad_events = tmp_path / "e.npy"
    np.save(bad_events, np.zeros((10, 3)))
    assert e2depth(["predict", "--events", str(bad_events), "--checkpoint", ckpt, "--output", out]) == 1
    assert "(N, 4)" in capsys.readouterr().err
    missing = str(tmp_path / "missing.pth")
    assert e2depth(["predict", "--events", *EVENTS, "--checkpoint", missing, "--output", out]) == 1
    assert "missing.pth: checkpoint file not found" in capsys.readouterr().err
    assert not Path(out).exists()


def test_help_and_required_source(capsys):
    with pytest.raises(SystemExit) as info:
        e2depth(["predict", "--help"])
    assert info.value.code == 0
    assert "--events" in capsys.readouterr().out
    with pytest.raises(SystemExit) as info:
        e2depth(["predict", "--checkpoint", "x", "--output", "y"])
    assert info.value.code == 2
