"""``make setup`` twice in a row: the second run finds everything up to date and rebuilds nothing."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
VENV = REPO / ".venv"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not (VENV / "bin" / "python").exists(), reason="no .venv: run `make setup`"),
    pytest.mark.skipif(shutil.which("make") is None, reason="no make on PATH"),
]

#: files each step writes: none may change on a run that has nothing to do
PRODUCTS = (
    VENV / ".e2depth_setup.json",
    VENV / "lib" / "e2depth_ros" / "depth_node",
    VENV / "share" / "ament_index" / "resource_index" / "packages" / "e2depth_ros",
    VENV / "lib" / "libdvs_msgs__rosidl_generator_c.so",
    VENV / "lib" / "libevent_camera_msgs__rosidl_generator_c.so",
)


def test_second_make_setup_does_nothing(record_property, run_make_setup) -> None:
    def make_setup() -> tuple[subprocess.CompletedProcess[str], float]:
        start = time.monotonic()
        proc = run_make_setup(timeout=900)
        return proc, time.monotonic() - start

    first, first_s = make_setup()
    assert first.returncode == 0, first.stdout + first.stderr
    before = {p: p.stat().st_mtime_ns for p in PRODUCTS}

    second, second_s = make_setup()
    record_property("first_setup_s", round(first_s, 2))
    record_property("second_setup_s", round(second_s, 2))
    assert second.returncode == 0, second.stdout + second.stderr
    assert second.stdout.strip() == f"setup: {VENV} is up to date", second.stdout
    assert second.stderr == ""
    assert {p: p.stat().st_mtime_ns for p in PRODUCTS} == before
