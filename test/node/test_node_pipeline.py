"""DepthPipeline on real components: decode -> window -> voxelize -> tiny random network."""

from __future__ import annotations

import numpy as np
import pytest

from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.errors import ConfigError, DecodeError
from e2depth_ros.events.voxel_grid import VoxelGridBuilder
from e2depth_ros.model import DepthEstimator, load_checkpoint
from e2depth_ros.pipeline import DepthPipeline
from msg_adapters import DVS_EVENT_ARRAY, EVENT_PACKET, encode_event_array, encode_event_packet

T0 = 1_000_000_000
MS = 1_000_000


@pytest.fixture
def make_pipeline(tiny_checkpoint):
    model = load_checkpoint(tiny_checkpoint).model

    def make(**kwargs) -> DepthPipeline:
        kwargs.setdefault("events_type", DVS_EVENT_ARRAY)
        return DepthPipeline(DepthEstimator(model), **kwargs)

    return make


def _messages(scene, t0: int, duration_ms: int, **kwargs) -> list[bytes]:
    batch = scene.moving_bar(t0, duration_ms * MS, **kwargs)
    return [encode_event_array(b) for b in scene.split(batch, t0, 10 * MS)]


def _run(pipeline: DepthPipeline, messages: list[bytes]) -> list:
    return [pipeline.infer(w) for raw in messages for w in pipeline.ingest(raw)]


def test_one_metric_frame_per_50ms_stamped_at_window_end(make_pipeline, scene):
    pipeline = make_pipeline()
    batch = scene.moving_bar(T0, 500 * MS)
    frames = _run(pipeline, [encode_event_array(b) for b in scene.split(batch, T0, 10 * MS)])
    # the last window [T0+450, T0+500) is not closed until an event at or after T0+500 ms arrives
    assert [f.stamp_ns for f in frames] == [T0 + 50 * MS * (k + 1) for k in range(9)]
    enc = DepthEncoding()  # the checkpoint's (default) encoding
    for f in frames:
        assert f.depth_m.shape == (scene.height, scene.width) and f.depth_m.dtype == np.float32
        assert f.frame_id == "davis_left"
        assert np.all((f.depth_m >= enc.min_depth * (1 - 1e-6)) & (f.depth_m <= enc.max_depth * (1 + 1e-6)))
        np.testing.assert_allclose(f.depth_m, enc.to_metric(f.log_depth), rtol=1e-6)
        assert f.extras["reset"] is None and f.extras["num_events"] > 0
    c = pipeline.counters()
    assert (c.messages, c.windows, c.windows_inferred, c.state_resets, c.decode_errors) == (50, 9, 9, 0, 0)
    assert c.events == len(batch)
    expected = [int(np.count_nonzero((batch.t >= f.stamp_ns - 50 * MS) & (batch.t < f.stamp_ns))) for f in frames]
    assert [f.extras["num_events"] for f in frames] == expected


def test_split_into_ingest_and_infer_equals_a_fresh_run(make_pipeline, scene):
    """Two pipelines on the same messages give identical frames (state carried the same way)."""
    msgs = _messages(scene, T0, 300)
    a = _run(make_pipeline(), msgs)
    b_pipe = make_pipeline()
    windows = [w for raw in msgs for w in b_pipe.ingest(raw)]
    b = [b_pipe.infer(w) for w in windows]
    for fa, fb in zip(a, b, strict=True):
        np.testing.assert_array_equal(fa.depth_m, fb.depth_m)


def test_malformed_message_is_counted_and_the_stream_goes_on(make_pipeline, scene):
    pipeline = make_pipeline()
    msgs = _messages(scene, T0, 200)
    frames = _run(pipeline, msgs[:10])
    with pytest.raises(DecodeError):
        pipeline.ingest(msgs[10][: len(msgs[10]) // 2])
    frames += _run(pipeline, msgs[10:])
    c = pipeline.counters()
    assert c.decode_errors == 1 and c.messages == 21 and c.last_decode_error
    assert [f.stamp_ns for f in frames] == [T0 + 50 * MS * (k + 1) for k in range(3)]


@pytest.mark.parametrize(("jump_ms", "reason"), [(-800, "time_backwards"), (10_000, "time_gap")])
def test_time_jump_resets_the_state_like_a_fresh_start(make_pipeline, scene, jump_ms, reason):
    pipeline = make_pipeline(max_gap_ns=2_000 * MS)
    before = _messages(scene, T0 + 1_000 * MS, 300)
    after = _messages(scene, T0 + 1_300 * MS + jump_ms * MS, 300, seed=1)
    _run(pipeline, before)
    frames = _run(pipeline, after)
    # the first post-jump window is the last pre-jump one being closed; the next is marked
    assert frames[0].extras["reset"] is None and frames[1].extras["reset"] == reason
    c = pipeline.counters()
    assert c.state_resets == 1 and c.resets_by_reason == {reason: 1}
    fresh_pipeline = make_pipeline(max_gap_ns=2_000 * MS)
    fresh_windows = [w for raw in after for w in fresh_pipeline.ingest(raw)]
    fresh = [fresh_pipeline.infer(w) for w in fresh_windows]
    np.testing.assert_allclose(frames[1].depth_m, fresh[0].depth_m, rtol=1e-5)
    assert frames[1].stamp_ns == fresh[0].stamp_ns
    # the reset matters: stepping the same window on the carried-over state gives another output
    carried = make_pipeline(max_gap_ns=2_000 * MS)
    _run(carried, before)
    grid, _ = VoxelGridBuilder(5, scene.width, scene.height).build(fresh_windows[0])
    _, depth_carried = carried._estimator.step(grid)
    assert not np.allclose(depth_carried, fresh[0].depth_m, rtol=1e-5)


def test_sensor_size_change_resets_and_changes_the_output_size(make_pipeline, scene):
    pipeline = make_pipeline()
    frames = _run(pipeline, _messages(scene, T0, 200))
    frames += _run(pipeline, _messages(scene, T0 + 200 * MS, 200, width=40, height=32))
    sizes = [f.depth_m.shape for f in frames]
    assert (48, 64) in sizes and sizes[-1] == (32, 40)
    first_new = sizes.index((32, 40))
    assert frames[first_new].extras["reset"] == "sensor_size"
    assert pipeline.counters().resets_by_reason == {"sensor_size": 1}


def test_request_reset_drops_the_partial_window_and_resets_next(make_pipeline, scene):
    pipeline = make_pipeline()
    msgs = _messages(scene, T0, 400)
    frames = _run(pipeline, msgs[:12])  # 120 ms: 2 windows closed, [100, 150) pending
    pipeline.request_reset("test")
    frames += _run(pipeline, msgs[20:])  # stream resumes at 200 ms, aligned to its first event
    assert frames[2].extras["reset"] == "requested"
    assert frames[2].stamp_ns == T0 + 250 * MS
    assert pipeline.counters().resets_by_reason == {"requested": 1}


def test_dropping_the_marked_window_moves_the_reset_to_the_next(make_pipeline, scene):
    pipeline = make_pipeline(max_gap_ns=2_000 * MS)
    _run(pipeline, _messages(scene, T0 + 1_000 * MS, 200))
    windows = [w for raw in _messages(scene, T0, 300) for w in pipeline.ingest(raw)]
    marked = [w for w in windows if w.discontinuity]
    assert len(marked) == 1
    i = windows.index(marked[0])
    for w in windows[: i + 1]:
        pipeline.drop(w)
    frame = pipeline.infer(windows[i + 1])
    assert frame.extras["reset"] == "time_backwards"
    c = pipeline.counters()
    assert c.windows_dropped == i + 1 and c.state_resets == 1


def test_configured_geometry_drops_outside_events_and_masks(make_pipeline, scene):
    pipeline = make_pipeline(width=32, height=24, event_mask=True)
    frames = _run(pipeline, _messages(scene, T0, 150))
    assert all(f.depth_m.shape == (24, 32) for f in frames)
    c = pipeline.counters()
    assert c.dropped_events > 0
    mask = frames[0].extras["event_mask"]
    assert mask.shape == (24, 32) and mask.any() and not mask.all()


def test_event_packets_of_two_encodings_decode_to_the_same_frames(make_pipeline, scene):
    batch = scene.moving_bar(T0, 200 * MS)
    parts = scene.split(batch, T0, 10 * MS)
    out = {}
    for enc in ("libcaer_cmp", "evt3"):
        pipeline = make_pipeline(events_type=EVENT_PACKET)
        msgs = [encode_event_packet(b, enc, seq=k) for k, b in enumerate(parts)]
        out[enc] = _run(pipeline, msgs)
    assert [f.stamp_ns for f in out["evt3"]] == [f.stamp_ns for f in out["libcaer_cmp"]]
    for a, b in zip(out["evt3"], out["libcaer_cmp"], strict=True):
        np.testing.assert_allclose(a.depth_m, b.depth_m, rtol=1e-5)


def test_bad_construction_raises_config_error(make_pipeline):
    with pytest.raises(ConfigError, match="num_bins = 3 does not match the checkpoint's 5"):
        make_pipeline(num_bins=3)
    with pytest.raises(ConfigError, match="width = 10 and height = 0"):
        make_pipeline(width=10)
    with pytest.raises(ConfigError, match="ingest_batch"):
        make_pipeline(events_type=None).ingest(b"\x00\x01\x00\x00")


def test_reset_of_a_dropped_newest_window_skips_the_older_queued_ones(make_pipeline, scene):
    """drop_newest: a marked window is dropped while older windows still wait; only later windows reset."""
    pipeline = make_pipeline(max_gap_ns=2_000 * MS)
    older = [w for raw in _messages(scene, T0 + 1_000 * MS, 200) for w in pipeline.ingest(raw)]
    newer = [w for raw in _messages(scene, T0, 200) for w in pipeline.ingest(raw)]
    assert [w.discontinuity for w in newer] == [False, True, False, False]
    pipeline.drop(newer[1])
    resets = [pipeline.infer(w).extras["reset"] for w in [*older, newer[0], newer[2], newer[3]]]
    assert resets == [None, None, None, None, "time_backwards", None]
