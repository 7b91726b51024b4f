"""Setup stops on a broken venv, a missing compiler or a cmake failure with one line naming the step;
it builds no interface package that is importable from elsewhere.

The compiler and cmake cases run only the ``interfaces`` step against the real venv;
they fail before anything is installed, so the venv is left as it was.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
VENV = REPO / ".venv"
SCRIPT = REPO / "scripts" / "setup_env.py"
needs_venv = pytest.mark.skipif(not (VENV / "bin" / "python").exists(), reason="no .venv: run `make setup`")


def run_setup(
    args: list[str | Path],
    *,
    script: Path = SCRIPT,
    env: dict[str, str] | None = None,
) -> subprocess.CompletedProcess[str]:
    base = {k: v for k, v in os.environ.items() if k not in {"_ROS_WHEELS_BOOTSTRAP_COMPLETE", "CC", "CXX"}}
    return subprocess.run(
        [sys.executable, str(script), *map(str, args)],
        env=base | (env or {}),
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
        check=False,
    )


def assert_one_line_failure(proc: subprocess.CompletedProcess[str], step: str, *fragments: str) -> None:
    output = proc.stdout + proc.stderr
    assert proc.returncode == 1, output
    assert "Traceback" not in output
    failure = [line for line in proc.stderr.splitlines() if line.startswith("setup failed at step ")]
    assert len(failure) == 1, proc.stderr
    assert failure[0].startswith(f"setup failed at step {step}: "), failure[0]
    for fragment in fragments:
        assert fragment in failure[0], failure[0]
    logs = re.findall(r"^\s+log[^:]*: (\S+)$", proc.stderr, re.M)
    assert len(logs) == 1 and Path(logs[0]).is_file(), proc.stderr


@pytest.mark.parametrize("breakage", ["dangling-link", "exits-non-zero"])
def test_broken_venv_stops_at_step_venv(tmp_path: Path, breakage: str) -> None:
    venv_bin = tmp_path / ".venv" / "bin"
    venv_bin.mkdir(parents=True)
    if breakage == "dangling-link":
        (venv_bin / "python").symlink_to(tmp_path / "gone" / "python3.11")
    else:
        (venv_bin / "python").write_text("#!/bin/sh\necho 'libpython3.11.so: cannot open' >&2\nexit 127\n")
        (venv_bin / "python").chmod(0o755)
    proc = run_setup(["--venv", tmp_path / ".venv", "--build-dir", tmp_path / "build"])
    assert_one_line_failure(proc, "venv", "is broken", "rm -rf")


def test_broken_venv_through_make(tmp_path: Path, run_make_setup) -> None:
    if shutil.which("make") is None:
        pytest.skip("no make on PATH")
    (tmp_path / "v" / "bin").mkdir(parents=True)
    (tmp_path / "v" / "bin" / "python").symlink_to(tmp_path / "missing")
    proc = run_make_setup(f"VENV={tmp_path / 'v'}", f"SETUP_ARGS=--build-dir {tmp_path / 'build'}", timeout=120)
    assert proc.returncode != 0
    assert f"setup failed at step venv: existing venv {tmp_path / 'v'} is broken" in proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr


@needs_venv
def test_missing_compiler_stops_at_step_interfaces(tmp_path: Path) -> None:
    empty_path = tmp_path / "bin"
    empty_path.mkdir()
    proc = run_setup(
        ["--venv", VENV, "--steps", "interfaces", "--force", "--build-dir", tmp_path / "build"],
        env={"PATH": str(empty_path)},
    )
    assert_one_line_failure(proc, "interfaces", "no CC (cc / gcc / clang) and no CXX", "apt-get install g++")


@needs_venv
def test_cmake_failure_stops_at_step_interfaces(tmp_path: Path) -> None:
    copy = tmp_path / "repo"
    for part in ("scripts", "msg_adapters/interfaces"):
        shutil.copytree(REPO / part, copy / part)
    (copy / "e2depth_ros").mkdir()
    shutil.copy(REPO / "e2depth_ros" / "errors.py", copy / "e2depth_ros" / "errors.py")
    cmakelists = copy / "msg_adapters" / "interfaces" / "dvs_msgs" / "CMakeLists.txt"
    cmakelists.write_text(
        cmakelists.read_text().replace(
            "find_package(std_msgs REQUIRED)", "find_package(std_msgs REQUIRED)\nfind_package(no_such_pkg_e2d REQUIRED)"
        )
    )
    proc = run_setup(
        ["--venv", VENV, "--steps", "interfaces", "--build-dir", tmp_path / "build"],
        script=copy / "scripts" / "setup_env.py",
    )
    assert_one_line_failure(proc, "interfaces", "cmake configure of dvs_msgs failed", "CMake Error")
    log = (tmp_path / "build" / "logs" / "interfaces.log").read_text()
    assert "no_such_pkg_e2d" in log


def _load_setup_env():  # the module under test, loaded by path as make runs it
    spec = importlib.util.spec_from_file_location("setup_env_under_test", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[spec.name]
    return module


def test_failure_reason_picks_the_telling_lines() -> None:
    setup_env = _load_setup_env()
    pip_out = (
        "Looking in indexes: x\nCollecting nope\nERROR: Could not find a version that satisfies the requirement"
        " nope==9\nERROR: No matching distribution found for nope==9\n"
    )
    assert setup_env._reason(pip_out, "?").endswith("ERROR: No matching distribution found for nope==9")
    cmake_out = '-- ok\nCMake Error at CMakeLists.txt:5 (find_package):\n  By not providing\n  "Findx.cmake"\nmore\n'
    assert setup_env._reason(cmake_out, "?") == (
        'CMake Error at CMakeLists.txt:5 (find_package): By not providing "Findx.cmake" more'
    )
    assert setup_env._reason("", "no output") == "no output"


def test_unknown_step_is_rejected() -> None:
    proc = run_setup(["--steps", "venv,bogus"])
    assert proc.returncode == 2
    assert "unknown step(s) bogus" in proc.stderr


def test_interfaces_importable_from_elsewhere_are_not_built(tmp_path: Path) -> None:
    """As on a ROS 2 install where apt or a sourced workspace already provides the packages."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    provided = tmp_path / "ros_install"
    for pkg in ("dvs_msgs", "event_camera_msgs", "tf2_msgs"):
        (provided / pkg).mkdir(parents=True)
        (provided / pkg / "__init__.py").write_text("")
    build = tmp_path / "build"
    proc = run_setup(
        ["--venv", venv, "--steps", "interfaces", "--build-dir", build],
        env={"PYTHONPATH": str(provided), "PATH": str(tmp_path)},
    )  # no compiler: must not be needed
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for pkg in ("dvs_msgs", "event_camera_msgs", "tf2_msgs"):
        assert f"{pkg}: using the one already installed at {provided / pkg / '__init__.py'}" in proc.stdout
        assert not (build / pkg).exists()
