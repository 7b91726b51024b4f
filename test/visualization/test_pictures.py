"""Pictures decoded back: replay --video/--frames, predict --png and the demo strip.

The prediction panel of every PNG must be the colour map of the prediction replay saved
for that frame (so the picture shows the real output), the video must have one frame per
scored frame at the strip's size, and nothing may be blank.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "play"))
from bags import write_scene_bag

from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.visualization.strip import DepthColours, StripRenderer, events_image, require

W, H = 64, 48


@pytest.fixture(scope="module")
def scene_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_scene_bag(tmp_path_factory.mktemp("vis") / "bag", seconds=0.4, width=W, height=H)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import torch

    from e2depth_ros.model import E2DepthNet, ModelConfig, save_checkpoint

    torch.manual_seed(3)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, E2DepthNet(ModelConfig(base_num_channels=4)))
    return path


def _png(path: Path) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB"))


def _not_blank(rgb: np.ndarray) -> None:
    assert rgb.std() > 20 and len(np.unique(rgb.reshape(-1, 3), axis=0)) > 50


def test_replay_video_and_frames(scene_bag: Path, checkpoint: Path, tmp_path: Path, capsys) -> None:
    import av

    from e2depth_ros.replay.cli import main

    video, frames, pairs = tmp_path / "out.mp4", tmp_path / "frames", tmp_path / "pairs.npz"
    args = [str(scene_bag), "--checkpoint", str(checkpoint), "--save-predictions", str(pairs)]
    assert main([*args, "--video", str(video), "--frames", str(frames), "--fps", "10"]) == 0
    out = capsys.readouterr().out
    saved = np.load(pairs)
    n = saved["pred_m"].shape[0]
    assert n >= 5 and f"video of {n} scored frames written to {video}" in out
    pngs = sorted(frames.glob("frame_*.png"))
    assert len(pngs) == n
    renderer = StripRenderer(DepthColours(DepthEncoding().min_depth, DepthEncoding().max_depth), W, H)
    scale, top = renderer.scale, renderer.header_px
    first = _png(pngs[0])
    for k, path in enumerate(pngs):
        rgb = _png(path)
        assert rgb.shape == first.shape and rgb.shape[0] == top + H * scale + 4
        _not_blank(rgb)
        left = 4 + W * scale + 4  # second panel: the prediction
        panel = rgb[top : top + H * scale : scale, left : left + W * scale : scale]
        np.testing.assert_array_equal(panel, renderer.colours(saved["pred_m"][k]))
        gt_panel = rgb[top : top + H * scale : scale, left + W * scale + 4 : left + 2 * W * scale + 4 : scale]
        np.testing.assert_array_equal(gt_panel, renderer.colours(saved["gt_m"][k]))
    with av.open(str(video)) as container:
        decoded = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(decoded) == n
    h, w = first.shape[:2]
    assert decoded[0].shape == (h + h % 2, w + w % 2, 3)
    for frame, png in zip(decoded, pngs, strict=True):
        _not_blank(frame)
        assert np.abs(frame[:h, :w].astype(int) - _png(png)).mean() < 12  # lossy, but the same picture


def test_predict_png(checkpoint: Path, tmp_path: Path) -> None:
    from e2depth_ros.predict import main

    rng = np.random.default_rng(0)
    files = []
    for k in range(3):
        t = np.sort(rng.uniform(0.05 * k, 0.05 * (k + 1), 2000))
        ev = np.stack([t, rng.integers(0, W, t.size), rng.integers(0, H, t.size), rng.integers(0, 2, t.size)], 1)
        files.append(tmp_path / f"w{k}.npy")
        np.save(files[-1], ev)
    out = tmp_path / "pred.npz"
    args = ["--checkpoint", str(checkpoint), "--events", *map(str, files), "--output", str(out)]
    assert main([*args, "--width", str(W), "--height", str(H), "--png", str(tmp_path / "png")]) == 0
    pngs = sorted((tmp_path / "png").glob("window_*.png"))
    assert len(pngs) == 3
    depth = np.load(out)["depth_m"]
    renderer = StripRenderer(DepthColours(DepthEncoding().min_depth, DepthEncoding().max_depth), W, H)
    s, top = renderer.scale, renderer.header_px
    for k, path in enumerate(pngs):
        rgb = _png(path)
        _not_blank(rgb)
        events = rgb[top : top + H * s : s, 4 : 4 + W * s : s]
        ev = np.load(files[k])
        expected = events_image(ev[:, 1].astype(int), ev[:, 2].astype(int), ev[:, 3] * 2 - 1, W, H)
        np.testing.assert_array_equal(events, expected)
        left = 4 + W * s + 4
        np.testing.assert_array_equal(rgb[top : top + H * s : s, left : left + W * s : s], renderer.colours(depth[k]))


def test_demo_writes_one_strip_and_prints_its_path(tmp_path: Path, capsys) -> None:
    from e2depth_ros.demo import main

    argv = ["--out", str(tmp_path), "--seconds", "0.5", "--width", str(W), "--height", str(H), "--random-weights"]
    assert main(argv) == 0
    strip = tmp_path / "depth_strip.png"
    assert f"picture {strip}" in capsys.readouterr().out
    rgb = _png(strip)
    _not_blank(rgb)
    assert rgb.shape[1] > 4 * W  # four panels and the colour bar


def test_colour_scale_and_missing_packages() -> None:
    from e2depth_ros.errors import ConfigError

    colours = DepthColours(2.0, 80.0)
    rgb = colours(np.array([[np.nan, 2.0, 80.0, 1000.0]]))
    assert rgb[0, 0].tolist() == [0, 0, 0]  # invalid is black
    assert rgb[0, 1].tolist() == colours.lut[0].tolist() and rgb[0, 2].tolist() == colours.lut[-1].tolist()
    assert rgb[0, 3].tolist() == colours.lut[-1].tolist()  # clipped to the scale
    assert colours.ticks()[0] == 2.0 and colours.ticks()[-1] == 80.0 and 10 in colours.ticks()
    with pytest.raises(ConfigError, match=r"--video needs the Python package 'no_such_codec_lib'.*pip install"):
        require("no_such_codec_lib", "--video")
