"""GroundTruthBag on tiny bags written here with rosbags; bad bags -> one-line BagError."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from e2depth_ros.errors import BagError
from e2depth_ros.evaluation.bag import DepthImage, EventMessage, GroundTruthBag, image_to_depth_m
from e2depth_ros.types import EventBatch

W, H = 32, 24
T0 = 1_500_000_000 * 10**9
DVS_MSGS = {
    "dvs_msgs/msg/Event": "uint16 x\nuint16 y\nbuiltin_interfaces/Time ts\nbool polarity\n",
    "dvs_msgs/msg/EventArray": "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n",
}


def _typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict = {}
    for name, text in DVS_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def image_cdr(store, stamp_ns: int, depth: np.ndarray) -> bytes:
    """sensor_msgs/Image 32FC1 serialised by rosbags (an independent serializer)."""
    from rosbags.typesys.stores.ros2_humble import builtin_interfaces__msg__Time as Time
    from rosbags.typesys.stores.ros2_humble import sensor_msgs__msg__Image as Image
    from rosbags.typesys.stores.ros2_humble import std_msgs__msg__Header as Header

    h, w = depth.shape
    data = np.ascontiguousarray(depth, "<f4").view(np.uint8).reshape(-1)
    msg = Image(Header(Time(stamp_ns // 10**9, stamp_ns % 10**9), "cam"), h, w, "32FC1", 0, w * 4, data)
    return bytes(store.serialize_cdr(msg, "sensor_msgs/msg/Image"))


def write_bag(
    path: Path,
    event_batches: list[EventBatch],
    depth: list[tuple[int, np.ndarray]],
    extra_raw: tuple[tuple[int, bytes], ...] = (),
    **topics: str,
) -> Path:
    """An mcap bag in the converted-MVSEC layout; events as raw CDR from our encoder."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    import msg_adapters

    store = _typestore()
    ev_topic = topics.get("events_topic", "/davis/left/events")
    d_topic = topics.get("depth_topic", "/davis/left/depth_image_raw")
    items = [(int(b.t[0]), "e", msg_adapters.encode_event_array(b)) for b in event_batches]
    items += [(s + 1_000_000, "d", image_cdr(store, s, d)) for s, d in depth]  # GT recorded 1 ms late
    items += [(s, "e", raw) for s, raw in extra_raw]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        # a topic without messages is left out, as in MVSEC's *_data and *_gt bags
        has_events = len(items) > len(depth)
        ev = writer.add_connection(ev_topic, "dvs_msgs/msg/EventArray", typestore=store) if has_events else None
        dc = writer.add_connection(d_topic, "sensor_msgs/msg/Image", typestore=store) if depth else None
        for stamp, kind, raw in sorted(items, key=lambda i: i[0]):
            writer.write(ev if kind == "e" else dc, stamp, raw)
        if "right_events_topic" in topics:  # a second camera's events: the same messages
            right = writer.add_connection(topics["right_events_topic"], "dvs_msgs/msg/EventArray", typestore=store)
            for stamp, kind, raw in sorted(items, key=lambda i: i[0]):
                if kind == "e":
                    writer.write(right, stamp, raw)
    return path


def random_batches(rng: np.random.Generator, t_start: int, t_end: int, n_batches: int, per_batch: int) -> list:
    t = np.sort(rng.integers(t_start, t_end, n_batches * per_batch)).astype(np.int64)
    x = rng.integers(0, W, t.size).astype(np.uint16)
    y = rng.integers(0, H, t.size).astype(np.uint16)
    p = rng.choice(np.array([-1, 1], np.int8), t.size)
    full = EventBatch(x, y, t, p, W, H, "cam")
    return [full.slice(i * per_batch, (i + 1) * per_batch) for i in range(n_batches)]


@pytest.fixture
def tiny_bag(tmp_path: Path) -> tuple[Path, list, list]:
    rng = np.random.default_rng(3)
    batches = random_batches(rng, T0, T0 + 150_000_000, 6, 200)
    depth = [(T0 + k * 50_000_000, rng.uniform(2, 60, (H, W)).astype(np.float32)) for k in (1, 2, 3)]
    return write_bag(tmp_path / "tiny", batches, depth), batches, depth


def test_stream_yields_raw_events_and_depth_in_bag_order(tiny_bag) -> None:
    import msg_adapters

    path, batches, depth = tiny_bag
    with GroundTruthBag(path) as bag:
        assert bag.events_type == "dvs_msgs/msg/EventArray"
        items = list(bag.stream())
        np.testing.assert_array_equal(bag.depth_stamps(), [s for s, _ in depth])
    events = [i for i in items if isinstance(i, EventMessage)]
    frames = [i for i in items if isinstance(i, DepthImage)]
    assert len(events) == len(batches) and len(frames) == len(depth)
    for msg, batch in zip(events, batches, strict=True):
        assert msg.raw == msg_adapters.encode_event_array(batch)  # bytes untouched
    for frame, (stamp, d) in zip(frames, depth, strict=True):
        assert frame.stamp_ns == stamp  # header stamp, not the bag's record time
        np.testing.assert_array_equal(frame.depth_m, d)


def test_bag_file_path_works_too(tiny_bag) -> None:
    path = tiny_bag[0]
    mcap = next(path.glob("*.mcap"))
    with GroundTruthBag(mcap) as bag:
        assert bag.message_counts == {"/davis/left/events": 6, "/davis/left/depth_image_raw": 3}


def test_missing_topic_names_the_topics(tiny_bag) -> None:
    with pytest.raises(BagError, match=r"has no topic '/dvs/events'; topics: \['/davis/left/depth_image_raw'"):
        GroundTruthBag(tiny_bag[0], events_topic="/dvs/events")


def test_wrong_type_on_depth_topic(tiny_bag) -> None:
    with pytest.raises(BagError, match=r"depth topic '/davis/left/events' .* has type 'dvs_msgs/msg/EventArray'"):
        GroundTruthBag(tiny_bag[0], depth_topic="/davis/left/events")


def test_missing_and_garbage_bags(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="does not exist"):
        GroundTruthBag(tmp_path / "nope.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    with pytest.raises(BagError, match=r"junk\.mcap"), GroundTruthBag(junk) as bag:
        list(bag.stream())


def test_truncated_bag_is_read_up_to_its_last_complete_message(tiny_bag, tmp_path: Path) -> None:
    """A killed writer's file (no summary, no footer) is recovered, not refused (test_bag_recovery.py: exactness)."""
    mcap = next(tiny_bag[0].glob("*.mcap"))
    cut = tmp_path / "cut.mcap"
    data = mcap.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with GroundTruthBag(cut) as bag:
        items = list(bag.stream())
    assert 0 < len(items) < 9 and all(isinstance(i, EventMessage | DepthImage) for i in items)


def test_image_conversion_step_padding_endianness_and_16uc1() -> None:
    depth = np.array([[1.5, np.inf], [-2.0, 40.0]], np.float32)
    rows = [np.concatenate([depth[r].astype(">f4").view(np.uint8), np.zeros(3, np.uint8)]) for r in range(2)]
    got = image_to_depth_m("32FC1", 2, 2, 11, True, np.concatenate(rows))
    np.testing.assert_array_equal(got, [[1.5, np.nan], [np.nan, 40.0]])
    mm = np.array([[0, 1500], [2000, 65535]], "<u2").view(np.uint8).reshape(-1)
    np.testing.assert_allclose(image_to_depth_m("16UC1", 2, 2, 4, False, mm), [[np.nan, 1.5], [2.0, 65.535]])
    with pytest.raises(BagError, match="encoding 'rgb8' is not supported"):
        image_to_depth_m("rgb8", 2, 2, 6, False, np.zeros(12, np.uint8))
    with pytest.raises(BagError, match="step 8 does not fit 12 data bytes"):
        image_to_depth_m("32FC1", 2, 2, 8, False, np.zeros(12, np.uint8))


# -- replay through the pipeline ---------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import torch

    from e2depth_ros.model import E2DepthNet, ModelConfig, save_checkpoint

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, E2DepthNet(ModelConfig(base_num_channels=4)), meta={"note": "random test weights"})
    return path


def _estimator(path: Path):
    from e2depth_ros.model import DepthEstimator

    return DepthEstimator.from_checkpoint(path)


def test_replay_frames_mode_scores_every_gt_frame_like_the_training_path(tiny_bag, tiny_checkpoint) -> None:
    from e2depth_ros.replay.runner import ReplayConfig, replay_bag
    from e2depth_ros.train.data import voxelize_frames

    path, batches, depth = tiny_bag
    result = replay_bag(path, _estimator(tiny_checkpoint), ReplayConfig(sync="frames", keep_predictions=True))
    assert (result.gt_frames, result.predictions, result.frames_scored) == (3, 3, 3)
    assert result.unmatched_gt == 0 and result.max_abs_offset_ms == 0.0
    assert result.events == sum(len(b) for b in batches)  # first window starts one period before frame 0
    # the same events voxelised offline (training path) and stepped directly give identical depth
    stamps = np.array([s for s, _ in depth])
    grids = voxelize_frames(EventBatch.concat(batches), stamps)
    est = _estimator(tiny_checkpoint)
    for match, grid in zip(result.predictions_kept, grids, strict=True):
        np.testing.assert_array_equal(match.pred_m, est.step(grid)[1])
    assert result.metrics["metric"]["all"]["frames"] == 3
    assert result.metrics["official"]["all"]["valid_px"] > 0


def test_replay_matches_by_stamp_when_a_gt_frame_is_missing(tmp_path: Path, tiny_checkpoint) -> None:
    from e2depth_ros.replay.runner import ReplayConfig, replay_bag

    rng = np.random.default_rng(5)
    batches = random_batches(rng, T0, T0 + 200_000_000, 8, 100)
    depth = [(T0 + k * 50_000_000, np.full((H, W), 10.0 * k, np.float32)) for k in (1, 2, 4)]  # frame 3 lost
    path = write_bag(tmp_path / "gap", batches, depth)
    result = replay_bag(path, _estimator(tiny_checkpoint), ReplayConfig(sync="fixed", keep_predictions=True))
    for m in result.predictions_kept:
        assert float(m.gt_m[0, 0]) == 10.0 * round((m.gt_stamp_ns - T0) / 50_000_000)
        assert abs(m.offset_ns) <= 25_000_000
    assert result.frames_scored + result.unmatched_gt == 3


def test_replay_cli_writes_json_and_fails_cleanly(tiny_bag, tiny_checkpoint, tmp_path: Path, capsys) -> None:
    import json

    from e2depth_ros.replay.cli import main

    out = tmp_path / "r.json"
    assert main([str(tiny_bag[0]), "--checkpoint", str(tiny_checkpoint), "--output", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["frames_scored"] == 3 and set(doc["metrics"]) == {"official", "metric"}
    assert "10m" in doc["metrics"]["official"]
    assert "abs_rel" in capsys.readouterr().out
    assert main([str(tiny_bag[0]), "--checkpoint", str(tiny_checkpoint), "--events-topic", "/x"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("e2depth replay: error:") and "/x" in err and len(err.splitlines()) == 1
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main([str(tiny_bag[0]), "--checkpoint", str(bad)]) == 1
    assert "bad.pt" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)))
    assert main([str(junk), "--checkpoint", str(tiny_checkpoint)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("e2depth replay: error:") and "junk.mcap" in err[-1]


def test_mvsec_keeps_depth_in_a_second_bag_and_replay_reads_both(tiny_bag, tiny_checkpoint, tmp_path: Path, capsys):
    """``*_data`` (events) + ``*_gt`` (depth): the same stream and scores as one bag holding both."""
    import json

    from e2depth_ros.replay.cli import main

    path, batches, depth = tiny_bag
    data, gt = write_bag(tmp_path / "seq_data", batches, []), write_bag(tmp_path / "seq_gt", [], depth)
    with GroundTruthBag(data, gt_path=gt) as pair, GroundTruthBag(path) as single:
        kinds = [type(i).__name__ for i in pair.stream()]
        assert kinds == [type(i).__name__ for i in single.stream()]
        assert np.array_equal(pair.depth_stamps(), single.depth_stamps())
        assert pair.message_counts == single.message_counts
    with GroundTruthBag(data) as beside:  # named *_data without depth: the *_gt bag beside it
        assert beside.gt_path == gt and beside.message_counts == single.message_counts
    lonely = write_bag(tmp_path / "elsewhere" / "lonely_data", batches, [])
    with pytest.raises(BagError, match=r"no topic '/davis/left/depth_image_raw'.*separate \*_gt bag"):
        GroundTruthBag(lonely)
    given_twice = r"seq_data' has no topic '/davis/left/depth_image_raw'; topics: \['/davis/left/events'\]$"
    with pytest.raises(BagError, match=given_twice):
        GroundTruthBag(data, gt_path=data)  # the data bag given twice: no depth in the "ground-truth" one
    with pytest.raises(BagError, match=r"nope.*does not exist"):
        GroundTruthBag(data, gt_path=tmp_path / "nope")
    docs = []
    for args in ([str(path)], [str(data), "--gt-bag", str(gt)], [str(data)]):
        out = tmp_path / "r.json"
        assert main([*args, "--checkpoint", str(tiny_checkpoint), "--output", str(out), "--threads", "1"]) == 0
        docs.append(json.loads(out.read_text()))
    assert "with ground truth from" in capsys.readouterr().out
    assert docs[1]["gt_bag"] == docs[2]["gt_bag"] == str(gt) and docs[0]["gt_bag"] is None  # given, or beside it
    assert docs[0]["metrics"] == docs[1]["metrics"] == docs[2]["metrics"] and docs[1]["frames_scored"] == 3


def test_another_drivers_topic_names_are_found_when_they_are_the_only_ones(
    tiny_bag, tiny_checkpoint, tmp_path: Path, caplog
) -> None:
    """``/dvs/events`` (rpg_dvs_ros) and MVSEC's ``depth_image_rect`` stand in for the default names, logged."""
    _, batches, depth = tiny_bag
    path = write_bag(tmp_path / "dvs", batches, depth, events_topic="/dvs/events", depth_topic="/dvs/depth_image_rect")
    with GroundTruthBag(path) as bag:
        assert (bag.events_topic, bag.depth_topic) == ("/dvs/events", "/dvs/depth_image_rect")
        assert bag.message_counts == {"/dvs/events": 6, "/dvs/depth_image_rect": 3}
    assert sum("using /dvs/events, its only topic of that kind" in r.message for r in caplog.records) == 1
    from e2depth_ros.replay.runner import replay_bag

    result = replay_bag(path, _estimator(tiny_checkpoint))
    assert result.topics == {"events": "/dvs/events", "depth": "/dvs/depth_image_rect"} and result.frames_scored == 3
    with pytest.raises(BagError, match="has no topic '/davis/left/events_'"):
        GroundTruthBag(path, events_topic="/davis/left/events_")  # a name the user gave is never replaced
    stereo = write_bag(
        tmp_path / "stereo", batches, depth, events_topic="/cam0/events", right_events_topic="/cam1/events"
    )
    with pytest.raises(BagError, match=r"no topic '/davis/left/events'; topics: \['/cam0/events', '/cam1/events'"):
        GroundTruthBag(stereo)  # two cameras: which one is for the user to say
    with GroundTruthBag(stereo, events_topic="/cam1/events") as bag:
        assert bag.events_topic == "/cam1/events"


def test_the_ground_truth_bag_beside_a_data_bag(tmp_path: Path) -> None:
    from e2depth_ros.evaluation.bag import ground_truth_sibling

    for data, gt in (("day1_data.bag", "day1_gt.bag"), ("day1_data.mcap", "day1_gt.mcap")):
        assert ground_truth_sibling(tmp_path / data) is None  # nothing beside it yet
        (tmp_path / data).write_bytes(b"")
        (tmp_path / gt).write_bytes(b"")
        assert ground_truth_sibling(tmp_path / data) == tmp_path / gt
    (tmp_path / "day2_data").mkdir()
    (tmp_path / "day2_gt").mkdir()  # rosbags-convert output: directories
    assert ground_truth_sibling(tmp_path / "day2_data") == tmp_path / "day2_gt"
    for part in ("day2_data/day2_data_0.mcap", "day2_gt/day2_gt_0.mcap", "day2_gt/metadata.yaml"):
        (tmp_path / part).write_bytes(b"")
    from e2depth_ros.train.data import bag_files

    names = [p.name for p in bag_files(tmp_path / "day2_data")]  # the training cache's key covers both bags
    assert names == ["day2_data_0.mcap", "day2_gt_0.mcap", "metadata.yaml"]
    (tmp_path / "day3.bag").write_bytes(b"")
    assert ground_truth_sibling(tmp_path / "day3.bag") is None  # not named *_data


def test_malformed_event_message_is_counted_and_skipped(tmp_path: Path, tiny_checkpoint) -> None:
    import msg_adapters
    from e2depth_ros.replay.runner import ReplayConfig, replay_bag

    rng = np.random.default_rng(6)
    batches = random_batches(rng, T0, T0 + 150_000_000, 6, 100)
    truncated = msg_adapters.encode_event_array(batches[2])[:-40]
    depth = [(T0 + k * 50_000_000, np.full((H, W), 5.0, np.float32)) for k in (1, 2, 3)]
    path = write_bag(tmp_path / "bad_msg", batches, depth, extra_raw=((int(batches[2].t[0]) + 1, truncated),))
    for sync in ("frames", "fixed"):
        result = replay_bag(path, _estimator(tiny_checkpoint), ReplayConfig(sync=sync))
        assert result.decode_errors == 1, sync
        assert result.messages == 7 and result.frames_scored >= 2, sync


def test_unconverted_ros1_bag_uses_the_ros1_decoder(tmp_path: Path, tiny_checkpoint) -> None:
    """An MVSEC ``.bag`` straight from ROS 1: events go through the 13-byte ROS 1 decoder."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys.stores.ros2_humble import builtin_interfaces__msg__Time as Time
    from rosbags.typesys.stores.ros2_humble import sensor_msgs__msg__Image as Image
    from rosbags.typesys.stores.ros2_humble import std_msgs__msg__Header as Header

    import msg_adapters
    from e2depth_ros.replay.runner import ReplayConfig, replay_bag

    store = _typestore()
    rng = np.random.default_rng(8)
    batches = random_batches(rng, T0, T0 + 150_000_000, 6, 100)
    stamps = [T0 + k * 50_000_000 for k in (1, 2, 3)]
    path = tmp_path / "mvsec.bag"
    with Writer(path) as writer:
        ev = writer.add_connection("/davis/left/events", "dvs_msgs/msg/EventArray", typestore=store)
        dc = writer.add_connection("/davis/left/depth_image_raw", "sensor_msgs/msg/Image", typestore=store)
        items = [(int(b.t[0]), ev, msg_adapters.encode_event_array_ros1(b)) for b in batches]
        for s in stamps:
            data = np.full((H, W), 12.0, "<f4").view(np.uint8).reshape(-1)
            img = Image(Header(Time(s // 10**9, s % 10**9), "cam"), H, W, "32FC1", 0, W * 4, data)
            items.append((s + 1, dc, bytes(store.serialize_ros1(img, "sensor_msgs/msg/Image"))))
        for stamp, conn, raw in sorted(items, key=lambda i: i[0]):
            writer.write(conn, stamp, raw)
    with GroundTruthBag(path) as bag:
        assert bag.events_type == msg_adapters.DVS_EVENT_ARRAY_ROS1
    result = replay_bag(path, _estimator(tiny_checkpoint), ReplayConfig())
    assert result.frames_scored == 3 and result.decode_errors == 0
    assert result.events == sum(len(b) for b in batches)


def test_max_frames_is_exact_when_one_message_completes_several_frames(tmp_path: Path, tiny_checkpoint) -> None:
    """Ground truth recorded before the events: one late message then matches every frame at once."""
    import msg_adapters
    from e2depth_ros.replay.runner import ReplayConfig, replay_bag

    rng = np.random.default_rng(11)
    (events,) = random_batches(rng, T0, T0 + 160_000_000, 1, 1200)
    depth = [(T0 + k * 50_000_000, rng.uniform(2, 60, (H, W)).astype(np.float32)) for k in (1, 2, 3)]
    late = ((T0 + 300_000_000, msg_adapters.encode_event_array(events)),)
    path = write_bag(tmp_path / "late", [], depth, extra_raw=late)
    est = _estimator(tiny_checkpoint)
    assert replay_bag(path, est, ReplayConfig(sync="frames")).frames_scored == 3
    result = replay_bag(path, est, ReplayConfig(sync="frames", max_frames=1, keep_predictions=True))
    assert result.frames_scored == 1 and len(result.predictions_kept) == 1
    assert result.metrics["metric"]["all"]["frames"] == 1


@pytest.mark.parametrize("field", ["max_frames", "crop_ymax"])
def test_negative_limits_are_a_config_error(field: str) -> None:
    from e2depth_ros.errors import ConfigError
    from e2depth_ros.replay.runner import ReplayConfig

    with pytest.raises(ConfigError, match=field):
        ReplayConfig(**{field: -1})
