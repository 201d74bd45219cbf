"""ROS-free conversions that define exactly which numbers cross a ROS message.

Both worlds (the offline closed loop and the three ROS nodes) pass states, references and
times through these functions, so that a lock-step ROS run sees bit-identical numbers:
- yaw travels as a planar quaternion (z, w) and comes back wrapped to (-pi, pi];
- time travels as integer nanoseconds (builtin_interfaces/Time sec + nanosec).
"""
from __future__ import annotations

import math

import numpy as np

NS_PER_S = 1_000_000_000


def yaw_to_quat(yaw: float) -> tuple[float, float]:
    """Planar quaternion (z, w) of a yaw angle; x = y = 0. A non-finite yaw gives (nan, nan)."""
    half = 0.5 * float(yaw)
    if not math.isfinite(half):
        return math.nan, math.nan
    return math.sin(half), math.cos(half)


# A quaternion whose norm is within this of 1 is normalised before its yaw is read; beyond it
# (a zero, a non-finite or a badly scaled quaternion) it carries no orientation: yaw is NaN,
# which the controller refuses (ERROR). A scaled quaternion read as if it were a unit one gives
# a wrong yaw (norm 1.2 turns 90 deg into 134 deg), so it is never read unnormalised.
QUAT_NORM_TOL = 0.01


def quat_norm_error(qx: float, qy: float, qz: float, qw: float) -> float:
    """|norm - 1| of a quaternion (inf when not finite)."""
    n2 = qx * qx + qy * qy + qz * qz + qw * qw
    return abs(math.sqrt(n2) - 1.0) if math.isfinite(n2) else math.inf


def quat_to_yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw (rad, in (-pi, pi]) of a quaternion, ZYX convention. Normalised first when its norm
    is off 1 by more than rounding; NaN when off by more than :data:`QUAT_NORM_TOL` (or not finite)."""
    n2 = qx * qx + qy * qy + qz * qz + qw * qw
    if not abs(n2 - 1.0) <= 1e-12:  # also catches NaN; unit quaternions are read unchanged
        if not math.isfinite(n2) or abs(math.sqrt(n2) - 1.0) > QUAT_NORM_TOL:
            return math.nan
        k = 1.0 / math.sqrt(n2)
        qx, qy, qz, qw = qx * k, qy * k, qz * k, qw * k
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def wire_yaw(yaw: float) -> float:
    """The yaw a subscriber reads after the publisher wrote ``yaw`` as a quaternion."""
    qz, qw = yaw_to_quat(yaw)
    return quat_to_yaw(0.0, 0.0, qz, qw)


def wire_yaw_array(yaw: np.ndarray) -> np.ndarray:
    """Vectorised :func:`wire_yaw` with the same arithmetic (so results match bit for bit)."""
    yaw = np.asarray(yaw, dtype=float)
    return np.array([wire_yaw(v) for v in yaw.ravel()], dtype=float).reshape(yaw.shape)


def measure_state(x: np.ndarray) -> np.ndarray:
    """The state [Vx, Vy, psi, psidot, X, Y] as a controller reads it from nav_msgs/Odometry."""
    out = np.array(x, dtype=float, copy=True)
    out[2] = wire_yaw(out[2])
    return out


def sec_to_ns(t: float) -> int:
    """Seconds to integer nanoseconds, rounded to nearest."""
    return int(round(float(t) * NS_PER_S))


def ns_to_sec(ns: int) -> float:
    """Integer nanoseconds to seconds, computed the same way everywhere."""
    return int(ns) / NS_PER_S


def split_ns(ns: int) -> tuple[int, int]:
    """(sec, nanosec) of builtin_interfaces/Time for a non-negative ns count."""
    ns = int(ns)
    return ns // NS_PER_S, ns % NS_PER_S


def join_ns(sec: int, nanosec: int) -> int:
    return int(sec) * NS_PER_S + int(nanosec)


def wrap_angle(a):
    """Wrap an angle (scalar or array) to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi
