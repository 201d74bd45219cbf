"""Time-stamped waypoints, exactly as a nav_msgs/Path carries them, and the controller's
horizon reference built from them.

The offline closed loop and the ROS nodes both go through :func:`sample_waypoints` (reference
side) and :func:`horizon_reference` (controller side), so both worlds feed the controller the
same numbers: stamps in integer nanoseconds, X and Y as float64, yaw through a quaternion.
Interpolation is local (only the two bracketing waypoints matter), so the result does not depend
on where a streamed window starts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lpv_mpc_av.msg_math import NS_PER_S, wire_yaw_array
from lpv_mpc_controller.model import COMPILED, _jit  # one decision for every compiled kernel

TWO_PI = 2.0 * math.pi

# coverage flags of a horizon reference
COVERED = 0
EXTRAPOLATED = 1  # the horizon runs past the last waypoint: extended along the last segment
IN_PAST = 2       # every waypoint is older than the current time
STARTS_LATER = 4  # the first waypoint is later than the current time
# flags of a reference planned from the path's geometry (reference_publisher.path_following)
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


def sample_waypoints(reference, t0_ns: int, count: int, spacing_ns: int) -> Waypoints:
    """``count`` waypoints of ``reference`` stamped t0, t0 + spacing, ... (ns)."""
    t_ns = np.int64(t0_ns) + np.arange(count, dtype=np.int64) * np.int64(spacing_ns)
    s = reference.sample(t_ns / NS_PER_S)
    return Waypoints(t_ns=t_ns, x=np.asarray(s.x, dtype=float), y=np.asarray(s.y, dtype=float),
                     yaw=wire_yaw_array(s.psi))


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


def _wrap(a):
    return (a + math.pi) % TWO_PI - math.pi


def _coverage(tk, t_ns: int, t_last: int) -> int:
    flag = COVERED
    if tk[-1] < t_ns:
        flag |= IN_PAST
    if tk[0] > t_ns:
        flag |= STARTS_LATER
    if tk[-1] < t_last:
        flag |= EXTRAPOLATED
    return flag


def _grid_start(wp: Waypoints, t_ns: int, ts_ns: int, n: int) -> int:
    """Index of the waypoint at t_ns when the waypoints lie on the control grid from there over
    the whole horizon (n + 2 points; the usual case: no interpolation needed), else -1."""
    if wp._valid and wp._spacing == ts_ns:
        j0, rem = divmod(t_ns - int(wp.t_ns[0]), ts_ns)
        if j0 >= 0 and rem == 0 and j0 + n + 2 <= wp.t_ns.shape[0]:
            return j0
    return -1


def horizon_reference(wp: Waypoints, t_ns: int, ts_ns: int, n: int, psi_now: float):
    """Reference states for the predicted steps 1..n: array (n, 6) of
    [Vx_ref, Vy_ref = 0, psi_ref, psidot_ref, X_ref, Y_ref], and a coverage flag.

    Positions and yaw are interpolated at t + i*Ts (yaw along the shorter arc between the two
    bracketing waypoints; a repeated stamp, a zero-length interval, gives its first waypoint);
    speed and yaw rate are central differences over the interpolated points; psi_ref is
    unwrapped along the horizon and placed within pi of ``psi_now`` so heading errors are taken
    modulo 2 pi. Runs compiled (numba, :func:`_horizon_kernel`) when available; the numpy
    :func:`horizon_reference_numpy` is the reference and the fallback (a test checks they agree).
    """
    if not COMPILED:
        return horizon_reference_numpy(wp, t_ns, ts_ns, n, psi_now)
    t_ns, ts_ns = int(t_ns), int(ts_ns)
    tk = wp.t_ns
    ref = np.empty((n, 6))
    _horizon_kernel(tk, wp.x, wp.y, wp.yaw, t_ns, ts_ns, n, float(psi_now), _grid_start(wp, t_ns, ts_ns, n), ref)
    return ref, _coverage(tk, t_ns, t_ns + (n + 1) * ts_ns)


def horizon_reference_numpy(wp: Waypoints, t_ns: int, ts_ns: int, n: int, psi_now: float):
    """Reference implementation of :func:`horizon_reference` (numpy; the compiled kernel's oracle)."""
    tk = wp.t_ns
    t_ns, ts_ns = int(t_ns), int(ts_ns)
    flag = _coverage(tk, t_ns, t_ns + (n + 1) * ts_ns)
    j0 = _grid_start(wp, t_ns, ts_ns, n)
    if j0 >= 0:
        # waypoints on the control grid: identical to the interpolation below, which gives the
        # knot values exactly at the knots
        x, y, yaw = wp.stacked[:, j0:j0 + n + 2]
    else:
        tau = np.int64(t_ns) + np.arange(n + 2, dtype=np.int64) * np.int64(ts_ns)
        j = np.searchsorted(tk, tau, side="right") - 1
        np.clip(j, 0, tk.shape[0] - 2, out=j)
        t0 = tk[j]
        dt = tk[j + 1] - t0
        # in [0, 1] inside, beyond outside (linear extrapolation); 0 on a zero-length interval
        frac = np.divide(tau - t0, dt, out=np.zeros(n + 2), where=dt != 0)
        v0 = wp.stacked[:, j]
        dv = wp.stacked[:, j + 1] - v0
        dv[2] = _wrap(dv[2])  # yaw along the shorter arc
        x, y, yaw = v0 + frac * dv
    # unwrap along the horizon, then place the sequence next to the current heading
    yaw_u = np.empty_like(yaw)
    yaw_u[0] = psi_now + _wrap(yaw[0] - psi_now)
    np.cumsum(_wrap(yaw[1:] - yaw[:-1]), out=yaw_u[1:])
    yaw_u[1:] += yaw_u[0]
    inv2ts = NS_PER_S / (2.0 * ts_ns)
    ref = np.empty((n, 6))
    ref[:, 0] = np.hypot(x[2:] - x[:-2], y[2:] - y[:-2]) * inv2ts
    ref[:, 1] = 0.0
    ref[:, 2] = yaw_u[1:-1]
    ref[:, 3] = (yaw_u[2:] - yaw_u[:-2]) * inv2ts
    ref[:, 4] = x[1:-1]
    ref[:, 5] = y[1:-1]
    return ref, flag


def speed_and_yaw_rate_max(ref):
    """(max |Vx_ref|, max |psidot_ref|) of a horizon reference (n, 6): what the controller checks
    against its domain every step (compiled: one call instead of four numpy reductions)."""
    if COMPILED:
        return _abs_max_03(ref)
    return float(np.max(np.abs(ref[:, 0]))), float(np.max(np.abs(ref[:, 3])))


@_jit
def _abs_max_03(ref):
    v = 0.0
    r = 0.0
    for i in range(ref.shape[0]):
        a, b = abs(ref[i, 0]), abs(ref[i, 3])
        if a > v or a != a:  # a NaN stays, as in np.max
            v = a
        if b > r or b != b:
            r = b
    return v, r


@_jit
def _wrap1(a):
    return (a + math.pi) % TWO_PI - math.pi


@_jit
def _horizon_kernel(tk, wx, wy, wyaw, t_ns, ts_ns, n, psi_now, j0, ref):
    """:func:`horizon_reference_numpy`'s arithmetic, in the same order, into ref (n, 6)."""
    m = n + 2
    pts = np.empty((3, m))
    if j0 >= 0:
        for i in range(m):
            pts[0, i] = wx[j0 + i]
            pts[1, i] = wy[j0 + i]
            pts[2, i] = wyaw[j0 + i]
    else:
        last = tk.shape[0] - 2
        j = np.searchsorted(tk, t_ns, side="right") - 1
        for i in range(m):
            tau = t_ns + i * ts_ns
            while j + 1 < tk.shape[0] and tk[j + 1] <= tau:
                j += 1
            jj = min(max(j, 0), last)
            t0 = tk[jj]
            dt = tk[jj + 1] - t0
            frac = (tau - t0) / dt if dt != 0 else 0.0
            pts[0, i] = wx[jj] + frac * (wx[jj + 1] - wx[jj])
            pts[1, i] = wy[jj] + frac * (wy[jj + 1] - wy[jj])
            pts[2, i] = wyaw[jj] + frac * _wrap1(wyaw[jj + 1] - wyaw[jj])
    y0 = psi_now + _wrap1(pts[2, 0] - psi_now)
    yu = np.empty(m)
    yu[0] = y0
    c = 0.0
    for i in range(1, m):
        c += _wrap1(pts[2, i] - pts[2, i - 1])
        yu[i] = c + y0
    inv2ts = 1e9 / (2.0 * ts_ns)
    for i in range(n):
        ref[i, 0] = math.hypot(pts[0, i + 2] - pts[0, i], pts[1, i + 2] - pts[1, i]) * inv2ts
        ref[i, 1] = 0.0
        ref[i, 2] = yu[i + 1]
        ref[i, 3] = (yu[i + 2] - yu[i]) * inv2ts
        ref[i, 4] = pts[0, i + 1]
        ref[i, 5] = pts[1, i + 1]
