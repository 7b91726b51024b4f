"""A single inference thread fed through a bounded backlog.

The ROS callback must never block on the network: it only hands windows to
:meth:`InferenceWorker.submit`, which returns at once.  When inference falls
behind, the backlog stays at most ``max_backlog`` items so memory is flat and
latency bounded; the declared policy decides which item goes:

- ``drop_oldest`` (default): the stalest window is discarded, output stays as
  fresh as possible (latency bounded by ``max_backlog`` windows of compute);
- ``drop_newest``: the incoming window is discarded, older ones keep their order.

Every discarded item is passed to ``on_drop`` (so the caller can count it and keep
a pending state reset) and counted in :attr:`WorkerCounters.dropped`.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from e2depth_ros.errors import ConfigError

__all__ = ["BACKLOG_POLICIES", "InferenceWorker", "WorkerCounters"]

T = TypeVar("T")

BACKLOG_POLICIES = ("drop_oldest", "drop_newest")

log = logging.getLogger(__name__)


@dataclass(slots=True)
class WorkerCounters:
    """Totals since start; ``submitted == processed + failed + dropped + backlog``."""

    submitted: int = 0
    processed: int = 0
    failed: int = 0
    dropped: int = 0
    backlog: int = 0
    max_backlog_seen: int = 0


class InferenceWorker(Generic[T]):
    """Runs ``process(item)`` on one daemon thread, in submission order.

    Exceptions raised by ``process`` are logged (with traceback) through ``on_error``
    or this module's logger, counted in ``failed``, and the thread goes on.
    """

    def __init__(
        self,
        process: Callable[[T], None],
        *,
        max_backlog: int,
        policy: str = "drop_oldest",
        on_drop: Callable[[T], None] | None = None,
        on_error: Callable[[T, BaseException], None] | None = None,
        name: str = "e2depth-inference",
    ) -> None:
        if max_backlog < 1:
            msg = f"max_backlog_windows must be >= 1, got {max_backlog!r}"
            raise ConfigError(msg)
        if policy not in BACKLOG_POLICIES:
            msg = f"backlog_policy must be one of {BACKLOG_POLICIES}, got {policy!r}"
            raise ConfigError(msg)
        self._process = process
        self._max_backlog = max_backlog
        self._policy = policy
        self._on_drop = on_drop
        self._on_error = on_error
        self._queue: deque[T] = deque()
        self._cond = threading.Condition()
        self._busy = False
        self._stopping = False
        self._counters = WorkerCounters()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    @property
    def max_backlog(self) -> int:
        return self._max_backlog

    def start(self) -> None:
        self._thread.start()

    def submit(self, item: T) -> int:
        """Enqueue ``item`` without blocking; returns how many items the policy dropped (0 or 1)."""
        dropped: T | None = None
        with self._cond:
            if self._stopping:
                return 0
            self._counters.submitted += 1
            if len(self._queue) >= self._max_backlog:
                if self._policy == "drop_oldest":
                    dropped = self._queue.popleft()
                    self._queue.append(item)
                else:
                    dropped = item
                self._counters.dropped += 1
            else:
                self._queue.append(item)
            self._counters.backlog = len(self._queue)
            self._counters.max_backlog_seen = max(self._counters.max_backlog_seen, len(self._queue))
            self._cond.notify()
        if dropped is not None and self._on_drop is not None:
            self._on_drop(dropped)
        return 0 if dropped is None else 1

    def counters(self) -> WorkerCounters:
        """A consistent snapshot of the counters."""
        with self._cond:
            c = self._counters
            return WorkerCounters(c.submitted, c.processed, c.failed, c.dropped, len(self._queue), c.max_backlog_seen)

    def wait_idle(self, timeout: float) -> bool:
        """Block until the backlog is empty and nothing is running; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._queue and not self._busy, timeout)

    def stop(self, timeout: float = 5.0) -> None:
        """Discard the backlog, finish the running item and join the thread."""
        with self._cond:
            self._stopping = True
            self._queue.clear()
            self._counters.backlog = 0
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._queue or self._stopping)
                if self._stopping:
                    self._busy = False
                    self._cond.notify_all()
                    return
                item = self._queue.popleft()
                self._counters.backlog = len(self._queue)
                self._busy = True
            ok = True
            try:
                self._process(item)
            except Exception as err:  # one bad item must not kill a node that runs for hours
                ok = False
                if self._on_error is not None:
                    self._on_error(item, err)
                else:
                    log.exception("inference failed")
            with self._cond:
                if ok:
                    self._counters.processed += 1
                else:
                    self._counters.failed += 1
                self._busy = False
                self._cond.notify_all()
