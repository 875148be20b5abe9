"""Message types on the wire: ROS 2 messages as CDR, via rosbags, without ROS.

The stack's own types are the ``.msg`` files in ``nodes/runtime/msgs/``, package
``fremen_nav_msgs``; they are registered once into one type store here, so every node
(and any other Zenoh client with a CDR library and those files) agrees on them.
"""

from __future__ import annotations

import math
import struct
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

OWN_PACKAGE = "fremen_nav_msgs"
MSG_DIR = Path(__file__).resolve().parent / "msgs"


class MessageError(ValueError):
    """A payload is not a valid CDR message of the expected type, or a field is bad."""


@lru_cache(maxsize=1)
def typestore() -> Any:
    """The process-wide type store: ROS 2 Jazzy standard types plus our own."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for path in sorted(MSG_DIR.glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{OWN_PACKAGE}/msg/{path.stem}"))
    store.register(types)
    return store


def own_type(name: str) -> str:
    """Full type name of one of the stack's own messages, e.g. ``IntegrationResult``."""
    return f"{OWN_PACKAGE}/msg/{name}"


def msg_class(typename: str) -> Any:
    try:
        return typestore().types[typename]
    except KeyError as exc:
        raise MessageError(f"unknown message type {typename!r}") from exc


def encode(msg: Any, typename: str) -> bytes:
    """CDR-encode ``msg`` (little-endian, with the 4-byte encapsulation header)."""
    if getattr(msg, "__msgtype__", None) != typename:
        raise TypeError(
            f"refusing to encode a {getattr(msg, '__msgtype__', type(msg).__name__)} as {typename}"
        )
    return bytes(typestore().serialize_cdr(msg, typename))


def decode(data: bytes | bytearray | memoryview, typename: str) -> Any:
    """Decode a CDR payload; any malformation raises :class:`MessageError`."""
    try:
        return typestore().deserialize_cdr(bytes(data), typename)
    except Exception as exc:  # rosbags raises several types for truncated/garbage data
        raise MessageError(f"malformed {typename} payload ({len(data)} bytes): {exc}") from exc


# ---------------------------------------------------------------------- builders
def stamp(t_s: float) -> Any:
    """builtin_interfaces/Time from Unix seconds."""
    t = msg_class("builtin_interfaces/msg/Time")
    sec = math.floor(t_s)
    nsec = int(round((t_s - sec) * 1e9))
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return t(sec=int(sec), nanosec=nsec)


def stamp_to_s(t: Any) -> float:
    return float(t.sec) + float(t.nanosec) * 1e-9


def goal_id_of(goal_msg: Any) -> str:
    """The id of a ``{ns}/goal`` message, as ``NavStatus.goal_id`` names it: its header
    stamp, ``"<sec>.<nanosec>"``."""
    st = goal_msg.header.stamp
    return f"{int(st.sec)}.{int(st.nanosec):09d}"


def header(t_s: float, frame_id: str = "") -> Any:
    return msg_class("std_msgs/msg/Header")(stamp=stamp(t_s), frame_id=frame_id)


def pose(x: float, y: float, yaw: float) -> Any:
    """geometry_msgs/Pose in the plane: z = 0 and a rotation about z."""
    point = msg_class("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=0.0)
    q = msg_class("geometry_msgs/msg/Quaternion")(
        x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0)
    )
    return msg_class("geometry_msgs/msg/Pose")(position=point, orientation=q)


def pose_array_cdr(t_s: float, frame_id: str, xyyaw: np.ndarray) -> bytes:
    """A planar geometry_msgs/PoseArray as :func:`encode` would write it (little-endian
    CDR), from an (N, 3) array of ``x_m, y_m, yaw_rad``, in one numpy pass. rosbags
    builds a Python object per pose: 35-40 ms for the localiser's 500-2000 particles,
    which at 12x real time, once a second of robot time, took half the localiser's
    filter thread."""
    a = np.asarray(xyyaw, dtype=np.float64).reshape(-1, 3)
    st = stamp(t_s)
    name = frame_id.encode() + b"\0"
    head = struct.pack("<iII", int(st.sec), int(st.nanosec), len(name)) + name
    head += b"\0" * (-len(head) % 4)
    head += struct.pack("<I", len(a))
    if len(a):
        head += b"\0" * (-len(head) % 8)
    poses = np.zeros((len(a), 7), dtype="<f8")
    poses[:, 0], poses[:, 1] = a[:, 0], a[:, 1]
    poses[:, 5], poses[:, 6] = np.sin(a[:, 2] / 2.0), np.cos(a[:, 2] / 2.0)
    return b"\x00\x01\x00\x00" + head + poses.tobytes()


def yaw_of(q: Any) -> float:
    """Heading (rad) of a quaternion, about z."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def occupancy_grid(
    cells: np.ndarray,
    resolution_m: float,
    origin: tuple[float, float, float],
    t_s: float,
    frame_id: str = "map",
) -> Any:
    """nav_msgs/OccupancyGrid from int8 cells or float probabilities (NaN = unknown).

    ``cells`` has shape (height, width) with row 0 at the origin.
    """
    arr = np.asarray(cells)
    if arr.ndim != 2:
        raise MessageError(f"grid must be 2-D (height, width), got shape {arr.shape}")
    if np.issubdtype(arr.dtype, np.floating):
        data = np.full(arr.size, -1, dtype=np.int8)
        flat = arr.reshape(-1)
        known = np.isfinite(flat)
        data[known] = np.rint(np.clip(flat[known], 0.0, 1.0) * 100.0).astype(np.int8)
    else:
        data = arr.reshape(-1).astype(np.int8)
    info = msg_class("nav_msgs/msg/MapMetaData")(
        map_load_time=stamp(t_s),
        resolution=float(resolution_m),
        width=int(arr.shape[1]),
        height=int(arr.shape[0]),
        origin=pose(*origin),
    )
    return msg_class("nav_msgs/msg/OccupancyGrid")(
        header=header(t_s, frame_id), info=info, data=data
    )


def grid_of(msg: Any) -> tuple[np.ndarray, float, tuple[float, float, float], float]:
    """Unpack an OccupancyGrid: (int8 cells (h, w), resolution_m, origin, stamp_s).

    Raises :class:`MessageError` when the data length does not match width × height
    or the metadata is not finite.
    """
    info = msg.info
    h, w = int(info.height), int(info.width)
    data = np.asarray(msg.data, dtype=np.int8)
    if h <= 0 or w <= 0 or data.size != h * w:
        raise MessageError(f"OccupancyGrid has {data.size} cells for {w}x{h}")
    res = float(info.resolution)
    o = info.origin
    origin = (float(o.position.x), float(o.position.y), yaw_of(o.orientation))
    if not (math.isfinite(res) and res > 0 and all(math.isfinite(v) for v in origin)):
        raise MessageError(f"OccupancyGrid has a bad resolution {res} or origin {origin}")
    return data.reshape(h, w), res, origin, stamp_to_s(msg.header.stamp)
