"""``e2depth evaluate``: many simulated sequences through replay, grouped, next to a constant baseline."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from e2depth_ros.errors import ConfigError
from e2depth_ros.evaluation.metrics import frame_metrics
from e2depth_ros.evaluation.sequences import find_sequences
from e2depth_ros.evaluation.standstill import still_frames
from e2depth_ros.evaluation.summary import ConstantBaseline, group_means


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three fixture sequences (one per split), with bags; seed 0 gives a day and a night one."""
    from e2depth_ros.sim.cli import main as simulate

    root = tmp_path_factory.mktemp("evalsim") / "fx"
    assert simulate(["--out", str(root), "--fixture", "--format", "both", "--quiet"]) == 0
    return root


def test_find_sequences_follows_the_split_and_the_metadata(dataset: Path) -> None:
    doc = json.loads((dataset / "dataset.json").read_text())
    every = find_sequences([dataset], "all")
    assert [s.name for s in every] == [f"fx/{e['name']}" for e in doc["sequences"]]
    assert [s.lighting for s in every] == [e["lighting"] for e in doc["sequences"]]
    (test,) = find_sequences([dataset], "test")
    assert test.bag == dataset / "test" / test.name.split("/")[1] / "bag"
    meta = json.loads((test.bag.parent / "meta.json").read_text())
    assert test.mean_speed_mps == pytest.approx(meta["mean_speed_mps"])
    # a bag given directly keeps its sequence's description, whatever its split
    (direct,) = find_sequences([every[0].bag], "test")
    assert direct == every[0]


def test_find_sequences_rejects_what_it_cannot_score(dataset: Path, tmp_path: Path) -> None:
    from e2depth_ros.sim.cli import main as simulate

    with pytest.raises(ConfigError, match="no such dataset"):
        find_sequences([tmp_path / "missing"])
    with pytest.raises(ConfigError, match="split must be one of"):
        find_sequences([dataset], "holdout")
    with pytest.raises(ConfigError, match="more than once"):
        find_sequences([dataset, find_sequences([dataset])[0].bag])
    shards = tmp_path / "shards"
    assert simulate(["--out", str(shards), "--fixture", "--sequences", "1", "--split", "test", "--quiet"]) == 0
    with pytest.raises(ConfigError, match="no val sequences"):
        find_sequences([shards], "val")
    (only,) = find_sequences([shards])
    assert only.bag == shards / "test" / "seq_000" and only.name == "shards/seq_000"  # the shard itself
    (only.bag / "depth.npz").unlink()
    with pytest.raises(ConfigError, match="neither a bag nor a complete shard"):
        find_sequences([shards])


def test_constant_baseline_scores_known_values() -> None:
    gt = np.full((4, 5), 10.0, np.float32)
    gt[0, 0] = np.nan
    base = ConstantBaseline(9.0)
    base.add(gt)
    got = base.result()
    assert got["abs_rel"] == pytest.approx(0.1) and got["rmse"] == pytest.approx(1.0)
    assert got["delta1"] == 1.0 and got["mae_20m"] == pytest.approx(1.0)
    assert math.isnan(got["mae_10m"])  # no ground truth below 10 m
    with pytest.raises(ValueError, match="positive depth"):
        ConstantBaseline(0.0)
    with pytest.raises(ValueError, match="positive depth"):
        ConstantBaseline(math.inf)


def test_group_means_average_sequences_not_pixels() -> None:
    rows = [("day", {"abs_rel": 0.1, "delta1": 0.9}), ("day", {"abs_rel": 0.3}), ("night", {"abs_rel": 0.5})]
    got = group_means(rows)
    assert list(got) == ["day", "night", "all"]
    assert got["day"]["abs_rel"] == pytest.approx(0.2) and got["day"]["sequences"] == 2
    assert got["day"]["delta1"] == pytest.approx(0.9)  # a missing value is left out, not counted as 0
    assert got["all"]["abs_rel"] == pytest.approx(0.3) and got["all"]["sequences"] == 3
    assert math.isnan(got["night"]["rmse"])


def test_evaluate_cli_matches_replay_and_an_independent_constant(
    dataset: Path, tiny_checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from e2depth_ros.evaluation.cli import main as evaluate
    from e2depth_ros.replay.cli import main as replay

    out = tmp_path / "eval.json"
    args = [str(dataset), "--split", "all", "--checkpoint", str(tiny_checkpoint), "--constant-m", "7.5"]
    md = tmp_path / "groups.md"
    assert evaluate([*args, "--output", str(out), "--markdown", str(md)]) == 0
    table = capsys.readouterr().out
    assert "paper Town10" in table and "constant 7.5 m" in table
    doc = json.loads(out.read_text())
    rows = doc["sequences"]
    assert len(rows) == 3 and doc["constant_m"] == 7.5 and doc["precision"] == "fp32"
    for row in rows:
        single, pairs = tmp_path / "replay.json", tmp_path / "pairs.npz"
        replay_args = ["--checkpoint", str(tiny_checkpoint), "--output", str(single), "--save-predictions", str(pairs)]
        assert replay([row["bag"], *replay_args, "--quiet"]) == 0
        assert json.loads(single.read_text())["metrics"] == row["metrics"]
        gt_frames = np.load(pairs)["gt_m"]
        assert len(gt_frames) == row["frames_scored"] > 0
        abs_rel = [frame_metrics(np.full_like(g, 7.5), g)["all"]["abs_rel"] for g in gt_frames]
        assert row["constant"]["abs_rel"] == pytest.approx(float(np.nanmean(abs_rel)), rel=1e-9)
        # the motion split partitions the same frames, as still_frames reads the saved ground truth
        still = still_frames(gt_frames)
        assert [row["motion"][s]["frames"] for s in ("moving", "still")] == [(~still).sum(), still.sum()]
        preds = np.load(pairs)["pred_m"]
        model = np.array([frame_metrics(p, g)["all"]["abs_rel"] for p, g in zip(preds, gt_frames, strict=True)])
        assert row["motion"]["moving"]["abs_rel"] == pytest.approx(float(np.nanmean(model[~still])), rel=1e-9)
    lightings = sorted({r["lighting"] for r in rows})
    assert list(doc["groups"]["model"]) == [*lightings, "all"]
    md_rows = md.read_text().split("\n\n")[0].splitlines()[2:]
    assert [r.split(" | ")[0].lstrip("| ") for r in md_rows] == [*lightings, "all"]
    all_row = md_rows[-1].split(" | ")
    assert all_row[1] == "3" and float(all_row[2]) == pytest.approx(doc["groups"]["model"]["all"]["abs_rel"], abs=5e-4)
    for group, values in doc["groups"]["model"].items():
        members = [r for r in rows if group in ("all", r["lighting"])]
        assert values["sequences"] == len(members)
        assert values["abs_rel"] == pytest.approx(np.mean([r["model"]["abs_rel"] for r in members]))
    assert doc["motion_groups"]["moving"]["all"]["sequences"] == 3 and "model, moving frames" in table


def test_evaluate_takes_replays_camera_options(dataset: Path, tiny_checkpoint: Path, tmp_path: Path) -> None:
    """``--canonical-focal-px`` / ``--canonical-camera`` reach every sequence's replay, as in ``e2depth replay``."""
    from e2depth_ros.evaluation.cli import main as evaluate
    from e2depth_ros.replay.cli import main as replay

    (seq,) = find_sequences([dataset], "test")
    meta = json.loads((seq.bag.parent / "meta.json").read_text())
    half = f"{meta['fx'] / 2:g}"  # the tiny checkpoint records no camera: only the override gives it one
    base = [str(dataset), "--checkpoint", str(tiny_checkpoint), "--quiet"]
    runs = {}
    for name, flags in {
        "default": [],
        "half": ["--canonical-focal-px", half],
        "off": ["--canonical-focal-px", half, "--canonical-camera", "off"],
    }.items():
        out = tmp_path / f"{name}.json"
        assert evaluate([*base, *flags, "--output", str(out)]) == 0
        doc = json.loads(out.read_text())
        (runs[name],) = doc["sequences"]
        assert doc["camera"]["canonical_focal_px"] == float(flags[1] if flags else 0)
        single = tmp_path / f"replay_{name}.json"
        assert (
            replay([str(seq.bag), "--checkpoint", str(tiny_checkpoint), *flags, "--output", str(single), "--quiet"])
            == 0
        )
        assert json.loads(single.read_text())["metrics"] == runs[name]["metrics"]
    sensor = [meta["width"], meta["height"]]
    assert not runs["default"]["canonical_applied"] and runs["default"]["network_resolution"] == sensor
    assert runs["half"]["canonical_applied"]
    assert runs["half"]["network_resolution"] == [round(meta["width"] / 2), round(meta["height"] / 2)]
    assert runs["half"]["metrics"] != runs["default"]["metrics"]
    assert runs["off"]["network_resolution"] == sensor and runs["off"]["metrics"] == runs["default"]["metrics"]


def test_evaluate_cli_errors_are_one_line(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from e2depth_ros.evaluation.cli import main as evaluate

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert evaluate([str(dataset), "--checkpoint", str(bad)]) == 1
    assert evaluate([str(dataset), "--constant-m", "-1"]) == 1
    assert evaluate([str(dataset), "--constant-m", "inf"]) == 1
    assert evaluate([str(tmp_path / "nowhere")]) == 1
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("e2depth evaluate: error:")]
    assert len(lines) == 4


def test_a_shard_scores_exactly_as_its_bag(dataset: Path, tiny_checkpoint: Path) -> None:
    """Shard-only sets (the simulator's validation sets) go through the same pipeline as bags."""
    from e2depth_ros.evaluation.cli import evaluate
    from e2depth_ros.evaluation.sequences import EvalSequence
    from e2depth_ros.model import DepthEstimator

    estimator = DepthEstimator.from_checkpoint(tiny_checkpoint)
    seqs = find_sequences([dataset], "all")
    as_shards = [EvalSequence(s.name, s.bag.parent, s.dataset, s.lighting, s.layout) for s in seqs]
    from_bags = evaluate(seqs, estimator, constant_m=8.0)
    from_shards = evaluate(as_shards, estimator, constant_m=8.0)
    for bag_row, shard_row in zip(from_bags, from_shards, strict=True):
        assert shard_row["frames_scored"] == bag_row["frames_scored"] > 0
        assert shard_row["input_focal_px"] == pytest.approx(bag_row["input_focal_px"])
        assert shard_row["metrics"] == bag_row["metrics"] and shard_row["constant"] == bag_row["constant"]


def test_a_corrupted_shard_is_a_one_line_replay_error(dataset: Path, tmp_path: Path, capsys) -> None:
    import shutil

    from e2depth_ros.replay.cli import main as replay

    shard = tmp_path / "seq"
    shutil.copytree(find_sequences([dataset])[0].bag.parent, shard, ignore=shutil.ignore_patterns("bag"))
    (shard / "events.npz").write_bytes(b"PK\x03\x04 truncated")
    assert replay([str(shard), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("e2depth replay: error: ") and "events.npz: not a readable shard archive" in err[-1]
