"""CameraInfo for the depth image: from a calibration file or copied from a topic.

The depth image has the events' geometry, so ``~/camera_info`` describes it with
the *identical* header (depth_image_proc and message_filters pair by exact stamp).
"""

from __future__ import annotations

from pathlib import Path

import yaml
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from e2depth_ros.errors import ConfigError

__all__ = ["camera_info_for", "load_camera_info"]

_MATRICES = {"camera_matrix": ("k", 9), "rectification_matrix": ("r", 9), "projection_matrix": ("p", 12)}


def load_camera_info(path: str | Path) -> CameraInfo:
    """Read a ``camera_calibration`` YAML (image_width, image_height, camera_matrix, ...).

    Raises ConfigError naming the file and the missing or malformed key.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        msg = f"camera_info_file {str(path)!r} cannot be read: {err}"
        raise ConfigError(msg) from err
    if not isinstance(doc, dict):
        msg = f"camera_info_file {str(path)!r} is not a camera_calibration YAML mapping"
        raise ConfigError(msg)
    info = CameraInfo()
    try:
        info.width = int(doc["image_width"])
        info.height = int(doc["image_height"])
        for key, (field, size) in _MATRICES.items():
            if key not in doc and key != "camera_matrix":
                continue
            data = [float(v) for v in doc[key]["data"]]
            if len(data) != size:
                msg = f"camera_info_file {str(path)!r}: {key} has {len(data)} values, expected {size}"
                raise ConfigError(msg)
            setattr(info, field, data)
        info.distortion_model = str(doc.get("distortion_model", "plumb_bob"))
        info.d = [float(v) for v in (doc.get("distortion_coefficients") or {}).get("data", [])]
    except (KeyError, TypeError, ValueError) as err:
        if isinstance(err, ConfigError):
            raise
        msg = f"camera_info_file {str(path)!r}: missing or malformed entry {err}"
        raise ConfigError(msg) from err
    return info


def camera_info_for(template: CameraInfo, hdr: Header) -> CameraInfo:
    """A copy of ``template`` carrying the depth image's exact header."""
    info = CameraInfo()
    for field in ("height", "width", "distortion_model", "d", "k", "r", "p", "binning_x", "binning_y", "roi"):
        setattr(info, field, getattr(template, field))
    info.header = hdr
    return info
