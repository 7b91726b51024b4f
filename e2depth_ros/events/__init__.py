"""Event-time windowing and voxelization: decoded batches -> windows -> B x H x W grids.

Time stays int64 ns of sensor time through windowing; it is normalised to
``[0, B-1]`` only inside the voxel grid.
"""

from e2depth_ros.events.voxel_grid import VoxelGridBuilder, events_to_voxel_grid, normalize_voxel_grid

__all__ = ["VoxelGridBuilder", "events_to_voxel_grid", "normalize_voxel_grid"]
