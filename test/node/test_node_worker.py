"""InferenceWorker: ordering, bounded backlog with both policies, error isolation, accounting."""

from __future__ import annotations

import threading

import pytest

from e2depth_ros.errors import ConfigError
from e2depth_ros.node.inference_worker import InferenceWorker


def _blocked_worker(policy: str, max_backlog: int):
    gate = threading.Event()
    started = threading.Event()
    done: list[int] = []
    dropped: list[int] = []

    def process(item: int) -> None:
        started.set()
        gate.wait(5)
        done.append(item)

    worker = InferenceWorker(process, max_backlog=max_backlog, policy=policy, on_drop=dropped.append)
    worker.start()
    return worker, gate, started, done, dropped


@pytest.mark.parametrize(
    ("policy", "expect_done", "expect_dropped"),
    [("drop_oldest", [0, 8, 9], [1, 2, 3, 4, 5, 6, 7]), ("drop_newest", [0, 1, 2], [3, 4, 5, 6, 7, 8, 9])],
)
def test_full_backlog_applies_policy_and_stays_bounded(policy, expect_done, expect_dropped):
    worker, gate, started, done, dropped = _blocked_worker(policy, max_backlog=2)
    worker.submit(0)
    assert started.wait(5)  # item 0 is running, the rest queue up behind it
    results = [worker.submit(i) for i in range(1, 10)]
    c = worker.counters()
    assert c.backlog == 2 and c.max_backlog_seen == 2
    assert sum(results) == 7 == c.dropped
    gate.set()
    assert worker.wait_idle(5)
    worker.stop()
    assert done == expect_done
    assert dropped == expect_dropped
    c = worker.counters()
    assert c.submitted == c.processed + c.dropped + c.failed + c.backlog == 10


def test_failures_are_counted_and_do_not_stop_the_thread():
    errors: list[tuple[int, str]] = []
    done: list[int] = []

    def process(item: int) -> None:
        if item % 2:
            raise RuntimeError(f"bad {item}")
        done.append(item)

    worker = InferenceWorker(process, max_backlog=100, on_error=lambda item, err: errors.append((item, str(err))))
    worker.start()
    for i in range(6):
        worker.submit(i)
    assert worker.wait_idle(5)
    worker.stop()
    assert done == [0, 2, 4]
    assert errors == [(1, "bad 1"), (3, "bad 3"), (5, "bad 5")]
    c = worker.counters()
    assert (c.processed, c.failed, c.dropped) == (3, 3, 0)


def test_stop_discards_backlog_and_rejects_new_items():
    worker, gate, started, done, _ = _blocked_worker("drop_oldest", max_backlog=10)
    worker.submit(0)
    assert started.wait(5)
    worker.submit(1)
    gate.set()
    worker.stop()
    assert worker.submit(2) == 0
    assert 2 not in done


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"max_backlog": 0}, "max_backlog_windows must be >= 1, got 0"), ({"max_backlog": 1, "policy": "lifo"}, "'lifo'")],
)
def test_bad_settings_raise_config_error(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        InferenceWorker(lambda item: None, **kwargs)
