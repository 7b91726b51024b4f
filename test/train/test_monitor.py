"""Watchable runs: progress on a terminal and off it, metrics.csv, TensorBoard events, curves and preview PNGs."""

from __future__ import annotations

import csv
import io
import logging
import runpy
import struct
from pathlib import Path

import numpy as np
import pytest

from e2depth_ros.model import E2DepthNet, ModelConfig
from e2depth_ros.train.monitor import CSV_COLUMNS
from e2depth_ros.train.progress import ProgressBar, resolve_progress
from e2depth_ros.train.trainer import Trainer

WORKER = runpy.run_path(str(Path(__file__).with_name("ddp_worker.py")))


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_bar_is_drawn_on_a_terminal_only() -> None:
    assert resolve_progress("auto", _Terminal()) == "bar"
    assert resolve_progress("auto", io.StringIO()) == "lines"
    tty = _Terminal()
    bar = ProgressBar(10, stream=tty, min_interval_s=0.0)
    bar.update(5, loss=0.25, samples_per_s=12.0, eta_s=65.0)
    bar.close()
    text = tty.getvalue()
    assert text.startswith("\r\x1b[K5/10 [") and "loss 0.2500" in text and "12.0 samples/s" in text
    assert "ETA 0:01:05" in text and text.endswith("\n")


def _event_tags(directory: Path) -> set[str]:
    """Tags in TensorBoard event files (TFRecord framing: length, crc, Event proto, crc)."""
    from tensorboardX.proto import event_pb2

    tags = set()
    for path in directory.glob("events.out.tfevents.*"):
        data = path.read_bytes()
        pos = 0
        while pos < len(data):
            (n,) = struct.unpack("<Q", data[pos : pos + 8])
            event = event_pb2.Event.FromString(data[pos + 12 : pos + 12 + n])
            tags.update(v.tag for v in event.summary.value)
            pos += 12 + n + 4
    return tags


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """4 steps, logging every step, validating every 2, TensorBoard on, stderr not a terminal."""
    import torch

    out = tmp_path_factory.mktemp("watch")
    seqs = WORKER["sequences"]()
    torch.manual_seed(0)
    config = WORKER["config"](batch=2, steps=4, save_every=2)
    config.val_every = 2
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logger = logging.getLogger("e2depth.train")
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        trainer = Trainer(E2DepthNet(ModelConfig(base_num_channels=4)), config, out_dir=out,
                          progress=resolve_progress("auto", io.StringIO()), tensorboard=True)  # fmt: skip
        trainer.fit(WORKER["dataset"](), val_sequences=seqs[:1])
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    return {"out": out, "lines": [r.getMessage() for r in records], "seqs": seqs}


def test_plain_progress_lines_when_not_a_terminal(run: dict) -> None:
    steps = [line for line in run["lines"] if line.startswith("step ") and "samples/s" in line]
    assert [int(line.split()[1]) for line in steps] == [1, 2, 3, 4]
    assert all(" ETA " in line and "\r" not in line for line in steps)


def test_metrics_csv_has_every_logged_step_and_validation(run: dict) -> None:
    with (run["out"] / "metrics.csv").open(newline="") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames) == CSV_COLUMNS
        rows = list(reader)
    assert [(r["kind"], int(r["step"])) for r in rows] == [
        ("train", 1), ("train", 2), ("val", 2), ("train", 3), ("train", 4), ("val", 4),
    ]  # fmt: skip
    for r in rows:
        keys = ("loss", "si", "grad", "samples_per_s")
        if r["kind"] == "val":
            keys = ("abs_rel", "rmse", "delta1", "seq_abs_rel", "seq_delta1")
        assert all(np.isfinite(float(r[k])) for k in keys)


def test_pictures_are_written_and_not_blank(run: dict) -> None:
    from matplotlib import image

    for name in ("curves.png", "preview.png"):
        path = run["out"] / name
        assert path.stat().st_size > 5000
        pixels = image.imread(path)
        assert pixels.ndim == 3 and min(pixels.shape[:2]) > 200
        assert float(pixels[..., :3].std()) > 0.05
    assert not list(run["out"].glob(".*.tmp.png"))


def test_tensorboard_event_files(run: dict) -> None:
    tags = _event_tags(run["out"] / "tensorboard")
    assert {"train/loss", "train/samples_per_s", "val/abs_rel", "val/delta1", "val/preview"} <= tags


def test_a_resumed_run_keeps_the_rows_up_to_its_start_and_drops_later_ones(run: dict, tmp_path: Path) -> None:
    import shutil

    from e2depth_ros.model import load_checkpoint

    out = tmp_path / "again"
    shutil.copytree(run["out"], out)
    ckpt = out / "checkpoint-step000002.pt"
    config = WORKER["config"](batch=2, steps=1)
    trainer = Trainer(load_checkpoint(ckpt).model, config, out_dir=out, progress="lines")
    assert trainer.load_optimizer(ckpt) and trainer.step == 2
    trainer.fit(WORKER["dataset"]())
    with (out / "metrics.csv").open(newline="") as fh:
        rows = [(r["kind"], int(r["step"])) for r in csv.DictReader(fh)]
    assert rows == [("train", 1), ("train", 2), ("val", 2), ("train", 3)]


def test_a_metrics_csv_of_an_older_version_is_kept_on_resume(run: dict, tmp_path: Path) -> None:
    """Rows written before the ``seq_*`` columns existed survive a resume, with those cells empty."""
    import shutil

    from e2depth_ros.model import load_checkpoint

    out = tmp_path / "old"
    shutil.copytree(run["out"], out)
    with (out / "metrics.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    old_columns = [c for c in rows[0] if not c.startswith("seq_")]
    with (out / "metrics.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, old_columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    ckpt = out / "checkpoint-step000002.pt"
    trainer = Trainer(load_checkpoint(ckpt).model, WORKER["config"](batch=2, steps=1), out_dir=out, progress="lines")
    assert trainer.load_optimizer(ckpt)
    trainer.fit(WORKER["dataset"]())
    with (out / "metrics.csv").open(newline="") as fh:
        kept = list(csv.DictReader(fh))
    assert [(r["kind"], int(r["step"])) for r in kept] == [("train", 1), ("train", 2), ("val", 2), ("train", 3)]
    assert kept[2]["seq_abs_rel"] == "" and kept[2]["abs_rel"] == rows[2]["abs_rel"]
