"""Actuation-delay compensation: predict the state forward over the delay with the commands
already sent, then optimise from there (the scheme of Autoware's MPC lateral controller). The same
prediction carries a state measured before the step time (odometry slower than the control rate,
transport latency) to the step time: :meth:`DelayCompensator.predict_to`.

A command sent at time t reaches the wheels at t + d (``actuation_delay`` d). Whatever the
controller decides at t can therefore only act from t + d on; what happens in [t, t + d) is
already fixed by the commands sent in [t - d, t). :meth:`DelayCompensator.predict` integrates the
controller's own prediction model (the nonlinear bicycle model with the controller's vehicle
parameters, RK4) over [t, t + d) with those commands held zero-order, as the actuator applies
them, and the MPC then plans from the predicted state at t + d against the reference at t + d.

Before any command was sent the actuator holds ``u0`` (the core's initial input). A prediction
that leaves the model's domain (non-finite, or Vx below ``vx_floor``) is not used: the measured
state is returned instead and :attr:`DelayCompensator.last_ok` is False (the core reports it).
No ROS imports.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from av_plant_sim.vehicle import rk4_step
from lpv_mpc_av.params import VehicleParams

# integration step of the forward prediction [s]: 10 ms RK4 is exact to far below the
# measurement noise of any odometry over delays of a few hundred milliseconds
MAX_SUBSTEP_S = 0.01


class DelayCompensator:
    """Keeps the commands sent over the last ``delay`` seconds and predicts across the delay."""

    def __init__(self, delay_s: float, vehicle: VehicleParams, u0, *, vx_floor: float = 0.5):
        if not (math.isfinite(delay_s) and delay_s >= 0.0):
            raise ValueError(f"actuation delay must be a finite number >= 0, got {delay_s!r}")
        self.delay_ns = int(round(delay_s * 1e9))
        self.vehicle = vehicle
        self.u0 = (float(u0[0]), float(u0[1]))
        self.vx_floor = float(vx_floor)
        self.sent: deque = deque()   # (t_sent_ns, (delta, a)), increasing t_sent
        self.last_ok = True

    def reset(self, u0=None) -> None:
        self.sent.clear()
        if u0 is not None:
            self.u0 = (float(u0[0]), float(u0[1]))
        self.last_ok = True

    def record(self, t_ns: int, u) -> None:
        """The command ``u`` was sent at ``t_ns`` (a later or equal stamp than the previous one;
        a re-sent stamp replaces the command recorded for it)."""
        t_ns = int(t_ns)
        u = (float(u[0]), float(u[1]))
        while self.sent and self.sent[-1][0] >= t_ns:
            self.sent.pop()
        self.sent.append((t_ns, u))
        # keep what can still be applied after t_ns: the last command sent at or before
        # t_ns - delay, and everything after it
        horizon = t_ns - self.delay_ns
        while len(self.sent) >= 2 and self.sent[1][0] <= horizon:
            self.sent.popleft()

    def applied(self, s_ns: int):
        """The input the actuator applies at time ``s_ns``: the last command sent at or before
        s - delay (``u0`` before the first one)."""
        t_cmd = int(s_ns) - self.delay_ns
        u = None
        for t_sent, cmd in self.sent:
            if t_sent <= t_cmd:
                u = cmd
            else:
                break
        if u is None:
            # commands older than the buffer were dropped only when a newer one applies
            u = self.u0
        return u

    def schedule(self, t_ns: int, end_ns: int | None = None) -> list[tuple[int, int, tuple]]:
        """Piecewise-constant applied input over [t, end) (default end: t + delay): (start ns, end ns,
        u) segments."""
        t_ns = int(t_ns)
        end = t_ns + self.delay_ns if end_ns is None else int(end_ns)
        cuts = sorted({t_sent + self.delay_ns for t_sent, _ in self.sent if t_ns < t_sent + self.delay_ns < end})
        bounds = [t_ns] + cuts + [end]
        return [(a, b, self.applied(a)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]

    def predict(self, t_ns: int, x) -> np.ndarray:
        """The state at t + delay from the state ``x`` measured at ``t_ns``."""
        return self.predict_to(t_ns, x, int(t_ns) + self.delay_ns)

    def predict_to(self, t_ns: int, x, end_ns: int) -> np.ndarray:
        """The state at ``end_ns`` from the state ``x`` measured at ``t_ns`` (end >= t), with the
        commands already sent applied as the actuator applies them (delayed, zero-order hold)."""
        x = np.asarray(x, dtype=float)
        if int(end_ns) <= int(t_ns):
            self.last_ok = True
            return x.copy()
        xs = tuple(float(v) for v in x)
        for a, b, u in self.schedule(t_ns, end_ns):
            dt = (b - a) / 1e9
            n = max(1, int(math.ceil(dt / MAX_SUBSTEP_S - 1e-9)))
            xs = rk4_step(xs, u, dt, self.vehicle, n)
            if not (all(math.isfinite(v) for v in xs) and xs[0] >= self.vx_floor):
                self.last_ok = False
                return x.copy()
        self.last_ok = True
        return np.array(xs)
