"""``make setup`` as the setup tests run it: from the repository, outside any bootstrap or parent make."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def run_make_setup() -> Callable[..., subprocess.CompletedProcess[str]]:
    """``run(*make_vars, timeout=s)``: ``make setup VAR=value ...`` in the repository, never raising on failure.

    The ROS wheels' re-exec marker and a parent make's ``MAKEFLAGS`` are left out of the environment,
    so setup runs as it does from a fresh shell.
    """

    def run(*make_vars: str, timeout: float) -> subprocess.CompletedProcess[str]:
        env = {k: v for k, v in os.environ.items() if k not in {"_ROS_WHEELS_BOOTSTRAP_COMPLETE", "MAKEFLAGS"}}
        return subprocess.run(
            ["make", "--no-print-directory", "setup", *make_vars],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
            stdin=subprocess.DEVNULL,
            check=False,
        )

    return run
