"""Following paths without usable timing: untimed geometric paths (a nav_msgs/Path whose stamps are
all equal, as Nav2 and most route planners publish) and timed paths whose speed profile breaks the
acceleration limits. No ROS imports; see docs/paths.md for the equations and the behaviour.

- :func:`path_geometry`: the path resampled on a uniform arc-length grid (``GRID_DS``), heading
  and curvature from a C2 spline through the points (makima when the spacing is very uneven),
  smoothed by a moving cubic fit (Savitzky-Golay) over ``path_smoothing`` metres of arc length,
  the curvature then averaged once more over the same length;
- :func:`speed_profile`: target speed, capped by the lateral-acceleration bound
  v^2 |kappa| <= a_lat and by [vx_min, vx_max], then limited by the acceleration and deceleration
  limits in a forward and a backward pass (exact, vectorised: v^2 is piecewise linear in s);
- :func:`check_timed`: accelerations a timed path asks for (from its stamps) against the limits;
- :class:`PathPlan`: geometry + speed profile; projection of the vehicle by arc length and the
  horizon reference (n, 6) in the format of :func:`reference_publisher.sampling.horizon_reference`;
- :class:`PathFollower`: what the controller core keeps between steps (the plan of the path in use,
  the previous projection), re-planning when a different path arrives.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import Akima1DInterpolator, CubicSpline
from scipy.ndimage import uniform_filter1d
from scipy.signal import savgol_filter

from av_foundation.compiled import COMPILED, jit as _jit
from av_foundation.waypoints import EXTRAPOLATED, PATH_END, PLANNED, WaypointError, Waypoints

GRID_DS = 0.1            # arc-length step of the planning grid [m]
MAX_GRID = 400_001       # grid points at most (a longer path gets a coarser grid)
HEADING_WEIGHT = 2.0     # re-projection cost: metres per radian of heading difference
UNEVEN_SPACING = 8.0     # max/min segment ratio above which makima replaces the C2 spline
FEASIBILITY_BASELINE_S = 0.25  # accelerations of a timed path are taken over at least this time
ACCEL_USE = 0.6          # fraction of the acceleration constraints the speed planner plans with
STOP_SPEED = 1.1         # "stop" at the end: STOP_SPEED * vx_min (off the soft bound vx_min itself)
TWO_PI = 2.0 * math.pi


def _wrap(a):
    return (np.asarray(a) + math.pi) % TWO_PI - math.pi


@dataclass
class PathGeometry:
    """A path on a uniform arc-length grid: s (N,), x, y, heading psi (unwrapped), curvature kappa."""
    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    kappa: np.ndarray

    @property
    def length(self) -> float:
        return float(self.s[-1])


def path_geometry(x, y, smoothing: float = 2.0, ds: float = GRID_DS) -> PathGeometry:
    """Resample the polyline (x, y) to a uniform arc-length grid and compute heading and curvature.

    Raises WaypointError for fewer than 2 points, non-finite values, repeated consecutive points."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim != 1 or x.shape != y.shape or x.shape[0] < 2:
        raise WaypointError(f"a path needs at least 2 points, got {x.shape[0] if x.ndim == 1 else x.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise WaypointError("the path has non-finite points")
    seg = np.hypot(np.diff(x), np.diff(y))
    if not np.all(seg > 1e-6):
        i = int(np.flatnonzero(~(seg > 1e-6))[0])
        raise WaypointError(f"path points {i} and {i + 1} are the same point ({x[i]:.6g}, {y[i]:.6g})")
    s_raw = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(s_raw[-1])
    n = min(MAX_GRID, max(2, int(math.ceil(length / ds)) + 1))
    s = np.linspace(0.0, length, n)
    h = length / (n - 1)
    if x.shape[0] == 2:
        f = s / length
        xg, yg = x[0] + f * (x[1] - x[0]), y[0] + f * (y[1] - y[0])
        dx, dy = np.full(n, (x[1] - x[0]) / length), np.full(n, (y[1] - y[0]) / length)
        ddx = ddy = np.zeros(n)
    else:
        if seg.max() > UNEVEN_SPACING * seg.min():
            ix, iy = (Akima1DInterpolator(s_raw, v, method="makima") for v in (x, y))
        else:
            ix, iy = (CubicSpline(s_raw, v) for v in (x, y))  # not-a-knot: no forced kappa = 0 at the ends
        xg, yg = ix(s), iy(s)
        dx, dy, ddx, ddy = ix(s, 1), iy(s, 1), ix(s, 2), iy(s, 2)
        w = int(round(smoothing / h)) // 2 * 2 + 1
        if w >= 5 and n >= w:
            sm = [savgol_filter(v, w, 3, deriv=d, delta=h, mode="interp")
                  for v in (xg, yg) for d in (0, 1, 2)]
            xg, dx, ddx, yg, dy, ddy = sm
    sp2 = np.maximum(dx * dx + dy * dy, 1e-12)
    psi = np.unwrap(np.arctan2(dy, dx))
    kappa = (dx * ddy - dy * ddx) / sp2 ** 1.5
    if x.shape[0] > 2 and w >= 5 and n >= w:
        # the second derivative is the noisiest: average the curvature once more over the same
        # length (keeps the total turning angle of a corner, spreads its peak over the window)
        kappa = uniform_filter1d(kappa, w, mode="nearest")
    return PathGeometry(s=s, x=xg, y=yg, psi=psi, kappa=kappa)


def speed_profile(s, kappa, v_target, *, a_lat: float, a_acc: float, a_dec: float, v_min: float,
                  v_max: float, v_start: float | None = None, v_end: float | None = None) -> np.ndarray:
    """The fastest speed profile v(s) with v <= v_target, v^2 |kappa| <= a_lat, v_min <= v <= v_max,
    dv^2/ds <= 2 a_acc and -dv^2/ds <= 2 a_dec between grid points, v(0) <= v_start, v(end) <= v_end.

    Where the curvature bound is below v_min, v_min wins (the model's domain). In v^2 the
    acceleration limits are linear in s, so the forward and backward passes are running minima."""
    s = np.asarray(s, dtype=float)
    kappa = np.abs(np.asarray(kappa, dtype=float))
    v_lim = np.minimum(np.broadcast_to(np.asarray(v_target, dtype=float), s.shape),
                       np.sqrt(a_lat / np.maximum(kappa, 1e-300)))
    u = np.clip(v_lim, v_min, v_max) ** 2
    if v_start is not None:
        u[0] = min(u[0], max(v_start, v_min) ** 2)
    if v_end is not None:
        u[-1] = min(u[-1], max(v_end, v_min) ** 2)
    fa = 2.0 * a_acc * s
    u = np.minimum(u, fa + np.minimum.accumulate(u - fa))
    r = 2.0 * a_dec * (s[-1] - s)
    u = np.minimum(u, r + np.minimum.accumulate((u - r)[::-1])[::-1])
    return np.sqrt(u)


@dataclass
class TimedCheck:
    """Verdict on a timed path: the accelerations and speed its stamps ask for."""
    feasible: bool
    accel_max: float   # largest required longitudinal acceleration [m/s^2]
    accel_min: float   # most negative one
    speed_max: float
    message: str = ""


def check_timed(wp: Waypoints, constraints, margin: float) -> TimedCheck:
    """Accelerations the stamps of a timed path ask for, over a baseline of at least
    FEASIBILITY_BASELINE_S, against accel_min/accel_max (and speed against vx_max), each widened by
    ``margin`` (a fraction)."""
    t = wp.t_ns
    m = len(wp)
    if m < 3:
        return TimedCheck(True, 0.0, 0.0, 0.0)
    dt_med = float(np.median(np.diff(t))) / 1e9
    stride = max(1, int(math.ceil(FEASIBILITY_BASELINE_S / max(dt_med, 1e-9) - 1e-9)))
    idx = np.arange(0, m, stride)
    if idx[-1] != m - 1:
        idx = np.append(idx, m - 1)
    ts = t[idx].astype(float) / 1e9
    dt = np.diff(ts)
    v = np.hypot(np.diff(wp.x[idx]), np.diff(wp.y[idx])) / dt
    if v.shape[0] >= 2:
        a = np.diff(v) / (0.5 * (dt[:-1] + dt[1:]))
        a_hi, a_lo = float(a.max()), float(a.min())
    else:
        a_hi = a_lo = 0.0
    v_hi = float(v.max())
    c = constraints
    k = 1.0 + margin
    bad = []
    if a_hi > c.accel_max * k:
        bad.append(f"{a_hi:.2f} m/s^2 of acceleration (accel_max {c.accel_max:g})")
    if a_lo < c.accel_min * k:
        bad.append(f"{-a_lo:.2f} m/s^2 of braking (accel_min {c.accel_min:g})")
    if v_hi > c.vx_max * k:
        bad.append(f"{v_hi:.2f} m/s (vx_max {c.vx_max:g})")
    if not bad:
        return TimedCheck(True, a_hi, a_lo, v_hi)
    msg = ("timed path infeasible: it needs " + ", ".join(bad) + f" beyond the {margin:.0%} margin; "
           "followed in space at a re-planned speed (its own speeds as the target)")
    return TimedCheck(False, a_hi, a_lo, v_hi, msg)


class PathPlan:
    """A path's geometry with its planned speed profile; projection and horizon reference."""

    def __init__(self, geom: PathGeometry, v: np.ndarray, *, v_min: float, v_max: float, a_acc: float,
                 a_dec: float, stop_at_end: bool):
        self.geom = geom
        self.v = v
        self.v_min, self.v_max = v_min, v_max
        self.a_acc, self.a_dec = a_acc, a_dec
        self.stop_at_end = stop_at_end
        g = geom
        self.h = g.length / (g.s.shape[0] - 1)
        self._v_list = [float(e) for e in v]
        # time along the plan (trapezoidal in 1/v is not exact; constant acceleration per cell is)
        self.t = np.concatenate([[0.0], np.cumsum(2.0 * np.diff(g.s) / (v[:-1] + v[1:]))])
        self.c_end, self.s_end = math.cos(g.psi[-1]), math.sin(g.psi[-1])
        self.c_0, self.s_0 = math.cos(g.psi[0]), math.sin(g.psi[0])

    @property
    def length(self) -> float:
        return self.geom.length

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    # ------------------------------------------------------------------ sampling along s
    def at(self, s):
        """x, y, psi, kappa, v at arc lengths s (arrays); beyond the ends along the end tangents."""
        g = self.geom
        s = np.asarray(s, dtype=float)
        x = np.interp(s, g.s, g.x)
        y = np.interp(s, g.s, g.y)
        psi = np.interp(s, g.s, g.psi)
        kap = np.interp(s, g.s, g.kappa)
        v = np.interp(s, g.s, self.v)
        after, before = s > g.length, s < 0.0
        if after.any():
            d = s[after] - g.length
            x[after] = g.x[-1] + self.c_end * d
            y[after] = g.y[-1] + self.s_end * d
            kap[after] = 0.0
        if before.any():
            x[before] = g.x[0] + self.c_0 * s[before]
            y[before] = g.y[0] + self.s_0 * s[before]
            kap[before] = 0.0
        return x, y, psi, kap, v

    def s_at_time(self, t):
        """Arc length at plan time t (beyond the ends at the end speeds)."""
        t = np.asarray(t, dtype=float)
        s = np.interp(t, self.t, self.geom.s)
        s = np.where(t > self.t[-1], self.geom.length + (t - self.t[-1]) * self.v[-1], s)
        return np.where(t < 0.0, t * self.v[0], s)

    # ------------------------------------------------------------------ projection
    def _refine(self, j: int, px: float, py: float) -> float:
        """Arc length of the point nearest (px, py) on the grid segments next to grid point j;
        beyond the ends on the end tangents."""
        g = self.geom
        n = g.s.shape[0]
        best_d, best_s = math.inf, float(g.s[j])
        for a in (j - 1, j):
            if a < 0 or a + 1 >= n:
                continue
            ex, ey = g.x[a + 1] - g.x[a], g.y[a + 1] - g.y[a]
            L2 = ex * ex + ey * ey
            f = ((px - g.x[a]) * ex + (py - g.y[a]) * ey) / L2 if L2 > 0 else 0.0
            f = min(max(f, 0.0), 1.0)
            d = math.hypot(px - g.x[a] - f * ex, py - g.y[a] - f * ey)
            if d < best_d:
                best_d, best_s = d, float(g.s[a] + f * (g.s[a + 1] - g.s[a]))
        if j == n - 1:
            along = (px - g.x[-1]) * self.c_end + (py - g.y[-1]) * self.s_end
            if along > 0:
                return g.length + along
        if j == 0:
            along = (px - g.x[0]) * self.c_0 + (py - g.y[0]) * self.s_0
            if along < 0:
                return along
        return best_s

    def project(self, px: float, py: float, psi: float, s_prev: float | None, window: float) -> float:
        """Arc length of the vehicle at (px, py) heading psi.

        With a previous projection: the nearest grid point within ``window`` metres of arc length
        around it (so a self-crossing path is followed branch by branch). Without one, or when the
        nearest point lies on the window's edge (the vehicle jumped): over the whole path, the point
        minimising distance + HEADING_WEIGHT * |heading difference|, among the points within
        ``window`` metres of the vehicle when there are any."""
        g = self.geom
        n = g.s.shape[0]
        if s_prev is not None:
            sp = min(max(s_prev, 0.0), g.length)
            lo = max(0, int((sp - window) / self.h))
            hi = min(n - 1, int(math.ceil((sp + window) / self.h)))
            d2 = (g.x[lo:hi + 1] - px) ** 2 + (g.y[lo:hi + 1] - py) ** 2
            j = lo + int(np.argmin(d2))
            if not ((j == lo and lo > 0) or (j == hi and hi < n - 1)):
                return self._refine(j, px, py)
        d = np.hypot(g.x - px, g.y - py)
        cost = d + HEADING_WEIGHT * np.abs(_wrap(g.psi - psi))
        near = d <= window
        if near.any():
            cost = np.where(near, cost, np.inf)
        return self._refine(int(np.argmin(cost)), px, py)

    # ------------------------------------------------------------------ horizon reference
    def horizon(self, s0: float, v0: float, n: int, ts: float, psi_now: float):
        """Reference states for the steps 1..n (array (n, 6), as sampling.horizon_reference) and
        the flags: from arc length s0 and reference speed v0 now, the reference speed moves toward
        the planned profile within the planning accelerations; past the end along the last tangent
        at the end speed (vx_min when stopping at the end)."""
        sg = self.geom.s
        v = min(max(float(v0), self.v_min), self.v_max)
        s_h = np.empty(n)
        v_h = np.empty(n)
        args = (float(s0), v, float(ts), self.a_acc * ts, self.a_dec * ts, 1.0 / self.h)
        if COMPILED:
            _speed_march(self.v, *args, s_h, v_h)
        else:
            speed_march_python(self._v_list, *args, s_h, v_h)
        x, y, psi, kap, _ = self.at(s_h)
        psi0 = float(np.interp(s0, sg, self.geom.psi))
        psi = psi + (psi_now + float(_wrap(psi0 - psi_now)) - psi0)
        ref = np.empty((n, 6))
        ref[:, 0] = v_h
        ref[:, 1] = 0.0
        ref[:, 2] = psi
        ref[:, 3] = kap * v_h
        ref[:, 4] = x
        ref[:, 5] = y
        flag = PLANNED
        if s0 >= self.length - 1e-9:
            flag |= PATH_END
        elif s_h[-1] > self.length and not self.stop_at_end:
            flag |= EXTRAPOLATED
        return ref, flag


def speed_march_python(vg, s, v, ts, up, down, inv_h, s_h, v_h):
    """Arc length s_h and reference speed v_h over the horizon from (s, v): each step the speed
    moves toward the planned profile vg (uniform grid, spacing 1 / inv_h) a step ahead, by at
    most up / down; the reference of :func:`_speed_march` (compiled)."""
    last = len(vg) - 1
    for i in range(s_h.shape[0]):
        # the planned speed a step ahead (uniform grid: direct linear interpolation)
        f = min(max((s + v * ts) * inv_h, 0.0), float(last))
        j = min(int(f), last - 1)
        vp = vg[j] + (f - j) * (vg[j + 1] - vg[j])
        vn = min(max(vp, v - down), v + up)
        s += 0.5 * (v + vn) * ts
        v = vn
        s_h[i] = s
        v_h[i] = v


_speed_march = _jit(speed_march_python)  # the same code, compiled (the profile as an array)


def planning_accels(constraints, ts: float, horizon: int) -> tuple[float, float]:
    """(acceleration, deceleration) the speed planner uses: ACCEL_USE of the constraints'
    accel_max and -accel_min (a reference riding on the soft acceleration bound makes OSQP take
    hundreds of iterations), each at most what the command's rate limit (daccel_max per step)
    builds up within half the prediction horizon, 0.5 * (daccel_max / ts) * (horizon * ts): a
    profile braking harder than that cannot be followed (the MPC would see it too late)."""
    c = constraints
    reach = 0.5 * c.daccel_max * horizon
    return min(ACCEL_USE * c.accel_max, reach), min(ACCEL_USE * -c.accel_min, reach)


def plan_path(x, y, settings, constraints, *, ts: float = 0.05, horizon: int = 30, v_target=None,
              v_end=None, stop_at_end=None) -> PathPlan:
    """PathPlan of the points (x, y): ``settings`` a params.PathSettings, ``constraints`` a
    params.Constraints, ``ts`` and ``horizon`` the MPC's (see :func:`planning_accels`). ``v_target``: a target speed per grid point or a number (default
    settings.target_speed); ``stop_at_end`` (default settings.stop_at_end) ends the profile at
    STOP_SPEED * vx_min, else at ``v_end`` (default: free)."""
    geom = path_geometry(x, y, settings.path_smoothing)
    c = constraints
    a_acc, a_dec = planning_accels(constraints, ts, horizon)
    if a_acc <= 0 or a_dec <= 0:
        raise WaypointError(f"planning a speed profile needs accel_max > 0 and accel_min < 0, got "
                            f"{c.accel_max:g} and {c.accel_min:g}")
    stop = settings.stop_at_end if stop_at_end is None else stop_at_end
    if v_target is None:
        v_target = settings.target_speed
    elif callable(v_target):
        v_target = v_target(geom.s)
    v = speed_profile(geom.s, geom.kappa, v_target, a_lat=settings.lateral_accel_max, a_acc=a_acc,
                      a_dec=a_dec, v_min=c.vx_min, v_max=c.vx_max,
                      v_end=STOP_SPEED * c.vx_min if stop else v_end)
    return PathPlan(geom, v, v_min=c.vx_min, v_max=c.vx_max, a_acc=a_acc, a_dec=a_dec, stop_at_end=stop)
