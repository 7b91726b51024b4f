"""The ``e2depth`` dispatcher, which is also every ament executable's entry point."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from e2depth_ros import cli

# A subcommand whose module receives a real SIGINT while it is being imported, as a user's
# Ctrl-C lands while depth_node still imports torch and rclpy.
INTERRUPTED_IMPORT = """
import os, signal, sys, time
sys.path.insert(0, {tmp!r})
from e2depth_ros import cli
cli.COMMANDS["slow"] = ("slow_import:main", "imports for a while")
sys.exit(cli.main(["slow"]))
"""
SLOW_IMPORT = """
import os, signal, time
os.kill(os.getpid(), signal.SIGINT)
time.sleep(30)
def main(argv):
    return 0
"""


def test_ctrl_c_during_a_commands_imports_is_one_line_and_exit_130(tmp_path: Path) -> None:
    (tmp_path / "slow_import.py").write_text(textwrap.dedent(SLOW_IMPORT))
    proc = subprocess.run(
        [sys.executable, "-c", INTERRUPTED_IMPORT.format(tmp=str(tmp_path))],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == cli.EXIT_INTERRUPTED == 130, proc.stderr
    assert proc.stderr.strip() == "slow: interrupted", proc.stderr


def test_each_subcommand_is_an_entry_point_of_the_dispatcher(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from e2depth_ros.cli import depth_node, replay  # PEP 562: resolved by name, nothing imported yet

    assert callable(depth_node) and callable(replay)
    monkeypatch.setattr(sys, "argv", ["replay", "--help"])
    with pytest.raises(SystemExit) as exit_:
        replay()
    assert exit_.value.code == 0 and "usage: e2depth replay" in capsys.readouterr().out
    with pytest.raises(AttributeError, match="no attribute 'not_a_command'"):
        cli.not_a_command  # noqa: B018
