"""Stopped frames read off the depth, and clips supervised only once the camera has moved."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from e2depth_ros.evaluation.standstill import leading_still, still_frames
from e2depth_ros.train.data import ClipDataset, FrameSequence

H, W = 24, 32


def drive_stop_drive() -> np.ndarray:
    """Depth of 12 frames: approach (0-3), stand still with a car crossing (4-8), approach again (9-11)."""
    rng = np.random.default_rng(0)
    base = rng.uniform(3.0, 40.0, (H, W)).astype(np.float32)
    base[:2] = np.nan  # sky
    frames = []
    depth = base.copy()
    for t in range(12):
        if t < 4 or t >= 9:
            depth = depth * 0.97  # 3 % nearer each frame
        frame = depth.copy()
        if 4 <= t < 9:
            frame[10:14, 2 * t : 2 * t + 6] = 4.0  # a car crossing: a few pixels change, the median does not
        frames.append(frame)
    return np.stack(frames)


def test_still_frames_ignore_moving_objects_and_invalid_pixels() -> None:
    still = still_frames(drive_stop_drive())
    assert still.tolist() == [False] * 4 + [True] * 5 + [False] * 3
    assert not still_frames(np.zeros((3, H, W), np.float32)).any()  # nothing valid: never still


def test_leading_still_counts_frames_before_the_first_motion() -> None:
    still = np.array([False, True, True, False, True])
    assert [leading_still(still, s, 3) for s in range(3)] == [0, 2, 1]
    assert leading_still(np.ones(6, bool), 1, 4) == 4


def test_clips_starting_at_a_stop_are_supervised_from_the_first_motion() -> None:
    depth = drive_stop_drive()
    voxels = np.random.default_rng(1).standard_normal((len(depth), 5, H, W)).astype(np.float32)
    seq = FrameSequence("stop", voxels, depth, np.arange(len(depth), dtype=np.int64) * 50_000_000)
    plain = ClipDataset([seq], seq_len=4, crop=16, scale=1.0, seed=3)
    masked = ClipDataset([seq], seq_len=4, crop=16, scale=1.0, seed=3, supervise_from_motion=True)
    for item in range(len(plain)):
        a, b = plain[(item, 0, item)], masked[(item, 0, item)]
        start = plain.index[item][1]
        lead = leading_still(still_frames(depth), start, 4)
        assert torch.equal(a["voxels"], b["voxels"])
        assert torch.isnan(b["target"][:lead]).all(), item
        assert torch.equal(a["target"][lead:].nan_to_num(-1), b["target"][lead:].nan_to_num(-1)), item
    # clips starting at frames 4..8 begin inside the stop, which ends at frame 9
    assert [leading_still(masked.still[0], s, 4) for s in range(3, 9)] == [0, 4, 4, 3, 2, 1]


def test_motion_scores_split_a_sequence_into_moving_and_still_frames() -> None:
    from e2depth_ros.evaluation.metrics import frame_metrics
    from e2depth_ros.evaluation.standstill import MotionScores

    depth = drive_stop_drive()
    pred = depth * np.linspace(0.8, 1.3, len(depth), dtype=np.float32)[:, None, None]  # worse and worse
    scores = MotionScores()
    states = [scores.add(p, g) for p, g in zip(pred, depth, strict=True)]
    assert states == ["still" if s else "moving" for s in still_frames(depth)]
    result = scores.result()
    assert (result["moving"]["frames"], result["still"]["frames"]) == (7, 5)
    per_frame = np.array([frame_metrics(p, g)["all"]["abs_rel"] for p, g in zip(pred, depth, strict=True)])
    assert result["still"]["abs_rel"] == pytest.approx(per_frame[4:9].mean())
    assert np.isnan(MotionScores().result()["still"]["abs_rel"])
