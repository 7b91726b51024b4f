"""The E2Depth recurrent UNet: network, checkpoint I/O, padding and the stateful estimator.

Layers: blocks (:mod:`.layers`) -> architecture (:mod:`.network`, no I/O) ->
weights (:mod:`.checkpoint`) -> inference (:mod:`.estimator`, :mod:`.backends`).
Training uses :class:`E2DepthNet` and :func:`pad_to_multiple` directly.
"""

from e2depth_ros.model.checkpoint import LoadedCheckpoint, load_checkpoint, save_checkpoint
from e2depth_ros.model.config import ModelConfig
from e2depth_ros.model.estimator import DepthEstimator
from e2depth_ros.model.network import E2DepthNet
from e2depth_ros.model.padding import CropParameters, pad_to_multiple

__all__ = [
    "CropParameters",
    "DepthEstimator",
    "E2DepthNet",
    "LoadedCheckpoint",
    "ModelConfig",
    "load_checkpoint",
    "pad_to_multiple",
    "save_checkpoint",
]
