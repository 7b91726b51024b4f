"""``e2depth demo``: the whole chain on a tiny simulated sequence."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from e2depth_ros.demo import find_shipped_model, main


def _run(tmp_path: Path, *extra: str) -> int:
    return main(["--out", str(tmp_path), "--seconds", "1", "--width", "64", "--height", "48", *extra])


def test_demo_with_random_weights_says_so_and_writes_outputs(tmp_path: Path, capsys) -> None:
    assert _run(tmp_path, "--random-weights") == 0
    out = capsys.readouterr().out
    assert "RANDOM WEIGHTS" in out and "meaningless" in out
    assert "baseline: constant" in out and "abs_rel" in out
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["model"].startswith("RANDOM")
    assert doc["replay"]["frames_scored"] > 0 and doc["baseline"]["median_depth_m"] > 0
    pairs = np.load(tmp_path / "predictions.npz")
    assert pairs["pred_m"].shape[1:] == (48, 64)
    # a second run reuses the simulated bag
    assert _run(tmp_path, "--random-weights") == 0
    assert "reusing the simulated bag" in capsys.readouterr().out


@pytest.mark.skipif(find_shipped_model() is None, reason="no shipped model in models/")
def test_demo_uses_the_shipped_model(tmp_path: Path, capsys) -> None:
    assert _run(tmp_path) == 0
    out = capsys.readouterr().out
    assert "RANDOM WEIGHTS" not in out and find_shipped_model().name in out
    assert "canonical camera" in out or "canonical transform" in out  # the shipped model records its camera


def test_demo_bad_checkpoint_is_one_line_error(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\0" * 10)
    assert _run(tmp_path / "o", "--checkpoint", str(bad)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("e2depth demo: error:") and "bad.pt" in err[-1]
