"""The ingest bench: real decoding (driver-like streams decode back to the stream on both paths), its timing turns
and samplers, and consistent lines."""

from __future__ import annotations

import time

import pytest

from e2depth_ros.bench import ingest
from e2depth_ros.types import EventBatch


@pytest.mark.parametrize("kind", sorted(ingest.TYPES))
def test_driver_stream_decodes_to_its_events(kind, decoder_path, same_events):
    messages, stream = ingest.driver_stream(kind, n_messages=6, seed=3)
    sizes = [len(b) for b in ingest.decode_all(ingest._decoder(kind, decoder_path == "compiled"), messages)]
    assert len(messages) == 6 and all(ingest.DRIVER_SIZES[0] <= n <= ingest.DRIVER_SIZES[1] for n in sizes)
    decoder = ingest._decoder(kind, decoder_path == "compiled")
    for _ in range(2):  # a second pass after reset() decodes the same events (evt3 state restarts)
        same_events(EventBatch.concat(ingest.decode_all(decoder, messages)), stream)


def test_take_turns_rotates_the_order_and_stops_on_the_budget():
    """Every round runs each step once, starting one further along; rounds go on until the budget is used."""
    order = []
    cost = {"a": 0.125, "b": 0.25, "c": 0.125}
    steps = {name: (lambda name=name: order.append(name) or cost[name]) for name in cost}
    ingest.take_turns(steps, budget_s=3.0, min_rounds=2)
    rounds = [order[i : i + 3] for i in range(0, len(order), 3)]
    assert len(rounds) == 6  # 0.5 s a round
    names = list(cost)
    assert rounds == [names[r % 3 :] + names[: r % 3] for r in range(6)]
    order.clear()
    ingest.take_turns(steps, budget_s=0.0, min_rounds=4)
    assert len(order) == 12


def test_call_sampler_keeps_per_call_samples_and_leaves_slow_paths_at_their_warm_up(monkeypatch):
    monkeypatch.setattr(ingest, "SLOW_CALL_S", 0.05)
    calls = {"fast": 0, "slow": 0}

    def fast():
        calls["fast"] += 1

    def slow():
        calls["slow"] += 1
        time.sleep(0.06)

    sampler = ingest.CallSampler({"fast": fast, "slow": slow})
    for _ in range(2):  # turns add to the same samples
        sampler.run(0.001)
    timings = sampler.timings()
    assert calls["slow"] == 2 and timings["slow"].samples == 2
    assert timings["fast"].samples >= 2 * ingest.MIN_ROUNDS
    assert calls["fast"] == 3 + sampler.calls["fast"] * timings["fast"].samples
    assert timings["fast"].best <= timings["fast"].median


def test_pass_sampler_decodes_every_pass_in_order_from_a_reset():
    log = {"x": [], "y": []}
    paths = {name: (log[name].append, lambda name=name: log[name].append("reset")) for name in log}
    sampler = ingest.PassSampler(paths, [b"1", b"2", b"3"])
    sampler.run(0.0)
    sampler.run(0.0)
    passes = 2 * ingest.PASS_MIN_ROUNDS
    assert log["x"] == log["y"] == ["reset", b"1", b"2", b"3"] * passes
    assert all(t.samples == passes for t in sampler.timings().values())


def test_sweep_lines_are_consistent(monkeypatch):
    """A tiny sweep: one line per message type, its rate, per-message cost and ratios from the same minima."""
    monkeypatch.setattr(ingest, "QUICK_SWEEP", (10,))
    monkeypatch.setattr(ingest, "MIN_ROUNDS", 1)
    results = ingest._sweep(quick=True, budget_s=0.001, turns=1)
    assert [r.name for r in results] == [f"decode {kind} 10" for kind in ingest.TYPES]
    for r in results:
        e = r.extra
        assert r.value * e["us_per_msg"] == pytest.approx(10)
        assert r.baseline * e["numpy_us_per_msg"] == pytest.approx(10)
        assert r.ratio == pytest.approx(r.value / r.baseline)
        assert e["x_rclpy"] == pytest.approx(e["rclpy_us_per_msg"] / e["us_per_msg"])
        assert e["us_per_msg"] <= e["us_per_msg_median"] and e["target"] == "<= 5 us per message"


def test_standstill_activity_lines_time_the_count_against_the_voxel_grid_of_the_same_window():
    results = ingest._standstill_activity(quick=True, repeat=1)
    assert [r.name for r in results] == ["standstill activity 10k", "standstill activity 100k"]
    for r in results:
        assert r.unit == "ms" and r.value > 0 and r.baseline > 0 and r.baseline_name == "voxel grid"
        assert r.ratio == pytest.approx(r.value / r.baseline)


def test_ground_scale_lines_time_the_stage_with_and_without_the_column_rule():
    results = ingest._ground_stage(repeat=1)
    assert [r.name for r in results] == ["ground scale 346x260", "ground scale 346x260 without the column rule"]
    for r in results:
        assert r.unit == "ms" and r.value > 0 and r.baseline > 0 and r.baseline_name == "voxel grid 100k"
        assert r.ratio == pytest.approx(r.value / r.baseline)
