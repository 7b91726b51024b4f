"""Replay and evaluate run the node's stages as it does: a shard that drives, stops and drives on.

The standstill hold (on by default) and the ground scale (with a camera height).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from e2depth_ros.types import EventBatch

W, H, MS = 64, 48, 1_000_000
T0 = 2_000_000_000
FRAMES, STOP = 24, range(10, 18)  # frames 10-17: the camera stands still


def _events() -> EventBatch:
    """A bar sweeping right while moving (edge events on every row, each ms), isolated noise during the stop."""
    xs, ys, ts = [], [], []
    for ms in range(FRAMES * 50):
        t = T0 + ms * MS + MS // 2  # off the frame stamps: frame k's events are window k's
        frame = ms // 50
        if frame in STOP:
            if ms % 5 == 0:  # one lattice event every 5 ms: no event has a neighbour
                k = ms // 5
                xs.append(4 * (k % 16)), ys.append(4 * ((k // 16) % 12)), ts.append(t)
            continue
        lead = (ms * 2 // 5) % W
        for y in range(H):
            xs.append(lead), ys.append(y), ts.append(t)
    p = np.where(np.arange(len(xs)) % 2 == 0, 1, -1).astype(np.int8)
    return EventBatch(np.array(xs, np.uint16), np.array(ys, np.uint16), np.array(ts, np.int64), p, W, H)


@pytest.fixture(scope="module")
def shard(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from e2depth_ros.sim.shards import write_sequence

    root = tmp_path_factory.mktemp("stop") / "stopdata"
    stamps = T0 + 50 * MS * np.arange(1, FRAMES + 1)
    depth = np.broadcast_to(np.linspace(4.0, 30.0, W, dtype=np.float32), (FRAMES, H, W)).copy()
    meta = {"width": W, "height": H, "lighting": "day", "layout": "street", "split": "test", "name": "seq_000"}
    meta |= {"fx": 40.0, "fy": 40.0, "cx": W / 2, "cy": H / 2, "camera_height_m": 2.2, "camera_pitch_bias_deg": -1.0}
    seq_dir = write_sequence(root / "test" / "seq_000", _events(), depth, stamps, meta)
    doc = {"sequences": [{"name": "seq_000", "path": "test/seq_000", "split": "test"}]}
    (root / "dataset.json").write_text(json.dumps(doc))
    return seq_dir


def test_replay_holds_the_stop_and_says_so(shard: Path, tiny_checkpoint: Path, tmp_path: Path, capsys) -> None:
    from e2depth_ros.replay.cli import main

    runs = {}
    for mode in ("on", "off"):
        out, pairs = tmp_path / f"{mode}.json", tmp_path / f"{mode}.npz"
        args = [str(shard), "--checkpoint", str(tiny_checkpoint), "--output", str(out), "--threads", "1"]
        assert main([*args, "--save-predictions", str(pairs), "--standstill-hold", mode]) == 0
        runs[mode] = (json.loads(out.read_text()), np.load(pairs)["pred_m"])
    assert "standstill hold: 8 of 24 windows held" in capsys.readouterr().out
    (on, pred_on), (off, pred_off) = runs["on"], runs["off"]
    assert on["pipeline"]["windows_held"] == 8 and off["pipeline"]["windows_held"] == 0
    assert on["standstill_hold"]["ratio"] == 0.35 and off["standstill_hold"] is None
    for k in STOP:  # every frame of the stop repeats the last depth from motion
        np.testing.assert_array_equal(pred_on[k], pred_on[STOP[0] - 1])
    np.testing.assert_array_equal(pred_on[: STOP[0]], pred_off[: STOP[0]])  # identical until the stop
    assert not np.array_equal(pred_on[STOP[-1]], pred_off[STOP[-1]])  # stepping on noise changes the depth


def test_evaluate_records_the_hold_and_refuses_bad_settings(shard: Path, tiny_checkpoint: Path, tmp_path: Path, capsys):
    from e2depth_ros.evaluation.cli import main

    root = shard.parents[1]
    out = tmp_path / "eval.json"
    args = [str(root), "--checkpoint", str(tiny_checkpoint), "--threads", "1", "--quiet"]
    assert main([*args, "--output", str(out), "--hold-ratio", "0.3"]) == 0
    doc = json.loads(out.read_text())
    assert doc["standstill_hold"]["ratio"] == 0.3 and doc["sequences"][0]["windows_held"] == 8
    assert main([*args, "--hold-ratio", "1.5"]) == 1
    err = capsys.readouterr().err.strip()
    assert err == "e2depth evaluate: error: standstill hold ratio must be in (0, 1), got 1.5"


def test_replay_rescales_to_the_camera_height_and_refuses_a_bad_one(shard: Path, tiny_checkpoint: Path, tmp_path: Path):
    from e2depth_ros.replay.cli import main

    args = [str(shard), "--checkpoint", str(tiny_checkpoint), "--threads", "1"]
    ground = ["--camera-height-m", "2.2", "--camera-pitch-deg", "-1"]
    preds = {}
    no_columns = [*ground, "--no-monotone-columns"]
    runs = {"plain": [], "ground": ground, "no_columns": no_columns}
    for name, extra in runs.items():
        out, pairs = tmp_path / f"{name}.json", tmp_path / f"{name}.npz"
        assert main([*args, *extra, "--output", str(out), "--save-predictions", str(pairs)]) == 0
        preds[name] = (json.loads(out.read_text()), np.load(pairs)["pred_m"])
    (plain, a), (ground, b), (no_columns, c) = preds["plain"], preds["ground"], preds["no_columns"]
    assert plain["ground_scale"] is None
    assert ground["ground_scale"]["camera_height_m"] == 2.2 and ground["ground_scale"]["pitch_deg"] == -1.0
    assert ground["ground_scale"]["monotone_columns"] and not no_columns["ground_scale"]["monotone_columns"]
    assert ground["ground_scale"]["camera_principal_row"] == H / 2  # the shard's meta.json cy
    top = slice(0, a.shape[1] // 4)  # above the horizon: no plane bound there, one scale
    ratio = c[-1][top] / a[-1][top]
    near = a[-1][top] < 40.0  # under the clip distance after scaling too
    assert np.ptp(ratio[near]) < 1e-3 * ratio[near].mean() and abs(ratio[near].mean() - 1) > 0.01
    within = ground["ground_scale"]["columns_within_m"]
    street = np.where(c < within, np.fmin.accumulate(c, axis=1), c)  # the street prior on top
    np.testing.assert_allclose(b, street, rtol=1e-6)
    assert not np.array_equal(b, c)  # and it changed some pixels
    assert main([*args, "--camera-height-m", "-2"]) == 1


def test_evaluate_takes_each_sequences_recorded_height(shard: Path, tiny_checkpoint: Path, tmp_path: Path, capsys):
    from e2depth_ros.evaluation.cli import main

    root = shard.parents[1]
    out = tmp_path / "eval.json"
    args = [str(root), "--checkpoint", str(tiny_checkpoint), "--threads", "1", "--quiet", "--output", str(out)]
    assert main([*args, "--ground-from-meta"]) == 0
    doc = json.loads(out.read_text())
    assert doc["ground_from_meta"] and doc["sequences"][0]["ground_scale"]["camera_height_m"] == 2.2
    assert doc["sequences"][0]["ground_scale"]["pitch_deg"] == -1.0
    assert doc["sequences"][0]["ground_scale"]["monotone_columns"]
    assert main([*args, "--ground-from-meta", "--no-monotone-columns"]) == 0
    assert not json.loads(out.read_text())["sequences"][0]["ground_scale"]["monotone_columns"]
    assert main(args) == 0
    assert json.loads(out.read_text())["sequences"][0]["ground_scale"] is None  # off unless asked for
    meta_path = shard / "meta.json"
    meta = json.loads(meta_path.read_text())
    del meta["camera_height_m"]
    meta_path.write_text(json.dumps(meta))
    try:
        assert main([*args, "--ground-from-meta"]) == 1
        assert "needs the camera height in its meta.json" in capsys.readouterr().err
    finally:
        meta_path.write_text(json.dumps({**meta, "camera_height_m": 2.2}))


def test_replay_takes_the_horizon_row_from_the_bags_camera_info(tmp_path: Path, tiny_checkpoint: Path) -> None:
    """A camera whose cy sits 8 rows above the centre: replay's ground plane follows the bag's camera_info."""
    import sys

    from e2depth_ros.evaluation.bag import GroundTruthBag
    from e2depth_ros.ground_scale import GroundScaleConfig
    from e2depth_ros.model import DepthEstimator, load_checkpoint
    from e2depth_ros.replay.runner import ReplayConfig, replay_bag

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "play"))
    from bags import write_scene_bag

    ground = GroundScaleConfig(camera_height_m=6.0, history=1, max_factor=100.0)  # the tiny model is far off

    def last_depth(cy: float) -> tuple[dict, np.ndarray]:
        bag = write_scene_bag(tmp_path / f"cy{cy:g}", seconds=0.5, cy=cy)
        with GroundTruthBag(bag) as reader:
            assert reader.camera_principal_row() == (cy, 48)
        est = DepthEstimator(load_checkpoint(tiny_checkpoint).model)
        result = replay_bag(bag, est, ReplayConfig(ground=ground, keep_predictions=True))
        return result.ground_scale, result.predictions_kept[-1].pred_m

    centred, a = last_depth(23.5)  # (48 - 1) / 2: the centre row the stage assumes without one
    high, b = last_depth(15.5)
    assert centred["camera_principal_row"] == 23.5 and high["camera_principal_row"] == 15.5
    assert not np.allclose(a, b, rtol=1e-3)  # another plane: another scale and bound
