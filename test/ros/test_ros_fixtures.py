"""The shared ``ros_env`` / ``ros_spawn`` fixtures of test/conftest.py behave as documented."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest


def test_ros_env_isolates_the_graph(ros_env: dict[str, str], ros_domain_id: int) -> None:
    assert int(ros_env["ROS_DOMAIN_ID"]) == ros_domain_id and 1 <= ros_domain_id <= 101
    assert ros_env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert "ROS_LOCALHOST_ONLY" not in ros_env
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"  # in-process nodes too


def test_the_domain_id_is_held_against_other_test_runs(ros_domain_id: int) -> None:
    """Another process (a second suite) cannot take this test's id while it runs."""
    lock = Path(tempfile.gettempdir()) / "e2depth_ros_test_domains" / str(ros_domain_id)
    probe = (
        "import fcntl, sys\n"
        "with open(sys.argv[1], 'a') as fh:\n"
        "    try:\n"
        "        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)\n"
        "    except BlockingIOError:\n"
        "        sys.exit(3)\n"
    )
    assert subprocess.run([sys.executable, "-c", probe, str(lock)], timeout=60, check=False).returncode == 3


def test_unique_topic_has_one_prefix_per_test(unique_topic) -> None:
    again = [unique_topic("a"), unique_topic("a")]
    assert again[0] == again[1]  # one prefix per test
    assert again[0].endswith("/a") and again[0].startswith("/e2d_")


def test_wait_for_returns_the_matching_line_and_reports_exit(ros_spawn) -> None:
    proc = ros_spawn([sys.executable, "-c", "print('starting'); print('READY 42'); raise SystemExit(3)"])
    assert proc.wait_for(r"READY \d+", timeout=20) == "READY 42"
    with pytest.raises(AssertionError, match=r"exited \(3\) before printing 'never'"):
        proc.wait_for("never", timeout=20)
    assert "starting" in proc.output()


def test_stop_interrupts_a_running_process(ros_spawn) -> None:
    code = "import time; print('up', flush=True); time.sleep(60)"
    proc = ros_spawn([sys.executable, "-c", code])
    proc.wait_for("^up$", timeout=20)
    assert proc.stop(timeout=10) != 0  # KeyboardInterrupt from SIGINT
    assert proc.proc.returncode in {1, -signal.SIGINT}
