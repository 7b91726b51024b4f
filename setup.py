"""Install e2depth_ros in the ament layout (colcon) or as an editable package (``make setup``).

colcon runs this file and reads ``setup.cfg`` (scripts into ``lib/e2depth_ros``); the
data files below give the ament index marker, ``package.xml`` and the parameter files
under ``share/``.  ``scripts/setup_env.py`` mirrors the same layout in the venv prefix.
"""

from __future__ import annotations

import runpy
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "e2depth_ros"
HERE = Path(__file__).resolve().parent

#: ament executables in lib/e2depth_ros; each is the same ``main(argv) -> int`` as ``e2depth <name>``
AMENT_EXECUTABLES = ("depth_node", "depth_lifecycle_node", "train", "replay", "evaluate", "simulate", "predict", "play")


def _console_scripts() -> list[str]:
    """``name = e2depth_ros.cli:name`` lines, checked against the dispatcher's table (stdlib-only, read by path)."""
    commands = runpy.run_path(str(HERE / PACKAGE / "cli.py"))["COMMANDS"]
    missing = sorted(set(AMENT_EXECUTABLES) - set(commands))
    if missing:
        raise SystemExit(f"setup.py: AMENT_EXECUTABLES not in e2depth_ros/cli.py COMMANDS: {missing}")
    return ["e2depth = e2depth_ros.cli:main", *(f"{name} = e2depth_ros.cli:{name}" for name in AMENT_EXECUTABLES)]


def _files(pattern: str) -> list[str]:
    """Repository-relative files matching ``pattern`` (setuptools wants relative paths)."""
    return sorted(str(p.relative_to(HERE)) for p in HERE.glob(pattern) if p.is_file())


#: share/e2depth_ros/<folder> contents (a folder with no files is left out)
DATA_FOLDERS = {
    "params": _files("params/*.yaml"),
    "models": _files("models/*"),
    "launch": _files("launch/*.launch.py"),
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["e2depth_ros", "e2depth_ros.*", "msg_adapters", "msg_adapters.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *((f"share/{PACKAGE}/{folder}", files) for folder, files in DATA_FOLDERS.items() if files),
    ],
    install_requires=["setuptools"],
    #: pictures (replay --video/--frames, predict --png, the demo strip); make setup installs them via requirements.txt
    extras_require={"video": ["matplotlib", "pillow", "av"]},
    zip_safe=True,
    maintainer="e2depth_ros maintainers",
    maintainer_email="e2depth_ros@example.com",
    description="Dense metric monocular depth from event cameras (E2Depth) in ROS 2",
    license="MIT",
    python_requires=">=3.10",
    entry_points={"console_scripts": _console_scripts()},
)
