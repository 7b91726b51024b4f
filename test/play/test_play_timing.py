"""``e2depth play`` as a real process, measured by a subscriber in another process (play_listener.py).

Timing is checked with generous bounds on a least-squares fit over all messages (arrival
wall time against bag time), never on one message, so a loaded machine does not fail it;
what must hold exactly: every message arrives, in bag order, with the bag's CDR bytes
(plus the zero padding to 4 bytes that the DDS layer adds to any serialized payload).
"""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bags import mcap_file, write_scene_bag

pytestmark = [pytest.mark.ros, pytest.mark.slow]

LISTENER = Path(__file__).with_name("play_listener.py")
PLAY = [sys.executable, "-m", "e2depth_ros.play.cli"]
EVENTS = "/davis/left/events"
DEPTH = "/davis/left/depth_image_raw"
TYPES = {EVENTS: "dvs_msgs/msg/EventArray", DEPTH: "sensor_msgs/msg/Image"}


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[str, int, bytes]]]:
    """A 1 s bag and its (topic, bag time, raw) messages on the two listened topics, in bag order."""
    from rosbags.highlevel import AnyReader

    path = write_scene_bag(tmp_path_factory.mktemp("play") / "bag", seconds=1.0)
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic in TYPES]
        messages = [(c.topic, int(t), bytes(raw)) for c, t, raw in reader.messages(connections=conns)]
    return path, messages


def _listen(ros_spawn, tmp_path: Path, **plan) -> tuple[object, Path]:
    plan_path, out = tmp_path / "plan.json", tmp_path / "heard.pkl"
    plan_path.write_text(json.dumps({"topics": TYPES, "reliable": True, **plan}))
    proc = ros_spawn([sys.executable, LISTENER, plan_path, out])
    proc.wait_for(r"^listening$", timeout=60)
    return proc, out


def _play(ros_spawn, bag_path: Path, *args: str):
    return ros_spawn([*PLAY, str(bag_path), "--reliability", "reliable", "--wait-for", EVENTS, DEPTH, *args])


def _heard(listener, out: Path, timeout: float = 60.0) -> dict:
    assert listener.wait(timeout) == 0, listener.output()
    return pickle.loads(out.read_bytes())


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.polyfit(x, y, 1)[0])


def _unpadded(raw: bytes, like: bytes) -> bytes:
    """The DDS layer pads a serialized payload to a 4-byte multiple with zeros; undo that before comparing."""
    pad = len(raw) - len(like)
    return raw[: len(like)] if 0 < pad < 4 and raw[len(like) :] == bytes(pad) else raw


def _same_payloads(got: list[bytes], sent: list[bytes]) -> bool:
    return len(got) == len(sent) and all(_unpadded(g, s) == s for g, s in zip(got, sent, strict=True))


def _per_topic(messages: list, topic_at: int) -> dict[str, list]:
    out: dict[str, list] = {}
    for m in messages:
        out.setdefault(m[topic_at], []).append(m)
    return out


def _check_pass(heard: list, expected: list, rate: float, slack: float = 0.2) -> None:
    """One pass: every message of each topic in order with its bytes; arrivals follow bag time / rate.

    ``heard``: (arrival s, topic, raw); ``expected``: (topic, bag ns, raw).  Topics are compared
    one by one: two topics published within a millisecond may arrive in either order.
    """
    got, want = _per_topic(heard, 1), _per_topic(expected, 0)
    assert set(got) == set(want)
    arrival, bag_ns = [], []
    for topic, items in want.items():
        assert _same_payloads([raw for _, _, raw in got[topic]], [raw for _, _, raw in items]), topic
        arrival += [a for a, _, _ in got[topic]]
        bag_ns += [t for _, t, _ in items]
    wall = np.array(arrival) - min(arrival)
    bag_s = (np.array(bag_ns) - min(bag_ns)) / 1e9
    assert (1 - slack) / rate < _slope(bag_s, wall) < 1 / ((1 - slack) * rate)  # wall seconds per bag second
    assert np.all(wall >= bag_s / rate - 0.1)  # never (much) ahead of the schedule (first arrival may be late)


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_rate_and_clock(bag, ros_spawn, tmp_path: Path, rate: float) -> None:
    path, expected = bag
    listener, out = _listen(ros_spawn, tmp_path, count=len(expected), clock=True, linger=0.3)
    play = _play(ros_spawn, path, "--rate", f"{rate:g}", "--clock", "50", "--report", str(tmp_path / "r.json"))
    assert play.wait(60) == 0, play.output()
    heard = _heard(listener, out)
    _check_pass(heard["messages"], expected, rate)
    clock = np.array(heard["clock"], dtype=np.float64)
    assert len(clock) >= 10
    assert np.all(np.diff(clock[:, 1]) >= 0)  # sim time never runs backwards within a pass
    assert 0.8 * rate < _slope(clock[:, 0], clock[:, 1] / 1e9) < 1.25 * rate  # bag seconds per wall second
    assert expected[0][1] - 1e6 <= clock[0, 1] and clock[-1, 1] <= expected[-1][1] + 1e6
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["per_topic"][EVENTS] == sum(m[0] == EVENTS for m in expected)
    assert report["messages"] == sum(report["per_topic"].values()) and report["loops"] == 0
    assert "effective rate" in play.output() and "behind" in play.output()


def test_loop_repeats_the_bag_until_interrupted(bag, ros_spawn, tmp_path: Path) -> None:
    path, expected = bag
    listener, out = _listen(ros_spawn, tmp_path, count=2 * len(expected) + 5, clock=True)
    play = _play(ros_spawn, path, "--rate", "2", "--loop", "--clock", "50")
    heard = _heard(listener, out)
    assert play.stop() == 0
    assert "loops" in play.output()
    got, want = _per_topic(heard["messages"], 1), _per_topic(expected, 0)
    for k in range(2):  # each topic's messages split into passes (topics may interleave at the loop point)
        one_pass = [m for topic, items in want.items() for m in got[topic][k * len(items) : (k + 1) * len(items)]]
        _check_pass(one_pass, expected, 2.0, slack=0.4)  # the rate itself is checked above, tighter
    clock = np.array([c[1] for c in heard["clock"]])
    assert (np.diff(clock) < 0).sum() >= 1  # /clock starts again with the bag


def test_a_truncated_bag_plays_its_complete_messages(bag, ros_spawn, tmp_path: Path) -> None:
    """A cut mcap plays exactly the messages recovery reads (test_bag_recovery.py checks those are exact)."""
    from e2depth_ros.play.source import PlaybackSource

    path, _ = bag
    data = mcap_file(path).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with PlaybackSource(cut, topics=list(TYPES)) as source:
        expected = [(m.topic, m.bag_ns, m.raw) for m in source.messages()]
    assert 0 < len(expected) < 50
    listener, out = _listen(ros_spawn, tmp_path, count=len(expected), linger=0.5)
    play = _play(ros_spawn, cut, "--rate", "5")
    assert play.wait(60) == 0, play.output()
    assert "is truncated" in play.output() and "recovered" in play.output()
    heard = _per_topic(_heard(listener, out)["messages"], 1)
    for topic, items in _per_topic(expected, 0).items():
        assert _same_payloads([raw for _, _, raw in heard[topic]], [raw for _, _, raw in items]), topic
