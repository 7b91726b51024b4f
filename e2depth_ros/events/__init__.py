"""Event-time windowing and voxelization: decoded batches -> windows -> B x H x W grids.

Time stays int64 ns of sensor time through windowing; it is normalised to
``[0, B-1]`` only inside the voxel grid.  See ``docs/ingestion.md``.
"""

from e2depth_ros.events.voxel_grid import VoxelGridBuilder, events_to_voxel_grid, normalize_voxel_grid
from e2depth_ros.events.windowing import FixedDurationWindower, FrameSyncWindower

__all__ = [
    "FixedDurationWindower",
    "FrameSyncWindower",
    "VoxelGridBuilder",
    "events_to_voxel_grid",
    "normalize_voxel_grid",
]
