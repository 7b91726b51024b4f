"""The node bench's helpers (timings themselves are never asserted, they live in ``e2depth bench``)."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from e2depth_ros.bench import node as bench_node
from e2depth_ros.model.precision import PRECISION_CHOICES
from e2depth_ros.node.image_conversion import depth_image, header


@pytest.mark.parametrize("stamp_ns", [0, 1_234_567_890_123, 2**31 * 1_000_000_000 - 1])
def test_depth_stamp_is_read_from_the_raw_image_like_deserializing(stamp_ns):
    depth = np.full((3, 5), 2.5, np.float32)
    raw = serialize_message(depth_image(depth, header(stamp_ns, "davis_left")))
    assert bench_node.depth_stamp_ns(raw) == stamp_ns


def test_official_precision_env_override_wins(monkeypatch):
    monkeypatch.setenv("E2DEPTH_BENCH_PRECISION", "bf16")
    assert bench_node.official_precision("cpu") == "bf16"
    monkeypatch.setenv("E2DEPTH_BENCH_PRECISION", "auto")
    assert bench_node.official_precision("cuda") == "fp32"


def test_official_precision_default_is_a_fast_path(monkeypatch):
    monkeypatch.delenv("E2DEPTH_BENCH_PRECISION", raising=False)
    assert bench_node.official_precision("cpu") in ("int8-compile", "bf16-compile", "fp32")
    assert bench_node.official_precision("cuda") == "fp32"


@pytest.mark.parametrize(("native_bf16", "expected"), [(False, "fp32"), (True, "int8-compile")])
def test_official_precision_never_picks_an_emulated_bf16_path(monkeypatch, native_bf16, expected):
    from e2depth_ros.model import fast, precision

    monkeypatch.delenv("E2DEPTH_BENCH_PRECISION", raising=False)
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: native_bf16)
    monkeypatch.setattr(fast, "int8_available", lambda: True)
    assert bench_node.official_precision("cpu") == expected


def test_setups_compare_the_reference_with_the_shipped_settings(monkeypatch):
    monkeypatch.delenv("E2DEPTH_BENCH_PRECISION", raising=False)
    setups = bench_node.setups("cpu")
    assert [s.label for s in setups] == ["shipped", "shipped", "official"]
    davis = {"focal_px": bench_node.DAVIS346_FOCAL_PX}  # the shipped model runs in its canonical camera
    assert setups[0].params == {"precision": "fp32", **davis} and not setups[0].official_size
    assert setups[1].params == {"precision": "auto", "num_threads": "0", **davis}
    assert setups[2].official_size and setups[2].params["precision"] in PRECISION_CHOICES


def test_latency_is_taken_from_the_message_that_closed_the_window():
    sent = [(10, 1_000_000), (20, 2_000_000), (30, 3_000_000)]  # (last event ns, publish wall ns)
    arrivals = [(15, 5_000_000), (30, 9_000_000), (31, 9_500_000)]  # (window end ns, arrival wall ns)
    np.testing.assert_allclose(bench_node._latencies_ms(arrivals, sent), [3.0, 6.0])
