"""The depth node fed by ``e2depth play`` gives replay's depth (fixed sync) and drops nothing at rate 1.

Three processes on one private domain: depth_node (tiny random-weight model), playback of a
simulator-layout bag, and a listener recording the node's ``~/depth`` and ``~/stats``.  The
same bag replayed in this process with ``--sync fixed`` gives the expected images: for every
window both produced (same stamp) the node's image must equal replay's prediction after the
node's documented output masking, bit for bit.
"""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bags import write_scene_bag

pytestmark = [pytest.mark.ros, pytest.mark.slow]

LISTENER = Path(__file__).with_name("play_listener.py")
DEPTH, STATS = "/depth_node/depth", "/depth_node/stats"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import torch

    from e2depth_ros.model import E2DepthNet, ModelConfig, save_checkpoint

    torch.manual_seed(11)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, E2DepthNet(ModelConfig(base_num_channels=4)))
    return path


def test_node_fed_by_playback_matches_replay(ros_spawn, tmp_path: Path, checkpoint: Path) -> None:
    from rosbags.typesys import Stores, get_typestore

    from e2depth_ros.model import DepthEstimator
    from e2depth_ros.node.image_conversion import mask_invalid
    from e2depth_ros.replay.runner import ReplayConfig, replay_bag

    bag = write_scene_bag(tmp_path / "bag", seconds=1.0, seed=4)
    estimator = DepthEstimator.from_checkpoint(checkpoint)
    config = ReplayConfig(sync="fixed", keep_predictions=True, canonical_camera="off")
    result = replay_bag(bag, estimator, config)
    expected = {m.pred_stamp_ns: m.pred_m for m in result.predictions_kept}
    assert len(expected) >= 15 and result.predictions >= len(expected)

    # "ready": both sides of the ~/depth match; discovery on a loaded host can take seconds and
    # the node's volatile images published before it are lost to the listener for good
    plan = {"topics": {DEPTH: "sensor_msgs/msg/Image", STATS: "std_msgs/msg/String"}, "reliable": True,
            "ready": {"topic": STATS, "key": "depth_subscribers"},
            "count_topic": DEPTH, "count": result.predictions - 1, "linger": 1.0, "timeout": 120}  # fmt: skip
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    listener = ros_spawn([sys.executable, LISTENER, tmp_path / "plan.json", tmp_path / "heard.pkl"])
    listener.wait_for("^listening$", timeout=60)
    node_params = [f"checkpoint:={checkpoint}", "num_threads:=1", "stats_period_s:=0.1", "reliability:=reliable",
                   "width:=64", "height:=48",  # the sensor size makes the node warm the model up before streaming
                   "max_backlog_windows:=20",  # 1 s of slack: a loaded 2-core CI host has 150 ms inference spikes
                   "events_type:=dvs_msgs/msg/EventArray", "canonical_camera:='off'", "qos_depth:=1000"]  # fmt: skip
    node = ros_spawn([sys.executable, "-m", "e2depth_ros.node.depth_node", "--ros-args",
                      *[a for p in node_params for a in ("-p", p)]])  # fmt: skip
    listener.wait_for("^ready$", timeout=90)
    events = "/davis/left/events"
    play = ros_spawn([sys.executable, "-m", "e2depth_ros.play.cli", str(bag), "--topics", events,
                      "--reliability", "reliable", "--wait-for", events, "--wait-timeout", "90"])  # fmt: skip
    assert play.wait(150) == 0, play.output() + node.output()
    assert listener.wait(150) == 0, listener.output() + node.output()
    heard = pickle.loads((tmp_path / "heard.pkl").read_bytes())["messages"]

    store = get_typestore(Stores.ROS2_HUMBLE)
    images = [store.deserialize_cdr(raw, "sensor_msgs/msg/Image") for _, topic, raw in heard if topic == DEPTH]
    node_depth = {
        im.header.stamp.sec * 1_000_000_000 + im.header.stamp.nanosec: np.frombuffer(bytes(im.data), "<f4").reshape(
            im.height, im.width
        )
        for im in images
    }
    stats = [json.loads(store.deserialize_cdr(raw, "std_msgs/msg/String").data) for _, t, raw in heard if t == STATS]
    final = stats[-1]
    assert final["windows_dropped"] == 0 and final["decode_errors"] == 0, json.dumps(final)
    # the node never flushes the last window
    assert len(node_depth) == len(images) >= result.predictions - 1, f"{json.dumps(final)}\n{listener.output()}"
    common = sorted(set(node_depth) & set(expected))
    assert set(expected) - set(node_depth) <= {max(expected)}  # all but replay's flushed last window
    assert len(common) >= 15
    enc = estimator.encoding
    for stamp in common:
        np.testing.assert_array_equal(node_depth[stamp], mask_invalid(expected[stamp], enc.min_depth, enc.max_depth))
