"""The camera's mounting over the ground (height, pitch) from a robot's static transforms.

The ground scale (:mod:`e2depth_ros.ground_scale`) needs the optical centre's height above a
flat ground and the optical axis' pitch.  A robot with a URDF already publishes both as
transforms on ``/tf_static``, from a frame on the ground (REP 105's ``base_footprint``: on the
ground plane, z up) through ``base_link`` to the camera's optical frame (REP 103: z forward,
x right, y down; the frame a camera driver stamps its messages with).  This module keeps those
transforms as tf2 does (one parent per child, a newer transform replaces the older one), looks
up the camera's pose in the ground frame, and reads the mounting off it.  :class:`TfMounting`
follows the messages and the camera's frame and gives the ground scale's settings, or says why it
has none.  No rclpy here: the node feeds it from its subscription
(:mod:`e2depth_ros.node.tf_mounting`), replay from a bag's ``/tf_static``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.ground_scale import MAX_PITCH_DEG, GroundScaleConfig

__all__ = [
    "MAX_ROLL_DEG",
    "REFUSED",
    "RESOLVED",
    "TF_STATIC_TOPIC",
    "WAITING",
    "Mounting",
    "MountingError",
    "NotConnectedError",
    "TfMounting",
    "TransformTree",
    "mounting_from_pose",
    "rotation_matrix",
]

TF_STATIC_TOPIC = "/tf_static"
#: :attr:`TfMounting.state`: the frames do not connect yet / the mounting is in use / it is refused (off)
WAITING, RESOLVED, REFUSED = "waiting", "resolved", "refused"
#: the ground plane's rows must stay level: 5 deg tilts the horizon by 15 px across a 346-px image
MAX_ROLL_DEG = 5.0
#: deeper than any robot's tree: a longer walk means a cycle in the transforms
_MAX_DEPTH = 64
_OPTICAL_HINT = "is it an optical frame (z forward, x right, y down; REP 103)?"


class MountingError(ConfigError):
    """The transforms do not give a usable mounting: not connected, malformed, or not a level camera."""


class NotConnectedError(MountingError):
    """No chain of transforms links the two frames (yet: another publisher may still add the missing link)."""


@dataclass(frozen=True)
class Mounting:
    """The optical centre ``height_m`` above the ground; ``pitch_deg`` of the optical axis above the horizon
    (tilted down < 0); ``roll_deg`` about the optical axis (the ground scale assumes 0 and allows a little)."""

    height_m: float
    pitch_deg: float
    roll_deg: float

    def describe(self) -> str:
        return f"height {self.height_m:.3f} m, pitch {self.pitch_deg:+.2f} deg, roll {self.roll_deg:+.2f} deg"


def rotation_matrix(quaternion_xyzw: Sequence[float]) -> np.ndarray:
    """(3, 3) rotation of a geometry_msgs Quaternion (normalised here; a zero or non-finite one is refused)."""
    q = np.asarray(quaternion_xyzw, dtype=np.float64)
    norm = float(np.linalg.norm(q)) if q.shape == (4,) else math.nan
    if not (math.isfinite(norm) and norm > 1e-6):
        msg = f"rotation {list(quaternion_xyzw)} is not a quaternion (x, y, z, w) of non-zero finite norm"
        raise MountingError(msg)
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _frame(name: str) -> str:
    """tf2's frame name: without a leading slash (tf2 strips it too); an empty one is refused."""
    stripped = name.lstrip("/")
    if not stripped:
        msg = f"frame name {name!r} is empty"
        raise MountingError(msg)
    return stripped


class TransformTree:
    """Parent links as tf2 keeps them: ``child -> (parent, R, t)`` with ``p_parent = R p_child + t``."""

    def __init__(self) -> None:
        self._links: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self._links)

    def set(self, parent: str, child: str, translation: Sequence[float], rotation_xyzw: Sequence[float]) -> bool:
        """Add or replace ``child``'s link (a geometry_msgs TransformStamped); True if anything changed."""
        parent, child = _frame(parent), _frame(child)
        if parent == child:
            msg = f"transform from {parent!r} to itself"
            raise MountingError(msg)
        t = np.asarray(translation, dtype=np.float64)
        if t.shape != (3,) or not np.isfinite(t).all():
            msg = f"transform {parent!r} -> {child!r}: translation {list(translation)} is not 3 finite numbers"
            raise MountingError(msg)
        link = (parent, rotation_matrix(rotation_xyzw), t)
        old = self._links.get(child)
        if old is not None and old[0] == parent and np.array_equal(old[1], link[1]) and np.array_equal(old[2], t):
            return False
        self._links[child] = link
        return True

    def _to_root(self, frame: str) -> tuple[str, np.ndarray, np.ndarray]:
        """(root, R, t): ``frame``'s pose in the root of its tree."""
        rot, trans = np.eye(3), np.zeros(3)
        for _ in range(_MAX_DEPTH):
            link = self._links.get(frame)
            if link is None:
                return frame, rot, trans
            frame, r, t = link
            rot, trans = r @ rot, r @ trans + t
        msg = f"the transforms above {frame!r} form a cycle"
        raise MountingError(msg)

    def pose(self, target: str, source: str) -> tuple[np.ndarray, np.ndarray]:
        """(R, t): ``source``'s pose in ``target`` (``p_target = R p_source + t``), as tf2's lookupTransform."""
        target, source = _frame(target), _frame(source)
        root_t, rot_t, trans_t = self._to_root(target)
        root_s, rot_s, trans_s = self._to_root(source)
        if root_t != root_s:
            known = ", ".join(sorted({*self._links, *(p for p, _, _ in self._links.values())})) or "none"
            msg = f"no transform connects {target!r} and {source!r} (frames known: {known})"
            raise NotConnectedError(msg)
        return rot_t.T @ rot_s, rot_t.T @ (trans_s - trans_t)


def mounting_from_pose(rotation: np.ndarray, translation: np.ndarray, camera_frame: str = "camera") -> Mounting:
    """The mounting of an optical frame posed at (R, t) in a ground frame whose z is up.

    Refused (MountingError): a camera not above the ground, pitched beyond the ground scale's
    range, or rolled beyond :data:`MAX_ROLL_DEG` (an upside-down camera is rolled 180 deg).
    """
    rot = np.asarray(rotation, dtype=np.float64)
    height = float(translation[2])
    pitch = math.degrees(math.asin(min(max(float(rot[2, 2]), -1.0), 1.0)))  # the optical axis' up component
    roll = math.degrees(math.atan2(float(rot[2, 0]), float(-rot[2, 1])))  # right's against down's up components
    mounting = Mounting(height, pitch, roll)
    if not (height > 0):
        msg = f"the camera frame {camera_frame!r} is {height:.3f} m above the ground frame, not above it"
        raise MountingError(msg)
    if abs(pitch) >= MAX_PITCH_DEG:
        msg = f"the camera frame {camera_frame!r} is pitched {pitch:+.1f} deg (|pitch| < {MAX_PITCH_DEG:g}): "
        raise MountingError(msg + _OPTICAL_HINT)
    if abs(roll) > MAX_ROLL_DEG:
        msg = f"the camera frame {camera_frame!r} is rolled {roll:+.1f} deg (|roll| <= {MAX_ROLL_DEG:g}): "
        raise MountingError(msg + _OPTICAL_HINT)
    return mounting


class TfMounting:
    """``/tf_static`` messages and the camera's frame in; the ground scale's settings (or None) out.

    ``camera_frame``: the frame the depth is published in (``""``: the events' own, once seen).
    Until the frames connect, and whenever the mounting is refused (a camera rolled or upside
    down, a frame that is not optical), :attr:`config` is None and :meth:`describe` says why.
    Messages are duck-typed (``.transforms``): rclpy's and rosbags' TFMessage alike.
    """

    def __init__(self, ground_frame: str, camera_frame: str = "", *, monotone_columns: bool = True) -> None:
        self.ground_frame = ground_frame
        self.camera_frame = camera_frame  # "" until the first event message names one (unless frame_id is set)
        self._monotone_columns = monotone_columns
        self._tree = TransformTree()
        self._mounting: Mounting | None = None
        self.config: GroundScaleConfig | None = None
        self.state = WAITING
        self.reason = "no /tf_static message yet"
        self.messages = 0
        self.bad_transforms = 0

    def add_message(self, msg: object) -> tuple[bool, list[str]]:
        """Take one TFMessage's transforms: (whether the state changed, why any transform was refused)."""
        self.messages += 1
        refused, changed = [], False
        for tf in msg.transforms:
            t, q = tf.transform.translation, tf.transform.rotation
            try:
                changed |= self._tree.set(tf.header.frame_id, tf.child_frame_id, (t.x, t.y, t.z), (q.x, q.y, q.z, q.w))
            except MountingError as err:
                self.bad_transforms += 1
                refused.append(str(err))
        return (self._resolve() if changed else False), refused

    def camera_frame_seen(self, frame_id: str) -> bool:
        """The frame of the depth images (once they have one); True if the state changed."""
        if frame_id == self.camera_frame:
            return False
        self.camera_frame = frame_id
        return self._resolve()

    def _resolve(self) -> bool:
        """Look the camera up again; True if the state, its reason or :attr:`config` changed."""
        before = (self.state, self.reason, self.config)
        self._mounting, self.config = None, None
        if not self.camera_frame:
            self.state, self.reason = WAITING, "the event messages carry no frame_id yet (or set frame_id)"
        elif not len(self._tree):
            self.state, self.reason = WAITING, "no transform on /tf_static yet"
        else:
            try:
                rot, trans = self._tree.pose(self.ground_frame, self.camera_frame)
                mounting = mounting_from_pose(rot, trans, self.camera_frame)
                self.config = GroundScaleConfig.for_mounting(
                    mounting.height_m, mounting.pitch_deg, monotone_columns=self._monotone_columns
                )
            except ConfigError as err:  # MountingError, or a height beyond the stage's range
                self.state, self.reason = (WAITING if isinstance(err, NotConnectedError) else REFUSED), str(err)
            else:
                self._mounting, self.state, self.reason = mounting, RESOLVED, ""
        return (self.state, self.reason, self.config) != before

    def describe(self) -> dict:
        """The ``~/stats`` entry: the frames, the state and the mounting in use (if any)."""
        out = {
            "source": "tf",
            "ground_frame": self.ground_frame,
            "camera_frame": self.camera_frame,
            "state": self.state,
            "reason": self.reason,
            "tf_messages": self.messages,
            "bad_transforms": self.bad_transforms,
        }
        if self._mounting is not None:
            m = self._mounting
            out.update(height_m=m.height_m, pitch_deg=m.pitch_deg, roll_deg=m.roll_deg)
        return out

    def status_line(self) -> str:
        """One log line for a change of state."""
        if self._mounting is not None:
            frames = f"{self.ground_frame} -> {self.camera_frame}"
            return f"ground scale from {TF_STATIC_TOPIC} ({frames}): {self._mounting.describe()}"
        return f"ground scale off, {self.state}: {self.reason}"
