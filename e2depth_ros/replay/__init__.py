"""Replay: run a recorded bag through the very same :class:`~e2depth_ros.pipeline.DepthPipeline`
as the node and score it against ground-truth depth (``e2depth replay``).
"""

from e2depth_ros.replay.matching import Match, TimestampMatcher
from e2depth_ros.replay.runner import ReplayConfig, ReplayResult, replay_bag

__all__ = ["Match", "ReplayConfig", "ReplayResult", "TimestampMatcher", "replay_bag"]
