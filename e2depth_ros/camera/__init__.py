"""Camera geometry stage: run the network in the camera it was trained in (canonical camera).

A monocular network reads metric depth from how large things look in pixels, so a
model trained at focal length ``f_c`` sees the world at the wrong scale through a
camera of focal length ``f``.  :class:`CanonicalCamera` maps events into an
``s = f_c / f`` scaled grid before voxelisation and maps the predicted depth back to
the sensor (the canonical-camera transform of Metric3D, ICCV 2023).
:class:`CameraSetup` decides when it applies (``auto`` / ``off``, both focal lengths
known); :class:`ModelCamera` is what a checkpoint records about its training camera.
"""

from e2depth_ros.camera.canonical import SPLAT_MODES, CanonicalCamera, voxel_builder
from e2depth_ros.camera.intrinsics import (
    CAMERA_MODES,
    OFFICIAL_CAMERA,
    CameraSetup,
    ModelCamera,
    focal_from_camera_matrix,
    principal_row_from_camera_matrix,
)
from e2depth_ros.camera.resample import resample_nan_aware

__all__ = [
    "CAMERA_MODES",
    "OFFICIAL_CAMERA",
    "SPLAT_MODES",
    "CameraSetup",
    "CanonicalCamera",
    "ModelCamera",
    "focal_from_camera_matrix",
    "principal_row_from_camera_matrix",
    "resample_nan_aware",
    "voxel_builder",
]
