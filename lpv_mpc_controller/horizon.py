"""The controller's horizon reference, built from time-stamped waypoints.

:func:`horizon_reference` interpolates the waypoints at the prediction's instants, so the offline
closed loop and the ROS nodes give the MPC the same numbers. Interpolation is local (only the two
bracketing waypoints matter), so the result does not depend on where a streamed window starts.

:func:`covers` is the one rule for "does this window cover the horizon of the state stamped t?"
(the lock-step node waits for such a window; ``lpv-mpc replay-check`` picks the one the node
waited for). The plan starts at t + actuation_delay (the command decided at t acts from then) and
its reference reaches (Np + 1) Ts further: :func:`horizon_span_ns`.
"""
from __future__ import annotations

import math

import numpy as np

from av_foundation.compiled import COMPILED, jit as _jit
from av_foundation.msg_math import NS_PER_S
from av_foundation.waypoints import COVERED, EXTRAPOLATED, IN_PAST, STARTS_LATER, TWO_PI, Waypoints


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


def horizon_span_ns(settings) -> int:
    """How far past a state's stamp its horizon reference reaches [ns]: the actuation delay
    (``settings.actuation_delay``, rounded to ns as the delay compensator does) plus (Np + 1) Ts."""
    return (settings.horizon + 1) * settings.ts_ns + int(round(settings.actuation_delay * 1e9))


def covers(wp: Waypoints | None, t_ns: int, settings) -> bool:
    """Whether the waypoints cover the horizon of the state stamped ``t_ns`` (``settings``: the
    controller's MPCSettings): they start at or before it and reach ``horizon_span_ns`` past it.
    An untimed path (all stamps equal) has no time window to wait for: it covers every time;
    fewer than two poses cover none."""
    if wp is None or len(wp) < 2:
        return False
    t0, t1 = int(wp.t_ns[0]), int(wp.t_ns[-1])
    if t0 == t1:
        return True
    return t0 <= t_ns and t1 >= t_ns + horizon_span_ns(settings)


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

