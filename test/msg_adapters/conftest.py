"""Shared fixtures for the decoder tests: random event batches and a rosbags typestore with our .msg files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from e2depth_ros.types import EventBatch
from msg_adapters import backend
from msg_adapters.event_packet import write_packet

INTERFACES = Path(__file__).resolve().parents[2] / "msg_adapters" / "interfaces"


def random_batch(
    n: int,
    seed: int = 0,
    *,
    width: int = 346,
    height: int = 260,
    t0: int = 1_500_000_000_123_000_000,
    us_resolution: bool = True,
    frame_id: str = "davis_left",
) -> EventBatch:
    """n time-sorted events; times on whole µs when ``us_resolution`` (what µs formats can carry)."""
    rng = np.random.default_rng(seed)
    t = t0 + np.sort(rng.integers(0, 50_000_000, n))
    if us_resolution:
        t = t // 1000 * 1000
    return EventBatch(
        rng.integers(0, width, n).astype(np.uint16),
        rng.integers(0, height, n).astype(np.uint16),
        t.astype(np.int64),
        (rng.integers(0, 2, n) * 2 - 1).astype(np.int8),
        width,
        height,
        frame_id,
    )


def assert_same_events(a: EventBatch, b: EventBatch) -> None:
    for name in ("x", "y", "t", "p"):
        got, want = getattr(a, name), getattr(b, name)
        assert got.dtype == want.dtype, name
        np.testing.assert_array_equal(got, want, err_msg=name)
    assert (a.width, a.height) == (b.width, b.height)


def _select_path(path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    if path == "compiled":
        if backend.kernels() is None:
            pytest.skip("numba is not installed: only the numpy decoders exist")
        monkeypatch.delenv(backend.NO_NUMBA_ENV, raising=False)
    else:
        monkeypatch.setenv(backend.NO_NUMBA_ENV, "1")


@pytest.fixture(params=["compiled", "numpy"])
def decoder_path(request, monkeypatch) -> str:
    """Run a test on the compiled scans and on the numpy fallback (``E2DEPTH_NO_NUMBA``, read per decoder)."""
    _select_path(request.param, monkeypatch)
    return request.param


@pytest.fixture
def select_path(monkeypatch):
    """``select_path("compiled" | "numpy")``: the decoder path for the decoders built after the call."""
    return lambda path: _select_path(path, monkeypatch)


@pytest.fixture(scope="session")
def batch_of():
    """``random_batch`` as a fixture (test files cannot import conftest under importlib mode)."""
    return random_batch


@pytest.fixture(scope="session")
def same_events():
    return assert_same_events


def packet_bytes(
    encoding: str, payload: bytes, *, time_base: int = 0, width: int = 346, height: int = 260, big_endian: bool = False
) -> bytes:
    """An EventPacket around a hand-made payload."""
    return write_packet(payload, encoding, width, height, "cam", 0, 0, time_base, big_endian)


@pytest.fixture(scope="session")
def packet_of():
    return packet_bytes


@pytest.fixture(scope="session")
def typestore():
    """rosbags typestore with dvs_msgs and event_camera_msgs registered from the repo's .msg files."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for pkg in ("dvs_msgs", "event_camera_msgs"):
        for path in sorted((INTERFACES / pkg / "msg").glob("*.msg")):
            types.update(get_types_from_msg(path.read_text(), f"{pkg}/msg/{path.stem}"))
    store.register(types)
    return store


@pytest.fixture(scope="session")
def rclpy_types():
    """(serialize_message, deserialize_message, EventArray, EventPacket) or a skip when not built."""
    try:
        from dvs_msgs.msg import EventArray
        from event_camera_msgs.msg import EventPacket
        from rclpy.serialization import deserialize_message, serialize_message
    except ImportError as err:
        pytest.skip(f"dvs_msgs/event_camera_msgs Python packages not built into the venv: {err}")
    return serialize_message, deserialize_message, EventArray, EventPacket
