"""``e2depth bench``: throughput and accuracy measured against a baseline in the same run.

Each section module (``ingest``, ``model``, ``node``) exposes
``run(quick: bool) -> list[Result]``; the CLI runs them in order.  Timings are
never asserted in tests: this machine is noisy, so every number is reported as a
ratio against a baseline measured on the same data in the same process.
"""

from e2depth_ros.bench.result import Result, best_of

__all__ = ["Result", "best_of"]
