"""The real-time ROS 2 node: raw event messages in, metric depth images out.

``depth_node`` (:mod:`.depth_node`) and its managed twin ``depth_lifecycle_node``
(:mod:`.depth_lifecycle_node`) share one implementation (:mod:`.depth_core`), which drives the
shared :class:`~e2depth_ros.pipeline.DepthPipeline`:
the subscription callback decodes and windows, an :class:`~.inference_worker.InferenceWorker`
thread runs the network behind a bounded backlog.  Parameters live in one table
(:mod:`.parameters`), QoS in another (:mod:`.qos`); conversion to ``sensor_msgs``
in :mod:`.image_conversion`, :mod:`.camera_info` and :mod:`.point_cloud`; the model and its
identity in :mod:`.model_loading`; health in :mod:`.stats`.
Submodules import rclpy: import them, not this package, where ROS is optional.
"""

__all__ = [
    "camera_info",
    "depth_core",
    "depth_lifecycle_node",
    "depth_node",
    "image_conversion",
    "inference_worker",
    "model_loading",
    "parameters",
    "point_cloud",
    "qos",
    "stats",
]
