"""e2depth_ros: dense metric monocular depth from event cameras (E2Depth) in ROS 2.

Data flows one way: decode (``msg_adapters``) -> window -> voxelize -> model ->
publish / score / loss.  The node, replay and training are thin drivers over the
same pipeline objects.
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
