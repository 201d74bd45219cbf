"""Time-stamped waypoints, exactly as a nav_msgs/Path carries them: the data every role agrees on.

A reference publisher samples a reference into :class:`Waypoints` (:mod:`reference_publisher.sampling`),
a planner's untimed path arrives as :func:`untimed_waypoints`, and the controller builds its horizon
reference from them (:mod:`lpv_mpc_controller.horizon`). Stamps are integer nanoseconds, X and Y
float64, yaw as read back from a quaternion, so the offline loop and the ROS nodes feed the
controller the same numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from av_foundation.msg_math import wire_yaw_array

TWO_PI = 2.0 * math.pi

# coverage flags of a horizon reference
COVERED = 0
EXTRAPOLATED = 1  # the horizon runs past the last waypoint: extended along the last segment
IN_PAST = 2       # every waypoint is older than the current time
STARTS_LATER = 4  # the first waypoint is later than the current time
# flags of a reference planned from the path's geometry (av_foundation.path_plan)
PLANNED = 8            # untimed (or infeasible timed) path: speed planned by the controller
PATH_END = 16          # the vehicle has reached the end of the path
INFEASIBLE_TIMED = 32  # a timed path whose speeds break the acceleration limits: followed in space

# kinds of paths (Waypoints.kind, set by validate)
TIMED = "timed"        # strictly increasing stamps: followed in time
UNTIMED = "untimed"    # all stamps equal (or zero): a geometric path, speed planned by the controller


class WaypointError(ValueError):
    """Waypoints unusable as a reference (empty, one pose, non-finite, unordered stamps,
    repeated points or zero length in an untimed path)."""

# consecutive points of an untimed path closer than this are the same point [m]
MIN_SEGMENT_M = 1e-6


@dataclass
class Waypoints:
    t_ns: np.ndarray  # int64 stamps
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray   # wrapped to (-pi, pi], as read back from a quaternion
    problem: str = ""  # set by a decoder that found the path unusable (e.g. a non-unit quaternion)

    _stacked: np.ndarray | None = None
    _valid: bool = False
    _spacing: int = 0  # common stamp spacing [ns] when uniform (set by validate), else 0
    _kind: str = ""    # TIMED or UNTIMED (set by validate)
    _feasibility: object = None  # path_following.TimedCheck of a timed path (cached by the controller)

    @property
    def kind(self) -> str:
        """TIMED (strictly increasing stamps) or UNTIMED (all stamps equal); validates first."""
        self.validate()
        return self._kind

    @property
    def stacked(self) -> np.ndarray:
        """(3, M) array of x, y, yaw (built once)."""
        if self._stacked is None:
            self._stacked = np.vstack([self.x, self.y, self.yaw])
        return self._stacked

    def __len__(self):
        return int(self.t_ns.shape[0])

    def window(self, t_ns: int, count: int) -> "Waypoints":
        """The ``count`` waypoints starting at the last one stamped at or before ``t_ns``."""
        i = int(np.searchsorted(self.t_ns, t_ns, side="right")) - 1
        i = max(i, 0)
        sl = slice(i, i + count)
        return Waypoints(self.t_ns[sl], self.x[sl], self.y[sl], self.yaw[sl], self.problem)

    def validate(self, position_max: float = math.inf) -> None:
        """Raise :class:`WaypointError` if unusable: fewer than 2 poses, a decoder's ``problem``,
        non-finite poses, |X| or |Y| above ``position_max``, stamps not strictly increasing
        (checked once per object: treat as immutable)."""
        if self._valid:
            return
        if self.problem:
            raise WaypointError(self.problem)
        if len(self) < 2:
            raise WaypointError(f"a reference path needs at least 2 poses, got {len(self)}")
        if not (np.all(np.isfinite(self.x)) and np.all(np.isfinite(self.y)) and np.all(np.isfinite(self.yaw))):
            raise WaypointError("reference path has non-finite poses")
        big = max(float(np.max(np.abs(self.x))), float(np.max(np.abs(self.y))))
        if big > position_max:
            raise WaypointError(f"reference path has a coordinate of {big:.3g} m, beyond the "
                                f"state domain's {position_max:g} m (domain_position_max)")
        d = np.diff(self.t_ns)
        if np.all(d == 0):
            seg = np.hypot(np.diff(self.x), np.diff(self.y))
            same = np.flatnonzero(~(seg > MIN_SEGMENT_M))
            if same.shape[0]:
                i = int(same[0])
                raise WaypointError(
                    f"untimed reference path (all stamps equal) has repeated points: poses {i} and {i + 1} "
                    f"are both at ({self.x[i]:.6g}, {self.y[i]:.6g})" + (
                        f" ({same.shape[0]} such pairs)" if same.shape[0] > 1 else "")
                    + "; an untimed path needs distinct consecutive points")
            self._kind = UNTIMED
            self._valid = True
            return
        if np.any(d <= 0):
            i = int(np.flatnonzero(d <= 0)[0])
            raise WaypointError(
                f"reference path stamps are not strictly increasing (pose {i + 1} is stamped "
                f"{int(self.t_ns[i + 1])} ns after pose {i} at {int(self.t_ns[i])} ns): a timed path needs "
                "strictly increasing stamps, an untimed one all stamps equal")
        self._spacing = int(d[0]) if np.all(d == d[0]) else 0
        self._kind = TIMED
        self._valid = True



def untimed_waypoints(x, y) -> Waypoints:
    """An untimed path (all stamps zero) through (x, y), each pose's yaw the direction to the next
    point (the last one's: the last segment's), as a planner's nav_msgs/Path carries it."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape[0] >= 2:
        yaw = np.arctan2(np.diff(y), np.diff(x))
        yaw = np.concatenate([yaw, yaw[-1:]])
    else:
        yaw = np.zeros(x.shape[0])
    return Waypoints(t_ns=np.zeros(x.shape[0], dtype=np.int64), x=x, y=y, yaw=wire_yaw_array(yaw))

