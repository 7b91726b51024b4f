"""The venv holds the ament layout colcon would install, resolvable with no variable set by hand.

``ament_index_python`` reads ``AMENT_PREFIX_PATH``, which the PyPI wheels never set;
``make setup`` installs a ``.pth`` that puts the venv prefix there at interpreter start.
These tests run the venv's Python in an environment as bare as a new login shell.
"""

from __future__ import annotations

import json
import os
import re
import runpy
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
VENV = REPO / ".venv"
PACKAGE = "e2depth_ros"
AMENT_EXECUTABLES = ("depth_node", "train", "replay", "evaluate", "simulate", "predict")

pytestmark = pytest.mark.skipif(not (VENV / "bin" / "python").exists(), reason="no .venv: run `make setup`")


def bare_env(tmp_path: Path) -> dict[str, str]:
    """PATH and HOME only: no AMENT_PREFIX_PATH, LD_LIBRARY_PATH, PYTHONPATH or bootstrap guard."""
    return {"PATH": "/usr/local/bin:/usr/bin:/bin", "HOME": str(tmp_path), "ROS_LOG_DIR": str(tmp_path / "log")}


def run_bare(argv: list[str | Path], tmp_path: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(a) for a in argv],
        env=bare_env(tmp_path),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
        check=False,
    )


RESOLVE = """
import json, os
from ament_index_python.packages import get_package_prefix, get_package_share_directory
names = ("e2depth_ros", "dvs_msgs", "event_camera_msgs", "tf2_msgs")
print(json.dumps({"env": os.environ.get("AMENT_PREFIX_PATH"),
                  "prefix": {n: get_package_prefix(n) for n in names},
                  "share": {n: get_package_share_directory(n) for n in names}}))
"""


def test_ament_index_resolves_from_a_bare_environment(tmp_path: Path) -> None:
    proc = run_bare([VENV / "bin" / "python", "-c", RESOLVE], tmp_path)
    assert proc.returncode == 0, proc.stderr
    found = json.loads(proc.stdout.strip().splitlines()[-1])
    assert found["env"] == str(VENV)
    for name in ("e2depth_ros", "dvs_msgs", "event_camera_msgs", "tf2_msgs"):
        assert Path(found["prefix"][name]) == VENV
        share = Path(found["share"][name])
        assert share == VENV / "share" / name
        assert ET.parse(share / "package.xml").getroot().findtext("name") == name
    assert (VENV / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    share = VENV / "share" / PACKAGE
    assert (share / "params").resolve() == REPO / "params"  # editable: the tree's files, not copies
    assert sorted(p.name for p in (share / "params").glob("*.yaml")) == sorted(
        p.name for p in (REPO / "params").glob("*.yaml")
    )


def test_the_venv_is_the_underlay_of_a_sourced_prefix_path(tmp_path: Path) -> None:
    env = bare_env(tmp_path) | {"AMENT_PREFIX_PATH": "/opt/ros/jazzy"}
    code = "import os; print(os.environ['AMENT_PREFIX_PATH'])"
    proc = subprocess.run(
        [str(VENV / "bin" / "python"), "-c", code], env=env, capture_output=True, text=True, timeout=60, check=False
    )
    assert proc.stdout.split() == [os.pathsep.join(["/opt/ros/jazzy", str(VENV)])], proc.stderr


def test_executables_sit_in_lib_and_only_the_dispatcher_on_path() -> None:
    commands = runpy.run_path(str(REPO / PACKAGE / "cli.py"))["COMMANDS"]
    lib = VENV / "lib" / PACKAGE
    for name in AMENT_EXECUTABLES:
        script = lib / name
        assert os.access(script, os.X_OK), script
        assert name in commands, name
        # through the dispatcher, which turns a Ctrl-C during the heavy imports into one line
        assert re.search(rf"^from e2depth_ros\.cli import {name}$", script.read_text(), re.M), script
        assert not (VENV / "bin" / name).exists(), f"{name} should not be on the venv's PATH"
    assert os.access(VENV / "bin" / "e2depth", os.X_OK)


def test_dispatcher_help_runs_from_lib(tmp_path: Path) -> None:
    proc = run_bare([VENV / "lib" / PACKAGE / "e2depth", "--help"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    for name in AMENT_EXECUTABLES:
        assert re.search(rf"^\s+{name}\s", proc.stdout, re.M), proc.stdout


def test_depth_node_help_runs_from_lib(tmp_path: Path) -> None:
    if not (REPO / PACKAGE / "node" / "depth_node.py").exists():
        pytest.skip("e2depth_ros/node/depth_node.py not written yet")
    proc = run_bare([VENV / "lib" / PACKAGE / "depth_node", "--help"], tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "usage:" in proc.stdout.lower(), proc.stdout
