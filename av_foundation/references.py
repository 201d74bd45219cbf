"""Reference trajectories: ramp, parabola, U-shape (thesis 5.2), double lane change,
and user paths from CSV.

Every reference is time-parametrised and answers :meth:`Reference.sample` for any times:
X, Y, heading psi (tangent direction), path speed v and yaw rate psidot. Past its end a
reference continues along its final tangent at its final speed (psidot = 0), so a controller's
horizon never runs off the path.
"""
from __future__ import annotations

import csv
import math
import pathlib
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline


class ReferenceError(ValueError):
    """A reference cannot be built (bad scenario name, malformed CSV, too few waypoints)."""


# Plausibility bounds of user waypoints: beyond them a spline's derivatives lose all precision
# or overflow (a coordinate of 1e300 gives inf speeds); the controller's own state domain
# (domain_position_max, default 1e7 m) is tighter.
COORD_MAX = 1e9      # |X|, |Y| [m]
TIME_MAX = 1e9       # |t| [s]
MIN_DT = 1e-6        # smallest waypoint time step [s]
MIN_SEGMENT = 1e-6   # smallest distance between untimed waypoints [m]


@dataclass
class ReferenceSample:
    """Arrays of equal length: time t, position X, Y, heading psi, speed v, yaw rate psidot."""
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    v: np.ndarray
    psidot: np.ndarray


class Reference:
    """Base class: subclasses implement :meth:`_sample_inside` for 0 <= t <= t_end."""
    name = "reference"
    t_end: float = 0.0
    sim_time: float = 0.0  # default closed-loop duration

    def _sample_inside(self, t: np.ndarray) -> ReferenceSample:  # pragma: no cover - abstract
        raise NotImplementedError

    def sample(self, t) -> ReferenceSample:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        inside = np.clip(t, 0.0, self.t_end)
        s = self._sample_inside(inside)
        after = t > self.t_end
        before = t < 0.0
        if after.any() or before.any():
            # extend along the tangent at the nearest end, at that end's speed
            for mask, t_edge in ((after, self.t_end), (before, 0.0)):
                if not mask.any():
                    continue
                e = self._sample_inside(np.array([t_edge]))
                dt = t[mask] - t_edge
                s.x[mask] = e.x[0] + e.v[0] * math.cos(e.psi[0]) * dt
                s.y[mask] = e.y[0] + e.v[0] * math.sin(e.psi[0]) * dt
                s.psi[mask] = e.psi[0]
                s.v[mask] = e.v[0]
                s.psidot[mask] = 0.0
        s.t = t
        return s

    def initial_state(self) -> np.ndarray:
        """On the reference start, heading along it, Vx = reference speed, Vy = psidot = 0."""
        s = self.sample([0.0])
        return np.array([s.v[0], 0.0, s.psi[0], 0.0, s.x[0], s.y[0]])

    def path_xy(self, ds: float = 0.5) -> np.ndarray:
        """The geometric path (N, 2) over [0, t_end], densely sampled (for cross-track error)."""
        n = max(2, int(math.ceil(self.length() / ds)) + 1)
        s = self.sample(np.linspace(0.0, self.t_end, n))
        return np.column_stack([s.x, s.y])

    def length(self) -> float:
        s = self.sample(np.linspace(0.0, self.t_end, 20001))
        return float(np.sum(np.hypot(np.diff(s.x), np.diff(s.y))))


class Ramp(Reference):
    """X = 15 t, Y = 15 t, 0 <= t <= 50 s."""
    name = "ramp"
    t_end = 50.0
    sim_time = 50.0

    def _sample_inside(self, t):
        n = t.shape[0]
        return ReferenceSample(t, 15.0 * t, 15.0 * t, np.full(n, math.pi / 4),
                               np.full(n, 15.0 * math.sqrt(2.0)), np.zeros(n))


class Parabola(Reference):
    """X = 15 t, Y = (750/900^2) X^2 + 250, 0 <= t <= 50 s."""
    name = "parabola"
    t_end = 50.0
    sim_time = 50.0
    k = 750.0 / 900.0 ** 2

    def _sample_inside(self, t):
        x = 15.0 * t
        y = self.k * x * x + 250.0
        dx = np.full_like(t, 15.0)
        dy = 2.0 * self.k * x * 15.0
        ddy = 2.0 * self.k * 15.0 * 15.0
        v2 = dx * dx + dy * dy
        return ReferenceSample(t, x, y, np.arctan2(dy, dx), np.sqrt(v2), dx * ddy / v2)


class UShape(Reference):
    """Straight (0,250)->(600,250), CCW semicircle r = 250 about (600,500), straight back to (0,750).

    Constant 15 m/s: 1985.4 m in about 132.4 s; the closed loop runs 140 s (docs/model.md: our reading of
    the thesis's garbled eq. 5.3 and Figure 5.15).
    """
    name = "u_shape"
    speed = 15.0
    straight = 600.0
    radius = 250.0
    sim_time = 140.0

    def __init__(self):
        self.arc = math.pi * self.radius
        self.total = 2 * self.straight + self.arc
        self.t_end = self.total / self.speed

    def _sample_inside(self, t):
        s = self.speed * t
        n = t.shape[0]
        x, y, psi, psidot = np.empty(n), np.empty(n), np.empty(n), np.zeros(n)
        a = s <= self.straight
        c = (s > self.straight) & (s <= self.straight + self.arc)
        b = s > self.straight + self.arc
        x[a], y[a], psi[a] = s[a], 250.0, 0.0
        th = (s[c] - self.straight) / self.radius
        x[c] = 600.0 + self.radius * np.sin(th)
        y[c] = 500.0 - self.radius * np.cos(th)
        psi[c] = th
        psidot[c] = self.speed / self.radius
        x[b] = 600.0 - (s[b] - self.straight - self.arc)
        y[b], psi[b] = 750.0, math.pi
        return ReferenceSample(t, x, y, psi, np.full(n, self.speed), psidot)


class SplinePath(Reference):
    """A path through waypoints, as C2 cubic splines X(t), Y(t) (time-stamped waypoints), or
    X(s), Y(s) over chord length traversed at a constant speed (untimed waypoints)."""

    def __init__(self, x, y, *, t=None, speed=None, name="path", sim_time=None):
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if x.shape != y.shape or x.ndim != 1 or x.shape[0] < 2:
            raise ReferenceError("a path needs at least 2 waypoints with X and Y")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ReferenceError("path waypoints must be finite numbers")
        big = max(float(np.max(np.abs(x))), float(np.max(np.abs(y))))
        if big > COORD_MAX:
            raise ReferenceError(f"path waypoint coordinate {big:.3g} m is beyond {COORD_MAX:g} m")
        if t is None:
            if speed is None or isinstance(speed, bool) or not isinstance(speed, (int, float)) \
                    or not (math.isfinite(speed) and 1e-3 <= speed <= 1e3):
                raise ReferenceError(f"untimed waypoints need a speed in [0.001, 1000] m/s, got {speed!r}")
            seg = np.hypot(np.diff(x), np.diff(y))
            if np.any(seg < MIN_SEGMENT):
                raise ReferenceError(f"consecutive waypoints must be distinct (at least {MIN_SEGMENT:g} m apart)")
            t = np.concatenate([[0.0], np.cumsum(seg)]) / speed
        else:
            t = np.asarray(t, dtype=float)
            if t.shape != x.shape or not np.all(np.isfinite(t)):
                raise ReferenceError("waypoint times must be finite, one per waypoint")
            if float(np.max(np.abs(t))) > TIME_MAX:
                raise ReferenceError(f"waypoint times must be within {TIME_MAX:g} s")
            if np.any(np.diff(t) < MIN_DT):
                raise ReferenceError(f"waypoint times must be strictly increasing (steps of at least {MIN_DT:g} s)")
            t = t - t[0]
        bc = "natural" if x.shape[0] > 2 else "not-a-knot"
        self._sx = CubicSpline(t, x, bc_type=bc)
        self._sy = CubicSpline(t, y, bc_type=bc)
        self.t_end = float(t[-1])
        self.sim_time = float(sim_time if sim_time is not None else self.t_end)
        self.name = name
        probe = np.hypot(self._sx(t, 1), self._sy(t, 1))
        if not np.all(probe > 1e-9):  # also catches a spline that overflowed (NaN)
            raise ReferenceError("the path stops (zero speed) at a waypoint: the heading is undefined")

    def _sample_inside(self, t):
        dx, dy = self._sx(t, 1), self._sy(t, 1)
        ddx, ddy = self._sx(t, 2), self._sy(t, 2)
        v2 = dx * dx + dy * dy
        return ReferenceSample(t, self._sx(t), self._sy(t), np.arctan2(dy, dx), np.sqrt(v2),
                               (dx * ddy - dy * ddx) / v2)


class UntimedPath(Reference):
    """Untimed waypoints (X, Y): a geometric path whose speed the controller plans itself
    (:mod:`av_foundation.path_plan`, docs/paths.md).

    The controller receives :meth:`untimed_waypoints` (all stamps zero, as a planner's
    nav_msgs/Path); :meth:`sample` gives the planned trajectory from the path's start at the
    planned speed (initial state, metrics, a reference node streaming it as a timed path).
    ``target_speed`` (None: the settings') overrides the settings' target speed and is the
    controller's ``target_speed`` in :func:`lpv_mpc_av.sim.simulate`."""
    untimed = True

    def __init__(self, x, y, *, target_speed=None, name="path", settings=None, constraints=None,
                 sim_time=None, ts: float = 0.05, horizon: int = 30):
        import dataclasses

        from av_foundation.params import Constraints, ParameterError, PathSettings
        from av_foundation.path_plan import plan_path
        from av_foundation.waypoints import WaypointError, untimed_waypoints
        self.x = np.array(x, dtype=float)
        self.y = np.array(y, dtype=float)
        if self.x.ndim != 1 or self.x.shape != self.y.shape:
            raise ReferenceError("a path needs X and Y columns of equal length")
        self.target_speed = None if target_speed is None else float(target_speed)
        self.name = name
        settings = settings or PathSettings()
        try:
            if self.target_speed is not None:
                settings = dataclasses.replace(settings, target_speed=self.target_speed)
            self.settings, self.constraints = settings, constraints or Constraints()
            self._wp = untimed_waypoints(self.x, self.y)
            self._wp.validate()
            self.plan = plan_path(self.x, self.y, self.settings, self.constraints, ts=ts, horizon=horizon)
        except (WaypointError, ParameterError) as exc:
            raise ReferenceError(f"{name}: {exc}") from None
        self.t_end = self.plan.duration
        self._sim_time = sim_time
        self.sim_time = float(sim_time if sim_time is not None else self.t_end + 2.0)

    def planned(self, cfg) -> "UntimedPath":
        """The same waypoints planned as the controller of ``cfg`` (a params.ControllerConfig) plans
        them (the explicit target speed stays)."""
        return UntimedPath(self.x, self.y, target_speed=self.target_speed, name=self.name, settings=cfg.path,
                           constraints=cfg.constraints, sim_time=self._sim_time, ts=cfg.mpc.ts,
                           horizon=cfg.mpc.horizon)

    def untimed_waypoints(self):
        """sampling.Waypoints of the path as the controller receives it: all stamps zero."""
        return self._wp

    def _sample_inside(self, t):
        x, y, psi, kap, v = self.plan.at(self.plan.s_at_time(t))
        return ReferenceSample(t, x, y, psi, v, kap * v)


def double_lane_change(speed: float = 15.0, offset: float = 3.5, length: float = 200.0) -> SplinePath:
    """Double lane change in the style of ISO 3888-1 (tanh shape, lateral offset ``offset``),
    driven at constant ``speed`` along its arc length."""
    xs = np.linspace(0.0, length, int(length / 0.25) + 1)
    z1 = 2.4 / 25.0 * (xs - 45.0) - 1.2
    z2 = 2.4 / 21.95 * (xs - 95.0) - 1.2
    ys = offset / 2 * (1 + np.tanh(z1)) - offset / 2 * (1 + np.tanh(z2))
    return SplinePath(xs, ys, speed=speed, name="lane_change")


def excitation_slalom(speed: float = 15.0, duration: float = 60.0, f0: float = 0.1, f1: float = 0.8,
                      lateral_accel: float = 2.0, max_offset: float = 2.0) -> SplinePath:
    """A slalom whose frequency sweeps from ``f0`` to ``f1`` Hz (linear chirp) at constant ``speed``:
    the excitation run for ``lpv-mpc identify``. The amplitude follows ``lateral_accel / (2 pi f)^2``
    (smoothly limited to ``max_offset``), so the tyres stay in their linear range at every frequency."""
    t = np.linspace(0.0, duration, int(duration / 0.05) + 1)
    f = f0 + (f1 - f0) * t / duration
    phase = 2 * math.pi * (f0 * t + 0.5 * (f1 - f0) * t * t / duration)
    amp = lateral_accel / ((2 * math.pi * f) ** 2 + lateral_accel / max_offset)  # smooth min of both
    ramp_in = 0.5 - 0.5 * np.cos(math.pi * np.clip(t / 3.0, 0.0, 1.0))  # a smooth 3 s fade-in
    return SplinePath(speed * t, ramp_in * amp * np.sin(phase), t=t, name="excite")


SCENARIOS = {"ramp": Ramp, "parabola": Parabola, "u_shape": UShape, "lane_change": double_lane_change,
             "excite": excitation_slalom}


def load_csv_path(path, speed: float | None = None, name: str | None = None) -> Reference:
    """A CSV of waypoints: columns ``t,X,Y`` (time-stamped: a SplinePath) or ``X,Y`` (untimed: an
    UntimedPath, whose speed the controller plans with ``speed`` as the target speed, default the
    controller's ``target_speed``).

    A header row naming the columns is optional; ``#`` lines are comments.
    """
    path = pathlib.Path(path)
    from av_foundation.files import read_text
    text = read_text(path, "path CSV", ReferenceError)  # a byte-order mark (spreadsheet export) is not data
    try:
        rows = [r for r in csv.reader(text.splitlines()) if r and not r[0].lstrip().startswith("#")]
    except csv.Error as exc:
        raise ReferenceError(f"cannot read path CSV {path}: {exc}") from None
    if not rows:
        raise ReferenceError(f"{path}: no waypoints")
    header = [c.strip().lower() for c in rows[0]]
    if all(h in ("t", "x", "y", "time") for h in header):
        rows = rows[1:]
        cols = ["t" if h == "time" else h for h in header]
        if sorted(cols) not in (["x", "y"], ["t", "x", "y"]):
            raise ReferenceError(f"{path}: the header must name the columns t,X,Y or X,Y once each, got "
                                 f"{','.join(header)}")
    else:
        cols = ["t", "x", "y"] if len(rows[0]) == 3 else ["x", "y"]
    for k, r in enumerate(rows):
        if len(r) != len(cols):
            raise ReferenceError(f"{path}: every row needs {len(cols)} columns ({', '.join(cols)}); "
                                 f"waypoint {k + 1} has {len(r)}")
    try:
        data = np.array([[float(c) for c in r] for r in rows], dtype=float).reshape(len(rows), len(cols))
    except ValueError as exc:
        raise ReferenceError(f"{path}: non-numeric waypoint ({exc})") from None
    idx = {c: i for i, c in enumerate(cols)}
    tcol = idx.get("t")
    name = name or path.stem
    if tcol is not None:
        return SplinePath(data[:, idx["x"]], data[:, idx["y"]], t=data[:, tcol], name=name)
    if speed is not None and not (math.isfinite(speed) and speed > 0):
        raise ReferenceError(f"{path}: the target speed must be positive, got {speed}")
    return UntimedPath(data[:, idx["x"]], data[:, idx["y"]], target_speed=speed, name=name)


def make_reference(spec: str, speed: float | None = None) -> Reference:
    """A scenario by name (ramp, parabola, u_shape, lane_change) or a CSV path file."""
    if spec in SCENARIOS:
        return SCENARIOS[spec]()
    if spec.endswith(".csv") or pathlib.Path(spec).exists():
        return load_csv_path(spec, speed=speed)
    raise ReferenceError(f"unknown scenario {spec!r}: use {', '.join(SCENARIOS)} or a CSV file")
