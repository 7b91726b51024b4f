"""``ros2 launch e2depth_ros play.launch.py``: playback plus the depth node, started by the launch file.

Runs only where the ``ros2 launch`` tooling is installed (``make setup`` vendors it for the
tests when ``../shared/vendor`` is present); the PyPI route has no ``ros2`` command.
"""

from __future__ import annotations

import json
import pickle
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bags import write_scene_bag

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROS2 = Path(sys.executable).with_name("ros2")
LISTENER = Path(__file__).with_name("play_listener.py")


def _ros2() -> Path | None:
    if ROS2.exists():
        return ROS2
    found = shutil.which("ros2")
    return Path(found) if found else None


@pytest.mark.skipif(_ros2() is None, reason="no `ros2 launch` here (not on PyPI; make setup vendors it for tests)")
def test_play_launch_drives_the_node(ros_spawn, tmp_path: Path) -> None:
    import torch

    from e2depth_ros.model import E2DepthNet, ModelConfig, save_checkpoint

    share = Path(sys.prefix) / "share" / "e2depth_ros" / "launch" / "play.launch.py"
    if not share.exists():
        pytest.skip(f"{share} is not installed (run make setup)")
    torch.manual_seed(2)
    ckpt = tmp_path / "tiny.pt"
    save_checkpoint(ckpt, E2DepthNet(ModelConfig(base_num_channels=4)))
    # 2 s of events (~39 windows) for 15 images, and reliable both ways: on a loaded 2-core CI host the
    # node's side of the events match can come after playback's settle time, losing its first windows
    bag = write_scene_bag(tmp_path / "bag", seconds=2.0, seed=2)
    params = tmp_path / "node.yaml"
    params.write_text(
        "depth_node:\n  ros__parameters:\n    num_threads: 1\n    width: 64\n    height: 48\n"
        "    max_backlog_windows: 20\n    stats_period_s: 0.2\n    reliability: reliable\n"
    )
    plan = {"topics": {"/depth_node/depth": "sensor_msgs/msg/Image"}, "reliable": True, "count": 15, "timeout": 150}
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    listener = ros_spawn([sys.executable, LISTENER, tmp_path / "plan.json", tmp_path / "heard.pkl"])
    listener.wait_for("^listening$", timeout=60)
    launch = ros_spawn([_ros2(), "launch", "e2depth_ros", "play.launch.py", f"bag:={bag}", f"checkpoint:={ckpt}",
                        f"params_file:={params}", "reliability:=reliable"])  # fmt: skip
    launch.wait_for(r"effective rate", timeout=180)  # playback ran to its end and reported
    try:
        code = listener.wait(120)
    except AssertionError as exc:  # the listener's own output says little: show the node's too
        raise AssertionError(f"{exc}\n--- launch ---\n{launch.output()}") from None
    assert code == 0, launch.output()
    heard = pickle.loads((tmp_path / "heard.pkl").read_bytes())["messages"]
    assert len(heard) >= 15, launch.output()
    assert launch.stop() == 0
