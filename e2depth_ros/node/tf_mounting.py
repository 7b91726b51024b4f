"""The ground scale's mounting from ``/tf_static``: the node's ``ground_frame`` parameter.

A robot's ``robot_state_publisher`` (or a ``static_transform_publisher``) latches the fixed
joints on ``/tf_static``; :class:`TfMounting` keeps them in a
:class:`~e2depth_ros.camera_mounting.TransformTree` and, once the frame the depth is published
in (``frame_id``, else the events' own) connects to ``ground_frame``, turns the camera's pose
into :class:`~e2depth_ros.ground_scale.GroundScaleConfig`.  Every message and every lookup runs
on the executor thread; the node hands the result to the pipeline (``set_ground``), which
applies it between windows.  Until the frames connect, and whenever the mounting is refused
(a camera rolled or upside down, a frame that is not optical), the ground scale is off and
:meth:`describe` says why.  Moving joints (``/tf``) are not followed: a camera on a pan-tilt
unit has no fixed mounting to scale by.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from e2depth_ros.camera_mounting import Mounting, MountingError, NotConnectedError, TransformTree, mounting_from_pose
from e2depth_ros.errors import ConfigError
from e2depth_ros.ground_scale import GroundScaleConfig

if TYPE_CHECKING:
    from tf2_msgs.msg import TFMessage

__all__ = ["TF_STATIC_TOPIC", "TfMounting", "tf_message_class", "tf_static_qos"]

TF_STATIC_TOPIC = "/tf_static"
#: ``state``: the frames do not connect yet / the mounting is in use / it is refused (off in both others)
WAITING, RESOLVED, REFUSED = "waiting", "resolved", "refused"


def tf_static_qos() -> QoSProfile:
    """tf2_ros' static listener profile: reliable, transient local (latched transforms reach late joiners)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=100,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def tf_message_class() -> type:
    """``tf2_msgs/msg/TFMessage``; ConfigError when the interface package is missing."""
    try:
        return importlib.import_module("tf2_msgs.msg").TFMessage
    except ImportError as err:
        msg = "ground_frame needs the ROS interface package 'tf2_msgs', which is not installed"
        raise ConfigError(msg) from err


class TfMounting:
    """``/tf_static`` messages and the camera's frame in; the ground scale's settings (or None) out."""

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

    def add_message(self, msg: TFMessage) -> tuple[bool, list[str]]:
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
