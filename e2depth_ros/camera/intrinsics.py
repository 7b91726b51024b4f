"""Which camera the model was trained in, which camera the events come from, and what follows."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from e2depth_ros.camera.canonical import CanonicalCamera
from e2depth_ros.errors import ConfigError

__all__ = [
    "CAMERA_MODES",
    "OFFICIAL_CAMERA",
    "CameraSetup",
    "ModelCamera",
    "focal_from_camera_matrix",
    "principal_row_from_camera_matrix",
]

log = logging.getLogger(__name__)

CAMERA_MODES = ("auto", "off")
#: below this relative focal-length difference the transform is skipped: resampling a grid by
#: 1-2 % blurs it for a depth-scale change smaller than the network's own error
MIN_SCALE_CHANGE = 0.02


@dataclass(frozen=True)
class ModelCamera:
    """The camera geometry a checkpoint was trained in.

    Attributes:
        canonical_focal_px: focal length in pixels of the training camera (after any
            canonical mapping of the training data).
        sensor: (width, height) of the training images in px, if known (informational).
        source: where the number comes from (checkpoint, official default, override).
    """

    canonical_focal_px: float
    sensor: tuple[int, int] | None = None
    source: str = "checkpoint"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.canonical_focal_px) and self.canonical_focal_px > 0):
            msg = f"canonical_focal_px must be a positive number, got {self.canonical_focal_px}"
            raise ConfigError(msg)

    def to_dict(self) -> dict:
        """The checkpoint's ``camera`` entry."""
        out: dict = {"canonical_focal_px": float(self.canonical_focal_px)}
        if self.sensor is not None:
            out["sensor"] = [int(self.sensor[0]), int(self.sensor[1])]
        return out

    @classmethod
    def from_dict(cls, doc: object, source: str = "checkpoint") -> ModelCamera:
        if not isinstance(doc, dict) or "canonical_focal_px" not in doc:
            msg = f"camera entry must be a mapping with canonical_focal_px, got {doc!r}"
            raise ConfigError(msg)
        sensor = doc.get("sensor")
        try:
            size = None if sensor is None else (int(sensor[0]), int(sensor[1]))
            return cls(float(doc["canonical_focal_px"]), size, source)
        except (TypeError, ValueError, IndexError) as err:
            msg = f"bad camera entry {doc!r}: {err}"
            raise ConfigError(msg) from err


#: The official E2Depth checkpoints (``E2DEPTH_si_grad_loss_mixed``) were pretrained on DENSE
#: (CARLA, 346x260, FOV 83 deg: f = 195.6 px) and fine-tuned on MVSEC outdoor_day2, whose left
#: DAVIS346 has fx ~ 226 px (rectified; 225.7 on outdoor_night, 226.4 on indoor sequences).  The
#: last data they saw, and the one the paper's numbers are on, is MVSEC: so 226 px.  Override with
#: the node's ``canonical_focal_px`` parameter or ``--canonical-focal-px``.
OFFICIAL_CAMERA = ModelCamera(226.0, (346, 260), "official default: MVSEC left DAVIS346 fx ~ 226 px")


def focal_from_camera_matrix(k: Sequence[float]) -> float | None:
    """Focal length in px from a row-major 3x3 ``K`` (sensor_msgs/CameraInfo ``k``): mean of fx, fy.

    None for an all-zero (uncalibrated) matrix; ConfigError for a malformed one.
    """
    values = [float(v) for v in k]
    if len(values) != 9:
        msg = f"camera matrix must have 9 values, got {len(values)}"
        raise ConfigError(msg)
    fx, fy = values[0], values[4]
    if fx == 0 and fy == 0:
        return None
    if not (math.isfinite(fx) and math.isfinite(fy) and fx > 0 and fy > 0):
        msg = f"camera matrix has invalid focal lengths fx={fx}, fy={fy}"
        raise ConfigError(msg)
    if abs(fx - fy) > 0.05 * max(fx, fy):
        log.warning("fx = %.1f and fy = %.1f differ by more than 5 %%: using their mean", fx, fy)
    return 0.5 * (fx + fy)


def principal_row_from_camera_matrix(k: Sequence[float], image_height: int = 0) -> float | None:
    """``cy`` in px (pixel centres at integer rows, as ``K`` has it) from a row-major 3x3 ``K``.

    None for an all-zero (uncalibrated) matrix; ConfigError for a malformed ``K`` or a ``cy`` outside
    the calibrated image (``image_height`` rows; 0 = not checked): the ground scale's horizon hangs on it.
    """
    values = [float(v) for v in k]
    if len(values) != 9:
        msg = f"camera matrix must have 9 values, got {len(values)}"
        raise ConfigError(msg)
    if not any(values):
        return None
    cy = values[5]
    if not (math.isfinite(cy) and cy >= 0 and (image_height <= 0 or cy <= image_height)):
        rows = f" for an image of {image_height} rows" if image_height > 0 else ""
        msg = f"camera matrix has an invalid cy = {cy}{rows}"
        raise ConfigError(msg)
    return cy


@dataclass(frozen=True)
class CameraSetup:
    """Everything that decides the canonical transform; :meth:`for_sensor` builds it.

    ``mode``: ``auto`` applies the transform when both focal lengths are known, ``off``
    never does.  ``input_source`` says where ``input_focal_px`` came from (``parameter``,
    ``camera_info``, ``simulator``, ...).
    """

    mode: str = "auto"
    model: ModelCamera | None = None
    input_focal_px: float | None = None
    input_source: str = "none"
    splat: str = "area"

    def __post_init__(self) -> None:
        if self.mode not in CAMERA_MODES:
            msg = f"canonical_camera must be one of {CAMERA_MODES}, got {self.mode!r}"
            raise ConfigError(msg)
        f = self.input_focal_px
        if f is not None and not (math.isfinite(f) and f > 0):
            msg = f"input focal length must be a positive number of pixels, got {f}"
            raise ConfigError(msg)
        CanonicalCamera(1, 1, 1.0, self.splat)  # validates the splat mode

    @property
    def scale(self) -> float | None:
        """``canonical / input`` focal, or None when the transform does not apply."""
        if self.mode == "off" or self.model is None or self.input_focal_px is None:
            return None
        s = self.model.canonical_focal_px / self.input_focal_px
        return None if abs(s - 1.0) < MIN_SCALE_CHANGE else s

    @classmethod
    def resolve(
        cls,
        *,
        mode: str = "auto",
        model: ModelCamera | None = None,
        canonical_focal_px: float | None = None,
        focal_px: float | None = None,
        focal_source: str = "parameter",
        camera_focal_px: float | None = None,
        camera_source: str = "camera_info",
        splat: str = "area",
    ) -> CameraSetup:
        """The one precedence rule of every driver: an explicit ``focal_px`` (setting), else the
        focal length of a CameraInfo (``camera_focal_px``), else none; ``canonical_focal_px``
        (an override) replaces the model's recorded training camera."""
        if canonical_focal_px:
            model = ModelCamera(float(canonical_focal_px), None, "override")
        if focal_px:
            return cls(mode, model, float(focal_px), focal_source, splat)
        if camera_focal_px:
            return cls(mode, model, float(camera_focal_px), camera_source, splat)
        return cls(mode, model, None, "none", splat)

    def with_input(self, focal_px: float | None, source: str) -> CameraSetup:
        return replace(self, input_focal_px=focal_px, input_source=source if focal_px is not None else "none")

    def for_sensor(self, width: int, height: int) -> CanonicalCamera | None:
        """The transform for this sensor size, or None (the network runs at the sensor's own size)."""
        s = self.scale
        return None if s is None else CanonicalCamera(width, height, s, self.splat)

    def status(self) -> str:
        """One line for logs: what is applied and why."""
        if self.mode == "off":
            return "canonical camera off: the network runs at the sensor's own scale"
        if self.model is None:
            return "the checkpoint records no training camera: depth scale is not corrected for the focal length"
        if self.input_focal_px is None:
            return (
                f"no input focal length (set focal_px or a camera_info source): depth scale is not corrected "
                f"for the focal length (model trained at f = {self.model.canonical_focal_px:g} px)"
            )
        s = self.model.canonical_focal_px / self.input_focal_px
        if self.scale is None:
            return f"input f = {self.input_focal_px:g} px is within {MIN_SCALE_CHANGE:.0%} of the model's: no transform"
        return (
            f"canonical camera: input f = {self.input_focal_px:g} px ({self.input_source}) -> "
            f"f = {self.model.canonical_focal_px:g} px, scale {s:.4f}, {self.splat} splatting"
        )

    def describe(self, width: int = 0, height: int = 0) -> dict:
        """Diagnostics / replay JSON: mode, both focal lengths and their sources, scale, network resolution."""
        cam = self.for_sensor(width, height) if width and height else None
        out = {
            "mode": self.mode,
            "input_focal_px": self.input_focal_px,
            "input_focal_source": self.input_source,
            "canonical_focal_px": self.model.canonical_focal_px if self.model else None,
            "canonical_focal_source": self.model.source if self.model else None,
            "applied": self.scale is not None,
            "scale": self.scale if self.scale is not None else 1.0,
            "splat": self.splat,
        }
        if width and height:
            out["sensor_resolution"] = [width, height]
            out["network_resolution"] = [cam.network_width, cam.network_height] if cam else [width, height]
        return out
