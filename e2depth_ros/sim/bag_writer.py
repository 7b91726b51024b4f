"""ROS 2 mcap bags in the converted-MVSEC layout, written with our own event encoders.

Topics: ``/davis/left/events`` (dvs_msgs/msg/EventArray, driver-like packets of
variable duration around 1/30 s), ``/davis/left/depth_image_raw`` (32FC1 m,
NaN invalid), ``/davis/left/camera_info``, and optionally
``/event_camera/events`` (event_camera_msgs/msg/EventPacket, ``libcaer_cmp``)
as a live libcaer_driver would publish.  Bag time = header stamp = first event
time of a packet (depth: its stamp), as in MVSEC.  Where the sequence records its camera
height, ``/tf_static`` holds the mounting as a robot_state_publisher latches it
(``base_footprint`` -> ``base_link`` -> ``davis_mount`` -> the optical frame; offered
transient local, so that a player latches it too).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

import msg_adapters
from e2depth_ros.camera_mounting import TF_STATIC_TOPIC
from e2depth_ros.errors import BagError
from e2depth_ros.types import EventBatch

__all__ = [
    "CAMERA_INFO_TOPIC",
    "DEPTH_TOPIC",
    "EVENTS_TOPIC",
    "EVENT_PACKET_TOPIC",
    "GROUND_FRAME",
    "TF_STATIC_TOPIC",
    "make_typestore",
    "mounting_transforms",
    "packet_bounds",
    "write_bag",
]

EVENTS_TOPIC = "/davis/left/events"
DEPTH_TOPIC = "/davis/left/depth_image_raw"
CAMERA_INFO_TOPIC = "/davis/left/camera_info"
EVENT_PACKET_TOPIC = "/event_camera/events"
FRAME_ID = "davis_left_optical"
GROUND_FRAME = "base_footprint"
#: base_link's height over base_footprint (m): the camera's mount takes the rest of the recorded height
_BASE_LINK_Z = 0.3
#: davis_mount (x forward, z up) -> the optical frame (z forward, x right, y down), REP 103
_OPTICAL_XYZW = (-0.5, 0.5, -0.5, 0.5)
_INTERFACES = Path(msg_adapters.__file__).resolve().parent / "interfaces"


def make_typestore():
    """ROS 2 Humble typestore plus dvs_msgs and event_camera_msgs from our interface packages."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for msg_file in sorted(_INTERFACES.glob("*/msg/*.msg")):
        name = f"{msg_file.parent.parent.name}/msg/{msg_file.stem}"
        types.update(get_types_from_msg(msg_file.read_text(), name))
    store.register(types)
    return store


def packet_bounds(t_first: int, t_last: int, rng: np.random.Generator, rate_hz: float = 30.0, jitter: float = 0.3):
    """Packet start times (ns, 1 us grid) from ``t_first`` until past ``t_last``: durations
    ``1/rate_hz * U(1 - jitter, 1 + jitter)``, like a driver's streaming rate with scheduling noise."""
    span = max(t_last - t_first, 0) + 1
    mean_us = 1e6 / rate_hz
    n = int(span / 1000 / (mean_us * (1 - jitter))) + 2
    durations = np.rint(mean_us * rng.uniform(1 - jitter, 1 + jitter, n)).astype(np.int64) * 1000
    bounds = t_first + np.concatenate([[0], np.cumsum(durations)])
    return bounds[: int(np.searchsorted(bounds, t_last, side="right")) + 1]


def _stamp(store, t_ns: int):
    return store.types["builtin_interfaces/msg/Time"](sec=int(t_ns // 10**9), nanosec=int(t_ns % 10**9))


def _header(store, t_ns: int, frame_id: str):
    return store.types["std_msgs/msg/Header"](stamp=_stamp(store, t_ns), frame_id=frame_id)


def _camera_info(store, t_ns: int, meta: dict, frame_id: str):
    fx, fy, cx, cy = meta["fx"], meta["fy"], meta["cx"], meta["cy"]
    return store.types["sensor_msgs/msg/CameraInfo"](
        header=_header(store, t_ns, frame_id),
        height=int(meta["height"]),
        width=int(meta["width"]),
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], float),
        r=np.eye(3).ravel(),
        p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], float),
        binning_x=0,
        binning_y=0,
        roi=store.types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )


def _depth_image(store, t_ns: int, depth: np.ndarray, frame_id: str):
    h, w = depth.shape
    return store.types["sensor_msgs/msg/Image"](
        header=_header(store, t_ns, frame_id),
        height=h,
        width=w,
        encoding="32FC1",
        is_bigendian=0,
        step=w * 4,
        data=np.frombuffer(depth.astype("<f4").tobytes(), np.uint8),
    )


def _transform(store, t_ns: int, parent: str, child: str, xyz, xyzw):
    types = store.types
    return types["geometry_msgs/msg/TransformStamped"](
        header=_header(store, t_ns, parent),
        child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
            rotation=types["geometry_msgs/msg/Quaternion"](
                x=float(xyzw[0]), y=float(xyzw[1]), z=float(xyzw[2]), w=float(xyzw[3])
            ),
        ),
    )


def mounting_transforms(store, t_ns: int, camera_height_m: float, pitch_deg: float, frame_id: str):
    """The camera's mounting as a URDF's fixed joints: ``pitch_deg`` above the horizon, the optical centre
    ``camera_height_m`` over ``base_footprint`` (a TFMessage of the bag's typestore)."""
    half = -math.radians(pitch_deg) / 2  # about the mount's y axis, which tilts its x (forward) down
    links = [
        (GROUND_FRAME, "base_link", (0.0, 0.0, _BASE_LINK_Z), (0.0, 0.0, 0.0, 1.0)),
        (
            "base_link",
            "davis_mount",
            (0.5, 0.0, camera_height_m - _BASE_LINK_Z),
            (0.0, math.sin(half), 0.0, math.cos(half)),
        ),
        ("davis_mount", frame_id, (0.0, 0.0, 0.0), _OPTICAL_XYZW),
    ]
    return store.types["tf2_msgs/msg/TFMessage"](transforms=[_transform(store, t_ns, *link) for link in links])


def _latched():
    """The QoS a static transform broadcaster offers (rosbag2 records it; ``e2depth play`` replays it)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    never = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, never, never,
               QosLiveliness.AUTOMATIC, never, False)  # fmt: skip


def write_bag(
    path: str | Path,
    events: EventBatch,
    depth_m: np.ndarray,
    stamps_ns: np.ndarray,
    meta: dict,
    rng: np.random.Generator,
    *,
    event_packets: bool = False,
    frame_id: str = FRAME_ID,
) -> Path:
    """Write a rosbag2 (storage mcap, version 9) directory at ``path``; it must not exist yet."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    path = Path(path)
    if path.exists():
        msg = f"{path}: bag output already exists"
        raise BagError(msg)
    store = make_typestore()
    t_first = int(events.t[0]) if len(events) else int(stamps_ns[0])
    t_last = int(events.t[-1]) if len(events) else int(stamps_ns[-1])
    bounds = packet_bounds(t_first, t_last, rng)
    cuts = np.searchsorted(events.t, bounds, side="left")
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        ev_conn = writer.add_connection(EVENTS_TOPIC, msg_adapters.DVS_EVENT_ARRAY, typestore=store)
        depth_conn = writer.add_connection(DEPTH_TOPIC, "sensor_msgs/msg/Image", typestore=store)
        info_conn = writer.add_connection(CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", typestore=store)
        height = meta.get("camera_height_m")
        if isinstance(height, int | float) and height > 0:
            tf_conn = writer.add_connection(
                TF_STATIC_TOPIC, "tf2_msgs/msg/TFMessage", typestore=store, offered_qos_profiles=[_latched()]
            )
            tf = mounting_transforms(
                store, t_first, float(height), float(meta.get("camera_pitch_bias_deg") or 0.0), frame_id
            )
            writer.write(tf_conn, t_first, store.serialize_cdr(tf, tf_conn.msgtype))
        pk_conn = None
        if event_packets:
            pk_conn = writer.add_connection(EVENT_PACKET_TOPIC, msg_adapters.EVENT_PACKET, typestore=store)
        frames = list(zip(stamps_ns.tolist(), depth_m, strict=True))
        next_frame = 0

        def flush_frames(until_ns: int) -> None:
            nonlocal next_frame
            while next_frame < len(frames) and frames[next_frame][0] <= until_ns:
                stamp, depth = frames[next_frame]
                info = _camera_info(store, stamp, meta, frame_id)
                writer.write(info_conn, stamp, store.serialize_cdr(info, info_conn.msgtype))
                image = _depth_image(store, stamp, depth, frame_id)
                writer.write(depth_conn, stamp, store.serialize_cdr(image, depth_conn.msgtype))
                next_frame += 1

        seq = 0
        for lo, hi in itertools.pairwise(cuts):
            if hi <= lo:
                continue
            batch = events.slice(int(lo), int(hi))
            stamp = int(batch.t[0])
            flush_frames(stamp)
            writer.write(ev_conn, stamp, msg_adapters.encode_event_array(batch, frame_id=frame_id))
            if pk_conn is not None:
                raw = msg_adapters.encode_event_packet(batch, "libcaer_cmp", frame_id=frame_id, seq=seq)
                writer.write(pk_conn, stamp, raw)
            seq += 1
        flush_frames(np.iinfo(np.int64).max)
    return path
