"""Pictures of depth results: one strip per frame, events | prediction | ground truth | error.

``strip``: the strip itself (matplotlib colour maps, Pillow text), one colour bar in metres
shared by every depth panel; ``writers``: PNG frames and mp4 video (PyAV).  Shared by
``e2depth replay --video/--frames``, ``e2depth predict --png`` and ``e2depth demo``.
matplotlib, Pillow and PyAV are optional (``pip install 'e2depth_ros[video]'``): without
them these commands stop with one line that says what to install.
"""

from e2depth_ros.visualization.strip import DepthColours, StripRenderer, events_image, require, voxel_events_image
from e2depth_ros.visualization.writers import FrameSink, Mp4Writer, PngFrames, open_sinks

__all__ = [
    "DepthColours",
    "FrameSink",
    "Mp4Writer",
    "PngFrames",
    "StripRenderer",
    "events_image",
    "open_sinks",
    "require",
    "voxel_events_image",
]
