"""Message <-> core conversions: the only module that knows the message layouts of a run.

Every number that crosses a topic goes through :mod:`av_foundation.msg_math` exactly as the
ROS-free closed loop (:mod:`lpv_mpc_av.sim`) sends it, so a lock-step run over DDS reproduces
``simulate()`` bit for bit:

- ``/vehicle/state`` nav_msgs/Odometry: pose.position x/y = X/Y, orientation = planar
  quaternion of psi, twist.linear x/y = Vx/Vy, twist.angular.z = yaw rate;
- ``/control/command`` sensor_msgs/JointState: name = [steering_angle, acceleration],
  position = [delta rad, a m/s^2], header.stamp = the stamp of the state the command answers;
- ``/reference/path``, ``/reference/full_path``, ``/controller/predicted_path`` nav_msgs/Path:
  one pose per waypoint, each stamped with its planned time;
- ``/diagnostics`` diagnostic_msgs/DiagnosticArray, ``/clock`` rosgraph_msgs/Clock.

Times are integer nanoseconds everywhere (``builtin_interfaces/Time`` sec + nanosec).
"""
from __future__ import annotations

import math
import struct

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry, Path
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from av_foundation.ros.topics import (ACCEL_NAME, CLOCK, COMMAND, DIAGNOSTICS, FULL_PATH, PREDICTED, REFERENCE,
                                   STATE, STEERING_NAME)
from av_foundation.msg_math import QUAT_NORM_TOL, join_ns, quat_norm_error, quat_to_yaw, split_ns, yaw_to_quat
from av_foundation.waypoints import Waypoints

__all__ = ["STATE", "COMMAND", "REFERENCE", "FULL_PATH", "PREDICTED", "DIAGNOSTICS", "CLOCK",
           "COMMAND_NAMES", "MAP_FRAME", "BASE_FRAME", "ConversionError",
           "stamp_ns", "set_stamp", "clock_msg", "state_msg", "state_from_msg", "command_msg",
           "command_from_msg", "encode_path", "decode_path", "decode_state", "path_frame",
           "waypoints_from_path", "path_msg",
           "diagnostic_array", "diagnostic_values"]

COMMAND_NAMES = (STEERING_NAME, ACCEL_NAME)
MAP_FRAME = "map"
BASE_FRAME = "base_link"


class ConversionError(ValueError):
    """A message does not carry what its topic promises (e.g. a command without its joint names)."""


# ------------------------------------------------------------------ time
def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer ns."""
    return join_ns(stamp.sec, stamp.nanosec)


def set_stamp(stamp, t_ns: int) -> None:
    """Write integer ns into a builtin_interfaces/Time in place (negative times clamp to 0)."""
    stamp.sec, stamp.nanosec = split_ns(max(0, int(t_ns)))


def time_msg(t_ns: int) -> Time:
    sec, nsec = split_ns(max(0, int(t_ns)))
    return Time(sec=sec, nanosec=nsec)


def clock_msg(t_ns: int) -> Clock:
    return Clock(clock=time_msg(t_ns))


# ------------------------------------------------------------------ state
def state_msg(t_ns: int, x, frame_id: str = MAP_FRAME, child_frame_id: str = BASE_FRAME,
              msg: Odometry | None = None) -> Odometry:
    """nav_msgs/Odometry of the state x = [Vx, Vy, psi, psidot, X, Y] at ``t_ns``."""
    m = msg if msg is not None else Odometry()
    set_stamp(m.header.stamp, t_ns)
    m.header.frame_id = frame_id
    m.child_frame_id = child_frame_id
    pose = m.pose.pose
    pose.position.x = float(x[4])
    pose.position.y = float(x[5])
    pose.position.z = 0.0
    qz, qw = yaw_to_quat(x[2])
    q = pose.orientation
    q.x, q.y, q.z, q.w = 0.0, 0.0, qz, qw
    tw = m.twist.twist
    tw.linear.x = float(x[0])
    tw.linear.y = float(x[1])
    tw.angular.z = float(x[3])
    return m


def state_from_msg(m: Odometry) -> tuple[int, np.ndarray]:
    """(stamp ns, [Vx, Vy, psi, psidot, X, Y]) as the controller reads it (yaw from the quaternion):
    the one Odometry decode (the controller node, ``replay-check`` and :func:`decode_state` use
    it; ``m`` may be any object with Odometry's fields, e.g. a rosbags message).

    Non-finite fields are passed through: the controller core decides what to do with them. An
    orientation that is not a unit quaternion within ``msg_math.QUAT_NORM_TOL`` reads as
    psi = NaN (refused by the core, ERROR); one within it is normalised first."""
    p = m.pose.pose
    q = p.orientation
    tw = m.twist.twist
    yaw = quat_to_yaw(q.x, q.y, q.z, q.w)
    x = np.array([tw.linear.x, tw.linear.y, yaw, tw.angular.z, p.position.x, p.position.y], dtype=float)
    return stamp_ns(m.header.stamp), x


# ------------------------------------------------------------------ command
def command_msg(t_ns: int, u) -> JointState:
    """sensor_msgs/JointState of the command u = (delta [rad], a [m/s^2]) answering the state at t_ns."""
    m = JointState()
    set_stamp(m.header.stamp, t_ns)
    m.name = list(COMMAND_NAMES)
    m.position = [float(u[0]), float(u[1])]
    return m


def command_from_msg(m: JointState) -> tuple[int, np.ndarray]:
    """(stamp ns, (delta, a)); joints are looked up by name. ConversionError if malformed."""
    names = list(m.name)
    pos = list(m.position)
    if len(names) != len(pos):
        raise ConversionError(f"command has {len(names)} names but {len(pos)} positions")
    try:
        u = np.array([pos[names.index(n)] for n in COMMAND_NAMES], dtype=float)
    except ValueError:
        raise ConversionError(f"command names {names} lack {' or '.join(COMMAND_NAMES)}") from None
    if not np.all(np.isfinite(u)):
        raise ConversionError(f"command is not finite: {u.tolist()}")
    return stamp_ns(m.header.stamp), u


# ------------------------------------------------------------------ paths
# nav_msgs/Path is the big message of a run (a window of 81 poses 10 times a second, read by the
# controller): building or reading it as rclpy objects costs about a millisecond each way, so
# paths are written and read as serialized CDR here (publish(bytes), raw subscriptions), with
# exactly the field values a message object would carry.
_CDR_LE = b"\x00\x01\x00\x00"   # encapsulation: plain CDR, little endian
_STAMP = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_POSE = struct.Struct("<7d")


def _cdr_string(s: str) -> bytes:
    b = s.encode() + b"\x00"
    return _U32.pack(len(b)) + b


def encode_path(t_ns, x, y, yaw, frame_id: str = MAP_FRAME, header_ns: int | None = None) -> bytes:
    """Serialized nav_msgs/Path: pose i at (x_i, y_i, planar quaternion of yaw_i), stamped t_ns[i];
    the header is stamped ``header_ns`` (default: the first pose's stamp)."""
    t_list = [max(0, int(v)) for v in t_ns]
    n = len(t_list)
    frame = _cdr_string(frame_id)
    out = bytearray(_CDR_LE)
    h = t_list[0] if header_ns is None and n else max(0, int(header_ns or 0))
    out += _STAMP.pack(*split_ns(h)) + frame
    out += b"\x00" * (-(len(out) - 4) % 4) + _U32.pack(n)
    xl, yl = [float(v) for v in x], [float(v) for v in y]
    for i in range(n):
        out += b"\x00" * (-(len(out) - 4) % 4)
        out += _STAMP.pack(*split_ns(t_list[i])) + frame
        out += b"\x00" * (-(len(out) - 4) % 8)
        qz, qw = yaw_to_quat(yaw[i])
        out += _POSE.pack(xl[i], yl[i], 0.0, 0.0, 0.0, qz, qw)
    return bytes(out)


# plain CDR encapsulations (XCDR1): 0x0000 big endian, 0x0001 little endian
_CDR_BE = b"\x00\x00\x00\x00"
_ENDIAN = {_CDR_LE[:2]: "<", _CDR_BE[:2]: ">"}
_CODEC = {e: (struct.Struct(e + "iI"), struct.Struct(e + "I"), struct.Struct(e + "7d")) for e in "<>"}
# the smallest serialized PoseStamped: stamp 8, frame_id length 4 + its NUL 1, pose 7 doubles
# (alignment padding only adds): a sequence count is checked against this before allocating
_MIN_POSE_BYTES = 8 + 4 + 1 + 56


def _pose_problem(i: int, qx: float, qy: float, qz: float, qw: float) -> str:
    err = quat_norm_error(qx, qy, qz, qw)
    return (f"pose {i}: orientation ({qx:.3g}, {qy:.3g}, {qz:.3g}, {qw:.3g}) is not a unit quaternion "
            f"(|norm - 1| = {err:.3g} > {QUAT_NORM_TOL:g})")


def decode_path(buf: bytes) -> Waypoints:
    """sampling.Waypoints of a serialized nav_msgs/Path (raw subscription), plain CDR in either
    byte order. Every length (string lengths, the pose count) is checked against the bytes
    present before anything is allocated: a truncated, oversized or otherwise malformed buffer
    raises :class:`ConversionError`, never another exception. Pose values are not judged here
    (:meth:`Waypoints.validate`, called by the controller core, decides), except that a pose
    whose quaternion is not a unit one within ``QUAT_NORM_TOL`` gets a NaN yaw and names the
    problem in ``Waypoints.problem`` (the core refuses such a path with an ERROR)."""
    buf = bytes(buf)
    size = len(buf)
    if size < 4:
        raise ConversionError(f"malformed nav_msgs/Path: {size} bytes, shorter than the CDR header")
    endian = _ENDIAN.get(buf[:2])
    if endian is None:
        raise ConversionError(f"nav_msgs/Path: unsupported CDR encapsulation 0x{buf[:2].hex()} "
                              "(plain CDR, 0x0000 or 0x0001, expected)")
    stamp_s, u32, pose_s = _CODEC[endian]

    def string_end(off: int, what: str) -> int:
        if off + 4 > size:
            raise ConversionError(f"malformed nav_msgs/Path: {what} length runs past the end ({size} bytes)")
        (slen,) = u32.unpack_from(buf, off)
        if slen > size - off - 4:
            raise ConversionError(f"malformed nav_msgs/Path: {what} claims {slen} bytes, "
                                  f"{size - off - 4} left")
        return off + 4 + slen

    try:
        off = string_end(4 + 8, "header frame_id")
        off += -(off - 4) % 4
        if off + 4 > size:
            raise ConversionError(f"malformed nav_msgs/Path: no pose count ({size} bytes)")
        (n,) = u32.unpack_from(buf, off)
        off += 4
        if n > (size - off) // _MIN_POSE_BYTES:
            raise ConversionError(f"malformed nav_msgs/Path: claims {n} poses, the {size - off} bytes "
                                  f"left hold at most {(size - off) // _MIN_POSE_BYTES}")
        t = np.empty(n, dtype=np.int64)
        x, y, yaw = np.empty(n), np.empty(n), np.empty(n)
        problem = ""
        for i in range(n):
            off += -(off - 4) % 4
            sec, nsec = stamp_s.unpack_from(buf, off)
            off = string_end(off + 8, f"pose {i} frame_id")
            off += -(off - 4) % 8
            px, py, _pz, qx, qy, qz, qw = pose_s.unpack_from(buf, off)
            off += 56
            t[i] = sec * 1_000_000_000 + nsec
            x[i], y[i] = px, py
            yaw[i] = quat_to_yaw(qx, qy, qz, qw)
            if yaw[i] != yaw[i] and not problem:
                problem = _pose_problem(i, qx, qy, qz, qw)
    except struct.error as exc:
        raise ConversionError(f"malformed nav_msgs/Path: {exc}") from None
    return Waypoints(t_ns=t, x=x, y=y, yaw=yaw, problem=problem)


def decode_state(buf: bytes) -> tuple[int, np.ndarray]:
    """(stamp ns, state) of a serialized nav_msgs/Odometry (rclpy's deserializer, which checks
    every length against the buffer); ConversionError when the bytes are not an Odometry."""
    from rclpy.serialization import deserialize_message
    try:
        m = deserialize_message(bytes(buf), Odometry)
    except Exception as exc:  # rclpy raises RuntimeError / rclpy errors / MemoryError on bad bytes
        raise ConversionError(f"malformed nav_msgs/Odometry: {type(exc).__name__}: {exc}") from None
    return state_from_msg(m)


def path_frame(buf: bytes) -> str:
    """header.frame_id of a serialized nav_msgs/Path (ConversionError if malformed)."""
    buf = bytes(buf)
    if buf[:2] != _CDR_LE[:2]:
        from rclpy.serialization import deserialize_message
        return deserialize_message(buf, Path).header.frame_id
    try:
        (slen,) = _U32.unpack_from(buf, 4 + 8)
        raw = buf[16:16 + slen]
        if slen == 0 or len(raw) != slen:
            raise ConversionError("malformed nav_msgs/Path: truncated frame_id")
        return raw[:-1].decode("utf-8")
    except (struct.error, UnicodeDecodeError) as exc:
        raise ConversionError(f"malformed nav_msgs/Path frame_id: {exc}") from None


def waypoints_from_path(m: Path) -> Waypoints:
    """sampling.Waypoints of a nav_msgs/Path message object (stamps int64 ns, yaw from each
    quaternion, checked as in :func:`decode_path`)."""
    n = len(m.poses)
    t = np.empty(n, dtype=np.int64)
    x = np.empty(n)
    y = np.empty(n)
    yaw = np.empty(n)
    problem = ""
    for i, ps in enumerate(m.poses):
        st = ps.header.stamp
        t[i] = st.sec * 1_000_000_000 + st.nanosec
        p = ps.pose.position
        x[i] = p.x
        y[i] = p.y
        q = ps.pose.orientation
        yaw[i] = quat_to_yaw(q.x, q.y, q.z, q.w)
        if yaw[i] != yaw[i] and not problem:
            problem = _pose_problem(i, q.x, q.y, q.z, q.w)
    return Waypoints(t_ns=t, x=x, y=y, yaw=yaw, problem=problem)


def path_msg(t_ns, x, y, yaw, frame_id: str = MAP_FRAME, header_ns: int | None = None) -> Path:
    """The same path as :func:`encode_path`, as a message object (for tests and tools)."""
    from rclpy.serialization import deserialize_message
    return deserialize_message(encode_path(t_ns, x, y, yaw, frame_id, header_ns), Path)


# ------------------------------------------------------------------ diagnostics
def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else str(v)
    return str(v)


def diagnostic_array(t_ns: int, name: str, level: int, message: str, values: dict,
                     hardware_id: str = "lpv_mpc_av") -> DiagnosticArray:
    """diagnostic_msgs/DiagnosticArray with one status; ``values`` become KeyValue strings."""
    st = DiagnosticStatus()
    st.level = bytes([int(level)])
    st.name = name
    st.message = str(message)
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    arr = DiagnosticArray()
    set_stamp(arr.header.stamp, t_ns)
    arr.status = [st]
    return arr


def diagnostic_values(arr: DiagnosticArray) -> list[tuple[int, str, dict]]:
    """(level, message, values) of each status (for tests and tools)."""
    out = []
    for st in arr.status:
        lvl = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
        out.append((int(lvl), st.message, {kv.key: kv.value for kv in st.values}))
    return out
