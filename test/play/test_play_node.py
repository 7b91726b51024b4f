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


def _node_fed_by_playback(
    ros_spawn, tmp_path: Path, checkpoint: Path, bag: Path, config, node_extra=(), before_events=()
) -> tuple[dict, dict, object]:
    """Replay ``bag`` here with ``config``, then play it into a depth_node: (replay's {stamp: depth}, the
    node's, the node's final stats), after the checks every such run must pass (nothing dropped, the
    same windows, bit-equal images).  ``before_events``: plays of other topics, before the events'."""
    from rosbags.typesys import Stores, get_typestore

    from e2depth_ros.model import DepthEstimator
    from e2depth_ros.node.image_conversion import mask_invalid
    from e2depth_ros.replay.runner import replay_bag

    estimator = DepthEstimator.from_checkpoint(checkpoint)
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
                   "events_type:=dvs_msgs/msg/EventArray", "canonical_camera:='off'", "qos_depth:=1000",
                   *node_extra]  # fmt: skip
    node = ros_spawn([sys.executable, "-m", "e2depth_ros.node.depth_node", "--ros-args",
                      *[a for p in node_params for a in ("-p", p)]])  # fmt: skip
    listener.wait_for("^ready$", timeout=90)
    play = [sys.executable, "-m", "e2depth_ros.play.cli", str(bag), "--wait-timeout", "90"]
    for topic in (*before_events, "/davis/left/events"):
        played = ros_spawn([*play, "--topics", topic, "--reliability", "reliable", "--wait-for", topic])
        assert played.wait(150) == 0, played.output() + node.output()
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
    return expected, node_depth, final


def test_node_fed_by_playback_matches_replay(ros_spawn, tmp_path: Path, checkpoint: Path) -> None:
    from e2depth_ros.replay.runner import ReplayConfig

    bag = write_scene_bag(tmp_path / "bag", seconds=1.0, seed=4)
    config = ReplayConfig(sync="fixed", keep_predictions=True, canonical_camera="off")
    _, _, final = _node_fed_by_playback(ros_spawn, tmp_path, checkpoint, bag, config)
    assert final["ground_mounting"] == {"source": "off"}


def test_a_played_tf_static_gives_the_node_replays_ground_scale(ros_spawn, tmp_path: Path, checkpoint: Path) -> None:
    """The bag's latched mounting, played before the events, scales the node's depth exactly as replay's.

    The camera_info is played first too: replay takes the focal length and the horizon row ``cy``
    from the bag's, and the node from the same messages on its ``camera_info_topic``.
    """
    from e2depth_ros.replay.runner import ReplayConfig

    bag = write_scene_bag(tmp_path / "bag", seconds=1.0, seed=5, mounting=(1.6, -2.0))
    config = ReplayConfig(sync="fixed", keep_predictions=True, canonical_camera="off", ground_frame="base_footprint")
    info = "/davis/left/camera_info"
    node_extra = ("ground_frame:=base_footprint", f"camera_info_topic:={info}")
    _, _, final = _node_fed_by_playback(ros_spawn, tmp_path, checkpoint, bag, config, node_extra, ("/tf_static", info))
    mounting = final["ground_mounting"]
    assert (mounting["state"], mounting["camera_frame"], mounting["tf_messages"]) == (
        "resolved", "davis_left_optical", 1
    )  # fmt: skip
    assert mounting["height_m"] == pytest.approx(1.6) and mounting["pitch_deg"] == pytest.approx(-2.0)
    assert final["ground_skipped"] == 0 and final["ground_scale"] != 1.0
