"""Truncated mcap recordings (writer killed: no summary, no footer) are read up to their last complete message.

The expected messages at a cut are found independently of the recovery code: each message
of the intact bag (read by rosbags through its index) is located in the file as its exact
mcap record bytes, and it is complete before the cut iff that record ends at or before it.
"""

from __future__ import annotations

import logging
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from e2depth_ros.errors import BagError
from e2depth_ros.evaluation.bag import DepthImage, EventMessage, GroundTruthBag

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "play"))
from bags import mcap_file, write_scene_bag

DEPTH_TOPIC = "/davis/left/depth_image_raw"
EVENTS_TOPIC = "/davis/left/events"


@pytest.fixture(scope="module")
def two_chunk_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, bytes, list[tuple[str, int, bytes, int]]]:
    """A 1.5 s 128 x 96 bag (two uncompressed 1 MiB chunks) and its messages with their record end offsets."""
    from rosbags.highlevel import AnyReader

    bag = write_scene_bag(tmp_path_factory.mktemp("rec") / "bag", seconds=1.5, width=128, height=96)
    data = mcap_file(bag).read_bytes()
    messages = []
    with AnyReader([bag]) as reader:
        for conn, stamp, raw in reader.messages():
            record = b"\x05" + struct.pack("<QHIQQ", 22 + len(raw), conn.id, 0, stamp, stamp) + bytes(raw)
            pos = data.find(record)
            assert pos > 0
            messages.append((conn.topic, stamp, bytes(raw), pos + len(record)))
    assert any(m[3] > 2**20 for m in messages)  # rosbags closes chunks at 1 MiB: a second chunk
    return bag, data, messages


def _cuts(data: bytes, messages: list) -> dict[str, int]:
    ends = [m[3] for m in messages]
    return {
        "first chunk, early": ends[3] + 17,
        "exactly at a record end": ends[10],
        "one byte short of a record end": ends[10] - 1,
        "second chunk": (ends[-1] + 2**20) // 2,
        "after the last message": ends[-1] + 40,
        "one byte short of the file": len(data) - 1,
    }


def _expected(messages: list, cut: int) -> list:
    return [m for m in messages if m[3] <= cut]


def _cut_file(tmp_path: Path, data: bytes, cut: int) -> Path:
    path = tmp_path / f"cut_{cut}.mcap"
    path.write_bytes(data[:cut])
    return path


def test_stream_recovers_exactly_the_complete_messages_at_every_cut(two_chunk_bag, tmp_path: Path, caplog) -> None:
    _bag, data, messages = two_chunk_bag
    for name, cut in _cuts(data, messages).items():
        expected = _expected(messages, cut)
        assert len(expected) > 0, name
        path = _cut_file(tmp_path, data, cut)
        caplog.clear()
        with caplog.at_level(logging.WARNING), GroundTruthBag(path, depth_topic=DEPTH_TOPIC) as reader:
            items = list(reader.stream())
        events = [m for m in expected if m[0] == EVENTS_TOPIC]
        depth = [m for m in expected if m[0] == DEPTH_TOPIC]
        got_events = [i for i in items if isinstance(i, EventMessage)]
        got_depth = [i for i in items if isinstance(i, DepthImage)]
        assert [e.raw for e in got_events] == [m[2] for m in events], name
        assert [e.bag_time_ns for e in got_events] == [m[1] for m in events], name
        assert len(got_depth) == len(depth), name
        warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        assert len(warnings) == 1, (name, warnings)
        span = (expected[-1][1] - expected[0][1]) / 1e9
        assert f"recovered {len(expected)} complete messages, {span:.3f} s" in warnings[0], (name, warnings)


def test_zstd_chunks_recover_a_prefix(tmp_path: Path) -> None:
    """Compressed chunks: whole ones are read in full, a cut one gives what its stream decodes to."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    from e2depth_ros.sim.bag_writer import make_typestore

    src = write_scene_bag(tmp_path / "plain", seconds=1.5, width=128, height=96)
    store = make_typestore()
    writer = Writer(tmp_path / "zstd", version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with Reader(src) as reader, writer:
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store) for c in reader.connections}
        for conn, stamp, raw in reader.messages():
            writer.write(conns[conn.id], stamp, raw)
    with AnyReader([tmp_path / "zstd"]) as reader:
        full = [(c.topic, t, bytes(r)) for c, t, r in reader.messages()]
    data = mcap_file(tmp_path / "zstd").read_bytes()
    previous = -1
    for fraction in (0.3, 0.6, 0.9, 0.999):
        path = _cut_file(tmp_path, data, int(len(data) * fraction))
        with GroundTruthBag(path) as bag:
            got = [(c.topic, t, r) for c, t, r in bag._reader.messages()]
        assert got == full[: len(got)] and len(got) >= previous
        previous = len(got)
    assert previous == len(full)


def test_replay_of_a_cut_bag_scores_the_recovered_frames(two_chunk_bag, tmp_path: Path, caplog) -> None:
    from e2depth_ros.model import DepthEstimator, E2DepthNet, ModelConfig
    from e2depth_ros.replay.runner import ReplayConfig, replay_bag

    _bag, data, messages = two_chunk_bag
    cut = _cuts(data, messages)["second chunk"]
    expected = _expected(messages, cut)
    estimator = DepthEstimator(E2DepthNet(ModelConfig(base_num_channels=4)))
    with caplog.at_level(logging.WARNING):
        result = replay_bag(_cut_file(tmp_path, data, cut), estimator, ReplayConfig(sync="frames"))
    assert result.gt_frames == sum(m[0] == DEPTH_TOPIC for m in expected)
    assert result.messages == sum(m[0] == EVENTS_TOPIC for m in expected)
    assert result.frames_scored == result.gt_frames and result.decode_errors == 0
    assert sum("is truncated" in r.getMessage() for r in caplog.records) == 1


def test_training_loads_the_recovered_events_and_frames(two_chunk_bag, tmp_path: Path) -> None:
    """The bag writer puts every event of a frame's window before the frame, so the recovered
    frames voxelise exactly as the same frames of the intact bag."""
    from e2depth_ros.train.data import load_bag_sequence

    bag, data, messages = two_chunk_bag
    cut = _cuts(data, messages)["second chunk"]
    frames = [m for m in _expected(messages, cut) if m[0] == DEPTH_TOPIC]
    topics = {"events_topic": EVENTS_TOPIC, "depth_topic": DEPTH_TOPIC}
    seq = load_bag_sequence(_cut_file(tmp_path, data, cut), **topics)
    full = load_bag_sequence(bag, **topics)
    n = len(frames)
    assert len(seq) == n < len(full)
    np.testing.assert_array_equal(seq.stamps_ns, [m[1] for m in frames])  # stamp = bag time in this layout
    np.testing.assert_array_equal(seq.voxels, full.voxels[:n])
    np.testing.assert_array_equal(seq.depth_m, full.depth_m[:n])


def test_not_a_bag_keeps_a_clear_error(tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("these are not the bytes of a bag\n" * 10)
    with pytest.raises(BagError, match=r"cannot open bag .*notes\.mcap"):
        GroundTruthBag(text)
    other = tmp_path / "other.mcap"  # an mcap of another profile is not a ROS 2 bag either
    other.write_bytes(b"\x89MCAP0\r\n" + b"\x01" + struct.pack("<Q", 12) + struct.pack("<I", 4) + b"ros1" + b"\0" * 4)
    with pytest.raises(BagError, match=r"other\.mcap"):
        GroundTruthBag(other)
    empty = tmp_path / "header_only.mcap"  # cut before any channel: nothing to recover
    header = b"\x89MCAP0\r\n" + b"\x01" + struct.pack("<Q", 12) + struct.pack("<I", 4) + b"ros2" + b"\0" * 4
    empty.write_bytes(header)
    with pytest.raises(BagError, match=r"header_only\.mcap"):
        GroundTruthBag(empty)


def test_an_empty_connection_list_reads_nothing(two_chunk_bag) -> None:
    """rosbags yields every message for connections=[]; a bag opened without a depth topic must not."""
    with GroundTruthBag(two_chunk_bag[0], depth_topic=None) as bag:
        assert list(bag.depth_frames()) == []
        assert len(bag.depth_stamps()) == 0
        assert bag.camera_focal_px("/no/such/topic") is None
