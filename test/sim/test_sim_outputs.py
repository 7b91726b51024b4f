"""End to end through ``e2depth simulate``: determinism, shard API, mcap bag round trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

import msg_adapters
from e2depth_ros.camera_mounting import TF_STATIC_TOPIC, TfMounting
from e2depth_ros.errors import BagError, ConfigError
from e2depth_ros.sim import iter_sequences, load_sequence
from e2depth_ros.sim.bag_writer import (
    CAMERA_INFO_TOPIC,
    DEPTH_TOPIC,
    EVENT_PACKET_TOPIC,
    EVENTS_TOPIC,
    FRAME_ID,
    GROUND_FRAME,
    write_bag,
)
from e2depth_ros.sim.cli import assign_splits, main
from e2depth_ros.sim.shards import write_npz
from e2depth_ros.types import EventBatch

ARGS = ["--fixture", "--seconds", "0.3", "--workers", "1", "--quiet"]
FILES = ("events.npz", "depth.npz", "meta.json", "bag/bag.mcap", "bag/metadata.yaml")


def _run(out: Path, *extra: str) -> Path:
    assert main(["--out", str(out), *ARGS, *extra]) == 0
    return out


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return _run(tmp_path_factory.mktemp("sim") / "ds", "--format", "both", "--event-packets")


def test_same_seed_gives_identical_bytes_and_other_seed_differs(dataset, tmp_path) -> None:
    again = _run(tmp_path / "again", "--format", "both", "--event-packets")
    for seq in ("train/seq_000", "val/seq_001", "test/seq_002"):
        for name in FILES:
            assert (dataset / seq / name).read_bytes() == (again / seq / name).read_bytes(), (seq, name)
    other = _run(tmp_path / "other", "--seed", "1", "--sequences", "1")
    a = load_sequence(dataset / "train/seq_000").events
    b = load_sequence(other / "train/seq_000").events
    assert len(a) != len(b) or not np.array_equal(a.t, b.t)


def test_widened_world_is_reproducible_and_recorded(tmp_path) -> None:
    wide = ("--variety", "2", "--layout", "street", "--sequences", "1", "--seconds", "0.5", "--seed", "7")
    a, b = _run(tmp_path / "a", *wide), _run(tmp_path / "b", *wide)
    for name in ("events.npz", "depth.npz", "meta.json"):
        assert (a / "train/seq_000" / name).read_bytes() == (b / "train/seq_000" / name).read_bytes(), name
    meta = load_sequence(a / "train/seq_000").meta
    assert meta["variety"] == 2 and meta["cross_streets"] >= 1 and meta["num_events"] > 0


def test_split_option_puts_every_sequence_in_one_split(tmp_path) -> None:
    out = _run(tmp_path / "v", "--sequences", "2", "--seconds", "0.2", "--split", "val")
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["val"]
    assert sorted(p.name for p in (out / "val").iterdir()) == ["seq_000", "seq_001"]
    assert [s["split"] for s in json.loads((out / "dataset.json").read_text())["sequences"]] == ["val", "val"]


def test_worker_count_does_not_change_the_output(dataset, tmp_path) -> None:
    two = _run(tmp_path / "two", "--sequences", "1", "--workers", "2")
    assert (two / "train/seq_000/events.npz").read_bytes() == (dataset / "train/seq_000/events.npz").read_bytes()
    assert (two / "train/seq_000/depth.npz").read_bytes() == (dataset / "train/seq_000/depth.npz").read_bytes()


def test_dataset_layout_splits_and_shard_contents(dataset) -> None:
    info = json.loads((dataset / "dataset.json").read_text())
    assert info["splits"] == {"train": ["seq_000"], "val": ["seq_001"], "test": ["seq_002"]}
    seqs = list(iter_sequences(dataset, "train"))
    assert [s.path.name for s in seqs] == ["seq_000"]
    seq = seqs[0]
    ev = seq.events
    assert (ev.x.dtype, ev.y.dtype, ev.t.dtype, ev.p.dtype) == (np.uint16, np.uint16, np.int64, np.int8)
    assert (ev.width, ev.height) == (64, 48) and set(np.unique(ev.p)) <= {-1, 1}
    assert seq.depth_m.shape == (7, 48, 64) and seq.depth_m.dtype == np.float32 and seq.stamps_ns.dtype == np.int64
    finite = seq.depth_m[np.isfinite(seq.depth_m)]
    assert finite.min() > 0 and finite.max() <= 80.0 and np.isnan(seq.depth_m).any()
    assert seq.meta["fx"] == pytest.approx(seq.meta["fy"]) and 190 * 64 / 346 <= seq.meta["fx"] <= 230 * 64 / 346
    for key in ("thresholds", "refractory_ns", "seed", "lighting", "mean_speed_mps", "cx", "cy"):
        assert key in seq.meta
    w = seq.window(3)
    assert len(w) > 0 and w.t.min() > seq.stamps_ns[2] and w.t.max() <= seq.stamps_ns[3]
    total = sum(len(seq.window(k)) for k in range(1, len(seq.stamps_ns)))
    assert total == len(ev)  # windows (prev, this] tile the events exactly
    with pytest.raises(IndexError, match="frame index"):
        seq.window(0)


def test_bag_round_trips_through_rosbags_and_our_decoders(dataset) -> None:
    seq = load_sequence(dataset / "val/seq_001")
    arrays, packets, depths, infos, sizes, transforms = [], [], [], [], [], []
    with AnyReader([dataset / "val/seq_001/bag"]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {
            EVENTS_TOPIC: "dvs_msgs/msg/EventArray",
            DEPTH_TOPIC: "sensor_msgs/msg/Image",
            CAMERA_INFO_TOPIC: "sensor_msgs/msg/CameraInfo",
            EVENT_PACKET_TOPIC: "event_camera_msgs/msg/EventPacket",
            TF_STATIC_TOPIC: "tf2_msgs/msg/TFMessage",
        }
        (tf_conn,) = (c for c in reader.connections if c.topic == TF_STATIC_TOPIC)
        assert [q.durability.name for q in tf_conn.ext.offered_qos_profiles] == ["TRANSIENT_LOCAL"]  # latched
        last = 0
        for conn, stamp, raw in reader.messages():
            assert stamp >= last
            last = stamp
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == EVENTS_TOPIC:
                batch = msg_adapters.decode(msg_adapters.DVS_EVENT_ARRAY, raw)
                assert len(msg.events) == len(batch) and stamp == batch.t[0] == batch.stamp_ns
                assert msg.events[0].x == batch.x[0] and msg.events[-1].polarity == (batch.p[-1] > 0)
                arrays.append(batch)
                sizes.append(len(batch))
            elif conn.topic == EVENT_PACKET_TOPIC:
                assert msg.encoding == "libcaer_cmp"
                packets.append(msg_adapters.decode(msg_adapters.EVENT_PACKET, raw))
            elif conn.topic == DEPTH_TOPIC:
                assert msg.encoding == "32FC1" and msg.step == 64 * 4
                depths.append(np.frombuffer(msg.data.tobytes(), "<f4").reshape(msg.height, msg.width))
            elif conn.topic == TF_STATIC_TOPIC:
                assert stamp == int(seq.events.t[0])  # at the start, before anything needs it
                transforms.append(msg)
            else:
                infos.append(msg)
    for decoded in (EventBatch.concat(arrays), EventBatch.concat(packets)):
        for field in "xytp":
            np.testing.assert_array_equal(getattr(decoded, field), getattr(seq.events, field))
    np.testing.assert_array_equal(np.stack(depths), seq.depth_m)
    assert len(infos) == len(seq.stamps_ns)
    m = seq.meta
    np.testing.assert_allclose(infos[0].k, [m["fx"], 0, m["cx"], 0, m["fy"], m["cy"], 0, 0, 1])
    assert len(set(sizes)) > 1  # driver-like packets of variable size
    (tf,) = transforms
    mounting = TfMounting(GROUND_FRAME, FRAME_ID)
    mounting.add_message(tf)
    assert mounting.config.camera_height_m == pytest.approx(m["camera_height_m"])
    assert mounting.config.pitch_deg == pytest.approx(m["camera_pitch_bias_deg"], abs=1e-9)


def test_cli_errors_are_one_line_and_nonzero(dataset, tmp_path, capsys) -> None:
    assert main(["--out", str(dataset), *ARGS]) == 1
    assert "not empty" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "x"), *ARGS, "--hfov", "5"]) == 1
    assert "hfov" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    seq = load_sequence(dataset / "train/seq_000")
    with pytest.raises(BagError, match="already exists"):
        write_bag(
            dataset / "train/seq_000/bag", seq.events, seq.depth_m, seq.stamps_ns, seq.meta, np.random.default_rng(0)
        )


def test_split_assignment_and_bad_shards(tmp_path) -> None:
    assert assign_splits(1) == ["train"]
    assert assign_splits(2) == ["train", "val"]
    assert assign_splits(10) == ["train"] * 8 + ["val", "test"]
    assert assign_splits(25).count("test") == 2
    with pytest.raises(ConfigError, match="no such shard metadata"):
        load_sequence(tmp_path)
    (tmp_path / "meta.json").write_text(json.dumps({"width": 4, "height": 3}))
    (tmp_path / "events.npz").write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match=r"events\.npz"):
        load_sequence(tmp_path)
    write_npz(tmp_path / "events.npz", {"x": np.zeros(1, np.uint16)})
    with pytest.raises(ConfigError, match="missing arrays"):
        load_sequence(tmp_path)
    with pytest.raises(ConfigError, match="split"):
        list(iter_sequences(tmp_path, "training"))
